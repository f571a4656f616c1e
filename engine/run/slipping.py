"""A run on a floor of finite friction: rolling while the cone holds, sliding where it does
not, rolling again where the slip stops (docs/contact.md §5).

Two integrators take turns on one run:

* rolling: the run's own adaptive integration of the closed loop y = (q, v, x_c)
  (:func:`bhq.engine.integrate.adaptive.integrate_adaptive`, with its events, limits and
  dense-output checks) with one more terminal event, the onset of slip
  g(t, y) = min(μ_s N − |F_t|, N) < 0 (N, F_t of the generated ``contact_force`` at the
  loop's own v̇), located on the step's dense output;
* sliding: from the onset, fixed steps h (``slip_step``) of semi-implicit Euler on the
  sliding model, y = (q, w, x_c) with w = (ẋ, ẏ, v), the friction force solved implicitly
  at each step's end (:func:`bhq.engine.run.sliding.friction_step`: stick where the cone
  holds the end slip velocity at zero, else Coulomb friction μ_k N against it).  The
  controller is the same closed loop evaluated at (q, v = w[2:], x_c) for its torque and
  its own states' rates: its model still assumes rolling.  Stick-slip (a motion that needs
  μ_req ≈ μ for a while) is resolved step by step with no event chatter; once the contact
  has stuck for ``DWELL`` the rolling integrator takes over again.

Samples are on the run's output grid (the sliding phases' by linear interpolation between
step ends) in the rolling layout (q, v, x_c).  A piece's switch or a plan's end during a
sliding phase is applied at the first step end past it.  Lift-off (N ≤ 0) ends the run.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from bhq.engine.integrate.adaptive import (
    AdaptiveSettings,
    Integration,
    beyond_bounds,
    first_time,
    integrate_adaptive,
)
from bhq.engine.integrate.dop853 import DOP853
from bhq.engine.model.loop import OPEN_LOOP
from bhq.engine.run.sliding import accelerate, friction_step, terms

__all__ = ["DWELL", "U_GLIDE", "Friction", "SlipRecord", "integrate_on_friction"]

#: A slip at least this fast (m/s), two steps running, is integrated as the smooth ODE it is
#: (DOP853) until it slows below half of it: the friction steps are kept for where the slip
#: starts, stops or turns (stick-slip).
U_GLIDE = 1e-3

#: How long the contact must have stuck before the rolling integrator takes over again (s):
#: a stick of a few steps inside stick-slip is left to the sliding steps.
DWELL = 1e-3


@dataclass(frozen=True)
class Friction:
    """The floor's friction coefficients and the sliding phases' step (s)."""

    mu_s: float
    mu_k: float
    step: float = 1e-4


@dataclass
class SlipRecord:
    """What the sliding phases did: each slip's (start, end), the samples that came from
    them (``index``) with their slip flag, slip speed |u_s|, N, |F_t|, sliding velocity
    ``w`` = (ẋ, ẏ, v) and the friction work so far, and the totals: the friction work
    ∫ −F_t·u_s dt and the distance slipped ∫ |u_s| dt."""

    phases: list[list[float]] = field(default_factory=list)
    index: list[int] = field(default_factory=list)
    slipping: list[float] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    N: list[float] = field(default_factory=list)
    Ft: list[float] = field(default_factory=list)
    w: list[np.ndarray] = field(default_factory=list)
    work_at: list[float] = field(default_factory=list)
    work: float = 0.0
    distance: float = 0.0


@dataclass
class _Now:
    """Where a sliding phase is: time, q, w = (ẋ, ẏ, v), the controller's states, and the
    controller of the task's current mode with its switch function."""

    t: float
    q: np.ndarray
    w: np.ndarray
    xc: np.ndarray
    ctl: Any
    g_fn: Any

    def rolling(self) -> np.ndarray:
        """The state in the rolling layout (q, v, x_c)."""
        return np.concatenate([self.q, self.w[2:], self.xc])


class _Glide:
    """A slip under way as a smooth ODE: y = (q, w, x_c, W, D) with W the friction work and D
    the distance slipped; Coulomb friction −μ_k N û
    (:func:`bhq.engine.run.sliding.sliding_acceleration`)."""

    def __init__(self, run: _Hybrid, now: _Now) -> None:
        self.run, self.ctl = run, now.ctl
        self.nq, self.nw = len(now.q), len(now.w)
        self.ny = self.nq + self.nw + len(now.xc)
        self.last: tuple | None = None

    def rolling(self, y: np.ndarray) -> np.ndarray:
        return np.concatenate([y[: self.nq], y[self.nq + 2 : self.ny]])

    def at(self, t: float, y: Any) -> tuple[list[float], float, float, np.ndarray]:
        """(ẏ, N, |u_s|, τ) at (t, y); the last evaluation is kept (a step's end is
        evaluated by the solver and then by the event)."""
        y = np.asarray(y, dtype=float)
        last = self.last
        if last is not None and last[0] == t and np.array_equal(last[1], y):
            return last[2]
        self.last = (t, y, self.evaluate(t, y))
        return self.last[2]

    def evaluate(self, t: float, y: np.ndarray) -> tuple[list[float], float, float, np.ndarray]:
        r = self.run
        q, w = y[: self.nq], y[self.nq : self.nq + self.nw]
        tau, dxc = self.ctl(t, self.rolling(y))
        T = terms(r.mod, q, w, r.pp)
        dw, N = accelerate(T, w, tau - np.asarray(r.d(t), float), r.fr.mu_k)
        speed = float(np.hypot(*(T.J @ w)))
        dq = r.mod.S_slide(q, r.pp) @ w
        return [*dq, *dw, *dxc, r.fr.mu_k * N * speed, speed], N, speed, tau

    def fun(self, t: float, y: Any) -> list[float]:
        return self.at(t, y)[0]

    def event(self, t: float, y: Any) -> float:
        """< 0 where the slip has slowed below U_GLIDE / 2 or the shell lifts off."""
        _, N, speed, _ = self.at(t, y)
        return min(speed - 0.5 * U_GLIDE, N)

    def on(self, dense: Any):
        """The event along a step's dense output, g(t)."""
        return lambda t: self.event(t, dense(t))

    def solver(self, t: float, y: np.ndarray, state: Any) -> DOP853:
        st = self.run.st
        t_ev = float(state.next_time(self.run.rows0)[0]) if state is not None else math.inf
        bound = t_ev if t < t_ev < st.t_end else st.t_end
        return DOP853(self.fun, t, y, bound, rtol=st.rtol, atol=st.atol,
                      max_step=st.max_step or math.inf)  # fmt: skip


class _Hybrid:
    """The phases in turn (see the module docstring) and the run's samples."""

    def __init__(self, loop: Any, st: AdaptiveSettings, fr: Friction, progress: Any,
                 deadline: float | None) -> None:  # fmt: skip
        m = loop.model
        self.loop, self.st, self.fr, self.mod, self.pp = loop, st, fr, m.module, loop.pp
        self.nq, self.nv, self.ny = m.n_q, m.n_v, loop.n_y
        self.progress, self.deadline = progress, deadline
        self.d = loop.disturbance.channels(m.n_u)
        self.grid = np.arange(int(math.floor(st.t_end / st.dt_out + 1e-9)) + 1) * st.dt_out
        self.ts: list[float] = []
        self.ys: list[np.ndarray] = []
        self.rec = SlipRecord()
        self.singular: list[float] = []
        self.nfev = self.n_steps = 0
        self.rows0 = np.zeros(1, dtype=np.int64)

    # -- the rolling phase -----------------------------------------------------------------
    def onset(self, t: float, y: Any, out: tuple) -> float:
        """min(μ_s N − |F_t|, N) of the rolling motion at (t, y): < 0 where it slips."""
        q, v = np.asarray(y[: self.nq], float), np.asarray(y[self.nq : self.nq + self.nv], float)
        dv = np.asarray(out[self.nq : self.nq + self.nv], dtype=float)
        F = self.mod.contact_force(q, v, dv, self.pp)
        N = float(F[2])
        return min(self.fr.mu_s * N - float(np.hypot(F[0], F[1])), N)

    def onset_at(self, t: float, y: np.ndarray, state: Any) -> float:
        """:meth:`onset` at a state, the loop evaluated there."""
        out = self.loop.scalar(state.scalar_input(0))(t, y.tolist())
        return self.onset(t, y, out)

    def roll(self, t0: float, y0: np.ndarray, state: Any) -> Integration:
        """The rolling phase from (t0, y0) until the slip's onset, a stop or t_end."""
        st = replace(self.st, t0=t0)
        integ = integrate_adaptive(self.loop, y0, st, self.progress, self.deadline, state,
                                   stop=self.onset)  # fmt: skip
        last = self.ts[-1] if self.ts else -1.0
        keep = np.isin(integ.t, self.grid) & (integ.t > last)
        if integ.status != "event" and integ.t[-1] > last:
            keep[-1] = True  # where the run ended
        self.ts.extend(integ.t[keep].tolist())
        self.ys.extend(list(integ.Y[keep]))
        self.singular.extend(integ.singular_times)
        self.nfev += integ.nfev
        self.n_steps += integ.n_steps
        return integ

    # -- the sliding phase -----------------------------------------------------------------
    def controller(self, state: Any):
        """The closed loop at one state for the task's current mode: (τ, ẋ_c)."""
        loop = self.loop
        f = loop.scalar(None if state is None else state.scalar_input(0))
        itau = loop.slices.get("tau")
        nqv = self.nq + self.nv

        def at(t: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            self.nfev += 1
            out = f(t, y.tolist())
            tau = loop.inputs(t) if loop.controller == OPEN_LOOP else out[itau]
            return np.asarray(tau, dtype=float), np.asarray(out[nqv : self.ny], dtype=float)

        return at

    def emit(self, t0: float, y0: np.ndarray, t1: float, y1: np.ndarray, info: tuple,
             w: tuple[np.ndarray, np.ndarray]) -> None:  # fmt: skip
        """The grid samples in (t0, t1] of a sliding step, linearly interpolated."""
        lo, hi = np.searchsorted(self.grid, [t0 * (1 + 1e-14), t1 * (1 + 1e-14)], side="right")
        lo = 0 if not self.ts else lo  # slipping from the start: its first sample too
        for tk in self.grid[lo:hi]:
            s = (tk - t0) / (t1 - t0)
            self.record(tk, (1 - s) * y0 + s * y1, info, (1 - s) * w[0] + s * w[1], self.rec.work)

    def record(self, t: float, y: np.ndarray, info: tuple, w: np.ndarray, work: float) -> None:
        """One sliding sample: its time and state (rolling layout), and in the record its
        slip flag, slip speed, N and |F_t| (``info``), its w and the friction work so far."""
        rec = self.rec
        rec.index.append(len(self.ts))
        self.ts.append(float(t))
        self.ys.append(y)
        for lst, val in zip((rec.slipping, rec.speed, rec.N, rec.Ft), info, strict=True):
            lst.append(val)
        rec.w.append(w)
        rec.work_at.append(work)

    def slide(self, t: float, y: np.ndarray, state: Any) -> tuple[float, np.ndarray, str]:
        """Sliding steps from the onset (t, y) until the contact has stuck for DWELL, the
        end, or a stop: (t, y, what ended it).  A slip that is under way (two slipping
        steps, |u_s| ≥ :data:`U_GLIDE`) glides (:meth:`glide`) until it slows again."""
        mod, pp, nq, nv = self.mod, self.pp, self.nq, self.nv
        q, v = y[:nq], y[nq : nq + nv]
        w = np.concatenate([(mod.S(q, pp) @ v)[:2], v])
        now = _Now(t, q, w, y[nq + nv :], self.controller(state),
                   state.switch_scalar(0) if state else None)  # fmt: skip
        stuck_for, slipped, self.slipping = 0.0, 0, False
        while now.t < self.st.t_end * (1 - 1e-15):
            why, stp = self.time_step(now, state)
            if why is not None:
                return now.t, now.rolling(), why
            slipped = 0 if stp.stuck else slipped + 1
            if slipped >= 2 and float(np.hypot(*stp.u)) >= U_GLIDE:
                why = self.glide(now, state)
                if why != "slow":
                    return now.t, now.rolling(), why
                slipped = 0
            stuck_for = stuck_for + stp.h if stp.stuck else 0.0
            if stuck_for >= DWELL - 1e-12:
                return now.t, now.rolling(), "stuck"
            if self.deadline is not None and time.monotonic() > self.deadline:
                return now.t, now.rolling(), "interrupted"
        return now.t, now.rolling(), "end"

    def time_step(self, now: _Now, state: Any) -> tuple[str | None, Any]:
        """One step of the implicit friction (:func:`friction_step`), recorded: (why the run
        stops here or None, the step)."""
        mod, pp, fr = self.mod, self.pp, self.fr
        t, h = now.t, min(fr.step, self.st.t_end - now.t)
        y0 = now.rolling()
        tau, dxc = now.ctl(t, y0)
        why = self.bad(t, now.w, tau)
        if why is not None:
            return why, None
        stp = friction_step(mod, now.q, now.w, tau - np.asarray(self.d(t), float), pp,
                            fr.mu_s, fr.mu_k, h)  # fmt: skip
        if not stp.N > 0:
            return "lift_off", None
        w0 = now.w
        now.q, now.w, now.xc = now.q + h * (mod.S_slide(now.q, pp) @ stp.w), stp.w, now.xc + h * dxc
        speed = float(np.hypot(*stp.u))
        self.account(t, t + h, stp, speed)
        now.t = t + h
        self.emit(t, y0, now.t, now.rolling(), (0.0 if stp.stuck else 1.0, speed, stp.N,
                                                float(np.hypot(*stp.F))), (w0, now.w))  # fmt: skip
        self.n_steps += 1
        if self.progress is not None:
            self.progress(now.t)
        now.ctl, now.g_fn = self.task_events(now.t, now.rolling(), state, now.ctl, now.g_fn)
        return None, stp

    def account(self, t0: float, t1: float, stp: Any, speed: float) -> None:
        """The step's slip in the record: phases (start, end), work and distance."""
        rec, h = self.rec, t1 - t0
        if not stp.stuck:
            if not self.slipping:
                rec.phases.append([t0, t1])
            rec.phases[-1][1] = t1
            rec.work += h * float(-(stp.F @ stp.u))
            rec.distance += h * speed
        self.slipping = not stp.stuck

    def glide(self, now: _Now, state: Any) -> str:
        """The slip under way integrated as a smooth ODE (DOP853, the run's tolerances; the
        samples from its dense output) until it slows below U_GLIDE / 2 (``"slow"``: back to
        the friction steps), lifts off, diverges, the end or the deadline; ``now`` is
        advanced to there."""
        g = _Glide(self, now)
        y = np.concatenate([now.q, now.w, now.xc, [0.0, 0.0]])
        solver = g.solver(now.t, y, state)
        while True:
            if solver.status == "finished":
                if solver.t >= self.st.t_end * (1 - 1e-15):
                    return self.glide_end(now, g, np.asarray(solver.y), solver.t, "end")
                y = np.asarray(solver.y)  # a plan's end: its event, then on
                g.ctl, now.g_fn = self.task_events(solver.t, g.rolling(y), state, g.ctl, None)
                g.last = None
                solver = g.solver(solver.t, y, state)
                continue
            msg = solver.step()
            if msg is not None or solver.status == "failed":
                why = f"diverged: the sliding integrator failed ({msg})"
                return self.glide_end(now, g, np.asarray(solver.y), solver.t_old, why)
            self.n_steps += 1
            t_old, t_new, dense = solver.t_old, solver.t, solver.dense_output()
            ended = g.event(t_new, solver.y) < 0
            t_hi = first_time(g.on(dense), t_old, t_new) if ended else t_new
            y = np.asarray(dense(t_hi)) if ended else np.asarray(solver.y)
            self.glide_samples(g, dense, t_old, t_hi)
            if ended:
                return self.glide_end(
                    now, g, y, t_hi, "slow" if g.at(t_hi, y)[1] > 0 else "lift_off"
                )
            why = self.bad(t_new, y[g.nq : g.nq + g.nw], g.at(t_new, y)[3])
            if why is None and self.deadline is not None and time.monotonic() > self.deadline:
                why = "interrupted"
            if why is not None:
                return self.glide_end(now, g, y, t_new, why)
            if self.progress is not None:
                self.progress(t_new)
            ctl = g.ctl
            g.ctl, now.g_fn = self.task_events(t_new, g.rolling(y), state, g.ctl, now.g_fn)
            if g.ctl is not ctl:
                g.last, solver = None, g.solver(t_new, y, state)

    def glide_samples(self, g: _Glide, dense: Any, t_lo: float, t_hi: float) -> None:
        """The grid samples of a glide's step (t_lo, t_hi], from its dense output."""
        lo, hi = np.searchsorted(self.grid, [t_lo * (1 + 1e-14), t_hi * (1 + 1e-14)], side="right")
        for tk in self.grid[lo:hi]:
            yk = np.asarray(dense(float(tk)))
            _, N, speed, _ = g.at(float(tk), yk)
            self.record(tk, g.rolling(yk), (1.0, speed, N, self.fr.mu_k * N),
                        yk[g.nq : g.nq + g.nw], self.rec.work + float(yk[-2]))  # fmt: skip

    def glide_end(self, now: _Now, g: _Glide, y: np.ndarray, t: float, why: str) -> str:
        """Where a glide ended: ``now`` there, its work and distance in the record."""
        now.t, now.q = t, y[: g.nq]
        now.w, now.xc, now.ctl = y[g.nq : g.nq + g.nw], y[g.nq + g.nw : g.ny], g.ctl
        rec = self.rec
        rec.work += float(y[-2])
        rec.distance += float(y[-1])
        rec.phases[-1][1] = t
        return why

    def task_events(self, t: float, y: np.ndarray, state: Any, ctl: Any, g_fn: Any):
        """A piece's switch or a plan's end passed in the step: applied at its end."""
        if state is None:
            return ctl, g_fn
        due = (g_fn is not None and not g_fn(y) >= 0) or (
            float(state.next_time(self.rows0)[0]) <= t * (1 + 1e-12)
        )
        if not due:
            return ctl, g_fn
        state.fire(t, y[None, :], self.rows0)
        return self.controller(state), state.switch_scalar(0)

    def bad(self, t: float, w: np.ndarray, tau: np.ndarray) -> str | None:
        """Why the sliding run diverges here (the rolling integrator's bounds), or None."""
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(tau))):
            return "diverged: the state or the input is not finite"
        why = beyond_bounds(float(np.max(np.abs(w[2:]), initial=0.0)), tau.tolist(), self.st)
        return None if why is None else f"diverged: {why}"

    def run(self, y0: np.ndarray) -> Integration:
        """The phases in turn from (0, y0) (see the module docstring)."""
        wall, t, y = time.perf_counter(), 0.0, np.asarray(y0, dtype=float)
        state, method = self.loop.task.start(0.0, y[None, :]), "DOP853"
        while True:
            if self.onset_at(t, y, state) >= 0:
                integ = self.roll(t, y, state)
                state, method = integ.state, integ.method
                if integ.status != "event":
                    status, message, t_stop = integ.status, integ.message, integ.t_stop
                    break
                t, y = float(integ.t_stop), np.asarray(integ.Y[-1], dtype=float)
            t, y, why = self.slide(t, y, state)
            if why != "stuck":
                status, message, t_stop = self.ended(t, y, why)
                break
        method = f"{method} rolling, semi-implicit Euler sliding (h = {self.fr.step:g} s)"
        return Integration(np.array(self.ts), np.array(self.ys), status, message, t_stop,
                           self.singular, self.nfev, self.n_steps, time.perf_counter() - wall,
                           method, state=state)  # fmt: skip

    def ended(self, t: float, y: np.ndarray, why: str) -> tuple[str, str, float]:
        """How a sliding phase ended the run: (status, message, t_stop); its last state is
        the last sample."""
        if why != "end" and (not self.ts or self.ts[-1] < t):
            rec = self.rec  # the last step's record, where the run stopped
            info = tuple(
                lst[-1] if lst else math.nan for lst in (rec.slipping, rec.speed, rec.N, rec.Ft)
            )
            w = rec.w[-1] if rec.w else np.full(self.nv + 2, math.nan)
            self.record(t, y, info, w, rec.work)
        if why == "end":
            return "ok", f"reached t_end = {self.st.t_end:g} s", self.st.t_end
        if why == "lift_off":
            return "lift_off", (f"lift-off at t = {t:.6g} s while sliding: the floor's normal "
                                "force falls to N = 0; the data end there"), t  # fmt: skip
        if why == "interrupted":
            return "interrupted", f"stopped at t = {t:.6g} s: the deadline was reached", t
        hint = ""
        if self.loop.scheme["kind"] == "stiff":
            hint = (" (a stiff loop's controller is stepped explicitly while sliding: try a "
                    "smaller --slip-step)")  # fmt: skip
        return "diverged", f"{why} at t = {t:.6g} s, sliding{hint}", t


def integrate_on_friction(loop: Any, y0: np.ndarray, st: AdaptiveSettings, fr: Friction,
                          progress: Any = None, deadline: float | None = None
                          ) -> tuple[Integration, SlipRecord]:  # fmt: skip
    """The run of ``loop`` from ``y0`` on a floor of friction ``fr`` (module docstring).

    Parameters
    ----------
    loop : Loop
        A loop with dynamics (not the kinematic law; not the exact set-valued SMC).
    y0 : ndarray
        Its initial (rolling) state.
    st : AdaptiveSettings
        The rolling integrator's settings (its t_end, dt_out, tolerances and bounds).
    fr : Friction
        μ_s, μ_k and the sliding step.
    progress : callable, optional
        Called with the simulated time.
    deadline : float, optional
        A ``time.monotonic()`` value at which the run stops (status ``"interrupted"``).

    Returns
    -------
    tuple
        The :class:`Integration` (samples in the rolling layout) and the
        :class:`SlipRecord` of its sliding phases.
    """
    run = _Hybrid(loop, st, fr, progress, deadline)
    integ = run.run(y0)
    return integ, run.rec


def check_friction(cfg: Any, loop: Any, method: str | None) -> Friction | None:
    """The run's :class:`Friction` (None: unlimited, it always rolls), or a one-line error.

    Parameters
    ----------
    cfg : SimConfig
        ``friction``, ``friction_kinetic``, ``slip_step``.
    loop : Loop
        The run's loop.
    method : str or None
        The run's integrator.

    Returns
    -------
    Friction or None

    Raises
    ------
    BhqError
        Kinetic above static friction; a loop without dynamics, the exact set-valued SMC or a
        model without a sliding model.
    """
    from bhq.engine.model.schemes import SET_VALUED
    from bhq.errors import BhqError

    if cfg.friction is None:
        if cfg.friction_kinetic is not None:
            raise BhqError("--friction-kinetic needs --friction (the static coefficient)")
        return None
    mu_k = cfg.friction if cfg.friction_kinetic is None else cfg.friction_kinetic
    if mu_k > cfg.friction:
        raise BhqError(f"--friction-kinetic {mu_k:g} exceeds --friction {cfg.friction:g} "
                       "(kinetic friction is at most the static)")  # fmt: skip
    if loop.kinematic:
        raise BhqError(f"--friction needs forces: controller {loop.controller} integrates no "
                       "dynamics (use pd, smc or the model's own controller)")  # fmt: skip
    if method == SET_VALUED:
        raise BhqError("--friction: the exact set-valued SMC has its own integrator; give "
                       "--boundary-layer WIDTH (its smoothed form) to run it on a slipping floor")  # fmt: skip
    if not hasattr(loop.model.module, "slip_jacobian"):
        raise BhqError(f"model {loop.model.name} has no sliding model; regenerate it "
                       "(bhq generate) to run it with --friction")  # fmt: skip
    return Friction(float(cfg.friction), float(mu_k), float(cfg.slip_step))


def slip_records(extra: dict[str, np.ndarray], rec: SlipRecord, module: Any, q: np.ndarray,
                 v: np.ndarray, p: np.ndarray) -> dict[str, Any]:  # fmt: skip
    """The sliding samples' N, |F_t| and μ = |F_t|/N in the records (the rolling ones keep
    the rolling motion's); the columns ``slipping``, ``u_s``, the centre's velocity ``dx``,
    ``dy`` (rolling: the first rows of S(q) v) and the friction work so far, ``W_f``; the
    slip metrics.

    Parameters
    ----------
    extra : dict
        The run's contact records (:func:`bhq.engine.run.contact.contact_records`), changed.
    rec : SlipRecord
        The sliding phases.
    module : module
        The generated model module.
    q, v : ndarray
        The samples (rolling layout).
    p : ndarray
        The plant's parameters.

    Returns
    -------
    dict
        ``slip_events``, ``time_slipping``, ``distance_slipped``, ``friction_work``,
        ``first_slips`` (the first ten slips' [start, end]).
    """
    n = len(extra["N"])
    idx = np.asarray(rec.index, dtype=np.int64)
    on, speed = np.zeros(n), np.zeros(n)
    on[idx], speed[idx] = rec.slipping, rec.speed
    N, Ft = np.asarray(rec.N, dtype=float), np.asarray(rec.Ft, dtype=float)
    for key in ("N", "F_t", "mu_req"):
        extra[key] = np.array(extra[key], dtype=float)
    extra["N"][idx], extra["F_t"][idx] = N, Ft
    with np.errstate(all="ignore"):
        extra["mu_req"][idx] = np.where(N > 0, Ft / np.where(N > 0, N, 1.0), np.inf)
    centre = np.einsum("nij,nj->ni", module.S(q, p), v)[:, :2] if n else np.zeros((0, 2))
    work = np.zeros(n)
    if idx.size:
        centre[idx] = np.asarray(rec.w)[:, :2]
        work[idx] = rec.work_at
        work = np.maximum.accumulate(work)  # constant while it rolls
    extra.update({"slipping": on, "u_s": speed, "dx": centre[:, 0], "dy": centre[:, 1],
                  "W_f": work})  # fmt: skip
    return {
        "slip_events": len(rec.phases),
        "time_slipping": float(sum(b - a for a, b in rec.phases)),
        "distance_slipped": rec.distance,
        "friction_work": rec.work,
        "first_slips": [[a, b] for a, b in rec.phases[:10]],
    }
