"""What the maze suites on gymnasium-robotics' grid mazes share (Maze2D's PointMaze, AntMaze)."""

from __future__ import annotations

import gymnasium as gym

from qdffdt_bench.resources import spec_path
from qdffdt_bench.suite import Suite

from .planner import cell_errors


class GridMazeSuite(Suite):
    """Registers gymnasium-robotics' envs, reads an env's grid, and checks a spec's env id and cells.

    Subclasses set ``name``/``options_model`` (with an ``env_id`` option) and say which cells a spec
    names (``spec_cells``)."""

    def __init__(self) -> None:
        import gymnasium_robotics

        self.spec_path = spec_path(self.name)
        gym.register_envs(gymnasium_robotics)
        self._behavior: dict[tuple, dict] = {}  # behaviour scores, per options (the same for every variant)

    @staticmethod
    def base_map(env_id: str) -> list[list[int]]:
        """The env's maze grid as 0 (free) / 1 (wall), whatever start/goal marks its registration carries."""
        return [[1 if c == 1 else 0 for c in row] for row in gym.spec(env_id).kwargs["maze_map"]]

    def spec_cells(self, options) -> tuple[tuple[str, list], ...]:
        """((option name, [(row, col), ...]), ...): the cells a spec names, each checked against the grid."""
        return ()

    def check(self, spec) -> list[str]:
        o = self.options(spec)
        if o.env_id not in gym.registry:
            return [f"options.env_id: {o.env_id!r} is not a registered gymnasium env"]
        return cell_errors(o.env_id, self.base_map(o.env_id), self.spec_cells(o))
