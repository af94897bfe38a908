"""Kitchen (FrankaKitchen-v1; D4RL's complete / partial / mixed) as a qdffdt-bench plugin.

``control`` is the scripted demonstrator (a Jacobian end-effector controller and one waypoint plan
per subtask) that stands in for D4RL's human teleoperation; ``suite`` runs it to collect D4RL-style
data and evaluates as D4RL does.
"""

from __future__ import annotations


def register(registry) -> None:
    # its simulator is the [kitchen] extra's: without it the suite is listed and says how to install it
    registry.requires(("gymnasium_robotics", "mujoco"),
                      'pip install "qdffdt-bench[kitchen]" (in a clone: pip install -e ".[kitchen]")')
    registry.suites.add("kitchen", "qdffdt_kitchen.suite:KitchenSuite")
