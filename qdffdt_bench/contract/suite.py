"""What a domain plugin provides: a :class:`Suite` per benchmark suite (docs/plugins.md).

A plugin's ``register(registry)`` adds a factory: ``registry.suites.add("toy", ToySuite)``, and,
if it has commands of its own (e.g. training behaviour policies), a Typer app:
``registry.commands.add("mujoco", "qdffdt_mujoco.commands:app")``, run as ``qdffdt-bench mujoco ...``.
The core asks the suite for its spec file, its evaluation env, how to read stored observations,
which reward units the agent trains in, and how to collect a dataset locally; everything else
(sources, normalisers, sampling, training, evaluation, run directories) is the core's.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from pydantic import BaseModel

from ..specs import TaskSpec, load_suite_file, nest, resolve_spec
from ..util.errors import BenchError, DatasetError

if TYPE_CHECKING:
    from ..data.trajectories import Dataset
    from ..util.progress import ProgressDisplay

PAPER_ABBREV = {"medium": "m", "replay": "r", "expert": "e", "umaze": "u", "large": "l", "diverse": "d", "play": "p"}


def paper_abbreviation(task: str) -> str:
    """``task`` with each word shortened as the paper's Table 2 shortens D4RL's (hopper-medium-replay →
    hopper-m-r, umaze-diverse → u-d): for the :meth:`Suite.paper_dataset_name` of a suite of D4RL's datasets."""
    return "-".join(PAPER_ABBREV.get(p, p) for p in task.split("-"))


def sweeps_in(folder: Path) -> dict[str, Path]:
    """The sweep files in a plugin's ``sweeps/`` folder, by name (none where there is no such folder)."""
    return {p.stem: p for p in sorted(folder.glob("*.toml"))} if folder.is_dir() else {}


class Suite:
    name: str = ""
    """The suite's name (the plugin's entry-point name)."""
    spec_path: Path
    """Its spec file, package data of the plugin (``Path(__file__).with_name("<suite>.toml")``). Sweep files
    the plugin ships sit in ``sweeps/`` beside it (:meth:`sweep_files`)."""
    options_model: type[BaseModel] | None = None
    """pydantic model validating the spec's ``[defaults.options]`` table."""
    collect_chunk_steps: int | None = None
    """A collector that generates its steps through :func:`qdffdt_bench.data.chunks.collect_in_chunks` keeps
    each finished chunk of this many steps, so a stopped collection resumes (None: the suite does not chunk)."""
    collect_steps_per_s: float | None = None
    """Env steps per second its collector makes on one CPU core (behaviour policy included), as measured by the
    plugin's author: ``run``'s plan estimates collection time with it. None: the plan uses the env's own rate
    with random actions, a lower bound on the time (it says so)."""
    dataset_options: tuple[str, ...] | None = None
    """The fields of ``options`` the collected data depend on (the behaviour policy, its noise, the env):
    ``collect`` records them with the dataset, and a run whose spec names other values is refused rather than
    trained on data made otherwise. None: every field (declare fewer to let evaluation-only
    options, such as an episode count for the behaviour score, change without a new dataset)."""
    hdf5_terminals_end_episodes: bool = True
    """D4RL HDF5 files: whether ``terminals`` end episodes (as ``timeouts`` always do). D4RL's AntMaze files
    flag goal steps as terminals inside longer episodes: False there."""
    paper_domain: str = ""
    """The paper's Table 2 heading over this suite's datasets ("Gym", "AntMaze"), which ``report --layout table2``
    gives those of our datasets the paper's table does not list (its own rows carry theirs). "": none, right for
    a suite the paper did not run."""
    in_table2: bool = True
    """Whether ``report --layout table2`` lays out this suite's runs: False for a suite whose runs are another
    table's of the paper (the stitching toy's are Table 1's)."""

    def paper_dataset_name(self, task: str) -> str:
        """``task``'s dataset as the paper's tables name it: the report's layouts put our runs beside the paper's
        rows of that name, and group runs of several suites by it. The default, ``<suite>-<task>``, is no name of
        the paper's and no other suite's, right for a suite the paper did not run (its runs then stand alone,
        never beside the paper's numbers for another dataset). Suites of D4RL's datasets override it, most with
        :func:`paper_abbreviation`."""
        return f"{self.name}-{task}"

    @classmethod
    def asset(cls, relpath: str | Path) -> Path:
        """A file or folder the spec's options name (``behavior/...``): a relative path is inside the plugin's
        package, beside its spec file (package data, committed with the code); an absolute path as it is."""
        return Path(cls.spec_path).parent / relpath

    def sweep_files(self) -> dict[str, Path]:
        """The sweep files this suite's plugin ships, by name (``sweeps/<name>.toml`` beside its spec file):
        ``qdffdt-bench sweep <name>`` finds them in every installed plugin."""
        return sweeps_in(Path(self.spec_path).parent / "sweeps")

    def tasks(self) -> list[str]:
        return list(load_suite_file(self.spec_path).tasks)

    def default_tasks(self) -> list[str]:
        """What ``run`` trains without ``--task`` (the spec file's ``default_tasks``)."""
        return list(load_suite_file(self.spec_path).default_tasks)

    def presets(self) -> list[str]:
        return sorted(load_suite_file(self.spec_path).presets)

    def spec(self, task: str, variant: str = "qdffdt", preset: str = "paper", overrides: dict | None = None,
             alpha_fixed: float | None = None) -> TaskSpec:
        """The resolved spec of ``task`` for ``variant`` under ``preset`` (what ``run`` trains); ``overrides``
        as a nested dict or with dotted keys (``{"train.steps": 500}``)."""
        from ..specs.variants import variant_structure

        structure, forced = variant_structure(variant, alpha_fixed)
        return resolve_spec(self.spec_path, task, structure, preset, nest(overrides or {}), forced,
                            self.options_model)

    def options(self, spec: TaskSpec) -> Any:
        """The spec's ``options`` as this suite's validated model (validated once, when resolved)."""
        if self.options_model is not None and not isinstance(spec.suite_options, self.options_model):
            spec.with_options_model(self.options_model)  # a spec read back from spec.json
        return spec.suite_options

    def check(self, spec: TaskSpec) -> list[str]:
        """What a resolved spec gets wrong that only this suite can tell, without running anything (an env
        id that is not registered, a goal inside a wall): one message per problem, naming the field and
        value. ``spec validate`` reports them and ``run`` refuses to start."""
        return []

    # ---------------------------------------------------------------- environment
    def make_env(self, spec: TaskSpec, render_mode: str | None = None) -> gym.Env:
        """A fresh evaluation environment for ``spec.task`` (the core adds the time limit). ``render_mode``
        is passed only when video is recorded (``"rgb_array"``)."""
        raise NotImplementedError

    def env_spaces(self, spec: TaskSpec) -> tuple[gym.Space, gym.Space]:
        """The evaluation env's (observation space, action space): every dataset is checked against them, and
        the action bounds scale the policy's tanh head. The default builds ``make_env`` once."""
        env = self.make_env(spec)
        try:
            return env.observation_space, env.action_space
        finally:
            env.close()

    def reward_units(self, spec: TaskSpec, reward: np.ndarray) -> np.ndarray:
        """The reward in the units the agent trains and conditions on. The core applies it to every
        loaded dataset (the critic's rewards and the RTG tokens) and to the env's reward at evaluation
        (the RTG decrement), so both always agree; scores keep the env's raw return. Atari clips."""
        return reward

    # ---------------------------------------------------------------- data
    def obs_transform(self, spec: TaskSpec) -> Callable[[Any], np.ndarray] | None:
        """Maps an episode's stored observations to a (T+1, ...) array (e.g. a dict key)."""
        return None

    def sources(self, spec: TaskSpec, obs_transform: Callable | None) -> list:
        """Dataset formats of this suite's own, as :class:`qdffdt_bench.data.sources.Source` objects, tried
        after the Minari store and D4RL HDF5 and before collection (Atari: DQN-Replay logs)."""
        return []

    def postprocess(self, spec: TaskSpec, dataset: Dataset):
        """Applied to every loaded dataset, whatever its source, before ``reward_units`` (maze2d relabels
        rewards for the fixed evaluation goal). Reward *units* belong in ``reward_units``."""
        return dataset

    def declared_fields(self, spec: TaskSpec, declared: dict) -> list[tuple[str, Any, Any]]:
        """(field, what the dataset declares, what ``spec``'s task evaluates) for every field of a dataset's own
        description (:func:`qdffdt_bench.data.minari_io.metadata_claims`: its Minari ``env_spec``, ``eval_env_spec``,
        reference scores) that this task depends on, as comparable plain values (lists, not arrays). The core
        refuses a dataset when any pair differs (``data.check_task``). Default: nothing is compared."""
        return []

    def declared_hint(self, spec: TaskSpec, declared: dict, field: str) -> str | None:
        """Words added to a mismatch's message for ``field``: e.g. the ``--set`` that makes the task the
        dataset's own (", or `--set options.goal_cell=[1,1]` to evaluate the data's own goal")."""
        return None

    def dataset_protocol(self, spec: TaskSpec, declared: dict) -> dict:
        """``eval.protocol = "dataset"``: spec overrides (nested, e.g. ``{"options": {"goal_cell": [1, 1]}}``)
        that make the task evaluate as the dataset's ``eval_env_spec`` says (``declared["eval_env_spec"]``: the
        eval env's, or the data env's when the dataset names none). The core adds the horizon and reference
        scores. Default: nothing of the suite's own differs. Refuse (DatasetError) what the task cannot become."""
        return {}

    def collect(self, spec: TaskSpec, steps: int, seed: int, progress: ProgressDisplay | None = None) -> None:
        """Generate ``spec.data.dataset_id`` locally as a Minari dataset (a stand-in)."""
        raise DatasetError(f"suite '{self.name}' has no local collector; provide the dataset")

    def episode_successes(self, spec: TaskSpec, dataset: Dataset) -> np.ndarray | None:
        """For ``eval.score = "success"``: whether each dataset trajectory succeeded by the same rule as
        ``info["success"]`` at evaluation (the data's own success rate is reported beside results).
        None = unknown: the data score is then not reported."""
        return None

    def exact_q(self, spec: TaskSpec) -> Callable[[Any], Any]:
        """For ``train.q_source = "exact"``: Q*(s, ·) of a discrete-action task the suite can solve exactly,
        as a function of normalised observation tensors (..., *obs_shape) → (..., n_actions). The policy
        loss divides Q by mean|Q|, so its units do not matter."""
        raise BenchError(f"suite '{self.name}' has no exact Q (train.q_source = 'exact' is for suites that "
                         "compute Q* themselves)")

    def behavior_score(self, spec: TaskSpec) -> dict[str, float] | None:
        """Scores of the behaviour policy itself on the evaluation env (same score rule as the agent),
        e.g. ``{"behavior": 41.0}``; None when the suite has no behaviour policy to run."""
        return None
