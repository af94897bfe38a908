"""The MuJoCo plugin's own commands, mounted by the core as ``qdffdt-bench mujoco ...``:

    qdffdt-bench mujoco behavior train --env walker2d                     # SAC, checkpoints, resumes
    qdffdt-bench mujoco behavior export-replay --env walker2d --upto 450000   # medium-replay's buffer

Nothing heavy is imported here: the program imports this module at start-up to mount it.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from qdffdt_bench.plugin import BenchError, DatasetError

app = typer.Typer(no_args_is_help=True, help="MuJoCo suite: behaviour policies and their replay buffers.")
behavior_app = typer.Typer(no_args_is_help=True, help="Train SAC behaviour policies and export their replay buffers.")
app.add_typer(behavior_app, name="behavior")
console = Console()
ENV_NAMES = ("halfcheetah", "hopper", "walker2d")  # = behavior.ENVS, without importing gymnasium here


def _dir(env: str, out: Path | None) -> Path:
    """``--out``, or the committed actors' directory of ``env`` (the spec's ``options.policy_dir``)."""
    if env not in ENV_NAMES:
        raise BenchError(f"suite 'mujoco': --env {env!r} is not one of {list(ENV_NAMES)}")
    if out is not None:
        return out
    from qdffdt_bench.plugin import load_suite_file

    from .suite import MujocoSuite

    return MujocoSuite.asset(load_suite_file(MujocoSuite.spec_path).defaults["options"]["policy_dir"]) / env


@behavior_app.command("train")
def train(
    env: str = typer.Option(..., help=f"One of {', '.join(ENV_NAMES)}."),
    steps: int = typer.Option(1_000_000, help="Total environment steps (a re-run resumes and continues)."),
    out: Path | None = typer.Option(None, help="Checkpoint directory; default: the suite's committed one."),
    seed: int = typer.Option(0), every: int = typer.Option(25_000, help="Checkpoint (and evaluate) every N steps."),
) -> None:
    """Train (or resume) a SAC behaviour policy, checkpointing along the way (hours on a CPU: run it in the
    background)."""
    from qdffdt_bench.plugin import fail, make_progress

    try:
        d = _dir(env, out)
        try:
            import stable_baselines3  # noqa: F401
        except ImportError as exc:
            raise DatasetError("training behaviour policies needs stable-baselines3: "
                               "pip install -e '.[behavior]'") from exc
        from .behavior import train as train_sac

        with make_progress(console) as progress:
            train_sac(env, steps, d, every=every, seed=seed, progress=progress)
        console.print(f"{d}: checkpoints and manifest.json")
    except BenchError as exc:
        fail(exc)


@behavior_app.command("export-replay")
def export_replay(
    env: str = typer.Option(..., help=f"One of {', '.join(ENV_NAMES)}."),
    upto: int = typer.Option(..., help="Number of transitions from the start of training (the medium checkpoint)."),
    out: Path | None = typer.Option(None, help="The training run's directory; default: the suite's committed one."),
) -> None:
    """Write the first --upto transitions of a training run's replay buffer as a compact, library-free file."""
    from qdffdt_bench.plugin import fail

    try:
        d = _dir(env, out)
        if not (d / "replay.npz").exists():
            old = " (a replay.pkl of older runs is never unpickled: it could run code)" if (
                d / "replay.pkl").exists() else ""
            raise DatasetError(f"{d / 'replay.npz'}: no replay buffer{old}; it is written by "
                               "`qdffdt-bench mujoco behavior train` (and not committed)")
        from .behavior import export_replay as export

        try:
            path = export(d, upto)
        except ValueError as exc:
            raise DatasetError(str(exc)) from exc
        console.print(f"written: {path}")
    except BenchError as exc:
        fail(exc)
