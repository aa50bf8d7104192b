"""Randomised backgrounds for RcP's crop-and-paste pairs.

The collection's robot-free backgrounds are renders of one table under one light: pasted as they
are, the two images of a contrastive pair share their background as much as their robot, and
InfoNCE can match a pair by its background cells (the static-background shortcut). Drawing every
pasted image's background afresh here (flipped, shifted, recoloured far beyond the policy's
jitter, or replaced by a procedural texture) leaves the robot as the one thing a pair shares.

Images are `(N, 3, H, W)` float in [0, 1]; every random choice draws from the generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from rcp_maniskill.data.augment import ColorJitter, random_shift


def _strong_jitter() -> ColorJitter:
    return ColorJitter(brightness=0.6, contrast=0.6, saturation=0.8, hue=0.5)


@dataclass(frozen=True)
class BackgroundRandomizer:
    """`(M, 3, H, W)` backgrounds -> `(n, 3, H, W)` fresh ones: a random background of the
    collection, flipped left-right half the time, shifted by up to `max_shift` of its size and
    colour-jittered (`jitter`: up to half a turn of hue); with probability `texture_prob` a
    procedural texture instead (`procedural_textures`)."""

    texture_prob: float = 0.5
    max_shift: float = 0.15
    jitter: ColorJitter = field(default_factory=_strong_jitter)

    def __call__(self, backgrounds: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
        idx = torch.randint(0, len(backgrounds), (n,), generator=gen)
        x = backgrounds[idx].clone()
        flip = torch.rand(n, generator=gen) < 0.5
        x[flip] = x[flip].flip(-1)
        x = self.jitter(random_shift(x, self.max_shift, gen), gen)
        textures = procedural_textures(n, x.shape[-2], x.shape[-1], gen)
        use = (torch.rand(n, generator=gen) < self.texture_prob)[:, None, None, None]
        return torch.where(use, textures, x)


def procedural_textures(n: int, h: int, w: int, gen: torch.Generator, noise: float = 0.05) -> torch.Tensor:
    """`(n, 3, h, w)` in [0, 1]: a random colour grid of 2 x 2 to 16 x 16 cells (a power of two per
    image), smoothly upsampled, plus per-pixel noise of std `noise`: colours and blobs of every
    scale, none of them the table's."""
    out = torch.empty(n, 3, h, w)
    cells = 2 ** torch.randint(1, 5, (n,), generator=gen)
    for i in range(n):
        g = int(cells[i])
        grid = torch.rand(1, 3, g, g, generator=gen)
        out[i] = F.interpolate(grid, size=(h, w), mode="bilinear", align_corners=False)[0]
    out += noise * torch.randn(n, 3, h, w, generator=gen)
    return out.clamp_(0.0, 1.0)
