"""The sliding phase of a shell on a floor with Coulomb friction (docs/contact.md §4).

The generated sliding model (``S_slide``, ``Mbar_slide``, …, ``slip_jacobian``,
``contact_force_slide``) gives, at a state (q, w) with w = (ẋ, ẏ, v), the linear system

    (M̄_s + μ_k J_sᵀ û n₁) ẇ = B̄_s τ − V̄_s w − Ḡ_s − μ_k J_sᵀ û n₀,   N = n₀ + n₁·ẇ,

with u_s = J_s w the slip velocity, û = u_s/|u_s| and N = n₀ + n₁·ẇ the normal force of
the momentum balance (affine in ẇ).  :func:`slide` integrates it with bhq's DOP853 until
the slip velocity reaches zero (located on the step's dense output, where u_s·u_s(t_old)
changes sign) or the end time.  Not yet wired into ``bhq sim`` (``--friction``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from bhq.engine.integrate.dop853 import DOP853

__all__ = ["Slide", "sliding_acceleration", "sliding_energy", "slide"]


def sliding_acceleration(module: Any, q: np.ndarray, w: np.ndarray, tau: np.ndarray,
                         mu_k: float, p: np.ndarray, direction: np.ndarray | None = None
                         ) -> tuple[np.ndarray, float]:  # fmt: skip
    """ẇ and N of the sliding model at one state.

    Parameters
    ----------
    module : module
        The generated model module.
    q, w, tau : ndarray
        Configuration, sliding velocity (ẋ, ẏ, v) and inputs.
    mu_k : float
        The kinetic friction coefficient.
    p : ndarray
        The parameter vector.
    direction : ndarray (2,), optional
        The slip direction û where the slip velocity is zero (the onset of sliding).

    Returns
    -------
    tuple
        (ẇ, N).
    """
    J = np.asarray(module.slip_jacobian(q, p))
    us = J @ w
    speed = float(np.hypot(us[0], us[1]))
    if speed > 0:
        u_hat = us / speed
    else:
        u_hat = np.zeros(2) if direction is None else np.asarray(direction, dtype=float)
    n = len(w)
    n0 = float(module.contact_force_slide(q, w, np.zeros(n), p)[2])
    n1 = np.array([module.contact_force_slide(q, w, e, p)[2] - n0 for e in np.eye(n)])
    Ju = J.T @ u_hat
    A = np.asarray(module.Mbar_slide(q, p)) + mu_k * np.outer(Ju, n1)
    b = (np.asarray(module.Bbar_slide(q, p)) @ tau - module.Vbar_slide(q, w, p) @ w
         - module.Gbar_slide(q, p) - mu_k * Ju * n0)  # fmt: skip
    dw = np.linalg.solve(A, b)
    return dw, float(n0 + n1 @ dw)


def sliding_energy(module: Any, q: np.ndarray, w: np.ndarray, p: np.ndarray) -> float:
    """T + U of a sliding state: ½ wᵀ M̄_s w plus U(q) (the energy at rest).

    Parameters
    ----------
    module : module
        The generated model module.
    q, w : ndarray
        Configuration and sliding velocity.
    p : ndarray
        The parameter vector.

    Returns
    -------
    float
        The energy (J).
    """
    rest = np.zeros(len(module.V_NAMES))
    return float(0.5 * w @ module.Mbar_slide(q, p) @ w + module.energy(q, rest, p))


@dataclass
class Slide:
    """A sliding phase: samples ``t``, ``q``, ``w``, ``N``, ``work`` (∫ μ_k N |u_s| dt, the
    friction's dissipation) and ``t_stick`` (where the slip velocity reached zero, or None)."""

    t: np.ndarray
    q: np.ndarray
    w: np.ndarray
    N: np.ndarray
    work: np.ndarray
    t_stick: float | None


def _rhs(module: Any, nq: int, p: np.ndarray, mu_k: float, direction: Any):
    """The sliding state's derivative, y = (q, w, friction work)."""
    tau = np.zeros(len(module.INPUT_NAMES))

    def f(t: float, y) -> list[float]:
        y = np.asarray(y, dtype=float)
        q, w = y[:nq], y[nq:-1]
        dw, N = sliding_acceleration(module, q, w, tau, mu_k, p, direction)
        us = module.slip_jacobian(q, p) @ w
        dq = module.S_slide(q, p) @ w
        return [*dq, *dw, mu_k * N * float(np.hypot(us[0], us[1]))]

    return f


def _stick_time(module: Any, dense: Any, t0: float, t1: float, nq: int, p: np.ndarray,
                ref: np.ndarray) -> float:  # fmt: skip
    """The zero of u_s(t)·ref on [t0, t1] by bisection on the dense output."""

    def g(t: float) -> float:
        y = dense(t)
        return float((module.slip_jacobian(y[:nq], p) @ y[nq:-1]) @ ref)

    a, b = t0, t1
    for _ in range(80):
        m = 0.5 * (a + b)
        a, b = (m, b) if g(m) > 0 else (a, m)
    return 0.5 * (a + b)


def slide(module: Any, q0, w0, p, mu_k: float, t_end: float, *, direction=None,
          rtol: float = 1e-12, atol: float = 1e-12) -> Slide:  # fmt: skip
    """Integrate a passive sliding phase from (q0, w0) until the slip stops or ``t_end``.

    Parameters
    ----------
    module : module
        The generated model module (its sliding functions).
    q0, w0 : array_like
        The start: configuration and sliding velocity (ẋ, ẏ, v).
    p : array_like
        The parameter vector.
    mu_k : float
        The kinetic friction coefficient.
    t_end : float
        The end time (s).
    direction : array_like (2,), optional
        The slip direction while the slip velocity is zero (a start from rest).
    rtol, atol : float
        DOP853's tolerances.

    Returns
    -------
    Slide
        The phase's accepted step ends (and the stick time, if it came).
    """
    nq, p = len(module.Q_NAMES), np.asarray(p, dtype=float)
    y0 = np.concatenate([np.asarray(q0, float), np.asarray(w0, float), [0.0]])
    solver = DOP853(_rhs(module, nq, p, mu_k, direction), 0.0, y0, t_end, rtol=rtol, atol=atol)
    ts, ys, t_stick = [0.0], [y0], None
    while solver.status == "running":
        message = solver.step()
        if message is not None:
            raise ValueError(f"sliding phase: {message}")
        y_old, y = ys[-1], solver.y
        ref = module.slip_jacobian(y_old[:nq], p) @ y_old[nq:-1]
        if np.any(ref) and (module.slip_jacobian(y[:nq], p) @ y[nq:-1]) @ ref <= 0:
            dense = solver.dense_output()
            t_stick = _stick_time(module, dense, solver.t_old, solver.t, nq, p, ref)
            ts.append(t_stick)
            ys.append(dense(t_stick))
            break
        ts.append(solver.t)
        ys.append(y)
    Y = np.array(ys)
    N = np.array([sliding_acceleration(module, y[:nq], y[nq:-1], np.zeros(len(module.INPUT_NAMES)),
                                       mu_k, p, direction)[1] for y in Y])  # fmt: skip
    return Slide(np.array(ts), Y[:, :nq], Y[:, nq:-1], N, Y[:, -1], t_stick)
