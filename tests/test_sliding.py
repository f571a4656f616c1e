"""The sliding model (issue 23, step 3, first part; docs/contact.md §4).

a. ``bhq check``'s proof of the generated sliding model passes for every model;
b. a ball (thin shell, k = 2/3) released on a 10° slope with μ_k = 0.05 below its
   μ_req = tan α k/(1 + k) slides: its centre accelerates at g (sin α − μ_k cos α), it spins
   up at μ_k m g cos α R / I, and its slip never stops;
c. on a level floor a ball started sliding (centre speed v0, no spin) rolls again at
   t = k v0 / (μ_k g (1 + k)) with speed v0 / (1 + k), having lost ½ m v0² k/(1 + k);
d. energy: T + U decreases by exactly the friction work ∫ μ_k N |u_s| dt (bhq1 on a slope).
Every expected number is from the closed forms, to 1e-6 relative.
"""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

from bhq.engine.run.sliding import slide, sliding_energy

G = 9.81
ALPHA = math.radians(10.0)


def _module(name: str):
    return importlib.import_module(f"bhq.generated.{name}")


@pytest.mark.parametrize("name", ["ball", "paper", "bhq1"])
def test_the_sliding_model_passes_its_proof(name):
    from bhq.codegen.proofs import sliding_proof

    pr = sliding_proof(_module(name))
    assert pr.passed, pr.detail


def test_a_ball_below_its_required_friction_slides_down_a_slope():
    gen = _module("ball")
    R, m = 0.1, 2.0
    I, mu = 2.0 / 3.0 * m * R**2, 0.05
    k = I / (m * R**2)
    assert mu < math.tan(ALPHA) * k / (1 + k)  # it cannot roll
    p = gen.parameters(I=I, slope=ALPHA, slope_dir=math.pi / 2)  # downhill +y
    res = slide(gen, np.zeros(5), np.zeros(4), p, mu, 1.0, direction=(0.0, 1.0))
    assert res.t_stick is None and res.t[-1] == pytest.approx(1.0)
    t = res.t[1:]
    a = G * (math.sin(ALPHA) - mu * math.cos(ALPHA))
    np.testing.assert_allclose(res.q[1:, 1], 0.5 * a * t**2, rtol=1e-6)
    np.testing.assert_allclose(res.w[1:, 1], a * t, rtol=1e-6)
    spin = mu * m * G * math.cos(ALPHA) * R / I  # rad/s², about the shaft (φ̇ < 0 rolls +y)
    np.testing.assert_allclose(-res.w[1:, 3], spin * t, rtol=1e-6)
    np.testing.assert_allclose(res.N, m * G * math.cos(ALPHA), rtol=1e-6)
    slip = res.w[1:, 1] + R * res.w[1:, 3]  # ẏ − R|φ̇|: grows, never back to zero
    assert np.all(slip > 0) and np.all(np.diff(slip) > 0)


@pytest.mark.parametrize("I", [6.67e-4, 2.0 / 3.0 * 2.0 * 0.1**2])
def test_a_ball_started_sliding_on_a_level_floor_rolls_again(I):
    gen = _module("ball")
    R, m, v0, mu = 0.1, 2.0, 1.0, 0.3
    k = I / (m * R**2)
    p = gen.parameters(I=I)
    w0 = np.array([0.0, v0, 0.0, 0.0])
    res = slide(gen, np.zeros(5), w0, p, mu, 10.0)
    t_roll = k * v0 / (mu * G * (1 + k))
    assert res.t_stick == pytest.approx(t_roll, rel=1e-6)
    assert res.w[-1, 1] == pytest.approx(v0 / (1 + k), rel=1e-6)
    assert -R * res.w[-1, 3] == pytest.approx(v0 / (1 + k), rel=1e-6)  # rolling: ẏ = R|φ̇|
    lost = 0.5 * m * v0**2 * k / (1 + k)
    E0, E1 = (sliding_energy(gen, res.q[i], res.w[i], p) for i in (0, -1))
    assert E0 - E1 == pytest.approx(lost, rel=1e-6)
    assert res.work[-1] == pytest.approx(lost, rel=1e-6)


def test_sliding_dissipates_exactly_the_friction_work():
    """bhq1 on a 10° slope, sliding across it with its pendulum swinging: at every step end
    (T + U)(t) + ∫ μ_k N |u_s| dt stays at its start, to 1e-9 of the kinetic energy."""
    gen = _module("bhq1")
    p = gen.parameters(slope=ALPHA, slope_dir=0.3)
    q0 = np.array([0.0, 0.0, 0.1, 0.0, 0.2, 0.5, -0.3])
    w0 = np.array([0.4, -0.3, 0.1, 0.5, 0.2, 0.8, -0.6])
    res = slide(gen, q0, w0, p, 0.2, 0.5)
    E = np.array([sliding_energy(gen, q, w, p) for q, w in zip(res.q, res.w, strict=True)])
    T = np.array([0.5 * w @ gen.Mbar_slide(q, p) @ w for q, w in zip(res.q, res.w, strict=True)])
    assert res.work[-1] > 0.05 * T.max()  # friction did work
    assert np.max(np.abs(E + res.work - E[0])) < 1e-9 * T.max()


@pytest.mark.parametrize("name", ["ball", "paper", "bhq1"])
def test_slide_terms_are_the_sliding_functions_at_once(name):
    """``slide_terms`` (one call, what a run steps on) equals the separate generated
    functions: M̄_s, B̄_s, V̄_s w + Ḡ_s, J_s, and N = n₀ + n₁·ẇ of ``contact_force_slide``."""
    from bhq.engine.run.sliding import terms

    gen = _module(name)
    rng = np.random.default_rng(7)
    p = gen.parameters(slope=0.2, slope_dir=0.7)
    nq, nw = len(gen.Q_NAMES), len(gen.V_NAMES) + 2
    for _ in range(5):
        q, w, dw = rng.normal(size=nq) * 0.5, rng.normal(size=nw), rng.normal(size=nw)
        T = terms(gen, q, w, p)
        np.testing.assert_allclose(T.M, gen.Mbar_slide(q, p), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(T.B, gen.Bbar_slide(q, p), rtol=1e-12, atol=1e-14)
        VG = gen.Vbar_slide(q, w, p) @ w + gen.Gbar_slide(q, p)
        np.testing.assert_allclose(T.VG, VG, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(T.J, gen.slip_jacobian(q, p), rtol=1e-12, atol=1e-14)
        N = gen.contact_force_slide(q, w, dw, p)[2]
        assert T.n0 + T.n1 @ dw == pytest.approx(N, rel=1e-11, abs=1e-11)
