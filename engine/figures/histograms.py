"""The histogram bins of the sweep figures: common edges for several samples, from the data
(:func:`hist_bins`) or from what a streamed sweep keeps of them — each one's range,
quartiles and size (:func:`bins_from_stats`, :func:`sweep_bins`).

Log-spaced where the values span more than two decades, linear otherwise; the finest
Freedman-Diaconis width any one sample asks for, so that every sample gets bars a reader
sees (tests/test_robustness.py checks it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["sample_stats", "hist_bins", "bins_from_stats", "sweep_bins"]


def sample_stats(v: np.ndarray) -> dict[str, float]:
    """What the histogram's bins need of one sample: the range, quartiles and size of its
    finite values.

    Parameters
    ----------
    v : numpy.ndarray
        The sample (non-finite values are left out).

    Returns
    -------
    dict
        ``lo``, ``hi``, ``q25``, ``q75``, ``m`` (the finite values' count; with none,
        ``lo`` = inf, ``hi`` = −inf and NaN quartiles).
    """
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"lo": math.inf, "hi": -math.inf, "q25": math.nan, "q75": math.nan, "m": 0}
    q25, q75 = np.percentile(v, [25, 75])
    return {"lo": float(v.min()), "hi": float(v.max()), "q25": float(q25), "q75": float(q75),
            "m": int(v.size)}  # fmt: skip


def hist_bins(samples: list[np.ndarray], n_max: int = 30) -> tuple[np.ndarray, bool]:
    """Common histogram edges for several samples, from the data (:func:`bins_from_stats`).

    Parameters
    ----------
    samples : list of numpy.ndarray
        The samples.
    n_max : int
        Most bins.

    Returns
    -------
    (numpy.ndarray, bool)
        The edges, and whether they are log-spaced.
    """
    return bins_from_stats([sample_stats(v) for v in samples], n_max)


def bins_from_stats(stats: list[dict[str, float]], n_max: int = 30) -> tuple[np.ndarray, bool]:
    """Common histogram edges for several samples, from each one's range and quartiles
    (what a streamed sweep knows without its records in memory).

    Log-spaced where the values span more than two decades, linear otherwise.  The bin
    width is the finest that any one sample asks for by the Freedman-Diaconis rule (so
    that two clusters far apart do not widen each other's bins), but at least
    1/``n_max`` of the range.  A sample whose values all lie within a hair of each other
    (SMC errors within 1e-9) still gets a visible bar: the range is never narrower than
    2 % of the values' magnitude (0.3 decade on a log scale).

    Parameters
    ----------
    stats : list of dict
        Each sample's :func:`sample_stats`.
    n_max : int
        Most bins.

    Returns
    -------
    (numpy.ndarray, bool)
        The edges, and whether they are log-spaced (0 to 1 in 10 bins without values).
    """
    seen = [st for st in stats if st["m"]]
    if not seen:
        return np.linspace(0.0, 1.0, 11), False
    lo_v, hi_v = min(st["lo"] for st in seen), max(st["hi"] for st in seen)
    log = lo_v > 0 and hi_v > 100 * lo_v

    def w(x: float) -> float:
        return math.log10(x) if log else x

    lo, hi = w(lo_v), w(hi_v)
    mag = 1.0 if log else max(abs(lo), abs(hi), 1e-300)
    min_width = 0.3 if log else 0.02 * mag
    if hi - lo < min_width:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * min_width, mid + 0.5 * min_width
    width = hi - lo
    for st in seen:
        if st["m"] < 2:
            continue
        q25, q75 = st["q25"], st["q75"]
        if np.isfinite(q25) and np.isfinite(q75) and q75 > q25:
            width = min(width, 2 * (w(q75) - w(q25)) * st["m"] ** (-1 / 3))
        elif st["hi"] > st["lo"]:
            width = min(width, (w(st["hi"]) - w(st["lo"])) / math.sqrt(st["m"]))
        else:  # all equal: as fine as allowed
            width = 0.0
    n = int(math.ceil((hi - lo) / max(width, (hi - lo) / n_max)))
    n = min(max(n, 5), n_max)
    edges = np.linspace(lo, hi, n + 1)
    return (10.0**edges if log else edges), log


def sweep_bins(
    tallies: list[Any], quants: list[dict[str, float] | None]
) -> tuple[np.ndarray, bool]:
    """:func:`bins_from_stats` from a sweep's streamed counts
    (:class:`bhq.engine.sweep.statistics.Tally`) and the quartiles of its ``ok`` robots.

    Parameters
    ----------
    tallies : list of Tally
        One per controller: ``lo``, ``hi`` and ``finite`` (the count of finite values).
    quants : list of dict or None
        One per controller: quantiles by ``"0.25"``, ``"0.75"`` (None: not known).

    Returns
    -------
    (numpy.ndarray, bool)
        The edges, and whether they are log-spaced.
    """
    stats = []
    for t, q in zip(tallies, quants, strict=True):
        q = q or {}
        stats.append({"lo": t.lo, "hi": t.hi, "q25": q.get("0.25", math.nan),
                      "q75": q.get("0.75", math.nan), "m": t.finite})  # fmt: skip
    return bins_from_stats(stats)
