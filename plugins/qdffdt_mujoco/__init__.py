"""MuJoCo locomotion: SAC behaviour policies trained by us (``behavior``), an SB3-free loader of the
committed actors (``policy``), the suite (``suite``) and its own commands (``commands``:
``qdffdt-bench mujoco behavior train | export-replay``).
"""

from __future__ import annotations


def register(registry) -> None:
    registry.suites.add("mujoco", "qdffdt_mujoco.suite:MujocoSuite")
    registry.commands.add("mujoco", "qdffdt_mujoco.commands:app")
