"""The cell files `rcp eval` writes: whether one is current, and reading a task's cells.

A cell is current for the weights it ran (`checkpoint_sha256`, the shipped file's digest) and, with
a distractor, for the placement it ran at (`placement`, from the task's `distractor_layout`):
retrained weights or a moved distractor rerun it, and the old file moves to `cells_stale/`.
"""

from __future__ import annotations

import json
from pathlib import Path

from rcp_maniskill.checkpoints import file_sha
from rcp_maniskill.config.choices import VALIDATION_SCENES, check_task

CELL_KEYS = ("task", "method", "seed", "distractor", "loc", "shift", "success_rate", "episodes")


def cell_scenes(record: dict) -> int:
    """The scene seed a cell record's episodes derive from (cells from before the key: their config's)."""
    return int(record.get("scenes", record.get("config", {}).get("eval_seed", VALIDATION_SCENES)))


def placement_of(task: str, distractor: str, loc: str) -> dict | None:
    """Where the task's layout stands `distractor` at `loc`, as cells record it (None: no distractor)."""
    if distractor == "none":
        return None
    from mani_skill.utils.registration import REGISTERED_ENVS

    import rcp_maniskill.tasks  # noqa: F401

    p = REGISTERED_ENVS[check_task(task)].cls.distractor_layout[distractor][loc]
    return dict(x=float(p.x), y=float(p.y), yaw=round(float(p.yaw), 6))


def recorded_sha(path: Path) -> str | None:
    """The checkpoint hash a cell file records; None if there is no such file or it does not parse."""
    try:
        return json.loads(Path(path).read_text()).get("checkpoint_sha256")
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        return None


def ran_with(record_sha: str | None, sha: str | None) -> bool:
    """Whether a cell that records checkpoint hash `record_sha` holds episodes of the weights `sha`
    (None on either side: an unreadable cell, or a run with no checkpoint now, is never current)."""
    return record_sha is not None and record_sha == sha


def recorded_placement(path: Path) -> dict | None:
    """The placement a cell file records (None: no distractor, or a cell from before cells recorded it)."""
    try:
        return json.loads(Path(path).read_text()).get("placement")
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        return None


def cell_is_current(path: Path, sha: str, placement: dict | None = None) -> bool:
    """Whether the cell file at `path` holds episodes of the checkpoint with hash `sha`, with the
    distractor at `placement` (`placement_of`; None for a no-distractor cell).

    A cell of other weights (the run was retrained or warm-restarted since), of another placement,
    or one that does not parse is moved to `cells_stale/<name>.<its sha>.json` beside `cells/`, so
    that it is rerun without being lost and the tables never mix checkpoints or layouts.
    """
    if not path.exists():
        return False
    old = recorded_sha(path)
    if ran_with(old, sha) and recorded_placement(path) == placement:
        return True
    old = old or "unreadable"
    stale = path.parent.parent / "cells_stale" / f"{path.stem}.{old}.json"
    stale.parent.mkdir(parents=True, exist_ok=True)
    path.replace(stale)
    return False


def current_cells(cells: list[dict], checkpoints: dict[tuple[str, int], Path]) -> tuple[list[dict], list[dict]]:
    """Split cell records into those run with the current `checkpoints[(method, seed)]` and the
    rest (other weights, or a run that has no checkpoint now): only the first describe the runs."""
    shas = {key: file_sha(path) for key, path in checkpoints.items()}
    is_current = [ran_with(c.get("checkpoint_sha256"), shas.get((c["method"], c["seed"]))) for c in cells]
    return ([c for c, ok in zip(cells, is_current) if ok], [c for c, ok in zip(cells, is_current) if not ok])


def load_cells(results: Path, task: str) -> list[dict]:
    """Every cell JSON of a task (the only input of `rcp report`)."""
    cells = []
    for p in sorted((Path(results) / task / "cells").glob("*.json")):
        rec = json.loads(p.read_text())
        missing = [k for k in CELL_KEYS if k not in rec]
        if missing:
            raise ValueError(f"{p} is not a cell file (missing {missing})")
        cells.append(rec)
    return cells
