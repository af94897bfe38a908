"""The behaviour-cloning policy behind pen-cloned (D4RL v1: "a BC policy trained on the demonstrations,
its noisy rollouts mixed 50/50 with them").

An MLP a = tanh(f(ŝ)) on standardised states, trained by mean-squared error on the demonstrations' actions
(D4RL's v1 used an MLP BC policy too; sizes here are ours: 2 × 256, Adam 1e-3, full batches of 256). The
file holds the weights, the state normaliser and how it was trained; ``act`` adds N(0, σ²) noise for the
cloned rollouts.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import nn


class BCPolicy(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, act_dim), nn.Tanh())
        self.register_buffer("mean", torch.zeros(obs_dim))
        self.register_buffer("std", torch.ones(obs_dim))
        self.info: dict = {}

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net((obs - self.mean) / self.std)

    @torch.no_grad()
    def act(self, obs: np.ndarray, noise: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
        a = self(torch.as_tensor(np.asarray(obs, np.float32))[None])[0].numpy()
        if noise > 0:
            a = a + (rng or np.random.default_rng()).normal(0.0, noise, a.shape)
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def save(self, path: Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save({"state_dict": self.state_dict(), "obs_dim": self.mean.numel(),
                    "act_dim": self.net[-2].out_features, "hidden": self.net[0].out_features,
                    "info": json.dumps(self.info)}, tmp)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> BCPolicy:
        ck = torch.load(path, map_location="cpu", weights_only=True)
        pol = cls(ck["obs_dim"], ck["act_dim"], ck["hidden"])
        pol.load_state_dict(ck["state_dict"])
        pol.info = json.loads(ck["info"])
        pol.eval()
        return pol


def train_bc(obs: np.ndarray, actions: np.ndarray, steps: int = 5000, batch: int = 256, lr: float = 1e-3,
             seed: int = 0) -> BCPolicy:
    """min_θ E‖π_θ(s) − a‖² over the demonstrations' (s, a) pairs."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    x, y = torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(actions, dtype=torch.float32)
    pol = BCPolicy(x.shape[1], y.shape[1])
    pol.mean.copy_(x.mean(0))
    pol.std.copy_(x.std(0).clamp_min(1e-3))
    opt = torch.optim.Adam(pol.parameters(), lr=lr)
    for _ in range(steps):
        idx = torch.randint(len(x), (batch,), generator=g)
        loss = ((pol(x[idx]) - y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    pol.info = {"steps": steps, "batch": batch, "lr": lr, "seed": seed, "pairs": len(x),
                "final_mse": float(((pol(x) - y) ** 2).mean().detach())}
    pol.eval()
    return pol
