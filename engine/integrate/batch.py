"""Batch integration: N robots integrated together by a fixed-step scheme.

State array
-----------
``Y`` has shape ``(N, n_y)``, one row per robot, with the layout of the closed loop
(:class:`bhq.engine.model.loop.Loop`): ``[q | v | controller states]`` (kinematic: ``[q]``).
Every step calls the generated closed loop once on the whole active batch; nothing loops
over robots in Python.

Plant
-----
Each robot has its own plant parameters ``pp[i]`` and disturbance ``d[i](t)``; the
controller keeps the nominal parameters of the loop (so a spread is a model error the
controller has to be robust to).

Integrators
-----------
* :func:`integrate_rk4`: classical RK4 at a fixed step, for the smooth loops (kinematic,
  PD, open loop).  The step is not set by hand: :func:`choose_dt_rk4` runs a pilot batch
  at dt₀, dt₀/2, … (step doubling) until two successive resolutions agree.
* :func:`bhq.engine.integrate.setvalued.integrate_smc`: the SMC's set-valued implicit Euler
  (the exact sgn switches infinitely often once the loop slides).

Divergence and freezing
-----------------------
After every step a robot is stopped and frozen at the start of the step (it leaves the
active batch) when

- ``"diverged"``: a non-finite derivative or state, |v| > ``v_max`` or |τ| > ``tau_max``
  (a robot not finite already at t = 0 is frozen there, ``t_stop`` 0: never an error of
  the whole batch, never a step with NaN);
- ``"gimbal_lock"`` (only for a model whose M̄ is singular at cos β = 0): ‖a‖∞ =
  ‖M̄⁻¹ r‖∞ exceeds ``accel_max`` at a stage, or the singular set is crossed within the
  step while a ≠ 0 (the rule of :mod:`bhq.engine.integrate.adaptive`).

All arithmetic is row-wise, so a NaN in one row cannot reach another.

Metrics per robot (:class:`BatchResult`)
----------------------------------------
``e_p0`` = f(x(0), y(0)); ``final_abs_e_p`` = |e_p| at ``t_stop``; ``rms_e_p`` =
sqrt((1/t_stop) ∫₀^t_stop e_p² dt) (trapezoid rule on the step grid); ``max_abs_tau`` =
max |τᵢ| over the step grid (NaN for the kinematic loop); ``status``; ``t_stop``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from bhq.engine.integrate.robots import (
    DEFAULT_BOUNDS,
    BatchResult,
    Bounds,
    Robots,
    batch_result,
    step_grid,
)
from bhq.engine.integrate.stop import DIVERGED, GIMBAL_LOCK, OK, classify, freeze0
from bhq.engine.model.loop import Loop
from bhq.errors import BhqError

__all__ = ["integrate", "integrate_rk4", "choose_dt", "choose_dt_rk4", "stops_agree", "compiled_ok"]


class _Stages:
    """The loop's outputs sliced for the RK4 driver."""

    def __init__(self, loop: Loop, robots: Robots, state: Any) -> None:
        self.loop = loop
        self.state = state
        sl = loop.slices
        self.dy, self.tau, self.a = sl["dy"], sl.get("tau"), sl["a"]
        self.d = robots.disturbance(loop)
        self.ny = loop.n_y
        m = loop.model
        self.iv = slice(m.n_q, m.n_q + m.n_v)
        self.ivc = sl.get("vc")

    def __call__(self, t: float, Y: np.ndarray, pp: np.ndarray, rows: np.ndarray):
        """(dY, tau, anorm, rzero, e_p, vnorm) for the rows."""
        open_loop = self.loop.controller == "open-loop"
        inp = None if open_loop else self.state.input(t, Y, rows)
        out = self.loop.batch(t, Y, pp, self.d(t, rows), inp)
        a = out[:, self.a]
        anorm = np.max(np.abs(a), axis=1) if a.shape[1] else np.zeros(len(rows))
        anorm = np.where(np.isnan(anorm), np.inf, anorm)
        rzero = np.all(a == 0.0, axis=1)
        if self.loop.kinematic:
            tau = np.full((len(rows), 1), np.nan)
            vn = np.max(np.abs(out[:, self.ivc]), axis=1)
        else:
            if self.tau is None:  # the open loop: its inputs
                tau = np.tile(np.asarray(self.loop.inputs(t), dtype=float), (len(rows), 1))
            else:
                tau = out[:, self.tau]
            vn = np.max(np.abs(Y[:, self.iv]), axis=1)
        ep = self.loop.path(Y[:, :2])[:, 0] if open_loop else self.loop.task.error(Y, inp)
        return out[:, self.dy], tau, anorm, rzero, ep, vn


def integrate_rk4(
    loop: Loop,
    robots: Robots,
    t_end: float,
    dt: float,
    bounds: Bounds = DEFAULT_BOUNDS,
    progress: Callable[[float], None] | None = None,
    record: bool = False,
    *,
    backend: str = "numpy",
    threads: int = 1,
) -> BatchResult:
    """Integrate N robots from 0 to ``t_end`` with RK4 at the fixed step ``dt``.

    The step used is t_end / ceil(t_end / dt).  ``progress`` is called with the
    simulated time after each step.  ``backend="numba"``: the compiled driver
    (:func:`bhq.engine.integrate.compiled.integrate_rk4`, its robots over ``threads`` threads)
    where :func:`compiled_ok`.
    """
    if compiled_ok(loop, backend, progress, record):
        from bhq.engine.integrate import compiled

        return compiled.integrate_rk4(loop, robots, t_end, dt, bounds, threads)
    n, n_steps, h = step_grid(robots, t_end, dt)
    Yall = np.array(robots.y0, dtype=float)
    state = loop.task.start(0.0, Yall)
    rhs = _Stages(loop, robots, state)
    status = np.zeros(n, dtype=np.int8)
    reason = np.zeros(n, dtype=np.int8)
    t_stop = np.full(n, float(t_end))
    dyn = loop.dynamic
    max_tau = np.zeros(n) if dyn else np.full(n, np.nan)
    acc = np.zeros(n)
    e_p0 = np.full(n, np.nan)
    ep_last = np.full(n, np.nan)
    act = np.arange(n)
    Y, pp = Yall.copy(), np.asarray(robots.pp, dtype=float)
    lock_on = dyn and loop.model.lock_capable(loop.pp)
    margin = loop.model.module.singular_margin
    nq = loop.model.n_q
    n_rhs = 0
    rec_t, rec_Y, rec_tau = ([], [], []) if record else (None, None, None)

    def stop(mask: np.ndarray, code: int, t: float) -> None:
        rows = act[mask]
        status[rows] = code
        t_stop[rows] = t
        Yall[rows] = Y[mask]

    with np.errstate(all="ignore"):
        k1, tau1, an1, rz1, ep, _ = rhs(0.0, Y, pp, act)
        n_rhs += 1
        e_p0[:] = ep
        ep_prev = ep
        if record:
            rec_t.append(0.0), rec_Y.append(Y.copy()), rec_tau.append(tau1.copy())
        bad0 = ~(np.isfinite(k1).all(axis=1) & np.isfinite(Y).all(axis=1))
        if bad0.any():
            # A robot whose state or derivative is not finite at the start (a sampled start
            # off the path's domain) is frozen there as diverged; the others run on.
            freeze0(bad0, status, reason, t_stop, ep_last, e_p0)
            ok = ~bad0
            act, Y, pp = act[ok], Y[ok], pp[ok]
            k1, tau1, an1, rz1, ep_prev = k1[ok], tau1[ok], an1[ok], rz1[ok], ep[ok]
        for j in range(n_steps):
            t = j * h
            if act.size == 0:
                break
            if dyn:
                tn = np.max(np.abs(tau1), axis=1)
                max_tau[act] = np.maximum(max_tau[act], tn)
            k2, tau2, an2, rz2, _, _ = rhs(t + 0.5 * h, Y + (0.5 * h) * k1, pp, act)
            k3, tau3, an3, rz3, _, _ = rhs(t + 0.5 * h, Y + (0.5 * h) * k2, pp, act)
            k4, tau4, an4, rz4, _, _ = rhs(t + h, Y + h * k3, pp, act)
            n_rhs += 3
            Yn = Y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            nonfinite = ~np.isfinite(Yn).all(axis=1)
            t_new = (j + 1) * h
            # Events (a switching condition holding, a plan's end) at the end of the step.
            if state.has_events and loop.controller != "open-loop":
                with np.errstate(all="ignore"):
                    due = state.due(t_new, Yn, act) & ~nonfinite
                if due.any():
                    state.fire(t_new, Yn[due], act[due])
            k1n, tau1n, an1n, rz1n, epn, vn = rhs(t_new, Yn, pp, act)
            n_rhs += 1
            nonfinite |= ~np.isfinite(k1n).all(axis=1)
            vbad = ~(vn <= bounds.v_max)
            taubad = np.zeros(act.size, dtype=bool)
            accel = np.zeros(act.size, dtype=bool)
            cross = np.zeros(act.size, dtype=bool)
            mg = np.ones(act.size)
            if dyn:
                for tau_s in (tau2, tau3, tau4, tau1n):
                    taubad |= ~(np.max(np.abs(tau_s), axis=1) <= bounds.tau_max)
                if lock_on:
                    for an in (an1, an2, an3, an4, an1n):
                        accel |= ~(an <= bounds.accel_max)
                    mg = margin(Yn[:, :nq])[:, 0]
                    cross = (mg > 0) != (margin(Y[:, :nq])[:, 0] > 0)
                    cross &= ~(rz1 & rz2 & rz3 & rz4 & rz1n)
            st, why = classify(nonfinite, vbad, taubad, accel, cross, mg)
            bad, lock = st == DIVERGED, st == GIMBAL_LOCK
            acc_step = 0.5 * h * (ep_prev * ep_prev + epn * epn)
            stopped = bad | lock
            if stopped.any():
                ok = ~stopped
                stop(bad, DIVERGED, t)
                stop(lock, GIMBAL_LOCK, t)
                reason[act[stopped]] = why[stopped]
                ep_last[act[stopped]] = ep_prev[stopped]
                acc[act[ok]] += acc_step[ok]
                act = act[ok]
                Y, pp = Yn[ok], pp[ok]
                k1, tau1, an1, rz1, ep_prev = k1n[ok], tau1n[ok], an1n[ok], rz1n[ok], epn[ok]
            else:
                acc[act] += acc_step
                Y, k1, tau1, an1, rz1, ep_prev = Yn, k1n, tau1n, an1n, rz1n, epn
            if record and act.size:
                rec_t.append(t_new), rec_Y.append(Y.copy()), rec_tau.append(tau1.copy())
            if progress is not None:
                progress(t_new)
        if act.size:
            Yall[act] = Y
            ep_last[act] = ep_prev
            if dyn:
                max_tau[act] = np.maximum(max_tau[act], np.max(np.abs(tau1), axis=1))
    rec = None
    if record:
        rec = {"t": np.array(rec_t), "Y": np.array(rec_Y), "tau": np.array(rec_tau)}
    return batch_result(status, t_stop, Yall, e_p0, ep_last, acc, max_tau, h, n_steps, n_rhs, record=rec,
                   reason=reason, state=state)  # fmt: skip


def integrate(
    loop: Loop,
    robots: Robots,
    t_end: float,
    dt: float,
    bounds: Bounds = DEFAULT_BOUNDS,
    progress: Callable[[float], None] | None = None,
    *,
    dt_reach: float | None = None,
    record: bool = False,
    backend: str = "numpy",
) -> BatchResult:
    """Integrate N robots with the batch scheme of the loop's controller.

    The SMC with the set-valued / linear-implicit Euler scheme
    (:func:`bhq.engine.integrate.setvalued.integrate_smc`, macro step ``dt``, reaching substep
    ``dt_reach``), every other loop with RK4 at the fixed step ``dt``.  ``backend``
    ``"numba"`` runs the compiled drivers (:mod:`bhq.engine.integrate.compiled`, the same arithmetic)
    where they apply.
    """
    if loop.controller == "smc":
        from bhq.engine.integrate.setvalued import integrate_smc

        return integrate_smc(loop, robots, t_end, dt, dt_reach, bounds, progress, record,
                             backend=backend)  # fmt: skip
    return integrate_rk4(loop, robots, t_end, dt, bounds, progress, record, backend=backend)


def compiled_ok(loop: Loop, backend: str, progress: Any, record: bool) -> bool:
    """Whether a batch integration runs compiled: ``backend == "numba"``, a loop the compiled
    drivers take (:func:`bhq.engine.integrate.compiled.supported`), no per-step progress or record."""
    if backend != "numba" or progress is not None or record:
        return False
    from bhq.engine.integrate.compiled import supported

    return supported(loop)


def stops_agree(prev: BatchResult, fine: BatchResult) -> bool:
    """The status part of the step check: equal statuses, and plausible stop times.

    A numerical instability of a step stops a robot after a number of steps, i.e. at a
    time that shifts systematically with dt, while a physical divergence keeps its
    time.  Past the law's singular set the PD runs are chaotic and single stop times
    scatter (docs/derivation.md §6), so the test is on the median ratio
    t_stop(dt/2) / t_stop(dt) of the stopped robots, and a stop within the first ten
    steps counts as unresolved.
    """
    same = bool(np.array_equal(prev.status, fine.status))
    stopped = (prev.status != OK) & (fine.status != OK)
    if stopped.any():
        ts_c, ts_f = prev.t_stop[stopped], fine.t_stop[stopped]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = float(np.median(ts_f / ts_c))
        same &= bool(np.all(ts_c >= 10 * prev.dt)) and 0.75 <= ratio <= 4 / 3
    return same


def choose_dt_rk4(
    loop: Loop,
    robots: Robots,
    t_end: float,
    *,
    tol: float = 1e-6,
    dt0: float | None = None,
    dt_min: float = 1e-4,
    max_steps: int = 200_000,
    bounds: Bounds = DEFAULT_BOUNDS,
    backend: str = "numpy",
    threads: int = 1,
) -> tuple[float, dict[str, Any]]:
    """The RK4 step by step doubling on a pilot batch (compiled: over ``threads`` threads).

    The pilot batch is run at dt₀, dt₀/2, dt₀/4, …; the first dt whose run agrees with
    the run at dt/2 is returned: the same statuses (:func:`stops_agree`), and for the
    robots that are ok in both max ‖(q, v)(t_end; dt) − (q, v)(t_end; dt/2)‖∞ < ``tol``
    together with the same bound on |e_p(t_end)|.  RK4's error at dt is then about
    16/15 of this difference.

    Returns
    -------
    dt : float
    info : dict
        ``levels`` (dt, error, status agreement), ``converged``, ``tol``, ``pilot_n``.

    Raises
    ------
    BhqError
        If a smaller step would need more than ``max_steps`` steps.
    """
    if dt0 is None:
        dt0 = min(0.05, t_end / 20.0)
    m = loop.model
    nq = m.n_q + (0 if loop.kinematic else m.n_v)
    levels: list[dict[str, Any]] = []
    dt = dt0
    kw = {"backend": backend, "threads": threads}
    prev = integrate_rk4(loop, robots, t_end, dt, bounds, **kw)
    while True:
        fine = integrate_rk4(loop, robots, t_end, dt / 2, bounds, **kw)
        same = stops_agree(prev, fine)
        both = (prev.status == OK) & (fine.status == OK)
        err = 0.0
        if both.any():
            dq = np.max(np.abs(prev.y[both, :nq] - fine.y[both, :nq]))
            de = np.max(np.abs(prev.final_abs_e_p[both] - fine.final_abs_e_p[both]))
            err = float(max(dq, de))
        levels.append({"dt": prev.dt, "error": err, "same_status": same})
        info = {"levels": levels, "tol": tol, "pilot_n": robots.n}
        if same and err < tol:
            return prev.dt, {**info, "converged": True}
        if dt / 2 < dt_min * (1 - 1e-12):
            return fine.dt, {**info, "converged": False}
        if t_end / (dt / 4) > max_steps:
            raise BhqError(
                f"{loop.controller}: the RK4 accuracy check has not settled at dt = {fine.dt:.3g} s "
                f"(error {err:.3g}, statuses {'agree' if same else 'differ'}) and a smaller step "
                f"needs more than {max_steps} steps for t_end = {t_end:g} s: the loop is too stiff "
                "for an explicit fixed step; shorten --t-end or loosen --tol"
            )
        dt /= 2
        prev = fine


def choose_dt(loop: Loop, robots: Robots, t_end: float, **kw) -> tuple[float, dict[str, Any]]:
    """The step of a batch by step doubling on a pilot batch (the scheme's own check).

    RK4 (kinematic, PD, open loop): :func:`choose_dt_rk4` with ``tol``.  SMC:
    :func:`bhq.engine.integrate.setvalued.choose_dt_smc` with ``smc_tol`` and ``smc_rtol``; its
    ``info["dt_reach"]`` is the reaching substep to pass to :func:`integrate`.
    """
    if loop.controller == "smc":
        from bhq.engine.integrate.setvalued import choose_dt_smc

        return choose_dt_smc(
            loop, robots, t_end, tol=kw.get("smc_tol", 1e-3), rtol=kw.get("smc_rtol", 2e-2),
            dt0=kw.get("dt0"), bounds=kw.get("bounds", DEFAULT_BOUNDS),
            backend=kw.get("backend", "numpy"), threads=kw.get("threads", 1),
        )  # fmt: skip
    return choose_dt_rk4(
        loop, robots, t_end, tol=kw.get("tol", 1e-6), dt0=kw.get("dt0"),
        bounds=kw.get("bounds", DEFAULT_BOUNDS), backend=kw.get("backend", "numpy"),
        threads=kw.get("threads", 1),
    )  # fmt: skip
