"""Energy, Lagrangian and the full equations of motion (Eq. 3).

``M(q) q̈ + V(q, q̇) q̇ + G(q) = B(q) τ + Aᵀ(q) λ``: M is the Hessian of the
kinetic energy in q̇, V its Christoffel-form Coriolis/centripetal matrix

    V_kj = Σ_i c_ijk q̇_i,   c_ijk = ½ (∂M_kj/∂q_i + ∂M_ki/∂q_j − ∂M_ij/∂q_k),

(the form for which Ṁ − 2V is skew-symmetric, Property 2), and G = ∂U/∂q.
B(q) maps the inputs to generalised forces by virtual work: for a motor on a joint,
the power it delivers is τ times the joint rate (the relative angular velocity of
child and parent along the axis), so its column of B is ∂(that rate)/∂q̇.
"""

from __future__ import annotations

import sympy as sp

from .algebra import normal_matrix, trig_normal
from .contact import gravity_acceleration, mass_moment
from .kinematics import Frame, Kinematics
from .model import ModelSpec, shell_torques

__all__ = [
    "body_kinetic_energy",
    "kinetic_energy",
    "potential_energy",
    "lagrangian",
    "mass_matrix",
    "coriolis_matrix",
    "gravity_vector",
    "input_matrix",
]


def body_kinetic_energy(frame: Frame, mass: sp.Expr, inertia: sp.Matrix, c: sp.Matrix) -> sp.Expr:
    """T of one rigid body: ½ m |v_G|² + ½ ωᵀ J ω, ω and J in the body's frame.

    With the centre of mass at ``c`` in the frame, v_G = v_o + R (ω × c), so
    |v_G|² = |v_o|² + 2 v_o · R(ω × c) + |ω × c|²: the last term is formed in the body
    frame, where it is small, instead of expanding |R(ω × c)|² and letting the
    trigonometric normal form rediscover RᵀR = I.
    """
    w = frame.omega
    wc = w.cross(sp.Matrix(c))
    vo = frame.origin_velocity
    vv = (vo.T * vo)[0] + 2 * (vo.T * (frame.rotation * wc))[0] + (wc.T * wc)[0]
    rot = (w.T * sp.Matrix(inertia) * w)[0]
    return sp.Rational(1, 2) * mass * vv + sp.Rational(1, 2) * rot


def _bodies(model: ModelSpec, kin: Kinematics):
    """(frame, body) of every body: those fixed in the shell, then the joints' children."""
    out = [(kin.frames["shell"], b) for b in model.bodies]
    out += [(kin.frames[j.child.name], j.child) for j in model.joints]
    return out


def kinetic_energy(model: ModelSpec, kin: Kinematics) -> sp.Expr:
    """T = Σ_bodies ½ m |v_G|² + ½ ωᵀ J ω, plus the model's own energy term."""
    T = sp.S.Zero
    for frame, b in _bodies(model, kin):
        T += trig_normal(body_kinetic_energy(frame, b.mass, b.inertia, b.offset))
    if model.kinetic_energy is not None:
        T += model.kinetic_energy(kin.shell)
    return trig_normal(T)


def potential_energy(model: ModelSpec, kin: Kinematics) -> sp.Expr:
    """U = −Σ m_i g·r_i over the bodies (and a model's own ``mass`` at the centre), g in the
    floor's frame (level: U = Σ m_i g z_i; on a slope, :func:`bhq.codegen.contact.
    gravity_acceleration`), plus the model's own potential."""
    U = -(gravity_acceleration(model).T * mass_moment(model, kin)[1])[0]
    if model.potential_energy is not None:
        U += model.potential_energy(kin.shell)
    return trig_normal(U)


def lagrangian(model: ModelSpec, kin: Kinematics) -> sp.Expr:
    """L = T − U."""
    return kinetic_energy(model, kin) - potential_energy(model, kin)


def mass_matrix(T: sp.Expr, rates) -> sp.Matrix:
    """M(q) = ∂²T/∂q̇² (Eq. 3)."""
    return normal_matrix(sp.hessian(T, list(rates)))


def coriolis_matrix(M: sp.Matrix, coordinates, rates) -> sp.Matrix:
    """V(q, q̇) in Christoffel form, so that Ṁ − 2V is skew-symmetric."""
    coords, qd = list(coordinates), list(rates)
    n = len(coords)
    dM = [M.diff(qi) for qi in coords]
    Vc = sp.zeros(n, n)
    for kk in range(n):
        for j in range(n):
            Vc[kk, j] = sum(
                sp.Rational(1, 2) * (dM[i][kk, j] + dM[j][kk, i] - dM[kk][i, j]) * qd[i]
                for i in range(n)
            )
    return normal_matrix(Vc)


def gravity_vector(U: sp.Expr, coordinates) -> sp.Matrix:
    """G(q) = ∂U/∂q."""
    return normal_matrix(sp.Matrix([sp.diff(U, qi) for qi in coordinates]))


def input_matrix(model: ModelSpec, kin: Kinematics) -> sp.Matrix:
    """B(q), n_q × n_inputs, by virtual work.

    A motor on a revolute joint applies +τ a to the child and −τ a to the parent; its
    power is τ a·(ω_child − ω_parent) = τ a·(R_relω_childᶜ − ω_parentᵖ) in the parent
    frame, and its column of B is the gradient of that relative rate in q̇ (for a
    prismatic joint, of the relative velocity of the frame origins along the axis).
    Without actuated joints: :func:`bhq.codegen.model.shell_torques` (B̄ = I₂).
    """
    if model.inputs is not None:
        return sp.Matrix(model.inputs(kin))
    motors = [j for j in model.joints if j.actuated]
    if not motors:
        return shell_torques(kin)
    cols = []
    for j in motors:
        child, parent = kin.frames[j.child.name], kin.frames[j.parent]
        a = sp.Matrix(j.axis)
        Rp = parent.rotation
        if j.kind == "revolute":
            # Relative angular velocity in the parent frame, along the axis.
            rel = Rp.T * (child.rotation * child.omega) - parent.omega
        else:
            # Velocity of the child origin relative to the point of the parent it is at.
            arm = sp.Matrix(j.origin) + j.coordinate * a
            rel = Rp.T * (child.origin_velocity - parent.origin_velocity) - parent.omega.cross(arm)
        power = trig_normal((a.T * rel)[0])
        cols.append(sp.Matrix([sp.diff(power, r) for r in kin.rates]))
    return normal_matrix(sp.Matrix.hstack(*cols))
