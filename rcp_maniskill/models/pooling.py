"""Pooling heads of the baselines: robomimic-style spatial softmax and global average pooling."""

from __future__ import annotations

import torch
import torch.nn as nn


class SpatialSoftmax(nn.Module):
    """`(B, C, h, w) -> (B, 2K)`: 1x1 conv to K keypoint maps, softmax with a learnable temperature,
    expected (x, y) in [-1, 1] per keypoint (Finn et al. 2016; robomimic's `SpatialSoftmax`)."""

    def __init__(self, channels: int, num_kp: int = 32, temperature: float = 1.0):
        super().__init__()
        self.keypoints = nn.Conv2d(channels, num_kp, kernel_size=1)
        self.log_temperature = nn.Parameter(torch.tensor(float(temperature)).log())
        self.num_kp = num_kp

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        b, _, h, w = feats.shape
        logits = self.keypoints(feats).flatten(2) / self.log_temperature.exp()  # (B, K, hw)
        attn = logits.softmax(-1)
        ys = torch.linspace(-1, 1, h, device=feats.device, dtype=attn.dtype)
        xs = torch.linspace(-1, 1, w, device=feats.device, dtype=attn.dtype)
        gy, gx = torch.meshgrid(ys, xs, indexing="ij")
        ex = (attn * gx.reshape(1, 1, -1)).sum(-1)
        ey = (attn * gy.reshape(1, 1, -1)).sum(-1)
        return torch.stack([ex, ey], dim=-1).flatten(1)


class GlobalAvgPool(nn.Module):
    """`(B, C, h, w) -> (B, C)`: R3M's pooling."""

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return feats.mean(dim=(2, 3))
