"""Benchmark: cost of a stored demo step vs. a raw rendered `env.step`, in the same run; and
`rcp collect --workers 2` with each worker's threads capped at its share of the cores against
the same with every worker keeping one torch and one lavapipe thread per core.

    python benchmarks/collect.py [--task ur5] [--demos 10] [--image-size 128] [--parallel-demos 16]

Goals: <= 1.3x the raw cost per stored step; capping the threads is not slower (>= 1.0x).
The ratios, not the absolute rates, are the numbers to compare across machines (this one is noisy).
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
    ap.add_argument("--parallel-demos", type=int, default=16, help="demos per `collect --workers 2` variant (0: skip)")
    args = ap.parse_args()

    from rcp_maniskill.config.collect import CollectConfig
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
    parallel = compare_thread_caps(args.task, args.image_size, args.parallel_demos) if args.parallel_demos else None
    result = dict(task=args.task, image_size=args.image_size, demos=args.demos, stored_steps=steps,
                  raw_step_ms=1000 * raw, stored_step_ms=1000 * per_stored, ratio=per_stored / raw,
                  stored_steps_per_s=1 / per_stored, raw_steps_per_s=1 / raw, goal_ratio=1.3,
                  parallel=parallel)
    print(json.dumps(result, indent=2))


def compare_thread_caps(task: str, image_size: int, demos: int, workers: int = 2) -> dict:
    """Seconds of `collect(..., workers)` with the threads capped (the default) and oversubscribed."""
    import os

    import rcp_maniskill.system as system
    from rcp_maniskill.config.collect import CollectConfig
    from rcp_maniskill.demos.collect import collect

    cores = os.cpu_count() or 1
    cfg = CollectConfig(task=task, num_traj=demos, image_size=image_size, seed=321)
    seconds, capped_share = {}, system.threads_per_worker
    for name in ("oversubscribed", "capped"):
        # the workers are spawned: they receive the parent's thread count and environment
        system.threads_per_worker = (lambda w: cores) if name == "oversubscribed" else capped_share
        lp = os.environ.pop("LP_NUM_THREADS", None)
        if name == "oversubscribed":
            os.environ["LP_NUM_THREADS"] = str(cores)
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            collect(cfg, Path(d) / "demos", workers=workers)
            seconds[name] = time.perf_counter() - t0
        os.environ.pop("LP_NUM_THREADS", None)
        if lp is not None:
            os.environ["LP_NUM_THREADS"] = lp
    system.threads_per_worker = capped_share
    return dict(workers=workers, demos=demos, cores=cores, capped_s=seconds["capped"],
                oversubscribed_s=seconds["oversubscribed"], speedup=seconds["oversubscribed"] / seconds["capped"],
                goal_speedup=1.0)


if __name__ == "__main__":
    main()
