"""The metrics of a run (``metrics.json``) and its convergence verdict."""

from __future__ import annotations

from typing import Any

import numpy as np

from bhq.engine.run.result import SimResult

__all__ = [
    "compute_metrics",
    "converged",
    "saturation_metrics",
    "CONVERGENCE_FRACTION",
    "CONVERGENCE_DISTANCE",
]

#: A path-following run has converged when |e_p(t_end)| ≤ this fraction of |e_p(0)| …
CONVERGENCE_FRACTION = 1e-2
#: … or its distance to the path, |e_p|/|∇f|, is at most this (m): the criterion for a start
#: on (or very near) the path.
CONVERGENCE_DISTANCE = 1e-3


def _total_variation(tau: np.ndarray) -> float | None:
    """Σ_k ‖τ_{k+1} − τ_k‖₁ over the output samples (N m): a chattering measure.

    Taken on the output grid, so it measures the torque the sampled record shows; for a
    chattering sgn it grows as the sampling gets finer.
    """
    ok = np.isfinite(tau).all(axis=1)
    if ok.sum() < 2:
        return None
    return float(np.sum(np.abs(np.diff(tau[ok], axis=0))))


def converged(res: SimResult) -> bool:
    """|e_p(t_end)| ≤ 1 % of |e_p(0)|, or the end within 1 mm of the path (|e_p|/|∇f|).

    A run with a task state asks its task (:meth:`bhq.engine.tasks.task.TaskState.converged`):
    for a path made of pieces the last segment must be reached and the criterion holds
    from the entry into it; a trajectory within 1 mm (or 1 % of its start) at the end; a
    goal within its tolerances.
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
    time |e_p| < 1 % of |e_p(0)|, None if never), ``converged`` (:func:`converged`),
    ``max_abs_tau`` (None for the kinematic loop), ``max_constraint_residual``
    (max |A(q) q̇| with the generated A and q̇ = S(q) v), ``singular_events`` and
    ``singular_times``, ``torque_total_variation`` (Σ‖Δτ‖₁ over the output samples),
    ``wall_time_integration``, ``rhs_evaluations``, ``steps``, ``status``, ``message``,
    ``t_stop``, ``beta_stop``, ``distance_travelled``.
    """
    t, e = res.t, res.e_p
    ae = np.abs(e)
    T = float(t[-1] - t[0])
    rms = float(np.sqrt(np.trapezoid(e * e, t) / T)) if T > 0 else float(ae[0])
    below = np.nonzero(ae < 0.01 * ae[0])[0]
    t1 = float(t[below[0]]) if below.size else None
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
