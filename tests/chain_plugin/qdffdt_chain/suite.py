"""The chain suite: s0 .. s4 in a line, start at s0, action 1 = right, 0 = left (clipped at s0).

Reaching the last state ends the episode with reward 1 and ``info["success"] = True``; episodes
are cut after 20 steps. Observations are one-hot, actions discrete.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from qdffdt_bench.plugin import Suite

ENV_ID = "qdffdt_chain/Chain-v0"
N_STATES = 5
MAX_STEPS = 20


class ChainEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, n_states: int = N_STATES, render_mode: str | None = None):
        self.n_states = n_states
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(0.0, 1.0, (n_states,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.state = 0

    def _obs(self) -> np.ndarray:
        obs = np.zeros(self.n_states, np.float32)
        obs[self.state] = 1.0
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = 0
        return self._obs(), {"success": False}

    def step(self, action):
        if int(action) == 1:
            self.state += 1
        else:
            self.state = max(self.state - 1, 0)
        success = self.state == self.n_states - 1
        return self._obs(), float(success), success, False, {"success": success}


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="qdffdt_chain.suite:ChainEnv", max_episode_steps=MAX_STEPS)


class ChainOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    p_right: float = Field(gt=0.0, lt=1.0)  # the behaviour policy's probability of moving right


def noisy_policy(rng: np.random.Generator, p_right: float) -> int:
    return int(rng.random() < p_right)


def episode_succeeded(observations: np.ndarray) -> bool:
    """The rule of ``info["success"]``: the episode's last state is the end of the chain."""
    return bool(np.asarray(observations)[-1, N_STATES - 1] > 0.5)


class ChainSuite(Suite):
    name = "chain"
    spec_path = Path(__file__).with_name("chain.toml")
    options_model = ChainOptions

    def make_env(self, spec, render_mode=None):
        return gym.make(ENV_ID)

    def collect(self, spec, steps, seed, progress=None):
        from qdffdt_bench.plugin import Trajectory, write_minari

        p_right = self.options(spec).p_right
        rng = np.random.default_rng(seed)
        env = gym.make(ENV_ID)
        trajectories, n = [], 0
        episode = 0
        # progress: None, or an object with rich.progress.Progress's add_task/update (found by trial)
        task = progress.add_task("collect chain", total=steps) if progress is not None else None
        while n < steps:
            obs, _ = env.reset(seed=seed + episode)
            episode += 1
            observations, actions, rewards = [obs], [], []
            terminated = truncated = False
            while not (terminated or truncated):
                action = noisy_policy(rng, p_right)
                obs, reward, terminated, truncated, _ = env.step(action)
                observations.append(obs)
                actions.append(action)
                rewards.append(reward)
            trajectories.append(Trajectory(
                np.asarray(observations, np.float32), np.asarray(actions, np.int64),
                np.asarray(rewards, np.float32), bool(terminated)))
            n += len(actions)
            if task is not None:
                progress.update(task, completed=min(n, steps))
        write_minari(
            spec.data.dataset_id, trajectories, env,
            algorithm_name=f"noisy-right-p{p_right}",
            description=f"5-state chain, behaviour: right with probability {p_right}",
            provenance={"stand_in": True, "behavior_policy": f"right with probability {p_right}",
                        "seed": seed, "steps": n, "episodes": len(trajectories)},
            ref_min_score=0.0, ref_max_score=1.0, eval_env=gym.make(ENV_ID), seed=seed)

    def episode_successes(self, spec, dataset):
        return np.array([episode_succeeded(t.observations) for t in dataset.trajectories], bool)

    def behavior_score(self, spec):
        p_right = self.options(spec).p_right
        rng = np.random.default_rng(spec.data.collect_seed + 1)
        env = gym.make(ENV_ID, max_episode_steps=spec.eval.horizon)
        wins = 0
        for episode in range(spec.eval.episodes):
            env.reset(seed=episode)
            done, info = False, {}
            while not done:
                _, _, term, trunc, info = env.step(noisy_policy(rng, p_right))
                done = term or trunc
            wins += bool(info.get("success", False))
        return {"behavior": 100.0 * wins / spec.eval.episodes}
