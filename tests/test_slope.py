"""Slopes and lift-off (issue 23, step 2; docs/contact.md §2-3).

a. the closed form: a passive ball (and a thin shell) released from rest on a 10° slope rolls
   straight downhill with s̈ = g sin α/(1 + k), N = m g cos α and μ_req = tan α k/(1 + k),
   k = I/(mR²), to 1e-6 relative, in two downhill directions;
b. the slope is the parameters ``slope``/``slope_dir`` (rad) every model has: ``--slope`` in
   degrees sets them for controller and plant, ``--plant slope=`` the plant alone;
c. lift-off: N ≤ 0 ends the run with status lift_off, its time the zero of N, data kept;
d. bad input: one line on stderr, exit 2.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bhq.engine import SimConfig, run_sim
from bhq.engine.run.contact import lift_off

G = 9.81
ALPHA = math.radians(10.0)


def _released(model: str, slope_dir_deg: float, psi0: float, param: dict | None = None):
    """A passive roll from rest at the origin, heading psi0 (the shaft across the slope)."""
    return run_sim(SimConfig(model=model, controller="open-loop", inputs="0, 0", t_end=1.5,
                             dt_out=0.01, q0=(0.0, 0.0, 0.0, 0.0, psi0), v0=(0.0, 0.0),
                             slope=10.0, slope_dir=slope_dir_deg, param=dict(param or {}),
                             method="DOP853", rtol=1e-12, atol=1e-12))  # fmt: skip


CASES = [
    # (downhill direction in degrees, heading ψ0 with the shaft across it, I override)
    (90.0, 0.0, None),  # downhill +y, shaft along x: it rolls about the shaft (φ)
    (30.0, math.radians(120.0), None),  # downhill 30°, shaft at 120°
    (90.0, 0.0, "thin"),  # a thin shell, I = (2/3) m R²
]


@pytest.mark.parametrize("slope_dir, psi0, inertia", CASES)
def test_a_ball_released_on_a_slope_follows_the_closed_form(slope_dir, psi0, inertia):
    import bhq.generated.ball as gen

    par = {p.name: p.default for p in gen.PARAMETERS}
    R, m = par["R"], par["m"]
    I = 2.0 / 3.0 * m * R**2 if inertia == "thin" else par["I"]
    res = _released("ball", slope_dir, psi0, {"I": I} if inertia == "thin" else None)
    assert res.status == "ok", res.message
    k = I / (m * R**2)
    a = G * math.sin(ALPHA) / (1 + k)
    down = np.array([math.cos(math.radians(slope_dir)), math.sin(math.radians(slope_dir))])
    s = res.q[:, :2] @ down
    across = res.q[:, :2] @ np.array([-down[1], down[0]])
    t = res.t
    np.testing.assert_allclose(s[1:], 0.5 * a * t[1:] ** 2, rtol=1e-6)
    assert np.max(np.abs(across)) < 1e-9 * np.max(s)  # straight downhill
    speed = np.hypot(*(np.einsum("nij,nj->ni", gen.S(res.q, gen.parameters(I=I)), res.v)[:, :2].T))
    np.testing.assert_allclose(speed[1:], a * t[1:], rtol=1e-6)
    np.testing.assert_allclose(res.extra["N"], m * G * math.cos(ALPHA), rtol=1e-6)
    np.testing.assert_allclose(res.extra["F_t"], m * G * math.sin(ALPHA) * k / (1 + k), rtol=1e-6)
    np.testing.assert_allclose(res.extra["mu_req"], math.tan(ALPHA) * k / (1 + k), rtol=1e-6)
    assert res.metrics["max_mu_req"] == pytest.approx(math.tan(ALPHA) * k / (1 + k), rel=1e-6)


@pytest.mark.parametrize("model", ["ball", "bhq1"])
def test_passive_motion_on_a_slope_conserves_T_plus_U(model):
    """U on a slope is −g·(M r_G) with g tilted: a passive run (bhq1 started with its
    pendulum swinging and the shell turning) keeps T + U to 1e-9 of its largest T."""
    import importlib

    gen = importlib.import_module(f"bhq.generated.{model}")
    nq, nv = len(gen.Q_NAMES), len(gen.V_NAMES)
    q0 = (0.0, 0.0, 0.2, 0.0, 0.3) + (0.4, -0.3)[: nq - 5]
    v0 = (0.05, -1.0, 0.3, 0.7, -0.4)[:nv]
    res = run_sim(SimConfig(model=model, controller="open-loop", inputs=", ".join(["0"] * len(gen.INPUT_NAMES)),
                            t_end=2.0, q0=q0, v0=v0, slope=10.0, slope_dir=30.0,
                            method="DOP853", rtol=1e-12, atol=1e-12))  # fmt: skip
    assert res.status == "ok", res.message
    p = gen.parameters(slope=ALPHA, slope_dir=math.radians(30.0))
    E, T = gen.energy(res.q, res.v, p), gen.kinetic_energy(res.q, res.v, p)
    assert np.max(np.abs(E - E[0])) < 1e-9 * np.max(T)
    assert np.ptp(E - T) > 1e-2 * np.max(T)  # U changed: the robot moved on the slope


def test_the_slope_settings_are_the_models_gravity_parameters():
    """--slope/--slope-dir (deg) set slope/slope_dir (rad) for controller and plant; --plant
    slope=RAD changes the plant's alone (a slope the controller does not know)."""
    from bhq.engine.run.simulate import build

    b = build(SimConfig(model="bhq1", slope=10.0, slope_dir=45.0, plant={"slope": 0.1}))
    names = list(b.model.parameter_names)
    i, j = names.index("slope"), names.index("slope_dir")
    assert b.pc[i] == pytest.approx(ALPHA) and b.pc[j] == pytest.approx(math.pi / 4)
    assert b.pp[i] == 0.1 and b.pp[j] == pytest.approx(math.pi / 4)
    for name in ("ball", "paper", "bhq1"):
        b = build(SimConfig(model=name))
        assert names_tail(b.model.parameter_names) == ("slope", "slope_dir")
        assert b.pc[-2:].tolist() == [0.0, 0.0]


def names_tail(names) -> tuple[str, ...]:
    return tuple(names)[-2:]


def _can_hold_still(alpha: float, n: int = 20001) -> bool:
    """Whether bhq1 can stand still on a slope alpha (rad) downhill +y, its shaft across the
    slope (ψ = β = 0): some motor-1 angle θ (the pendulum's pitch) with its motor torques τ
    makes v̇ = M̄⁻¹(B̄ τ − Ḡ) = 0 at v = 0, i.e. Ḡ in the range of B̄."""
    import bhq.generated.bhq1 as gen

    theta = np.linspace(-np.pi, np.pi, n)
    q = np.zeros((n, 7))
    q[:, 5] = theta
    p = gen.parameters(slope=alpha, slope_dir=math.pi / 2)
    B, Gb = gen.Bbar(q, p), gen.Gbar(q, p)
    proj = np.einsum("nij,nj->ni", B @ np.linalg.pinv(B), Gb)  # B̄ τ of the best τ
    residual = np.linalg.norm(Gb - proj, axis=1)
    par = {x.name: x.default for x in gen.PARAMETERS}
    M = par["m_s"] + par["m_f"] + par["m_p"]
    return bool(residual.min() < 2e-4 * M * G * par["R"])


def test_bhq1_holds_still_on_a_slope_up_to_sin_alpha_m_p_l_over_M_R():
    """The robot stands still where its centre of mass is straight above the contact point;
    the pendulum can move it off the centre by at most m_p l / M (horizontal in the plane
    across the slope), so the steepest slope it holds is sin α = m_p l / (M R): the test
    finds the threshold by bisection on the generated Ḡ and B̄, within 0.1°."""
    import bhq.generated.bhq1 as gen

    par = {x.name: x.default for x in gen.PARAMETERS}
    M = par["m_s"] + par["m_f"] + par["m_p"]
    expect = math.asin(par["m_p"] * par["l"] / (M * par["R"]))
    lo, hi = 0.0, math.radians(30.0)
    assert _can_hold_still(lo) and not _can_hold_still(hi)
    while hi - lo > math.radians(0.01):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _can_hold_still(mid) else (lo, mid)
    assert abs(math.degrees(lo - expect)) < 0.1, (math.degrees(lo), math.degrees(expect))


# --- c. lift-off ------------------------------------------------------------------------------


def test_lift_off_is_the_first_zero_of_N():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    assert lift_off(t, np.array([3.0, 2.0, 1.0, 0.5])) is None
    assert lift_off(t, np.array([3.0, 1.0, -3.0, 2.0])) == (2, pytest.approx(1.25))
    assert lift_off(t, np.array([-1.0, 1.0, 1.0, 1.0])) == (1, 0.0)
    assert lift_off(t, np.array([np.nan, 1.0, 1.0, 1.0])) is None


def test_a_pendulum_whirled_fast_enough_lifts_the_robot_off():
    """bhq1 with a heavy pendulum (1.5 kg at 8 cm) swung hard by motor 1 (2 N m): the
    pendulum's upward acceleration takes the weight off the floor, N would become negative:
    the run ends there with status lift_off, its time where the recorded N reaches zero."""
    res = run_sim(SimConfig(model="bhq1", controller="open-loop", inputs="2, 0",
                            param={"m_p": 1.5, "l": 0.08}, t_end=3.0, dt_out=0.001,
                            accel_max=1e9, v_max=1e9, method="DOP853"))  # fmt: skip
    assert res.status == "lift_off", res.message
    N = res.extra["N"]
    assert np.all(N > 0) and len(res.t) > 10
    assert res.t[-1] <= res.t_stop <= res.t[-1] + 0.001
    assert res.metrics["status"] == "lift_off" and res.metrics["t_stop"] == res.t_stop
    assert res.metrics["min_N"] == pytest.approx(float(N.min()))
    # the last samples approach N = 0 linearly: their extrapolation meets zero at t_stop
    slope = (N[-1] - N[-2]) / (res.t[-1] - res.t[-2])
    assert res.t[-1] - N[-1] / slope == pytest.approx(res.t_stop, abs=2e-4)


# --- d. bad input -----------------------------------------------------------------------------


@pytest.mark.parametrize("args, text", [
    (["--slope", "95"], "must be in [0, 90) degrees"),
    (["--slope", "-1"], "must be in [0, 90) degrees"),
    (["--slope-dir", "nan"], "slope_dir"),
])  # fmt: skip
def test_a_bad_slope_is_one_line_and_exit_2(args, text, tmp_path):
    from .conftest import run_bhq

    r = run_bhq("sim", *args, "--t-end", "1", "--no-plot", "--out", str(tmp_path / "r"))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and text in lines[0] and "Traceback" not in r.stderr
