"""How long a stage is expected to take: what the budget of a job is planned from.

One rule, in this order: the median of the stage's finished runs that this host logged (this task's
stage log, else another task's); else the median of its finished runs on any host (this task's,
else another task's); else its default (`DEFAULT_MIN`). A run is scaled to the stage's size now:
a training to the samples of its recipe (epochs x demos), a collection to its demos, an evaluation
that ran some of its cells to all of them.
"""

from __future__ import annotations

import statistics

from rcp_maniskill.config.collect import CollectConfig
from rcp_maniskill.protocol.currency import progress, stage_cells, trained_share
from rcp_maniskill.protocol.stage_log import host_id, latest_finished, stage_minutes
from rcp_maniskill.protocol.stages import Protocol, Stage, recipe

#: The minutes a stage is planned at while no stage log has measured it: a stated default per stage
#: key, not a measurement, replaced by the measured runs as soon as there are some.
#: RcP's 60 are split 20 + 40 where its encoder trains as a stage of its own.
DEFAULT_MIN = {"collect": 20.0, "train ssm": 25.0, "train r3m": 25.0, "train rcp": 60.0, "train rcp encoder": 20.0,
               "train rcp policy": 40.0, "train rcp restart": 20.0, "train ssm restart": 10.0,
               "train r3m restart": 10.0, "eval none": 4.0,
               "gate": 0.0, "grid": 75.0, "shift": 45.0, "reference": 30.0, "explain": 3.0, "decompose": 40.0, "floor": 8.0, "report": 0.5}


def _runs(n: int) -> str:
    return f"{n} run{'s' * (n > 1)}"


def estimate_min(stage: Stage, log: list[dict], host: dict | None = None, epochs: int | None = None,
                 num_traj: int | None = None, cells: int | None = None,
                 other_log: list[dict] | None = None) -> tuple[float, str]:
    """Minutes a stage is expected to take, and on what basis ("measured ..." or "default"): from this
    task's stage `log`, then `other_log` (other tasks' lines, `Protocol.other_tasks_log`), the runs
    `host` (`system.cpu_summary`; None: any) logged before those of any host. `epochs`, `num_traj`,
    `cells`: the stage's size now (`planned_size`, `len(stage_cells)`), which runs are scaled to."""

    def scale(r: dict) -> float:
        if cells and r.get("cells"):  # an evaluation line that ran some of the cells (a piece)
            return cells / r["cells"]
        s = epochs / r["epochs"] if stage.kind == "train" and epochs and r.get("epochs") else 1.0
        then = r.get("demos") if stage.kind == "collect" else r.get("num_traj") if stage.kind == "train" else None
        return s * (num_traj / then if num_traj and then else 1.0)

    own, others = latest_finished(log), latest_finished(other_log or [])
    mine = None if host is None else host_id(host)
    tiers = [(own, True, ""), (own, False, ""), (others, True, " on another task"), (others, False, " on another task")]
    for lines, here, where in tiers:
        if here and mine is None:
            continue
        runs = [stage_minutes(r) * scale(r) for r in lines if r.get("key") == stage.key
                and (not here or host_id(r.get("host", {})) == mine)]
        if runs:
            tasks = sorted({r.get("task") for r in lines if r.get("key") == stage.key} - {None})
            where = f" on {', '.join(tasks)}" if where and tasks else where
            return statistics.median(runs), f"measured, {_runs(len(runs))}{' on this host' if here else ''}{where}"
    return DEFAULT_MIN[stage.key], "default, not measured yet"


def planned_size(profile: str, task: str, stage: Stage) -> tuple[int | None, int | None]:
    """(epochs, demos) a stage trains or collects under the profile as it is now (None: not its kind)."""
    if stage.kind not in ("train", "collect"):
        return None, None
    num_traj = CollectConfig.from_profile(profile, task=task, seed=0).num_traj
    if stage.kind == "collect":
        return None, num_traj
    return recipe(profile, task, stage.method, stage.seed or 0, stage.part).epochs, num_traj


def stage_estimate(stage: Stage, proto: Protocol, log: list[dict], host: dict | None,
                   other_log: list[dict] | None = None) -> tuple[float, str]:
    """`estimate_min` of a whole stage at its size under the profile now."""
    cells = len(stage_cells(stage, proto)) or None
    return estimate_min(stage, log, host, *planned_size(proto.profile, proto.task, stage), cells=cells,
                        other_log=other_log)


def remaining_estimate(stage: Stage, proto: Protocol, all_stages: list[Stage], log: list[dict], host: dict | None,
                       prog: tuple[int, int, str] | None = None,
                       other_log: list[dict] | None = None) -> tuple[float, str]:
    """`stage_estimate` of what is left of a stage: an evaluation or collection with some of its
    units done needs only the rest; a training the epochs its run (here, or carried) has not done.
    `prog`: the stage's `progress`, where the caller has it."""
    est, basis = stage_estimate(stage, proto, log, host, other_log)
    done, total, _ = prog or progress(stage, proto, all_stages)
    if stage.kind in ("eval_none", "grid", "shift", "reference", "decompose", "collect") and 0 < done < total:
        return est * (total - done) / total, basis + f", {total - done} of {total} left"
    if stage.kind == "train" and done < total:
        share = trained_share(stage, proto, planned_size(proto.profile, proto.task, stage)[0] or 1)
        if share > 0:
            return est * (1 - share), basis + f", {100 * share:.0f} % trained"
    return est, basis


def projected_min(proto: Protocol, host: dict | None = None) -> tuple[float, dict[str, float]]:
    """Minutes the whole protocol of `proto` (its task and seeds, from nothing) takes as planned
    here (`host`: this host's runs first; None: any host's), and each stage key's minutes."""
    log, others = proto.task_log(), proto.other_tasks_log()
    total, per = 0.0, {}
    for stage in proto.stages():
        minutes = stage_estimate(stage, proto, log, host, others)[0]
        per.setdefault(stage.key, minutes)
        total += minutes
    return total, per
