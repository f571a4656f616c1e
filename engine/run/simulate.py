"""One run from a configuration: build the loop, integrate it, record and measure it.

The library entry of ``bhq sim``::

    from bhq.engine import SimConfig
    from bhq.engine import run_sim
    res = run_sim(SimConfig(path="circle", controller="pd", model="paper", t_end=30.0,
                            plant={"m": 2.4}, disturbance="sin:5:1"))
    res.status, res.metrics["final_abs_e_p"], res.q[-1]

Integrators: the adaptive SciPy solver of :mod:`bhq.engine.integrate.adaptive` for every smooth
loop (DOP853; Radau for the SMC's boundary layer), and for the SMC with the exact sgn the
set-valued implicit Euler of :mod:`bhq.engine.integrate.setvalued` on a batch of one — the same
code as ``bhq sweep``'s.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from bhq.engine.config import gain_vector, resolve_method, validate
from bhq.engine.integrate.adaptive import AdaptiveSettings, Integration, integrate_adaptive
from bhq.engine.model.disturbance import parse_disturbance
from bhq.engine.model.load import Model, load_model
from bhq.engine.model.loop import OPEN_LOOP, Loop, check_controller
from bhq.engine.run.metrics import compute_metrics
from bhq.engine.run.result import SimResult
from bhq.engine.tasks.paths import PathFunction
from bhq.engine.tasks.task import PathTask, Task, kind_of, make_task, tasks_key
from bhq.errors import BhqError

__all__ = ["Built", "build", "run_sim", "controller_of", "last_deadline"]

#: The ``time.monotonic()`` deadline of the last :func:`run_sim` of this process (None: no
#: bound), so that what a command does after the run (its animation) stays inside it.
_DEADLINE: float | None = None


def last_deadline() -> float | None:
    """The wall-clock deadline of the last run of this process (``time.monotonic()``), or
    None if it had none (or no run was made)."""
    return _DEADLINE


@dataclass
class Built:
    """Everything a run is made of."""

    cfg: Any
    model: Model
    path: PathFunction | None
    loop: Loop
    y0: np.ndarray
    pc: np.ndarray
    pp: np.ndarray
    task: Task | None = None


def controller_of(cfg: Any, model: Model) -> str:
    """The run's controller: ``cfg.controller``, or else the model's default if it has a
    closed loop for the run's task (generated ``TASKS``), or else the first that has one
    (bhq1's default, the pendulum controller, follows paths only)."""
    if cfg.controller:
        return cfg.controller
    kind = tasks_key(kind_of(cfg))
    tasks = getattr(model.module, "TASKS", None)
    if tasks is None or kind in tasks.get(model.default_controller, ()):
        return model.default_controller
    return next(
        (c for c in model.controllers if kind in tasks.get(c, ())), model.default_controller
    )


def _vector(cfg: Any, key: str, n: int, names: tuple[str, ...]) -> np.ndarray | None:
    val = getattr(cfg, key)
    if val is None:
        return None
    if len(val) != n:
        raise BhqError(f"{key} must have {n} values ({', '.join(names)}), got {len(val)}")
    return np.asarray(val, dtype=float)


def _start_checks(cfg: Any, model: Model, path: PathFunction, q0: np.ndarray) -> None:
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


def build(
    cfg: Any, *, model: Model | None = None, quiet: bool = False, command: str = "sim"
) -> Built:
    """Assemble model, path, loop and initial state of a run (validates ``cfg``).

    Raises
    ------
    BhqError
        Invalid configuration, unknown model, path or parameter, a controller the model
        does not carry, vectors of the wrong length for the model, a rejected formula, or
        a start on the singular set of the law (or off the formula's domain).
    """
    validate(cfg, command)
    model = model or load_model(cfg.model, quiet=quiet, time_limit=cfg.derive_time_limit)
    controller = controller_of(cfg, model)
    check_controller(model, controller)  # before its gains are looked up
    pc = model.parameter_vector(cfg.param)
    pp = model.parameter_vector({**cfg.param, **cfg.plant}, what="plant")
    task = make_task(cfg, model, pc)
    path = task.path if isinstance(task, PathTask) else None
    q0 = _vector(cfg, "q0", model.n_q, model.q_names)
    q0 = np.asarray(model.default_q0(), dtype=float) if q0 is None else q0
    v0 = _vector(cfg, "v0", model.n_v, model.v_names)
    tau0 = _vector(cfg, "tau0", model.n_u, model.input_names)
    P0 = _vector(cfg, "P0", len(model.module.P_NAMES), tuple(model.module.P_NAMES))
    inputs = None
    if controller == OPEN_LOOP:
        if cfg.inputs is None:
            raise BhqError(
                f"--controller {OPEN_LOOP} needs --inputs: {model.n_u} formulas in t, one per "
                f"input ({', '.join(model.input_names)})"
            )
        from bhq.engine.ondemand import time_functions

        inputs = time_functions(cfg.inputs, model.n_u)
    elif cfg.inputs is not None:
        raise BhqError(f"--inputs is for --controller {OPEN_LOOP}, not {controller}")
    if controller != OPEN_LOOP and path is not None:
        _start_checks(cfg, model, path, q0)
    g = gain_vector(cfg, model.gains(controller)) if controller != OPEN_LOOP else []
    dist = parse_disturbance(cfg.disturbance)
    dist.channels(model.n_u)  # checks the number of values against the model's inputs
    loop = Loop(model, controller, path, g, pc, pp, dist, inputs, task)
    y0 = loop.initial_state(q0, v0, tau0 if cfg.torque == "filter" else None, P0)
    return Built(cfg, model, path, loop, y0, pc, pp, task)


def _integrate_setvalued(b: Built, progress, deadline, backend: str = "numpy"
                         ) -> tuple[Integration, np.ndarray]:  # fmt: skip
    """The SMC with the exact sgn: the batch scheme on one robot, resampled to the grid."""
    from bhq.engine.integrate.robots import Bounds, Robots
    from bhq.engine.integrate.setvalued import integrate_smc
    from bhq.engine.integrate.stop import STATUS_NAMES

    cfg = b.cfg
    robots = Robots(b.pp[None, :], b.y0[None, :], np.zeros(1))
    bounds = Bounds(cfg.accel_max, cfg.v_max, cfg.tau_max)
    wall0 = time.perf_counter()
    res = integrate_smc(
        b.loop,
        robots,
        cfg.t_end,
        cfg.smc_h,
        cfg.smc_h_reach,
        bounds,
        progress,
        True,
        deadline,
        backend=backend,
    )
    wall = time.perf_counter() - wall0
    rec = res.record
    t_rec, Y_rec = rec["t"], rec["Y"]
    status = STATUS_NAMES[int(res.status[0])]
    if status == "ok" and "interrupted" in res.info:
        status = "interrupted"
    t_stop = float(res.t_stop[0]) if status != "ok" else cfg.t_end
    n_out = int(math.floor(t_stop / cfg.dt_out + 1e-9))
    t = np.arange(n_out + 1) * cfg.dt_out
    if t[-1] < t_rec[-1] and status != "ok":
        t = np.append(t, t_rec[-1])
    t = t[t <= t_rec[-1] * (1 + 1e-12)]
    Y = np.column_stack([np.interp(t, t_rec, Y_rec[:, j]) for j in range(Y_rec.shape[1])])
    # The applied torque is held over each step (a zero-order hold).
    tau_rec = rec["tau"]
    k = np.clip(np.searchsorted(t_rec, t, side="right") - 1, 0, max(len(tau_rec) - 1, 0))
    tau = tau_rec[k] if len(tau_rec) else np.full((t.size, b.model.n_u), np.nan)
    from bhq.engine.integrate.stop import REASONS

    message = f"reached t_end = {cfg.t_end:g} s"
    if status == "diverged":
        why = REASONS[int(res.reason[0])]
        message = f"diverged in the step from t = {t_stop:.6g} s: {why}"
    elif status == "interrupted":
        message = f"stopped at t = {t_stop:.6g} s: the run's wall-clock limit was reached"
    integ = Integration(
        t, Y, status, message, t_stop, [], res.n_rhs, res.n_steps, wall, "set-valued"
    )
    integ.tau = tau
    integ.state = res.state
    return integ, res.info


def _lock_message(model: Model, t_stop: float, beta: float, accel_max: float) -> str:
    return (
        f"gimbal lock at t = {t_stop:.6g} s, beta = {beta:.6g} rad ({math.degrees(beta):.2f} deg): "
        f"the uncancelled acceleration |Mbar^-1 r| exceeds {accel_max:g} rad/s^2 where Mbar is "
        f"singular ({model.module.SINGULAR_SET}); the data end there"
    )


def run_sim(cfg: Any, *, progress: bool | None = False, deadline: float | None = None,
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

    Raises
    ------
    BhqError
        Bad input (see :func:`build`).
    """
    from bhq.engine.run.progress import Progress

    # The run's wall-clock bound counts from here: set-up (formulas compiled, the loop
    # built) is inside it, not only the integration.
    limit = getattr(cfg, "time_limit", None) if deadline is None else None
    if limit is not None:
        deadline = time.monotonic() + float(limit)
    global _DEADLINE
    _DEADLINE = deadline
    b = build(cfg, model=model)
    m, loop = b.model, b.loop
    method = resolve_method(replace(cfg, controller=loop.controller)) if loop.controller != OPEN_LOOP else (
        cfg.method if cfg.method not in ("auto", "set-valued") else "DOP853"
    )  # fmt: skip
    if method not in ("set-valued", "DOP853", "Radau"):  # bhq's own: no SciPy
        import scipy.integrate  # noqa: F401  (a one-time import is not the run's time)
    from bhq.engine.integrate.compiled import resolve_sim

    backend = resolve_sim(cfg, method, loop)
    if backend == "python":
        from bhq.engine.integrate.setvalued import interpreted_fits

        if not interpreted_fits(deadline, cfg.t_end / cfg.smc_h):
            backend = "numpy"  # too long to run without looking at the clock
    # The compiled (or interpreted) set-valued driver runs the whole integration at once
    # (no progress to show); the compiled DOP853 is driven step by step from here.
    whole = backend in ("numba", "python") and method == "set-valued"
    bar = Progress(cfg.t_end, enabled=False if whole else progress)
    info: dict[str, Any] = {}
    try:
        if method == "set-valued":
            integ, info = _integrate_setvalued(
                b, bar.update if bar.enabled else None, deadline, backend
            )
            backend = info.get("backend", "numpy")
        else:
            st = AdaptiveSettings.of(cfg, method, backend=backend)
            integ = integrate_adaptive(
                loop, b.y0, st, bar.update if bar.enabled else None, deadline
            )
    except ValueError as exc:
        raise BhqError(str(exc)) from None
    finally:
        bar.close()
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
    message = integ.message
    if integ.status == "gimbal_lock":
        message = _lock_message(m, integ.t_stop, beta_stop, cfg.accel_max)
    elif integ.status == "interrupted":
        message = (
            f"stopped at t = {integ.t_stop:.6g} s of t_end = {cfg.t_end:g} s: the wall-clock "
            + (
                f"limit time_limit = {limit:g} s was reached (raise it with --time-limit SECONDS)"
                if limit is not None
                else "deadline was reached"
            )
            + "; the data end there"
        )
    extra = {"s": rec["s"]} if "s" in rec else {}
    extra.update(extra_task)
    res = SimResult(
        t=integ.t, q=q, v=loop.velocities(integ.Y, rec["vc"]), xc=xc, tau=tau, vc=rec["vc"],
        e_p=rec["e_p"], den=rec["den"], status=integ.status, message=message,
        t_stop=integ.t_stop, beta_stop=beta_stop, singular_times=integ.singular_times,
        nfev=integ.nfev, n_steps=integ.n_steps, wall_time=integ.wall_time,
        names={"q": m.q_names, "v": m.v_names, "inputs": m.input_names,
               "states": loop.state_names, "vc": m.law_names},
        dynamic=loop.dynamic,
        settings={"method": integ.method, "rtol": cfg.rtol, "atol": cfg.atol, "max_step": cfg.max_step},
        extra=extra, path=b.path, config=cfg, task=loop.task, state=state,
    )  # fmt: skip
    res.metrics = compute_metrics(res, m, b.pp)
    if res.status == "ok" and loop.controller != OPEN_LOOP and not res.metrics["converged"]:
        res.status = res.metrics["status"] = "not_converged"
        res.message = res.metrics["message"] = _not_converged(res, cfg)
    res.metrics.update(_run_metrics(cfg, b, loop, res, info))
    res.metrics["backend"] = backend  # which arithmetic ran: numpy, numba or python
    return res


def _not_converged(res: SimResult, cfg: Any) -> str:
    """The one-line message of a run that ended without converging (by task)."""
    kind = res.task.kind if res.task is not None else "path"
    mt = res.metrics
    if kind == "trajectory":
        return (
            f"did not converge: the position error went from {abs(res.e_p[0]):.3g} m to "
            f"{abs(res.e_p[-1]):.3g} m in {cfg.t_end:g} s (converged: at most 1 mm, or 1 % "
            "of its start, at the end)"
        )
    if kind == "goal":
        plans = mt.get("plans") or []
        need = max((p["t_check"] for p in plans), default=0.0)
        att = mt.get("final_attitude_error_deg")
        att_txt = f", attitude error {att:.3g} deg" if att is not None else ""
        hint = f"; the plan needs t_end >= {need:.4g} s" if need > cfg.t_end else ""
        return (
            f"did not reach the goal: position error {mt['final_position_error']:.3g} m"
            f"{att_txt} at t = {cfg.t_end:g} s (tolerances {mt['tolerance_position']:g} m"
            + (f", {mt['tolerance_attitude_deg']:g} deg" if att is not None else "")
            + f"){hint}"
        )
    segs = mt.get("segments")
    if segs:
        k = mt["segment_final"]
        s = segs[k]
        return (
            f"did not converge on segment {k + 1} of {len(segs)} ({s['formula']}): |e_p| went "
            f"from {abs(s['e_p_enter'] or 0):.3g} on entry to {abs(res.e_p[-1]):.3g} by "
            f"t = {cfg.t_end:g} s (converged: |e_p| <= 1 % of its entry value, or within 1 mm)"
        )
    return (
        f"did not converge: |e_p| went from {abs(res.e_p[0]):.3g} to {abs(res.e_p[-1]):.3g} "
        f"in {cfg.t_end:g} s (converged: |e_p| <= 1 % of its start, or within 1 mm of the path)"
    )


def _run_metrics(cfg: Any, b: Built, loop: Loop, res: SimResult, info: dict) -> dict[str, Any]:
    m = b.model
    task = loop.task
    out: dict[str, Any] = {
        "task": task.kind,
        "path": task.name,
        "formula": task.formula,
        "controller": loop.controller,
        "model": m.name,
        "model_spec": cfg.model,
        "model_origin": m.origin,
        "torque": cfg.torque if loop.controller == "pd" else None,
        "disturbance": cfg.disturbance,
        "controller_parameters": dict(zip(m.parameter_names, b.pc.tolist(), strict=True)),
        "plant_parameters": dict(zip(m.parameter_names, b.pp.tolist(), strict=True)),
        "inputs": cfg.inputs,
    }
    if loop.controller != OPEN_LOOP and "tau_sat" in m.gains(loop.controller):
        from bhq.engine.run.metrics import saturation_metrics

        out.update(saturation_metrics(res.tau, cfg.torque_limit, m.input_names))
    if task.kind == "trajectory":
        out["trajectory"] = task.name
    elif task.kind == "goal":
        out["goal_spec"] = task.goal.text
    if loop.controller == "smc":
        P_true = m.P(b.pp)
        out.update(
            {
                "boundary_layer": cfg.boundary_layer,
                "P_names": list(m.module.P_NAMES),
                "P_true_plant": P_true.tolist(),
                "P_hat_final": res.xc[-1, 2:].tolist(),
                "max_abs_P_hat": float(np.max(np.abs(res.xc[:, 2:]))),
            }
        )
        if info:
            out["integrator_h"] = cfg.smc_h
            out["integrator_h_reach"] = cfg.smc_h_reach
    return out
