"""A copy of a model left named ball, the built-in's name."""

import sympy as sp

from bhq.codegen.model import Body, ModelSpec, Parameter

R, m, I = sp.symbols("R m I", positive=True)

MODEL = ModelSpec(
    name="ball",
    description="A copy of a model left named ball, the built-in's name.",
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m, 2.0, "kg", "mass"),
        Parameter(I, 6.67e-4, "kg m^2", "inertia"),
    ),
    radius=R,
    bodies=(Body("shell", m, I * sp.eye(3)),),
    joints=(),
)
