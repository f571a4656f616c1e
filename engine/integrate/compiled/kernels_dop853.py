"""DOP853 of :mod:`bhq.engine.integrate.dop853` compiled: one step's stages, its error norm
and step control, and the dense output's stages, coefficients and samples.

The tableau is :mod:`bhq.engine.integrate.dop853`'s; every sum over it runs over the
nonzero coefficients only, in the order of their index, from the first term (as the list
solver's straight-line code and SciPy's method do), so a zero coefficient never meets a
non-finite stage.  The error norm, the step-size factors and the dense output's nested
form are those of :mod:`bhq.engine.integrate.dop853` and of
:func:`bhq.engine.integrate.adaptive._estimate` (the interpolant's error estimate).

Every kernel that evaluates the loop takes ``(params, dz, ampi, d)``: the robot's
``(pp, dP, g, pc)``, the disturbance (:func:`bhq.engine.integrate.compiled.common.dist`),
the robot's disturbance amplitude and a buffer for the disturbance's value.
"""

from __future__ import annotations

import math

import numpy as np

from bhq.engine.integrate import dop853 as tableau
from bhq.engine.integrate.compiled.bound import column
from bhq.engine.integrate.compiled.common import dist, inlined

__all__ = ["fy", "combine", "dop_stages", "dop_err", "dop_step", "dop_extra", "dop_dense",
           "interp", "dop_sample"]  # fmt: skip


def _sparse(rows):
    """The nonzero entries of ``rows``, row after row: (column index, value, row offsets)."""
    idx, val, off = [], [], [0]
    for row in rows:
        for j, a in enumerate(row):
            if a != 0.0:
                idx.append(j)
                val.append(a)
        off.append(len(idx))
    return np.array(idx, dtype=np.int64), np.array(val, dtype=float), np.array(off, dtype=np.int64)


N_STAGES = tableau.N_STAGES
N_STAGES_EXTENDED = tableau.N_STAGES_EXTENDED
C = tableau.C
A_IDX, A_VAL, A_OFF = _sparse(tableau.A)
B_IDX, B_VAL, _ = _sparse((tableau.B,))
E5_IDX, E5_VAL, _ = _sparse((tableau.E5,))
E3_IDX, E3_VAL, _ = _sparse((tableau.E3,))
D_IDX, D_VAL, D_OFF = _sparse(tableau.D)
SAFETY, MIN_FACTOR, MAX_FACTOR = tableau.SAFETY, tableau.MIN_FACTOR, tableau.MAX_FACTOR
ERROR_ORDER = tableau.ERROR_ORDER


def fy(t, y, params, dz, ampi, d, dy, out):
    """The loop at one state: ẏ into ``dy``, the whole output column into ``out``.

    Parameters
    ----------
    t : float
        The time.
    y : ndarray (n,)
        The state.
    params, dz, ampi, d
        As in the module docstring.
    dy, out : ndarray
        Filled.
    """
    dist(t, dz, ampi, d)
    column(y, params, d, dy, out)


def combine(idx, val, lo, hi, K, i):
    """Σ val[p] K[idx[p], i] over p = lo … hi − 1, summed from the first term on.

    Parameters
    ----------
    idx, val : ndarray
        A sparse row's column indices and values.
    lo, hi : int
        Its range.
    K : ndarray (16, n)
        The stages.
    i : int
        The component.

    Returns
    -------
    float
        The sum.
    """
    s = val[lo] * K[idx[lo], i]
    for p in range(lo + 1, hi):
        s = s + val[p] * K[idx[p], i]
    return s


def dop_stages(t, y, h, K, ys, yn, out, params, dz, ampi, d):
    """One DOP853 attempt: the stages into K[1:13] (K[0] = f(t, y) on entry), y_new into yn.

    Parameters
    ----------
    t, h : float
        The step's start and (signed) size.
    y : ndarray (n,)
        The state.
    K : ndarray (16, n)
        The stages.
    ys, yn, out : ndarray
        A stage's state, the step's end, the output column.
    params, dz, ampi, d
        As in the module docstring.
    """
    n = y.shape[0]
    for st in range(1, N_STAGES):
        lo, hi = A_OFF[st], A_OFF[st + 1]
        for i in range(n):
            ys[i] = y[i] + h * combine(A_IDX, A_VAL, lo, hi, K, i)
        fy(t + C[st] * h, ys, params, dz, ampi, d, K[st], out)
    for i in range(n):
        yn[i] = y[i] + h * combine(B_IDX, B_VAL, 0, B_IDX.shape[0], K, i)
    fy(t + h, yn, params, dz, ampi, d, K[N_STAGES], out)


def dop_err(K, h, y, yn, rtol, atol):
    """SciPy's DOP853 error norm (RMS, the 5th- and 3rd-order estimators combined).

    Parameters
    ----------
    K : ndarray (16, n)
        The step's stages.
    h : float
        The step.
    y, yn : ndarray (n,)
        Its start and end.
    rtol, atol : float
        The tolerances.

    Returns
    -------
    float
        The error norm (< 1: accepted).
    """
    s5 = 0.0
    s3 = 0.0
    for i in range(y.shape[0]):
        sc = atol + max(abs(y[i]), abs(yn[i])) * rtol
        a = combine(E5_IDX, E5_VAL, 0, E5_IDX.shape[0], K, i) / sc
        b = combine(E3_IDX, E3_VAL, 0, E3_IDX.shape[0], K, i) / sc
        s5 += a * a
        s3 += b * b
    if s5 == 0.0 and s3 == 0.0:
        return 0.0
    return abs(h) * s5 / math.sqrt((s5 + 0.01 * s3) * y.shape[0])


def dop_step(t, y, h_abs, min_step, max_step, t_bound, direction, rtol, atol, K, ys, yn, out,
             params, dz, ampi, d, nfev):  # fmt: skip
    """:meth:`bhq.engine.integrate.dop853.DOP853._step_impl`: attempts until one is accepted.

    Parameters
    ----------
    t : float
        The step's start.
    y : ndarray (n,)
        The state.
    h_abs, min_step, max_step : float
        The step to try and its limits.
    t_bound, direction : float
        The end of the run and the direction of time.
    rtol, atol : float
        The tolerances.
    K, ys, yn, out : ndarray
        As :func:`dop_stages` (K[0] = f(t, y) on entry).
    params, dz, ampi, d
        As in the module docstring.
    nfev : ndarray (1,) of int
        Incremented by the evaluations.

    Returns
    -------
    ok : bool
        A step was accepted (False: the step size fell below ``min_step``).
    t_new, h, h_abs : float
        Its end, its size and the next step to try.
    """
    if h_abs > max_step:
        h_abs = max_step
    elif h_abs < min_step:
        h_abs = min_step
    rejected = False
    exponent = -1.0 / (ERROR_ORDER + 1)
    while True:
        if not h_abs >= min_step:
            return False, t, 0.0, h_abs
        h = h_abs * direction
        t_new = t + h
        if direction * (t_new - t_bound) > 0:
            t_new = t_bound
        h = t_new - t
        h_abs = abs(h)
        dop_stages(t, y, h, K, ys, yn, out, params, dz, ampi, d)
        nfev[0] += N_STAGES
        err = dop_err(K, h, y, yn, rtol, atol)
        if err < 1:
            factor = MAX_FACTOR if err == 0 else min(MAX_FACTOR, SAFETY * err**exponent)
            if rejected:
                factor = min(1.0, factor)
            h_abs *= factor
            return True, t_new, h, h_abs
        h_abs *= max(MIN_FACTOR, SAFETY * err**exponent)
        rejected = True


def dop_extra(t, y, h, K, ys, out, params, dz, ampi, d):
    """The dense output's three extra stages into K[13:16].

    Parameters
    ----------
    t, h : float
        The step's start and size.
    y : ndarray (n,)
        Its start.
    K : ndarray (16, n)
        The step's stages.
    ys, out : ndarray
        Buffers.
    params, dz, ampi, d
        As in the module docstring.
    """
    n = y.shape[0]
    for st in range(N_STAGES + 1, N_STAGES_EXTENDED):
        lo, hi = A_OFF[st], A_OFF[st + 1]
        for i in range(n):
            ys[i] = y[i] + h * combine(A_IDX, A_VAL, lo, hi, K, i)
        fy(t + C[st] * h, ys, params, dz, ampi, d, K[st], out)


def dop_dense(t_old, h, y_old, y, K, ys, out, F, params, dz, ampi, d):
    """The dense output's coefficients (SciPy's ``Dop853DenseOutput``): the extra stages,
    then the 7 rows of F.

    Parameters
    ----------
    t_old, h : float
        The step's start and size.
    y_old, y : ndarray (n,)
        Its start and end.
    K : ndarray (16, n)
        Its stages.
    ys, out : ndarray
        Buffers.
    F : ndarray (7, n)
        Filled.
    params, dz, ampi, d
        As in the module docstring.
    """
    dop_extra(t_old, y_old, h, K, ys, out, params, dz, ampi, d)
    for i in range(y.shape[0]):
        delta = y[i] - y_old[i]
        F[0, i] = delta
        F[1, i] = h * K[0, i] - delta
        F[2, i] = 2 * delta - h * (K[N_STAGES, i] + K[0, i])
        for r in range(D_OFF.shape[0] - 1):
            F[3 + r, i] = h * combine(D_IDX, D_VAL, D_OFF[r], D_OFF[r + 1], K, i)


@inlined
def interp(F, y_old, i, x):
    """Component i of the interpolant at x = (t − t_old)/h, in SciPy's nested form.

    Parameters
    ----------
    F : ndarray (7, n)
        The coefficients.
    y_old : ndarray (n,)
        The step's start.
    i : int
        The component.
    x : float
        The time, scaled to the step.

    Returns
    -------
    float
        The value.
    """
    u = 1.0 - x
    p = F[5, i] + x * F[6, i]
    p = F[4, i] + u * p
    p = F[3, i] + x * p
    p = F[2, i] + u * p
    p = F[1, i] + x * p
    p = F[0, i] + u * p
    return y_old[i] + x * p


def dop_sample(t_old, h, y_old, F, tt, S, t0, t1, rtol, atol, ys, dy, out, params, dz, ampi, d):
    """Samples of the interpolant at ``tt`` into S (n, k), and its error estimate over
    [t0, t1] (:func:`bhq.engine.integrate.adaptive._estimate`: the defect at the middle).

    Parameters
    ----------
    t_old, h : float
        The step's start and size.
    y_old : ndarray (n,)
        Its start.
    F : ndarray (7, n)
        The coefficients.
    tt : ndarray (k,)
        The times.
    S : ndarray (n, k)
        Filled.
    t0, t1 : float
        The interval estimated.
    rtol, atol : float
        The tolerances.
    ys, dy, out : ndarray
        Buffers.
    params, dz, ampi, d
        As in the module docstring.

    Returns
    -------
    float
        The estimate, in the norm the solver controls.
    """
    n = y_old.shape[0]
    for k in range(tt.shape[0]):
        x = (tt[k] - t_old) / h
        for i in range(n):
            S[i, k] = interp(F, y_old, i, x)
    hh = t1 - t0
    tm = t0 + 0.5 * hh
    eps = hh * 1e-4
    xm = (tm - t_old) / h
    xa = (tm - eps - t_old) / h
    xb = (tm + eps - t_old) / h
    for i in range(n):
        ys[i] = interp(F, y_old, i, xm)
    fy(tm, ys, params, dz, ampi, d, dy, out)
    s = 0.0
    for i in range(n):
        dp = (interp(F, y_old, i, xb) - interp(F, y_old, i, xa)) / (2 * eps)
        v = hh * (dp - dy[i]) / (atol + rtol * abs(ys[i]))
        s += v * v
    return math.sqrt(s / n)
