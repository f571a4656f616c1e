"""The closed loops: each controller's law together with the plant, written once, symbolically.

Every law of the project lives here, as SymPy expressions over the model's derivation,
and is generated into the model's module as a *closed-loop function*: a batch function
on arrays with a leading batch axis and a scalar function ``<name>_1`` on plain floats
that returns a tuple (nothing packed into arrays), both from one CSE.  ``bhq sim`` and
``bhq sweep`` call the same generated functions; the run time writes no law.

State and arguments (n_q coordinates, n_v reduced velocities, n_u inputs, L regressor
parameters):

``y``   the state: ``[q | v | controller states]`` (kinematic loop: ``[q]``);
``fv``  the path at the contact point, ``[f, f_x, f_y, f_xx, f_xy, f_yy]`` (Eq. 19); in the
        trajectory-tracking variants (``<name>_traj``) the reference at t,
        ``ref = [x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d]`` (docs/tracking.md);
``d``   a disturbance on the inputs (N m): the plant sees B̄ (τ − d), so for the
        paper's models (B̄ = I₂) it is the τ_d of Eq. (38);
``g``   the controller's gains (names in ``GAINS[controller]`` of the module);
``pc``, ``pp``  the controller's and the plant's parameter vectors (they differ under
        model error);
``dP``  P(pc) − P(pp) (PD only, see below).

Outputs (one flat column): ``dy`` (the state's derivative), ``tau`` (n_u), ``a`` (n_v,
the acceleration the plant adds to what the controller imposes; below), ``vc`` (the
law's two velocities, Eq. 26), ``den`` (the law's normalised singular-set measure) and,
for the SMC, ``s`` (2).

The plant (Eq. 38) is M̄ₚ v̇ + V̄ₚ v + Ḡₚ = B̄ₚ (τ − d) with the plant's parameters.  A
controller that cancels the model imposes an acceleration u; the plant adds
a = M̄ₚ⁻¹ r, r = B̄ₚ(τ − d) − M̄ₚ u − V̄ₚ v − Ḡₚ, the part it did not cancel, so
v̇ = u + a is the plant for any u.  For the PD law (Eqs. 27-29) with τ = B̄꜀⁻¹(M̄꜀ u +
V̄꜀ v + Ḡ꜀) + ε and a parameter-free B̄, the regressor identity (Property 3) gives
exactly r = φ(q, v, z_r = v, ż_r = u)·(P꜀ − Pₚ) + B̄(ε − d): with an exact model, no
disturbance and ε = 0, r is zero to the last bit and v̇ = u even where M̄ is singular (the
``ball`` model's gimbal lock, M̄₂₂ = θ cos²β), which the run time detects by a ≠ 0.  The
solve M̄ₚ⁻¹ r is an LDLᵀ factorisation written out on the entries of M̄ₚ (symmetric
positive definite, proved), so it is exact in structure and costs O(n_v³) flops.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import sympy as sp

from .emit import Arg, Function
from .emit import fuse as emit_fuse

__all__ = [
    "Controller",
    "Ctx",
    "controllers_of",
    "gain_names",
    "state_names",
    "task_names",
    "TASKS",
    "loop_functions",
    "fused_functions",
    "fused_name",
    "ldl_solve",
    "plant_stage",
    "named",
    "flat",
    "closed_loop",
    "fully_actuated",
    "p_hat_name",
]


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
    import re

    slug = re.sub(r"\*\*", "", name)
    slug = re.sub(r"[^A-Za-z0-9]+", "_", slug).strip("_")
    return f"P_hat_{slug or 'p'}"


#: The tasks a closed loop can be generated for: the paper's path following (the law of
#: Eqs. 20-26 on fv) and trajectory tracking (:func:`bhq.codegen.laws.derive_tracking_law`
#: on ref); the latter's functions are named ``<name>_traj``.
TASKS = ("path", "trajectory")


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
        from .laws import FV, REF

        self.fv = FV if task == "path" else REF
        self.d_sym = sp.Matrix(sp.symbols(f"dist1:{self.nu + 1}", real=True))

    def c(self, e):
        return e.xreplace(self.to_c)

    def p(self, e):
        return e.xreplace(self.to_p)

    def gains(self, ctrl: str) -> sp.Matrix:
        names = next(c.gains for c in _registry() if c.name == ctrl)
        return sp.Matrix([sp.Symbol(f"g_{n}", real=True) for n in names])

    def regressor(self, zr, dzr) -> sp.Matrix:
        d = self.d
        sub = dict(zip(d.zr, zr, strict=True)) | dict(zip(d.dzr, dzr, strict=True))
        return d.regressor.phi.xreplace(sub)

    def law(self, g) -> tuple[sp.Matrix, sp.Matrix, sp.Expr]:
        """v_c, v̇_c (controller's parameters) and the denominator, of the task's law."""
        law = self.d.law if self.task == "path" else self.d.tracking
        from .laws import GAINS

        sub = dict(zip(GAINS, g[:3], strict=True))
        return (
            self.c(law.vc.xreplace(sub)),
            self.c(law.dvc.xreplace(sub)),
            self.c(law.denominator),
        )

    def args(self, *names: str, ctrl: str | None = None, n_states: int = 0) -> tuple[Arg, ...]:
        ys = tuple(self.q) + tuple(self.v)
        extra = tuple(sp.Symbol(f"xc{i}", real=True) for i in range(n_states))
        table = {
            "y": Arg("y", ys + extra if ctrl != "kinematic" else tuple(self.q), "state"),
            "fv": Arg("fv", self.fv, "path [f, f_x, f_y, f_xx, f_xy, f_yy] at (x, y)")
            if self.task == "path"
            else Arg("ref", self.fv, "reference [xd, yd, dxd, dyd, ddxd, ddyd] at t"),
            "d": Arg("d", tuple(self.d_sym), "disturbance on the inputs (N m)"),
            "g": Arg("g", tuple(self.gains(ctrl)) if ctrl else (), "gains, see GAINS"),
            "pc": Arg("pc", self.pc, "the controller's parameters"),
            "pp": Arg("pp", self.pp, "the plant's parameters"),
            "dP": Arg("dP", tuple(sp.symbols(f"dP1:{self._L() + 1}", real=True)), "P(pc) - P(pp)"),
            "tau": Arg("tau", tuple(sp.symbols(f"u1:{self.nu + 1}", real=True)), "input (N m)"),
        }
        return tuple(table[n] for n in names)

    def _L(self) -> int:
        return self.d.regressor.P.rows

    def states(self, n: int) -> sp.Matrix:
        return sp.Matrix(sp.symbols(f"xc0:{n}", real=True)) if n else sp.zeros(0, 1)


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
    return sp.Matrix.vstack(*[sp.Matrix(p) for p in parts])


def named(prefix: str, exprs: sp.Matrix):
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


@dataclass(frozen=True)
class Controller:
    """A controller the code generator knows (one module of :mod:`bhq.codegen.controllers`).

    Attributes
    ----------
    name : str
        ``--controller`` name; its closed loop is generated as ``rhs_<name>``.
    gains : tuple of str
        The names of its gain vector ``g`` (the run time maps them to settings).
    states : callable(Derivation) -> tuple of str
        Its own states, after q and v in the state vector.
    applies : callable(Derivation) -> bool
        Whether the model can carry it (e.g. the PD law needs a fully actuated model).
    functions : callable(Ctx) -> list of Function
        The generated functions: ``rhs_<name>`` first, then any helpers.
    tasks : tuple of str
        The tasks of :data:`TASKS` it is generated for; for ``"trajectory"`` its
        functions are generated again from a ``Ctx(d, "trajectory")``, named ``<name>_traj``.
    """

    name: str
    gains: tuple[str, ...]
    states: Callable[[Any], tuple[str, ...]]
    applies: Callable[[Any], bool]
    functions: Callable[[Ctx], list[Function]]
    tasks: tuple[str, ...] = ("path",)


def _registry() -> tuple[Controller, ...]:
    from .controllers import REGISTRY

    return REGISTRY


def controllers_of(d) -> tuple[str, ...]:
    """The controllers whose closed loops the model's module carries."""
    return tuple(c.name for c in _registry() if c.applies(d))


def gain_names(d) -> dict[str, tuple[str, ...]]:
    """Each carried controller's gain names."""
    return {c.name: c.gains for c in _registry() if c.applies(d)}


def state_names(d) -> dict[str, tuple[str, ...]]:
    """Each carried controller's own states, after q and v in the state vector."""
    return {c.name: tuple(c.states(d)) for c in _registry() if c.applies(d)}


def task_names(d) -> dict[str, tuple[str, ...]]:
    """Each carried controller's tasks (``trajectory`` only where the model has the law)."""
    return {
        c.name: tuple(t for t in c.tasks if t == "path" or d.tracking is not None)
        for c in _registry()
        if c.applies(d)
    }


_TRAJ_NOTE = (
    "Trajectory-tracking variant (docs/tracking.md): the law's input is ref = [xd, yd, dxd,\n"
    "dyd, ddxd, ddyd] at t and vc is the tracking law vc_traj; den is 2 det J / |J|_F^2.\n\n"
)


def _traj_variant(fn: Function) -> Function:
    from dataclasses import replace

    return replace(fn, name=f"{fn.name}_traj", doc=_TRAJ_NOTE + fn.doc)


def loop_functions(d) -> list[Function]:
    """Every closed-loop function of the model: the open loop, then each carried controller's,
    then the trajectory-tracking variants (the same controller code on the other law)."""
    cx = Ctx(d)
    fns = [plant_function(cx)]
    for c in _registry():
        if c.applies(d):
            fns += c.functions(cx)
    tasks = task_names(d)
    ct = Ctx(d, "trajectory")
    for c in _registry():
        if "trajectory" in tasks.get(c.name, ()):
            fns += [_traj_variant(f) for f in c.functions(ct)]
    return fns


def fused_name(name: str, path: str) -> str:
    """Name of the closed loop ``name`` fused with the built-in path ``path``
    (``rhs_pd__parabola``; ``circle-line`` → ``circle_line``)."""
    return f"{name}__{path.replace('-', '_')}"


def fused_functions(fns: list[Function]) -> list[Function]:
    """Every closed loop that takes the path (an ``fv`` argument), fused with each built-in path.

    ``<name>__<path>`` takes the arguments of ``<name>`` without ``fv`` and computes the
    path's derivatives [f, f_x, f_y, f_xx, f_xy, f_yy] (Eq. 19) at the state's (x, y) itself,
    in one CSE with the plant and the law (:func:`bhq.codegen.emit.fuse`): one function of
    plain floats per model, controller and path, nothing packed in between.  Any
    controller's loop gets its fused forms (nothing here names a controller).
    """
    from .paths import BUILTIN_PATHS, derivatives

    out = []
    for p in BUILTIN_PATHS:
        if p.segments:  # a path made of pieces: its loop takes the active segment's fv
            continue
        fv = derivatives(p.expr)
        for fn in fns:
            if not fn.flat or all(a.name != "fv" for a in fn.args):
                continue
            doc = (
                f"{fn.name} on the built-in path {p.name!r} (f = {p.formula}, {p.ref}): the\n"
                "path's derivatives fv are computed inside, from one CSE with the loop.\n"
                f"Arguments and outputs as {fn.name}, without fv."
            )
            out.append(emit_fuse(fn, "fv", fv, fused_name(fn.name, p.name), doc))
    return out
