"""Acceptance of the pendulum controller on the physical robot ``bhq1``
(bhq_codegen/controllers/pendulum.py, docs/pendulum-control.md).

Every run starts at the paper's (3, 3) at rest with the pendulum hanging (the default q0)
and goes through ``run_sim`` (the generated ``rhs_pendulum_1`` under the engine's integrator),
at C = 1 rad/s (0.1 m/s) for 80 s: at the paper's C = 0.05 rad/s (5 mm/s) the same
convergence takes about 600 s (measured, docs/pendulum-control.md), the turning geometry's
time, not the controller's.  Checked:

a. on circle, line and parabola: |e_p| falls to 1 % of its start and stays below it for the
   last 20 s, while the robot advances along the path (velocity tangent to the level set
   within 2°) at the commanded speed R C (within 1 %), with |τ| within the torque limit;
b. the limits are part of the law: a lower torque limit binds (|τ| at the limit, counted in
   motor_saturation) and the robot still converges; a lower angle limit bounds the tilt;
c. with the plant's pendulum mass 20 % off and a 0.05 N m sinusoidal disturbance on both
   motor channels it still converges (and the disturbance is seen to act);
d. a path typed as a formula that no built-in has (an ellipse) works the same way;
e. the command line: ``bhq sim --model bhq1`` runs this controller by default, metrics.json
   carries the saturation;
f. the generated pieces: the spin ratio κ₀ = I_s/(I_s + J_fz + J_p) the heading loop uses,
   and the spin relation ψ̇ ≈ κ₀ φ̇ sin β it rests on, measured on the plant; which models carry
   the controller; Min/Max emitted alike in the batch and the scalar form.
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

import bhq.generated.bhq1 as gen
from bhq.engine import SimConfig, run_sim
from bhq.engine.config import merge

from .conftest import run_bhq

C = 1.0
T_END = 80.0
PAR = dict(zip((p.name for p in gen.PARAMETERS), gen.parameters().tolist(), strict=True))
R = PAR["R"]
KAPPA0 = PAR["I_s"] / (PAR["I_s"] + PAR["J_fz"] + PAR["J_p"])
WINDOW = 20.0  # s: the end of the run over which "advances along the path" is checked
ELLIPSE = "x**2/25 + y**2/9 - 1"


@functools.cache
def _run(path: str, disturbance: str = "none", plant: tuple = (), **kw):
    cfg = merge(
        SimConfig(),
        dict(model="bhq1", path=path, C=C, t_end=T_END, disturbance=disturbance,
             plant=dict(plant), **kw),
    )  # fmt: skip
    return run_sim(cfg)


def _advance(res) -> tuple[float, float, float]:
    """Over the last WINDOW s: (relative speed error against R C, largest angle between the
    velocity and the level set of f in degrees, largest |e_p| / |e_p(0)|)."""
    m = res.t >= res.t[-1] - WINDOW
    x, y, t = res.q[m, 0], res.q[m, 1], res.t[m]
    vx, vy = np.diff(x) / np.diff(t), np.diff(y) / np.diff(t)
    speed = np.hypot(vx, vy)
    g = res.path(np.stack([x[:-1], y[:-1]], axis=-1))[:, 1:3]
    sin_angle = np.abs(g[:, 0] * vx + g[:, 1] * vy) / (np.hypot(g[:, 0], g[:, 1]) * speed)
    return (
        float(np.mean(speed) / (R * C) - 1),
        float(np.degrees(np.arcsin(np.max(sin_angle)))),
        float(np.max(np.abs(res.e_p[m])) / abs(res.e_p[0])),
    )


@pytest.mark.parametrize("path", ["circle", "line", "parabola"])
def test_converges_then_advances_along_the_path_at_the_commanded_speed(path):
    res = _run(path)
    mt = res.metrics
    assert res.status == "ok", res.message
    assert mt["controller"] == "pendulum" and mt["integrator_method"] == "LSODA"
    speed_err, angle, ep_max = _advance(res)
    assert ep_max <= 1e-2, f"|e_p| up to {ep_max:.2e} of its start over the last {WINDOW} s"
    assert mt["t_1pct"] is not None and mt["t_1pct"] < T_END - WINDOW
    assert abs(speed_err) <= 1e-2, f"speed {speed_err:+.2%} off R C"
    assert angle <= 2.0, f"velocity {angle:.2f} deg off the path's direction"
    assert mt["max_abs_tau"] <= mt["torque_limit"] * (1 + 1e-12)


def test_a_lower_torque_limit_binds_and_the_robot_still_converges():
    """The saturation is in the generated law: at 0.2 N m the motors sit at the limit (and
    metrics.json counts it) while the default 1 N m run does not need it."""
    low = _run("line", torque_limit=0.2)
    high = _run("line")
    assert low.status == "ok", low.message
    assert np.max(np.abs(low.tau)) <= 0.2 * (1 + 1e-12)
    assert low.metrics["torque_limit"] == 0.2
    sat = low.metrics["motor_saturation"]
    assert set(sat) == {"motor1", "motor2"} and all(0.0 <= s <= 1.0 for s in sat.values())
    assert max(low.metrics["max_abs_tau_per_input"].values()) == pytest.approx(0.2, rel=1e-9)
    assert sum(sat.values()) > sum(high.metrics["motor_saturation"].values())
    assert max(np.abs(high.tau).max(axis=0)) > 0.2  # the default run does use more than 0.2


def test_the_angle_limit_bounds_the_tilt():
    """With the pendulum limited to 0.25 rad the tilt α stays within it (up to the joint loop's
    overshoot) and the lean β within half of it; by default the run tilts to 0.49 rad.  The
    robot then turns more widely and converges more slowly (k_eff falls with the lean)."""
    lim = 0.25
    res = _run("line", angle_limit=lim)
    assert res.status in ("ok", "not_converged"), res.message
    alpha = np.abs(res.q[:, list(gen.Q_NAMES).index("alpha")])
    assert alpha.max() <= lim * 1.05, alpha.max()
    assert np.abs(res.q[:, 2]).max() <= 0.5 * lim * 1.1
    assert abs(res.e_p[-1]) < 0.2 * abs(res.e_p[0])
    free = np.abs(_run("line").q[:, list(gen.Q_NAMES).index("alpha")]).max()
    assert free > 1.5 * lim


@pytest.mark.slow
@pytest.mark.parametrize(("path", "m_p"), [("circle", 0.72), ("parabola", 0.48), (ELLIPSE, 0.72)])
def test_converges_with_a_20_percent_mass_error_and_a_disturbance(path, m_p):
    res = _run(path, "sin:0.05:1", (("m_p", m_p),))
    assert res.status == "ok", res.message
    assert res.metrics["controller_parameters"]["m_p"] == PAR["m_p"]
    assert res.metrics["plant_parameters"]["m_p"] == m_p
    speed_err, angle, ep_max = _advance(res)
    # The disturbance leaves a floor (the pendulum wobbles by ~0.02 rad at 1 rad/s):
    # measured |e_p| <= 0.4 % of its start at the end on the circle, 0.1 % on the parabola.
    assert ep_max <= 1e-2 and abs(speed_err) <= 1e-2 and angle <= 2.0
    # The disturbance does act: the pendulum's tilt wobbles against the undisturbed run's
    # (joint stiffness J_α w_j² = 2.7 N m/rad: about 0.02 rad at 0.05 N m).
    clean = _run(path)
    ia = list(gen.Q_NAMES).index("alpha")
    m = res.t >= res.t[-1] - WINDOW
    assert np.ptp(res.q[m, ia] - clean.q[m, ia]) > 0.01


def test_a_formula_path_no_built_in_has():
    res = _run(ELLIPSE)
    assert res.status == "ok", res.message
    assert res.metrics["path"] == ELLIPSE
    speed_err, angle, ep_max = _advance(res)
    assert ep_max <= 1e-2 and abs(speed_err) <= 1e-2 and angle <= 2.0


def test_bhq_sim_on_bhq1_runs_the_pendulum_controller_by_default(tmp_path):
    out = tmp_path / "run"
    r = run_bhq("sim", "--model", "bhq1", "--path", "parabola", "--C", "1", "--t-end", "40",
                "--out", str(out), "--no-plot")  # fmt: skip
    assert r.returncode == 0, r.stderr
    mt = json.loads((out / "metrics.json").read_text())
    assert mt["controller"] == "pendulum" and mt["status"] == "ok"
    assert set(mt["motor_saturation"]) == {"motor1", "motor2"} and mt["torque_limit"] == 1.0
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert "w_lean" in header and "tau_motor1" in header


def test_spin_ratio_and_the_spin_relation_on_the_plant(derivations):
    """κ₀ from the generated M̄ is I_s/(I_s + J_fz + J_p) (the vertical angular momentum of the
    shell against that of the shaft and the pendulum); on the plant, turning steadily round
    the circle, ψ̇ / (φ̇ sin β) is κ₀ within 3 % (measured 0.658 against 0.667)."""
    import sympy as sp

    from bhq.codegen.controllers.pendulum import spin_ratio, structure

    d = derivations["bhq1"]
    st = structure(d)
    I_s, J_fz, J_p = sp.symbols("I_s J_fz J_p", positive=True)
    assert sp.simplify(spin_ratio(d, st) - I_s / (I_s + J_fz + J_p)) == 0
    res = _run("circle")
    m = res.t > T_END - WINDOW
    dpsi = res.v[m, list(gen.V_NAMES).index("dpsi")]
    ratio = dpsi / (res.v[m, 1] * np.sin(res.q[m, 2]))
    assert float(np.median(ratio)) == pytest.approx(KAPPA0, rel=0.03)


def test_which_models_carry_the_pendulum_controller(derivations):
    """Only a model whose law velocities no motor drives and which has the pendulum's joints:
    not the paper's fully actuated ball (its B̄ = I₂ acts on β, φ directly)."""
    from bhq.codegen.controllers.pendulum import structure
    from bhq.engine.model.load import load_model

    assert load_model("bhq1").controllers == ("kinematic", "pendulum")
    assert "pendulum" not in load_model("ball").controllers
    assert structure(derivations["ball"]) is None and structure(derivations["paper"]) is None
    st = structure(derivations["bhq1"])
    assert (st.s1, st.s2, st.u_drive, st.u_tilt) == (-1, 1, 0, 1)


def test_min_and_max_are_emitted_alike_in_both_forms():
    """sympy prints Min/Max as functools.reduce(numpy.minimum, ...) (an import the generated
    modules lack); the emitter nests numpy.minimum/maximum, which broadcast, and the scalar
    form uses min/max: both give the clip of the same inputs."""
    import sympy as sp

    from bhq.codegen.emit import Arg, Function, render_module

    x, a, b = sp.symbols("x a b", real=True)
    fn = Function("clip", (Arg("u", (x, a, b)),), sp.Matrix([sp.Min(sp.Max(x, -a), a),
                                                             sp.Max(x, a, b)]), flat=True)  # fmt: skip
    text = render_module("", "", [fn])
    assert "functools" not in text
    ns: dict = {}
    exec(compile(text, "<clip>", "exec"), ns)
    rng = np.random.default_rng(1)
    u = rng.normal(size=(50, 3)) * [2.0, 1.0, 1.0]
    u[:, 1] = np.abs(u[:, 1])
    batch = ns["clip"](u)
    scalar = np.array([ns["clip_1"](row.tolist()) for row in u])
    expect = np.stack([np.clip(u[:, 0], -u[:, 1], u[:, 1]), u.max(axis=1)], axis=1)
    assert np.array_equal(batch, expect) and np.array_equal(scalar, expect)
    assert "functools" not in open(gen.__file__, encoding="utf-8").read()


@pytest.mark.slow
def test_sweep_over_pendulum_mass_length_and_disturbance_reports_a_success_rate(tmp_path):
    out = tmp_path / "sweep"
    r = run_bhq(
        "sweep", "--model", "bhq1", "--path", "parabola", "--C", "1", "--t-end", "30",
        "--n", "6", "--vary", "m_p=0.48..0.72", "--vary", "l=0.04..0.06",
        "--disturbance-amplitude", "0:0.05", "--amplitude-levels", "3", "--tol", "0.02",
        "--workers", "1", "--no-plot", "--out", str(out),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    summ = json.loads((out / "summary.json").read_text())
    d = summ["controllers"]["pendulum"]
    assert d["n"] == 6 and 0.0 <= d["success_rate"] <= 1.0
    assert d["dt"] <= 0.0125 and d["dt_check"]["converged"]
    assert {v["name"] for v in summ["vary"]} == {"m_p", "l"}
    assert math.isclose(max(summ["amplitudes"]), 0.05)
