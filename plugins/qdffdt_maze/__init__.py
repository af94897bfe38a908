"""The Maze2D suite (PointMaze umaze / medium / large) as a qdffdt-bench plugin.

``qdffdt_gridmaze.planner`` (grid BFS + waypoint PD controller, shared with AntMaze) drives the behaviour
data; ``qdffdt_gridmaze.base`` is the suite base both maze plugins build on.
"""

from __future__ import annotations


def register(registry) -> None:
    # its simulator is the [maze] extra's: without it the suite is listed and says how to install it
    registry.requires(("gymnasium_robotics", "mujoco"),
                      'pip install "qdffdt-bench[maze]" (in a clone: pip install -e ".[maze]")')
    registry.suites.add("maze2d", "qdffdt_maze.suite:Maze2DSuite")
