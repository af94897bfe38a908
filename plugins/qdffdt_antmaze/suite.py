"""AntMaze: gymnasium-robotics ``AntMaze_{UMaze, Medium, Large}-v4`` with D4RL's fixed evaluation tasks.

- **Version**: ``-v4`` — the version Minari's ``D4RL/antmaze/*-v1`` datasets were generated with, so
  a user holding them loads them by id (``data.dataset_id = "D4RL/antmaze/umaze-v1"``).
- **State**: D4RL's 29-d one, ``achieved_goal ‖ observation`` = the torso's xy, then qpos[2:] and
  qvel. The goal is not an input.
- **Evaluation**: as D4RL — a fixed start cell and goal cell per maze, reward 1 once the torso is
  within ``goal_radius`` (0.5) of the goal cell's centre, which ends the episode; horizons 700 / 1000
  / 1000; normalised score = 100 × success rate (references 0 / 1).
- **Behaviour data** (our stand-in for D4RL's): the maze plugin's grid planner gives the next cell
  as a waypoint to our goal-reaching ant (``ant.py``, trained by ``behavior.py``), with N(0, σ²)
  action noise; 1000-step episodes; goals by ``options.data_mode``: ``fixed`` (umaze: fixed start
  and goal), ``diverse`` (random starts and goals), ``play`` (hand-picked starts and goals). A
  reached goal is replaced by the next one (``fixed`` keeps it). An episode in which the ant flips
  over ends there (ours: D4RL's data kept the helpless ant). Stored as D4RL stores them: whole
  1000-step episodes (timeouts), rewards relabelled for the fixed evaluation goal.
- **Loading** (``postprocess``, every source alike, Minari's ``D4RL/antmaze/*`` included): rewards
  are relabelled for the fixed goal, and each episode is cut into *goal segments* — a segment ends
  with its first transition into the goal (reward 1, terminal), and the steps the ant then spends
  inside the goal region are dropped. This is ours, not D4RL's: the evaluation ends at the first
  success (return 0 or 1), so a return-conditioned policy should learn returns with the same
  meaning; on D4RL's uncut episodes an RTG counts the steps spent lingering at the goal.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from qdffdt_bench.plugin import DatasetError, Trajectory, collect_in_chunks, joined, write_minari
from qdffdt_gridmaze.base import GridMazeSuite, make_maze_env
from qdffdt_gridmaze.planner import WaypointController, cell_centre

from .ant import AntActor, features, is_flipped

Cell = tuple[int, int]
MAZE_SCALING = 4.0  # gymnasium-robotics' AntMaze cell size (maze_size_scaling), m


class AntMazeOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    env_id: str
    """gymnasium-robotics env id (``AntMaze_*-v4``)."""
    start_cell: Cell
    """(row, col) of D4RL's evaluation start."""
    goal_cell: Cell
    """(row, col) of D4RL's evaluation goal."""
    goal_radius: float = Field(gt=0)
    """Success (and the sparse reward): the torso within this distance of the goal cell's centre."""
    data_mode: Literal["fixed", "diverse", "play"]
    """How the collector picks starts and goals (see the module docstring)."""
    play_cells: list[Cell] = []
    """``play``: the hand-picked cells starts and goals are drawn from."""
    action_noise: float = Field(ge=0)
    """Std of the Gaussian noise added to the controller's actions (0.1: at 0.2 our ant flips over against the
    walls in about two thirds of medium-maze episodes, at 0.1 in about a quarter, at 0 in a sixth)."""
    episode_steps: int = Field(gt=0)
    """Collector: every episode lasts this many steps (a timeout, as D4RL's data)."""
    policy_file: str
    """The goal-reaching ant (an ``AntActor`` file), relative to this plugin's package (:meth:`Suite.asset`);
    its directory's ``manifest.json`` records how it was trained and gated."""
    gate: float = Field(ge=0, le=1)
    """Collection refuses unless the planner + ant reaches the evaluation goal in at least this
    fraction of evaluation episodes (measured by ``qdffdt-bench antmaze behavior gate``, in the manifest)."""
    behavior_episodes: int = Field(gt=0)
    """Episodes for the behaviour policy's own score on the evaluation env."""
    # A default, not a spec-file value, only so that the options (hashed into every run directory's name) of
    # runs made before it existed keep their hash; plugins/qdffdt_antmaze/antmaze.toml names it in a comment
    hdf5_frame: Literal["d4rl", "gymnasium"] = "d4rl"
    reward_shift: float = 0.0
    """Added to every reward the agent trains and conditions on (``reward_units``; scores keep the env's 0/1):
    0 is the paper's; −1 is IQL's and CQL's AntMaze convention (then give ``eval.targets`` in those units, e.g.
    ``[0.0]``). A default, as ``hdf5_frame``, so that older runs keep their hash."""
    """Coordinates of flat HDF5 observations: D4RL's (its files: start at the origin, y growing with the map's
    row), which also evaluates the task in D4RL's world (``AntMazeSuite.d4rl_world``), or gymnasium-robotics'."""


def fixed_goal_reward(xy: np.ndarray, goal_xy: np.ndarray, radius: float) -> np.ndarray:
    """r = 1[‖xy − goal‖ ≤ radius] (D4RL's sparse antmaze reward for the fixed goal)."""
    return (np.linalg.norm(np.asarray(xy) - goal_xy, axis=-1) <= radius).astype(np.float32)


def goal_segments(traj: Trajectory, goal_xy: np.ndarray, radius: float) -> list[Trajectory]:
    """``traj`` cut at every arrival at the goal: r_t = 1[‖xy_{t+1} − g‖ ≤ radius]; a segment ends with
    its first r_t = 1 (terminated), and transitions that start inside the goal region are dropped."""
    inside = fixed_goal_reward(traj.observations[:, :2], goal_xy, radius).astype(bool)
    T, out, start = len(traj), [], 0
    while start < T:
        while start < T and inside[start]:
            start += 1
        if start >= T:
            break
        hits = np.flatnonzero(inside[start + 1:])
        end = start + int(hits[0]) + 1 if len(hits) else T
        out.append(Trajectory(traj.observations[start:end + 1], traj.actions[start:end],
                              inside[start + 1:end + 1].astype(np.float32),
                              bool(len(hits)) or (traj.terminated and end == T)))
        start = end
    return out


def flat_state(obs: dict) -> np.ndarray:
    """D4RL's 29-d antmaze state from gymnasium-robotics' dict: xy (``achieved_goal``) ‖ ``observation``."""
    return np.concatenate([obs["achieved_goal"], obs["observation"]], axis=-1).astype(np.float32)


class FixedGoalAntEnv(gym.Wrapper):
    """29-d flat observations; reward 1 and termination within ``radius`` of the fixed goal."""

    def __init__(self, env: gym.Env, goal_xy: np.ndarray, radius: float):
        super().__init__(env)
        self.goal_xy, self.radius = goal_xy, radius
        n = env.observation_space["observation"].shape[0] + 2
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n,), np.float32)

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        return flat_state(obs), info

    def step(self, action):
        obs, _, _, trunc, info = self.env.step(action)
        success = bool(fixed_goal_reward(obs["achieved_goal"], self.goal_xy, self.radius))
        return flat_state(obs), float(success), success, trunc, dict(info, success=success)


class Navigator:
    """The behaviour policy: grid-planner waypoints followed by the goal-reaching ant, plus action noise.

    The planner's waypoint is the next cell's centre. Aimed at straight from the edge of a cell where the
    path turns, the ant would cut the wall's corner (and flip over against it); so while the ant is more
    than ``lane`` m off the line from its cell's centre towards the next cell, it aims ``lookahead`` m
    along that line instead, and turns the corner from the middle of the corridor."""

    def __init__(self, maze, actor: AntActor, noise: float, rng: np.random.Generator, lane: float = 0.75,
                 lookahead: float = 1.0):
        self.planner = WaypointController(maze, 0.0, rng)
        self.maze, self.actor, self.noise, self.rng = maze, actor, noise, rng
        self.lane, self.lookahead = lane, lookahead

    def waypoint(self, xy: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
        here, goal = self.planner.cell(xy), self.planner.cell(goal_xy)
        if here == goal:
            return np.asarray(goal_xy, dtype=np.float64)
        centre = np.asarray(self.maze.cell_rowcol_to_xy(np.array(here)), np.float64)
        nxt = np.asarray(self.maze.cell_rowcol_to_xy(np.array(self.planner.planner.next_cell(here, goal))), np.float64)
        d = (nxt - centre) / np.linalg.norm(nxt - centre)
        off = xy - centre
        lateral = off - (off @ d) * d
        if np.linalg.norm(lateral) > self.lane:
            return centre + self.lookahead * d
        return nxt

    def __call__(self, state: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
        xy = state[:2]
        return self.actor.act(features(xy, state[2:15], state[15:29], self.waypoint(xy, goal_xy)), self.noise,
                              self.rng)


class AntMazeSuite(GridMazeSuite):
    name = "antmaze"
    spec_path = Path(__file__).with_name("antmaze.toml")  # the plugin's package data
    options_model = AntMazeOptions
    # behavior_episodes scores the behaviour policy only
    dataset_options = (
        "env_id", "start_cell", "goal_cell", "goal_radius", "data_mode", "action_noise", "episode_steps",
        "policy_file", "gate",
    )
    paper_domain = "AntMaze"
    # D4RL's AntMaze files flag every step inside the goal as terminal without ending the episode (its
    # evaluation does not stop there either): episodes end at timeouts, and postprocess cuts goal segments
    hdf5_terminals_end_episodes = False
    collect_chunk_steps = 50_000  # ≈ 3–5 minutes of collection here: what a stop can lose

    # -------------------------------------------------------------------- checks
    def spec_cells(self, o: AntMazeOptions):
        return (("start_cell", [o.start_cell]), ("goal_cell", [o.goal_cell]), ("play_cells", o.play_cells))

    def check(self, spec) -> list[str]:
        errors = super().check(spec)
        o = self.options(spec)
        if o.data_mode == "play" and len(o.play_cells) < 2:
            errors.append(f"options.play_cells: data_mode 'play' needs at least 2 cells, got {len(o.play_cells)}")
        return errors

    def marked_cells(self, spec) -> dict[str, tuple[int, int]]:
        o = self.options(spec)
        return {"r": tuple(o.start_cell), "g": tuple(o.goal_cell)}

    # -------------------------------------------------------------------- environments
    def d4rl_world(self, spec) -> bool:
        """Whether the task is evaluated in D4RL's own world: the data are a D4RL HDF5 file in D4RL's frame
        (``options.hdf5_frame = "d4rl"``). D4RL built cell (i, j) of its map at (j·s, i·s) less the start cell's,
        so y grows with the row; gymnasium-robotics builds it at ((j + ½)·s − W·s/2, H·s/2 − (i + ½)·s), y
        falling with the row: the mirror image. A mirrored ant is not a translated one (its legs and turns swap),
        so D4RL's data cannot be moved into gymnasium's world; instead the task is built on the map with its rows
        reversed, where gymnasium's frame is D4RL's up to a shift (:meth:`layout`, :meth:`obs_transform`)."""
        return bool(spec.data.hdf5_path) and self.options(spec).hdf5_frame == "d4rl"

    def layout(self, spec) -> tuple[list[list], Cell, Cell]:
        """(0/1 map, start cell, goal cell) of the evaluation, in gymnasium's row order: the spec's cells on the
        registered map, or, in D4RL's world (:meth:`d4rl_world`), the same cells on the map with rows reversed."""
        o = self.options(spec)
        m, start, goal = self.base_map(o.env_id), tuple(o.start_cell), tuple(o.goal_cell)
        if self.d4rl_world(spec):
            h = len(m)
            m, start, goal = m[::-1], (h - 1 - start[0], start[1]), (h - 1 - goal[0], goal[1])
        return m, start, goal

    def eval_map(self, spec) -> list[list]:
        m, start, goal = self.layout(spec)
        m = [list(row) for row in m]
        m[start[0]][start[1]] = "r"
        m[goal[0]][goal[1]] = "g"
        return m

    def raw_eval_env(self, spec, render_mode: str | None = None) -> gym.Env:
        o = self.options(spec)
        # continuing + reset_target: the underlying env never ends an episode nor moves the goal; the
        # wrapper ends it at the first success (D4RL's evaluation)
        return make_maze_env(o.env_id, maze_map=self.eval_map(spec), continuing_task=True, reset_target=True,
                        max_episode_steps=spec.eval.horizon, render_mode=render_mode)

    def data_env(self, spec) -> gym.Env:
        """The collector's env: the plain maze; the collector picks starts and goals itself."""
        o = self.options(spec)
        return make_maze_env(o.env_id, maze_map=self.base_map(o.env_id), continuing_task=True, reset_target=True,
                        max_episode_steps=o.episode_steps)

    def goal_xy(self, spec) -> np.ndarray:
        """Centre of the evaluation goal cell (AntMaze cells are 4 m wide)."""
        m, _, goal = self.layout(spec)
        return cell_centre(m, goal, MAZE_SCALING)

    def reward_units(self, spec, reward: np.ndarray) -> np.ndarray:
        shift = self.options(spec).reward_shift
        return reward + np.float32(shift) if shift else reward

    def make_env(self, spec, render_mode=None) -> gym.Env:
        return FixedGoalAntEnv(self.raw_eval_env(spec, render_mode), self.goal_xy(spec), self.options(spec).goal_radius)

    def obs_transform(self, spec):
        """Minari's dict observations → the 29-d state; flat (HDF5) ones are checked, and in D4RL's frame moved
        by the shift that makes it gymnasium's on the reversed map (:meth:`d4rl_world`): D4RL's start cell
        (i, j) sits at D4RL's origin and at ((j + ½)·s − W·s/2, (i + ½)·s − H·s/2) there."""
        o = self.options(spec)
        shift = np.zeros(29, np.float32)
        if self.d4rl_world(spec):
            h, w = np.array(self.base_map(o.env_id)).shape
            i, j = o.start_cell
            s = MAZE_SCALING
            shift[:2] = ((j + 0.5) * s - w * s / 2, (i + 0.5) * s - h * s / 2)

        def transform(obs):
            if isinstance(obs, dict):  # Minari's dict observations (ours and D4RL/antmaze/*)
                return flat_state(obs)
            obs = np.asarray(obs, dtype=np.float32)
            if obs.shape[-1] != 29:
                raise DatasetError(f"antmaze observations must be 29-d (xy ‖ qpos[2:] ‖ qvel), got {obs.shape[-1]}")
            return obs + shift

        return transform

    def postprocess(self, spec, dataset):
        """Relabel for the fixed evaluation goal and cut into goal segments (``goal_segments``)."""
        goal, radius = self.goal_xy(spec), self.options(spec).goal_radius
        dataset.trajectories = [s for t in dataset.trajectories for s in goal_segments(t, goal, radius)]
        if not dataset.trajectories:
            raise DatasetError(f"{dataset.info.dataset_id}: no transition starts outside the goal region")
        return dataset

    # -------------------------------------------------------------------- behaviour policy
    def policy_path(self, spec) -> Path:
        return self.asset(self.options(spec).policy_file)

    def actor(self, spec) -> AntActor:
        path = self.policy_path(spec)
        if not path.exists():
            raise DatasetError(f"no goal-reaching ant at {path}; train one with `qdffdt-bench antmaze behavior train`")
        return AntActor.load(path)

    def manifest(self, spec) -> dict:
        path = self.policy_path(spec).parent / "manifest.json"
        return json.loads(path.read_text()) if path.exists() else {}

    def navigate(self, spec, episodes: int, seed: int, mode: str = "goal", progress=None) -> list[bool]:
        """Run the behaviour policy on the evaluation env: ``mode = "goal"`` commands the evaluation goal (the
        gate, ≈ D4RL's expert); ``"data"`` commands goals as the collector does. Success per episode."""
        o = self.options(spec)
        rng = np.random.default_rng(seed)
        env = self.make_env(spec)
        maze = env.unwrapped.maze
        nav = Navigator(maze, self.actor(spec), o.action_noise if mode == "data" else 0.0, rng)
        picker = GoalPicker(maze, o, rng)
        task = progress.add_task(f"antmaze/{spec.task} {mode}", total=episodes, info="") if progress else None
        out = []
        for ep in range(episodes):
            state, _ = env.reset(seed=seed + ep)
            goal = self.goal_xy(spec) if mode == "goal" else picker.goal(state[:2])
            success = False
            for _ in range(spec.eval.horizon):
                state, _, term, trunc, info = env.step(nav(state, goal))
                if term or trunc:
                    success = bool(info.get("success"))
                    break
                if mode == "data" and np.linalg.norm(state[:2] - goal) <= o.goal_radius:
                    goal = picker.goal(state[:2])
            out.append(success)
            if task is not None:
                progress.update(task, completed=ep + 1, info=f"{100 * np.mean(out):.0f}% reached")
        env.close()
        if task is not None:
            progress.remove_task(task)
        return out

    def behavior_score(self, spec) -> dict[str, float]:
        """The data's controller on the evaluation env (goals as in its data) and the same controller
        commanded to the evaluation goal without noise (the gate's number), both as 100 × success rate."""
        o = self.options(spec)
        key = (o.model_dump_json(), spec.eval.horizon)
        if key not in self._behavior:
            self._behavior[key] = {name: 100.0 * float(np.mean(self.navigate(spec, o.behavior_episodes, 12345, mode)))
                                   for name, mode in (("behavior", "data"), ("planner_to_goal", "goal"))}
        return self._behavior[key]

    def check_gate(self, spec) -> float:
        """The gate's measured rate for this maze from the policy's manifest; refuses below ``options.gate``."""
        o = self.options(spec)
        gates = self.manifest(spec).get("gate", {})
        maze = o.env_id
        if maze not in gates:
            raise DatasetError(f"{self.policy_path(spec).parent / 'manifest.json'}: no gate measured for {maze}; run "
                               f"`qdffdt-bench antmaze behavior gate --task {spec.task}` before collecting")
        rate = gates[maze]["rate"]
        if rate < o.gate:
            raise DatasetError(f"options.gate: the planner + ant reaches the {maze} goal in {100 * rate:.0f}% of "
                               f"episodes, below the required {100 * o.gate:.0f}%; train the ant further")
        return rate

    # -------------------------------------------------------------------- behaviour data
    def generate(self, spec, steps: int, seed: int, progress=None) -> tuple[list[Trajectory], dict]:
        """``steps`` environment steps of the behaviour policy in ``episode_steps``-long episodes."""
        o = self.options(spec)
        rng = np.random.default_rng(seed)
        env = self.data_env(spec)
        maze = env.unwrapped.maze
        nav = Navigator(maze, self.actor(spec), o.action_noise, rng)
        picker = GoalPicker(maze, o, rng)
        goal_eval, radius = self.goal_xy(spec), o.goal_radius
        trajs, reached, flips, t = [], 0, 0, 0
        task = progress.add_task(f"collect antmaze/{spec.task}", total=steps, info="") if progress else None
        while t < steps:
            n = min(o.episode_steps, steps - t)
            obs, _ = env.reset(seed=int(rng.integers(2**31)), options={"reset_cell": np.array(picker.start())})
            goal = picker.goal(obs["achieved_goal"])
            buf, acts, inside = [dict(obs, desired_goal=goal.copy())], [], False
            for _ in range(n):
                a = nav(flat_state(obs), goal)
                obs, *_ = env.step(a)
                acts.append(a)
                was_inside, inside = inside, bool(np.linalg.norm(obs["achieved_goal"] - goal) <= radius)
                if inside and not was_inside:  # an arrival (``fixed`` keeps its goal: the ant stays there)
                    reached += 1
                    goal = picker.next_goal(obs["achieved_goal"], goal)
                    inside = inside and o.data_mode == "fixed"
                buf.append(dict(obs, desired_goal=goal.copy()))
                if is_flipped(obs["observation"]):  # a helpless ant: end the episode (timeout), start anew
                    flips += 1
                    break
            observations = {k: np.stack([x[k] for x in buf]).astype(np.float64) for k in buf[0]}
            trajs.append(Trajectory(observations, np.stack(acts),
                                    fixed_goal_reward(observations["achieved_goal"][1:], goal_eval, radius), False))
            t += len(acts)
            if task is not None:
                progress.update(task, completed=t, info=f"{reached} goals, {len(trajs)} episodes, {flips} flipped")
        env.close()
        if task is not None:
            progress.remove_task(task)
        return trajs, {"goals_reached": reached, "episodes": len(trajs), "flipped_episodes": flips}

    def collect(self, spec, steps: int, seed: int, progress=None) -> None:
        o = self.options(spec)
        gate = self.check_gate(spec)
        trajs, stats = joined(collect_in_chunks(spec, steps, seed, self.collect_chunk_steps,
                                                lambda n, s: self.generate(spec, n, s, progress), progress))
        manifest = self.manifest(spec)
        write_minari(
            spec.data.dataset_id, trajs, self.data_env(spec), eval_env=self.raw_eval_env(spec),
            algorithm_name=f"grid BFS waypoints + goal-reaching ant ({manifest.get('algorithm', '?')}), "
                           f"N(0, {o.action_noise}²) action noise",
            description=f"qdffdt-bench local stand-in for D4RL antmaze-{spec.task}: {o.data_mode} goals, rewards "
                        "relabelled for the fixed evaluation goal",
            provenance={"stand_in": True, "stand_in_for": f"antmaze-{spec.task}-v2",
                        "behavior_policy": o.policy_file,
                        "planner": "qdffdt_antmaze.suite:Navigator (grid BFS waypoints, corridor rule)",
                        "action_noise": o.action_noise, "data_mode": o.data_mode,
                        "play_cells": [list(c) for c in o.play_cells], "start_cell": list(o.start_cell),
                        "goal_cell": list(o.goal_cell), "gate_rate": gate, "seed": seed, "steps": steps, **stats},
            ref_min_score=spec.eval.ref_min, ref_max_score=spec.eval.ref_max, seed=seed,
        )


class GoalPicker:
    """Starts and goals of the collector by ``data_mode`` (cells as (row, col); goals as xy of a cell centre)."""

    def __init__(self, maze, o: AntMazeOptions, rng: np.random.Generator):
        self.maze, self.o, self.rng = maze, o, rng
        free = [(r, c) for r, row in enumerate(maze.maze_map) for c, v in enumerate(row) if v != 1]
        self.cells = {"fixed": free, "diverse": free, "play": list(o.play_cells)}[o.data_mode]

    def _xy(self, cell: Cell) -> np.ndarray:
        return np.asarray(self.maze.cell_rowcol_to_xy(np.array(cell)), np.float64)

    def start(self) -> Cell:
        if self.o.data_mode == "fixed":
            return tuple(self.o.start_cell)
        return tuple(self.cells[self.rng.integers(len(self.cells))])

    def goal(self, xy: np.ndarray) -> np.ndarray:
        """A goal cell other than the one ``xy`` is in (``fixed``: the evaluation goal)."""
        if self.o.data_mode == "fixed":
            return self._xy(self.o.goal_cell)
        here = tuple(int(v) for v in self.maze.cell_xy_to_rowcol(np.asarray(xy)))
        options = [c for c in self.cells if c != here]
        return self._xy(options[self.rng.integers(len(options))])

    def next_goal(self, xy: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return goal if self.o.data_mode == "fixed" else self.goal(xy)
