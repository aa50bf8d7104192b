"""Benchmark: two speed levers of a training step, each a ratio of variants timed in one run.

    python benchmarks/levers.py [--methods ssm rcp_policy] [--rounds 12] [--precision fp32|bf16|both]

- memory format: the `cpu` profile's channels-last activations and weights against PyTorch's
  default NCHW layout (oneDNN's convolutions prefer the first);
- `torch.compile` (inductor, fusing the elementwise ops around each convolution) against eager.

Each variant is its own agent (same initial weights) with its own AdamW; a round runs one step of
each, in turn, so a busy neighbour slows every variant alike. The ratio is the median over rounds
of each variant's step time over the profile's (channels-last, eager), so > 1 means slower.
Compilation (tens of seconds) is done before the rounds and reported apart.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from rcp_maniskill.models.agents import build_agent
from rcp_maniskill.system import cpu_has_native_bf16
from rcp_maniskill.config.train import TrainConfig
from train import synthetic_batch, training_step  # benchmarks/train.py, beside this script

VARIANTS = ("channels_last", "nchw", "compiled")


def build_variants(method: str, stage: str, cfg: TrainConfig, amp: bool) -> dict[str, tuple]:
    """Per variant: (its step function, the batch it runs on, compile seconds)."""
    out = {}
    for name in VARIANTS:
        torch.manual_seed(0)
        mcfg = cfg.model_config(proprio_dim=15)
        mcfg.method, mcfg.stage = method, stage
        agent = build_agent(mcfg)
        channels_last = name != "nchw"
        if channels_last:
            agent = agent.to(memory_format=torch.channels_last)
        batch = synthetic_batch(method, cfg.batch_size, cfg.image_size, 15, channels_last=channels_last)
        forward = torch.compile(agent) if name == "compiled" else agent
        step = training_step(agent, forward, batch, amp)
        t = time.perf_counter()
        step()  # warm-up (compiles the forward and backward graphs of the compiled one)
        step()
        out[name] = (step, time.perf_counter() - t)
    return out


def bench(name: str, cfg: TrainConfig, amp: bool, rounds: int) -> dict:
    method, stage = {"rcp_policy": ("rcp", "policy"), "rcp_encoder": ("rcp", "encoder")}.get(name, (name, "joint"))
    variants = build_variants(method, stage, cfg, amp)
    times: dict[str, list[float]] = {v: [] for v in VARIANTS}
    for _ in range(rounds):
        for v, (step, _) in variants.items():
            t = time.perf_counter()
            step()
            times[v].append(time.perf_counter() - t)
    base = times["channels_last"]
    ratio = {v: statistics.median(t / b for t, b in zip(times[v], base)) for v in VARIANTS if v != "channels_last"}
    return dict(method=name, amp="bf16" if amp else "fp32", rounds=rounds,
                samples_per_s={v: cfg.batch_size / statistics.median(t) for v, t in times.items()},
                step_over_channels_last=ratio, compile_s=variants["compiled"][1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--methods", nargs="+", default=["ssm", "rcp_policy"], help="ssm r3m rcp rcp_encoder rcp_policy")
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--precision", choices=("fp32", "bf16", "both", "auto"), default="auto",
                    help="auto: the one `--amp auto` trains in on this CPU")
    args = ap.parse_args()
    precision = ("bf16" if cpu_has_native_bf16() else "fp32") if args.precision == "auto" else args.precision
    amps = {"fp32": (False,), "bf16": (True,), "both": (False, True)}[precision]
    cfg = TrainConfig.from_profile("cpu")
    rows = [bench(m, cfg, amp, args.rounds) for amp in amps for m in args.methods]
    print(json.dumps(dict(profile="cpu", batch_size=cfg.batch_size, image_size=cfg.image_size,
                          threads=torch.get_num_threads(), native_bf16=cpu_has_native_bf16(), results=rows), indent=2))


if __name__ == "__main__":
    main()
