"""Atari training throughput on this machine: frames per second (B·K frames per step) at the
paper's Table 7 sizes and at the smoke preset, per variant, with the ratio to qrc-transformer
measured in the same run. Prints numbers; never a test.

    python benchmarks/bench_atari.py [--threads 2] [--steps 3] [--device cpu]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from qdffdt_bench.algo.learner import Learner
from qdffdt_bench.contract.registry import default_registry
from qdffdt_bench.data.trajectories import Batch
from qdffdt_bench.nn.encoders import NatureCNN


def batch(B: int, K: int, n_actions: int, rng) -> Batch:
    return Batch(obs=rng.integers(0, 255, (B, K + 1, 4, 84, 84), dtype=np.uint8),
                 act=rng.integers(0, n_actions, (B, K + 1)),
                 rew=rng.choice([-1.0, 0.0, 1.0], (B, K + 1)).astype(np.float32),
                 rtg=rng.normal(size=(B, K + 1)).astype(np.float32), timestep=rng.integers(0, 3000, (B, K + 1)),
                 term=np.zeros((B, K + 1), np.float32), step_mask=np.ones((B, K + 1), np.float32))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--presets", nargs="+", default=["smoke", "paper"])
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    suite = default_registry().suite("atari")
    rng = np.random.default_rng(0)
    print(f"torch {torch.__version__}, {a.threads} threads, device {a.device}")
    print("| preset | task | variant | B | K | s/step | frames/s | vs qrc-transformer |")
    print("|---" * 8 + "|")
    for preset in a.presets:
        for task in ("pong", "breakout"):
            base = None
            for variant in ("qrc-transformer", "qrc-mlp", "qdffdt"):
                spec = suite.spec(task, variant, preset)
                B, K = spec.train.batch_size, spec.model.context_len
                ln = Learner(spec, (4, 84, 84), 6, True, NatureCNN, a.device)
                b = batch(B, K, 6, rng)
                ln.update(b)  # warm-up
                if a.device.startswith("cuda"):
                    torch.cuda.synchronize()
                t = time.perf_counter()
                for _ in range(a.steps):
                    ln.update(b)
                if a.device.startswith("cuda"):
                    torch.cuda.synchronize()
                dt = (time.perf_counter() - t) / a.steps
                fps = B * K / dt
                base = base or fps
                print(f"| {preset} | {task} | {variant} | {B} | {K} | {dt:.3f} | {fps:.0f} | {fps / base:.2f} |",
                      flush=True)


if __name__ == "__main__":
    main()
