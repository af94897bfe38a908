"""Every dataset is checked before anything trains on it, whatever its source (docs/design.md §3).

A failure is one line, ``<where>: <field>: <what is wrong> (<first offending place>)``, raised as a
:class:`DatasetError` (exit code 2 at the command line), before the run directory is written:

- observations, actions and rewards are real numbers (no complex, byte-string or object dtypes), with one
  reward per step, and finite (the first NaN/inf is named by episode and step);
- the observations' per-step shape is the evaluation env's (with ``data.frame_stack`` > 1, the env's
  stack of that many stored frames);
- actions fit the env's action space: discrete ones are integers in [0, n); continuous ones have its
  shape and lie within its bounds, up to ``ACTION_TOLERANCE``;
- the data split into episodes: a single episode longer than the evaluation horizon means the file
  set no terminal or time-out at all.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

import numpy as np
from gymnasium import spaces

from ..util.errors import DatasetError
from .trajectories import Dataset

if TYPE_CHECKING:
    from numpy.typing import DTypeLike

    from ..specs.schema import TaskSpec

ACTION_TOLERANCE = 1e-3
"""How far (absolute) a stored continuous action may lie outside the action space's bounds (float32
rounding in published datasets); further out is an error."""


def real_dtype(dtype: DTypeLike) -> bool:
    """Integers, floats or bools: what a dataset field may hold (not complex, byte strings or objects)."""
    return any(np.issubdtype(dtype, kind) for kind in (np.integer, np.floating, np.bool_))


def _first_bad(arrays: Iterable[np.ndarray],
               ok: Callable[[np.ndarray], np.ndarray]) -> tuple[int, tuple, object] | None:
    """(episode, index within it, value) of the first element where ``ok`` is False, or None."""
    for e, a in enumerate(arrays):
        good = ok(a)
        if not good.all():
            idx = np.unravel_index(int(np.argmin(good)), good.shape)
            return e, tuple(int(i) for i in idx), a[idx]
    return None


def validate_dataset(ds: Dataset, spec: TaskSpec, obs_space: spaces.Space, act_space: spaces.Space, where: str) -> None:
    trajs = ds.trajectories
    if not trajs:
        raise DatasetError(f"{where}: holds no episodes")
    for field, arrays in (("observations", [t.observations for t in trajs]), ("actions", [t.actions for t in trajs]),
                          ("rewards", [t.rewards for t in trajs])):
        odd = next((k for k in {a.dtype for a in arrays} if not real_dtype(k)), None)
        if odd is not None:
            raise DatasetError(f"{where}: {field}: dtype {odd} is not a real number type (integers, floats or bools)")
        if not np.issubdtype(arrays[0].dtype, np.floating):
            continue
        bad = _first_bad(arrays, np.isfinite)
        if bad is not None:
            e, idx, v = bad
            raise DatasetError(f"{where}: {field}: not finite ({v}) at episode {e}, step {idx[0]}")
    bad = next((e for e, t in enumerate(trajs) if t.rewards.shape != (len(t.actions),)), None)
    if bad is not None:
        raise DatasetError(f"{where}: rewards: shape {trajs[bad].rewards.shape} at episode {bad} for "
                           f"{len(trajs[bad].actions)} steps; expected one number per step")
    shape = tuple(trajs[0].observations.shape[1:])
    want = tuple(obs_space.shape or ())
    stacked = (spec.data.frame_stack, *shape) if spec.data.frame_stack > 1 else shape
    if want and stacked != want:
        stack = f" stacked {spec.data.frame_stack} deep" if spec.data.frame_stack > 1 else ""
        raise DatasetError(f"{where}: observations: shape {shape} per step{stack}, but the env's observation space "
                           f"is {want}")
    if isinstance(act_space, spaces.Discrete):
        n = int(act_space.n)
        if not ds.discrete:
            raise DatasetError(f"{where}: actions: continuous, but the env's action space is Discrete({n})")
        bad = _first_bad([t.actions for t in trajs], lambda a: (a >= 0) & (a < n))
        if bad is not None:
            e, idx, v = bad
            raise DatasetError(f"{where}: actions: {v} at episode {e}, step {idx[0]} is not one of the env's {n} "
                               "actions")
    elif isinstance(act_space, spaces.Box):
        if ds.discrete:
            raise DatasetError(f"{where}: actions: discrete, but the env's action space is a Box {act_space.shape}")
        if trajs[0].actions.shape[1:] != act_space.shape:
            raise DatasetError(f"{where}: actions: shape {trajs[0].actions.shape[1:]} per step, but the env's action "
                               f"space is {act_space.shape}")
        low, high = act_space.low - ACTION_TOLERANCE, act_space.high + ACTION_TOLERANCE
        bad = _first_bad([t.actions for t in trajs], lambda a: (a >= low) & (a <= high))
        if bad is not None:
            e, (t, d), v = bad
            raise DatasetError(f"{where}: actions: {v:.4g} at episode {e}, step {t}, dimension {d} is outside the "
                               f"action space [{act_space.low[d]:.4g}, {act_space.high[d]:.4g}] "
                               f"(tolerance {ACTION_TOLERANCE})")
    if len(trajs) == 1 and len(trajs[0]) > spec.eval.horizon:
        raise DatasetError(f"{where}: terminals/timeouts: the data form one episode of {len(trajs[0])} steps (longer "
                           f"than the evaluation horizon {spec.eval.horizon}): no episode ends are marked")
