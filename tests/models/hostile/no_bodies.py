"""No bodies and no energy: nothing to derive."""

import sympy as sp

from bhq.codegen.model import ModelSpec, Parameter

R, m, I = sp.symbols("R m I", positive=True)

MODEL = ModelSpec(
    name="no_bodies",
    description="No bodies and no energy: nothing to derive.",
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m, 2.0, "kg", "mass"),
        Parameter(I, 6.67e-4, "kg m^2", "inertia"),
    ),
    radius=R,
    bodies=(),
    joints=(),
)
