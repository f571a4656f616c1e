"""The computed-torque ("PD") controller of Eqs. (27)-(29) on the plant."""

from __future__ import annotations

import sympy as sp

from ..closedloop import Ctx, closed_loop, flat, fully_actuated, named, plant_stage
from ..emit import Function
from .base import SPEED_GAIN, Controller, Scheme, setting

#: Gain names of the generated loop: the law's, then diag(K_v) (Eq. 28), diag(K_tau) (Eq. 29)
#: and the saturation of the law's demand (``speed_limit``).
GAINS = ("C", "k", "eps", "Kv1", "Kv2", "Ktau1", "Ktau2", SPEED_GAIN)


def pd_function(cx: Ctx) -> Function:
    """``rhs_pd(y, fv, d, g, pc, pp, dP)``: computed torque, Eqs. (27)-(29), and the plant."""
    d = cx.d
    g = cx.gains(GAINS)
    Kv, Kt = sp.diag(g[3], g[4]), sp.diag(g[5], g[6])
    eps = cx.states(2)
    vc, dvc, den = cx.law(g, limit=g[7])
    vc_named, vcs = named("vc", vc)
    dvc_named, dvcs = named("dvc", dvc)
    u_named, u = named("u", dvcs + Kv * (vcs - cx.v))
    w = cx.c(d.Mbar) * u + cx.c(d.Vbar) * cx.v + cx.c(d.Gbar)
    Bc = cx.c(d.Bbar)
    tc_named, tc = named("tc", Bc.LUsolve(w) if Bc != sp.eye(2) else w)
    dP = sp.Matrix(cx.args("dP")[0].symbols)
    if not (d.Bbar.free_symbols & set(d.model.symbols)):
        # Exact form of the uncancelled force (module docstring): zero for an exact model.
        # φ_c P_c − φ_p P_p: φ_c − φ_p is zero except in the gravity columns of a slope, where
        # the controller's floor may differ from the plant's
        phi_c = cx.regressor(cx.v, u)
        slope_error = (phi_c - cx.regressor(cx.v, u, plant=True)) * cx.p(d.regressor.P)
        r = phi_c * dP + slope_error + d.Bbar * (eps - cx.d_sym)
    else:
        tau_ = tc + eps
        r = cx.p(d.Bbar) * (tau_ - cx.d_sym) - (
            cx.p(d.Mbar) * u + cx.p(d.Vbar) * cx.v + cx.p(d.Gbar)
        )
    solve_named, prog, a = plant_stage(cx, r)
    dq_named, dq = named("dq", cx.p(d.S) * cx.v)
    out = flat(dq, u + a, -Kt * eps, tc + eps, a, vcs, sp.Matrix([den]))
    args = cx.args("y", "fv", "d", "g", "pc", "pp", "dP", gains=GAINS, n_states=2)
    doc = (
        "Computed torque (the paper's PD, Eqs. 27-29) on the plant.  u = vc' + Kv (vc - v),\n"
        "tau_c = Bbar_c^-1 (Mbar_c u + Vbar_c v + Gbar_c), tau = tau_c + eps, eps' = -Ktau eps\n"
        "(Eq. 29 in the eps = tau - tau_c form); v' = u + a, a = Mbar_p^-1 r with\n"
        "r = phi(q, v, v, u) dP + Bbar (eps - d) (zero for an exact model).\n"
        "State y = [q | v | eps]. Returns [dy | tau | a | vc | den]."
    )
    return closed_loop("rhs_pd", args, vc_named + dvc_named + u_named + tc_named + dq_named,
                     solve_named, prog, out, doc)  # fmt: skip


class PD(Controller):
    """Computed torque with a first-order torque filter: smooth and not stiff (its rates are
    the gains, 5-20 1/s)."""

    name = "pd"
    gains = GAINS
    scheme = Scheme("smooth", "DOP853")
    tasks = ("path", "trajectory")
    settings = (
        setting("Kv", (5.0, 5.0), "vec", "1/s", "PD velocity gains diag(K_v), Eq. (28)",
                "positive_all", length=2),
        setting("Ktau", (10.0, 20.0), "vec", "1/s", "PD torque filter rates diag(K_tau), Eq. (29)",
                "positive_all", length=2),
    )  # fmt: skip
    gain_sources = {"Kv1": ("Kv", 0), "Kv2": ("Kv", 1), "Ktau1": ("Ktau", 0), "Ktau2": ("Ktau", 1)}

    def states(self, d) -> tuple[str, ...]:
        return ("eps1", "eps2")

    def applies(self, d) -> bool:
        return fully_actuated(d)

    def functions(self, cx: Ctx) -> list[Function]:
        return [pd_function(cx)]


CONTROLLER = PD()
