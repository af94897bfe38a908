"""Kitchen: gymnasium-robotics ``FrankaKitchen-v1`` with D4RL's evaluation and scripted stand-in data.

- **State**: the env's 59-d ``observation`` (robot qpos 9 ‖ qvel 9 ‖ object qpos 21 ‖ object qvel 20),
  exactly the ``observation`` key of Minari's ``D4RL/kitchen/*`` datasets, so those load by id with the
  same layout. The goal dicts (``achieved_goal`` / ``desired_goal``) are not inputs: D4RL's kitchen
  policies are not goal-conditioned, the targets are fixed per task. D4RL's own HDF5 files hold a
  different, 60-d state (qpos 30 ‖ goal 30, no velocities) and are refused with a message.
- **Evaluation** (as D4RL): ``tasks_to_complete`` = the task's four targets, as D4RL registers them
  (kitchen-complete and kitchen-partial: microwave, kettle, light switch, slide cabinet; kitchen-mixed:
  microwave, kettle, bottom burner, light switch), horizon 280, reward 1 per completed target (once, any
  order), the episode ends when all four are done; normalised score = 100 × return / 4 (references 0 / 4).
- **Behaviour data** (our stand-in for D4RL's teleoperation): :class:`qdffdt_kitchen.control.Demonstrator`
  runs sequences of four subtasks (in ``control.SUBTASKS``' canonical order) with N(0, σ²) action noise;
  an episode ends when the sequence is done (≈ 250-300 steps) or after ``episode_steps`` (400).
  ``complete``: the targets; ``partial``: a fraction
  ``target_fraction`` of the episodes perform exactly the targets, the rest other 4-subtask sequences;
  ``mixed``: only sequences that are not the four targets (so no episode completes all of them — the
  stitching case). Stored as the env's full dict observation, D4RL's layout.
- **Loading** (``postprocess``, every source alike): rewards are relabelled for the spec's targets from
  the observation (qpos index i of ``OBS_ELEMENT_INDICES`` is observation index i + 9: the 9 robot
  velocities sit between the robot and object positions; a target counts the first time
  it is within 0.3 of its goal, as the env's BONUS_THRESH), and an episode ends (terminal) at the step
  its last target is completed, as the evaluation does.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from qdffdt_bench.plugin import DatasetError, Suite, Trajectory, collect_in_chunks, env_name, joined, write_minari

from .control import PLANS, SUBTASKS, Demonstrator

ENV_ID = "FrankaKitchen-v1"
OBS_DIM = 59
BONUS_THRESH = 0.3  # gymnasium-robotics' (and D4RL's) completion distance


def _kitchen_tables() -> tuple[dict, dict]:
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES

    return OBS_ELEMENT_INDICES, OBS_ELEMENT_GOALS


class KitchenOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    targets: list[str] = Field(min_length=1)
    """The evaluation's ``tasks_to_complete`` (and the rewards' targets on load)."""
    data_mode: Literal["complete", "partial", "mixed"]
    """Which sequences the collector runs (module docstring)."""
    target_fraction: float = Field(ge=0, le=1)
    """``partial``: the fraction of episodes that perform exactly the targets."""
    action_noise: float = Field(ge=0)
    """Std of the Gaussian noise on the demonstrator's actions."""
    episode_steps: int = Field(gt=0)
    """Collector: an episode ends when the demonstrator has run its sequence, or after this many steps (a
    timeout either way, as D4RL's data; their episodes run up to ≈ 450 steps, 250 on average)."""
    behavior_episodes: int = Field(gt=0)
    """Episodes for the demonstrator's own score on the evaluation env (commanded to the targets)."""

    @field_validator("targets")
    @classmethod
    def _known(cls, v: list[str]) -> list[str]:
        bad = [t for t in v if t not in SUBTASKS]
        if bad:
            raise ValueError(f"unknown subtask(s) {bad}; FrankaKitchen has {SUBTASKS}")
        if len(set(v)) != len(v):
            raise ValueError(f"targets repeat a subtask: {v}")
        return v


def completion_steps(obs: np.ndarray, targets: list[str]) -> dict[str, int]:
    """For each target completed in ``obs`` (T+1, 59): the index t of the transition s_t → s_{t+1} at which it
    first lies within 0.3 (L2) of its goal (qpos index i of ``OBS_ELEMENT_INDICES`` is observation index i + 9)."""
    indices, goals = _kitchen_tables()
    out = {}
    for task in targets:
        d = np.linalg.norm(obs[1:, indices[task] + 9] - goals[task], axis=-1)
        hits = np.flatnonzero(d < BONUS_THRESH)
        if len(hits):
            out[task] = int(hits[0])
    return out


def relabel(traj: Trajectory, targets: list[str]) -> Trajectory:
    """Rewards 1 at each target's first completion; the episode ends (terminal) when all are done."""
    done = completion_steps(traj.observations, targets)
    T = len(traj)
    end = max(done.values()) + 1 if len(done) == len(targets) else T
    rewards = np.zeros(end, np.float32)
    for t in done.values():
        if t < end:
            rewards[t] += 1.0
    return Trajectory(traj.observations[:end + 1], traj.actions[:end], rewards, len(done) == len(targets))


def flat_state(obs: dict) -> np.ndarray:
    return np.asarray(obs["observation"], dtype=np.float32)


class FlatKitchenEnv(gym.ObservationWrapper):
    """The 59-d ``observation``; ``info["success"]`` once every target is done."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)

    def observation(self, obs):
        return flat_state(obs)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        # a copy of the env's completion list: it clears that very list on reset (same-step autoreset)
        return self.observation(obs), r, term, trunc, dict(info, success=not info["tasks_to_complete"],
                                                            episode_task_completions=list(info["episode_task_completions"]))


def in_order(names) -> list[str]:
    """``names`` in the kitchen's subtask order (SUBTASKS), the order the demonstrator runs them."""
    return [s for s in SUBTASKS if s in names]


def sequences(mode: str, targets: list[str], length: int = 4) -> list[list[str]]:
    """The subtask sequences a ``mode`` draws from: ordered ``length``-subsets of the subtasks with a plan."""
    pool = in_order(PLANS)
    ordered_targets = in_order(targets)
    subsets = [list(c) for c in itertools.combinations(pool, length)]
    if mode == "complete":
        return [ordered_targets]
    others = [s for s in subsets if set(s) != set(targets)]
    if mode == "mixed":
        return others
    return [ordered_targets] + others


class KitchenSuite(Suite):
    name = "kitchen"
    spec_path = Path(__file__).with_name("kitchen.toml")  # the plugin's package data
    options_model = KitchenOptions
    # behavior_episodes scores the behaviour policy only
    dataset_options = ("targets", "data_mode", "target_fraction", "action_noise", "episode_steps")
    paper_domain = "Kitchen"  # its datasets' names are the default paper_dataset_name, kitchen-<task>
    collect_chunk_steps = 20_000  # ≈ 1 minute of collection here (366 steps/s): what a stop can lose

    def __init__(self) -> None:
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        self._behavior: dict[tuple, dict] = {}  # demonstrator scores, per options (the same for every variant)

    def check(self, spec) -> list[str]:
        o = self.options(spec)
        errors = []
        missing = [t for t in o.targets if t not in PLANS]
        if missing and spec.data.collect:
            errors.append(f"options.targets: no scripted plan yet for {missing} (data.collect needs one); have "
                          f"{sorted(PLANS)}")
        elif spec.data.collect and not sequences(o.data_mode, o.targets):
            errors.append(f"options.data_mode: {o.data_mode!r} needs a 4-subtask sequence other than the targets, "
                          f"but plans exist only for {sorted(PLANS)}")
        return errors

    # -------------------------------------------------------------------- environments
    def raw_env(self, targets: list[str], steps: int, terminate: bool = True, render_mode: str | None = None):
        import gymnasium_robotics

        # registered here too: an async evaluation's worker gets the suite unpickled, its __init__ not run
        gym.register_envs(gymnasium_robotics)
        kw = {"render_mode": render_mode} if render_mode else {}
        # disable_env_checker: the env hands out its (constant) desired_goal dict on every step, which the
        # passive checker warns about; nothing here writes to it
        return gym.make(ENV_ID, tasks_to_complete=list(targets), terminate_on_tasks_completed=terminate,
                        max_episode_steps=steps, disable_env_checker=True, **kw)

    def make_env(self, spec, render_mode=None) -> gym.Env:
        return FlatKitchenEnv(self.raw_env(self.options(spec).targets, spec.eval.horizon, True, render_mode))

    def env_spaces(self, spec):
        act = gym.spaces.Box(-1.0, 1.0, (9,), np.float64)  # FrankaKitchen-v1's own, as make_env's env has it
        return gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32), act

    def declared_fields(self, spec, declared: dict) -> list[tuple]:
        """The env's name and its target subtasks: the dataset's eval env's ``tasks_to_complete`` when it
        declares one (our stand-ins' data env lists all seven subtasks), else its data env's, as a set (the
        env completes them in any order) against ``options.targets``."""
        env = declared.get("eval_env_spec") or declared["env_spec"]
        fields = [("env_spec.id", env_name(declared["env_spec"]["id"]), env_name(ENV_ID))]
        if "tasks_to_complete" in env["kwargs"]:
            which = "eval_env_spec" if declared.get("eval_env_spec") else "env_spec"
            fields.append((f"{which}.kwargs.tasks_to_complete", sorted(env["kwargs"]["tasks_to_complete"]),
                           sorted(self.options(spec).targets)))
        return fields

    def dataset_protocol(self, spec, declared: dict) -> dict:
        """The dataset's eval env's ``tasks_to_complete`` as the task's targets."""
        tasks = declared["eval_env_spec"]["kwargs"].get("tasks_to_complete")
        return {"options": {"targets": list(tasks)}} if tasks else {}

    def obs_transform(self, spec):
        def transform(obs):
            if isinstance(obs, dict):  # Minari's dict observation (ours and D4RL/kitchen/*)
                return flat_state(obs)
            obs = np.asarray(obs, dtype=np.float32)
            if obs.shape[-1] != OBS_DIM:
                raise DatasetError(f"kitchen observations must be FrankaKitchen-v1's 59-d state, got {obs.shape[-1]}-d"
                                   + (" (D4RL's HDF5 layout: qpos ‖ goal, no velocities; use Minari's "
                                      "D4RL/kitchen/* datasets instead)" if obs.shape[-1] == 60 else ""))
            return obs

        return transform

    def postprocess(self, spec, dataset):
        """Rewards relabelled for the spec's targets; episodes end where all targets are done (``relabel``)."""
        targets = self.options(spec).targets
        made_for = dataset.info.metadata.get("provenance", {}).get("targets")
        if made_for is not None and set(made_for) != set(targets):  # a stand-in of ours, collected for other targets
            raise DatasetError(f"{dataset.info.dataset_id}: collected for the targets {made_for}, but the task "
                               f"'{spec.task}' evaluates {targets}; regenerate it with `qdffdt-bench collect --suite "
                               f"kitchen --task {spec.task} --force` (before 2026-12-17 partial had mixed's targets)")
        dataset.trajectories = [relabel(t, targets) for t in dataset.trajectories]
        return dataset

    # -------------------------------------------------------------------- behaviour
    def demonstrate(self, env, sequence: list[str], noise: float, rng: np.random.Generator, steps: int,
                    seed: int, until_finished: bool = False):
        """One episode of at most ``steps`` steps on a raw (dict-observation) env (``until_finished``: it ends
        when the demonstrator has run its whole sequence): observations, actions, completed subtasks."""
        obs, _ = env.reset(seed=seed)
        demo = Demonstrator(env, sequence, noise, rng)
        buf, acts = [obs], []
        done: list[str] = []
        for _ in range(steps):
            a = demo.act()
            obs, _, term, trunc, info = env.step(a)
            demo.advance()
            buf.append(obs)
            acts.append(a.astype(np.float32))
            done = list(info["episode_task_completions"])
            if term or trunc or (until_finished and demo.finished):
                break
        return buf, np.stack(acts), done

    def behavior_score(self, spec) -> dict[str, float]:
        """The demonstrator commanded to the targets (in order, with the data's noise) on the evaluation env:
        100 × completed targets / number of targets, mean over ``behavior_episodes``."""
        o = self.options(spec)
        key = (o.model_dump_json(), spec.eval.horizon)
        if key not in self._behavior:
            env, rng, scores = self.raw_env(o.targets, spec.eval.horizon), np.random.default_rng(12345), []
            ordered = in_order(o.targets)
            for ep in range(o.behavior_episodes):
                _, _, done = self.demonstrate(env, ordered, o.action_noise, rng, spec.eval.horizon, 12345 + ep)
                scores.append(100.0 * len(done) / len(o.targets))
            env.close()
            self._behavior[key] = {"demonstrator_to_targets": float(np.mean(scores))}
        return self._behavior[key]

    def generate(self, spec, steps: int, seed: int, progress=None) -> tuple[list[Trajectory], dict]:
        o = self.options(spec)
        rng = np.random.default_rng(seed)
        # partial: the targets' sequence with probability target_fraction, else one of the others (so that
        # exactly that fraction of episodes is the target sequence)
        seqs = sequences("mixed" if o.data_mode == "partial" else o.data_mode, o.targets)
        targets_seq = in_order(o.targets)
        # every subtask tracked, so the stored achieved_goal shows all seven (D4RL's data change any of them)
        env = self.raw_env(SUBTASKS, o.episode_steps, terminate=False)
        trajs, t, counts = [], 0, {"episodes": 0, "target_sequence_episodes": 0, "subtasks_completed": 0,
                                   "subtasks_attempted": 0}
        per_subtask = {s: [0, 0] for s in SUBTASKS}  # [completed, attempted] within the sequences run
        task = progress.add_task(f"collect kitchen/{spec.task}", total=steps, info="") if progress else None
        while t < steps:
            if o.data_mode == "partial" and rng.random() < o.target_fraction:
                seq = targets_seq
            else:
                seq = seqs[rng.integers(len(seqs))]
            n = min(o.episode_steps, steps - t)
            buf, acts, done = self.demonstrate(env, seq, o.action_noise, rng, n, int(rng.integers(2**31)),
                                               until_finished=True)
            observations = {"observation": np.stack([b["observation"] for b in buf]),
                            "achieved_goal": {k: np.stack([b["achieved_goal"][k] for b in buf]) for k in SUBTASKS},
                            "desired_goal": {k: np.stack([b["desired_goal"][k] for b in buf]) for k in SUBTASKS}}
            flat = observations["observation"]
            completed = completion_steps(flat, o.targets)
            if o.data_mode == "mixed" and len(completed) == len(o.targets):
                # a sequence without some target completed it anyway (pushed in passing): mixed never
                # holds an episode that completes all targets, so it is dropped (and counted)
                counts["dropped_all_targets"] = counts.get("dropped_all_targets", 0) + 1
                continue
            rewards = np.zeros(len(acts), np.float32)
            for step in completed.values():
                rewards[step] += 1.0
            trajs.append(Trajectory(observations, acts, rewards, False))
            t += len(acts)
            counts["episodes"] += 1
            counts["target_sequence_episodes"] += int(seq == targets_seq)
            counts["subtasks_attempted"] += len(seq)
            counts["subtasks_completed"] += len([s for s in done if s in seq])
            for s in seq:
                per_subtask[s][0] += s in done
                per_subtask[s][1] += 1
            if task is not None:
                progress.update(task, completed=t, info=f"{counts['episodes']} episodes, "
                                f"{counts['subtasks_completed']}/{counts['subtasks_attempted']} subtasks done")
        env.close()
        if task is not None:
            progress.remove_task(task)
        counts["per_subtask"] = {s: {"completed": c, "attempted": a} for s, (c, a) in per_subtask.items() if a}
        return trajs, counts

    def collect(self, spec, steps: int, seed: int, progress=None) -> None:
        o = self.options(spec)
        trajs, stats = joined(collect_in_chunks(spec, steps, seed, self.collect_chunk_steps,
                                                lambda n, s: self.generate(spec, n, s, progress), progress))
        write_minari(
            spec.data.dataset_id, trajs, self.raw_env(SUBTASKS, o.episode_steps, terminate=False),
            eval_env=self.raw_env(o.targets, spec.eval.horizon),
            algorithm_name=f"scripted waypoint demonstrator (qdffdt_kitchen.control), N(0, {o.action_noise}²) "
                           "action noise",
            description=f"qdffdt-bench local stand-in for D4RL kitchen-{spec.task}: {o.data_mode} sequences of "
                        "four subtasks",
            provenance={"stand_in": True, "stand_in_for": f"kitchen-{spec.task}-v0",
                        "behavior_policy": "qdffdt_kitchen.control:Demonstrator", "action_noise": o.action_noise,
                        "data_mode": o.data_mode, "targets": list(o.targets), "target_fraction": o.target_fraction,
                        "episode_steps": o.episode_steps, "seed": seed, "steps": steps, **stats},
            ref_min_score=spec.eval.ref_min, ref_max_score=spec.eval.ref_max, seed=seed,
        )
