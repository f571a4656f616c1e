"""What the panels of a figure show (NumPy only): the samples worth drawing, the reference
path's zero set in a window, and whether a start-up spike gets a panel of its own.

* :func:`decimate`: at most a few points per pixel column; min/max decimation keeps every
  peak (a one-sample spike stays);
* :func:`path_view`: scales that show what matters — the whole path near the run, with a
  zoom panel when the run is small in it (:func:`zero_lines`: f(x, y) = 0, Eq. 19, by
  marching squares, without the false zeros of a jump);
* :func:`startup_split`: a start-up panel beside the torque when a start-up spike would
  set its scale.

Both the figures of a run (:mod:`bhq.engine.figures.data`) and the paper's figures
(:mod:`bhq.engine.paper`) are made of these.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "N_BUCKETS",
    "SEARCH_HALF",
    "SegmentRegion",
    "decimate",
    "zero_lines",
    "path_view",
    "startup_split",
]

#: Decimation buckets: more than the widest panel has pixel columns.
N_BUCKETS = 800
#: Half-size (m) of the square searched for the path around a run: "near the run".
SEARCH_HALF = 5.0


def decimate(y: np.ndarray, n: int = N_BUCKETS) -> np.ndarray:
    """Indices of the samples worth drawing: in each of ``n`` equal buckets the first
    sample and every column's minimum and maximum (so no peak is lost), and the last.

    Parameters
    ----------
    y : numpy.ndarray
        (m,) or (m, k) samples; non-finite values are never a bucket's extreme.
    n : int
        Buckets.

    Returns
    -------
    numpy.ndarray
        Increasing indices into ``y`` (all of them for a series of at most 4 ``n``).
    """
    y = np.asarray(y, dtype=float)
    m = len(y)
    if m <= 4 * n:
        return np.arange(m)
    y = y.reshape(m, -1)
    b = int(math.ceil(m / n))
    rows = int(math.ceil(m / b))
    pad = rows * b - m
    base = np.arange(rows) * b
    parts = [base, np.array([m - 1])]
    for j in range(y.shape[1]):
        col = np.concatenate([y[:, j], np.full(pad, np.nan)]).reshape(rows, b)
        bad = ~np.isfinite(col)
        parts.append(base + np.where(bad, np.inf, col).argmin(axis=1))
        parts.append(base + np.where(bad, -np.inf, col).argmax(axis=1))
    idx = np.unique(np.concatenate(parts))
    return idx[idx < m]


class SegmentRegion:
    """Segment ``k`` of a path made of pieces where the robot may follow it, for
    :func:`zero_lines`: from its switch on (the earlier conditions held once, wherever the
    robot then goes) until its own condition holds; so its curve is drawn wherever its
    own condition does not hold (the last segment's everywhere), and has no zero beyond."""

    def __init__(self, path: Any, k: int) -> None:
        seg = path.segments[k]
        self.seg, self.g = seg.path, seg.g

    def f(self, xy: np.ndarray) -> np.ndarray:
        """The segment's f on a grid (its zero set is cut to the region by ``__call__``)."""
        return self.seg.f(xy)

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """Rows (f, f_x, f_y) of the segment at points ``xy``; f = inf where its own
        condition holds (the robot has left it there)."""
        fv = np.array(self.seg(xy), dtype=float)
        if self.g is not None:
            with np.errstate(all="ignore"):
                fv[np.asarray(self.g(xy)) < 0, 0] = np.inf
        return fv


def zero_lines(path: Any, window: tuple[float, float, float, float], n: int = 201) -> list:
    """The zero set f(x, y) = 0 of ``path`` in ``window`` (x0, x1, y0, y1) as polylines.

    Marching squares (contourpy) on an n × n grid.  A sign change across a jump of a
    piecewise f (``circle-line`` at x = 1) is no zero: vertices where |f| exceeds half a
    grid cell times |∇f| are dropped and the polyline split there.

    Parameters
    ----------
    path : Path or None
        Has ``f(xy)`` (values on a grid) and ``path(xy)`` (rows f, f_x, f_y); None: no path.
    window : tuple of float
        (x0, x1, y0, y1) (m).
    n : int
        Grid points a side.

    Returns
    -------
    list of numpy.ndarray
        (k, 2) polylines (none if f has no sign change in the window).
    """
    if path is None:
        return []
    import contourpy

    x0, x1, y0, y1 = window
    xs, ys = np.linspace(x0, x1, n), np.linspace(y0, y1, n)
    X, Y = np.meshgrid(xs, ys)
    with np.errstate(all="ignore"):
        F = np.asarray(path.f(np.stack([X, Y], axis=-1)), dtype=float)
    finite = np.isfinite(F)
    if not finite.any() or not (np.nanmin(F[finite]) < 0 < np.nanmax(F[finite])):
        return []
    gen = contourpy.contour_generator(xs, ys, np.ma.masked_invalid(F), line_type="Separate")
    h = max(x1 - x0, y1 - y0) / (n - 1)
    out = []
    for line in gen.lines(0.0):
        if len(line) < 2:
            continue
        with np.errstate(all="ignore"):
            fv = np.asarray(path(line), dtype=float)
        ok = np.abs(fv[:, 0]) <= 0.5 * h * np.hypot(fv[:, 1], fv[:, 2])
        # split into runs of consecutive genuine zeros
        cuts = np.flatnonzero(np.diff(ok.astype(np.int8))) + 1
        for seg, good in zip(np.split(line, cuts), np.split(ok, cuts), strict=True):
            if good[0] and len(seg) >= 2:
                out.append(seg)
    return out


def _touches(lines: list, window: tuple, tol: float = 1e-3) -> bool:
    """Whether any polyline reaches the border of ``window``."""
    x0, x1, y0, y1 = window
    e = tol * (x1 - x0)
    for ln in lines:
        if (
            ln[:, 0].min() <= x0 + e
            or ln[:, 0].max() >= x1 - e
            or ln[:, 1].min() <= y0 + e
            or ln[:, 1].max() >= y1 - e
        ):
            return True
    return False


def _bbox(pts: np.ndarray) -> tuple[float, float, float, float]:
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    return (
        float(pts[:, 0].min()),
        float(pts[:, 0].max()),
        float(pts[:, 1].min()),
        float(pts[:, 1].max()),
    )


def _square(box: tuple, pad: float, min_half: float) -> tuple[float, float, float, float]:
    """A square around ``box``, ``pad`` (fraction) larger, half-size at least ``min_half``."""
    x0, x1, y0, y1 = box
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    half = max(0.5 * max(x1 - x0, y1 - y0) * (1 + pad), min_half)
    return (cx - half, cx + half, cy - half, cy + half)


def path_view(path: Any, xy: np.ndarray) -> dict[str, Any]:
    """What the (x, y) panels show: the whole path near the run and, if the run is small
    in that window, a zoom on the run.

    The path is sought in a square of half-size max(:data:`SEARCH_HALF`, 2.5 × the run's
    extent) around the run; if it leaves that square, in one twice as large, and if it
    is closed there (it does not reach that square's border) the whole closed curve is
    shown.  The window is the square around the run and every part of the path kept (a
    circle of radius 4 m is shown whole; an unbounded line or parabola over the first
    square).  The zoom window is the run's extent with a margin.

    Parameters
    ----------
    path : Path or None
        The reference path (:func:`zero_lines`).
    xy : numpy.ndarray
        (m, 2) positions of the run (non-finite rows ignored).

    Returns
    -------
    dict
        ``window``, ``lines`` (polylines of f = 0 in it), ``zoom`` (or None),
        ``zoom_lines``.
    """
    xy = np.asarray(xy, dtype=float)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if xy.size == 0:
        xy = np.zeros((1, 2))
    run = _bbox(xy)
    span = max(run[1] - run[0], run[3] - run[2])
    search = _square(run, 0.0, max(SEARCH_HALF, 2.5 * span))
    lines = zero_lines(path, search)
    open_ends = _touches(lines, search)
    if open_ends:
        wide = _square(run, 0.0, 2.0 * (search[1] - search[0]) / 2)
        wide_lines = zero_lines(path, wide, 301)
        if wide_lines and not _touches(wide_lines, wide):  # closed: show all of it
            lines, open_ends = wide_lines, False
    pts = np.concatenate([xy, *lines]) if lines else xy
    window = _square(_bbox(pts), 0.08, 0.5)
    wspan = window[1] - window[0]
    if open_ends or (lines and wspan < 0.25 * (search[1] - search[0])):
        # an open path is drawn to the window's edges (it does not end where the search
        # did); a small closed one on a finer grid
        lines = zero_lines(path, window)
    zoom, zoom_lines = None, []
    if span < 0.3 * wspan:
        zoom = _square(run, 0.35, max(0.02 * wspan, 0.05))
        zoom_lines = zero_lines(path, zoom, 121)
    return {"window": window, "lines": lines, "zoom": zoom, "zoom_lines": zoom_lines}


def startup_split(ts: list[np.ndarray], ys: list[np.ndarray]) -> dict[str, Any] | None:
    """Whether a start-up spike would set the scale of signals ``ys`` (over times ``ts``).

    A spike: the largest magnitude is more than 3 times the largest after the first 10 %
    of the run.  Then the main panel takes the range after the start-up and a start-up
    panel shows the first ``t_window`` seconds at full scale.

    Parameters
    ----------
    ts : list of numpy.ndarray
        Sample times of each signal (s).
    ys : list of numpy.ndarray
        The signals, (m,) or (m, k) each (the torques of one or several runs).

    Returns
    -------
    dict or None
        ``ylim`` (main panel), ``t_window``, ``peak`` (largest magnitude), ``marks`` (mark
        the samples: few in the window); None if no spike.
    """
    duration = max((float(t[-1]) for t in ts if len(t)), default=0.0)
    if not duration > 0:
        return None
    t_late = 0.1 * duration
    late = [y[t >= t_late] for t, y in zip(ts, ys, strict=True)]
    late = [v[np.isfinite(v)] for v in late if v.size]
    late = np.concatenate(late) if late else np.zeros(0)
    allv = np.concatenate([y[np.isfinite(y)].ravel() for y in ys]) if ys else np.zeros(0)
    if late.size == 0 or allv.size == 0:
        return None
    late_max = float(np.max(np.abs(late)))
    peak = float(np.max(np.abs(allv)))
    if not (late_max > 0 and peak > 3 * late_max):
        return None
    t_last = 0.0
    for t, y in zip(ts, ys, strict=True):
        a = np.abs(y).reshape(len(t), -1).max(axis=1) if len(t) else np.zeros(0)
        over = np.flatnonzero(a > 1.5 * late_max)
        if over.size:
            t_last = max(t_last, float(t[over[-1]]))
    lo, hi = float(late.min()), float(late.max())
    pad = 0.1 * max(hi - lo, late_max)
    dt = min((float(np.median(np.diff(t))) for t in ts if len(t) > 1), default=duration / 100)
    window = min(duration, max(2.5 * t_last, 20 * dt))
    # the samples themselves are marked where there are few (a spike may be one sample)
    few = window / dt <= 80
    return {"ylim": (lo - pad, hi + pad), "t_window": window, "peak": peak, "marks": few}
