"""The one progress display of the harness, shared by training, evaluation and collectors.

On a terminal: rich's live bars. Otherwise (output redirected to a file, CI, a cluster job's log):
:class:`LineProgress`, plain lines with the same information — phase, step/N, the latest loss or
score, elapsed time and ETA — when a phase starts, every ``QDFFDT_BENCH_PROGRESS_EVERY`` seconds
(default 30) and when it ends.
"""

from __future__ import annotations

import os
import time
from typing import Any, Protocol

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    Task,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

EVERY_ENV = "QDFFDT_BENCH_PROGRESS_EVERY"


class ProgressDisplay(Protocol):
    """What the harness (training, evaluation, collectors) asks of a progress display: what
    :func:`make_progress` returns, rich's bars or :class:`LineProgress`. Extra keywords are a task's fields
    (``info=``; ``quiet=`` for LineProgress)."""

    def add_task(self, description: str, *, total: float | None = ..., completed: float = ...,
                 **fields: Any) -> TaskID: ...

    def update(self, task_id: TaskID, *, advance: float | None = ..., completed: float | None = ...,
               **fields: Any) -> None: ...

    def remove_task(self, task_id: TaskID) -> None: ...


def make_progress(console: Console | None = None, every: float | None = None) -> _Bars | LineProgress:
    """rich bars on a terminal, :class:`LineProgress` otherwise (a line every ``every`` seconds at most; default
    ``$QDFFDT_BENCH_PROGRESS_EVERY`` or 30; 0: a line at every update, e.g. each episode of ``evaluate``)."""
    console = console or Console()
    if not console.is_terminal:
        return LineProgress(console, float(os.environ.get(EVERY_ENV, "30")) if every is None else every)
    return _Bars(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(), EtaColumn(), console=console, transient=True,
    )


class _Bars(Progress):
    """rich's Progress, remembering where each task started (a resumed run's bar starts at its checkpoint)."""

    def add_task(self, description: str, start: bool = True, total: float | None = 100.0, completed: float = 0,
                 visible: bool = True, **fields: Any) -> TaskID:
        # rich annotates ``completed`` as int but keeps it as a float (a task's completed steps are floats)
        return super().add_task(description, start, total, completed, visible,  # pyright: ignore[reportArgumentType]
                                started_at=completed, **fields)


class EtaColumn(TimeRemainingColumn):
    """rich's ETA, which rests on the updates of the last 30 s only: a bar that moves once per run (the overall
    "runs 2/3" of a suite) has none and showed ``-:--:--`` to the end. Then: the mean time per step so far."""

    def render(self, task: Task) -> Text:
        done = task.completed - task.fields.get("started_at", 0)
        if task.time_remaining is None and task.total and task.elapsed and 0 < done and task.completed < task.total:
            return Text(hms(task.elapsed / done * (task.total - task.completed)), style="progress.remaining")
        return super().render(task)


def num(x: float | None, fmt: str = ".1f") -> str:
    """A number as printed to the user; a dash where there is none (a task without a behaviour or data score)."""
    return "—" if x is None else format(x, fmt)


def hms(seconds: float) -> str:
    """h:mm:ss"""
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class _Task:
    def __init__(self, description: str, total: float | None, completed: float, info: str, quiet: bool):
        self.description, self.total, self.completed, self.info = description, total, completed, info
        self.quiet = quiet
        self.start, self.start_completed, self.last_print = time.time(), completed, time.time()
        self.printed: tuple | None = None  # (completed, info) of the last line printed


class LineProgress:
    """The part of ``rich.progress.Progress``'s API the harness uses, printing plain lines."""

    def __init__(self, console: Console, every: float = 30.0):
        self.console, self.every = console, every
        self.tasks: dict[int, _Task] = {}
        self._next = 0

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def add_task(self, description: str, total: float | None = None, completed: float = 0, info: str = "",
                 quiet: bool = False, **_: Any) -> TaskID:
        """``quiet``: no start and end lines, only the periodic ones (short sub-phases such as evaluations)."""
        tid, self._next = TaskID(self._next), self._next + 1
        self.tasks[tid] = _Task(description, total, completed, info, quiet)
        if not quiet:
            self._print(self.tasks[tid])
        return tid

    def update(self, task_id: int, advance: float | None = None, completed: float | None = None,
               info: str | None = None, **_: Any) -> None:
        t = self.tasks[task_id]
        if completed is not None:
            t.completed = completed
        if advance:
            t.completed += advance
        if info is not None:
            t.info = info
        if time.time() - t.last_print >= self.every:
            self._print(t)

    def advance(self, task_id: int, advance: float = 1) -> None:
        self.update(task_id, advance=advance)

    def remove_task(self, task_id: int) -> None:
        """The task's last line, unless the line just printed already says it (the final update's)."""
        t = self.tasks.pop(task_id)
        if not t.quiet and t.printed != (t.completed, t.info):
            self._print(t)

    def _print(self, t: _Task) -> None:
        t.last_print, t.printed = time.time(), (t.completed, t.info)
        elapsed = t.last_print - t.start
        parts = [t.description]
        if t.total:
            parts.append(f"{t.completed:.0f}/{t.total:.0f}")
        if t.info:
            parts.append(t.info)
        parts.append(f"elapsed {hms(elapsed)}")
        done = t.completed - t.start_completed
        if t.total and 0 < done and t.completed < t.total:
            parts.append(f"ETA {hms(elapsed / done * (t.total - t.completed))}")
        self.console.print("  ".join(parts), highlight=False, soft_wrap=True)
