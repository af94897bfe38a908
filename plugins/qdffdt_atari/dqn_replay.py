"""DQN-Replay (Agarwal et al. 2020) as a dataset source: Dopamine's replay logs for users who have them.

A game's directory holds, per checkpoint N, ``$store$_<name>_ckpt.N.gz`` for name in observation
(uint8, (n, 84, 84): single frames), action (int32), reward (float32, already clipped by Dopamine)
and terminal (uint8); each file is a gzip of ``np.save``'s output. Rows are read in order and
split after every terminal row; the trailing unterminated run of a checkpoint is dropped (its
episode continues in the next log). Dopamine keeps no frame after a terminal step, so an
episode's final observation repeats its last frame (only ever a masked, terminal bootstrap).
Caveat: Dopamine's buffer is circular; a checkpoint that wrapped starts mid-episode, and that
first fragment is kept as if it were an episode.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np

from qdffdt_bench.plugin import Dataset, DatasetInfo, Trajectory, read_npy_stream

NAMES = ("observation", "action", "reward", "terminal")


def replay_file(d: Path, name: str, ckpt: int) -> Path:
    return d / f"$store$_{name}_ckpt.{ckpt}.gz"


def has_replay(d: Path, checkpoints: list[int]) -> bool:
    return bool(checkpoints) and all(replay_file(d, n, c).exists() for c in checkpoints for n in NAMES)


def _load(path: Path) -> np.ndarray:
    """One gzip'ed .npy array, its header checked before its data (shape against free memory, no objects)."""
    with gzip.open(path, "rb") as f:
        return read_npy_stream(f, str(path))


def read_dqn_replay(d: Path, checkpoints: list[int], n_actions: int) -> Dataset:
    trajs: list[Trajectory] = []
    for c in checkpoints:
        obs, act, rew, term = (_load(replay_file(d, n, c)) for n in NAMES)
        ends = np.flatnonzero(term)
        start = 0
        for end in ends:
            frames = np.concatenate([obs[start:end + 1], obs[end:end + 1]])
            trajs.append(Trajectory(frames.astype(np.uint8), act[start:end + 1].astype(np.int64),
                                    rew[start:end + 1].astype(np.float32), True))
            start = end + 1
    info = DatasetInfo(dataset_id=f"dqn-replay:{d}", source="dqn-replay", stand_in=False,
                       metadata={"provenance": {"dqn_replay_dir": str(d), "checkpoints": checkpoints}})
    return Dataset(trajs, discrete=True, action_dim=n_actions, info=info)
