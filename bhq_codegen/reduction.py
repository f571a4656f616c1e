"""The reduced dynamics on the constraint manifold (Eqs. 10-16).

With q̇ = S(q) v and q̈ = Ṡ v + S v̇, multiplying Eq. (3) by Sᵀ removes the
constraint forces (Sᵀ Aᵀ = 0, Eq. 7) and leaves

    M̄ v̇ + V̄ v + Ḡ = B̄ τ,   M̄ = SᵀMS,  V̄ = Sᵀ(MṠ + VS),  B̄ = SᵀB,  Ḡ = SᵀG  (Eq. 15),

where every q̇ inside V and Ṡ is replaced by S v.  With V in Christoffel form
dM̄/dt − 2V̄ = (ṠᵀMS − SᵀMṠ) + Sᵀ(Ṁ − 2V)S is skew-symmetric (Property 2).
"""

from __future__ import annotations

import sympy as sp

from .algebra import normal_matrix
from .kinematics import QD, V, time_derivative

__all__ = ["on_manifold", "sdot", "reduce_dynamics"]


def on_manifold(expr: sp.Basic, S: sp.Matrix) -> sp.Basic:
    """Substitute q̇ = S(q) v into an expression in q and q̇."""
    qd = S * sp.Matrix(V)
    sub = {QD[i]: qd[i] for i in range(len(QD)) if QD[i] not in V}
    # q̇ entries that are themselves reduced velocities map to themselves.
    return expr.xreplace(sub)


def sdot(S: sp.Matrix) -> sp.Matrix:
    """Ṡ = Σ_i ∂S/∂q_i q̇_i along q̇ = S v (Eq. 10)."""
    return normal_matrix(time_derivative(S, S * sp.Matrix(V)))


def reduce_dynamics(M: sp.Matrix, Vc: sp.Matrix, G: sp.Matrix, B: sp.Matrix, S: sp.Matrix):
    """M̄, V̄, B̄, Ḡ of Eq. (15), each in trigonometric normal form.

    Returns
    -------
    dict with keys ``Sdot``, ``Mbar``, ``Vbar``, ``Bbar``, ``Gbar``.
    """
    Sd = sdot(S)
    St = S.T
    Mbar = normal_matrix(St * M * S)
    Vbar = normal_matrix(St * (M * Sd + on_manifold(Vc, S) * S))
    Bbar = normal_matrix(St * B)
    Gbar = normal_matrix(St * G)
    return {"Sdot": Sd, "Mbar": Mbar, "Vbar": Vbar, "Bbar": Bbar, "Gbar": Gbar}
