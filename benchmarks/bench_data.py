"""Data and evaluation throughput for one suite/task. Prints numbers; never a test.

    python benchmarks/bench_data.py --suite maze2d --task umaze [--steps 20000] [--threads 1]

1. dataset collection: behaviour-policy env steps/s, and the whole `collect` (with the Minari write);
2. window sampling: (B = 256, K) windows/s from the loaded dataset;
3. evaluation: env steps/s with the policy (and m candidates) in the loop, at 1 and at E parallel envs.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--suite", default="maze2d")
    ap.add_argument("--task", default="umaze")
    ap.add_argument("--preset", default="smoke")
    ap.add_argument("--steps", type=int, default=20000, help="collection steps to time")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--episodes", type=int, default=10)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    os.environ["MINARI_DATASETS_PATH"] = tempfile.mkdtemp(prefix="bench-minari-")
    from qdffdt_bench.algo.learner import Learner
    from qdffdt_bench.contract.registry import default_registry
    from qdffdt_bench.data.sources import load_dataset
    from qdffdt_bench.data.trajectories import FlatData, WindowSampler
    from qdffdt_bench.run.evaluate import evaluate

    reg = default_registry()
    suite = reg.suite(a.suite)
    spec = suite.spec(a.task, "qdffdt", a.preset, {"data": {"collect_steps": a.steps}})
    print(f"{a.suite}/{a.task} ({a.preset} preset), {a.threads} torch thread(s)")

    if hasattr(suite, "generate"):
        t = time.perf_counter()
        suite.generate(spec, a.steps, seed=0)
        dt = time.perf_counter() - t
        print(f"1. behaviour policy + env: {a.steps / dt:,.0f} steps/s ({a.steps} steps in {dt:.1f} s)")
    t = time.perf_counter()
    suite.collect(spec, a.steps, seed=0)
    dt = time.perf_counter() - t
    print(f"   collect incl. the Minari write: {a.steps / dt:,.0f} steps/s ({dt:.1f} s)")

    t = time.perf_counter()
    ds = load_dataset(spec, suite)
    print(f"   Minari read + postprocess: {ds.n_steps / (time.perf_counter() - t):,.0f} steps/s")
    norm = reg.normalizers.get(spec.data.obs_normalizer)()
    norm.fit(np.concatenate([t.observations for t in ds.trajectories]))
    flat = FlatData(ds, norm, spec.data.rtg_scale, spec.data.reward_scale)
    sampler = WindowSampler(flat, spec.model.context_len)
    rng = np.random.default_rng(0)
    n = 200
    t = time.perf_counter()
    for _ in range(n):
        sampler.sample(256, rng)
    dt = time.perf_counter() - t
    print(f"2. window sampling (B=256, K={spec.model.context_len}): {n * 256 / dt:,.0f} windows/s "
          f"({1000 * dt / n:.2f} ms per batch)")

    env = suite.make_env(spec)
    low, high = env.action_space.low, env.action_space.high
    env.close()
    torch.manual_seed(0)
    ln = Learner(spec, ds.obs_shape, ds.action_dim, ds.discrete, reg.encoders.get(spec.model.encoder),
                action_low=low, action_high=high)
    m = spec.eval.n_candidates
    print(f"3. evaluation with the policy in the loop ({spec.variant.name}, m = {m} candidates, "
          f"horizon {spec.eval.horizon}):")
    for E in (1, spec.eval.n_envs):
        es = spec.eval.model_copy(update={"n_envs": E})
        s2 = spec.model_copy(update={"eval": es})
        t = time.perf_counter()
        res = evaluate(ln, suite, s2, norm, seed=0, episodes=a.episodes)
        dt = time.perf_counter() - t
        steps = a.episodes * spec.eval.horizon  # maze episodes always run to the horizon
        print(f"   E = {E:>2} parallel envs: {steps / dt:,.0f} env steps/s "
              f"({len(res['returns'])} episodes, {dt:.1f} s)")


if __name__ == "__main__":
    main()
