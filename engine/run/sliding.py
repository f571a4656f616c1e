"""The sliding phase of a shell on a floor with Coulomb friction (docs/contact.md §4).

The generated sliding model (``S_slide``, ``Mbar_slide``, …, ``slip_jacobian``,
``contact_force_slide``) gives, at a state (q, w) with w = (ẋ, ẏ, v), the linear system

    (M̄_s + μ_k J_sᵀ û n₁) ẇ = B̄_s τ − V̄_s w − Ḡ_s − μ_k J_sᵀ û n₀,   N = n₀ + n₁·ẇ,

with u_s = J_s w the slip velocity, û = u_s/|u_s| and N = n₀ + n₁·ẇ the normal force of
the momentum balance (affine in ẇ).  :func:`slide` integrates it with bhq's DOP853 until
the slip velocity reaches zero (located on the step's dense output, where u_s·u_s(t_old)
changes sign) or the end time.

:func:`friction_step` is one step of a controlled run's sliding phases
(:mod:`bhq.engine.run.slipping`): semi-implicit Euler with the friction force solved
implicitly at the step's end velocity (stick where the cone holds it, else Coulomb
friction against the end slip velocity, docs/contact.md §5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bhq.engine.integrate.dop853 import DOP853

__all__ = [
    "FrictionStep",
    "Slide",
    "friction_step",
    "sliding_acceleration",
    "sliding_energy",
    "slide",
]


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
    return accelerate(terms(module, q, w, p), w, tau, mu_k, direction)


def accelerate(T: Terms, w: np.ndarray, tau: np.ndarray, mu_k: float,
               direction: np.ndarray | None = None) -> tuple[np.ndarray, float]:  # fmt: skip
    """:func:`sliding_acceleration` from a state's :class:`Terms`.

    Parameters
    ----------
    T : Terms
        The state's terms (:func:`terms`).
    w, tau : ndarray
        The sliding velocity and the inputs.
    mu_k : float
        The kinetic friction coefficient.
    direction : ndarray (2,), optional
        The slip direction where the slip velocity is zero.

    Returns
    -------
    tuple
        (ẇ, N).
    """
    us = T.J @ w
    speed = float(np.hypot(us[0], us[1]))
    if speed > 0:
        u_hat = us / speed
    else:
        u_hat = np.zeros(2) if direction is None else np.asarray(direction, dtype=float)
    # A = M̄_s + μ_k (J_sᵀ û) n₁ᵀ is M̄_s plus rank one (Sherman-Morrison)
    Ju = mu_k * (T.J.T @ u_hat)
    b = T.B @ tau - T.VG - Ju * T.n0
    x, m = np.linalg.solve(T.M, np.column_stack([b, Ju])).T
    nx, nm = float(T.n1 @ x), float(T.n1 @ m)
    dw = x - m * (nx / (1.0 + nm))
    return dw, T.n0 + nx - nm * nx / (1.0 + nm)


@dataclass
class Terms:
    """One sliding state's terms: M̄_s, B̄_s, V̄_s w + Ḡ_s, J_s, and N = n₀ + n₁·ẇ."""

    M: np.ndarray
    B: np.ndarray
    VG: np.ndarray
    J: np.ndarray
    n0: float
    n1: np.ndarray


def terms(module: Any, q: np.ndarray, w: np.ndarray, p: np.ndarray) -> Terms:
    """The generated ``slide_terms`` at one state, unpacked (one call: the pieces share their
    subexpressions).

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
    Terms
        The state's terms.
    """
    n, m = len(w), len(module.INPUT_NAMES)
    flat = np.asarray(module.slide_terms(q, w, p), dtype=float).reshape(-1)
    k = np.cumsum([0, n * n, n * m, n, 2 * n, 1, n])
    return Terms(flat[k[0] : k[1]].reshape(n, n), flat[k[1] : k[2]].reshape(n, m),
                 flat[k[2] : k[3]], flat[k[3] : k[4]].reshape(2, n), float(flat[k[4]]),
                 flat[k[5] : k[6]])  # fmt: skip


@dataclass
class FrictionStep:
    """One step's end: velocity ``w``, floor force ``F`` (tangential, 2) and ``N``, slip
    velocity ``u`` at the end, and whether the contact stuck (``u`` = 0)."""

    w: np.ndarray
    F: np.ndarray
    N: float
    u: np.ndarray
    stuck: bool
    h: float


def friction_step(module: Any, q: np.ndarray, w: np.ndarray, tau: np.ndarray, p: np.ndarray,
                  mu_s: float, mu_k: float, h: float) -> FrictionStep:  # fmt: skip
    """The velocity after one step h with the friction force implicit (docs/contact.md §5).

    With a = M̄_s⁻¹ f (f = B̄_s τ − V̄_s w − Ḡ_s), W = J M̄_s⁻¹ Jᵀ and the end slip velocity
    u⁺ = J (w + h a) + h W F: the contact sticks, u⁺ = 0, where the force that takes,
    F = −W⁻¹ J (w + h a)/h, lies in the cone |F| ≤ μ_s N; else it slides with
    F = −μ_k N û⁺ (the direction solved exactly, :func:`_coulomb_force`).  N = n₀ + n₁·ẇ.

    Parameters
    ----------
    module : module
        The generated model module (its sliding functions).
    q, w, tau : ndarray
        The configuration, sliding velocity (ẋ, ẏ, v) and inputs at the step's start.
    p : ndarray
        The plant's parameters.
    mu_s, mu_k : float
        Static and kinetic friction coefficients.
    h : float
        The step (s).

    Returns
    -------
    FrictionStep
        The step's end.
    """
    T = terms(module, q, w, p)
    J = T.J
    sol = np.linalg.solve(T.M, np.column_stack([T.B @ tau - T.VG, J.T]))
    a, MJ = sol[:, 0], sol[:, 1:]
    # N is affine in ẇ = a + M̄_s⁻¹ Jᵀ F: N(F) = N_free + c·F
    N_free = T.n0 + float(T.n1 @ a)
    c = MJ.T @ T.n1
    W = J @ MJ
    u_free = J @ (w + h * a)
    F = -np.linalg.solve(W, u_free) / h
    stuck = bool(np.hypot(*F) <= mu_s * (N_free + float(c @ F)))
    if not stuck:
        F = _coulomb_force(W, u_free, N_free, c, mu_k, h)
    w1 = w + h * (a + MJ @ F)
    return FrictionStep(w1, F, N_free + float(c @ F), J @ w1, stuck, h)


def _coulomb_force(W: np.ndarray, u_free: np.ndarray, N_free: float, c: np.ndarray,
                   mu_k: float, h: float) -> np.ndarray:  # fmt: skip
    """F = −s ê with s = μ_k N(F), N(F) = N_free + c·F, and u_free + h W F = λ ê, λ ≥ 0.

    In W's eigenbasis (W = R diag(ω) Rᵀ, ũ = Rᵀ u_free) ê_i = ũ_i / (λ + h s ω_i), so λ is
    the root of Σ ũ_i² / (λ + h s ω_i)² = 1: convex and decreasing in λ, so Newton from
    the lower bound |ũ| − h s max ω converges from the left.  s depends on ê only through
    c·ê (the friction's own effect on N): a few outer passes.  Plain floats: 2 × 2.
    """
    if N_free <= 0:  # not pressed: no friction (the run ends, lift-off)
        return np.zeros(2)
    om, R = np.linalg.eigh(W)
    o1, o2 = float(om[0]), float(om[1])
    (r11, r12), (r21, r22) = R.tolist()
    u1, u2 = float(u_free[0]), float(u_free[1])
    t1, t2 = r11 * u1 + r21 * u2, r12 * u1 + r22 * u2  # ũ = Rᵀ u
    c1, c2 = float(c[0]), float(c[1])
    norm = math.hypot(u1, u2) or 1e-300
    e1, e2 = u1 / norm, u2 / norm
    for _ in range(20):
        s = mu_k * N_free / (1.0 + mu_k * (c1 * e1 + c2 * e2))
        hs1, hs2 = h * s * o1, h * s * o2
        lam = max(0.0, math.hypot(t1, t2) - max(hs1, hs2))
        for _ in range(60):
            d1, d2 = lam + hs1, lam + hs2
            phi = t1 * t1 / (d1 * d1) + t2 * t2 / (d2 * d2) - 1.0
            step = phi / (2.0 * (t1 * t1 / (d1 * d1 * d1) + t2 * t2 / (d2 * d2 * d2)))
            lam = max(0.0, lam + step)  # λ < 0 only where the cone could hold it (μ_k ≈ μ_s)
            if abs(step) <= 1e-15 * (lam + max(hs1, hs2)):
                break
        g1, g2 = t1 / (lam + hs1), t2 / (lam + hs2)
        n1, n2 = r11 * g1 + r12 * g2, r21 * g1 + r22 * g2  # back: R ẽ
        gn = math.hypot(n1, n2) or 1e-300
        n1, n2 = n1 / gn, n2 / gn
        done = math.hypot(n1 - e1, n2 - e2) < 1e-14
        e1, e2 = n1, n2
        if done:
            break
    return np.array([-s * e1, -s * e2])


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
