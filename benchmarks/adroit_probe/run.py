"""Run episodes and append one JSON line per episode to results.jsonl.
usage: python run.py --policy mpc --seeds 0 1 --n 128 --H 20 --std 0.3 --temp 0.1 ...
"""
import argparse, json, time, warnings
warnings.filterwarnings("ignore")
import numpy as np, gymnasium as gym, gymnasium_robotics
from mpc import PenMPC, run_episode, d4rl_score
gym.register_envs(gymnasium_robotics)
p = argparse.ArgumentParser()
p.add_argument("--policy", default="mpc")
p.add_argument("--seeds", type=int, nargs="+", default=[0])
p.add_argument("--n", type=int, default=128); p.add_argument("--H", type=int, default=20)
p.add_argument("--std", type=float, default=0.3); p.add_argument("--temp", type=float, default=0.1)
p.add_argument("--iters", type=int, default=1); p.add_argument("--method", default="mppi")
p.add_argument("--elites", type=int, default=16); p.add_argument("--smooth", type=float, default=0.0)
p.add_argument("--sigma", type=float, default=0.0); p.add_argument("--steps", type=int, default=100)
p.add_argument("--wd", type=float, default=0.0); p.add_argument("--wv", type=float, default=0.0)
p.add_argument("--tag", default=""); p.add_argument("-v", action="store_true")
a = p.parse_args()
env = gym.make("AdroitHandPen-v1", max_episode_steps=a.steps)
for s in a.seeds:
    if a.policy == "random":
        env.action_space.seed(s); mpc = None
    else:
        mpc = PenMPC(env, a.n, a.H, a.std, a.temp, a.iters, seed=s, method=a.method,
                     n_elites=a.elites, smooth=a.smooth, w_dist=a.wd, w_vel=a.wv)
    ret, sf, sa, steps, wall = run_episode(env, mpc, s, action_noise=a.sigma, max_steps=a.steps, verbose=a.v)
    rec = dict(vars(a), seed=s, ret=ret, score=d4rl_score(ret), succ_frac=sf, succ_any=sa,
               steps=steps, s_per_step=wall / steps)
    rec.pop("seeds"); rec.pop("v")
    print(json.dumps(rec), flush=True)
    with open("results.jsonl", "a") as f: f.write(json.dumps(rec) + "\n")
