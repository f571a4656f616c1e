"""An edited model a user would write (README, "Your own model"): ``bhq_codegen/models/ball.py``
with the shell's central inertia made anisotropic, diag(Ix, Iy, Iz), and its centre of mass
offset by ``e`` along the shaft axis X_b, so that gravity enters Ḡ.

Run it with ``bhq sim --model docs/examples/my_ball.py``: it is derived on first use into the
cache.  tests/test_user_model.py runs it from a copy outside the repository, and
tests/test_readme.py runs the README's commands on it."""

import sympy as sp

from bhq.codegen.model import Body, ModelSpec, Parameter

R, m, Ix, Iy, Iz, e = sp.symbols("R m Ix Iy Iz e", positive=True)

MODEL = ModelSpec(
    name="my_ball",
    description=(
        "ball with anisotropic inertia diag(Ix, Iy, Iz) and its centre of mass offset by e "
        "along the shaft X_b (gravity enters Gbar)"
    ),
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m, 2.0, "kg", "mass"),
        Parameter(Ix, 6.0e-4, "kg m^2", "inertia about the shaft X_b"),
        Parameter(Iy, 7.0e-4, "kg m^2", "inertia about Y_b"),
        Parameter(Iz, 8.0e-4, "kg m^2", "inertia about Z_b"),
        Parameter(e, 0.002, "m", "centre-of-mass offset along X_b"),
    ),
    radius=R,
    bodies=(Body("shell", m, sp.diag(Ix, Iy, Iz), sp.Matrix([e, 0, 0])),),
)
