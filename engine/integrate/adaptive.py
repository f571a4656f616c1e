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
implementations of SciPy's methods (:mod:`bhq.engine.integrate.dop853`,
:mod:`bhq.engine.integrate.radau`: the same method and control without SciPy's per-call
costs, both :class:`bhq.engine.integrate.stepper.Stepper`); the others are SciPy's.
Divergence (a non-finite state, |v| > ``v_max`` or |τ| > ``tau_max``) stops the run (status
``"diverged"``), keeping the data up to the last good step, and says whether the law's
singular set is the cause.  The samples on the output grid come from each step's dense
output, checked (:mod:`bhq.engine.integrate.dense`).

Non-finite values
-----------------
NaN or inf anywhere — the state, an open loop's inputs (``--inputs "log(t-1), 0"`` at
t = 0), the controller's torques, the right-hand side — ends the run with status
``"diverged"`` and a message naming the value, never a hang: NaN at the start ends it
there (no step is taken: its size would be NaN, which the step control would shrink
forever); a step that cannot be taken because its trial stages are not finite (the
solvers shrink it down to the spacing of floats, then fail) is diagnosed at its start,
at its last non-finite trial and just after its start
(:func:`bhq.engine.integrate.causes.failure_cause`).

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
from typing import Any

import numpy as np

from bhq.engine.integrate.causes import failure_cause, inputs_cause, nonfinite_cause
from bhq.engine.integrate.dense import checked_samples
from bhq.engine.integrate.stop import NEAR_SINGULAR
from bhq.engine.model.loop import OPEN_LOOP, Loop

__all__ = [
    "Integration",
    "AdaptiveSettings",
    "integrate_adaptive",
    "beyond_bounds",
    "first_time",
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
    t0: float = 0.0  # where the run starts (a later phase of a hybrid run: a slip's end)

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


class _Samples:
    """The run's output: its samples on the grid t_k = k dt_out (and where it ended)."""

    def __init__(self, t_end: float, dt_out: float, y0: np.ndarray, t0: float = 0.0) -> None:
        self.n_out = int(math.floor(t_end / dt_out + 1e-9))
        self.t_grid = np.arange(self.n_out + 1) * dt_out
        self.ts: list[np.ndarray] = [np.array([t0])]
        self.ys: list[np.ndarray] = [y0[:, None]]
        self.k_next = int(np.searchsorted(self.t_grid, t0 * (1 + 1e-14), side="right"))

    def due(self, t_hi: float, include_end: bool) -> np.ndarray:
        """The grid times not yet sampled up to ``t_hi`` (and ``t_hi`` itself with
        ``include_end``); they are taken."""
        k_hi = self.k_next
        while k_hi <= self.n_out and self.t_grid[k_hi] <= t_hi * (1 + 1e-14):
            k_hi += 1
        tt = self.t_grid[self.k_next : k_hi]
        if include_end and (tt.size == 0 or tt[-1] < t_hi):
            tt = np.append(tt, t_hi)
        self.k_next = k_hi
        return tt

    def add(self, tt: np.ndarray, yy: np.ndarray) -> None:
        """Samples ``yy`` (n, k) at the times ``tt`` (k,)."""
        self.ts.append(tt)
        self.ys.append(yy)


class _Driver:
    """One adaptive run (see the module docstring): the solver and the loop's probe of the
    current mode, the run's samples, how it ended and its counts.

    Stepping (:meth:`run`), the checks of each accepted step (:meth:`accepted`), the
    events (:meth:`switch`, :meth:`restart`), the gimbal-lock search (:meth:`locked`,
    :func:`_find_lock`) and the samples of each step (:meth:`emit`) are each their own
    method; the settings are one :class:`AdaptiveSettings`.
    """

    def __init__(self, loop: Loop, y0: np.ndarray, st: AdaptiveSettings, state: Any,
                 stop: Callable[[float, Any, tuple], float] | None = None) -> None:  # fmt: skip
        self.loop, self.y0, self.st, self.t_end = loop, y0, st, st.t_end
        self.stop = stop
        self.ts_state = loop.task.start(0.0, y0[None, :]) if state is None else state
        self.rhs, self.probe, self.counter = _probe_factory(loop, self.ts_state.scalar_input(0))
        self.g_fn = self.ts_state.switch_scalar(0)
        m = loop.model
        self.check_lock = loop.dynamic and m.lock_capable(loop.pp)
        self.margin, self.nq = m.module.singular_margin, m.n_q
        self.open_inputs = loop.inputs if loop.controller == OPEN_LOOP else None
        self.method = getattr(st.method, "__name__", st.method)
        self.status, self.message = "ok", f"reached t_end = {st.t_end:g} s"
        self.t_stop = st.t_end
        self.singular_times: list[float] = []
        self.n_steps = 0
        self.t_window = 0.0
        self.rows0 = np.zeros(1, dtype=np.int64)
        self.sol: Any = None

    def bad(self, t: float, y: Any) -> str | None:
        """Why the run diverges at ``(t, y)`` (not finite, |v| or |τ| beyond its bound), or
        None."""
        if not np.all(np.isfinite(y)):
            return "the state is not finite"
        if self.open_inputs is not None:
            why_u = inputs_cause(self.loop, t)
            if why_u is not None:
                return why_u
        tau, _, _, _, vn = self.probe(t, y)
        if tau is not None and not all(map(math.isfinite, tau)):
            return nonfinite_cause(self.loop, self.rhs.list, t, y) or "the input tau is not finite"
        return beyond_bounds(vn, tau, self.st)

    def start(self) -> Integration | None:
        """The checks at t = 0 and the first solver; an :class:`Integration` if the run ends
        at once (not finite at the start).

        Raises
        ------
        ValueError
            If the initial state is already beyond the divergence bounds.
        """
        y0 = self.y0
        cause0 = nonfinite_cause(self.loop, self.rhs.list, 0.0, y0)
        if cause0 is not None:
            # NaN/inf from the start (an input off its formula's domain at t = 0): no step can
            # be taken (its size would be NaN), so the run ends here, diverged, saying why.
            return Integration(
                np.zeros(1), y0[None, :].copy(), "diverged", f"diverged at the start: {cause0}",
                0.0, [], self.counter["n"], 0, 0.0, self.method, state=self.ts_state,
            )  # fmt: skip
        why0 = self.bad(0.0, y0)
        if why0 is not None:
            raise ValueError(f"initial state beyond the divergence bounds: {why0}")
        st = self.st
        self.solver_cls = self._solver_class()
        self.fun = self.fun_of(self.rhs)
        self.kwargs: dict[str, Any] = {"rtol": st.rtol, "atol": st.atol}
        if st.max_step is not None:
            self.kwargs["max_step"] = st.max_step
        t0 = st.t0
        self.out = _Samples(self.t_end, st.dt_out, y0, t0)
        self.in_band = abs(self.probe(t0, y0)[3]) < st.eps_sing
        self.wall0 = time.perf_counter()
        self.solver = self.new_solver(t0, y0)
        self.prev_rzero = self.probe(t0, y0)[2]
        self.y_last, self.t_last = y0, t0
        self.t_window = t0
        return None

    def _solver_class(self) -> Any:
        """The solver of ``st.method``: bhq's DOP853 (on lists; with the numba backend its
        steps compiled, the same arithmetic) or Radau, else SciPy's (SciPy is imported only
        then)."""
        method = self.st.method
        if method == "DOP853":
            if self.st.backend == "numba":  # the caller chose it for a loop the kernels take
                from bhq.engine.integrate.compiled.drivers import adaptive_solver

                return adaptive_solver(self.loop, self.counter, self.rhs.prime)
            from bhq.engine.integrate.dop853 import DOP853

            return DOP853
        if method == "Radau":
            from bhq.engine.integrate.radau import Radau

            return Radau
        import scipy.integrate as si

        return method if isinstance(method, type) else getattr(si, method)

    def fun_of(self, r: Callable) -> Callable:
        """What the solver calls: the list form for the list DOP853, arrays for SciPy's."""
        return r.list if self.st.method == "DOP853" else r  # type: ignore[attr-defined]

    def new_solver(self, t: float, y: np.ndarray) -> Any:
        """A solver from ``(t, y)`` to the next time event (a plan's end) or t_end."""
        t_ev = float(self.ts_state.next_time(np.zeros(1, dtype=np.int64))[0])
        bound = t_ev if t < t_ev < self.t_end else self.t_end
        return self.solver_cls(self.fun, t, y, bound, **self.kwargs)

    def restart(self, t: float, y: np.ndarray) -> None:
        """Apply the events due at (t, y) and restart the solver with the new mode's loop."""
        self.ts_state.fire(t, y[None, :], self.rows0)
        self.rhs, self.probe, _ = _probe_factory(
            self.loop, self.ts_state.scalar_input(0), self.counter
        )
        self.fun = self.fun_of(self.rhs)
        self.g_fn = self.ts_state.switch_scalar(0)
        self.solver = self.new_solver(t, y)
        self.prev_rzero = self.probe(t, y)[2]

    def emit(self, sol: Any, t_lo: float, y_lo: np.ndarray, t_hi: float,
             include_end: bool) -> None:  # fmt: skip
        """The samples of the step (t_lo, t_hi] from its dense output ``sol``, checked
        (:func:`bhq.engine.integrate.dense.checked_samples`)."""
        tt = self.out.due(t_hi, include_end)
        if tt.size:
            if self.st.dense_check and tt[0] < t_hi:
                yy = checked_samples(sol, t_lo, y_lo, t_hi, tt, self.rhs, self.fun,
                                     self.solver_cls, self.kwargs)  # fmt: skip
            else:
                yy = sol(tt)
            self.out.add(tt, yy)

    def run(self, progress: Callable[[float], None] | None, deadline: float | None) -> None:
        """Step until t_end or a stop (see the module docstring)."""
        while True:
            solver = self.solver
            if solver.status == "finished":
                if solver.t >= self.t_end * (1 - 1e-15):
                    break
                # a time event (the end of a plan)
                self.restart(float(solver.t), np.array(solver.y))
                continue
            msg = solver.step()
            if solver.status == "failed":
                self.failed(msg)
                break
            self.n_steps += 1
            if not self.accepted(progress, deadline):
                break
        self.wall = time.perf_counter() - self.wall0

    def failed(self, msg: str | None) -> None:
        """A step that could not be taken: the gimbal lock where the robot sits on the
        singular set with a ≠ 0, else a non-finite value (named) or the solver's failure."""
        t_last, y_last = self.t_last, self.y_last
        if (
            self.check_lock
            and abs(float(self.margin(y_last[: self.nq])[0])) < 1e-3
            and not self.probe(t_last, y_last)[2]
        ):
            self.status = "gimbal_lock"
        else:
            cause = failure_cause(self.loop, self.rhs.list, self.solver, t_last, y_last)
            if cause is not None:  # NaN/inf: the run diverged, and this is why
                self.status = "diverged"
                self.message = f"diverged in the step from t = {t_last:.6g} s: {cause}"
            else:
                self.status = "failed"
                self.message = f"integrator failed at t = {t_last:.6g} s: {msg}"
        self.t_stop = t_last

    def accepted(self, progress: Callable[[float], None] | None, deadline: float | None) -> bool:
        """The checks of an accepted step (divergence, the gimbal lock, the law's singular
        band, a state event), then its samples; False where the run ends with it."""
        solver = self.solver
        t_old, t_new, y_new = solver.t_old, solver.t, solver.y
        y_key = getattr(solver, "y_list", y_new)  # what the last evaluation was cached on
        why = self.bad(t_new, y_key)
        _, anorm_n, rzero_n, den_n, _ = (
            self.probe(t_new, y_key) if why is None else (None, 0, True, 0, 0)
        )
        sol = self.sol = solver.dense_output()
        if why is not None:
            self.diverged(t_old, t_new, why)
            return False
        if self.check_lock and self.locked(sol, t_old, t_new, y_new, anorm_n, rzero_n):
            return False
        if abs(den_n) < self.st.eps_sing:
            if not self.in_band:
                self.singular_times.append(t_new)
            self.in_band = True
        else:
            self.in_band = False
        self.prev_rzero = rzero_n
        if self.g_fn is not None and not self.g_fn(y_new) >= 0:
            self.switch(sol, t_old, t_new, progress)
            return True
        if self.stop is not None and not self.stop_value(t_new, y_key) >= 0:
            self.stopped(sol, t_old, t_new)
            return False
        self.emit(sol, t_old, self.y_last, t_new, include_end=False)
        self.y_last, self.t_last = y_new, t_new
        if progress is not None:
            progress(t_new)
        return self.going_on(t_new, y_new, deadline)

    def diverged(self, t_old: float, t_new: float, why: str) -> None:
        """The step to ``t_new`` diverged: the data end at its start, and the message says
        whether the kinematic law was near its singular set there."""
        self.status, self.t_stop = "diverged", t_old
        message = f"diverged in the step ending at t = {t_new:.6g} s: {why}"
        den_l = abs(self.probe(self.t_last, self.y_last)[3])
        if den_l < 0.1:
            measure = (
                "|f_x cos psi + f_y sin psi| / |grad f|"
                if self.loop.task.kind == "path"
                else "2 |det J| / |J|^2, J = d(x, y)/d(v_law)"
            )
            message += (
                f"; the kinematic law is near its singular set there ({measure} = {den_l:.2g})"
            )
        self.message = message

    def locked(self, sol: Any, t_old: float, t_new: float, y_new: np.ndarray, anorm_n: float,
               rzero_n: bool) -> bool:  # fmt: skip
        """Whether the step reached an excessive uncancelled acceleration
        (:func:`_find_lock`): the gimbal lock near the singular set, else a divergence."""
        st = self.st
        lock_t = _find_lock(sol, t_old, t_new, y_new, anorm_n, rzero_n, self.prev_rzero,
                            st.accel_max, self.probe, self.margin, self.nq)  # fmt: skip
        if lock_t is None:
            return False
        y_l = sol(lock_t)
        mg = float(self.margin(y_l[: self.nq])[0])
        if abs(mg) >= NEAR_SINGULAR:
            an = self.probe(lock_t, y_l)[1]
            self.status, self.t_stop = "diverged", t_old
            self.message = (
                f"diverged at t = {lock_t:.6g} s (the data end at the last step before, "
                f"t = {t_old:.6g} s): the acceleration the controller does not "
                f"cancel, |Mbar^-1 r| = {an:.3g} rad/s^2, exceeds accel_max = {st.accel_max:g} "
                f"away from the singular set (|cos beta| = {abs(mg):.2f}): the robot is driven "
                "harder than the bound allows (raise --accel-max to go on)"
            )
        else:
            self.status, self.t_stop = "gimbal_lock", lock_t
        return True

    def switch(self, sol: Any, t_old: float, t_new: float,
               progress: Callable[[float], None] | None) -> None:  # fmt: skip
        """A state event within the step: stop at its first crossing and restart there."""
        t_sw = _first_crossing(sol, t_old, t_new, self.g_fn)
        y_sw = np.array(sol(t_sw))
        self.emit(sol, t_old, self.y_last, t_sw, include_end=False)
        self.y_last, self.t_last = y_sw, t_sw
        self.restart(t_sw, y_sw)
        if progress is not None:
            progress(t_sw)

    def stop_value(self, t: float, y: Any) -> float:
        """The stop event's value at (t, y), given the loop's output there."""
        self.probe(t, y)
        return self.stop(t, y, self.rhs.list.cache["out"])

    def stopped(self, sol: Any, t_old: float, t_new: float) -> None:
        """The caller's stop event within the step: the run ends at its first crossing
        (status ``"event"``), the samples emitted up to it."""
        t_ev = first_time(lambda t: self.stop_value(t, sol(t)), t_old, t_new)
        self.emit(sol, t_old, self.y_last, t_ev, include_end=False)
        self.y_last, self.t_last = np.array(sol(t_ev)), t_ev
        self.status, self.t_stop, self.message = "event", t_ev, f"stop event at t = {t_ev:.6g} s"

    def going_on(self, t_new: float, y_new: np.ndarray, deadline: float | None) -> bool:
        """Whether the run goes on after the step to ``t_new``: not past its wall-clock
        deadline, not stalled (:data:`STALL_WINDOW` steps covering less than
        :data:`STALL_FRACTION` of t_end)."""
        if deadline is not None and time.monotonic() > deadline:
            self.status, self.t_stop = "interrupted", t_new
            self.message = f"stopped at t = {t_new:.6g} s: the run's wall-clock limit was reached"
            return False
        if self.n_steps % STALL_WINDOW == 0:
            if t_new - self.t_window < STALL_FRACTION * self.t_end:
                self.status, self.t_stop = "stalled", t_new
                self.message = (
                    f"integrator stalled at t = {t_new:.6g} s, (x, y) = ({y_new[0]:.4g}, "
                    f"{y_new[1]:.4g}): the last {STALL_WINDOW} steps advanced only "
                    f"{t_new - self.t_window:.2g} s; the closed loop switches back and forth "
                    "there (e.g. at the switch of a piecewise path); the data end there"
                )
                return False
            self.t_window = t_new
        return True

    def result(self) -> Integration:
        """The :class:`Integration`: the samples, with the run's last state where it ended
        between grid times (the gimbal lock: its dense output up to the lock)."""
        out, status, sol = self.out, self.status, self.sol
        if status == "gimbal_lock" and sol is not None and self.t_stop > self.t_last:
            self.emit(sol, self.t_last, self.y_last, self.t_stop, include_end=True)
        elif status != "ok" and out.ts[-1][-1] < self.t_last:
            out.add(np.array([self.t_last]), self.y_last[:, None])
        elif status == "ok" and out.ts[-1][-1] < self.t_end:
            out.add(np.array([self.solver.t]), self.solver.y[:, None])
        t = np.concatenate(out.ts)
        Y = np.concatenate(out.ys, axis=1).T
        return Integration(
            t, Y, status, self.message, float(t[-1]) if status != "ok" else float(self.t_end),
            self.singular_times, self.counter["n"], self.n_steps, self.wall, self.method,
            state=self.ts_state,
        )  # fmt: skip


def integrate_adaptive(
    loop: Loop,
    y0: np.ndarray,
    st: AdaptiveSettings,
    progress: Callable[[float], None] | None = None,
    deadline: float | None = None,
    state: Any = None,
    stop: Callable[[float, Any, tuple], float] | None = None,
) -> Integration:
    """Integrate ``loop`` from ``y0`` over [st.t0, st.t_end] (see the module docstring).

    Parameters
    ----------
    loop : Loop
        The closed (or open) loop.
    y0 : ndarray
        The initial state.
    st : AdaptiveSettings
        The integrator's settings (method, tolerances, output step, bounds, backend).
    progress : callable or None
        Called with the simulated time after each step.
    deadline : float or None
        A ``time.monotonic()`` value after which the run stops with status
        ``"interrupted"`` (the wall-clock bound of a run), keeping its data.
    state : TaskState, optional
        The task's discrete state of this robot (default ``loop.task.start(0, y0)``).
    stop : callable, optional
        ``stop(t, y, out) -> float`` (``out``: the loop's flat output at (t, y)): a terminal event; the run ends at the first crossing of
        ``stop < 0`` on the dense output, with status ``"event"`` and its state there the
        last sample (a run on a floor of finite friction: the onset of slip,
        :mod:`bhq.engine.run.slipping`).

    Returns
    -------
    Integration
        The samples on the output grid, how the run ended and its counts.

    Raises
    ------
    ValueError
        If the initial state is already beyond the divergence bounds.
    """
    run = _Driver(loop, np.asarray(y0, dtype=float), st, state, stop)
    early = run.start()
    if early is not None:
        return early
    run.run(progress, deadline)
    return run.result()


def beyond_bounds(vn: float, tau: Any, st: AdaptiveSettings) -> str | None:
    """Why a state is beyond the run's divergence bounds, or None.

    Parameters
    ----------
    vn : float
        max |v| of the state (rad/s).
    tau : sequence of float or None
        The inputs there (None: a loop without torques).
    st : AdaptiveSettings
        ``v_max`` and ``tau_max``.

    Returns
    -------
    str or None
        The bound exceeded, in words.
    """
    if not vn <= st.v_max:
        return f"|v| = {vn:.3g} rad/s exceeds v_max = {st.v_max:g}"
    if tau is not None:
        tn = max(map(abs, tau), default=0.0)
        if not tn <= st.tau_max:
            return f"|tau| = {tn:.3g} N m exceeds tau_max = {st.tau_max:g}"
    return None


def first_time(g: Callable[[float], float], t_old: float, t_new: float) -> float:
    """The first time in (t_old, t_new] where g(t) < 0, on the g < 0 side.

    Parameters
    ----------
    g : callable
        ``g(t) -> float``, ≥ 0 at ``t_old`` and < 0 at ``t_new`` (a step's dense output).
    t_old, t_new : float
        The step.

    Returns
    -------
    float
        The crossing, by bisection to the spacing of floats.
    """
    lo, hi = t_old, t_new
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        lo, hi = (mid, hi) if g(mid) >= 0 else (lo, mid)
    return hi


def _first_crossing(sol, t_old: float, t_new: float, g_fn) -> float:
    """The first time in (t_old, t_new] where g < 0 on the dense output (bisection; g ≥ 0 at
    t_old).  Returns a time on the g < 0 side (within rounding of the crossing)."""
    return first_time(lambda t: g_fn(sol(t)), t_old, t_new)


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
