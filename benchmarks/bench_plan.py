"""How close ``run``'s printed estimate comes to the job it describes (qdffdt_bench/run/plan.py; target: within 2×).

    python benchmarks/bench_plan.py [--job toy:stitch:qdffdt:smoke ...] [--rounds 3]

Each round runs each job for real through the CLI, in a fresh temporary store and run root (so the dataset is
collected every time, as on a fresh machine), and compares the estimate the plan printed with the job's wall time
less the probe the plan ran to make that estimate (the probe's seconds are printed beside the estimate).
Prints one line per round and the median ratio estimate / job per job, with the CPU, its core count and the load
beside them. It is never a test: tests/e2e/test_plan.py checks the plan's order and units, not its accuracy,
which depends on the machine's load (a timed assertion would fail under a busy CI).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from qdffdt_bench.util.precision import cpu_name

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ["toy:stitch:qdffdt:smoke", "toy:stitch:dt:smoke"]
UNITS = {"s": 1.0, "min": 60.0, "h": 3600.0, "days": 86400.0}


def seconds(text: str) -> float:
    """plan.duration's text back to seconds: "45 s", "7 min", "2 h 10 min", "5.0 days"."""
    return sum(float(n) * UNITS[u] for n, u in re.findall(r"([\d.]+) (s|min|h|days)", text))


def one(job: str) -> tuple[float, float, float]:
    """(estimate s, job s, probe s) of one real run of ``job`` (suite:task:variant:preset)."""
    suite, task, variant, preset = job.split(":")
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, MINARI_DATASETS_PATH=str(Path(tmp) / "store"))
        cmd = [sys.executable, "-m", "qdffdt_bench.cli", "run", "--suite", suite, "--task", task,
               "--variant", variant, "--preset", preset, "--out", str(Path(tmp) / "runs")]
        t0 = time.perf_counter()
        out = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, check=True).stdout
        wall = time.perf_counter() - t0
    estimate = seconds(re.search(r"^estimate: about (.+?) on this", out, re.M).group(1))
    probe = float(re.search(r"from a ([\d.]+) s probe", out).group(1))
    return estimate, wall - probe, probe


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--job", nargs="+", default=DEFAULT, help="suite:task:variant:preset")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    print(f"{cpu_name()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at the start")
    for job in args.job:
        ratios = []
        for r in range(args.rounds):
            estimate, took, probe = one(job)
            ratios.append(estimate / took)
            print(f"  {job} round {r}: estimate {estimate:.0f} s, job {took:.1f} s (probe {probe:.1f} s), "
                  f"ratio {estimate / took:.2f}, load {os.getloadavg()[0]:.1f}")
        med = statistics.median(ratios)
        print(f"{job}: estimate / job, median of {args.rounds}: {med:.2f} "
              f"({'within' if 0.5 <= med <= 2 else 'outside'} the 2× target)")


if __name__ == "__main__":
    main()
