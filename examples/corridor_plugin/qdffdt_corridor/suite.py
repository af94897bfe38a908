"""A 1-D corridor: the agent at x ∈ [-1, 1] moves by 0.1·a per step (a ∈ [-1, 1]) and is rewarded
1 − |x − 1| each step; episodes last 20 steps. The behaviour data is a noisy walk to the right."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pydantic import BaseModel, ConfigDict, Field

from qdffdt_bench.plugin import Suite, Trajectory, write_minari


class CorridorEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, horizon: int = 20, render_mode: str | None = None):
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.horizon, self.render_mode = horizon, render_mode

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(-1, 0)), 0
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x = float(np.clip(self.x + 0.1 * float(np.clip(action, -1, 1)[0]), -1, 1))
        self.t += 1
        return np.array([self.x], np.float32), 1.0 - abs(self.x - 1.0), False, self.t >= self.horizon, {}

    def render(self):
        """A 16×64 strip with the agent as a white column (``evaluate --video``)."""
        frame = np.zeros((16, 64, 3), np.uint8)
        frame[:, int(round((self.x + 1.0) / 2.0 * 63))] = 255
        return frame


class CorridorOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    behavior_noise: float = Field(ge=0)
    """Std of the Gaussian noise on the behaviour policy's action (mean +0.3)."""


class CorridorSuite(Suite):
    name = "corridor"
    spec_path = Path(__file__).with_name("corridor.toml")
    options_model = CorridorOptions

    def __init__(self) -> None:
        if "qdffdt_corridor/Corridor-v0" not in gym.registry:
            gym.register("qdffdt_corridor/Corridor-v0", entry_point="qdffdt_corridor.suite:CorridorEnv")

    def make_env(self, spec, render_mode=None) -> gym.Env:
        return CorridorEnv(render_mode=render_mode)

    def collect(self, spec, steps: int, seed: int, progress=None) -> None:
        rng, env, trajs = np.random.default_rng(seed), CorridorEnv(), []
        noise = self.options(spec).behavior_noise
        for ep in range(max(1, steps // env.horizon)):
            obs, acts, rews = [env.reset(seed=seed + ep)[0]], [], []
            for _ in range(env.horizon):
                a = np.clip(0.3 + noise * rng.normal(size=1), -1, 1).astype(np.float32)
                o, r, *_ = env.step(a)
                obs.append(o)
                acts.append(a)
                rews.append(r)
            trajs.append(Trajectory(np.stack(obs), np.stack(acts), np.array(rews, np.float32), False))
        write_minari(spec.data.dataset_id, trajs, gym.make("qdffdt_corridor/Corridor-v0"),
                     algorithm_name="noisy walk right", description="corridor example data",
                     provenance={"stand_in": False, "behavior_policy": "a = 0.3 + N(0, noise²)",
                                 "seed": seed, "steps": steps})
