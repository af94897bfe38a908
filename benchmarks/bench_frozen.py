"""Frozen work done once (issue 33, item 1): the policy-stage step (sample a batch + ``QDFFDT.update``) with
α̂ read from the sampler's table of the frozen alpha network's outputs, against the step that runs the alpha
network on the batch's B × (K + 1) observations (the path before the table). Same learner, same data,
interleaved blocks in one process; 1 thread by default, as the small presets run (``train.threads = 1``).

    python benchmarks/bench_frozen.py [suite:task:preset ...] [--block-s 1.5] [--rounds 9] [--threads 1]

Data: random trajectories of the suite's observation and action spaces (step time does not depend on the
values), 20k steps; Atari's are single 84×84 frames stacked by the sampler, as its datasets are. α̂ is
learned in every row, Atari's too (its tasks fix α̂ per game, Table 7, and have no table as specced). Prints
the CPU, ms per step of each path (median over blocks), after / before, and the table's one-off cost (the pass
over the dataset that α̂'s histogram made before the table, now made once for both).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from qdffdt_bench.util.precision import cpu_name

DEFAULT = ["toy:stitch:smoke", "maze2d:umaze:cpu", "atari:breakout:smoke"]


def synthetic_flat(spec, obs_space, act_space, n_steps: int, rng: np.random.Generator):
    """FlatData over random trajectories of 50-400 steps in the spaces' shapes (frames when the spec stacks)."""
    from gymnasium import spaces as gspaces

    from qdffdt_bench.contract.registry import default_registry
    from qdffdt_bench.data.trajectories import Dataset, DatasetInfo, FlatData, Trajectory

    S = spec.data.frame_stack
    shape = obs_space.shape[1:] if S > 1 else obs_space.shape
    discrete = isinstance(act_space, gspaces.Discrete)
    trajs, total = [], 0
    while total < n_steps:
        T = int(rng.integers(50, 400))
        if obs_space.dtype == np.uint8:
            obs = rng.integers(0, 256, (T + 1, *shape), dtype=np.uint8)
        else:
            obs = rng.normal(size=(T + 1, *shape)).astype(np.float32)
        act = rng.integers(0, act_space.n, T) if discrete else \
            rng.uniform(-1, 1, (T, *act_space.shape)).astype(np.float32)
        trajs.append(Trajectory(obs, act, rng.normal(size=T).astype(np.float32), bool(rng.random() < 0.5)))
        total += T
    ds = Dataset(trajs, discrete, int(act_space.n) if discrete else int(np.prod(act_space.shape)),
                 DatasetInfo("bench", "test", True))
    norm = default_registry().normalizers.get(spec.data.obs_normalizer)()
    return FlatData(ds, norm, spec.data.rtg_scale, spec.data.reward_scale, S, fit_normalizer=True), ds


def block(ln, sampler, table, batch_size: int, steps: int, rng: np.random.Generator) -> tuple[float, float]:
    """(CPU, wall) ms per policy-stage step over ``steps`` steps, α̂ read from ``table`` (None: the network per
    batch). CPU time is the process's: on a shared machine it moves less with other processes than wall time."""
    sampler.flat.alpha = table
    c, t = time.process_time(), time.perf_counter()
    for _ in range(steps):
        ln.update(sampler.sample(batch_size, rng))
    return 1000 * (time.process_time() - c) / steps, 1000 * (time.perf_counter() - t) / steps


def alpha_ms(ln, sampler, table, batch_size: int, rng: np.random.Generator) -> tuple[float, float]:
    """What the table replaces, alone, per step: ms of α̂ by the network on a batch's observations (from the
    batch's tensor, as ``update`` has it) against its gather from the table into a tensor (best of 5 × 20)."""
    sampler.flat.alpha = table
    b = sampler.sample(batch_size, rng)
    obs, idx = b.to(ln.device).obs, rng.integers(0, len(table), b.step_mask.shape)

    def best(fn) -> float:
        runs = []
        for _ in range(5):
            c = time.process_time()
            for _ in range(20):
                fn()
            runs.append(1000 * (time.process_time() - c) / 20)
        return min(runs)

    return best(lambda: ln.alpha_hat(obs)), best(lambda: torch.tensor(table[idx]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("tasks", nargs="*", default=DEFAULT, help="suite:task:preset")
    ap.add_argument("--block-s", type=float, default=1.5, help="seconds per timed block (3-50 steps)")
    ap.add_argument("--rounds", type=int, default=9, help="interleaved blocks per path")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--data-steps", type=int, default=20000)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    from qdffdt_bench.algo.learner import Learner
    from qdffdt_bench.contract.registry import default_registry
    from qdffdt_bench.data.trajectories import WindowSampler

    registry = default_registry()
    print(f"{cpu_name()}; torch {torch.__version__}, {a.threads} thread(s); {a.rounds} rounds of two interleaved "
          f"blocks (~{a.block_s} s of policy-stage steps each: sample + update), before = α̂ by the network per batch, "
          "after = α̂ from the table; ms are the process's CPU time per step (median of blocks), after / before the "
          "median of each round's ratio")
    print("| suite/task preset | obs | K | batch | embed | steps per block | before ms | after ms | after / before "
          "(CPU) | after / before (wall) | α̂ alone: network → table ms | table once (s) | target |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in a.tasks:
        suite_name, task, preset = name.split(":")
        suite = registry.suite(suite_name)
        # a learned α̂ everywhere: Atari's tasks fix it (Table 7's fused_alpha), so as specced they have no table
        # and nothing changes there; this times what an α̂ study on Atari would run
        spec = suite.spec(task, "qdffdt", preset, {"fused_alpha": {"alpha": "learned", "alpha_fixed": None}})
        obs_space, act_space = suite.env_spaces(spec)
        rng = np.random.default_rng(0)
        flat, ds = synthetic_flat(spec, obs_space, act_space, a.data_steps, rng)
        torch.manual_seed(0)
        ln = Learner(spec, flat.obs_shape, ds.action_dim, ds.discrete, registry.encoders.get(spec.model.encoder))
        torch.nn.init.normal_(ln.alphanet.net[-1].weight)  # an α̂ that varies (its cost does not depend on it)
        t = time.perf_counter()
        table = ln.dataset_alpha_hat(flat)
        t_table = time.perf_counter() - t
        sampler = WindowSampler(flat, spec.model.context_len, spec.train.window_start)
        B = spec.train.batch_size
        warm = max(block(ln, sampler, table if cached else None, B, 2, rng)[1] for cached in (False, True))
        steps = int(np.clip(round(1000 * a.block_s / warm), 3, 50))
        cpu: dict[bool, list[float]] = {False: [], True: []}
        wall: dict[bool, list[float]] = {False: [], True: []}
        for r in range(a.rounds):
            for cached in ((False, True) if r % 2 == 0 else (True, False)):  # ABBA: drift hits both alike
                c, w = block(ln, sampler, table if cached else None, B, steps, rng)
                cpu[cached].append(c)
                wall[cached].append(w)
        ratio = statistics.median(x / y for x, y in zip(cpu[True], cpu[False], strict=True))
        ratio_wall = statistics.median(x / y for x, y in zip(wall[True], wall[False], strict=True))
        net_ms, table_ms = alpha_ms(ln, sampler, table, B, rng)
        print(f"| {suite_name}/{task} {preset} | {'×'.join(map(str, flat.obs_shape))} | {spec.model.context_len} | {B} "
              f"| {spec.model.embed_dim} | {steps} | {statistics.median(cpu[False]):.1f} | "
              f"{statistics.median(cpu[True]):.1f} | {ratio:.3f} | {ratio_wall:.3f} | {net_ms:.2f} → {table_ms:.2f} | "
              f"{t_table:.2f} | < 1, updates bit-identical (tests/e2e/test_trainer.py) |", flush=True)


if __name__ == "__main__":
    main()
