"""A waypoint planner on the maze grid and a PD controller (the D4RL/Minari maze behaviour, docs/design.md §3).

The planner runs a breadth-first search from the goal cell over free cells (4-connected) and
steers towards the centre of the next cell on a shortest path; inside the goal cell it steers at
the goal itself. The controller is a = kp·(waypoint − pos) − kd·vel + N(0, σ²), clipped to [-1, 1]
(kp = 10, kd = 1, σ = 0.5 for maze2d, as D4RL/Minari).
"""

from __future__ import annotations

from collections import deque
from functools import cache

import numpy as np


def cell_centre(maze_map: list[list], cell: tuple[int, int], scaling: float) -> np.ndarray:
    """Centre of grid cell (row, col) in gymnasium-robotics' maze frame, without building the env:
    ((c + ½)·s − W·s/2, H·s/2 − (r + ½)·s) for an H × W map with cells of side s (``maze_size_scaling``:
    1 for PointMaze, 4 for AntMaze)."""
    height, width = len(maze_map), len(maze_map[0])
    r, c = cell
    return np.array([(c + 0.5) * scaling - width * scaling / 2, height * scaling / 2 - (r + 0.5) * scaling])


def cell_errors(env_id: str, maze_map: list[list], named: tuple[tuple[str, list], ...]) -> list[str]:
    """One message per spec cell that is outside the map or a wall, naming the option and the cell:
    ``named`` = ((option name, [(row, col), ...]), ...)."""
    errors = []
    for field, cells in named:
        for r, c in cells:
            if not (0 <= r < len(maze_map) and 0 <= c < len(maze_map[0])):
                errors.append(f"options.{field}: {[r, c]} is outside the {len(maze_map)}×{len(maze_map[0])} maze "
                              f"of {env_id}")
            elif maze_map[r][c] == 1:
                errors.append(f"options.{field}: {[r, c]} is a wall of {env_id}")
    return errors


class GridPlanner:
    def __init__(self, maze_map: list[list]):
        self.free = np.array([[c != 1 for c in row] for row in maze_map], dtype=bool)
        self.cells = [tuple(c) for c in np.argwhere(self.free)]

    @cache  # noqa: B019 - one planner per maze, a handful of goal cells
    def distances(self, goal: tuple[int, int]) -> np.ndarray:
        """BFS distance (in cells) from every cell to ``goal``; -1 for walls/unreachable."""
        dist = np.full(self.free.shape, -1, dtype=np.int64)
        dist[goal] = 0
        queue = deque([goal])
        while queue:
            r, c = queue.popleft()
            for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                n = (r + dr, c + dc)
                if 0 <= n[0] < dist.shape[0] and 0 <= n[1] < dist.shape[1] and self.free[n] and dist[n] < 0:
                    dist[n] = dist[r, c] + 1
                    queue.append(n)
        return dist

    def next_cell(self, cell: tuple[int, int], goal: tuple[int, int]) -> tuple[int, int]:
        dist = self.distances(goal)
        if cell == goal or dist[cell] < 0:
            return goal
        r, c = cell
        options = [(r + dr, c + dc) for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1))]
        return min((n for n in options if 0 <= n[0] < dist.shape[0] and 0 <= n[1] < dist.shape[1]
                    and dist[n] >= 0), key=lambda n: dist[n])


class WaypointController:
    """Steers a point (or, for antmaze, a goal-reaching policy) along the planner's waypoints.

    Args:
        maze: the gymnasium-robotics ``Maze`` (for cell ↔ xy conversion).
    """

    def __init__(self, maze, noise: float, rng: np.random.Generator, kp: float = 10.0, kd: float = 1.0):
        self.maze, self.noise, self.rng, self.kp, self.kd = maze, noise, rng, kp, kd
        self.planner = GridPlanner(maze.maze_map)

    def cell(self, xy: np.ndarray) -> tuple[int, int]:
        r, c = self.maze.cell_xy_to_rowcol(np.asarray(xy))
        return int(r), int(c)

    def waypoint(self, pos: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
        here, goal = self.cell(pos), self.cell(goal_xy)
        if here == goal:
            return np.asarray(goal_xy, dtype=np.float64)
        return self.maze.cell_rowcol_to_xy(np.array(self.planner.next_cell(here, goal)))

    def __call__(self, pos: np.ndarray, vel: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
        a = self.kp * (self.waypoint(pos, goal_xy) - pos) - self.kd * vel
        if self.noise:
            a = a + self.noise * self.rng.normal(size=a.shape)
        return np.clip(a, -1.0, 1.0).astype(np.float32)
