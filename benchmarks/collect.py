"""Benchmark: cost of a stored demo step vs. a raw rendered `env.step`, in the same run.

    python benchmarks/collect.py [--task ur5] [--demos 10] [--image-size 128]

Goal: <= 1.3x the raw cost per stored step. The ratio, not the absolute rate, is the
number to compare across machines (this one is noisy).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np


def main() -> None:
    warnings.filterwarnings("ignore")
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="ur5")
    ap.add_argument("--demos", type=int, default=10)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--raw-steps", type=int, default=200)
    args = ap.parse_args()

    from rcp_maniskill.config import CollectConfig
    from rcp_maniskill.demos.collect import generate_parts, make_collect_env

    cfg = CollectConfig(task=args.task, num_traj=args.demos, image_size=args.image_size, seed=123)
    env = make_collect_env(cfg)
    env.reset(seed=0)
    zero = np.zeros(6, np.float32)
    for _ in range(5):
        env.step(zero)
    t0 = time.perf_counter()
    for _ in range(args.raw_steps):
        env.step(zero)
    raw = (time.perf_counter() - t0) / args.raw_steps
    env.close()

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        generate_parts(cfg, Path(d), list(range(args.demos)))
        total = time.perf_counter() - t0
        import h5py

        steps = 0
        for p in Path(d, "parts").glob("traj_*.h5"):
            with h5py.File(p, "r") as f:
                steps += len(f["traj/actions"])
    per_stored = total / steps
    result = dict(task=args.task, image_size=args.image_size, demos=args.demos, stored_steps=steps,
                  raw_step_ms=1000 * raw, stored_step_ms=1000 * per_stored, ratio=per_stored / raw,
                  stored_steps_per_s=1 / per_stored, raw_steps_per_s=1 / raw, goal_ratio=1.3)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
