"""Two parameters with one name."""

import sympy as sp

from bhq.codegen.model import Body, ModelSpec, Parameter

R, m, I = sp.symbols("R m I", positive=True)
m2 = sp.Symbol("m", positive=True)

MODEL = ModelSpec(
    name="duplicate_names",
    description="Two parameters with one name.",
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m, 2.0, "kg", "mass"),
        Parameter(I, 6.67e-4, "kg m^2", "inertia"),
        Parameter(m2, 1.0, "kg", "the same name again"),
    ),
    radius=R,
    bodies=(Body("shell", m, I * sp.eye(3)),),
    joints=(),
)
