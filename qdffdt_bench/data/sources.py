"""Dataset sources, tried in order for every task (DESIGN §3):

1. a Minari dataset id in the local store;
2. a D4RL-format HDF5 file (``data.hdf5_path``);
3. a suite-specific file format the user points the spec at (``Suite.external_source``, e.g.
   Atari's DQN-Replay buffers);
4. the suite's own collector, which writes a Minari dataset under our namespace, marked as a
   locally generated stand-in, and is reused on the next run.

Nothing reaches the network; a missing dataset with collection disabled fails with one line.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import DatasetError
from . import minari_io
from .trajectories import Dataset


def dataset_status(spec, suite=None) -> str:
    """Which source would be used: 'minari', 'hdf5', the suite's external source name, 'collect' or 'missing'."""
    if minari_io.exists_locally(spec.data.dataset_id):
        return "minari"
    if spec.data.hdf5_path and Path(spec.data.hdf5_path).expanduser().exists():
        return "hdf5"
    external = suite.external_source(spec) if suite is not None else None
    if external is not None:
        return external[0]
    return "collect" if spec.data.collect else "missing"


def load_dataset(spec, suite, allow_collect: bool = True) -> Dataset:
    """The task's dataset from the first source present, passed through ``suite.postprocess``."""
    return suite.postprocess(spec, _load(spec, suite, allow_collect))


def _load(spec, suite, allow_collect: bool) -> Dataset:
    status = dataset_status(spec, suite)
    if status == "minari":
        return minari_io.read_minari(spec.data.dataset_id, suite.obs_transform(spec))
    if status == "hdf5":
        from .hdf5_io import read_d4rl_hdf5

        return read_d4rl_hdf5(Path(spec.data.hdf5_path).expanduser(), suite.obs_transform(spec))
    external = suite.external_source(spec)
    if external is not None and status == external[0]:
        return external[1]()
    if status == "collect" and allow_collect:
        suite.collect(spec, steps=spec.data.collect_steps, seed=spec.data.collect_seed)
        ds = minari_io.read_minari(spec.data.dataset_id, suite.obs_transform(spec), source="collected")
        ds.info.source = "collected"
        return ds
    raise DatasetError(
        f"dataset for {spec.suite}/{spec.task} not found: Minari id '{spec.data.dataset_id}' is not in "
        f"{minari_io.local_path(spec.data.dataset_id).parent}, no data.hdf5_path is set; generate it with "
        f"`qdffdt-bench collect --suite {spec.suite} --task {spec.task}` or set data.hdf5_path"
    )
