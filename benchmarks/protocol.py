"""Benchmark: each stage's measured time in the stage logs of `rcp reproduce`, against its goal, and
the projected time of the whole protocol (2 tasks x 3 seeds) on this kind of host.

    python benchmarks/protocol.py [--results results]

Stages not yet measured on a host of this kind (AMX/AVX512-BF16 or not) count at their goal.
Goal: no stage over 120 min on a 2-core host without AMX.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rcp_maniskill.reproduce import GOAL_MIN, projected_protocol_min, read_stage_log, stage_minutes
from rcp_maniskill.system import cpu_summary

HARD_LIMIT_MIN = 120.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--results", type=Path, default=Path("results"))
    args = ap.parse_args()
    host = cpu_summary()
    records = [r for log in sorted(args.results.glob("*/stages.jsonl")) for r in read_stage_log(log)]
    same = [r for r in records if r.get("host", {}).get("native_bf16") == host["native_bf16"] and r.get("exit") == "ok"]
    stages = [dict(stage=r["stage"], task=r.get("task"), minutes=round(stage_minutes(r), 1),
                   goal_min=GOAL_MIN.get(r.get("key")), precision=r.get("amp"), cpu=r.get("host", {}).get("model"))
              for r in same]
    total, per_stage = projected_protocol_min(records, host["native_bf16"])
    print(json.dumps(dict(
        host=host, stages=stages, per_stage_estimate_min={k: round(v, 1) for k, v in per_stage.items()},
        projected_protocol_h=round(total / 60, 2),
        over_hard_limit=[s["stage"] for s in stages if s["minutes"] > HARD_LIMIT_MIN],
        goals=dict(stage_max_min=HARD_LIMIT_MIN, **GOAL_MIN)), indent=2))


if __name__ == "__main__":
    main()
