"""The computed-torque ("PD") controller of Eqs. (27)-(29) on the plant."""

from __future__ import annotations

import sympy as sp

from ..emit import Function
from ..loops import Controller, Ctx, closed_loop, flat, fully_actuated, named, plant_stage


def pd_function(cx: Ctx) -> Function:
    """``rhs_pd(y, fv, d, g, pc, pp, dP)``: computed torque, Eqs. (27)-(29), and the plant."""
    d = cx.d
    g = cx.gains("pd")
    Kv, Kt = sp.diag(g[3], g[4]), sp.diag(g[5], g[6])
    eps = cx.states(2)
    vc, dvc, den = cx.law(g)
    vc_named, vcs = named("vc", vc)
    dvc_named, dvcs = named("dvc", dvc)
    u_named, u = named("u", dvcs + Kv * (vcs - cx.v))
    w = cx.c(d.Mbar) * u + cx.c(d.Vbar) * cx.v + cx.c(d.Gbar)
    Bc = cx.c(d.Bbar)
    tc_named, tc = named("tc", Bc.LUsolve(w) if Bc != sp.eye(2) else w)
    dP = sp.Matrix(cx.args("dP")[0].symbols)
    if not (d.Bbar.free_symbols & set(d.model.symbols)):
        # Exact form of the uncancelled force (module docstring): zero for an exact model.
        r = cx.regressor(cx.v, u) * dP + d.Bbar * (eps - cx.d_sym)
    else:
        tau_ = tc + eps
        r = cx.p(d.Bbar) * (tau_ - cx.d_sym) - (
            cx.p(d.Mbar) * u + cx.p(d.Vbar) * cx.v + cx.p(d.Gbar)
        )
    solve_named, prog, a = plant_stage(cx, r)
    dq_named, dq = named("dq", cx.p(d.S) * cx.v)
    out = flat(dq, u + a, -Kt * eps, tc + eps, a, vcs, sp.Matrix([den]))
    args = cx.args("y", "fv", "d", "g", "pc", "pp", "dP", ctrl="pd", n_states=2)
    doc = (
        "Computed torque (the paper's PD, Eqs. 27-29) on the plant.  u = vc' + Kv (vc - v),\n"
        "tau_c = Bbar_c^-1 (Mbar_c u + Vbar_c v + Gbar_c), tau = tau_c + eps, eps' = -Ktau eps\n"
        "(Eq. 29 in the eps = tau - tau_c form); v' = u + a, a = Mbar_p^-1 r with\n"
        "r = phi(q, v, v, u) dP + Bbar (eps - d) (zero for an exact model).\n"
        "State y = [q | v | eps]. Returns [dy | tau | a | vc | den]."
    )
    return closed_loop("rhs_pd", args, vc_named + dvc_named + u_named + tc_named + dq_named,
                     solve_named, prog, out, doc)  # fmt: skip


CONTROLLER = Controller(
    name="pd",
    gains=("C", "k", "eps", "Kv1", "Kv2", "Ktau1", "Ktau2"),
    states=lambda d: ("eps1", "eps2"),
    applies=fully_actuated,
    functions=lambda cx: [pd_function(cx)],
    tasks=("path", "trajectory"),
)
