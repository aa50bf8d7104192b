"""Benchmark: each stage's measured time in the stage logs of `rcp reproduce`, against its goal, and
the projected time of the whole protocol (2 tasks x 3 seeds) on this kind of host, per task.

    python benchmarks/protocol.py [--results results] [--profile cpu]

The projection is the one `rcp status` plans and `benchmark.md` prints (`Protocol.projected_min`):
a stage measured on this kind of host (AMX/AVX512-BF16 or not) at its latest runs, else scaled from
the other kind, else from the other task's log, else its goal.
Goal: no stage over 120 min on a 2-core host without AMX.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rcp_maniskill.reproduce import GOAL_MIN, Protocol, stage_minutes
from rcp_maniskill.report import STAGE_LIMIT_MIN
from rcp_maniskill.system import cpu_summary


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--results", type=Path, default=Path("results"))
    ap.add_argument("--profile", default="cpu")
    args = ap.parse_args()
    host = cpu_summary()
    tasks = {}
    for log in sorted(args.results.glob("*/stages.jsonl")):
        proto = Protocol(log.parent.name, [0], args.profile, results=args.results)
        same = [r for r in proto.task_log()
                if r.get("host", {}).get("native_bf16") == host["native_bf16"] and r.get("exit") == "ok"]
        stages = [dict(stage=r["stage"], minutes=round(stage_minutes(r), 1), goal_min=GOAL_MIN.get(r.get("key")),
                       precision=r.get("amp"), cpu=r.get("host", {}).get("model")) for r in same]
        total, per_stage = proto.projected_min(host["native_bf16"])
        tasks[proto.task] = dict(
            stages=stages, per_stage_estimate_min={k: round(v, 1) for k, v in per_stage.items()},
            projected_protocol_h=round(total / 60, 2),
            over_hard_limit=[s["stage"] for s in stages if s["minutes"] > STAGE_LIMIT_MIN])
    print(json.dumps(dict(host=host, profile=args.profile, tasks=tasks,
                          goals=dict(stage_max_min=STAGE_LIMIT_MIN, **GOAL_MIN)), indent=2))


if __name__ == "__main__":
    main()
