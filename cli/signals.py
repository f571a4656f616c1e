"""SIGINT and SIGTERM end a command cleanly: one line, exit 130 / 143, nothing half-written.

Both signals raise :class:`KeyboardInterrupt` in the main thread, so every ``finally``
block runs (a run folder being written is abandoned and its temporary folder removed;
a sweep's worker processes are terminated); a further signal while that clean-up runs
is ignored.  The few steps that must not be cut in two (swapping a run folder in) block
both signals meanwhile (:mod:`bhq.engine.run.folders`).  NumPy's floating-point warnings are
silenced: the engine checks every non-finite value itself and says what happened.
"""

from __future__ import annotations

import contextlib
import signal
import warnings
from collections.abc import Iterator
from dataclasses import dataclass

__all__ = ["interruptible", "Stop", "keep"]


@dataclass
class Stop:
    """Which signal ended the command (empty while none did), and what it kept."""

    reason: str = ""
    code: int = 0
    kept: str = ""


_ACTIVE: list[Stop] = []


def keep(text: str) -> None:
    """Say what an interrupted command leaves behind (printed instead of "nothing of this
    run was written")."""
    if _ACTIVE:
        _ACTIVE[-1].kept = text


@contextlib.contextmanager
def interruptible() -> Iterator[Stop]:
    """Install the handlers for the duration of a command."""
    stop = Stop()

    def handler(signum, frame):  # noqa: ARG001
        if stop.reason:  # a second signal (Ctrl-C pressed again) must not break the clean-up
            return
        name = signal.Signals(signum).name
        stop.reason, stop.code = f"interrupted by {name}", 128 + signum
        raise KeyboardInterrupt

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread (a test calling main())
            pass
    _ACTIVE.append(stop)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            yield stop
    finally:
        _ACTIVE.remove(stop)
        for sig, old in previous.items():
            signal.signal(sig, old)
