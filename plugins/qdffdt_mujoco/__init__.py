"""MuJoCo locomotion: SAC behaviour policies trained by us (``behavior``), an SB3-free loader of the
committed actors (``policy``), the suite (``suite``) and its own commands (``commands``:
``qdffdt-bench mujoco behavior train | export-replay``).
"""

from __future__ import annotations


def register(registry) -> None:
    # its simulator is the [mujoco] extra's: without it the suite is listed and says how to install it
    registry.requires(("mujoco",),
                      'pip install "qdffdt-bench[mujoco]" (in a clone: pip install -e ".[mujoco]")')
    registry.suites.add("mujoco", "qdffdt_mujoco.suite:MujocoSuite")
    registry.commands.add("mujoco", "qdffdt_mujoco.commands:app")
