"""Kernels every compiled scheme shares: NumPy's max on two floats, a robot's disturbance and
the stop rule of one robot.

A kernel is a plain Python function of floats, tuples and NumPy arrays, written in the
subset numba compiles in nopython mode.  :mod:`bhq.engine.integrate.compiled.source` binds
the kernels of these modules to one loop's generated functions and compiles them with
``numba.njit`` (backend ``"numba"``) or runs them as they are (backend ``"python"``); the
names a module lists in ``__all__`` are its kernels, and each reads the others, and the
loop's bound functions (:mod:`bhq.engine.integrate.compiled.bound`), as globals.

A kernel never allocates: its buffers come from the caller
(:mod:`bhq.engine.integrate.compiled.drivers`), so numba compiles it without reference
counting (:data:`bhq.engine.integrate.compiled.source.JIT`).  Data go in tuples by meaning
(the robots' arrays, the bounds, the outputs); a tuple costs nothing compiled.
"""

from __future__ import annotations

import math

from bhq.engine.integrate.stop import NEAR_SINGULAR

__all__ = ["nmax", "absmax", "allfinite", "classify", "dist"]


def inlined(kernel):
    """Mark ``kernel`` as one numba inlines into its caller (``inline="always"``): a step
    called from one place in a loop, so that numba optimises one function (each function
    it compiles apart is optimised again with every caller it is linked into: a chain of
    them costs compile time).  CPython runs it as it is.

    Parameters
    ----------
    kernel : callable
        The kernel.

    Returns
    -------
    callable
        The same function, marked.
    """
    kernel.inline = "always"
    return kernel


def nmax(a, b):
    """``numpy.maximum`` of two floats: NaN if either is NaN.

    Parameters
    ----------
    a, b : float
        The two values.

    Returns
    -------
    float
        The larger, or NaN.
    """
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


def absmax(x, lo, hi):
    """max(0, |x[lo]|, …, |x[hi - 1]|) with NaN propagated (``numpy.max(numpy.abs(...))`` on
    a row, 0 for an empty range).

    Parameters
    ----------
    x : ndarray
        The row.
    lo, hi : int
        The range of its entries.

    Returns
    -------
    float
        The largest magnitude, or NaN.
    """
    r = 0.0
    for k in range(lo, hi):
        r = nmax(r, abs(x[k]))
    return r


def allfinite(x):
    """Whether every entry of ``x`` is finite.

    Parameters
    ----------
    x : ndarray
        A row.

    Returns
    -------
    bool
        No NaN or inf in it.
    """
    for k in range(x.shape[0]):
        if not math.isfinite(x[k]):
            return False
    return True


def classify(nonfinite, vbad, taubad, accel, cross, mg):
    """``(status, reason)`` of :func:`bhq.engine.integrate.stop.classify` for one robot.

    Parameters
    ----------
    nonfinite, vbad, taubad : bool
        The state or its derivative not finite; |v| > v_max; |τ| > tau_max.
    accel, cross : bool
        ‖a‖∞ > accel_max somewhere in the step; the singular set crossed with a ≠ 0.
    mg : float
        The singular margin (|cos β|) at the step's end.

    Returns
    -------
    status, reason : int
        The codes of :mod:`bhq.engine.integrate.stop` (0, 0: the step is good).
    """
    if not (nonfinite or vbad or taubad or accel or cross):
        return 0, 0
    near = abs(mg) < NEAR_SINGULAR
    reason = 0
    if accel and not near:
        reason = 4
    if taubad:
        reason = 3
    if vbad:
        reason = 2
    if (accel and near) or cross:
        reason = 5
    if nonfinite:
        reason = 1
    status = 2 if reason == 5 else (1 if reason > 0 else 0)
    return status, reason


def dist(t, dz, ampi, d):
    """A robot's disturbance at t into ``d``: the loop's own, dc + dA sin(dw t) on every input,
    plus the robot's a sin(ω t) (:meth:`bhq.engine.integrate.robots.Robots.disturbance`).

    Parameters
    ----------
    t : float
        The time, s.
    dz : tuple
        ``(dc, dA, dw, omega)``: the loop's constant part per input, its sine's amplitude and
        frequency, and the robots' frequency ω.
    ampi : float
        The robot's amplitude a.
    d : ndarray (n_u,)
        Filled with the disturbance.
    """
    dc, dA, dw, omega = dz
    s = math.sin(omega * t)
    own = dA * math.sin(dw * t)
    for k in range(d.shape[0]):
        d[k] = (dc[k] + own) + ampi * s
