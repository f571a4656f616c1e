"""Path following for a pendulum-driven ball (``bhq1``): the paper's kinematic law steered by the
pendulum, written once here and generated as ``rhs_pendulum`` (docs/pendulum-control.md).

On the physical robot no motor acts on the shell's β, φ or ψ (B̄ has zero rows there,
docs/derivation.md §8.4): the paper's PD and SMC, which apply τ = B̄⁻¹(…), do not exist for it.
The shell moves only because the motors displace the mass, whose weight then rolls it.  This
controller keeps the paper's law (Eqs. 20-26) as its outer loop and realises it with the two
motors through a cascade of four loops, each slower than the one inside it.

Notation: q = [x, y, β, φ, ψ, θ, α], v = [β̇, φ̇, ψ̇, θ̇, α̇]; the drive joint (motor 1, about
s₁X_b on the shell) and the tilt joint (motor 2, about s₂y of the shaft); the pitch of the mass
about X_b in space γ = φ + s₁θ (bhq1: s₁ = −1, γ = φ − θ), its sideways angle in space
σ = β + s₂α (bhq1: s₂ = +1).  Subscript c: the controller's parameters.

1. **Outer loop, the paper's law** (generated ``vc``, Eqs. 22-26): v_c = [β̇_c, C], the law
   evaluated with the decay rate k_eff (below) and its inverse damped by δ = |∇f| (§2.1: eps
   = 1), so that β̇_c = N D / (R (D² + |∇f|²)) is smooth through the head-on heading D = 0.
   The law asks for the sideways roll β̇_c beside the forward roll C.  A ball that steers by
   leaning cannot roll sideways for long (a sideways roll of R·π/2 is the gimbal lock, §8.2);
   it turns instead.  The law's request is read as a *heading error*: turning the heading ψ
   by Δψ changes the drive coefficient ∂ė_p/∂φ̇ = R cos β (f_x sin ψ − f_y cos ψ) by
   R cos β D Δψ, so N/(C R cos β D) is the Newton step that makes forward rolling alone
   satisfy Eq. (23) (N = 0); β̇_c/(C cos β) is that step times D²/(D² + |∇f|²) (½ on the path,
   a descent on |N| towards the head-on heading far from it).  Its bounded form is

       δ = atan(β̇_c / (C cos β))        (printed as atan2(β̇_c C, C² cos β): 0 for C = 0).

2. **Heading loop**: the robot turns by leaning.  Spin about the vertical is free (§8.3) and
   only the floor's friction force acts on the robot off the vertical through the contact;
   to first order the vertical angular momentum stays zero, ψ̇ = ν(q) φ̇ with
   ν = −(M̄_ψφ − s₁ M̄_ψθ)/M̄_ψψ ≈ κ₀ sin β and, from the generated M̄,

       κ₀ = ∂ν/∂β at rest with the mass hanging = I_s / (I_s + J_fz + J_p)   (bhq1: 0.667).

   A lean β therefore turns the heading at ψ̇ = κ₀ φ̇ sin β: the turning radius R/(κ₀ sin β)
   is geometric.  The lean set-point is a PI law on δ with a curvature feed-forward:

       β_d = clip(u, ±β_max),   u = β_ff + K_s δ + w,   β_max = min(lean_limit, α_max/2),
       K_s = clip(2 K_h C / (κ₀ (C² + c₀²)), ±3),     K_he = κ₀ |C K_s| / 2,
       ẇ = (K_he/4) (K_s δ s − w (1 − s)),   s = max(0, 1 − (u/β_max)²),
       sin β_ff = clip(−R cos β (tᵀ H t) D / (κ₀ |∇f|²), ±sin β_max),

   c₀ = 10⁻³ rad/s, t = (sin ψ, −cos ψ) the direction of forward rolling, H the Hessian of f.
   K_he is the heading loop's rate near the path (ψ̇ ≈ −K_he × heading error, = K_h while
   K_s is not clipped: at low speed K_s ≤ 3 keeps the lean from acting as a relay).
   −(tᵀHt)/D is the curvature of the level set of f along t when t is tangent to it; the
   factor D²/|∇f|² makes the feed-forward exact on the path and fade where the heading
   crosses the level set.  The integrator w (conditional integration: it integrates below
   the lean limit and bleeds off at it, so it cannot wind up) is the controller's only state
   (``w_lean``); it removes the steady lean error a constant curvature, a model error or the
   spin's deviations from ν would leave.  β_max ≤ α_max/2: a steady lean needs the mass's
   sideways angle in space σ ≈ 0 (α ≈ −β), the other half of the range accelerates the lean.

3. **Lean and drive loops** (the shell's reduced dynamics, generated M̄ and Ḡ): the mass's
   angles in space are set so that its weight gives the shell a desired acceleration.
   Holding σ (γ) constant, the β (φ) row of M̄ v̇ + V̄ v + Ḡ = 0 reads a_β β̈ = −Ḡ_β (a_φ φ̈ =
   −Ḡ_φ) with a_β = M̄_ββ − s₂ M̄_βα, a_φ = M̄_φφ − s₁ M̄_φθ, and Ḡ_β ≈ A_β sin σ, Ḡ_φ = A_φ sin γ
   (A from the generated Ḡ: bhq1 A_φ = m_p g l cos α cos β, A_β = m_p g l at σ = 0).  So

       β̈_d = ω_l² (β_d − β) − 2 ω_l β̇,       sin σ_d = clip(−a_β β̈_d / A_β, ±sin α_max),
       φ̈_d = ω_l (C − φ̇),                    sin γ_d = clip(−a_φ φ̈_d / A_φ, ±sin α_max),

   the feed-forward of the gravity torque a desired acceleration needs; α_max is the pendulum
   angle limit, applied to the pitch γ_d, to σ_d and to the joint set-point α_d.

4. **Joint loops**: θ_d = s₁(γ_d − φ), θ̇_d = −s₁ φ̇ (the mass held still in pitch while the
   shell rolls), α_d = clip(s₂(σ_d − β), ±α_max), tracked by PD with gravity compensation,
   critically damped on the joint inertia:

       τ_θ = Ḡ_θ + J_θ ω_j² (θ_d − θ) + 2 J_θ ω_j (θ̇_d − θ̇),   J_θ = M̄_θθ,
       τ_α = Ḡ_α + J_α ω_j² (α_d − α) − 2 J_α ω_j α̇,          J_α = M̄_αα,

   then saturated at ±τ_max each (the motors' limit).

The plant is not cancelled: v̇ = a = M̄ₚ⁻¹ (B̄ₚ(τ − d) − V̄ₚ v − Ḡₚ) with the plant's parameters
(as for the SMC).  Cascade rates (defaults): joints ω_j = 40 1/s, lean/drive ω_l = 3 1/s,
heading K_he = 0.75 1/s, path k_eff = min(k, ½ κ₀ |C| sin β_max, K_he/4).  The cap
½ κ₀ |C| sin β_max keeps the law's approach length R|C|/k_eff at least twice the smallest
turning radius R/(κ₀ sin β_max): a robot that turns no tighter cannot follow an approach that
bends sooner.  With the paper's C = 0.05 rad/s (5 mm/s) k_eff = 0.0080 1/s: convergence then
takes minutes, the turning geometry's time, not the controller's.  Where it converges and
why, its limits and the literature it follows: docs/pendulum-control.md.

Gains ``g`` (settings in :mod:`bhq.engine.config`): C, k (the law; its eps is not used, the
heading loop damps with |∇f|), K_h (``steer_rate``), w_l (``lean_rate``), w_j
(``joint_rate``), lean_max (``lean_limit``), angle_max (``angle_limit``), tau_sat
(``torque_limit``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import sympy as sp

from ..closedloop import Ctx, closed_loop, flat, named, plant_stage
from ..emit import Function
from .base import Controller, Scheme, setting

__all__ = ["CONTROLLER", "structure", "pendulum_function", "spin_ratio"]

#: Gain names of the generated loop (the first three are the law's, Eq. 23).
GAINS = ("C", "k", "K_h", "w_l", "w_j", "lean_max", "angle_max", "tau_sat")
#: C below which the steering gain K_s fades out (rad/s): no speed, no steering.
C_FLOOR = 1e-3
#: The largest steering gain K_s (rad of lean per rad of heading error): at low speed the
#: heading loop slows down with C instead of turning the lean into a relay.
KS_MAX = 3
#: The damping of the law's inverse the heading loop uses, δ = 1·|∇f| (docs/derivation.md §2.1):
#: β̇_c = N D / (R (D² + |∇f|²)) is smooth through the head-on heading D = 0.
STEER_DAMPING = 1


@dataclass(frozen=True)
class Structure:
    """Where the pendulum's pieces are: indices into q and v, joint axis signs, input columns."""

    iq: dict[str, int]  # beta, phi, psi, theta, alpha → index into q
    iv: dict[str, int]  # the same → index into v
    s1: int  # drive joint axis s1·X_b
    s2: int  # tilt joint axis s2·y
    u_drive: int  # input column of the drive joint
    u_tilt: int


def _axis_sign(axis: sp.Matrix, k: int) -> int | None:
    a = [sp.nsimplify(x) for x in axis]
    if all(a[i] == 0 for i in range(3) if i != k) and a[k] in (1, -1):
        return int(a[k])
    return None


def structure(d) -> Structure | None:
    """The pendulum topology of a model, or None if it has not got it.

    Needed: the inputs are joint torques and none acts on the law's two velocities (the rows
    LAW_V of B̄ are zero: the paper's PD/SMC cannot apply); the spin ψ̇ is a reduced velocity
    (no no-spin constraint); exactly two actuated revolute joints — a drive joint on the shell
    about ±X_b and, on its child, a tilt joint about ±y carrying a body whose centre of mass is
    off the joint axis (the pendulum); and each input acts on its own joint only (B̄ is the
    selection of the two joint rows).
    """
    m = d.model
    if m.inputs is not None or d.Bbar.cols != 2:
        return None
    if any(d.Bbar[i, j] != 0 for i in d.law_v for j in range(2)):
        return None
    names = [str(c) for c in d.coordinates]
    act = [j for j in m.joints if j.actuated]
    if len(act) != 2 or any(j.kind != "revolute" for j in act):
        return None
    drive = next((j for j in act if j.parent == "shell" and _axis_sign(j.axis, 0)), None)
    if drive is None:
        return None
    tilt = next((j for j in act if j is not drive and j.parent == drive.child.name), None)
    if tilt is None or _axis_sign(tilt.axis, 1) is None:
        return None
    if all(sp.simplify(c) == 0 for c in tilt.child.offset[[0, 2], 0]):
        return None  # no lever arm: no gravity torque to steer with
    rates = [str(r) for r in d.v]
    want = {
        "beta": names[2], "phi": names[3], "psi": names[4],
        "theta": str(drive.coordinate), "alpha": str(tilt.coordinate),
    }  # fmt: skip
    try:
        iq = {k: names.index(n) for k, n in want.items()}
        iv = {k: rates.index(f"d{n}") for k, n in want.items()}
    except ValueError:
        return None
    if (iv["beta"], iv["phi"]) != tuple(d.law_v):
        return None
    cols = []
    for key in ("theta", "alpha"):
        col = [j for j in range(2) if d.Bbar[iv[key], j] == 1]
        if len(col) != 1:
            return None
        cols.append(col[0])
    sel = sp.zeros(d.Bbar.rows, 2)
    sel[iv["theta"], cols[0]] = sel[iv["alpha"], cols[1]] = 1
    if cols[0] == cols[1] or d.Bbar != sel:
        return None
    return Structure(iq, iv, _axis_sign(drive.axis, 0), _axis_sign(tilt.axis, 1), *cols)


def spin_ratio(d, st: Structure) -> sp.Expr:
    """κ₀ = ∂ν/∂β at rest with the mass hanging, ν = −(M̄_ψφ − s₁ M̄_ψθ)/M̄_ψψ (ψ̇ = ν φ̇ with
    the shaft still in pitch).  bhq1: I_s/(I_s + J_fz + J_p)."""
    M, iv, iq = d.Mbar, st.iv, st.iq
    nu = -(M[iv["psi"], iv["phi"]] - st.s1 * M[iv["psi"], iv["theta"]]) / M[iv["psi"], iv["psi"]]
    q = d.coordinates
    beta = q[iq["beta"]]
    rest = {q[iq["phi"]]: 0, q[iq["psi"]]: 0, q[iq["theta"]]: 0, q[iq["alpha"]]: -st.s2 * beta}
    k0 = sp.diff(nu.xreplace(rest), beta).xreplace({beta: 0})
    return sp.factor_terms(sp.cancel(sp.together(k0)))


def _clip(x: sp.Expr, a: sp.Expr) -> sp.Expr:
    return sp.Min(sp.Max(x, -a), a)


@dataclass(frozen=True)
class _Vars:
    """The symbols the cascade's stages share: the model's coordinates and rates by role,
    the gains, the path and the lean limit."""

    st: Structure
    beta: sp.Expr
    phi: sp.Expr
    psi: sp.Expr
    theta: sp.Expr
    alpha: sp.Expr
    db: sp.Expr
    dphi: sp.Expr
    dth: sp.Expr
    dal: sp.Expr
    g: sp.Matrix
    fv: tuple
    lean_max: sp.Expr


def _vars(cx: Ctx, st: Structure) -> _Vars:
    q, v, iq, iv = cx.q, cx.v, st.iq, st.iv
    g = cx.gains(GAINS)
    # The lean needs the mass's angle in space near 0 (α ≈ −β): never more than half the
    # pendulum's range, the other half is what accelerates the lean.
    lean_max = sp.Min(g[5], g[6] / 2)
    return _Vars(
        st, *(q[iq[n]] for n in ("beta", "phi", "psi", "theta", "alpha")),
        *(v[iv[n]] for n in ("beta", "phi", "theta", "alpha")), g, cx.fv, lean_max,
    )  # fmt: skip


def _law_stage(cx: Ctx, x: _Vars):
    """1. The paper's law, with the decay rate the turning allows: (named, κ₀, K_s, K_he,
    v_c, den, δ)."""
    C, k, K_h = x.g[0], x.g[1], x.g[2]
    k0_named, (k0,) = named("kappa0", sp.Matrix([cx.c(spin_ratio(cx.d, x.st))]))
    ks_named, (Ks,) = named(
        "Ks", sp.Matrix([_clip(2 * K_h * C / (k0 * (C**2 + C_FLOOR**2)), KS_MAX)])
    )
    K_he = k0 * sp.Abs(C * Ks) / 2  # the heading loop's rate near the path (1/s)
    keff = sp.Min(k, k0 * sp.Abs(C) * sp.sin(x.lean_max) / 2, K_he / 4)
    ke_named, (ke,) = named("keff", sp.Matrix([keff]))
    vc, _, den = cx.law(sp.Matrix([C, ke, STEER_DAMPING]))
    vc_named, vcs = named("vc", vc)
    delta = sp.atan2(vcs[0] * C, C**2 * sp.cos(x.beta))
    return k0_named + ks_named + ke_named + vc_named, k0, Ks, K_he, vcs, den, delta


def _heading_stage(cx: Ctx, x: _Vars, k0, Ks, K_he, delta):
    """2. Heading: the lean set-point (PI on δ, curvature feed-forward): (named, β_d, ẇ)."""
    f, fx, fy, fxx, fxy, fyy = x.fv
    R = cx.c(cx.d.model.radius)
    w = cx.states(1)[0]
    sps, cps = sp.sin(x.psi), sp.cos(x.psi)
    D = fx * cps + fy * sps
    tHt = fxx * sps**2 - 2 * fxy * sps * cps + fyy * cps**2
    s_ff = _clip(-R * sp.cos(x.beta) * tHt * D / (k0 * (fx**2 + fy**2)), sp.sin(x.lean_max))
    h_named, (bff, ksd) = named("head", sp.Matrix([sp.asin(s_ff), Ks * delta]))
    u_raw = bff + ksd + w
    bd_named, (bd,) = named("beta_d", sp.Matrix([_clip(u_raw, x.lean_max)]))
    # Conditional integration: w integrates only while the lean is below its limit and bleeds
    # off at it (a wound-up integrator would hold the full lean after the heading error has
    # gone; the bleed also keeps ∂ẇ/∂w ≠ 0 for the implicit integrator's Jacobian).
    free = sp.Max(0, 1 - (u_raw / x.lean_max) ** 2)
    dw = (K_he / 4) * (ksd * free - w * (1 - free))
    return h_named + bd_named, bd, dw


def _lean_stage(cx: Ctx, x: _Vars, bd):
    """3. Lean and drive: the mass's angles in space σ_d, γ_d from the shell's reduced
    dynamics: (named, σ_d, γ_d)."""
    d, st, iv = cx.d, x.st, x.st.iv
    C, w_l, ang_max = x.g[0], x.g[3], x.g[6]
    Mc = cx.c(d.Mbar)
    a_b = Mc[iv["beta"], iv["beta"]] - st.s2 * Mc[iv["beta"], iv["alpha"]]
    a_f = Mc[iv["phi"], iv["phi"]] - st.s1 * Mc[iv["phi"], iv["theta"]]
    G_b, G_f = d.Gbar[iv["beta"]], d.Gbar[iv["phi"]]
    A_b = cx.c(st.s2 * sp.diff(G_b, x.alpha).xreplace({x.alpha: -st.s2 * x.beta}))
    A_f = cx.c(sp.diff(G_f, x.phi).xreplace({x.phi: -st.s1 * x.theta}))
    bdd = w_l**2 * (bd - x.beta) - 2 * w_l * x.db
    pdd = w_l * (C - x.dphi)
    smax = sp.sin(ang_max)
    ang_named, (sig_d, gam_d) = named("ang", sp.Matrix([
        sp.asin(_clip(-a_b * bdd / A_b, smax)),
        sp.asin(_clip(-a_f * pdd / A_f, smax)),
    ]))  # fmt: skip
    return ang_named, sig_d, gam_d


def _joint_stage(cx: Ctx, x: _Vars, sig_d, gam_d):
    """4. Joint loops (PD with gravity compensation), saturated: (named, τ)."""
    st, iv = x.st, x.st.iv
    w_j, ang_max, tau_sat = x.g[4], x.g[6], x.g[7]
    Mc, Gc = cx.c(cx.d.Mbar), cx.c(cx.d.Gbar)
    th_d = st.s1 * (gam_d - x.phi)
    dth_d = -st.s1 * x.dphi
    al_d = _clip(st.s2 * (sig_d - x.beta), ang_max)
    J_t, J_a = Mc[iv["theta"], iv["theta"]], Mc[iv["alpha"], iv["alpha"]]
    t_th = Gc[iv["theta"]] + J_t * w_j**2 * (th_d - x.theta) + 2 * J_t * w_j * (dth_d - x.dth)
    t_al = Gc[iv["alpha"]] + J_a * w_j**2 * (al_d - x.alpha) - 2 * J_a * w_j * x.dal
    raw = [sp.S.Zero, sp.S.Zero]
    raw[st.u_drive], raw[st.u_tilt] = t_th, t_al
    return named("tau", sp.Matrix([_clip(t, tau_sat) for t in raw]))


_DOC = (
    "Path following by the pendulum (bhq.codegen.controllers.pendulum): the paper's law\n"
    "v_c = [beta_c, C] (Eqs. 22-26, inverse damped by |grad f|) with\n"
    "k_eff = min(k, kappa0 |C| sin(lean_max)/2, K_he/4); heading error\n"
    "delta = atan(beta_c / (C cos beta)); lean set-point\n"
    "beta_d = clip(beta_ff + K_s delta + w, lean_max), K_s = clip(2 K_h C / (kappa0 (C^2 +\n"
    "c0^2)), 3), w' = (K_he/4)(K_s delta s - w (1 - s)), s = max(0, 1 - (raw/lean_max)^2);\n"
    "the mass's angles in space sigma_d, gamma_d from a_beta beta'' = -A_beta sin(sigma),\n"
    "a_phi phi'' = -A_phi sin(gamma), beta''_d = w_l^2 (beta_d - beta) - 2 w_l beta',\n"
    "phi''_d = w_l (C - phi'), limited to angle_max; joint PD with gravity compensation at\n"
    "w_j, saturated at tau_sat.  The plant is not cancelled:\n"
    "v' = a = Mbar_p^-1 (Bbar_p (tau - d) - Vbar_p v - Gbar_p).\n"
    "State y = [q | v | w_lean]. Returns [dy | tau | a | vc | den]."
)


def pendulum_function(cx: Ctx) -> Function:
    """``rhs_pendulum(y, fv, d, g, pc, pp)``: the cascade of the module docstring and the plant."""
    d = cx.d
    x = _vars(cx, structure(d))
    law_named, k0, Ks, K_he, vcs, den, delta = _law_stage(cx, x)
    head_named, bd, dw = _heading_stage(cx, x, k0, Ks, K_he, delta)
    ang_named, sig_d, gam_d = _lean_stage(cx, x, bd)
    tau_named, tau = _joint_stage(cx, x, sig_d, gam_d)
    # -- the plant, not cancelled -----------------------------------------------------------
    r = cx.p(d.Bbar) * (tau - cx.d_sym) - cx.p(d.Vbar) * cx.v - cx.p(d.Gbar)
    solve_named, prog, a = plant_stage(cx, r)
    dq_named, dq = named("dq", cx.p(d.S) * cx.v)
    out = flat(dq, a, sp.Matrix([dw]), tau, a, vcs, sp.Matrix([den]))
    args = cx.args("y", "fv", "d", "g", "pc", "pp", gains=GAINS, n_states=1)
    stages = law_named + head_named + ang_named + tau_named + dq_named
    return closed_loop("rhs_pendulum", args, stages, solve_named, prog, out, _DOC)


class Pendulum(Controller):
    """The cascade of the module docstring: a stiff loop (joints at 40 1/s under a path loop
    of ~0.1 1/s)."""

    name = "pendulum"
    gains = GAINS
    # Joint-level PD (40 1/s) under a path loop of ~0.1 1/s is stiff: DOP853's steps are held
    # near 0.02 s while the robot turns (measured 3-6x LSODA's time on a 60 s run, the same
    # trajectory to 4e-9); BDF is as fast on the circle but stalls at 1e-4 s steps with the
    # lean at its limit (C = 0.05); LSODA switches between the two regimes.
    scheme = Scheme("stiff", "LSODA")
    settings = (
        setting("torque_limit", 1.0, "float", "N m", "pendulum controller: motor torque "
                "saturation, each motor (counted in metrics.json: motor_saturation)", "positive"),
        setting("angle_limit", math.pi / 3, "float", "rad", "pendulum controller: limit of the "
                "pendulum's angles, its pitch in space and its tilt alpha (default 60 deg)",
                f"at_most:{math.pi / 2!r}"),
        setting("lean_limit", 0.5, "float", "rad", "pendulum controller: largest lean beta it "
                "commands to turn (turning radius R/(kappa0 sin lean_limit))",
                f"at_most:{math.pi / 3!r}"),
        setting("steer_rate", 0.75, "float", "1/s", "pendulum controller: heading loop rate K_h",
                "positive"),
        setting("lean_rate", 3.0, "float", "1/s", "pendulum controller: lean and drive loop rate "
                "w_l", "positive"),
        setting("joint_rate", 40.0, "float", "1/s", "pendulum controller: joint PD bandwidth w_j",
                "positive"),
    )  # fmt: skip
    gain_sources = {
        "K_h": ("steer_rate", None), "w_l": ("lean_rate", None), "w_j": ("joint_rate", None),
        "lean_max": ("lean_limit", None), "angle_max": ("angle_limit", None),
        "tau_sat": ("torque_limit", None),
    }  # fmt: skip

    def states(self, d) -> tuple[str, ...]:
        return ("w_lean",)

    def applies(self, d) -> bool:
        """Models with joint inputs whose law velocities are not directly actuated and the
        pendulum topology (:func:`structure`)."""
        return structure(d) is not None

    def functions(self, cx: Ctx) -> list[Function]:
        return [pendulum_function(cx)]


CONTROLLER = Pendulum()
