"""Sweeps: a grid of suites × tasks × variants × option sets × presets × seeds, every cell an ordinary run.

A sweep is one or more *grids*, from the command line or a sweep file (a plugin's ``sweeps/*.toml``, by path or
by name; validated like the specs: frozen pydantic models, ``extra="forbid"``, one line per error)::

    name = "table1"
    [[grid]]
    suites = ["toy"]
    tasks = ["stitch"]                 # optional: each suite's default_tasks
    variants = ["dt", "ssdt"]
    presets = ["paper"]
    seeds = 10                         # optional: each spec's seeds
    options = [{}]                     # option sets: spec overrides by dotted key, and "alpha_fixed"
    [[grid]]
    ...

Every cell runs through :func:`qdffdt_bench.run.api.train_one` into
``<out>/<suite>/<task>/<label>/seed<k>``, so a finished cell is skipped, a killed one resumes, and two
workers can never write one cell (RunDir's lock). Each task's dataset is prepared once, in the
driver (:class:`Datasets`): by the local backend just before its first cell starts, by Ray before any. Backends:

- ``local``: a process pool here (``jobs`` workers, ``threads`` torch threads each; by default as many
  1-thread workers as there are cores: two 2-thread jobs on 2 cores run 4× slower each);
- ``ray``: every cell a Ray task (``num_cpus = threads``) on an existing cluster; the output directory
  must be a filesystem every worker shares (results are not shipped back).

A failed cell is reported with its log (``<out>/logs/<cell>.log``, appended to by every attempt) and does not
stop the others. Ctrl-C stops the sweep: no new cell starts, running cells checkpoint at their next step and
stop (:mod:`.interrupt`), and the same command resumes; a second Ctrl-C stops at once.
"""

from __future__ import annotations

import contextlib
import os
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict, Field

from ..util import files
from ..util.errors import BenchError

if TYPE_CHECKING:
    from rich.console import Console

    from ..contract.registry import Registry
    from ..util.progress import ProgressDisplay


class Grid(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    suites: list[str] = Field(min_length=1)
    tasks: list[str] | None = None
    """Tasks of every suite in the grid; None = each suite's default_tasks."""
    variants: list[str] = Field(min_length=1)
    presets: list[str] = Field(default=["paper"], min_length=1)
    seeds: int | None = Field(default=None, ge=1, le=10_000)
    """Seeds 0..seeds-1 of every cell; None = each spec's own."""
    options: list[dict[str, Any]] = Field(default=[{}], min_length=1)
    """Option sets, each crossed with every variant: spec overrides by dotted key (``"train.lambda_bc" = 10``),
    and ``alpha_fixed`` for ``--alpha-fixed``."""


class SweepFile(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    description: str = ""
    grid: list[Grid] = Field(min_length=1)


def load_sweep(path: Path) -> SweepFile:
    from ..specs.loader import load_toml_model

    return load_toml_model(path, SweepFile)


def plugin_sweeps(registry: Registry) -> dict[str, dict[str, Path]]:
    """Every installed suite's sweep files by name (:meth:`Suite.sweep_files`), suite by suite; a suite whose
    plugin lacks its simulator is asked too (its files are data: building it needs no simulator where its module
    imports without one), and one that cannot be built at all is left out."""
    import importlib.util

    from ..contract.suite import sweeps_in

    out = {}
    for suite_name in registry.suites.names():
        try:
            out[suite_name] = registry.suite(suite_name, require=False).sweep_files()
        except BenchError:  # it cannot be built here: its class's spec file, or its package (not imported)
            factory = registry.suites.registered(suite_name)
            folder = None
            if isinstance(getattr(factory, "spec_path", None), (str, Path)):
                folder = Path(factory.spec_path).parent / "sweeps"
            elif isinstance(factory, str):
                spec = importlib.util.find_spec(factory.split(":")[0].split(".")[0])
                places = list(spec.submodule_search_locations or []) if spec else []
                folder = Path(places[0]) / "sweeps" if places else None
            if folder is not None and folder.is_dir():
                out[suite_name] = sweeps_in(folder)
    return out


def find_sweep(name: str, registry: Registry) -> list[Path]:
    """The plugins' sweep files called ``name``, one per plugin that ships one: a study over several domains
    (Fig. 4) is one file per plugin under one name, run as one sweep. Every plugin whose suites cannot run here
    (its simulator's extra missing) is named in the error, so such a study never runs half of itself."""
    found: dict[Path, None] = {}
    by_suite = plugin_sweeps(registry)
    for sweep_files in by_suite.values():
        if name in sweep_files:
            found[sweep_files[name].resolve()] = None
    absent = sorted({why for s in registry.suites.names() if (why := registry.missing(registry.suites.owner[s]))
                     and (s not in by_suite or name in by_suite[s])})
    if absent:
        raise BenchError(f"sweep {name!r}: " + "; ".join(absent))
    if not found:
        known = sorted({n for sweep_files in by_suite.values() for n in sweep_files})
        raise BenchError(f"sweep {name!r}: not a file, and no installed plugin ships a sweep of that name "
                         f"(plugins' sweeps: {', '.join(known) or 'none'})")
    return list(found)


def sweep_grids(source: str | Path, registry: Registry) -> list[Grid]:
    """The grids of a sweep file (a path), or of every plugin's sweep file of that name joined in plugin order."""
    path = Path(source)
    if path.is_file() or path.suffix == ".toml" or len(path.parts) > 1:
        return list(load_sweep(path).grid)
    return [g for p in find_sweep(str(source), registry) for g in load_sweep(p).grid]


def narrow(grids: list[Grid], registry: Registry, suites: list[str] | None = None, tasks: list[str] | None = None,
           variants: list[str] | None = None, name: str = "the sweep") -> list[Grid]:
    """The part of a sweep file's grids on these suites, tasks and variants (None keeps all), so one domain of a
    joined sweep runs alone (``sweep table2_cpu --suites kitchen``). Each grid is split per suite, its tasks
    resolved to the suite's defaults where it names none; a name that matches no cell is an error, not an
    empty sweep."""
    out: list[Grid] = []
    seen: dict[str, set[str]] = {"suites": set(), "tasks": set(), "variants": set()}
    for g in grids:
        for s in g.suites:
            ts = g.tasks or registry.suite(s).default_tasks()
            seen["suites"].add(s)
            seen["tasks"].update(ts)
            seen["variants"].update(g.variants)
            if suites is not None and s not in suites:
                continue
            ts = [t for t in ts if tasks is None or t in tasks]
            vs = [v for v in g.variants if variants is None or v in variants]
            if ts and vs:
                out.append(g.model_copy(update={"suites": [s], "tasks": ts, "variants": vs}))
    for flag, given in (("suites", suites), ("tasks", tasks), ("variants", variants)):
        missing = sorted(set(given or []) - seen[flag])
        if missing:
            raise BenchError(f"--{flag}: {', '.join(missing)} not in {name} (its {flag}: "
                             f"{', '.join(sorted(seen[flag]))})")
    if not out:
        raise BenchError(f"{name}: no cell has these --suites, --tasks and --variants together")
    return out


@dataclass(frozen=True)
class Cell:
    suite: str
    task: str
    variant: str
    spec: Any  # the resolved TaskSpec (pickled to workers as it is: no cell is resolved twice)
    seed: int
    run_dir: str
    label: str
    dataset: dict | None = None  # Ray: where the driver found the dataset and its hash (data.sources.fingerprint)

    @property
    def name(self) -> str:
        return f"{self.suite}/{self.task} {self.label} seed{self.seed}"


def expand(grids: list[Grid], out: Path, registry: Registry) -> list[Cell]:
    """Every cell of the grids, in order, without duplicates (a cell named twice runs once)."""
    from ..store import runs
    from .api import resolve

    cells: dict[str, Cell] = {}
    for g in grids:
        for suite_name in g.suites:
            suite = registry.suite(suite_name)
            for task in g.tasks or suite.default_tasks():
                for preset in g.presets:
                    for variant in g.variants:
                        for opts in g.options:
                            opts = dict(opts)
                            alpha = opts.pop("alpha_fixed", None)
                            spec, label = resolve(suite, task, variant, preset, opts, alpha)
                            for seed in range(g.seeds or spec.seeds):
                                d = str(runs.run_dir(out, suite_name, task, label, seed))
                                cells.setdefault(d, Cell(suite_name, task, variant, spec, seed, d, label))
    return list(cells.values())


class FailedBefore(BenchError):
    """A cell's dataset whose preparation failed for an earlier cell (whose log holds the traceback)."""


class Datasets:
    """Each distinct dataset of a sweep made sure of once, by the driver (collected where that is its source), so
    no two workers ever collect the same one; workers load (and validate) their own. ``fingerprints``: a prepared
    cell also carries where its dataset lies and its hash, which the worker checks (Ray).

    The local backend prepares a dataset when the first cell that needs it is about to start, so a sweep from an
    empty store trains its first task while the others are still to collect (collecting all of Table 2's 22 before
    the first cell took hours); :meth:`check` first refuses, before anything runs, a dataset no source can give."""

    def __init__(self, registry: Registry, console: Console, fingerprints: bool = False) -> None:
        self.registry, self.console, self.fingerprints = registry, console, fingerprints
        self.done: dict[tuple, dict | None] = {}  # dataset key → its fingerprint (None: not asked for)
        self.failed: dict[tuple, str] = {}  # dataset key → why it could not be prepared (its cells fail with it)

    @staticmethod
    def key(cell: Cell) -> tuple:
        return cell.suite, cell.spec.data.dataset_id, cell.spec.data.hdf5_path

    def check(self, cells: list[Cell]) -> None:
        """The one-line error of the first cell whose dataset no source can give (a named file or id that is absent),
        before any collection or training."""
        from ..data.sources import refuse_missing

        for cell in {self.key(c): c for c in cells}.values():
            refuse_missing(cell.spec, self.registry.suite(cell.suite), allow_collect=True)

    def prepare(self, cell: Cell, progress: ProgressDisplay | None = None) -> Cell:
        """``cell`` with its dataset made sure of (once per dataset; a collection shows a bar in ``progress``).
        A preparation's error is raised as it is, and for every later cell of that dataset as one line."""
        import dataclasses

        from ..data.sources import fingerprint, prepare_dataset
        from ..util.progress import make_progress

        key, spec = self.key(cell), cell.spec
        if key in self.failed:
            raise FailedBefore(self.failed[key])
        if key not in self.done:
            suite = self.registry.suite(cell.suite)
            try:
                with contextlib.nullcontext(progress) if progress is not None else make_progress(self.console) as bars:
                    source = prepare_dataset(spec, suite, bars, self.console)
            except Exception as exc:  # its later cells fail with its first line; Ctrl-C is not caught
                self.failed[key] = f"dataset {spec.data.dataset_id}: {str(exc).splitlines()[0] if str(exc) else exc!r}"
                raise
            self.console.print(f"dataset {spec.data.dataset_id}: {'collected' if source == 'collect' else source}",
                               highlight=False, soft_wrap=True)
            self.done[key] = fingerprint(spec, suite) if self.fingerprints else None
        return dataclasses.replace(cell, dataset=self.done[key])


def log_path(out: Path, cell: Cell) -> Path:
    """``<out>/logs/<suite>-<task>-<label>-seed<k>.log``; a name past 200 bytes keeps a prefix and a hash of the
    whole (cut to a prefix alone, two seeds of a long label shared one log)."""
    import hashlib


    flat = f"{cell.suite}-{cell.task}-{cell.label}-seed{cell.seed}".replace("/", "-")
    if len(flat.encode()) > 200:
        flat = flat.encode()[:187].decode(errors="ignore") + "~" + hashlib.sha256(flat.encode()).hexdigest()[:12]
    return files.under(out, "logs", f"{flat}.log", what="cell log name")


def run_cell(cell: Cell, out: str, threads: int) -> dict:
    """One cell in this process (a local worker or a Ray task): its summary, or its error and log path."""
    _busy[0] = True  # a Ctrl-C now stops the cell (:func:`_sigint_unless_idle`)
    try:
        return _run_cell(cell, out, threads)
    finally:
        _busy[0] = False


def _run_cell(cell: Cell, out: str, threads: int) -> dict:
    import io

    import torch
    from rich.console import Console

    from ..contract.registry import default_registry
    from ..data.sources import check_fingerprint
    from .api import train_one

    if threads:
        torch.set_num_threads(threads)
    log = log_path(Path(out), cell)
    log.parent.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    console = Console(file=buf, width=120)
    try:
        if cell.dataset is not None:
            check_fingerprint(cell.dataset, cell.spec)
        reg = default_registry()
        summary = train_one(cell.spec, reg.suite(cell.suite), reg, Path(cell.run_dir), cell.seed,
                            console=console, allow_collect=False)
        result = {"ok": True, "summary": summary}
    except Exception as exc:  # noqa: BLE001 - reported, the sweep goes on (Ctrl-C is not caught: it stops it)
        console.print(traceback.format_exc())
        result = {"ok": False, "error": str(exc).splitlines()[0] if str(exc) else type(exc).__name__}
    finally:
        append_log(log, buf.getvalue())
    return {**result, "cell": cell.name, "log": str(log)}


def append_log(log: Path, text: str, who: str = "") -> None:
    """One attempt's entry in a cell's log, under a header naming when and which process (``who``: the sweep's
    driver, where it failed the cell itself). Appended: a re-run's "already complete" never hides an earlier
    attempt's log."""
    with open(log, "a") as f:
        f.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} pid {os.getpid()}{who and f' ({who})'}\n{text}")


def ready_cell(cell: Cell, datasets: Datasets, out: Path, progress: ProgressDisplay) -> Cell | dict:
    """The local backend's step before a cell starts: the cell with its dataset prepared, or its failed result (the
    dataset's error in its log: the first cell of that dataset gets its traceback). A finished cell needs no
    dataset (its worker skips it)."""
    from ..store import runs

    with contextlib.suppress(BenchError):  # a directory of another spec: the worker says so
        if runs.RunDir(cell.run_dir, spec=cell.spec).done:
            return cell
    try:
        return datasets.prepare(cell, progress)
    except FailedBefore as exc:
        why = detail = str(exc)
    except Exception:  # noqa: BLE001 - its cells fail, the sweep goes on (Ctrl-C is not caught)
        why, detail = datasets.failed[Datasets.key(cell)], traceback.format_exc()
    log = log_path(out, cell)
    append_log(log, detail.rstrip() + "\n", who="the sweep's driver")
    return {"ok": False, "error": why, "cell": cell.name, "log": str(log)}


def default_jobs(threads: int) -> int:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores // max(1, threads))


def sweep(grids: list[Grid], out: Path, backend: str = "local", jobs: int | None = None, threads: int = 1,
          address: str | None = None, registry: Registry | None = None, console: Console | None = None) -> list[dict]:
    """Run every cell of ``grids`` not done yet; returns one result per cell (``ok``, ``summary`` or ``error``,
    ``log``). Finished cells are skipped by the run directories themselves."""
    from rich.console import Console

    from ..contract.registry import default_registry
    from ..util.progress import make_progress, num

    registry = registry or default_registry()
    console = console or Console()
    if backend not in ("local", "ray"):
        raise BenchError(f"--backend: expected local or ray (got {backend!r})")
    if threads < 1 or (jobs is not None and jobs < 1):
        raise BenchError(f"--jobs and --threads: expected >= 1 (got jobs={jobs}, threads={threads})")

    files.make_dir(Path(out) / "logs")  # an unwritable --out is one line now, not a failure in every cell
    cells = expand(grids, Path(out), registry)
    datasets = Datasets(registry, console, fingerprints=backend == "ray")
    datasets.check(cells)  # a missing file is one line now, whichever dataset it is
    if backend == "ray":  # every Ray task is sent its dataset's location and hash: all are made sure of first
        cells = [datasets.prepare(c) for c in cells]
    else:
        import torch

        torch.set_num_threads(threads)  # a collection in this process beside the workers takes a worker's share
    results: list[dict] = []
    t0 = time.time()
    with make_progress(console) as progress:
        task = progress.add_task(f"sweep: {len(cells)} cells", total=len(cells), info="")

        def finished(res: dict) -> None:
            results.append(res)
            if res["ok"]:
                s = res["summary"]
                console.print(f"done {res['cell']}: score {num(s['final_score'])}", highlight=False, soft_wrap=True)
            else:
                console.print(f"[red]failed[/red] {res['cell']}: {res['error']} (log: {res['log']})",
                              highlight=False, soft_wrap=True)
            progress.update(task, advance=1, info=f"{sum(not r['ok'] for r in results)} failed")

        if backend == "local":
            _local(cells, str(out), jobs or default_jobs(threads), threads, finished,
                   lambda cell: ready_cell(cell, datasets, Path(out), progress))
        else:
            _ray(cells, str(out), threads, address, finished)
        progress.remove_task(task)
    failed = [r for r in results if not r["ok"]]
    console.print(f"sweep: {len(results) - len(failed)} of {len(cells)} cells done, {len(failed)} failed, "
                  f"{time.time() - t0:.0f} s; runs in {out}", highlight=False, soft_wrap=True)
    return results


def _worker_init() -> None:
    """A worker is killed with its driver (Linux's PR_SET_PDEATHSIG): a killed sweep leaves no orphan still
    writing a cell, so its re-run finds every cell free to resume. It runs in a process group of its own, so a
    terminal's Ctrl-C reaches the driver alone, which passes exactly one SIGINT on (:func:`_local`)."""
    import ctypes
    import signal

    os.setpgrp()
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: orphans finish their cell, and the run lock keeps it safe
        pass
    signal.signal(signal.SIGINT, _sigint_unless_idle)


_busy = [False]  # a worker is running a cell (run_cell)


def _sigint_unless_idle(signum: int, frame: object) -> None:
    """A worker's SIGINT outside a run's own handler: Ctrl-C as usual while it runs a cell, nothing while it waits
    for one. The driver passes a Ctrl-C to every worker; an idle one that died of it broke the pool, which then
    sent SIGTERM to the others — a second stop signal, which stopped each running cell at once instead of at its
    next step, checkpointed."""
    if _busy[0]:
        raise KeyboardInterrupt


def _local(cells: list[Cell], out: str, jobs: int, threads: int, finished: Callable[[dict], None],
           ready: Callable[[Cell], Cell | dict]) -> None:
    """``ready`` prepares a cell's dataset just before the cell starts (in this process, while the workers go on),
    or answers the cell's failed result."""
    if jobs == 1:
        for cell in cells:
            prepared = ready(cell)
            finished(prepared if isinstance(prepared, dict) else run_cell(prepared, out, threads))
        return
    import concurrent.futures as cf
    import multiprocessing as mp
    import signal

    # spawn: a fresh interpreter per worker (torch and forked thread pools do not mix)
    pool = cf.ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init)
    # a cell is handed to the pool only when a worker is free: the pool queues ahead what it is given, and a
    # queued cell would start after a Ctrl-C
    todo, running = iter(cells), set()

    def submit_next() -> None:
        for cell in todo:  # the next cell whose dataset is ready (one that cannot be prepared is reported failed)
            prepared = ready(cell)
            if isinstance(prepared, dict):
                finished(prepared)
                continue
            running.add(pool.submit(run_cell, prepared, out, threads))
            return

    from ..util.interrupt import Interrupted, sigterm_as_interrupt

    # SIGTERM / SIGHUP to the driver act as its Ctrl-C: each running cell gets a SIGINT and checkpoints
    with sigterm_as_interrupt():
        try:
            for _ in range(jobs):
                submit_next()
            while running:
                done, running = cf.wait(running, return_when=cf.FIRST_COMPLETED)
                for f in done:  # every finished cell reported before the next starts: a Ctrl-C in a collection
                    finished(f.result())  # of submit_next's loses none of them
                for _ in done:
                    submit_next()
        except KeyboardInterrupt as stop:
            # no new cell starts; each running one gets one SIGINT (it checkpoints at its next step and stops)
            def signal_workers(sig: int) -> None:
                for p in list((pool._processes or {}).values()):  # noqa: SLF001 - no public handle on the workers
                    if p.pid is None:  # not started
                        continue
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(p.pid, sig)

            signal_workers(signal.SIGINT)
            try:
                pool.shutdown(wait=True, cancel_futures=True)
            except KeyboardInterrupt:  # a second Ctrl-C: stop the workers now
                signal_workers(signal.SIGKILL)
                raise KeyboardInterrupt("sweep stopped at once (second Ctrl-C); running cells resume from their last "
                                        "checkpoint") from None
            # a collection the driver was making when it came says what it kept (data/chunks.py)
            kept = f" ({stop})" if isinstance(stop, Interrupted) and str(stop) else ""
            raise KeyboardInterrupt(f"sweep stopped; running cells checkpointed{kept}") from None
    pool.shutdown(wait=True)


def _ray(cells: list[Cell], out: str, threads: int, address: str | None, finished: Callable[[dict], None]) -> None:
    try:
        import ray
    except ImportError as exc:
        raise BenchError("--backend ray needs Ray: pip install -e '.[sweep]'") from exc
    if not address:
        raise BenchError("--backend ray: give the cluster's --address (e.g. 127.0.0.1:6379, from `ray start --head`)")
    ray.init(address=address, log_to_driver=False)
    pending = []
    try:
        remote = ray.remote(num_cpus=threads)(run_cell)
        pending = [remote.remote(cell, out, threads) for cell in cells]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            finished(ray.get(ready[0]))
    except KeyboardInterrupt:
        for ref in pending:  # queued cells never start; running ones stop (and resume from their last checkpoint)
            ray.cancel(ref)
        raise KeyboardInterrupt("sweep stopped; cancelled cells resume from their last checkpoint") from None
    finally:
        ray.shutdown()
