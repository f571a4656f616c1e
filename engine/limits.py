"""A wall-clock bound on a piece of work that has no loop of its own to check a deadline in.

The integrators check a deadline at every step (:func:`bhq.engine.run.run_sim`'s
``time_limit``); a symbolic derivation (SymPy, deriving a user's model on first use) or
the import of a user's model file has no such place.  :func:`wall_clock_limit` bounds
it with ``SIGALRM``: when the time is up the work is abandoned by an exception raised
in the main thread, wherever the interpreter is, and the caller gets one line naming the
limit and how to raise it.

The exception that unwinds the work is a :class:`KeyboardInterrupt`, so that neither a
library's ``except Exception`` nor a loader that turns every other failure of user code
into an error message (:func:`bhq.codegen.models.load_model`) can swallow it.
The alarm repeats every 50 ms until the work is left (one that lands in a finaliser is
swallowed by Python).  Outside the main thread, or where ``setitimer`` does not exist,
there is no bound (a signal can be delivered only to the main thread).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

from bhq.errors import BhqError

__all__ = ["wall_clock_limit", "TimeLimitError"]


class TimeLimitError(BhqError):
    """Work abandoned at its wall-clock limit."""


class _Expired(KeyboardInterrupt):
    """Raised by the alarm inside the bounded work (never seen by the caller)."""


@contextlib.contextmanager
def wall_clock_limit(seconds: float | None, message: str) -> Iterator[None]:
    """Run the ``with`` body for at most ``seconds`` of wall time.

    Parameters
    ----------
    seconds : float or None
        The bound; ``None`` or a non-positive value: no bound.
    message : str
        The one line of the :class:`TimeLimitError` raised when the bound is reached.

    Raises
    ------
    TimeLimitError
        The body ran longer than ``seconds``; it was abandoned.
    """
    usable = (
        seconds is not None
        and seconds > 0
        and hasattr(signal, "setitimer")
        and threading.current_thread() is threading.main_thread()
    )
    if not usable:
        yield
        return
    if signal.getitimer(signal.ITIMER_REAL)[0] > 0:  # an outer bound is running: it rules
        yield
        return

    def expire(signum, frame):  # noqa: ARG001
        # Re-armed first: an alarm that lands in a finaliser (__del__, a weakref callback)
        # is swallowed there as "unraisable", so it must come again until it lands.
        signal.setitimer(signal.ITIMER_REAL, 0.05)
        raise _Expired

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, float(seconds))
    try:
        try:
            yield
        finally:  # disarmed first: an alarm that fires now is still caught below
            signal.setitimer(signal.ITIMER_REAL, 0.0)
    except _Expired:
        raise TimeLimitError(message) from None
    finally:
        signal.signal(signal.SIGALRM, previous)
