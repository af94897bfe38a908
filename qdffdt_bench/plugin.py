"""Everything a plugin may use of the core, in one place: the whole public surface for domain plugins.

A plugin (``plugins/``, ``examples/corridor_plugin``, a third party's package) imports from here and from
nowhere else in ``qdffdt_bench`` (``tests/unit/test_imports.py`` holds the in-tree ones to it), so the core's
modules can move without breaking a plugin, and docs/plugins.md documents exactly this list:

- the contract: :class:`Suite` (subclass it), :func:`paper_abbreviation`, and the registry a plugin's
  ``register(registry)`` receives (:class:`Registry`);
- errors to raise, each printed by the CLI as one line: :class:`BenchError`, :class:`DatasetError`,
  :class:`PluginError`, :class:`SpecError`; :func:`fail` ends a plugin command with one;
- data: :class:`Trajectory`, :class:`Dataset`, :class:`DatasetInfo`; :func:`write_minari` (a collector's one way to
  write a dataset), :func:`collect_in_chunks` / :func:`joined` (collection that resumes), :func:`record_episodes`
  (rollouts of a policy), :class:`Source` (a format of the suite's own), :func:`env_name`; :func:`read_npz` /
  :func:`read_npy_stream` (the NumPy reader: headers checked, no pickles); :func:`normalized_score`;
- files: :func:`atomic_write_text` / :func:`atomic_save` (whole or absent), :func:`contained_tempdir`,
  :func:`read_summary`, :func:`load_suite_file`; tables for a plugin's commands: :func:`markdown_table`,
  :func:`to_csv`; :func:`make_progress` (the harness's progress bars);
- behaviour training with stable-baselines3 (the ``behavior`` extra), saved as plain data only:
  :func:`quiet_logger`, :func:`resume`, :func:`checkpoint_counters`, :func:`save_buffer`, :func:`read_buffer`,
  :func:`save_vecnormalize`, :func:`restore_vecnormalize`.
"""

from __future__ import annotations

from typing import NoReturn

from .contract.registry import Registry
from .contract.suite import Suite, paper_abbreviation
from .data.chunks import collect_in_chunks, joined
from .data.minari_io import write_minari
from .data.npy_io import read_npy_stream, read_npz
from .data.rollouts import record_episodes
from .data.sb3_state import (
    checkpoint_counters,
    quiet_logger,
    read_buffer,
    restore_vecnormalize,
    resume,
    save_buffer,
    save_vecnormalize,
)
from .data.sources import Source
from .data.task_check import env_name
from .data.trajectories import Dataset, DatasetInfo, Trajectory
from .run.scores import normalized_score
from .specs import load_suite_file
from .store.runs import read_summary
from .util.errors import BenchError, DatasetError, PluginError, SpecError
from .util.files import atomic_save, atomic_write_text, contained_tempdir
from .util.progress import make_progress


def fail(exc: BenchError) -> NoReturn:
    """End a plugin's command with ``exc`` as the CLI's one red line (exit code 2)."""
    from .cli import fail as cli_fail

    cli_fail(exc)
    raise SystemExit(2)  # cli.fail exits; this line only tells the type checker so


def markdown_table(rows: list[dict]) -> str:
    """A Markdown table of string-valued rows, as ``report``'s (the columns: the first row's keys)."""
    from .report.tables import markdown_table as table

    return table(rows)


def to_csv(rows: list[dict]) -> str:
    """CSV text of rows, as ``report`` writes them."""
    from .report.tables import to_csv as csv

    return csv(rows)


__all__ = [
    "BenchError", "Dataset", "DatasetError", "DatasetInfo", "PluginError", "Registry", "Source", "SpecError", "Suite",
    "Trajectory", "atomic_save", "atomic_write_text", "checkpoint_counters", "collect_in_chunks", "contained_tempdir",
    "env_name", "fail", "joined", "load_suite_file", "make_progress", "markdown_table", "normalized_score",
    "paper_abbreviation", "quiet_logger", "read_buffer", "read_npy_stream", "read_npz", "read_summary",
    "record_episodes", "restore_vecnormalize", "resume", "save_buffer", "save_vecnormalize", "to_csv",
    "write_minari",
]
