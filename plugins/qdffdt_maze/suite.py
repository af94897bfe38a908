"""Maze2D: PointMaze_{UMaze, Medium, Large}-v3 with D4RL's fixed evaluation goals (docs/design.md §3).

- **Evaluation**: the D4RL goal cell of each maze ("G" in the map), random free start cells, a
  continuing task (the ball may stay at the goal and keep collecting reward), horizons 300 / 600 /
  800; reward 1 at every step within ``goal_radius`` (0.5, as D4RL) of the goal cell's centre;
  normalised with the D4RL reference scores.
- **Behaviour data** (our stand-in for D4RL's): the grid planner + PD controller with N(0, 0.5)
  action noise drives to random goals in a continuing task (no resets at goals). An episode is cut
  when a goal is reached (as Minari's pointmaze datasets do) or after ``max_episode_steps``.
  Rewards are relabelled for the fixed evaluation goal, as D4RL did — the policy is not goal
  conditioned, so reaching the evaluation goal from the data is a stitching problem.
- Observations are the 4-d ``observation`` (x, y, vx, vy), as in D4RL. ``postprocess`` applies the
  same relabelling to any source, so real Minari ``D4RL/pointmaze/*`` datasets (whose rewards
  follow their random goals) are scored by the fixed-goal rule too.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from qdffdt_bench.plugin import Trajectory, collect_in_chunks, joined, normalized_score, write_minari
from qdffdt_gridmaze.base import GridMazeSuite, make_maze_env
from qdffdt_gridmaze.planner import WaypointController, cell_centre


class MazeOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    env_id: str
    """gymnasium-robotics env id."""
    goal_cell: tuple[int, int]
    """(row, col) of the D4RL evaluation goal in the maze map."""
    goal_radius: float = Field(gt=0)
    """Sparse reward: 1 within this distance of the goal cell's centre."""
    action_noise: float = Field(ge=0)
    """Std of the behaviour controller's Gaussian action noise."""
    max_episode_steps: int = Field(gt=0)
    """Collector: cut an episode after this many steps without reaching its goal."""
    behavior_episodes: int = Field(gt=0)
    """Episodes for the behaviour policy's own score on the evaluation env."""
    hdf5_frame: Literal["d4rl", "gymnasium"]
    """Coordinates of flat HDF5 observations: D4RL's (x, y) = (row, col) of the maze grid, or
    gymnasium-robotics' centred frame. ``d4rl`` files are converted on load."""


def fixed_goal_reward(pos: np.ndarray, goal_xy: np.ndarray, radius: float) -> np.ndarray:
    """r = 1[‖pos − goal‖ ≤ radius] (D4RL's sparse maze2d reward for the fixed target)."""
    return (np.linalg.norm(np.asarray(pos) - goal_xy, axis=-1) <= radius).astype(np.float32)


def d4rl_to_gymnasium(obs: np.ndarray, height: int, width: int, scaling: float = 1.0) -> np.ndarray:
    """D4RL maze2d observations (x, y, vx, vy) with (x, y) = (row, col) of the grid → gymnasium-robotics'
    frame, whose cell (r, c) centre is ((c + 0.5)·s − W·s/2, H·s/2 − (r + 0.5)·s)."""
    out = np.empty_like(obs)
    out[..., 0] = (obs[..., 1] + 0.5) * scaling - width * scaling / 2
    out[..., 1] = height * scaling / 2 - (obs[..., 0] + 0.5) * scaling
    out[..., 2], out[..., 3] = obs[..., 3], -obs[..., 2]
    return out


class FixedGoalEnv(gym.Wrapper):
    """Flattens the dict observation to ``observation`` and rewards the fixed goal."""

    def __init__(self, env: gym.Env, goal_xy: np.ndarray, radius: float):
        super().__init__(env)
        self.goal_xy, self.radius = goal_xy, radius
        box = env.observation_space["observation"]
        self.observation_space = gym.spaces.Box(box.low.astype(np.float32), box.high.astype(np.float32), box.shape,
                                                np.float32)

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        return obs["observation"].astype(np.float32), info

    def step(self, action):
        obs, _, term, trunc, info = self.env.step(action)
        r = float(fixed_goal_reward(obs["achieved_goal"], self.goal_xy, self.radius))
        info = dict(info, success=r > 0)
        return obs["observation"].astype(np.float32), r, term, trunc, info


class Maze2DSuite(GridMazeSuite):
    name = "maze2d"
    spec_path = Path(__file__).with_name("maze2d.toml")  # the plugin's package data
    options_model = MazeOptions
    # behavior_episodes and hdf5_frame do not shape collected data
    dataset_options = ("env_id", "goal_cell", "goal_radius", "action_noise", "max_episode_steps")
    paper_domain = "Maze2D"
    collect_chunk_steps = 100_000  # chunks that survive a stop (qdffdt_bench.data.chunks)

    def spec_cells(self, o: MazeOptions):
        return (("goal_cell", [o.goal_cell]),)

    def marked_cells(self, spec) -> dict[str, tuple[int, int]]:
        return {"g": tuple(self.options(spec).goal_cell)}

    # -------------------------------------------------------------------- environments
    def eval_map(self, o: MazeOptions) -> list[list]:
        m = self.base_map(o.env_id)
        r, c = o.goal_cell
        if m[r][c] == 1:
            raise ValueError(f"options.goal_cell {o.goal_cell} is a wall of {o.env_id}")
        m[r][c] = "G"
        return m

    def raw_eval_env(self, spec, render_mode: str | None = None) -> gym.Env:
        o = self.options(spec)
        return make_maze_env(o.env_id, maze_map=self.eval_map(o), continuing_task=True, reset_target=False,
                        max_episode_steps=spec.eval.horizon, render_mode=render_mode)

    def goal_xy(self, spec) -> np.ndarray:
        """Centre of the evaluation goal cell (PointMaze cells are 1 × 1)."""
        o = self.options(spec)
        return cell_centre(self.base_map(o.env_id), o.goal_cell, 1.0)

    def make_env(self, spec, render_mode=None) -> gym.Env:
        return FixedGoalEnv(self.raw_eval_env(spec, render_mode), self.goal_xy(spec), self.options(spec).goal_radius)

    def obs_transform(self, spec):
        # Minari stores the dict observation; D4RL HDF5 files hold the flat 4-d one in D4RL's frame
        o = self.options(spec)
        height, width = np.array(self.base_map(o.env_id)).shape

        def transform(obs):
            if isinstance(obs, dict):
                return np.asarray(obs["observation"], dtype=np.float32)
            obs = np.asarray(obs, dtype=np.float32)
            if o.hdf5_frame == "gymnasium":
                return obs
            return d4rl_to_gymnasium(obs, height, width)

        return transform

    def postprocess(self, spec, dataset):
        """Relabel every transition's reward for the fixed evaluation goal: r_t = 1[‖pos_{t+1} − g‖ ≤ 0.5]."""
        goal, radius = self.goal_xy(spec), self.options(spec).goal_radius
        for t in dataset.trajectories:
            t.rewards = fixed_goal_reward(t.observations[1:, :2], goal, radius)
        return dataset

    # -------------------------------------------------------------------- behaviour data
    def collect(self, spec, steps: int, seed: int, progress=None) -> None:
        o = self.options(spec)
        trajs, goals_reached = joined(collect_in_chunks(spec, steps, seed, self.collect_chunk_steps,
                                                        lambda n, s: self.generate(spec, n, s, progress), progress))
        write_minari(
            spec.data.dataset_id, trajs, make_maze_env(o.env_id, continuing_task=True, reset_target=True),
            eval_env=self.raw_eval_env(spec), algorithm_name="grid BFS waypoints + PD controller, N(0, 0.5) noise",
            description=f"qdffdt-bench local stand-in for D4RL maze2d-{spec.task}: random goals, rewards "
                        "relabelled for the fixed evaluation goal",
            provenance={"stand_in": True, "stand_in_for": f"maze2d-{spec.task}-v1",
                        "behavior_policy": "qdffdt_gridmaze.planner:WaypointController", "action_noise": o.action_noise,
                        "seed": seed, "steps": steps, "goals_reached": goals_reached, "episodes": len(trajs)},
            ref_min_score=spec.eval.ref_min, ref_max_score=spec.eval.ref_max, seed=seed,
        )

    def generate(self, spec, steps: int, seed: int, progress=None) -> tuple[list[Trajectory], int]:
        """``steps`` environment steps of the behaviour policy: (trajectories with dict observations, goals
        reached). Deterministic given ``seed``."""
        o = self.options(spec)
        rng = np.random.default_rng(seed)
        env = make_maze_env(o.env_id, continuing_task=True, reset_target=True, max_episode_steps=steps + 1)
        ctrl = WaypointController(env.unwrapped.maze, o.action_noise, rng)
        goal, radius = self.goal_xy(spec), o.goal_radius
        obs, _ = env.reset(seed=seed)
        trajs, goals_reached = [], 0
        buf = {"obs": [obs], "act": []}
        task = progress.add_task(f"collect maze2d/{spec.task}", total=steps, info="") if progress else None

        def close_episode() -> None:
            keys = obs.keys()
            observations = {k: np.stack([x[k] for x in buf["obs"]]).astype(np.float64) for k in keys}
            trajs.append(Trajectory(observations, np.stack(buf["act"]),
                                    fixed_goal_reward(observations["achieved_goal"][1:], goal, radius), False))

        for t in range(steps):
            a = ctrl(obs["observation"][:2], obs["observation"][2:], obs["desired_goal"])
            obs, _, _, _, info = env.step(a)
            buf["obs"].append(obs)
            buf["act"].append(a)
            goals_reached += bool(info.get("success", False))
            if info.get("success", False) or len(buf["act"]) >= o.max_episode_steps or t == steps - 1:
                close_episode()
                buf = {"obs": [obs], "act": []}
            if task is not None and (t % 1000 == 0 or t == steps - 1):
                progress.update(task, completed=t + 1, info=f"{goals_reached} goals, {len(trajs)} episodes")
        env.close()
        if task is not None:
            progress.remove_task(task)
        return trajs, goals_reached

    def behavior_score(self, spec) -> dict[str, float]:
        """The data's behaviour policy (noisy planner to random goals, continuing) run on the evaluation env,
        and the same controller steering to the evaluation goal (≈ D4RL's expert), both normalised."""
        o = self.options(spec)
        key = (o, spec.eval.horizon, spec.eval.ref_min, spec.eval.ref_max)  # not the variant: same for all
        if key not in self._behavior:
            rets = {"behavior": [], "planner_to_goal": []}
            for mode in rets:
                rng = np.random.default_rng(12345)
                env = self.make_env(spec)
                maze = env.unwrapped.maze
                ctrl = WaypointController(maze, o.action_noise, rng)
                free = ctrl.planner.cells
                for ep in range(o.behavior_episodes):
                    obs, _ = env.reset(seed=10_000 + ep)
                    target = self._random_goal(maze, free, rng) if mode == "behavior" else self.goal_xy(spec)
                    total = 0.0
                    for _ in range(spec.eval.horizon):
                        obs, r, term, trunc, _ = env.step(ctrl(obs[:2], obs[2:], target))
                        total += r
                        if mode == "behavior" and np.linalg.norm(obs[:2] - target) <= 0.45:
                            target = self._random_goal(maze, free, rng)
                        if term or trunc:
                            break
                    rets[mode].append(total)
                env.close()
            self._behavior[key] = {m: float(normalized_score(np.mean(v), spec.eval.ref_min, spec.eval.ref_max))
                                   for m, v in rets.items()}
        return self._behavior[key]

    @staticmethod
    def _random_goal(maze, free, rng) -> np.ndarray:
        cell = free[rng.integers(len(free))]
        return maze.cell_rowcol_to_xy(np.array(cell)) + rng.uniform(-0.25, 0.25, size=2) * maze.maze_size_scaling

    def reach_rate(self, spec, episodes: int, seed: int = 0) -> float:
        """Fraction of episodes in which the noisy controller reaches a random goal from a random start
        within the evaluation horizon (the collector's success rate)."""
        o = self.options(spec)
        env = make_maze_env(o.env_id, continuing_task=False, max_episode_steps=spec.eval.horizon)
        ctrl = WaypointController(env.unwrapped.maze, o.action_noise, np.random.default_rng(seed))
        hits = 0
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            for _ in range(spec.eval.horizon):
                obs, _, term, trunc, info = env.step(ctrl(obs["observation"][:2], obs["observation"][2:],
                                                          obs["desired_goal"]))
                if term or trunc:
                    hits += bool(info.get("success", term))
                    break
        env.close()
        return hits / episodes
