"""Model ``ball``: the consistent rigid ball (the paper's stated model).

A spherical shell of radius R and mass m whose centre of mass is its geometric
centre, with isotropic central inertia I (docs/derivation.md §3.1).  Its kinetic
energy, formed from the body's velocity and angular velocity, is

    T = ½ m (ẋ² + ẏ²) + ½ I |ω|²,   |ω|² = ψ̇² + β̇² + φ̇² − 2 ψ̇ φ̇ sin β  (Z-Y-X),

and there is no potential energy (the centre stays at height R).  On q̇ = S v,
with θ = mR² + I, the reduced inertia is M̄ = θ · diag(1, cos² β): it vanishes
at β = ±π/2, the gimbal lock of the Z-Y-X angles (the shaft is vertical, φ̇ and
ψ̇ cancel and φ̇ moves nothing).  The regressor's columns for mR² and I
coincide: only θ is identifiable.
"""

import sympy as sp

from bhq.codegen.model import Body, ModelSpec, Parameter

R, m, I = sp.symbols("R m I", positive=True)

MODEL = ModelSpec(
    name="ball",
    description=(
        "Consistent rigid ball: shell of radius R, mass m, centre of mass at the centre, "
        "isotropic central inertia I (docs/derivation.md §3.1). Mbar22 = (mR^2 + I) cos^2(beta) "
        "vanishes at beta = +-pi/2 (gimbal lock)."
    ),
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m, 2.0, "kg", "total mass"),
        Parameter(I, 6.67e-4, "kg m^2", "central moment of inertia (isotropic)"),
    ),
    radius=R,
    bodies=(Body("shell", m, I * sp.eye(3)),),
)
