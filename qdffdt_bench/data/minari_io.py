"""Reading and writing real Minari datasets through Minari's own API (local store only).

The local store is ``$MINARI_DATASETS_PATH`` (Minari's default ``~/.minari/datasets`` when
unset). Nothing here downloads: a missing id is reported, never fetched.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..specs.schema import DATASET_ID_PATTERN
from ..store.runs import read_regular
from ..util.errors import BenchError, DatasetError
from ..util.files import JSON_MAX_BYTES, contained_tempdir, parse_json
from .hdf5_io import check_contained, check_links, check_storage
from .trajectories import Dataset, DatasetInfo, Trajectory

if TYPE_CHECKING:
    from gymnasium import spaces
    from minari import MinariDataset

META_KEY = "qdffdt_bench"  # our provenance block inside the dataset's metadata
COLLECTOR_RECORD = "qdffdt_collector.json"  # beside data/: what `collect` made a stand-in with (sources)
MAX_DATASET_ROWS = 10**9  # steps or episodes a dataset may declare (D4RL's largest: 2M; DQN-Replay's: 50M a game)
READ_CHUNK = 500  # episodes per opening of the file (read_minari)


def trim_heap() -> None:
    """Give freed heap memory back to the OS (glibc's ``malloc_trim``; nothing elsewhere): many small arrays
    freed between large ones otherwise stay in the process's RSS."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


DATASET_ID = re.compile(DATASET_ID_PATTERN)  # Minari's id grammar, as the spec schema checks it
DATASET_ID_HELP = "namespace/name-vN, each segment of letters, digits, '_' and '-' (no '.' or '..')"


def check_id(dataset_id: str) -> str:
    if not isinstance(dataset_id, str) or not DATASET_ID.fullmatch(dataset_id):
        raise DatasetError(f"dataset id {dataset_id!r}: not a Minari dataset id ({DATASET_ID_HELP})")
    return dataset_id


def store_root() -> Path:
    """The local store: ``$MINARI_DATASETS_PATH``, else Minari's ``~/.minari/datasets``; a path there that is
    not a directory is one line (Minari would fail in makedirs with a traceback)."""
    from minari.storage import get_dataset_path

    env = os.environ.get("MINARI_DATASETS_PATH")
    if env and os.path.lexists(env) and not os.path.isdir(env):
        raise DatasetError(f"MINARI_DATASETS_PATH={env}: not a directory; point it at a directory for the local "
                           "dataset store (or unset it for ~/.minari/datasets)")
    return Path(get_dataset_path())


def inside(path: Path, root: Path) -> Path:
    """``path``, if it resolves (symbolic links followed) inside ``root``; otherwise a one-line refusal: the
    harness writes and deletes only inside its store or run directory."""
    resolved, base = Path(path).resolve(), Path(root).resolve()
    if resolved != base and not resolved.is_relative_to(base):
        raise DatasetError(f"{path}: resolves to {resolved}, outside {base}; refusing to write or delete there")
    return Path(path)


def local_path(dataset_id: str) -> Path:
    """Where ``dataset_id`` lives in the local store (the id checked, the path checked to stay inside it)."""
    root = store_root()
    return inside(root / check_id(dataset_id), root)


def disk_full(exc: BaseException) -> bool:
    """An ENOSPC anywhere in ``exc``'s chain (h5py and Minari wrap the OSError, or keep only its text)."""
    e: BaseException | None = exc
    while e is not None:
        if getattr(e, "errno", None) == errno.ENOSPC or "No space left on device" in str(e):
            return True
        e = e.__cause__ or e.__context__
    return False


@contextlib.contextmanager
def store_lock(dataset_id: str, wait: Callable[[str], object] | None = None):
    """Hold the store-level lock of ``dataset_id`` (an flock on ``<store>/.locks/<id>.lock``, released when the
    process exits however it exits): one process collects or replaces a dataset, the others wait. ``wait(pid)``
    is called once if another process holds it. The lock file is opened without following symbolic links."""
    from ..util.files import pid_lock

    root = store_root()
    locks = inside(root / ".locks", root)
    locks.mkdir(exist_ok=True)
    with pid_lock(locks / (check_id(dataset_id).replace("/", "__") + ".lock"), wait or (lambda pid: None)):
        yield


@contextlib.contextmanager
def version_lock(dataset_id: str, exclusive: bool = False, root: Path | None = None):
    """The lock that keeps a read whole: a reader holds ``<store>/.locks/<id>.read`` shared
    for the whole read (metadata, episodes, fingerprint), and :func:`install` exclusive for the swap of a
    replaced dataset, so a read sees one version of a dataset and never half of each (a read reopens the
    file every ``READ_CHUNK`` episodes). A collection itself takes none: only its last rename waits. ``root``:
    the store (default :func:`store_root`; a collector names it, its own ``$MINARI_DATASETS_PATH`` being private)."""
    from ..util.files import shared_lock

    root = store_root() if root is None else root
    locks = inside(root / ".locks", root)
    with contextlib.ExitStack() as stack:
        try:
            locks.mkdir(parents=True, exist_ok=True)
            stack.enter_context(shared_lock(locks / (check_id(dataset_id).replace("/", "__") + ".read"), exclusive))
        except (OSError, BenchError):
            if exclusive:
                raise
            # a read-only store: nothing can replace its datasets either, so a read needs no lock
        yield


def sha256_of(path: Path) -> str:
    """Of a file, or of a directory's files (names and contents, in sorted order)."""
    import hashlib

    h = hashlib.sha256()
    files = sorted(p for p in Path(path).rglob("*") if p.is_file()) if Path(path).is_dir() else [Path(path)]
    for f in files:
        h.update(str(f.relative_to(path) if f != Path(path) else f.name).encode() + b"\0")
        with open(f, "rb") as fh:
            while chunk := fh.read(1 << 22):
                h.update(chunk)
    return h.hexdigest()


@contextlib.contextmanager
def private_store(prefix: str = ".collect-"):
    """A hidden store of this process's own inside the local store (same filesystem, so its datasets move into
    place by rename): ``$MINARI_DATASETS_PATH`` points there for the duration, so a collector's
    :func:`write_minari` writes there. Removed afterwards, whatever happened; a SIGKILL leaves it behind, so
    those of this host whose process is gone are removed first (:func:`remove_leftovers`)."""
    root = store_root()
    remove_leftovers(root, prefix)
    tmp = Path(tempfile.mkdtemp(prefix=f"{prefix}{_host()}-{os.getpid()}-", dir=root))
    try:
        with store_at(tmp):
            yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _host() -> str:
    """This machine's name as it goes into a private store's name (a store may be shared between machines: a
    pid means something on its own host only)."""
    import socket

    return re.sub(r"[^A-Za-z0-9_.]", "_", socket.gethostname())[:64] or "host"


def remove_leftovers(root: Path, prefix: str) -> list[Path]:
    """Remove the private stores ``<root>/<prefix><host>-<pid>-*`` of this host whose process no longer exists
    (a killed collector's: 54 MB after five kills, before); returns what was removed. Another host's, a live
    process's and anything that is not a plain directory are left alone."""
    removed, mine = [], f"{prefix}{_host()}-"
    for d in root.glob(f"{mine}*"):
        pid = d.name[len(mine):].split("-")[0]
        if not pid.isdigit() or d.is_symlink() or not d.is_dir():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:  # gone (PermissionError: alive, another user's)
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
        except (PermissionError, OverflowError):
            pass
    return removed


@contextlib.contextmanager
def store_at(path: Path):
    """``$MINARI_DATASETS_PATH`` pointed at ``path`` for the duration, and restored (or unset) after."""
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield Path(path)
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def install(new: Path, final: Path, root: Path, dataset_id: str) -> None:
    """Move the complete dataset ``new`` to ``final`` in the store ``root``; an existing ``final`` is renamed
    aside first and removed only once ``new`` is in place (the caller holds :func:`store_lock`; the swap waits
    for every read of the old version to end: :func:`version_lock`)."""
    with version_lock(dataset_id, exclusive=True, root=root):
        _swap(new, final, root)


def _swap(new: Path, final: Path, root: Path) -> None:
    inside(final, root)
    final.parent.mkdir(parents=True, exist_ok=True)
    if not (final.exists() or final.is_symlink()):
        os.rename(new, final)
        return
    old = final.with_name(f".{final.name}.old-{os.getpid()}")
    os.rename(final, old)  # renames a symbolic link itself, never its target
    os.rename(new, final)
    if old.is_symlink():
        old.unlink()
    else:
        shutil.rmtree(old, ignore_errors=True)


class MinariMetadata(BaseModel):
    """What a Minari dataset's ``data/metadata.json`` must hold before Minari is let read it. Its spaces are
    required: without them ``MinariStorage.read`` calls ``gymnasium.make`` on the file's ``env_spec``, which
    imports and calls whatever ``entry_point`` the file names — a dataset is data, never code.
    Other keys are kept as they are (strings, never imported or called)."""

    model_config = ConfigDict(extra="allow")

    data_format: Literal["hdf5", "arrow"]
    observation_space: str = Field(max_length=JSON_MAX_BYTES)
    action_space: str = Field(max_length=JSON_MAX_BYTES)
    total_steps: int = Field(ge=1, le=MAX_DATASET_ROWS)
    total_episodes: int = Field(ge=1, le=MAX_DATASET_ROWS)
    env_spec: str | None = None
    eval_env_spec: str | None = None


def invalid_line(path: Path, exc: ValidationError) -> str:
    """A file's first validation error as one line: the file, the field, pydantic's message and the value."""
    e = exc.errors()[0]
    field = ".".join(str(x) for x in e["loc"]) or "(top level)"
    return f"{path}: field {field}: {e['msg']} (got {str(e.get('input'))[:80]!r})"


def read_metadata(dataset_id: str) -> dict[str, Any]:
    """A local dataset's ``data/metadata.json`` as plain JSON, checked (:class:`MinariMetadata`; its spaces
    readable by Minari's space parser, which knows gymnasium's space types and nothing else), and its ``data``
    directory checked to hold regular files only, its HDF5 file no external link
    (:func:`~qdffdt_bench.data.hdf5_io.check_links`). One-line :class:`DatasetError` naming the file and field."""
    from minari.serialization import deserialize_space

    data = local_path(dataset_id) / "data"
    path = data / "metadata.json"
    meta = parse_json(read_regular(path, JSON_MAX_BYTES, DatasetError), str(path), DatasetError)
    if not isinstance(meta, dict):
        raise DatasetError(f"{path}: holds a JSON {type(meta).__name__}, not an object")
    for k in ("observation_space", "action_space"):
        if k not in meta:
            raise DatasetError(f"{path}: field {k}: missing; a dataset must declare its observation and action spaces "
                               "(Minari would build the env its env_spec names to find them, running the code that "
                               "names, which qdffdt-bench never does)")
    try:
        MinariMetadata.model_validate(meta)
    except ValidationError as exc:
        raise DatasetError(invalid_line(path, exc)) from None
    for k in ("observation_space", "action_space"):
        try:
            deserialize_space(meta[k])
        except Exception as exc:  # noqa: BLE001 - whatever the parser raises for a malformed space
            raise DatasetError(f"{path}: field {k}: not a space Minari can read ({type(exc).__name__}: "
                               f"{str(exc).splitlines()[0][:80] if str(exc) else ''})") from None
    for entry in data.rglob("*"):
        if entry.is_symlink() or not (entry.is_file() or entry.is_dir()):
            raise DatasetError(f"{entry}: a dataset's files must be regular files inside it (not links, FIFOs or "
                               "devices)")
    if meta["data_format"] == "hdf5" and (data / "main_data.hdf5").is_file():
        import h5py

        try:  # datasets' storage: as each is read (_hdf5_episodes), or all of them before Minari's reader
            with h5py.File(data / "main_data.hdf5", "r") as f:
                check_links(f, data / "main_data.hdf5")
        except OSError as exc:
            raise DatasetError(f"{data / 'main_data.hdf5'}: not a readable HDF5 file "
                               f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    return meta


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
            # Minari annotates these fields as lists, dicts or tuples; it stores arrays as they are
            observations=t.observations,  # pyright: ignore[reportArgumentType]
            actions=t.actions,  # pyright: ignore[reportArgumentType]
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
    # contained_tempdir: Minari makes the env (and eval env) from its spec to describe it, and a maze env made
    # leaves a file in the system temp dir
    with private_store(".tmp-") as tmp_store, contained_tempdir():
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
        final.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp_store / dataset_id, final)


def _stamp(ds: MinariDataset, provenance: dict[str, Any]) -> None:
    """Our provenance block in the dataset's metadata."""
    ds.storage.update_metadata({META_KEY: json.dumps(provenance, sort_keys=True)})


def read_minari(
    dataset_id: str,
    obs_transform: Callable[[Any], np.ndarray] | None = None,
    source: str = "minari",
) -> Dataset:
    """Load a local Minari dataset into trajectories: one version of it whole (under :func:`version_lock`), with
    the SHA-256 of the files read (``info.metadata["sha256"]``, for the provenance). :func:`_read_minari` reads."""
    if not exists_locally(dataset_id):
        raise DatasetError(f"Minari dataset '{dataset_id}' is not in the local store ({local_path(dataset_id)})")
    with version_lock(dataset_id):
        ds = _read_minari(dataset_id, obs_transform, source)
        ds.info.metadata["sha256"] = sha256_of(local_path(dataset_id))
        ds.info.metadata["collector"] = read_collector_record(dataset_id)  # the same version's
    return ds


class CollectorRecord(BaseModel):
    """:data:`COLLECTOR_RECORD`: the steps, seed and options a stand-in was collected with, and which of the
    options its data depend on (``Suite.dataset_options``; None: all)."""

    model_config = ConfigDict(extra="forbid")

    collect_steps: int = Field(ge=1, le=MAX_DATASET_ROWS)
    collect_seed: int = Field(ge=0, lt=2**63)
    options: dict[str, Any]
    dataset_options: list[str] | None = Field(default=None, max_length=1000)


def read_collector_record(dataset_id: str) -> dict | None:
    """The dataset's collector record as plain checked JSON, or None where there is none (a dataset not collected
    here, or collected before records were kept)."""
    path = local_path(dataset_id) / COLLECTOR_RECORD
    if not (path.exists() or path.is_symlink()):
        return None
    data = parse_json(read_regular(path, JSON_MAX_BYTES, DatasetError), str(path), DatasetError)
    try:
        return CollectorRecord.model_validate(data).model_dump()
    except ValidationError as exc:
        raise DatasetError(invalid_line(path, exc)) from None


def _read_minari(dataset_id: str, obs_transform: Callable[[Any], np.ndarray] | None, source: str) -> Dataset:
    """Load a local Minari dataset into trajectories.

    Args:
        obs_transform: maps an episode's observations (array or dict of arrays) to a
            (T+1, ...) array, e.g. taking the 4-d ``observation`` key of PointMaze.

    Episodes are copied into three contiguous buffers (:class:`_Packer`): every trajectory's arrays are views
    into them, laid out as :class:`FlatData` indexes observations, so it shares them instead of concatenating
    23k small arrays (maze2d-large). HDF5-stored datasets without JPEG frames are read with h5py directly
    (:func:`_hdf5_episodes`), skipping the ``infos`` groups nothing here uses; others go through Minari's
    ``iterate_episodes``. Both give the same arrays (tests/unit/test_data.py).
    """
    import minari
    from gymnasium import spaces

    if not exists_locally(dataset_id):
        raise DatasetError(f"Minari dataset '{dataset_id}' is not in the local store ({local_path(dataset_id)})")
    meta = read_metadata(dataset_id)  # before Minari sees the directory: nothing it names is run
    try:
        ds = minari.load_dataset(dataset_id)
    except Exception as exc:  # noqa: BLE001 - a damaged store entry, whatever Minari raises for it
        raise DatasetError(f"{local_path(dataset_id)}: Minari dataset '{dataset_id}' is unreadable "
                           f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); `qdffdt-bench "
                           "collect --force` rebuilds one of ours") from None
    discrete = isinstance(ds.action_space, spaces.Discrete)
    action_dim = int(ds.action_space.n) if discrete else int(np.prod(ds.action_space.shape))
    fast, where = _h5_readable(ds), local_path(dataset_id)
    packer = _Packer(int(ds.total_steps), int(ds.total_episodes), discrete, str(where))
    if not fast and meta["data_format"] == "hdf5":  # Minari's own reader opens the datasets: check them all first
        import h5py

        with h5py.File(ds.storage._file_path, "r") as f:  # pyright: ignore[reportAttributeAccessIssue]
            check_contained(f, ds.storage._file_path)  # pyright: ignore[reportAttributeAccessIssue]
    indices = ds.episode_indices
    ended = 0  # episodes whose last step carries a termination or a truncation
    # In chunks, the file reopened for each and the heap trimmed after it: HDF5 caches the metadata of every
    # group it has opened until the file closes (maze2d-large read in one go: +213 MB of RSS for 0.10 GiB of
    # arrays; in chunks of 500 episodes: +21 MB)
    for a in range(0, len(indices), READ_CHUNK):
        chunk = indices[a:a + READ_CHUNK]
        episodes = _hdf5_episodes(ds, chunk) if fast else (
            (ep.id, ep.observations, ep.actions, ep.rewards, ep.terminations[-1], ep.truncations[-1])
            for ep in ds.iterate_episodes(chunk))
        for ep_id, observations, actions, rewards, last_term, last_trunc in episodes:
            ended += bool(last_term) or bool(last_trunc)
            try:  # the suite's transform checks the layout; the dataset is named here, where it is known
                obs = obs_transform(observations) if obs_transform else np.asarray(observations)
            except DatasetError as exc:
                raise DatasetError(f"{where}: episode {ep_id}: observations: {exc}") from None
            packer.add(obs, actions, rewards, bool(last_term), f"{where}: episode {ep_id}")
        trim_heap()
    if ended == 0:  # episodes with no end marked anywhere: boundaries (and so RTGs and bootstraps) mean nothing
        raise DatasetError(f"{where}: terminations/truncations: none of the {len(indices)} episodes ends with a "
                           "termination or a truncation; the dataset's episode boundaries are not marked")
    prov = json.loads(meta[META_KEY]) if META_KEY in meta else {}
    info = DatasetInfo(
        dataset_id=dataset_id,
        source=source,
        stand_in=bool(prov.get("stand_in", False)),
        metadata={"provenance": prov, "total_steps": int(ds.total_steps), "total_episodes": int(ds.total_episodes),
                  "declared": metadata_claims(meta)},
    )
    return Dataset(trajectories=packer.trajectories, discrete=discrete, action_dim=action_dim, info=info)


def _h5_readable(ds: MinariDataset) -> bool:
    """Whether :func:`_hdf5_episodes` can read ``ds``: HDF5 storage, no JPEG-encoded frames, Box or (nested)
    Dict-of-Box observations, Box or Discrete actions."""
    from gymnasium import spaces

    def only_boxes(space: spaces.Space) -> bool:
        if isinstance(space, spaces.Dict):
            return all(only_boxes(s) for s in space.spaces.values())
        return isinstance(space, spaces.Box)

    meta = ds.storage.metadata
    return (meta.get("data_format") == "hdf5" and not meta.get("jpeg_encoding", False)
            and hasattr(ds.storage, "_file_path") and only_boxes(ds.observation_space)
            and isinstance(ds.action_space, (spaces.Box, spaces.Discrete)))


def _hdf5_episodes(ds: MinariDataset, indices: Iterable[int]):
    """(id, observations, actions, rewards, last termination, last truncation) per episode, read from Minari's
    HDF5 layout (``episode_<i>/{observations, actions, rewards, terminations, truncations}``, a Dict space as a
    group per key) as Minari's ``HDF5Storage.get_episodes`` reads it, minus the ``infos`` group: decoding it was
    most of the ~2 ms per episode Minari's reader spends (52 s for maze2d-large's 23,035 episodes)."""
    import h5py

    # h5py types every node as Group | Dataset | Datatype; in Minari's layout an episode is a group, its fields
    # datasets (or groups of them, a Dict space)
    # HDF5Storage's file (_h5_readable checked that the storage has one)
    path = ds.storage._file_path  # pyright: ignore[reportAttributeAccessIssue]

    def data(node: Any) -> Any:  # a dataset's values, refused if they lie outside the file
        check_storage(node, path)
        return node[()]

    def read(node: Any) -> Any:
        if isinstance(node, h5py.Group):
            return {k: read(node[k]) for k in node.keys()}
        return data(node)

    with h5py.File(path, "r") as f:
        for i in indices:
            g: Any = f[f"episode_{int(i)}"]
            yield (int(i), read(g["observations"]), data(g["actions"]), data(g["rewards"]),
                   data(g["terminations"])[-1], data(g["truncations"])[-1])


class _Packer:
    """Copies episodes into one observation, one action and one reward buffer, each episode at rows
    ``start … start + T`` (T + 1 observations; T actions and rewards, then one zero row), ``start`` advancing by
    T + 1: :class:`FlatData`'s layout. Buffers are allocated at the first episode (its transformed shape and
    dtype) from the dataset's own totals, so memory is the data's size with no per-episode allocations left
    behind (malloc keeps a heap of freed small arrays: 0.15 GiB after maze2d-large's read episode by episode)."""

    def __init__(self, total_steps: int, total_episodes: int, discrete: bool, where: str = "the dataset"):
        self.rows, self.discrete, self.where = total_steps + total_episodes, discrete, where
        self.obs: np.ndarray | None = None  # the three buffers, allocated at the first episode
        self.act: np.ndarray | None = None
        self.rew: np.ndarray | None = None
        self.at = 0
        self.trajectories: list[Trajectory] = []

    def _check_fits(self, obs: np.ndarray, act: np.ndarray) -> None:
        """The buffers the dataset's declared totals ask for, against the memory free now, before they are
        allocated: ``total_steps`` is a number in a file (10⁹ rows of a 17-d float64 observation: 127 GiB)."""
        from ..util.memory import refuse_beyond_free

        row = int(np.prod(obs.shape[1:], dtype=np.float64)) * obs.dtype.itemsize + \
            int(np.prod(act.shape[1:], dtype=np.float64)) * act.dtype.itemsize + 4
        refuse_beyond_free(float(self.rows) * row,
                           f"{self.where}: total_steps + total_episodes = {self.rows:,} rows of {row} bytes declare")

    def add(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, terminated: bool, where: str) -> None:
        act = np.asarray(actions)
        act = act.astype(np.int64).reshape(len(act)) if self.discrete else \
            act.astype(np.float32).reshape(len(act), -1)
        T, s = len(act), self.at
        if self.obs is None or self.act is None or self.rew is None:
            self._check_fits(obs, act)
            self.obs = np.empty((self.rows, *obs.shape[1:]), dtype=obs.dtype)
            self.act = np.zeros((self.rows, *act.shape[1:]), dtype=act.dtype)
            self.rew = np.zeros(self.rows, dtype=np.float32)
        if obs.shape[1:] != self.obs.shape[1:] or len(obs) != T + 1 or len(rewards) != T or s + T + 1 > self.rows:
            raise DatasetError(f"{where}: {len(obs)} observations of shape {obs.shape[1:]}, {T} actions, "
                               f"{len(rewards)} rewards do not fit the dataset's layout (T + 1 observations of "
                               f"shape {self.obs.shape[1:]}, T actions and rewards, {self.rows} rows in all from its "
                               "total_steps + total_episodes)")
        self.obs[s:s + T + 1] = obs
        self.act[s:s + T] = act
        self.rew[s:s + T] = rewards
        self.trajectories.append(Trajectory(self.obs[s:s + T + 1], self.act[s:s + T], self.rew[s:s + T], terminated))
        self.at = s + T + 1


# ------------------------------------------------------------------------------ what a dataset declares
# Minari metadata keys copied into the run's provenance as they are (scalars, or sets/lists as sorted lists)
PLAIN_KEYS = ("ref_min_score", "ref_max_score", "author", "algorithm_name", "description", "minari_version",
              "total_steps", "total_episodes", "dataset_id")


def env_name(env_id: str | None) -> str | None:
    """An env id without its namespace and version: ``ALE/Breakout-v5`` → ``Breakout``."""
    if not env_id:
        return None
    name = env_id.split("/")[-1]
    head, _, version = name.rpartition("-v")
    return head if head and version.isdigit() else name


def _env_spec(raw: Any) -> dict | None:
    if raw in (None, "", "null"):
        return None
    try:
        d = json.loads(raw) if isinstance(raw, str) else dict(raw)
    except (ValueError, TypeError, RecursionError):
        raise DatasetError(f"env spec {str(raw)[:80]!r}: not a JSON object") from None
    if not isinstance(d, dict):
        raise DatasetError(f"env spec {str(raw)[:80]!r}: not a JSON object")
    return {"id": d.get("id"), "max_episode_steps": d.get("max_episode_steps"), "kwargs": d.get("kwargs") or {}}


def _plain(v: Any) -> Any:
    if isinstance(v, (set, frozenset, tuple, list)):
        return sorted(str(x) for x in v)
    if hasattr(v, "item"):  # numpy scalars
        return v.item()
    return v


def metadata_claims(meta: dict) -> dict:
    """The dataset's own description from Minari's metadata: ``env_spec`` and ``eval_env_spec`` as
    ``{"id", "max_episode_steps", "kwargs"}`` (None when absent) and the plain keys of :data:`PLAIN_KEYS`."""
    out = {k: _env_spec(meta.get(k)) for k in ("env_spec", "eval_env_spec")}
    out.update({k: _plain(meta[k]) for k in PLAIN_KEYS if k in meta})
    return out


def read_metadata_claims(dataset_id: str) -> dict:
    """What a Minari dataset in the local store declares, from its ``data/metadata.json`` alone (no episode is
    read; the file checked as :func:`read_metadata` checks it); reference scores as numbers (Minari writes them
    as strings there)."""
    path = local_path(dataset_id) / "data" / "metadata.json"
    if not path.exists():
        raise DatasetError(f"eval.protocol = dataset: Minari dataset '{dataset_id}' is not in the local store "
                           f"({path.parent.parent}); the protocol reads the dataset's own eval env spec")
    meta = dict(read_metadata(dataset_id))
    for k in ("ref_min_score", "ref_max_score", "total_steps", "total_episodes"):
        if isinstance(meta.get(k), str):
            try:
                meta[k] = float(meta[k]) if "score" in k else int(meta[k])
            except ValueError:
                meta.pop(k)
    return metadata_claims(meta)
