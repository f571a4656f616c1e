"""Progress on stderr: a simulation's bar, a count of robots, and one reporter for any
task that may take more than a couple of seconds.

:class:`Progress` and :class:`Counter` draw on a terminal only.  :func:`progress` is the
reusable reporter::

    with progress("deriving my_ball.py") as p:
        ...
        p.update(frac)        # a fraction done, or p.update() for work of unknown size

It shows nothing for a task quicker than :data:`THRESHOLD` seconds.  Past it, on a terminal
(stderr a TTY) one line is redrawn at most every :data:`TTY_INTERVAL` s (a bar when the
fraction is known); off a terminal a plain line is printed at most every
:data:`PLAIN_INTERVAL` s; either way the task ends with one line saying how long it took.
Nothing at all is shown unless the reporter was turned on (:func:`reporting`): the command
line turns it on, the engine's library calls stay silent.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import time
from collections.abc import Callable, Iterator
from typing import TextIO

__all__ = [
    "Progress",
    "Counter",
    "DELAY",
    "Task",
    "progress",
    "start",
    "reporting",
    "THRESHOLD",
    "REPORT_LINE",
]

#: Wall time (s) after which the simulation's bar is drawn.
DELAY = 1.0
#: Wall time (s) a task takes before :func:`progress` shows it.
THRESHOLD = 2.0
#: Least time (s) between two redraws of a terminal's line.
TTY_INTERVAL = 0.1
#: Least time (s) between two plain lines (off a terminal).
PLAIN_INTERVAL = 5.0
#: A plain progress line (off a terminal), as :meth:`Task._line` and :meth:`Task.close` write
#: it: what a script reading bhq's stderr for its one error line leaves out.
REPORT_LINE = re.compile(r"^bhq: .+(: \d+ % \(\d+ s\)| \.\.\. \d+ s|: done in [\d.]+ s)$")


class _Reporting:
    """Where and how :func:`progress` reports, once :func:`reporting` turned it on."""

    def __init__(self, stream: TextIO, tty: bool, threshold: float, interval: float,
                 clock: Callable[[], float]) -> None:  # fmt: skip
        self.stream, self.tty, self.threshold = stream, tty, threshold
        self.interval, self.clock = interval, clock
        self.pid = os.getpid()  # a forked child (a pool worker, a drawer) reports nothing
        self.stack: list[Task] = []


_ON: _Reporting | None = None


def _is_tty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


@contextlib.contextmanager
def reporting(
    stream: TextIO | None = None,
    *,
    quiet: bool = False,
    threshold: float | None = None,
    interval: float | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> Iterator[None]:
    """Turn the reporter on for the block (the CLI's commands run inside it).

    Parameters
    ----------
    stream : file, optional
        Default ``sys.stderr`` (looked up on entry).
    quiet : bool
        Stay silent all the same.
    threshold : float or None
        A task is shown once it has taken this long (s); default :data:`THRESHOLD`.
    interval : float or None
        Least time between two lines (s); default :data:`TTY_INTERVAL` on a terminal,
        :data:`PLAIN_INTERVAL` off it.
    clock : callable
        The time in seconds (a test passes a fake one).

    Returns
    -------
    context manager
        The reporter is on inside it (and as it was before, after it).
    """
    global _ON
    before = _ON
    if quiet:
        _ON = None
    else:
        out = stream if stream is not None else sys.stderr
        tty = _is_tty(out)
        gap = interval if interval is not None else (TTY_INTERVAL if tty else PLAIN_INTERVAL)
        least = THRESHOLD if threshold is None else threshold
        _ON = _Reporting(out, tty, least, gap, clock)
    try:
        yield
    finally:
        _ON = before


class Task:
    """One reported task (:func:`progress`): ``update(frac)`` as it goes."""

    def __init__(self, what: str, on: _Reporting | None) -> None:
        self.what, self.on = what, on
        self.t0 = on.clock() if on is not None else 0.0
        self.frac: float | None = None
        self.shown = False  # a line was written (so the task ends with one)
        self._last = -float("inf")

    def update(self, frac: float | None = None) -> None:
        """The fraction done (``None``: unknown, a heartbeat); shown when due."""
        if frac is not None:
            self.frac = min(max(float(frac), 0.0), 1.0)
        on = self.on
        if on is None or os.getpid() != on.pid or (on.stack and on.stack[-1] is not self):
            return  # off, in a forked child, or an inner task is the one shown
        now = on.clock()
        if now - self.t0 < on.threshold or now - self._last < on.interval:
            return
        self._last = now
        self._write(self._line(now - self.t0), end="")

    def clear(self) -> None:
        """Clear a terminal's line now (another line is about to be printed); the next
        update draws it again."""
        on = self.on
        if on is not None and on.tty and self.shown and os.getpid() == on.pid:
            on.stream.write("\r\033[K")
            on.stream.flush()
            self._last = -float("inf")

    def _line(self, elapsed: float) -> str:
        if self.frac is None:
            return f"{self.what} ... {elapsed:.0f} s"
        if not self.on.tty:
            return f"{self.what}: {100 * self.frac:.0f} % ({elapsed:.0f} s)"
        fill = int(round(24 * self.frac))
        return f"{self.what} [{'#' * fill}{'-' * (24 - fill)}] {100 * self.frac:3.0f} % {elapsed:.0f} s"

    def _write(self, text: str, end: str) -> None:
        on = self.on
        if on.tty:  # cut to the terminal's width: a wrapped line cannot be redrawn
            import shutil

            text = text[: max(shutil.get_terminal_size().columns - 1, 20)]
            on.stream.write(f"\r\033[K{text}{end}")
        else:
            on.stream.write(f"bhq: {text}\n")
        on.stream.flush()
        self.shown = True

    def close(self, failed: bool = False) -> None:
        """End the task: one last line (how long it took) if any line was shown; after a
        failure only the terminal's line is cleared (the error says what happened).  A
        second close says nothing."""
        on = self.on
        if on is None or os.getpid() != on.pid:
            return
        if self in on.stack:
            on.stack.remove(self)
        if self.shown and not failed:
            self._write(f"{self.what}: done in {on.clock() - self.t0:.1f} s", end="\n")
        elif self.shown and on.tty:
            on.stream.write("\r\033[K")
            on.stream.flush()
        self.on = None


def start(what: str) -> Task:
    """A task reported from now until its :meth:`Task.close` (for code that cannot hold
    it in a ``with`` block; :func:`progress` otherwise).

    Parameters
    ----------
    what : str
        What is being done, for the line.

    Returns
    -------
    Task
        The task (silent unless :func:`reporting` is on in this process).
    """
    on = _ON if _ON is not None and os.getpid() == _ON.pid else None
    task = Task(what, on)
    if on is not None:
        on.stack.append(task)
    return task


@contextlib.contextmanager
def progress(what: str, beat: float | None = None) -> Iterator[Task]:
    """A task reported as it goes while :func:`reporting` is on (silent otherwise).

    Parameters
    ----------
    what : str
        What is being done, for the line ("deriving my_ball.py").
    beat : float or None
        For work that cannot report as it goes (one long call: a compilation): a thread
        calls ``task.update()`` every ``beat`` seconds while the block runs (only when the
        reporter is on; joined on exit).  Not around code that forks: a child forked while
        the thread writes could inherit a held lock of stderr.

    Returns
    -------
    context manager
        Yields the :class:`Task`; ``task.update(frac)`` reports a fraction done (throttled).
    """
    task = start(what)
    stop = _beating(task, beat) if task.on is not None and beat else None
    failed = True
    try:
        yield task
        failed = False
    finally:
        if stop is not None:
            stop()
        task.close(failed)


def _beating(task: Task, every: float) -> Callable[[], None]:
    """Start a daemon thread calling ``task.update()`` every ``every`` s; return its stop."""
    import threading

    done = threading.Event()

    def beat() -> None:
        while not done.wait(every):
            task.update()

    thread = threading.Thread(target=beat, name="bhq-progress", daemon=True)
    thread.start()

    def stop() -> None:
        done.set()
        thread.join()

    return stop


class Progress:
    """Progress of simulated time ``t`` in ``[0, total]``.

    Parameters
    ----------
    total : float
        Final simulated time (s).
    enabled : bool or None
        ``None``: enabled if ``stream`` is a TTY.  ``False``: never draw.
    stream : file, optional
        Default ``sys.stderr``.
    """

    def __init__(self, total: float, enabled: bool | None = None, stream: TextIO | None = None):
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            try:
                enabled = bool(self.stream.isatty())
            except (AttributeError, ValueError):
                enabled = False
        self.enabled = bool(enabled)
        self.total = float(total)
        self.t0 = time.perf_counter()
        self._last = 0.0
        self._drawn = False

    def update(self, t: float) -> None:
        """Report simulated time ``t``; redraws at most every 0.1 s of wall time."""
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.t0 < DELAY or now - self._last < 0.1:
            return
        self._last = now
        frac = min(max(t / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        width = 30
        fill = int(round(frac * width))
        bar = "#" * fill + "-" * (width - fill)
        self._drawn = True  # first: an interrupt during the write still ends the line
        self.stream.write(f"\r[{bar}] {100 * frac:5.1f}%  t = {t:.3g} / {self.total:g} s")
        self.stream.flush()

    def close(self) -> None:
        """End the bar's line (only if one was drawn)."""
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False


class Counter:
    """Progress of a count (robots done) on stderr: a bar on a terminal from the first
    second; off a terminal, while :func:`reporting` is on, a plain line every few seconds.

    Parameters
    ----------
    total : int
    unit : str
        What is counted, for the line.
    """

    def __init__(self, total: int, unit: str = "", stream: TextIO | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        try:
            self.enabled = bool(self.stream.isatty())
        except (AttributeError, ValueError):
            self.enabled = False
        self.total, self.unit, self.done = total, unit, 0
        self.t0 = time.perf_counter()
        self._drawn = False
        on = _ON if _ON is not None and not _ON.tty and not self.enabled else None
        self.plain = Task(f"{total} {unit}".strip(), on) if on is not None else None

    def add(self, k: int) -> None:
        """``k`` more done."""
        self.done += k
        if self.plain is not None:
            self.plain.update(self.done / self.total if self.total else 1.0)
        if not self.enabled:
            return
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(30 * frac))
        el = time.perf_counter() - self.t0
        self._drawn = True  # first: an interrupt during the write still ends the line
        self.stream.write(
            f"\r[{'#' * fill}{'-' * (30 - fill)}] {100 * frac:5.1f}%  {self.done}/{self.total} "
            f"{self.unit}  {el:.0f} s"
        )
        self.stream.flush()

    def close(self) -> None:
        if self.plain is not None:
            self.plain.close()
            self.plain = None
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
