"""One run from a configuration: build the loop, integrate it, record and measure it.

The library entry of ``bhq sim``::

    from bhq.engine import SimConfig, run_sim
    res = run_sim(SimConfig(path="circle", controller="pd", model="paper", t_end=30.0,
                            plant={"m": 2.4}, disturbance="sin:5:1"))
    res.status, res.metrics["final_abs_e_p"], res.q[-1]

Integrators: what the loop's law asks for (``loop.scheme``, :mod:`bhq.engine.model.schemes`):
the adaptive solver of :mod:`bhq.engine.integrate.adaptive` for every smooth or stiff loop
(DOP853; LSODA for a stiff one; Radau for a set-valued law smoothed by a boundary layer),
and for a set-valued law with its exact sgn the set-valued implicit Euler of
:mod:`bhq.engine.integrate.setvalued` on a batch of one — the same code as ``bhq sweep``'s.
The backend (NumPy, numba, or the compiled drivers interpreted) is chosen once, here, and
passed down.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from bhq.engine.config import (
    SimConfig,
    check_run_method,
    floor_parameters,
    gain_vector,
    validate,
    with_model_defaults,
)
from bhq.engine.integrate.adaptive import AdaptiveSettings, Integration, integrate_adaptive
from bhq.engine.model.disturbance import parse_disturbance
from bhq.engine.model.load import Model, load_model
from bhq.engine.model.loop import OPEN_LOOP, Loop, check_controller
from bhq.engine.model.schemes import SET_VALUED, set_valued_laws
from bhq.engine.run.contact import contact_records, lift_off, plant_acceleration
from bhq.engine.run.metrics import compute_metrics, not_converged, run_metrics
from bhq.engine.run.result import SimResult
from bhq.engine.run.slipping import check_friction, integrate_on_friction, slip_records
from bhq.engine.tasks.paths import PathFunction
from bhq.engine.tasks.task import PathTask, Task, kind_of, make_task, tasks_key
from bhq.errors import BhqError

__all__ = ["Built", "build", "run_sim", "controller_of", "last_deadline"]

#: The ``time.monotonic()`` deadline of the last :func:`run_sim` of this process (None: no
#: bound), so that what a command does after the run (its animation) stays inside it.
_DEADLINE: float | None = None


def last_deadline() -> float | None:
    """The wall-clock deadline of the last run of this process.

    Returns
    -------
    float or None
        A ``time.monotonic()`` value, or None if the run had none (or no run was made).
    """
    return _DEADLINE


@dataclass
class Built:
    """Everything a run is made of (``method``: the run's integrator, for ``bhq sim``)."""

    cfg: SimConfig
    model: Model
    path: PathFunction | None
    loop: Loop
    y0: np.ndarray
    pc: np.ndarray
    pp: np.ndarray
    task: Task | None = None
    method: str | None = None


def controller_of(cfg: SimConfig, model: Model) -> str:
    """The run's controller: ``cfg.controller``, or else the model's default if it has a
    closed loop for the run's task (generated ``TASKS``), or else the first that has one
    (bhq1's default, the pendulum controller, follows paths only).

    Parameters
    ----------
    cfg : SimConfig
        The configuration.
    model : Model
        The loaded model.

    Returns
    -------
    str
        A controller name (or :data:`~bhq.engine.model.loop.OPEN_LOOP`).
    """
    if cfg.controller:
        return cfg.controller
    kind = tasks_key(kind_of(cfg))
    tasks = getattr(model.module, "TASKS", None)
    if tasks is None or kind in tasks.get(model.default_controller, ()):
        return model.default_controller
    return next(
        (c for c in model.controllers if kind in tasks.get(c, ())), model.default_controller
    )


def _vector(cfg: SimConfig, key: str, n: int, names: tuple[str, ...]) -> np.ndarray | None:
    val = getattr(cfg, key)
    if val is None:
        return None
    if len(val) != n:
        raise BhqError(f"{key} must have {n} values ({', '.join(names)}), got {len(val)}")
    return np.asarray(val, dtype=float)


def _start_checks(cfg: SimConfig, model: Model, path: PathFunction, q0: np.ndarray) -> None:
    """The path is defined at the start and the start is not on the law's singular set."""
    with np.errstate(all="ignore"):
        fv0 = np.asarray(path(q0[:2]), dtype=float)
    if not np.all(np.isfinite(fv0)):
        raise BhqError(
            f"the path f = {path.formula} is not defined (or not finite) at the start "
            f"(x, y) = ({q0[0]:g}, {q0[1]:g})"
        )
    grad = math.hypot(float(fv0[1]), float(fv0[2]))
    if not (grad > 0 and math.isfinite(grad)):
        raise BhqError(
            f"the path f = {path.formula} has no direction at the start (grad f = 0 at "
            f"({q0[0]:g}, {q0[1]:g})): the law is undefined there; start elsewhere"
        )
    with np.errstate(all="ignore"):
        den0 = float(model.module.denominator(q0, fv0))
    if not abs(den0) >= cfg.eps_sing:
        raise BhqError(
            f"the start q0 = {q0.tolist()} is on the singular set of the law: "
            f"|f_x cos(psi) + f_y sin(psi)| / |grad f| = {abs(den0):.3g} < eps_sing = "
            f"{cfg.eps_sing:g}; change psi or (x, y) in q0"
        )


def _inputs(cfg: SimConfig, model: Model, controller: str) -> Any:
    """The open loop's inputs as functions of t (None for a closed loop)."""
    if controller == OPEN_LOOP:
        if cfg.inputs is None:
            raise BhqError(
                f"--controller {OPEN_LOOP} needs --inputs: {model.n_u} formulas in t, one per "
                f"input ({', '.join(model.input_names)})"
            )
        from bhq.engine.ondemand import time_functions

        return time_functions(cfg.inputs, model.n_u)
    if cfg.inputs is not None:
        raise BhqError(f"--inputs is for --controller {OPEN_LOOP}, not {controller}")
    return None


def build(
    cfg: SimConfig, *, model: Model | None = None, quiet: bool = False, command: str = "sim"
) -> Built:
    """Assemble model, path, loop and initial state of a run (validates ``cfg``); the run's
    configuration (``Built.cfg``) is ``cfg`` with the model's run defaults
    (:func:`bhq.engine.config.with_model_defaults`).

    Parameters
    ----------
    cfg : SimConfig
        The run.
    model : Model, optional
        An already loaded model (else ``cfg.model`` is loaded).
    quiet : bool
        No notice when a model file is generated on first use.
    command : str
        ``sim``: also the integrator, checked against the loop's scheme (``Built.method``).

    Returns
    -------
    Built
        The run's parts.

    Raises
    ------
    BhqError
        Invalid configuration, unknown model, path or parameter, a controller the model
        does not carry, vectors of the wrong length for the model, a rejected formula, a
        start on the singular set of the law (or off the formula's domain), or a method
        that cannot integrate the loop.
    """
    validate(cfg, command)
    model = model or load_model(cfg.model, quiet=quiet, time_limit=cfg.derive_time_limit)
    cfg = validate(with_model_defaults(cfg, model), command)
    controller = controller_of(cfg, model)
    check_controller(model, controller)  # before its gains are looked up
    floor = floor_parameters(cfg)  # --param/--plant slope=... (rad) override --slope
    pc = model.parameter_vector({**floor, **cfg.param})
    pp = model.parameter_vector({**floor, **cfg.param, **cfg.plant}, what="plant")
    task = make_task(cfg, model, pc)
    path = task.path if isinstance(task, PathTask) else None
    q0 = _vector(cfg, "q0", model.n_q, model.q_names)
    q0 = np.asarray(model.default_q0(), dtype=float) if q0 is None else q0
    v0 = _vector(cfg, "v0", model.n_v, model.v_names)
    tau0 = _vector(cfg, "tau0", model.n_u, model.input_names)
    P0 = _vector(cfg, "P0", len(model.module.P_NAMES), tuple(model.module.P_NAMES))
    inputs = _inputs(cfg, model, controller)
    if controller != OPEN_LOOP and path is not None:
        _start_checks(cfg, model, path, q0)
    g = gain_vector(cfg, model.gains(controller)) if controller != OPEN_LOOP else []
    dist = parse_disturbance(cfg.disturbance)
    dist.channels(model.n_u)  # checks the number of values against the model's inputs
    loop = Loop(model, controller, path, g, pc, pp, dist, inputs, task)
    method = None
    if command == "sim":
        able = set_valued_laws(getattr(model.module, "SCHEMES", {}))
        method = check_run_method(cfg, loop.scheme, controller, able)
    y0 = loop.initial_state(q0, v0, tau0 if cfg.torque == "filter" else None, P0)
    return Built(cfg, model, path, loop, y0, pc, pp, task, method)


# == The integration ======================================================================


def _integrate_setvalued(b: Built, progress, deadline, backend: str = "numpy"
                         ) -> tuple[Integration, dict]:  # fmt: skip
    """A set-valued law with its exact sgn: the batch scheme on one robot, resampled to the
    output grid (its steps: the scheme's settings, ``smc_h`` and ``smc_h_reach``)."""
    from bhq.engine.integrate.robots import Bounds, Robots
    from bhq.engine.integrate.setvalued import integrate_smc
    from bhq.engine.integrate.stop import STATUS_NAMES

    cfg = b.cfg
    step = b.loop.scheme["settings"]
    robots = Robots(b.pp[None, :], b.y0[None, :], np.zeros(1))
    bounds = Bounds(cfg.accel_max, cfg.v_max, cfg.tau_max)
    wall0 = time.perf_counter()
    res = integrate_smc(b.loop, robots, cfg.t_end, getattr(cfg, step["step"]),
                        getattr(cfg, step["step_reach"]), bounds, progress, True, deadline,
                        backend=backend)  # fmt: skip
    wall = time.perf_counter() - wall0
    status = STATUS_NAMES[int(res.status[0])]
    if status == "ok" and "interrupted" in res.info:
        status = "interrupted"
    t_stop = float(res.t_stop[0]) if status != "ok" else cfg.t_end
    t, Y, tau = _resampled(res.record, t_stop, status, cfg.dt_out, b.model.n_u)
    integ = Integration(t, Y, status, _setvalued_message(res, status, t_stop, cfg.t_end),
                        t_stop, [], res.n_rhs, res.n_steps, wall, SET_VALUED)  # fmt: skip
    integ.tau = tau
    integ.state = res.state
    return integ, res.info


def _resampled(rec: dict, t_stop: float, status: str, dt_out: float, n_u: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The set-valued scheme's record on the output grid: the state interpolated, the
    applied torque held over each step (a zero-order hold)."""
    t_rec, Y_rec = rec["t"], rec["Y"]
    n_out = int(math.floor(t_stop / dt_out + 1e-9))
    t = np.arange(n_out + 1) * dt_out
    if t[-1] < t_rec[-1] and status != "ok":
        t = np.append(t, t_rec[-1])
    t = t[t <= t_rec[-1] * (1 + 1e-12)]
    Y = np.column_stack([np.interp(t, t_rec, Y_rec[:, j]) for j in range(Y_rec.shape[1])])
    tau_rec = rec["tau"]
    k = np.clip(np.searchsorted(t_rec, t, side="right") - 1, 0, max(len(tau_rec) - 1, 0))
    tau = tau_rec[k] if len(tau_rec) else np.full((t.size, n_u), np.nan)
    return t, Y, tau


def _setvalued_message(res: Any, status: str, t_stop: float, t_end: float) -> str:
    from bhq.engine.integrate.stop import REASONS

    if status == "diverged":
        why = REASONS[int(res.reason[0])]
        return f"diverged in the step from t = {t_stop:.6g} s: {why}"
    if status == "interrupted":
        return f"stopped at t = {t_stop:.6g} s: the run's wall-clock limit was reached"
    return f"reached t_end = {t_end:g} s"


def _backend(b: Built, deadline: float | None) -> str:
    """The run's backend, chosen once and passed down
    (:func:`bhq.engine.integrate.compiled.backend.choose_backend`): the set-valued scheme and
    DOP853 may run compiled (numba) or, for a short set-valued run, interpreted
    (``python``) where it ends well within the run's deadline (the interpreted kernel
    cannot look at the clock); everything else on NumPy.  A single run's progress bar does
    not change it (the adaptive driver draws it step by step, compiled DOP853 too; the
    set-valued kernels run whole, without one)."""
    from bhq.engine.integrate.compiled.backend import choose_backend

    cfg = b.cfg
    settings = b.loop.scheme.get("settings")  # a set-valued law's: its macro step's name
    steps = cfg.t_end / getattr(cfg, settings["step"]) if settings else 0.0
    return choose_backend(b.loop, cfg.backend, sweep=False, method=b.method, t_end=cfg.t_end,
                          min_t=cfg.backend_min_t, progress=False, record=True,
                          deadline=deadline, steps=steps)  # fmt: skip


def _integrate(b: Built, backend: str, progress: bool | None, deadline: float | None
               ) -> tuple[Integration, dict, str]:  # fmt: skip
    """Integrate the built run with its method on ``backend``: the integration, the
    set-valued scheme's info (empty for the adaptive solver) and the backend that ran."""
    from bhq.engine.run.progress import Progress

    method = b.method
    if method not in (SET_VALUED, "DOP853", "Radau"):  # bhq's own: no SciPy
        import scipy.integrate  # noqa: F401  (a one-time import is not the run's time)
    # The compiled (or interpreted) set-valued driver runs the whole integration at once
    # (no progress to show); the compiled DOP853 is driven step by step from here.
    whole = backend in ("numba", "python") and method == SET_VALUED
    bar = Progress(b.cfg.t_end, enabled=False if whole else progress)
    info: dict[str, Any] = {}
    try:
        if method == SET_VALUED:
            integ, info = _integrate_setvalued(
                b, bar.update if bar.enabled else None, deadline, backend
            )
            backend = info.get("backend", "numpy")
        else:
            st = AdaptiveSettings.of(b.cfg, method, backend=backend)
            integ = integrate_adaptive(
                b.loop, b.y0, st, bar.update if bar.enabled else None, deadline
            )
    except ValueError as exc:
        raise BhqError(str(exc)) from None
    finally:
        bar.close()
    return integ, info, backend


# == The records ==========================================================================


def _lock_message(model: Model, t_stop: float, beta: float, accel_max: float) -> str:
    return (
        f"gimbal lock at t = {t_stop:.6g} s, beta = {beta:.6g} rad ({math.degrees(beta):.2f} deg): "
        f"the uncancelled acceleration |Mbar^-1 r| exceeds {accel_max:g} rad/s^2 where Mbar is "
        f"singular ({model.module.SINGULAR_SET}); the data end there"
    )


def _end_message(b: Built, integ: Integration, beta_stop: float, limit: float | None) -> str:
    """The run's one-line message: the integrator's, or a gimbal lock or the deadline."""
    cfg = b.cfg
    if integ.status == "gimbal_lock":
        return _lock_message(b.model, integ.t_stop, beta_stop, cfg.accel_max)
    if integ.status == "interrupted":
        return (
            f"stopped at t = {integ.t_stop:.6g} s of t_end = {cfg.t_end:g} s: the wall-clock "
            + (
                f"limit time_limit = {limit:g} s was reached (raise it with --time-limit SECONDS)"
                if limit is not None
                else "deadline was reached"
            )
            + "; the data end there"
        )
    return integ.message


def _result(b: Built, integ: Integration, limit: float | None) -> SimResult:
    """The run's records on the output grid (before its metrics)."""
    cfg, m, loop = b.cfg, b.model, b.loop
    state = integ.state
    if loop.controller == OPEN_LOOP or state is None:
        rec = loop.evaluate(integ.t, integ.Y)
        extra_task: dict[str, np.ndarray] = {}
    else:
        inp = state.inputs_along(integ.t, integ.Y)
        rec = loop.evaluate(integ.t, integ.Y, inp=inp)
        extra_task = state.extra(integ.t, integ.Y, inp)
    q = integ.Y[:, : m.n_q]
    tau = integ.tau if integ.tau is not None else rec.get("tau")
    if tau is None or loop.kinematic:
        tau = np.full((integ.t.size, m.n_u), np.nan)
    xc = integ.Y[:, m.n_q + m.n_v :] if loop.dynamic else np.zeros((integ.t.size, 0))
    beta_stop = float(q[-1, 2])
    v = loop.velocities(integ.Y, rec["vc"])
    # the plant's own v̇ (the loop's derivative; for a set-valued law, of the torque the
    # implicit step applied); a loop without dynamics has none
    dv = rec["dy"][:, m.n_q : m.n_q + m.n_v] if loop.dynamic else None
    if loop.switching and integ.tau is not None:
        d = loop.disturbance.channels(m.n_u)
        u = tau - np.array([d(float(ti)) for ti in integ.t]).reshape(tau.shape)
        dv = plant_acceleration(m.module, q, v, u, b.pp)
    extra = contact_records(m.module, q, v, dv, b.pp)
    if "s" in rec:
        extra["s"] = rec["s"]
    extra.update(extra_task)
    return SimResult(
        t=integ.t, q=q, v=v, xc=xc, tau=tau, vc=rec["vc"],
        e_p=rec["e_p"], den=rec["den"], status=integ.status,
        message=_end_message(b, integ, beta_stop, limit),
        t_stop=integ.t_stop, beta_stop=beta_stop, singular_times=integ.singular_times,
        nfev=integ.nfev, n_steps=integ.n_steps, wall_time=integ.wall_time,
        names={"q": m.q_names, "v": m.v_names, "inputs": m.input_names,
               "states": loop.state_names, "vc": m.law_names},
        dynamic=loop.dynamic,
        settings={"method": integ.method, "rtol": cfg.rtol, "atol": cfg.atol, "max_step": cfg.max_step},
        extra=extra, path=b.path, config=cfg, task=loop.task, state=state,
    )  # fmt: skip


def _integrate_on_friction(b: Built, friction: Any, progress: bool | None,
                           deadline: float | None) -> tuple[Integration, Any]:  # fmt: skip
    """The run on a floor of finite friction (:mod:`bhq.engine.run.slipping`)."""
    from bhq.engine.run.progress import Progress

    bar = Progress(b.cfg.t_end, enabled=progress)
    st = AdaptiveSettings.of(b.cfg, b.method, backend="numpy")
    try:
        return integrate_on_friction(b.loop, b.y0, st, friction,
                                     bar.update if bar.enabled else None, deadline)  # fmt: skip
    except ValueError as exc:
        raise BhqError(str(exc)) from None
    finally:
        bar.close()


def _cut_at_lift_off(res: SimResult) -> None:
    """End the run where the floor would have to pull (N ≤ 0): status ``lift_off``, the
    data up to there kept (:func:`bhq.engine.run.contact.lift_off`)."""
    hit = lift_off(res.t, res.extra["N"])
    if hit is None:
        return
    n, t_lift = hit
    for name in ("t", "q", "v", "xc", "tau", "vc", "e_p", "den"):
        setattr(res, name, getattr(res, name)[:n])
    res.extra = {k: np.asarray(a)[:n] for k, a in res.extra.items()}
    res.status, res.t_stop, res.beta_stop = "lift_off", t_lift, float(res.q[-1, 2])
    res.message = (
        f"lift-off at t = {t_lift:.6g} s: the normal force the rolling motion needs falls to "
        f"N = 0 (the floor cannot pull the shell down); the data end at t = {res.t[-1]:.6g} s"
    )


def run_sim(cfg: SimConfig, *, progress: bool | None = False, deadline: float | None = None,
            model: Model | None = None) -> SimResult:  # fmt: skip
    """Run one simulation; return the :class:`bhq.engine.run.result.SimResult` with its metrics.

    Parameters
    ----------
    cfg : SimConfig
        The run (validated here).
    progress : bool or None
        ``None``: a progress bar on stderr if it is a terminal (:mod:`bhq.engine.run.progress`).
    deadline : float or None
        A ``time.monotonic()`` value at which the integration stops (status
        ``"interrupted"``, the data kept); default: ``cfg.time_limit`` seconds from now.
    model : Model, optional
        An already loaded model (else ``cfg.model`` is loaded).

    Returns
    -------
    SimResult
        The run's records, status and ``metrics``.

    Raises
    ------
    BhqError
        Bad input (see :func:`build`).
    """
    # The run's wall-clock bound counts from here: set-up (formulas compiled, the loop
    # built) is inside it, not only the integration.
    limit = getattr(cfg, "time_limit", None) if deadline is None else None
    if limit is not None:
        deadline = time.monotonic() + float(limit)
    global _DEADLINE
    _DEADLINE = deadline
    b = build(cfg, model=model)
    friction = check_friction(b.cfg, b.loop, b.method)
    if friction is None:
        integ, info, backend = _integrate(b, _backend(b, deadline), progress, deadline)
    else:
        integ, slips = _integrate_on_friction(b, friction, progress, deadline)
        info, backend = {}, "numpy"
    res = _result(b, integ, limit)
    slip = {} if friction is None else slip_records(res.extra, slips, b.model.module, res.q,
                                                    res.v, b.pp)  # fmt: skip
    _cut_at_lift_off(res)
    res.metrics = compute_metrics(res, b.model, b.pp)
    if res.status == "ok" and b.loop.controller != OPEN_LOOP and not res.metrics["converged"]:
        res.status = res.metrics["status"] = "not_converged"
        res.message = res.metrics["message"] = not_converged(res, b.cfg)
    res.metrics.update(run_metrics(b.cfg, b, res, info))
    if friction is not None:
        res.metrics.update({"friction": friction.mu_s, "friction_kinetic": friction.mu_k,
                            "slip_step": friction.step, **slip})  # fmt: skip
    res.metrics["backend"] = backend  # which arithmetic ran: numpy, numba or python
    return res
