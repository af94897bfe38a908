"""Behaviour policies for the MuJoCo suite: SAC (stable-baselines3) trained by us, with checkpoints.

    qdffdt-bench mujoco behavior train --env hopper          # = python -m qdffdt_mujoco.behavior ...
    qdffdt-bench mujoco behavior export-replay --env hopper --upto 300000

Every ``--every`` steps the run saves the SB3 model and replay buffer (``last.zip``,
``replay.npz``: for resuming, not for committing), evaluates the deterministic policy for 10
episodes, writes the actor alone as ``policy_<steps>.pt`` (small: these are the files to commit)
and appends ``{steps, score, normalized}`` to ``manifest.json``. Re-running the same command
resumes from the last checkpoint (runs before 2026-12-12 09:30 checkpointed one step early, so each
of their resumes lost one transition). torch runs on 1 thread (SAC's small MLPs are ~6x faster so here).

Nothing read here is unpickled: SB3's own ``SAC.load`` and ``load_replay_buffer`` unpickle (cloudpickle),
so a resume builds a fresh SAC and takes from ``last.zip`` only its tensors (``weights_only``) and the
plain-JSON counters, and the buffer is an ``.npz`` of arrays read with ``allow_pickle=False``.

``export_replay`` turns the first N transitions of the SB3 buffer into ``replay_<N>.npz``, an
SB3-free file (D4RL's float32 layout) that the medium-replay dataset is built from.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from qdffdt_bench.plugin import (
    atomic_save,
    atomic_write_text,
    checkpoint_counters,
    quiet_logger,
    read_buffer,
    resume,
    save_buffer,
)

ENVS = {"halfcheetah": "HalfCheetah-v5", "hopper": "Hopper-v5", "walker2d": "Walker2d-v5"}
REF = {"halfcheetah": (-280.178953, 12135.0), "hopper": (-20.272305, 3234.3), "walker2d": (1.629008, 4592.3)}


def evaluate_policy(predict, env_id: str, episodes: int, seed: int) -> float:
    """The mean return of ``episodes`` episodes, reset seeds ``seed``, ``seed`` + 1, ..."""
    return float(np.mean(episode_returns(predict, env_id, episodes, seed)))


def episode_returns(predict, env_id: str, episodes: int, seed: int) -> list[float]:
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
    return rets


def train(env: str, steps: int, out: Path, every: int = 25_000, seed: int = 0, progress=None) -> None:
    """Train (or resume) SAC on ``env`` up to ``steps`` environment steps, checkpointing into ``out``."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    env_id = ENVS[env]
    manifest_path = out / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {
        "env": env_id, "algorithm": "SAC (stable-baselines3, default hyperparameters)", "seed": seed,
        "command": f"qdffdt-bench mujoco behavior train --env {env} --steps {steps} --out {out}",
        "d4rl_ref": REF[env], "checkpoints": [],
        "note": "locally trained stand-ins for D4RL's behaviour policies, not D4RL's"}
    train_env = gym.make(env_id)
    model = SAC("MlpPolicy", train_env, seed=seed, device="cpu", verbose=0)
    quiet_logger(model)  # SB3's default logger makes a directory in /tmp on every learn
    if (out / "last.zip").exists():
        resume(model, out)
        print(f"resuming at {model.num_timesteps} steps")

    bar = progress.add_task(f"SAC {env_id}", total=steps, completed=model.num_timesteps, info="") if progress else None

    class Checkpoint(BaseCallback):
        def _on_step(self) -> bool:
            if bar is not None and self.model.num_timesteps % 100 == 0:
                progress.update(bar, completed=self.model.num_timesteps)
            return True

        def _on_rollout_end(self) -> None:
            # After the step's transition is stored (SAC collects one step per rollout), so a
            # resumed run's buffer has no gap; _on_step runs before the store.
            n = self.model.num_timesteps
            if n % every == 0:
                actor = self.model.policy.actor
                score = evaluate_policy(lambda o: self.model.predict(o, deterministic=True)[0], env_id, 10, 10_000)
                lo, hi = REF[env]
                # Atomic per file, so a run killed while saving (300 MB of buffer) resumes from the
                # previous checkpoint, never a torn one.
                atomic_save(out / "replay.npz", lambda f: save_buffer(self.model.replay_buffer, f))
                atomic_save(out / "last.zip", self.model.save)
                atomic_save(out / f"policy_{n}.pt", lambda f: torch.save(actor.state_dict(), f))
                manifest["checkpoints"].append({"steps": n, "score": score,
                                                "normalized": 100 * (score - lo) / (hi - lo),
                                                "time": time.strftime("%Y-%m-%dT%H:%M:%S")})
                atomic_write_text(manifest_path, json.dumps(manifest, indent=2) + "\n")
                msg = f"{env} {n} steps: return {score:.1f} ({manifest['checkpoints'][-1]['normalized']:.1f})"
                if bar is not None:
                    progress.update(bar, info=msg)
                else:
                    print(msg, flush=True)

    remaining = steps - model.num_timesteps
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=Checkpoint(), reset_num_timesteps=False)


def export_replay(out: Path, upto: int) -> Path:
    """Write the first ``upto`` transitions of ``out/replay.npz`` (SB3's buffer) to ``out/replay_<upto>.npz``.

    Arrays (D4RL's float32 layout, one row per transition): observations, actions, rewards,
    terminals (true termination), timeouts (episode cut without termination); plus
    ``final_observations``, the next observation of every episode-ending row in order. An
    episode ends where SB3 recorded ``done`` *or* where the next row does not continue it (a
    resumed run starts from a fresh reset; the interrupted episode counts as cut). The file is
    named after the checkpoint it ends at; asking for more rows than the buffer holds is an
    error, unless the run was saved at exactly ``upto`` steps (then the whole buffer is meant).
    """

    buf = read_buffer(out / "replay.npz")
    held = len(buf["observations"])
    saved_at = checkpoint_counters(out / "last.zip")["num_timesteps"]
    path = out / f"replay_{upto}.npz"  # named after the checkpoint it ends at
    if upto > held and saved_at == upto:
        # The run stopped at this very checkpoint, so all it stored is "up to" it. Runs checkpointed
        # by the code before 2026-12-12 09:30 stored N - 1 - (their resumes) rows by step N.
        upto = held
    elif upto > held:
        raise ValueError(f"{out / 'replay.npz'}: holds {held} transitions, fewer than --upto {upto}")
    obs, nxt = buf["observations"][:upto, 0], buf["next_observations"][:upto, 0]
    done = buf["dones"][:upto, 0] > 0
    timeout = buf["timeouts"][:upto, 0] > 0
    cut = np.zeros(upto, bool)
    cut[:-1] = np.any(nxt[:-1] != obs[1:], axis=1) & ~done[:-1]
    cut[-1] = not done[-1]  # the prefix ends mid-episode
    ends = done | cut
    atomic_save(path, lambda tmp: np.savez_compressed(
        tmp, observations=obs.astype(np.float32), actions=buf["actions"][:upto, 0].astype(np.float32),
        rewards=buf["rewards"][:upto, 0].astype(np.float32), terminals=done & ~timeout,
        timeouts=(done & timeout) | cut, final_observations=nxt[ends].astype(np.float32)))
    return path


def load_replay(path: Path) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, bool]]:
    """Episodes of an exported buffer as (observations (T+1, d), actions, rewards, terminated)."""
    z = read_buffer(path)  # every array read once (an NpzFile decompresses on each access), never unpickled
    ends = np.flatnonzero(z["terminals"] | z["timeouts"])
    episodes, start = [], 0
    for i, end in enumerate(ends):
        obs = np.concatenate([z["observations"][start:end + 1], z["final_observations"][i:i + 1]])
        episodes.append((obs, z["actions"][start:end + 1], z["rewards"][start:end + 1], bool(z["terminals"][end])))
        start = end + 1
    return episodes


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
