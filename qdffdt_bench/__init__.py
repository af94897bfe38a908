"""qdffdt-bench: one QDFFDT core, its ablations, and domain plugins.

    from qdffdt_bench import train, load

Importing this package loads no plugins and no torch (docs/design.md §5): ``train`` and ``load`` are
imported from :mod:`qdffdt_bench.run.api` on first use, and plugins are loaded by the registry when a
suite is first asked for.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported lazily (__getattr__): ``import qdffdt_bench`` stays light
    from .run.api import load, train

__version__ = "0.1.0"
__all__ = ["train", "load"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from .run import api

        return getattr(api, name)
    raise AttributeError(f"module 'qdffdt_bench' has no attribute {name!r}")
