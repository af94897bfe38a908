"""A small suite that exists only for the core's tests (the "fork"), so they depend on no plugin.

The MDP: from the start, action 0 takes the upper branch and action 1 the lower one; each branch is
``branch_len`` corridor cells (either action moves on), after which the upper branch always reaches
the goal (reward ``reward_goal``) and the lower one reaches the goal with action 0 and the pit
(reward 0) with action 1. ``info["success"]`` marks reaching the goal. The data hold only
start-upper-…-goal and start-lower-…-pit, ``copies`` of each (actions in the corridors drawn
uniformly), so the start has two returns-to-go and every other cell one: what Eq. 3 needs to lower
α̂ somewhere and not elsewhere. Observations are one-hot cells, or 4×84×84 frames with the cell's
index drawn as a bright column (``observation = "image"``), so the CNN path runs too.

Registered by the fixtures in ``tests/conftest.py`` into a fresh registry (no entry point).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pydantic import BaseModel, ConfigDict, Field

from qdffdt_bench.contract.suite import Suite
from qdffdt_bench.data.minari_io import write_minari
from qdffdt_bench.data.trajectories import Trajectory

ENV_ID = "qdffdt_fake/Fork-v0"


class ForkEnv(gym.Env):
    """Cells: 0 start, 1..L upper branch, L+1..2L lower branch, 2L+1 goal, 2L+2 pit."""

    metadata = {"render_modes": []}

    def __init__(self, branch_len: int = 2, reward_goal: float = 1.0, observation: str = "onehot"):
        self.L, self.reward_goal, self.observation = branch_len, reward_goal, observation
        self.n = 2 * branch_len + 3
        self.goal, self.pit = self.n - 2, self.n - 1
        self.observation_space = spaces.Box(0, 255, (4, 84, 84), np.uint8) if observation == "image" else \
            spaces.Box(0.0, 1.0, (self.n,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.cell = 0

    def obs(self) -> np.ndarray:
        if self.observation == "image":
            img = np.zeros((4, 84, 84), np.uint8)
            img[:, :, 6 * self.cell:6 * self.cell + 6] = 255
            return img
        return np.eye(self.n, dtype=np.float32)[self.cell]

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cell = 0
        return self.obs(), {}

    def step(self, action):
        c, L = self.cell, self.L
        if c == 0:
            nxt = 1 if int(action) == 0 else L + 1
        elif c == L:  # end of the upper branch
            nxt = self.goal
        elif c == 2 * L:  # end of the lower branch: the decision
            nxt = self.goal if int(action) == 0 else self.pit
        else:
            nxt = c + 1
        self.cell = nxt
        done = nxt in (self.goal, self.pit)
        reward = self.reward_goal if nxt == self.goal else 0.0
        return self.obs(), reward, done, False, ({"success": nxt == self.goal} if done else {})


class ForkOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    branch_len: int = Field(ge=1)
    reward_goal: float
    copies: int = Field(gt=0)
    observation: Literal["onehot", "image"]


def fork_trajectories(o: ForkOptions, rng: np.random.Generator) -> list[Trajectory]:
    """``copies`` × start-upper-…-goal and × start-lower-…-pit."""
    env, trajs = ForkEnv(o.branch_len, o.reward_goal, o.observation), []
    for first, last in [(0, 0), (1, 1)] * o.copies:
        obs, acts, rews = [env.reset()[0]], [], []
        for t in range(o.branch_len + 1):
            a = first if t == 0 else (last if t == o.branch_len else int(rng.integers(2)))
            ob, r, *_ = env.step(a)
            obs.append(ob)
            acts.append(a)
            rews.append(r)
        trajs.append(Trajectory(np.stack(obs), np.array(acts, np.int64), np.array(rews, np.float32), True))
    return trajs


class FakeSuite(Suite):
    name = "fake"
    spec_path = Path(__file__).with_name("fake.toml")
    options_model = ForkOptions

    def __init__(self) -> None:
        if ENV_ID not in gym.registry:
            gym.register(ENV_ID, entry_point="fake:ForkEnv")

    def make_env(self, spec, render_mode=None) -> gym.Env:
        o = self.options(spec)
        return ForkEnv(o.branch_len, o.reward_goal, o.observation)

    def episode_successes(self, spec, dataset) -> np.ndarray:
        """Reached the goal: the last reward is the goal's."""
        return np.array([t.rewards[-1] == self.options(spec).reward_goal for t in dataset.trajectories])

    def collect(self, spec, steps: int, seed: int, progress=None) -> None:
        o = self.options(spec)
        env = gym.make(ENV_ID, branch_len=o.branch_len, reward_goal=o.reward_goal, observation=o.observation)
        write_minari(spec.data.dataset_id, fork_trajectories(o, np.random.default_rng(seed)), env, eval_env=env,
                     algorithm_name="two fixed branches", description="the core tests' fork MDP",
                     provenance={"stand_in": True, "behavior_policy": "upper-goal and lower-pit", "seed": seed},
                     seed=seed)


def register(registry) -> None:
    registry.suites.add("fake", FakeSuite)
