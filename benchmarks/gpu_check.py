"""Issue 18's GPU check, prepared for a session that is lent a GPU (one short run of the device tool):

    python benchmarks/gpu_check.py [--device cuda] [--steps 1000] [--threads 2]

1. A paper-size QDFFDT step (K = 20, batch 256, embed 256, 3 layers; bench_core's sizes) on the device, fp32
   and bf16 autocast, against the same step on this process's CPU with ``--threads`` threads (interleaved
   blocks), and the ratio.
2. A ``--steps``-step qdffdt run on hopper-medium at the paper's model sizes through the CLI on the device
   (its dataset collected first with 100k steps: the timing does not depend on the data), end to end; part 1's
   step time gives what the paper's 100k steps would take, against the paper's 3.88 h.
3. ``--table2``: the plan's estimate on the device (``run --dry-run``: a probe of a few seconds each) of every
   Table 2 job a CPU budget cannot show (:data:`TABLE2_GPU_JOBS`: the domains whose cpu preset learns nothing
   near its data, docs/results/table2_cpu/), at the paper's preset, so a session lent a GPU knows which fits.

Prints numbers; never a test. On a machine without the device it says so and stops.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import batch_for, spec_for, timed  # noqa: E402

from qdffdt_bench.algo.learner import Learner  # noqa: E402
from qdffdt_bench.nn.encoders import VectorEncoder  # noqa: E402
from qdffdt_bench.util.precision import bf16_native  # noqa: E402


def step_ms(device: str, precision: str, rounds: int, steps: int) -> list[float]:
    torch.manual_seed(0)
    ln = Learner(spec_for("qdffdt", 20, 256, 256, precision), (17,), 6, False, VectorEncoder, device)
    batch = batch_for(20, 256, 17, 6)

    def one():
        ln.update(batch)
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    one()
    return [timed(one, steps) for _ in range(rounds)]


# Table 2's jobs that need a GPU (docs/results/table2_cpu/README.md): the cpu preset's scores stay far below the
# stand-ins' own, so the paper's preset (its sizes and 100k policy steps) is the smallest budget known to test the
# paper's numbers; each is `qdffdt-bench sweep --suites S --tasks T --variants dt,qt,qdffdt --preset paper`.
TABLE2_GPU_JOBS = [("adroit", "pen-human"), ("antmaze", "umaze"), ("kitchen", "partial"), ("maze2d", "umaze"),
                   ("mujoco", "hopper-medium-replay")]


def table2_estimates(device: str) -> None:
    cli = [sys.executable, "-m", "qdffdt_bench.cli"]
    for suite, task in TABLE2_GPU_JOBS:
        for variant in ("dt", "qt", "qdffdt"):
            res = subprocess.run(cli + ["run", "--suite", suite, "--task", task, "--variant", variant, "--preset",
                                        "paper", "--seeds", "5", "--device", device, "--dry-run"],
                                 capture_output=True, text=True)
            est = [line for line in res.stdout.splitlines() if line.startswith("estimate:")]
            print(f"{suite}/{task} {variant}: {est[0] if est else res.stderr.strip()[-200:]}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--steps", type=int, default=1000, help="policy steps of the CLI run (part 2)")
    ap.add_argument("--threads", type=int, default=2, help="CPU threads for part 1's CPU baseline")
    ap.add_argument("--out", default="runs/gpu-check")
    ap.add_argument("--skip-step", action="store_true", help="part 2 only")
    ap.add_argument("--table2", action="store_true", help="part 3 only: Table 2's GPU jobs, estimated on the device")
    a = ap.parse_args()
    if a.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"no CUDA device here (torch {torch.__version__}): nothing to check")
        return
    torch.set_num_threads(a.threads)
    if a.table2:
        print("\n3. Table 2's GPU jobs at the paper's preset, 5 seeds each: the plan's estimate on the device")
        table2_estimates(a.device)
        return
    name = torch.cuda.get_device_name() if a.device.startswith("cuda") else "cpu"
    print(f"torch {torch.__version__}, device {a.device} ({name}), CPU baseline {a.threads} threads")
    print("\n1. ms per paper-size qdffdt step (median of interleaved blocks)")
    print("| precision | CPU | device | CPU / device |\n|---|---|---|---|")
    device_ms = {}
    for p in () if a.skip_step else ("fp32", "bf16"):
        if p == "bf16" and not bf16_native(a.device):
            print(f"| bf16 | — | — (not native on {a.device}) | — |")
            continue
        on_cpu = p == "fp32" or bf16_native("cpu")  # an AVX2-only CPU runs bf16 hundreds of times slower
        cpu, dev = [], []
        for _ in range(3):  # interleaved
            cpu += step_ms("cpu", p, 1, 2) if on_cpu else []
            dev += step_ms(a.device, p, 1, 20)
        device_ms[p] = statistics.median(dev)
        c = statistics.median(cpu) if cpu else None
        print(f"| {p} | {'—' if c is None else f'{c:.0f}'} | {device_ms[p]:.1f} | "
              f"{'— (bf16 not native on the CPU)' if c is None else f'{c / device_ms[p]:.1f}x'} |", flush=True)
    for p, ms in device_ms.items():
        print(f"{p}: the paper's 100k policy steps at {ms:.1f} ms a step: {100_000 * ms / 3.6e6:.2f} h of policy "
              "updates (the paper: 3.88 h per Gym task, everything included)")

    print(f"\n2. {a.steps}-step qdffdt run on mujoco/hopper-medium (paper model sizes) on {a.device}")
    cli = [sys.executable, "-m", "qdffdt_bench.cli"]
    subprocess.run(cli + ["collect", "--suite", "mujoco", "--task", "hopper-medium", "--steps", "100000"], check=False)
    t = time.perf_counter()
    res = subprocess.run(cli + ["run", "--suite", "mujoco", "--task", "hopper-medium", "--variant", "qdffdt",
                                "--device", a.device, "--out", a.out, "--set", f"train.steps={a.steps}",
                                "--set", f"train.eval_every={a.steps}", "--set", f"train.checkpoint_every={a.steps}",
                                "--set", "value.v_steps=1000", "--set", "value.alpha_steps=1000",
                                "--set", "eval.episodes=10"], capture_output=True, text=True)
    wall = time.perf_counter() - t
    if res.returncode:
        print(f"the run failed: {res.stderr.strip().splitlines()[-1] if res.stderr.strip() else res.returncode}")
        return
    summary = json.loads(next(Path(a.out).rglob("summary.json")).read_text())
    print(f"the run: {wall:.0f} s wall clock (dataset load, 1000 V + 1000 alpha steps, {a.steps} policy steps, "
          f"evaluation of 10 episodes at the paper's E × M; train_wall_s {summary['train_wall_s']:.0f}); final score "
          f"{summary['final_score']:.1f}")

if __name__ == "__main__":
    main()
