"""Statistics of a sweep computed chunk by chunk, in memory independent of the robot count.

:class:`Tally` adds up what ``summary.json`` reports (counts, success, status counts, the
per-amplitude counts, the range of log10 |e_p| for the histogram) one chunk at a time; given
the sweep's spec, also per varied quantity the success and the failure causes in bins of
its value (:class:`Binned`, the robots' values drawn again from their numbers).

Quantiles are exact, not estimated: :func:`order_statistics` finds the k-th smallest of
values that are only ever seen chunk by chunk (read back from the chunk files) by radix
selection on their 64-bit order-preserving integer keys, 16 bits per pass, so four passes
over the chunks and a 2¹⁶-bin histogram per wanted rank; :func:`quantiles` interpolates
between the two order statistics around ``(m - 1) q`` exactly as :func:`numpy.quantile`
(method ``linear``) does, operation for operation, so the numbers are the ones NumPy gives
on the whole sorted column (tested bit for bit).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "Tally",
    "order_statistics",
    "quantiles",
    "histogram",
    "failure_causes",
    "vary_edges",
    "Binned",
    "QUANTILES",
    "NOT_CONVERGED",
]

#: Quantiles of final |e_p| reported in summary.json.
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)

#: The failure cause of a robot that ran to t_end (status ok) without success.
NOT_CONVERGED = "not_converged"
#: Most bins per varied quantity.
MAX_BINS = 10

_SIGN = np.uint64(1 << 63)
_DIGITS = 16
_PASSES = 64 // _DIGITS
_MASK = np.uint64((1 << _DIGITS) - 1)


def _keys(x: np.ndarray) -> np.ndarray:
    """float64 → uint64 with the same order (negative values: all bits flipped; others:
    the sign bit set)."""
    b = np.ascontiguousarray(x, dtype=np.float64).view(np.uint64)
    return np.where(b & _SIGN, ~b, b | _SIGN)


def _value(key: int) -> float:
    b = key & ~(1 << 63) if key >> 63 else ~key & ((1 << 64) - 1)
    return float(np.array([b], dtype=np.uint64).view(np.float64)[0])


def order_statistics(
    source: Callable[[], Iterable[np.ndarray]], ranks: Iterable[int]
) -> dict[int, float]:
    """The ``r``-th smallest value (0-based) for each ``r`` in ``ranks``.

    Parameters
    ----------
    source : callable
        Each call yields the data again as arrays of float64 (no NaN), e.g. one per chunk
        file; it is called ``64 / 16 = 4`` times.
    ranks : iterable of int
        Each in ``[0, m)``, m the number of values.

    Returns
    -------
    dict of int to float
        Rank → the value of that rank.

    Raises
    ------
    ValueError
        A rank not below the number of values.

    Notes
    -----
    Pass p fixes bits ``63 - 16 p … 48 - 16 p`` of the wanted key: among the values whose
    higher bits equal the key's prefix found so far, a histogram of the next 16 bits and its
    cumulative sum give the digit and the rank within it.  Memory: one 2¹⁶ histogram per
    distinct prefix (at most one per rank), whatever m.
    """
    want = sorted(set(int(r) for r in ranks))
    prefix = dict.fromkeys(want, 0)
    rest = {r: r for r in want}
    for p in range(_PASSES):
        shift = np.uint64(64 - _DIGITS * (p + 1))
        hists = {prefix[r]: np.zeros(1 << _DIGITS, dtype=np.int64) for r in want}
        for arr in source():
            if not np.size(arr):
                continue
            key = _keys(arr)
            digits = ((key >> shift) & _MASK).astype(np.intp)
            if p == 0:
                hists[0] += np.bincount(digits, minlength=1 << _DIGITS)
                continue
            high = key >> (shift + np.uint64(_DIGITS))
            for g, h in hists.items():
                sel = digits[high == np.uint64(g)]
                if sel.size:
                    h += np.bincount(sel, minlength=1 << _DIGITS)
        for r in want:
            cum = np.cumsum(hists[prefix[r]])
            d = int(np.searchsorted(cum, rest[r], side="right"))
            if d >= cum.size:
                raise ValueError(f"rank {r} is not below the number of values {int(cum[-1])}")
            rest[r] -= int(cum[d - 1]) if d else 0
            prefix[r] = (prefix[r] << _DIGITS) | d
    return {r: _value(prefix[r]) for r in want}


def quantiles(
    source: Callable[[], Iterable[np.ndarray]], m: int, qs: Sequence[float] = QUANTILES
) -> dict[str, float] | None:
    """``{str(q): numpy.quantile(all values, q)}`` from chunks (``None`` for m = 0).

    Linear interpolation (NumPy's default): with v = (m - 1) q, i = ⌊v⌋, γ = v − i,
    Q = x₍ᵢ₎ + γ (x₍ᵢ₊₁₎ − x₍ᵢ₎), evaluated as ``x₍ᵢ₊₁₎ − (1 − γ)(x₍ᵢ₊₁₎ − x₍ᵢ₎)`` when
    γ ≥ 0.5 (NumPy's ``_lerp``); v ≥ m − 1 gives the largest value.

    Parameters
    ----------
    source : callable
        Each call yields the values again, chunk by chunk (:func:`order_statistics`).
    m : int
        How many values there are.
    qs : sequence of float
        The quantiles wanted, in [0, 1].

    Returns
    -------
    dict of str to float or None
        ``str(q)`` → the quantile; ``None`` if there is no value.
    """
    if m == 0:
        return None
    pos = []
    for q in qs:
        v = (m - 1) * q
        i = math.floor(v)
        if v >= m - 1:
            pos.append((m - 1, m - 1, 0.0))
        else:
            pos.append((i, i + 1, v - i))
    xs = order_statistics(source, [r for i, j, _ in pos for r in (i, j)])
    out = {}
    for q, (i, j, g) in zip(qs, pos, strict=True):
        a, b = xs[i], xs[j]
        d = b - a
        out[str(q)] = float(b - d * (1 - g) if g >= 0.5 else a + d * g)
    return out


def histogram(chunks: Iterable[np.ndarray], edges: np.ndarray) -> np.ndarray:
    """Counts of the finite final |e_p| in the bins ``edges``, summed over chunks (as
    ``numpy.histogram`` of the whole column, which is what matplotlib's ``hist`` draws).

    Parameters
    ----------
    chunks : iterable of array_like
        The values, chunk by chunk (non-finite ones are not counted).
    edges : numpy.ndarray
        The bins' edges.

    Returns
    -------
    numpy.ndarray
        One count (int64) per bin.
    """
    counts = np.zeros(len(edges) - 1, dtype=np.int64)
    for e in chunks:
        e = np.asarray(e, dtype=float)
        counts += np.histogram(e[np.isfinite(e)], bins=edges)[0]
    return counts


class Tally:
    """Streaming counts of one controller's robots (see the module docstring).

    Parameters
    ----------
    levels : int
        Disturbance amplitude levels; robot i has level ``i mod levels``.
    spec : SweepSpec, optional
        The controller's sweep: with it, the success and failure causes in bins of every
        varied quantity (``by_vary``, a :class:`Binned`; None without it or nothing varied).
    """

    def __init__(self, levels: int, spec: Any = None) -> None:
        self.levels = levels
        self.n = 0
        self.success = 0
        self.statuses: dict[str, int] = {}
        self.level_n = np.zeros(levels, dtype=np.int64)
        self.level_success = np.zeros(levels, dtype=np.int64)
        self.ok = 0
        self.ok_nan = False
        self.finite = 0
        self.lo = math.inf  # finite final |e_p|: range (the histogram's bins)
        self.hi = -math.inf
        self.by_vary = _binned(spec) if spec is not None else None

    def add(self, index: Any, status: Any, success: Any, e: Any) -> None:
        """One chunk: robot numbers, status names, success flags and final |e_p|."""
        index = np.asarray(index, dtype=np.int64)
        status = np.asarray(status, dtype=str)
        success = np.asarray(success, dtype=bool)
        e = np.asarray(e, dtype=float)
        self.n += int(index.size)
        self.success += int(success.sum())
        if status.size:  # in order of first appearance, as counted robot by robot
            names, first, counts = np.unique(status, return_index=True, return_counts=True)
            for j in np.argsort(first, kind="stable"):
                name = str(names[j])
                self.statuses[name] = self.statuses.get(name, 0) + int(counts[j])
        lev = index % self.levels
        self.level_n += np.bincount(lev, minlength=self.levels)
        self.level_success += np.bincount(lev[success], minlength=self.levels)
        ok = e[status == "ok"]
        self.ok += int(ok.size)
        self.ok_nan |= bool(np.isnan(ok).any())
        fin = e[np.isfinite(e)]
        self.finite += int(fin.size)
        if fin.size:
            self.lo = min(self.lo, float(fin.min()))
            self.hi = max(self.hi, float(fin.max()))
        if self.by_vary is not None:
            self.by_vary.add(index, status, success)


def _binned(spec: Any) -> Binned | None:
    """The :class:`Binned` of a spec's varied quantities (None if none varies): each
    ``--vary`` quantity that varies (:func:`vary_edges`) and, with more than one level, the
    disturbance amplitude (a bin per level)."""
    from bhq.engine.sweep.specs import sample

    edges, ends = {}, {}
    for v in spec.vary:
        e = vary_edges(v.kind, v.a, v.b, spec.n)
        if e is not None:
            edges[v.name] = e
            if v.kind == "uniform":
                ends[v.name] = (v.a, v.b)
    levels = np.unique(np.asarray(spec.amplitudes, dtype=float))
    if levels.size > 1:
        half = 0.5 * float(np.min(np.diff(levels)))
        edges["amplitude"] = 0.5 * (levels[1:] + levels[:-1])
        ends["amplitude"] = (float(levels[0]) - half, float(levels[-1]) + half)
    if not edges:
        return None
    return Binned(edges, lambda index: sample(spec, index), ends)


def failure_causes(status: np.ndarray, success: np.ndarray) -> np.ndarray:
    """Why each robot failed: its status if it stopped (``diverged``, ``gimbal_lock``,
    ``error``), :data:`NOT_CONVERGED` if it ran to the end without success, ``""`` if it
    succeeded.

    Parameters
    ----------
    status : numpy.ndarray of str
        The robots' statuses.
    success : numpy.ndarray of bool
        Their success flags.

    Returns
    -------
    numpy.ndarray of str
        One cause per robot.
    """
    status = np.asarray(status, dtype=str)
    cause = np.where(status == "ok", NOT_CONVERGED, status).astype(object)
    cause[np.asarray(success, dtype=bool)] = ""
    return cause.astype(str)


def vary_edges(kind: str, a: float, b: float, n: int) -> np.ndarray | None:
    """The inner bin edges of a sampled quantity, fixed before any robot is seen.

    ``round(sqrt(n / 2))`` bins, at most :data:`MAX_BINS` (about as many robots per bin as
    bins): a uniform draw on [a, b] in bins of equal width; a normal draw N(a, b²) in bins
    of equal probability (edges a + b Φ⁻¹(k / bins)), the two end bins open.

    Parameters
    ----------
    kind : str
        ``"uniform"``, ``"normal"`` or ``"fixed"`` (:class:`bhq.engine.sweep.vary.Vary`).
    a, b : float
        Its numbers (lo, hi or mean, std).
    n : int
        The robots.

    Returns
    -------
    numpy.ndarray or None
        The edges between bins (empty for one bin); None for a quantity that does not vary.
    """
    from statistics import NormalDist

    if kind == "fixed" or (kind == "uniform" and a >= b) or (kind == "normal" and b <= 0):
        return None
    bins = int(min(MAX_BINS, max(1, round(math.sqrt(n / 2)))))
    if kind == "uniform":
        return np.linspace(a, b, bins + 1)[1:-1]
    nd = NormalDist(a, b)
    return np.array([nd.inv_cdf(k / bins) for k in range(1, bins)], dtype=float)


class Binned:
    """Per varied quantity, robots, successes and failure causes in bins of its value,
    added chunk by chunk (memory: a few arrays of at most :data:`MAX_BINS`).

    Parameters
    ----------
    edges : dict of str to numpy.ndarray
        Per quantity its inner edges (:func:`vary_edges`); a value v is in bin
        ``searchsorted(edges, v, side="right")``.
    values : callable
        Robot numbers → per quantity their values (the sweep's draws).
    ends : dict of str to (float, float), optional
        Per quantity the end bins' outer ends where they are known in advance (a uniform
        draw's range); otherwise the values' range.
    """

    def __init__(
        self,
        edges: dict[str, np.ndarray],
        values: Callable[[Any], dict],
        ends: dict[str, tuple[float, float]] | None = None,
    ) -> None:
        self.edges = edges
        self.values = values
        self.ends = dict(ends or {})
        self.n = {k: np.zeros(e.size + 1, dtype=np.int64) for k, e in edges.items()}
        self.success = {k: np.zeros(e.size + 1, dtype=np.int64) for k, e in edges.items()}
        self.causes: dict[str, dict[str, np.ndarray]] = {k: {} for k in edges}
        self.lo = dict.fromkeys(edges, math.inf)  # the values' range: the end bins' ends
        self.hi = dict.fromkeys(edges, -math.inf)

    def add(self, index: np.ndarray, status: np.ndarray, success: np.ndarray) -> None:
        """One chunk: robot numbers, status names and success flags."""
        if not np.size(index):
            return
        vals = self.values(index)
        cause = failure_causes(status, success)
        names = sorted(set(cause.tolist()) - {""})
        for k, e in self.edges.items():
            v = np.asarray(vals[k], dtype=float)
            b = np.searchsorted(e, v, side="right")
            m = e.size + 1
            self.n[k] += np.bincount(b, minlength=m)
            self.success[k] += np.bincount(b[np.asarray(success, dtype=bool)], minlength=m)
            for c in names:
                got = self.causes[k].setdefault(c, np.zeros(m, dtype=np.int64))
                got += np.bincount(b[cause == c], minlength=m)
            self.lo[k] = min(self.lo[k], float(v.min()))
            self.hi[k] = max(self.hi[k], float(v.max()))

    def table(self, name: str) -> dict[str, Any]:
        """One quantity's bins: ``edges`` (the end bins closed at the values' range),
        ``n``, ``success`` and per failure cause its counts (causes by total, then name).

        Parameters
        ----------
        name : str
            The quantity.

        Returns
        -------
        dict
            Plain lists (JSON).
        """
        e = self.edges[name]
        lo, hi = self.ends.get(name, (self.lo[name], self.hi[name]))
        if e.size:  # an open end bin that no robot reached: still a bin
            lo, hi = min(lo, float(e[0])), max(hi, float(e[-1]))
        causes = self.causes[name]
        order = sorted(causes, key=lambda c: (-int(causes[c].sum()), c))
        return {
            "edges": [lo, *(float(x) for x in e), hi],
            "n": self.n[name].tolist(),
            "success": self.success[name].tolist(),
            "causes": {c: causes[c].tolist() for c in order},
        }
