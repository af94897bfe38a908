"""Training-step time against the library users would otherwise pick: d3rlpy's DecisionTransformer.

    python benchmarks/bench_peer.py --peer-python /tmp/d3rlpy-venv/bin/python [--threads 2] [--rounds 5]
        [--sizes paper|small]

d3rlpy 2.8.1 pins gymnasium 1.0.0, so it lives in its own venv (``nox -s bench`` makes one):

    python3 -m venv /tmp/d3rlpy-venv && /tmp/d3rlpy-venv/bin/pip install torch==2.13.0 d3rlpy==2.8.1

Worker processes — ours (this venv) and d3rlpy (the peer's venv) — each build their model once at
the same sizes and then time blocks of update steps on a fixed batch when told to; the driver alternates
them, block by block, so background load hits all alike, and prints medians and the ratios. ``--sizes``:

    paper  K = 20, batch 256, embed 256 (MLP and critic widths 256), 3 layers, 1 head, state 17, action 6:
           the paper's MuJoCo sizes (issue 33's target: the QDFFDT fp32 step ≤ 0.60 × d3rlpy's DT step)
    small  K = 20, batch 64, embed 64 (widths 64), 3 layers: the MuJoCo ``cpu`` preset's sizes, where a step is
           bound by per-op overhead rather than FLOPs (issue 33, item 2: both ratios reported, no target)

d3rlpy's state encoder is a single ``embed``-unit layer, so its token width is ``embed``. d3rlpy's DT is BC
only (one transformer, no critics); ours is timed as our ``dt`` (the same algorithm) and as the full QDFFDT
step (policy + twin critics + target policy), in fp32 and, where the CPU has native bf16, with bf16 autocast.
Prints numbers; it is never a test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

SIZES = {
    "paper": {"K": 20, "batch": 256, "embed": 256, "hidden": 256, "state": 17, "action": 6},
    "small": {"K": 20, "batch": 64, "embed": 64, "hidden": 64, "state": 17, "action": 6},
}


# ------------------------------------------------------------------------------------------- workers
def _ours(s: dict, variant: str, precision: str):
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import torch
    from bench_core import batch_for, spec_for

    from qdffdt_bench.algo.learner import Learner
    from qdffdt_bench.nn.encoders import VectorEncoder

    torch.manual_seed(0)
    spec = spec_for(variant, s["K"], s["batch"], s["embed"], precision, hidden=s["hidden"])
    ln = Learner(spec, (s["state"],), s["action"], False, VectorEncoder, "cpu")
    batch = batch_for(s["K"], s["batch"], s["state"], s["action"])
    return lambda: ln.update(batch)


def _d3rlpy(s: dict):
    import d3rlpy
    import numpy as np
    from d3rlpy.dataset import TrajectoryMiniBatch

    dt = d3rlpy.algos.DecisionTransformerConfig(
        batch_size=s["batch"], context_size=s["K"], num_heads=1, num_layers=3, max_timestep=1000,
        encoder_factory=d3rlpy.models.VectorEncoderFactory(hidden_units=[s["embed"]]),
    ).create(device="cpu:0")
    dt.create_impl((s["state"],), s["action"])
    g, B, K = np.random.default_rng(0), s["batch"], s["K"]
    f32 = np.float32
    batch = TrajectoryMiniBatch(
        observations=g.normal(size=(B, K, s["state"])).astype(f32),
        actions=g.uniform(-1, 1, (B, K, s["action"])).astype(f32),
        rewards=g.normal(size=(B, K, 1)).astype(f32), returns_to_go=g.normal(size=(B, K, 1)).astype(f32),
        terminals=np.zeros((B, K, 1), f32), timesteps=g.integers(0, 1000, (B, K)).astype(f32),
        masks=np.ones((B, K), f32), length=K)
    return lambda: dt.update(batch)


def worker(kind: str, threads: int, sizes: str) -> None:
    """Build, warm up, then answer ``{"steps": n}`` lines with ``{"ms": per-step}``. ``kind``: ``d3rlpy`` or
    ``ours:<variant>:<precision>``."""
    import torch

    torch.set_num_threads(threads)
    s = SIZES[sizes]
    step = _d3rlpy(s) if kind == "d3rlpy" else _ours(s, *kind.split(":")[1:])
    for _ in range(2):
        step()
    print(json.dumps({"ready": kind, "torch": torch.__version__}), flush=True)
    for line in sys.stdin:
        n = json.loads(line)["steps"]
        t = time.perf_counter()
        for _ in range(n):
            step()
        print(json.dumps({"ms": 1000 * (time.perf_counter() - t) / n}), flush=True)


# -------------------------------------------------------------------------------------------- driver
def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--peer-python", default="/tmp/d3rlpy-venv/bin/python")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=3, help="update steps per timed block")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved blocks per model")
    ap.add_argument("--sizes", choices=sorted(SIZES), default="paper")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        return worker(a.worker, a.threads, a.sizes)
    if not Path(a.peer_python).exists():
        sys.exit(f"--peer-python {a.peer_python}: no such interpreter; make the venv as this file's docstring says")
    me = str(Path(__file__).resolve())
    kinds = {"d3rlpy DT (fp32)": (a.peer_python, "d3rlpy"), "our dt fp32": (sys.executable, "ours:dt:fp32"),
             "QDFFDT fp32": (sys.executable, "ours:qdffdt:fp32"), "QDFFDT bf16": (sys.executable, "ours:qdffdt:bf16")}
    from qdffdt_bench.util.precision import bf16_native

    if not bf16_native("cpu"):  # an AVX2-only CPU runs bf16 hundreds of times slower: no row to compare
        del kinds["QDFFDT bf16"]
        print("bf16: not native on this CPU (no AVX-512 / AMX); the bf16 row is skipped")
    procs = {}
    for name, (py, kind) in kinds.items():
        p = subprocess.Popen([py, me, "--worker", kind, "--threads", str(a.threads), "--sizes", a.sizes],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        info = json.loads(p.stdout.readline())
        procs[name] = p
        print(f"{name}: ready (torch {info['torch']})", flush=True)
    times: dict[str, list[float]] = {n: [] for n in procs}
    try:
        for r in range(a.rounds):
            for name, p in procs.items():  # one process runs at a time: they never compete for the cores
                p.stdin.write(json.dumps({"steps": a.steps}) + "\n")
                p.stdin.flush()
                times[name].append(json.loads(p.stdout.readline())["ms"])
            done = ", ".join(f"{n} {t[-1]:.0f} ms" for n, t in times.items())
            print(f"round {r + 1}/{a.rounds}: {done}", flush=True)
    finally:
        for p in procs.values():
            p.stdin.close()
            p.wait()
    from qdffdt_bench.util.precision import cpu_name

    med = {n: statistics.median(t) for n, t in times.items()}
    peer = med["d3rlpy DT (fp32)"]
    s = SIZES[a.sizes]
    print(f"\n--sizes {a.sizes}: K={s['K']} batch={s['batch']} embed={s['embed']} widths {s['hidden']}, 3 layers, "
          f"1 head, {a.threads} threads, {cpu_name()}; median ms per update step over {a.rounds} interleaved blocks "
          f"of {a.steps}")
    print("| model | ms per step | ratio to d3rlpy DT | target |\n|---|---|---|---|")
    paper = a.sizes == "paper"
    for name, target in (("d3rlpy DT (fp32)", ""), ("our dt fp32", "— (same algorithm)"),
                         ("QDFFDT fp32", "≤ 0.60" if paper else "— (reported)"),
                         ("QDFFDT bf16", "≤ 0.20" if paper else "—")):
        if name not in med:
            print(f"| {name} | — | — | {target} (not native here) |")
            continue
        print(f"| {name} | {med[name]:.0f} | {med[name] / peer:.2f} | {target} |")


if __name__ == "__main__":
    main()
