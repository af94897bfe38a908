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
from typing import Any

import numpy as np

from ..util.errors import DatasetError
from .trajectories import Dataset, DatasetInfo, Trajectory
from .validate import real_dtype

REQUIRED = ("observations", "actions", "rewards", "terminals", "timeouts")


def check_links(f: Any, where: Any) -> None:
    """Refuse, in one line, an open HDF5 file (``h5py.File``) with an external link anywhere in it: reading
    through one trains on data that is not in the file the run names, and that its fingerprint never hashed.
    Walks the links without following them (fast: no object is opened)."""
    from h5py import h5l  # pyright: ignore[reportAttributeAccessIssue] - a compiled module pyright cannot see

    # h5py's visitors stop at the first non-None return (an exception raised inside one does not propagate)
    def visit(name: bytes, info: Any) -> str | None:
        return name.decode(errors="replace") if info.type == h5l.TYPE_EXTERNAL else None

    bad = f.id.links.visit(visit, info=True)
    if bad is not None:
        raise DatasetError(f"{where}: node {bad} is an external link; only data inside the file is read")


def _outside(node: Any) -> str | None:
    """Why an open HDF5 dataset's data lies outside its file (external raw storage, or a virtual dataset: a
    map of other files' data), or None."""
    from h5py import h5d  # pyright: ignore[reportAttributeAccessIssue] - compiled, as h5l

    plist = node.id.get_create_plist()
    if plist.get_layout() == h5d.VIRTUAL:
        return "a virtual dataset (mapping other files)"
    return "stored in external files" if plist.get_external_count() else None


def check_storage(node: Any, where: Any) -> None:
    """Refuse an open HDF5 dataset whose data lies outside its file (:func:`_outside`). Cheap on a dataset about
    to be read (its creation properties only)."""
    why = _outside(node)
    if why:
        raise DatasetError(f"{where}: dataset {node.name} is {why}; only data inside the file is read")


def check_contained(f: Any, where: Any) -> None:
    """:func:`check_links`, and :func:`check_storage` on every dataset of the file (each one opened: for files
    of few datasets, such as D4RL's, or before a reader that is not ours opens them)."""
    from h5py import h5o  # pyright: ignore[reportAttributeAccessIssue] - compiled, as h5l

    check_links(f, where)

    def visit(name: bytes, info: Any) -> str | None:
        return name.decode() if info.type == h5o.TYPE_DATASET and _outside(f[name.decode()]) else None

    bad = h5o.visit(f.id, visit, info=True)
    if bad is not None:
        check_storage(f[bad], where)


def _check_size(f: Any, path: Any) -> None:
    """Refuse a file whose arrays, as declared, would not fit in memory (a header can declare 10¹² rows in a few
    bytes): their declared bytes against what the machine has free, before any is read."""
    from ..util.memory import refuse_beyond_free

    need = sum(int(np.prod(f[k].shape, dtype=np.float64)) * f[k].dtype.itemsize
               for k in (*REQUIRED, "next_observations") if k in f and hasattr(f[k], "shape"))
    refuse_beyond_free(need, f"{path}: its arrays declare")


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
        check_contained(f, path)
        missing = [k for k in REQUIRED if k not in f]
        if missing:
            raise DatasetError(f"{path}: missing D4RL field(s) {', '.join(missing)} (has {', '.join(f.keys())})")
        _check_size(f, path)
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
