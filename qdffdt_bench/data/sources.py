"""Dataset sources, tried in order for every task (docs/design.md §3), in one pass:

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

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from ..util import files
from ..util.errors import DatasetError
from . import minari_io
from .trajectories import Dataset, Trajectory

if TYPE_CHECKING:
    import gymnasium as gym
    from rich.console import Console

    from ..contract.suite import Suite
    from ..specs.schema import TaskSpec
    from ..util.progress import ProgressDisplay
    from .trajectories import DatasetInfo

OWN_NAMESPACE = "qdffdt/"


# Namespaces of Minari's own remote datasets: a stand-in is never written under one of them (the next tool that
# opened the store would take it for Minari's data), even where a suite of ours has the same name (mujoco, atari).
OFFICIAL_NAMESPACES = ("D4RL", "mujoco", "atari", "minigrid", "metaworld", "babyai", "procgen")


def own_namespaces(spec: TaskSpec) -> tuple[str, ...]:
    """Minari namespaces a collector may fill: ours, and the suite's (its plugin's) own unless it is official."""
    suite_ns = spec.suite.split("/")[0]
    return (OWN_NAMESPACE,) if suite_ns in OFFICIAL_NAMESPACES else (OWN_NAMESPACE, suite_ns + "/")


@dataclass(frozen=True)
class Source:
    """One place a task's dataset may come from: ``present()`` is cheap (a file check), ``load()`` reads it.
    ``named``: the user pointed the spec at this source, so its absence is an error (``missing`` says what)."""

    name: str
    present: Callable[[], bool]
    load: Callable[[], Dataset]
    named: bool = False
    missing: str = ""


def source_chain(spec: TaskSpec, suite: Suite, allow_collect: bool = True,
                 progress: ProgressDisplay | None = None) -> list[Source]:
    """The task's sources, in the order they are tried (``progress`` is handed to the collector)."""
    obs_transform = suite.obs_transform(spec)
    did, h5 = spec.data.dataset_id, Path(spec.data.hdf5_path).expanduser() if spec.data.hdf5_path else None

    def read_hdf5() -> Dataset:
        from .hdf5_io import read_d4rl_hdf5

        # tried only where the file exists (the source's present())
        return read_d4rl_hdf5(cast(Path, h5), obs_transform, suite.hdf5_terminals_end_episodes)

    def collect() -> Dataset:  # another process may have collected it meanwhile: then this one only waited
        collect_dataset(spec, suite, progress, console=getattr(progress, "console", None))
        return minari_io.read_minari(did, obs_transform, source="collected")

    own = did.startswith(own_namespaces(spec))
    return [
        Source("minari", lambda: minari_io.exists_locally(did), lambda: minari_io.read_minari(did, obs_transform),
               named=not own, missing=f"data.dataset_id: Minari dataset '{did}' is not in the local store "
                                      f"({minari_io.local_path(did)}): download it there with `minari download {did}` "
                                      "(the store is $MINARI_DATASETS_PATH, else ~/.minari/datasets), or set "
                                      "data.hdf5_path to a D4RL file; only ids under "
                                      f"{' or '.join(own_namespaces(spec))} are collected here (`qdffdt-bench "
                                      "collect`)"),
        Source("hdf5", lambda: h5 is not None and h5.exists(), read_hdf5, named=h5 is not None,
               missing=f"data.hdf5_path: {h5}: no such file"),
        *suite.sources(spec, obs_transform),
        Source("collect", lambda: own and spec.data.collect and allow_collect, collect),
    ]


def collect_dataset(spec: TaskSpec, suite: Suite, progress: ProgressDisplay | None = None, *, steps: int | None = None,
                    seed: int | None = None, force: bool = False, console: Console | None = None) -> bool:
    """Run the suite's collector for ``spec.data.dataset_id`` (``steps``/``seed``: the spec's by default).

    One process at a time per id (:func:`~.minari_io.store_lock`; the others wait, with a line on ``console``,
    then use what it wrote). The collector writes into a private store of this process; the complete dataset
    then moves into place, replacing an old one (``force``) or a partial leftover only once it is whole — so a
    kill, a failure or a full disk leaves the store as it was, and clean-up removes only this process's own
    files. Returns False when a complete dataset was already there (and ``force`` is not set)."""
    did = spec.data.dataset_id
    final, root = minari_io.local_path(did), minari_io.store_root()

    def waiting(pid: str) -> None:
        if console is not None:
            console.print(f"{did}: another process (pid {pid}) is collecting it; waiting for it", highlight=False,
                          soft_wrap=True)

    from ..util.interrupt import sigterm_as_interrupt
    from .chunks import partial_dir, remove_partial

    partial = files.under(root, ".partial", *did.split("/"), what="dataset id")  # chunks kept across a stop (.chunks)
    steps = spec.data.collect_steps if steps is None else steps
    seed = spec.data.collect_seed if seed is None else seed
    with minari_io.store_lock(did, waiting):
        if minari_io.exists_locally(did) and not force:
            return False
        try:
            with minari_io.private_store() as store, partial_dir(partial), sigterm_as_interrupt():
                suite.collect(spec, steps=steps, seed=seed, progress=progress)
                if not (store / did / "data" / "metadata.json").exists():
                    raise DatasetError(f"{spec.suite}/{spec.task}: the suite's collector wrote no dataset '{did}'")
                record = collector_record(spec, suite, steps, seed)
                files.atomic_write_text(files.under(store, *did.split("/"), minari_io.COLLECTOR_RECORD,
                                                  what="dataset id"), json.dumps(record, sort_keys=True, indent=1))
                minari_io.install(store / did, final, root, did)
            remove_partial(partial)
        except Exception as exc:
            if minari_io.disk_full(exc):
                raise DatasetError(f"{did}: disk full while collecting it into {final.parent}; nothing was replaced "
                                   "(an existing dataset is intact); free space and collect again") from None
            raise
    return True


def _options_json(spec: TaskSpec, suite: Suite) -> dict:
    """The spec's suite options as plain JSON values (validated by the suite's model where it has one)."""
    opts = suite.options(spec)
    return opts.model_dump(mode="json") if hasattr(opts, "model_dump") else json.loads(json.dumps(dict(opts)))


def collector_record(spec: TaskSpec, suite: Suite, steps: int, seed: int) -> dict:
    """What a stand-in is made of, kept with it (:data:`~.minari_io.COLLECTOR_RECORD`): the collector's steps and
    seed, every option, and which options the data depend on (``Suite.dataset_options``)."""
    names = None if suite.dataset_options is None else list(suite.dataset_options)
    return {"collect_steps": steps, "collect_seed": seed, "options": _options_json(spec, suite),
            "dataset_options": names}


def check_collector(spec: TaskSpec, suite: Suite, info: DatasetInfo) -> list[str]:
    """Refuse a stand-in collected with other values of the options its data depend on than ``spec`` names
    (one line naming each option, both values and the ways out); returns warnings for the steps and seed, which
    only resize or redraw the same behaviour (the run says so and goes on)."""
    rec = info.metadata.get("collector")
    if rec is None:
        return []
    mine = _options_json(spec, suite)
    names = rec["dataset_options"] if rec["dataset_options"] is not None else sorted(set(mine) | set(rec["options"]))
    differ = [k for k in names if rec["options"].get(k) != mine.get(k)]
    did = info.dataset_id
    if differ:
        diffs = "; ".join(f"options.{k}: collected with {rec['options'].get(k)!r}, the spec asks {mine.get(k)!r}"
                          for k in differ)
        raise DatasetError(f"{minari_io.local_path(did) / minari_io.COLLECTOR_RECORD}: {diffs}; give this run a "
                           f"dataset of its own (--set data.dataset_id=<a new id under qdffdt/>) or regenerate '{did}' "
                           f"(`qdffdt-bench collect --suite {spec.suite} --task {spec.task} --force`)")
    warn = []
    for key, value in (("collect_steps", spec.data.collect_steps), ("collect_seed", spec.data.collect_seed)):
        if rec[key] != value:
            warn.append(f"{did} was collected with data.{key} = {rec[key]}, the spec says {value}; "
                        "`qdffdt-bench collect --force` regenerates it")
    return warn


def _pick(chain: list[Source]) -> tuple[Source | None, list[Source]]:
    """(the source to load, the named sources that are missing); named sources, when any, exclude the rest."""
    named = [s for s in chain if s.named]
    candidates = named or chain
    return next((s for s in candidates if s.present()), None), [s for s in named if not s.present()]


def dataset_status(spec: TaskSpec, suite: Suite) -> str:
    """Which source would be used: 'minari', 'hdf5', a suite source's name, 'collect' or 'missing'."""
    src, _ = _pick(source_chain(spec, suite))
    return src.name if src is not None else "missing"


def prepare_dataset(spec: TaskSpec, suite: Suite, progress: ProgressDisplay | None = None,
                    console: Console | None = None) -> str:
    """Make sure the task's dataset exists, collecting it if that is its source, without loading it (a sweep's
    driver does this once per dataset before dispatching cells). Returns the source's name."""
    src = _source(spec, suite, True, progress)
    if src.name == "collect":
        collect_dataset(spec, suite, progress, console=console)
    return src.name


def refuse_missing(spec: TaskSpec, suite: Suite, allow_collect: bool) -> None:
    """The one-line error of a task whose dataset no source can give (a named file or id that is absent; an own
    id with collection off), as loading it would raise: the plan calls it before anything runs."""
    _source(spec, suite, allow_collect, None)


def _source(spec: TaskSpec, suite: Suite, allow_collect: bool, progress: ProgressDisplay | None) -> Source:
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


def load_dataset(spec: TaskSpec, suite: Suite, allow_collect: bool = True, progress: ProgressDisplay | None = None,
                 spaces: tuple[gym.Space, gym.Space] | None = None) -> Dataset:
    """The task's dataset from the first source present, then ``postprocess``, ``reward_units`` and the checks
    of :mod:`.validate` against the env's ``spaces`` (``Suite.env_spaces``, computed here when not given)."""
    from .task_check import check_task
    from .validate import validate_dataset

    src = _source(spec, suite, allow_collect, progress)
    raw = src.load()
    raw.info.metadata["collector_warnings"] = check_collector(spec, suite, raw.info)
    # before postprocess: a dataset of another task is refused as what it is, not by what relabelling makes of it
    raw.info.metadata["task_check"] = check_task(spec, suite, raw.info, dataset_location(raw.info))
    ds = suite.postprocess(spec, raw)
    trajs = [Trajectory(t.observations, t.actions, np.asarray(suite.reward_units(spec, t.rewards), np.float32),
                        t.terminated) for t in ds.trajectories]
    # The data's score is an agent's: each episode's env-unit return over its first eval.horizon steps, as the
    # evaluation cuts an agent's episode (Minari's pen-v2 episodes run 200 steps, D4RL's refs are for 100)
    env_returns = np.array([float(np.sum(t.rewards[:spec.eval.horizon])) for t in ds.trajectories])
    ds.info.metadata["episode_steps_max"] = max(len(t) for t in ds.trajectories)
    ds = Dataset(trajs, ds.discrete, ds.action_dim, ds.info, env_returns=env_returns)
    validate_dataset(ds, spec, *(spaces or suite.env_spaces(spec)), where=dataset_location(ds.info))
    return ds


def dataset_record(spec: TaskSpec, info: DatasetInfo) -> dict:
    """The provenance of a loaded dataset: its source kind and location (with the HDF5 file's sha256), what it
    declares about itself (env spec, eval env spec, reference scores, totals, author), the task check's outcome,
    and the horizon its data score used. Behaviour scores are the suite's own controllers' (``behavior`` in
    the summary), never the dataset's."""
    meta = info.metadata
    kind = "stand-in (ours)" if info.stand_in else {"minari": "minari", "collected": "stand-in (ours)"}.get(
        info.source, info.source)
    out = {"kind": kind, "source": info.source, "id": info.dataset_id, "location": dataset_location(info),
           "declared": meta.get("declared"), "task_check": meta.get("task_check"),
           "eval_protocol": spec.eval.protocol, "ref_scores_used": [spec.eval.ref_min, spec.eval.ref_max],
           "data_score_horizon": spec.eval.horizon, "episode_steps_max": meta.get("episode_steps_max"),
           "collector": meta.get("collector")}
    if info.source == "hdf5":
        out["sha256"] = minari_io.sha256_of(Path(meta["path"]))
    elif meta.get("sha256"):  # a Minari dataset's files, hashed under the read's lock: what was read
        out["sha256"] = meta["sha256"]
    return out


def dataset_location(info: DatasetInfo) -> str:
    """Where a loaded dataset lives on disk (for the console and the provenance)."""
    if info.source in ("minari", "collected"):
        return str(minari_io.local_path(info.dataset_id))
    return str(info.metadata.get("path", info.dataset_id))


def fingerprint(spec: TaskSpec, suite: Suite) -> dict | None:
    """Where the task's dataset lies and what it holds: ``{"source", "store", "path", "sha256"}`` for a Minari
    dataset (its files, metadata included) or an HDF5 file; None for a suite's own formats. A sweep's driver
    sends it with each Ray cell, so a worker never trains on another copy at the same id (:func:`check_fingerprint`)."""
    src, _ = _pick(source_chain(spec, suite, allow_collect=False))
    if src is None or src.name not in ("minari", "hdf5"):
        return None
    if src.name == "minari":
        path = minari_io.local_path(spec.data.dataset_id)
        store = str(minari_io.store_root().resolve())
    else:
        path, store = Path(spec.data.hdf5_path).expanduser(), None
    return {"source": src.name, "store": store, "path": str(path.resolve()), "sha256": minari_io.sha256_of(path)}


def check_fingerprint(expected: dict, spec: TaskSpec) -> None:
    """In a worker: read the dataset where the driver found it, and refuse a copy that differs or is missing."""
    import os

    if expected["store"] is not None:  # the driver's store, whatever this worker was started with
        os.environ["MINARI_DATASETS_PATH"] = expected["store"]
    path = Path(expected["path"])
    if not path.exists():
        raise DatasetError(f"{spec.suite}/{spec.task}: the dataset the sweep's driver used ({path}) is not on this "
                           "worker; the output and dataset store must be on a filesystem every worker shares")
    got = minari_io.sha256_of(path)
    if got != expected["sha256"]:
        raise DatasetError(f"{path}: this worker's copy differs from the driver's (sha256 {got[:12]} vs "
                           f"{expected['sha256'][:12]}); refusing to train on other data")
