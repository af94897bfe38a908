"""The ``qdffdt-bench`` command line (Typer). Commands stay thin: parse, then call :mod:`qdffdt_bench.run.api`.

Plugins may add a command group of their own (``registry.commands``), mounted as
``qdffdt-bench <plugin> ...`` by :func:`app_with_plugins` when the program starts; importing this
module loads no plugin.
"""

from __future__ import annotations

import shlex
import sys
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING, Any, overload

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from .contract.registry import default_registry, quiet_third_party
from .specs import flatten, load_suite_file, parse_set, validate_file
from .specs.variants import VARIANTS, all_structures
from .store.summary import BEHAVIOR, BEST, DATA_SCORE, FINAL, METRIC, METRICS, SEEDS
from .util.errors import BenchError, PluginError, SpecError
from .util.progress import num

if TYPE_CHECKING:
    from .contract.registry import Registry
    from .contract.suite import Suite

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Train, evaluate and compare QDFFDT and its ablations on offline-RL suites.")
spec_app = typer.Typer(no_args_is_help=True, help="Validate and show task specs.")
app.add_typer(spec_app, name="spec")
console = Console()
err_console = Console(stderr=True)


def fail(exc: BenchError) -> None:
    """Print a user-facing error (one line per problem) and exit with code 2."""
    for line in (exc.lines if isinstance(exc, SpecError) else [str(exc)]):
        err_console.print(f"[red]error:[/red] {escape(line)}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def stopped(exc: KeyboardInterrupt) -> None:
    """Ctrl-C (or SIGTERM, SIGHUP): say what was kept and how to go on (exit code 128 + the signal's number, as a
    shell reports it: 130 for SIGINT, 143 for SIGTERM, 129 for SIGHUP)."""
    from .util.interrupt import last_signal

    err_console.print(f"[yellow]stopped:[/yellow] {escape(str(exc) or 'interrupted')}; the same command resumes",
                      highlight=False, soft_wrap=True)
    raise typer.Exit(128 + last_signal())


def _suite(name: str):
    return default_registry().suite(name)


@app.command()
def run(
    suite: str = typer.Option(..., help="Suite name (see `qdffdt-bench suites`)."),
    task: str | None = typer.Option(None, help="One task; default: the suite's default_tasks."),
    variant: str = typer.Option("qdffdt", help=f"One of: {', '.join(VARIANTS)}."),
    seeds: int | None = typer.Option(None, help="Number of seeds (0..N-1); default: the spec's."),
    seed: int | None = typer.Option(None, help="Only this seed (instead of --seeds): one seed of a set, rerun or "
                                    "run beside the others by another process."),
    preset: str = typer.Option("paper", help="A preset of the suite's spec file: paper = the paper's hyperparameters, "
                               "smoke = minutes on 2 CPUs; most suites add cpu, a longer CPU budget. "
                               "`qdffdt-bench suites` lists each suite's."),
    out: Path = typer.Option(Path("runs"), help="Root of the run directories."),
    device: str = typer.Option("auto", help="auto (CUDA when torch sees a GPU, else cpu) | cpu | cuda."),
    alpha_fixed: float | None = typer.Option(None, help="Fix α̂ to this value (Table 3)."),
    fusion: str | None = typer.Option(None, help="add (Eq. 5) | cat (Eq. 9)."),
    bellman: str | None = typer.Option(None, help="nstep | 1step (Eq. 7)."),
    context: int | None = typer.Option(None, help="Context length K."),
    set_: list[str] = typer.Option([], "--set", help="Override any spec key: --set train.steps=500."),
    collect: bool = typer.Option(True, help="Generate the dataset locally if no source exists."),
    logger: list[str] = typer.Option([], "--logger", help="Also log to: tensorboard (CSV beside the JSONL always)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the plan (runs, each dataset's source, steps, model "
                                 "size) and its estimated time on this device, then exit: nothing is collected, "
                                 "trained or written."),
) -> None:
    """Train and evaluate VARIANT on every (task, seed); prints the scores (mean ± std over seeds).

    First, before any collection or training, the plan: tasks × seeds, each dataset's source (found, or to
    collect: a local stand-in), training steps, model size, and the whole job's estimated time on this device
    from a probe of a few seconds."""
    from .run.api import train
    from .run.scores import seeds_cell

    def line(s: dict, run_dir: Path) -> None:
        console.print(summary_text(s, run_dir), highlight=False, soft_wrap=True)

    named = {"model.fusion": fusion, "train.bellman": bellman, "model.context_len": context}
    try:
        overrides = {**flatten(parse_set(list(set_))), **{k: v for k, v in named.items() if v is not None}}
        summaries = train(suite, task, variant, seeds, preset, out, overrides, alpha_fixed=alpha_fixed,
                          device=device, allow_collect=collect, console=console, on_result=line,
                          loggers=("csv", *[name for name in logger if name != "csv"]), plan=True,
                          dry_run=dry_run, seed=seed)
    except BenchError as exc:
        fail(exc)
    except KeyboardInterrupt as exc:
        stopped(exc)
    if dry_run:
        return
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for s in summaries:
        groups[(s["task"], s["label"], s["metric"])].append(s)
    table = Table(title=f"{suite} — {variant}")
    for col in ("task", "variant", METRIC.header, f"{FINAL.header} (mean ± std)", SEEDS.header):
        table.add_column(col, overflow="fold")  # a long run label wraps, never ends in "…"
    for (t, label, metric), ss in groups.items():
        scores = [s.get(FINAL.field) for s in ss]
        table.add_row(t, label, metric_name(metric), seeds_cell(scores), str(len(scores)))
    console.print(table)


def metric_name(metric: str | None) -> str:
    """A summary's ``metric`` as the run table names it (a success rate in %); "—" when unknown."""
    name = METRICS.get(metric or "")
    return "—" if name is None else name + (" %" if metric == "success" else "")


def summary_text(s: dict[str, Any], run_dir: Path) -> str:
    """What ``run`` prints for one finished run (summary.json's fields, named by their columns in
    ``store.summary``); any score may be missing (None, or absent in an older summary): a task without a
    behaviour policy (pen-cloned) or a data score, a run with per-target scores (variants without Q), a success
    rate instead of a normalised score."""
    g = s.get

    def score(x: float | None) -> str:
        return num(x) + (" %" if x is not None and g(METRIC.field) == "success" else "")

    name = METRICS.get(g(METRIC.field) or "", "score")
    best_at = f" at step {g('best_step')}" if g("best_step") is not None else ""
    lines = [f"{g('suite')}/{g('task')} {g('label')} seed {g('seed')}: {name} {score(g(FINAL.field))} "
             f"({BEST.header} {score(g(BEST.field))}{best_at})"]
    if g("final_per_target"):
        lines.append("  per target: " + ", ".join(f"{num(p.get('target'), 'g')} → {num(p.get('score_mean'))}"
                                                  for p in s["final_per_target"]))
    scores = dict(g(BEHAVIOR.field) or {})
    # "behavior" is the suite's behaviour policy itself, the others are related controllers (named)
    own = num(scores.pop("behavior")) if "behavior" in scores else ("" if scores else "—")
    others = ", ".join(f"{k} {num(v)}" for k, v in scores.items())
    behavior = f"{own} ({others})" if own and others else own or others
    # our own controller's score (the stand-in's behaviour policy), never the dataset's: real data have none here
    lines.append(f"  {DATA_SCORE.header} {num(g(DATA_SCORE.field))}; {BEHAVIOR.header} {behavior}")
    lines.append(f"  results in {run_dir}")
    return "\n".join(lines)


@overload
def _csv(value: str) -> list[str]: ...
@overload
def _csv(value: str | None) -> list[str] | None: ...
def _csv(value: str | None) -> list[str] | None:
    return [v.strip() for v in value.split(",") if v.strip()] if value else None


def _int(value: str, flag: str) -> int:
    try:
        return int(value.strip())
    except ValueError:
        raise BenchError(f"{flag}: expected whole numbers (got {value.strip()!r})") from None


@app.command("sweep")
def sweep_cmd(
    sweep_file: str | None = typer.Argument(None, help="A sweep file, or the name of sweep files the plugins "
                                            "ship (`qdffdt-bench suites` lists them); or give the grid below."),
    suites: str | None = typer.Option(None, help="Comma-separated suites (with a sweep file: only its cells "
                                      "on these)."),
    tasks: str | None = typer.Option(None, help="Comma-separated tasks; default: each suite's default_tasks "
                                     "(with a sweep file: only its cells on these)."),
    variants: str | None = typer.Option(None, help="Comma-separated variants (with a sweep file: only these)."),
    seeds: int | None = typer.Option(None, help="Seeds per cell; default: each spec's (overrides a sweep file's)."),
    preset: str | None = typer.Option(None, help="Comma-separated presets; default: paper."),
    set_: list[str] = typer.Option([], "--set", help="A spec override for every cell of the command-line grid."),
    out: Path = typer.Option(Path("runs"), help="Root of the run directories."),
    backend: str = typer.Option("local", help="local (a process pool here) | ray (an existing Ray cluster)."),
    jobs: int | None = typer.Option(None, help="local: parallel workers; default: cores // threads."),
    threads: int = typer.Option(1, help="torch threads per cell (and Ray CPUs per task)."),
    address: str | None = typer.Option(None, help="ray: the cluster's address, e.g. 127.0.0.1:6379."),
) -> None:
    """Run a grid of suites × tasks × variants × options × presets × seeds; every cell is an ordinary run
    directory (finished cells are skipped, killed ones resume), one line per finished cell."""
    from .contract.registry import default_registry
    from .run.sweep import Grid, narrow, sweep, sweep_grids
    from .specs import flatten

    try:
        if sweep_file is not None:
            grids = sweep_grids(sweep_file, default_registry())
            if suites or tasks or variants:
                grids = narrow(grids, default_registry(), _csv(suites), _csv(tasks), _csv(variants), sweep_file)
            if seeds is not None:
                grids = [g.model_copy(update={"seeds": seeds}) for g in grids]
        else:
            if not suites or not variants:
                raise BenchError("sweep: give a SWEEP_FILE, or --suites and --variants")
            grids = [Grid(suites=_csv(suites), tasks=_csv(tasks), variants=_csv(variants),
                          presets=_csv(preset) or ["paper"], seeds=seeds, options=[flatten(parse_set(list(set_)))])]
        results = sweep(grids, out, backend, jobs, threads, address, console=console)
    except BenchError as exc:
        fail(exc)
    except KeyboardInterrupt as exc:
        stopped(exc)
    if any(not r["ok"] for r in results):
        raise typer.Exit(1)


@app.command("evaluate")
def evaluate_cmd(
    run_dir: Path = typer.Argument(..., help="A run directory (…/seed<k>) with a checkpoint."),
    episodes: int | None = typer.Option(None, help="Episodes; default: the run's eval.episodes."),
    seed: int = typer.Option(0, help="Seed of the evaluation envs and RTG candidates."),
    video: Path | None = typer.Option(None, help="Write every episode as an MP4 into this directory."),
    device: str = typer.Option("cpu", help="cpu | cuda | auto."),
) -> None:
    """Re-evaluate a finished or checkpointed run; prints its score (and writes videos with --video)."""
    from .run.api import load
    from .util.progress import make_progress

    try:
        if episodes is not None and episodes < 1:
            raise BenchError(f"--episodes: expected a number of episodes >= 1 (got {episodes})")
        if video is not None:  # before loading anything: the MP4 writer is an extra
            try:
                import imageio  # noqa: F401
                import imageio_ffmpeg  # noqa: F401
            except ImportError as exc:
                raise BenchError(f"--video needs the video extra ({exc.name} is not installed): "
                                 "pip install -e '.[video]'") from None
        agent = load(run_dir, device=device)
        if not agent.finished:  # a mid-training checkpoint is never scored silently
            console.print(f"[yellow]warning: {run_dir} is unfinished: evaluating its checkpoint at stage "
                          f"{agent.stage}, policy step {agent.step} of {agent.spec.train.steps}[/yellow]",
                          highlight=False, soft_wrap=True)
        with make_progress(console, every=0) as progress:  # a line per episode when not on a terminal
            res = agent.evaluate(episodes=episodes, seed=seed, video_dir=video, progress=progress)
    except BenchError as exc:
        fail(exc)
    metric = "success rate %" if agent.spec.eval.score == "success" else "normalized score"
    which = f"policy step {agent.step} of {agent.spec.train.steps}" + ("" if agent.finished else ", unfinished")
    console.print(f"{run_dir}: {metric} {res['score_mean']:.1f} over {len(res['scores'])} episodes "
                  f"(return {res['return_mean']:.2f}; the checkpoint at {which})", highlight=False, soft_wrap=True)
    if video is not None:
        console.print(f"videos: {video}", highlight=False, soft_wrap=True)


@app.command("rescore")
def rescore_cmd(
    run_dir: Path = typer.Argument(..., help="A run directory (…/seed<k>) trained with train.keep_checkpoints."),
    rules: str = typer.Option(..., help="Comma-separated: argmax, softmax, first, per_target, data_targets, "
                                        "qt (eval.rules)."),
    episodes: int | None = typer.Option(None, help="Episodes; default: the run's eval.episodes."),
    steps: str | None = typer.Option(None, help="Comma-separated policy steps: only the checkpoints kept at "
                                     "these (default: every one)."),
    device: str = typer.Option("cpu", help="cpu | cuda | auto."),
) -> None:
    """Score a run's kept checkpoints under other evaluation rules, without retraining, into its rescore.jsonl
    (each with its original evaluation's env seeds: the run's own rule gives back eval.jsonl's scores)."""
    from .run.api import rescore
    from .util.progress import make_progress

    try:
        if episodes is not None and episodes < 1:
            raise BenchError(f"--episodes: expected a number of episodes >= 1 (got {episodes})")
        with make_progress(console, every=0) as progress:
            at = None if steps is None else [_int(v, "--steps") for v in steps.split(",") if v.strip()]
            rows = rescore(run_dir, [r.strip() for r in rules.split(",") if r.strip()], episodes, device,
                           progress=progress, steps=at)
    except BenchError as exc:
        fail(exc)
    for row in rows:
        scores = ", ".join(f"{name} {r['score_mean']:.1f}" for name, r in row["rules"].items())
        console.print(f"step {row['step']}: {scores}", highlight=False, soft_wrap=True)
    console.print(f"written to {Path(run_dir) / 'rescore.jsonl'}", highlight=False, soft_wrap=True)


@app.command("trust-checkpoint")
def trust_checkpoint_cmd(
    path: Path = typer.Argument(..., help="A checkpoint.pt (or the run directory holding it)."),
    yes: bool = typer.Option(False, "--yes", help="I know where this file came from: unpickle it."),
) -> None:
    """Convert a checkpoint an older version wrote (with Python objects inside) to today's plain-data format.

    This unpickles the file fully, which runs whatever code it holds: only for files whose origin you trust.
    Every other command reads checkpoints with torch's weights-only loader and refuses such files."""
    from .store import runs

    try:
        p = path / runs.RunDir.CHECKPOINT if path.is_dir() else path
        if not p.is_file():
            raise BenchError(f"{p}: no such checkpoint")
        if not yes:
            raise BenchError(f"{p}: converting unpickles the file, which can run any code it holds; re-run with "
                             "--yes if you trust where it came from")
        spec = p.parent / runs.RunDir.SPEC
        runs.trust_checkpoint(p, runs.RunDir(p.parent).read_spec().hash() if spec.exists() else None)
        console.print(f"{p}: rewritten as plain data (tensors, numbers, strings, lists, dicts)")
    except BenchError as exc:
        fail(exc)


@app.command()
def collect(
    suite: str = typer.Option(...), task: str | None = typer.Option(None),
    steps: int | None = typer.Option(None, help="Dataset size; default: the spec's data.collect_steps."),
    seed: int | None = typer.Option(None), force: bool = typer.Option(False, help="Overwrite an existing one."),
) -> None:
    """Generate a suite's dataset(s) locally, as Minari datasets marked as local stand-ins."""
    from .data import minari_io
    from .data.sources import collect_dataset
    from .util.progress import make_progress

    try:
        s = _suite(suite)
        for t in [task] if task else s.tasks():
            spec = s.spec(t)
            did = spec.data.dataset_id
            if minari_io.exists_locally(did) and not force:
                console.print(f"{did}: already in the local store ({minari_io.local_path(did)}); --force to redo")
                continue
            with make_progress(console) as progress:  # --force: the old one is replaced only once the new is whole
                made = collect_dataset(spec, s, progress, steps=steps, seed=seed, force=force, console=console)
            console.print(f"{did}: {'written to' if made else 'collected meanwhile by another process:'} "
                          f"{minari_io.local_path(did)}")
    except BenchError as exc:
        fail(exc)
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM: the finished chunks are kept (data.chunks)
        stopped(exc)


@app.command()
def suites() -> None:
    """List suites, their presets and tasks, and which dataset source each task would use."""
    from rich.measure import Measurement

    from .data.sources import dataset_status
    from .run.sweep import plugin_sweeps

    try:
        reg = default_registry()
        listing = []  # (suite, plugin, presets, [(task, dataset id, source)])
        for name in reg.suites.names():
            why = reg.missing(reg.suites.owner[name])
            if why:
                listing.append((name, reg.suites.owner[name], "—", [("—", "—", f"unavailable: {why}")]))
                continue
            s = reg.suite(name)
            rows = [(t, s.spec(t).data.dataset_id, dataset_status(s.spec(t), s)) for t in s.tasks()]
            listing.append((name, reg.suites.owner[name], ", ".join(s.presets()), rows))
        sweeps: dict[str, list[str]] = {}  # sweep name -> the suites whose plugins ship a file of that name
        for name, files in plugin_sweeps(reg).items():
            for sweep_name in files:
                sweeps.setdefault(sweep_name, []).append(name + (" (unavailable)" if reg.missing(
                    reg.suites.owner[name]) else ""))
    except BenchError as exc:
        fail(exc)
    # names are what this command is for: never cut. The table only where it fits whole, plain lines otherwise
    # (and always when piped, so grep and cut see one task per line)
    table = Table(title="suites")
    for col in ("suite", "plugin", "presets", "task", "dataset", "source"):
        table.add_column(col, no_wrap=col in ("suite", "task", "dataset"))
    for name, plugin, presets, rows in listing:
        for i, (t, did, source) in enumerate(rows):
            table.add_row(*((name, plugin, presets) if i == 0 else ("", "", "")), t, did, source)
    natural = Measurement.get(console, console.options.update_width(10_000), table).maximum  # unwrapped width
    if console.is_terminal and natural <= console.width:
        console.print(table)
    else:
        every = [row for *_, rows in listing for row in rows]
        wt, wd = (max((len(row[i]) for row in every), default=0) for i in (0, 1))
        for name, plugin, presets, rows in listing:
            console.print(f"{name}  (plugin {plugin}; presets {presets})", highlight=False, soft_wrap=True,
                          markup=False)
            for t, did, source in rows:
                console.print(f"  {t:<{wt}}  {did:<{wd}}  {source}", highlight=False, soft_wrap=True, markup=False)
    if sweeps:  # `qdffdt-bench sweep NAME` runs every plugin's file of that name
        console.print("sweeps: " + ", ".join(f"{n} ({'+'.join(by)})" for n, by in sorted(sweeps.items())),
                      highlight=False, soft_wrap=True, markup=False)


@spec_app.command("validate")
def spec_validate(paths: list[Path] = typer.Argument(..., help="Spec files (a plugin's <suite>.toml).")) -> None:
    """Resolve every task × variant × preset of each file; one line per error, exit code 2."""
    reg = default_registry()
    errors: list[str] = []
    unchecked: list[str] = []
    for path in paths:
        try:
            name = load_suite_file(path).suite
        except SpecError as exc:
            errors += exc.lines
            continue
        if name not in reg.suites:
            unchecked.append(f"{path}: suite '{name}' is not installed, so its [options] were not checked "
                             "against the suite's options model")
        options_model = reg.suite(name).options_model if name in reg.suites else None
        found = validate_file(path, all_structures(), options_model)
        if not found and name in reg.suites:  # the suite's own static checks, on every task × preset
            found = suite_check_lines(reg.suite(name), path)
        errors += found
    if errors:
        for line in errors:
            err_console.print(line, highlight=False, soft_wrap=True, markup=False)
        raise typer.Exit(2)
    for line in unchecked:
        err_console.print(f"[yellow]note:[/yellow] {escape(line)}", highlight=False, soft_wrap=True)
    console.print(f"ok: {', '.join(map(str, paths))}")


def suite_check_lines(suite: Suite, path: str | Path) -> list[str]:
    """``Suite.check`` on every task × preset of ``path`` (qdffdt's structure), one line per problem."""
    from .specs import resolve_spec
    from .specs.variants import variant_structure

    sf, lines = load_suite_file(path), []
    structure, forced = variant_structure("qdffdt")
    for task in sf.tasks:
        for preset in sf.presets:
            spec = resolve_spec(path, task, structure, preset, None, forced, suite.options_model)
            lines += [f"{path}: tasks.{task} (preset {preset}): {msg}" for msg in suite.check(spec)
                      if f"{path}: tasks.{task} (preset {preset}): {msg}" not in lines]
    return lines


@spec_app.command("show")
def spec_show(
    suite: str = typer.Option(...), task: str = typer.Option(...), variant: str = typer.Option("qdffdt"),
    preset: str = typer.Option("paper"), set_: list[str] = typer.Option([], "--set"),
) -> None:
    """Print the resolved spec (every key) as JSON."""
    import json

    try:
        spec = _suite(suite).spec(task, variant, preset, parse_set(list(set_)))
    except BenchError as exc:
        fail(exc)
    sys.stdout.write(json.dumps(spec.model_dump(mode="json"), indent=2) + "\n")


@app.command()
def report(
    root: Path = typer.Argument(Path("runs"), help="A directory of runs."),
    layout: str | None = typer.Option(None, help="A paper layout: table2, table3, table8, table9 (ours beside the "
                                      "paper's numbers), fig4, fig5 (a table and a PNG), fig7 (per run with a learned "
                                      "α̂: statistics and a PNG each); rules (every evaluation rule per step), "
                                      "critic (the critic's diagnostics per step), targets (the targets against the "
                                      "data's returns)."),
    out: Path | None = typer.Option(None, help="Where the report's (or the layout's) files go, e.g. "
                                    "docs/results/NAME; default: ROOT."),
    last: int = typer.Option(1, min=1, help="The final score of a run: the mean of its last N evaluations "
                             "(eval.jsonl). Default 1: its last evaluation, as summary.json records it (the tables "
                             "before this option)."),
    compare: list[str] = typer.Option([], "--compare", help="X,Y: the probability of improvement P(X > Y) of one run "
                                      "label (or variant) over another, per task and over the tasks both ran, with "
                                      "its 95 % CI and improvement.png (repeatable; needs rliable)."),
    stats: bool | None = typer.Option(None, "--stats/--no-stats", help="Mean and IQM per task and over all tasks "
                                      "with stratified-bootstrap 95 % CIs (rliable): stats.csv, intervals.png, "
                                      "profiles.png. Default: when rliable is installed (report.md says so when not); "
                                      "--stats fails without it."),
    reps: int | None = typer.Option(None, min=100, help="Bootstrap resamples per CI; default 2000."),
) -> None:
    """Mean ± sample std over seeds as Markdown (report.md) and CSV (report.csv), learning-curve and loss plots,
    and rliable's mean and IQM with bootstrap CIs; with --layout, one of the paper's tables as Markdown, CSV and
    LaTeX."""
    from .report import write_layout, write_report

    if not root.exists():
        fail(BenchError(f"{root}: no such directory"))
    try:
        if layout and (compare or stats or reps):
            raise BenchError("--compare, --stats and --reps apply to the plain report, not to --layout")
        command = shlex.join(["qdffdt-bench", "report", str(root), *(["--layout", layout] if layout else []),
                              *(["--last", str(last)] if last != 1 else []),
                              *[a for c in compare for a in ("--compare", c)],
                              *([] if stats is None else ["--stats" if stats else "--no-stats"]),
                              *(["--reps", str(reps)] if reps else []), *(["--out", str(out)] if out else [])])
        md, paths = write_layout(root, layout, out, last, command) if layout else \
            write_report(root, last, stats, tuple(compare), reps, out, command)
    except BenchError as exc:
        fail(exc)
    sys.stdout.write(md)
    for p in paths:
        console.print(f"{'plot' if p.suffix == '.png' and not layout else 'written'}: {p}")


_mounted: set[str] = set()


def app_with_plugins(registry: Registry | None = None) -> typer.Typer:
    """``app`` with every plugin's command group mounted under the plugin's name (idempotent)."""
    reg = registry or default_registry()
    for name in reg.commands.names():
        if name not in _mounted:
            why = reg.missing(reg.commands.owner[name])
            if why:  # its modules are not installed: the group is one command that says so
                _unavailable(name, why)
            else:
                app.add_typer(reg.commands.get(name), name=name)
            _mounted.add(name)
    return app


def _unavailable(name: str, why: str) -> None:
    @app.command(name, help=f"(unavailable here: {why})", add_help_option=False,
                 context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
    def _stub(ctx: typer.Context) -> None:
        fail(PluginError(why))


def main() -> None:
    """The ``qdffdt-bench`` program: plugins' commands mounted, then the command line parsed."""
    quiet_third_party()
    try:
        cli = app_with_plugins()
    except BenchError as exc:
        err_console.print(f"[red]error:[/red] {escape(str(exc))}", highlight=False, soft_wrap=True)
        raise SystemExit(2) from None
    except KeyboardInterrupt as exc:  # a plugin that hangs in its import or register(), stopped with Ctrl-C
        err_console.print(f"[yellow]stopped:[/yellow] {escape(str(exc) or 'interrupted')}", highlight=False,
                          soft_wrap=True)
        raise SystemExit(130) from None
    cli()


if __name__ == "__main__":
    main()
