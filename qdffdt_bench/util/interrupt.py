"""Ctrl-C that stops work cleanly: the first SIGINT asks the running stage to stop at its next step (the policy
stage checkpoints there first, so nothing of it is lost), a second one stops at once. SIGTERM (a scheduler's
stop, `kill`) and SIGHUP (a closed terminal) are handled as SIGINT is; :func:`last_signal` says which came,
for the exit code (128 + its number, as a shell reports it).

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


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_last: list[int] = [int(signal.SIGINT)]


def requested() -> bool:
    return _requested.is_set()


def last_signal() -> int:
    """The number of the last stop signal the handler received (SIGINT's when none has come)."""
    return _last[0]


def stop(what: str) -> None:
    raise Interrupted(what)


@contextlib.contextmanager
def graceful_interrupt(console: Console | None = None):
    """Install the two-stage handler for SIGINT, SIGTERM and SIGHUP for the duration (nested uses share the
    outermost one)."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is _handler:
        yield
        return
    previous = {s: signal.signal(s, _handler) for s in STOP_SIGNALS}
    _handler.console = console
    _requested.clear()
    _last[0] = int(signal.SIGINT)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _requested.clear()


def _handler(signum: int, frame: FrameType | None) -> None:
    _last[0] = int(signum)
    if _requested.is_set():  # the second Ctrl-C: stop now
        raise KeyboardInterrupt
    _requested.set()
    console = getattr(_handler, "console", None)
    if console is not None:
        console.print(f"[yellow]{signal.Signals(signum).name}: stopping after the current step (checkpointing "
                      "first); Ctrl-C again to stop at once[/yellow]")


@contextlib.contextmanager
def sigterm_as_interrupt():
    """SIGTERM and SIGHUP raise KeyboardInterrupt for the duration, so work stops as at a Ctrl-C (a collection
    keeps its finished chunks and says where; a sweep's driver hands its workers a SIGINT each) instead of the
    process dying without a word. Main thread only, as above."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None):
        _last[0] = int(signum)
        raise KeyboardInterrupt(signal.Signals(signum).name)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
