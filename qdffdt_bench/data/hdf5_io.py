"""The D4RL HDF5 format: flat ``observations, actions, rewards, terminals, timeouts`` arrays.

Episodes are split after every step with ``terminals`` or ``timeouts`` set (a trailing partial
episode is kept, as a time-out); for suites whose files flag terminals inside episodes (D4RL's
AntMaze: ``Suite.hdf5_terminals_end_episodes = False``), after ``timeouts`` only. The state after
an episode's last action comes from ``next_observations`` when the file has it; otherwise
(deviation, unavoidable) the last observation is repeated, which only matters for the bootstrap of
a timed-out episode.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from .trajectories import Dataset, DatasetInfo, Trajectory
from .validate import real_dtype

REQUIRED = ("observations", "actions", "rewards", "terminals", "timeouts")


def read_d4rl_hdf5(path: Path, obs_transform: Callable | None = None,
                   terminals_end_episodes: bool = True) -> Dataset:
    """``terminals_end_episodes = False``: only ``timeouts`` (and the file's end) split episodes, and an episode
    is terminated when its last step's ``terminals`` is set (D4RL's AntMaze files:
    ``Suite.hdf5_terminals_end_episodes``)."""
    import h5py

    if Path(path).is_dir():
        raise DatasetError(f"{path}: a directory, not a D4RL HDF5 file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:  # truncated, or not HDF5 at all
        raise DatasetError(f"{path}: not a readable HDF5 file ({str(exc).splitlines()[0]})") from None
    with f:
        missing = [k for k in REQUIRED if k not in f]
        if missing:
            raise DatasetError(f"{path}: missing D4RL field(s) {', '.join(missing)} (has {', '.join(f.keys())})")
        d = {k: np.asarray(f[k]) for k in REQUIRED}
        nxt = np.asarray(f["next_observations"]) if "next_observations" in f else None
    n = len(d["rewards"])
    for k in REQUIRED:
        if d[k].ndim == 0 or len(d[k]) != n:
            raise DatasetError(f"{path}: field {k} has {len(d[k]) if d[k].ndim else 0} rows, rewards has {n}")
        if not real_dtype(d[k].dtype):
            raise DatasetError(f"{path}: field {k}: dtype {d[k].dtype} is not a real number type (integers, floats or "
                               "bools)")
    for k in ("rewards", "terminals", "timeouts"):  # one number per row: (N, 1) would broadcast, silently or late
        if d[k].shape != (n,):
            raise DatasetError(f"{path}: field {k}: shape {d[k].shape}, expected ({n},): one value per row")
    try:  # the suite's transform checks the layout; the file is named here, where it is known
        obs = obs_transform(d["observations"]) if obs_transform else d["observations"]
        if nxt is not None and obs_transform:
            nxt = obs_transform(nxt)
    except DatasetError as exc:
        raise DatasetError(f"{path}: observations: {exc}") from None
    ends = d["timeouts"].astype(bool) | (d["terminals"].astype(bool) if terminals_end_episodes else False)
    ends = np.flatnonzero(ends)
    if len(ends) == 0 or ends[-1] != n - 1:
        ends = np.append(ends, n - 1)
    discrete = np.issubdtype(d["actions"].dtype, np.integer) and d["actions"].ndim == 1
    trajs, start = [], 0
    for end in ends:
        sl = slice(start, end + 1)
        last = nxt[end] if nxt is not None else obs[end]
        act = d["actions"][sl]
        trajs.append(
            Trajectory(
                observations=np.concatenate([obs[sl], last[None]]),
                actions=act.astype(np.int64) if discrete else act.astype(np.float32).reshape(len(act), -1),
                rewards=d["rewards"][sl].astype(np.float32),
                terminated=bool(d["terminals"][end]),
            )
        )
        start = end + 1
    action_dim = int(d["actions"].max()) + 1 if discrete else int(np.prod(d["actions"].shape[1:]))
    info = DatasetInfo(dataset_id=str(path), source="hdf5", stand_in=False, metadata={"path": str(path)})
    return Dataset(trajectories=trajs, discrete=discrete, action_dim=action_dim, info=info)
