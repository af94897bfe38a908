"""The trajectory container, returns-to-go and the window sampler (docs/design.md §2.1).

Layout: every trajectory keeps T+1 observations (the last is the state after the final action,
as Minari stores it) and T actions/rewards. Flattened, every *observation* index i has:
``rtg[i] = Σ_{j≥t} r_j / rtg_scale`` (0 at the final observation), ``timestep[i] = t``,
the action and reward taken there (0 at the final observation), and ``term[i]`` = the transition
from i ended the episode by termination (not a time-out).

Windows are K+1 observation indices starting at a uniform step of a trajectory drawn ∝ its
length (``train.window_start = "anywhere"``; ``"full"``: a uniform step among those whose K steps all
lie inside the trajectory), **right-padded** (CORL) past the end: the causal mask then keeps padding invisible to
every valid position, and inference can left-align a growing context the same way. A sampled
window is a :class:`Batch`. α̂ is frozen after stage 2, so the trainer then has the learner (its one
owner) compute it once for every observation into :attr:`FlatData.alpha`, and batches carry it from
there (``Batch.alpha``); before that, and for variants whose α̂ is a constant, ``Batch.alpha`` is None
and the learner computes α̂ from the observations, as it does at evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, cast

import numpy as np

if TYPE_CHECKING:
    import torch
    from numpy.typing import DTypeLike

    from .normalizers import Normalizer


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

    def __init__(self, ds: Dataset, normalizer: Normalizer, rtg_scale: float, reward_scale: float, frame_stack: int = 1,
                 fit_normalizer: bool = False, consume: bool = False):
        """``fit_normalizer`` fits ``normalizer`` on the concatenated observations before applying it, so the
        dataset is concatenated once (a second copy of a 500k-frame Atari set is 3.5 GB).

        Arrays already laid out as these are (the trajectories of :func:`~.minari_io.read_minari`: views into
        one buffer, episode after episode, a zero row after each episode's actions and rewards) are used as
        they are instead of concatenated. ``consume``: the caller gives the dataset up — observations are then
        normalised in place in that buffer and ``ds.trajectories`` is emptied (api.train; with maze2d-large's
        4M steps peak memory fell from 5.5× the data's bytes to 1.7-1.9×)."""
        trajs = ds.trajectories
        self.frame_stack = frame_stack
        self.lengths = np.array([len(t) for t in trajs], dtype=np.int64)
        self.starts = np.concatenate([[0], np.cumsum(self.lengths + 1)[:-1]]).astype(np.int64)
        rows = int(self.lengths.sum() + len(trajs))
        ends = self.starts + self.lengths  # each trajectory's final observation
        raw = _packed([t.observations for t in trajs], self.starts, rows)
        shared = raw is not None
        if raw is None:
            raw = np.concatenate([t.observations for t in trajs])
        if fit_normalizer:
            normalizer.fit(raw)
        self.obs = normalizer.apply(raw, inplace=consume and shared)
        del raw
        self.act = _in_layout([t.actions for t in trajs], self.starts, ends, rows,
                              np.int64 if ds.discrete else np.float32)
        # scaled rewards need an array of their own: the packed buffer is the dataset's
        self.rew = _in_layout([t.rewards for t in trajs], self.starts, ends, rows, np.float32,
                              own=reward_scale != 1.0)
        if reward_scale != 1.0:
            self.rew *= reward_scale
        self.rtg = np.zeros(rows, dtype=np.float32)
        self.term = np.zeros(rows, dtype=bool)
        for s, n, t in zip(self.starts, self.lengths, trajs, strict=True):
            self.rtg[s:s + n] = returns_to_go(t.rewards) / rtg_scale
            self.term[s + n - 1] = t.terminated
        # Batches compute timesteps from the window's positions and transitions' observation indices from the
        # cumulative lengths (transition_index), so neither is stored: at 4M steps each would be 16 MB, a
        # sixth of maze2d-large's arrays. Frame stacking needs each observation's trajectory start.
        self._cum = np.cumsum(self.lengths)
        self.traj_start = np.repeat(self.starts, self.lengths + 1) if frame_stack > 1 else None
        self.alpha: np.ndarray | None = None
        """(rows,) float32: the frozen α̂ of every (stacked) observation, set by the trainer when stage 2 ends
        (or on resuming after it); None before that and for variants without a learned α̂."""
        if consume:
            ds.trajectories = []

    @property
    def n_transitions(self) -> int:
        return int(self._cum[-1])

    def transition_index(self, k: np.ndarray) -> np.ndarray:
        """The observation index at which transition ``k`` (0 … n_transitions − 1, in order) starts: k plus the
        number of trajectories that end before it (each adds a final observation)."""
        return k + np.searchsorted(self._cum, k, side="right")

    @property
    def step_index(self) -> np.ndarray:
        """Observation indices that start a transition (every index but each trajectory's final one)."""
        return self.transition_index(np.arange(self.n_transitions))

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
        starts = cast(np.ndarray, self.traj_start)  # set wherever frames are stacked
        return self.obs[np.maximum(idx[..., None] - back, starts[idx][..., None])]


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
    alpha: Any = None  # (B, K+1): the frozen α̂ of each observation (FlatData.alpha), or None: computed by the learner

    def to(self, device: str | torch.device) -> Batch:
        return Batch(**{f.name: None if (x := getattr(self, f.name)) is None else _tensor(x, device)
                        for f in fields(self)})


@dataclass
class StateBatch:
    """Uniform dataset transitions (s, R̂) for stages 1-2 of Algorithm 1, shapes (B, *obs_shape), (B,)."""

    obs: Any
    rtg: Any

    def to(self, device: str | torch.device) -> StateBatch:
        return StateBatch(_tensor(self.obs, device), _tensor(self.rtg, device))


def _tensor(x: np.ndarray | torch.Tensor, device: str | torch.device):
    """``x`` as a tensor on ``device``; a numpy array is copied into torch's own memory even on the CPU. Sharing
    numpy's buffer (16-byte aligned, wherever malloc put it) lets the matmul library pick its kernel by the
    address, so the same batch could round differently from one process to the next: a killed-and-resumed
    run's critic loss once differed from the uninterrupted run's in the 7th digit. torch aligns to 64 bytes."""
    import torch

    t = torch.as_tensor(x, device=device)
    return t.clone() if isinstance(x, np.ndarray) and t.device.type == "cpu" else t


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
            timestep=np.where(obs_mask, pos, 0),  # the step within the trajectory
            term=(f.term[idx] & step_mask).astype(np.float32),
            step_mask=step_mask.astype(np.float32),
            alpha=None if f.alpha is None else f.alpha[idx],
        )

    def sample_states(self, batch_size: int, rng: np.random.Generator) -> StateBatch:
        """Uniform transitions (s, R̂) for stages 1-2 of Algorithm 1."""
        idx = self.flat.transition_index(rng.integers(0, self.flat.n_transitions, size=batch_size))
        return StateBatch(self.flat.observations(idx), self.flat.rtg[idx])


def _in_layout(arrays: list[np.ndarray], starts: np.ndarray, ends: np.ndarray, rows: int, dtype: DTypeLike,
               own: bool = False):
    """Per-step arrays (array i: rows ``starts[i]`` … ``ends[i]`` − 1, a zero row at ``ends[i]``) as one ``dtype``
    array of ``rows`` rows: the buffer they are views of when it is laid out so already (see :func:`_packed`) and
    ``own`` is not asked, else a new array filled from them."""
    base = _packed(arrays, starts, rows, pad_zero=ends)
    if base is not None and base.dtype == dtype and not own:
        return base
    out = np.zeros((rows, *arrays[0].shape[1:]), dtype=dtype)
    for s, a in zip(starts, arrays, strict=True):
        out[s:s + len(a)] = a
    return out


def _packed(arrays: list[np.ndarray], starts: np.ndarray, rows: int, pad_zero: np.ndarray | None = None):
    """The buffer that ``arrays`` are views of, when array i starts at row ``starts[i]`` of one C-contiguous
    buffer of ``rows`` rows (and, with ``pad_zero``, those rows of it are zero): FlatData's layout already.
    None otherwise."""
    base = arrays[0].base
    if not isinstance(base, np.ndarray) or not base.flags.c_contiguous or len(base) != rows or base.ndim == 0:
        return None
    if base.shape[1:] != arrays[0].shape[1:] or base.dtype != arrays[0].dtype:
        return None
    row_bytes = base.strides[0]
    origin = base.__array_interface__["data"][0]
    for a, s in zip(arrays, starts, strict=True):
        if a.base is not base or a.__array_interface__["data"][0] != origin + int(s) * row_bytes:
            return None
    if pad_zero is not None and np.any(base[pad_zero]):
        return None
    return base
