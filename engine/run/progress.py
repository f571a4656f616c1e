"""A progress bar on stderr, shown only on a terminal and only for runs longer than ~1 s.

Quiet otherwise (a pipe, a file, a test): nothing is written at all.  The bar appears
once a run has taken more than :data:`DELAY` seconds of wall time, so the typical
sub-second run prints nothing even on a terminal.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress", "DELAY"]

#: Wall time (s) after which the bar is drawn.
DELAY = 1.0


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
    """Progress of a count (robots done) on stderr, only on a terminal, from the first second.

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

    def add(self, k: int) -> None:
        """``k`` more done."""
        self.done += k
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
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
