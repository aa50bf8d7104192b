"""A training stage that does not fit one job, carried to the next one through `results/`.

`rcp reproduce --budget-min M` runs a training stage that does not fit what is left of the budget
in pieces: at the job's end the run pauses (`training.workspace.TrainingPaused`, its partial or epoch checkpoint
written) and the files it resumes from are copied to `results/<task>/resume/carry/<stage>/`
(`layout.carry_dir`) with their digests. The next job, on any machine and from a fresh clone, copies them back into its run folder
and the run continues where it stopped, with the generators' states it stopped with (the same
samples, augmentations and learning rates as an uninterrupted run). The folder is removed once the
stage's weights are exported, so `resume/carry/` holds only unfinished stages (a few 10 MB each).
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Callable

from rcp_maniskill.atomic import atomic_write_text
from rcp_maniskill.checkpoints import file_sha, read_checkpoint
from rcp_maniskill.layout import checkpoint_path

#: What a run folder resumes from (`training/workspace.py`); the TensorBoard events stay behind.
CARRIED = ("config.json", "metrics.jsonl", "checkpoint_last.pt", "checkpoint_best.pt", "checkpoint_partial.pt")
MANIFEST = "carry.json"


class CarryError(ValueError):
    """A carried file that is not what was carried (a changed byte, a missing file)."""




def position(folder: Path) -> tuple[int, int]:
    """(epochs done, steps done of the next epoch) of a run folder or a carried copy of one."""
    metrics = Path(folder) / "metrics.jsonl"
    epochs = sum(1 for line in metrics.read_text().splitlines() if line.strip()) if metrics.exists() else 0
    partial = checkpoint_path(Path(folder), "partial")
    if partial.exists():
        part = read_checkpoint(partial)
        if part["epoch"] == epochs:
            return epochs, int(part["step"]) + 1
    return epochs, 0


def read_manifest(dest: Path) -> dict | None:
    path = Path(dest) / MANIFEST
    return json.loads(path.read_text()) if path.exists() else None


def save_carry(run: Path, dest: Path, stage_name: str, epochs_done: float, epochs: int) -> dict:
    """Copy a paused run's resume files to `dest` (replacing an older carry as one rename)."""
    run, dest = Path(run), Path(dest)
    tmp, old = dest.with_name(dest.name + ".tmp"), dest.with_name(dest.name + ".old")
    for d in (tmp, old):
        shutil.rmtree(d, ignore_errors=True)
    tmp.mkdir(parents=True)
    files = {}
    epochs_here, step = position(run)
    for name in CARRIED:
        if name == "checkpoint_last.pt" and step > 0 and epochs_here > 0:
            continue  # the partial checkpoint of the epoch after it holds its weights and optimiser (~20 MB less)
        if (run / name).exists():
            shutil.copy2(run / name, tmp / name)
            files[name] = file_sha(tmp / name, digits=None)
    manifest = dict(stage=stage_name, epochs_done=round(epochs_done, 4), epochs=epochs, files=files,
                    saved=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    atomic_write_text(tmp / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    if dest.exists():
        dest.rename(old)
    tmp.rename(dest)
    shutil.rmtree(old, ignore_errors=True)
    return manifest


def check_carry(dest: Path) -> dict:
    """The manifest of a carry whose files are all there and unchanged, else a one-line `CarryError`."""
    manifest = read_manifest(dest)
    if manifest is None:
        raise CarryError(f"{dest} has no {MANIFEST}: delete the folder to train its stage from the start")
    for name, digest in manifest["files"].items():
        path = Path(dest) / name
        if not path.exists() or file_sha(path, digits=None) != digest:
            raise CarryError(f"{path} is not the file that was carried (sha256 {digest[:12]}...): restore it "
                             f"(`git checkout -- {dest}`) or delete {dest} to train its stage from the start")
    return manifest


def restore_carry(dest: Path, run: Path, log: Callable[[str], None] = print) -> bool:
    """Put a carried run into `run` where the run there is not as far (a fresh machine, or a run
    folder of an earlier piece); True where it did."""
    dest, run = Path(dest), Path(run)
    if not dest.exists():
        return False
    manifest = check_carry(dest)
    if run.exists() and position(run) >= position(dest):
        return False  # this machine ran the piece that was carried (or went on from it)
    run.mkdir(parents=True, exist_ok=True)
    for name in CARRIED:  # what the carry does not have must not survive from an older start
        (run / name).unlink(missing_ok=True)
    for name in manifest["files"]:
        shutil.copy2(dest / name, run / name)
    log(f"continuing from {dest} ({manifest['epochs_done']:g} of {manifest['epochs']} epochs done)")
    return True


def drop_carry(dest: Path) -> None:
    """The stage finished: its carried run is no longer needed."""
    shutil.rmtree(dest, ignore_errors=True)
