"""Running the protocol: one handler per stage kind, and the job loop within a budget.

Every stage resumes (training from its checkpoints, evaluation cell by cell), so a kill loses
minutes. A training stage that does not fit a job's budget runs in pieces, one per job: its run is
carried from job to job in `results/<task>/resume/carry/` (`carry.py`). A SIGTERM (a scheduler's
wall-time notice) stops a stage that can stop as the budget's end does (`deadline.py`); the stage
log records each stage's wall-clock time with the host's CPU and precision (`stage_log.py`).
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch

from rcp_maniskill.atomic import atomic_write_json, atomic_write_text
from rcp_maniskill.checkpoints import export_weights, read_checkpoint, read_metrics, run_config
from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS, SPAWNED_KINDS
from rcp_maniskill.config.collect import CollectConfig
from rcp_maniskill.config.eval import EvalConfig
from rcp_maniskill.deadline import Deadline, sigterm_stops
from rcp_maniskill.demos.collect import collect
from rcp_maniskill.evaluate import run_grid
from rcp_maniskill.explain import explain_figure
from rcp_maniskill.layout import cells_dir, metrics_path
from rcp_maniskill.policies import EXPERT, expert_file
from rcp_maniskill.protocol.benchmark import write_all_reports
from rcp_maniskill.protocol.carry import check_carry, drop_carry, restore_carry, save_carry
from rcp_maniskill.protocol.currency import (explain_paths, explain_record, explain_record_path, gate_check, is_done,
                                             progress, stage_cells, stage_run)
from rcp_maniskill.protocol.decompose import run_decompose_stage
from rcp_maniskill.protocol.estimate import remaining_estimate
from rcp_maniskill.protocol.floor_stage import run_floor_stage
from rcp_maniskill.protocol.stage_log import append_stage_log, epoch_speed
from rcp_maniskill.protocol.stages import Protocol, Stage, final_part, profile_plan, profile_restarts, recipe
from rcp_maniskill.provenance import git_commit
from rcp_maniskill.system import cpu_summary
from rcp_maniskill.training.loop import train
from rcp_maniskill.training.workspace import TrainingPaused

#: A training stage that does not fit what is left of the budget trains there as a piece (carried to
#: the next job) only with this share of the budget left: a shorter piece would commit a checkpoint
#: of a few 10 MB for little training.
PIECE_MIN_SHARE = 0.25
#: A grid or shift stage that does not fit what is left of the budget runs there as a piece with at
#: least this many minutes left: its cells are kept one by one, so a piece costs nothing to carry.
EVAL_PIECE_MIN = 3.0


class GateNotMet(RuntimeError):
    """A gated row (the cpu profile: RcP, SSM) below the quality bar: the grid is not worth running on these policies."""


class StagePaused(RuntimeError):
    """A stage stopped at its job's deadline, the rest left for the next job (`facts`: for the stage log)."""

    def __init__(self, message: str, facts: dict):
        super().__init__(message)
        self.facts = facts


# ---- one handler per stage kind: each runs its stage to its end (or its deadline), returns facts for the log
def _collect(stage: Stage, proto: Protocol, deadline: float | Deadline | None) -> dict:
    cfg = CollectConfig.from_profile(proto.profile, task=proto.task, seed=0)
    meta = collect(cfg, proto.demo_dir, workers=proto.workers)
    return dict(demos=len(meta["episodes"]))


def _training_config(stage: Stage, proto: Protocol, run: Path, before: dict):
    """The stage's `TrainConfig`, started from what it builds on (the cycle before a warm restart, the
    shipped encoder of an RcP policy); a run folder that holds another start is refused, one line."""
    cfg = recipe(proto.profile, proto.task, stage.method, stage.seed, stage.part)
    if stage.restart:  # from the cycle before it, as shipped (the same start on every machine)
        start = proto.cycle_weights(stage.method, stage.seed, stage.restart)
        if not start.exists():
            prev = Stage("train", stage.method, stage.seed,
                         f"restart{stage.restart - 1}" if stage.restart > 1 else ("policy" if cfg.rcp_stage == "policy" else None))
            raise FileNotFoundError(f"{start} does not exist: the stage '{prev.name}' must run first")
        loaded = (before.get("init_source") or {}).get("digest") if before else None
        if loaded and loaded != read_checkpoint(start)["digest"]:
            raise ValueError(f"{run} holds a restart from other weights than {start}: move it away "
                             f"(or delete it) and rerun")
        cfg = dataclasses.replace(cfg, init_from=str(start))
    if cfg.rcp_stage == "policy":  # on the shipped encoder (it outlives the machine that trained it)
        enc = proto.encoder_weights(stage.seed, stage.method)
        if not enc.exists():
            raise FileNotFoundError(f"{enc} does not exist: the stage 'train {stage.method} encoder seed{stage.seed}' "
                                    f"must run first")
        cfg = dataclasses.replace(cfg, encoder_from=str(enc))
        if before and (before.get("encoder") or {}).get("digest") != read_checkpoint(enc)["digest"]:
            raise ValueError(f"{run} holds a policy trained on another encoder than {enc}: move it away "
                             f"(or delete it) and rerun")
    return cfg.validate()


def drop_cycles(proto: Protocol, method: str, seed: int) -> None:
    """A row's shipped weights are exported: the cycle files its restarts started from are done."""
    for cycle in range(1, profile_restarts(proto.profile).get(method, 0) + 1):
        proto.cycle_weights(method, seed, cycle).unlink(missing_ok=True)


def _train(stage: Stage, proto: Protocol, deadline: float | Deadline | None) -> dict:
    if not (proto.demo_dir / "trajectory.json").exists():
        raise FileNotFoundError(f"{proto.demo_dir} holds no demos: the collect stage must run first")
    run = stage_run(stage, proto)
    restore_carry(proto.carry(stage), run, proto.log)  # (checked like the run folder it becomes, below)
    want = [CollectConfig.from_profile(proto.profile, task=proto.task, seed=0).to_dict()]
    before = run_config(run)
    if before and before.get("collect_configs") != want:
        raise ValueError(f"{run} holds a run trained on another collection than the profile's {want[0]}: "
                         f"move it away (or delete it) and rerun")
    cfg = _training_config(stage, proto, run, before)
    try:
        metrics = train(cfg, proto.demo_dir, run, log=proto.log, deadline=deadline)
    except TrainingPaused as p:
        carried = save_carry(run, proto.carry(stage), stage.name, p.epochs_done, p.epochs)
        raise StagePaused(f"{stage.name} paused after {p.epochs_done:.2f} of {p.epochs} epochs: its run is "
                          f"carried in {proto.carry(stage)}, the next job continues it",
                          dict(amp=run_config(run).get("train_config", {}).get("amp"), num_traj=want[0]["num_traj"],
                               epochs_done=carried["epochs_done"], epochs_planned=p.epochs,
                               torch_threads=torch.get_num_threads(),
                               **epoch_speed(read_metrics(metrics_path(run))))) from None
    header = export_weights(run, proto.stage_weights(stage))
    drop_carry(proto.carry(stage))
    if stage.part == final_part(proto.profile, stage.method):
        drop_cycles(proto, stage.method, stage.seed)
    epochs = read_metrics(metrics_path(run))
    # the epochs' own time, also when they ran before this stage (a resumed or separate `rcp train`)
    return dict(amp=run_config(run).get("train_config", {}).get("amp"), epochs=header["epochs"],
                num_traj=want[0]["num_traj"], validation=header["validation"], val_l1=metrics.get("val_l1"),
                train_seconds=round(sum(e["seconds"] for e in epochs), 1), torch_threads=torch.get_num_threads(),
                samples_per_s=epochs[-1].get("samples_per_s") if epochs else None, **epoch_speed(epochs))


def _evaluate(stage: Stage, proto: Protocol, deadline: float | Deadline | None) -> dict:
    cfg = EvalConfig.from_profile(proto.profile)
    cells = stage_cells(stage, proto)
    weights = {(c.method, c.seed): expert_file() if c.method == EXPERT else proto.weights(c.method, c.seed) for c in cells}
    grid = run_grid(cells, weights, cfg, proto.results, workers=proto.workers, deadline=deadline)
    facts = dict(cells=grid.ran, episodes=cfg.episodes, workers=proto.workers)  # (this job's)
    if len(grid.records) < len(cells):
        raise StagePaused(f"{stage.name} stopped at the budget's end with {len(cells) - len(grid.records)} of its "
                          f"{len(cells)} cells left: the next job runs them", facts)
    return facts


def _gate(stage: Stage, proto: Protocol, deadline: float | Deadline | None) -> dict:
    passed, lines = gate_check(proto, stage.seed)
    for line in lines:
        proto.log(line)
    if not passed:
        raise GateNotMet(f"{proto.task} seed{stage.seed}: the quality gate is not met ({'; '.join(lines)}): "
                         f"the grid is not worth running on these policies")
    return {}


def _explain(stage: Stage, proto: Protocol, deadline: float | Deadline | None) -> dict:
    rcp, ssm = proto.weights("rcp", stage.seed), proto.weights("ssm", stage.seed)
    for kind, path in zip(SPAWNED_KINDS, explain_paths(proto)):
        explain_figure(proto.task, rcp, ssm if ssm.exists() else None, kind, list(DISTRACTOR_LOCATIONS), path)
    atomic_write_json(explain_record_path(proto), explain_record(proto, stage.seed))
    return {}


def _decompose(stage: Stage, proto: Protocol, deadline: float | Deadline | None) -> dict:
    cfg = EvalConfig.from_profile(proto.profile)
    ran, left = run_decompose_stage(proto.task, proto.weights("rcp", stage.seed), proto.results, cfg,
                                    proto.workers, deadline, proto.log)
    facts = dict(cells=ran, episodes=cfg.episodes, workers=proto.workers)
    if left:
        raise StagePaused(f"{stage.name} stopped at the budget's end with {left} cells left: the next job runs them",
                          facts)
    return facts


def _floor(stage: Stage, proto: Protocol, deadline: float | Deadline | None) -> dict:
    facts, left = run_floor_stage(stage, proto, EvalConfig.from_profile(proto.profile), deadline)
    if left:
        raise StagePaused(f"{stage.name} stopped at the budget's end with {left} cells left: the next job runs them",
                          facts)
    return facts


def _report(stage: Stage, proto: Protocol, deadline: float | Deadline | None) -> dict:
    write_all_reports(proto.results, proto.runs if Path(proto.runs).is_dir() else None)
    return {}


HANDLERS: dict[str, Callable[[Stage, Protocol, float | Deadline | None], dict]] = {
    "collect": _collect, "train": _train, "eval_none": _evaluate, "grid": _evaluate, "shift": _evaluate,
    "reference": _evaluate,
    "gate": _gate, "explain": _explain, "decompose": _decompose, "floor": _floor, "report": _report}


def run_stage(stage: Stage, proto: Protocol, deadline: float | Deadline | None = None) -> dict:
    """Run one stage to its end (each resumes after a kill); returns facts for the stage log. A
    stoppable stage (`StageKind.piece`) given a `deadline` (`time.time()`, or a `Deadline` a SIGTERM
    brings forward) may stop there and raise `StagePaused`: a training with its run carried to
    `proto.carry(stage)`, an evaluation with the cells left for the next job."""
    return HANDLERS[stage.kind](stage, proto, deadline)


# ---- the job ----------------------------------------------------------------------------------------- #
@dataclass
class Outcome:
    ran: list[str]
    skipped: list[str]  # (their product was there when the job reached them)
    left: list[str]
    stopped_because: str = ""
    passed: list[str] = field(default_factory=list)  # gates checked and met (a gate is never "run")
    #: ("done before" | "ran" | "passed", stage name) in the job's order (what the summary prints)
    events: list[tuple[str, str]] = field(default_factory=list)

    def add(self, verb: str, name: str) -> None:
        {"done before": self.skipped, "ran": self.ran, "passed": self.passed}[verb].append(name)
        self.events.append((verb, name))


def check_stage_name(flag: str, name: str | None, seeds: list[int], profile: str = "cpu") -> None:
    """A stage name given to `flag` (`--until`, `--only`) is one of the plan's, or a one-line error."""
    names = [s.name for s in profile_plan(seeds, profile)]
    if name is not None and name not in names:
        raise ValueError(f"{flag} {name!r} is not a stage of this plan (e.g. {names[1]!r}, 'gate seed{seeds[0]}'; "
                         f"`rcp status` lists them)")


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _piece_fits(stage: Stage, left_min: float, budget_min: float) -> bool:
    """Whether a stage that does not fit the budget runs there as a piece (`StageKind.piece`)."""
    piece = stage.spec.piece
    return (piece == "carried" and left_min >= PIECE_MIN_SHARE * budget_min
            or piece == "cells" and left_min >= EVAL_PIECE_MIN)


def reproduce(proto: Protocol, budget_min: float | None = None, until: str | None = None,
              only: list[str] | None = None) -> Outcome:
    """Run the next stages that fit the budget (all if None) up to stage `until` (by name; None: to
    the end), or only the stages named in `only`; the report is written on every stop.

    A stage starts only if its estimate (`estimate.py`) fits in what is left of the budget; the
    first that does not ends the job cleanly, except a stage that runs in pieces (`_piece_fits`):
    a training trains to the budget's end and its run is carried to the next job, a grid or shift
    sweep runs its cells up to the budget's end. A stoppable stage that started inside its
    estimate and runs over stops at the budget's end the same way, so no job overruns its budget
    by more than a step or a cell. Raises `GateNotMet` (after writing the report) when a seed's
    policies miss the quality bar.
    """
    for flag, names in (("--until", [until]), ("--only", only or [])):
        for name in names:
            check_stage_name(flag, name, proto.seeds, proto.profile)
    fold_heartbeat(proto)
    host = cpu_summary()
    stages = proto.stages()
    if until is not None:
        stages = stages[:[s.name for s in stages].index(until) + 1]
    if only:
        stages = [s for s in stages if s.name in only]
    others = proto.other_tasks_log()
    t_start = time.time()
    deadline = None if budget_min is None else t_start + budget_min * 60.0
    out = Outcome([], [], [])

    def stop(i: int, because: str) -> None:
        out.stopped_because = because
        out.left = [s.name for s in stages[i:] if s.kind != "report" and not is_done(s, proto, stages)]

    try:
        for i, stage in enumerate(stages):
            if stage.kind == "report":
                continue  # written on every stop, below
            prog = progress(stage, proto, stages)
            if prog[0] >= prog[1]:
                out.add("passed" if stage.is_check else "done before", stage.name)
                continue
            est, basis = remaining_estimate(stage, proto, stages, proto.task_log(), host, prog, others)
            used = (time.time() - t_start) / 60.0
            if budget_min is not None and used + est > budget_min:
                left_min = budget_min - used
                if not _piece_fits(stage, left_min, budget_min):
                    stop(i, f"{stage.name} needs ~{est:.0f} min ({basis}) and {left_min:.0f} of the "
                            f"{budget_min:g} min budget are left")
                    break
                then = ("its run is carried to the next job" if stage.spec.piece == "carried" else
                        "the next job runs the cells left")
                proto.log(f"{stage.name} needs ~{est:.0f} min ({basis}) and {left_min:.0f} of the {budget_min:g} min "
                          f"budget are left: it runs to the budget's end, then {then}")
            else:
                proto.log(f"stage {stage.name} (~{est:.0f} min, {basis})")
            if stage.kind == "train" and proto.carry(stage).exists():
                check_carry(proto.carry(stage))  # a changed carried file: refused before the log records a start
            record = dict(stage=stage.name, key=stage.key, task=proto.task, profile=proto.profile, host=host,
                          git=git_commit(), workers=proto.workers, started=_now())
            t0 = time.time()
            # (a stoppable stage also stops at a scheduler's SIGTERM, and at the budget's end even when
            # planned to fit: the estimate is a median; the others run to their end, and the job stops after them)
            job_end = Deadline(deadline)
            try:
                with Heartbeat(proto.heartbeat, record), sigterm_stops(job_end):
                    facts = run_stage(stage, proto, job_end if stage.spec.stoppable else deadline)
            except StagePaused as p:
                signalled = dict(signal=job_end.signalled) if job_end.signalled else {}
                append_stage_log(proto.stage_log, dict(record, **p.facts, **signalled,
                                                       seconds=round(time.time() - t0, 1), exit="paused"))
                stop(i, f"{job_end.signalled}: {p}" if job_end.signalled else str(p))
                break
            except GateNotMet:
                append_stage_log(proto.stage_log, dict(record, seconds=round(time.time() - t0, 1), exit="gate not met"))
                raise
            except Exception as e:  # the time spent counts; the error goes on to the caller
                append_stage_log(proto.stage_log, dict(record, seconds=round(time.time() - t0, 1),
                                                       exit=f"failed ({type(e).__name__})"))
                raise
            append_stage_log(proto.stage_log, dict(record, **facts, seconds=round(time.time() - t0, 1), exit="ok",
                                                   finished=_now()))
            out.add("ran", stage.name)
            if job_end.signalled:  # (it came as the stage ended: the job stops all the same)
                stop(i + 1, f"{job_end.signalled} as {stage.name} ended")
                break
    finally:
        if cells_dir(proto.results, proto.task).exists():
            run_stage(Stage("report"), proto)
    return out


# ---- the heartbeat: a killed stage's time still reaches the log ----------------------------------------- #
def fold_heartbeat(proto: Protocol) -> None:
    """A heartbeat left by a stage that was killed becomes an `"exit": "killed"` line of the log."""
    beat = proto.heartbeat
    if beat.exists():
        try:
            append_stage_log(proto.stage_log, dict(json.loads(beat.read_text()), exit="killed"))
        except ValueError:
            pass
        beat.unlink(missing_ok=True)


class Heartbeat:
    """While a stage runs, its elapsed time is rewritten every `every_s` seconds (a SIGKILL cannot be
    trapped; the next start folds what was left into the log)."""

    def __init__(self, path: Path, record: dict, every_s: float = 30.0):
        self.path, self.record, self.every_s = Path(path), record, every_s
        self.t0 = time.time()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, daemon=True)

    def _write(self) -> None:
        atomic_write_text(self.path, json.dumps(dict(self.record, seconds=round(time.time() - self.t0, 1))))

    def _beat(self) -> None:
        while not self._stop.wait(self.every_s):
            self._write()

    def __enter__(self) -> "Heartbeat":
        self._write()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.path.unlink(missing_ok=True)
