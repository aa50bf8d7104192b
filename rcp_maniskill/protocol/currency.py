"""What makes a stage's product current: the stage is done (skipped) exactly when it is.

Shipped weights count when trained with the profile's recipe and collection as they are now (a
changed profile retrains); cells when run with the shipped file they name. Resume state (warm-restart
cycles, carried runs under `results/<task>/resume/`) never decides that a stage is done: once a
method's shipped weights are current, every earlier part of its training counts as done, and its
cycle files are deleted.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Callable

from rcp_maniskill.cell_files import (cell_scenes, current_cells, load_cells, placement_of, ran_with, recorded_placement,
                                      recorded_sha)
from rcp_maniskill.checkpoints import file_sha, read_checkpoint, read_metrics
from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS, REPORTED_SCENES, SPAWNED_KINDS, VALIDATION_SCENES
from rcp_maniskill.config.collect import CollectConfig
from rcp_maniskill.config.train import recipe_keys, upgrade_train_config
from rcp_maniskill.config.variants import method_of
from rcp_maniskill.evaluate import SHIFT_SWEEP, grid_cells
from rcp_maniskill.policies import EXPERT, expert_sha
from rcp_maniskill.gate import quality_gate
from rcp_maniskill.layout import cells_dir, encoder_run, metrics_path, restart_run, run_dir, task_results
from rcp_maniskill.protocol.carry import read_manifest
from rcp_maniskill.protocol.floor_stage import floor_current, floor_progress
from rcp_maniskill.protocol.stages import Protocol, Stage, final_part, profile_gated, recipe


def _read(path: Path) -> dict:
    """`read_checkpoint`, once per version of the file: a status or a job's loop asks about the same
    shipped files for every stage (~100 times for a task's protocol), and each read hashes the file."""
    st = Path(path).stat()
    return _read_version(str(path), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=64)
def _read_version(path: str, mtime_ns: int, size: int) -> dict:
    return read_checkpoint(Path(path))


def weights_current(path: Path, proto: Protocol, stage: str | None = "final", row: str | None = None) -> bool:
    """Weights exist and were trained with the profile's recipe as it is now (a changed profile
    retrains) on its collection, an RcP policy on the encoder file that is current now (or on the
    checkpoint it was exported from), a warm restart from the cycle file before it where that file is
    still there (it is deleted once the method's training is done); a damaged file raises, one line.
    `stage`: the training part the file is the product of (`Stage.part`; final: the row's last);
    `row`: the row whose file it is (None: the one it records). A file counts for a row when it was
    trained with that row's recipe: one that records another variant never does, one from before
    files recorded variants does when its recipe is the row's (a recipe renamed, e.g. RcP with
    mask supervision when it became the `rcp_mask` variant, keeps its weights)."""
    if not Path(path).exists():
        return False
    shipped = _read(path)
    got = upgrade_train_config(shipped["train_config"])
    recorded_row = got.get("variant")
    row = row or recorded_row or got["method"]
    if row not in proto.rows() or recorded_row not in (None, row) or method_of(row) != got["method"]:
        return False  # (a row this profile does not train, or the file of another one)
    if stage == "final":
        stage = final_part(proto.profile, row)
    want = recipe(proto.profile, proto.task, row, got["seed"], stage)
    demos = CollectConfig.from_profile(proto.profile, task=proto.task, seed=0).to_dict()
    same_demos = shipped.get("collect_configs") in (None, [], [demos])  # recorded: one collection of the profile's
    if not (same_demos and all(got.get(k) == want.to_dict().get(k) for k in recipe_keys())):
        return False
    k = Stage("train", row, got["seed"], stage).restart
    before = proto.cycle_weights(row, got["seed"], k) if k else None
    recorded = (shipped.get("init_source") or {}).get("digest")
    if before is not None and before.exists() and recorded and recorded != _read(before)["digest"]:
        return False  # a restart from other weights than the cycle before it
    if want.rcp_stage == "policy":  # trained on the encoder shipped now, or on the checkpoint it came from
        enc = proto.encoder_weights(got["seed"], row)
        if not enc.exists():
            return False
        shipped_enc, recorded = _read(enc), (shipped.get("encoder") or {}).get("digest")
        same = (shipped_enc["digest"], (shipped_enc.get("source") or {}).get("digest"))
        return recorded is not None and recorded in same
    return True


def method_done(proto: Protocol, method: str, seed: int) -> bool:
    """A method's training is done: its shipped weights are current."""
    return weights_current(proto.weights(method, seed), proto, row=method)


def stage_weights_current(stage: Stage, proto: Protocol) -> bool:
    """A training stage's file is there and current, or (a part before the last) the method's
    shipped weights are: its own file is resume state, deleted once they are."""
    if stage.part != final_part(proto.profile, stage.method) and method_done(proto, stage.method, stage.seed):
        return True
    return weights_current(proto.stage_weights(stage), proto, stage.part, row=stage.method)


def stage_run(stage: Stage, proto: Protocol) -> Path:
    """The run folder a training stage trains (RcP's encoder: `<run>/encoder`; a warm restart
    `<run>/restart<k>`)."""
    run = run_dir(proto.runs, proto.task, stage.method, stage.seed)
    if stage.restart:
        return restart_run(run, stage.restart)
    return encoder_run(run) if stage.part == "encoder" else run


def stage_cells(stage: Stage, proto: Protocol) -> list:
    """The cells a stage evaluates (empty for the other kinds)."""
    if stage.kind == "eval_none":  # the gate's input: the validation scenes
        return grid_cells(proto.task, [(stage.method, stage.seed)], "none", "none", [0.0], VALIDATION_SCENES)
    if stage.kind == "reference":
        return grid_cells(proto.task, [(EXPERT, 0)], "all", "all", [0.0], REPORTED_SCENES)
    runs = list(proto.methods_of(stage.seed)) if stage.seed is not None else []
    if stage.kind == "grid":  # the table: the reported scenes, with their own no-distractor row
        return grid_cells(proto.task, runs, "all", "all", [0.0], REPORTED_SCENES)
    if stage.kind == "shift":
        return [c for c in grid_cells(proto.task, runs, "none", "none", SHIFT_SWEEP, REPORTED_SCENES)
                if abs(c.shift) > 1e-9]
    return []


def current_cell_count(cells: list, proto: Protocol) -> int:
    """How many of `cells` were run with the shipped weights they name, of the recipe as it is now."""
    shas: dict = {}
    done = 0
    for c in cells:
        path = c.path(proto.results)
        if recorded_placement(path) != placement_of(c.task, c.distractor, c.loc):
            continue
        if c.method == EXPERT:
            done += ran_with(recorded_sha(path), expert_sha())
            continue
        w = proto.weights(c.method, c.seed)
        if w not in shas:  # cells count only for weights of the recipe as it is now (else they retrain)
            shas[w] = file_sha(w) if weights_current(w, proto, row=c.method) else None
        sha = shas[w]
        if sha is None:
            continue
        done += ran_with(recorded_sha(path), sha)
    return done


def _gate_cells(proto: Protocol, seed: int) -> list[dict]:
    """A seed's cells that were run with the shipped weights they name."""
    cells = load_cells(proto.results, proto.task) if cells_dir(proto.results, proto.task).is_dir() else []
    weights = {k: p for k, p in proto.methods_of(seed).items() if p.exists()}
    return current_cells([c for c in cells if c["seed"] == seed and cell_scenes(c) == VALIDATION_SCENES], weights)[0]


def gate_check(proto: Protocol, seed: int) -> tuple[bool, list[str]]:
    """(passed, one line per method) of a seed's quality gate on its current no-distractor cells."""
    return quality_gate(_gate_cells(proto, seed), proto.task, [seed], profile_gated(proto.profile))


def gate_verdict(proto: Protocol, seed: int) -> str:
    """"passed", "not met" (every gated row's no-distractor cell is there, one misses the bar) or
    "not run" (one is not there yet)."""
    cells = _gate_cells(proto, seed)
    have = {c["method"] for c in cells if c["distractor"] == "none" and abs(c["shift"]) < 1e-9}
    gated = profile_gated(proto.profile)
    if not set(gated) <= have:
        return "not run"
    return "passed" if quality_gate(cells, proto.task, [seed], gated)[0] else "not met"


def explain_paths(proto: Protocol) -> list[Path]:
    return [task_results(proto.results, proto.task) / f"explain_{k}.png" for k in SPAWNED_KINDS]


def explain_record_path(proto: Protocol) -> Path:
    """`results/<task>/explain.json`: what the explain figures show (so a moved distractor or new
    weights redraw them)."""
    return task_results(proto.results, proto.task) / "explain.json"


def explain_record(proto: Protocol, seed: int) -> dict:
    """The weights and the placements the explain figures of run seed `seed` are drawn with."""
    weights = {m: proto.weights(m, seed) for m in ("rcp", "ssm")}
    return dict(seed=seed, weights={m: file_sha(p) if p.exists() else None for m, p in weights.items()},
                placements={k: {loc: placement_of(proto.task, k, loc) for loc in DISTRACTOR_LOCATIONS}
                            for k in SPAWNED_KINDS})


def trained_share(stage: Stage, proto: Protocol, epochs: int) -> float:
    """The share of a training stage's `epochs` done: in its run folder here, or carried."""
    carried = read_manifest(proto.carry(stage)) or {}
    here = len(read_metrics(metrics_path(stage_run(stage, proto))))
    return min(1.0, max(carried.get("epochs_done", 0.0), here) / max(epochs, 1))


# ---- progress: (done, total, unit) of each stage kind, read off its products ------------------------ #
def _collect_progress(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> tuple[int, int, str]:
    want = CollectConfig.from_profile(proto.profile, task=proto.task, seed=0)
    total = want.num_traj
    meta = proto.demo_dir / "trajectory.json"
    if meta.exists():
        if json.loads(meta.read_text()).get("rcp", {}).get("config") == want.to_dict():
            return total, total, "demos"
        return 0, total, f"demos ({proto.demo_dir} holds another collection: delete it)"
    # (the stages this run covers: demos are needed only while one of its trainings is not done)
    trains = [s for s in all_stages if s.kind == "train"]
    floors = [s for s in all_stages if s.kind == "floor"]
    if (trains or floors) and all(stage_weights_current(s, proto) for s in trains) \
            and all(floor_current(proto, s.seed) for s in floors):
        return total, total, "demos (not needed: every training stage is done)"
    return len(list((proto.demo_dir / "parts").glob("traj_*.h5"))), total, "demos"


def _train_progress(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> tuple[int, int, str]:
    if stage_weights_current(stage, proto):
        return 1, 1, "shipped weights"
    carried = read_manifest(proto.carry(stage))
    run = stage_run(stage, proto)
    epochs = read_metrics(metrics_path(run))
    if carried and carried["epochs_done"] >= len(epochs):  # (else this machine's run went on from it)
        return 0, 1, f"shipped weights ({carried['epochs_done']:g}/{carried['epochs']} epochs carried)"
    return 0, 1, f"shipped weights ({len(epochs)} epoch{'s' * (len(epochs) > 1)} in {run})" if epochs else "shipped weights"


def _cells_progress(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> tuple[int, int, str]:
    cells = stage_cells(stage, proto)
    return current_cell_count(cells, proto), len(cells), "cells"


def _gate_progress(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> tuple[int, int, str]:
    return int(gate_check(proto, stage.seed)[0]), 1, ""


def _explain_progress(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> tuple[int, int, str]:
    paths, record = explain_paths(proto), explain_record_path(proto)
    drawn = json.loads(record.read_text()) if record.exists() else None
    if drawn != explain_record(proto, drawn["seed"] if drawn else proto.seeds[0]):
        return 0, len(paths), "figures (none yet of these weights at this layout)"
    return sum(p.exists() for p in paths), len(paths), "figures"


def _floor_progress(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> tuple[int, int, str]:
    return floor_progress(stage, proto)


def _decompose_progress(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> tuple[int, int, str]:
    from rcp_maniskill.config.eval import EvalConfig
    from rcp_maniskill.protocol.decompose import decompose_jobs

    weights = proto.weights("rcp", stage.seed)
    if not weights.exists():
        return 0, 1, "cells (no RcP weights yet)"
    cfg = EvalConfig.from_profile(proto.profile)
    jobs, total = decompose_jobs(proto.task, weights, proto.results, cfg.episodes, cfg.max_steps)
    return total - len(jobs), total, "cells"


def _report_progress(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> tuple[int, int, str]:
    return int((task_results(proto.results, proto.task) / "table.md").exists()), 1, "tables"


PROGRESS: dict[str, Callable[[Stage, Protocol, list[Stage]], tuple[int, int, str]]] = {
    "collect": _collect_progress, "train": _train_progress, "eval_none": _cells_progress, "gate": _gate_progress,
    "grid": _cells_progress, "shift": _cells_progress, "reference": _cells_progress, "explain": _explain_progress, "decompose": _decompose_progress, "floor": _floor_progress,
    "report": _report_progress}


def progress(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> tuple[int, int, str]:
    """(done, total, unit) of a stage, read off its products (`all_stages`: the stages this call
    covers, which decide whether the demos are still needed)."""
    return PROGRESS[stage.kind](stage, proto, all_stages)


def is_done(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> bool:
    done, total, _ = progress(stage, proto, all_stages)
    return done >= total
