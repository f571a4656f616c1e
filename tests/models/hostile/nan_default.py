"""A parameter whose default is NaN."""

import sympy as sp

from bhq.codegen.model import Body, ModelSpec, Parameter

R, m, I = sp.symbols("R m I", positive=True)

MODEL = ModelSpec(
    name="nan_default",
    description="A parameter whose default is NaN.",
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m, 2.0, "kg", "mass"),
        Parameter(I, float("nan"), "kg m^2", "inertia"),
    ),
    radius=R,
    bodies=(Body("shell", m, I * sp.eye(3)),),
    joints=(),
)
