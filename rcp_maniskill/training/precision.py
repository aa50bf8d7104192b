"""The arithmetic precision of a run: bf16 autocast or fp32, chosen once at the run's first start."""

from __future__ import annotations

import dataclasses
from typing import Callable

import torch

import rcp_maniskill.system as system  # (as a module: tests replace its CPU probe)
from rcp_maniskill.config.train import TrainConfig


def resolve_amp(cfg: TrainConfig, recorded: str | None) -> TrainConfig:
    """`--amp auto` as the precision this run uses: the one its first start recorded (a run resumed on
    another CPU keeps its precision), else bf16 on CUDA or on a CPU with AMX / AVX512-BF16 (where bf16
    autocast is ~2.5x faster than fp32) and fp32 elsewhere (where it is emulated, ~3x slower)."""
    if cfg.amp != "auto":
        return cfg
    if recorded in ("none", "bf16"):
        return dataclasses.replace(cfg, amp=recorded)
    return dataclasses.replace(cfg, amp=system.auto_precision(cfg.device == "cuda" or system.cpu_has_native_bf16()))


def warn_if_emulated(cfg: TrainConfig, device: str, log: Callable[[str], None]) -> None:
    """Say so where bf16 runs on a CPU that emulates it (measured ~3x slower than fp32 there)."""
    if cfg.amp == "bf16" and str(device).startswith("cpu") and not system.cpu_has_native_bf16():
        log("warning: --amp bf16 on a CPU without AMX or AVX512-BF16 is emulated, ~3x slower than "
            "fp32 here: pass --amp none (bf16 and fp32 runs differ numerically; keep one per run)")


def autocast(cfg: TrainConfig) -> torch.autocast:
    """bf16 autocast when the run asks for it, else a no-op context."""
    if cfg.amp == "bf16":
        return torch.autocast(device_type=cfg.device, dtype=torch.bfloat16)
    return torch.autocast(device_type=cfg.device, enabled=False)
