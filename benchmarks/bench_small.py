"""The small presets' training step and evaluation loop against an earlier revision of this code (issue 33,
items 2 and 4).

    python benchmarks/bench_small.py [suite:task:preset ...] [--kinds train eval] [--baseline REV] [--threads 1]
        [--rounds 7]

What the CPU studies run: a full qdffdt policy-stage step (sample a batch + ``QDFFDT.update``: twin critics,
policy, target policy, α̂ from the sampler's table) at each suite's ``cpu`` preset (the toy's and Atari's ``smoke``:
they have no ``cpu`` preset), 1 thread, fp32, on random trajectories of the suite's spaces (the step's cost does not
depend on the values). "before" is the same step in the code of ``--baseline`` (default: the commit where
issue 33's figures were taken), extracted with ``git archive`` and imported in a worker process of its own;
"after" is this checkout, in another. The driver alternates the two block by block (ABBA), so drift and
background load hit both alike; ms are the workers' process CPU time per step, medians over blocks, and the
speed-up the median of the rounds' ratios. Target: ≥ 2× (issue 33, item 2).

The last columns say how far the target is from what the step's dense kernels allow: the self time of the
matrix products, attention and convolutions in the "after" step (torch.profiler, per step) as a share of its
CPU time per step (unprofiled), in evaluation with the vector env's stepping added (on one core nothing the
model does removes it), and the speed-up over "before" if everything else cost nothing. An estimate of that
limit: the profiler's own cost inflates the dense kernels' time a little, so it may read a little low.

``eval`` (the second table) times one batched step of the evaluation loop (``ctx.act()``, the suite's vector env
in process, the context update) at the preset's E envs × M candidates: env steps/s (issue 33, item 4: ≥ 2×).
Prints numbers; it is never a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BASELINE = "4da0052"  # main when this session began: issue 33's item-2 figures were taken on this code
DEFAULT = ["toy:stitch:smoke", "maze2d:umaze:cpu", "mujoco:hopper-medium-replay:cpu", "antmaze:umaze:cpu",
           "kitchen:partial:cpu", "adroit:pen-human:cpu", "atari:breakout:smoke"]
DENSE = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::mkldnn_convolution",
         "aten::convolution_backward", "aten::_scaled_dot_product_flash_attention_for_cpu",
         "aten::_scaled_dot_product_flash_attention_for_cpu_backward")


# ------------------------------------------------------------------------------------------- worker
def worker(kind: str, task: str, threads: int) -> None:
    """Build ``kind``'s work for ``task`` in whichever qdffdt_bench is first on sys.path, then answer
    ``{"steps": n}`` with ``{"cpu_ms", "env_ms"}`` per step and ``{"profile": n}`` with the dense kernels'
    CPU time per step (ms, torch.profiler's self time). ``train``: a policy-stage step; ``eval``:
    one batched step of the evaluation loop (the suite's vector env, E env steps)."""
    import numpy as np
    import torch

    sys.path.insert(0, str(HERE))
    import qdffdt_bench
    from qdffdt_bench.contract.registry import default_registry

    torch.set_num_threads(threads)
    suite_name, name, preset = task.split(":")
    registry = default_registry()
    suite = registry.suite(suite_name)
    spec = suite.spec(name, "qdffdt", preset, {})
    rng = np.random.default_rng(0)
    env_s = [0.0]  # CPU seconds in the envs' step (evaluation): work no change to the model can remove
    if kind == "train":
        from bench_frozen import synthetic_flat

        from qdffdt_bench.algo.learner import Learner
        from qdffdt_bench.data.trajectories import WindowSampler

        obs_space, act_space = suite.env_spaces(spec)
        flat, ds = synthetic_flat(spec, obs_space, act_space, 20000, rng)
        torch.manual_seed(0)
        ln = Learner(spec, flat.obs_shape, ds.action_dim, ds.discrete, registry.encoders.get(spec.model.encoder))
        if spec.variant.alpha == "learned":
            flat.alpha = ln.dataset_alpha_hat(flat)  # stage 3 reads the frozen α̂ from the sampler (item 1)
        sampler = WindowSampler(flat, spec.model.context_len, spec.train.window_start)
        B = spec.train.batch_size
        shape = "×".join(map(str, flat.obs_shape))
        about = (f"{shape} obs, K {spec.model.context_len}, batch {B}, embed {spec.model.embed_dim}, "
                 f"{spec.model.n_layers} layers")

        def step() -> None:
            ln.update(sampler.sample(B, rng))
    else:
        from bench_eval import learner_for, loop_step, normalizer_for, start_contexts

        from qdffdt_bench.run.evaluate import make_vector_env, n_candidates

        spec = spec.model_copy(update={"eval": spec.eval.model_copy(update={"vector": "sync"})})
        spaces = suite.env_spaces(spec)
        E = spec.eval.n_envs
        env = make_vector_env(suite, spec, E)
        norm = normalizer_for(spec, spaces[0])
        ctx = start_contexts(learner_for(suite, spec, spaces, "fp32"), spec, env, norm, 0)
        about = f"E {E} envs × M {n_candidates(spec)}, K {spec.model.context_len}, embed {spec.model.embed_dim}"

        def step() -> None:  # one batched step of the evaluation loop, as bench_eval.block runs it
            env_s[0] += loop_step(ctx, suite, spec, env, norm, time.process_time)[1]

    t = time.perf_counter()
    for _ in range(3):
        step()
    print(json.dumps({"ready": str(Path(qdffdt_bench.__file__).parents[1]),
                      "warm_ms": 1000 * (time.perf_counter() - t) / 3, "about": about,
                      "env_steps": spec.eval.n_envs if kind == "eval" else 0}), flush=True)
    for line in sys.stdin:
        ask = json.loads(line)
        if "profile" in ask:
            from torch.profiler import ProfilerActivity, profile

            with profile(activities=[ProfilerActivity.CPU]) as prof:
                for _ in range(ask["profile"]):
                    step()
            dense_us = sum(e.self_cpu_time_total for e in prof.key_averages() if e.key in DENSE)
            print(json.dumps({"dense_ms": dense_us / 1000 / ask["profile"]}), flush=True)
            continue
        c, env_s[0] = time.process_time(), 0.0
        for _ in range(ask["steps"]):
            step()
        n = ask["steps"]
        print(json.dumps({"cpu_ms": 1000 * (time.process_time() - c) / n, "env_ms": 1000 * env_s[0] / n}),
              flush=True)


# -------------------------------------------------------------------------------------------- driver
def read_reply(p: subprocess.Popen) -> dict:
    """The worker's next JSON line; lines that are not JSON (a library's banner on stdout) are skipped."""
    assert p.stdout is not None
    for line in p.stdout:
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                pass
    raise RuntimeError(f"the worker stopped (exit {p.wait()}); its error is above")


def start(tree: Path, kind: str, task: str, threads: int) -> tuple[subprocess.Popen, dict]:
    env = {**os.environ, "PYTHONPATH": f"{tree}{os.pathsep}{tree / 'plugins'}", "OMP_NUM_THREADS": str(threads)}
    p = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker", kind, task, "--threads",
                          str(threads)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    info = read_reply(p)
    if Path(info["ready"]).resolve() != tree.resolve():  # the worker must run the tree it was given
        p.kill()
        raise RuntimeError(f"the worker for {tree} imported qdffdt_bench from {info['ready']}")
    return p, info


def ask(p: subprocess.Popen, msg: dict) -> dict:
    assert p.stdin is not None
    p.stdin.write(json.dumps(msg) + "\n")
    p.stdin.flush()
    return read_reply(p)


def compare(trees: dict[str, Path], kind: str, task: str, a) -> dict:
    """Time ``kind`` of ``task`` in both trees, block by block (ABBA); the "after" worker is profiled at the end."""
    procs = {}
    try:
        for name, tree in trees.items():
            procs[name] = start(tree, kind, task, a.threads)
        n = max(2, round(1000 * a.block_s / max(info["warm_ms"] for _, info in procs.values())))
        ms: dict[str, list[float]] = {name: [] for name in trees}
        env_ms: list[float] = []
        for r in range(a.rounds):
            for name in (("before", "after") if r % 2 == 0 else ("after", "before")):
                got = ask(procs[name][0], {"steps": n})
                ms[name].append(got["cpu_ms"])
                if name == "after":
                    env_ms.append(got["env_ms"])
        dense_ms = ask(procs["after"][0], {"profile": max(2, n // 2)})["dense_ms"]
    finally:
        for p, _ in procs.values():
            if p.stdin and not p.stdin.closed:
                try:
                    p.stdin.close()
                except BrokenPipeError:  # the worker is gone already
                    pass
            p.wait()
    info = procs["after"][1]
    return {"about": info["about"], "env_steps": info["env_steps"], "floor_ms": dense_ms + statistics.median(env_ms),
            "before": statistics.median(ms["before"]), "after": statistics.median(ms["after"]),
            "speedup": statistics.median(x / y for x, y in zip(ms["before"], ms["after"], strict=True))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("tasks", nargs="*", default=DEFAULT, help="suite:task:preset")
    ap.add_argument("--baseline", default=BASELINE, help="the git revision timed as 'before'")
    ap.add_argument("--kinds", nargs="+", choices=["train", "eval"], default=["train", "eval"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=7, help="interleaved blocks per revision")
    ap.add_argument("--block-s", type=float, default=1.5, help="seconds of steps per timed block")
    ap.add_argument("--worker", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        return worker(*a.worker, a.threads)
    import torch

    from qdffdt_bench.util.precision import cpu_name

    with tempfile.TemporaryDirectory(prefix="bench-small-") as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", a.baseline], capture_output=True)
        if archive.returncode:
            sys.exit(f"--baseline {a.baseline}: git archive failed: {archive.stderr.decode().strip()}")
        subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
        trees = {"before": Path(tmp), "after": ROOT}
        print(f"{cpu_name()}; torch {torch.__version__}, {a.threads} thread(s), fp32; before = {a.baseline}, after = "
              f"this checkout; {a.rounds} rounds of ABBA blocks of ~{a.block_s} s, each revision in a worker of its "
              "own; times are the worker's CPU time, medians of blocks; speed-up = median of the rounds' before / "
              "after. Dense kernels: matrix products, attention, convolutions (their torch.profiler self time per "
              "step, over the after step's CPU time; envs: the vector env's step, CPU time)")
        for kind in a.kinds:
            unit = "ms per step" if kind == "train" else "env steps/s"
            what = ("policy-stage step (sample + update)" if kind == "train" else
                    "evaluation loop (act + vector-env step + context update)")
            floor = "dense kernels'" if kind == "train" else "dense kernels' + envs'"
            print(f"\n{kind}: the {what}\n| suite/task preset | sizes | before {unit} | after {unit} | speed-up "
                  f"| target | {floor} share of after | speed-up if nothing else cost |\n"
                  "|---|---|---|---|---|---|---|---|")
            for task in a.tasks:
                try:
                    r = compare(trees, kind, task, a)
                except (RuntimeError, OSError) as e:  # one task's failure leaves the others' rows
                    print(f"| {task} | failed: {e} | | | | | | |", flush=True)
                    continue
                b, f = r["before"], r["after"]
                shown = (f"{b:.1f} | {f:.1f}" if kind == "train" else
                         f"{1000 * r['env_steps'] / b:.0f} | {1000 * r['env_steps'] / f:.0f}")
                print(f"| {task} | {r['about']} | {shown} | {r['speedup']:.2f}× | ≥ 2× | {r['floor_ms'] / f:.2f} | "
                      f"{b / r['floor_ms']:.2f}× |", flush=True)


if __name__ == "__main__":
    main()
