"""Atari from pixels: Pong, Breakout, Qbert, Seaquest on ALE/*-v5 (paper §6.2, App. C.3, Table 7).

Data without DQN-Replay: the scripted RAM players of ``players.py`` with ε-random actions,
collected with sticky actions on (as DQN-Replay was). A task's ``options.epsilon`` is either one
value (a tier) or ``[start, end]``, annealed linearly over the collected steps (the "replay-like"
mix: a learning curve from random play to the player's best). Stored as one 84×84 uint8 frame per
step in a real Minari dataset, losslessly (no JPEG), and stacked 4-deep at sample time
(``data.frame_stack = 4``): 84·84 B per step, ~706 MB per 100k steps (Minari's HDF5 writer does not
compress). Users with DQN-Replay's Dopamine buffers set ``options.dqn_replay_dir`` (``dqn_replay.py``).

Rewards: stored raw; with ``options.clip_rewards`` the agent's reward units (``reward_units``) are
clipped to [−1, 1] (DQN-Replay's, and so DT's): the core applies them to the loaded data and to the
RTG decrement at evaluation alike, while the score is the raw game score, gamer-normalised:
100·(score − random)/(gamer − random).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from qdffdt_bench.plugin import Source, Suite, Trajectory, env_name, paper_abbreviation, record_episodes, write_minari

from .env import GAMES, make_eval_env, make_frames_env, ram
from .players import PLAYERS, EpsilonPlayer


class AtariOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    game: Literal["pong", "breakout", "qbert", "seaquest"]
    epsilon: float | tuple[float, float]
    """ε of the collecting player: one value (a tier), or [start, end] annealed over the dataset."""
    collect_sticky: float = Field(ge=0, le=1)
    """repeat_action_probability while collecting (DQN-Replay: 0.25)."""
    eval_sticky: float = Field(ge=0, le=1)
    """repeat_action_probability at evaluation (DT: 0)."""
    clip_rewards: bool
    dqn_replay_dir: str
    """A directory of Dopamine replay logs (``$store$_observation_ckpt.N.gz`` ...); "" = none."""
    dqn_replay_checkpoints: list[int]


def epsilon_at(epsilon: float | tuple[float, float], step: int, steps: int) -> float:
    """ε at collected step ``step`` of ``steps``: one value, or [start, end] annealed linearly."""
    if isinstance(epsilon, float | int):
        return float(epsilon)
    start, end = epsilon
    return start + (end - start) * min(1.0, step / max(1, steps - 1))


class AtariSuite(Suite):
    name = "atari"
    spec_path = Path(__file__).with_name("atari.toml")  # the plugin's package data
    options_model = AtariOptions
    # eval_sticky and the DQN-Replay source options do not shape collected data
    dataset_options = ("game", "epsilon", "collect_sticky", "clip_rewards")

    def paper_dataset_name(self, task: str) -> str:
        """The game and its data's tier, shortened as the paper's Table 2 shortens D4RL's (pong-expert →
        pong-e); the paper's Table 2 has no Atari domain (``paper_domain`` stays "")."""
        return paper_abbreviation(task)

    def declared_fields(self, spec, declared: dict) -> list[tuple]:
        """The game (``ALE/Breakout-v5`` → Breakout)."""
        return [("env_spec.id", env_name(declared["env_spec"]["id"]), GAMES[self.options(spec).game])]

    def make_env(self, spec, render_mode=None) -> gym.Env:
        o = self.options(spec)
        return make_eval_env(o.game, o.eval_sticky, spec.data.frame_stack, render_mode)

    def reward_units(self, spec, reward: np.ndarray) -> np.ndarray:
        return np.clip(reward, -1, 1) if self.options(spec).clip_rewards else reward

    def sources(self, spec, obs_transform) -> list[Source]:
        """DQN-Replay's Dopamine logs in ``options.dqn_replay_dir`` (when set)."""
        o = self.options(spec)
        if not o.dqn_replay_dir:
            return []
        from .dqn_replay import has_replay, read_dqn_replay

        d = Path(o.dqn_replay_dir).expanduser()

        def load():
            env = make_frames_env(o.game, 0.0)  # for its action count only: the logs do not record it
            n_actions = int(env.action_space.n)
            env.close()
            return read_dqn_replay(d, o.dqn_replay_checkpoints, n_actions)

        return [Source("dqn-replay", lambda: has_replay(d, o.dqn_replay_checkpoints), load, named=True,
                       missing=f"options.dqn_replay_dir: {d} holds no DQN-Replay logs for checkpoints "
                               f"{o.dqn_replay_checkpoints}")]

    def play(self, spec, steps: int, seed: int, progress=None) -> list[Trajectory]:
        """``steps`` agent steps of the ε-player on the collection env, as single-frame trajectories
        (the last episode is cut at ``steps``)."""
        o = self.options(spec)
        env = make_frames_env(o.game, o.collect_sticky)
        player = EpsilonPlayer(o.game, int(env.action_space.n), np.random.default_rng(seed))
        return record_episodes(env, lambda _, n: player.act(ram(env), epsilon_at(o.epsilon, n, steps)), steps, seed,
                               act_dtype=np.int64, on_reset=player.reset, progress=progress,
                               label=f"collect atari/{spec.task}")

    def collect(self, spec, steps: int, seed: int, progress=None) -> None:
        o = self.options(spec)
        trajs = self.play(spec, steps, seed, progress)
        returns = [float(t.rewards.sum()) for t in trajs if t.terminated]
        write_minari(
            spec.data.dataset_id, trajs, make_frames_env(o.game, o.collect_sticky),
            eval_env=make_frames_env(o.game, o.eval_sticky),
            algorithm_name=f"scripted RAM player {PLAYERS[o.game].__name__} with epsilon-random actions",
            description=f"qdffdt-bench local stand-in for DQN-Replay {GAMES[o.game]}: single 84x84 frames, "
                        "stack 4 at sample time",
            provenance={"stand_in": True, "stand_in_for": f"DQN-Replay {GAMES[o.game]}",
                        "behavior_policy": {"player": PLAYERS[o.game].__name__, "epsilon": o.epsilon,
                                            "sticky": o.collect_sticky},
                        "seed": seed, "steps": steps, "episodes": len(trajs),
                        "finished_episode_returns_mean": float(np.mean(returns)) if returns else None,
                        "frame_storage": "uint8 84x84 per step, lossless, frame_stack at sample time"},
            ref_min_score=spec.eval.ref_min, ref_max_score=spec.eval.ref_max, seed=seed,
        )
