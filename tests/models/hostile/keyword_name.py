"""A parameter named like a Python keyword (lambda)."""

import sympy as sp

from bhq.codegen.model import Body, ModelSpec, Parameter

R, m, I = sp.symbols("R m I", positive=True)
lam = sp.Symbol("lambda", positive=True)

MODEL = ModelSpec(
    name="keyword_name",
    description="A parameter named like a Python keyword (lambda).",
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m, 2.0, "kg", "mass"),
        Parameter(I, 6.67e-4, "kg m^2", "inertia"),
        Parameter(lam, 1.0, "1", "a keyword"),
    ),
    radius=R,
    bodies=(Body("shell", m, I * sp.eye(3)),),
    joints=(),
)
