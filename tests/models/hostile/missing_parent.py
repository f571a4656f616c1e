"""A joint hung on a body that does not exist."""

import sympy as sp

from bhq.codegen.model import Body, Joint, ModelSpec, Parameter

R, m, I = sp.symbols("R m I", positive=True)
alpha = sp.Symbol("alpha")

MODEL = ModelSpec(
    name="missing_parent",
    description="A joint hung on a body that does not exist.",
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m, 2.0, "kg", "mass"),
        Parameter(I, 6.67e-4, "kg m^2", "inertia"),
    ),
    radius=R,
    bodies=(Body("shell", m, I * sp.eye(3)),),
    joints=(Joint("motor1", "nosuch", Body("bob", m, I * sp.eye(3)), sp.Matrix([1, 0, 0]), alpha),),
)
