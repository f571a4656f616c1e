"""Energy balance and constraints of the generated reduced dynamics: passive (τ = 0) they
conserve T + U (drift measured against max T) and keep A(q) q̇ = 0; with inputs, T + U changes
by the inputs' work τᵀ B̄ᵀ v."""

from __future__ import annotations

import importlib
import re
import types

import numpy as np
import pytest

from bhq.codegen.proofs import energy_proof, power_proof

from .conftest import MODELS

#: What the proofs read from a generated module.
USED = (
    "parameters", "Mbar", "Vbar", "Gbar", "Bbar", "S", "A", "energy", "kinetic_energy",
    "Q_NAMES", "V_NAMES", "INPUT_NAMES",
)  # fmt: skip
G = 9.81


def _mod(name: str):
    return importlib.import_module(f"bhq.generated.{name}")


def _edited(mod, **replace):
    """The module's functions with some replaced (an injected error)."""
    ns = types.SimpleNamespace(**{k: getattr(mod, k) for k in USED})
    for k, v in replace.items():
        setattr(ns, k, v)
    return ns


def _number(detail: str) -> float:
    """The proof's measured error: the number after 'drift' / 'error'."""
    m = re.search(r"(?:drift|error) (\S+) of max T", detail)
    assert m, detail
    return float(m.group(1))


@pytest.mark.parametrize("name", MODELS)
def test_passive_dynamics_conserve_energy_and_satisfy_constraints(name):
    proof = energy_proof(_mod(name))
    assert proof.passed, proof.detail
    assert _number(proof.detail) <= 1e-8


@pytest.mark.parametrize("name", MODELS)
def test_with_inputs_energy_changes_by_the_inputs_work(name):
    proof = power_proof(_mod(name))
    assert proof.passed, proof.detail
    assert _number(proof.detail) <= 1e-8


@pytest.mark.parametrize("name", ["ball", "paper"])
def test_energy_drift_check_detects_a_wrong_sign(name):
    """With V̄ of the wrong sign the same check fails (the test can fail).  (bhq1's wrong-sign
    run diverges, |A q̇| ~ 1e79, and takes 50 s: it is tested with a dissipative V̄ below.)"""
    mod = _mod(name)
    wrong = _edited(mod, Vbar=lambda q, v, p: -mod.Vbar(q, v, p))
    proof = energy_proof(wrong)
    assert not proof.passed
    assert _number(proof.detail) > 1e-8


@pytest.mark.parametrize("name", MODELS)
def test_energy_checks_detect_a_dissipative_Vbar(name):
    """V̄ + 0.05 M̄ damps v at 0.05 1/s: the passive energy drifts and with inputs it falls
    below the work done (the tests can fail).  Not the wrong sign: with inputs that blows up, and DOP853 at rtol 1e-12 takes
    minutes; nor a damping c·I, which is stiff on bhq1's small joint inertias."""
    mod = _mod(name)
    wrong = _edited(mod, Vbar=lambda q, v, p: mod.Vbar(q, v, p) + 0.05 * mod.Mbar(q, p))
    for proof in (power_proof(wrong), energy_proof(wrong)):
        assert not proof.passed
        assert _number(proof.detail) > 1e-8


def test_energy_check_sees_gravity():
    """bhq1's pendulum: without Ḡ the passive dynamics no longer conserve T + U."""
    mod = _mod("bhq1")
    proof = energy_proof(_edited(mod, Gbar=lambda q, p: 0.0 * mod.Gbar(q, p)))
    assert not proof.passed
    assert _number(proof.detail) > 1e-8


def test_drift_is_measured_against_the_kinetic_energy():
    """U carries a constant (m g R for the ball) that would make any drift look small
    relative to T + U: the drift is relative to max T."""
    mod = _mod("ball")
    # A drift of 1e-6 of T + U: (T + U) is ≈ 2 J, max T ≈ 4e-4 J on the proof's trajectory.
    drifting = _edited(mod, energy=lambda q, v, p: mod.energy(q, v, p) * (1 + 1e-6 * q[..., 0]))
    proof = energy_proof(drifting)
    assert not proof.passed and _number(proof.detail) > 1e-6


def test_energy_is_the_kinetic_energy_of_the_rolling_ball():
    """ball: T + U = ½ θ (β̇² + cos²β φ̇²) + m g R on q̇ = S v, θ = mR² + I (docs/derivation.md §3.1).

    U = m g z_G with the centre at height R: a constant, kept so that an edited
    model with an offset centre of mass gets the right energy.
    """
    mod = _mod("ball")
    p = mod.parameters()
    R, m, I = p[:3]
    q = np.array([0.3, -1.0, 0.7, 0.2, 1.1])
    v = np.array([0.4, -0.9])
    th = m * R**2 + I
    T = 0.5 * th * (v[0] ** 2 + np.cos(q[2]) ** 2 * v[1] ** 2)
    assert mod.kinetic_energy(q, v, p) == pytest.approx(T, rel=1e-14)
    assert mod.energy(q, v, p) == pytest.approx(T + m * G * R, rel=1e-14)


def test_paper_potential_is_its_mass_at_the_centre():
    """The paper's energy has no potential of its own: U is its mass m at the centre,
    m g R on a level floor (constant), −m g·(x, y, R) on a slope (docs/contact.md §2)."""
    mod = _mod("paper")
    rng = np.random.default_rng(1)
    q, v = rng.normal(size=(20, 5)), rng.normal(size=(20, 2))
    p = mod.parameters()
    R, m = p[:2]
    U = mod.energy(q, v, p) - mod.kinetic_energy(q, v, p)
    np.testing.assert_allclose(U, m * G * R, rtol=1e-13)
    a, d = 0.2, 0.7
    U = mod.energy(q, v, mod.parameters(slope=a, slope_dir=d)) - mod.kinetic_energy(q, v, p)
    want = m * G * (R * np.cos(a) - np.sin(a) * (np.cos(d) * q[:, 0] + np.sin(d) * q[:, 1]))
    np.testing.assert_allclose(U, want, rtol=1e-12, atol=1e-12)


def test_bhq1_potential_is_gravity_on_every_body():
    """U = g (R (m_s + m_f + m_p) − m_p l cos β) with the pendulum straight below the shaft
    (φ = θ, α = 0): the centre at height R, the pendulum's centre of mass l below it, tilted
    by β with the shaft."""
    mod = _mod("bhq1")
    p = mod.parameters(m_p=0.7, l=0.045)
    P = {par.name: x for par, x in zip(mod.PARAMETERS, p, strict=True)}
    rng = np.random.default_rng(2)
    for _ in range(10):
        x, y, b, ph, ps = rng.uniform(-1.2, 1.2, 5)
        q = np.array([x, y, b, ph, ps, ph, 0.0])
        v = rng.normal(size=5)
        U = mod.energy(q, v, p) - mod.kinetic_energy(q, v, p)
        want = G * (P["R"] * (P["m_s"] + P["m_f"] + P["m_p"]) - P["m_p"] * P["l"] * np.cos(b))
        assert U == pytest.approx(want, rel=1e-12)
        assert mod.kinetic_energy(q, v, p) > 0
