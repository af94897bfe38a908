"""The V network (Eq. 2), the alpha network (Eq. 3) and twin critics (Eq. 7), App. A.2."""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import torch
from torch import nn

from .encoders import Encoder
from .layers import mlp


class VNetwork(nn.Module):
    """V_ψ(s): 3-layer ReLU MLP → scalar."""

    def __init__(self, encoder: Encoder, hidden: int):
        super().__init__()
        self.encoder = encoder
        self.net = mlp(encoder.out_dim, hidden, 1, 3, "relu")

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.encoder(obs)).squeeze(-1)


class AlphaNetwork(nn.Module):
    """α_ω(s) ∈ (0, 1): Linear → ReLU → Linear → sigmoid. The last layer starts at zero weights and
    bias +5, so α_ω ≈ 0.9933 everywhere at initialisation (§5.1.1)."""

    def __init__(self, encoder: Encoder, hidden: int, init_bias: float = 5.0):
        super().__init__()
        self.encoder = encoder
        self.net = mlp(encoder.out_dim, hidden, 1, 2, "relu")
        last = cast(nn.Linear, self.net[-1])  # mlp() ends with its output Linear
        nn.init.zeros_(last.weight)
        nn.init.constant_(last.bias, init_bias)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(self.encoder(obs))).squeeze(-1)


class Critic(nn.Module):
    """Q_φ(s, a): ``layers``-layer Mish MLP. Continuous: on [f(s), a] → scalar; discrete: f(s) → Q(s, ·)."""

    def __init__(self, encoder: Encoder, action_dim: int, discrete: bool, hidden: int, layers: int):
        super().__init__()
        self.encoder, self.discrete = encoder, discrete
        in_dim = encoder.out_dim + (0 if discrete else action_dim)
        self.net = mlp(in_dim, hidden, action_dim if discrete else 1, layers, "mish")

    def forward(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        f = self.encoder(obs)
        if self.discrete:
            return self.net(f)  # (..., n_actions)
        if action is None:
            raise TypeError("a continuous-action critic needs the action")
        return self.net(torch.cat([f, action], dim=-1)).squeeze(-1)


class TwinCritic(nn.Module):
    def __init__(self, make_encoder: Callable[[], Encoder], action_dim: int, discrete: bool, hidden: int,
                 layers: int):
        super().__init__()
        self.q1 = Critic(make_encoder(), action_dim, discrete, hidden, layers)
        self.q2 = Critic(make_encoder(), action_dim, discrete, hidden, layers)

    def forward(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        return self.q1(obs, action), self.q2(obs, action)

    def min(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        q1, q2 = self(obs, action)
        return torch.minimum(q1, q2)
