"""Independent cross-derivation: Lagrange multipliers instead of the null-space projection.

sympy.physics.mechanics.LagrangesMethod forms the full Euler-Lagrange equations
of the same Lagrangian with the nonholonomic constraints and their multipliers;
solved at random states and torques they must give the same q̈ as the reduced
model (Eqs. 12-16).  See :func:`bhq.codegen.proofs.lagrange_multiplier_proof`.
"""

from __future__ import annotations

import dataclasses

import pytest

from bhq.codegen.proofs import lagrange_multiplier_proof

from .conftest import MODELS


@pytest.mark.parametrize("name", [*MODELS, "aniso"])
def test_reduced_dynamics_agree_with_lagrange_multipliers(name, derivations, aniso_file):
    d = derivations[str(aniso_file) if name == "aniso" else name]
    proof = lagrange_multiplier_proof(d)
    assert proof.passed, proof.detail


@pytest.mark.parametrize("name", ["ball", "paper"])
def test_cross_derivation_detects_a_wrong_Vbar(derivations, name):
    """A V̄ with its φ̇-φ̇ term dropped disagrees with the multiplier form (the check can fail).
    (Not bhq1: its multiplier form takes 5 s to build, and Property 2 already fails a wrong V̄
    of every model, test_derivation.py.)"""
    d = derivations[name]
    wrong = d.Vbar.copy()
    wrong[1, 1] = 0
    proof = lagrange_multiplier_proof(dataclasses.replace(d, Vbar=wrong))
    assert not proof.passed
