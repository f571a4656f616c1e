"""The kinematic loop alone, q̇ = S(q) v_c (the paper's Step 1, Eqs. 20-26)."""

from __future__ import annotations

import sympy as sp

from ..closedloop import Ctx, closed_loop, flat, named
from ..emit import Function
from .base import SPEED_GAIN, SPEED_LIMIT, Controller, Scheme

#: Gain names of the generated loop: the law's (Eq. 23 and its damping, §2.1) and the
#: saturation of its demand (``speed_limit``).
GAINS = ("C", "k", "eps", SPEED_GAIN)


def kinematic_function(cx: Ctx) -> Function:
    """``rhs_kinematic(y, fv, g, pc, pp)``: q̇ = Sₚ(q) v with v[LAW_V] = v_c, the rest 0 (Step 1)."""
    d = cx.d
    g = cx.gains(GAINS)
    vc, _, den = cx.law(g, limit=g[3])
    vc_named, vcs = named("vc", vc)
    v = sp.zeros(cx.nv, 1)
    v[d.law_v[0]], v[d.law_v[1]] = vcs[0], vcs[1]
    dq_named, dq = named("dq", cx.p(d.S) * v)
    args = cx.args("y", "fv", "g", "pc", "pp", gains=GAINS, q_only=True)
    nan = sp.Matrix([sp.nan] * cx.nu)
    zero = sp.zeros(cx.nv, 1)
    out = flat(dq, nan, zero, vcs, sp.Matrix([den]))
    doc = (
        "The kinematic loop alone, q' = S(q) v with the law's two velocities v_c (Eq. 26) and\n"
        "the other reduced velocities zero (the paper's Step 1).\n"
        "Returns [dy | tau (nan) | a (0) | vc | den]."
    )
    return closed_loop("rhs_kinematic", args, vc_named + dq_named, [], [], out, doc)


class Kinematic(Controller):
    """q̇ = S(q) v_c: the law's velocities imposed exactly (no dynamics; smooth, not stiff)."""

    name = "kinematic"
    gains = GAINS
    scheme = Scheme("smooth", "DOP853")
    tasks = ("path", "trajectory")
    settings = (SPEED_LIMIT,)

    def states(self, d) -> tuple[str, ...]:
        return ()

    def applies(self, d) -> bool:
        return True

    def functions(self, cx: Ctx) -> list[Function]:
        return [kinematic_function(cx)]


CONTROLLER = Kinematic()
