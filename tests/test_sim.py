"""Acceptance tests of `bhq sim` (bhq.engine.run.simulate): convergence and following, gimbal lock,
divergence, statuses, bad input."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from bhq.engine.config import SimConfig, merge
from bhq.engine.run.simulate import build, run_sim
from bhq.errors import BhqError

ROOT = Path(__file__).resolve().parents[1]
BUILTIN = ["circle", "line", "parabola", "circle-line"]
# An ellipse no built-in has; from q(0) = [3, 3, 0, 0, 0] it is reached away from the
# singular set of the law.
FORMULA = "x**2/36 + y**2/16 - 1"


def _run(**kw):
    return run_sim(merge(SimConfig(), kw))


def _advance(res, t_from: float) -> float:
    """Distance travelled in the plane after t_from (m)."""
    sel = res.t >= t_from
    return float(np.sum(np.hypot(*np.diff(res.q[sel, :2], axis=0).T)))


def _one_line_stop(res, status: str) -> None:
    """A stopped run: its status everywhere, a one-line message, its data up to the stop."""
    assert res.status == status, res.message
    assert res.metrics["status"] == status and res.metrics["message"] == res.message
    assert "\n" not in res.message
    assert res.t[-1] == pytest.approx(res.t_stop)
    assert np.all(np.isfinite(res.q)) and np.all(np.isfinite(res.v))


@pytest.mark.parametrize("controller", ["kinematic", "pd"])
@pytest.mark.parametrize("path", [*BUILTIN, FORMULA])
def test_converges_then_follows(path, controller):
    res = _run(path=path, controller=controller)
    assert res.status == "ok", res.message
    assert res.metrics["converged"] is True
    e0 = abs(res.e_p[0])
    # Converged: final |e_p| <= 1e-3 |e_p(0)| (the floor of the damped law,
    # |e_p| ~ C R |grad f| eps^2 / (k D^2), is far below that).
    assert abs(res.e_p[-1]) <= 1e-3 * e0
    late = res.t >= 30.0
    assert np.max(np.abs(res.e_p[late])) <= 1e-3 * e0
    # Then it advances along the path: at about R C cos(beta) (5 mm/s at most) for 30 s.
    assert _advance(res, 30.0) >= 0.05
    assert res.metrics["t_1pct"] is not None and res.metrics["t_1pct"] < 10.0
    assert res.metrics["max_constraint_residual"] < 1e-12


@pytest.mark.parametrize("controller", ["kinematic", "pd"])
def test_formula_of_the_issue_converges(controller):
    # x^2/25 + y^2/9 = 1 is reached near its top (0, 3), where f_x = 0: the singular
    # set of the law with psi = 0.  The damped law passes it (one singular event) and
    # e_p still converges; the robot then rolls very slowly (cos(beta) ~ 0.04).
    res = _run(path="x**2/25 + y**2/9 - 1", controller=controller)
    assert res.status == "ok", res.message
    assert abs(res.e_p[-1]) <= 1e-3 * abs(res.e_p[0])
    assert res.metrics["singular_events"] >= 1


def test_kinematic_velocity_is_vc():
    res = _run(path="circle", controller="kinematic", t_end=5.0)
    i, j = build(res.config).model.module.LAW_V
    np.testing.assert_array_equal(res.v[:, [i, j]], res.vc)
    assert res.names["vc"] == ("dbeta_c", "dphi_c")
    assert np.all(np.isnan(res.tau))
    assert res.metrics["max_abs_tau"] is None
    assert res.xc.shape == (res.t.size, 0) and res.state_names == ()


@pytest.mark.parametrize("torque", ["filter", "direct"])
def test_exact_pd_passes_through_gimbal_lock(torque):
    res = _run(path="circle", controller="pd", model="ball", torque=torque, t_end=10.0)
    assert res.status == "ok", res.message
    # beta crosses -pi/2 within the first second (docs/derivation.md §6).
    i = np.nonzero(res.q[:, 2] < -math.pi / 2)[0]
    assert i.size and res.t[i[0]] < 1.5
    assert abs(res.e_p[-1]) < 1e-3 * abs(res.e_p[0])
    assert res.metrics["max_abs_tau"] < 1.0


def test_mismatched_plant_stops_at_gimbal_lock():
    res = _run(path="circle", controller="pd", model="ball", plant={"m": 2.4})
    _one_line_stop(res, "gimbal_lock")
    assert "gimbal lock" in res.message and "t = " in res.message and "beta = " in res.message
    assert f"t = {res.t_stop:.6g} s" in res.message and f"beta = {res.beta_stop:.6g}" in res.message
    assert res.t_stop < 2.0
    assert abs(math.cos(res.beta_stop)) < 1e-2
    assert res.metrics["plant_parameters"]["m"] == 2.4
    assert res.metrics["controller_parameters"]["m"] == 2.0


def test_nonzero_initial_filter_error_stops_at_gimbal_lock():
    # tau(0) = 0 != tau_c(0): eps(0) != 0 is not cancelled; at the lock Mbar^-1 B eps -> inf.
    res = _run(path="circle", controller="pd", model="ball", tau0=(0.0, 0.0))
    _one_line_stop(res, "gimbal_lock")


def test_paper_model_has_no_lock():
    res = _run(path="circle", controller="pd", model="paper", plant={"m": 2.4}, t_end=20.0)
    assert res.status == "ok", res.message
    assert abs(res.e_p[-1]) < 1e-3 * abs(res.e_p[0])


def test_disturbance_setting():
    res = _run(path="circle", model="ball", t_end=5.0, disturbance="sin:5:1")
    # docs/derivation.md §6: with the 5 sin t disturbance the ball model fails near t = 0.35 s.
    _one_line_stop(res, "gimbal_lock")
    assert res.t_stop < 1.0
    assert res.metrics["disturbance"] == "sin:5:1"


@pytest.mark.parametrize(
    "kw",
    [
        {"disturbance": "sin:5:1"},  # uncancelled B (eps - d) from t = 0
        {"plant": {"m": 2.4}},  # uncancelled phi (Pc - Pp) from t = 0
    ],
)
def test_excessive_acceleration_away_from_the_lock_is_divergence(kw):
    """Ball model, accel_max = 1 rad/s^2: the uncancelled acceleration exceeds the bound
    with the shaft far from vertical (cos(beta) ~ 1): that is "diverged" (the controller
    drives the robot harder than the bound), not "gimbal_lock"."""
    res = _run(path="circle", controller="pd", model="ball", accel_max=1.0, **kw)
    _one_line_stop(res, "diverged")
    assert "away from the singular set" in res.message and "accel_max = 1" in res.message
    assert "gimbal lock" not in res.message
    assert res.t_stop < 0.1 and abs(math.cos(res.beta_stop)) > 0.9


def test_not_converged_run_has_its_own_status():
    """A completed path-following run that does not converge ends "not_converged"."""
    res = _run(path="circle", controller="kinematic", t_end=2.0)
    _one_line_stop(res, "not_converged")
    assert res.t_stop == 2.0 and res.metrics["converged"] is False
    assert "did not converge" in res.message
    assert f"{abs(res.e_p[0]):.3g}" in res.message and f"{abs(res.e_p[-1]):.3g}" in res.message
    # e_p = 2 e^{-t}: 1 % of e_p(0) is passed at t = ln 100 = 4.6 s
    assert _run(path="circle", controller="kinematic", t_end=5.0).status == "ok"
    res = _run(path="circle", controller="pd", model="paper", t_end=2.0)
    assert res.status == "not_converged"


def test_run_that_starts_on_the_path_converges():
    """Converged also means: ending within 1 mm of the path (a start on the path has
    e_p(0) = 0, so no fraction of it can be reached)."""
    res = _run(path="circle", controller="kinematic", t_end=2.0, q0=(4.0, 0.0, 0.0, 0.0, 0.0))
    assert res.e_p[0] == 0.0
    assert res.status == "ok", res.message
    assert res.metrics["converged"] is True


@pytest.mark.parametrize(("controller", "bl"), [("pd", None), ("smc", 0.01), ("smc", None)])
def test_deadline_interrupts_every_integrator(controller, bl):
    """run_sim(deadline=...) stops the integration with status "interrupted" and keeps the
    data, whichever integrator runs: DOP853 (pd), Radau (smc, boundary layer) or the
    set-valued scheme (smc, exact sgn)."""
    import time

    cfg = merge(SimConfig(), {"path": "circle", "controller": controller, "model": "paper",
                              "t_end": 30.0, "boundary_layer": bl})  # fmt: skip
    res = run_sim(cfg, deadline=time.monotonic())
    _one_line_stop(res, "interrupted")
    assert res.t_stop < 30.0 and "wall-clock" in res.message


def test_loop_matches_the_generated_pd_and_records():
    """The run's records are the generated closed loop at the recorded states: tau, v_c and
    the filter's rate eps' = -K_tau eps (docs: the law exists once, bhq.codegen.loops)."""
    b = build(merge(SimConfig(), {"path": "parabola", "tau0": (0.1, -0.2)}))
    lp, mod = b.loop, b.model.module
    assert lp.controller == "pd" and b.model.name == "ball"
    rng = np.random.default_rng(1)
    n = 20
    q = rng.uniform(-1, 1, (n, 5)) + np.array([3, 3, 0, 0, 0])
    v = rng.uniform(-1, 1, (n, 2))
    xc = rng.uniform(-1, 1, (n, 2))
    Y = np.c_[q, v, xc]
    rec = lp.evaluate(0.0, Y)
    dP = b.model.P(b.pc) - b.model.P(b.pp)
    f = lp.scalar()
    for i in range(n):
        fv = b.path.scalar(q[i, :2].tolist())
        ref = mod.rhs_pd_1(Y[i].tolist(), fv, (0.0, 0.0), lp.g, b.pc.tolist(), b.pp.tolist(),
                           dP.tolist())  # fmt: skip
        np.testing.assert_allclose(f(0.0, Y[i].tolist()), ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(rec["tau"][i], ref[lp.slices["tau"]], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(rec["vc"][i], ref[lp.slices["vc"]], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(rec["dy"][i, 7:], -np.array([10.0, 20.0]) * xc[i])
    # tau0 sets eps(0) = tau0 - tau_c(0)
    tau_c0 = lp.evaluate(0.0, b.y0[None])["tau"][0] - b.y0[7:]
    np.testing.assert_allclose(b.y0[7:], np.array([0.1, -0.2]) - tau_c0, rtol=1e-12, atol=1e-15)


def test_filter_state_starts_from_tau0():
    res = _run(path="circle", controller="pd", model="paper", tau0=(0.0, 0.0), t_end=2.0)
    np.testing.assert_allclose(res.tau[0], [0.0, 0.0], atol=1e-12)
    assert res.state_names == ("eps1", "eps2")
    # eps decays as exp(-K_tau t).
    np.testing.assert_allclose(
        res.xc[-1], res.xc[0] * np.exp(-np.array([10.0, 20.0]) * 2.0), rtol=1e-5, atol=1e-12
    )


def test_metrics_keys():
    res = _run(path="line", controller="pd", t_end=5.0)
    for key in (
        "final_abs_e_p",
        "rms_e_p",
        "t_1pct",
        "converged",
        "max_abs_tau",
        "max_constraint_residual",
        "singular_events",
        "wall_time_integration",
        "rhs_evaluations",
        "status",
        "message",
        "controller_parameters",
        "plant_parameters",
    ):
        assert key in res.metrics


def test_builtin_run_does_not_import_sympy():
    code = textwrap.dedent(
        """
        import sys
        from bhq.engine.config import SimConfig, merge
        from bhq.engine.run.simulate import run_sim
        for ctrl in ("kinematic", "pd"):
            cfg = merge(SimConfig(), {"path": "parabola", "controller": ctrl, "t_end": 6.0})
            res = run_sim(cfg)
            assert res.status == "ok", res.message
        cfg = merge(SimConfig(), {"path": "circle", "controller": "smc", "model": "paper"})
        res = run_sim(merge(cfg, {"t_end": 6.0}))
        assert res.status == "ok", res.message
        bad = sorted(m for m in sys.modules if m == "sympy" or m.startswith("sympy."))
        assert not bad, bad
        assert "bhq.codegen.formula" not in sys.modules
        print("ok")
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_sim_help_is_light():
    code = textwrap.dedent(
        """
        import sys
        import bhq.cli.app
        import bhq.cli.sim
        import bhq.engine.config
        heavy = [m for m in ("numpy", "scipy", "matplotlib", "sympy") if m in sys.modules]
        assert not heavy, heavy
        print("ok")
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


@pytest.mark.parametrize(
    "kw, fragment",
    [
        ({"t_end": 0.0}, "t_end"),
        ({"t_end": -1.0}, "t_end"),
        ({"param": {"m": 0.0}}, "parameter m (total mass) must be positive"),
        ({"param": {"m": -2.0}}, "parameter m (total mass) must be positive"),
        ({"param": {"R": 0.0}}, "parameter R (shell radius) must be positive"),
        ({"param": {"I": -1.0}}, "parameter I"),
        ({"param": {"mass": 2.0}}, "unknown parameter 'mass'"),
        ({"plant": {"m": 0.0}}, "plant parameter m"),
        ({"plant": {"k": 1.0}}, "unknown plant parameter 'k'"),
        ({"controller": "smc-typo"}, "no controller 'smc-typo'"),
        ({"model": "nope"}, "unknown model"),
        ({"torque": "half"}, "torque"),
        ({"path": "spiral"}, "unknown path"),
        ({"q0": (3.0, 3.0, 0.0)}, "q0 must have 5 values"),
        ({"disturbance": "1,2,3"}, "disturbance"),
        # On the circle at (3, 0) with psi = pi/2: f_x cos(psi) + f_y sin(psi) = 0.
        ({"path": "circle", "q0": (3.0, 0.0, 0.0, 0.0, math.pi / 2)}, "singular set"),
    ],
)
def test_bad_input(kw, fragment):
    with pytest.raises(BhqError) as exc:
        _run(**kw)
    msg = str(exc.value)
    assert fragment in msg
    assert "\n" not in msg


#: f4 of Eq. (36) as one discontinuous f (what circle-line was before it became a path made of
#: pieces): the circle for x > 1, the line y - 5 for x < 1.
_JUMP = "(x - 1)/abs(x - 1)"
F4_ONE_F = f"(1 + {_JUMP})/2*(x**2 + y**2 - 16) + (1 - {_JUMP})/2*(y - 5)"


def test_run_stalled_at_the_switch_of_a_piecewise_path_stops_cleanly(monkeypatch):
    """One f with a jump at x = 1: the law chatters across the switch, the run stops as stalled.

    Without the stall check the adaptive steps shrink to ~1e-6 s and the run crawls for
    hours; with it the run stops where the robot reaches the switch (≈ 376 s: it rolls
    along the circle at R C ≈ 5 mm/s) and keeps its data.  (The built-in circle-line is a
    path made of pieces and does not stall: tests/test_tracking.py.)
    """
    import bhq.engine.integrate.adaptive

    monkeypatch.setattr(bhq.engine.integrate.adaptive, "STALL_WINDOW", 1000)
    res = run_sim(SimConfig(path=F4_ONE_F, controller="kinematic", t_end=500))
    _one_line_stop(res, "stalled")
    assert 300 < res.t_stop < 500
    assert abs(res.q[-1, 0] - 1.0) < 1e-2  # at the switch x = 1
    assert "stalled" in res.message
    assert abs(res.e_p[-2]) < 1e-2  # it followed the circle until then


def test_config_accepts_integers_for_float_settings():
    res = run_sim(SimConfig(path="circle", controller="kinematic", t_end=6))
    assert res.status == "ok", res.message
    assert res.t[-1] == 6.0
