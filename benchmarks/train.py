"""Benchmark: training samples/s of rcp / ssm / r3m at the cpu profile, fp32 and bf16, plus the
bf16 matmul GFLOP/s of this machine measured in the same run.

    python benchmarks/train.py [--steps 6] [--batch-size 32] [--image-size 128]

Goals: RcP step <= 2.5x the SSM step; training at >= 15 % of the matmul peak of its precision.
The model step (forward + backward + AdamW, counted with torch's FlopCounterMode) is timed on
synthetic batches; `with_aug` adds the real augmentation pipeline (colour jitter, shift and, for
RcP, crop-and-paste pairs) on a synthetic dataset.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from rcp_maniskill.data.augment import PasteConfig, color_jitter, contrastive_batch, normalize, random_shift
from rcp_maniskill.models.agents import build_agent
from rcp_maniskill.config.choices import METHODS
from rcp_maniskill.config.train import TrainConfig


def matmul_gflops(dtype: torch.dtype, n: int = 2048, reps: int = 10) -> float:
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t) / 1e9


def synthetic_batch(method: str, b: int, size: int, p: int, channels_last: bool = True) -> dict:
    batch = dict(x=torch.randn(b, 3, size, size), p=torch.randn(b, p), a=torch.rand(b, 6) * 2 - 1)
    if method == "rcp":
        batch.update(x_anchor=torch.randn(b, 3, size, size), x_pos=torch.randn(b, 3, size, size))
        target = torch.zeros(b, size, size, dtype=torch.bool)
        target[:, size // 4: 3 * size // 4, size // 8: size // 2] = True
        batch.update(x_target=target, anchor_target=target)
    if not channels_last:
        return batch
    return {k: v.contiguous(memory_format=torch.channels_last) if v.dim() == 4 else v for k, v in batch.items()}


def training_step(agent, forward, batch: dict, amp: bool):
    """One trainer step as a function: `forward(batch)` (the agent, or a compiled wrapper of it),
    backward, AdamW (multi-tensor, as the trainer), RcP's momentum update."""
    opt = torch.optim.AdamW([p for p in agent.parameters() if p.requires_grad], lr=1e-4, foreach=True)

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            loss = forward(batch)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        agent.after_step()

    return step


def augment(method: str, b: int, size: int, gen: torch.Generator) -> None:
    """The per-batch augmentation work of the trainer, on synthetic frames and masks."""
    x = torch.rand(b, 3, size, size)
    masks = torch.zeros(b, size, size, dtype=torch.bool)
    masks[:, size // 4: 3 * size // 4, size // 8: size // 2] = True
    jitter = color_jitter()
    normalize(jitter(random_shift(x, 0.07, gen), gen))
    if method == "rcp":
        pair = contrastive_batch(x, masks, torch.rand(8, 3, size, size), x, masks, PasteConfig(), gen)
        normalize(jitter(pair["anchor"], gen)), normalize(jitter(pair["positive"], gen))


#: RcP's two stages (`--encoder-epochs`) as benchmark rows of their own.
STAGES = {"rcp_encoder": ("rcp", "encoder"), "rcp_policy": ("rcp", "policy")}


def bench(name: str, amp: bool, cfg: TrainConfig, steps: int) -> dict:
    torch.manual_seed(0)
    method, stage = STAGES.get(name, (name, "joint"))
    mcfg = cfg.model_config(proprio_dim=15)
    mcfg.method, mcfg.stage = method, stage
    agent = build_agent(mcfg).to(memory_format=torch.channels_last)
    step = training_step(agent, agent, synthetic_batch(method, cfg.batch_size, cfg.image_size, 15), amp)
    step()  # warm-up (and fill the queue)
    with FlopCounterMode(display=False) as counter:
        step()
    flops = counter.get_total_flops()
    t = time.perf_counter()
    for _ in range(steps):
        step()
    model_s = (time.perf_counter() - t) / steps
    gen = torch.Generator().manual_seed(0)
    t = time.perf_counter()
    for _ in range(max(2, steps // 2)):
        augment("ssm" if stage == "policy" else method, cfg.batch_size, cfg.image_size, gen)
    aug_s = (time.perf_counter() - t) / max(2, steps // 2)
    return dict(method=name, amp="bf16" if amp else "fp32", step_s=model_s,
                samples_per_s=cfg.batch_size / model_s, samples_per_s_with_aug=cfg.batch_size / (model_s + aug_s),
                gflop_per_step=flops / 1e9, achieved_gflops=flops / model_s / 1e9)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--image-size", type=int, default=None)
    ap.add_argument("--width", type=int, default=None)
    ap.add_argument("--output-stride", type=int, default=None)
    ap.add_argument("--precision", choices=("fp32", "bf16", "both"), default="both")
    ap.add_argument("--methods", nargs="+", default=list(METHODS),
                    help=f"{' '.join(METHODS)}, and rcp_encoder / rcp_policy: RcP's two stages")
    args = ap.parse_args()
    cfg = TrainConfig.from_profile("cpu", batch_size=args.batch_size, image_size=args.image_size, width=args.width,
                                   output_stride=args.output_stride)
    amps = {"fp32": (False,), "bf16": (True,), "both": (False, True)}[args.precision]
    # the peak only of the precisions asked for: bf16 matmuls are emulated (minutes) without AMX/AVX512-BF16
    peak = {name: matmul_gflops(dtype) for name, dtype, amp in (("fp32", torch.float32, False),
                                                                 ("bf16", torch.bfloat16, True)) if amp in amps}
    rows = [bench(m, amp, cfg, args.steps) for amp in amps for m in args.methods]
    by = {(r["method"], r["amp"]): r for r in rows}
    for r in rows:
        r["fraction_of_peak"] = r["achieved_gflops"] / peak[r["amp"]]
    summary = dict(
        profile="cpu", batch_size=cfg.batch_size, image_size=cfg.image_size, stop_at=cfg.stop_at, width=cfg.width,
        output_stride=cfg.output_stride, threads=torch.get_num_threads(), matmul_gflops=peak, results=rows,
        rcp_over_ssm_step={a: by[("rcp", a)]["step_s"] / by[("ssm", a)]["step_s"] for a in ("fp32", "bf16")
                           if ("rcp", a) in by and ("ssm", a) in by},
        goals=dict(rcp_over_ssm_step="<= 2.5", fraction_of_peak=">= 0.15"),
    )
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
