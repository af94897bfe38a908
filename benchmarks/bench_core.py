"""Core speed benchmark at the paper's sizes. Prints numbers; it is never a test.

    python benchmarks/bench_core.py [--threads 2] [--steps 10] [--rounds 3]

Sizes (defaults): K = 20, batch 256, embed 256, 3 layers, 1 head, state 17-d, action 6-d (Gym),
critics 4 × 256. Variants are timed in interleaved blocks inside one process so background load
hits each equally; every number is a median over blocks. Reported:

1. ms per full training step for qdffdt, qrc-transformer and dt (fp32 and bf16 autocast), and
   the qdffdt/dt ratio measured in the same run;
2. the 1-step target's target-policy work: one causal pass of the shifted window vs K prefix passes;
3. inference ms per environment step at m RTG candidates (E parallel envs in one forward);
4. bf16 vs fp32 on one batch: max |Δaction| and the policy-gradient cosine;
5. a full step's achieved GFLOP/s against the matmul rate at the model's own shapes, fp32 and bf16;
6. with ``--compile``: the qdffdt step with its networks wrapped by ``torch.compile`` against eager, fp32 and bf16.
The peer comparison (d3rlpy's DT, its own venv) is benchmarks/bench_peer.py.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from qdffdt_bench.algo.learner import Learner
from qdffdt_bench.data.trajectories import Batch
from qdffdt_bench.nn.encoders import VectorEncoder
from qdffdt_bench.specs import resolve_spec
from qdffdt_bench.specs.variants import variant_structure
from qdffdt_bench.util.precision import bf16_native

SPEC = Path(__file__).resolve().parents[1] / "plugins" / "qdffdt_toy" / "toy.toml"  # benchmarks run from a checkout


def spec_for(variant: str, K: int, batch: int, embed: int, precision: str, bellman: str = "nstep",
             eval_precision: str = "fp32", eval_compile: bool = False, hidden: int = 256):
    structure, forced = variant_structure(variant)
    over = {
        "model": {"context_len": K, "embed_dim": embed, "n_layers": 3, "n_heads": 1, "mlp_hidden": hidden,
                  "mlp_layers": 3, "critic_hidden": hidden, "critic_layers": 4, "max_timestep": 1000},
        "train": {"batch_size": batch, "precision": precision, "bellman": bellman},
        "eval": {"precision": eval_precision, "compile": eval_compile},
    }
    return resolve_spec(SPEC, "stitch", structure, "paper", over, {k: v for k, v in forced.items() if k != "model"})


def batch_for(K: int, B: int, S: int, A: int, seed: int = 0) -> Batch:
    g = np.random.default_rng(seed)
    return Batch(
        obs=g.normal(size=(B, K + 1, S)).astype(np.float32),
        act=g.uniform(-1, 1, size=(B, K + 1, A)).astype(np.float32),
        rew=g.normal(size=(B, K + 1)).astype(np.float32),
        rtg=g.normal(size=(B, K + 1)).astype(np.float32),
        timestep=g.integers(0, 1000, size=(B, K + 1)),
        term=np.zeros((B, K + 1), np.float32),
        step_mask=np.ones((B, K + 1), np.float32),
    )


def timed(fn, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return 1000 * (time.perf_counter() - t) / n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--K", type=int, default=20)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--embed", type=int, default=256)
    ap.add_argument("--state", type=int, default=17)
    ap.add_argument("--action", type=int, default=6)
    ap.add_argument("--steps", type=int, default=8, help="training steps per timed block")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved blocks per variant")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--compile", action="store_true", help="6. also time torch.compile'd networks (minutes to compile)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    print(f"torch {torch.__version__}, {a.threads} threads, device {a.device}; K={a.K} batch={a.batch} "
          f"embed={a.embed} state={a.state} action={a.action}")
    batch = batch_for(a.K, a.batch, a.state, a.action)
    # bf16 rows only where the device computes bf16 natively (an AVX2-only CPU runs it hundreds of times slower)
    native = bf16_native(a.device)
    precs = ("fp32", "bf16") if native else ("fp32",)
    if not native:
        print(f"bf16: not native on {a.device} (no AVX-512 / AMX); every bf16 row is skipped (—)")

    def cell(d: dict, key, fmt: str = ".0f", unit: str = "") -> str:
        return format(d[key], fmt) + unit if key in d else "—"

    # 1. training steps ------------------------------------------------------------------------------
    configs = [(v, p) for p in precs for v in ("qdffdt", "qrc-transformer", "dt")]
    learners = {}
    for v, p in configs:
        torch.manual_seed(0)
        learners[(v, p)] = Learner(spec_for(v, a.K, a.batch, a.embed, p), (a.state,), a.action, False,
                                  VectorEncoder, a.device)
        learners[(v, p)].update(batch)  # warm-up
    times: dict[tuple, list[float]] = {c: [] for c in configs}
    for _ in range(a.rounds):
        for c in configs:
            times[c].append(timed(lambda c=c: learners[c].update(batch), a.steps))
    med = {c: statistics.median(t) for c, t in times.items()}
    print("\n1. ms per full training step (median of interleaved blocks)")
    print("| variant | fp32 | bf16 autocast | bf16 speed-up |\n|---|---|---|---|")
    speedup = {v: med[(v, "fp32")] / med[(v, "bf16")] for v in ("qdffdt", "qrc-transformer", "dt") if native}
    for v in ("qdffdt", "qrc-transformer", "dt"):
        print(f"| {v} | {med[(v, 'fp32')]:.0f} | {cell(med, (v, 'bf16'))} | {cell(speedup, v, '.2f', 'x')} |")
    ratio = {p: med[("qdffdt", p)] / med[("dt", p)] for p in precs}
    print(f"qdffdt / dt step-time ratio: fp32 {ratio['fp32']:.2f}, bf16 {cell(ratio, 'bf16', '.2f')}  "
          "(target: <= 1.00)")

    # 2. one pass vs K prefix passes ------------------------------------------------------------------
    ln = learners[("qdffdt", "fp32")]
    b = batch.to(ln.device)
    alpha = ln.alpha_hat(b.obs)
    nxt = slice(1, a.K + 1)

    @torch.no_grad()
    def one_pass():
        ln.policy_target(b.obs[:, nxt], b.rtg[:, nxt], b.timestep[:, nxt], alpha[:, nxt])

    @torch.no_grad()
    def prefix_passes():
        for m in range(1, a.K + 1):
            sl = slice(1, m + 1)
            ln.policy_target(b.obs[:, sl], b.rtg[:, sl], b.timestep[:, sl], alpha[:, sl])

    t1 = statistics.median(timed(one_pass, 3) for _ in range(a.rounds))
    tk = statistics.median(timed(prefix_passes, 1) for _ in range(a.rounds))
    print(f"\n2. 1-step target actions: one causal pass {t1:.0f} ms vs {a.K} prefix passes {tk:.0f} ms "
          f"({tk / t1:.1f}x)")

    # 3. inference ---------------------------------------------------------------------------------------
    print("\n3. inference ms per env-step (E parallel envs × m candidates in one forward, + min-Q scoring), fp32 and "
          "eval.precision = bf16")
    print("| E envs | m | fp32 ms per env-step | bf16 ms per env-step | bf16 speed-up |\n|---|---|---|---|---|")
    ev = "bf16" if native else "fp32"  # the fastest native inference precision: eval.compile goes on top of it
    ln16 = Learner(spec_for("qdffdt", a.K, a.batch, a.embed, "fp32", eval_precision=ev), (a.state,), a.action,
                  False, VectorEncoder, a.device)
    ln16.load_state_dict(learners[("qdffdt", "fp32")].state_dict())
    for E in (1, 10):
        for m in (1, 10, 50):
            obs = torch.randn(E, a.K, a.state)
            rtg, ts = torch.randn(E, m, a.K), torch.randint(0, 1000, (E, a.K))
            acts, length = torch.zeros(E, a.K, a.action), torch.full((E,), a.K)
            ms = {}
            for name, lrn in (("fp32", ln), ("bf16", ln16))[:len(precs)]:
                def infer(lrn=lrn, obs=obs, rtg=rtg, ts=ts, acts=acts, length=length):
                    lrn.act(obs, rtg, ts, acts, length)

                infer()
                ms[name] = statistics.median(timed(infer, 5) for _ in range(a.rounds)) / E
            target = "  (target ≤ 15 ms)" if (E, m) == (10, 50) else ""
            up = {"x": ms["fp32"] / ms["bf16"]} if native else {}
            print(f"| {E} | {m} | {ms['fp32']:.2f} | {cell(ms, 'bf16', '.2f')} | {cell(up, 'x', '.2f', 'x')} |{target}")
    # eval.compile on top of bf16 (fp32 where bf16 is not native), at the target's shape only (each shape
    # compiles anew, ~15 s)
    lnc = Learner(spec_for("qdffdt", a.K, a.batch, a.embed, "fp32", eval_precision=ev, eval_compile=True),
                 (a.state,), a.action, False, VectorEncoder, a.device)
    lnc.load_state_dict(learners[("qdffdt", "fp32")].state_dict())
    E, m = 10, 50
    obs, rtg = torch.randn(E, a.K, a.state), torch.randn(E, m, a.K)
    ts, acts, length = torch.randint(0, 1000, (E, a.K)), torch.zeros(E, a.K, a.action), torch.full((E,), a.K)
    t = time.perf_counter()
    lnc.act(obs, rtg, ts, acts, length)
    t_compile = time.perf_counter() - t
    ms = {"eager": [], "compiled": []}
    for _ in range(a.rounds):
        for name, lrn in (("eager", ln16), ("compiled", lnc)):
            ms[name].append(timed(lambda lrn=lrn: lrn.act(obs, rtg, ts, acts, length), 5) / E)
    b16, bc = statistics.median(ms["eager"]), statistics.median(ms["compiled"])
    print(f"E = 10, m = 50 with eval.compile (compiled in {t_compile:.0f} s): {ev} {b16:.2f} ms per env-step, "
          f"{ev} + compile {bc:.2f} ({b16 / bc:.2f}x; target ≤ 15 ms)")
    # the policy forward alone, reading one position (what act does) against the full forward then indexing
    E, m = 10, 50
    obs, rtg = torch.randn(E * m, a.K, a.state), torch.randn(E * m, a.K)
    ts, al, pos = torch.randint(0, 1000, (E * m, a.K)), torch.rand(E * m, a.K), torch.full((E * m,), a.K - 1)
    ln.policy.eval()
    with torch.no_grad():
        t_full = statistics.median(timed(lambda: ln.policy(obs, rtg, ts, al)[torch.arange(E * m), pos], 3)
                                   for _ in range(a.rounds))
        t_read = statistics.median(timed(lambda: ln.policy(obs, rtg, ts, al, read=pos), 3) for _ in range(a.rounds))
    print(f"policy forward at E = {E}, m = {m}: full {t_full:.1f} ms, reading the last position {t_read:.1f} ms "
          f"(ratio {t_read / t_full:.2f})")

    # 4. bf16 numerics -----------------------------------------------------------------------------------
    outs, grads = [], []
    for ln_ in (learners[("qdffdt", p)] for p in precs if native):  # nothing to compare without bf16
        ln_.load_state_dict(learners[("qdffdt", "fp32")].state_dict())
        ln_.policy.eval()
        ln_.policy.zero_grad()
        with ln_.autocast():
            out = ln_.policy(b.obs[:, :-1], b.rtg[:, :-1], b.timestep[:, :-1], alpha[:, :-1]).float()
        ((out - b.act[:, :-1]) ** 2).mean().backward()
        outs.append(out.detach())
        grads.append(torch.cat([p.grad.flatten() for p in ln_.policy.parameters() if p.grad is not None]))
        ln_.policy.train()
    if native:
        cos = torch.nn.functional.cosine_similarity(grads[0], grads[1], dim=0).item()
        print(f"\n4. bf16 vs fp32 (same weights, one batch): max |Δaction| {(outs[0] - outs[1]).abs().max():.4f}, "
              f"BC-gradient cosine {cos:.5f}")
    else:
        print("\n4. bf16 vs fp32: skipped (bf16 not native)")

    # 5. achieved GFLOP/s against the matmul rate at the model's own shapes ---------------------------------
    from torch.utils.flop_counter import FlopCounterMode

    print("\n5. a full qdffdt step's achieved GFLOP/s (FLOPs counted by torch's FlopCounterMode) against a "
          f"[{a.batch * 2 * a.K}, {a.embed}] x [{a.embed}, {4 * a.embed}] matmul (the feed-forward's) in the same run")
    print("| precision | GFLOP per step | ms per step | achieved GFLOP/s | matmul GFLOP/s | fraction | target |\n"
          "|---|---|---|---|---|---|---|")
    for p, target in (("fp32", "≥ 0.65"), ("bf16", "≥ 0.30"))[:len(precs)]:  # issue 33 item 3; issue 18
        lrn = learners[("qdffdt", p)]
        fc = FlopCounterMode(display=False)
        with fc:
            lrn.update(batch)
        flops = fc.get_total_flops()
        dtype = torch.float32 if p == "fp32" else torch.bfloat16
        x, w = torch.randn(a.batch * 2 * a.K, a.embed, dtype=dtype), torch.randn(a.embed, 4 * a.embed, dtype=dtype)
        # the limit is the matmul's best rate: its median moved by a quarter between runs here (239-305 GFLOP/s
        # fp32), which the fraction would inherit
        mm_ms = min(timed(lambda x=x, w=w: x @ w, 5) for _ in range(max(5, a.rounds)))
        mm_rate = 2 * x.shape[0] * a.embed * 4 * a.embed / mm_ms / 1e6
        rate = flops / med[("qdffdt", p)] / 1e6
        print(f"| {p} | {flops / 1e9:.0f} | {med[('qdffdt', p)]:.0f} | {rate:.0f} | {mm_rate:.0f} | "
              f"{rate / mm_rate:.2f} | {target} |")

    # 6. torch.compile ---------------------------------------------------------------------------------------
    if a.compile:
        print("\n6. torch.compile (default mode) of the policy, target policy and critics against eager, qdffdt step")
        print("| precision | eager ms | compiled ms | compiled / eager | compile s |\n|---|---|---|---|---|")
        for p in precs:
            torch.manual_seed(0)
            lrn = Learner(spec_for("qdffdt", a.K, a.batch, a.embed, p), (a.state,), a.action, False, VectorEncoder,
                         a.device)
            for name in ("policy", "policy_target", "critic", "critic_target"):
                setattr(lrn, name, torch.compile(getattr(lrn, name)))
            t = time.perf_counter()
            for _ in range(3):  # the first calls compile (training and eval-mode graphs, then steady shapes)
                lrn.update(batch)
            t_compile = time.perf_counter() - t
            eager = learners[("qdffdt", p)]
            te, tc = [], []
            for _ in range(a.rounds):
                te.append(timed(lambda e=eager: e.update(batch), a.steps))
                tc.append(timed(lambda c=lrn: c.update(batch), a.steps))
            e_ms, c_ms = statistics.median(te), statistics.median(tc)
            print(f"| {p} | {e_ms:.0f} | {c_ms:.0f} | {c_ms / e_ms:.2f} | {t_compile:.0f} |", flush=True)


if __name__ == "__main__":
    main()
