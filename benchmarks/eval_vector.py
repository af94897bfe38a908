"""Evaluation throughput with the envs stepped in this process (``eval.vector = "sync"``) against one worker
process per env (``"async"``), interleaved in one run, for a trained run directory (issue 15: FrankaKitchen
steps at a few hundred steps/s per core, so the env, not the policy, bounds evaluation).

    OMP_NUM_THREADS=1 python benchmarks/eval_vector.py RUN_DIR [--envs 10] [--episodes 10] [--repeats 2]

Prints episodes/s per mode and the async/sync ratio; the actions are the same either way (same seeds)."""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from qdffdt_bench.run.api import load


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("run_dir")
    p.add_argument("--envs", type=int, default=10)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(1)
    agent = load(args.run_dir)
    base = agent.spec
    rates: dict[str, list[float]] = {"sync": [], "async": []}
    scores = {}
    for _ in range(args.repeats):
        for mode in ("sync", "async"):
            agent.spec = base.model_copy(update={"eval": base.eval.model_copy(update={"vector": mode,
                                                                                       "n_envs": args.envs})})
            t0 = time.perf_counter()
            res = agent.evaluate(episodes=args.episodes, seed=0)
            dt = time.perf_counter() - t0
            rates[mode].append(args.episodes / dt)
            scores[mode] = res["score_mean"]
    s, a = np.mean(rates["sync"]), np.mean(rates["async"])
    print(f"{base.suite}/{base.task}: {args.envs} envs, {args.episodes} episodes, {base.eval.n_candidates} candidates, "
          f"embed {base.model.embed_dim}")
    print(f"  sync  {s:8.3f} episodes/s   (runs: {', '.join(f'{r:.3f}' for r in rates['sync'])})")
    print(f"  async {a:8.3f} episodes/s   (runs: {', '.join(f'{r:.3f}' for r in rates['async'])})")
    print(f"  async / sync = {a / s:.2f}; scores sync {scores['sync']:.1f}, async {scores['async']:.1f}")


if __name__ == "__main__":
    main()
