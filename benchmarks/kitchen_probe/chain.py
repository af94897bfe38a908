"""Chain the four scripted subtasks in one FrankaKitchen-v1 episode (probe)."""

import sys

import numpy as np
from kctl import EEController, make_env
from tasks import PLANS

ORDER = ["microwave", "kettle", "bottom burner", "light switch"]


def run_chain(env, seed, noise=0.0, T=280, verbose=False):
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(2000 + seed)
    c = EEController(env)
    c.reset()
    R0 = c.R_des.copy()
    ti = 0
    phases = PLANS[ORDER[0]](c)
    pi = 0
    c._k = 0
    t = 0
    done_at = {}
    while t < T:
        if pi >= len(phases):
            ti += 1
            if ti >= len(ORDER):
                break
            c.R_des = R0.copy()
            phases = PLANS[ORDER[ti]](c)
            pi = 0
            c._k = 0
        ph = phases[pi]
        tgt = ph.target()
        R = ph.R() if callable(ph.R) else ph.R
        a = c.action(tgt, ph.grip, R)
        if noise > 0:
            a = np.clip(a + rng.normal(0, noise, 9), -1, 1)
        obs, r, term, trunc, info = env.step(a)
        t += 1
        c._k += 1
        for k in info["step_task_completions"]:
            done_at.setdefault(k, t)
        reached = ph.done() if ph.done else np.linalg.norm(tgt - c.ee) < ph.tol
        if reached or c._k >= ph.max_steps:
            if verbose:
                print(f"  {ORDER[ti]}:{ph.name} end t={t} reached={reached} err={np.linalg.norm(tgt - c.ee):.3f}")
            pi += 1
            c._k = 0
        if term or trunc:
            break
    return done_at, t


if __name__ == "__main__":
    n = int(sys.argv[1])
    noise = float(sys.argv[2]) if len(sys.argv) > 2 else 0.0
    T = int(sys.argv[3]) if len(sys.argv) > 3 else 280
    env = make_env(T=T)
    tot = []
    for s in range(n):
        d, t = run_chain(env, s, noise, T=T, verbose=(n == 1))
        tot.append(len(d))
        print(f"seed {s}: completed {d} steps={t}")
    print(f"CHAIN noise {noise}: mean tasks {np.mean(tot):.2f}/4, all4 {sum(x == 4 for x in tot)}/{n}")
