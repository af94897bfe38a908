"""The Kitchen demonstrator's success rates (issue 15): each subtask alone from ``env.reset()``, each subtask
inside the 4-subtask sequences the datasets draw from (i.e. from the states the previous subtasks leave; 400-step
episodes, so the horizon does not cut the last one short),
and the target chain within D4RL's 280 steps. N(0, σ²) action noise as the data's.

    OMP_NUM_THREADS=1 python benchmarks/kitchen_demonstrator.py [--alone 10] [--repeats 2] [--chains 20]

Prints tables and writes benchmarks/results/kitchen_demonstrator.json."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from qdffdt_kitchen.control import SUBTASKS
from qdffdt_kitchen.suite import KitchenSuite, completion_steps, sequences

TARGETS = ["microwave", "kettle", "bottom burner", "light switch"]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--alone", type=int, default=10, help="episodes per subtask from env.reset()")
    p.add_argument("--repeats", type=int, default=2, help="runs of each of the 35 four-subtask sequences")
    p.add_argument("--chains", type=int, default=20, help="episodes of the target chain (280 steps)")
    p.add_argument("--noise", type=float, default=0.1)
    args = p.parse_args()
    suite, rng, out = KitchenSuite(), np.random.default_rng(0), {"noise": args.noise}
    t0, steps = time.perf_counter(), 0

    alone = {}
    for task in SUBTASKS:
        env, hits = suite.raw_env([task], 200), []
        for ep in range(args.alone):
            _, acts, done = suite.demonstrate(env, [task], args.noise, rng, 200, seed=ep)
            steps += len(acts)
            hits.append(len(acts) if done else None)
        env.close()
        ok = [h for h in hits if h is not None]
        alone[task] = {"success": len(ok), "episodes": args.alone, "steps_mean": float(np.mean(ok)) if ok else None}
    out["alone"] = alone

    # 400 steps, so that what is measured is the controller, not the 280-step horizon (the last subtask of
    # a sequence often starts after step 200)
    env = suite.raw_env(SUBTASKS, 400, terminate=False)
    in_seq = {s: [0, 0] for s in SUBTASKS}
    seqs = sequences("partial", TARGETS)
    for seq in seqs:
        for r in range(args.repeats):
            buf, acts, _ = suite.demonstrate(env, seq, args.noise, rng, 400, seed=1000 + r)
            steps += len(acts)
            done = completion_steps(np.stack([b["observation"] for b in buf]), seq)
            for s in seq:
                in_seq[s][0] += s in done
                in_seq[s][1] += 1
    out["in_sequences"] = {s: {"success": c, "attempts": n} for s, (c, n) in in_seq.items()}
    out["sequences"] = len(seqs)

    chain = []
    for ep in range(args.chains):
        buf, acts, _ = suite.demonstrate(env, TARGETS, args.noise, rng, 280, seed=2000 + ep)
        steps += len(acts)
        chain.append(completion_steps(np.stack([b["observation"] for b in buf]), TARGETS))
    env.close()
    n_done = [len(c) for c in chain]
    out["target_chain"] = {"episodes": args.chains, "all_four": sum(n == 4 for n in n_done),
                           "score_mean": float(100 * np.mean(n_done) / 4),
                           "last_completion_mean": float(np.mean([max(c.values()) for c in chain if len(c) == 4]
                                                                 or [np.nan]))}
    wall = time.perf_counter() - t0
    out["env_steps"], out["wall_s"] = steps, wall

    print(f"noise {args.noise}; {steps} env steps in {wall:.0f} s ({steps / wall:.0f} steps/s, demonstrator included)")
    print("| subtask | alone from reset | steps to success | inside the sequences (400 steps) |")
    print("|---|---|---|---|")
    for s in SUBTASKS:
        a, q = alone[s], out["in_sequences"][s]
        steps = "—" if a["steps_mean"] is None else f"{a['steps_mean']:.0f}"
        print(f"| {s} | {a['success']}/{a['episodes']} | {steps} | {q['success']}/{q['attempts']} "
              f"({100 * q['success'] / q['attempts']:.0f} %) |")
    c = out["target_chain"]
    print(f"target chain in 280 steps: all four in {c['all_four']}/{c['episodes']}, score {c['score_mean']:.1f}, "
          f"last target at step {c['last_completion_mean']:.0f} on average")
    path = Path(__file__).parent / "results" / "kitchen_demonstrator.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
