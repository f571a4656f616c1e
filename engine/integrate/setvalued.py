"""The SMC's implicit scheme: a set-valued (sgn) / linear-implicit (sat) Euler step on a batch.

The exact sgn(s) of the adaptive sliding-mode law (Eqs. 41-52) switches infinitely often
once the loop slides: no ODE solver gets through it (Radau and LSODA stall, BDF fails
at t ≈ 3e-5 s, DOP853 crawls).  The scheme of Acary & Brogliato discretises the sliding
variable implicitly with the set-valued sign and the rest explicitly, per step h:

    T M̄ₚ (v⁺ − v)/h = T (B̄ₚ τ⁺ − V̄ₚ v − Ḡₚ − B̄ₚ d(t)),   T = B̄꜀ B̄ₚ⁻¹,
    τ⁺ = B̄꜀⁻¹ (φ P̂ − K s⁺ − η ς⁺),   s⁺ = s + (v⁺ − v),
    ς⁺ ∈ Sgn(s⁺) (exact sgn)  or  ς⁺ = sat(s⁺/Φ) (boundary layer Φ),

i.e. (T M̄ₚ/h + K) s⁺ + η ς⁺ = c, solved exactly (:func:`solve_switch`); then
q⁺ = q + h Sₚ(q) v⁺, z_d⁺ = z_d + h v_c, P̂⁺ = P̂ − h γ φᵀ s⁺.  Where the continuous loop
slides (Filippov), the scheme gives s⁺ = 0 exactly with ς⁺ the equivalent control: no
chattering, no step collapse, stable at any h for the fast part (K/M̄, η/(Φ M̄)).  It is
first order in h for the slow part; the step check (:func:`choose_dt_smc`) and the tests
show the results do not depend on it.  M̄ₚ is never inverted (v⁺ = v + s⁺ − s), so the
step is defined at the gimbal lock too; the lock is detected from the plant's
acceleration under the applied torque (the generated ``plant``).

The step's pieces are generated with the law (its ``SCHEMES`` entry names them,
``functions``: ``implicit``, the inclusion's G, c, η; ``advance``, the state after the step;
the SMC law is written once, in :mod:`bhq.codegen.loops`); the algebra here is the step
itself, on arrays with a leading batch axis.  ``bhq sim`` runs it on a batch of one,
``bhq sweep`` on thousands.

Steps.  A common grid of macro steps ``dt`` (the sliding phase: the slow motion along the
path); a robot whose last step did *not* end on the surface (sgn: s⁺ ≠ 0; sat: outside
the layer) is *reaching*, and its next macro step is taken as substeps of ``dt_reach``
until a substep ends on the surface, then one step to the end of the macro step.  Every
decision is made on the robot's own row, so its result does not depend on the others in
the batch (chunking invariance).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from bhq.engine.integrate.compiled.kernels_setvalued import PATTERN_0, PATTERN_1
from bhq.engine.integrate.rk4 import stops_agree
from bhq.engine.integrate.robots import (
    DEFAULT_BOUNDS,
    BatchResult,
    Bounds,
    Robots,
    batch_result,
    step_grid,
)
from bhq.engine.integrate.stop import DIVERGED, GIMBAL_LOCK, OK, classify, freeze0
from bhq.engine.model.fusion import fused
from bhq.engine.model.loop import Gen, Loop
from bhq.engine.model.schemes import law_scheme
from bhq.errors import BhqError

__all__ = ["solve_switch", "SMCStep", "integrate_smc", "choose_dt_smc"]


class _Inclusion:
    """G s + η ς = c, row-wise, with ς ∈ Sgn(s) (``width`` 0) or ς = sat(s / width), and
    its nine sign patterns (:func:`solve_switch`)."""

    def __init__(self, g00, g01, g10, g11, eta, c0, c1, width) -> None:
        width = np.asarray(width, dtype=float)
        self.per_row = width.ndim > 0  # one width per robot, or one for all (a plain float)
        self.width = width if self.per_row else float(width)
        self.G, self.eta, self.c0, self.c1 = (g00, g01, g10, g11), eta, c0, c1
        self.sc: np.ndarray | None = None

    def pattern(self, m0: int, m1: int, rows: np.ndarray | None):
        """x, its violation of the pattern's sign conditions, for the rows (None: all);
        and the rows' width."""
        take = (lambda x: x) if rows is None else (lambda x: x[rows])
        a00, a01, a10, a11 = (take(x) for x in self.G)
        e, w = take(self.eta), take(self.width) if self.per_row else self.width
        b0, b1 = take(self.c0) - e * m0, take(self.c1) - e * m1
        if m0 == 0:
            a00, a10 = w * a00 + e, w * a10
        if m1 == 0:
            a01, a11 = w * a01, w * a11 + e
        det = a00 * a11 - a01 * a10
        x0 = (a11 * b0 - a01 * b1) / det
        x1 = (a00 * b1 - a10 * b0) / det
        if m0 == 0 and m1 == 0:
            viol = np.maximum(np.abs(x0), np.abs(x1)) - 1.0
        else:
            scr = take(self.scale())
            v0 = np.abs(x0) - 1.0 if m0 == 0 else (w - m0 * x0) / scr
            v1 = np.abs(x1) - 1.0 if m1 == 0 else (w - m1 * x1) / scr
            viol = np.maximum(v0, v1)
        return x0, x1, np.where(np.isnan(viol), np.inf, viol), w

    def scale(self) -> np.ndarray:
        """A size of s for the consistency test of the saturated patterns (computed once,
        for every row, when a saturated pattern is first tried)."""
        if self.sc is None:
            g00, _, _, g11 = self.G
            self.sc = self.width + (np.abs(self.c0) + np.abs(self.c1) + self.eta) / np.minimum(
                np.abs(g00), np.abs(g11)
            )
        return self.sc


def solve_switch(g00, g01, g10, g11, eta, c0, c1, width):
    """Solve G s + η ς = c with ς = Sgn(s) (``width`` 0) or ς = sat(s / width), row-wise.

    Per component the unknown is ς ∈ [−1, 1] with s = width·ς (on the surface / in the
    layer) or s with ς = ±1 (saturated); each of the nine patterns is a 2×2 linear
    system.  For G positive definite the inclusion is strongly monotone and exactly one
    pattern is consistent; it is found row-wise (the on-surface pattern first, for every
    row at once, and only the rows it does not solve go on).  Where round-off leaves no
    pattern exactly consistent the least inconsistent one is taken.

    Parameters
    ----------
    g00, g01, g10, g11 : ndarray (N,)
        G, per row.
    eta : ndarray (N,)
        η, per row.
    c0, c1 : ndarray (N,)
        c, per row.
    width : float or ndarray (N,)
        The boundary layer's width (0: the exact sgn), one for all rows or per row.

    Returns
    -------
    s0, s1, z0, z1 : ndarray
        s⁺ and ς⁺.
    inside : ndarray of bool
        Both components on the surface (sgn: s⁺ = 0 exactly, sliding) or inside the
        boundary layer (sat).
    """
    inc = _Inclusion(g00, g01, g10, g11, eta, c0, c1, width)
    width = inc.width
    # The sliding (or in-layer) pattern first, on every row.
    x0, x1, best, _ = inc.pattern(0, 0, None)
    s0, s1, z0, z1 = width * x0, width * x1, x0.copy(), x1.copy()
    inside = np.ones(c0.shape[0], dtype=bool)
    rows = np.flatnonzero(best > 1e-13)
    # the sign patterns after all-inside, in the kernels' order (0: on the surface or inside
    # the boundary layer, ±1: saturated with that sign)
    for m0, m1 in zip(PATTERN_0, PATTERN_1, strict=True):
        if rows.size == 0:
            break
        x0, x1, viol, w = inc.pattern(m0, m1, rows)
        better = viol < best[rows]
        tr = rows[better]
        best[tr] = viol[better]
        wb = w[better] if inc.per_row else w
        s0[tr] = wb * x0[better] if m0 == 0 else x0[better]
        s1[tr] = wb * x1[better] if m1 == 0 else x1[better]
        z0[tr] = x0[better] if m0 == 0 else float(m0)
        z1[tr] = x1[better] if m1 == 0 else float(m1)
        inside[tr] = False
        rows = rows[best[rows] > 1e-13]
    return s0, s1, z0, z1, inside


class SMCStep:
    """One step of the scheme for the rows of a batch (see the module docstring).

    The arithmetic of the step is generated (the law's ``functions``, :func:`law_scheme`:
    ``implicit``, the inclusion's G, c, η; ``advance``, the state after the step and the
    applied torque); the set-valued solve between them is :func:`solve_switch`.
    """

    def __init__(self, loop: Loop, robots: Robots, bounds: Bounds, state=None) -> None:
        scheme = law_scheme(loop)
        if "functions" not in scheme:
            raise BhqError(
                "the set-valued scheme is for a set-valued law; use "
                "bhq.engine.integrate.batch.integrate"
            )
        m = loop.model.module
        self.loop, self.bounds = loop, bounds
        sfx = loop.suffix
        implicit, advance = scheme["functions"]["implicit"], scheme["functions"]["advance"]
        if loop.fused is not None:  # a single path: the step's pieces fused with it
            fi, fa = fused(m, implicit, loop.path), fused(m, advance, loop.path)
            self.implicit, self.advance = Gen(fi.batch, fi.scalar), Gen(fa.batch, fa.scalar)
        else:  # the task's input fed to the generic pieces (bhq.engine.tasks.task)
            self.implicit = Gen.of(m, f"{implicit}{sfx}")
            self.advance = Gen.of(m, f"{advance}{sfx}")
        self.fuse = loop.fused is not None
        self.plant, self.margin = Gen.of(m, "plant"), Gen.of(m, "singular_margin")
        self.state = (
            loop.task.start(0.0, np.asarray(robots.y0, dtype=float)) if state is None else state
        )
        self.g, self.pc = list(loop.g), loop.pc.tolist()
        self.nq, self.nv, self.ny = loop.model.n_q, loop.model.n_v, loop.n_y
        self.width = smoothing_width(loop, scheme)
        self.d = robots.disturbance(loop)
        self.lock = loop.model.lock_capable(loop.pp)

    def __call__(self, t: float, Y: np.ndarray, pp: np.ndarray, rows: np.ndarray, h: float) -> dict:
        """``Yn``, ``tau`` (applied over the step), ``inside``, ``ep``/``epn`` (e_p at t, t + h),
        ``bad`` (diverged) and ``lock`` (gimbal lock in the step)."""
        ny, g, pc = self.ny, self.g, self.pc
        d = self.d(t, rows)
        fv = self.state.input(t, Y, rows)
        inp = () if self.fuse else (fv,)
        G = self.implicit(Y, *inp, d, g, pc, pp, [h])
        n0, n1, z0, z1, inside = solve_switch(
            G[:, 0], G[:, 1], G[:, 2], G[:, 3], G[:, 6], G[:, 4], G[:, 5], self.width
        )
        sz = np.stack([n0, n1, z0, z1], -1)
        out = self.advance(Y, *inp, d, g, pc, pp, [h], sz)
        Yn, tau = out[:, :ny], out[:, ny:]
        task = self.loop.task
        epn = task.error(Yn, self.state.input(t + h, Yn, rows))
        status, why = self.verdict(t, h, Y, Yn, tau, epn, pp, rows)
        bad, lock = status == DIVERGED, status == GIMBAL_LOCK
        return {"Yn": Yn, "tau": tau, "inside": inside, "ep": task.error(Y, fv), "epn": epn,
                "bad": bad, "lock": lock, "why": why}  # fmt: skip

    def verdict(self, t: float, h: float, Y: np.ndarray, Yn: np.ndarray, tau: np.ndarray,
                epn: np.ndarray, pp: np.ndarray, rows: np.ndarray):  # fmt: skip
        """``(status, reason)`` of the step from ``Y`` to ``Yn`` (:func:`classify`)."""
        nq, nv = self.nq, self.nv
        n = Y.shape[0]
        nonfinite = ~np.isfinite(Yn).all(axis=1) | ~np.isfinite(epn)
        vbad = ~(np.max(np.abs(Yn[:, nq : nq + nv]), axis=1) <= self.bounds.v_max)
        taubad = ~(np.max(np.abs(tau), axis=1) <= self.bounds.tau_max)
        accel = cross = np.zeros(n, dtype=bool)
        mg = np.ones(n)
        if self.lock:
            # The torque applied over the step, held at its end state, against the plant's
            # M̄ there; and a crossing of the singular set within the step (where a ≠ 0).
            a = self.plant(Yn[:, : nq + nv], tau, self.d(t + h, rows), pp)[:, nq + nv :]
            accel = ~(np.max(np.abs(a), axis=1) <= self.bounds.accel_max)
            mg = self.margin(Yn[:, :nq])[:, 0]
            cross = (mg > 0) != (self.margin(Y[:, :nq])[:, 0] > 0)
        return classify(nonfinite, vbad, taubad, accel, cross, mg)


def smoothing_width(loop: Loop, scheme: dict[str, Any] | None = None) -> float:
    """The boundary layer's width of a set-valued law: its gain ``smoothed_by`` (0: the
    exact sgn).

    Parameters
    ----------
    loop : Loop
        A loop of a set-valued law.
    scheme : dict, optional
        Its :func:`law_scheme` (default: computed).

    Returns
    -------
    float
        The width (the gain's value), 0 for a law with no smoothing gain.
    """
    by = (law_scheme(loop) if scheme is None else scheme).get("smoothed_by")
    if by is None:
        return 0.0
    return dict(zip(loop.model.gains(loop.controller), loop.g, strict=True))[by]


def _on_kernels(loop: Loop, robots: Robots, t_end: float, grid: tuple, bounds: Bounds,
                record: bool, backend: str, threads: int) -> BatchResult | None:  # fmt: skip
    """The run on the kernels the caller chose (``backend`` numba, or python: interpreted;
    :func:`bhq.engine.integrate.compiled.backend.choose_backend` weighed the deadline), or
    None for the NumPy scheme: an interpreted run where CPython raises (where NumPy's rules
    give inf or nan)."""
    dt, dt_reach = grid
    if backend == "numba":
        from bhq.engine.integrate.compiled import drivers

        return drivers.integrate_smc(loop, robots, t_end, dt, dt_reach, bounds, record, threads)
    if backend == "python":
        from bhq.engine.integrate.compiled import drivers

        try:
            return drivers.integrate_smc(loop, robots, t_end, dt, dt_reach, bounds, record,
                                         interpreted=True)  # fmt: skip
        except (ArithmeticError, ValueError):  # where NumPy gives inf/nan: its scheme
            return None
    return None


class _Run:
    """A run of the scheme on N robots: their state ``Y``, who is ``alive`` and ``reach``-ing,
    and every robot's outcome so far."""

    def __init__(self, loop: Loop, robots: Robots, t_end: float, dt: float,
                 dt_reach: float | None, bounds: Bounds, record: bool) -> None:  # fmt: skip
        n, self.n_steps, self.H = step_grid(robots, t_end, dt)
        self.n_sub = 1 if dt_reach is None else max(1, int(round(self.H / dt_reach)))
        self.hr = self.H / self.n_sub
        self.loop = loop
        self.step = SMCStep(loop, robots, bounds)
        self.state = self.step.state
        self.Y = np.array(robots.y0, dtype=float)
        self.pp = np.asarray(robots.pp, dtype=float)
        self.status = np.zeros(n, dtype=np.int8)
        self.reason = np.zeros(n, dtype=np.int8)
        self.t_stop = np.full(n, float(t_end))
        self.max_tau = np.zeros(n)
        self.acc = np.zeros(n)
        self.reach = np.ones(n, dtype=bool)  # every robot starts off the surface (s(0) ≠ 0)
        self.alive = np.ones(n, dtype=bool)
        self.n_calls = self.n_sub_steps = 0
        self.interrupted: float | None = None
        self.rec: dict[str, list] | None = (
            {"t": [0.0], "Y": [self.Y[0].copy()], "tau": []} if record else None
        )

    def start(self) -> None:
        """e_p at t = 0; a robot off the path's domain (or not finite) there is frozen as
        diverged, never stepped (its implicit solve would be asked to converge on NaN)."""
        Y, n = self.Y, self.Y.shape[0]
        self.e_p0 = self.loop.task.error(Y, self.state.input(0.0, Y, np.arange(n))).copy()
        self.ep_last = self.e_p0.copy()
        bad0 = ~(np.isfinite(self.e_p0) & np.isfinite(Y).all(axis=1))
        if bad0.any():
            freeze0(bad0, self.status, self.reason, self.t_stop, self.ep_last, self.e_p0)
            self.alive &= ~bad0

    def advance(self, rows: np.ndarray, t: float, h: float) -> np.ndarray:
        """One step (t, h) of the robots ``rows``: those that pass it are kept (and returned),
        the others stopped at t."""
        out = self.step(t, self.Y[rows], self.pp[rows], rows, h)
        self.n_calls += 1
        bad, lock = out["bad"], out["lock"]
        stopped = bad | lock
        if stopped.any():
            self.status[rows[bad]] = DIVERGED
            self.status[rows[lock]] = GIMBAL_LOCK
            self.reason[rows[stopped]] = out["why"][stopped]
            self.t_stop[rows[stopped]] = t
            self.alive[rows[stopped]] = False
        ok = ~stopped
        ro = rows[ok]
        self.Y[ro] = out["Yn"][ok]
        ep, epn = out["ep"][ok], out["epn"][ok]
        self.acc[ro] += 0.5 * h * (ep * ep + epn * epn)
        self.ep_last[ro] = epn
        self.max_tau[ro] = np.maximum(self.max_tau[ro], np.max(np.abs(out["tau"][ok]), axis=1))
        self.reach[ro] = ~out["inside"][ok]
        if self.rec is not None and ro.size:
            rec = self.rec
            rec["t"].append(t + h), rec["Y"].append(self.Y[0].copy())
            rec["tau"].append(out["tau"][0])
        return ro

    def macro_step(self, j: int) -> bool:
        """The macro step j: the sliding robots at once, then the reaching ones
        (:meth:`reaching`).  False if no robot is alive."""
        t, H = j * self.H, self.H
        act = np.flatnonzero(self.alive)
        if act.size == 0:
            return False
        slide = act[~self.reach[act]]
        if slide.size:
            self.advance(slide, t, H)
        # (read after the sliding robots' step: one that left the surface is reaching now)
        cur = act[self.reach[act]]
        if cur.size and self.n_sub == 1:
            self.advance(cur, t, H)
        elif cur.size:
            self.reaching(cur, t)
        self.events(j, act)
        return True

    def reaching(self, cur: np.ndarray, t: float) -> None:
        """A reaching macro step from t: substeps of ``hr`` until one ends on the surface (in
        the layer), then one step to the macro step's end."""
        H, hr = self.H, self.hr
        for k in range(self.n_sub):
            ro = self.advance(cur, t + k * hr, hr)
            self.n_sub_steps += 1
            on = ~self.reach[ro]
            landed, cur = ro[on], ro[~on]
            if landed.size and k + 1 < self.n_sub:
                self.advance(landed, t + (k + 1) * hr, H - (k + 1) * hr)
            if cur.size == 0:
                break

    def events(self, j: int, act: np.ndarray) -> None:
        """Events (a switching condition holding, a plan's end) at the end of the macro step."""
        state = self.state
        act = np.flatnonzero(self.alive) if state.has_events else act[:0]
        if act.size:
            tn, Y = (j + 1) * self.H, self.Y
            due = state.due(tn, Y[act], act)
            if due.any():
                state.fire(tn, Y[act[due]], act[due])
                self.ep_last[act[due]] = self.loop.task.error(
                    Y[act[due]], state.input(tn, Y[act[due]], act[due])
                )

    def interrupt(self, t: float) -> None:
        """The deadline passed at ``t``: the robots still alive stop there."""
        self.interrupted = t
        self.t_stop[self.alive] = t

    def result(self) -> BatchResult:
        """The :class:`BatchResult` of the run (``info``: the reaching substep and counts)."""
        info = {"dt_reach": self.hr, "n_sub": self.n_sub, "reaching_substeps": self.n_sub_steps}
        if self.interrupted is not None:
            info["interrupted"] = self.interrupted
        record_out = None
        if self.rec is not None:
            record_out = {k: np.array(v) for k, v in self.rec.items()}
        return batch_result(self.status, self.t_stop, self.Y, self.e_p0, self.ep_last, self.acc,
                            self.max_tau, self.H, self.n_steps, self.n_calls, info, record_out,
                            self.reason, self.state)  # fmt: skip


def integrate_smc(
    loop: Loop,
    robots: Robots,
    t_end: float,
    dt: float,
    dt_reach: float | None = None,
    bounds: Bounds = DEFAULT_BOUNDS,
    progress: Callable[[float], None] | None = None,
    record: bool = False,
    deadline: float | None = None,
    *,
    backend: str = "numpy",
    threads: int = 1,
) -> BatchResult:
    """Integrate N robots of a set-valued law with the scheme (macro step ``dt``, reaching
    substep ``dt_reach``).

    Stops, as :func:`bhq.engine.integrate.rk4.integrate_rk4`: ``diverged`` and, for a model
    with a gimbal lock, ``gimbal_lock``; the robot is frozen at the start of that step.
    ``max_abs_tau`` is over the applied torques, ``rms_e_p`` the trapezoid rule on each
    robot's own steps.

    Parameters
    ----------
    loop : Loop
        A loop of a set-valued law (its sgn exact or smoothed by a boundary layer).
    robots : Robots
        The robots.
    t_end : float
        The end, s.
    dt : float
        The macro step asked for, s (the step used: t_end / ceil(t_end / dt)).
    dt_reach : float or None
        The reaching substep asked for, s (None: none, reaching robots take macro steps).
    bounds : Bounds
        The stop rules' bounds.
    progress : callable or None
        Called with the simulated time after each macro step.
    record : bool
        Keep every step's end state and applied torque of robot 0 (a batch of one).
    deadline : float or None
        A ``time.monotonic()`` value after which the integration stops at the end of a
        macro step (``info["interrupted"]`` is then the time reached).
    backend : str
        As the caller chose it (:func:`bhq.engine.integrate.compiled.backend.choose_backend`):
        ``"numba"``, the compiled kernel
        (:func:`bhq.engine.integrate.compiled.drivers.integrate_smc`; its ``n_rhs`` counts
        robot-steps); ``"python"``, the same kernel run by CPython (the NumPy scheme where
        it meets a non-finite value); else the NumPy scheme.  The kernels do not look at
        ``deadline``: ``choose_backend`` gives them only runs that end well within it.
    threads : int
        The compiled kernel's robots (without a record) are split over this many threads.

    Returns
    -------
    BatchResult
        Every robot's outcome; ``info``: ``dt_reach``, ``n_sub``, ``reaching_substeps`` (and
        ``backend`` from the kernels); ``record``: ``t`` (K,), ``Y`` (K, n_y), ``tau``
        (K − 1, n_u).
    """
    res = _on_kernels(loop, robots, t_end, (dt, dt_reach), bounds, record, backend,
                      threads)  # fmt: skip
    if res is not None:
        return res
    run = _Run(loop, robots, t_end, dt, dt_reach, bounds, record)
    with np.errstate(all="ignore"):
        run.start()
        for j in range(run.n_steps):
            if not run.macro_step(j):
                break
            if progress is not None:
                progress((j + 1) * run.H)
            if deadline is not None and time.monotonic() > deadline:
                run.interrupt((j + 1) * run.H)
                break
    return run.result()


def _differences(loop: Loop, prev: BatchResult, fine: BatchResult) -> dict:
    """What the set-valued step check compares between two resolutions.

    ``abs``: ‖Δ(q, v)(t_end)‖∞ and |Δ|e_p(t_end)|| over the robots ok in both.  ``rel``:
    the largest relative change of P̂ (at t_stop), max |τ| (robots ok or at the gimbal
    lock in both), RMS e_p (ok in both) and t_stop (at the gimbal lock in both).
    """
    m = loop.model
    nqv = m.n_q + m.n_v
    same = prev.status == fine.status
    both = same & (prev.status == OK)
    cmp_ = same & ((prev.status == OK) | (prev.status == GIMBAL_LOCK))
    lk = same & (prev.status == GIMBAL_LOCK)
    a, b = prev, fine
    out = {"abs": 0.0, "rel": 0.0, "P_hat": 0.0, "max_abs_tau": 0.0, "rms_e_p": 0.0, "t_stop": 0.0}
    with np.errstate(divide="ignore", invalid="ignore"):
        if both.any():
            dq = np.max(np.abs(a.y[both, :nqv] - b.y[both, :nqv]))
            de = np.max(np.abs(a.final_abs_e_p[both] - b.final_abs_e_p[both]))
            out["abs"] = float(max(dq, de))
            drms = np.abs(a.rms_e_p[both] - b.rms_e_p[both]) / b.rms_e_p[both]
            out["rms_e_p"] = float(np.nanmax(drms))
        if cmp_.any():
            ph_a, ph_b = a.y[cmp_, nqv + 2 :], b.y[cmp_, nqv + 2 :]
            p_nom = float(np.max(np.abs(m.P(loop.pc))))
            scale = np.maximum(np.max(np.abs(ph_b), axis=1), 1e-3 * p_nom)
            out["P_hat"] = float(np.max(np.max(np.abs(ph_a - ph_b), axis=1) / scale))
            dtau = np.abs(a.max_abs_tau[cmp_] - b.max_abs_tau[cmp_]) / b.max_abs_tau[cmp_]
            out["max_abs_tau"] = float(np.nanmax(dtau))
        if lk.any():
            out["t_stop"] = float(np.max(np.abs(a.t_stop[lk] - b.t_stop[lk]) / b.t_stop[lk]))
    out["rel"] = max(out["P_hat"], out["max_abs_tau"], out["rms_e_p"], out["t_stop"])
    return out


class _StepCheck:
    """The pilot runs of :func:`choose_dt_smc` and their comparisons (``levels``)."""

    def __init__(self, loop: Loop, robots: Robots, t_end: float, tol: float, rtol: float,
                 bounds: Bounds, backend: str, threads: int) -> None:  # fmt: skip
        self.loop, self.robots, self.t_end = loop, robots, t_end
        self.tol, self.rtol, self.bounds = tol, rtol, bounds
        self.backend, self.threads = backend, threads
        self.levels: list[dict[str, Any]] = []

    def run(self, dt: float, hr: float) -> BatchResult:
        """The pilots at macro step ``dt`` and reaching substep ``hr``."""
        return integrate_smc(self.loop, self.robots, self.t_end, dt, hr, self.bounds,
                             backend=self.backend, threads=self.threads)  # fmt: skip

    def agree(self, stage: str, prev: BatchResult, fine: BatchResult) -> bool:
        """Whether two resolutions agree (recorded in ``levels``)."""
        same = stops_agree(prev, fine)
        d = _differences(self.loop, prev, fine)
        ok = same and d["abs"] < self.tol and d["rel"] < self.rtol
        self.levels.append({"stage": stage, "dt": prev.dt, "dt_reach": prev.info["dt_reach"],
                            "same_status": same, **d, "agree": ok})  # fmt: skip
        return ok

    def reaching(self, dt0: float, dt_reach_min: float) -> tuple[BatchResult, bool]:
        """Stage 1: the reaching substep at the macro step dt₀: dt₀/16, dt₀/32, … until two
        successive agree.  Returns the coarser run of the two, and whether they agreed."""
        hr = dt0 / 16
        prev = self.run(dt0, hr)
        while True:
            fine = self.run(dt0, hr / 2)
            if self.agree("reach", prev, fine):
                return prev, True
            if hr / 2 < dt_reach_min:
                return fine, False
            hr /= 2
            prev = fine

    def macro(self, prev: BatchResult, dt0: float, max_steps: int) -> BatchResult:
        """Stage 2: the macro step with the reaching substep of ``prev``: dt₀, dt₀/2, … until
        two successive agree.  Returns the coarser run of the two."""
        hr = prev.info["dt_reach"]
        dt, t_end = dt0, self.t_end
        while True:
            if t_end / (dt / 2) > max_steps:
                d = self.levels[-1]
                names = law_scheme(self.loop)["settings"]
                flags = " / ".join(
                    f"--{names[k].replace('_', '-')}" for k in ("check_tol", "check_rtol")
                )
                raise BhqError(
                    f"{self.loop.controller}: the step check of the implicit scheme has not "
                    f"settled at dt = {prev.dt:.3g} s (differences {d['abs']:.3g} absolute, "
                    f"{d['rel']:.3g} relative) and a smaller step needs more than {max_steps} "
                    f"steps for t_end = {t_end:g} s; shorten --t-end or loosen {flags}"
                )
            fine = self.run(dt / 2, hr)
            if self.agree("macro", prev, fine):
                return prev
            dt /= 2
            prev = fine


def choose_dt_smc(
    loop: Loop,
    robots: Robots,
    t_end: float,
    *,
    tol: float = 1e-3,
    rtol: float = 2e-2,
    dt0: float | None = None,
    dt_reach_min: float = 1e-7,
    max_steps: int = 200_000,
    bounds: Bounds = DEFAULT_BOUNDS,
    backend: str = "numpy",
    threads: int = 1,
) -> tuple[float, dict[str, Any]]:
    """Macro step and reaching substep of :func:`integrate_smc` by step doubling (compiled:
    the pilots over ``threads`` threads).

    The scheme is first order, so the change between dt and dt/2 is itself the error
    estimate of the coarser run.  Two stages on the pilot batch: (1) the reaching
    substep at the macro step dt₀ (default min(0.05, t_end/20) s): dt₀/16, dt₀/32, … until
    two successive ones agree; (2) the macro step with that dt_reach: dt₀, dt₀/2, … until
    two successive agree.  *Agree*: the statuses and stop times as
    :func:`bhq.engine.integrate.rk4.stops_agree`, ‖Δ(q, v)(t_end)‖∞ and |Δ|e_p|| below
    ``tol``, and the relative changes of :func:`_differences` below ``rtol``.

    Parameters
    ----------
    loop : Loop
        A loop of a set-valued law.
    robots : Robots
        The pilot batch.
    t_end : float
        The end, s.
    tol, rtol : float
        The bounds on the absolute and the relative differences of two resolutions.
    dt0 : float or None
        The first macro step (default min(0.05, t_end/20) s).
    dt_reach_min : float
        Below this reaching substep stage 1 gives up (``converged`` False).
    max_steps : int
        The most macro steps a run may take.
    bounds : Bounds
        The stop rules' bounds.
    backend : str
        The pilots' backend (:func:`integrate_smc`).
    threads : int
        The compiled pilots' threads.

    Returns
    -------
    dt : float
        The macro step.
    info : dict
        ``dt_reach``, ``levels``, ``converged``, ``tol``, ``rtol``, ``pilot_n``, ``scheme``.

    Raises
    ------
    BhqError
        If a smaller macro step would need more than ``max_steps`` steps.
    """
    if dt0 is None:
        dt0 = min(0.05, t_end / 20.0)
    check = _StepCheck(loop, robots, t_end, tol, rtol, bounds, backend, threads)
    prev, converged = check.reaching(dt0, dt_reach_min)
    prev = check.macro(prev, dt0, max_steps)
    width = smoothing_width(loop)
    info = {
        "scheme": "set-valued implicit Euler" if width <= 0 else "linear-implicit Euler (boundary layer)",
        "dt_reach": prev.info["dt_reach"], "levels": check.levels, "converged": converged,
        "tol": tol, "rtol": rtol, "pilot_n": robots.n,
    }  # fmt: skip
    return prev.dt, info
