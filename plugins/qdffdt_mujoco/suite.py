"""MuJoCo locomotion (HalfCheetah / Hopper / Walker2d-v5) with locally generated D4RL-style data.

Behaviour policies are SAC actors we trained (``behavior.py``, run by ``qdffdt-bench mujoco behavior
train``, see ``commands.py``) and committed in this package under ``behavior/mujoco/<env>/`` with a manifest
of their checkpoint scores:
- ``medium``: the committed checkpoint whose normalised score is closest to
  ``options.medium_normalized`` (one third of D4RL's expert reference);
- ``expert``: the best committed checkpoint;
- ``medium-expert``: medium data followed by expert data, as in D4RL;
- ``medium-replay``: SAC's replay buffer up to the medium checkpoint (``replay_<steps>.npz``,
  exported by ``qdffdt-bench mujoco behavior export-replay``), as in D4RL: not rollouts at all.
medium/expert data are rollouts of the *stochastic* actor (as Minari's generation scripts used
SB3's ``predict``), full episodes with resets, written as Minari datasets marked as stand-ins.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from qdffdt_bench.plugin import (
    DatasetError,
    Suite,
    Trajectory,
    env_name,
    paper_abbreviation,
    record_episodes,
    write_minari,
)

from .behavior import ENVS, load_replay
from .policy import SACActor


class MujocoOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    env: Literal["halfcheetah", "hopper", "walker2d"]
    quality: Literal["medium", "expert", "medium-expert", "medium-replay"]
    policy_dir: str
    """Directory (relative to this plugin's package, which ships them as package data) of the committed
    actors and their manifests, one sub-directory per env."""
    medium_normalized: float = Field(gt=0)
    """Target normalised score of the "medium" checkpoint (D4RL: about a third of expert)."""


class MujocoSuite(Suite):
    name = "mujoco"
    spec_path = Path(__file__).with_name("mujoco.toml")  # the plugin's package data
    options_model = MujocoOptions
    dataset_options = ("env", "quality", "policy_dir")  # medium_normalized is a reference score
    paper_domain = "Gym"

    def paper_dataset_name(self, task: str) -> str:
        """D4RL's dataset without the suite, shortened as the paper's Table 2 has it (hopper-medium-replay →
        hopper-m-r)."""
        return paper_abbreviation(task)

    def declared_fields(self, spec, declared: dict) -> list[tuple]:
        """The env's name (Hopper, Walker2d, ...): the version may differ (D4RL's v2 data on v5 is the usual
        practice; the observation layout is checked against the env's spaces anyway)."""
        return [("env_spec.id", env_name(declared["env_spec"]["id"]), env_name(ENVS[self.options(spec).env]))]

    def make_env(self, spec, render_mode=None) -> gym.Env:
        return gym.make(ENVS[self.options(spec).env], render_mode=render_mode)

    @classmethod
    def actors_dir(cls, o: MujocoOptions) -> Path:
        """``<policy_dir>/<env>`` inside this plugin's package (:meth:`Suite.asset`): the actors of ``o.env``
        (a directory not there yet is reported by the caller, with how to train one)."""
        return cls.asset(o.policy_dir) / o.env

    def checkpoints(self, spec) -> tuple[dict, list[dict]]:
        """The manifest and its checkpoints whose policy file is committed."""
        o = self.options(spec)
        d = self.actors_dir(o)
        if not (d / "manifest.json").exists():
            raise DatasetError(
                f"no behaviour policy for {o.env}: {d / 'manifest.json'} is missing; train one with "
                f"`qdffdt-bench mujoco behavior train --env {o.env}`")
        manifest = json.loads((d / "manifest.json").read_text())
        have = [c for c in manifest["checkpoints"] if (d / f"policy_{c['steps']}.pt").exists()]
        if not have:
            raise DatasetError(f"{d}: manifest.json lists no committed policy_<steps>.pt file")
        return manifest, have

    def pick(self, spec, which: str) -> dict:
        _, have = self.checkpoints(spec)
        if which == "expert":
            return max(have, key=lambda c: c["normalized"])
        target = self.options(spec).medium_normalized
        return min(have, key=lambda c: abs(c["normalized"] - target))

    def rollouts(self, spec, which: str, steps: int, seed: int, progress=None) -> tuple[list[Trajectory], dict]:
        o = self.options(spec)
        ck = self.pick(spec, which)
        actor = SACActor.load(self.actors_dir(o) / f"policy_{ck['steps']}.pt")
        rng = np.random.default_rng(seed)
        trajs = record_episodes(self.make_env(spec), lambda obs, _: actor.act(obs, deterministic=False, rng=rng),
                                steps, seed, obs_dtype=np.float32, act_dtype=np.float32, progress=progress,
                                label=f"collect mujoco/{spec.task} ({which})")
        return trajs, {"checkpoint_steps": ck["steps"], "checkpoint_normalized": ck["normalized"]}

    def replay(self, spec, steps: int) -> tuple[list[Trajectory], dict]:
        """The first ``steps`` transitions (at most) of SAC's buffer up to the medium checkpoint."""
        o = self.options(spec)
        ck = self.pick(spec, "medium")
        path = self.actors_dir(o) / f"replay_{ck['steps']}.npz"
        if not path.exists():
            raise DatasetError(
                f"no replay buffer for {o.env}-medium-replay: {path} is missing; export it from a training run with "
                f"`qdffdt-bench mujoco behavior export-replay --env {o.env} --upto {ck['steps']}`")
        trajs, n = [], 0
        for obs, act, rew, term in load_replay(path):
            if n >= steps:
                break
            k = min(len(act), steps - n)  # a shorter --steps keeps the buffer's first transitions
            trajs.append(Trajectory(obs[:k + 1], act[:k], rew[:k], term and k == len(act)))
            n += k
        return trajs, {"checkpoint_steps": ck["steps"], "checkpoint_normalized": ck["normalized"],
                       "replay_file": f"{o.policy_dir}/{o.env}/{path.name}", "transitions": n}

    def collect(self, spec, steps: int, seed: int, progress=None) -> None:
        o = self.options(spec)
        trajs, used = [], {}
        if o.quality == "medium-replay":
            trajs, used["medium-replay"] = self.replay(spec, steps)
        parts = {"medium-expert": ["medium", "expert"], "medium-replay": []}.get(o.quality, [o.quality])
        for i, which in enumerate(parts):
            t, info = self.rollouts(spec, which, steps, seed + 1_000_000 * i, progress)
            trajs += t
            used[which] = info
        manifest, _ = self.checkpoints(spec)
        what = "our SAC run's replay buffer" if o.quality == "medium-replay" else "rollouts of our SAC actors"
        write_minari(
            spec.data.dataset_id, trajs, self.make_env(spec), eval_env=self.make_env(spec),
            algorithm_name=manifest["algorithm"],
            description=f"qdffdt-bench local stand-in for D4RL {o.env}-{o.quality}: {what}",
            provenance={"stand_in": True, "stand_in_for": f"{o.env}-{o.quality}-v2", "behavior_policy": used,
                        "policy_manifest": f"{o.policy_dir}/{o.env}/manifest.json", "seed": seed,
                        "steps": steps, "transitions": sum(len(t) for t in trajs), "episodes": len(trajs)},
            ref_min_score=spec.eval.ref_min, ref_max_score=spec.eval.ref_max, seed=seed,
        )
