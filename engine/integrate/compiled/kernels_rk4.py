"""Classical RK4 at a fixed step on a batch of robots, robot by robot: the kernels of
:func:`bhq.engine.integrate.rk4.integrate_rk4`.

Per step h from Y (k₁ = f(t, Y) known from the last step)::

    k₂ = f(t + h/2, Y + (h/2) k₁),  k₃ = f(t + h/2, Y + (h/2) k₂),  k₄ = f(t + h, Y + h k₃),
    Yₙ = Y + (h/6) (((k₁ + 2 k₂) + 2 k₃) + k₄),

then f at Yₙ, which is the next step's k₁.  The step is checked by the stop rule of
:mod:`bhq.engine.integrate.stop` (its |τ| and ‖a‖∞ over every stage, the singular set's
crossing from Y to Yₙ); a robot that stops is frozen at the step's start.  The NumPy
scheme does the same arithmetic in the same order on each robot's row, so the two agree
to round-off; a robot's result does not depend on the others in its batch.

The robots' data come in tuples: ``robots = (Y0, PP, DP, AMP)`` (starts, plants, regressor
differences, disturbance amplitudes), ``law = (g, pc)``, ``dz`` (see
:func:`bhq.engine.integrate.compiled.common.dist`), ``steps = (h, n_steps, dynamic,
lock_on)``, ``bounds = (v_max, tau_max, accel_max)``, the outputs ``out = (status,
reason, t_stop, Yout, e_p0, ep_last, acc, max_tau, bad0)`` and the buffers ``buf``.
"""

from __future__ import annotations

import math

from bhq.engine.integrate.compiled.bound import margin, path_error, stage
from bhq.engine.integrate.compiled.common import (
    absmax,
    allfinite,
    classify,
    dist,
    inlined,
    nmax,
)

__all__ = ["rk4", "rk4_step"]


def rk4(robots, law, dz, steps, bounds, out, buf):
    """Integrate every robot of the batch from 0 to n_steps h (the outputs filled in place).

    Parameters
    ----------
    robots : tuple
        ``(Y0, PP, DP, AMP)``: (n, n_y) starts, (n, n_p) plants, (n, ·) regressor
        differences, (n,) disturbance amplitudes.
    law : tuple
        ``(g, pc)``: the controller's gains and nominal parameters.
    dz : tuple
        The disturbance ``(dc, dA, dw, omega)``.
    steps : tuple
        ``(h, n_steps, dynamic, lock_on)``: the step, their number, whether the loop has
        torques, whether the gimbal lock is checked.
    bounds : tuple
        ``(v_max, tau_max, accel_max)``.
    out : tuple
        ``(status, reason, t_stop, Yout, e_p0, ep_last, acc, max_tau, bad0)``, (n,) each but
        Yout (n, n_y); ``bad0`` marks a robot not finite at the start (left to the caller).
    buf : tuple
        ``(Y, Yn, ys, d, ks, taus)``: the state, the step's end, a stage's state, the
        disturbance, and the five stages' ẏ and τ (k₁, k₂, k₃, k₄, and the next step's k₁).
    """
    Y0, PP, DP, AMP = robots
    g, pc = law
    status, reason, t_stop, Yout, e_p0, ep_last, acc, max_tau, bad0 = out
    h, n_steps, dyn, _ = steps
    Y, Yn, _, d, ks, taus = buf
    k1, k1n, tau1, tau1n = ks[0], ks[4], taus[0], taus[4]
    n, ny = Y0.shape
    nu = d.shape[0]
    for i in range(n):
        params, ampi = (PP[i], DP[i], g, pc), AMP[i]
        for k in range(ny):
            Y[k] = Y0[i, k]
        dist(0.0, dz, ampi, d)
        an1, rz1, _ = stage(Y, params, d, k1, tau1)
        ep_prev = path_error(Y)
        e_p0[i] = ep_prev
        if not allfinite(k1):  # left to the caller (frozen at the start)
            bad0[i] = True
            continue
        st = 0
        for j in range(n_steps):
            t = j * h
            if dyn:
                max_tau[i] = nmax(max_tau[i], absmax(tau1, 0, nu))
            st, why, an1, rz1, epn = rk4_step(t, j, params, ampi, dz, steps, bounds, buf, an1, rz1)
            if st != 0:  # frozen at the step's start
                status[i], reason[i], t_stop[i] = st, why, t
                break
            acc[i] += 0.5 * h * (ep_prev * ep_prev + epn * epn)
            for k in range(ny):
                Y[k] = Yn[k]
                k1[k] = k1n[k]
            for k in range(nu):
                tau1[k] = tau1n[k]
            ep_prev = epn
        for k in range(ny):
            Yout[i, k] = Y[k]
        ep_last[i] = ep_prev
        if dyn and st == 0:
            max_tau[i] = nmax(max_tau[i], absmax(tau1, 0, nu))


@inlined
def rk4_step(t, j, params, ampi, dz, steps, bounds, buf, an1, rz1):
    """The step j from t = j h: the stages, Yₙ and f(Yₙ) into ``buf``, and the stop rule
    (:func:`bhq.engine.integrate.stop.classify`: |τ| and ‖a‖∞ over the stages, the singular
    set's crossing from Y to Yₙ where a ≠ 0).

    Parameters
    ----------
    t : float
        The step's start.
    j : int
        Its index (the end is (j + 1) h).
    params : tuple
        ``(pp, dP, g, pc)`` of the robot.
    ampi : float
        Its disturbance amplitude.
    dz, steps, bounds, buf : tuple
        As :func:`rk4` (k₁ and τ₁ at Y on entry).
    an1 : float
        ‖a‖∞ of the first stage.
    rz1 : bool
        a = 0 at the first stage.

    Returns
    -------
    status, reason : int
        The step's codes (0, 0: good).
    an1n : float
        ‖a‖∞ at Yₙ.
    rz1n : bool
        a = 0 at Yₙ.
    epn : float
        e_p at Yₙ.
    """
    h, _, dyn, lock_on = steps
    v_max, tau_max, accel_max = bounds
    Y, Yn, ys, d, ks, taus = buf
    k1, k2, k3, k4, k1n = ks
    ny = Y.shape[0]
    for k in range(ny):
        ys[k] = Y[k] + (0.5 * h) * k1[k]
    dist(t + 0.5 * h, dz, ampi, d)
    an2, rz2, _ = stage(ys, params, d, k2, taus[1])
    for k in range(ny):
        ys[k] = Y[k] + (0.5 * h) * k2[k]
    an3, rz3, _ = stage(ys, params, d, k3, taus[2])
    for k in range(ny):
        ys[k] = Y[k] + h * k3[k]
    dist(t + h, dz, ampi, d)
    an4, rz4, _ = stage(ys, params, d, k4, taus[3])
    nonfinite = False
    for k in range(ny):
        Yn[k] = Y[k] + (h / 6.0) * (((k1[k] + 2.0 * k2[k]) + 2.0 * k3[k]) + k4[k])
        if not math.isfinite(Yn[k]):
            nonfinite = True
    dist((j + 1) * h, dz, ampi, d)
    an1n, rz1n, vn = stage(Yn, params, d, k1n, taus[4])
    epn = path_error(Yn)
    nonfinite = nonfinite or not allfinite(k1n)
    taubad, accel, cross, mg = False, False, False, 1.0
    if dyn:
        for s in range(1, 5):  # the stages of this step (τ₁ was the last step's)
            taubad = taubad or not (absmax(taus[s], 0, taus[s].shape[0]) <= tau_max)
        if lock_on:
            for an in (an1, an2, an3, an4, an1n):
                accel = accel or not (an <= accel_max)
            mg = margin(Yn)
            cross = (mg > 0) != (margin(Y) > 0)
            cross = cross and not (rz1 and rz2 and rz3 and rz4 and rz1n)
    st, why = classify(nonfinite, not (vn <= v_max), taubad, accel, cross, mg)
    return st, why, an1n, rz1n, epn
