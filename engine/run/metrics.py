"""The metrics of a run (``metrics.json``) and its convergence verdict."""

from __future__ import annotations

from typing import Any

import numpy as np

from bhq.engine.config import SimConfig, gain_value, smoothing_setting
from bhq.engine.model.loop import OPEN_LOOP
from bhq.engine.run.contact import contact_metrics
from bhq.engine.run.result import SimResult
from bhq.engine.tasks.task import CONVERGENCE_DISTANCE, CONVERGENCE_FRACTION

__all__ = [
    "compute_metrics",
    "converged",
    "saturation_metrics",
    "band_times",
    "not_converged",
    "run_metrics",
]


def _total_variation(tau: np.ndarray) -> float | None:
    """Σ_k ‖τ_{k+1} − τ_k‖₁ over the output samples (N m): a chattering measure.

    Taken on the output grid, so it measures the torque the sampled record shows; for a
    chattering sgn it grows as the sampling gets finer.
    """
    ok = np.isfinite(tau).all(axis=1)
    if ok.sum() < 2:
        return None
    return float(np.sum(np.abs(np.diff(tau[ok], axis=0))))


def _entry(t: np.ndarray, ae: np.ndarray, tol: float, k: int) -> float:
    """When |e| enters the band between samples k − 1 (outside) and k (inside): linear in |e|
    between the two samples (sample k's time when there is no finite sample before it)."""
    if k == 0 or not np.isfinite(ae[k - 1]) or ae[k - 1] == ae[k]:
        return float(t[k])
    w = (ae[k - 1] - tol) / (ae[k - 1] - ae[k])
    return float(t[k - 1] + min(max(w, 0.0), 1.0) * (t[k] - t[k - 1]))


def band_times(
    t: np.ndarray, e: np.ndarray, fraction: float = CONVERGENCE_FRACTION
) -> tuple[float | None, float | None]:
    """When |e| first enters the band |e| < ``fraction`` · |e(0)|, and when it enters it for
    the last time (settles).

    A sample is inside when |e_k| < fraction · |e_0| (a NaN is outside).  Both times are
    interpolated between the last sample outside and the first inside, linearly in |e|.
    The settling time is the entry after which every sample is inside to the end of the
    record; with the last sample outside the run has not settled.

    Parameters
    ----------
    t : ndarray (N,)
        The sample times (increasing).
    e : ndarray (N,)
        The error at those times.
    fraction : float
        The band's half-width as a fraction of |e(0)|.

    Returns
    -------
    t_first : float or None
        The first entry (None if no sample is inside).
    t_settle : float or None
        The last entry (None if the last sample is outside).
    """
    ae = np.abs(np.asarray(e, dtype=float))
    t = np.asarray(t, dtype=float)
    tol = fraction * ae[0]
    inside = ae < tol
    if not inside.any():
        return None, None
    first = _entry(t, ae, tol, int(np.argmax(inside)))
    if not inside[-1]:
        return first, None
    outside = np.nonzero(~inside)[0]
    return first, _entry(t, ae, tol, int(outside[-1]) + 1 if outside.size else 0)


def converged(res: SimResult) -> bool:
    """|e_p(t_end)| ≤ 1 % of |e_p(0)|, or the end within 1 mm of the path (|e_p|/|∇f|).

    A run with a task state asks its task (:meth:`bhq.engine.tasks.task.TaskState.converged`):
    for a path made of pieces the last segment must be reached and the criterion holds
    from the entry into it; a trajectory within 1 mm (or 1 % of its start) at the end; a
    goal within its tolerances.

    Parameters
    ----------
    res : SimResult
        The run.

    Returns
    -------
    bool
        The run converged.
    """
    if getattr(res, "state", None) is not None:
        Y = res.q
        return bool(res.state.converged(res.t, Y, res.e_p))
    e0, e1 = abs(float(res.e_p[0])), abs(float(res.e_p[-1]))
    if not np.isfinite(e1):
        return False
    if e1 <= CONVERGENCE_FRACTION * e0:
        return True
    fv = res.path(res.q[-1, :2]) if res.path is not None else None
    if fv is None:
        return False
    grad = float(np.hypot(fv[1], fv[2]))
    return bool(grad > 0 and e1 / grad <= CONVERGENCE_DISTANCE)


def compute_metrics(res: SimResult, model: Any, p_plant: np.ndarray) -> dict[str, Any]:
    """The run's metrics (written to ``metrics.json``).

    Keys: ``final_abs_e_p``, ``rms_e_p`` (time-weighted over the run), ``t_1pct`` (first
    time |e_p| < 1 % of |e_p(0)|, None if never) and ``t_settle`` (the last entry into that
    band, after which |e_p| stays in it to the end; None if outside at the end), both
    interpolated between samples (:func:`band_times`), ``converged`` (:func:`converged`),
    ``max_abs_tau`` (None for the kinematic loop), ``max_constraint_residual``
    (max |A(q) q̇| with the generated A and q̇ = S(q) v), ``singular_events`` and
    ``singular_times``, ``torque_total_variation`` (Σ‖Δτ‖₁ over the output samples),
    ``wall_time_integration``, ``rhs_evaluations``, ``steps``, ``status``, ``message``,
    ``t_stop``, ``beta_stop``, ``distance_travelled``, and the floor's force
    (:mod:`bhq.engine.run.contact`): ``max_mu_req``, ``t_max_mu_req``, ``min_N``, ``t_min_N``.

    Parameters
    ----------
    res : SimResult
        The run.
    model : Model
        Its model (the generated constraint matrix A).
    p_plant : ndarray
        The plant's parameter vector.

    Returns
    -------
    dict
        The metrics, in ``metrics.json`` order.
    """
    t, e = res.t, res.e_p
    ae = np.abs(e)
    T = float(t[-1] - t[0])
    rms = float(np.sqrt(np.trapezoid(e * e, t) / T)) if T > 0 else float(ae[0])
    t1, t_settle = band_times(t, e)
    mod = model.module
    qd = np.einsum("nij,nj->ni", mod.S(res.q, p_plant), res.v)
    resid = np.abs(np.einsum("nij,nj->ni", mod.A(res.q, p_plant), qd))
    finite_tau = np.isfinite(res.tau).all(axis=1)
    max_tau = float(np.max(np.abs(res.tau[finite_tau]))) if finite_tau.any() else None
    out = {
        "status": res.status,
        "message": res.message,
        "t_stop": res.t_stop,
        "beta_stop": res.beta_stop,
        "e_p0": float(e[0]),
        "final_abs_e_p": float(ae[-1]),
        "rms_e_p": rms,
        "t_1pct": t1,
        "t_settle": t_settle,
        "converged": converged(res),
        "max_abs_tau": max_tau if res.dynamic else None,
        "torque_total_variation": _total_variation(res.tau) if res.dynamic else None,
        "max_constraint_residual": float(np.max(resid)) if resid.size else 0.0,
        "singular_events": len(res.singular_times),
        "singular_times": [float(x) for x in res.singular_times],
        "wall_time_integration": res.wall_time,
        "rhs_evaluations": res.nfev,
        "steps": res.n_steps,
        "distance_travelled": float(np.sum(np.hypot(*np.diff(res.q[:, :2], axis=0).T))),
        **(contact_metrics(res.t, res.extra) if "N" in res.extra else {}),
        **{f"integrator_{k}": v for k, v in res.settings.items()},
    }
    if getattr(res, "state", None) is not None:
        out.update(res.state.summary(res.t, res.q, res.e_p))
    return out


def saturation_metrics(tau: np.ndarray, limit: float, names: tuple[str, ...]) -> dict[str, Any]:
    """How much a saturating controller used its torque limit (``metrics.json``).

    ``motor_saturation``: per input, the fraction of the output samples (``dt_out`` apart) at
    which |τ| is at the limit (within 1e-9 of it, relative); ``max_abs_tau_per_input``: per
    input, max |τ| (N m); ``torque_limit``: the limit (N m).

    Parameters
    ----------
    tau : ndarray (N, n_u)
        The torques on the output grid.
    limit : float
        The saturation (N m).
    names : tuple of str
        The inputs' names.

    Returns
    -------
    dict
        The three entries.
    """
    ok = np.isfinite(tau).all(axis=1)
    t = np.abs(tau[ok])
    at = t >= limit * (1.0 - 1e-9)
    n = max(int(ok.sum()), 1)
    return {
        "torque_limit": float(limit),
        "motor_saturation": {u: float(at[:, j].sum() / n) for j, u in enumerate(names)},
        "max_abs_tau_per_input": {
            u: (float(t[:, j].max()) if t.size else None) for j, u in enumerate(names)
        },
    }


def not_converged(res: SimResult, cfg: SimConfig) -> str:
    """The one-line message of a run that ended without converging (by task).

    Parameters
    ----------
    res : SimResult
        The run, with its metrics.
    cfg : SimConfig
        Its configuration.

    Returns
    -------
    str
        What did not converge, from what to what, and the criterion.
    """
    kind = res.task.kind if res.task is not None else "path"
    mt = res.metrics
    if kind == "trajectory":
        return (
            f"did not converge: the position error went from {abs(res.e_p[0]):.3g} m to "
            f"{abs(res.e_p[-1]):.3g} m in {cfg.t_end:g} s (converged: at most 1 mm, or 1 % "
            "of its start, at the end)"
        )
    if kind == "goal":
        return _goal_not_reached(mt, cfg.t_end)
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


def _goal_not_reached(mt: dict[str, Any], t_end: float) -> str:
    plans = mt.get("plans") or []
    need = max((p["t_check"] for p in plans), default=0.0)
    att = mt.get("final_attitude_error_deg")
    att_txt = f", attitude error {att:.3g} deg" if att is not None else ""
    hint = f"; the plan needs t_end >= {need:.4g} s" if need > t_end else ""
    return (
        f"did not reach the goal: position error {mt['final_position_error']:.3g} m"
        f"{att_txt} at t = {t_end:g} s (tolerances {mt['tolerance_position']:g} m"
        + (f", {mt['tolerance_attitude_deg']:g} deg" if att is not None else "")
        + f"){hint}"
    )


def run_metrics(cfg: SimConfig, built: Any, res: SimResult, info: dict[str, Any]) -> dict[str, Any]:
    """What ``metrics.json`` records of the run besides its measures: the task, the
    controller, the model and its parameters, and what the loop's law has (by what it is,
    never by its name): a torque filter's mode, a saturation's use, a smoothing setting,
    adaptive estimates P̂ against the plant's P, the set-valued scheme's steps.

    Parameters
    ----------
    cfg : SimConfig
        The configuration.
    built : bhq.engine.run.simulate.Built
        The run's parts (model, loop, parameter vectors).
    res : SimResult
        The run.
    info : dict
        The set-valued scheme's info (empty for the adaptive solver).

    Returns
    -------
    dict
        The entries, in ``metrics.json`` order.
    """
    m, loop = built.model, built.loop
    task = loop.task
    closed = loop.controller != OPEN_LOOP
    out: dict[str, Any] = {
        "task": task.kind,
        "path": task.name,
        "formula": task.formula,
        "controller": loop.controller,
        "model": m.name,
        "model_spec": cfg.model,
        "model_origin": m.origin,
        "torque": cfg.torque if closed and loop.states_of("filter") else None,
        "disturbance": cfg.disturbance,
        "controller_parameters": dict(zip(m.parameter_names, built.pc.tolist(), strict=True)),
        "plant_parameters": dict(zip(m.parameter_names, built.pp.tolist(), strict=True)),
        "inputs": cfg.inputs,
    }
    if closed and "tau_sat" in m.gains(loop.controller):
        # a saturating law: its limit is the setting of its gain tau_sat
        out.update(saturation_metrics(res.tau, gain_value(cfg, "tau_sat"), m.input_names))
    if task.kind == "trajectory":
        out["trajectory"] = task.name
    elif task.kind == "goal":
        out["goal_spec"] = task.goal.text
    smoothing = smoothing_setting(loop.scheme) if closed else None
    if smoothing is not None:
        out[smoothing] = getattr(cfg, smoothing)
    est = loop.states_of("estimates") if closed else []
    if est:
        P_true = m.P(built.pp)
        out.update(
            {
                "P_names": list(m.module.P_NAMES),
                "P_true_plant": P_true.tolist(),
                "P_hat_final": res.xc[-1, est].tolist(),
                "max_abs_P_hat": float(np.max(np.abs(res.xc[:, est]))),
            }
        )
    if info:
        step = loop.scheme["settings"]
        out["integrator_h"] = getattr(cfg, step["step"])
        out["integrator_h_reach"] = getattr(cfg, step["step_reach"])
    return out
