"""The toy suite: env, dataset (written and read as a real Minari dataset), Table 1 protocol."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from qdffdt_bench.plugin import BenchError, DatasetError, Suite, Trajectory, write_minari

from .env import DOWN, NEXT, UP, StitchToyEnv, q_star

ENV_ID = "qdffdt_toy/StitchToy-v0"


class ToyOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    reward_cd: float
    """Reward of C→D."""
    reward_de: float
    """Reward of D→E."""
    reward_dk: float
    """Reward of D→K."""
    copies: int = Field(gt=0)
    """Copies of each of the two dataset trajectories (A-B-C-D-K and A-I-J-D-E)."""
    observation: Literal["onehot", "image"]
    """One-hot state vectors, or 4×84×84 frames for the CNN encoder."""
    labels: Literal["uniform", "fixed"] = "uniform"
    """The recorded action on the either-way arrows (B→C, C→D, I→J, J→D): drawn uniformly, or fixed as
    :data:`FIXED_LABELS` (the arrows into D as the paper's DP example names them, C→D = down ("↘");
    J→D = up, B→C = up, I→J = down by the branch each lies on: our reading of Fig. 2)."""


FIXED_LABELS = {"B": UP, "C": DOWN, "I": DOWN, "J": UP}


def _register_env() -> None:
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point="qdffdt_toy.env:StitchToyEnv", max_episode_steps=10)


def dataset_trajectories(opts: ToyOptions, rng: np.random.Generator) -> list[Trajectory]:
    """``copies`` × A-B-C-D-K (return cd + dk) and × A-I-J-D-E (return de). Where either action
    leads to the same state (B, C, I, J) the recorded action is drawn uniformly (``labels = "uniform"``)
    or is :data:`FIXED_LABELS`' (``"fixed"``)."""
    env = StitchToyEnv(opts.reward_cd, opts.reward_de, opts.reward_dk, opts.observation)
    trajs = []
    for path in ["ABCDK", "AIJDE"] * opts.copies:
        acts, rews = [], []
        obs = [env.reset()[0]]
        for s, nxt in zip(path[:-1], path[1:], strict=True):
            choices = [a for a in (UP, DOWN) if NEXT[(s, a)] == nxt]
            a = FIXED_LABELS[s] if opts.labels == "fixed" and len(choices) == 2 else int(rng.choice(choices))
            o, r, *_ = env.step(a)
            obs.append(o)
            acts.append(a)
            rews.append(r)
        trajs.append(Trajectory(np.stack(obs), np.array(acts, dtype=np.int64), np.array(rews, np.float32), True))
    return trajs


class ToySuite(Suite):
    name = "toy"
    spec_path = Path(__file__).with_name("toy.toml")  # the plugin's package data
    options_model = ToyOptions
    in_table2 = False  # the toy's runs are the paper's Table 1

    def __init__(self) -> None:
        _register_env()

    def paper_dataset_name(self, task: str) -> str:
        """The task itself (stitch): the ablation layouts name the toy's runs so."""
        return task

    def make_env(self, spec, render_mode=None) -> gym.Env:
        o = self.options(spec)
        return StitchToyEnv(o.reward_cd, o.reward_de, o.reward_dk, o.observation, render_mode=render_mode)

    def postprocess(self, spec, dataset):
        """Refuse a stored toy dataset made with other options than the spec's (rewards, labels, copies,
        observation): the dataset id alone does not say, and a silent mismatch would train on other data. The
        core does this for every stand-in with a collector record (``Suite.dataset_options``); this covers toy
        datasets collected before records were kept, from the options the toy wrote into their provenance."""
        prov = dataset.info.metadata.get("provenance", {})
        if "rewards" not in prov or dataset.info.metadata.get("collector") is not None:
            return dataset  # not ours (e.g. a user's HDF5), or checked by the core from its record
        o = self.options(spec)
        wanted = {"rewards": [o.reward_cd, o.reward_de, o.reward_dk], "labels": o.labels, "copies": o.copies,
                  "observation": o.observation}
        stored = {**prov, "labels": prov.get("labels", "uniform")}  # datasets before labels existed: uniform
        for key, value in wanted.items():
            if key in stored and stored[key] != value:
                raise DatasetError(
                    f"{spec.data.dataset_id}: collected with {key} = {stored[key]}, the spec asks {value}; give the "
                    f"task its own data.dataset_id or regenerate it: qdffdt-bench collect --suite toy --task "
                    f"{spec.task} --force")
        return dataset

    def exact_q(self, spec):
        """Q* by dynamic programming (:func:`q_star`, γ = train.gamma) read from one-hot observations: the
        paper's QT rows of Table 1 "directly assign action values" this way."""
        o = self.options(spec)
        if o.observation != "onehot" or spec.data.obs_normalizer != "identity":
            raise BenchError(f"{self.spec_path}: tasks.{spec.task}: train.q_source = 'exact' reads states from "
                             "one-hot observations (options.observation = 'onehot', data.obs_normalizer = 'identity')")
        table = torch.as_tensor(q_star(o.reward_cd, o.reward_de, o.reward_dk, spec.train.gamma), dtype=torch.float32)

        def q(obs: torch.Tensor) -> torch.Tensor:
            return obs.float() @ table.to(obs.device)

        return q

    def episode_successes(self, spec, dataset) -> np.ndarray:
        """A-B-C-D-E, read from the actions: up at A (to B) and up at D (to E), in a 4-step episode."""
        return np.array([len(t) == 4 and t.actions[0] == UP and t.actions[3] == UP for t in dataset.trajectories])

    def collect(self, spec, steps: int, seed: int, progress=None) -> None:
        """The two trajectories of Fig. 2, ``options.copies`` each (``steps`` is unused: the toy's
        size is set by its copies)."""
        o = self.options(spec)
        trajs = dataset_trajectories(o, np.random.default_rng(seed))
        env = gym.make(ENV_ID, reward_cd=o.reward_cd, reward_de=o.reward_de, reward_dk=o.reward_dk,
                       observation=o.observation)
        write_minari(
            spec.data.dataset_id, trajs, env, algorithm_name="fixed trajectories ABCDK + AIJDE",
            description="Stitching toy of QDFFDT §2: only A-B-C-D-K and A-I-J-D-E; A-B-C-D-E is never in the data.",
            provenance={"stand_in": True, "generator": "qdffdt_toy.suite:dataset_trajectories",
                        "behavior_policy": "the two fixed trajectories of Fig. 2", "seed": seed,
                        "copies": o.copies, "rewards": [o.reward_cd, o.reward_de, o.reward_dk], "labels": o.labels,
                        "observation": o.observation},
            seed=seed, eval_env=env,
        )
