"""The protocol's stages: one table of stage kinds, the plan of a profile, where a task's files live.

    collect                                   demos (re-collected only while a training stage needs them)
    per training seed k:
      train ssm, eval none ssm                shipped weights, the no-distractor cell
      train rcp, eval none rcp                (a profile with `encoder_epochs`: train rcp encoder,
                                              then train rcp policy on the frozen encoder)
                                              (a profile with `restarts`: then train <m> restart1 ...,
                                              each a warm restart from the weights before it)
      gate                                    RcP and SSM >= 80 % without distractors, else stop
      train r3m, eval none r3m
      grid                                    no distractor + 3 kinds x 5 locations, 3 methods
      shift                                   the pixel-shift sweep
      floor                                   the proprioception-only MLP: no distractor + shift sweep
    reference (after the first seed)          the expert's row of the grid
    explain, decompose (the first seed)       figures; RcP's failure decomposition
    report

`eval none` (the gate's input) runs on the validation scenes; `grid`, `shift` and `reference` on
the reported scenes, which no choice sees (`config.choices.VALIDATION_SCENES`, `REPORTED_SCENES`).

Each stage's product is a file under `results/` (committed) or `demos/` (not): a stage whose
product is already there and current (`currency.py`) is skipped, so a fresh clone carries on where
the last job stopped.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from rcp_maniskill.config.choices import METHODS, SEEDS
from rcp_maniskill.config.train import TrainConfig
from rcp_maniskill.layout import carry_dir, cycle_path, encoder_path, heartbeat_path, shipped_path, stage_log_path
from rcp_maniskill.protocol.stage_log import read_stage_log
from rcp_maniskill.training.recipes import restart_config, stage_config


def check_seeds(seeds: list[int]) -> list[int]:
    """The training seeds, each >= 0 (else a one-line `ValueError` naming the bad one)."""
    for s in seeds:
        if s < 0:
            raise ValueError(f"--seeds {s}: a training seed is an integer >= 0 (e.g. --seeds {' '.join(map(str, SEEDS))})")
    return list(seeds)


@dataclass(frozen=True)
class StageKind:
    """One kind of stage, as the runner and the currency checks treat it."""

    reads: str  # what the stage needs before it can run
    product: str  # what it leaves behind
    current: str  # when that product counts as done (`currency.PROGRESS` checks it)
    unit: str  # what its progress counts
    #: how a stage that does not fit the budget runs as a piece: "carried" (its run is carried to the
    #: next job, `carry.py`), "cells" (its cells are kept one by one), None (it does not: the job stops)
    piece: str | None = None

    @property
    def stoppable(self) -> bool:
        """Whether the stage stops at its job's deadline or a SIGTERM (else it runs to its end)."""
        return self.piece is not None


STAGE_KINDS: dict[str, StageKind] = {
    "collect": StageKind("the profile's collection config", "demos/<task>/ (not committed)",
                         "the demos are the profile's collection, or every training stage is done", "demos"),
    "train": StageKind("the demos; a warm restart the cycle before it; RcP's policy its shipped encoder",
                       "weights/<method>__seed<k>.pt, weights/encoders/ or resume/cycles/",
                       "trained with the profile's recipe on its collection; an earlier part of a method's "
                       "training counts once its shipped weights are current", "shipped weights", piece="carried"),
    "eval_none": StageKind("the shipped weights", "the no-distractor cell", "run with the shipped file", "cells"),
    "gate": StageKind("the no-distractor cells of RcP and SSM", "nothing (a check)",
                      "checked each time a job reaches it", ""),
    "grid": StageKind("the shipped weights", "no distractor + 3 kinds x 5 locations x 3 methods cells (reported scenes)",
                      "run with the shipped files, the distractors where the layout stands them", "cells", piece="cells"),
    "shift": StageKind("the shipped weights", "the pixel-shift sweep's cells", "run with the shipped files",
                       "cells", piece="cells"),
    "floor": StageKind("the demos (while its weights are not current)", "weights/proprio__seed<k>.pt and its cells",
                       "trained with today's FloorConfig on the seed's demos; cells run with that file",
                       "weights + cells", piece="cells"),
    "reference": StageKind("the expert (demos/expert.py)", "the expert's grid cells (reported scenes)",
                           "run with the expert's source as it is", "cells", piece="cells"),
    "decompose": StageKind("the first seed's RcP weights and its grid cells", "decomposition/ cells, decomposition.png",
                           "run with the shipped file, the distractor where the layout stands it", "cells",
                           piece="cells"),
    "explain": StageKind("the first seed's RcP and SSM weights", "explain_<kind>.png", "the figures exist", "figures"),
    "report": StageKind("the cells and the stage log", "table.md, shift.md, figures, benchmark.md",
                        "table.md exists (rewritten on every stop)", "tables"),
}


@dataclass(frozen=True)
class Stage:
    kind: str  # a key of STAGE_KINDS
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
    def spec(self) -> StageKind:
        return STAGE_KINDS[self.kind]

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
                                                                 Stage("grid", seed=s), Stage("shift", seed=s),
                                                                 Stage("floor", seed=s)]
        if s == seeds[0]:
            stages += [Stage("reference"), Stage("explain", seed=s), Stage("decompose", seed=s)]
    return stages + [Stage("report")]


def uses_encoder_stage(profile: str) -> bool:
    """Whether the profile trains RcP's encoder in a run (and a stage) of its own."""
    return TrainConfig.from_profile(profile, method="rcp").encoder_epochs > 0


@functools.lru_cache(maxsize=None)
def profile_restarts(profile: str) -> dict[str, int]:
    """Per method, the warm restarts of the profile's recipe (`TrainConfig.restarts`; read once: it is
    asked for every stage's file, in every status row)."""
    return {m: TrainConfig.from_profile(profile, method=m).restarts for m in METHODS}


def profile_plan(seeds: list[int], profile: str) -> list[Stage]:
    """`plan` of a profile's recipe: its encoder stage and each method's warm restarts."""
    return plan(seeds, uses_encoder_stage(profile), profile_restarts(profile))


def final_part(profile: str, method: str) -> str | None:
    """The part of a method's training whose weights are shipped: its last restart, or (None) its run."""
    n = profile_restarts(profile)[method]
    return f"restart{n}" if n else None


def recipe(profile: str, task: str, method: str, seed: int, stage: str | None = None) -> TrainConfig:
    """The profile's `TrainConfig` of one training stage: for RcP, the joint run, or the encoder /
    policy stage (`stage`, default the policy) where the profile trains the encoder first; a warm
    restart (`stage` restart<k>) of the method's run (its `init_from` is set by the stage)."""
    cfg = TrainConfig.from_profile(profile, task=task, method=method, seed=seed)
    if method == "rcp":
        part = stage if stage in ("encoder", "policy") else "policy"
        cfg = stage_config(cfg, "joint" if cfg.encoder_epochs == 0 else part)
    # each stage is one run (the stages of the restarts follow it)
    return restart_config(cfg, None) if stage and stage.startswith("restart") else dataclasses.replace(cfg, restarts=0)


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
        return stage_log_path(self.results, self.task)

    def task_log(self) -> list[dict]:
        """This task's stage log, this profile's lines (what the plan's estimates are measured on)."""
        return [r for r in read_stage_log(self.stage_log) if r.get("profile") == self.profile]

    def other_tasks_log(self) -> list[dict]:
        """The stage logs of the other tasks under `results` (this profile's lines): a stage this task
        has not measured yet is planned from theirs before its default (the same recipe)."""
        return [r for p in sorted(Path(self.results).glob("*/stages.jsonl")) if p != self.stage_log
                for r in read_stage_log(p) if r.get("profile") == self.profile]

    @property
    def heartbeat(self) -> Path:
        """The running stage's elapsed time (beside the runs, which outlive a work tree)."""
        return heartbeat_path(self.runs, self.task)

    def weights(self, method: str, seed: int) -> Path:
        return shipped_path(self.results, self.task, method, seed)

    def encoder_weights(self, seed: int) -> Path:
        return encoder_path(self.results, self.task, seed)

    def stages(self) -> list[Stage]:
        return profile_plan(self.seeds, self.profile)

    def cycle_weights(self, method: str, seed: int, cycle: int) -> Path:
        return cycle_path(self.results, self.task, method, seed, cycle)

    def carry(self, stage: Stage) -> Path:
        """Where a training stage's unfinished run waits for the next job (`carry.py`)."""
        return carry_dir(self.results, self.task, stage.name)

    def stage_weights(self, stage: Stage) -> Path:
        """The file a training stage exports: the encoder's, a cycle's before the last restart, or
        the shipped weights."""
        if stage.part == "encoder":
            return self.encoder_weights(stage.seed)
        n = profile_restarts(self.profile)[stage.method]
        if stage.restart < n:  # (the run itself is cycle 1)
            return self.cycle_weights(stage.method, stage.seed, stage.restart + 1)
        return self.weights(stage.method, stage.seed)

    def methods_of(self, seed: int) -> dict[tuple[str, int], Path]:
        return {(m, seed): self.weights(m, seed) for m in METHODS}
