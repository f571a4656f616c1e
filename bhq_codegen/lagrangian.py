"""Energy, Lagrangian and the full equations of motion (Eq. 3).

``M(q) q̈ + V(q, q̇) q̇ + G(q) = B(q) τ + Aᵀ(q) λ``: M is the Hessian of the
kinetic energy in q̇, V its Christoffel-form Coriolis/centripetal matrix

    V_kj = Σ_i c_ijk q̇_i,   c_ijk = ½ (∂M_kj/∂q_i + ∂M_ki/∂q_j − ∂M_ij/∂q_k),

(the form for which Ṁ − 2V is skew-symmetric, Property 2), and G = ∂U/∂q.
"""

from __future__ import annotations

import sympy as sp

from .algebra import normal_matrix, trig_normal
from .kinematics import QD, Q, Shell
from .model import ModelSpec

__all__ = [
    "kinetic_energy",
    "potential_energy",
    "lagrangian",
    "mass_matrix",
    "coriolis_matrix",
    "gravity_vector",
]


def kinetic_energy(model: ModelSpec, k: Shell) -> sp.Expr:
    """T = Σ_bodies ½ m |v_G|² + ½ ω_bᵀ I_G ω_b, plus the model's own energy term.

    The velocity of each body's centre of mass is the time derivative of its
    position ``centre + R_shell · offset``; ω_b is the shell's angular velocity
    in the shell frame, where the inertia tensor is constant.
    """
    T = sp.S.Zero
    for b in model.bodies:
        vG = k.point_velocity(b.offset)
        w = k.omega_body
        T += (
            sp.Rational(1, 2) * b.mass * (vG.T * vG)[0]
            + sp.Rational(1, 2) * (w.T * b.inertia * w)[0]
        )
    if model.kinetic_energy is not None:
        T += model.kinetic_energy(k)
    return trig_normal(T)


def potential_energy(model: ModelSpec, k: Shell) -> sp.Expr:
    """U = Σ_bodies m g z_G, plus the model's own potential."""
    U = sp.S.Zero
    for b in model.bodies:
        U += b.mass * model.gravity * k.point_position(b.offset)[2]
    if model.potential_energy is not None:
        U += model.potential_energy(k)
    return trig_normal(U)


def lagrangian(model: ModelSpec, k: Shell) -> sp.Expr:
    """L = T − U."""
    return kinetic_energy(model, k) - potential_energy(model, k)


def mass_matrix(T: sp.Expr) -> sp.Matrix:
    """M(q) = ∂²T/∂q̇² (5×5, Eq. 3)."""
    return normal_matrix(sp.hessian(T, QD))


def coriolis_matrix(M: sp.Matrix) -> sp.Matrix:
    """V(q, q̇) in Christoffel form (5×5), so that Ṁ − 2V is skew-symmetric."""
    n = len(Q)
    dM = [M.diff(qi) for qi in Q]
    V = sp.zeros(n, n)
    for kk in range(n):
        for j in range(n):
            V[kk, j] = sum(
                sp.Rational(1, 2) * (dM[i][kk, j] + dM[j][kk, i] - dM[kk][i, j]) * QD[i]
                for i in range(n)
            )
    return normal_matrix(V)


def gravity_vector(U: sp.Expr) -> sp.Matrix:
    """G(q) = ∂U/∂q."""
    return normal_matrix(sp.Matrix([sp.diff(U, qi) for qi in Q]))
