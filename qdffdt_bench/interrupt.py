"""Ctrl-C that stops work cleanly: the first SIGINT asks the running stage to stop at its next step (the policy
stage checkpoints there first, so nothing of it is lost), a second one stops at once.

    with graceful_interrupt(console):
        ...  # long work that polls requested() between steps and calls stop() when it is set

Outside the main thread (where Python cannot install signal handlers) it does nothing: Ctrl-C then raises
KeyboardInterrupt wherever the code is, as usual, and a run resumes from its last checkpoint.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from types import FrameType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rich.console import Console

_requested = threading.Event()


class Interrupted(KeyboardInterrupt):
    """Raised by :func:`stop` once the work has saved what it must (a KeyboardInterrupt: everything that lets
    Ctrl-C through lets this through too)."""


def requested() -> bool:
    return _requested.is_set()


def stop(what: str) -> None:
    raise Interrupted(what)


@contextlib.contextmanager
def graceful_interrupt(console: Console | None = None):
    """Install the two-stage SIGINT handler for the duration (nested uses share the outermost one)."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is _handler:
        yield
        return
    previous = signal.signal(signal.SIGINT, _handler)
    _handler.console = console
    _requested.clear()
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _requested.clear()


def _handler(signum: int, frame: FrameType | None) -> None:
    if _requested.is_set():  # the second Ctrl-C: stop now
        raise KeyboardInterrupt
    _requested.set()
    console = getattr(_handler, "console", None)
    if console is not None:
        console.print("[yellow]interrupted: stopping after the current step (checkpointing first); Ctrl-C again to "
                      "stop at once[/yellow]")


@contextlib.contextmanager
def sigterm_as_interrupt():
    """SIGTERM raises KeyboardInterrupt for the duration, so work stops as at a Ctrl-C (a collection keeps its
    finished chunks and says where) instead of the process dying without a word. Main thread only, as above."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None):
        raise KeyboardInterrupt("SIGTERM")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
