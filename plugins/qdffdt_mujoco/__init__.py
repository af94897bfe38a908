"""MuJoCo locomotion (issue 4, in progress): SAC behaviour policies trained by us (``behavior``), an
SB3-free loader of the committed actors (``policy``) and the suite (``suite``).
"""

from __future__ import annotations


def register(registry) -> None:
    registry.suites.add("mujoco", "qdffdt_mujoco.suite:MujocoSuite")
