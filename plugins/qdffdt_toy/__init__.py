"""The stitching toy of the paper's §2 (Fig. 2, Table 1) as a qdffdt-bench plugin.

Registered through the entry point ``toy = "qdffdt_toy:register"``, exactly as a third-party
plugin would be.
"""

from __future__ import annotations


def register(registry) -> None:
    registry.suites.add("toy", "qdffdt_toy.suite:ToySuite")
    registry.commands.add("toy", "qdffdt_toy.commands:app")
