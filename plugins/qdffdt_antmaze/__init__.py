"""AntMaze (umaze / medium / large, D4RL's six datasets) as a qdffdt-bench plugin.

``ant`` is the goal-reaching ant (heading-free features, the open-ground training env, an SB3-free
actor); ``behavior`` trains it with stable-baselines3 and measures it; ``suite`` drives it along the
shared grid planner's (``qdffdt_gridmaze.planner``) waypoints to collect D4RL-style data; ``commands`` mounts
``qdffdt-bench antmaze behavior train | select | gate``.
"""

from __future__ import annotations


def register(registry) -> None:
    # its simulator is the [maze] extra's: without it the suite is listed and says how to install it
    registry.requires(("gymnasium_robotics", "mujoco"),
                      'pip install "qdffdt-bench[maze]" (in a clone: pip install -e ".[maze]")')
    registry.suites.add("antmaze", "qdffdt_antmaze.suite:AntMazeSuite")
    registry.commands.add("antmaze", "qdffdt_antmaze.commands:app")
