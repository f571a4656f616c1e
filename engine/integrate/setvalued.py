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

The step's pieces come from the model's generated ``smc_terms`` (the SMC law is written
once, in :mod:`bhq.codegen.loops`); the algebra here is the step itself, on arrays with a
leading batch axis.  ``bhq sim`` runs it on a batch of one, ``bhq sweep`` on thousands.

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

from bhq.engine.integrate.batch import stops_agree
from bhq.engine.integrate.robots import (
    DEFAULT_BOUNDS,
    BatchResult,
    Bounds,
    Robots,
    batch_result,
    step_grid,
)
from bhq.engine.integrate.stop import DIVERGED, GIMBAL_LOCK, OK, classify
from bhq.engine.model.fusion import fused
from bhq.engine.model.loop import Gen, Loop
from bhq.errors import BhqError

__all__ = ["solve_switch", "SMCStep", "integrate_smc", "choose_dt_smc"]

#: Sign patterns of :func:`solve_switch`, tried in this order: 0 = on the surface (exact
#: sgn) or inside the boundary layer (sat), ±1 = saturated with that sign.
_PATTERNS = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))


def solve_switch(g00, g01, g10, g11, eta, c0, c1, width):
    """Solve G s + η ς = c with ς = Sgn(s) (``width`` 0) or ς = sat(s / width), row-wise.

    Per component the unknown is ς ∈ [−1, 1] with s = width·ς (on the surface / in the
    layer) or s with ς = ±1 (saturated); each of the nine patterns is a 2×2 linear
    system.  For G positive definite the inclusion is strongly monotone and exactly one
    pattern is consistent; it is found row-wise (the on-surface pattern first, for every
    row at once, and only the rows it does not solve go on).  Where round-off leaves no
    pattern exactly consistent the least inconsistent one is taken.

    Returns
    -------
    s0, s1, z0, z1 : ndarray
        s⁺ and ς⁺.
    inside : ndarray of bool
        Both components on the surface (sgn: s⁺ = 0 exactly, sliding) or inside the
        boundary layer (sat).
    """
    n = c0.shape[0]
    width = np.asarray(width, dtype=float)
    per_row = width.ndim > 0  # one width per robot, or one for all (a plain float)
    width = width if per_row else float(width)
    G = (g00, g01, g10, g11)
    sc = None

    def pattern(m0: int, m1: int, rows: np.ndarray | None):
        """x, its violation of the pattern's sign conditions, for the rows (None: all)."""
        nonlocal sc
        take = (lambda x: x) if rows is None else (lambda x: x[rows])
        a00, a01, a10, a11 = (take(x) for x in G)
        e, w = take(eta), take(width) if per_row else width
        b0, b1 = take(c0) - e * m0, take(c1) - e * m1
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
            if sc is None:  # a size of s for the consistency test of the saturated patterns
                sc = width + (np.abs(c0) + np.abs(c1) + eta) / np.minimum(np.abs(g00), np.abs(g11))
            scr = take(sc)
            v0 = np.abs(x0) - 1.0 if m0 == 0 else (w - m0 * x0) / scr
            v1 = np.abs(x1) - 1.0 if m1 == 0 else (w - m1 * x1) / scr
            viol = np.maximum(v0, v1)
        return x0, x1, np.where(np.isnan(viol), np.inf, viol), w

    # The sliding (or in-layer) pattern first, on every row.
    x0, x1, best, _ = pattern(0, 0, None)
    s0, s1, z0, z1 = width * x0, width * x1, x0.copy(), x1.copy()
    inside = np.ones(n, dtype=bool)
    rows = np.flatnonzero(best > 1e-13)
    for m0, m1 in _PATTERNS[1:]:
        if rows.size == 0:
            break
        x0, x1, viol, w = pattern(m0, m1, rows)
        better = viol < best[rows]
        tr = rows[better]
        best[tr] = viol[better]
        wb = w[better] if per_row else w
        s0[tr] = wb * x0[better] if m0 == 0 else x0[better]
        s1[tr] = wb * x1[better] if m1 == 0 else x1[better]
        z0[tr] = x0[better] if m0 == 0 else float(m0)
        z1[tr] = x1[better] if m1 == 0 else float(m1)
        inside[tr] = False
        rows = rows[best[rows] > 1e-13]
    return s0, s1, z0, z1, inside


class SMCStep:
    """One step of the scheme for the rows of a batch (see the module docstring).

    The arithmetic of the step is generated (``smc_implicit``: the inclusion's G, c, η;
    ``smc_advance``: the state after the step and the applied torque); the set-valued
    solve between them is :func:`solve_switch`.
    """

    def __init__(self, loop: Loop, robots: Robots, bounds: Bounds, state=None) -> None:
        if loop.controller != "smc":
            raise BhqError(
                "the set-valued scheme is the SMC's; use bhq.engine.integrate.batch.integrate"
            )
        m = loop.model.module
        self.loop, self.bounds = loop, bounds
        sfx = loop.suffix
        if loop.fused is not None:  # a single path: the step's pieces fused with it
            fi, fa = fused(m, "smc_implicit", loop.path), fused(m, "smc_advance", loop.path)
            self.implicit, self.advance = Gen(fi.batch, fi.scalar), Gen(fa.batch, fa.scalar)
        else:  # the task's input fed to the generic pieces (bhq.engine.tasks.task)
            self.implicit = Gen.of(m, f"smc_implicit{sfx}")
            self.advance = Gen.of(m, f"smc_advance{sfx}")
        self.fuse = loop.fused is not None
        self.plant, self.margin = Gen.of(m, "plant"), Gen.of(m, "singular_margin")
        self.state = (
            loop.task.start(0.0, np.asarray(robots.y0, dtype=float)) if state is None else state
        )
        self.g, self.pc = list(loop.g), loop.pc.tolist()
        self.nq, self.nv, self.ny = loop.model.n_q, loop.model.n_v, loop.n_y
        gi = dict(zip(loop.model.gains("smc"), loop.g, strict=True))
        self.width = gi["width"]
        self.d = robots.disturbance(loop)
        self.lock = loop.model.lock_capable(loop.pp)

    def __call__(self, t: float, Y: np.ndarray, pp: np.ndarray, rows: np.ndarray, h: float) -> dict:
        """``Yn``, ``tau`` (applied over the step), ``inside``, ``ep``/``epn`` (e_p at t, t + h),
        ``bad`` (diverged) and ``lock`` (gimbal lock in the step)."""
        nq, nv, ny, g, pc = self.nq, self.nv, self.ny, self.g, self.pc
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
        status, why = classify(nonfinite, vbad, taubad, accel, cross, mg)
        bad, lock = status == DIVERGED, status == GIMBAL_LOCK
        return {"Yn": Yn, "tau": tau, "inside": inside, "ep": task.error(Y, fv), "epn": epn,
                "bad": bad, "lock": lock, "why": why}  # fmt: skip


#: The longest run (macro steps) given to the compiled driver under a wall-clock deadline:
#: about 5 s of compiled work for one robot (measured 0.5 us a macro step with the record,
#: model paper, circle, 300 s), far within any sensible time limit; a longer run goes to the
#: NumPy scheme, which stops at the deadline.
COMPILED_MAX_STEPS = 1e7

#: The interpreted driver (backend "python"), which cannot look at the clock either, takes
#: runs of at most this many macro steps (measured 30 µs each: about 3 s) that end at least
#: INTERPRETED_MARGIN seconds before a deadline.
INTERPRETED_MAX_STEPS = 1e5
INTERPRETED_MARGIN = 30.0


def interpreted_fits(deadline: float | None, n_steps: float) -> bool:
    """Whether an interpreted run of ``n_steps`` macro steps ends well within ``deadline``."""
    import time

    if n_steps > INTERPRETED_MAX_STEPS:
        return False
    return deadline is None or deadline - time.monotonic() > INTERPRETED_MARGIN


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
    """Integrate N SMC robots with the scheme (macro step ``dt``, reaching substep ``dt_reach``).

    Stops, as :func:`bhq.engine.integrate.batch.integrate_rk4`: ``diverged`` and, for a model with
    a gimbal lock, ``gimbal_lock``; the robot is frozen at the start of that step.
    ``max_abs_tau`` is over the applied torques, ``rms_e_p`` the trapezoid rule on each
    robot's own steps.  With ``record=True`` (a batch of one) every step's end state and
    applied torque of robot 0 are kept: ``record["Y"]`` is (K, n_y).  ``deadline``: a
    ``time.monotonic()`` value after which the integration stops at the end of a macro step
    (``info["interrupted"]`` is then the time reached).  ``backend="numba"``: the compiled
    driver (:func:`bhq.engine.integrate.compiled.integrate_smc`; its ``n_rhs`` counts robot-steps);
    ``"python"``: for a batch of one without progress that ends well within its deadline
    (:func:`interpreted_fits`), the same driver run by CPython (the NumPy scheme where it
    meets a non-finite value).
    """
    from bhq.engine.integrate.batch import compiled_ok

    # The compiled driver records a batch of one (bhq sim), as this scheme does.  It cannot
    # look at a wall-clock deadline: it takes runs short enough to end well within one.
    short = deadline is None or t_end / dt <= COMPILED_MAX_STEPS
    if short and compiled_ok(loop, backend, progress, record and robots.n > 1):
        from bhq.engine.integrate import compiled

        return compiled.integrate_smc(loop, robots, t_end, dt, dt_reach, bounds, record, threads)
    if (
        backend == "python"
        and robots.n == 1
        and progress is None
        and interpreted_fits(deadline, t_end / dt)
    ):
        from bhq.engine.integrate import compiled

        if compiled.supported(loop):
            try:
                return compiled.integrate_smc(loop, robots, t_end, dt, dt_reach, bounds, record,
                                              interpreted=True)  # fmt: skip
            except (ArithmeticError, ValueError):  # where NumPy gives inf/nan: its scheme
                pass
    n, n_steps, H = step_grid(robots, t_end, dt)
    n_sub = 1 if dt_reach is None else max(1, int(round(H / dt_reach)))
    hr = H / n_sub
    step = SMCStep(loop, robots, bounds)
    state = step.state
    Y = np.array(robots.y0, dtype=float)
    pp = np.asarray(robots.pp, dtype=float)
    status = np.zeros(n, dtype=np.int8)
    reason = np.zeros(n, dtype=np.int8)
    t_stop = np.full(n, float(t_end))
    max_tau = np.zeros(n)
    acc = np.zeros(n)
    reach = np.ones(n, dtype=bool)  # every robot starts off the surface (s(0) ≠ 0 in general)
    alive = np.ones(n, dtype=bool)
    n_calls = n_sub_steps = 0
    interrupted = None
    rec: dict[str, list] | None = {"t": [0.0], "Y": [Y[0].copy()], "tau": []} if record else None

    with np.errstate(all="ignore"):
        e_p0 = loop.task.error(Y, state.input(0.0, Y, np.arange(n))).copy()
        ep_last = e_p0.copy()
        bad0 = ~(np.isfinite(e_p0) & np.isfinite(Y).all(axis=1))
        if bad0.any():
            # A robot off the path's domain (or not finite) at the start is frozen there as
            # diverged, never stepped (its implicit solve would be asked to converge on NaN).
            from bhq.engine.integrate.stop import freeze0

            freeze0(bad0, status, reason, t_stop, ep_last, e_p0)
            alive &= ~bad0

        def advance(rows: np.ndarray, t: float, h: float) -> np.ndarray:
            nonlocal n_calls
            out = step(t, Y[rows], pp[rows], rows, h)
            n_calls += 1
            bad, lock = out["bad"], out["lock"]
            stopped = bad | lock
            if stopped.any():
                status[rows[bad]] = DIVERGED
                status[rows[lock]] = GIMBAL_LOCK
                reason[rows[stopped]] = out["why"][stopped]
                t_stop[rows[stopped]] = t
                alive[rows[stopped]] = False
            ok = ~stopped
            ro = rows[ok]
            Y[ro] = out["Yn"][ok]
            ep, epn = out["ep"][ok], out["epn"][ok]
            acc[ro] += 0.5 * h * (ep * ep + epn * epn)
            ep_last[ro] = epn
            max_tau[ro] = np.maximum(max_tau[ro], np.max(np.abs(out["tau"][ok]), axis=1))
            reach[ro] = ~out["inside"][ok]
            if rec is not None and ro.size:
                (
                    rec["t"].append(t + h),
                    rec["Y"].append(Y[0].copy()),
                    rec["tau"].append(out["tau"][0]),
                )
            return ro

        for j in range(n_steps):
            t = j * H
            act = np.flatnonzero(alive)
            if act.size == 0:
                break
            slide = act[~reach[act]]
            if slide.size:
                advance(slide, t, H)
            cur = act[reach[act]]
            if cur.size and n_sub == 1:
                advance(cur, t, H)
            elif cur.size:
                for k in range(n_sub):
                    ro = advance(cur, t + k * hr, hr)
                    n_sub_steps += 1
                    on = ~reach[ro]
                    landed, cur = ro[on], ro[~on]
                    if landed.size and k + 1 < n_sub:
                        advance(landed, t + (k + 1) * hr, H - (k + 1) * hr)
                    if cur.size == 0:
                        break
            # Events (a switching condition holding, a plan's end) at the end of the macro step.
            act = np.flatnonzero(alive) if state.has_events else act[:0]
            if act.size:
                tn = (j + 1) * H
                due = state.due(tn, Y[act], act)
                if due.any():
                    state.fire(tn, Y[act[due]], act[due])
                    ep_last[act[due]] = loop.task.error(
                        Y[act[due]], state.input(tn, Y[act[due]], act[due])
                    )
            if progress is not None:
                progress((j + 1) * H)
            if deadline is not None and time.monotonic() > deadline:
                interrupted = (j + 1) * H
                t_stop[alive] = interrupted
                break

    info = {"dt_reach": hr, "n_sub": n_sub, "reaching_substeps": n_sub_steps}
    if interrupted is not None:
        info["interrupted"] = interrupted
    record_out = None
    if rec is not None:
        record_out = {k: np.array(v) for k, v in rec.items()}
    return batch_result(status, t_stop, Y, e_p0, ep_last, acc, max_tau, H, n_steps, n_calls, info,
                   record_out, reason, state)  # fmt: skip


def _differences(loop: Loop, prev: BatchResult, fine: BatchResult) -> dict:
    """What the SMC step check compares between two resolutions.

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
    :func:`bhq.engine.integrate.batch.stops_agree`, ‖Δ(q, v)(t_end)‖∞ and |Δ|e_p|| below ``tol``, and
    the relative changes of :func:`_differences` below ``rtol``.

    Returns
    -------
    dt : float
    info : dict
        ``dt_reach``, ``levels``, ``converged``, ``tol``, ``rtol``, ``pilot_n``, ``scheme``.
    """
    if dt0 is None:
        dt0 = min(0.05, t_end / 20.0)
    levels: list[dict[str, Any]] = []

    def run(dt: float, hr: float) -> BatchResult:
        return integrate_smc(loop, robots, t_end, dt, hr, bounds, backend=backend,
                             threads=threads)  # fmt: skip

    def agree(stage: str, prev: BatchResult, fine: BatchResult) -> bool:
        same = stops_agree(prev, fine)
        d = _differences(loop, prev, fine)
        ok = same and d["abs"] < tol and d["rel"] < rtol
        levels.append({"stage": stage, "dt": prev.dt, "dt_reach": prev.info["dt_reach"],
                       "same_status": same, **d, "agree": ok})  # fmt: skip
        return ok

    converged = True
    hr = dt0 / 16
    prev = run(dt0, hr)
    while True:
        fine = run(dt0, hr / 2)
        if agree("reach", prev, fine):
            break
        if hr / 2 < dt_reach_min:
            converged = False
            prev = fine
            break
        hr /= 2
        prev = fine
    hr = prev.info["dt_reach"]
    dt = dt0
    while True:
        if t_end / (dt / 2) > max_steps:
            d = levels[-1]
            raise BhqError(
                f"smc: the step check of the implicit scheme has not settled at dt = {prev.dt:.3g} s "
                f"(differences {d['abs']:.3g} absolute, {d['rel']:.3g} relative) and a smaller "
                f"step needs more than {max_steps} steps for t_end = {t_end:g} s; shorten --t-end "
                "or loosen --smc-tol / --smc-rtol"
            )
        fine = run(dt / 2, hr)
        if agree("macro", prev, fine):
            break
        dt /= 2
        prev = fine
    width = dict(zip(loop.model.gains("smc"), loop.g, strict=True))["width"]
    info = {
        "scheme": "set-valued implicit Euler" if width <= 0 else "linear-implicit Euler (boundary layer)",
        "dt_reach": prev.info["dt_reach"], "levels": levels, "converged": converged, "tol": tol,
        "rtol": rtol, "pilot_n": robots.n,
    }  # fmt: skip
    return prev.dt, info
