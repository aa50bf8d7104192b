"""The protocol's stages: one table of stage kinds, the plan of a profile, where a task's files live.

    collect                                   demos (re-collected only while a training stage needs them)
    per training seed k, for each row of the profile (`[protocol] rows`: variants, `config/variants.py`),
    the gated rows first (`[protocol] gated`; the cpu profile: ssm, rcp, then r3m):
      train ssm, eval none ssm                shipped weights, the no-distractor cell
      train rcp, eval none rcp                (a recipe with `encoder_epochs`: train rcp encoder,
                                              then train rcp policy on the frozen encoder)
                                              (a recipe with `restarts`: then train <row> restart1 ...,
                                              each a warm restart from the weights before it)
      gate                                    the gated rows >= 80 % without distractors, else stop
      train r3m, eval none r3m                (the rows the gate does not read)
      grid                                    no distractor + 3 kinds x 5 locations, every row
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

from rcp_maniskill.config.choices import SEEDS
from rcp_maniskill.config.profiles import DEFAULT_ROWS, profile_gated, profile_rows
from rcp_maniskill.config.train import TrainConfig
from rcp_maniskill.config.variants import method_of
from rcp_maniskill.gate import GATED_METHODS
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
    method: str | None = None  # the row it trains or evaluates: a variant's name (a method is one)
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
        """What the stage log's times are pooled by (the seed does not change a stage's cost, nor does
        a variant: its method's runs plan it)."""
        if self.kind == "train":
            part = "restart" if self.restart else self.part
            return " ".join(["train", method_of(self.method)] + ([part] if part else []))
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


def plan(seeds: list[int], encoder_stage: bool | frozenset = False, restarts: dict[str, int] | None = None,
         rows: tuple[str, ...] = DEFAULT_ROWS, gated: tuple[str, ...] = GATED_METHODS) -> list[Stage]:
    """The protocol's stages in order: per seed the gated `rows` (in their order: the gate is known
    soonest), the gate, the other rows, the grid, the shift sweep and the floor; the `explain`
    figures, of the first seed's weights, as soon as its seed is through. `encoder_stage`: the rows
    (True: every RcP row) whose RcP trains its encoder in a stage of its own, then the policy on it;
    `restarts`: per row, the warm restarts that follow its training, one stage each."""
    restarts = restarts or {}

    def two_stage(r: str) -> bool:
        return method_of(r) == "rcp" and (encoder_stage is True or bool(encoder_stage) and r in encoder_stage)

    def trains(r: str, s: int) -> list[Stage]:
        first = [Stage("train", r, s, "encoder"), Stage("train", r, s, "policy")] if two_stage(r) \
            else [Stage("train", r, s)]
        return first + [Stage("train", r, s, f"restart{k}") for k in range(1, restarts.get(r, 0) + 1)]

    def trained(rs: list[str], s: int) -> list[Stage]:
        return [st for r in rs for st in trains(r, s) + [Stage("eval_none", r, s)]]

    stages = [Stage("collect")]
    for s in seeds:
        stages += trained([r for r in rows if r in gated], s) + [Stage("gate", seed=s)]
        stages += trained([r for r in rows if r not in gated], s)
        stages += [Stage("grid", seed=s), Stage("shift", seed=s), Stage("floor", seed=s)]
        if s == seeds[0]:
            stages += [Stage("reference"), Stage("explain", seed=s), Stage("decompose", seed=s)]
    return stages + [Stage("report")]


@functools.lru_cache(maxsize=None)
def row_config(profile: str, row: str) -> TrainConfig:
    """The profile's recipe of one row (read once: it is asked for every stage's file)."""
    return TrainConfig.from_profile(profile, variant=row)


def encoder_stage_rows(profile: str) -> frozenset:
    """The rows whose RcP trains its encoder in a run (and a stage) of its own."""
    return frozenset(r for r in profile_rows(profile) if method_of(r) == "rcp" and row_config(profile, r).encoder_epochs > 0)


def profile_restarts(profile: str) -> dict[str, int]:
    """Per row, the warm restarts of the profile's recipe (`TrainConfig.restarts`)."""
    return {r: row_config(profile, r).restarts for r in profile_rows(profile)}


def profile_plan(seeds: list[int], profile: str) -> list[Stage]:
    """`plan` of a profile's rows and recipes: their encoder stages and warm restarts."""
    return plan(seeds, encoder_stage_rows(profile), profile_restarts(profile), profile_rows(profile),
                profile_gated(profile))


def final_part(profile: str, row: str) -> str | None:
    """The part of a row's training whose weights are shipped: its last restart, or (None) its run."""
    n = profile_restarts(profile).get(row, 0)
    return f"restart{n}" if n else None


def recipe(profile: str, task: str, row: str, seed: int, stage: str | None = None) -> TrainConfig:
    """The profile's `TrainConfig` of one training stage of a row (a variant; a method is one): for
    RcP, the joint run, or the encoder / policy stage (`stage`, default the policy) where the recipe
    trains the encoder first; a warm restart (`stage` restart<k>) of the row's run (its `init_from`
    is set by the stage)."""
    cfg = TrainConfig.from_profile(profile, task=task, variant=row, seed=seed)
    if cfg.method == "rcp":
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

    def encoder_weights(self, seed: int, row: str = "rcp") -> Path:
        return encoder_path(self.results, self.task, seed, row)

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
            return self.encoder_weights(stage.seed, stage.method)
        n = profile_restarts(self.profile)[stage.method]
        if stage.restart < n:  # (the run itself is cycle 1)
            return self.cycle_weights(stage.method, stage.seed, stage.restart + 1)
        return self.weights(stage.method, stage.seed)

    def rows(self) -> tuple[str, ...]:
        return profile_rows(self.profile)

    def methods_of(self, seed: int) -> dict[tuple[str, int], Path]:
        """`{(row, seed): its shipped weights}` of every row of the profile."""
        return {(r, seed): self.weights(r, seed) for r in self.rows()}
