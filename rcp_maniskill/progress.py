"""`rcp status`: where a resumable `make reproduce` stands, read off its files (runs nothing).

The `cpu` reproduction of one task takes days on 2 cores, spread over many sittings. This lists
its stages in `make reproduce`'s order — collect, then per seed: train SSM and RcP, their
no-distractor cells, the gate, train R3M, its no-distractor cell, the distractor grid, the shift
sweep — with how much of each is done and, where the run's own timings allow, the hours left.
A cell counts as done only if it was evaluated with the run's current checkpoint (`rcp eval`
reruns the others).
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from pathlib import Path

from rcp_maniskill.config import CollectConfig
from rcp_maniskill.evaluate import SHIFT_SWEEP, Cell, current_cells, grid_cells, load_cells
from rcp_maniskill.report import GATED_METHODS, quality_gate
from rcp_maniskill.runs import checkpoint_path, run_config, run_dir, task_metrics

#: Trained before the gate (SSM first: its half of the gate is known hours earlier); R3M after it.
METHOD_ORDER = tuple(sorted(GATED_METHODS, key=lambda m: m != "ssm"))


@dataclass
class Stage:
    """One stage of the reproduction: `done` of `total` units (demos, epochs, cells)."""

    name: str
    done: int
    total: int
    unit: str
    detail: str = ""
    hours_left: float | None = None  # None: not measurable yet

    @property
    def finished(self) -> bool:
        return self.done >= self.total


def _collect_stage(task: str, demos: Path, profile: str) -> Stage:
    total = CollectConfig.from_profile(profile, task=task).num_traj
    out = Path(demos) / task
    if (out / "trajectory.json").exists():
        return Stage("collect", total, total, "demos", f"merged: {out / 'trajectory.h5'}", 0.0)
    parts = sorted((out / "parts").glob("traj_*.h5"))
    stage = Stage("collect", len(parts), total, "demos")
    times = sorted(p.stat().st_mtime for p in parts)[-50:]  # the latest: not across a stop and resume
    if len(times) >= 10 and times[-1] > times[0]:  # the rate at which parts have been appearing
        rate = (len(times) - 1) / (times[-1] - times[0])
        stage.detail = f"{rate * 60:.0f} demos/min"
        stage.hours_left = (total - len(parts)) / rate / 3600
    return stage


def _epochs_planned(run: Path, task: str, method: str, profile: str) -> int:
    config = run_config(run)
    if config:
        return int(config["train_config"]["epochs"])
    from rcp_maniskill.train import TrainConfig

    return TrainConfig.from_profile(profile, task=task, method=method).epochs


def _train_stage(runs: Path, task: str, method: str, seed: int, profile: str,
                 metrics: dict[tuple[str, str], list[dict]]) -> Stage:
    """`metrics`: `runs.task_metrics` of the task (this run's epochs, and other seeds' for the speed)."""
    run = run_dir(runs, task, method, seed)
    total = _epochs_planned(run, task, method, profile)
    epochs = metrics.get((method, run.name), [])
    stage = Stage(f"train {method} seed{seed}", len(epochs), total, "epochs")
    if epochs:
        best = min(e["val_l1"] for e in epochs)
        stage.detail = f"val L1 {epochs[-1]['val_l1']:.4f} (best {best:.4f})"
    seconds = [e["seconds"] for e in epochs] or [  # else other seeds' epochs of the method
        e["seconds"] for (m, _), other in metrics.items() if m == method for e in other]
    if seconds:
        stage.hours_left = (total - len(epochs)) * statistics.median(seconds) / 3600
    return stage


def _key(method: str, seed: int, distractor: str, loc: str, shift: float) -> tuple:
    return method, seed, distractor, loc, round(shift, 2)


def _cells_stage(name: str, planned: list[Cell], current: set[tuple]) -> Stage:
    done = sum(1 for c in planned if _key(c.method, c.seed, c.distractor, c.loc, c.shift) in current)
    return Stage(name, done, len(planned), "cells")


def reproduction_status(task: str, demos: Path, runs: Path, results: Path, seeds: list[int],
                        profile: str = "cpu") -> list[Stage]:
    """Every stage of `make reproduce TASK=task SEEDS=seeds`, in its order."""
    metrics = task_metrics(runs, task)
    checkpoints = {(m, s): checkpoint_path(run_dir(runs, task, m, s)) for m in (*METHOD_ORDER, "r3m") for s in seeds}
    cells = load_cells(results, task) if (Path(results) / task / "cells").is_dir() else []
    current, _ = current_cells(cells, {k: p for k, p in checkpoints.items() if p.exists()})
    done = {_key(c["method"], c["seed"], c["distractor"], c["loc"], c["shift"]) for c in current}
    stages = [_collect_stage(task, demos, profile)]
    for seed in seeds:
        stages += [_train_stage(runs, task, m, seed, profile, metrics) for m in METHOD_ORDER]
        gated = [(m, seed) for m in METHOD_ORDER]
        stages.append(_cells_stage(f"eval none seed{seed}", grid_cells(task, gated, "none", "none", [0.0]), done))
        passed, lines = quality_gate(current, task, [seed])
        gate = Stage(f"gate seed{seed}", int(passed), 1, "", "; ".join(lines))
        stages.append(gate)
        stages.append(_train_stage(runs, task, "r3m", seed, profile, metrics))
        every = [*gated, ("r3m", seed)]
        stages.append(_cells_stage(f"eval none r3m seed{seed}", grid_cells(task, [("r3m", seed)], "none", "none", [0.0]),
                                   done))
        grid = [c for c in grid_cells(task, every, "all", "all", [0.0]) if c.distractor != "none"]
        stages.append(_cells_stage(f"eval grid seed{seed}", grid, done))
        sweep = [c for c in grid_cells(task, every, "none", "none", SHIFT_SWEEP) if abs(c.shift) > 1e-9]
        stages.append(_cells_stage(f"eval shift sweep seed{seed}", sweep, done))
    return stages


def status_lines(stages: list[Stage]) -> list[str]:
    """Plain-text rows (the CLI prints them as a table) and a total of the hours known to be left."""
    rows, next_marked = [], False
    for s in stages:
        state = "done" if s.finished else ("" if next_marked else "next")
        next_marked |= not s.finished
        left = "" if s.finished or s.hours_left is None else f"~{s.hours_left:.1f} h left"
        amount = f"{s.done}/{s.total} {s.unit}".strip() if s.unit else ("passed" if s.finished else "not met")
        rows.append(f"{state:<4}  {s.name:<24} {amount:<16} {left:<14} {s.detail}".rstrip())
    known = sum(s.hours_left for s in stages if not s.finished and s.hours_left is not None)
    unknown = [s.name for s in stages if not s.finished and s.hours_left is None and s.unit != "cells" and s.unit]
    tail = f"known hours left: {known:.1f}"
    if unknown:
        tail += f" (not yet measurable: {', '.join(unknown)})"
    return rows + [tail]
