"""A joint whose axis is the zero vector."""

import sympy as sp

from bhq.codegen.model import Body, Joint, ModelSpec, Parameter

R, m, I = sp.symbols("R m I", positive=True)
alpha = sp.Symbol("alpha")

MODEL = ModelSpec(
    name="zero_axis",
    description="A joint whose axis is the zero vector.",
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m, 2.0, "kg", "mass"),
        Parameter(I, 6.67e-4, "kg m^2", "inertia"),
    ),
    radius=R,
    bodies=(Body("shell", m, I * sp.eye(3)),),
    joints=(Joint("motor1", "shell", Body("bob", m, I * sp.eye(3)), sp.Matrix([0, 0, 0]), alpha),),
)
