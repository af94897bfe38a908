"""Subtask A then subtask B in one FrankaKitchen-v1 episode: does B work from the state A leaves? (probe)"""

import sys

import numpy as np
from kctl import EEController, make_env
from tasks import PLANS

FIRST = ["microwave", "kettle", "light switch"]
SECOND = ["top burner", "slide cabinet", "hinge cabinet"]


def run_pair(env, a, b, seed, noise=0.0, T=280, verbose=False):
    env.reset(seed=seed)
    rng = np.random.default_rng(3000 + seed)
    c = EEController(env)
    c.reset()
    R0 = c.R_des.copy()
    order = [a, b]
    ti, pi, t = 0, 0, 0
    phases = PLANS[a](c)
    c._k = 0
    done_at, b_start = {}, None
    while t < T:
        if pi >= len(phases):
            ti += 1
            if ti >= len(order):
                break
            c.R_des = R0.copy()  # as chain.py: each plan starts from the reset orientation
            phases = PLANS[order[ti]](c)
            pi, c._k, b_start = 0, 0, t
        ph = phases[pi]
        tgt = ph.target()
        R = ph.R() if callable(ph.R) else ph.R
        act = c.action(tgt, ph.grip, R)
        if noise > 0:
            act = np.clip(act + rng.normal(0, noise, 9), -1, 1)
        _, _, term, trunc, info = env.step(act)
        t += 1
        c._k += 1
        for k in info["step_task_completions"]:
            done_at.setdefault(k, t)
        reached = ph.done() if ph.done else np.linalg.norm(tgt - c.ee) < ph.tol
        if reached or c._k >= ph.max_steps:
            if verbose:
                print(f"  {order[ti]}:{ph.name} end t={t} reached={reached} err={np.linalg.norm(tgt - c.ee):.3f}")
            pi += 1
            c._k = 0
        if term or trunc:
            break
    return done_at, b_start, t


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    noise = float(sys.argv[2]) if len(sys.argv) > 2 else 0.1
    T = int(sys.argv[3]) if len(sys.argv) > 3 else 280
    for a in FIRST:
        for b in SECOND:
            env = make_env(tasks=[a, b], T=T)
            ok_a = ok_b = 0
            b_steps = []
            for s in range(n):
                d, b_start, t = run_pair(env, a, b, s, noise, T=T)
                ok_a += a in d
                if b in d:
                    ok_b += 1
                    b_steps.append(d[b] - b_start)
            ms = f"{np.mean(b_steps):.1f}" if b_steps else "-"
            print(f"{a:>12} -> {b:<13}: A {ok_a}/{n}, B {ok_b}/{n}, B steps-to-success (from B's start) {ms}")
            env.close()
