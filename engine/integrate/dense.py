"""The samples of an adaptive step on the output grid, from its dense output where that is
accurate enough, else from a finer run over the step.

A solver controls the error of its step ends; its interpolant between them (DOP853: order
7; Radau: the cubic collocation polynomial) is not controlled and over long steps is an
order of magnitude worse.  :func:`checked_samples` estimates the interpolant's error from its
defect and, where it exceeds a couple of local tolerances, integrates the step again with
smaller steps, for its samples only (the run itself goes on from the step's own end).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

__all__ = ["DENSE_LIMIT", "DENSE_LIMIT_IMPLICIT", "DENSE_DEPTH", "checked_samples"]

#: Steps whose samples are recomputed: the dense output's estimated error at the step's
#: middle, in units of the step's tolerance (the solver's RMS norm), above this.  The
#: estimate runs about 1.8x the true error, so an accepted interpolant is off by about two
#: local tolerances at most, below what the step ends accumulate over a run (about ten on
#: the 60 s parabola run: there the written samples are within the step ends' own error of
#: a tight-tolerance run, 18x that without the check; tests/test_fast.py).
DENSE_LIMIT = 4.0

#: The same for an interpolant with the step's Jacobian (Radau), whose estimate is taken at
#: the middle and at every sample, per component (:func:`_estimate`).  That estimate runs
#: 0.77-1.12x the true error (not 1.8x), so the same "about two local tolerances at most"
#: is this limit: on the 10 s boundary-layer run the samples are then within 0.98x the step
#: ends' own error, for 7,227 evaluations (1.59x with a limit of 3 or 4, for 6,521 or 6,242;
#: 5,362 without the check; tests/test_fast.py).
DENSE_LIMIT_IMPLICIT = 2.0

#: How many times a finer run's steps are checked and refined in turn (a step over a kink
#: of f, e.g. the edge of the SMC's boundary layer, may need h/4 or h/8).
DENSE_DEPTH = 3


def _limit(sol) -> float:
    """The limit of the estimate of ``sol``'s error (:data:`DENSE_LIMIT`, or
    :data:`DENSE_LIMIT_IMPLICIT` for an interpolant with a Jacobian)."""
    return DENSE_LIMIT if getattr(sol, "jac", None) is None else DENSE_LIMIT_IMPLICIT


def _estimate(sol, tt: np.ndarray, t0: float, t1: float, rhs, rtol: float, atol: float):
    """The samples of ``sol`` at ``tt`` (n, k) and its estimated error over [t0, t1] in
    units of the solver's tolerance atol + rtol |y|: at a probe t_p the defect
    δ = p'(t_p) − f(t_p, p(t_p)) (p' a central difference of p, one evaluation of ``rhs``)
    and ε = h δ, e = ‖ε / (atol + rtol |p(t_p)|)‖_RMS, probed at the middle t_m (the
    explicit solvers).  Where the step has a Jacobian J (an implicit solver)
    ε = (I − h J)⁻¹ h δ, probed at the middle and at every sample inside the step, and e is
    the largest component at any probe (one evaluation per probe).

    The interpolant's error e(t) = p(t) − y(t) obeys e' ≈ J e + δ; from e = 0 over a step
    of length h, backward Euler on it gives (I − h J)⁻¹ h δ: h δ where |h J| is small (the
    explicit solvers' problems), −J⁻¹ δ in stiff components, whose error is damped to that
    quasi-static value (h δ overstates it by about |h J|: on the SMC's boundary layer, a
    median 930× the true midpoint error; filtered, 0.8-1.0× where the error exceeds one
    tolerance unit, tests/test_fast.py).

    Quasi-static means local: a stiff component's error at t follows the defect at t, so a
    kink of f inside the step makes a hump of error around the kink that the middle does
    not see, in the few components the kink drives.  On the 10 s boundary-layer run (an
    AVX2 machine's step sequence) the norm of the velocity error in the SMC's gain,
    d3 ‖(φ̇ − C, vc − β̇)‖, passes within 5e-7 of zero at x = 0.994 of the step
    [8.5761, 8.6411]: the middle's estimate was 1.14 units (true 1.10), while the sample
    at x = 0.983 was written 34 units off in β̇ (21 in φ̇, 12 RMS over the 11 components;
    the estimate there: 10.9 RMS, 29.8 in β̇).  Over that run the estimate at a sample,
    per component, is 0.77-1.12× the sample's local error (against a tight run from the
    step's start) where that exceeds two units; the middle's RMS estimate was 0.09-3.5× the
    samples' RMS error.  The middle stays a probe (it alone flagged a step whose sample's
    RMS estimate was 3.8, true 4.6, 12 in one component)."""
    h = t1 - t0
    tm = t0 + 0.5 * h
    eps = h * 1e-4
    jac = getattr(sol, "jac", None)
    probes = np.array([tm])
    if jac is not None:  # the samples inside the step probed too
        probes = np.concatenate([probes, tt[(tt > t0) & (tt < t1)]])
    m = probes.size
    both = np.asarray(sol(np.concatenate([probes - eps, probes, probes + eps, tt])))
    samples = both[:, 3 * m :]
    pm = both[:, m : 2 * m]
    dp = (both[:, 2 * m : 3 * m] - both[:, :m]) / (2 * eps)
    fp = np.column_stack([np.asarray(rhs(t, pm[:, j]), dtype=float) for j, t in enumerate(probes)])
    err = h * (dp - fp)
    scale = atol + rtol * np.abs(pm)
    if jac is None:
        return samples, float(np.sqrt(np.mean((err[:, 0] / scale[:, 0]) ** 2)))
    if np.all(np.isfinite(err)):
        try:
            err = np.linalg.solve(np.eye(err.shape[0]) - h * np.asarray(jac, dtype=float), err)
        except np.linalg.LinAlgError:  # I − h J singular: the explicit estimate stands
            pass
    return samples, float(np.max(np.abs(err / scale)))


def _refinement(est: float, q: int | None, limit: float = DENSE_LIMIT) -> tuple[int, bool]:
    """(k, recheck): a step whose interpolant's estimate is ``est`` (tolerance units,
    against ``limit``) is integrated again with steps of h/k, its error falling as hᵠ; its
    finer pieces are checked in turn unless est/kᵠ promises a sixteenth of the limit (an
    interpolant of unknown order always)."""
    if q is None:
        return (2 if est < 128 else int(math.ceil((2 * est) ** 0.125))), True
    k = max(2, int(math.ceil((2 * est / limit) ** (1.0 / q))))
    return k, est / k**q > limit / 16


def checked_samples(sol: Any, t0: float, y0: np.ndarray, t1: float, tt: np.ndarray,
                    rhs: Callable, fun: Callable, solver_cls: type, kwargs: dict,
                    depth: int = 0) -> np.ndarray:  # fmt: skip
    """The samples ``tt`` of a step from its dense output, or from a finer run where the
    dense output is less accurate than the step.

    The solver controls the error of its step ends; its interpolant between them (DOP853:
    order 7) is not controlled and over long steps is an order of magnitude worse.  Its
    error is estimated from its defect at the middle t_m: δ = p'(t_m) − f(t_m, p(t_m))
    (p' by a central difference of p; one evaluation of f), e ≈ h |δ| (in the norm the
    solver controls, atol + rtol |y|; on the 60 s parabola run it overestimates the true
    midpoint error by about 1.8×, correlation 0.9 in log); an implicit solver's also at
    its samples (:func:`_estimate`).  Where e exceeds its limit (:func:`_limit`) the step
    is integrated again from its start to its last sample, for its samples only, with
    steps of h/k (DOP853: its error falls as h⁸, k = 2 gains 256), and the samples are read
    from that run; its pieces are checked in turn where the order of the interpolant does
    not promise enough (:func:`_refinement`).  The run itself goes on from the step's own
    end.

    Parameters
    ----------
    sol : callable
        The step's dense output (``sol(t)``; ``jac``, ``error_order`` and ``checked``
        where it has them).
    t0, t1 : float
        The step's start and end, s.
    y0 : ndarray
        The state at ``t0``.
    tt : ndarray
        The sample times, within (t0, t1].
    rhs : callable
        The right-hand side on arrays (the estimate's evaluations).
    fun : callable
        What the solver calls (for a finer run).
    solver_cls : type
        The solver's class (for a finer run).
    kwargs : dict
        The solver's settings (``rtol``, ``atol``, ...).
    depth : int
        How many finer runs this one is within (at most :data:`DENSE_DEPTH`).

    Returns
    -------
    ndarray (n, k)
        The samples.
    """
    h = t1 - t0
    # the compiled solver's interpolant estimates itself (bhq.engine.integrate.compiled)
    estimate = getattr(sol, "checked", None) or partial(_estimate, sol)
    samples, est = estimate(tt, t0, t1, rhs, kwargs["rtol"], kwargs["atol"])
    limit = _limit(sol)
    if not est > limit:  # (a NaN estimate: leave the step as it is)
        return samples
    k, recheck = _refinement(est, getattr(sol, "error_order", None), limit)
    t_last = float(tt[-1])  # the finer run ends there: the rest of the step is not needed
    kw = {**kwargs, "max_step": h / k, "first_step": min(h / k, t_last - t0)}
    if getattr(sol, "jac", None) is not None:  # an implicit solver: begin with its Jacobian
        kw["jac"] = sol.jac
    sub = solver_cls(fun, t0, y0, t_last, **kw)
    pieces = []
    while sub.status == "running":
        t_a, y_a = sub.t, np.array(sub.y)
        sub.step()
        if sub.status == "failed":
            return samples
        pieces.append((t_a, y_a, sub.t, sub.dense_output()))
    ends = np.array([p[2] for p in pieces])
    out = np.empty((len(y0), tt.size))
    idx = np.minimum(np.searchsorted(ends, tt, side="left"), len(pieces) - 1)
    for j in np.unique(idx):
        sel = idx == j
        t_a, y_a, t_b, piece = pieces[j]
        if recheck and depth < DENSE_DEPTH and t_b > t_a:  # the finer pieces checked in turn
            out[:, sel] = checked_samples(piece, t_a, y_a, t_b, tt[sel], rhs, fun, solver_cls, kwargs,
                                   depth + 1)  # fmt: skip
        else:
            out[:, sel] = piece(tt[sel])
    return out
