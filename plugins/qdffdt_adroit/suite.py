"""Adroit pen: gymnasium-robotics ``AdroitHandPen-v1`` with D4RL's evaluation and stand-in datasets.

- **State / actions**: the env's 45-d observation and 24-d action, the layout of Minari's
  ``D4RL/pen/*`` datasets, which therefore load by id.
- **Evaluation** (``env.D4RLPen``): 100-step episodes that end when the pen drops (D4RL's rule),
  normalised with D4RL's pen references (random 96.262883, expert 3076.8331); the goal-achieved rate
  (D4RL/DAPG: the pen at the target orientation in more than 20 steps) beside the score.
- **human** (our stand-in for D4RL's 25 teleoperated episodes): the model-predictive demonstrator's
  episodes (``mpc``), made once by ``qdffdt-bench adroit demonstrate`` into a committed file (an
  episode costs minutes of planning) and written from it as a Minari dataset by ``collect``.
- **cloned** (D4RL v1's recipe): the behaviour-cloning policy (``bc``, trained on the demonstrations by
  ``qdffdt-bench adroit bc``, committed) rolled out with N(0, σ²) action noise, mixed 50/50 (in steps)
  with the demonstrations.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from qdffdt_bench.plugin import DatasetError, Suite, Trajectory, env_name, paper_abbreviation, read_npz, write_minari

from .env import ENV_ID, make_pen


class AdroitOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    data_mode: Literal["human", "cloned"]
    demo_file: str
    """The demonstrator's episodes (``.npz``), relative to this plugin's package (:meth:`Suite.asset`)."""
    bc_policy_file: str
    """The behaviour-cloning policy (``bc.BCPolicy``) behind ``cloned``."""
    cloned_noise: float = Field(ge=0)
    """Std of the Gaussian noise on the BC policy's actions in the cloned rollouts."""
    behavior_episodes: int = Field(gt=0)
    """Episodes for the BC policy's own score on the evaluation env."""


DEMO_ARRAYS = ("observations", "actions", "rewards", "lengths", "terminated", "info")  # what save_demos writes


def _open_demos(path: Path) -> dict[str, np.ndarray]:
    if not path.exists():
        raise DatasetError(f"no demonstrations at {path}; make them with `qdffdt-bench adroit demonstrate`")
    z = read_npz(path)  # headers checked, no pickles (qdffdt_bench.data.npy_io)
    missing = [k for k in DEMO_ARRAYS if k not in z]
    if missing:
        raise DatasetError(f"{path}: array {missing[0]!r}: missing (a demonstrations file holds "
                           f"{', '.join(DEMO_ARRAYS)})")
    return z


def load_demos(path: Path) -> list[Trajectory]:
    """Episodes stored as flat arrays + episode lengths (``observations`` hold T+1 rows per episode)."""
    z = _open_demos(path)
    # an NpzFile decompresses an array on every access: read each once
    obs, act, rew, term = z["observations"], z["actions"], z["rewards"], z["terminated"]
    out, o, a = [], 0, 0
    for i, n in enumerate(z["lengths"]):
        out.append(Trajectory(obs[o:o + n + 1], act[a:a + n], rew[a:a + n], bool(term[i])))
        o, a = o + n + 1, a + n
    return out


def demo_info(path: Path) -> dict:
    """What ``save_demos`` recorded with the episodes (the demonstrator's settings and scores)."""
    return json.loads(str(_open_demos(path)["info"]))


def save_demos(path: Path, trajs: list[Trajectory], info: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, observations=np.concatenate([t.observations for t in trajs]).astype(np.float32),
                        actions=np.concatenate([t.actions for t in trajs]).astype(np.float32),
                        rewards=np.concatenate([t.rewards for t in trajs]).astype(np.float32),
                        lengths=np.array([len(t) for t in trajs]), terminated=np.array([t.terminated for t in trajs]),
                        info=json.dumps(info))
    tmp.replace(path)


class AdroitSuite(Suite):
    name = "adroit"
    spec_path = Path(__file__).with_name("adroit.toml")  # the plugin's package data
    options_model = AdroitOptions
    # behavior_episodes scores the BC policy only
    dataset_options = ("data_mode", "demo_file", "bc_policy_file", "cloned_noise")
    paper_domain = "Adroit"

    def __init__(self) -> None:
        self._behavior: dict[tuple, dict] = {}

    def paper_dataset_name(self, task: str) -> str:
        """D4RL's dataset without the suite, as the paper's Table 2 has it (pen-human)."""
        return paper_abbreviation(task)

    def make_env(self, spec, render_mode=None) -> gym.Env:
        return make_pen(spec.eval.horizon, render_mode)

    def env_spaces(self, spec):
        return gym.spaces.Box(-np.inf, np.inf, (45,), np.float32), gym.spaces.Box(-1.0, 1.0, (24,), np.float32)

    def declared_fields(self, spec, declared: dict) -> list[tuple]:
        """The env's name (AdroitHandPen). Its ``max_episode_steps`` is not refused: Minari's pen-v2 runs 200
        steps where D4RL's (and this task's evaluation) run 100; the data score counts each episode's first
        ``eval.horizon`` steps, and provenance.json records both."""
        return [("env_spec.id", env_name(declared["env_spec"]["id"]), env_name(ENV_ID))]

    def obs_transform(self, spec):
        def transform(obs):
            obs = np.asarray(obs, dtype=np.float32)
            if obs.shape[-1] != 45:
                raise DatasetError(f"pen observations must be AdroitHandPen-v1's 45-d state, got {obs.shape[-1]}-d")
            return obs

        return transform

    def demos(self, spec) -> list[Trajectory]:
        return load_demos(self.asset(self.options(spec).demo_file))

    def rollouts(self, spec, policy, noise: float, seed: int, steps: int | None = None, episodes: int | None = None,
                 progress=None, successes: list | None = None) -> list[Trajectory]:
        """Episodes of ``policy`` with N(0, noise²) on its actions on the evaluation env (the k-th reset with
        seed ``seed + k``): ``episodes`` of them, or until ``steps`` env steps are taken (the last episode
        cut short). Each episode's D4RL verdict goes to ``successes``."""
        from qdffdt_bench.plugin import record_episodes

        rng, infos = np.random.default_rng(seed), []
        trajs = record_episodes(self.make_env(spec), lambda obs, n: policy.act(obs, noise, rng), steps, seed,
                                episodes=episodes, obs_dtype=np.float32, act_dtype=np.float32, infos=infos,
                                progress=progress, label=f"rollouts adroit/{spec.task}")
        if successes is not None:
            successes.extend(bool(i.get("success", False)) for i in infos)
        return trajs

    def policy_scores(self, spec, policy, episodes: int, seed: int = 12345) -> dict[str, dict]:
        """``policy`` on the evaluation env without noise (``bc``) and with the cloned data's (``bc_noisy``):
        normalised score mean/std and the goal-achieved rate over ``episodes`` episodes."""
        from qdffdt_bench.plugin import normalized_score

        res = {}
        for name, noise in (("bc", 0.0), ("bc_noisy", self.options(spec).cloned_noise)):
            succ: list[bool] = []
            trajs = self.rollouts(spec, policy, noise, seed, episodes=episodes, successes=succ)
            s = [normalized_score(t.rewards.sum(), spec.eval.ref_min, spec.eval.ref_max) for t in trajs]
            res[name] = {"score_mean": float(np.mean(s)), "score_std": float(np.std(s)),
                         "success_rate": float(np.mean(succ)), "episodes": len(trajs), "noise": noise, "seed": seed}
        return res

    def bc_policy(self, spec):
        from .bc import BCPolicy

        path = self.asset(self.options(spec).bc_policy_file)
        if not path.exists():
            raise DatasetError(f"no BC policy at {path}; train it with `qdffdt-bench adroit bc`")
        return BCPolicy.load(path)

    def behavior_score(self, spec) -> dict[str, float | None]:
        """The demonstrator (its recorded episodes' mean score), and the BC policy without noise and with the
        cloned data's noise on the evaluation env (``behavior_episodes`` episodes each), normalised."""
        o = self.options(spec)
        key = (o.model_dump_json(), spec.eval.horizon)
        if key not in self._behavior:
            info = demo_info(self.asset(o.demo_file))
            scores = self.policy_scores(spec, self.bc_policy(spec), o.behavior_episodes)
            # "behavior" is what the generic report shows: the demonstrator, whose episodes pen-human holds; the
            # cloned data mix two policies, so none (its data score is the report's other column)
            self._behavior[key] = {"demonstrator": info["score_mean"], "bc": scores["bc"]["score_mean"],
                                   "bc_noisy": scores["bc_noisy"]["score_mean"],
                                   "behavior": info["score_mean"] if o.data_mode == "human" else None}
        return self._behavior[key]

    def collect(self, spec, steps: int, seed: int, progress=None) -> None:
        o = self.options(spec)
        demos = self.demos(spec)
        trajs, prov = list(demos), {"demonstrations": len(demos), "demo_steps": sum(len(t) for t in demos)}
        if o.data_mode == "cloned":
            # D4RL v1: the noisy BC rollouts and the demonstrations 50/50 in steps (the demonstrations
            # repeated as often as it takes)
            rolled = self.rollouts(spec, self.bc_policy(spec), o.cloned_noise, seed, steps=steps // 2,
                                   progress=progress)
            reps = max(1, round(sum(len(t) for t in rolled) / max(prov["demo_steps"], 1)))
            trajs = [t for _ in range(reps) for t in demos] + rolled
            prov.update(bc_rollout_steps=sum(len(t) for t in rolled), demo_repeats=reps, cloned_noise=o.cloned_noise)
        env = self.make_env(spec)
        algorithm = "model-predictive demonstrator (qdffdt_adroit.mpc)"
        write_minari(
            spec.data.dataset_id, trajs, env.unwrapped,
            algorithm_name=algorithm + (" + noisy BC rollouts" if o.data_mode == "cloned" else ""),
            description=f"qdffdt-bench local stand-in for D4RL {spec.task}",
            provenance={"stand_in": True, "stand_in_for": f"{spec.task}-v1", "demo_file": o.demo_file,
                        "bc_policy_file": o.bc_policy_file, "seed": seed, "steps": steps, **prov},
            ref_min_score=spec.eval.ref_min, ref_max_score=spec.eval.ref_max, seed=seed,
        )
        env.close()
