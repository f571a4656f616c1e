"""Energy balance and constraints of the passive reduced dynamics (τ = 0)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import generated.ball
import generated.paper


def _passive(mod, p):
    def rhs(t, s):
        q, v = s[:5], s[5:]
        Mb = mod.Mbar(q, p)
        acc = np.linalg.solve(Mb, -mod.Vbar(q, v, p) @ v - mod.Gbar(q, p))
        return np.concatenate([mod.S(q, p) @ v, acc])

    return rhs


@pytest.mark.parametrize("mod", [generated.ball, generated.paper], ids=["ball", "paper"])
def test_passive_dynamics_conserve_energy_and_satisfy_constraints(mod):
    p = mod.parameters()
    s0 = np.array([3.0, 3.0, 0.3, 0.0, 0.2, 0.4, -0.7])
    sol = solve_ivp(
        _passive(mod, p), (0, 10), s0, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True
    )
    assert sol.success
    t = np.linspace(0, 10, 400)
    S_ = sol.sol(t).T
    q, v = S_[:, :5], S_[:, 5:]
    E = mod.energy(q, v, p)
    drift = np.max(np.abs(E - E[0])) / abs(E[0])
    assert drift <= 1e-8
    # constraints: A(q) q̇ = 0 along the trajectory, with q̇ from the integrated RHS
    qd = np.array([_passive(mod, p)(0, s)[:5] for s in S_])
    res = np.einsum("nij,nj->ni", mod.A(q, p), qd)
    assert np.max(np.abs(res)) <= 1e-12
    # the motion is not trivial: the ball rolls and turns
    assert np.ptp(q[:, 0]) > 1e-2 and np.ptp(q[:, 4]) > 1e-2


def test_energy_drift_check_detects_a_wrong_sign():
    """With V̄ of the wrong sign the same check fails (the test can fail)."""
    mod, p = generated.paper, generated.paper.parameters()

    def rhs(t, s):
        q, v = s[:5], s[5:]
        acc = np.linalg.solve(mod.Mbar(q, p), +mod.Vbar(q, v, p) @ v)
        return np.concatenate([mod.S(q, p) @ v, acc])

    sol = solve_ivp(
        rhs, (0, 10), [3, 3, 0.3, 0, 0.2, 0.4, -0.7], method="DOP853", rtol=1e-12, atol=1e-12
    )
    q, v = sol.y[:5].T, sol.y[5:].T
    E = mod.energy(q, v, p)
    assert np.max(np.abs(E - E[0])) / abs(E[0]) > 1e-6
