"""The AntMaze plugin's own commands, mounted by the core as ``qdffdt-bench antmaze ...``:

    qdffdt-bench antmaze behavior train --algo ppo              # SB3, checkpoints, resumes on re-run
    qdffdt-bench antmaze behavior select --run DIR --steps N    # commit one checkpoint as the ant
    qdffdt-bench antmaze behavior gate                          # planner + ant success per maze → manifest

Nothing heavy is imported here: the program imports this module at start-up to mount it.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import typer
from rich.console import Console

from qdffdt_bench.plugin import BenchError, DatasetError

app = typer.Typer(no_args_is_help=True, help="AntMaze suite: the goal-reaching ant behind its datasets.")
behavior_app = typer.Typer(no_args_is_help=True, help="Train, select and gate the goal-reaching ant.")
app.add_typer(behavior_app, name="behavior")
console = Console()
GATE_TASKS = ("umaze", "medium-diverse", "large-diverse")  # one task per maze: the gate is the maze's


def _committed() -> Path:
    """The committed ant's path (the spec's ``options.policy_file``)."""
    from qdffdt_bench.plugin import load_suite_file

    from .suite import AntMazeSuite

    return AntMazeSuite.asset(load_suite_file(AntMazeSuite.spec_path).defaults["options"]["policy_file"])


@behavior_app.command("train")
def train(
    algo: str = typer.Option("ppo", help="ppo or sac (stable-baselines3)."),
    steps: int = typer.Option(3_000_000, help="Total environment steps (a re-run resumes and continues)."),
    out: Path | None = typer.Option(None, help="Checkpoint directory; default: behavior/antmaze/runs/<algo> in "
                                    "this plugin's package."),
    every: int = typer.Option(0, help="Checkpoint (and measure) every N steps; 0 = 200k for PPO, 10k for SAC."),
    seed: int = typer.Option(0),
    device: str = typer.Option("cpu", help="torch device for the networks (cuda where a GPU is available)."),
    action_noise: float = typer.Option(0.0, help="Train under N(0, σ²) action noise (the collector's is 0.2)."),
) -> None:
    """Train (or resume) the waypoint-following ant on open ground; each checkpoint is measured (waypoints
    reached, speed) in the run's manifest.json."""
    from qdffdt_bench.plugin import fail, make_progress

    try:
        if algo not in ("ppo", "sac"):
            raise BenchError(f"--algo {algo!r} is not one of ['ppo', 'sac']")
        try:
            import stable_baselines3  # noqa: F401
        except ImportError as exc:
            raise DatasetError("training the ant needs stable-baselines3: pip install -e '.[behavior]'") from exc
        from .behavior import train as train_ant

        d = out or _committed().parent / "runs" / algo
        with make_progress(console) as progress:
            train_ant(algo, steps, d, every or (200_000 if algo == "ppo" else 10_000), seed=seed, device=device,
                      progress=progress, action_noise=action_noise)
        console.print(f"{d}: checkpoints and manifest.json")
    except BenchError as exc:
        fail(exc)


@behavior_app.command("select")
def select(
    run: Path = typer.Option(..., help="A training run's directory (holds manifest.json and actor_<steps>.pt)."),
    steps: int = typer.Option(..., help="The checkpoint to commit."),
    compare: list[Path] = typer.Option([], help="Other training runs (e.g. SAC's) whose curves the manifest keeps."),
) -> None:
    """Copy one checkpoint's actor to the committed ant and record its training and measurement (and the
    curves of the runs it was compared with)."""
    from qdffdt_bench.plugin import atomic_write_text, fail

    try:
        src, manifest_path = run / f"actor_{steps}.pt", run / "manifest.json"
        if not src.exists() or not manifest_path.exists():
            raise DatasetError(f"{src}: no such checkpoint (or {manifest_path} is missing)")
        trained = json.loads(manifest_path.read_text())
        ck = next((c for c in trained["checkpoints"] if c["steps"] == steps), None)
        if ck is None:
            raise DatasetError(f"{manifest_path}: lists no checkpoint at {steps} steps")
        dst = _committed()
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
        manifest = {k: v for k, v in trained.items() if k != "checkpoints"}
        manifest.update(selected=ck, training_curve=trained["checkpoints"], gate={},
                        selected_at=time.strftime("%Y-%m-%dT%H:%M:%S"))
        for other in compare:
            m = json.loads((other / "manifest.json").read_text())
            manifest.setdefault("compared", {})[m["algorithm"]] = {
                k: m.get(k) for k in ("command", "sessions", "checkpoints")}
        atomic_write_text(dst.parent / "manifest.json", json.dumps(manifest, indent=2) + "\n")
        console.print(f"{dst}: actor at {steps} steps (waypoints {100 * ck['waypoint_rate']:.0f}%, "
                      f"{ck['speed']:.2f} m/s); now run `qdffdt-bench antmaze behavior gate`")
    except BenchError as exc:
        fail(exc)


@behavior_app.command("gate")
def gate(
    episodes: int = typer.Option(100, help="Evaluation episodes per maze."),
    task: list[str] = typer.Option(list(GATE_TASKS), help="Tasks whose maze to measure (one per maze suffices)."),
    seed: int = typer.Option(0),
) -> None:
    """Measure the planner + committed ant on each maze's evaluation task (fixed start → fixed goal, the
    evaluation horizon, no action noise) and record the success rates in the ant's manifest.json; collection
    refuses a maze whose rate is below its ``options.gate``."""
    from qdffdt_bench.plugin import atomic_write_text, fail, make_progress

    from .suite import AntMazeSuite

    try:
        suite = AntMazeSuite()
        path = _committed().parent / "manifest.json"
        if not path.exists():
            raise DatasetError(f"{path}: no committed ant; `qdffdt-bench antmaze behavior select` one first")
        manifest = json.loads(path.read_text())
        with make_progress(console) as progress:
            for t in task:
                spec = suite.spec(t, "qdffdt", "paper")
                o = suite.options(spec)
                hits = suite.navigate(spec, episodes, seed, "goal", progress)
                rate = sum(hits) / len(hits)
                manifest.setdefault("gate", {})[o.env_id] = {
                    "rate": rate, "episodes": episodes, "horizon": spec.eval.horizon, "task": t, "seed": seed,
                    "required": o.gate, "time": time.strftime("%Y-%m-%dT%H:%M:%S")}
                atomic_write_text(path, json.dumps(manifest, indent=2) + "\n")
                verdict = "passes" if rate >= o.gate else "FAILS"
                console.print(f"{o.env_id}: goal reached in {100 * rate:.0f}% of {episodes} episodes "
                              f"({verdict} the {100 * o.gate:.0f}% gate)")
    except BenchError as exc:
        fail(exc)
