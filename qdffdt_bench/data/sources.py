"""Dataset sources, tried in order for every task (DESIGN §3), in one pass:

1. a Minari dataset id in the local store;
2. a D4RL-format HDF5 file (``data.hdf5_path``);
3. formats of the suite's own (``Suite.sources``, e.g. Atari's DQN-Replay logs);
4. the suite's own collector, which writes a Minari dataset under our namespace, marked as a
   locally generated stand-in, and is reused on the next run.

The first source present is loaded, with the suite's ``obs_transform`` (asked once); then
``Suite.postprocess`` and ``Suite.reward_units`` are applied and the result is validated against the
evaluation env's spaces (:mod:`.validate`), whatever the source. Nothing reaches the network.

A source the user *named* is never silently replaced: when the spec names an HDF5 file
(``data.hdf5_path``), a Minari id outside the harness's own namespaces (``qdffdt/`` and the suite's
own ``<suite>/``), or a suite source of the user's (``Source.named``, e.g. Atari's
``options.dqn_replay_dir``), only named sources are tried, and a missing one is a one-line error
naming it. Collection fills only our own namespaces (never ``D4RL/...``).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from . import minari_io
from .trajectories import Dataset, Trajectory

OWN_NAMESPACE = "qdffdt/"


def own_namespaces(spec) -> tuple[str, ...]:
    """Minari namespaces a collector may fill: ours, and the suite's (its plugin's) own."""
    return OWN_NAMESPACE, spec.suite.split("/")[0] + "/"


@dataclass(frozen=True)
class Source:
    """One place a task's dataset may come from: ``present()`` is cheap (a file check), ``load()`` reads it.
    ``named``: the user pointed the spec at this source, so its absence is an error (``missing`` says what)."""

    name: str
    present: Callable[[], bool]
    load: Callable[[], Dataset]
    named: bool = False
    missing: str = ""


def source_chain(spec, suite, allow_collect: bool = True, progress=None) -> list[Source]:
    """The task's sources, in the order they are tried (``progress`` is handed to the collector)."""
    obs_transform = suite.obs_transform(spec)
    did, h5 = spec.data.dataset_id, Path(spec.data.hdf5_path).expanduser() if spec.data.hdf5_path else None

    def read_hdf5() -> Dataset:
        from .hdf5_io import read_d4rl_hdf5

        return read_d4rl_hdf5(h5, obs_transform)

    def collect() -> Dataset:
        collect_dataset(spec, suite, progress)
        return minari_io.read_minari(did, obs_transform, source="collected")

    own = did.startswith(own_namespaces(spec))
    return [
        Source("minari", lambda: minari_io.exists_locally(did), lambda: minari_io.read_minari(did, obs_transform),
               named=not own, missing=f"data.dataset_id: Minari dataset '{did}' is not in the local store "
                                      f"({minari_io.local_path(did)}); only ids under "
                                      f"{' or '.join(own_namespaces(spec))} are collected here"),
        Source("hdf5", lambda: h5 is not None and h5.exists(), read_hdf5, named=h5 is not None,
               missing=f"data.hdf5_path: {h5}: no such file"),
        *suite.sources(spec, obs_transform),
        Source("collect", lambda: own and spec.data.collect and allow_collect, collect),
    ]


def collect_dataset(spec, suite, progress=None) -> None:
    """Run the suite's collector into ``spec.data.dataset_id`` (absent: a partial leftover is removed first)."""
    did = spec.data.dataset_id
    shutil.rmtree(minari_io.local_path(did), ignore_errors=True)  # a partial one (no metadata) is not a source
    try:
        suite.collect(spec, steps=spec.data.collect_steps, seed=spec.data.collect_seed, progress=progress)
    except BaseException:
        # a collector that fails after writing must not leave a dataset that blocks the next try (Minari
        # refuses to overwrite an id); the id was absent before, so all of it is ours
        shutil.rmtree(minari_io.local_path(did), ignore_errors=True)
        raise


def _pick(chain: list[Source]) -> tuple[Source | None, list[Source]]:
    """(the source to load, the named sources that are missing); named sources, when any, exclude the rest."""
    named = [s for s in chain if s.named]
    candidates = named or chain
    return next((s for s in candidates if s.present()), None), [s for s in named if not s.present()]


def dataset_status(spec, suite) -> str:
    """Which source would be used: 'minari', 'hdf5', a suite source's name, 'collect' or 'missing'."""
    src, _ = _pick(source_chain(spec, suite))
    return src.name if src is not None else "missing"


def prepare_dataset(spec, suite, progress=None) -> str:
    """Make sure the task's dataset exists, collecting it if that is its source, without loading it (a sweep's
    driver does this once per dataset before dispatching cells). Returns the source's name."""
    src = _source(spec, suite, True, progress)
    if src.name == "collect":
        collect_dataset(spec, suite, progress)
    return src.name


def _source(spec, suite, allow_collect: bool, progress) -> Source:
    src, missing = _pick(source_chain(spec, suite, allow_collect, progress))
    if src is None and missing:
        raise DatasetError(f"{spec.suite}/{spec.task}: {missing[0].missing}")
    if src is None:
        raise DatasetError(
            f"dataset for {spec.suite}/{spec.task} not found: Minari id '{spec.data.dataset_id}' is not in "
            f"{minari_io.local_path(spec.data.dataset_id).parent}, no data.hdf5_path is set; generate it with "
            f"`qdffdt-bench collect --suite {spec.suite} --task {spec.task}` or set data.hdf5_path"
        )
    return src


def load_dataset(spec, suite, allow_collect: bool = True, progress=None, spaces=None) -> Dataset:
    """The task's dataset from the first source present, then ``postprocess``, ``reward_units`` and the checks
    of :mod:`.validate` against the env's ``spaces`` (``Suite.env_spaces``, computed here when not given)."""
    from .validate import validate_dataset

    src = _source(spec, suite, allow_collect, progress)
    ds = suite.postprocess(spec, src.load())
    trajs = [Trajectory(t.observations, t.actions, np.asarray(suite.reward_units(spec, t.rewards), np.float32),
                        t.terminated) for t in ds.trajectories]
    ds = Dataset(trajs, ds.discrete, ds.action_dim, ds.info, env_returns=ds.returns())
    validate_dataset(ds, spec, *(spaces or suite.env_spaces(spec)), where=dataset_location(ds.info))
    return ds


def dataset_location(info) -> str:
    """Where a loaded dataset lives on disk (for the console and the provenance)."""
    if info.source in ("minari", "collected"):
        return str(minari_io.local_path(info.dataset_id))
    return str(info.metadata.get("path", info.dataset_id))
