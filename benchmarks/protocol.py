"""Benchmark: each stage's measured time in the stage logs of `rcp reproduce` on this host, against
its default, and the projected time of each task's whole protocol (its default seeds, from nothing).

    python benchmarks/protocol.py [--results results] [--profile cpu]

The projection is the one `rcp status` plans and `benchmark.md` prints (`estimate.projected_min`):
each stage the median of this host's finished runs, else of any host's, else of the other tasks'
logs, else its default (`estimate.DEFAULT_MIN`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rcp_maniskill.config.choices import SEEDS
from rcp_maniskill.protocol.estimate import DEFAULT_MIN, projected_min
from rcp_maniskill.protocol.stage_log import host_id, stage_minutes
from rcp_maniskill.protocol.stages import Protocol
from rcp_maniskill.system import cpu_summary


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--results", type=Path, default=Path("results"))
    ap.add_argument("--profile", default="cpu")
    args = ap.parse_args()
    host = cpu_summary()
    tasks = {}
    for log in sorted(args.results.glob("*/stages.jsonl")):
        proto = Protocol(log.parent.name, list(SEEDS), args.profile, results=args.results)
        here = [r for r in proto.task_log() if host_id(r.get("host", {})) == host_id(host) and r.get("exit") == "ok"]
        stages = [dict(stage=r["stage"], minutes=round(stage_minutes(r), 1), default_min=DEFAULT_MIN.get(r.get("key")),
                       precision=r.get("amp")) for r in here]
        total, per_stage = projected_min(proto, host)
        tasks[proto.task] = dict(stages=stages, per_stage_estimate_min={k: round(v, 1) for k, v in per_stage.items()},
                                 projected_protocol_h=round(total / 60, 2))
    print(json.dumps(dict(host=host, profile=args.profile, tasks=tasks, defaults=DEFAULT_MIN), indent=2))


if __name__ == "__main__":
    main()
