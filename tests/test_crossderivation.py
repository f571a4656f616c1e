"""Independent cross-derivation: Lagrange multipliers instead of the null-space projection.

sympy.physics.mechanics.LagrangesMethod forms the full Euler-Lagrange equations
of the same Lagrangian with the three nonholonomic constraints A(q) q̇ = 0 and
their multipliers λ.  Solving that 13×13 system for (q̇, q̈, λ) at random states
and torques must give the same accelerations as the reduced model
v̇ = M̄⁻¹(B̄τ − V̄v − Ḡ), q̈ = Ṡ v + S v̇ (Eqs. 12-16).  Nothing is shared with the
first derivation but the Lagrangian and the constraint expressions.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from sympy.physics.mechanics import LagrangesMethod, dynamicsymbols

from bhq_codegen.kinematics import QD, Q, V
from bhq_codegen.pipeline import derive


def _lagrange_multiplier_accels(d):
    qs = dynamicsymbols("x y beta phi psi")
    qds = [q.diff(dynamicsymbols._t) for q in qs]
    sub = dict(zip(Q, qs, strict=True)) | dict(zip(QD, qds, strict=True))
    params = d.model.symbols
    L = (d.T - d.U).xreplace(sub)
    cons = list((d.model.constraints(d.shell)).xreplace(sub))
    lm = LagrangesMethod(L, qs, nonhol_coneqs=cons)
    lm.form_lagranges_equations()
    tau = sp.symbols("tau1 tau2")
    forcing = lm.forcing_full.copy()
    Btau = d.B * sp.Matrix(tau)
    for i in range(5):
        forcing[5 + i] += Btau[i].xreplace(sub)
    rev = {v: k for k, v in sub.items()}
    MM = lm.mass_matrix_full.xreplace(rev)
    FF = forcing.xreplace(rev)
    args = list(Q) + list(QD) + list(params) + list(tau)
    return sp.lambdify(args, MM, "numpy"), sp.lambdify(args, FF, "numpy")


@pytest.mark.parametrize("name", ["ball", "paper", "aniso"])
def test_reduced_dynamics_agree_with_lagrange_multipliers(name, derivations, aniso_file):
    d = derive(str(aniso_file)) if name == "aniso" else derivations[name]
    fM, fF = _lagrange_multiplier_accels(d)
    args_r = list(Q) + list(V) + list(d.model.symbols) + list(sp.symbols("tau1 tau2"))
    tau = sp.Matrix(sp.symbols("tau1 tau2"))
    vdot = d.Mbar.LUsolve(d.Bbar * tau - d.Vbar * sp.Matrix(V) - d.Gbar)
    qdd = d.Sdot * sp.Matrix(V) + d.S * vdot
    f_red = sp.lambdify(args_r, qdd, "numpy")
    f_S = sp.lambdify(list(Q) + list(V) + list(d.model.symbols), d.S * sp.Matrix(V), "numpy")
    rng = np.random.default_rng(7)
    defaults = [p.default for p in d.model.parameters]
    worst = 0.0
    for _ in range(20):
        q = list(rng.uniform(-1.2, 1.2, 5))
        v = list(rng.normal(0, 1.5, 2))
        p = list(np.array(defaults) * rng.uniform(0.5, 2, len(defaults)))
        t = list(rng.normal(0, 0.3, 2))
        qd = list(np.asarray(f_S(*q, *v, *p), dtype=float).ravel())
        M = np.asarray(fM(*q, *qd, *p, *t), dtype=float)
        F = np.asarray(fF(*q, *qd, *p, *t), dtype=float).ravel()
        sol = np.linalg.solve(M, F)
        qdd_lm = sol[5:10]
        qdd_red = np.asarray(f_red(*q, *v, *p, *t), dtype=float).ravel()
        worst = max(worst, np.max(np.abs(qdd_lm - qdd_red)) / max(1.0, np.max(np.abs(qdd_lm))))
    assert worst < 1e-9
