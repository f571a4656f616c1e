"""The kinematic path-following law (Eqs. 20-26) for a general path, and its time derivative.

The law is derived for each model from that model's S(q): it is generated into the
model's module (``vc``, ``dvc``, ``denominator``).  Notation for the paper's models:
``q = [x, y, β, φ, ψ]``, ``v = [β̇, φ̇]``, ``q̇ = S(q) v`` (Eqs. 2, 9); a model with
more coordinates (joints, a free spin) has a longer v, of which the law commands the
two shell rates β̇ (steer, solved for) and φ̇ (drive, set to C): the contact point's
velocity depends on those two only (ṗ = ω × R e_z sees only ω's horizontal part);
the path ``f(x, y) = 0`` (Eq. 19) enters only through the symbols

    fv = [f, f_x, f_y, f_xx, f_xy, f_yy]

(evaluated at ``(x, y)`` by ``generated/paths.py`` or a user formula), the gains
are ``[C, k, eps]`` and ``R`` is the radius.

Derivation
----------
Error ``e_p = f(x, y)`` (Eq. 20), so ``ė_p = f_x ẋ + f_y ẏ`` (Eq. 21).  With the
rows x, y of ``S`` (derived here from the rolling and no-spin constraints of
:mod:`bhq.codegen.kinematics`, not typed in),

    ẋ = R cos ψ β̇ + R sin ψ cos β φ̇,    ẏ = R sin ψ β̇ − R cos ψ cos β φ̇,

this is linear in ``v`` (Eq. 22):

    ė_p = β̇ R D + φ̇ R cos β (f_x sin ψ − f_y cos ψ),   D = f_x cos ψ + f_y sin ψ.

Choosing ``ė_p = −k e_p`` and ``φ̇ = C`` (Eq. 23) gives ``β̇ R D = N`` with

    N = −k f − C R cos β (f_x sin ψ − f_y cos ψ),

whose exact solution is ``β̇_c = N / (R D)``; for the circle ``f = x² + y² − r_c²``
this is Eq. (26).  Eq. (25) as printed carries a spurious factor R (dimensionally
wrong); Eq. (26) is the consistent one, and it is what the general law reduces to.

Singular set and the damped inverse (a deliberate regularisation)
-----------------------------------------------------------------
The law is singular on ``D = 0``: the sideways rolling direction ``(cos ψ, sin ψ)``
is tangent to the level set of ``f``, so β̇ cannot change ``f``.  Dividing by ``D``
there is never done.  Instead the scalar equation ``R D β̇ = N`` is solved in the
damped least-squares (Tikhonov) sense,

    β̇_c = argmin (R D β̇ − N)² + (R δ β̇)² = N D / (R (D² + δ²)),
    δ = eps · |∇f|,   |∇f| = sqrt(f_x² + f_y²),

which equals the exact law up to a relative ``δ²/D²`` when ``|D| ≫ δ`` and is
bounded by ``|N| / (2 R δ)`` everywhere (``|D|/(D²+δ²) ≤ 1/(2δ)``).  Scaling δ with
``|∇f|`` makes ``eps`` dimensionless and independent of how ``f`` is scaled
(``D/|∇f|`` is the cosine of the angle between the sideways direction and the
path normal).  ``eps = 0`` recovers the exact law (and 0/0 on ``D = 0``); the
default ``eps = 1e-3`` is the runtime's choice.  Only ``δ²`` appears, so no
square root is evaluated in ``v_c``.  At a critical point of ``f`` (``∇f = 0``)
the law is undefined whatever the regularisation.

Time derivative (needed by Eq. 28)
----------------------------------
``v_c = [β̇_c, C]`` depends on ``q`` directly (β, ψ) and through ``f, f_x, f_y``;
by the chain rule along ``q̇ = S(q) v`` with the actual ``v``,

    d/dt β̇_c = ∇_q β̇_c · S v + ∂β̇_c/∂f ḟ + ∂β̇_c/∂f_x ḟ_x + ∂β̇_c/∂f_y ḟ_y,
    ḟ = f_x ẋ + f_y ẏ,  ḟ_x = f_xx ẋ + f_xy ẏ,  ḟ_y = f_xy ẋ + f_yy ẏ,

taken of the damped form, so ``v̇_c`` is exactly the derivative of the ``v_c``
that is used.  ``d/dt C = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from bhq.codegen import emit
from bhq.codegen.algebra import normal_matrix, trig_normal
from bhq.codegen.constraints import solve_null_space
from bhq.codegen.kinematics import QD, Q, V, shell, time_derivative
from bhq.codegen.model import default_constraints

__all__ = [
    "R",
    "FV",
    "REF",
    "GAINS",
    "KinematicLaw",
    "TrackingLaw",
    "rolling_S",
    "derive_law",
    "derive_tracking_law",
    "law_functions",
    "tracking_functions",
]

#: The radius (m).
R = sp.Symbol("R", positive=True)
#: fv = [f, f_x, f_y, f_xx, f_xy, f_yy] at (x, y).
FV: tuple[sp.Symbol, ...] = sp.symbols("f fx fy fxx fxy fyy", real=True)
#: ref = [x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d]: a timed reference for the contact point at t
#: (trajectory tracking, :func:`derive_tracking_law`).
REF: tuple[sp.Symbol, ...] = sp.symbols("xd yd dxd dyd ddxd ddyd", real=True)
#: gains = [C, k, eps]: rolling rate φ̇_c (rad/s), error decay rate (1/s), damping (-).
GAINS: tuple[sp.Symbol, ...] = sp.symbols("C k eps", real=True)


def rolling_S(radius: sp.Symbol = R) -> sp.Matrix:
    """``S(q)`` with ``q̇ = S(q) v`` (Eqs. 2, 9), from the shell's constraints.

    The rolling rows (Eq. 4) and the no-spin row (Eq. 6) of
    :func:`bhq.codegen.kinematics.shell` are the default constraints of every
    model; their null space with ``v = [β̇, φ̇]`` is found by the same routine
    the model pipeline uses (:func:`bhq.codegen.constraints.solve_null_space`).
    """
    A = default_constraints(shell(radius)).jacobian(list(QD))
    return solve_null_space(A, (2, 3), {radius: 0.1}, "shell kinematics")


@dataclass(frozen=True)
class KinematicLaw:
    """The symbolic law and its pieces.

    Attributes
    ----------
    de_p : sympy.Expr
        ``ė_p`` along ``q̇ = S v`` (Eq. 22), in ``q, v, fv, R``.
    D : sympy.Expr
        ``∂ė_p/∂β̇ / R = f_x cos ψ + f_y sin ψ``, the singular-set function.
    N : sympy.Expr
        ``−k f − C ∂ė_p/∂φ̇``: the right-hand side of ``R D β̇ = N`` (Eq. 23).
    delta2 : sympy.Expr
        ``δ² = eps² (f_x² + f_y²)``.
    beta_c : sympy.Expr
        The damped law ``N D / (R (D² + δ²))``.
    vc, dvc : sympy.Matrix
        ``[β̇_c, C]`` and its time derivative along ``q̇ = S v`` (Eq. 28).
    denominator : sympy.Expr
        ``D / |∇f|``.
    """

    S: sp.Matrix
    R: sp.Symbol
    de_p: sp.Expr
    D: sp.Expr
    N: sp.Expr
    delta2: sp.Expr
    beta_c: sp.Expr
    vc: sp.Matrix
    dvc: sp.Matrix
    denominator: sp.Expr


def _radius_of(S: sp.Matrix) -> sp.Symbol:
    named = [s for s in S.free_symbols if s.name == "R"]
    if len(named) != 1:
        raise ValueError("S must contain exactly one symbol named 'R' (pass R explicitly)")
    return named[0]


def derive_law(
    S: sp.Matrix | None = None,
    radius: sp.Symbol | None = None,
    coordinates=None,
    v=None,
    law_v: tuple[int, int] = (0, 1),
) -> KinematicLaw:
    """Derive the kinematic law for a general path (Eqs. 20-23, 26, 28).

    Parameters
    ----------
    S : sympy.Matrix n_q×n_v, optional
        ``q̇ = S(q) v``; rows 0 and 1 are ẋ and ẏ of the contact point's centre.  By
        default :func:`rolling_S` (the paper's shell).
    radius : sympy.Symbol, optional
        The radius symbol in ``S``; by default the symbol named ``R`` in ``S``.
    coordinates, v : sequence of Symbol, optional
        The model's q and v (default the shell's :data:`Q` and :data:`V`).
    law_v : (int, int)
        Indices into v of the steer rate β̇ (solved for) and the drive rate φ̇ (= C).

    Returns
    -------
    KinematicLaw

    Raises
    ------
    ValueError
        If ė_p depends on v other than linearly, or on entries of v besides the law's two.
    """
    coords = list(Q if coordinates is None else coordinates)
    vs = list(V if v is None else v)
    if S is None:
        radius = R if radius is None else radius
        S = rolling_S(radius)
    elif radius is None:
        radius = _radius_of(S)
    f, fx, fy, fxx, fxy, fyy = FV
    C, k, eps = GAINS
    steer, drive = vs[law_v[0]], vs[law_v[1]]
    qdot = S * sp.Matrix(vs)
    xdot, ydot = qdot[0], qdot[1]

    # Eq. (21)-(22): ė_p = f_x ẋ + f_y ẏ, linear in v.
    de_p = sp.expand(fx * xdot + fy * ydot)
    a = sp.diff(de_p, steer)  # coefficient of β̇ = R D
    b = sp.diff(de_p, drive)  # coefficient of φ̇
    if sp.expand(de_p - a * steer - b * drive) != 0 or (a.free_symbols | b.free_symbols) & set(vs):
        raise ValueError("ė_p must be linear in the law's two velocities and free of the others")
    D = sp.factor_terms(sp.expand(a / radius))
    if radius in D.free_symbols:
        raise ValueError("∂ė_p/∂β̇ is not R times a function of q and fv")
    # Eq. (23): ė_p = −k e_p with φ̇ = C  ⇒  R D β̇ = −k f − C b.
    N = -k * f - C * sp.factor_terms(b)
    delta2 = eps**2 * (fx**2 + fy**2)
    # Damped least-squares solution of R D β̇ = N (see the module docstring).
    beta_c = N * D / (radius * (D**2 + delta2))
    vc = sp.Matrix([beta_c, C])

    # Eq. (28) needs v̇_c: chain rule along q̇ = S v, through q and through fv.
    fdot = {f: fx * xdot + fy * ydot, fx: fxx * xdot + fxy * ydot, fy: fxy * xdot + fyy * ydot}
    dbeta_c = time_derivative(beta_c, qdot, coords) + sum(
        sp.diff(beta_c, s) * r for s, r in fdot.items()
    )
    dvc = sp.Matrix([dbeta_c, 0])

    denominator = D / sp.sqrt(fx**2 + fy**2)
    return KinematicLaw(S, radius, de_p, D, N, delta2, beta_c, vc, dvc, denominator)


_VC_DOC = """\
Desired velocity v_c = [beta_c, C] of the kinematic law (Eqs. 22, 23, 26), any path f.

With D = fx cos(psi) + fy sin(psi) and
N = -k f - C R cos(beta) (fx sin(psi) - fy cos(psi)), the law R D beta_c = N
(from de_p/dt = -k e_p, Eq. 23, with de_p/dt of Eq. 22) is solved in the damped
least-squares sense: beta_c = N D / (R (D^2 + delta^2)), delta = eps |grad f|.
This equals N / (R D) (Eq. 26 for the circle) when |D| >> delta and is bounded by
|N| / (2 R delta) near the singular set D = 0; eps = 0 gives the exact law.
(Eq. 25 as printed has a spurious factor R; Eq. 26 is the consistent form.)"""

_DVC_DOC = """\
Time derivative of v_c along q' = S(q) v with the actual v (needed by Eq. 28).

Chain rule of the damped law beta_c(beta, psi, f, fx, fy) of vc(): through q, and
through fv with f' = fx x' + fy y', fx' = fxx x' + fxy y', fy' = fxy x' + fyy y';
the second component (d/dt C) is zero."""

_DEN_DOC = """\
Normalised singular-set measure D / |grad f| = (fx cos(psi) + fy sin(psi)) / |grad f|.

The cosine of the angle between the sideways rolling direction (cos psi, sin psi)
and the path normal; the law of Eq. (26) is singular where it vanishes."""


def law_functions(law: KinematicLaw, q, v, p) -> list[emit.Function]:
    """``vc(q, fv, gains, p)``, ``dvc(q, v, fv, gains, p)``, ``denominator(q, fv)``.

    ``q``, ``v``, ``p`` are the model's :class:`emit.Arg` vectors (the radius is one
    of the parameters).  See :func:`derive_law`.
    """
    fv = emit.Arg("fv", tuple(FV), "the path f and its derivatives at (x, y)")
    gains = emit.Arg("gains", tuple(GAINS), "C (rad/s), k (1/s), eps (-)")
    return [
        emit.Function("vc", (q, fv, gains, p), law.vc, _VC_DOC),
        emit.Function("dvc", (q, v, fv, gains, p), law.dvc, _DVC_DOC),
        emit.Function("denominator", (q, fv), law.denominator, _DEN_DOC),
    ]


# -- trajectory tracking ----------------------------------------------------------------------
@dataclass(frozen=True)
class TrackingLaw:
    """The kinematic trajectory-tracking law (docs/tracking.md §2) and its pieces.

    Attributes
    ----------
    J : sympy.Matrix 2×2
        ``∂(ẋ, ẏ)/∂(w_steer, w_drive)``: the contact point's velocity is ``ṗ = J(q) w``.
    u : sympy.Matrix 2×1
        The desired contact-point velocity ``ṗ_d − k (p − p_d)``.
    vc, dvc : sympy.Matrix 2×1
        ``w_c = (JᵀJ + δ² I)⁻¹ Jᵀ u`` and its time derivative along ``q̇ = S v`` and the
        reference.
    denominator : sympy.Expr
        ``2 det J / ‖J‖_F²``, the normalised singular-set measure (±1 where J is R times
        a rotation or reflection, 0 where J is singular).
    """

    J: sp.Matrix
    u: sp.Matrix
    delta2: sp.Expr
    vc: sp.Matrix
    dvc: sp.Matrix
    denominator: sp.Expr


def derive_tracking_law(
    S: sp.Matrix | None = None,
    radius: sp.Symbol | None = None,
    coordinates=None,
    v=None,
    law_v: tuple[int, int] = (0, 1),
) -> TrackingLaw:
    """Derive the kinematic trajectory-tracking law for a model's S (docs/tracking.md §2).

    The contact point ``p = (x, y)`` (rows 0 and 1 of ``q``) moves with
    ``ṗ = J(q) w``, ``w`` the law's two velocities (the steer and drive rates, the other
    reduced velocities zero; they do not move p).  Asking for ``ė = −k e`` with
    ``e = p − p_d(t)`` (the paper's Eq. 23, for a position instead of f) means
    ``J w = u = ṗ_d − k (p − p_d)``.  ``J`` is singular where the model's angles are
    (``det J = −R² cos β`` for the paper's shell: the gimbal lock, docs/derivation.md §1),
    so the equation is solved in the damped least-squares sense, like the path law's
    (docs/derivation.md §2.1),

        w_c = argmin ‖J w − u‖² + δ² ‖w‖² = (JᵀJ + δ² I)⁻¹ Jᵀ u,   δ = eps · R,

    which is the exact inverse up to a relative δ²/σ² on each singular value σ of J and
    bounded by ‖u‖ / (2δ) everywhere.  For the shell JᵀJ = R² diag(1, cos² β): the
    sideways rate β̇_c = (cos ψ, sin ψ)·u / (R (1 + eps²)) is always available, the
    forward rate φ̇_c = cos β (sin ψ, −cos ψ)·u / (R (cos² β + eps²)) fades out within
    |cos β| ≲ eps.

    ``v̇_c`` (for the dynamic layers, Eq. 28) is the chain rule along ``q̇ = S v`` (the
    actual v) and along the reference: ``x_d' = ẋ_d``, ``ẋ_d' = ẍ_d`` (likewise y), so
    the reference enters as ``ref = [x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d]``.

    Raises
    ------
    ValueError
        If ṗ depends on v other than linearly, or on entries of v besides the law's two.
    """
    coords = list(Q if coordinates is None else coordinates)
    vs = list(V if v is None else v)
    if S is None:
        radius = R if radius is None else radius
        S = rolling_S(radius)
    elif radius is None:
        radius = _radius_of(S)
    C, k, eps = GAINS
    xd, yd, dxd, dyd, ddxd, ddyd = REF
    steer, drive = vs[law_v[0]], vs[law_v[1]]
    qdot = S * sp.Matrix(vs)
    rows = [sp.expand(qdot[0]), sp.expand(qdot[1])]
    J = sp.Matrix([[sp.diff(r, steer), sp.diff(r, drive)] for r in rows])
    for r, (a, b) in zip(rows, J.tolist(), strict=True):
        rest = sp.expand(r - a * steer - b * drive)
        if rest != 0 or (a.free_symbols | b.free_symbols) & set(vs):
            raise ValueError("ṗ must be linear in the law's two velocities and free of the others")
    x, y = coords[0], coords[1]
    u = sp.Matrix([dxd - k * (x - xd), dyd - k * (y - yd)])
    delta2 = eps**2 * radius**2
    A = normal_matrix(J.T * J) + delta2 * sp.eye(2)
    det_a = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    adj = sp.Matrix([[A[1, 1], -A[0, 1]], [-A[1, 0], A[0, 0]]])
    Jtu = J.T * u
    vc = sp.Matrix([sp.cancel((adj[i, :] * Jtu)[0] / det_a) for i in range(2)])
    refdot = {xd: dxd, yd: dyd, dxd: ddxd, dyd: ddyd}
    dvc = sp.Matrix(
        [
            time_derivative(e, qdot, coords) + sum(sp.diff(e, s) * r for s, r in refdot.items())
            for e in vc
        ]
    )
    det_j = trig_normal(J.det())
    denominator = sp.cancel(2 * det_j / trig_normal(sum(e**2 for e in J)))
    return TrackingLaw(J, u, delta2, vc, dvc, denominator)


_VC_TRAJ_DOC = """\
Desired velocity w_c of the trajectory-tracking law (docs/tracking.md §2), any reference.

The contact point moves with p' = J(q) w; asking for e' = -k e, e = p - p_d(t) (Eq. 23 for
a position), gives J w = u = p_d' - k (p - p_d), solved in the damped least-squares sense
w_c = (J^T J + delta^2 I)^-1 J^T u, delta = eps R (bounded where det J = -R^2 cos(beta) -> 0,
docs/derivation.md §2.1).  ref = [xd, yd, xd', yd', xd'', yd''] at t; gains as vc() (C unused)."""

_DVC_TRAJ_DOC = """\
Time derivative of vc_traj along q' = S(q) v with the actual v and along the reference
(xd' = dxd, dxd' = ddxd, likewise y): what the dynamic layers need (Eq. 28)."""


def tracking_functions(law: TrackingLaw, q, v, p) -> list[emit.Function]:
    """``vc_traj(q, ref, gains, p)``, ``dvc_traj(q, v, ref, gains, p)``."""
    ref = emit.Arg(
        "ref", tuple(REF), "the reference [xd, yd, dxd, dyd, ddxd, ddyd] at t (m, m/s, m/s^2)"
    )
    gains = emit.Arg("gains", tuple(GAINS), "C (rad/s, unused), k (1/s), eps (-)")
    return [
        emit.Function("vc_traj", (q, ref, gains, p), law.vc, _VC_TRAJ_DOC),
        emit.Function("dvc_traj", (q, v, ref, gains, p), law.dvc, _DVC_TRAJ_DOC),
    ]
