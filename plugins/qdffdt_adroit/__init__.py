"""Adroit pen (D4RL's pen-human and pen-cloned) as a qdffdt-bench plugin.

``mpc`` is the sampling-based model-predictive demonstrator that stands in for D4RL's human
teleoperation (it plans with MuJoCo itself); ``bc`` is the behaviour-cloning policy behind
``cloned``; ``suite`` evaluates as D4RL does and collects the datasets.
"""

from __future__ import annotations


def register(registry) -> None:
    # its simulator is the [adroit] extra's: without it the suite is listed and says how to install it
    registry.requires(("gymnasium_robotics", "mujoco"),
                      'pip install "qdffdt-bench[adroit]" (in a clone: pip install -e ".[adroit]")')
    registry.suites.add("adroit", "qdffdt_adroit.suite:AdroitSuite")
    registry.commands.add("adroit", "qdffdt_adroit.commands:app")
