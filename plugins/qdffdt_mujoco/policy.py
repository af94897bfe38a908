"""The committed SAC actors, loaded without stable-baselines3 (collection needs only torch).

SB3's SAC actor is ``latent_pi`` (Linear → ReLU → Linear → ReLU, 256 units), then ``mu`` and
``log_std`` heads; actions are tanh(mu) (deterministic) or tanh(mu + σ·ε) with
σ = exp(clip(log_std, −20, 2)) (stochastic, as SB3's ``predict`` samples by default), computed the
way SB3's ``predict`` computes them (batched, then unscaled), so deterministic rollouts match it
bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn


class SACActor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256):
        super().__init__()
        self.latent_pi = nn.Sequential(nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.mu = nn.Linear(hidden, act_dim)
        self.log_std = nn.Linear(hidden, act_dim)

    @classmethod
    def load(cls, path: str | Path) -> SACActor:
        state = torch.load(path, map_location="cpu", weights_only=True)
        state = {k: v for k, v in state.items() if not k.startswith("features_extractor")}
        actor = cls(state["latent_pi.0.weight"].shape[1], state["mu.weight"].shape[0],
                    state["latent_pi.0.weight"].shape[0])
        actor.load_state_dict(state)
        return actor.eval()

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool, rng: np.random.Generator | None = None) -> np.ndarray:
        x = torch.as_tensor(obs, dtype=torch.float32)
        single = x.dim() == 1
        # batch a single observation as SB3's predict does: (1, d) takes the same matmul path, so rollouts
        # reproduce the recorded scores (in chaotic walkers a 1e-8 difference changes the episode)
        h = self.latent_pi(x[None] if single else x)
        mu = self.mu(h)
        if not deterministic:
            std = self.log_std(h).clamp(-20, 2).exp()
            eps = torch.as_tensor(rng.normal(size=mu.shape), dtype=torch.float32)
            mu = mu + std * eps
        out = torch.tanh(mu).numpy()
        # SB3's unscale_action to the env's bounds (all three envs: [-1, 1]); the float32 round trip
        # a ↦ −1 + 0.5·(a + 1)·2 is kept on purpose: it is what the recorded scores were measured with
        low, high = np.float32(-1.0), np.float32(1.0)
        out = low + (np.float32(0.5) * (out + np.float32(1.0)) * (high - low))
        return out[0] if single else out
