"""Benchmark: closed-loop evaluation steps/s vs. the raw cost (env step + render + one policy
forward) measured in the same run.

    python benchmarks/eval.py [--method rcp] [--episodes 4] [--distractor self]

Goal: <= 1.15x the raw cost per closed-loop step. The agent is freshly initialised with
the cpu profile's architecture (weights do not change the cost; episodes run to the step limit
with the convergence test disabled).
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
    ap.add_argument("--method", default="rcp")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--distractor", default="self")
    ap.add_argument("--loc", default="front")
    args = ap.parse_args()

    from rcp_maniskill.evaluate import Cell, Policy, make_eval_env, rollout, scene_seed
    from rcp_maniskill.config.eval import EvalConfig
    from rcp_maniskill.models.agents import build_agent
    from rcp_maniskill.checkpoints import save_checkpoint
    from rcp_maniskill.config.train import TrainConfig

    cfg = TrainConfig.from_profile("cpu", method=args.method)
    mcfg = cfg.model_config(proprio_dim=15)
    with tempfile.TemporaryDirectory() as d:
        ckpt = Path(d) / "checkpoint_best.pt"
        save_checkpoint(ckpt, build_agent(mcfg), None, 0, 0.0, cfg, mcfg)
        cell = Cell("ur5", args.method, 0, args.distractor, args.loc, 0.0)
        policy = Policy(ckpt, "ur5")
        env = make_eval_env("ur5", cell, policy.image_size)
        obs, _ = env.reset(seed=0)
        zero = np.zeros(6, np.float32)
        for _ in range(3):
            obs, *_ = env.step(zero)
            policy(obs)
        n = 60
        t = time.perf_counter()
        for _ in range(n):
            obs, *_ = env.step(zero)
        env_s = (time.perf_counter() - t) / n
        t = time.perf_counter()
        for _ in range(n):
            policy(obs)
        pol_s = (time.perf_counter() - t) / n
        # closed loop as `rcp eval` runs it (resets, clipping, convergence test), to the step limit
        ecfg = EvalConfig(episodes=args.episodes, max_steps=40, converge_k=10**9)
        t = time.perf_counter()
        recs = [rollout(env, policy, scene_seed(0, j), ecfg) for j in range(args.episodes)]
        total = time.perf_counter() - t
        env.close()
        t = time.perf_counter()
        make_eval_env("ur5", cell, policy.image_size).close()
        create_s = time.perf_counter() - t
    steps = sum(e["steps"] for e in recs)
    raw = env_s + pol_s
    print(json.dumps(dict(method=args.method, distractor=args.distractor, loc=args.loc, image_size=cfg.image_size,
                          env_step_ms=1000 * env_s, policy_ms=1000 * pol_s, raw_step_ms=1000 * raw,
                          closed_loop_step_ms=1000 * total / steps, closed_loop_steps=steps,
                          ratio=total / steps / raw, goal_ratio=1.15,
                          env_creation_s=create_s,
                          note="closed-loop time includes resets; env creation (once per cell) is reported apart"), indent=2))


if __name__ == "__main__":
    main()
