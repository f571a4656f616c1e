"""The adaptive sliding-mode controller of Eqs. (41)-(52), (57)-(58), and the pieces of its
set-valued implicit Euler step (bhq.engine.integrate.setvalued)."""

from __future__ import annotations

import sympy as sp

from ..closedloop import Ctx, closed_loop, flat, fully_actuated, named, p_hat_name, plant_stage
from ..emit import Arg, Function, Switch
from .base import SPEED_GAIN, Controller, Scheme, setting

#: Gain names of the generated loops: the law's, diag(r) (Eq. 41), diag(K) (Eq. 50), the
#: adaptation gain (Eq. 51), eta's coefficients (Eqs. 57-58), the boundary layer's width and
#: the saturation of the law's demand (``speed_limit``).
GAINS = ("C", "k", "eps", "r1", "r2", "K1", "K2", "gamma", "d1", "d2", "d3", "width", SPEED_GAIN)


def _smc_pieces(cx: Ctx):
    """The SMC's pieces (Eqs. 41-52, 57-58) in named stages."""
    d = cx.d
    g = cx.gains(GAINS)
    r = sp.diag(g[3], g[4])
    K = sp.diag(g[5], g[6])
    gamma, d1, d2, d3, width = g[7], g[8], g[9], g[10], g[11]
    L = cx.n_params
    xs = cx.states(2 + L)
    zd, Ph = xs[:2, :], xs[2:, :]
    z = sp.Matrix([cx.q[_coord_of(d, 0)], cx.q[_coord_of(d, 1)]])
    vc, dvc, den = cx.law(g, limit=g[12])
    vc_named, vcs = named("vc", vc)
    dvc_named, dvcs = named("dvc", dvc)
    e = z - zd
    de = cx.v - vcs
    s_named, s = named("s", de + r * e)
    zr = vcs - r * e
    dzr = dvcs - r * de
    phi = cx.regressor(zr, dzr)
    phi_named, phis = named("phi", sp.Matrix(list(phi)))
    phis_m = sp.Matrix(phi.rows, phi.cols, list(phis))
    fP_named, fP = named("fP", phis_m * Ph)
    eta_named, eta = named("eta", sp.Matrix([
        d1 + d2 * sp.sqrt(e[0] ** 2 + e[1] ** 2) + d3 * sp.sqrt(de[0] ** 2 + de[1] ** 2)
    ]))  # fmt: skip
    pieces = vc_named + dvc_named + s_named + phi_named + fP_named + eta_named
    return {
        "g": g, "K": K, "gamma": gamma, "width": width, "vcs": vcs, "den": den, "s": s,
        "phis": phis_m, "fP": fP, "eta": eta[0], "named": pieces, "Ph": Ph,
    }  # fmt: skip


def _coord_of(d, k: int) -> int:
    """Index into q of the coordinate whose rate is the law's k-th velocity."""
    rate = d.v[d.law_v[k]]
    return list(d.rates).index(rate)


def smc_function(cx: Ctx) -> Function:
    """``rhs_smc(y, fv, d, g, pc, pp)``: the adaptive sliding-mode law and the plant."""
    d = cx.d
    P = _smc_pieces(cx)
    s, K, eta = P["s"], P["K"], P["eta"]
    w = P["fP"] - K * s - eta * sp.Matrix([Switch(s[0], P["width"]), Switch(s[1], P["width"])])
    Bc = cx.c(d.Bbar)
    tau_named, tau = named("tau", Bc.LUsolve(w) if Bc != sp.eye(2) else w)
    r = cx.p(d.Bbar) * (tau - cx.d_sym) - cx.p(d.Vbar) * cx.v - cx.p(d.Gbar)
    solve_named, prog, a = plant_stage(cx, r)
    dq_named, dq = named("dq", cx.p(d.S) * cx.v)
    dP = -P["gamma"] * P["phis"].T * s
    out = flat(dq, a, P["vcs"], dP, tau, a, P["vcs"], sp.Matrix([P["den"]]), s)
    args = cx.args("y", "fv", "d", "g", "pc", "pp", gains=GAINS, n_states=2 + cx.n_params)
    doc = (
        "Adaptive sliding mode (Eqs. 41-52, 57-58) on the plant.  z = [beta, phi], z_d' = vc,\n"
        "e = z - z_d, s = (v - vc) + r e, z_r = vc - r e, z_r' = vc' - r (v - vc),\n"
        "tau = Bbar_c^-1 (phi(q, v, z_r, z_r') P_hat - K s - eta switch(s, width)),\n"
        "eta = d1 + d2 |e| + d3 |e'|, P_hat' = -gamma phi^T s; switch = sat(s/width), or sgn(s)\n"
        "for width = 0.  v' = a = Mbar_p^-1 (Bbar_p (tau - d) - Vbar_p v - Gbar_p) (no\n"
        "cancellation).  State y = [q | v | z_d | P_hat].  Returns [dy | tau | a | vc | den | s]."
    )
    return closed_loop(
        "rhs_smc", args, P["named"] + tau_named + dq_named, solve_named, prog, out, doc
    )


def _smc_step_args(cx: Ctx, with_sz: bool) -> tuple[Arg, ...]:
    base = cx.args("y", "fv", "d", "g", "pc", "pp", gains=GAINS, n_states=2 + cx.n_params)
    h = Arg("h", (sp.Symbol("h_step", positive=True),), "the step (s)")
    if not with_sz:
        return (*base, h)
    sz = Arg("sz", tuple(sp.symbols("sp1 sp2 zeta1 zeta2", real=True)), "s+ and zeta+ of the step")
    return (*base, h, sz)


def smc_implicit_function(cx: Ctx) -> Function:
    """``smc_implicit(y, fv, d, g, pc, pp, h)``: the inclusion G s⁺ + η ς⁺ = c of the
    set-valued implicit Euler step (bhq.engine.integrate.setvalued)."""
    d = cx.d
    P = _smc_pieces(cx)
    h = sp.Symbol("h_step", positive=True)
    Mp = cx.p(d.Mbar)
    f = -cx.p(d.Vbar) * cx.v - cx.p(d.Gbar) - cx.p(d.Bbar) * cx.d_sym
    Bp, Bc = cx.p(d.Bbar), cx.c(d.Bbar)
    T = Bc * Bp.inv() if Bp != sp.eye(2) else Bc
    A_named, A = named("A", sp.Matrix(list(T * Mp / h)))
    Am = sp.Matrix(2, 2, list(A))
    G = Am + P["K"]
    c = Am * P["s"] + P["fP"] + T * f
    out = flat(sp.Matrix(list(G)), c, sp.Matrix([P["eta"]]))
    doc = (
        "The set-valued implicit Euler step of the SMC (bhq.engine.integrate.setvalued): with\n"
        "T = Bbar_c Bbar_p^-1 and f = -Vbar_p v - Gbar_p - Bbar_p d, the step's inclusion is\n"
        "G s+ + eta zeta+ = c, G = T Mbar_p / h + K, c = T Mbar_p s / h + phi P_hat + T f,\n"
        "zeta+ in Sgn(s+) (or sat(s+/width)).  Returns [G (4, row-major) | c (2) | eta]."
    )
    return closed_loop(
        "smc_implicit", _smc_step_args(cx, False), P["named"] + A_named, [], [], out, doc
    )


def smc_advance_function(cx: Ctx) -> Function:
    """``smc_advance(y, fv, d, g, pc, pp, h, sz)``: the state after the step, given s⁺, ς⁺."""
    d = cx.d
    P = _smc_pieces(cx)
    sz = _smc_step_args(cx, True)[-1].symbols
    h = sp.Symbol("h_step", positive=True)
    sn = sp.Matrix(sz[:2])
    zeta = sp.Matrix(sz[2:])
    Bc = cx.c(d.Bbar)
    w = P["fP"] - P["K"] * sn - P["eta"] * zeta
    tau = Bc.LUsolve(w) if Bc != sp.eye(2) else w
    vn_named, vn = named("vn", cx.v + sn - P["s"])
    qn = cx.q + h * cx.p(d.S) * vn
    xs = cx.states(2 + cx.n_params)
    zdn = xs[:2, :] + h * P["vcs"]
    Phn = P["Ph"] - h * P["gamma"] * P["phis"].T * sn
    out = flat(qn, vn, zdn, Phn, tau)
    doc = (
        "The state after the SMC's implicit step, given its s+ and zeta+: v+ = v + s+ - s,\n"
        "q+ = q + h S_p(q) v+, z_d+ = z_d + h vc, P_hat+ = P_hat - h gamma phi^T s+, and the\n"
        "torque applied over the step tau = Bbar_c^-1 (phi P_hat - K s+ - eta zeta+).\n"
        "Returns [y+ | tau]."
    )
    return closed_loop(
        "smc_advance", _smc_step_args(cx, True), P["named"] + vn_named, [], [], out, doc
    )


class SMC(Controller):
    """The adaptive sliding mode: a set-valued loop with the exact sgn(s), a stiff one with a
    boundary layer."""

    name = "smc"
    gains = GAINS
    # With the exact sgn the loop is a differential inclusion: the set-valued implicit Euler
    # step (bhq.engine.integrate.setvalued) integrates it.  Measured: DOP853 does not finish
    # 0.1 s in 2 minutes, Radau and LSODA stall, BDF fails at t = 3e-5 s: once the loop
    # slides, sgn(s) switches at every step.  With a boundary layer (width > 0) the loop is
    # smooth but stiff, rates up to eta/(width Mbar) ~ 1e6 1/s: Radau.
    scheme = Scheme(
        "set-valued", "set-valued", smoothed_by="width", smoothed=Scheme("stiff", "Radau"),
        functions={"implicit": "smc_implicit", "advance": "smc_advance"},
        settings={"step": "smc_h", "step_reach": "smc_h_reach", "check_tol": "smc_tol",
                  "check_rtol": "smc_rtol"},
    )  # fmt: skip
    tasks = ("path", "trajectory")
    settings = (
        setting("boundary_layer", None, "float", "rad/s", "SMC: replace sgn(s) by sat(s/EPS); 0 "
                "or absent: the exact sgn", "nonneg"),
        setting("gamma", 1.0, "float", "-", "SMC adaptation gain, dP/dt = -gamma phi^T s (Eq. 51)",
                "positive"),
        setting("smc_K", (1.0, 1.0), "vec", "N m s", "SMC gain diag(K), Eq. (50)", "positive_all",
                length=2),
        setting("smc_r", (1.0, 1.0), "vec", "1/s", "SMC surface slope diag(r), s = de + r e "
                "(Eq. 41)", "positive_all", length=2),
        setting("d1", 10.0, "float", "N m", "SMC eta = d1 + d2|e| + d3|de| (Eqs. 57-58); d1 > 0",
                "positive"),
        setting("d2", 10.0, "float", "N m/rad", "SMC eta coefficient of |e|", "nonneg"),
        setting("d3", 10.0, "float", "N m s/rad", "SMC eta coefficient of |de|", "nonneg"),
        setting("P0", None, "vec", "", "SMC initial estimate P_hat(0), one value per P_NAMES of "
                "the model; default: zeros", "finite_all", commands=("sim",)),
        setting("smc_h", 1e-2, "float", "s", "set-valued scheme: step while sliding", "positive",
                commands=("sim",)),
        setting("smc_h_reach", 2e-5, "float", "s", "set-valued scheme: step while reaching the "
                "surface", "positive", commands=("sim",)),
        setting("smc_tol", 1e-3, "float", "", "SMC step check: final states agree within this",
                "positive", commands=("sweep",)),
        setting("smc_rtol", 2e-2, "float", "-", "SMC step check: relative change of P_hat, "
                "max|tau|, RMS e_p", "positive", commands=("sweep",)),
    )  # fmt: skip
    gain_sources = {
        "r1": ("smc_r", 0), "r2": ("smc_r", 1), "K1": ("smc_K", 0), "K2": ("smc_K", 1),
        "gamma": ("gamma", None), "d1": ("d1", None), "d2": ("d2", None), "d3": ("d3", None),
        "width": ("boundary_layer", None),
    }  # fmt: skip

    def states(self, d) -> tuple[str, ...]:
        return ("zd1", "zd2", *(p_hat_name(str(e)) for e in d.regressor.P))

    def applies(self, d) -> bool:
        return fully_actuated(d)

    def functions(self, cx: Ctx) -> list[Function]:
        return [smc_function(cx), smc_implicit_function(cx), smc_advance_function(cx)]


CONTROLLER = SMC()
