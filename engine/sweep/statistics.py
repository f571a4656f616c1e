"""Statistics of a sweep computed chunk by chunk, in memory independent of the robot count.

:class:`Tally` adds up what ``summary.json`` reports (counts, success, status counts, the
per-amplitude counts, the range of log10 |e_p| for the histogram) one chunk at a time.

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
    "QUANTILES",
]

#: Quantiles of final |e_p| reported in summary.json.
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)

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
    """

    def __init__(self, levels: int) -> None:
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
