"""The parts every closed loop is written with (the loops themselves: :mod:`bhq.codegen.loops`).

A controller (:class:`bhq.codegen.controllers.base.Controller`) writes its law on a
:class:`Ctx`: the model's derivation with its parameters renamed twice, once for the
controller (``<p>_c``) and once for the plant (``<p>_p``), so that a model error is two
parameter vectors.  The plant's part of every loop is the same stage: the acceleration
a = M̄ₚ⁻¹ r of a residual force r, solved by an LDLᵀ factorisation written out on the
entries of M̄ₚ (:func:`plant_stage`; M̄ₚ is symmetric positive definite, proved), so it is
exact in structure and costs O(n_v³) flops.  :func:`closed_loop` assembles the named
stages and the flat output column into one generated :class:`~bhq.codegen.emit.Function`.
"""

from __future__ import annotations

import re

import sympy as sp

from .emit import Arg, Function
from .laws import FV, REF
from .laws import GAINS as LAW_GAINS

__all__ = [
    "TASKS",
    "Ctx",
    "ldl_solve",
    "plant_stage",
    "plant_function",
    "named",
    "flat",
    "closed_loop",
    "fully_actuated",
    "p_hat_name",
    "speed_limited",
]

#: The tasks a closed loop can be generated for: the paper's path following (the law of
#: Eqs. 20-26 on fv) and trajectory tracking (:func:`bhq.codegen.laws.derive_tracking_law`
#: on ref); the latter's functions are named ``<name>_traj``.
TASKS = ("path", "trajectory")


def ldl_solve(M: sp.Matrix, r: sp.Matrix) -> tuple[list, sp.Matrix]:
    """x = M⁻¹ r by M = L D Lᵀ, on placeholder symbols.

    Returns ``(stages, x)``: the program (one stage of (symbol, expr) assignments
    over the entries of ``M`` and ``r``) and the solution in its symbols.
    """
    n = M.rows
    prog: list[tuple[sp.Symbol, sp.Expr]] = []
    L = sp.eye(n)
    Dg = [sp.S.Zero] * n
    for j in range(n):
        dj = M[j, j] - sum(L[j, k] ** 2 * Dg[k] for k in range(j))
        Dg[j] = sp.Symbol(f"_ldl_d{j}")
        prog.append((Dg[j], dj))
        for i in range(j + 1, n):
            lij = (M[i, j] - sum(L[i, k] * L[j, k] * Dg[k] for k in range(j))) / Dg[j]
            L[i, j] = sp.Symbol(f"_ldl_l{i}{j}")
            prog.append((L[i, j], lij))
    z = [sp.S.Zero] * n
    for i in range(n):
        z[i] = sp.Symbol(f"_ldl_z{i}")
        prog.append((z[i], r[i] - sum(L[i, k] * z[k] for k in range(i))))
    x = [sp.S.Zero] * n
    for i in reversed(range(n)):
        x[i] = sp.Symbol(f"_ldl_x{i}")
        prog.append((x[i], z[i] / Dg[i] - sum(L[k, i] * x[k] for k in range(i + 1, n))))
    return prog, sp.Matrix(x)


def p_hat_name(name: str) -> str:
    """CSV-safe state name of P̂ for a regressor parameter (``R**2*m`` → ``P_hat_R2_m``)."""
    slug = re.sub(r"\*\*", "", name)
    slug = re.sub(r"[^A-Za-z0-9]+", "_", slug).strip("_")
    return f"P_hat_{slug or 'p'}"


class Ctx:
    """The model's objects with the controller's and the plant's parameter symbols.

    ``task``: ``"path"`` (the law's input is fv) or ``"trajectory"`` (ref): a controller
    written on :meth:`law` and ``args("fv", ...)`` serves both unchanged.
    """

    def __init__(self, d, task: str = "path") -> None:
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; tasks: {', '.join(TASKS)}")
        self.d = d
        self.task = task
        par = d.model.symbols
        self.pc = tuple(sp.Symbol(f"{s.name}_c", real=True) for s in par)
        self.pp = tuple(sp.Symbol(f"{s.name}_p", real=True) for s in par)
        self.to_c = dict(zip(par, self.pc, strict=True))
        self.to_p = dict(zip(par, self.pp, strict=True))
        self.q = sp.Matrix(d.coordinates)
        self.v = sp.Matrix(d.v)
        self.nq, self.nv, self.nu = len(d.coordinates), len(d.v), d.Bbar.cols
        self.fv = FV if task == "path" else REF
        self.d_sym = sp.Matrix(sp.symbols(f"dist1:{self.nu + 1}", real=True))

    def c(self, e):
        """``e`` with the controller's parameters."""
        return e.xreplace(self.to_c)

    def p(self, e):
        """``e`` with the plant's parameters."""
        return e.xreplace(self.to_p)

    @staticmethod
    def gains(names: tuple[str, ...]) -> sp.Matrix:
        """The gain vector ``g`` of a controller with these gain names, as symbols ``g_<name>``."""
        return sp.Matrix([sp.Symbol(f"g_{n}", real=True) for n in names])

    def regressor(self, zr, dzr, plant: bool = False) -> sp.Matrix:
        """φ(q, v, z_r, ż_r) of Property 3 at the given reference velocities, with the
        controller's parameters (or the plant's): φ holds the floor's angles (a slope)."""
        d = self.d
        sub = dict(zip(d.zr, zr, strict=True)) | dict(zip(d.dzr, dzr, strict=True))
        phi = d.regressor.phi.xreplace(sub)
        return self.p(phi) if plant else self.c(phi)

    def law(self, g, limit: sp.Expr | None = None) -> tuple[sp.Matrix, sp.Matrix, sp.Expr]:
        """v_c, v̇_c (controller's parameters) and the denominator, of the task's law;
        with ``limit`` (a gain, m/s; 0: none) the demand saturated by :func:`speed_limited`."""
        law = self.d.law if self.task == "path" else self.d.tracking
        sub = dict(zip(LAW_GAINS, g[:3], strict=True))
        vc, dvc = self.c(law.vc.xreplace(sub)), self.c(law.dvc.xreplace(sub))
        if limit is not None:
            vc, dvc = speed_limited(vc, dvc, self.c(self.d.model.radius), limit)
        return vc, dvc, self.c(law.denominator)

    def args(
        self, *names: str, gains: tuple[str, ...] = (), n_states: int = 0, q_only: bool = False
    ) -> tuple[Arg, ...]:
        """The named arguments of a generated loop.

        ``gains``: the controller's gain names (the vector ``g``); ``n_states``: its own
        states, after q and v in ``y``; ``q_only``: ``y`` is q alone (the kinematic loop).
        """
        ys = tuple(self.q) + tuple(self.v)
        extra = tuple(sp.Symbol(f"xc{i}", real=True) for i in range(n_states))
        table = {
            "y": Arg("y", tuple(self.q) if q_only else ys + extra, "state"),
            "fv": Arg("fv", self.fv, "path [f, f_x, f_y, f_xx, f_xy, f_yy] at (x, y)")
            if self.task == "path"
            else Arg("ref", self.fv, "reference [xd, yd, dxd, dyd, ddxd, ddyd] at t"),
            "d": Arg("d", tuple(self.d_sym), "disturbance on the inputs (N m)"),
            "g": Arg("g", tuple(self.gains(gains)), "gains, see GAINS"),
            "pc": Arg("pc", self.pc, "the controller's parameters"),
            "pp": Arg("pp", self.pp, "the plant's parameters"),
            "dP": Arg(
                "dP", tuple(sp.symbols(f"dP1:{self.n_params + 1}", real=True)), "P(pc) - P(pp)"
            ),  # fmt: skip
            "tau": Arg("tau", tuple(sp.symbols(f"u1:{self.nu + 1}", real=True)), "input (N m)"),
        }
        return tuple(table[n] for n in names)

    @property
    def n_params(self) -> int:
        """L, the number of entries of the regressor's parameter vector P."""
        return self.d.regressor.P.rows

    @staticmethod
    def states(n: int) -> sp.Matrix:
        """The controller's ``n`` own states as symbols ``xc0 … xc<n-1>``."""
        return sp.Matrix(sp.symbols(f"xc0:{n}", real=True)) if n else sp.zeros(0, 1)


def speed_limited(vc: sp.Matrix, dvc: sp.Matrix, radius: sp.Expr, limit: sp.Expr):
    """(w_c, ẇ_c): the law's demand v_c scaled so that the rolling speed R |v_c| stays at
    most ``limit`` (m/s), its direction kept; ``limit`` = 0 (the setting absent) leaves
    it unchanged, bit for bit.

    With L = ``limit``, ρ = R |v_c| and o = 1 − sgn L (1 without a limit, else 0),
    σ = 1 − sgn(L) max(0, ρ − L) / max(ρ, L, o): min(1, L / ρ) for L > 0 and exactly 1
    for L = 0; w_c = σ v_c.  Written with sgn and max only (no branch, so both emitted
    forms and the compiled kernels take it) and never divided by zero (a robot at rest
    has ρ = 0: the denominators are at least L, or 1 without a limit).  Its derivative
    along the motion is the exact one of the form used: ẇ_c = σ (v̇_c − a v_c (v_c · v̇_c)
    / |v_c|²), a = sgn(L) sgn(max(0, ρ − L)) = 1 where the limit acts and 0 elsewhere
    (there |v_c|² > (L/R)², the floor of its denominator).  R |v_c| bounds the contact
    point's speed R √(β̇² + cos²β φ̇²) of the commanded velocities.
    """
    n2 = sum(e**2 for e in vc)
    rho = radius * sp.sqrt(n2)
    on = sp.sign(limit)
    off = 1 - on
    over = sp.Max(0, rho - limit)
    sigma = 1 - on * over / sp.Max(rho, limit, off)
    active = on * sp.sign(over)
    proj = sum(a * b for a, b in zip(vc, dvc, strict=True)) / sp.Max(n2, (limit / radius) ** 2, off)
    return sigma * vc, sigma * (dvc - active * proj * vc)


def plant_stage(cx: Ctx, r: sp.Matrix):
    """(stages, a): a = M̄ₚ⁻¹ r as an LDLᵀ program over named entries of M̄ₚ and r."""
    Mp = cx.p(cx.d.Mbar)
    n = cx.nv
    mp = sp.Matrix(n, n, lambda i, j: sp.Symbol(f"_m{min(i, j)}{max(i, j)}"))
    rr = sp.Matrix([sp.Symbol(f"_r{i}") for i in range(n)])
    named = [(mp[i, j], Mp[i, j]) for i in range(n) for j in range(i, n)]
    named += [(rr[i], r[i]) for i in range(n)]
    prog, a = ldl_solve(mp, rr)
    return named, prog, a


def flat(*parts: sp.Matrix) -> sp.Matrix:
    """The parts stacked into one output column."""
    return sp.Matrix.vstack(*[sp.Matrix(p) for p in parts])


def named(prefix: str, exprs: sp.Matrix):
    """(assignments, symbols): each entry of ``exprs`` named ``_<prefix><i>``."""
    names = sp.Matrix([sp.Symbol(f"_{prefix}{i}") for i in range(len(exprs))])
    return list(zip(names, exprs, strict=True)), names


def closed_loop(name, args, outputs_named, extra_named, solve_prog, outputs, doc):
    """A flat closed-loop Function: stage 1 = every named expression, stage 2 = the solve."""
    stages = [tuple(outputs_named + extra_named)]
    if solve_prog:
        stages.append(tuple(solve_prog))
    return Function(name, args, outputs, doc, stages=tuple(stages), flat=True)


def plant_function(cx: Ctx) -> Function:
    """``plant(y, tau, d, pp)``: the open loop, q̇ = Sₚ v, v̇ = M̄ₚ⁻¹(B̄ₚ(τ − d) − V̄ₚ v − Ḡₚ)."""
    d = cx.d
    tau = sp.Matrix(cx.args("tau")[0].symbols)
    r = cx.p(d.Bbar) * (tau - cx.d_sym) - cx.p(d.Vbar) * cx.v - cx.p(d.Gbar)
    dq_named, dq = named("dq", cx.p(d.S) * cx.v)
    nm, prog, a = plant_stage(cx, r)
    y = sp.Matrix(tuple(cx.q) + tuple(cx.v))
    args = (Arg("y", tuple(y), "state [q | v]"), *cx.args("tau", "d", "pp"))
    doc = (
        "The open loop (Eq. 38): q' = S(q) v, v' = Mbar^-1 (Bbar (tau - d) - Vbar v - Gbar),\n"
        "with the plant's parameters.  Returns [dy | a] with a = v'."
    )
    return closed_loop("plant", args, dq_named, nm, prog, flat(dq, a, a), doc)


def fully_actuated(d) -> bool:
    """The paper's controllers need two reduced velocities, both commanded by the law, and a
    square input matrix."""
    return len(d.v) == 2 and d.law_v == (0, 1) and d.Bbar.shape == (2, 2)
