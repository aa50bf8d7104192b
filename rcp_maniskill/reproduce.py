"""`rcp reproduce`: the protocol of one task as one list of job-sized stages, run within a budget.

    collect                                   demos (re-collected only while a training stage needs them)
    per training seed k:
      train ssm, eval none ssm                shipped weights, the no-distractor cell
      train rcp, eval none rcp                (a profile with `encoder_epochs`: train rcp encoder,
                                              then train rcp policy on the frozen encoder)
                                              (a profile with `restarts`: then train <m> restart1 ...,
                                              each a warm restart from the weights before it)
      gate                                    RcP and SSM >= 80 % without distractors, else stop
      train r3m, eval none r3m
      grid                                    3 kinds x 4 locations x 3 methods
      shift                                   the pixel-shift sweep
    explain, report

Each stage's product is a file under `results/` (committed) or `demos/` (not): a stage whose
product is already there and current — shipped weights of the profile's recipe and collection as
they are now, cells of those weights — is skipped, so a fresh clone carries on where the last job
stopped. Every stage resumes (training from its checkpoints, evaluation cell by cell), so a kill
loses minutes. A training stage that does not fit a job's budget runs in pieces, one per job: its
run is carried from job to job in `results/<task>/carry/` (`carry.py`). `rcp status` reads the
same list. The stage log `results/<task>/stages.jsonl` records each stage's wall-clock time with
the host's CPU (AMX / AVX512-BF16 or not) and precision; it is what the budget is planned from.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import statistics
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from rcp_maniskill.atomic import atomic_write_text
from rcp_maniskill.deadline import Deadline, sigterm_stops

#: The protocol's time goal of each stage on a 2-core host without AMX (minutes): the budget plan
#: until the stage log has measured the stage on a host of the same kind.
#: RcP's 60 are split 20 + 40 where its encoder trains as a stage of its own.
GOAL_MIN = {"collect": 20.0, "train ssm": 25.0, "train r3m": 25.0, "train rcp": 60.0, "train rcp encoder": 20.0,
            "train rcp policy": 40.0, "train rcp restart": 20.0, "train ssm restart": 10.0,
            "train r3m restart": 10.0, "eval none": 4.0,
            "gate": 0.0, "grid": 60.0, "shift": 45.0, "explain": 3.0, "report": 0.5}
#: An evaluation stage not yet measured is planned from the measured no-distractor cells: one of
#: its cells costs this many of those (a distractor robot renders a step in ~1.8x the time, and
#: episodes that fail run to `max_steps`, ~2x the steps of those that reach), `workers` at a time.
EVAL_CELL_COST = {"grid": 2.5, "shift": 1.5}
#: A training stage that does not fit what is left of the budget trains there as a piece (carried to
#: the next job) only with this share of the budget left: a shorter piece would commit a checkpoint
#: of a few 10 MB for little training.
PIECE_MIN_SHARE = 0.25
#: A grid or shift stage that does not fit what is left of the budget runs there as a piece with at
#: least this many minutes left: its cells are kept one by one, so a piece costs nothing to carry.
EVAL_PIECE_MIN = 3.0
EXPLAIN_LOC = "back_left"


class GateNotMet(RuntimeError):
    """RcP or SSM below the quality bar: the grid is not worth running on these policies."""


@dataclass(frozen=True)
class Stage:
    kind: str  # collect | train | eval_none | gate | grid | shift | explain | report
    method: str | None = None
    seed: int | None = None
    part: str | None = None  # RcP's training in two stages: encoder | policy (None: one run); restart<k>

    @property
    def name(self) -> str:
        words = [self.kind.replace("_", " ")] + ([self.method] if self.method else []) + \
            ([self.part] if self.part else []) + \
            ([f"seed{self.seed}"] if self.seed is not None and self.kind != "explain" else [])
        return " ".join(words)

    @property
    def key(self) -> str:
        """What the stage log's times are pooled by (the seed does not change a stage's cost)."""
        if self.kind == "train":
            part = "restart" if self.restart else self.part
            return " ".join(["train", self.method] + ([part] if part else []))
        return self.kind.replace("_", " ")

    @property
    def is_check(self) -> bool:
        """A stage with no product of its own (the gate): checked each time a job reaches it, so it
        is "passed" or "not met", never "done before"."""
        return self.kind == "gate"

    @property
    def restart(self) -> int:
        """k of a warm-restart stage `restart<k>`, else 0."""
        return int(self.part[7:]) if self.part and self.part.startswith("restart") else 0


def plan(seeds: list[int], encoder_stage: bool = False, restarts: dict[str, int] | None = None) -> list[Stage]:
    """The protocol's stages in order (SSM first: its half of the gate is known soonest; the
    `explain` figures, of the first seed's weights, as soon as its seed is through);
    `encoder_stage`: RcP trains its encoder in a stage of its own, then the policy on it;
    `restarts`: per method, the warm restarts that follow its training, one stage each."""
    restarts = restarts or {}

    def trains(m: str, s: int) -> list[Stage]:
        first = [Stage("train", m, s, "encoder"), Stage("train", m, s, "policy")] if m == "rcp" and encoder_stage \
            else [Stage("train", m, s)]
        return first + [Stage("train", m, s, f"restart{k}") for k in range(1, restarts.get(m, 0) + 1)]

    stages = [Stage("collect")]
    for s in seeds:
        for m in ("ssm", "rcp"):
            stages += trains(m, s) + [Stage("eval_none", m, s)]
        stages += [Stage("gate", seed=s)] + trains("r3m", s) + [Stage("eval_none", "r3m", s),
                                                                 Stage("grid", seed=s), Stage("shift", seed=s)]
        if s == seeds[0]:
            stages.append(Stage("explain", seed=s))
    return stages + [Stage("report")]


def profile_plan(seeds: list[int], profile: str) -> list[Stage]:
    """`plan` of a profile's recipe: its encoder stage and each method's warm restarts."""
    return plan(seeds, uses_encoder_stage(profile), profile_restarts(profile))


@dataclass
class Protocol:
    """Where one task's reproduction reads and writes."""

    task: str
    seeds: list[int]
    profile: str = "cpu"
    demos: Path = Path("demos")
    runs: Path = Path("runs")
    results: Path = Path("results")
    workers: int = 2
    log: Callable[[str], None] = field(default=print, repr=False)

    @property
    def demo_dir(self) -> Path:
        return Path(self.demos) / self.task

    @property
    def stage_log(self) -> Path:
        return Path(self.results) / self.task / "stages.jsonl"

    def task_log(self) -> list[dict]:
        """This task's stage log, this profile's lines (what the plan's estimates are measured on)."""
        return [r for r in read_stage_log(self.stage_log) if r.get("profile") == self.profile]

    def other_tasks_log(self) -> list[dict]:
        """The stage logs of the other tasks under `results` (this profile's lines): a stage this task
        has not measured yet is planned from theirs before its goal (the same recipe, the same host)."""
        return [r for p in sorted(Path(self.results).glob("*/stages.jsonl")) if p != self.stage_log
                for r in read_stage_log(p) if r.get("profile") == self.profile]

    def projected_min(self, native_bf16: bool) -> tuple[float, dict]:
        """The whole protocol's minutes on this kind of host, and each stage's, as `rcp status` plans
        them: this task's log, then the other tasks' for the stages it has not run, then the goals."""
        return projected_protocol_min(self.task_log(), native_bf16, profile=self.profile, workers=self.workers,
                                      other_log=self.other_tasks_log())

    @property
    def heartbeat(self) -> Path:
        """The running stage's elapsed time (beside the runs, which outlive a work tree)."""
        return Path(self.runs) / ".stages" / f"{self.task}.running"

    def weights(self, method: str, seed: int) -> Path:
        from rcp_maniskill.layout import shipped_path

        return shipped_path(self.results, self.task, method, seed)

    def encoder_weights(self, seed: int) -> Path:
        from rcp_maniskill.layout import encoder_path

        return encoder_path(self.results, self.task, seed)

    @property
    def encoder_stage(self) -> bool:
        return uses_encoder_stage(self.profile)

    def stages(self) -> list[Stage]:
        return profile_plan(self.seeds, self.profile)

    def cycle_weights(self, method: str, seed: int, cycle: int) -> Path:
        from rcp_maniskill.layout import cycle_path

        return cycle_path(self.results, self.task, method, seed, cycle)

    def carry(self, stage: "Stage") -> Path:
        """Where a training stage's unfinished run waits for the next job (`carry.py`)."""
        from rcp_maniskill.layout import carry_dir

        return carry_dir(self.results, self.task, stage.name)

    def stage_weights(self, stage: "Stage") -> Path:
        """The file a training stage exports: the encoder's, a cycle's before the last restart, or
        the shipped weights."""
        if stage.part == "encoder":
            return self.encoder_weights(stage.seed)
        n = profile_restarts(self.profile)[stage.method]
        if stage.restart < n:  # (the run itself is cycle 1)
            return self.cycle_weights(stage.method, stage.seed, stage.restart + 1)
        return self.weights(stage.method, stage.seed)

    def methods_of(self, seed: int) -> dict[tuple[str, int], Path]:
        return {(m, seed): self.weights(m, seed) for m in ("rcp", "ssm", "r3m")}


# ---- products ------------------------------------------------------------------------------------ #
#: What makes two trainings the same recipe (the rest: paths, the device, the resolved precision).
#: (A run's `restarts` are not: each restart is a run of its own, compared as one.)
RECIPE_KEYS = ("profile", "epochs", "batch_size", "lr", "lr_schedule", "weight_decay", "image_size", "stop_at",
               "output_stride", "width", "queue_size", "cross_negatives", "ipa_mask_weight", "ipa_target", "warmup_epochs",
               "init", "val_fraction", "max_shift", "max_steps_per_epoch", "encoder_epochs", "rcp_stage", "policy_init")


def uses_encoder_stage(profile: str) -> bool:
    """Whether the profile trains RcP's encoder in a run (and a stage) of its own."""
    from rcp_maniskill.train import TrainConfig

    return TrainConfig.from_profile(profile, method="rcp").encoder_epochs > 0


@functools.lru_cache(maxsize=None)
def profile_restarts(profile: str) -> dict[str, int]:
    """Per method, the warm restarts of the profile's recipe (`TrainConfig.restarts`; read once: it is
    asked for every stage's file, in every status row)."""
    from rcp_maniskill.train import TrainConfig

    return {m: TrainConfig.from_profile(profile, method=m).restarts for m in ("ssm", "rcp", "r3m")}


def final_part(profile: str, method: str) -> str | None:
    """The part of a method's training whose weights are shipped: its last restart, or (None) its run."""
    n = profile_restarts(profile)[method]
    return f"restart{n}" if n else None


def recipe(profile: str, task: str, method: str, seed: int, stage: str | None = None):
    """The profile's `TrainConfig` of one training stage: for RcP, the joint run, or the encoder /
    policy stage (`stage`, default the policy) where the profile trains the encoder first; a warm
    restart (`stage` restart<k>) of the method's run (its `init_from` is set by the stage)."""
    from rcp_maniskill.train import TrainConfig, restart_config, stage_config

    cfg = TrainConfig.from_profile(profile, task=task, method=method, seed=seed)
    if method == "rcp":
        part = stage if stage in ("encoder", "policy") else "policy"
        cfg = stage_config(cfg, "joint" if cfg.encoder_epochs == 0 else part)
    # each stage is one run (the stages of the restarts follow it)
    return restart_config(cfg, None) if stage and stage.startswith("restart") else dataclasses.replace(cfg, restarts=0)


def weights_current(path: Path, proto: Protocol, stage: str | None = "final") -> bool:
    """Shipped weights exist and were trained with the profile's recipe as it is now (a changed
    profile retrains), an RcP policy on the encoder file that is current now (or on the checkpoint
    it was exported from), a warm restart from the cycle file before it (where the file records it);
    a damaged file raises, one line.
    `stage`: the training part the file is the product of (`Stage.part`; final: the method's last)."""
    from rcp_maniskill.checkpoints import read_checkpoint

    if not Path(path).exists():
        return False
    from rcp_maniskill.config import CollectConfig

    shipped = read_checkpoint(path)
    from rcp_maniskill.train import TrainConfig

    # a key the file predates had its default then (an RcP run then was one joint run)
    got = {**TrainConfig().to_dict(), "rcp_stage": "joint" if shipped["train_config"]["method"] == "rcp" else "all",
           **shipped["train_config"]}
    if stage == "final":
        stage = final_part(proto.profile, got["method"])
    want = recipe(proto.profile, proto.task, got["method"], got["seed"], stage)
    demos = CollectConfig.from_profile(proto.profile, task=proto.task, seed=0).to_dict()
    same_demos = shipped.get("collect_configs") in (None, [], [demos])  # recorded: one collection of the profile's
    if not (same_demos and all(got.get(k) == want.to_dict().get(k) for k in RECIPE_KEYS)):
        return False
    k = Stage("train", got["method"], got["seed"], stage).restart
    if k:  # started from the weights before it (a file trained by `rcp train --init-from` records the digest it loaded)
        before = proto.cycle_weights(got["method"], got["seed"], k)
        recorded = (shipped.get("init_source") or {}).get("digest")
        if not before.exists() or (recorded and recorded != read_checkpoint(before)["digest"]):
            return False
    if want.rcp_stage == "policy":  # trained on the encoder shipped now, or on the checkpoint it came from
        enc = proto.encoder_weights(got["seed"])
        if not enc.exists():
            return False
        shipped_enc, recorded = read_checkpoint(enc), (shipped.get("encoder") or {}).get("digest")
        same = (shipped_enc["digest"], (shipped_enc.get("source") or {}).get("digest"))
        return recorded is not None and recorded in same
    return True


def stage_cells(stage: Stage, proto: Protocol) -> list:
    """The cells a stage evaluates (empty for the other kinds)."""
    from rcp_maniskill.evaluate import SHIFT_SWEEP, grid_cells

    if stage.kind == "eval_none":
        return grid_cells(proto.task, [(stage.method, stage.seed)], "none", "none", [0.0])
    runs = list(proto.methods_of(stage.seed)) if stage.seed is not None else []
    if stage.kind == "grid":
        return [c for c in grid_cells(proto.task, runs, "all", "all", [0.0]) if c.distractor != "none"]
    if stage.kind == "shift":
        return [c for c in grid_cells(proto.task, runs, "none", "none", SHIFT_SWEEP) if abs(c.shift) > 1e-9]
    return []


def _current_cell_count(cells: list, proto: Protocol) -> int:
    from rcp_maniskill.evaluate import ran_with
    from rcp_maniskill.checkpoints import file_sha

    shas: dict = {}
    done = 0
    for c in cells:
        w = proto.weights(c.method, c.seed)
        if w not in shas:  # cells count only for weights of the recipe as it is now (else they retrain)
            shas[w] = file_sha(w) if weights_current(w, proto) else None
        sha = shas[w]
        if sha is None:
            continue
        path = c.path(proto.results)
        if path.exists():
            try:
                done += ran_with(json.loads(path.read_text()).get("checkpoint_sha256"), sha)
            except ValueError:
                pass
    return done


def _gate(proto: Protocol, seed: int) -> tuple[bool, list[str]]:
    from rcp_maniskill.evaluate import current_cells, load_cells
    from rcp_maniskill.report import quality_gate

    cells = load_cells(proto.results, proto.task) if (Path(proto.results) / proto.task / "cells").is_dir() else []
    weights = {k: p for k, p in proto.methods_of(seed).items() if p.exists()}
    current, _ = current_cells([c for c in cells if c["seed"] == seed], weights)
    return quality_gate(current, proto.task, [seed])


def explain_paths(proto: Protocol) -> list[Path]:
    from rcp_maniskill.scene.distractors import SPAWNED_KINDS

    return [Path(proto.results) / proto.task / f"explain_{k}.png" for k in SPAWNED_KINDS]


def progress(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> tuple[int, int, str]:
    """(done, total, unit) of a stage, read off its products."""
    if stage.kind == "collect":
        from rcp_maniskill.config import CollectConfig

        want = CollectConfig.from_profile(proto.profile, task=proto.task, seed=0)
        total = want.num_traj
        meta = proto.demo_dir / "trajectory.json"
        if meta.exists():
            if json.loads(meta.read_text()).get("rcp", {}).get("config") == want.to_dict():
                return total, total, "demos"
            return 0, total, f"demos ({proto.demo_dir} holds another collection: delete it)"
        trains = [s for s in all_stages if s.kind == "train"]
        if trains and all(stage_weights_current(s, proto) for s in trains):
            return total, total, "demos (not needed: every training stage is done)"
        return len(list((proto.demo_dir / "parts").glob("traj_*.h5"))), total, "demos"
    if stage.kind == "train":
        if stage_weights_current(stage, proto):
            return 1, 1, "shipped weights"
        from rcp_maniskill.carry import read_manifest
        from rcp_maniskill.checkpoints import read_metrics

        carried = read_manifest(proto.carry(stage))
        run = stage_run(stage, proto)
        epochs = read_metrics(run / "metrics.jsonl")
        if carried and carried["epochs_done"] >= len(epochs):  # (else this machine's run went on from it)
            return 0, 1, f"shipped weights ({carried['epochs_done']:g}/{carried['epochs']} epochs carried)"
        return 0, 1, f"shipped weights ({len(epochs)} epoch{'s' * (len(epochs) > 1)} in {run})" if epochs else "shipped weights"
    if stage.kind in ("eval_none", "grid", "shift"):
        cells = stage_cells(stage, proto)
        return _current_cell_count(cells, proto), len(cells), "cells"
    if stage.kind == "gate":
        return int(_gate(proto, stage.seed)[0]), 1, ""
    if stage.kind == "explain":
        paths = explain_paths(proto)
        return sum(p.exists() for p in paths), len(paths), "figures"
    return int((Path(proto.results) / proto.task / "table.md").exists()), 1, "tables"


def stage_weights_current(stage: Stage, proto: Protocol) -> bool:
    """A training stage's shipped file is there and current."""
    return weights_current(proto.stage_weights(stage), proto, stage.part)


def stage_run(stage: Stage, proto: Protocol) -> Path:
    """The run folder a training stage trains (RcP's encoder: `<run>/encoder`; a warm restart
    `<run>/restart<k>`)."""
    from rcp_maniskill.layout import run_dir
    from rcp_maniskill.train import encoder_run, restart_run

    run = run_dir(proto.runs, proto.task, stage.method, stage.seed)
    if stage.restart:
        return restart_run(run, stage.restart)
    return encoder_run(run) if stage.part == "encoder" else run


def is_done(stage: Stage, proto: Protocol, all_stages: list[Stage]) -> bool:
    done, total, _ = progress(stage, proto, all_stages)
    return done >= total


# ---- running a stage ----------------------------------------------------------------------------- #
class StagePaused(RuntimeError):
    """A training stage stopped at its job's deadline, its run carried (`facts`: for the stage log)."""

    def __init__(self, message: str, facts: dict):
        super().__init__(message)
        self.facts = facts


def run_stage(stage: Stage, proto: Protocol, deadline: float | Deadline | None = None) -> dict:
    """Run one stage to its end (each resumes after a kill); returns facts for the stage log. A
    training stage given a `deadline` (`time.time()`, or a `Deadline` a SIGTERM brings forward) may
    stop there: its run is carried to `proto.carry(stage)` and `StagePaused` raised; an evaluation
    stage starts no cell that would end after it, and raises `StagePaused` with the cells left for
    the next job."""
    from rcp_maniskill.evaluate import EvalConfig, run_grid

    if stage.kind == "collect":
        from rcp_maniskill.config import CollectConfig
        from rcp_maniskill.demos.collect import collect

        cfg = CollectConfig.from_profile(proto.profile, task=proto.task, seed=0).validate()
        meta = collect(cfg, proto.demo_dir, workers=proto.workers)
        return dict(demos=len(meta["episodes"]))
    if stage.kind == "train":
        from rcp_maniskill.checkpoints import read_checkpoint, run_config
        from rcp_maniskill.train import train
        from rcp_maniskill.checkpoints import export_weights

        if not (proto.demo_dir / "trajectory.json").exists():
            raise FileNotFoundError(f"{proto.demo_dir} holds no demos: the collect stage must run first")
        from rcp_maniskill.carry import drop_carry, restore_carry, save_carry
        from rcp_maniskill.config import CollectConfig
        from rcp_maniskill.train import TrainingPaused

        cfg = recipe(proto.profile, proto.task, stage.method, stage.seed, stage.part)
        run = stage_run(stage, proto)
        restore_carry(proto.carry(stage), run, proto.log)  # (checked like the run folder it becomes, below)
        want = [CollectConfig.from_profile(proto.profile, task=proto.task, seed=0).to_dict()]
        before = run_config(run)
        if before and before.get("collect_configs") != want:
            raise ValueError(f"{run} holds a run trained on another collection than the profile's {want[0]}: "
                             f"move it away (or delete it) and rerun")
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
            enc = proto.encoder_weights(stage.seed)
            if not enc.exists():
                raise FileNotFoundError(f"{enc} does not exist: the stage 'train rcp encoder seed{stage.seed}' must run first")
            cfg = dataclasses.replace(cfg, encoder_from=str(enc))
            if before and (before.get("encoder") or {}).get("digest") != read_checkpoint(enc)["digest"]:
                raise ValueError(f"{run} holds a policy trained on another encoder than {enc}: move it away "
                                 f"(or delete it) and rerun")
        cfg.validate()
        import torch

        from rcp_maniskill.checkpoints import read_metrics

        try:
            metrics = train(cfg, proto.demo_dir, run, log=proto.log, deadline=deadline)
        except TrainingPaused as p:
            carried = save_carry(run, proto.carry(stage), stage.name, p.epochs_done, p.epochs)
            raise StagePaused(f"{stage.name} paused after {p.epochs_done:.2f} of {p.epochs} epochs: its run is "
                              f"carried in {proto.carry(stage)}, the next job continues it",
                              dict(amp=run_config(run).get("train_config", {}).get("amp"), num_traj=want[0]["num_traj"],
                                   epochs_done=carried["epochs_done"], epochs_planned=p.epochs,
                                   torch_threads=torch.get_num_threads(),
                                   **epoch_speed(read_metrics(run / "metrics.jsonl")))) from None
        header = export_weights(run, proto.stage_weights(stage))
        drop_carry(proto.carry(stage))
        amp = run_config(run).get("train_config", {}).get("amp")
        epochs = read_metrics(run / "metrics.jsonl")
        # the epochs' own time, also when they ran before this stage (a resumed or separate `rcp train`)
        return dict(amp=amp, epochs=header["epochs"], num_traj=want[0]["num_traj"], validation=header["validation"],
                    val_l1=metrics.get("val_l1"),
                    train_seconds=round(sum(e["seconds"] for e in epochs), 1), torch_threads=torch.get_num_threads(),
                    samples_per_s=epochs[-1].get("samples_per_s") if epochs else None, **epoch_speed(epochs))
    if stage.kind in ("eval_none", "grid", "shift"):
        cfg = EvalConfig.from_profile(proto.profile).validate()
        cells = stage_cells(stage, proto)
        weights = {(c.method, c.seed): proto.weights(c.method, c.seed) for c in cells}
        grid = run_grid(cells, weights, cfg, proto.results, workers=proto.workers, deadline=deadline)
        facts = dict(cells=grid.ran, episodes=cfg.episodes, workers=proto.workers)  # (this job's)
        if len(grid.records) < len(cells):
            raise StagePaused(f"{stage.name} stopped at the budget's end with {len(cells) - len(grid.records)} of its "
                              f"{len(cells)} cells left: the next job runs them", facts)
        return facts
    if stage.kind == "gate":
        passed, lines = _gate(proto, stage.seed)
        for line in lines:
            proto.log(line)
        if not passed:
            raise GateNotMet(f"{proto.task} seed{stage.seed}: the quality gate is not met ({'; '.join(lines)}): "
                             f"the grid is not worth running on these policies")
        return {}
    if stage.kind == "explain":
        from rcp_maniskill.explain import explain_figure
        from rcp_maniskill.scene.distractors import SPAWNED_KINDS

        rcp, ssm = proto.weights("rcp", stage.seed), proto.weights("ssm", stage.seed)
        for kind, path in zip(SPAWNED_KINDS, explain_paths(proto)):
            explain_figure(proto.task, rcp, ssm if ssm.exists() else None, kind, EXPLAIN_LOC, path)
        return {}
    from rcp_maniskill.report import write_reports

    write_reports(proto.results, proto.runs if Path(proto.runs).is_dir() else None)
    return {}


# ---- the stage log ----------------------------------------------------------------------------- #
def epoch_speed(epochs: list[dict]) -> dict:
    """The training speed a stage line keeps of its run's finished epochs (`metrics.jsonl`): the
    median epoch and samples/s, which a pause or a side job inflating one epoch leaves alone. The
    line, not the run folder, is what outlives the machine (`benchmark.md` reads them from it)."""
    if not epochs:
        return {}
    return dict(epoch_median_s=round(statistics.median(e["seconds"] for e in epochs), 1),
                samples_per_s_median=round(statistics.median(e["samples_per_s"] for e in epochs), 1))


def read_stage_log(path: Path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()] if Path(path).exists() else []


def append_stage_log(path: Path, record: dict) -> None:
    """Append one line, atomically (the whole file is rewritten: it is small)."""
    path = Path(path)
    text = path.read_text() if path.exists() else ""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, text + json.dumps(record, sort_keys=True, default=str) + "\n")


def _host() -> dict:
    from rcp_maniskill.system import cpu_summary

    return cpu_summary()


def fold_heartbeat(proto: Protocol) -> None:
    """A heartbeat left by a stage that was killed becomes an `"exit": "killed"` line of the log."""
    beat = proto.heartbeat
    if beat.exists():
        try:
            record = json.loads(beat.read_text())
            append_stage_log(proto.stage_log, dict(record, exit="killed"))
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
        self.path.parent.mkdir(parents=True, exist_ok=True)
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


def stage_minutes(record: dict) -> float:
    """A stage log line's minutes: its wall clock, or its epochs' own time when the training ran
    before the stage (a resumed or separate `rcp train`, or pieces carried from earlier jobs) — the
    median epoch times the epochs where the line keeps it: pieces trained on a slower host, a
    pause or a side job inflate one epoch's time and the sum, not the median."""
    median = record.get("epoch_median_s")
    trained = median * record["epochs"] if median and record.get("epochs") else record.get("train_seconds", 0.0)
    return max(record.get("seconds", 0.0), trained) / 60.0


def _seconds_per_unit(r: dict) -> float | None:
    """A finished stage-log line's seconds per unit of work (a training's demo-epoch, a collection's
    demo, an evaluation's episode), or None where the line does not say how much it did."""
    units = (r.get("epochs") or 0) * (r.get("num_traj") or 0) or r.get("demos") or (r.get("cells") or 0) * (r.get("episodes") or 0)
    return stage_minutes(r) * 60.0 / units if units else None


def latest_finished(log: list[dict]) -> list[dict]:
    """The lines of a stage log that plan: of each stage (per task and kind of host) its latest
    finished line that measured something. A stage redone after it had finished (a new recipe, new
    code: a collection before the robots' meshes were simplified) counts from the redo on, as
    `report.stage_split` reads the log too."""
    latest: dict[tuple, dict] = {}
    for i, r in enumerate(log):
        if r.get("exit") == "ok" and r.get("cells", 1) > 0:  # (a line that found every cell done measured nothing)
            latest[(r.get("task"), r.get("key"), r.get("stage") or i, r.get("host", {}).get("native_bf16"))] = r
    return list(latest.values())


def cpu_signature(host: dict) -> tuple:
    """What tells two CPUs apart for planning (a stage log line's `host`, `system.cpu_summary`):
    model name, cores and the flags that set training speed. One kind of host spans CPUs far apart:
    an AVX512-BF16 EPYC trained RcP's restart in 32 min where an AMX Xeon took 27."""
    return host.get("model"), host.get("cores"), tuple(host.get("flags") or ())


def _time_ratio(log: list[dict], ours: Callable[[dict], bool], theirs: Callable[[dict], bool],
                training: bool, same_precision: bool = False) -> float | None:
    """The median, over the stages of the log measured on hosts of both groups (trainings, or else
    collections and evaluations: the two scale differently with the CPU), of how much longer a
    unit of work took on `ours` than on `theirs` (each a test of a line's `host`); with
    `same_precision`, only trainings of one precision (`amp`) are compared with each other."""
    log = latest_finished(log)
    ratios = []
    for key, amp in sorted({(r.get("key"), r.get("amp") if same_precision else None) for r in log
                            if r.get("key", "").startswith("train") == training}, key=str):
        per = [[u for r in log if r.get("key") == key and (not same_precision or r.get("amp") == amp)
                and group(r.get("host", {})) and (u := _seconds_per_unit(r))] for group in (ours, theirs)]
        if per[0] and per[1]:
            ratios.append(statistics.median(per[0]) / statistics.median(per[1]))
    return statistics.median(ratios) if ratios else None


def host_ratio(log: list[dict], native_bf16: bool, training: bool) -> float | None:
    """How much longer a stage takes on this kind of host (AMX/AVX512-BF16 or not) than on the other,
    per unit of work (`_time_ratio`); None where no stage was measured on both."""
    return _time_ratio(log, lambda h: h.get("native_bf16") == native_bf16,
                       lambda h: h.get("native_bf16") == (not native_bf16), training)


def cpu_ratio(log: list[dict], cpu: dict, training: bool) -> float | None:
    """How much longer a stage takes on this CPU (`cpu_summary`) than on the other CPUs of its kind,
    per unit of work and precision (`_time_ratio`; a training kept in fp32 from its start on another
    host is not compared with one in bf16); None where no stage was measured on both."""
    mine = cpu_signature(cpu)
    return _time_ratio(log, lambda h: cpu_signature(h) == mine,
                       lambda h: h.get("native_bf16") == cpu.get("native_bf16") and cpu_signature(h) != mine,
                       training, same_precision=True)


def estimate_min(stage: Stage, log: list[dict], native_bf16: bool, epochs: int | None = None,
                 num_traj: int | None = None, cells: int | None = None, episodes: int | None = None,
                 workers: int = 1, other_log: list[dict] | None = None,
                 cpu: dict | None = None) -> tuple[float, str]:
    """Minutes a stage is expected to take on this kind of host (on this CPU, where `cpu` is given:
    `cpu_summary`), and on what basis: planned from this task's stage `log` (`_planned_from`), else
    from `other_log` (other tasks' stage logs, `Protocol.other_tasks_log`) the same way, else the
    protocol's goal. A training plans from runs in the precision a new run takes on this kind of
    host (`train.resolve_amp`: bf16 where it is native) before runs kept in another one."""
    # (a training's cost per sample is the same for every task: its CPU ratio is read from all the logs;
    # computed only where a plan needs it)
    ratio_log = log + (other_log or []) if stage.kind == "train" else log
    ratio = functools.cache(lambda: cpu_ratio(ratio_log, cpu, training=stage.kind == "train") if cpu is not None else None)
    from rcp_maniskill.system import auto_precision

    precisions = [auto_precision(native_bf16), None] if stage.kind == "train" else [None]
    log, other_log = latest_finished(log), latest_finished(other_log or [])  # (once, for every plan below)
    for amp in precisions:
        size = dict(epochs=epochs, num_traj=num_traj, cells=cells, episodes=episodes, workers=workers,
                    cpu=cpu, ratio=ratio, amp=amp)
        if (own := _planned_from(stage, log, native_bf16, **size)) is not None:
            return own
        if other_log and (theirs := _planned_from(stage, other_log, native_bf16, **size)) is not None:
            tasks = sorted({r.get("task") for r in other_log if r.get("key") == stage.key} - {None})
            return theirs[0], f"{theirs[1]} on {', '.join(tasks) or 'another task'}"
    return GOAL_MIN[stage.key], "goal"


def _planned_from(stage: Stage, log: list[dict], native_bf16: bool, epochs: int | None, num_traj: int | None,
                  cells: int | None, episodes: int | None, workers: int,
                  cpu: dict | None = None, ratio: Callable[[], float | None] | None = None,
                  amp: str | None = None) -> tuple[float, str] | None:
    """`estimate_min` from one stage log's `latest_finished` lines, or None where they cannot plan the
    stage: the median of the runs of its kind (e.g. every seed's SSM training; of each, its latest) on
    this CPU (`cpu`, where given: `cpu_signature`), else on hosts of the same kind (AMX/AVX512-BF16
    or not), scaled to this CPU by its `ratio` (`cpu_ratio`, asked only here) where known; with
    `amp`, only the same kind's trainings in that precision (a line that does not say counts). A training
    stage's runs are scaled to the samples of the recipe now (`epochs` of `num_traj` demos) from
    those each trained; a collection's to `num_traj` demos. A stage run only on the other kind of
    host is scaled by `host_ratio`. A grid or shift stage never run on such a host is scaled from
    its no-distractor cells (`EVAL_CELL_COST`, `cells` of `episodes` each, `workers` at a time)."""

    def scale(r: dict) -> float:
        if cells and r.get("cells"):  # an evaluation line that ran some of the cells (a piece)
            return cells / r["cells"]
        s = epochs / r["epochs"] if stage.kind == "train" and epochs and r.get("epochs") else 1.0
        then = r.get("demos") if stage.kind == "collect" else r.get("num_traj") if stage.kind == "train" else None
        return s * (num_traj / then if num_traj and then else 1.0)

    def runs_on(native: bool, signature: tuple | None = None) -> list[float]:
        return [stage_minutes(r) * 60.0 * scale(r) for r in log if r.get("key") == stage.key
                and r.get("host", {}).get("native_bf16") == native
                and (amp is None or native != native_bf16 or r.get("amp", amp) == amp)
                and (signature is None or cpu_signature(r.get("host", {})) == signature)]

    def runs(n: int) -> str:
        return f"{n} run{'s' * (n > 1)}"

    if cpu is not None and (mine := runs_on(native_bf16, cpu_signature(cpu))):
        return statistics.median(mine) / 60.0, f"measured on this CPU ({runs(len(mine))})"
    same = runs_on(native_bf16)
    if same:
        if k := ratio() if ratio else None:
            return statistics.median(same) * k / 60.0, f"measured ({runs(len(same))}), x{k:.2f} for this CPU"
        return statistics.median(same) / 60.0, f"measured ({runs(len(same))})"
    other, kinds = runs_on(not native_bf16), host_ratio(log, native_bf16, training=stage.kind == "train")
    if other and kinds:
        return statistics.median(other) * kinds / 60.0, f"scaled from the other kind of host (x{kinds:.2f})"
    if stage.key in EVAL_CELL_COST and cells and episodes:
        per_episode = [_seconds_per_unit(r) for r in log if r.get("key") == "eval none"
                       and r.get("cells") == 1 and r.get("episodes")
                       and r.get("host", {}).get("native_bf16") == native_bf16]
        if per_episode:
            seconds = statistics.median(per_episode) * episodes * EVAL_CELL_COST[stage.key] * cells / min(workers, cells)
            return seconds / 60.0, f"scaled from {len(per_episode)} no-distractor cell{'s' * (len(per_episode) > 1)}"
    return None


def planned_size(profile: str, task: str, stage: Stage) -> tuple[int | None, int | None]:
    """(epochs, demos) a stage trains or collects under the profile as it is now (None: not its kind)."""
    from rcp_maniskill.config import CollectConfig

    if stage.kind not in ("train", "collect"):
        return None, None
    num_traj = CollectConfig.from_profile(profile, task=task, seed=0).num_traj
    if stage.kind == "collect":
        return None, num_traj
    return recipe(profile, task, stage.method, stage.seed or 0, stage.part).epochs, num_traj


def planned_cells(proto: Protocol, stage: Stage) -> dict:
    """The evaluation a stage runs under the profile as it is now (empty: not an evaluation stage):
    `estimate_min`'s `cells`, `episodes` and `workers`."""
    from rcp_maniskill.evaluate import EvalConfig

    cells = stage_cells(stage, proto)
    if not cells:
        return {}
    return dict(cells=len(cells), episodes=EvalConfig.from_profile(proto.profile).episodes, workers=proto.workers)


def remaining_estimate(stage: Stage, proto: Protocol, all_stages: list[Stage], log: list[dict],
                       native_bf16: bool, prog: tuple[int, int, str] | None = None,
                       other_log: list[dict] | None = None, cpu: dict | None = None) -> tuple[float, str]:
    """`estimate_min` for what is left of a stage: an evaluation stage with some of its cells done
    needs only the rest; a training stage the epochs its run (here, or carried) has not done.
    `prog`: the stage's `progress`, where the caller has it. A stage that this task's `log` has not
    measured is planned from `other_log` (`Protocol.other_tasks_log`) before its goal."""
    size, cells = planned_size(proto.profile, proto.task, stage), planned_cells(proto, stage)
    est, basis = estimate_min(stage, log, native_bf16, *size, **cells, other_log=other_log, cpu=cpu)
    done, total, _ = prog or progress(stage, proto, all_stages)
    if stage.kind in ("eval_none", "grid", "shift", "collect") and 0 < done < total:
        return est * (total - done) / total, basis + f", {total - done} of {total} left"
    if stage.kind == "train" and done < total:
        share = trained_share(stage, proto)
        if share > 0:
            return est * (1 - share), basis + f", {100 * share:.0f} % trained"
    return est, basis


def trained_share(stage: Stage, proto: Protocol) -> float:
    """The share of a training stage's epochs done: in its run folder here, or carried."""
    from rcp_maniskill.carry import read_manifest
    from rcp_maniskill.checkpoints import read_metrics

    epochs = planned_size(proto.profile, proto.task, stage)[0] or 1
    carried = read_manifest(proto.carry(stage)) or {}
    here = len(read_metrics(stage_run(stage, proto) / "metrics.jsonl"))
    return min(1.0, max(carried.get("epochs_done", 0.0), here) / epochs)


# ---- the driver ------------------------------------------------------------------------------ #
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


def reproduce(proto: Protocol, budget_min: float | None = None, until: str | None = None,
              only: list[str] | None = None) -> Outcome:
    """Run the next stages that fit the budget (all if None) up to stage `until` (by name; None: to
    the end), or only the stages named in `only`; the report is written on every stop.

    A stage starts only if its estimate (`estimate_min`) fits in what is left of the budget; the
    first that does not ends the job cleanly, except a training stage where at least
    `PIECE_MIN_SHARE` of the budget is left: it trains to the budget's end and its run is carried to
    the next job (`carry.py`), so a stage longer than a job (or than what a job leaves beside a
    collection on a fresh machine) still finishes, in pieces. A grid or shift stage with at least
    `EVAL_PIECE_MIN` left runs its cells up to the budget's end (each cell is kept as it ends). A
    training or evaluation stage that started inside its estimate and runs over stops at the
    budget's end the same way, so no job overruns its budget by more than a step or a cell.
    Raises `GateNotMet` (after writing the report) when a seed's policies miss the quality bar.
    """
    from rcp_maniskill.config import git_commit

    for flag, names in (("--until", [until]), ("--only", only or [])):
        for name in names:
            check_stage_name(flag, name, proto.seeds, proto.profile)
    fold_heartbeat(proto)
    host = _host()
    stages = proto.stages()
    if until is not None:
        stages = stages[:[s.name for s in stages].index(until) + 1]
    if only:
        stages = [s for s in stages if s.name in only]
    others = proto.other_tasks_log()
    t_start = time.time()
    out = Outcome([], [], [])
    try:
        for i, stage in enumerate(stages):
            if stage.kind == "report":
                continue  # written on every stop, below
            # (the stages this run covers: demos are needed only while one of its trainings is not done)
            prog = progress(stage, proto, stages)
            if prog[0] >= prog[1]:
                out.add("passed" if stage.is_check else "done before", stage.name)
                continue
            est, basis = remaining_estimate(stage, proto, stages, proto.task_log(), host["native_bf16"],
                                            prog, others, cpu=host)
            used = (time.time() - t_start) / 60.0
            # (a stage planned to fit stops at the budget's end all the same if it runs over: the
            # plan is a median of other hosts, which differ several-fold)
            deadline = None if budget_min is None else t_start + budget_min * 60.0
            if budget_min is not None and used + est > budget_min:
                left_min = budget_min - used
                piece = (stage.kind == "train" and left_min >= PIECE_MIN_SHARE * budget_min
                         or stage.kind in ("grid", "shift") and left_min >= EVAL_PIECE_MIN)
                if not piece:
                    out.stopped_because = (f"{stage.name} needs ~{est:.0f} min ({basis}) and {left_min:.0f} of "
                                           f"the {budget_min:g} min budget are left")
                    out.left = [s.name for s in stages[i:] if s.kind != "report" and not is_done(s, proto, stages)]
                    break
                then = ("its run is carried to the next job" if stage.kind == "train" else
                        "the next job runs the cells left")
                proto.log(f"{stage.name} needs ~{est:.0f} min ({basis}) and {left_min:.0f} of the {budget_min:g} min "
                          f"budget are left: it runs to the budget's end, then {then}")
            else:
                proto.log(f"stage {stage.name} (~{est:.0f} min, {basis})")
            if stage.kind == "train" and proto.carry(stage).exists():
                from rcp_maniskill.carry import check_carry

                check_carry(proto.carry(stage))  # a changed carried file: refused before the log records a start
            record = dict(stage=stage.name, key=stage.key, task=proto.task, profile=proto.profile, host=host,
                          git=git_commit(), workers=proto.workers,
                          started=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
            t0 = time.time()
            # (a stage that can stop at a deadline also stops at a scheduler's SIGTERM; the others, short
            # or resumable per part, run to their end, and the job stops after them)
            stoppable = stage.kind in ("train", "grid", "shift")
            job_end = Deadline(deadline)
            try:
                with Heartbeat(proto.heartbeat, record), sigterm_stops(job_end):
                    facts = run_stage(stage, proto, job_end if stoppable else deadline)
            except StagePaused as p:
                signalled = dict(signal=job_end.signalled) if job_end.signalled else {}
                append_stage_log(proto.stage_log, dict(record, **p.facts, **signalled, seconds=round(time.time() - t0, 1),
                                                       exit="paused"))
                out.stopped_because = f"{job_end.signalled}: {p}" if job_end.signalled else str(p)
                out.left = [s.name for s in stages[i:] if s.kind != "report" and not is_done(s, proto, stages)]
                break
            except GateNotMet:
                append_stage_log(proto.stage_log, dict(record, seconds=round(time.time() - t0, 1), exit="gate not met"))
                raise
            except Exception as e:  # the time spent counts; the error goes on to the caller
                append_stage_log(proto.stage_log, dict(record, seconds=round(time.time() - t0, 1),
                                                       exit=f"failed ({type(e).__name__})"))
                raise
            append_stage_log(proto.stage_log, dict(record, **facts, seconds=round(time.time() - t0, 1), exit="ok",
                                                   finished=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())))
            out.add("ran", stage.name)
            if job_end.signalled:  # (it came as the stage ended: the job stops all the same)
                out.stopped_because = f"{job_end.signalled} as {stage.name} ended"
                out.left = [s.name for s in stages[i + 1:] if s.kind != "report" and not is_done(s, proto, stages)]
                break
    finally:
        if any(p.exists() for p in (Path(proto.results) / proto.task / "cells",)):
            run_stage(Stage("report"), proto)
    return out


def status_rows(proto: Protocol) -> tuple[list[str], float]:
    """One row per stage (done / next / left, amount, expected minutes) and the minutes left in all,
    on this kind of host: what `rcp status` prints."""
    host = _host()
    log, others = proto.task_log(), proto.other_tasks_log()
    stages = proto.stages()
    cols, left_min, marked = [], 0.0, False
    for stage in stages:
        done, total, unit = progress(stage, proto, stages)
        finished = done >= total
        est, basis = remaining_estimate(stage, proto, stages, log, host["native_bf16"], (done, total, unit), others,
                                        cpu=host)
        state = "done" if finished else ("left" if marked else "next")
        marked |= not finished
        amount = ("passed" if finished else "not met") if stage.is_check else f"{done}/{total} {unit}".strip()
        when = "" if finished else f"~{est:.0f} min ({basis})"
        if not finished:
            left_min += est
        cols.append((state, stage.name, amount, when))
    width = max([28] + [len(c[2]) for c in cols])  # (a run's folder in the amount: the column widens)
    return [f"{state:<4}  {name:<24} {amount:<{width}} {when}".rstrip() for state, name, amount, when in cols], left_min


def projected_protocol_min(log: list[dict], native_bf16: bool, tasks: int = 2, seeds: int = 3,
                           profile: str = "cpu", workers: int = 2,
                           other_log: list[dict] | None = None) -> tuple[float, dict]:
    """Minutes the whole protocol (`tasks` x `seeds`) takes on this kind of host, from the stage
    log's times as `estimate_min` plans them (measured here, else scaled from the other kind of host
    or from the no-distractor cells, else from `other_log`, the other tasks' logs, else the goal);
    and the per-stage minutes."""
    per = {}
    proto = Protocol("ur5", [0], profile, workers=workers)
    for stage in profile_plan([0], profile):
        per[stage.key] = estimate_min(stage, log, native_bf16, *planned_size(profile, "ur5", stage),
                                      **planned_cells(proto, stage), other_log=other_log)[0]
    once = per["collect"] + per["explain"] + per["report"]
    per_seed = sum(v for k, v in per.items() if k not in ("collect", "explain", "report", "eval none")) + 3 * per["eval none"]
    return tasks * (once + seeds * per_seed), per
