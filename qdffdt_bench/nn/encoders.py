"""Observation encoders, registered as factories ``(obs_shape, embed_dim) -> module``.

Each module maps (..., *obs_shape) to (..., out_dim) features.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class Encoder(nn.Module):
    """What the networks ask of an encoder (a registered factory's module): it maps (..., *obs_shape) to
    (..., out_dim) features, ``obs_ndim`` being len(obs_shape)."""

    obs_ndim: int
    out_dim: int


class VectorEncoder(Encoder):
    """State vectors pass through unchanged (the branches embed them themselves)."""

    def __init__(self, obs_shape: tuple[int, ...], embed_dim: int):
        super().__init__()
        self.obs_ndim = len(obs_shape)
        self.out_dim = math.prod(obs_shape)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs.float().flatten(start_dim=obs.dim() - self.obs_ndim)


class NatureCNN(Encoder):
    """Nature-DQN trunk (32, 64, 64 channels; 8, 4, 3 kernels; strides 4, 2, 1; ReLU; Table 7),
    then Linear → embed_dim. Takes uint8 (or float 0-255) 4×84×84 stacks; divides by 255."""

    def __init__(self, obs_shape: tuple[int, ...], embed_dim: int):
        super().__init__()
        c, h, w = obs_shape
        self.obs_ndim = 3
        self.conv = nn.Sequential(
            nn.Conv2d(c, 32, 8, 4), nn.ReLU(),
            nn.Conv2d(32, 64, 4, 2), nn.ReLU(),
            nn.Conv2d(64, 64, 3, 1), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n = self.conv(torch.zeros(1, c, h, w)).shape[1]
        self.proj = nn.Linear(n, embed_dim)
        self.out_dim = embed_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        lead = obs.shape[: obs.dim() - 3]
        x = obs.reshape(-1, *obs.shape[-3:]).float() / 255.0
        return self.proj(self.conv(x)).reshape(*lead, self.out_dim)
