"""The fixed-step RK4 scheme of a batch: N robots of a smooth loop integrated together.

State array
-----------
``Y`` has shape ``(N, n_y)``, one row per robot, with the layout of the closed loop
(:class:`bhq.engine.model.loop.Loop`): ``[q | v | controller states]`` (kinematic: ``[q]``).
Every stage calls the generated closed loop once on the whole active batch; nothing loops
over robots in Python.

The step
--------
Classical RK4 at the fixed step h = t_end / ceil(t_end / dt): k₁ = F(t, Y), k₂ = F(t + h/2,
Y + h/2 k₁), k₃ = F(t + h/2, Y + h/2 k₂), k₄ = F(t + h, Y + h k₃), Y⁺ = Y + h/6 (k₁ + 2k₂ +
2k₃ + k₄); k₁ of the next step is F at the step's end, where the stop rules
(:mod:`bhq.engine.integrate.stop`) are checked.  The step is not set by hand:
:func:`choose_dt_rk4` runs a pilot batch at dt₀, dt₀/2, … (step doubling) until two
successive resolutions agree.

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

Metrics per robot (:class:`bhq.engine.integrate.robots.BatchResult`)
--------------------------------------------------------------------
``e_p0`` = f(x(0), y(0)); ``final_abs_e_p`` = |e_p| at ``t_stop``; ``rms_e_p`` =
sqrt((1/t_stop) ∫₀^t_stop e_p² dt) (trapezoid rule on the step grid); ``max_abs_tau`` =
max |τᵢ| over the step grid (NaN for the kinematic loop); ``status``; ``t_stop``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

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
from bhq.engine.model.loop import OPEN_LOOP, Loop
from bhq.errors import BhqError

__all__ = ["integrate_rk4", "choose_dt_rk4", "stops_agree"]


class _Stage(NamedTuple):
    """The loop at one stage, for the active rows: its derivative ``k``, the torque ``tau``,
    ‖a‖∞ (inf for NaN) and whether a = 0, the path error ``ep`` and the speed ‖v‖∞."""

    k: np.ndarray
    tau: np.ndarray
    anorm: np.ndarray
    rzero: np.ndarray
    ep: np.ndarray
    vnorm: np.ndarray

    def rows(self, ok: np.ndarray) -> _Stage:
        """The stage for the rows ``ok`` (a mask) only."""
        return _Stage(*(x[ok] for x in self))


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

    def __call__(self, t: float, Y: np.ndarray, pp: np.ndarray, rows: np.ndarray) -> _Stage:
        """(dY, tau, anorm, rzero, e_p, vnorm) for the rows."""
        open_loop = self.loop.controller == OPEN_LOOP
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
        return _Stage(out[:, self.dy], tau, anorm, rzero, ep, vn)


class _Batch:
    """An RK4 run of N robots: the active rows (``act``, their state ``Y`` and plants ``pp``,
    the stage ``head`` at the step's start) and every robot's outcome so far."""

    def __init__(self, loop: Loop, robots: Robots, t_end: float, bounds: Bounds,
                 record: bool) -> None:  # fmt: skip
        n = robots.n
        self.loop, self.bounds = loop, bounds
        self.Yall = np.array(robots.y0, dtype=float)
        self.state = loop.task.start(0.0, self.Yall)
        self.rhs = _Stages(loop, robots, self.state)
        self.status = np.zeros(n, dtype=np.int8)
        self.reason = np.zeros(n, dtype=np.int8)
        self.t_stop = np.full(n, float(t_end))
        self.dyn = loop.dynamic
        self.max_tau = np.zeros(n) if self.dyn else np.full(n, np.nan)
        self.acc = np.zeros(n)
        self.e_p0 = np.full(n, np.nan)
        self.ep_last = np.full(n, np.nan)
        self.act = np.arange(n)
        self.Y, self.pp = self.Yall.copy(), np.asarray(robots.pp, dtype=float)
        self.lock_on = self.dyn and loop.model.lock_capable(loop.pp)
        self.margin = loop.model.module.singular_margin
        self.nq = loop.model.n_q
        self.n_rhs = 0
        self.rec: tuple[list, list, list] | None = ([], [], []) if record else None
        self.head: _Stage

    def start(self) -> None:
        """The first stage at t = 0; the robots not finite there are frozen at the start."""
        head = self.rhs(0.0, self.Y, self.pp, self.act)
        self.n_rhs += 1
        self.e_p0[:] = head.ep
        self.head = head
        self.keep(0.0)
        bad0 = ~(np.isfinite(head.k).all(axis=1) & np.isfinite(self.Y).all(axis=1))
        if bad0.any():
            # A robot whose state or derivative is not finite at the start (a sampled start
            # off the path's domain) is frozen there as diverged; the others run on.
            freeze0(bad0, self.status, self.reason, self.t_stop, self.ep_last, self.e_p0)
            ok = ~bad0
            self.act, self.Y, self.pp = self.act[ok], self.Y[ok], self.pp[ok]
            self.head = head.rows(ok)

    def keep(self, t: float) -> None:
        """Record the active rows' state and torque at ``t`` (with ``record``)."""
        if self.rec is not None:
            rec_t, rec_Y, rec_tau = self.rec
            rec_t.append(t), rec_Y.append(self.Y.copy()), rec_tau.append(self.head.tau.copy())

    def step(self, j: int, h: float) -> None:
        """The step j (from t = j h): its stages, its events, its stop rules."""
        t = j * h
        Y, pp, act, k1 = self.Y, self.pp, self.act, self.head
        if self.dyn:
            tn = np.max(np.abs(k1.tau), axis=1)
            self.max_tau[act] = np.maximum(self.max_tau[act], tn)
        s2 = self.rhs(t + 0.5 * h, Y + (0.5 * h) * k1.k, pp, act)
        s3 = self.rhs(t + 0.5 * h, Y + (0.5 * h) * s2.k, pp, act)
        s4 = self.rhs(t + h, Y + h * s3.k, pp, act)
        self.n_rhs += 3
        Yn = Y + (h / 6.0) * (k1.k + 2.0 * s2.k + 2.0 * s3.k + s4.k)
        nonfinite = ~np.isfinite(Yn).all(axis=1)
        t_new = (j + 1) * h
        # Events (a switching condition holding, a plan's end) at the end of the step.
        if self.state.has_events and self.loop.controller != OPEN_LOOP:
            with np.errstate(all="ignore"):
                due = self.state.due(t_new, Yn, act) & ~nonfinite
            if due.any():
                self.state.fire(t_new, Yn[due], act[due])
        end = self.rhs(t_new, Yn, pp, act)
        self.n_rhs += 1
        nonfinite |= ~np.isfinite(end.k).all(axis=1)
        st, why = self.verdict(Y, Yn, (k1, s2, s3, s4, end), nonfinite)
        self.advance(t, h, Yn, end, st, why)
        if self.act.size:
            self.keep(t_new)

    def verdict(self, Y: np.ndarray, Yn: np.ndarray, stages: tuple[_Stage, ...],
                nonfinite: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """``(status, reason)`` of the step from ``Y`` to ``Yn`` (:func:`classify`): |v| at
        its end, |τ| at its stages after the first, ‖a‖ at all of them and a crossing of
        the singular set (where a ≠ 0 somewhere in the step)."""
        n, b = self.act.size, self.bounds
        vbad = ~(stages[-1].vnorm <= b.v_max)
        taubad = np.zeros(n, dtype=bool)
        accel = np.zeros(n, dtype=bool)
        cross = np.zeros(n, dtype=bool)
        mg = np.ones(n)
        if self.dyn:
            for s in stages[1:]:
                taubad |= ~(np.max(np.abs(s.tau), axis=1) <= b.tau_max)
            if self.lock_on:
                for s in stages:
                    accel |= ~(s.anorm <= b.accel_max)
                mg = self.margin(Yn[:, : self.nq])[:, 0]
                cross = (mg > 0) != (self.margin(Y[:, : self.nq])[:, 0] > 0)
                k1, s2, s3, s4, end = stages
                cross &= ~(k1.rzero & s2.rzero & s3.rzero & s4.rzero & end.rzero)
        return classify(nonfinite, vbad, taubad, accel, cross, mg)

    def advance(self, t: float, h: float, Yn: np.ndarray, end: _Stage, st: np.ndarray,
                why: np.ndarray) -> None:  # fmt: skip
        """Take the step on the rows that pass; freeze the others at its start ``t``."""
        bad, lock = st == DIVERGED, st == GIMBAL_LOCK
        ep_prev = self.head.ep
        acc_step = 0.5 * h * (ep_prev * ep_prev + end.ep * end.ep)
        stopped = bad | lock
        act = self.act
        if not stopped.any():
            self.acc[act] += acc_step
            self.Y, self.head = Yn, end
            return
        ok = ~stopped
        for mask, code in ((bad, DIVERGED), (lock, GIMBAL_LOCK)):
            rows = act[mask]
            self.status[rows] = code
            self.t_stop[rows] = t
            self.Yall[rows] = self.Y[mask]
        self.reason[act[stopped]] = why[stopped]
        self.ep_last[act[stopped]] = ep_prev[stopped]
        self.acc[act[ok]] += acc_step[ok]
        self.act = act[ok]
        self.Y, self.pp = Yn[ok], self.pp[ok]
        self.head = end.rows(ok)

    def finish(self) -> None:
        """The robots still active at t_end: their state, last error and last torque."""
        act = self.act
        if act.size:
            self.Yall[act] = self.Y
            self.ep_last[act] = self.head.ep
            if self.dyn:
                tn = np.max(np.abs(self.head.tau), axis=1)
                self.max_tau[act] = np.maximum(self.max_tau[act], tn)

    def result(self, h: float, n_steps: int) -> BatchResult:
        """The :class:`BatchResult` of the run."""
        rec = None
        if self.rec is not None:
            rec_t, rec_Y, rec_tau = self.rec
            rec = {"t": np.array(rec_t), "Y": np.array(rec_Y), "tau": np.array(rec_tau)}
        return batch_result(self.status, self.t_stop, self.Yall, self.e_p0, self.ep_last,
                            self.acc, self.max_tau, h, n_steps, self.n_rhs, record=rec,
                            reason=self.reason, state=self.state)  # fmt: skip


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

    The step used is t_end / ceil(t_end / dt) (see the module docstring).

    Parameters
    ----------
    loop : Loop
        The closed (or open) loop.
    robots : Robots
        The robots: their plants, starts and disturbances.
    t_end : float
        The end, s.
    dt : float
        The step asked for, s.
    bounds : Bounds
        The stop rules' bounds.
    progress : callable or None
        Called with the simulated time after each step.
    record : bool
        Keep every step's state and torque of the robots (all still active).
    backend : str
        ``"numba"``: the compiled kernel
        (:func:`bhq.engine.integrate.compiled.drivers.integrate_rk4`; the caller chose it,
        :func:`bhq.engine.integrate.compiled.backend.choose_backend`, for a loop the kernels
        take, without progress or record); else the NumPy scheme.
    threads : int
        The compiled kernel's robots are split over this many threads.

    Returns
    -------
    BatchResult
        Every robot's outcome; ``record``: ``t`` (K,), ``Y`` (K, N, n_y), ``tau`` (K, N, n_u).
    """
    if backend == "numba":
        from bhq.engine.integrate.compiled import drivers as compiled

        return compiled.integrate_rk4(loop, robots, t_end, dt, bounds, threads)
    n, n_steps, h = step_grid(robots, t_end, dt)
    run = _Batch(loop, robots, t_end, bounds, record)
    with np.errstate(all="ignore"):
        run.start()
        for j in range(n_steps):
            if run.act.size == 0:
                break
            run.step(j, h)
            if progress is not None:
                progress((j + 1) * h)
        run.finish()
    return run.result(h, n_steps)


def stops_agree(prev: BatchResult, fine: BatchResult) -> bool:
    """The status part of the step check: equal statuses, and plausible stop times.

    A numerical instability of a step stops a robot after a number of steps, i.e. at a
    time that shifts systematically with dt, while a physical divergence keeps its
    time.  Past the law's singular set the PD runs are chaotic and single stop times
    scatter (docs/derivation.md §6), so the test is on the median ratio
    t_stop(dt/2) / t_stop(dt) of the stopped robots, and a stop within the first ten
    steps counts as unresolved.

    Parameters
    ----------
    prev, fine : BatchResult
        The runs at dt and at dt/2.

    Returns
    -------
    bool
        The statuses are equal and the stop times plausible.
    """
    same = bool(np.array_equal(prev.status, fine.status))
    stopped = (prev.status != OK) & (fine.status != OK)
    if stopped.any():
        ts_c, ts_f = prev.t_stop[stopped], fine.t_stop[stopped]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = float(np.median(ts_f / ts_c))
        same &= bool(np.all(ts_c >= 10 * prev.dt)) and 0.75 <= ratio <= 4 / 3
    return same


def _rk4_error(loop: Loop, prev: BatchResult, fine: BatchResult) -> float:
    """max ‖(q, v)(t_end; dt) − (q, v)(t_end; dt/2)‖∞ and |Δ|e_p(t_end)|| over the robots
    ok in both runs (0 if none)."""
    m = loop.model
    nq = m.n_q + (0 if loop.kinematic else m.n_v)
    both = (prev.status == OK) & (fine.status == OK)
    if not both.any():
        return 0.0
    dq = np.max(np.abs(prev.y[both, :nq] - fine.y[both, :nq]))
    de = np.max(np.abs(prev.final_abs_e_p[both] - fine.final_abs_e_p[both]))
    return float(max(dq, de))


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

    Parameters
    ----------
    loop : Loop
        The loop.
    robots : Robots
        The pilot batch.
    t_end : float
        The end, s.
    tol : float
        The bound on the difference between two resolutions.
    dt0 : float or None
        The first step (default min(0.05, t_end/20) s).
    dt_min : float
        Below this step the check gives up (``converged`` False).
    max_steps : int
        The most steps a run may take.
    bounds : Bounds
        The stop rules' bounds.
    backend : str
        The pilots' backend (:func:`integrate_rk4`).
    threads : int
        The compiled pilots' threads.

    Returns
    -------
    dt : float
        The step.
    info : dict
        ``levels`` (dt, error, status agreement), ``converged``, ``tol``, ``pilot_n``.

    Raises
    ------
    BhqError
        If a smaller step would need more than ``max_steps`` steps.
    """
    if dt0 is None:
        dt0 = min(0.05, t_end / 20.0)
    levels: list[dict[str, Any]] = []
    dt = dt0
    kw = {"backend": backend, "threads": threads}
    prev = integrate_rk4(loop, robots, t_end, dt, bounds, **kw)
    while True:
        fine = integrate_rk4(loop, robots, t_end, dt / 2, bounds, **kw)
        same = stops_agree(prev, fine)
        err = _rk4_error(loop, prev, fine)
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
