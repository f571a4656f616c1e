"""Runs on a floor of finite friction, ``--friction`` (issue 23; docs/contact.md §5).

a. a thin shell released on a 10° slope below the friction rolling needs slides from the
   start: its centre moves as ½ g (sin α − μ_k cos α) t² (the closed form), to the sliding
   steps' first order (the error halves with the step), N = m g cos α, |F_t| = μ_k N;
b. above the friction rolling needs (and with μ far above μ_req on bhq1's path) the run is
   the frictionless run, sample for sample;
c. the friction cone holds at every sample: μ_req ≤ μ_s where it rolls, |F_t| = μ_k N where
   it slides;
d. energy: a passive bhq1 sliding down a slope keeps T + U + the friction work constant
   to the sliding steps' first order;
e. bhq1 on the parabola with μ = 0.05 slips at the start (the acceptance run) and still
   converges; the slip metrics add up;
f. bad input: one line, exit 2.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bhq.engine import SimConfig, run_sim
from bhq.engine.run.sliding import sliding_energy
from bhq.engine.run.slipping import U_GLIDE
from tests.conftest import one_line

G = 9.81
ALPHA = math.radians(10.0)
THIN = 2.0 / 3.0 * 2.0 * 0.1**2  # the thin shell's I = (2/3) m R² (ball: m = 2, R = 0.1)


def _shell_on_slope(mu: float | None, step: float = 1e-4, t_end: float = 1.0):
    return run_sim(SimConfig(model="ball", controller="open-loop", inputs="0, 0", t_end=t_end,
                             q0=(0.0,) * 5, slope=10.0, slope_dir=90.0, friction=mu,
                             slip_step=step, param={"I": THIN}, method="DOP853",
                             rtol=1e-12, atol=1e-12))  # fmt: skip


def test_a_thin_shell_below_its_required_friction_slides_as_the_closed_form():
    mu, m = 0.05, 2.0
    k = THIN / (m * 0.1**2)
    assert mu < math.tan(ALPHA) * k / (1 + k)  # rolling would need more
    a = G * (math.sin(ALPHA) - mu * math.cos(ALPHA))  # the centre's acceleration
    a_slip = a - mu * G * math.cos(ALPHA) / k  # the slip's: ẏ − R|φ̇| (docs/contact.md §4)
    for h in (2e-4, 1e-4):
        res = _shell_on_slope(mu, h)
        t, y = res.t[1:], res.q[1:, 1]
        # friction steps (semi-implicit Euler: y_n = ½ a t_n (t_n + h) under a constant
        # acceleration) until the slip reaches U_GLIDE, then the exact ODE: y is ½ a t² but
        # for the steps' offset ½ a h t_glide
        t_glide = U_GLIDE / a_slip + 2 * h
        assert np.max(np.abs(y - 0.5 * a * t**2)) <= 0.5 * a * h * t_glide
        np.testing.assert_allclose(res.extra["dy"][1:], a * t, rtol=1e-9)  # ẏ exact
        assert res.metrics["slip_events"] == 1 and res.metrics["time_slipping"] == pytest.approx(
            1.0
        )
        np.testing.assert_allclose(res.extra["N"][1:], m * G * math.cos(ALPHA), rtol=1e-9)
        np.testing.assert_allclose(res.extra["F_t"][1:], mu * m * G * math.cos(ALPHA), rtol=1e-9)
        assert np.all(res.extra["slipping"][1:] == 1)
        # the slip grows at a_slip: never back to rolling on this slope
        np.testing.assert_allclose(res.extra["u_s"][1:][t > t_glide], a_slip * t[t > t_glide],
                                   rtol=1e-6)  # fmt: skip


def test_with_friction_to_spare_the_run_is_the_frictionless_run():
    free = _shell_on_slope(None)
    held = _shell_on_slope(0.5)  # μ_req = tan α k/(1+k) = 0.07
    assert held.metrics["slip_events"] == 0
    np.testing.assert_array_equal(held.t, free.t)
    np.testing.assert_array_equal(held.q, free.q)
    np.testing.assert_array_equal(held.v, free.v)


def test_bhq1_with_friction_far_above_its_need_runs_as_without():
    cfg = {"model": "bhq1", "path": "parabola", "t_end": 5.0}
    free = run_sim(SimConfig(**cfg))
    held = run_sim(SimConfig(**cfg, friction=2.0))  # its max μ_req is 0.77, at t = 0
    assert held.metrics["slip_events"] == 0
    assert free.metrics["max_mu_req"] < 2.0
    np.testing.assert_array_equal(held.q, free.q)
    np.testing.assert_array_equal(held.xc, free.xc)


@pytest.fixture(scope="module")
def bhq1_slips():
    return run_sim(SimConfig(model="bhq1", path="parabola", friction=0.05))


def test_the_friction_cone_holds_at_every_sample(bhq1_slips):
    res, mu = bhq1_slips, 0.05
    on = res.extra["slipping"] > 0
    assert on.any() and (~on).any()
    assert np.all(res.extra["mu_req"][~on] <= mu * (1 + 1e-9))
    np.testing.assert_allclose(res.extra["F_t"][on], mu * res.extra["N"][on], rtol=1e-9)
    assert np.all(res.extra["u_s"][on] > 0) and np.all(res.extra["u_s"][~on] == 0)


def test_bhq1_on_the_parabola_slips_at_its_start_and_still_converges(bhq1_slips):
    m = bhq1_slips.metrics
    assert bhq1_slips.status == "ok" and m["converged"]
    assert m["slip_events"] >= 1 and m["first_slips"][0][0] == 0.0
    assert m["time_slipping"] == pytest.approx(sum(b - a for a, b in m["first_slips"]))
    assert 0 < m["distance_slipped"] and 0 < m["friction_work"]
    # the work is μ_k N |u_s| summed over the slip: between its bounds by N's range
    N = bhq1_slips.extra["N"]
    assert m["friction_work"] <= 0.05 * float(np.max(N)) * m["distance_slipped"] * 1.001
    assert m["friction_work"] >= 0.05 * float(np.min(N)) * m["distance_slipped"] * 0.999


def _passive_bhq1_slide(h: float):
    """bhq1 released across a 10° slope with its pendulum raised, μ = 0.01: it slides."""
    res = run_sim(SimConfig(model="bhq1", controller="open-loop", inputs="0, 0", t_end=0.5,
                            q0=(0, 0, 0, 0, 0, 0.6, 0.3), slope=10.0, slope_dir=90.0,
                            friction=0.01, slip_step=h))  # fmt: skip
    from bhq.engine.model.load import load_model

    model = load_model("bhq1")
    p = model.parameter_vector({"slope": ALPHA, "slope_dir": math.pi / 2})
    idx = np.flatnonzero(res.extra["slipping"] > 0)
    return res, model.module, p, idx


def test_sliding_dissipates_the_friction_work_to_the_steps_order():
    drift = []
    for h in (1e-4, 5e-5):
        res, gen, p, idx = _passive_bhq1_slide(h)
        assert res.metrics["time_slipping"] > 0.4  # it slides nearly all the way
        # T + U + W at the sliding samples (their w: the record of the slip)
        x = res.extra
        E = np.array([sliding_energy(gen, res.q[i], np.r_[x["dx"][i], x["dy"][i], res.v[i]], p)
                      for i in idx])  # fmt: skip
        total = E + x["W_f"][idx]
        T = E - np.array([gen.energy(res.q[i], np.zeros(len(gen.V_NAMES)), p) for i in idx])
        drift.append(float(np.max(np.abs(total - total[0])) / np.max(T)))
    assert drift[1] < 2e-3
    assert drift[0] / drift[1] == pytest.approx(2.0, rel=0.15)  # first order


@pytest.mark.parametrize(
    ("argv", "text"),
    [
        (("--friction", "0.3", "--friction-kinetic", "0.5"), "exceeds --friction"),
        (("--friction-kinetic", "0.2"), "needs --friction"),
        (("--friction", "0"), "friction"),
        (("--friction", "0.3", "--controller", "kinematic"), "integrates no dynamics"),
        (("--friction", "0.3", "--model", "paper", "--controller", "smc"), "--boundary-layer"),
    ],
)
def test_bad_friction_is_one_line_and_exit_2(capsys, tmp_path, argv, text):
    line = one_line(capsys, 2, "sim", "--t-end", "1", "--no-plot", "--out", str(tmp_path / "r"),
                    *argv)  # fmt: skip
    assert text in line
