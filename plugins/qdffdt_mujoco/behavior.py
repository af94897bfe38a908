"""Behaviour policies for the MuJoCo suite: SAC (stable-baselines3) trained by us, with checkpoints.

    python -m qdffdt_mujoco.behavior --env hopper --steps 1000000 --out behavior/mujoco/hopper

Every ``--every`` steps the run saves the SB3 model and replay buffer (``last.zip``,
``replay.pkl``: for resuming, not for committing), evaluates the deterministic policy for 10
episodes, writes the actor alone as ``policy_<steps>.pt`` (small: these are the files to commit)
and appends ``{steps, score, normalized}`` to ``manifest.json``. Re-running the same command
resumes from the last checkpoint. torch runs on 1 thread (SAC's small MLPs are ~6x faster so here).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

ENVS = {"halfcheetah": "HalfCheetah-v5", "hopper": "Hopper-v5", "walker2d": "Walker2d-v5"}
REF = {"halfcheetah": (-280.178953, 12135.0), "hopper": (-20.272305, 3234.3), "walker2d": (1.629008, 4592.3)}


def evaluate_policy(predict, env_id: str, episodes: int, seed: int) -> float:
    env = gym.make(env_id)
    rets = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        done, total = False, 0.0
        while not done:
            obs, r, term, trunc, _ = env.step(predict(obs))
            total += r
            done = term or trunc
        rets.append(total)
    env.close()
    return float(np.mean(rets))


def train(env: str, steps: int, out: Path, every: int, seed: int) -> None:
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    env_id = ENVS[env]
    manifest_path = out / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {
        "env": env_id, "algorithm": "SAC (stable-baselines3, default hyperparameters)", "seed": seed,
        "command": f"python -m qdffdt_mujoco.behavior --env {env} --steps {steps} --out {out}",
        "d4rl_ref": REF[env], "checkpoints": [],
        "note": "locally trained stand-ins for D4RL's behaviour policies, not D4RL's"}
    train_env = gym.make(env_id)
    if (out / "last.zip").exists():
        model = SAC.load(out / "last.zip", env=train_env, device="cpu")
        model.load_replay_buffer(out / "replay.pkl")
        print(f"resuming at {model.num_timesteps} steps")
    else:
        model = SAC("MlpPolicy", train_env, seed=seed, device="cpu", verbose=0)

    class Checkpoint(BaseCallback):
        def _on_step(self) -> bool:
            n = self.model.num_timesteps
            if n % every == 0:
                actor = self.model.policy.actor
                score = evaluate_policy(lambda o: self.model.predict(o, deterministic=True)[0], env_id, 10, 10_000)
                lo, hi = REF[env]
                torch.save(actor.state_dict(), out / f"policy_{n}.pt")
                self.model.save(out / "last.zip")
                self.model.save_replay_buffer(out / "replay.pkl")
                manifest["checkpoints"].append({"steps": n, "score": score,
                                                "normalized": 100 * (score - lo) / (hi - lo),
                                                "time": time.strftime("%Y-%m-%dT%H:%M:%S")})
                manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
                print(f"{env} {n} steps: return {score:.1f} ({manifest['checkpoints'][-1]['normalized']:.1f})",
                      flush=True)
            return True

    remaining = steps - model.num_timesteps
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=Checkpoint(), reset_num_timesteps=False)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", choices=sorted(ENVS), required=True)
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--every", type=int, default=25_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    train(a.env, a.steps, a.out, a.every, a.seed)


if __name__ == "__main__":
    main()
