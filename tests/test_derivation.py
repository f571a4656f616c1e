"""Symbolic properties of the derivation, exact (trigonometric normal form)."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from bhq.codegen.algebra import is_zero, normal_matrix
from bhq.codegen.kinematics import Q, V, time_derivative
from bhq.codegen.proofs import symbolic_proofs

from .conftest import MODELS

x, y, beta, phi, psi = Q
dbeta, dphi = V


def _property2_N(d, Vbar=None):
    """dM̄/dt − 2V̄ along q̇ = S v."""
    dM = time_derivative(d.Mbar, d.S * sp.Matrix(d.v), d.coordinates)
    return normal_matrix(dM) - 2 * (d.Vbar if Vbar is None else Vbar)


def _rolling_rows(R, b, ps):
    """Rows x, y of S on the law's columns (β̇, φ̇): Eq. (9), shared by every model."""
    return sp.Matrix(
        [
            [R * sp.cos(ps), R * sp.sin(ps) * sp.cos(b)],
            [R * sp.sin(ps), -R * sp.cos(ps) * sp.cos(b)],
        ]
    )


@pytest.mark.parametrize("name", MODELS)
def test_A_times_S_is_zero(derivations, name):
    d = derivations[name]
    assert is_zero(d.A * d.S)
    assert d.S.shape == (len(d.coordinates), len(d.v))


@pytest.mark.parametrize("name", ["ball", "paper"])
def test_S_reproduces_eq9(derivations, name):
    """S(q) equals the paper's Eq. (9) with the signs of docs/derivation.md §1."""
    d = derivations[name]
    R = d.model.radius
    eq9 = _rolling_rows(R, beta, psi).col_join(sp.Matrix([[1, 0], [0, 1], [0, sp.sin(beta)]]))
    assert is_zero(d.S - eq9)


def test_bhq1_S_is_rolling_only(derivations):
    """bhq1 has no no-spin constraint: v = [β̇, φ̇, ψ̇, θ̇, α̇], the rolling rows of Eq. (9) on
    (β̇, φ̇) and every other coordinate's rate its own entry of v."""
    d = derivations["bhq1"]
    b, ps = d.coordinates[2], d.coordinates[4]
    assert [str(s) for s in d.v] == ["dbeta", "dphi", "dpsi", "dtheta", "dalpha"]
    top = _rolling_rows(d.model.radius, b, ps).row_join(sp.zeros(2, 3))
    assert is_zero(d.S - top.col_join(sp.eye(5)))


@pytest.mark.parametrize("name", ["ball", "paper"])
def test_Sdot_reproduces_eq10(derivations, name):
    d = derivations[name]
    R = d.model.radius
    dpsi = dphi * sp.sin(beta)
    eq10 = sp.Matrix(
        [
            [
                -R * dpsi * sp.sin(psi),
                R * (dpsi * sp.cos(psi) * sp.cos(beta) - dbeta * sp.sin(psi) * sp.sin(beta)),
            ],
            [
                R * dpsi * sp.cos(psi),
                R * (dpsi * sp.sin(psi) * sp.cos(beta) + dbeta * sp.cos(psi) * sp.sin(beta)),
            ],
            [0, 0],
            [0, 0],
            [0, dbeta * sp.cos(beta)],
        ]
    )
    assert is_zero(d.Sdot - eq10)


def test_Sdot_of_bhq1_is_eq10_with_an_independent_spin(derivations):
    """Eq. (10)'s rolling rows with ψ̇ its own velocity (not φ̇ sin β); the rest is constant."""
    d = derivations["bhq1"]
    R = d.model.radius
    b, ps = d.coordinates[2], d.coordinates[4]
    db, dp = d.v[0], d.v[2]
    top = sp.Matrix(
        [
            [-R * dp * sp.sin(ps), R * (dp * sp.cos(ps) * sp.cos(b) - db * sp.sin(ps) * sp.sin(b))],
            [R * dp * sp.cos(ps), R * (dp * sp.sin(ps) * sp.cos(b) + db * sp.cos(ps) * sp.sin(b))],
        ]
    )
    assert is_zero(d.Sdot - top.row_join(sp.zeros(2, 3)).col_join(sp.zeros(5, 5)))


@pytest.mark.parametrize("name", MODELS)
def test_Mbar_symmetric(derivations, name):
    d = derivations[name]
    assert is_zero(d.Mbar - d.Mbar.T)


@pytest.mark.parametrize("name", MODELS)
def test_dMbar_dt_minus_2Vbar_is_skew(derivations, name):
    """Property 2."""
    d = derivations[name]
    N = _property2_N(d)
    assert is_zero(N + N.T)
    assert not is_zero(N), "the check must not be vacuous"


@pytest.mark.parametrize("name", MODELS)
def test_regressor_identity(derivations, name):
    """Property 3: M̄ ż_r + V̄ z_r + Ḡ − φ P ≡ 0."""
    d = derivations[name]
    lhs = d.Mbar * sp.Matrix(d.dzr) + d.Vbar * sp.Matrix(d.zr) + d.Gbar
    assert is_zero(lhs - d.regressor.phi * d.regressor.P)


@pytest.mark.parametrize("name", MODELS)
def test_symbolic_proofs_report_pass(derivations, name):
    proofs = symbolic_proofs(derivations[name])
    assert len(proofs) == 4
    assert all(p.passed for p in proofs), [p.name for p in proofs if not p.passed]


@pytest.mark.parametrize("name", MODELS)
def test_property2_check_detects_a_wrong_V(derivations, name):
    """The skew test fails for a V̄ with its φ̇-φ̇ term dropped (it can fail)."""
    d = derivations[name]
    wrong = d.Vbar.copy()
    wrong[1, 1] = 0
    assert not is_zero(d.Vbar[1, 1])
    N = _property2_N(d, wrong)
    assert not is_zero(N + N.T)


def test_ball_reduced_dynamics_closed_form(derivations):
    """docs/derivation.md §3.1: M̄ = θ diag(1, cos²β), V̄ = θ[[0, ψ̇cosβ], [−ψ̇cosβ, −β̇ sinβ cosβ]]."""
    d = derivations["ball"]
    R, m, I = d.model.symbols[:3]
    th = m * R**2 + I
    dpsi = dphi * sp.sin(beta)
    assert is_zero(d.Mbar - th * sp.diag(1, sp.cos(beta) ** 2))
    Vx = th * sp.Matrix(
        [[0, dpsi * sp.cos(beta)], [-dpsi * sp.cos(beta), -dbeta * sp.sin(beta) * sp.cos(beta)]]
    )
    assert is_zero(d.Vbar - Vx)
    assert is_zero(d.Bbar - sp.eye(2))
    slope = sp.Symbol("slope", real=True)
    assert is_zero(d.Gbar.xreplace({slope: 0}))  # no gravity moment on a level floor


def test_paper_reduced_dynamics_closed_form(derivations):
    """docs/derivation.md §3.2."""
    d = derivations["paper"]
    R, m, I = d.model.symbols[:3]
    s2, c2 = sp.sin(2 * beta), sp.cos(2 * beta)
    M22 = m * R**2 * sp.cos(beta) ** 2 + I * (
        1 + sp.sin(beta) ** 2 - 2 * sp.sin(beta) * sp.cos(beta)
    )
    assert is_zero(d.Mbar - sp.diag(m * R**2 + I, M22))
    a = dphi * (m * R**2 * s2 + I * c2 - I)
    Vx = sp.Rational(1, 2) * sp.Matrix(
        [[0, a], [-a, -dbeta * (m * R**2 * s2 - I * s2 + 2 * I * c2)]]
    )
    assert is_zero(d.Vbar - Vx)
    assert is_zero(d.Bbar - sp.eye(2))


def test_bhq1_inputs_drive_the_joints_only(derivations):
    """Motor torques act on the joint coordinates (virtual work): B̄ is 5×2, the identity on
    (θ̇, α̇) and zero on the shell's rates — underactuated."""
    d = derivations["bhq1"]
    assert d.input_names == ("motor1", "motor2")
    assert is_zero(d.Bbar - sp.zeros(3, 2).col_join(sp.eye(2)))
    assert not is_zero(d.Gbar)  # the pendulum's weight


def test_paper_regressor_matches_printed_phi22_inertia_term(derivations):
    """φ22's ż_r2 coefficient is (2 − 2 sinβ cosβ − cos²β), as printed in Eq. (44)."""
    d = derivations["paper"]
    phi_ = d.regressor.phi
    col_I = list(d.regressor.P).index(d.model.symbols[2])
    coeff = sp.expand(phi_[1, col_I]).coeff(d.dzr[1])
    assert is_zero(coeff - (2 - 2 * sp.sin(beta) * sp.cos(beta) - sp.cos(beta) ** 2))


def test_ball_regressor_columns_coincide(derivations):
    """Only θ = mR² + I of the inertia is identifiable for the default model (and mR, the
    gravity column of a slope, docs/contact.md §2)."""
    rg = derivations["ball"].regressor
    R, m, I = derivations["ball"].model.symbols[:3]
    assert list(rg.P) == [m * R**2, m * R, I]
    assert rg.rank == 2
    assert is_zero(rg.phi[:, 0] - rg.phi[:, 2])
    assert rg.identifiable == (I + m * R**2, m * R)


def test_paper_regressor_full_rank(derivations):
    assert derivations["paper"].regressor.rank == 3


def test_bhq1_regressor_identifies_the_total_mass_at_R_only(derivations):
    """Every body's R² m column is the same (the centre's translation), and so is every
    R m column of a slope's gravity (docs/contact.md §2): rank 10 of 14."""
    d = derivations["bhq1"]
    rg = d.regressor
    R, m_s, m_f, m_p = d.model.symbols[:4]
    P = list(rg.P)
    cols = [P.index(R**2 * m) for m in (m_s, m_f, m_p)]
    assert is_zero(rg.phi[:, cols[0]] - rg.phi[:, cols[1]])
    assert is_zero(rg.phi[:, cols[0]] - rg.phi[:, cols[2]])
    cols = [P.index(R * m) for m in (m_s, m_f, m_p)]
    assert is_zero(rg.phi[:, cols[0]] - rg.phi[:, cols[1]])
    assert is_zero(rg.phi[:, cols[0]] - rg.phi[:, cols[2]])
    assert rg.rank == len(P) - 4 == 10
    assert sp.expand(rg.identifiable[0] - R**2 * (m_s + m_f + m_p)) == 0
    assert sp.expand(rg.identifiable[1] - R * (m_s + m_f + m_p)) == 0


def test_paper_Mbar_positive_definite_for_every_beta(derivations):
    """M̄₂₂ ≥ 0.38 I > 0 for all β (no gimbal lock in the `paper` model)."""
    d = derivations["paper"]
    R, m, I = d.model.symbols[:3]
    f = sp.lambdify(beta, d.Mbar[1, 1].subs({m: 0, I: 1}))
    b = np.linspace(-np.pi, np.pi, 20001)
    assert f(b).min() >= 0.38


def test_ball_Mbar22_vanishes_at_gimbal_lock(derivations):
    d = derivations["ball"]
    assert sp.simplify(d.Mbar[1, 1].subs(beta, -sp.pi / 2)) == 0


def test_bhq1_Mbar_singular_at_gimbal_lock_only(derivations):
    """det M̄ → 0 as cos β → 0 (the shaft vertical), at any other configuration; regular
    (positive definite) away from it."""
    d = derivations["bhq1"]
    syms = list(d.coordinates) + list(d.model.symbols)
    f = sp.lambdify(syms, d.Mbar, "numpy")
    defaults = [p.default for p in d.model.parameters]
    rng = np.random.default_rng(9)
    for b in (np.pi / 2, -np.pi / 2, 0.3):
        q = rng.uniform(-1.2, 1.2, len(d.coordinates))
        q[2] = b
        ev = np.linalg.eigvalsh(np.asarray(f(*q, *defaults), dtype=float))
        if abs(np.cos(b)) < 1e-12:
            assert ev[0] <= 1e-10 * ev[-1], ev
        else:
            assert ev[0] > 1e-6 * ev[-1], ev
