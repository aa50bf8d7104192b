"""Atomic file writes (temp file in the same folder + rename): a kill never leaves half a file."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def check_output_dir(path: Path, flag: str) -> Path:
    """`ValueError` (one line) unless `path` is, or can be made, a folder: checked before anything is
    written, so a bad `--out` leaves no half-made output behind."""
    path = Path(path)
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        what = "is a file" if probe == path else f"lies under {probe}, which is a file"
        raise ValueError(f"{flag} {path} {what}: pass a folder")
    if not os.access(probe, os.W_OK):
        raise ValueError(f"{flag} {path}: {probe} is not writable")
    return path


def atomic_write_text(path: Path, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def atomic_write_json(path: Path, obj: Any, indent: int = 1) -> None:
    atomic_write_text(path, json.dumps(obj, indent=indent))


def save_figure(fig, path: Path, dpi: int = 110) -> Path:
    """Save a matplotlib figure atomically and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".png")
    os.close(fd)
    fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
    return path


def read_jsonl(path: Path) -> list[dict]:
    """A JSON-lines file as a list of dicts (empty if the file does not exist yet)."""
    path = Path(path)
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def append_jsonl(path: Path, record: dict) -> None:
    """Append one line, atomically (the whole file is rewritten: these files are small)."""
    path = Path(path)
    text = path.read_text() if path.exists() else ""
    atomic_write_text(path, text + json.dumps(record, sort_keys=True, default=str) + "\n")
