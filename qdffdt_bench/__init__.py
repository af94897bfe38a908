"""qdffdt-bench: one QDFFDT core, its ablations, and domain plugins.

Importing this package loads no plugins (DESIGN §5); the CLI and runner call
:func:`qdffdt_bench.registry.load_plugins` when they need them.
"""

__version__ = "0.1.0"
