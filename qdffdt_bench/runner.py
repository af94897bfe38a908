"""The trainer: one readable loop deciding *when* each stage runs (DESIGN §6.3).

    stage 1  V network, value.v_steps updates          (Eq. 2)      — learned-α̂ variants only
    stage 2  alpha network, value.alpha_steps updates  (Eq. 3)      — then frozen; α̂ per dataset state
    stage 3  policy (+ critics), train.steps updates   (Eq. 6-8)    — eval every train.eval_every

Checkpoints hold the learner, optimisers, the normaliser, the sampler's and torch's RNG states
and the eval history, so a killed run re-run with the same command resumes and ends with the
same numbers as an uninterrupted one. Evaluation uses its own seeded generators and never
touches the training RNG streams.
"""

from __future__ import annotations

import contextlib
import json
import random
import time
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from . import runs
from .algo.learner import QDFFDT
from .data.sources import load_dataset
from .data.trajectories import FlatData, WindowSampler
from .errors import BenchError
from .evaluate import evaluate
from .scores import episode_scores

CKPT = "checkpoint.pt"


def set_seed(seed: int) -> None:
    """The one place seeds are set (python, numpy's legacy global, torch)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def make_progress(console: Console | None = None) -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=True,
    )


def resolve_device(device: str) -> str:
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise BenchError("--device cuda: no CUDA device is available (torch.cuda.is_available() is False)")
    return device


def alpha_histogram(values: np.ndarray, out_dir: Path, title: str) -> dict:
    """Write alpha_hist.json (numbers) and alpha_hist.png; return the numbers."""
    counts, edges = np.histogram(values, bins=20, range=(0.0, 1.0))
    q = np.quantile(values, [0.05, 0.25, 0.5, 0.75, 0.95])
    stats = {"bin_edges": edges.tolist(), "counts": counts.tolist(), "mean": float(values.mean()),
             "std": float(values.std()), "min": float(values.min()), "max": float(values.max()),
             "quantiles": dict(zip(["q05", "q25", "q50", "q75", "q95"], q.tolist(), strict=True))}
    runs.write_json(out_dir / "alpha_hist.json", stats)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3))
    ax.bar(edges[:-1], counts, width=np.diff(edges), align="edge", edgecolor="black")
    ax.set(xlabel="α̂(s) (weight of the sequence branch)", ylabel="dataset states", title=title)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    runs.atomic_write_bytes(out_dir / "alpha_hist.png", buf.getvalue())
    return stats


def train_one(spec, suite, registry, out_dir: Path, seed: int, device: str = "cpu",
              progress: Progress | None = None, console: Console | None = None,
              allow_collect: bool = True) -> dict:
    """Train and evaluate one (suite, task, variant, seed); resume or skip if the run exists."""
    console = console or Console()
    out_dir = Path(out_dir)
    spec_hash = spec.hash()
    summary_path = out_dir / "summary.json"
    if (out_dir / "provenance.json").exists():
        prov_old = json.loads((out_dir / "provenance.json").read_text())
        if prov_old.get("spec_hash") != spec_hash:
            raise BenchError(f"{out_dir}: holds a run of a different spec (hash {prov_old.get('spec_hash')} vs "
                             f"{spec_hash}); use another --out or delete it")
        if summary_path.exists():
            console.print(f"[dim]{out_dir}: already complete, skipping[/dim]")
            return json.loads(summary_path.read_text())
    if spec.train.threads:
        torch.set_num_threads(spec.train.threads)
    t_start = time.time()
    set_seed(seed)
    ds = load_dataset(spec, suite, allow_collect=allow_collect)
    made_steps = ds.info.metadata.get("provenance", {}).get("steps")
    if made_steps is not None and made_steps != spec.data.collect_steps:
        console.print(f"[yellow]warning: {ds.info.dataset_id} was collected with {made_steps} steps, the spec asks "
                      f"for {spec.data.collect_steps}; `qdffdt-bench collect --force` regenerates it[/yellow]")
    normalizer = registry.normalizers.get(spec.data.obs_normalizer)()
    flat = FlatData(ds, normalizer, spec.data.rtg_scale, spec.data.reward_scale, spec.data.frame_stack,
                    fit_normalizer=True)
    sampler = WindowSampler(flat, spec.model.context_len)
    env = suite.make_env(spec)
    low = high = None
    if not ds.discrete:
        low, high = env.action_space.low, env.action_space.high
    env.close()
    learner = QDFFDT(spec, flat.obs_shape, ds.action_dim, ds.discrete, registry.encoders.get(spec.model.encoder),
                     device, action_low=low, action_high=high)
    rng = np.random.default_rng(seed)
    data_scores = episode_scores(ds.returns(), np.zeros(len(ds.trajectories), bool), spec.eval)
    runs.write_json(out_dir / "spec.json", spec.model_dump(mode="json"))
    runs.write_json(out_dir / "provenance.json", {
        "git_commit": runs.git_commit(), "spec_hash": spec_hash, "seed": seed, "device": device,
        "dataset_id": ds.info.dataset_id, "dataset_source": ds.info.source, "stand_in": ds.info.stand_in,
        "dataset_provenance": ds.info.metadata.get("provenance", {}), "dataset_steps": ds.n_steps,
        "dataset_episodes": len(ds.trajectories), "torch": torch.__version__,
    })

    state = {"stage": "v", "step": 0, "evals": [], "wall_s": 0.0}
    ckpt_path = out_dir / CKPT
    if ckpt_path.exists():
        ck = runs.load_checkpoint(ckpt_path)
        learner.load_state_dict(ck["learner"])
        normalizer.load_state_dict(ck["normalizer"])
        rng.bit_generator.state = ck["rng"]
        torch.set_rng_state(ck["torch_rng"])
        if ck.get("cuda_rng") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(ck["cuda_rng"])
        state = ck["state"]
        console.print(f"[yellow]resuming {out_dir} at stage {state['stage']} step {state['step']}[/yellow]")
        # rows logged after the checkpoint will be produced again; drop them so nothing is duplicated
        for name in ("metrics.jsonl", "eval.jsonl"):
            rows = runs.read_jsonl(out_dir / name) if state["stage"] == "policy" else []
            runs.write_jsonl(out_dir / name, [r for r in rows if r["step"] <= state["step"]])
    t_mark = time.time()

    def checkpoint() -> None:
        nonlocal t_mark
        state["wall_s"] += time.time() - t_mark
        t_mark = time.time()
        runs.save_checkpoint(ckpt_path, {"learner": learner.state_dict(), "normalizer": normalizer.state_dict(),
                                         "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                                         "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available()
                                         else None, "state": state})

    own_progress = progress is None
    progress = progress or make_progress(console)
    label = f"{spec.suite}/{spec.task} {spec.variant.name} seed{seed}"
    with progress if own_progress else contextlib.nullcontext():
        v, vs = spec.variant, spec.value
        # ---- stages 1-2: V and alpha (learned-α̂ variants) -------------------------------------------
        if v.alpha == "learned" and state["stage"] in ("v", "alpha"):
            for stage, n, update in (("v", vs.v_steps, learner.update_v), ("alpha", vs.alpha_steps,
                                                                            learner.update_alpha)):
                if state["stage"] != stage:
                    continue
                task = progress.add_task(f"{label} {stage}", total=n, info="")
                for i in range(n):
                    loss = update(sampler.sample_states(vs.batch_size, rng))
                    progress.update(task, advance=1)
                    if i % 50 == 0:
                        progress.update(task, info=f"loss {loss:.4g}")
                progress.remove_task(task)
                state["stage"] = "alpha" if stage == "v" else "policy"
                checkpoint()
        state["stage"] = "policy"
        # α̂ per dataset observation (frozen from here on)
        with torch.no_grad():
            n = len(flat.obs)
            chunks = [learner.alpha_hat(torch.as_tensor(flat.observations(np.arange(i, min(i + 4096, n))),
                                                        device=learner.device)).cpu() for i in range(0, n, 4096)]
        flat.alpha = torch.cat(chunks).numpy().astype(np.float32)
        alpha_stats = alpha_histogram(flat.alpha[flat.step_index], out_dir, f"α̂ over {spec.suite}/{spec.task}")

        # ---- stage 3: policy (+ critics) -------------------------------------------------------------
        tr = spec.train
        task = progress.add_task(f"{label} train", total=tr.steps, completed=state["step"], info="")
        log_rows: list[dict] = []
        while state["step"] < tr.steps:
            metrics = learner.update(sampler.sample(tr.batch_size, rng))
            state["step"] += 1
            step = state["step"]
            if step % tr.log_every == 0 or step == tr.steps:
                log_rows.append({"step": step, **{k: round(float(x), 6) for k, x in metrics.items()}})
            if step % tr.eval_every == 0 or step == tr.steps:
                res = evaluate(learner, suite, spec, normalizer, seed=seed * 100_003 + step, progress=progress)
                state["evals"].append({"step": step, "score": res["score_mean"], "return": res["return_mean"]})
                _append(out_dir / "eval.jsonl", [{"step": step, **res}])
                progress.update(task, info=f"score {res['score_mean']:.1f}")
            if step % tr.checkpoint_every == 0 or step == tr.steps:
                _append(out_dir / "metrics.jsonl", log_rows)
                log_rows = []
                checkpoint()
            progress.update(task, advance=1)
        progress.remove_task(task)

    evals = state["evals"]
    final = evals[-1]
    best = max(evals, key=lambda e: e["score"])
    summary = {
        "suite": spec.suite, "task": spec.task, "variant": spec.variant.name, "label": out_dir.parent.name,
        "seed": seed, "spec_hash": spec_hash, "final_score": final["score"], "final_return": final["return"],
        "best_score_during_training": best["score"], "best_step": best["step"], "steps": tr.steps,
        "episodes": spec.eval.episodes, "metric": spec.eval.score, "data_score_mean": float(np.mean(data_scores)),
        "data_score_max": float(np.max(data_scores)), "dataset_id": ds.info.dataset_id,
        "stand_in": ds.info.stand_in, "alpha_hat_mean": alpha_stats["mean"], "train_wall_s": state["wall_s"],
        "behavior": suite.behavior_score(spec) or {},
        "total_wall_s": time.time() - t_start,
    }
    runs.write_json(summary_path, summary)
    return summary


def _append(path: Path, rows: list[dict]) -> None:
    """Append rows to a JSONL file atomically (rewrite; these files are small)."""
    if rows:
        runs.write_jsonl(path, runs.read_jsonl(path) + rows)
