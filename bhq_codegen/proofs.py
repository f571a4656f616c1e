"""The proofs that the derivation and the generated code are right.

Symbolic (exact, by the trigonometric normal form of :mod:`bhq.codegen.algebra`):

* ``A S = 0`` — S spans the null space of the constraints (Eq. 7);
* ``M̄ = M̄ᵀ``;
* ``dM̄/dt − 2V̄`` skew-symmetric along q̇ = S v (Property 2);
* ``M̄ ż_r + V̄ z_r + Ḡ − φ P = 0`` (Property 3).

Numeric, at random states:

* M̄ positive definite;
* every generated function, on its batch path and its scalar path, equals the
  SymPy expression (evaluated by a plain ``lambdify``) to 1e-12 relative.

Independent cross-derivation (:func:`lagrange_multiplier_proof`): the full
Euler-Lagrange equations of the same Lagrangian with Lagrange multipliers for the
three nonholonomic constraints, formed by ``sympy.physics.mechanics.LagrangesMethod``
and solved for (q̇, q̈, λ) at random states and torques, give the same q̈ as the
reduced model v̇ = M̄⁻¹(B̄τ − V̄v − Ḡ), q̈ = Ṡv + Sv̇ (Eqs. 12-16).  Only the
Lagrangian and the constraint expressions are shared with the first derivation.

Contact force (:func:`contact_force_proof`): the generated ``contact_force`` (the whole
robot's momentum balance, :mod:`bhq.codegen.contact`) equals the multipliers of the same
Euler-Lagrange equations with a height ζ of the shell's centre added as a coordinate and
held by ζ̇ = 0: the rolling rows' multipliers are the friction force (F_x, F_y), the height
row's the normal force N.

Sliding model (:func:`sliding_proof`): with Coulomb friction applied through J_sᵀ, the
momentum balance's horizontal force equals the friction force −μ N û (Lagrange route
against Newton route); and a rolling motion (zero slip, the rolling model's q̈) satisfies
the sliding equations with its own contact force, so the two models agree where they meet.

Energy and constraints (:func:`energy_proof`): with τ = 0 the generated reduced
dynamics conserve T + U (relative drift ≤ 1e-8 over 10 s, DOP853 at rtol 1e-12)
and the trajectory satisfies A(q) q̇ = 0.

Each proof returns a :class:`Proof` (name, passed, detail) so that ``bhq check``
and pytest report the same things.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
import sympy as sp

from .algebra import is_zero, normal_matrix
from .kinematics import time_derivative
from .pipeline import Derivation, functions

__all__ = [
    "Proof",
    "symbolic_proofs",
    "numeric_proofs",
    "lagrange_multiplier_proof",
    "contact_force_proof",
    "sliding_proof",
    "energy_proof",
    "power_proof",
    "load_generated",
    "random_states",
]


@dataclass(frozen=True)
class Proof:
    name: str
    passed: bool
    detail: str = ""


def symbolic_proofs(d: Derivation) -> list[Proof]:
    """A·S = 0, M̄ symmetric, Property 2, regressor identity — exactly."""
    out = []
    out.append(Proof("A·S = 0 (S spans the null space, Eq. 7)", is_zero(d.A * d.S)))
    out.append(Proof("M̄ = M̄ᵀ", is_zero(d.Mbar - d.Mbar.T)))
    dMbar = normal_matrix(time_derivative(d.Mbar, d.S * sp.Matrix(d.v), d.coordinates))
    N = dMbar - 2 * d.Vbar
    out.append(Proof("dM̄/dt − 2V̄ skew-symmetric (Property 2)", is_zero(N + N.T)))
    rg = d.regressor
    lhs = d.Mbar * sp.Matrix(d.dzr) + d.Vbar * sp.Matrix(d.zr) + d.Gbar
    out.append(Proof("M̄ ż_r + V̄ z_r + Ḡ = φ P (Property 3)", is_zero(lhs - rg.phi * rg.P)))
    return out


def random_states(
    n: int, n_params: int, defaults: np.ndarray, seed: int = 0, n_q: int = 5, n_v: int = 2
) -> dict[str, np.ndarray]:
    """Random q, v, z_r, ż_r and parameters (defaults × U(0.5, 2)) for numeric checks."""
    rng = np.random.default_rng(seed)
    return {
        "q": np.column_stack(
            [rng.uniform(-5, 5, (n, 2)), rng.uniform(-np.pi, np.pi, (n, n_q - 2))]
        ),
        "v": rng.normal(0, 2, (n, n_v)),
        "zr": rng.normal(0, 2, (n, n_v)),
        "dzr": rng.normal(0, 2, (n, n_v)),
        "p": defaults * rng.uniform(0.5, 2.0, (n, n_params)),
    }


def load_generated(path: Path) -> ModuleType:
    """Import a generated module from its file (without touching ``sys.modules``)."""
    spec = importlib.util.spec_from_file_location(f"_bhq_check_{path.stem}", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _switch(s, w):
    s, w = np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(w, dtype=float))
    return np.where(w > 0, np.clip(s / np.where(w > 0, w, 1.0), -1, 1), np.sign(s))


def _reference(fn):
    """An independent evaluation of a generated function: each stage and the outputs by a
    plain ``lambdify`` (no CSE), the stages' names fed forward."""
    syms = [s for a in fn.args for s in a.symbols]
    mods = [{"Switch": _switch}, "numpy"]
    steps = []  # one lambdify per named value, in program order: a name may use earlier ones
    known = list(syms)
    for stage in fn.stages:
        for name, val in stage:
            steps.append(sp.lambdify(known, val, modules=mods))
            known = known + [name]
    entries = list(fn.expr) if isinstance(fn.expr, sp.MatrixBase) else [fn.expr]
    out = sp.lambdify(known, entries, modules=mods)
    shape = fn.expr.shape if isinstance(fn.expr, sp.MatrixBase) else ()

    def ref(*flat):
        vals = list(flat)
        for f in steps:
            vals.append(float(f(*vals)))
        res = np.array([float(x) for x in out(*vals)], dtype=float)
        if fn.flat or len(shape) == 0 or shape[1] == 1:
            return res if shape != () else res[0]
        return res.reshape(shape)

    return ref


def _argument_values(fn, st: dict, n: int, rng) -> list[np.ndarray]:
    """Random values for every argument of ``fn``: the model's own from ``st``, the rest here."""
    out = []
    for a in fn.args:
        if a.name in st:
            out.append(st[a.name])
        elif a.name in ("y",):
            nq = st["q"].shape[1]
            extra = len(a.symbols) - nq
            cols = [st["q"]] + ([rng.normal(0, 1, (n, extra))] if extra else [])
            out.append(np.column_stack(cols))
        elif a.name in ("pc", "pp"):
            out.append(st["p"] * rng.uniform(0.8, 1.25, st["p"].shape))
        elif a.name in ("g", "gains"):
            out.append(rng.uniform(0.1, 2.0, (n, len(a.symbols))))
        else:  # fv, d, dP, tau: any real numbers
            out.append(rng.normal(0, 1, (n, len(a.symbols))))
    return out


def numeric_proofs(d: Derivation, module: ModuleType, n: int = 300, seed: int = 0) -> list[Proof]:
    """M̄ positive definite, and generated == SymPy at ``n`` random states.

    Every generated function is compared on its batch path and its scalar path with an
    independent ``lambdify`` of the same expressions (stage by stage for the closed
    loops).  The closed loops, which solve with M̄, are evaluated where |cos β| > 0.3
    (away from the ``ball`` model's gimbal lock, where the solve amplifies round-off).
    """
    defaults = np.array([p.default for p in d.model.parameters])
    nq, nv = len(d.coordinates), len(d.v)
    st = random_states(n, len(defaults), defaults, seed, nq, nv)
    out = []
    Mb = module.Mbar(st["q"], st["p"])
    eig = np.linalg.eigvalsh(Mb)
    out.append(
        Proof(
            f"M̄ positive definite at {n} random states",
            bool(np.all(eig[:, 0] > 0)),
            f"smallest eigenvalue {eig[:, 0].min():.3e}",
        )
    )
    regular = dict(st)
    rng = np.random.default_rng(seed + 1)
    q = st["q"].copy()
    q[:, 2] = rng.uniform(-1.2, 1.2, n)
    regular["q"] = q
    worst = 0.0
    worst_name = ""
    for fn in functions(d):
        ref = _reference(fn)
        gen = getattr(module, fn.name)
        scalar = getattr(module, fn.scalar_name)
        argv = _argument_values(fn, regular if fn.flat else st, n, rng)
        with np.errstate(all="ignore"):
            batch = gen(*argv)
        for i in range(0, n, max(1, n // 30)):
            flat = [x for a in argv for x in a[i]]
            with np.errstate(all="ignore"):
                expect = np.asarray(ref(*flat), dtype=float)
            if expect.ndim == 2 and expect.shape[1] == 1:
                expect = expect[:, 0]
            one = [a[i].tolist() if fn.flat else a[i] for a in argv]
            for got in (batch[i], np.asarray(scalar(*one), dtype=float)):
                both_nan = np.isnan(got) & np.isnan(expect)
                diff = np.where(both_nan, 0.0, np.abs(got - expect))
                scale = max(1.0, float(np.nanmax(np.abs(expect), initial=0.0)))
                err = float(np.max(diff, initial=0.0)) / scale
                if not np.isfinite(err) or err > worst:
                    worst, worst_name = (np.inf if not np.isfinite(err) else err), fn.name
    out.append(
        Proof(
            "generated functions equal the SymPy expressions (1e-12 relative)",
            worst <= 1e-12,
            f"largest relative difference {worst:.1e}" + (f" ({worst_name})" if worst_name else ""),
        )
    )
    return out


def lagrange_multiplier_proof(
    d: Derivation, n: int = 20, seed: int = 7, tol: float = 1e-9
) -> Proof:
    """Reduced dynamics == Lagrange-multiplier dynamics at ``n`` random states and torques."""
    from sympy.physics.mechanics import LagrangesMethod, dynamicsymbols

    from .constraints import constraint_expressions

    Q, QD, V = d.coordinates, d.rates, d.v
    nq, nu = len(Q), d.B.cols
    qs = dynamicsymbols(" ".join(str(c) for c in Q))
    qs = list(qs) if isinstance(qs, (list, tuple)) else [qs]
    qds = [q.diff(dynamicsymbols._t) for q in qs]
    sub = dict(zip(Q, qs, strict=True)) | dict(zip(QD, qds, strict=True))
    rev = {v: k for k, v in sub.items()}
    cons = constraint_expressions(d.model, d.kin)
    lm = LagrangesMethod((d.T - d.U).xreplace(sub), qs, nonhol_coneqs=list(cons.xreplace(sub)))
    lm.form_lagranges_equations()
    tau = sp.Matrix(sp.symbols(f"tau1:{nu + 1}"))
    forcing = lm.forcing_full.xreplace(rev).copy()
    Btau = d.B * tau
    for i in range(nq):  # rows nq..2nq-1 of the full system are the dynamic equations
        forcing[nq + i] += Btau[i]
    par = list(d.model.symbols)
    full = list(Q) + list(QD) + par + list(tau)
    fM = sp.lambdify(full, lm.mass_matrix_full.xreplace(rev), "numpy", cse=True)
    fF = sp.lambdify(full, forcing, "numpy", cse=True)
    # The reduced side numerically: v̇ = M̄⁻¹(B̄τ − V̄v − Ḡ), q̈ = Ṡv + S v̇ (a symbolic
    # solve of an n_v × n_v M̄ would be large for no gain).
    red = list(Q) + list(V) + par
    f_red = sp.lambdify(red, [d.Mbar, d.Vbar, d.Gbar, d.Bbar, d.S, d.Sdot], "numpy", cse=True)
    rng = np.random.default_rng(seed)
    defaults = np.array([p.default for p in d.model.parameters])
    worst = 0.0
    nv = len(V)
    for _ in range(n):
        q = rng.uniform(-1.2, 1.2, nq)
        v = rng.normal(0, 1.5, nv)
        pv = defaults * rng.uniform(0.5, 2, defaults.size)
        tv = rng.normal(0, 0.3, nu)
        Mb, Vb, Gb, Bb, S, Sd = (np.asarray(x, dtype=float) for x in f_red(*q, *v, *pv))
        vdot = np.linalg.solve(Mb, Bb @ tv - Vb @ v - Gb.ravel())
        qd = S @ v
        sol = np.linalg.solve(
            np.asarray(fM(*q, *qd, *pv, *tv), dtype=float),
            np.asarray(fF(*q, *qd, *pv, *tv), dtype=float).ravel(),
        )
        qdd_lm = sol[nq : 2 * nq]
        qdd_red = Sd @ v + S @ vdot
        worst = max(
            worst, float(np.max(np.abs(qdd_lm - qdd_red)) / max(1.0, np.max(np.abs(qdd_lm))))
        )
    return Proof(
        "reduced dynamics = Lagrange-multiplier dynamics (LagrangesMethod, independent)",
        worst < tol,
        f"largest relative difference in q̈ {worst:.1e} at {n} random states",
    )


def _height_lagrangian(d: Derivation):
    """The Lagrangian with the shell's centre lifted by ζ (every body with it), and the
    constraints with ζ̇ = 0 appended: |v_i + ζ̇ e_z|² adds 2 ζ̇ v_i·e_z + ζ̇² to each body's
    translational energy, and U gains M g_z-work −M ζ (g·e_z)."""
    from .constraints import constraint_expressions
    from .contact import mass_moment

    zeta, dzeta = sp.symbols("zeta dzeta", real=True)
    M, moment = mass_moment(d.model, d.kin)
    lift = sum(moment[2].diff(c) * r for c, r in zip(d.coordinates, d.rates, strict=True))
    T = d.T + dzeta * lift + M * dzeta**2 / 2
    U = d.U - M * d.gravity[2] * zeta
    cons = list(constraint_expressions(d.model, d.kin)) + [dzeta]
    return T - U, (*d.coordinates, zeta), (*d.rates, dzeta), cons


def contact_force_proof(
    d: Derivation, module: ModuleType, n: int = 20, seed: int = 11, tol: float = 1e-9
) -> Proof:
    """Generated contact force == the constraints' multipliers at ``n`` random states and
    torques (v̇ taken from the multiplier solution, not from the reduced model)."""
    from sympy.physics.mechanics import LagrangesMethod, dynamicsymbols

    from .constraints import independent_indices

    L, Q, QD, cons = _height_lagrangian(d)
    qs = list(dynamicsymbols(" ".join(str(c) for c in Q)))
    qds = [q.diff(dynamicsymbols._t) for q in qs]
    sub = dict(zip(Q, qs, strict=True)) | dict(zip(QD, qds, strict=True))
    rev = {v: k for k, v in sub.items()}
    lm = LagrangesMethod(L.xreplace(sub), qs, nonhol_coneqs=[c.xreplace(sub) for c in cons])
    lm.form_lagranges_equations()
    nq, nu = len(Q), d.B.cols
    tau = sp.Matrix(sp.symbols(f"tau1:{nu + 1}"))
    forcing = lm.forcing_full.xreplace(rev).copy()
    Btau = d.B * tau
    for i in range(nq - 1):  # the dynamic rows; ζ's own row has no input
        forcing[nq + i] += Btau[i]
    full = [*Q, *QD, *d.model.symbols, *tau]
    fM = sp.lambdify(full, lm.mass_matrix_full.xreplace(rev), "numpy", cse=True)
    fF = sp.lambdify(full, forcing, "numpy", cse=True)
    ind = list(independent_indices(d.model, d.kin))
    rng = np.random.default_rng(seed)
    defaults = np.array([p.default for p in d.model.parameters])
    worst = 0.0
    for _ in range(n):
        q = rng.uniform(-1.2, 1.2, nq - 1)
        v = rng.normal(0, 1.5, len(d.v))
        pv = defaults * rng.uniform(0.5, 2, defaults.size)
        tv = rng.normal(0, 0.3, nu)
        qd = module.S(q, pv) @ v
        args = (*q, 0.0, *qd, 0.0, *pv, *tv)
        sol = np.linalg.solve(np.asarray(fM(*args), float), np.asarray(fF(*args), float).ravel())
        lam = sol[2 * nq :]
        expect = np.array([lam[0], lam[1], lam[-1]])
        got = module.contact_force(q, v, sol[nq : 2 * nq - 1][ind], pv)
        worst = max(worst, float(np.max(np.abs(got - expect)) / max(1.0, np.max(np.abs(expect)))))
    return Proof(
        "contact force (momentum balance) = the rolling and height constraints' multipliers",
        worst < tol,
        f"largest relative difference in [F_x, F_y, N] {worst:.1e} at {n} random states",
    )


def _sliding_solve(module: ModuleType, q, w, tau, mu, p):
    """ẇ, N and û of the sliding model at one state (the linear system of
    :mod:`bhq.codegen.sliding`), solved here from the generated pieces."""
    J = module.slip_jacobian(q, p)
    us = J @ w
    u = us / np.hypot(*us)
    n = len(w)
    n0 = module.contact_force_slide(q, w, np.zeros(n), p)[2]
    n1 = np.array([module.contact_force_slide(q, w, e, p)[2] - n0 for e in np.eye(n)])
    A = module.Mbar_slide(q, p) + mu * np.outer(J.T @ u, n1)
    b = module.Bbar_slide(q, p) @ tau - module.Vbar_slide(q, w, p) @ w - module.Gbar_slide(q, p)
    dw = np.linalg.solve(A, b - mu * (J.T @ u) * n0)
    return dw, n0 + n1 @ dw, u


def sliding_proof(module: ModuleType, n: int = 30, seed: int = 13, tol: float = 1e-9) -> Proof:
    """The sliding model against the momentum balance and against the rolling model."""
    rng = np.random.default_rng(seed)
    defaults = np.array([p.default for p in module.PARAMETERS])
    nq, nv, nu = len(module.Q_NAMES), len(module.V_NAMES), len(module.INPUT_NAMES)
    worst = 0.0
    for _ in range(n):
        q = np.concatenate([rng.uniform(-2, 2, 2), rng.uniform(-1.2, 1.2, nq - 2)])
        pv = defaults * rng.uniform(0.5, 2, defaults.size)
        pv[-2:] = rng.uniform(0, 0.4), rng.uniform(-np.pi, np.pi)  # a slope
        tau, v = rng.normal(0, 0.3, nu), rng.normal(0, 1.5, nv)
        w = np.concatenate([rng.normal(0, 0.5, 2), v])
        dw, N, u = _sliding_solve(module, q, w, tau, 0.4, pv)
        F = module.contact_force_slide(q, w, dw, pv)
        err = np.abs(np.append(F[:2] + 0.4 * N * u, F[2] - N))
        # rolling: q̇ = S v, q̈ = Ṡ v + S v̇, and the rolling model's own contact force
        S, Mb = module.S(q, pv), module.Mbar(q, pv)
        vd = np.linalg.solve(Mb, module.Bbar(q, pv) @ tau - module.Vbar(q, v, pv) @ v
                             - module.Gbar(q, pv))  # fmt: skip
        qdd = module.Sdot(q, v, pv) @ v + S @ vd
        wr, dwr = np.append((S @ v)[:2], v), np.append(qdd[:2], vd)
        Ft = module.contact_force(q, v, vd, pv)[:2]
        res = (module.Mbar_slide(q, pv) @ dwr + module.Vbar_slide(q, wr, pv) @ wr
               + module.Gbar_slide(q, pv) - module.Bbar_slide(q, pv) @ tau
               - module.slip_jacobian(q, pv).T @ Ft)  # fmt: skip
        scale = max(1.0, float(np.max(np.abs(F))), float(np.max(np.abs(Ft))))
        worst = max(worst, float(np.max(err)) / scale, float(np.max(np.abs(res))) / scale)
    return Proof(
        "sliding model: friction = momentum balance, and rolling solves it with its contact force",
        worst < tol,
        f"largest relative residual {worst:.1e} at {n} random states on slopes",
    )


def _initial_state(module: ModuleType) -> tuple[np.ndarray, np.ndarray]:
    """A generic start away from the singular set: q = [3, 3, 0.3, 0, 0.2, 0.2, …]."""
    nq, nv = len(module.Q_NAMES), len(module.V_NAMES)
    q0 = np.array([3.0, 3.0, 0.3, 0.0, 0.2] + [0.2] * (nq - 5))
    v0 = np.array([0.4, -0.7, 0.3, -0.2, 0.25, 0.15][:nv] + [0.1] * max(0, nv - 6))
    return q0, v0


def _trajectory(module: ModuleType, t_end: float, torque=None):
    """Integrate the generated reduced dynamics with the inputs ``torque(t)`` (default 0), and
    the work the inputs do, ∫ τᵀ B̄ᵀ v dt."""
    from scipy.integrate import solve_ivp

    p = module.parameters()
    nq, nv = len(module.Q_NAMES), len(module.V_NAMES)

    def rhs(t, s):
        q, v = s[:nq], s[nq : nq + nv]
        B = module.Bbar(q, p)
        f = -module.Vbar(q, v, p) @ v - module.Gbar(q, p)
        tau = np.zeros(B.shape[1]) if torque is None else np.asarray(torque(t))
        acc = np.linalg.solve(module.Mbar(q, p), f + B @ tau)
        return np.concatenate([module.S(q, p) @ v, acc, [tau @ (B.T @ v)]])

    q0, v0 = _initial_state(module)
    s0 = np.concatenate([q0, v0, [0.0]])
    vmax = 1e3 * (1.0 + float(np.max(np.abs(v0))))

    def runaway(t, s):  # a wrong model diverges: stop (the proof then fails) instead of crawling
        return vmax - float(np.max(np.abs(s[nq : nq + nv])))

    runaway.terminal = True
    sol = solve_ivp(
        rhs, (0.0, t_end), s0, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True,
        events=runaway,
    )  # fmt: skip
    if sol.status == 1:  # stopped by the event: the proof fails below
        sol.success = False
    Y = sol.sol(np.linspace(0.0, float(sol.t[-1]), 400)).T
    return sol.success, Y[:, :nq], Y[:, nq : nq + nv], Y[:, -1], p


def energy_proof(module: ModuleType, t_end: float = 10.0) -> Proof:
    """Passive (τ = 0) generated dynamics conserve T + U and keep A(q) q̇ = 0.

    The drift max|E(t) − E(0)| is measured against the largest kinetic energy of the
    run, not against T + U: U carries a constant (m g R for the ball) that would
    make any drift look small.
    """
    ok, q, v, _, p = _trajectory(module, t_end)
    E = module.energy(q, v, p)
    T = module.kinetic_energy(q, v, p) if hasattr(module, "kinetic_energy") else E - E.min()
    drift = float(np.max(np.abs(E - E[0])) / max(float(np.max(T)), 1e-300))
    qd = np.einsum("nij,nj->ni", module.S(q, p), v)
    residual = float(np.max(np.abs(np.einsum("nij,nj->ni", module.A(q, p), qd))))
    moved = float(np.ptp(q[:, 0])) > 1e-2 or float(np.ptp(q[:, 1])) > 1e-2
    return Proof(
        f"passive dynamics conserve T + U and satisfy A q̇ = 0 over {t_end:g} s",
        bool(ok and drift <= 1e-8 and residual <= 1e-12 and moved),
        f"energy drift {drift:.1e} of max T (≤ 1e-8), max |A q̇| {residual:.1e}",
    )


def power_proof(module: ModuleType, t_end: float = 5.0) -> Proof:
    """With inputs, d(T + U)/dt = τᵀ B̄ᵀ v (the motors' power, Σ τ_j q̇_j over their joints).

    The inputs are τ_j(t) = 0.05 (j + 1) sin((j + 1) t + j); the energy gained must equal
    the work done, to 1e-8 of the largest kinetic energy.
    """
    n_u = len(module.INPUT_NAMES)

    def torque(t):
        return [0.05 * (j + 1) * np.sin((j + 1) * t + j) for j in range(n_u)]

    ok, q, v, W, p = _trajectory(module, t_end, torque)
    E = module.energy(q, v, p)
    T = module.kinetic_energy(q, v, p)
    err = float(np.max(np.abs(E - E[0] - W)) / max(float(np.max(T)), 1e-300))
    gained = float(np.max(np.abs(W)) / max(float(np.max(T)), 1e-300))
    return Proof(
        f"with inputs, T + U changes by the motors' work, τᵀ B̄ᵀ v, over {t_end:g} s",
        bool(ok and err <= 1e-8 and gained > 1e-3),
        f"energy balance error {err:.1e} of max T (≤ 1e-8); work {gained:.2g} max T",
    )
