"""One run with an adaptive SciPy solver, step by step, with its events.

Right-hand side
---------------
The generated closed loop (:class:`bhq.engine.model.loop.Loop`) at one state: plain floats
in, a tuple out.  Its ``a`` output is the acceleration the plant adds to what the
controller imposes, M̄ₚ⁻¹ r (docs/derivation.md §4 and :mod:`bhq.codegen.loops`); it is
exactly zero when the controller cancels an exact model.

Gimbal lock
-----------
For a model whose M̄ is singular on the singular set of its angles (``ball``, ``bhq1``:
cos β = 0, the shaft vertical) the run stops (status ``"gimbal_lock"``) at the first
state where ‖a‖∞ = ‖M̄⁻¹ r‖∞ exceeds ``accel_max`` (default 1e4 rad/s², i.e. v changing by
100 rad/s in 10 ms: far beyond what the paper's 0.34 N·m controller produces), keeping
the data up to there.  ‖M̄⁻¹ r‖ grows like 1/cos β near the lock, so the region where it
exceeds the bound is only ~1e-5 rad wide and an adaptive step easily jumps over it:
checking step ends alone (what ``solve_ivp``'s events do) would miss it.  Therefore
every accepted step is checked for a sign change of the model's ``singular_margin``
(cos β) on its dense output; if a ≠ 0 around a crossing, ‖a‖ is sampled on the approach
(t* − Δ 2⁻ʲ) and the first state beyond the bound located by bisection.  A model whose
M̄ is regular there (``paper``) is not checked.

Integrator
----------
The solver classes of :func:`scipy.integrate.solve_ivp` (default ``DOP853``, explicit
8th order: the smooth loops are not stiff; ``Radau`` for the SMC's boundary layer) are
driven step by step, exactly as ``solve_ivp`` drives them, so that the events above can
be decided on each step with its dense output.  ``DOP853`` and ``Radau`` are bhq's own
implementations of SciPy's methods (:mod:`bhq.engine.integrate.dop853`, :mod:`bhq.engine.integrate.radau`:
the same method and control without SciPy's per-call costs); the others are SciPy's.  Divergence (a non-finite state,
|v| > ``v_max`` or |τ| > ``tau_max``) stops the run (status ``"diverged"``), keeping the
data up to the last good step, and says whether the law's singular set is the cause.

Non-finite values
-----------------
NaN or inf anywhere — the state, an open loop's inputs (``--inputs "log(t-1), 0"`` at
t = 0), the controller's torques, the right-hand side — ends the run with status
``"diverged"`` and a message naming the value, never a hang: NaN at the start ends it
there (no step is taken: its size would be NaN, which the step control would shrink
forever); a step that cannot be taken because its trial stages are not finite (the
solvers shrink it down to the spacing of floats, then fail) is diagnosed at its start,
at its last non-finite trial and just after its start (:func:`_failure_cause`).

Stalls
------
Where the loop switches back and forth faster than any step can resolve (the switch of a
piecewise path such as ``circle-line`` at x = 1), an adaptive step shrinks to
microseconds and the run would crawl for hours.  Every :data:`STALL_WINDOW` steps the
run checks how far they got; if they covered less than :data:`STALL_FRACTION` of
``t_end`` it stops with status ``"stalled"`` and says where.

Events: paths made of pieces, plans (:mod:`bhq.engine.tasks.task`)
--------------------------------------------------------------
The run's discrete state (the active segment or plan) changes only at events.  After each
accepted step the active segment's switching function g is evaluated at the step's end;
if g < 0 there, its first crossing g = 0 is located on the step's dense output by
bisection, the output is emitted up to that time, the segment switches and the solver is
*restarted* there with the next segment's closed loop (an adaptive step must not straddle
the switch: the right-hand side jumps).  A time event (the end of a plan) is the solver's
``t_bound``: it stops exactly there, the event is applied, and it restarts.

Singular set of the law
-----------------------
After each step the law's normalised denominator D/|∇f| is read from the loop's output;
an entry into the band |D/|∇f|| < ``eps_sing`` counts as one singular event.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import numpy as np

from bhq.engine.integrate.stop import NEAR_SINGULAR
from bhq.engine.model.loop import OPEN_LOOP, Loop

__all__ = [
    "Integration",
    "AdaptiveSettings",
    "integrate_adaptive",
    "STALL_WINDOW",
    "STALL_FRACTION",
]

#: Steps per stall check, and the least fraction of t_end that many steps must cover.
STALL_WINDOW = 5000
STALL_FRACTION = 1e-4


@dataclass(frozen=True)
class AdaptiveSettings:
    """The integrator's settings (see :data:`bhq.engine.config.SETTINGS`)."""

    t_end: float
    dt_out: float = 0.02
    method: Any = "DOP853"
    rtol: float = 1e-8
    atol: float = 1e-10
    max_step: float | None = None
    accel_max: float = 1e4
    v_max: float = 1e3
    tau_max: float = 1e3
    eps_sing: float = 1e-2
    dense_check: bool = True
    backend: str = "numpy"

    @classmethod
    def of(cls, cfg: Any, method: Any = None, **changes: Any) -> AdaptiveSettings:
        """The settings of a run's configuration (:class:`bhq.engine.config.SimConfig`):
        its horizon, output step, tolerances and bounds; ``method`` (default
        ``cfg.method``) and ``changes`` (any field) replace its values."""
        st = cls(cfg.t_end, cfg.dt_out, cfg.method if method is None else method, cfg.rtol,
                 cfg.atol, cfg.max_step, cfg.accel_max, cfg.v_max, cfg.tau_max, cfg.eps_sing)  # fmt: skip
        return replace(st, **changes)


@dataclass
class Integration:
    """What an integrator returns: samples, how it ended, and its counts."""

    t: np.ndarray
    Y: np.ndarray
    status: str
    message: str
    t_stop: float
    singular_times: list[float]
    nfev: int
    n_steps: int
    wall_time: float
    method: str
    tau: np.ndarray | None = None  # the applied inputs where the integrator knows them
    state: Any = None  # the task's discrete state (bhq.engine.tasks.task.TaskState)


def _probe_factory(loop: Loop, inp=None, counter: dict | None = None):
    """A cached evaluation of the loop at one state: (tau, anorm, rzero, den, vnorm)."""
    f = loop.scalar(inp)
    sl = loop.slices
    m = loop.model
    ia = sl["a"]
    itau = sl.get("tau")
    iden = sl.get("den")
    iv = slice(m.n_q, m.n_q + m.n_v)
    ny = loop.n_y
    kin = loop.kinematic
    ivc = sl.get("vc")
    cache: dict[str, Any] = {"y": None, "t": None}
    counter = {"n": 0} if counter is None else counter

    n_out = max(sl.stop for sl in loop.slices.values())
    nans = (math.nan,) * n_out

    def rhs_list(t: float, y: list):
        """The right-hand side on a list (bhq.engine.integrate.dop853: nothing is converted)."""
        counter["n"] += 1
        try:
            out = f(t, y)
        except (ArithmeticError, ValueError):  # exactly singular (a zero pivot of M̄)
            out = nans
        cache["y"], cache["t"], cache["out"] = y, t, out
        return out[:ny]

    def rhs(t: float, y: np.ndarray):
        """The right-hand side on an array (SciPy's solvers)."""
        out = rhs_list(t, y.tolist())
        cache["y"] = y
        return out

    rhs.list = rhs_list  # type: ignore[attr-defined]
    rhs_list.cache = cache  # type: ignore[attr-defined]  (the last output column: causes)

    def prime(t: float, y: list, out: tuple) -> None:
        """Cache an evaluation made elsewhere (the compiled solver's last stage)."""
        cache["y"], cache["t"], cache["out"] = y, t, out

    rhs.prime = prime  # type: ignore[attr-defined]

    def probe(t: float, y) -> tuple:
        if cache["y"] is not y or cache["t"] != t:
            rhs_list(t, y) if isinstance(y, list) else rhs(t, y)
        out = cache["out"]
        a = out[ia]
        anorm = max(map(abs, a)) if a else 0.0
        if anorm != anorm:  # nan: M̄ singular with r ≠ 0
            anorm = math.inf
        rzero = all(x == 0.0 for x in a)
        tau = out[itau] if itau is not None and not kin else None
        den = out[iden][0] if iden is not None else math.nan
        vv = out[ivc] if kin else (y[iv] if isinstance(y, list) else y[iv].tolist())
        vnorm = max(map(abs, vv), default=0.0)
        return tau, anorm, rzero, den, vnorm

    return rhs, probe, counter


def integrate_adaptive(
    loop: Loop,
    y0: np.ndarray,
    st: AdaptiveSettings,
    progress: Callable[[float], None] | None = None,
    deadline: float | None = None,
    state: Any = None,
) -> Integration:
    """Integrate ``loop`` from ``y0`` over [0, st.t_end] (see the module docstring).

    ``deadline``: a ``time.monotonic()`` value after which the run stops with status
    ``"interrupted"`` (the wall-clock bound of a run), keeping its data.  ``state``: the
    task's discrete state of this robot (default ``loop.task.start(0, y0)``).

    Raises
    ------
    ValueError
        If the initial state is already beyond the divergence bounds.
    """
    y0 = np.asarray(y0, dtype=float)
    ts_state = loop.task.start(0.0, y0[None, :]) if state is None else state
    rhs, probe, counter = _probe_factory(loop, ts_state.scalar_input(0))
    g_fn = ts_state.switch_scalar(0)
    m = loop.model
    check_lock = loop.dynamic and m.lock_capable(loop.pp)
    margin = m.module.singular_margin
    t_end = st.t_end

    open_inputs = loop.inputs if loop.controller == OPEN_LOOP else None

    def bad(t: float, y: np.ndarray) -> str | None:
        if not np.all(np.isfinite(y)):
            return "the state is not finite"
        if open_inputs is not None:
            why_u = _inputs_cause(loop, t)
            if why_u is not None:
                return why_u
        tau, _, _, _, vn = probe(t, y)
        if tau is not None and not all(map(math.isfinite, tau)):
            return _nonfinite_cause(loop, rhs.list, t, y) or "the input tau is not finite"
        if not vn <= st.v_max:
            return f"|v| = {vn:.3g} rad/s exceeds v_max = {st.v_max:g}"
        if tau is not None:
            tn = max(map(abs, tau), default=0.0)
            if not tn <= st.tau_max:
                return f"|tau| = {tn:.3g} N m exceeds tau_max = {st.tau_max:g}"
        return None

    cause0 = _nonfinite_cause(loop, rhs.list, 0.0, y0)
    if cause0 is not None:
        # NaN/inf from the start (an input off its formula's domain at t = 0): no step can
        # be taken (its size would be NaN), so the run ends here, diverged, saying why.
        return Integration(
            np.zeros(1), y0[None, :].copy(), "diverged", f"diverged at the start: {cause0}",
            0.0, [], counter["n"], 0, 0.0, getattr(st.method, "__name__", st.method),
            state=ts_state,
        )  # fmt: skip
    why0 = bad(0.0, y0)
    if why0 is not None:
        raise ValueError(f"initial state beyond the divergence bounds: {why0}")

    if st.method == "DOP853":
        # The same method on lists (bhq.engine.integrate.dop853): SciPy is not imported; with the
        # compiled backend its steps run compiled (the same arithmetic).
        from bhq.engine.integrate.dop853 import DOP853 as solver_cls

        if st.backend == "numba":
            from bhq.engine.integrate.compiled import adaptive_solver, supported

            if supported(loop):
                solver_cls = adaptive_solver(loop, counter, rhs.prime)
    elif st.method == "Radau":
        from bhq.engine.integrate.radau import Radau as solver_cls
    else:
        import scipy.integrate as si

        solver_cls = st.method if isinstance(st.method, type) else getattr(si, st.method)

    def fun_of(r):
        """What the solver calls: the list form for the list DOP853, arrays for SciPy's."""
        return r.list if st.method == "DOP853" else r

    fun = fun_of(rhs)
    method = getattr(st.method, "__name__", st.method)
    kwargs: dict[str, Any] = {"rtol": st.rtol, "atol": st.atol}
    if st.max_step is not None:
        kwargs["max_step"] = st.max_step
    n_out = int(math.floor(t_end / st.dt_out + 1e-9))
    t_grid = np.arange(n_out + 1) * st.dt_out
    ts: list[np.ndarray] = [t_grid[:1]]
    ys: list[np.ndarray] = [y0[:, None]]
    k_next = 1

    status, message = "ok", f"reached t_end = {t_end:g} s"
    t_stop = t_end
    singular_times: list[float] = []
    in_band = abs(probe(0.0, y0)[3]) < st.eps_sing
    n_steps = 0
    t_window = 0.0
    wall0 = time.perf_counter()

    def new_solver(t: float, y: np.ndarray):
        t_ev = float(ts_state.next_time(np.zeros(1, dtype=np.int64))[0])
        bound = t_ev if t < t_ev < t_end else t_end
        return solver_cls(fun, t, y, bound, **kwargs)

    solver = new_solver(0.0, y0)
    prev_rzero = probe(0.0, y0)[2]
    y_last, t_last = y0, 0.0
    sol = None
    rows0 = np.zeros(1, dtype=np.int64)

    def restart(t: float, y: np.ndarray) -> None:
        """Apply the events due at (t, y) and restart the solver with the new mode's loop."""
        nonlocal rhs, fun, probe, g_fn, solver, prev_rzero
        ts_state.fire(t, y[None, :], rows0)
        rhs, probe, _ = _probe_factory(loop, ts_state.scalar_input(0), counter)
        fun = fun_of(rhs)
        g_fn = ts_state.switch_scalar(0)
        solver = new_solver(t, y)
        prev_rzero = probe(t, y)[2]

    def emit(sol, t_lo: float, y_lo: np.ndarray, t_hi: float, include_end: bool) -> None:
        nonlocal k_next
        k_hi = k_next
        while k_hi <= n_out and t_grid[k_hi] <= t_hi * (1 + 1e-14):
            k_hi += 1
        tt = t_grid[k_next:k_hi]
        if include_end and (tt.size == 0 or tt[-1] < t_hi):
            tt = np.append(tt, t_hi)
        if tt.size:
            if st.dense_check and tt[0] < t_hi:
                yy = _checked(sol, t_lo, y_lo, t_hi, tt, rhs, fun, solver_cls, kwargs)
            else:
                yy = sol(tt)
            ts.append(tt)
            ys.append(yy)
        k_next = k_hi

    while True:
        if solver.status == "finished":
            if solver.t >= t_end * (1 - 1e-15):
                break
            restart(float(solver.t), np.array(solver.y))  # a time event (the end of a plan)
            continue
        msg = solver.step()
        if solver.status == "failed":
            if (
                check_lock
                and abs(float(margin(y_last[: m.n_q])[0])) < 1e-3
                and not probe(t_last, y_last)[2]
            ):
                status = "gimbal_lock"
            else:
                cause = _failure_cause(loop, rhs.list, solver, t_last, y_last)
                if cause is not None:  # NaN/inf: the run diverged, and this is why
                    status = "diverged"
                    message = f"diverged in the step from t = {t_last:.6g} s: {cause}"
                else:
                    status = "failed"
                    message = f"integrator failed at t = {t_last:.6g} s: {msg}"
            t_stop = t_last
            break
        n_steps += 1
        t_old, t_new, y_new = solver.t_old, solver.t, solver.y
        y_key = getattr(solver, "y_list", y_new)  # what the last evaluation was cached on
        why = bad(t_new, y_key)
        _, anorm_n, rzero_n, den_n, _ = (
            probe(t_new, y_key) if why is None else (None, 0, True, 0, 0)
        )
        sol = solver.dense_output()
        if why is not None:
            status, t_stop = "diverged", t_old
            message = f"diverged in the step ending at t = {t_new:.6g} s: {why}"
            den_l = abs(probe(t_last, y_last)[3])
            if den_l < 0.1:
                measure = (
                    "|f_x cos psi + f_y sin psi| / |grad f|"
                    if loop.task.kind == "path"
                    else "2 |det J| / |J|^2, J = d(x, y)/d(v_law)"
                )
                message += (
                    f"; the kinematic law is near its singular set there ({measure} = {den_l:.2g})"
                )
            break
        lock_t = None
        if check_lock:
            lock_t = _find_lock(
                sol,
                t_old,
                t_new,
                y_new,
                anorm_n,
                rzero_n,
                prev_rzero,
                st.accel_max,
                probe,
                margin,
                m.n_q,
            )
        if lock_t is not None:
            y_l = sol(lock_t)
            mg = float(margin(y_l[: m.n_q])[0])
            if abs(mg) >= NEAR_SINGULAR:
                an = probe(lock_t, y_l)[1]
                status, t_stop = "diverged", t_old
                message = (
                    f"diverged at t = {lock_t:.6g} s (the data end at the last step before, "
                    f"t = {t_old:.6g} s): the acceleration the controller does not "
                    f"cancel, |Mbar^-1 r| = {an:.3g} rad/s^2, exceeds accel_max = {st.accel_max:g} "
                    f"away from the singular set (|cos beta| = {abs(mg):.2f}): the robot is driven "
                    "harder than the bound allows (raise --accel-max to go on)"
                )
            else:
                status, t_stop = "gimbal_lock", lock_t
            break
        if abs(den_n) < st.eps_sing:
            if not in_band:
                singular_times.append(t_new)
            in_band = True
        else:
            in_band = False
        prev_rzero = rzero_n
        if g_fn is not None and not g_fn(y_new) >= 0:
            # A state event within the step: stop at its first crossing and restart there.
            t_sw = _first_crossing(sol, t_old, t_new, g_fn)
            y_sw = np.array(sol(t_sw))
            emit(sol, t_old, y_last, t_sw, include_end=False)
            y_last, t_last = y_sw, t_sw
            restart(t_sw, y_sw)
            if progress is not None:
                progress(t_sw)
            continue
        emit(sol, t_old, y_last, t_new, include_end=False)
        y_last, t_last = y_new, t_new
        if progress is not None:
            progress(t_new)
        if deadline is not None and time.monotonic() > deadline:
            status, t_stop = "interrupted", t_new
            message = f"stopped at t = {t_new:.6g} s: the run's wall-clock limit was reached"
            break
        if n_steps % STALL_WINDOW == 0:
            if t_new - t_window < STALL_FRACTION * t_end:
                status, t_stop = "stalled", t_new
                message = (
                    f"integrator stalled at t = {t_new:.6g} s, (x, y) = ({y_new[0]:.4g}, "
                    f"{y_new[1]:.4g}): the last {STALL_WINDOW} steps advanced only "
                    f"{t_new - t_window:.2g} s; the closed loop switches back and forth there "
                    "(e.g. at the switch of a piecewise path); the data end there"
                )
                break
            t_window = t_new
    wall = time.perf_counter() - wall0

    if status == "gimbal_lock" and sol is not None and t_stop > t_last:
        emit(sol, t_last, y_last, t_stop, include_end=True)
    elif status != "ok" and ts[-1][-1] < t_last:
        ts.append(np.array([t_last]))
        ys.append(y_last[:, None])
    elif status == "ok" and ts[-1][-1] < t_end:
        ts.append(np.array([solver.t]))
        ys.append(solver.y[:, None])
    t = np.concatenate(ts)
    Y = np.concatenate(ys, axis=1).T
    return Integration(
        t, Y, status, message, float(t[-1]) if status != "ok" else float(t_end),
        singular_times, counter["n"], n_steps, wall, method, state=ts_state,
    )  # fmt: skip


def _fmt_values(pairs) -> str:
    return ", ".join(f"{n} = {v:g}" for n, v in pairs)


def _inputs_cause(loop: Loop, t: float) -> str | None:
    """Why an open loop's inputs are not finite at ``t`` (naming each), or None."""
    try:
        u = tuple(loop.inputs(t))
    except (ArithmeticError, ValueError):
        u = (math.nan,) * loop.model.n_u
    if all(map(math.isfinite, u)):
        return None
    names = loop.model.input_names
    bad = [(n, v) for n, v in zip(names, u, strict=False) if not math.isfinite(v)]
    text = getattr(loop.inputs, "text", None)
    return f"the input {_fmt_values(bad)} is not finite at t = {t:.6g} s" + (
        f" (--inputs {text!r})" if text else ""
    )


def _nonfinite_cause(loop: Loop, rhs_list, t: float, y) -> str | None:
    """Why the loop is not finite at ``(t, y)`` — an open loop's inputs, the state, the
    controller's torques or the right-hand side, naming the values — or None if it is.

    Guaranteed: evaluates the loop once (plus the inputs of an open loop), never raises.
    """
    yl = list(y) if not isinstance(y, list) else y
    if loop.controller == OPEN_LOOP:  # first: a NaN input makes the state NaN after it
        why = _inputs_cause(loop, t)
        if why is not None:
            return why
    if not all(map(math.isfinite, yl)):
        names = [*loop.model.q_names, *loop.model.v_names, *loop.state_names]
        bad = [(n, v) for n, v in zip(names, yl, strict=False) if not math.isfinite(v)]
        return f"the state is not finite ({_fmt_values(bad)})"
    dy = rhs_list(t, yl)
    sl = loop.slices
    if loop.controller != OPEN_LOOP and "tau" in sl and not loop.kinematic:
        # rhs_list cached the whole output column of the loop (probe's cache)
        tau = _last_out(rhs_list, sl["tau"])
        if tau is not None and not all(map(math.isfinite, tau)):
            return (
                f"the input {_fmt_values(zip(loop.model.input_names, tau, strict=False))} is not finite "
                + (f"at t = {t:.6g} s (the controller's torque)")
            )
    if not all(map(math.isfinite, dy)):
        return f"the right-hand side is not finite at t = {t:.6g} s"
    return None


def _last_out(rhs_list, sl: slice):
    cache = getattr(rhs_list, "cache", None)
    out = cache.get("out") if cache else None
    return None if out is None else out[sl]


def _failure_cause(loop: Loop, rhs_list, solver, t_last: float, y_last) -> str | None:
    """Why a step failed, if the cause is a non-finite value: at the step's start, at the
    last trial step end whose error was NaN (:class:`bhq.engine.integrate.dop853.DOP853`), or just
    after the start (a step that shrank onto the edge of a formula's domain); else None."""
    cause = _nonfinite_cause(loop, rhs_list, t_last, y_last)
    if cause is not None:
        return cause
    at = getattr(solver, "nonfinite_at", None)
    if at is not None:
        cause = _nonfinite_cause(loop, rhs_list, float(at[0]), list(at[1]))
        if cause is not None:
            return cause
    t_next = math.nextafter(t_last, math.inf)
    return _nonfinite_cause(loop, rhs_list, t_next, y_last)


def _first_crossing(sol, t_old: float, t_new: float, g_fn) -> float:
    """The first time in (t_old, t_new] where g < 0 on the dense output (bisection; g ≥ 0 at
    t_old).  Returns a time on the g < 0 side (within rounding of the crossing)."""
    lo, hi = t_old, t_new
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if g_fn(sol(mid)) >= 0:
            lo = mid
        else:
            hi = mid
    return hi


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


def _checked(sol, t0: float, y0: np.ndarray, t1: float, tt: np.ndarray, rhs, fun, solver_cls,
             kwargs: dict, depth: int = 0) -> np.ndarray:  # fmt: skip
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
            out[:, sel] = _checked(piece, t_a, y_a, t_b, tt[sel], rhs, fun, solver_cls, kwargs,
                                   depth + 1)  # fmt: skip
        else:
            out[:, sel] = piece(tt[sel])
    return out


def _find_lock(
    sol, t_old, t_new, y_new, anorm_n, rzero_n, prev_rzero, accel_max, probe, margin, nq
):
    """The first time in (t_old, t_new] where ‖M̄⁻¹ r‖ > accel_max, or None.

    Where a = 0 at both ends of the step the controller cancels the dynamics and a
    crossing of the lock is harmless; otherwise a crossing t* of the singular set is
    located and ‖a‖ sampled on the approach t* − (t* − t_old) 2⁻ʲ.
    """

    def over(t: float) -> bool:
        y = sol(t)
        return not probe(t, y)[1] <= accel_max

    def first_over(lo: float, hi: float) -> float:
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if mid <= lo or mid >= hi:
                break
            if over(mid):
                hi = mid
            else:
                lo = mid
        return hi

    def side(t: float) -> bool:
        return float(margin(sol(t)[:nq])[0]) > 0

    if not anorm_n <= accel_max:
        return first_over(t_old, t_new)
    if rzero_n and prev_rzero:
        return None
    s_old = side(t_old)
    if (float(margin(y_new[:nq])[0]) > 0) == s_old:
        return None
    lo, hi = t_old, t_new
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if side(mid) == s_old:
            lo = mid
        else:
            hi = mid
    t_star = hi
    prev = t_old
    span = t_star - t_old
    for j in range(1, 60):
        tj = t_star - span * 2.0**-j
        if tj <= prev or tj >= t_star:
            break
        if over(tj):
            return first_over(prev, tj)
        prev = tj
    if over(t_star):
        return first_over(prev, t_star)
    return None
