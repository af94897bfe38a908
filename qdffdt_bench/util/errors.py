"""Errors the harness raises on bad input; each renders as one line naming what was wrong."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class BenchError(Exception):
    """Base class: a user-facing error whose ``str`` is the whole message."""


class SpecError(BenchError):
    """A spec file failed to parse or validate. ``lines`` holds one line per error."""

    def __init__(self, lines: list[str]):
        self.lines = lines
        super().__init__("\n".join(lines))


class PluginError(BenchError):
    """A plugin failed to load or registered something it may not."""


class DatasetError(BenchError):
    """A dataset is missing or malformed."""


class UnknownNameError(BenchError, KeyError):
    """An unknown suite/task/variant/encoder name, with close-match suggestions."""

    def __init__(self, kind: str, name: str, known: Iterable[str], owner: str | None = None):
        """``owner``: what holds the names, e.g. "suite 'antmaze'" → "suite 'antmaze' has no task 'umze'"."""
        known = sorted(known)
        close = difflib.get_close_matches(name, known, n=3, cutoff=0.5)
        hint = f" Did you mean: {', '.join(close)}?" if close else ""
        what = f"{owner} has no {kind} '{name}'" if owner else f"unknown {kind} '{name}'"
        super().__init__(f"{what}.{hint} Known: {', '.join(known) or '(none)'}")

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]
