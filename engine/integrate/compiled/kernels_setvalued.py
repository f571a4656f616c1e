"""The set-valued (sgn) / linear-implicit (sat) Euler step on a batch, robot by robot: the
kernels of :func:`bhq.engine.integrate.setvalued.integrate_smc`.

Per step h the generated pieces give the inclusion G s⁺ + η ς⁺ = c (``implicit``), the
switch solve (:func:`switch_solve`, :func:`bhq.engine.integrate.setvalued.solve_switch`
for one robot) gives s⁺ and ς⁺, and ``advance`` the state after the step and the torque
applied over it (the scheme: :mod:`bhq.engine.integrate.setvalued`).  The macro steps and
the reaching substeps are those of the NumPy scheme, decided on the robot's own row, with
the same arithmetic in the same order: the two agree to round-off.

Tuples: ``robots = (Y0, PP, DP, AMP)`` and ``law = (g, pc)`` as in
:mod:`bhq.engine.integrate.compiled.kernels_rk4`; ``grid = (H, n_steps, n_sub, hr)`` (the
macro step, their number, the substeps of a reaching macro step and their length);
``cfg = (width, lock, nq, nv)`` (the boundary layer Φ, 0 for the exact sgn; whether the
gimbal lock is checked; the model's n_q and n_v); ``bounds = (v_max, tau_max,
accel_max)``; ``res = (status, reason, t_stop, Yout, ep_last, acc, max_tau)``; ``rec =
(counts, rec_t, rec_Y, rec_tau)``: ``counts`` (steps, reaching substeps, robot 0's steps)
and robot 0's record while ``rec_t`` has room.
"""

from __future__ import annotations

import math

from bhq.engine.integrate.compiled.bound import accel_norm, advance, implicit, margin, path_error
from bhq.engine.integrate.compiled.common import absmax, classify, dist, inlined, nmax

__all__ = ["switch_pattern", "switch_solve", "setvalued_step", "setvalued_take", "substep",
           "setvalued_robot", "setvalued"]  # fmt: skip

#: The sign patterns of :func:`switch_solve` after the sliding one (0: on the surface or in
#: the layer, ±1: saturated with that sign), in the order of
#: :func:`bhq.engine.integrate.setvalued.solve_switch`: component 0's, component 1's.
PATTERN_0 = (1.0, -1.0, 0.0, 0.0, 1.0, 1.0, -1.0, -1.0)
PATTERN_1 = (0.0, 0.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0)


def switch_pattern(g00, g01, g10, g11, eta, c0, c1, w, m0, m1, sc):
    """One sign pattern (m0, m1) of the switch solve: its 2×2 system's solution and how far
    it violates the pattern's sign conditions.

    Parameters
    ----------
    g00, g01, g10, g11, eta, c0, c1 : float
        The inclusion G s + η ς = c.
    w : float
        The boundary layer's width (0: the exact sgn).
    m0, m1 : float
        The pattern.
    sc : float
        A size of s for the saturated patterns' test.

    Returns
    -------
    x0, x1 : float
        The solution (ς where a component is 0 in the pattern, s where it is ±1).
    viol : float
        The violation (≤ 0: consistent; inf for NaN).
    """
    a00, a01, a10, a11 = g00, g01, g10, g11
    e = eta
    b0, b1 = c0 - e * m0, c1 - e * m1
    if m0 == 0:
        a00, a10 = w * a00 + e, w * a10
    if m1 == 0:
        a01, a11 = w * a01, w * a11 + e
    det = a00 * a11 - a01 * a10
    x0 = (a11 * b0 - a01 * b1) / det
    x1 = (a00 * b1 - a10 * b0) / det
    if m0 == 0 and m1 == 0:
        viol = nmax(abs(x0), abs(x1)) - 1.0
    else:
        v0 = abs(x0) - 1.0 if m0 == 0 else (w - m0 * x0) / sc
        v1 = abs(x1) - 1.0 if m1 == 0 else (w - m1 * x1) / sc
        viol = nmax(v0, v1)
    if viol != viol:
        viol = math.inf
    return x0, x1, viol


def switch_solve(g00, g01, g10, g11, eta, c0, c1, width):
    """:func:`bhq.engine.integrate.setvalued.solve_switch` for one robot: the sliding pattern
    first, then the others while none is consistent, the least inconsistent kept.

    Parameters
    ----------
    g00, g01, g10, g11, eta, c0, c1 : float
        The inclusion G s + η ς = c.
    width : float
        The boundary layer's width (0: the exact sgn).

    Returns
    -------
    s0, s1, z0, z1 : float
        s⁺ and ς⁺.
    inside : bool
        On the surface (sgn) or inside the layer (sat).
    """
    x0, x1, best = switch_pattern(g00, g01, g10, g11, eta, c0, c1, width, 0.0, 0.0, 0.0)
    s0, s1, z0, z1 = width * x0, width * x1, x0, x1
    inside = True
    if best > 1e-13:
        a, b = abs(g00), abs(g11)
        mn = math.nan if (a != a or b != b) else (a if a <= b else b)
        sc = width + ((abs(c0) + abs(c1)) + eta) / mn
        for p in range(8):
            if not (best > 1e-13):
                break
            m0, m1 = PATTERN_0[p], PATTERN_1[p]
            y0, y1, viol = switch_pattern(g00, g01, g10, g11, eta, c0, c1, width, m0, m1, sc)
            if viol < best:
                best = viol
                s0 = width * y0 if m0 == 0 else y0
                s1 = width * y1 if m1 == 0 else y1
                z0 = y0 if m0 == 0 else m0
                z1 = y1 if m1 == 0 else m1
                inside = False
    return s0, s1, z0, z1, inside


@inlined
def setvalued_step(t, h, y, params, ampi, dz, cfg, bounds, work):
    """One step of :class:`bhq.engine.integrate.setvalued.SMCStep` for one robot from y.

    Parameters
    ----------
    t, h : float
        The step's start and length.
    y : ndarray (n_y,)
        The state.
    params : tuple
        ``(pp, dP, g, pc)`` of the robot.
    ampi : float
        Its disturbance amplitude.
    dz, cfg, bounds : tuple
        The disturbance, ``(width, lock, nq, nv)`` and the bounds.
    work : tuple
        ``(y, d, d2, sz, hv, yn, tau)``: buffers; ``yn`` and ``tau`` get the state after the
        step and the torque applied over it (``y`` is the robot's state, given apart).

    Returns
    -------
    epn : float
        e_p after the step.
    inside : bool
        On the surface or in the layer after it.
    status, reason : int
        The step's codes (0, 0: good).
    tm : float
        ‖τ‖∞ over the step.
    """
    _, d, d2, sz, hv, yn, tau = work
    width, lock, nq, nv = cfg
    v_max, tau_max, accel_max = bounds
    hv[0] = h
    dist(t, dz, ampi, d)
    G = implicit(y, params, d, hv)
    s0, s1, z0, z1, inside = switch_solve(G[0], G[1], G[2], G[3], G[6], G[4], G[5], width)
    sz[0], sz[1], sz[2], sz[3] = s0, s1, z0, z1
    advance(y, params, d, hv, sz, yn, tau)
    nonfinite = False
    for k in range(yn.shape[0]):
        if not math.isfinite(yn[k]):
            nonfinite = True
    epn = path_error(yn)
    if not math.isfinite(epn):
        nonfinite = True
    vbad = not (absmax(yn, nq, nq + nv) <= v_max)
    tm = absmax(tau, 0, tau.shape[0])
    taubad = not (tm <= tau_max)
    accel = False
    cross = False
    mg = 1.0
    if lock:
        dist(t + h, dz, ampi, d2)
        accel = not (accel_norm(yn, tau, d2, params[0]) <= accel_max)
        mg = margin(yn)
        cross = (mg > 0) != (margin(y) > 0)
    st, why = classify(nonfinite, vbad, taubad, accel, cross, mg)
    return epn, inside, st, why, tm


@inlined
def setvalued_take(t, h, i, y, epc, params, ampi, dz, cfg, bounds, work, res, rec):
    """Robot i's step (t, h): kept (y advanced, recorded, its metrics summed) or the robot
    stopped at t.

    Parameters
    ----------
    t, h : float
        The step's start and length.
    i : int
        The robot's row.
    y : ndarray (n_y,)
        Its state (advanced in place).
    epc : float
        e_p at y.
    params : tuple
        ``(pp, dP, g, pc)`` of the robot.
    ampi : float
        Its disturbance amplitude.
    dz, cfg, bounds, res, rec : tuple
        As in the module docstring.
    work : tuple
        As :func:`setvalued_step`.

    Returns
    -------
    alive : bool
        The step was kept.
    epc : float
        e_p at the (new) state.
    reach : bool
        Off the surface (outside the layer): the next macro step is reaching.
    """
    status, reason, t_stop, _, ep_last, acc, max_tau = res
    counts, rec_t, rec_Y, rec_tau = rec
    epn, inside, st, why, tm = setvalued_step(t, h, y, params, ampi, dz, cfg, bounds, work)
    counts[0] += 1
    if st != 0:
        status[i] = st
        reason[i] = why
        t_stop[i] = t
        return False, epc, True
    yn, tau = work[5], work[6]
    for q in range(y.shape[0]):
        y[q] = yn[q]
    if i == 0 and rec_t.shape[0] > 0:
        r = counts[2]
        counts[2] += 1
        if r < rec_t.shape[0]:
            rec_t[r] = t + h
            for q in range(y.shape[0]):
                rec_Y[r, q] = yn[q]
            for q in range(tau.shape[0]):
                rec_tau[r, q] = tau[q]
    acc[i] += 0.5 * h * (epc * epc + epn * epn)
    ep_last[i] = epn
    max_tau[i] = nmax(max_tau[i], tm)
    return True, epn, not inside


def substep(t, k, sub, rest, grid):
    """Where the k-th step of a macro step from t lies: the whole macro step, or (reaching)
    the k-th substep of hr, or (landed in the k-th) the rest of the macro step.

    Parameters
    ----------
    t : float
        The macro step's start.
    k : int
        The substep.
    sub : bool
        A reaching macro step (taken as substeps).
    rest : bool
        The robot landed in substep k: the step to the macro step's end.
    grid : tuple
        As in the module docstring.

    Returns
    -------
    tk, hk : float
        The step's start and length.
    """
    H, _, _, hr = grid
    if not sub:
        return t, H
    if rest:
        return t + (k + 1) * hr, H - (k + 1) * hr
    return t + k * hr, hr


def setvalued_robot(i, params, ampi, dz, grid, cfg, bounds, work, res, rec):
    """Integrate robot i from its start (``work[0]``) over the macro steps.

    A macro step whose robot did not end the last one on the surface (outside the layer)
    is reaching: substeps of hr until one ends on the surface, then one step to the macro
    step's end.  Every step is :func:`setvalued_take`'s, from one place.

    Parameters
    ----------
    i : int
        The robot's row.
    params : tuple
        ``(pp, dP, g, pc)`` of the robot.
    ampi : float
        Its disturbance amplitude.
    dz, grid, cfg, bounds, res, rec : tuple
        As in the module docstring.
    work : tuple
        As :func:`setvalued_step`; its ``y``, the robot's start on entry, is its state at the
        end.
    """
    H, n_steps, n_sub, _ = grid
    counts = rec[0]
    y = work[0]
    epc = path_error(y)
    reach = True
    for j in range(n_steps):
        t = j * H
        sub = reach and n_sub > 1
        k = 0
        rest = False
        while True:
            tk, hk = substep(t, k, sub, rest, grid)
            if sub and not rest:
                counts[1] += 1
            alive, epc, reach = setvalued_take(tk, hk, i, y, epc, params, ampi, dz, cfg, bounds,
                                               work, res, rec)  # fmt: skip
            if not alive:
                return
            if not sub or rest:
                break
            if not reach:  # landed: the rest of the macro step at once
                if k + 1 == n_sub:
                    break
                rest = True
            else:
                k += 1
                if k == n_sub:
                    break


def setvalued(robots, law, dz, grid, cfg, bounds, res, rec, work):
    """Integrate every robot of the batch over ``n_steps`` macro steps (outputs in place).

    Parameters
    ----------
    robots, law, dz, grid, cfg, bounds, res, rec : tuple
        As in the module docstring (``rec_t`` of length 0: no record).
    work : tuple
        ``(y, d, d2, sz, hv, yn, tau)``: buffers (:func:`setvalued_step`; ``y`` the state).
    """
    Y0, PP, DP, AMP = robots
    g, pc = law
    Yout = res[3]
    y = work[0]
    n, ny = Y0.shape
    for i in range(n):
        for k in range(ny):
            y[k] = Y0[i, k]
        setvalued_robot(i, (PP[i], DP[i], g, pc), AMP[i], dz, grid, cfg, bounds, work, res, rec)
        for k in range(ny):
            Yout[i, k] = y[k]
