"""What a domain plugin provides: a :class:`Suite` per benchmark suite.

A plugin's ``register(registry)`` adds a factory: ``registry.suites.add("toy", ToySuite)``.
The core asks the suite for its spec file, its evaluation env, how to flatten observations and
how to collect a dataset locally; everything else (normalisers, sampling, training, evaluation,
run directories) is the core's.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from pydantic import BaseModel

from .errors import DatasetError
from .specs import TaskSpec, load_suite_file, resolve_spec


class Suite:
    name: str = ""
    """The suite's name (the plugin's entry-point name)."""
    spec_path: Path
    """Its ``specs/<suite>.toml``."""
    options_model: type[BaseModel] | None = None
    """pydantic model validating the spec's ``[defaults.options]`` table."""
    description: str = ""

    def tasks(self) -> list[str]:
        return list(load_suite_file(self.spec_path).tasks)

    def default_tasks(self) -> list[str]:
        """What ``run`` trains without ``--task`` (the spec file's ``default_tasks``)."""
        return list(load_suite_file(self.spec_path).default_tasks)

    def spec(self, task: str, variant: str = "qdffdt", preset: str = "paper", overrides: dict | None = None,
             alpha_fixed: float | None = None) -> TaskSpec:
        """The resolved spec of ``task`` for ``variant`` under ``preset`` (what ``run`` trains)."""
        from .algo.variants import variant_structure

        structure, forced = variant_structure(variant, alpha_fixed)
        return resolve_spec(self.spec_path, task, structure, preset, overrides, forced, self.options_model)

    def make_env(self, spec: TaskSpec) -> gym.Env:
        """A fresh evaluation environment for ``spec.task`` (the core adds the time limit)."""
        raise NotImplementedError

    def obs_transform(self, spec: TaskSpec) -> Callable[[Any], np.ndarray] | None:
        """Maps an episode's stored observations to a (T+1, ...) array (e.g. a dict key)."""
        return None

    def collect(self, spec: TaskSpec, steps: int, seed: int, progress=None) -> None:
        """Generate ``spec.data.dataset_id`` locally as a Minari dataset (a stand-in)."""
        raise DatasetError(f"suite '{self.name}' has no local collector; provide the dataset")

    def behavior_envs(self) -> list[str]:
        """Environments this suite can train behaviour policies for (``behavior train --env``)."""
        return []

    def train_behavior(self, env: str, steps: int, out: Path | None, seed: int, every: int,
                       progress=None) -> Path:
        """Train (or resume) a behaviour policy with checkpoints; returns its directory."""
        raise DatasetError(f"suite '{self.name}' has no behaviour-policy trainer (its behaviour policies are scripted)")

    def export_replay(self, env: str, upto: int, out: Path | None) -> Path:
        """Export the first ``upto`` transitions of a training run's replay buffer; returns the file."""
        raise DatasetError(f"suite '{self.name}' has no replay buffers to export")

    def external_source(self, spec: TaskSpec) -> tuple[str, Callable[[], Any]] | None:
        """A suite-specific dataset format present for ``spec`` (tried after Minari and D4RL HDF5):
        ``(name, load)`` where ``load()`` returns a Dataset; None when absent."""
        return None

    def rtg_reward(self, spec: TaskSpec, reward: np.ndarray) -> np.ndarray:
        """The reward that decrements the RTG token at evaluation: the dataset's reward units
        (e.g. clipped Atari rewards), while the score keeps the environment's raw reward."""
        return reward

    def postprocess(self, spec: TaskSpec, dataset):
        """Applied to every loaded dataset, whatever its source (e.g. relabel rewards for a fixed goal)."""
        return dataset

    def behavior_score(self, spec: TaskSpec) -> dict[str, float] | None:
        """Scores of the behaviour policy itself on the evaluation env (same score rule as the agent),
        e.g. ``{"behavior": 41.0}``; None when the suite has no behaviour policy to run."""
        return None

    def options(self, spec: TaskSpec) -> Any:
        return self.options_model.model_validate(spec.options) if self.options_model else spec.options
