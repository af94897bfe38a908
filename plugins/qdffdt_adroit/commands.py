"""The Adroit plugin's own commands, mounted by the core as ``qdffdt-bench adroit ...``:

    qdffdt-bench adroit demonstrate --episodes 25    # the model-predictive demonstrator → the committed demos
    qdffdt-bench adroit bc                           # BC on the demos → the committed policy, its score measured

Both write the package's ``behavior/adroit/manifest.json`` (what was run, how long it took, what it scored).
Nothing heavy is imported here: the program imports this module at start-up to mount it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer
from rich.console import Console

from qdffdt_bench.plugin import BenchError

app = typer.Typer(no_args_is_help=True, help="Adroit suite: the pen demonstrator and the BC policy behind its data.")
console = Console()


def _paths() -> tuple[Path, Path, Path]:
    """The committed demonstrations, BC policy and manifest (the spec's ``options``)."""
    from qdffdt_bench.plugin import load_suite_file

    from .suite import AdroitSuite

    o = load_suite_file(AdroitSuite.spec_path).defaults["options"]
    demos, bc = AdroitSuite.asset(o["demo_file"]), AdroitSuite.asset(o["bc_policy_file"])
    return demos, bc, demos.parent / "manifest.json"


def _update_manifest(path: Path, key: str, value: dict) -> None:
    from qdffdt_bench.plugin import atomic_write_text

    manifest = json.loads(path.read_text()) if path.exists() else {}
    manifest[key] = value
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(manifest, indent=2) + "\n")


@app.command("demonstrate")
def demonstrate(
    episodes: int = typer.Option(25, help="Demonstrations to record (D4RL's pen-human holds 25)."),
    seed: int = typer.Option(0, help="Episode i resets the env with seed + i."),
    noise: float = typer.Option(None, help="N(0, σ²) on the executed actions; default: the demonstrator's."),
    out: Path | None = typer.Option(None, help="Where to write; default: the spec's options.demo_file."),
) -> None:
    """Record the model-predictive demonstrator's episodes (minutes each on one core). Progress is saved after
    every episode; a re-run with the same arguments resumes."""
    from qdffdt_bench.plugin import fail, make_progress

    from . import mpc
    from .suite import AdroitSuite

    try:
        demos, _, manifest = _paths()
        path = out or demos
        ev = AdroitSuite().spec("pen-human", "qdffdt", "paper").eval
        with make_progress(console) as progress:
            info = mpc.demonstrate(path, episodes, seed, mpc.DEMO_NOISE if noise is None else noise,
                                   (ev.ref_min, ev.ref_max), progress)
        if out is None:
            _update_manifest(manifest, "demonstrator", info)
        console.print(f"{path}: {episodes} episodes, success {100 * info['success_rate']:.0f}%, normalised score "
                      f"{info['score_mean']:.1f} ± {info['score_std']:.1f}, {info['seconds_per_episode']:.0f} s per "
                      "episode")
    except BenchError as exc:
        fail(exc)


@app.command("bc")
def bc(
    steps: int = typer.Option(5000, help="Gradient steps."),
    seed: int = typer.Option(0),
    episodes: int = typer.Option(20, help="Evaluation episodes for the recorded score."),
) -> None:
    """Train the behaviour-cloning policy on the committed demonstrations, measure it on the evaluation env
    (with and without the cloned data's action noise) and commit it."""
    from qdffdt_bench.plugin import fail

    from .bc import train_bc
    from .suite import AdroitSuite, load_demos

    try:
        demos_path, bc_path, manifest = _paths()
        demos = load_demos(demos_path)
        import numpy as np

        obs = np.concatenate([t.observations[:-1] for t in demos])
        acts = np.concatenate([t.actions for t in demos])
        t0 = time.time()
        pol = train_bc(obs, acts, steps=steps, seed=seed)
        suite = AdroitSuite()
        spec = suite.spec("pen-cloned", "qdffdt", "paper")
        scores = suite.policy_scores(spec, pol, episodes)
        pol.info.update(scores=scores, demo_file=str(demos_path.name), train_seconds=round(time.time() - t0, 1))
        pol.save(bc_path)
        _update_manifest(manifest, "bc", {"file": bc_path.name, **pol.info})
        console.print(f"{bc_path}: BC score {scores['bc']['score_mean']:.1f} (success "
                      f"{100 * scores['bc']['success_rate']:.0f}%), with noise {scores['bc_noisy']['score_mean']:.1f}")
    except BenchError as exc:
        fail(exc)
