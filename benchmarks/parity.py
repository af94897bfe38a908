"""Parity with a trusted implementation on the same data: our ``dt`` against d3rlpy 2.8.1's DecisionTransformer.

    python benchmarks/parity.py --peer-python /tmp/d3rlpy-venv/bin/python [--tasks hopper-medium-replay]
        [--seeds 5] [--steps 3000] [--eval-every 1000] [--out docs/results/parity/<task>] [--work /tmp/qdffdt-parity]

``nox -s parity`` makes the peer venv on first use (d3rlpy pins gymnasium 1.0.0, so it cannot share ours:
torch 2.13.0 first, then d3rlpy 2.8.1 and mujoco 3.3.7) and runs this at its defaults: one task's table
(hopper-medium-replay; the pair and the five reference points, 5 seeds, two runs at a time: about 2.3 hours on
2 cores), in docs/results/parity/<task>/. ``nox -s parity -- --tasks walker2d-medium-replay`` makes the other.
One table per task, since two tasks' pairs alone (d3rlpy's DT step is ~0.35 s on one EPYC core) take ~3 hours.

Beside the parity pair, ``--reference`` adds reference points on the same data and budget (not parity:
other algorithms at their own settings): d3rlpy's TD3+BC and IQL at d3rlpy's defaults (their papers'), and
our ``qrc-mlp``, ``qdffdt``, ``qrc-transformer`` at the mujoco ``cpu`` preset. ``--jobs 2`` runs two at a time
(each still a 1-thread process).

For each task (our MuJoCo stand-ins, collected if absent), the Minari file is read once through our own reader
and written as plain arrays (``<work>/<task>.npz``: observations, actions, rewards, terminals, timeouts, one row
per transition) that d3rlpy's ``MDPDataset`` is built from: the very transitions our ``dt`` trains on. Then, seed
by seed, alternating, each in its own process with 1 torch thread:

- ours: ``qdffdt-bench run --variant dt --preset cpu`` with the settings below, evaluated every ``--eval-every``
  steps by the harness (``eval.jsonl``);
- d3rlpy: the same settings (context 20, embed 128, 3 layers, 1 head, dropout 0.1, ReLU, AdamW lr 1e-4 with
  weight decay 1e-4, linear warm-up over 500 steps, batch 64, grad clip 0.25, rewards and RTG × 1/1000,
  standardised observations, the same target return), evaluated at the same steps with **our protocol**:
  ``n_envs`` episodes, episode i of the evaluation at step t reset with seed (seed · 100003 + t) · 1000 + i,
  as the harness's vector env does, scored with D4RL's references.

Differences left in on purpose (they are each library's own design, not settings): the state encoder (ours a
linear layer, d3rlpy's a 128-unit ReLU layer), padding side (right, ours; left, d3rlpy's), the BC loss's
reduction (mean over action dimensions and valid positions, ours; sum over dimensions, d3rlpy's) and timesteps
counted from 0 (ours) or 1 (d3rlpy's). Writes ``parity.md`` / ``parity.csv`` (per task and implementation: final
score mean, IQM and 95 % stratified-bootstrap CIs from rliable, and wall time), ``curves.png``, ``commands.md``
and ``runs.jsonl`` into ``--out``. ``runs.jsonl`` is the record the table is laid out from (one line per run: its
task, implementation, seed, budget, learning curve and wall time); a run it already holds at the same budget is
not trained again, so ``--report-only`` re-lays out a committed table without the work dir (which lives in /tmp
and may be gone). Prints numbers; it is never a test.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

SETTINGS = {  # the settings, as spec overrides of the mujoco cpu preset
    "model.context_len": 20, "model.embed_dim": 128, "model.n_layers": 3, "model.n_heads": 1, "model.dropout": 0.1,
    "model.activation": "relu", "train.lr": 1e-4, "train.weight_decay": 1e-4, "train.warmup_steps": 500,
    "train.batch_size": 64, "train.grad_clip": 0.25, "train.lr_schedule": "constant", "data.rtg_scale": 1000.0,
    "train.threads": 1,
}
ENVS = {"hopper": "Hopper-v5", "walker2d": "Walker2d-v5", "halfcheetah": "HalfCheetah-v5"}


# ------------------------------------------------------------------------------------- the d3rlpy worker
def d3rlpy_worker(a) -> None:
    """Runs in the peer venv: no qdffdt_bench here, only numpy, gymnasium and d3rlpy."""
    import d3rlpy
    import gymnasium as gym
    import numpy as np
    import torch

    torch.set_num_threads(1)
    d3rlpy.seed(a.seed)
    with np.load(a.npz, allow_pickle=False) as f:
        z = {k: f[k] for k in f.files}
    dataset = d3rlpy.dataset.MDPDataset(observations=z["observations"], actions=z["actions"],
                                        rewards=z["rewards"][:, None], terminals=z["terminals"],
                                        timeouts=z["timeouts"])
    if a.algo == "dt":
        algo = d3rlpy.algos.DecisionTransformerConfig(
            batch_size=64, learning_rate=1e-4, context_size=20, num_heads=1, num_layers=3, max_timestep=1000,
            attn_dropout=0.1, resid_dropout=0.1, embed_dropout=0.1, activation_type="relu",
            encoder_factory=d3rlpy.models.VectorEncoderFactory(hidden_units=[128]),
            optim_factory=d3rlpy.optimizers.AdamWFactory(
                weight_decay=1e-4, clip_grad_norm=0.25,
                lr_scheduler_factory=d3rlpy.optimizers.WarmupSchedulerFactory(warmup_steps=500)),
            reward_scaler=d3rlpy.preprocessing.MultiplyRewardScaler(1 / 1000),
            observation_scaler=d3rlpy.preprocessing.StandardObservationScaler(),
        ).create(device="cpu:0")
    elif a.algo == "td3+bc":  # d3rlpy's defaults are TD3+BC's paper settings (α 2.5, batch 256, lr 3e-4)
        algo = d3rlpy.algos.TD3PlusBCConfig(
            observation_scaler=d3rlpy.preprocessing.StandardObservationScaler()).create(device="cpu:0")
    else:  # IQL at d3rlpy's defaults (τ 0.7, β 3, batch 256) with its locomotion reward scaling
        algo = d3rlpy.algos.IQLConfig(
            observation_scaler=d3rlpy.preprocessing.StandardObservationScaler(),
            reward_scaler=d3rlpy.preprocessing.ReturnBasedRewardScaler(multiplier=1000.0)).create(device="cpu:0")
    lo, hi = a.ref
    curve, t0 = [], time.perf_counter()

    def evaluate(step: int) -> None:
        actor = algo.as_stateful_wrapper(target_return=a.target) if a.algo == "dt" else None
        env = gym.make(a.env)
        returns = []
        for i in range(a.episodes):  # the harness's protocol: one episode per env, env i seeded as below
            if actor is not None:
                actor.reset()
            obs, _ = env.reset(seed=(a.seed * 100_003 + step) * 1000 + i)
            total, reward, done = 0.0, 0.0, False
            while not done:
                act = actor.predict(obs, reward) if actor is not None else algo.predict(obs[None].astype(np.float32))[0]
                obs, reward, term, trunc, _ = env.step(act)
                total += reward
                done = term or trunc
            returns.append(total)
        env.close()
        scores = [100 * (r - lo) / (hi - lo) for r in returns]
        curve.append({"step": step, "score": float(np.mean(scores)), "train_s": time.perf_counter() - t0})
        print(json.dumps(curve[-1]), file=sys.stderr, flush=True)

    def callback(_algo, epoch: int, total_step: int) -> None:
        if total_step % a.eval_every == 0 or total_step == a.steps:
            evaluate(total_step)

    algo.fit(dataset, n_steps=a.steps, n_steps_per_epoch=a.steps, show_progress=False, save_interval=10**9,
           logger_adapter=d3rlpy.logging.NoopAdapterFactory(), callback=callback)
    print(json.dumps({"curve": curve, "wall_s": time.perf_counter() - t0}), flush=True)


# ------------------------------------------------------------------------------------- our side
def export(task: str, work: Path) -> tuple[Path, dict]:
    """The task's dataset (collected if absent) as the plain arrays d3rlpy's MDPDataset takes."""
    import numpy as np

    from qdffdt_bench.contract.registry import default_registry
    from qdffdt_bench.data.minari_io import read_minari
    from qdffdt_bench.data.sources import prepare_dataset
    from qdffdt_bench.run.api import resolve

    suite = default_registry().suite("mujoco")
    spec, _ = resolve(suite, task, "dt", "cpu", dict(SETTINGS))
    prepare_dataset(spec, suite)
    ds = read_minari(spec.data.dataset_id)
    path = work / f"{task}.npz"
    ends = [len(t) for t in ds.trajectories]
    terminals = np.zeros(sum(ends), bool)
    timeouts = np.zeros(sum(ends), bool)
    last = np.cumsum(ends) - 1
    terminals[last] = [t.terminated for t in ds.trajectories]
    timeouts[last] = [not t.terminated for t in ds.trajectories]
    from qdffdt_bench.util.files import atomic_save

    arrays = dict(observations=np.concatenate([t.observations[:-1] for t in ds.trajectories]).astype(np.float32),
                  actions=np.concatenate([t.actions for t in ds.trajectories]).astype(np.float32),
                  rewards=np.concatenate([t.rewards for t in ds.trajectories]).astype(np.float32),
                  terminals=terminals, timeouts=timeouts)
    # atomic: a second benchmark started beside a running one rewrites the file its d3rlpy workers read
    atomic_save(path, lambda tmp: np.savez(tmp, **arrays))
    info = {"dataset_id": spec.data.dataset_id, "episodes": len(ends), "steps": int(sum(ends)),
            "env": ENVS[task.split("-")[0]], "ref": [spec.eval.ref_min, spec.eval.ref_max],
            "target": spec.eval.targets[0], "n_envs": spec.eval.n_envs}
    return path, info


def ours_cmd(task: str, seeds: str, a, out: Path, variant: str = "dt") -> list[str]:
    """Our side as the CLI runs it: ``seeds``, ``--seeds N`` (0..N-1) or ``--seed K`` (that one), of ``variant``
    (a finished seed is skipped, a killed one resumes). ``dt`` at the
    parity settings; the reference variants (qrc-mlp, qdffdt, qrc-transformer) at the mujoco ``cpu`` preset's
    own settings, with the same policy steps, evaluation episodes and target."""
    common = {"train.steps": a.steps, "train.eval_every": a.eval_every, "train.checkpoint_every": a.steps,
              "train.threads": 1, "eval.episodes": a.episodes, "eval.n_envs": a.episodes,
              "eval.targets": f"[{a.targets[task]}]"}
    sets = {**SETTINGS, **common} if variant == "dt" else common
    return ["qdffdt-bench", "run", "--suite", "mujoco", "--task", task, "--variant", variant, "--preset", "cpu",
            *seeds.split(), "--out", str(out), *[x for k, v in sets.items() for x in ("--set", f"{k}={v}")]]


def run_ours(task: str, seed: int, a, out: Path, variant: str = "dt") -> dict:
    """Our ``variant``, seed ``seed``, through the CLI in a process of its own (1 thread, like d3rlpy's);
    ``--report-only``: the finished run's result, or None."""
    t0 = time.perf_counter()
    if a.report_only:
        done = [r for r in (out / "mujoco" / task).glob(f"{variant}_*/seed{seed}") if (r / "summary.json").exists()]
        return _ours_result(done[0], t0) if len(done) == 1 else None
    cmd = ours_cmd(task, f"--seed {seed}", a, out, variant)  # one seed: no other seed is (re)trained
    cmd[0] = str(Path(sys.executable).with_name("qdffdt-bench"))
    res = subprocess.run(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"ours {variant} {task} seed {seed} failed:\n{(res.stdout + res.stderr)[-3000:]}")
    (run,) = (out / "mujoco" / task).glob(f"{variant}_*/seed{seed}")  # one label: every seed runs the same settings
    return _ours_result(run, t0)


def _ours_result(run: Path, t0: float) -> dict:
    rows = [json.loads(x) for x in (run / "eval.jsonl").read_text().splitlines()]
    # the run's own wall time (a re-run skips a finished run: its process's time would say nothing)
    wall = json.loads((run / "summary.json").read_text())["total_wall_s"] or time.perf_counter() - t0
    return {"curve": [{"step": r["step"], "score": r["score_mean"]} for r in rows], "wall_s": wall}


def run_peer(a, npz: Path, info: dict, seed: int, algo: str = "dt") -> dict:
    """d3rlpy's ``algo`` (dt, td3+bc, iql), seed ``seed``, in the peer venv; its result is kept in the work dir,
    so a stopped benchmark resumes where it stopped (as our side does through the run directories)."""
    tag = "" if algo == "dt" else f"{algo}-"
    key = f"d3rlpy-{tag}{npz.stem}-s{seed}-{a.steps}-{a.eval_every}-{a.episodes}-{info['target']}.json"
    done = a.work / "peer" / key
    if done.exists():
        return json.loads(done.read_text())
    if a.report_only:
        return None
    me = str(Path(__file__).resolve())
    cmd = [a.peer_python, me, "--worker", "d3rlpy", "--algo", algo, "--npz", str(npz), "--seed", str(seed),
           "--steps", str(a.steps),
           "--eval-every", str(a.eval_every), "--episodes", str(a.episodes), "--env", info["env"],
           "--target", str(info["target"]), "--ref", str(info["ref"][0]), str(info["ref"][1])]
    res = subprocess.run(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"d3rlpy {algo} seed {seed} failed:\n{res.stderr[-3000:]}")
    r = json.loads(res.stdout.strip().splitlines()[-1])
    from qdffdt_bench.util.files import atomic_write_text, make_dir

    make_dir(done.parent)
    atomic_write_text(done, json.dumps(r))
    return r


# ------------------------------------------------------------------------------------- statistics
def _summaries(task: str, by_impl: dict[str, list[float]]) -> list[dict]:
    """Final scores as the run summaries qdffdt_bench.report.stats takes (one per implementation and seed)."""
    return [{"label": impl, "suite": "mujoco", "task": task, "seed": i, "final_score": float(x)}
            for impl, xs in by_impl.items() for i, x in enumerate(xs)]


def summarise(finals: dict[str, dict[str, list[float]]]) -> list[dict]:
    """Per task and implementation: mean and IQM with 95 % stratified-bootstrap CIs, by ``report``'s own
    statistics (rliable; each CI resampled from the same seed, so a row's CI does not depend on the others)."""
    from qdffdt_bench.report.stats import interval_rows

    rows = []
    for task, by_impl in finals.items():
        got = {r["variant"]: r for r in interval_rows(_summaries(task, by_impl)) if r["task"] == task}
        rows += [{"task": task, "implementation": impl, "seeds": len(by_impl[impl]), "mean": got[impl]["mean"],
                  "mean_ci": (got[impl]["mean_ci_low"], got[impl]["mean_ci_high"]), "iqm": got[impl]["iqm"],
                  "iqm_ci": (got[impl]["iqm_ci_low"], got[impl]["iqm_ci_high"])} for impl in by_impl]
    return rows


def compare(x: list[float], y: list[float]) -> dict:
    """Ours against the peer on one task: P(X > Y) (rliable's probability of improvement, the chance that a run
    of X scores above a run of Y, ties half) with its 95 % stratified-bootstrap CI, by ``report``'s statistics,
    and Welch's two-sided t-test p-value on the two sets of final scores."""
    from scipy.stats import ttest_ind

    from qdffdt_bench.report.stats import improvement_rows

    (row,) = [r for r in improvement_rows(_summaries("t", {"x": x, "y": y}), [("x", "y")]) if r["task"] == "t"]
    return {"p": row["p"], "p_ci": (row["p_ci_low"], row["p_ci_high"]),
            "welch_p": float(ttest_ind(x, y, equal_var=False).pvalue)}


def verdict(ours: dict, peer: dict, cmp: dict | None = None) -> str:
    """Parity: the CIs of the means overlap and the means differ by less than the smaller CI's half-width. Where
    that fails, whether the difference itself is significant: P(ours > peer)'s CI excluding 0.5. A rule that fails
    on a difference that is not significant is the seeds' spread at this count, not a shown gap."""
    half = min(ours["mean_ci"][1] - ours["mean_ci"][0], peer["mean_ci"][1] - peer["mean_ci"][0]) / 2
    overlap = ours["mean_ci"][0] <= peer["mean_ci"][1] and peer["mean_ci"][0] <= ours["mean_ci"][1]
    if overlap and abs(ours["mean"] - peer["mean"]) <= half:
        return "parity"
    side = "ours higher" if ours["mean"] > peer["mean"] else "ours lower"
    if cmp is None:
        return f"no parity ({side})"
    lo, hi = cmp["p_ci"]
    if lo <= 0.5 <= hi:
        return f"no parity by the rule ({side}), the difference not significant: inconclusive at {ours['seeds']} seeds"
    return f"no parity: {side}, significant"


# Seconds per run, measured on the 2-core EPYC two at a time (walker2d's table): only the order of the runs
# (--jobs N) uses them.
RUN_S = {("peer", "dt"): 1250, ("ours", "dt"): 900, ("peer", "td3+bc"): 75, ("peer", "iql"): 100,
         ("ours", "qdffdt"): 450, ("ours", "qrc-mlp"): 100, ("ours", "qrc-transformer"): 400}
PARITY = ("ours dt", "d3rlpy DT")  # the one pair judged for parity; the rest are reference points
RECORD = "runs.jsonl"  # in --out: every run the table rests on


def schedule(order: list[tuple], jobs: int) -> list[tuple]:
    """The runs ``order`` holds, (task, seed, name, side, algorithm) each, in the order they are started.
    ``jobs`` 1: as given, one at a time, so the implementations alternate (none competes with another).
    ``jobs`` N: N workers take runs off one queue, each run a 1-thread process of its own (ours through
    ``run --seed K``: every seed its own run directory and process). The parity pair's runs first (stopped early,
    the pair is what is done), then the reference points'; within each, the longest first, so the last runs to
    start are short and the workers finish together. (The old order, d3rlpy's runs, then ours, then each of
    our reference variants as one chain of seeds, left one worker idle through the last chain.)"""
    if jobs == 1:
        return list(order)
    return sorted(order, key=lambda j: (j[2] not in PARITY, -RUN_S.get((j[3], j[4]), 500)))


def budget(a) -> dict:
    """What makes two runs of one (task, implementation, seed) the same run."""
    return {"steps": a.steps, "eval_every": a.eval_every, "episodes": a.episodes}


def read_record(out: Path, a) -> tuple[dict, list[str]]:
    """``--out``'s record: (task, implementation, seed) -> {curve, wall_s} for the runs at this budget, and the
    lines of runs at other budgets (kept as they are when the record is rewritten)."""
    path, want, found, other = out / RECORD, budget(a), {}, []
    if not path.exists():
        return found, other
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            r = json.loads(line)
            key = (r["task"], r["implementation"], int(r["seed"]))
            if {k: r["budget"][k] for k in want} == want:
                found[key] = {"curve": r["curve"], "wall_s": float(r["wall_s"]),
                              **({"jobs": r["jobs"]} if "jobs" in r else {})}
            else:
                other.append(line + "\n")
        except (ValueError, KeyError, TypeError) as e:
            raise SystemExit(f"{path}: line {n}: not a run record ({e!r})") from None
    return found, other


def implementations(reference: str) -> list[tuple[str, str, str]]:
    """(name, side, algorithm) of every implementation run: the parity pair, then ``--reference``'s."""
    out = [("ours dt", "ours", "dt"), ("d3rlpy DT", "peer", "dt")]
    for r in (x.strip() for x in reference.split(",") if x.strip()):
        if r in ("td3+bc", "iql"):
            out.append((f"d3rlpy {'TD3+BC' if r == 'td3+bc' else 'IQL'}", "peer", r))
        elif r in ("qrc-mlp", "qdffdt", "qrc-transformer", "dffdt"):
            out.append((f"ours {r}", "ours", r))
        else:
            raise SystemExit(f"--reference: unknown {r!r} (td3+bc, iql, qrc-mlp, qdffdt, qrc-transformer, dffdt)")
    return out


def write_outputs(out: Path, rows: list[dict], curves: dict, walls: dict, a, infos: dict, finals: dict,
                  missing: list[str], runs: list[dict]) -> None:
    """parity.md / parity.csv / curves.png / commands.md from the table's ``runs`` (their record entries)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from qdffdt_bench.util.files import atomic_write_text, make_dir

    make_dir(out)
    from qdffdt_bench.util.precision import cpu_name

    cpu = cpu_name()
    # runs at a time, as the runs were made (the record says; a --report-only's own --jobs does not)
    made = {r.get("jobs") for r in runs}  # None: a run recorded before the record said
    jobs = made.pop() if len(made) == 1 and None not in made else a.jobs
    lines = [f"Budget: {a.steps} gradient steps (policy steps for our Q variants, after their V and α̂ stages), "
             f"{a.seeds} seeds, {a.episodes} evaluation episodes per point, 1 torch thread each, fp32, {cpu}, "
             + ("one run at a time; " if jobs == 1 else f"{jobs} runs at a time; ") +
             "data: our local stand-ins (" + ", ".join(
                 f"{i['dataset_id']}: {i['episodes']} episodes, {i['steps']} steps" for i in infos.values()) + ").",
             "Parity is judged for our dt against d3rlpy's DT only (same algorithm, same settings); the other rows "
             "are reference points at their own settings on the same data and budget.",
             "", "| task | implementation | seeds | final score mean [95 % CI] | IQM [95 % CI] | wall s per run | "
             "verdict |", "|---|---|---|---|---|---|---|"]
    csv = ["task,implementation,seeds,mean,mean_lo,mean_hi,iqm,iqm_lo,iqm_hi,wall_s"]
    comparisons = {task: compare(finals[task][PARITY[0]], finals[task][PARITY[1]]) for task in curves
                   if min(len(finals[task].get(n, [])) for n in PARITY) >= 2}
    for r in rows:
        pair = {x["implementation"]: x for x in rows if x["task"] == r["task"]}
        v = verdict(pair[PARITY[0]], pair[PARITY[1]], comparisons[r["task"]]) if r["implementation"] == PARITY[0] \
            and r["task"] in comparisons \
            else ("" if r["implementation"] in PARITY else "reference")
        wall = float(np.median(walls[r["task"]][r["implementation"]]))
        lines.append(f"| {r['task']} | {r['implementation']} | {r['seeds']} | {r['mean']:.1f} [{r['mean_ci'][0]:.1f}, "
                     f"{r['mean_ci'][1]:.1f}] | {r['iqm']:.1f} [{r['iqm_ci'][0]:.1f}, {r['iqm_ci'][1]:.1f}] | "
                     f"{wall:.0f} | {v} |")
        csv.append(f"{r['task']},{r['implementation']},{r['seeds']},{r['mean']:.3f},{r['mean_ci'][0]:.3f},"
                   f"{r['mean_ci'][1]:.3f},{r['iqm']:.3f},{r['iqm_ci'][0]:.3f},{r['iqm_ci'][1]:.3f},{wall:.1f}")
    for task, c in comparisons.items():
        lines.append(f"\n{task}: P(ours dt > d3rlpy DT) = {c['p']:.2f} [{c['p_ci'][0]:.2f}, {c['p_ci'][1]:.2f}] "
                     "(rliable's probability of improvement, 95 % stratified-bootstrap CI); Welch's t-test on the "
                     f"final scores p = {c['welch_p']:.2f}; seeds: ours "
                     + ", ".join(f"{x:.1f}" for x in finals[task][PARITY[0]]) + "; d3rlpy "
                     + ", ".join(f"{x:.1f}" for x in finals[task][PARITY[1]]))
    if missing:
        lines.append("\nNot run yet (left out above): " + "; ".join(missing) + ".")
    total = sum(sum(v) for by_impl in walls.values() for v in by_impl.values())
    lines.append(f"\nCompute: the runs above sum to {total / 3600:.1f} h of 1-thread wall time "
                 f"(≈ {total / 3600 / jobs:.1f} h at {jobs} at a time, before the datasets and venvs are made).")
    for task in comparisons:
        w = walls[task]
        lines.append(f"\n{task}: wall time per run, ours dt / d3rlpy DT = "
                     f"{np.median(w[PARITY[0]]) / np.median(w[PARITY[1]]):.2f} (medians, same run, "
                     f"{'alternating' if jobs == 1 else 'side by side'})")
    atomic_write_text(out / "parity.md", "\n".join(lines) + "\n")
    atomic_write_text(out / "parity.csv", "\n".join(csv) + "\n")
    fig, axes = plt.subplots(1, len(curves), figsize=(6 * len(curves), 4), squeeze=False)
    for ax, (task, by_impl) in zip(axes[0], curves.items(), strict=True):
        for impl, runs in by_impl.items():
            # the steps every seed evaluated at (a resumed run may hold an extra point at its resume step)
            steps = sorted(set.intersection(*({p["step"] for p in run} for run in runs)))
            sc = np.array([[{p["step"]: p["score"] for p in run}[s] for s in steps] for run in runs])
            ax.plot(steps, sc.mean(0), marker="o", label=impl, linestyle="-" if impl in PARITY else "--",
                    linewidth=2 if impl in PARITY else 1)
            if impl in PARITY:
                ax.fill_between(steps, sc.min(0), sc.max(0), alpha=0.2)
        ax.set_title(task)
        ax.set_xlabel("gradient steps")
        ax.set_ylabel("normalised score (band: min-max over seeds)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=100)
    plt.close(fig)
    cmd = f"python benchmarks/parity.py --peer-python {a.peer_python} --tasks {','.join(curves)} --seeds {a.seeds} " \
          f"--steps {a.steps} --eval-every {a.eval_every} --episodes {a.episodes} --reference '{a.reference}' " \
          f"--jobs {jobs} " \
          f"--out {out}"
    first = next(iter(curves))
    ours = [" ".join(f"'{x}'" if "[" in x else x for x in ours_cmd(first, f"--seeds {a.seeds}", a, Path("RUNS"), v))
            for _, side, v in implementations(a.reference) if side == "ours"]
    atomic_write_text(out / "commands.md", f"```bash\n{cmd}\n```\n\nOur side, as commands:\n\n" +
                      "".join(f"- `{c}`\n" for c in ours))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--peer-python", default="/tmp/d3rlpy-venv/bin/python")
    ap.add_argument("--tasks", default="hopper-medium-replay",
                    help="comma-separated; one table for all of them (default --out: docs/results/parity/<tasks>)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--eval-every", type=int, default=1000)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--reference", default="td3+bc,iql,qrc-mlp,qdffdt,qrc-transformer",
                    help="reference points beside the parity pair ('' for none)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="1: one run at a time, alternating; N: N runs at a time (each a 1-thread process)")
    ap.add_argument("--report-only", action="store_true",
                    help="train nothing: lay out the finished runs in --work (what is missing is named)")
    ap.add_argument("--out", type=Path, default=None, help="default: docs/results/parity/<tasks joined by +>")
    ap.add_argument("--work", type=Path, default=Path("/tmp/qdffdt-parity"))
    # the peer worker's own arguments
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--algo", default="dt", help=argparse.SUPPRESS)
    ap.add_argument("--npz", help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--env", help=argparse.SUPPRESS)
    ap.add_argument("--target", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--ref", type=float, nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args()
    started = time.perf_counter()
    if a.worker == "d3rlpy":
        return d3rlpy_worker(a)
    if a.jobs < 1:
        sys.exit(f"--jobs: expected a number of runs at a time >= 1 (got {a.jobs})")
    if not Path(a.peer_python).exists():
        sys.exit(f"--peer-python {a.peer_python}: no such interpreter; `nox -s parity` makes it")
    impls = implementations(a.reference)
    a.work.mkdir(parents=True, exist_ok=True)
    tasks = [t.strip() for t in a.tasks.split(",") if t.strip()]
    a.out = a.out or Path("docs/results/parity") / "+".join(tasks)
    infos, a.targets = {}, {}
    for task in tasks:
        infos[task] = export(task, a.work)
        a.targets[task] = infos[task][1]["target"]
    finals: dict = {t: {name: [] for name, _, _ in impls} for t in tasks}
    curves: dict = {t: {name: [] for name, _, _ in impls} for t in tasks}
    walls: dict = {t: {name: [] for name, _, _ in impls} for t in tasks}
    # one run tree per budget: a variant's label does not name steps, episodes or eval points
    runs_dir = a.work / "runs" / f"steps{a.steps}-every{a.eval_every}-episodes{a.episodes}"
    record, other_budgets = read_record(a.out, a)
    record_lock = threading.Lock()

    def save_record() -> None:
        """The record, rewritten whole (atomically): the runs at other budgets as they were, then this budget's."""
        from qdffdt_bench.util.files import atomic_write_text, make_dir

        make_dir(a.out)
        atomic_write_text(a.out / RECORD, "".join(other_budgets) + "".join(
            json.dumps({"task": t, "implementation": n, "seed": s, "budget": budget(a), **r}) + "\n"
            for (t, n, s), r in sorted(record.items())))

    def job(task: str, seed: int, name: str, side: str, algo: str) -> dict | None:
        npz, info = infos[task]
        if (task, name, seed) in record:  # a run of the committed record: not trained again
            return record[(task, name, seed)]
        r = run_ours(task, seed, a, runs_dir, algo) if side == "ours" else run_peer(a, npz, info, seed, algo)
        if r is None:  # --report-only, not run yet
            return None
        if not a.report_only:  # how it ran: its wall time depends on what ran beside it
            r = {**r, "jobs": r.get("jobs", a.jobs)}
        with record_lock:  # into --out's record as soon as it finishes: a stopped benchmark loses no run
            record[(task, name, seed)] = r
            save_record()
        print(f"{task} seed {seed} {name}: final {r['curve'][-1]['score']:.1f} ({r['wall_s']:.0f} s)", flush=True)
        return r

    order = [(t, s, n, side, al) for t in tasks for s in range(a.seeds) for n, side, al in impls]
    queue = schedule(order, a.jobs)
    results: dict = {}

    def run_one(j: tuple) -> None:
        results[j] = job(*j)

    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(a.jobs) as pool:
        futures = [pool.submit(run_one, j) for j in queue]
        try:
            for f in futures:
                f.result()
        except BaseException:  # a failed run (or ^C): start nothing more; the finished runs are in the record
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    for (task, _seed, name, _side, _algo) in order:
        r = results[(task, _seed, name, _side, _algo)]
        if r is None:
            continue
        curves[task][name].append(r["curve"])
        finals[task][name].append(r["curve"][-1]["score"])
        walls[task][name].append(r["wall_s"])
    # what has no result (--report-only) is left out of the table, and named under it
    missing = [f"{name} on {t} ({a.seeds - len(v)} of {a.seeds} seeds missing)"
               for t in tasks for name, v in finals[t].items() if len(v) < a.seeds]
    for t in tasks:
        for store in (finals, curves, walls):
            store[t] = {name: v for name, v in store[t].items() if v}
    rows = summarise(finals)
    write_outputs(a.out, rows, curves, walls, a, {t: i for t, (_, i) in infos.items()}, finals, missing,
                  [r for r in results.values() if r is not None])
    save_record()  # the record keeps every run it held (other tasks' included) beside this table's
    print((a.out / "parity.md").read_text())
    print(f"this invocation: {time.perf_counter() - started:.0f} s wall ({len(queue)} runs, {a.jobs} at a time)")


if __name__ == "__main__":
    main()
