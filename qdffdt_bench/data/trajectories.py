"""The trajectory container, returns-to-go and the window sampler (DESIGN §2.1).

Layout: every trajectory keeps T+1 observations (the last is the state after the final action,
as Minari stores it) and T actions/rewards. Flattened, every *observation* index i has:
``rtg[i] = Σ_{j≥t} r_j / rtg_scale`` (0 at the final observation), ``timestep[i] = t``,
the action and reward taken there (0 at the final observation), and ``term[i]`` = the transition
from i ended the episode by termination (not a time-out).

Windows are K+1 observation indices starting at a uniform step of a trajectory drawn ∝ its
length (``train.window_start = "anywhere"``; ``"full"``: a uniform step among those whose K steps all
lie inside the trajectory), **right-padded** (CORL) past the end: the causal mask then keeps padding invisible to
every valid position, and inference can left-align a growing context the same way. A sampled
window is a :class:`Batch`; α̂ is not part of it: the learner computes it from the observations
(its one owner, in training and at evaluation alike).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np


@dataclass
class Trajectory:
    observations: np.ndarray  # (T+1, *obs_shape); a dict of such arrays only on the way into Minari
    actions: np.ndarray  # (T, act_dim) float or (T,) int
    rewards: np.ndarray  # (T,)
    terminated: bool  # the last transition is terminal (no bootstrap from the final observation)

    def __post_init__(self) -> None:
        T = len(self.actions)
        obs = self.observations
        n_obs = len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)
        if T < 1 or len(self.rewards) != T or n_obs != T + 1:
            raise ValueError(
                f"trajectory needs T+1 observations and T>=1 actions/rewards "
                f"(got {n_obs}, {len(self.actions)}, {len(self.rewards)})"
            )

    def __len__(self) -> int:
        return len(self.actions)


@dataclass
class DatasetInfo:
    dataset_id: str
    source: str  # "minari" | "hdf5" | "collected"
    stand_in: bool  # a locally generated stand-in for a published dataset
    metadata: dict[str, Any] = field(default_factory=dict)


@dataclass
class Dataset:
    trajectories: list[Trajectory]
    discrete: bool
    action_dim: int  # continuous: dimensions; discrete: number of actions
    info: DatasetInfo
    env_returns: np.ndarray | None = None
    """Episode returns in the env's own reward units, when ``Suite.reward_units`` changed the trajectories'
    rewards (Atari's clipping): what the data's score is computed from, like an agent's."""

    @property
    def obs_shape(self) -> tuple[int, ...]:
        return tuple(self.trajectories[0].observations.shape[1:])

    @property
    def n_steps(self) -> int:
        return sum(len(t) for t in self.trajectories)

    def returns(self) -> np.ndarray:
        """Episode returns in the trajectories' reward units (the agent's)."""
        return np.array([float(t.rewards.sum()) for t in self.trajectories])

    def score_returns(self) -> np.ndarray:
        """Episode returns in the env's units, as an agent's episodes are scored."""
        return self.returns() if self.env_returns is None else self.env_returns


def returns_to_go(rewards: np.ndarray) -> np.ndarray:
    """R̂_t = Σ_{j≥t} r_j (undiscounted, within the trajectory)."""
    return np.cumsum(np.asarray(rewards, dtype=np.float64)[::-1])[::-1].astype(np.float32)


class FlatData:
    """All trajectories concatenated, indexed by observation (see module docstring)."""

    def __init__(self, ds: Dataset, normalizer, rtg_scale: float, reward_scale: float, frame_stack: int = 1,
                 fit_normalizer: bool = False):
        """``fit_normalizer`` fits ``normalizer`` on the concatenated observations before applying it, so the
        dataset is concatenated once (a second copy of a 500k-frame Atari set is 3.5 GB)."""
        trajs = ds.trajectories
        self.frame_stack = frame_stack
        self.lengths = np.array([len(t) for t in trajs], dtype=np.int64)
        self.starts = np.concatenate([[0], np.cumsum(self.lengths + 1)[:-1]]).astype(np.int64)
        raw = np.concatenate([t.observations for t in trajs])
        if fit_normalizer:
            normalizer.fit(raw)
        self.obs = normalizer.apply(raw)
        del raw
        zero_act = np.zeros((1,) if ds.discrete else (1, ds.action_dim), dtype=trajs[0].actions.dtype)
        act = np.concatenate([np.concatenate([t.actions, zero_act]) for t in trajs])
        self.act = act.astype(np.int64) if ds.discrete else act.astype(np.float32)
        self.rew = np.concatenate([np.append(t.rewards, 0.0) for t in trajs]).astype(np.float32) * reward_scale
        self.rtg = np.concatenate([np.append(returns_to_go(t.rewards), 0.0) for t in trajs]) / rtg_scale
        self.rtg = self.rtg.astype(np.float32)
        # index arrays in int32 where they fit (a row costs 60 bytes with int64 indices against the dataset's
        # 28 for maze2d); batches get int64 timesteps (sample)
        ix = np.int32 if len(self.obs) < 2**31 else np.int64
        self.timestep = np.concatenate([np.arange(len(t) + 1, dtype=np.int32) for t in trajs])
        self.term = np.zeros(len(self.obs), dtype=np.float32)
        for s, n, t in zip(self.starts, self.lengths, trajs, strict=True):
            self.term[s + n - 1] = float(t.terminated)
        # Observation indices that start a transition (everything but each final observation).
        self.step_index = np.concatenate([s + np.arange(n) for s, n in zip(self.starts, self.lengths, strict=True)]
                                         ).astype(ix)
        self.traj_start = np.repeat(self.starts.astype(ix), self.lengths + 1)  # each observation's trajectory start

    @property
    def obs_shape(self) -> tuple[int, ...]:
        """Shape of one (stacked) observation as the networks see it."""
        frame = self.obs.shape[1:]
        return (self.frame_stack, *frame) if self.frame_stack > 1 else frame

    def observations(self, idx: np.ndarray) -> np.ndarray:
        """Observations at flat indices ``idx`` (any shape); with frame stacking, frames
        idx − S + 1 … idx, the trajectory's first frame repeated before its start."""
        if self.frame_stack == 1:
            return self.obs[idx]
        back = np.arange(self.frame_stack - 1, -1, -1)
        return self.obs[np.maximum(idx[..., None] - back, self.traj_start[idx][..., None])]


@dataclass
class Batch:
    """(B, K+1) windows (numpy, or torch after :meth:`to`); position K is only the bootstrap state
    s_{t+1} of Eq. 7. ``step_mask`` marks positions where a transition starts; ``rtg`` and
    ``timestep`` are zero past a trajectory's final observation, ``rew`` and ``term`` past its last
    transition."""

    obs: Any  # (B, K+1, *obs_shape)
    act: Any  # (B, K+1, A) float or (B, K+1) int
    rew: Any  # (B, K+1)
    rtg: Any  # (B, K+1), scaled by rtg_scale
    timestep: Any  # (B, K+1) int
    term: Any  # (B, K+1): the transition from this position ended the episode by termination
    step_mask: Any  # (B, K+1)

    def to(self, device) -> Batch:
        import torch

        return Batch(**{f.name: torch.as_tensor(getattr(self, f.name), device=device) for f in fields(self)})


@dataclass
class StateBatch:
    """Uniform dataset transitions (s, R̂) for stages 1-2 of Algorithm 1, shapes (B, *obs_shape), (B,)."""

    obs: Any
    rtg: Any

    def to(self, device) -> StateBatch:
        import torch

        return StateBatch(torch.as_tensor(self.obs, device=device), torch.as_tensor(self.rtg, device=device))


class WindowSampler:
    """Samples (B, K+1) windows (:class:`Batch`) and uniform states (:class:`StateBatch`)."""

    def __init__(self, flat: FlatData, context_len: int, window_start: str = "anywhere"):
        if window_start not in ("anywhere", "full"):
            raise ValueError(f"window_start must be 'anywhere' or 'full' (got {window_start!r})")
        self.flat = flat
        self.K = context_len
        self.full = window_start == "full"
        self.p = flat.lengths / flat.lengths.sum()

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        f, K = self.flat, self.K
        traj = rng.choice(len(f.lengths), size=batch_size, p=self.p)
        n = f.lengths[traj]
        # "full": t0 ∈ [0, n − K] so the window's K steps are all real (t0 = 0 when n < K)
        n_starts = np.maximum(n - K + 1, 1) if self.full else n
        t0 = np.floor(rng.random(batch_size) * n_starts).astype(np.int64)
        j = np.arange(K + 1)
        pos = t0[:, None] + j[None, :]  # step within the trajectory
        step_mask = pos < n[:, None]  # a transition starts here
        obs_mask = pos <= n[:, None]  # an observation exists here (incl. the final one)
        idx = f.starts[traj][:, None] + np.minimum(pos, n[:, None])
        return Batch(
            obs=f.observations(idx),
            act=f.act[idx],
            rew=f.rew[idx] * step_mask,
            rtg=f.rtg[idx] * obs_mask,
            timestep=(f.timestep[idx] * obs_mask).astype(np.int64),
            term=f.term[idx] * step_mask,
            step_mask=step_mask.astype(np.float32),
        )

    def sample_states(self, batch_size: int, rng: np.random.Generator) -> StateBatch:
        """Uniform transitions (s, R̂) for stages 1-2 of Algorithm 1."""
        idx = self.flat.step_index[rng.integers(0, len(self.flat.step_index), size=batch_size)]
        return StateBatch(self.flat.observations(idx), self.flat.rtg[idx])
