"""The Robot-centric Pooling module (Sec. III.A) — one function per equation.

    (k, v)   = f_theta(x)                          eq. (1)-(3): ResNet -> LN -> W_k, W_v
    gamma(p) = (+)_l (sin 2^l pi p, cos 2^l pi p)  eq. (4)
    q        = Q(gamma(p))                         eq. (5)
    vec(s)   = softmax(q k^T / sqrt(d))            eq. (6)  IPA scores
    h        = softmax(q k^T / sqrt(d)) v          eq. (7)  context vector
    RcP(x,p) = 1_ij(argmax_ij s_ij)                eq. (8)  argmax mask
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def frequency_encoding(p: torch.Tensor, levels: int) -> torch.Tensor:
    """Eq. (4): `(B, P) -> (B, 2 L P)`, sin/cos of `2^l pi p` for l = 0 .. L-1."""
    freqs = (2.0 ** torch.arange(levels, device=p.device, dtype=p.dtype)) * math.pi  # (L,)
    angles = p[:, None, :] * freqs[None, :, None]  # (B, L, P)
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=1).flatten(1)


def ipa_scores(q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Eq. (6): image-proprioception alignment. `q (B, d)`, `k (B, hw, d) -> (B, hw)`, rows sum to 1."""
    logits = torch.einsum("bd,bnd->bn", q, k) / math.sqrt(q.shape[-1])
    return logits.softmax(dim=-1)


def context_vector(scores: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Eq. (7): `scores (B, hw)`, `v (B, hw, d) -> h (B, d)`."""
    return torch.einsum("bn,bnd->bd", scores, v)


def cross_context_vectors(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Eqs. (6)-(7) for every (query, image) pair of a batch: `q (B, d)`, `k, v (B, hw, d)` ->
    `h (B, B, d)` with `h[a, b]` the context vector of query `a` on image `b` (`h[a, a]` is eq. 7)."""
    logits = torch.einsum("ad,bnd->abn", q, k) / math.sqrt(q.shape[-1])
    return torch.einsum("abn,bnd->abd", logits.softmax(dim=-1), v)


def argmax_mask(scores: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Eq. (8): one-hot `(B, h, w)` of the highest IPA score. Not differentiable (no gradient)."""
    idx = scores.detach().argmax(dim=-1)
    return F.one_hot(idx, h * w).to(scores.dtype).view(-1, h, w)


def mlp(dims: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class KeyValueHead(nn.Module):
    """Eqs. (2)-(3): `(B, C, h, w) -> k, v (B, hw, d)` via LayerNorm and two projections."""

    def __init__(self, channels: int, dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(channels)
        self.w_k = nn.Linear(channels, dim, bias=False)
        self.w_v = nn.Linear(channels, dim, bias=False)

    def forward(self, feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.norm(feats.flatten(2).transpose(1, 2))  # (B, hw, C)
        return self.w_k(x), self.w_v(x)


class ProprioQuery(nn.Module):
    """Eqs. (4)-(5) and the mirrored decoder: `p (B, P) -> q (B, d)`; `decode(q) -> gamma(p)`."""

    def __init__(self, proprio_dim: int, dim: int, levels: int = 4, hidden: int = 256):
        super().__init__()
        self.levels = levels
        enc_dim = 2 * levels * proprio_dim
        self.query = mlp([enc_dim, hidden, dim])
        self.decoder = mlp([dim, hidden, enc_dim])

    def encode(self, p: torch.Tensor) -> torch.Tensor:
        return frequency_encoding(p, self.levels)

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        return self.query(self.encode(p))


def reconstruction_loss(decoded: torch.Tensor, encoded_p: torch.Tensor) -> torch.Tensor:
    """L_recon: MSE between the decoder's output and gamma(p) (the query's input)."""
    return F.mse_loss(decoded, encoded_p)
