"""What `rcp status` prints: each stage done, next or left, how far, and its expected minutes here."""

from __future__ import annotations

from rcp_maniskill.protocol.currency import gate_verdict, progress
from rcp_maniskill.protocol.estimate import remaining_estimate
from rcp_maniskill.protocol.stages import Protocol
from rcp_maniskill.system import cpu_summary


def status_rows(proto: Protocol) -> tuple[list[str], float]:
    """One row per stage (done / next / left, amount, expected minutes and whether they are measured
    or a default) and the minutes left in all, on this host. A gate reads "passed", "not met" (its
    cells are there and miss the bar) or "not run" (a cell it checks is not there yet)."""
    host = cpu_summary()
    log, others = proto.task_log(), proto.other_tasks_log()
    stages = proto.stages()
    cols, left_min, marked = [], 0.0, False
    for stage in stages:
        done, total, unit = progress(stage, proto, stages)
        finished = done >= total
        state = "done" if finished else ("left" if marked else "next")
        marked |= not finished
        amount = gate_verdict(proto, stage.seed) if stage.is_check else f"{done}/{total} {unit}".strip()
        when = ""
        if not finished:
            est, basis = remaining_estimate(stage, proto, stages, log, host, (done, total, unit), others)
            left_min += est
            when = f"~{est:.0f} min ({basis})"
        cols.append((state, stage.name, amount, when))
    width = max([28] + [len(c[2]) for c in cols])  # (a run's folder in the amount: the column widens)
    return [f"{state:<4}  {name:<24} {amount:<{width}} {when}".rstrip() for state, name, amount, when in cols], left_min
