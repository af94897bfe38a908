"""The ``qdffdt-bench`` command line (Typer). Commands stay thin: parse, resolve, call the runner."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from . import runs
from .algo.variants import VARIANTS, all_structures
from .errors import BenchError, SpecError
from .registry import default_registry
from .specs import load_suite_file, parse_set, validate_file

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Train, evaluate and compare QDFFDT and its ablations on offline-RL suites.")
spec_app = typer.Typer(no_args_is_help=True, help="Validate and show task specs.")
app.add_typer(spec_app, name="spec")
behavior_app = typer.Typer(no_args_is_help=True, help="Train behaviour policies and export their replay buffers.")
app.add_typer(behavior_app, name="behavior")
console = Console()
err_console = Console(stderr=True)


def _fail(exc: BenchError) -> None:
    for line in (exc.lines if isinstance(exc, SpecError) else [str(exc)]):
        err_console.print(f"[red]error:[/red] {line}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def _suite(name: str):
    return default_registry().suite(name)


def _resolve(suite, task, variant, preset, alpha_fixed=None, fusion=None, bellman=None, context=None,
             sets=()):
    overrides = parse_set(list(sets))
    if fusion:
        overrides.setdefault("model", {})["fusion"] = fusion
    if context:
        overrides.setdefault("model", {})["context_len"] = context
    if bellman:
        overrides.setdefault("train", {})["bellman"] = bellman
    spec = suite.spec(task, variant, preset, overrides, alpha_fixed)
    extra = {k: v for k, v in (("alpha", alpha_fixed), ("fusion", fusion), ("bellman", bellman),
                               ("K", context)) if v is not None}
    extra.update({s.partition("=")[0].split(".")[-1]: s.partition("=")[2] for s in sets})
    if preset != "paper":
        extra["preset"] = preset
    return spec, runs.run_label(variant, extra)


@app.command()
def run(
    suite: str = typer.Option(..., help="Suite name (see `qdffdt-bench suites`)."),
    task: str | None = typer.Option(None, help="One task; default: the suite's default_tasks."),
    variant: str = typer.Option("qdffdt", help=f"One of: {', '.join(VARIANTS)}."),
    seeds: int | None = typer.Option(None, help="Number of seeds (0..N-1); default: the spec's."),
    preset: str = typer.Option("paper", help="paper = the paper's hyperparameters; smoke = minutes on 2 CPUs."),
    out: Path = typer.Option(Path("runs"), help="Root of the run directories."),
    device: str = typer.Option("cpu", help="cpu | cuda | auto."),
    alpha_fixed: float | None = typer.Option(None, help="Fix α̂ to this value (Table 3)."),
    fusion: str | None = typer.Option(None, help="add (Eq. 5) | cat (Eq. 9)."),
    bellman: str | None = typer.Option(None, help="nstep | 1step (Eq. 7)."),
    context: int | None = typer.Option(None, help="Context length K."),
    set_: list[str] = typer.Option([], "--set", help="Override any spec key: --set train.steps=500."),
    collect: bool = typer.Option(True, help="Generate the dataset locally if no source exists."),
) -> None:
    """Train and evaluate VARIANT on every (task, seed); prints the scores (mean ± std over seeds)."""
    from .runner import make_progress, resolve_device, train_one
    from .scores import mean_std

    try:
        if device not in ("cpu", "cuda", "auto"):
            raise BenchError(f"--device: expected cpu, cuda or auto (got {device!r})")
        dev = resolve_device(device)
        s = _suite(suite)
        tasks = [task] if task else s.default_tasks()
        specs = [(t, *_resolve(s, t, variant, preset, alpha_fixed, fusion, bellman, context, set_)) for t in tasks]
        results = []
        with make_progress(console) as progress:
            for t, spec, label in specs:
                finals = []
                for seed in range(seeds or spec.seeds):
                    d = runs.run_dir(out, suite, t, label, seed)
                    summ = train_one(spec, s, default_registry(), d, seed, dev, progress, console, collect)
                    finals.append(summ["final_score"])
                    console.print(f"{suite}/{t} {label} seed {seed}: score {summ['final_score']:.1f} "
                                  f"(best during training {summ['best_score_during_training']:.1f}, "
                                  f"data {summ['data_score_mean']:.1f})")
                results.append((t, label, spec.eval.score, *mean_std(finals), len(finals)))
    except BenchError as exc:
        _fail(exc)
    table = Table(title=f"{suite} — {variant}")
    for col in ("task", "variant", "metric", "final score (mean ± std)", "seeds"):
        table.add_column(col)
    for t, label, metric, m, sd, n in results:
        name = "success rate %" if metric == "success" else "normalized score"
        table.add_row(t, label, name, f"{m:.1f} ± {sd:.1f}", str(n))
    console.print(table)


@app.command()
def collect(
    suite: str = typer.Option(...), task: str | None = typer.Option(None),
    steps: int | None = typer.Option(None, help="Dataset size; default: the spec's data.collect_steps."),
    seed: int | None = typer.Option(None), force: bool = typer.Option(False, help="Overwrite an existing one."),
) -> None:
    """Generate a suite's dataset(s) locally, as Minari datasets marked as local stand-ins."""
    from .data import minari_io
    from .runner import make_progress

    try:
        s = _suite(suite)
        for t in [task] if task else s.tasks():
            spec, _ = _resolve(s, t, "qdffdt", "paper")
            did = spec.data.dataset_id
            if minari_io.exists_locally(did):
                if not force:
                    console.print(f"{did}: already in the local store ({minari_io.local_path(did)}); --force to redo")
                    continue
                shutil.rmtree(minari_io.local_path(did))
            with make_progress(console) as progress:
                s.collect(spec, steps or spec.data.collect_steps,
                          spec.data.collect_seed if seed is None else seed, progress)
            console.print(f"{did}: written to {minari_io.local_path(did)}")
    except BenchError as exc:
        _fail(exc)


def _behavior_suite(name: str, env: str):
    s = _suite(name)
    if env not in s.behavior_envs():
        raise BenchError(f"suite '{name}': --env {env!r} is not one of {s.behavior_envs()}")
    return s


@behavior_app.command("train")
def behavior_train(
    suite: str = typer.Option(...), env: str = typer.Option(..., help="The suite's environment name, e.g. hopper."),
    steps: int = typer.Option(1_000_000, help="Total environment steps (a re-run resumes and continues)."),
    out: Path | None = typer.Option(None, help="Checkpoint directory; default: the suite's committed one."),
    seed: int = typer.Option(0), every: int = typer.Option(25_000, help="Checkpoint (and evaluate) every N steps."),
) -> None:
    """Train (or resume) a behaviour policy, checkpointing along the way (hours on a CPU: run it in the background)."""
    from .runner import make_progress

    try:
        s = _behavior_suite(suite, env)
        with make_progress(console) as progress:
            d = s.train_behavior(env, steps, out, seed, every, progress)
        console.print(f"{d}: checkpoints and manifest.json")
    except BenchError as exc:
        _fail(exc)


@behavior_app.command("export-replay")
def behavior_export_replay(
    suite: str = typer.Option(...), env: str = typer.Option(...),
    upto: int = typer.Option(..., help="Number of transitions from the start of training (the medium checkpoint)."),
    out: Path | None = typer.Option(None, help="The training run's directory; default: the suite's committed one."),
) -> None:
    """Write the first --upto transitions of a training run's replay buffer as a compact, library-free file."""
    try:
        s = _behavior_suite(suite, env)
        console.print(f"written: {s.export_replay(env, upto, out)}")
    except BenchError as exc:
        _fail(exc)


@app.command()
def suites() -> None:
    """List suites, their tasks and which dataset source each task would use."""
    from .data.sources import dataset_status

    try:
        reg = default_registry()
        table = Table(title="suites")
        for col in ("suite", "plugin", "task", "dataset", "source"):
            table.add_column(col)
        for name in reg.suites.names():
            s = reg.suite(name)
            for t in s.tasks():
                spec, _ = _resolve(s, t, "qdffdt", "paper")
                table.add_row(name, reg.suites.owner[name], t, spec.data.dataset_id, dataset_status(spec, s))
        console.print(table)
    except BenchError as exc:
        _fail(exc)


@spec_app.command("validate")
def spec_validate(paths: list[Path] = typer.Argument(..., help="Spec files (specs/*.toml).")) -> None:
    """Resolve every task × variant × preset of each file; one line per error, exit code 2."""
    reg = default_registry()
    errors: list[str] = []
    for path in paths:
        try:
            name = load_suite_file(path).suite
        except SpecError as exc:
            errors += exc.lines
            continue
        options_model = reg.suite(name).options_model if name in reg.suites else None
        errors += validate_file(path, all_structures(), options_model)
    if errors:
        for line in errors:
            err_console.print(line, highlight=False, soft_wrap=True)
        raise typer.Exit(2)
    console.print(f"ok: {', '.join(map(str, paths))}")


@spec_app.command("show")
def spec_show(
    suite: str = typer.Option(...), task: str = typer.Option(...), variant: str = typer.Option("qdffdt"),
    preset: str = typer.Option("paper"), set_: list[str] = typer.Option([], "--set"),
) -> None:
    """Print the resolved spec (every key) as JSON."""
    import json

    try:
        spec, _ = _resolve(_suite(suite), task, variant, preset, sets=set_)
    except BenchError as exc:
        _fail(exc)
    sys.stdout.write(json.dumps(spec.model_dump(mode="json"), indent=2) + "\n")


@app.command()
def report(root: Path = typer.Argument(Path("runs"), help="A directory of runs.")) -> None:
    """Mean ± std over seeds as Markdown (report.md) and CSV (report.csv), plus learning-curve plots."""
    from .report import write_report

    if not root.exists():
        _fail(BenchError(f"{root}: no such directory"))
    md, plots = write_report(root)
    sys.stdout.write(md)
    for p in plots:
        console.print(f"plot: {p}")


if __name__ == "__main__":
    app()
