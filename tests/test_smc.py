"""Acceptance tests of the adaptive sliding-mode controller (Eqs. 41-52, 57-58).

Scenario of the paper's Figs. 9-10 (docs/derivation.md §§5-6): the circle from
q(0) = [3, 3, 0, 0, 0], τ_d = 5 sin t on both channels, and a model error (plant
m = 2.4 kg against the controller's 2 kg).  Distances to the circle are
| sqrt(x² + y²) − 4 | (not e_p).  `bhq sim` integrates the exact sgn with the set-valued
implicit Euler of bhq.engine.integrate.setvalued (on a batch of one: the code of `bhq sweep`) and
sat(s/ε) with Radau.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bhq.engine.config import SimConfig, load_toml, merge, to_toml
from bhq.engine.run.simulate import build, run_sim
from bhq.errors import BhqError

ROOT = Path(__file__).resolve().parents[1]
ROBUST = {"path": "circle", "t_end": 30.0, "disturbance": "sin:5:1", "plant": {"m": 2.4}}
#: The bound stated for the SMC after the transient (over t in [20, 30] s).  Measured:
#: 9.8e-8 m with the exact sgn, 2.7e-4 m with sat(s/0.01) (docs/derivation.md: 1.5 µm with
#: RK4 and a chattering sgn, 0.27 mm with sat(s/0.01)).
BOUND_SGN = 1e-5
BOUND_SAT = 1e-3


def _run(**kw):
    return run_sim(merge(SimConfig(), kw))


def _dist(res):
    return np.abs(np.hypot(res.q[:, 0], res.q[:, 1]) - 4.0)


def _late(res, t0=20.0):
    return float(np.max(_dist(res)[res.t >= t0]))


@pytest.fixture(scope="module")
def smc_sgn():
    return _run(**ROBUST, controller="smc", model="paper")


@pytest.fixture(scope="module")
def smc_sat():
    return _run(**ROBUST, controller="smc", model="paper", boundary_layer=0.01)


def test_smc_sgn_follows_under_disturbance_and_model_error(smc_sgn):
    res = smc_sgn
    assert res.status == "ok", res.message
    assert res.metrics["integrator_method"] == "set-valued"
    assert res.metrics["integrator_h"] == 1e-2 and res.metrics["integrator_h_reach"] == 2e-5
    assert _late(res) < BOUND_SGN
    # P̂ stays bounded (it adapts during the reaching phase only)
    P_hat = res.xc[:, 2:]
    assert np.all(np.isfinite(P_hat)) and np.max(np.abs(P_hat)) < 0.1
    assert res.metrics["P_hat_final"] == res.xc[-1, 2:].tolist()
    # after the transient the torque is the disturbance's compensation, |τ| ≈ 5 N m
    late = res.t >= 20.0
    assert np.max(np.abs(res.tau[late])) < 6.0
    assert res.metrics["torque_total_variation"] > 0


def test_smc_sat_follows_under_disturbance_and_model_error(smc_sat):
    res = smc_sat
    assert res.status == "ok", res.message
    assert res.metrics["integrator_method"] == "Radau"
    assert _late(res) < BOUND_SAT
    assert np.max(np.abs(res.xc[:, 2:])) < 0.1
    # the boundary layer trades accuracy: worse than the exact sgn
    assert _late(res) > 10 * BOUND_SGN


def test_smc_sgn_result_does_not_depend_on_the_step(smc_sgn):
    # Halve both steps of the set-valued scheme: the late distance stays below the
    # bound and changes by less than 2e-8 m (measured: 9.82e-8 -> 9.34e-8 ... 9.06e-8).
    fine = _run(**ROBUST, controller="smc", model="paper", smc_h=5e-3, smc_h_reach=1e-5)
    assert fine.status == "ok"
    assert _late(fine) < BOUND_SGN
    assert abs(_late(fine) - _late(smc_sgn)) < 2e-8
    # and the whole trajectory agrees to well below the bound
    n = min(fine.t.size, smc_sgn.t.size)
    np.testing.assert_array_equal(fine.t[:n], smc_sgn.t[:n])
    assert np.max(np.abs(fine.q[:n, :2] - smc_sgn.q[:n, :2])) < 1e-3
    # P̂ (set in the 10 ms reaching phase) is first order in h_reach: within 2 %
    assert np.allclose(fine.xc[-1, 2:], smc_sgn.xc[-1, 2:], rtol=0.02)


def test_smc_sat_result_does_not_depend_on_the_tolerance(smc_sat):
    loose = _run(
        **ROBUST, controller="smc", model="paper", boundary_layer=0.01, rtol=1e-6, atol=1e-9
    )
    assert loose.status == "ok"
    # measured: 2.7315319e-4 (rtol 1e-8) against 2.7315310e-4 (rtol 1e-6)
    assert abs(_late(loose) - _late(smc_sat)) < 1e-7


@pytest.mark.parametrize("method", ["LSODA", "BDF"])
def test_boundary_layer_with_other_implicit_solvers_agrees(method, smc_sat):
    # (An explicit solver crawls: DOP853 needs about 28 s for the first second.)
    res = _run(**ROBUST, controller="smc", model="paper", boundary_layer=0.01, method=method)
    assert res.status == "ok"
    assert res.metrics["integrator_method"] == method
    assert abs(_late(res) - _late(smc_sat)) < 1e-6


def test_pd_fails_under_the_same_conditions():
    res = _run(**ROBUST, controller="pd", model="paper")
    # docs/derivation.md §6: PD fails within a second, at the singular set of the law
    assert res.status in ("diverged", "failed"), res.message
    assert res.t_stop < 1.0
    assert "\n" not in res.message and f"{res.t_stop:.3g}"[:3] in res.message
    # where it stops the forward direction is nearly radial (the law's singular set),
    # and the message says so
    assert abs(res.den[-1]) < 0.1
    assert "singular set" in res.message
    assert _dist(res)[-1] > 0.05


@pytest.mark.parametrize(("controller", "bl"), [("smc", None), ("smc", 0.01), ("pd", None)])
def test_ball_model_stops_cleanly_at_the_gimbal_lock(controller, bl):
    kw = {**ROBUST, "controller": controller, "model": "ball", "boundary_layer": bl}
    res = _run(**kw)
    assert res.status == "gimbal_lock", res.message
    assert res.metrics["status"] == "gimbal_lock"
    assert res.t_stop < 1.0
    assert abs(abs(res.beta_stop) - math.pi / 2) < 0.2
    msg = res.message
    assert "\n" not in msg and "gimbal lock" in msg and "t = " in msg and "beta = " in msg
    assert f"t = {res.t_stop:.6g} s" in msg and f"beta = {res.beta_stop:.6g}" in msg
    assert np.all(np.isfinite(res.q)) and res.t[-1] == pytest.approx(res.t_stop)
    assert np.all(np.isfinite(res.xc)) and np.all(np.isfinite(res.tau))


@pytest.mark.parametrize("bl", [None, 0.01])
def test_smc_excessive_acceleration_away_from_the_lock_is_divergence(bl):
    """Ball model, accel_max = 1 rad/s^2: the bound is exceeded with the shaft far from
    vertical: "diverged" (in the set-valued scheme and in Radau), not "gimbal_lock"."""
    res = _run(**ROBUST, controller="smc", model="ball", boundary_layer=bl, accel_max=1.0)
    assert res.status == "diverged", res.message
    assert res.metrics["status"] == "diverged"
    assert "\n" not in res.message and "away from the singular set" in res.message
    assert "gimbal lock" not in res.message
    assert res.t_stop < 0.1 and abs(math.cos(res.beta_stop)) > 0.9
    assert np.all(np.isfinite(res.q)) and res.t[-1] == pytest.approx(res.t_stop)


def test_smc_converges_without_disturbance_exact_model():
    res = _run(path="circle", controller="smc", model="paper", t_end=30.0)
    assert res.status == "ok", res.message
    assert _late(res) < BOUND_SGN
    assert abs(res.e_p[-1]) < 1e-3 * abs(res.e_p[0])


def test_smc_sat_converges_on_the_parabola_without_disturbance():
    res = _run(path="parabola", controller="smc", model="paper", t_end=20.0, boundary_layer=0.01)
    assert res.status == "ok", res.message
    assert abs(res.e_p[-1]) < 1e-2 * abs(res.e_p[0])


def test_smc_short_run_that_has_not_converged_is_not_converged():
    res = _run(path="circle", controller="smc", model="paper", t_end=1.0)
    assert res.status == "not_converged", res.message
    assert "did not converge" in res.message and "\n" not in res.message
    assert res.t[-1] == 1.0


def test_p0_sets_the_initial_estimate_of_the_models_length():
    """P0 has one value per P_NAMES of the model; the SMC's states are z_d and P̂ (the
    generated STATES), one P̂ per regressor parameter."""
    res = _run(path="circle", controller="smc", model="paper", t_end=1.0, P0=(0.02, 0.2, 6.67e-4))
    assert res.xc[0, 2:].tolist() == [0.02, 0.2, 6.67e-4]
    assert res.state_names == ("zd1", "zd2", "P_hat_R2_m", "P_hat_R_m", "P_hat_I")
    b = build(merge(SimConfig(), {"path": "circle", "controller": "smc", "model": "paper"}))
    mod = b.model.module
    assert len(b.y0) == b.model.n_q + b.model.n_v + 2 + len(mod.P_NAMES) == b.loop.n_y
    assert b.loop.state_names == tuple(mod.STATES["smc"])
    # z_d(0) = z(0), P̂(0) = 0 by default
    np.testing.assert_array_equal(b.y0[7:9], b.y0[list(mod.LAW_Q)])
    np.testing.assert_array_equal(b.y0[9:], 0.0)
    with pytest.raises(BhqError, match="P0 must have 3 values") as ei:
        _run(path="circle", controller="smc", model="paper", t_end=1.0, P0=(1.0,))
    assert "R**2*m, R*m, I" in str(ei.value)


def test_zero_boundary_layer_is_the_exact_sgn():
    a = _run(path="circle", controller="smc", model="paper", t_end=2.0)
    b = _run(path="circle", controller="smc", model="paper", t_end=2.0, boundary_layer=0.0)
    assert b.metrics["integrator_method"] == "set-valued"
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.xc, b.xc)


@pytest.mark.parametrize(
    "kw, fragment",
    [
        ({"gamma": -1.0}, "gamma"),
        ({"gamma": 0.0}, "gamma"),
        ({"smc_K": (-1.0, 1.0)}, "smc_K"),
        ({"smc_r": (1.0, 0.0)}, "smc_r"),
        ({"d1": -10.0}, "d1"),
        ({"d2": -1.0}, "d2"),
        ({"d3": -0.5}, "d3"),
        ({"d1": 0.0}, "d1"),
        ({"boundary_layer": -0.01}, "boundary_layer"),
        ({"disturbance": "sin:5:x"}, "disturbance"),
        ({"disturbance": "sin:5"}, "disturbance"),
        ({"method": "set-valued", "boundary_layer": 0.01}, "set-valued"),
        ({"smc_h": 0.0}, "smc_h"),
        ({"smc_h_reach": -1e-5}, "smc_h_reach"),
        ({"P0": (1.0, 2.0, 3.0, 4.0)}, "P0 must have 3 values"),
    ],
)
def test_bad_smc_settings_are_one_line_errors(kw, fragment):
    with pytest.raises(BhqError) as exc:
        _run(path="circle", controller="smc", model="paper", t_end=1.0, **kw)
    assert fragment in str(exc.value) and "\n" not in str(exc.value)


def test_set_valued_is_only_for_the_smc():
    with pytest.raises(BhqError, match="set-valued") as exc:
        _run(path="circle", controller="pd", model="paper", t_end=1.0, method="set-valued")
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize(
    "args",
    [["--gamma", "-1"], ["--d1", "-10"], ["--d2", "-1"], ["--smc-K", "-1,1"],
     ["--disturbance", "sin:5"], ["--boundary-layer", "-0.1"], ["--P0", "1,2,3,4"]],
)  # fmt: skip
def test_cli_bad_input_exit_2_one_line(args, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from bhq.cli.app import main; sys.exit(main(sys.argv[1:]))",
         "sim", "--path", "circle", "--controller", "smc", "--model", "paper", "--t-end", "1",
         "--no-plot", "--out", str(tmp_path / "o"), *args],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("bhq: error: ") and args[0][2:].replace("-", "_") in lines[0]
    assert not (tmp_path / "o").exists()


def test_cli_smc_outputs(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from bhq.cli.app import main; sys.exit(main(sys.argv[1:]))",
         "sim", "--path", "circle", "--controller", "smc", "--model", "paper", "--t-end", "5",
         "--disturbance", "sin:5:1", "--plant-m", "2.4", "--plant-I", "8e-4", "--boundary-layer",
         "0.01", "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    for col in ("P_hat_R2_m", "P_hat_I", "s1", "s2", "zd1", "zd2", "tau1"):
        assert col in header
    mt = json.loads((out / "metrics.json").read_text())
    assert mt["controller"] == "smc" and mt["boundary_layer"] == 0.01
    assert mt["plant_parameters"]["m"] == 2.4 and mt["plant_parameters"]["I"] == 8e-4
    assert mt["controller_parameters"]["m"] == 2.0
    assert mt["P_true_plant"] == pytest.approx([0.024, 0.24, 8e-4])  # mR², mR, I
    assert mt["torque_total_variation"] > 0
    assert (out / "P_hat.png").stat().st_size > 1000


def test_torque_total_variation_for_pd_too():
    res = _run(path="circle", controller="pd", model="paper", t_end=5.0)
    assert res.metrics["torque_total_variation"] > 0


@pytest.mark.parametrize("method", ["DOP853", "Radau", "LSODA"])
def test_exact_sgn_with_an_adaptive_solver_is_refused(method):
    # they would stall (measured: DOP853 does not finish 0.1 s in 2 minutes)
    for bl in (None, 0.0):
        with pytest.raises(BhqError, match="exact sgn"):
            _run(path="circle", controller="smc", model="paper", t_end=1.0, method=method,
                 boundary_layer=bl)  # fmt: skip


def test_toml_round_trip_of_the_smc_keys(tmp_path):
    cfg = merge(
        SimConfig(),
        {"controller": "smc", "boundary_layer": 0.02, "P0": (0.01, 0.001), "disturbance": "3,-1",
         "smc_K": (2.0, 3.0), "d2": 5.0, "param": {"I": 7e-4}, "plant": {"m": 2.4}},
    )  # fmt: skip
    f = tmp_path / "c.toml"
    f.write_text(to_toml(cfg))
    assert load_toml(f) == cfg
