"""The force the floor exerts on the shell at the contact point (docs/contact.md).

The floor is the only external body the robot touches, so the momentum balance of the
whole robot gives the contact force F at once:

    M a_G = F + M g,   F = M a_G − M g,

with M = Σ m_i the total mass, a_G the acceleration of the robot's centre of mass
r_G = Σ m_i r_i / M (every body's centre, plus a model's own ``mass`` at the shell's
centre) and g the gravitational acceleration.

Slopes: the floor is a plane inclined by ``slope`` (α) whose downhill direction makes the
angle ``slope_dir`` (δ) with the plane's x axis.  Every coordinate is the plane's (x, y
on it, z along its normal), so the rolling constraint is unchanged and only gravity
turns: in the plane's frame

    g = g (sin α cos δ, sin α sin δ, −cos α),   U = −Σ m_i g·r_i = −g·(M r_G).

α and δ are parameters every model gets (:data:`GRAVITY_PARAMETERS`, appended to its
own by :func:`with_gravity_parameters`), so ``--param``, ``--plant`` and ``bhq sweep
--vary`` reach them like any other.  On the constraint manifold q̇ = S(q) v,

    M v_G = J S v,   M a_G = J S v̇ + d/dt(J S) v,   J = ∂(M r_G)/∂q,

so F is a function of (q, v, v̇).  Its vertical part is the normal force N = F·e_z, its
horizontal part the friction force F_t = (F_x, F_y) the rolling constraint needs; a
motion is possible on a floor of friction coefficient μ only where N > 0 and
|F_t| ≤ μ N, i.e. μ ≥ μ_req = |F_t| / N.

The independent check (:func:`bhq.codegen.proofs.contact_force_proof`): F_t is the
multiplier of the two rolling rows of the full Euler-Lagrange equations, and N the
multiplier of a height coordinate ζ of the shell's centre held by ζ̇ = 0.
"""

from __future__ import annotations

from dataclasses import replace

import sympy as sp

from .algebra import normal_matrix
from .kinematics import Kinematics, time_derivative
from .model import ModelSpec, Parameter

__all__ = [
    "GRAVITY_PARAMETERS",
    "acceleration_symbols",
    "body_centres",
    "contact_force",
    "gravity_acceleration",
    "mass_moment",
    "with_gravity_parameters",
]

slope, slope_dir = sp.symbols("slope slope_dir", real=True)

#: The floor's inclination α and its downhill direction δ (from the plane's x axis).
GRAVITY_PARAMETERS = (
    Parameter(slope, 0.0, "rad", "inclination of the floor (0: level)"),
    Parameter(slope_dir, 0.0, "rad", "downhill direction on the floor, from its x axis"),
)


def with_gravity_parameters(model: ModelSpec) -> ModelSpec:
    """The model with :data:`GRAVITY_PARAMETERS` after its own parameters."""
    return replace(model, parameters=tuple(model.parameters) + GRAVITY_PARAMETERS)


def gravity_acceleration(model: ModelSpec) -> sp.Matrix:
    """g = g (sin α cos δ, sin α sin δ, −cos α) in the plane's frame."""
    g = model.gravity
    return sp.Matrix(
        [g * sp.sin(slope) * sp.cos(slope_dir), g * sp.sin(slope) * sp.sin(slope_dir),
         -g * sp.cos(slope)]
    )  # fmt: skip


def acceleration_symbols(v) -> tuple[sp.Symbol, ...]:
    """The symbols of v̇: ``d<name>`` for every reduced velocity ``<name>``."""
    return tuple(sp.Symbol(f"d{s.name}", real=True) for s in v)


def body_centres(model: ModelSpec, kin: Kinematics) -> list[tuple[sp.Expr, sp.Matrix]]:
    """(mass, world position of its centre) of every body, and of a model's own ``mass``
    (taken at the shell's centre)."""
    out = [(b.mass, kin.frames["shell"].rotation * sp.Matrix(b.offset)) for b in model.bodies]
    out = [(m, kin.frames["shell"].origin + r) for m, r in out]
    for j in model.joints:
        f = kin.frames[j.child.name]
        out.append((j.child.mass, f.origin + f.rotation * sp.Matrix(j.child.offset)))
    if model.mass is not None:
        out.append((model.mass, kin.frames["shell"].origin))
    return out


def mass_moment(model: ModelSpec, kin: Kinematics) -> tuple[sp.Expr, sp.Matrix]:
    """The total mass M and the first moment M r_G = Σ m_i r_i (world frame)."""
    parts = body_centres(model, kin)
    M = sp.Add(*(m for m, _ in parts))
    moment = sp.zeros(3, 1)
    for m, r in parts:
        moment += m * r
    return M, moment


def contact_force(
    model: ModelSpec, kin: Kinematics, S: sp.Matrix, v, dv, gravity: sp.Matrix
) -> sp.Matrix:
    """F = M a_G − M g on q̇ = S v, q̈ = Ṡ v + S v̇: [F_x, F_y, N] (N, world frame).

    Parameters
    ----------
    model, kin : the model and its kinematics.
    S : the null-space basis, q̇ = S v.
    v, dv : the reduced velocity symbols and those of v̇.
    gravity : 3×1, the gravitational acceleration vector g.

    Returns
    -------
    Matrix 3×1 in trigonometric normal form.
    """
    M, moment = mass_moment(model, kin)
    JS = moment.jacobian(list(kin.coordinates)) * S
    vv = sp.Matrix(v)
    dJS = time_derivative(JS, S * vv, kin.coordinates)
    accel = JS * sp.Matrix(dv) + dJS * vv
    return normal_matrix(accel - M * gravity)
