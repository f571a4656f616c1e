"""A wall-clock bound on a piece of work that has no loop of its own to check a deadline in.

The integrators check a deadline at every step (:func:`bhq.engine.run.simulate.run_sim`'s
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

An alarm cannot stop user code that never returns to the interpreter (a loop inside C,
``sum(itertools.repeat(0))``) nor code that ends the process (``os._exit``).  Such work
runs in a forked child instead (:func:`run_isolated`): the parent enforces the limit from
outside, with SIGKILL, and says in one line what the child did.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import select
import signal
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from bhq.errors import BhqError

__all__ = [
    "wall_clock_limit",
    "TimeLimitError",
    "run_isolated",
    "can_fork",
    "ChildDied",
    "ChildRaised",
]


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

    Yields
    ------
    None
        The body runs inside.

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


# == Work in a child process =============================================================
#
# A model file is user code: it may call os._exit, loop forever inside C (where no alarm is
# ever handled), or corrupt the interpreter.  Such work runs in a forked child; the parent
# waits on a pipe with a deadline and kills the child (SIGKILL: nothing in the child can
# ignore it) when the deadline passes, when the parent is interrupted (SIGINT/SIGTERM raise
# KeyboardInterrupt in the main thread: the ``finally`` below kills the child at once), or
# when it gives up for any other reason.  Only plain data crosses the pipe (pickled).

_FRAME = struct.Struct("!Q")


class ChildDied(BhqError):
    """The child ended without sending a result (it exited, or a signal killed it).

    ``status`` is a phrase for a message (``"exited with code 0"``, ``"was killed by
    signal SIGSEGV"``); ``events`` the events it sent before (to say how far it came).
    """

    def __init__(self, status: str, events: list[Any]) -> None:
        super().__init__(status)
        self.status = status
        self.events = events


class ChildRaised(BhqError):
    """The work raised an exception other than :class:`BhqError` (``"Type: message"``)."""


def can_fork() -> bool:
    """Whether work can be isolated in a forked child here (POSIX; not macOS, where forking
    a process that may have loaded system frameworks is unsafe).

    Returns
    -------
    bool
        True where :func:`run_isolated` forks.
    """
    return hasattr(os, "fork") and sys.platform != "darwin"


def _send(fd: int, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_FRAME.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view) :]


def _child_setup() -> None:
    """The child's own signals, process group and standard streams."""
    signal.setitimer(signal.ITIMER_REAL, 0.0)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM):
        signal.signal(sig, signal.SIG_DFL)
    try:  # Linux: die with the parent, however it dies (it may be SIGKILLed itself)
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001  (the parent's deadline still bounds the child)
        pass
    # A process group of its own: whatever the user's code starts (a pool, a subprocess)
    # is killed with it.
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)
    # What the user's code prints is not bhq's output (every failure is one line, said by
    # the parent); the result goes through the pipe.  No terminal input either.
    devnull = os.open(os.devnull, os.O_RDWR)
    for std in (0, 1, 2):
        os.dup2(devnull, std)
    import warnings

    warnings.simplefilter("ignore")


def _child_main(
    fd: int, work: Callable[[Callable[[Any], None]], Any], prepare: Callable[[], Any] | None
) -> None:
    """The child's whole life: ``prepare``, say so, run ``work``, send its result or its
    error, ``_exit``."""
    try:
        try:
            _child_setup()
            if prepare is not None:
                prepare()
                _send(fd, ("ready", None))
            result = work(lambda event: _send(fd, ("event", event)))
        except BhqError as exc:
            _send(fd, ("error", str(exc)))
        except BaseException as exc:  # noqa: BLE001  (reported in one line by the parent)
            _send(fd, ("crash", f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__))
        else:
            try:  # pickled whole before the first byte is written: no half frame
                _send(fd, ("ok", result))
            except (pickle.PicklingError, TypeError, AttributeError) as exc:
                _send(fd, ("crash", f"its result cannot be sent back: {exc}"))
    finally:
        os._exit(0)


def _status(wstatus: int) -> str:
    if os.WIFSIGNALED(wstatus):
        sig = os.WTERMSIG(wstatus)
        try:
            name = signal.Signals(sig).name
        except ValueError:
            name = str(sig)
        return f"was killed by signal {name}"
    return f"exited with code {os.waitstatus_to_exitcode(wstatus)}"


def _kill_group(pid: int) -> None:
    """SIGKILL the child and its process group (whatever it started)."""
    try:
        os.killpg(pid, signal.SIGKILL)
    except OSError:  # no group of its own (setpgid failed): the child alone
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


#: The bound (s) on ``prepare`` (bhq's own imports in the child), beyond ``seconds``.
PREPARE_ALLOWANCE = 60.0


def run_isolated(
    work: Callable[[Callable[[Any], None]], Any],
    seconds: float | None,
    message: str,
    on_event: Callable[[Any], None] | None = None,
    prepare: Callable[[], Any] | None = None,
) -> Any:
    """``work(emit)`` in a forked child, for at most ``seconds`` of wall time; its result.

    ``work`` may call ``emit(event)`` with plain data; the parent calls ``on_event(event)``
    at once (it may raise: the child is then killed).  The result and events must pickle.
    ``prepare()`` runs in the child first, outside the ``seconds`` (bhq's own imports: the
    limit bounds the work, as an alarm around it would, not the loading of the library;
    it has :data:`PREPARE_ALLOWANCE` more seconds).  Where no child can be forked
    (:func:`can_fork`) all of it runs here, ``work`` under :func:`wall_clock_limit`.

    Guarantees: when this returns or raises, the child is gone (killed with SIGKILL if it
    was still running, with every process it started in its process group) and reaped;
    this includes an interrupt of the parent (SIGINT or SIGTERM turned into
    ``KeyboardInterrupt``) while it waits.  The deadline holds however
    the child spends its time (a loop inside C included).

    Parameters
    ----------
    work : callable
        ``work(emit) -> result``, run in the child.
    seconds : float or None
        The wall-clock bound on ``work``; None or 0: no bound.
    message : str
        The one line of the :class:`TimeLimitError` beyond ``seconds``.
    on_event : callable, optional
        ``on_event(event)``, called here for each event the work emits.
    prepare : callable, optional
        Run in the child before ``work``, outside its bound.

    Returns
    -------
    object
        What ``work`` returned (unpickled).

    Raises
    ------
    TimeLimitError
        ``message``: the child ran longer than ``seconds``.
    BhqError
        The work raised a :class:`BhqError` (its message); :class:`ChildRaised`: another
        exception (its type and message); :class:`ChildDied`: the child ended without any
        result.
    """
    emit = on_event or (lambda event: None)

    def here() -> Any:  # no child to be had: the work in this process, under an alarm
        if prepare is not None:
            prepare()
        with wall_clock_limit(seconds, message):
            return work(emit)

    child = _start_child(work, prepare) if can_fork() else None
    if child is None:
        return here()
    pid, rfd = child
    bounded = bool(seconds) and seconds > 0
    extra = PREPARE_ALLOWANCE if prepare is not None else 0.0
    deadline = time.monotonic() + float(seconds) + extra if bounded else None
    return _wait_child(pid, rfd, deadline, seconds if bounded else None, message, emit)


def _start_child(
    work: Callable[[Callable[[Any], None]], Any], prepare: Callable[[], Any] | None
) -> tuple[int, int] | None:
    """Fork the child that runs ``work``: its pid and the read end of its pipe, in a process
    group of its own; None if no child can be forked."""
    for stream in (sys.stdout, sys.stderr):  # or the child's copy of a buffer is written too
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    rfd, wfd = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        os.close(rfd)
        os.close(wfd)
        return None
    if pid == 0:  # pragma: no cover (runs in the child)
        os.close(rfd)
        _child_main(wfd, work, prepare)
    os.close(wfd)
    with contextlib.suppress(OSError):  # also here: the group exists before any kill below
        os.setpgid(pid, pid)
    return pid, rfd


def _frames(buf: bytearray) -> Iterator[tuple[str, Any]]:
    """The complete frames at the head of ``buf`` (removed from it), decoded."""
    while len(buf) >= _FRAME.size:
        (n,) = _FRAME.unpack_from(buf)
        if len(buf) < _FRAME.size + n:
            return
        kind, payload = pickle.loads(bytes(buf[_FRAME.size : _FRAME.size + n]))
        del buf[: _FRAME.size + n]
        yield kind, payload


def _wait_child(
    pid: int,
    rfd: int,
    deadline: float | None,
    seconds: float | None,
    message: str,
    emit: Callable[[Any], None],
) -> Any:
    """Read the child's frames until its result, its error, its end or the ``deadline``
    (restarted ``seconds`` ahead once the child is prepared); the child is gone after."""
    buf = bytearray()
    events: list[Any] = []
    reaped = False
    try:
        while True:
            timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select([rfd], [], [], timeout)
            if not ready:
                raise TimeLimitError(message)
            chunk = os.read(rfd, 1 << 20)
            if not chunk:  # the child is gone without a result
                _kill_group(pid)  # before the reaping: until then its group id is not reused
                _, wstatus = os.waitpid(pid, 0)
                reaped = True
                raise ChildDied(_status(wstatus), events)
            buf += chunk
            for kind, payload in _frames(buf):
                if kind == "ready":  # prepared: the work's own time starts now
                    if seconds is not None:
                        deadline = time.monotonic() + float(seconds)
                elif kind == "event":
                    events.append(payload)
                    emit(payload)
                elif kind == "ok":
                    return payload
                elif kind == "error":  # a BhqError's one line
                    raise BhqError(payload)
                else:  # "crash": any other exception, as "Type: message"
                    raise ChildRaised(payload)
    finally:
        if not reaped:
            _kill_group(pid)
            os.waitpid(pid, 0)
        os.close(rfd)
