"""Model ``paper``: the rotational energy implied by the paper's printed regressor.

The printed φ22 of Eq. (44) carries the ż_r2 coefficient
(2 − 2 sin β cos β − cos² β), which is what the *proper-Euler* rotational
energy gives when combined with the Z-Y-X kinematics (docs/derivation.md §3.2):

    T = ½ m (ẋ² + ẏ²) + ½ I (ψ̇² + β̇² + φ̇² − 2 ψ̇ φ̇ cos β).

This is not the energy of a physical rigid body, but it is what makes the
paper's simulations reproducible: its reduced inertia

    M̄ = diag(mR² + I,  mR² cos² β + I (1 + sin² β − 2 sin β cos β))

is positive definite for every β (M̄₂₂ ≥ 0.38 I), so there is no gimbal lock.
It is derived through the same pipeline as ``ball`` (Christoffel form), so its
V̄ is consistent with Property 2; the velocity terms of the printed φ22 are not
(a slip in the paper).
"""

import sympy as sp

from bhq.codegen.kinematics import QD, Q
from bhq.codegen.model import ModelSpec, Parameter

R, m, I = sp.symbols("R m I", positive=True)
dx, dy, dbeta, dphi, dpsi = QD


def kinetic_energy(shell):
    """T of docs/derivation.md §3.2: translation of the centre plus the proper-Euler form."""
    beta = Q[2]
    translation = sp.Rational(1, 2) * m * (dx**2 + dy**2)
    rotation = (
        sp.Rational(1, 2) * I * (dpsi**2 + dbeta**2 + dphi**2 - 2 * dpsi * dphi * sp.cos(beta))
    )
    return translation + rotation


MODEL = ModelSpec(
    name="paper",
    description=(
        "Energy implied by the paper's printed regressor (Eq. 44): "
        "T = m(dx^2+dy^2)/2 + I(dpsi^2 + dbeta^2 + dphi^2 - 2 dpsi dphi cos(beta))/2 "
        "(docs/derivation.md §3.2). Mbar is positive definite for every beta: no gimbal lock."
    ),
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m, 2.0, "kg", "total mass"),
        Parameter(I, 6.67e-4, "kg m^2", "inertia of the printed regressor's energy"),
    ),
    radius=R,
    kinetic_energy=kinetic_energy,
    mass=m,
)
