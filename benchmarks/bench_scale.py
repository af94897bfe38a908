"""How cost grows with the work: step time against K and batch, and peak memory loading big datasets.

    python benchmarks/bench_scale.py steps [--threads 2] [--precision fp32] [--plot docs/img/step_time_vs_K.png]
    python benchmarks/bench_scale.py memory maze2d:large mujoco:hopper-medium-expert atari:pong

``steps``: a full qdffdt training step (policy + twin critics + target policy; embed 256, 3 layers, state 17,
action 6) at K = 5, 10, 20, 50 (batch 256) and at batch 64-512 (K = 20), interleaved rounds, medians; the
ratio to K = 20 / batch 256 beside each; optionally a plot of ms per step against K.

``memory``: each dataset (suite:task[:preset]; it must have been collected) is loaded in a fresh process,
first by ``load_dataset`` (the Minari read, postprocessing, validation), then into the training sampler's
concatenated form (``FlatData``); the peak resident set size above the process's baseline after imports is
reported against the dataset's own bytes (every trajectory array) — target ≤ 2×. Prints numbers; never a test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def steps(a) -> None:
    import torch

    sys.path.insert(0, str(HERE))
    from bench_core import batch_for, spec_for

    from qdffdt_bench.algo.learner import Learner
    from qdffdt_bench.nn.encoders import VectorEncoder

    torch.set_num_threads(a.threads)
    cells = [(K, 256) for K in (5, 10, 20, 50)] + [(20, B) for B in (64, 128, 512)]
    learners, batches = {}, {}
    for K, B in cells:
        torch.manual_seed(0)
        learners[(K, B)] = Learner(spec_for("qdffdt", K, B, 256, a.precision), (17,), 6, False, VectorEncoder, "cpu")
        batches[(K, B)] = batch_for(K, B, 17, 6)
        learners[(K, B)].update(batches[(K, B)])  # warm-up
    times: dict[tuple, list[float]] = {c: [] for c in cells}
    for _ in range(a.rounds):
        for c in cells:
            t = time.perf_counter()
            learners[c].update(batches[c])
            times[c].append(1000 * (time.perf_counter() - t))
    med = {c: statistics.median(t) for c, t in times.items()}
    base = med[(20, 256)]
    print(f"torch {torch.__version__}, {a.threads} threads, {a.precision}; qdffdt, embed 256, 3 layers, state 17, "
          f"action 6; median of {a.rounds} interleaved rounds")
    print("| K | batch | tokens per row | ms per step | vs K = 20, batch 256 | per row-token |\n"
          "|---|---|---|---|---|---|")
    for K, B in sorted(cells):
        print(f"| {K} | {B} | {2 * K} | {med[(K, B)]:.0f} | {med[(K, B)] / base:.2f} | "
              f"{1000 * med[(K, B)] / (B * 2 * K):.1f} µs |")
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        Ks = [5, 10, 20, 50]
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.plot(Ks, [med[(K, 256)] / 1000 for K in Ks], "o-", label=f"qdffdt step ({a.precision})")
        ax.plot(Ks, [base / 1000 * K / 20 for K in Ks], "--", color="grey", label="linear in K (through K = 20)")
        ax.set_xlabel("context length K")
        ax.set_ylabel("seconds per training step")
        ax.set_title(f"batch 256, embed 256, {a.threads} CPU thread{'s' if a.threads > 1 else ''}", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        Path(a.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(a.plot, dpi=120)
        print(f"plot: {a.plot}")


def _measure_one(name: str) -> dict:
    """In this (fresh) process: load one dataset, build the sampler's arrays, report peak RSS over baseline."""
    import resource

    import numpy as np

    from qdffdt_bench.contract.registry import default_registry
    from qdffdt_bench.data.sources import load_dataset
    from qdffdt_bench.data.trajectories import FlatData

    suite_name, task, *rest = name.split(":")
    registry = default_registry()
    suite = registry.suite(suite_name)
    spec = suite.spec(task, "qdffdt", rest[0] if rest else "paper")
    import h5py  # noqa: F401  (the readers' modules and the env's, imported before the baseline)
    import minari  # noqa: F401

    suite.env_spaces(spec)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t = time.perf_counter()
    ds = load_dataset(spec, suite, allow_collect=False)
    t_load = time.perf_counter() - t
    after_load = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    nbytes = sum(x.nbytes for tr in ds.trajectories for x in (tr.observations, tr.actions, tr.rewards))
    steps, obs_shape, obs_dtype = int(ds.n_steps), list(ds.obs_shape), str(ds.trajectories[0].observations.dtype)
    t = time.perf_counter()
    flat = FlatData(ds, registry.normalizers.get(spec.data.obs_normalizer)(), spec.data.rtg_scale,
                    spec.data.reward_scale, spec.data.frame_stack, fit_normalizer=True, consume=True)  # as api.train
    t_flat = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    del flat
    return {"dataset": spec.data.dataset_id, "steps": steps, "obs_shape": obs_shape, "obs_dtype": obs_dtype,
            "bytes": int(nbytes),
            "load_s": round(t_load, 1), "flat_s": round(t_flat, 1), "load_peak": int(after_load - base),
            "peak": int(peak - base), "ratio": float((peak - base) / nbytes), "_np": np.__version__}


def memory(a) -> None:
    print("| dataset | steps | observation | dataset bytes | peak RSS after load | after the sampler's arrays | "
          "peak / bytes | target |\n|---|---|---|---|---|---|---|---|")
    for name in a.datasets:
        out = subprocess.run([sys.executable, __file__, "_one", name], capture_output=True, text=True)
        if out.returncode:
            print(f"| {name} | — | failed: {out.stderr.strip().splitlines()[-1]} | | | | | |")
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        gb = 1024**3
        print(f"| {r['dataset']} | {r['steps']:,} | {r['obs_shape']} {r['obs_dtype']} | {r['bytes'] / gb:.2f} GiB | "
              f"{r['load_peak'] / gb:.2f} GiB ({r['load_s']} s) | {r['peak'] / gb:.2f} GiB ({r['flat_s']} s) | "
              f"{r['ratio']:.2f} | ≤ 2.00 |", flush=True)


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "_one":
        print(json.dumps(_measure_one(sys.argv[2])))
        return
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="part", required=True)
    s = sub.add_parser("steps")
    s.add_argument("--threads", type=int, default=2)
    s.add_argument("--precision", default="fp32", choices=["fp32", "bf16"])
    s.add_argument("--rounds", type=int, default=3)
    s.add_argument("--plot", default="")
    m = sub.add_parser("memory")
    m.add_argument("datasets", nargs="+", help="suite:task[:preset], each already collected")
    a = ap.parse_args()
    steps(a) if a.part == "steps" else memory(a)


if __name__ == "__main__":
    main()
