"""Shell kinematics of BHQ-1: angles, angular velocity, rolling and no-spin constraints.

Configuration ``q = [x, y, β, φ, ψ]`` (Eq. 1).  The shell's orientation is the
Z-Y-X (yaw-pitch-roll) sequence ``R_shell = R_z(ψ) R_y(β) R_x(φ)``
(EQUATIONS.md §1, flag [R]): ψ turns the frame about the vertical, β tilts the
shaft ``X_b`` about the horizontal line of nodes ``N = (-sin ψ, cos ψ, 0)``,
and φ spins the shell about the shaft

    X_b = (cos β cos ψ, cos β sin ψ, -sin β).

The paper's words read like a Z-X-Z set, but Z-X-Z gives the no-spin constraint
with ``cos β`` while Eqs. (6) and (9) have ``sin β``: the equations are Z-Y-X.

The angular velocity of the shell is ``ω = ψ̇ e_z + β̇ N + φ̇ X_b``.  Rolling
without slip of a ball of radius R on the plane ``z = 0`` is ``ṗ = ω × (R e_z)``
(contact point at rest, Eq. 4); no spin about the vertical is ``ω · e_z = 0``,
i.e. ``ψ̇ − φ̇ sin β = 0`` (Eq. 6).

Everything here returns SymPy objects; nothing is numeric.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from .algebra import normal_matrix

__all__ = [
    "Q",
    "QD",
    "V",
    "Shell",
    "shell",
    "rot_x",
    "rot_y",
    "rot_z",
    "time_derivative",
]

x, y, beta, phi, psi = sp.symbols("x y beta phi psi", real=True)
dx, dy, dbeta, dphi, dpsi = sp.symbols("dx dy dbeta dphi dpsi", real=True)

#: Generalised coordinates q = [x, y, β, φ, ψ] (Eq. 1).
Q: tuple[sp.Symbol, ...] = (x, y, beta, phi, psi)
#: Their time derivatives q̇.
QD: tuple[sp.Symbol, ...] = (dx, dy, dbeta, dphi, dpsi)
#: Reduced velocities v = [β̇, φ̇] (Eq. 8); symbolically the same symbols as q̇[2:4].
V: tuple[sp.Symbol, ...] = (dbeta, dphi)


def rot_x(a: sp.Expr) -> sp.Matrix:
    """Rotation by ``a`` about the x axis."""
    c, s = sp.cos(a), sp.sin(a)
    return sp.Matrix([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: sp.Expr) -> sp.Matrix:
    """Rotation by ``a`` about the y axis."""
    c, s = sp.cos(a), sp.sin(a)
    return sp.Matrix([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: sp.Expr) -> sp.Matrix:
    """Rotation by ``a`` about the z axis."""
    c, s = sp.cos(a), sp.sin(a)
    return sp.Matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def time_derivative(expr: sp.Basic, qd_values: sp.Matrix | None = None) -> sp.Basic:
    """d/dt of an expression in q (and nothing else time-varying), by the chain rule.

    ``d/dt F(q) = Σ_i ∂F/∂q_i · q̇_i``, with ``q̇`` the symbols :data:`QD` or,
    if given, the expressions ``qd_values`` (e.g. ``S(q) v``).
    """
    rates = list(QD) if qd_values is None else list(qd_values)
    if isinstance(expr, sp.MatrixBase):
        return sum(
            (expr.diff(qi) * ri for qi, ri in zip(Q, rates, strict=True)), sp.zeros(*expr.shape)
        )
    return sum(sp.diff(expr, qi) * ri for qi, ri in zip(Q, rates, strict=True))


@dataclass(frozen=True)
class Shell:
    """Kinematic quantities of the shell of radius ``R``.

    Attributes
    ----------
    rotation : Matrix 3×3
        ``R_shell = R_z(ψ) R_y(β) R_x(φ)``, shell frame → ground frame.
    omega : Matrix 3×1
        Angular velocity in the ground frame, ``ψ̇ e_z + β̇ N + φ̇ X_b``.
    omega_body : Matrix 3×1
        The same in the shell frame, ``R_shellᵀ ω``.
    centre : Matrix 3×1
        Position of the centre, ``(x, y, R)``.
    rolling : Matrix 2×1
        The rolling constraint ``ṗ − ω × (R e_z)`` (x and y rows), linear in q̇ (Eq. 4).
    no_spin : Matrix 1×1
        ``ω · e_z`` (Eq. 6).
    """

    R: sp.Symbol
    rotation: sp.Matrix
    omega: sp.Matrix
    omega_body: sp.Matrix
    centre: sp.Matrix
    rolling: sp.Matrix
    no_spin: sp.Matrix

    def point_position(self, r_body: sp.Matrix) -> sp.Matrix:
        """Ground position of a point fixed in the shell at ``r_body`` from the centre."""
        return self.centre + self.rotation * r_body

    def point_velocity(self, r_body: sp.Matrix) -> sp.Matrix:
        """Ground velocity of a point fixed in the shell, ``d/dt`` of its position."""
        return time_derivative(self.point_position(r_body))


def shell(R: sp.Symbol) -> Shell:
    """Build the shell kinematics for radius ``R`` (Eqs. 1, 4, 6)."""
    ez = sp.Matrix([0, 0, 1])
    n_axis = rot_z(psi) * sp.Matrix([0, 1, 0])  # line of nodes N
    xb = rot_z(psi) * rot_y(beta) * sp.Matrix([1, 0, 0])  # shaft X_b
    rotation = rot_z(psi) * rot_y(beta) * rot_x(phi)
    omega = dpsi * ez + dbeta * n_axis + dphi * xb
    omega_body = normal_matrix(rotation.T * omega)
    centre = sp.Matrix([x, y, R])
    pdot = sp.Matrix([dx, dy, 0])
    slip = pdot - omega.cross(R * ez)
    rolling = sp.Matrix([sp.expand(slip[0]), sp.expand(slip[1])])
    no_spin = sp.Matrix([sp.expand(omega.dot(ez))])
    return Shell(R, rotation, omega, omega_body, centre, rolling, no_spin)
