"""Training the goal-reaching ant (``WaypointAntEnv``) with stable-baselines3, and measuring it.

    qdffdt-bench antmaze behavior train --algo ppo        # resumes from the last checkpoint on re-run

Every ``--every`` steps the run saves what it needs to resume (``last.zip`` plus the replay buffer
for SAC or the observation normaliser's statistics for PPO, as arrays: a resume unpickles nothing; not for
committing), measures the deterministic
controller with ``waypoint_eval``, exports the actor alone as ``actor_<steps>.pt`` (an ``AntActor``,
loadable without SB3: the files to commit) and appends the measurement to ``manifest.json``.
torch runs on 1 thread (small MLPs; two 1-thread jobs can share this 2-core box).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from qdffdt_bench.plugin import (
    BenchError,
    atomic_save,
    atomic_write_text,
    quiet_logger,
    restore_vecnormalize,
    resume,
    save_buffer,
    save_vecnormalize,
)

from .ant import AntActor, WaypointAntEnv, features

ALGOS = ("ppo", "sac")


def waypoint_eval(act, episodes: int = 10, seed: int = 10_000, legs: int = 5, dist: float = 4.0,
                  leg_steps: int = 200, noise: float = 0.0) -> dict[str, float]:
    """The controller on open ground: ``legs`` waypoints in a row, each ``dist`` m from where the ant
    stands in a random direction, ``leg_steps`` steps (10 s) each. Returns the fraction of waypoints
    reached (within 0.5 m), the mean speed over reached legs (dist / time, m/s) and the fraction of
    episodes that ended with the ant flipped (Ant-v4's unhealthy height). ``noise``: N(0, σ²) added to
    every action, as the data collector adds it."""
    env = WaypointAntEnv(max_steps=legs * leg_steps)
    reached, times, flipped = 0, [], 0
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        rng = np.random.default_rng(seed + ep)
        noise_rng = np.random.default_rng(seed + ep + 1_000_000)
        done = False
        for _ in range(legs):
            xy = env.ant.data.qpos[:2].copy()
            angle = rng.uniform(-np.pi, np.pi)
            goal = xy + dist * np.array([np.cos(angle), np.sin(angle)])
            for t in range(leg_steps):
                q, v = env.ant.data.qpos, env.ant.data.qvel
                a = act(features(q[:2], q[2:], v, goal))
                if noise:
                    a = np.clip(a + noise * noise_rng.normal(size=a.shape), -1.0, 1.0)
                _, _, term, _, _ = env.ant.step(a)
                if term:
                    flipped += 1
                    done = True
                    break
                if np.linalg.norm(env.ant.data.qpos[:2] - goal) <= 0.5:
                    reached += 1
                    times.append((t + 1) * env.ant.dt)
                    break
            if done:
                break
    env.close()
    return {"waypoint_rate": reached / (episodes * legs),
            "speed": float(dist / np.mean(times)) if times else 0.0,
            "flip_rate": flipped / episodes}


def export_actor(model, algo: str, vecnorm=None) -> AntActor:
    """The deterministic part of an SB3 PPO/SAC policy as an ``AntActor`` (same numbers, no SB3)."""
    p = model.policy
    if algo == "sac":
        lin = [m for m in p.actor.latent_pi if isinstance(m, torch.nn.Linear)] + [p.actor.mu]
        actor = AntActor([lin[0].in_features] + [m.out_features for m in lin], "relu", squash=True)
    else:
        lin = [m for m in p.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)] + [p.action_net]
        act_name = "tanh" if isinstance(p.mlp_extractor.policy_net[1], torch.nn.Tanh) else "relu"
        actor = AntActor([lin[0].in_features] + [m.out_features for m in lin], act_name, squash=False)
    ours = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for dst, src in zip(ours, lin, strict=True):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
        if vecnorm is not None:
            actor.obs_mean.copy_(torch.as_tensor(vecnorm.obs_rms.mean, dtype=torch.float32))
            actor.obs_var.copy_(torch.as_tensor(vecnorm.obs_rms.var, dtype=torch.float32))
    return actor.eval()


def train(algo: str, steps: int, out: Path, every: int, seed: int = 0, device: str = "cpu", progress=None,
          n_envs: int = 16, action_noise: float = 0.0) -> None:
    """Train (or resume) the waypoint controller with PPO or SAC up to ``steps`` env steps, into ``out``.
    ``action_noise``: train under N(0, σ²) action noise (a resumed run may change it; the manifest's
    checkpoints record the value each was trained under)."""
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {
        "task": "WaypointAntEnv (Ant-v4 on open ground, reward = velocity towards the waypoint)",
        "algorithm": f"{algo.upper()} (stable-baselines3)", "seed": seed, "checkpoints": [],
        "command": f"qdffdt-bench antmaze behavior train --algo {algo} --steps {steps} --out {out}",
        "eval": "waypoint_eval: 10 episodes × 5 waypoints 4 m apart in random directions, 200 steps each; "
                "noise_0.2: the same with N(0, 0.2²) action noise",
        "note": "a locally trained stand-in for D4RL's goal-reaching ant, not D4RL's"}
    # A resume builds the model afresh with these settings and takes from the checkpoint only data (tensors,
    # counters, the buffer or the normaliser's statistics), never unpickling it (qdffdt_bench.data.sb3_state).
    vecnorm = None
    if algo == "ppo":
        venv = DummyVecEnv([lambda: WaypointAntEnv(action_noise=action_noise) for _ in range(n_envs)])
        vecnorm = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0)
        model = PPO("MlpPolicy", vecnorm, seed=seed, device=device, verbose=0, n_steps=256, batch_size=512,
                    n_epochs=10, learning_rate=3e-4, gamma=0.99, gae_lambda=0.95,
                    policy_kwargs={"net_arch": {"pi": [256, 256], "vf": [256, 256]}, "log_std_init": -0.5})
    else:
        model = SAC("MlpPolicy", WaypointAntEnv(action_noise=action_noise), seed=seed, device=device, verbose=0,
                    learning_starts=5000)
    if (out / "last.zip").exists():
        need = out / "vecnormalize.npz"
        if vecnorm is not None and not need.exists():  # a checkpoint of the versions that saved pickles: never read
            raise BenchError(f"{out}: last.zip has no {need.name} beside it (a checkpoint that saved pickles is not "
                             "resumed: they are never unpickled); start again in a new --out")
        resume(model, out)  # refuses a SAC checkpoint without replay.npz the same way
        if vecnorm is not None:
            restore_vecnormalize(vecnorm, need)
    quiet_logger(model)  # SB3's default logger makes a directory in /tmp on every learn
    if model.num_timesteps:
        print(f"resuming at {model.num_timesteps} steps", flush=True)
    manifest.setdefault("sessions", []).append({
        "from_steps": model.num_timesteps, "to_steps": steps, "action_noise": action_noise,
        "command": f"qdffdt-bench antmaze behavior train --algo {algo} --steps {steps} --action-noise {action_noise}",
        "time": time.strftime("%Y-%m-%dT%H:%M:%S")})
    bar = progress.add_task(f"{algo.upper()} waypoint ant", total=steps, completed=model.num_timesteps,
                            info="") if progress else None
    started, start_steps = time.time(), model.num_timesteps
    next_ckpt = (model.num_timesteps // every + 1) * every

    def checkpoint() -> None:
        n = model.num_timesteps
        actor = export_actor(model, algo, vecnorm)
        m = waypoint_eval(lambda f: actor.act(f))
        noisy = waypoint_eval(lambda f: actor.act(f), noise=0.2)
        if algo == "sac":
            atomic_save(out / "replay.npz", lambda f: save_buffer(model.replay_buffer, f))
        else:
            atomic_save(out / "vecnormalize.npz", lambda f: save_vecnormalize(vecnorm, f))
        atomic_save(out / "last.zip", model.save)
        atomic_save(out / f"actor_{n}.pt", lambda f: actor.save(f, steps=n, algo=algo))
        manifest["checkpoints"].append({"steps": n, **m, "noise_0.2": noisy, "trained_with_noise": action_noise,
                                        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                        "steps_per_s": (n - start_steps) / max(time.time() - started, 1e-9)})
        atomic_write_text(manifest_path, json.dumps(manifest, indent=2) + "\n")
        msg = (f"{algo} {n} steps: waypoints {100 * m['waypoint_rate']:.0f}%, {m['speed']:.2f} m/s, "
               f"flipped {100 * m['flip_rate']:.0f}%; under N(0, 0.2²) noise {100 * noisy['waypoint_rate']:.0f}%, "
               f"flipped {100 * noisy['flip_rate']:.0f}%")
        if bar is not None:
            progress.update(bar, info=msg)
        print(msg, flush=True)

    class Checkpoint(BaseCallback):
        def _on_step(self) -> bool:
            if bar is not None and self.model.num_timesteps % 500 < self.model.n_envs:
                progress.update(bar, completed=self.model.num_timesteps)
            return True

        def _on_rollout_end(self) -> None:
            nonlocal next_ckpt
            if self.model.num_timesteps >= next_ckpt:
                checkpoint()
                next_ckpt += every

    remaining = steps - model.num_timesteps
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=Checkpoint(), reset_num_timesteps=False)
