"""The α̂ study's seed-matched control (issue 30, item 3): for each learned run of one value.alpha_steps, the same
seed retrained with α̂ fixed at that run's own mean α̂ (summary.json alpha_hat.mean, 4 places), so each pair
differs only in α̂ being state-dependent or constant. A sweep cannot say this (its option sets are crossed with
every seed), hence this script; each run is an ordinary run directory (finished ones are skipped, killed ones
resume) under MATCHED/<suite>/<task>/<label>/seed<k>, one 1-thread run at a time, seeds in order.

    OMP_NUM_THREADS=1 python benchmarks/alpha_study_matched.py RUNS MATCHED [--alpha-steps 2000] [--seeds 10]

RUNS: the learned sweep's --out (plugins/qdffdt_toy/sweeps/alpha_study_toy.toml). Prints one line per pair.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from rich.console import Console

from qdffdt_bench.contract.registry import default_registry
from qdffdt_bench.run.api import resolve, train_one
from qdffdt_bench.store import runs as rundirs

SUITE, TASK, VARIANT = "toy", "stitch-paper", "qdffdt"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("matched", type=Path)
    ap.add_argument("--alpha-steps", type=int, default=2000)
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(1)
    reg = default_registry()
    suite = reg.suite(SUITE)
    opts = {"value.alpha_steps": args.alpha_steps}
    _, learned_label = resolve(suite, TASK, VARIANT, "paper", opts)
    for seed in range(args.seeds):
        learned_dir = rundirs.run_dir(args.runs, SUITE, TASK, learned_label, seed)
        learned = json.loads((learned_dir / "summary.json").read_text())
        alpha = round(learned["alpha_hat"]["mean"], 4)
        spec, label = resolve(suite, TASK, VARIANT, "paper", opts, alpha)
        summary = train_one(spec, suite, reg, rundirs.run_dir(args.matched, SUITE, TASK, label, seed), seed,
                             console=Console(quiet=True))
        print(f"seed {seed}: learned α̂ mean {alpha} → {learned['final_score']:.1f}; fixed {alpha} → "
              f"{summary['final_score']:.1f}", flush=True)


if __name__ == "__main__":
    main()
