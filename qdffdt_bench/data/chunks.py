"""Collection in chunks that survive a stop.

A suite's collector that generates many steps (AntMaze's 1M, about an hour here) calls
:func:`collect_in_chunks` instead of its generator directly: the steps are generated ``chunk_steps`` at a
time, chunk c with its own seed (chunk 0 the collection's seed itself, so a collection of one chunk is what it
was before chunks existed; chunk c ≥ 1 ``SeedSequence([seed, c])``), and each finished chunk is written at
once, as plain arrays (never a pickle), into ``<store>/.partial/<dataset id>/<key>/``, where ``key`` names
everything the data depend on. A stopped collection (Ctrl-C, SIGTERM, a crash) keeps its finished chunks, and
the same command reads them back and generates only the rest: the result equals an uninterrupted collection's
bit for bit, since no chunk depends on another. :func:`~.sources.collect_dataset` says where the partial
chunks go (:func:`partial_dir`) and removes them once the dataset is installed.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..util.files import atomic_write_text, make_dir, under
from .trajectories import Trajectory

if TYPE_CHECKING:
    from ..specs.schema import TaskSpec
    from ..util.progress import ProgressDisplay

_partial: contextvars.ContextVar[Path | None] = contextvars.ContextVar("partial", default=None)


@contextlib.contextmanager
def partial_dir(path: Path | None):
    """Chunks of collections inside this block are kept under ``path`` (None: in memory only)."""
    token = _partial.set(path)
    try:
        yield
    finally:
        _partial.reset(token)


def chunk_seed(seed: int, c: int) -> int:
    """Chunk 0: ``seed``; chunk c ≥ 1: a seed of its own drawn from (seed, c)."""
    return int(seed) if c == 0 else int(np.random.SeedSequence([int(seed), c]).generate_state(1)[0])


def collect_in_chunks(spec: TaskSpec, steps: int, seed: int, chunk_steps: int,
                      generate: Callable[[int, int], tuple[list[Trajectory], Any]],
                      progress: ProgressDisplay | None = None) -> list[tuple[list[Trajectory], Any]]:
    """``generate(n, seed_c)`` → (trajectories, JSON-able stats) for each chunk of ``steps`` (n ≤ ``chunk_steps``);
    returns every chunk's (trajectories, stats) in order, reading kept chunks back instead of generating them."""
    n_chunks = max(1, -(-steps // chunk_steps))
    root = _partial.get()
    where = None
    if root is not None:
        key = {"suite": spec.suite, "task": spec.task, "data": spec.data.model_dump(mode="json"),
               "options": spec.options, "steps": steps, "seed": seed, "chunk_steps": chunk_steps}
        # every component checked for a planted link, not only .partial/<id> (files.under); key.json replaced, not
        # written through whatever is there
        where = under(root, hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16])
        make_dir(where)
        atomic_write_text(under(where, "key.json"), json.dumps(key, sort_keys=True, default=str))
    out, kept = [], 0
    task = progress.add_task(f"chunks of {spec.data.dataset_id}", total=n_chunks, info="") if progress else None
    try:
        for c in range(n_chunks):
            n = min(chunk_steps, steps - c * chunk_steps)
            path = under(where, f"chunk_{c:05d}.npz") if where is not None else None
            if path is not None and path.exists():
                out.append(_read(path))
                kept += 1
            else:
                trajs, stats = generate(n, chunk_seed(seed, c))
                if path is not None:
                    _write(path, trajs, stats)
                out.append((trajs, stats))
            if progress is not None and task is not None:
                progress.update(task, completed=c + 1, info=f"{kept} read back" if kept else "")
    except KeyboardInterrupt:
        from ..util.interrupt import Interrupted

        done = len(out)
        if where is None:
            raise
        raise Interrupted(f"collecting {spec.data.dataset_id}: {done} of {n_chunks} chunks "
                          f"({min(done * chunk_steps, steps)} of {steps} steps) kept in {where}") from None
    finally:
        if progress is not None and task is not None:
            progress.remove_task(task)
    return out


def remove_partial(root: Path) -> None:
    """The kept chunks of a dataset, once it is installed (``root``: its ``.partial/<id>`` directory)."""
    shutil.rmtree(root, ignore_errors=True)


# ----------------------------------------------------------------------------------- one chunk on disk
def _flat(prefix: str, obs: Any, arrays: dict) -> Any:
    """Observations (an array or a nested dict of arrays) into ``arrays``; returns their structure."""
    if isinstance(obs, dict):
        return {k: _flat(f"{prefix}/{k}", v, arrays) for k, v in obs.items()}
    arrays[prefix] = np.asarray(obs)
    return None


def _unflat(prefix: str, structure: Any, f: Mapping[str, np.ndarray]) -> Any:
    if isinstance(structure, dict):
        return {k: _unflat(f"{prefix}/{k}", v, f) for k, v in structure.items()}
    return f[prefix]


def _write(path: Path, trajs: list[Trajectory], stats: Any) -> None:
    arrays: dict[str, np.ndarray] = {}
    structures = []
    for i, t in enumerate(trajs):
        structures.append(_flat(f"{i}/obs", t.observations, arrays))
        arrays[f"{i}/actions"], arrays[f"{i}/rewards"] = np.asarray(t.actions), np.asarray(t.rewards)
        arrays[f"{i}/terminated"] = np.asarray(bool(t.terminated))
    meta = json.dumps({"n": len(trajs), "structures": structures, "stats": stats})
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".npz", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            # numpy's stubs read **arrays as possibly holding allow_pickle=; its keys are "<i>/..." paths
            np.savez(fh, __meta__=np.frombuffer(meta.encode(), np.uint8),
                     **arrays)  # pyright: ignore[reportArgumentType]
        os.replace(tmp, path)  # whole or absent: a stop mid-write leaves no chunk behind
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _read(path: Path) -> tuple[list[Trajectory], Any]:
    from .npy_io import read_npz

    f = read_npz(path)  # a chunk in .partial/ is a file on disk like any other: headers checked, no pickles
    meta = json.loads(f["__meta__"].tobytes().decode())
    trajs = [Trajectory(_unflat(f"{i}/obs", s, f), f[f"{i}/actions"], f[f"{i}/rewards"],
                        bool(f[f"{i}/terminated"])) for i, s in enumerate(meta["structures"])]
    return trajs, meta["stats"]


def joined(chunks: list[tuple[list[Trajectory], Any]]) -> tuple[list[Trajectory], Any]:
    """Every chunk's trajectories in order, and their stats summed (numbers added, dicts key by key)."""
    return [t for trajs, _ in chunks for t in trajs], _sum([s for _, s in chunks])


def _sum(items: list) -> Any:
    items = [x for x in items if x is not None]
    if not items:
        return None
    if isinstance(items[0], dict):
        keys = list(dict.fromkeys(k for x in items for k in x))
        return {k: _sum([x.get(k) for x in items]) for k in keys}
    if isinstance(items[0], (int, float)) and not isinstance(items[0], bool):
        return sum(items)
    return items[-1]
