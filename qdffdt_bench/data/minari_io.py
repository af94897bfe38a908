"""Reading and writing real Minari datasets through Minari's own API (local store only).

The local store is ``$MINARI_DATASETS_PATH`` (Minari's default ``~/.minari/datasets`` when
unset). Nothing here downloads: a missing id is reported, never fetched.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError
from .trajectories import Dataset, DatasetInfo, Trajectory

META_KEY = "qdffdt_bench"  # our provenance block inside the dataset's metadata


def local_path(dataset_id: str):
    from minari.storage import get_dataset_path

    return get_dataset_path(dataset_id)


def exists_locally(dataset_id: str) -> bool:
    try:
        return (local_path(dataset_id) / "data" / "metadata.json").exists()
    except Exception:  # noqa: BLE001 - a malformed id simply isn't present
        return False


def write_minari(
    dataset_id: str,
    trajectories: Sequence[Trajectory],
    env: Any,
    *,
    algorithm_name: str,
    description: str,
    provenance: dict[str, Any],
    ref_min_score: float | None = None,
    ref_max_score: float | None = None,
    eval_env: Any = None,
    seed: int | None = None,
    jpeg_encoding: bool = False,
) -> None:
    """Write trajectories as a Minari dataset, with our provenance block in its metadata.

    Uses ``create_dataset_from_buffers`` (no jax needed). Image observations are stored
    losslessly by default (Minari's JPEG default can erase 1-2 px objects). ``provenance`` must say whether the
    data is a locally generated stand-in, its behaviour policy, seed and size.
    """
    import minari
    from minari.data_collector import EpisodeBuffer

    buffers = [
        EpisodeBuffer(
            id=i,
            seed=seed if i == 0 else None,
            observations=t.observations,
            actions=t.actions,
            rewards=list(np.asarray(t.rewards, dtype=np.float64)),
            terminations=[False] * (len(t) - 1) + [bool(t.terminated)],
            truncations=[False] * (len(t) - 1) + [not t.terminated],
        )
        for i, t in enumerate(trajectories)
    ]
    kwargs: dict[str, Any] = {}
    if ref_max_score is not None:
        kwargs.update(ref_min_score=ref_min_score, ref_max_score=ref_max_score)
    final = local_path(dataset_id)
    if final.exists():
        raise DatasetError(f"{final}: Minari dataset '{dataset_id}' already exists; `qdffdt-bench collect --force` "
                           "replaces it")
    # Written whole into a private store beside the real one, provenance included, then moved into place by
    # one rename: a kill or a full disk mid-write never leaves a dataset that looks complete (or one without
    # its stand-in flag). A killed write leaves only a hidden .tmp-* directory in the store.
    from minari.storage import get_dataset_path

    store = Path(get_dataset_path())
    store.mkdir(parents=True, exist_ok=True)
    tmp_store = Path(tempfile.mkdtemp(prefix=".tmp-", dir=store))
    previous = os.environ.get("MINARI_DATASETS_PATH")
    try:
        os.environ["MINARI_DATASETS_PATH"] = str(tmp_store)
        ds = minari.create_dataset_from_buffers(
            dataset_id=dataset_id,
            buffer=buffers,
            env=env,
            eval_env=eval_env,
            algorithm_name=algorithm_name,
            author="qdffdt-bench",
            author_email="qdffdt-bench@localhost",
            code_permalink="https://github.com/qdffdt-bench/qdffdt-bench",
            description=description,
            data_format="hdf5",
            jpeg_encoding=jpeg_encoding,
            **kwargs,
        )
        _stamp(ds, provenance)
        os.environ["MINARI_DATASETS_PATH"] = str(store)
        final.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp_store / dataset_id, final)
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
        shutil.rmtree(tmp_store, ignore_errors=True)


def _stamp(ds, provenance: dict[str, Any]) -> None:
    """Our provenance block in the dataset's metadata."""
    ds.storage.update_metadata({META_KEY: json.dumps(provenance, sort_keys=True)})


def read_minari(
    dataset_id: str,
    obs_transform: Callable[[Any], np.ndarray] | None = None,
    source: str = "minari",
) -> Dataset:
    """Load a local Minari dataset into trajectories.

    Args:
        obs_transform: maps an episode's observations (array or dict of arrays) to a
            (T+1, ...) array, e.g. taking the 4-d ``observation`` key of PointMaze.
    """
    import minari
    from gymnasium import spaces

    if not exists_locally(dataset_id):
        raise DatasetError(f"Minari dataset '{dataset_id}' is not in the local store ({local_path(dataset_id)})")
    try:
        ds = minari.load_dataset(dataset_id)
    except Exception as exc:  # noqa: BLE001 - a damaged store entry, whatever Minari raises for it
        raise DatasetError(f"{local_path(dataset_id)}: Minari dataset '{dataset_id}' is unreadable "
                           f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); `qdffdt-bench "
                           "collect --force` rebuilds one of ours") from None
    discrete = isinstance(ds.action_space, spaces.Discrete)
    action_dim = int(ds.action_space.n) if discrete else int(np.prod(ds.action_space.shape))
    trajs = []
    for ep in ds.iterate_episodes():
        try:  # the suite's transform checks the layout; the dataset is named here, where it is known
            obs = obs_transform(ep.observations) if obs_transform else np.asarray(ep.observations)
        except DatasetError as exc:
            raise DatasetError(f"{local_path(dataset_id)}: episode {ep.id}: observations: {exc}") from None
        act = np.asarray(ep.actions)
        trajs.append(
            Trajectory(
                observations=obs,
                actions=act.astype(np.int64) if discrete else act.astype(np.float32).reshape(len(act), -1),
                rewards=np.asarray(ep.rewards, dtype=np.float32),
                terminated=bool(np.asarray(ep.terminations)[-1]),
            )
        )
    meta = ds.storage.metadata
    prov = json.loads(meta[META_KEY]) if META_KEY in meta else {}
    info = DatasetInfo(
        dataset_id=dataset_id,
        source=source,
        stand_in=bool(prov.get("stand_in", False)),
        metadata={"provenance": prov, "total_steps": int(ds.total_steps), "total_episodes": int(ds.total_episodes)},
    )
    return Dataset(trajectories=trajs, discrete=discrete, action_dim=action_dim, info=info)
