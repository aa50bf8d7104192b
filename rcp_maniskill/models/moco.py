"""MoCo pieces (He et al. 2020) as used by RcP (Sec. III.B): momentum update, queue, InfoNCE."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


@torch.no_grad()
def momentum_update(online: nn.Module, momentum_copy: nn.Module, m: float) -> None:
    """theta_bar <- m theta_bar + (1 - m) theta, for parameters; buffers (BN statistics) are copied.

    Uses torch's multi-tensor (`_foreach`) kernels: one call for all ~100 tensors of a ResNet18
    instead of a Python loop of small ones.
    """
    bars = list(momentum_copy.parameters())
    torch._foreach_mul_(bars, m)
    torch._foreach_add_(bars, [p.detach() for p in online.parameters()], alpha=1.0 - m)
    for b_bar, b in zip(momentum_copy.buffers(), online.buffers()):
        b_bar.copy_(b)


class NegativeQueue(nn.Module):
    """FIFO of the K most recent positive embeddings z+ (normalised), the negatives of InfoNCE."""

    def __init__(self, size: int, dim: int):
        super().__init__()
        self.register_buffer("z", F.normalize(torch.randn(size, dim), dim=1))
        self.register_buffer("ptr", torch.zeros((), dtype=torch.long))
        self.register_buffer("filled", torch.zeros((), dtype=torch.long))

    @torch.no_grad()
    def enqueue(self, z: torch.Tensor) -> None:
        """Write `z (B, d)` at the pointer (wrapping around), overwriting the oldest entries."""
        n, size = z.shape[0], self.z.shape[0]
        idx = (self.ptr + torch.arange(n, device=z.device)) % size
        self.z[idx] = z.detach().to(self.z.dtype)
        self.ptr.copy_((self.ptr + n) % size)
        self.filled.copy_(torch.clamp(self.filled + n, max=size))

    def negatives(self) -> torch.Tensor:
        """(K', d) copy of the entries written so far (all K once full); a copy, because the
        queue is overwritten in place after the loss that uses it is built."""
        k = int(self.filled)
        return self.z[:k].clone()


def info_nce(z: torch.Tensor, z_pos: torch.Tensor, negatives: torch.Tensor, tau: float,
             sample_negatives: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. (9): `-log exp(z.z+/tau) / (exp(z.z+/tau) + sum_i exp(z.z-_i/tau))`, averaged.

    `z, z_pos (B, d)` and `negatives (K, d)` (shared by every sample) must be L2-normalised;
    `sample_negatives (B, M, d)` are extra negatives of each sample alone. As in MoCo, the positive
    is part of the denominator (cross-entropy with the positive at index 0).
    """
    pos = (z * z_pos).sum(-1, keepdim=True)  # (B, 1)
    parts = [pos, z @ negatives.t()]  # (B, 1), (B, K)
    if sample_negatives is not None:
        parts.append(torch.einsum("bd,bmd->bm", z, sample_negatives))  # (B, M)
    logits = torch.cat(parts, dim=1) / tau
    return F.cross_entropy(logits, torch.zeros(len(z), dtype=torch.long, device=z.device))
