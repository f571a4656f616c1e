"""MuJoCo agrees with bhq's sliding model (issue 23; docs/contact.md §4).

The project's MuJoCo references (tests/reference/mujoco_bhq1.py, and mujoco_ball.py for bhq's
``ball``: one free sphere) with gravity tilted for a slope, a finite friction coefficient μ
and the no-slip post-solve off (it would hold a sliding contact), elliptic cone, condim 3,
against bhq's exact sliding phase (``bhq.engine.run.sliding.slide``, DOP853 at 1e-12):

a. a ball started sliding on a level floor (v0 = 1 m/s, no spin, μ = 0.3) rolls again at
   bhq's time, with bhq's speed and energy loss (k = I/(mR²) of bhq's ``ball`` and of a thin
   shell);
b. a thin-shell ball released on a 10° slope with μ = 0.05 < μ_req slides down at bhq's
   centre acceleration g (sin α − μ cos α), spins up at bhq's rate and never rolls again;
c. bhq1 released passive on a 10° slope with μ = 0.02 below the friction its rolling start
   needs slides for 1 s as bhq's ``slide`` says: the centre, the angles, the slip speed, the
   normal force and T + U;
d. bhq1 started sliding on a level floor (centre speed, no spin) rolls again at bhq's time and
   then rolls on as bhq's rolling model says.

and bhq's hybrid run on a floor of friction μ (``SimConfig(friction=μ)``, what ``bhq sim
--friction`` runs: rolling, sliding where the cone does not hold, rolling again) against
MuJoCo under the same open-loop torque pulse:

e. bhq1 on a level floor slips at the pulse and rolls again: the slip's times, the state at
   the end, the distance slipped and the friction work;
f. the same on a 10° slope, where it slips three times;
g. bhq's ``ball`` under a torque pulse, against the closed forms of its slip as well.

What MuJoCo's soft contact allows, and why (measured with MuJoCo 4.2.0)
------------------------------------------------------------------------
* The contact chatters while it slides. MuJoCo's convex soft contact solves the normal row
  and the friction rows as one cone: the friction's reference acceleration −b u_s
  (b = 2/(d τ) ≈ 1000 s⁻¹ for the time constant τ = 2 ms, u_s the slip) projected on the
  cone raises the normal one, so a sliding contact pushes the shell off the floor and it
  lands again. The hop grows with μ and u_s and vanishes as μ → 0 (measured 1.3e-6 m for
  bhq1 at μ = 0.02, 0.8 m/s; 3e-6 m for the ball at μ = 0.05, 0.5 m/s; 2.5e-4 m at μ = 0.3,
  1 m/s). So N at a sample is anywhere between 0 and 26 m g (in contact at 50–60 % of the
  samples) and a velocity at a sample jitters by a bounce's impulse. A 0.1 ms timestep
  (five times shorter) makes the hops 6 times lower and the differences below 3–9 times
  smaller, but N is still 0 at 40 % of the samples: the chatter is the contact model's, not
  the integrator's. What moves the robot is N's impulse, which is the vertical momentum
  balance's. So N is compared as its mean over 0.2 s windows (from MuJoCo's momentum, the
  reference's ``impulse``), the motion at position level (it integrates the chatter twice),
  and velocities with the jitter's tolerance. Where it touches, MuJoCo's friction is on the
  cone's edge: |F_t| = μ N to 1e-15.
* The cone is regularised. Once the slip is slower than its deceleration times 1/b
  (0.09 m/s for the ball of k = 0.033, 0.008 m/s for k = 2/3), the friction is viscous,
  below μ N (0.28 μ N, then 0.6 times less per 0.5 ms step), and the slip decays
  exponentially instead of stopping. So the re-roll time is read from the impulses, where
  μ ∫N dt reaches the whole friction impulse (the rigid contact's re-roll time), and not from
  a slip threshold: the slip falls to 1 % of v0 anywhere from 1 % early to 14 % late.
* After re-rolling the contact creeps at ≤ 1.1e-6 m/s (the no-slip solver is off). Its
  rolling radius is R − δ/2 (δ the static penetration, 4.8e-7 m), so bhq runs with that
  radius, as in tests/test_contact.py.
"""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

pytest.importorskip("mujoco")

from bhq.engine import SimConfig, run_sim  # noqa: E402
from bhq.engine.run.sliding import slide, sliding_acceleration, sliding_energy  # noqa: E402

from .reference import mujoco_ball, mujoco_bhq1  # noqa: E402

G = 9.81
ALPHA = math.radians(10.0)
DOWNHILL_Y = math.pi / 2  # slope_dir: the floor falls towards +y
H = float(mujoco_bhq1.SOLVER["timestep"])


def _module(name: str):
    return importlib.import_module(f"bhq.generated.{name}")


def _sliding(mu: float) -> dict[str, object]:
    """The reference's solver for a sliding contact: friction μ, no-slip post-solve off."""
    return {"noslip_iterations": 0, "friction": mu}


def _bhq_sampled(gen, q0, w0, p, mu: float, t_end: float, dt: float, direction=None) -> dict:
    """bhq's ``slide`` at t = k dt: one slide per interval (the passive phase is autonomous),
    ∫N dt by the trapezoid rule on each interval's step ends; it stops at the stick."""
    q0, w0, tau = np.asarray(q0, float), np.asarray(w0, float), np.zeros(len(gen.INPUT_NAMES))
    N0 = sliding_acceleration(gen, q0, w0, tau, mu, p, direction)[1]
    out = {"t": [0.0], "q": [q0], "w": [w0], "N": [N0], "impulse": [0.0], "work": [0.0]}
    r = None
    for i in range(int(round(t_end / dt))):
        r = slide(gen, out["q"][-1], out["w"][-1], p, mu, dt, direction=None if i else direction)
        for key, value in (("t", i * dt + r.t[-1]), ("q", r.q[-1]), ("w", r.w[-1]),
                           ("N", r.N[-1]), ("impulse", out["impulse"][-1] + np.trapezoid(r.N, r.t)),
                           ("work", out["work"][-1] + r.work[-1])):  # fmt: skip
            out[key].append(value)
        if r.t_stick is not None:
            break
    res = {key: np.array(value) for key, value in out.items()}
    res["t_stick"] = res["t"][-1] if r is not None and r.t_stick is not None else None
    return res


def _slip_speed(gen, p, q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """|u_s| = |J_s(q) w| at each sample."""
    return np.array(
        [np.hypot(*(gen.slip_jacobian(qi, p) @ wi)) for qi, wi in zip(q, w, strict=True)]
    )


def _reroll_time(t: np.ndarray, impulse: np.ndarray, slip: np.ndarray, mu: float) -> float:
    """MuJoCo's re-roll time, as a rigid contact's: where μ ∫N dt reaches the friction impulse
    |∫F_t dt| that ended the slip. While it slides MuJoCo's friction is μ N (and both are zero
    in a bounce); the impulse is read where the slip is down to 1e-3 of its start, past the
    regularised cone's viscous tail (a few 1/b) and before the rolling friction adds much."""
    total = np.hypot(*impulse[int(np.argmax(slip < 1e-3 * slip[0])), :2])
    i = int(np.argmax(mu * impulse[:, 2] >= total))
    return float(np.interp(total, mu * impulse[: i + 1, 2], t[: i + 1]))


def _window_mean(t: np.ndarray, integral: np.ndarray, width: float) -> np.ndarray:
    """Mean of a quantity over consecutive windows of ``width`` from its running integral."""
    k = int(round(width / (t[1] - t[0])))
    return np.diff(integral[::k]) / width


@pytest.mark.parametrize("ref", [mujoco_bhq1, mujoco_ball])
def test_the_references_sliding_contact_is_coulomb_friction_without_the_no_slip_solve(ref):
    """The sliding solver: the no-slip post-solve off, the elliptic cone, condim 3 (sliding
    friction only: no torsional or rolling friction), μ on both geoms (MuJoCo takes the max)."""
    mujoco = pytest.importorskip("mujoco")
    assert {"noslip_iterations", "friction", "cone"} <= set(mujoco_bhq1.SOLVER)
    model = mujoco.MjModel.from_xml_string(ref.build_mjcf({}, solver=_sliding(0.02)))
    assert model.opt.noslip_iterations == 0
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert model.geom_condim.tolist() == [3, 3]
    assert model.geom_friction[:, 0].tolist() == [0.02, 0.02]


# --- a. a ball started sliding on a level floor rolls again ----------------------------------


BALL_I = {p.name: p.default for p in _module("ball").PARAMETERS}["I"]  # bhq's ball, k = 0.033


@pytest.mark.parametrize("I", [BALL_I, 2.0 / 3.0 * 2.0 * 0.1**2])
def test_a_ball_started_sliding_rolls_again_when_and_as_fast_as_bhq_says(I):
    """v0 = 1 m/s, no spin, μ = 0.3, 0.5 s sampled at every step. bhq's ``slide`` gives the
    re-roll time and speed (the closed forms k v0/(μ g (1 + k)), v0/(1 + k)). Measured
    (k = 0.033, 2/3): re-roll time 7.6e-6 s, 3.3e-5 s off (of 11 ms, 136 ms); final speed
    and rim speed 2.7e-7, 5.1e-6 relative; energy lost 1.6e-5, 1.5e-5 relative; creep after
    ≤ 4e-7 m/s. Tolerances: 1e-4 s (the chatter: a bounce's vertical momentum in ∫N dt),
    2e-5 (the final speed is the angular momentum about the contact line, which friction
    cannot change: only the soft contact's compliance moves it), 5e-5, 1e-6 m/s."""
    m, v0, mu = 2.0, 1.0, 0.3
    mj = mujoco_ball.simulate((0.0, v0), (0.0, 0.0, 0.0), 0.5, H, {"I": I}, solver=_sliding(mu))
    R = mujoco_ball.PARAMETERS["R"] - mj["penetration"][0] / 2  # MuJoCo's rolling radius
    k = I / (m * R**2)
    gen = _module("ball")
    p = gen.parameters(I=I, R=R)
    res = slide(gen, np.zeros(5), np.array([0.0, v0, 0.0, 0.0]), p, mu, 10.0)
    t_roll, v_roll = res.t_stick, res.w[-1, 1]
    assert t_roll == pytest.approx(k * v0 / (mu * G * (1 + k)), rel=1e-5)
    assert v_roll == pytest.approx(v0 / (1 + k), rel=1e-5)
    slip = np.hypot(*mj["slip"].T)
    assert _reroll_time(mj["t"], mj["impulse"], slip, mu) == pytest.approx(t_roll, abs=1e-4)
    assert mj["velocity"][-1, 1] == pytest.approx(v_roll, rel=2e-5)
    assert -R * mj["omega"][-1, 0] == pytest.approx(v_roll, rel=2e-5)  # rolling, +y
    assert np.abs(mj["slip"][mj["t"] > 2 * t_roll]).max() < 1e-6
    lost = sliding_energy(gen, res.q[0], res.w[0], p) - sliding_energy(gen, res.q[-1], res.w[-1], p)
    assert mj["energy"][0] - mj["energy"][-1] == pytest.approx(lost, rel=5e-5)


# --- b. a ball below its required friction slides down a slope ------------------------------


def test_a_ball_below_its_required_friction_slides_down_a_slope_as_bhq_says():
    """Thin shell (k = 2/3), μ = 0.05 < tan α k/(1 + k) = 0.071, from rest, 1 s at 10 ms.
    Measured: centre acceleration (least squares of y = ½ a t²) 9.8e-8 relative, y within
    1.7e-7 m of bhq's, x = 0; spin-up rate (least squares of ω_x = −ċ t) 2.9e-5 relative and
    ω_x within 5.0e-3 rad/s (of 7.2), ẏ within 3.4e-4 m/s and the slip within 8.4e-4 m/s
    (of 0.50) of bhq's: a bounce's impulse; N's 0.2 s means within 0.30 %, |F_t| = μ N where
    it touches; T + U within 3.2e-4 J of bhq's (friction work 0.24 J). Tolerances: 3e-7
    relative, 5e-7 m, 1e-4 relative, 1.5e-2 rad/s, 1e-3 and 2e-3 m/s, 0.8 %, 1e-12, 1e-3 J."""
    R, m, mu = 0.1, 2.0, 0.05
    I = 2.0 / 3.0 * m * R**2
    k = I / (m * R**2)
    assert mu < math.tan(ALPHA) * k / (1 + k)
    slope = {"slope": ALPHA, "slope_dir": DOWNHILL_Y}
    mj = mujoco_ball.simulate((0.0, 0.0), (0.0, 0.0, 0.0), 1.0, 0.01, {"I": I, **slope},
                              solver=_sliding(mu))  # fmt: skip
    gen = _module("ball")
    p = gen.parameters(I=I, R=R - mj["penetration"][0] / 2, **slope)
    bq = _bhq_sampled(gen, np.zeros(5), np.zeros(4), p, mu, 1.0, 0.01, direction=(0.0, 1.0))
    assert bq["t_stick"] is None  # it never rolls again
    t = mj["t"]
    np.testing.assert_allclose(bq["t"], t, atol=1e-12)

    def fit(f, basis):  # least-squares coefficient of f = c basis
        return float(np.sum(f * basis) / np.sum(basis**2))

    a_bhq = fit(bq["q"][:, 1], t**2 / 2)
    assert a_bhq == pytest.approx(G * (math.sin(ALPHA) - mu * math.cos(ALPHA)), rel=1e-9)
    assert fit(mj["position"][:, 1], t**2 / 2) == pytest.approx(a_bhq, rel=3e-7)
    assert np.abs(mj["position"][:, 1] - bq["q"][:, 1]).max() < 5e-7
    assert np.abs(mj["position"][:, 0]).max() < 1e-12
    assert fit(mj["omega"][:, 0], t) == pytest.approx(fit(bq["w"][:, 3], t), rel=1e-4)
    assert np.abs(mj["omega"][:, 0] - bq["w"][:, 3]).max() < 1.5e-2
    assert np.abs(mj["velocity"][:, 1] - bq["w"][:, 1]).max() < 1e-3
    slip = _slip_speed(gen, p, bq["q"], bq["w"])
    assert np.all(np.diff(slip) > 0)  # grows: it never rolls again
    assert np.abs(np.hypot(*mj["slip"].T) - slip).max() < 2e-3
    _assert_normal_force(mj, bq, mu, 8e-3)
    E, E_bhq = (
        mj["energy"] - mj["energy"][0],
        [sliding_energy(gen, q, w, p) for q, w in zip(bq["q"], bq["w"], strict=True)],
    )
    assert np.abs(E - (np.array(E_bhq) - E_bhq[0])).max() < 1e-3
    assert bq["work"][-1] > 0.2  # the friction did work worth comparing


def _assert_normal_force(mj: dict, bq: dict, mu: float, rel: float) -> None:
    """N's means over 0.2 s windows (MuJoCo's from its momentum balance) within ``rel`` of
    bhq's; where MuJoCo's contact touches, its friction is μ N (the cone's edge)."""
    mean_mj = _window_mean(mj["t"], mj["impulse"][:, 2], 0.2)
    mean_bhq = _window_mean(bq["t"], bq["impulse"], 0.2)
    np.testing.assert_allclose(mean_mj, mean_bhq, rtol=rel)
    touch = mj["force"][:, 2] > 0
    ratio = np.hypot(*mj["force"][touch, :2].T) / mj["force"][touch, 2]
    np.testing.assert_allclose(ratio, mu, atol=1e-12)


# --- c. bhq1 released below its friction slides down a slope --------------------------------


def test_bhq1_released_below_its_friction_slides_down_a_slope_as_bhq_says():
    """bhq1 passive, from rest (pendulum hanging along the plane's normal), 10° slope
    downhill +y, μ = 0.02 below the 0.035 its rolling start needs, 1 s at 10 ms. Measured:
    y within 3.7e-8 m of bhq's, the angles within 1.6e-6 rad (9.1e-6 with bhq's radius R
    instead of R − δ/2: the spin-up is μ N R/I_s, and δ/2R = 2.4e-6 of φ ≈ 2 rad is 5e-6),
    the slip speed within 3.4e-4 m/s (of 0.78: a bounce's impulse), N's 0.2 s means within
    0.19 % (bhq's N 0.985 M g), T + U within 1.3e-4 J (friction work 0.15 J, T up to 2.4 J).
    At a 0.1 ms timestep: 1.4e-8 m, 8.5e-6 rad, 1.2e-4 m/s, 0.022 %, 3.6e-5 J. Tolerances:
    1e-7 m, 2.5e-5 rad, 1e-3 m/s, 0.5 %, 3e-4 J."""
    gen = _module("bhq1")
    mu, slope = 0.02, {"slope": ALPHA, "slope_dir": DOWNHILL_Y}
    p0 = gen.parameters(**slope)
    q0, v0 = np.zeros(7), np.zeros(5)
    F = gen.contact_force(q0, v0, np.linalg.solve(gen.Mbar(q0, p0), -gen.Gbar(q0, p0)), p0)
    mu_roll = math.hypot(F[0], F[1]) / F[2]  # the friction rolling away from rest needs
    assert mu < 0.7 * mu_roll
    mj = mujoco_bhq1.simulate(q0, np.zeros(7), lambda t: (0.0, 0.0), 1.0, 0.01, slope,
                              solver=_sliding(mu))  # fmt: skip
    p = gen.parameters(R=mujoco_bhq1.PARAMETERS["R"] - mj["penetration"][0] / 2, **slope)
    bq = _bhq_sampled(gen, q0, np.zeros(7), p, mu, 1.0, 0.01, direction=(0.0, 1.0))
    assert bq["t_stick"] is None
    err = np.abs(mj["q"] - bq["q"]).max(axis=0)
    assert np.all(err[:2] < 1e-7) and np.all(err[2:] < 2.5e-5), err
    slip = _slip_speed(gen, p, bq["q"], bq["w"])
    assert np.abs(mj["slip"] - slip).max() < 1e-3 and slip[-1] > 0.5
    _assert_normal_force(mj, bq, mu, 5e-3)
    E_bhq = np.array([sliding_energy(gen, q, w, p) for q, w in zip(bq["q"], bq["w"], strict=True)])
    assert np.abs(mj["energy"] - mj["energy"][0] - (E_bhq - E_bhq[0])).max() < 3e-4
    assert bq["work"][-1] > 0.1


# --- d. bhq1 started sliding on a level floor rolls again ------------------------------------


def test_bhq1_started_sliding_rolls_again_and_rolls_on_as_bhq_says():
    """Centre speed 0.5 m/s along +y, no spin, pendulum hanging, passive, μ = 0.1: bhq's
    ``slide`` to the stick, then bhq's rolling model (its μ_req stays below μ, so it keeps
    rolling) to 1 s; MuJoCo at every step. Measured: re-roll time 4.3e-6 s off (of 0.103 s;
    2.3e-5 and 1.5e-4 s at μ = 0.3 and at v0 = 0.2 m/s; a slip threshold of 1 % v0 is 1.0e-3 s
    early); at 1 s y within 4.6e-7 m, the angles
    within 3.0e-5 rad, the rates within 9.2e-5 rad/s; MuJoCo's slip after re-rolling
    ≤ 1.03e-6 m/s (the creep of the soft friction that the swinging pendulum needs, μ_req up
    to 0.0085: it alone moves y by up to 9e-7 m in 0.9 s); energy lost within 1.4e-5
    relative. Tolerances: 2e-4 s (the spread of those cases), 1.5e-6 m, 8e-5 rad,
    2.5e-4 rad/s, 3e-6 m/s, 5e-5."""
    gen = _module("bhq1")
    mu, v0, t_end = 0.1, 0.5, 1.0
    mj = mujoco_bhq1.simulate(np.zeros(7), np.zeros(7), lambda t: (0.0, 0.0), t_end, H,
                              solver=_sliding(mu), centre_velocity=(0.0, v0))  # fmt: skip
    R = mujoco_bhq1.PARAMETERS["R"] - mj["penetration"][0] / 2
    p = gen.parameters(R=R)
    sl = slide(gen, np.zeros(7), np.array([0.0, v0, 0, 0, 0, 0, 0]), p, mu, t_end)
    assert sl.t_stick is not None
    t_roll = _reroll_time(mj["t"], mj["impulse"], mj["slip"], mu)
    assert t_roll == pytest.approx(sl.t_stick, abs=2e-4)
    roll = run_sim(SimConfig(model="bhq1", controller="open-loop", inputs="0, 0",
                             t_end=t_end - sl.t_stick, dt_out=(t_end - sl.t_stick) / 50,
                             q0=tuple(sl.q[-1]), v0=tuple(sl.w[-1, 2:]), plant={"R": R},
                             method="DOP853", rtol=1e-12, atol=1e-12))  # fmt: skip
    assert roll.status == "ok", roll.message
    assert np.max(roll.extra["mu_req"]) < mu  # it keeps rolling
    err = np.abs(mj["q"][-1] - roll.q[-1])
    assert np.all(err[:2] < 1.5e-6) and np.all(err[2:] < 8e-5), err
    assert np.abs(mj["qd"][-1, 2:] - roll.v[-1]).max() < 2.5e-4
    assert mj["slip"][mj["t"] > sl.t_stick + 0.02].max() < 3e-6
    lost = sliding_energy(gen, sl.q[0], sl.w[0], p) - sliding_energy(gen, sl.q[-1], sl.w[-1], p)
    assert mj["energy"][0] - mj["energy"][-1] == pytest.approx(lost, rel=5e-5)


# --- e, f, g. the hybrid run (``--friction``): rolling, slipping at a torque pulse, rolling ---
#
# ``SimConfig(friction=μ)`` (engine/run/slipping.py, docs/contact.md §5), what users run, at its
# default tolerances and slip step h = 1e-4 s, sampled at every MuJoCo step, against MuJoCo
# with the same open-loop torque. The slips are read from the slip speed crossing a level: a
# slip starts with u_s ∝ (t − t_on)² and a soft contact creeps below it, and it ends in the
# regularised cone's viscous tail below |u̇_s|/b (the module docstring), so the level is chosen
# above both; bhq's own u_s crossing the same level is what MuJoCo's is compared with.

MU = 0.05
#: τ(t) = A (tanh(s (t − t1)) − tanh(s (t − t2))): A, t1, t2, s; peak 0.19 N·m at t = 0.15 s.
PULSE = (0.1, 0.1, 0.2, 40.0)


def _pulse(A: float, t1: float, t2: float, s: float):
    """The torque pulse as bhq's ``--inputs`` formula and as a function of t."""
    text = f"{A!r}*(tanh({s!r}*(t-{t1!r})) - tanh({s!r}*(t-{t2!r})))"
    return text, lambda t: A * (math.tanh(s * (t - t1)) - math.tanh(s * (t - t2)))


def _held(f):
    """MuJoCo holds a torque over its step: the pulse at the step's middle (second order)."""
    return lambda t: f(t + H / 2)


def _crossings(t: np.ndarray, f: np.ndarray, level: float) -> np.ndarray:
    """The times where the sampled ``f`` crosses ``level``, linearly interpolated, in order."""
    above = f > level
    k = np.nonzero(above[1:] != above[:-1])[0]
    return t[k] + (level - f[k]) / (f[k + 1] - f[k]) * (t[k + 1] - t[k])


def _hybrid(model: str, inputs: str, t_end: float, plant: dict, n_q: int, **friction):
    """bhq's open-loop run from rest at q = 0, sampled at MuJoCo's steps."""
    res = run_sim(SimConfig(model=model, controller="open-loop", inputs=inputs, q0=(0.0,) * n_q,
                            t_end=t_end, dt_out=H, plant=plant, **friction))  # fmt: skip
    assert res.status == "ok", res.message
    return res


def _bhq1_pulse(slope: dict, t_end: float = 1.0):
    """bhq1 from rest under the pulse on motor 1 (motor 2 off) at μ = MU: MuJoCo, bhq's
    hybrid run (radius R − δ/2) and bhq's run without friction (where the rolling motion's
    μ_req first exceeds μ is the slip's onset)."""
    text, f = _pulse(*PULSE)
    mj = mujoco_bhq1.simulate(np.zeros(7), np.zeros(7), lambda t: (_held(f)(t), 0.0), t_end, H,
                              slope, solver=_sliding(MU))  # fmt: skip
    plant = {"R": mujoco_bhq1.PARAMETERS["R"] - mj["penetration"][0] / 2, **slope}
    free = _hybrid("bhq1", f"{text}, 0", t_end, plant, 7)
    res = _hybrid("bhq1", f"{text}, 0", t_end, plant, 7, friction=MU)
    np.testing.assert_allclose(res.t, mj["t"], atol=1e-12)
    # MuJoCo's friction work: the motor's work (its torque held over each step) less T + U
    tau = np.array([_held(f)(t) for t in mj["t"][:-1]])
    work = float(tau @ np.diff(mj["q"][:, 5]))
    mj["friction_work"] = work - (mj["energy"][-1] - mj["energy"][0])
    return mj, res, free


def _assert_slips_as_mujoco(mj: dict, res, level: float, dt: float) -> None:
    """MuJoCo's slip speed crosses ``level`` as often as bhq's and within ``dt`` of it, and
    each of bhq's slips holds one (onset, re-stick) pair of them."""
    ours = _crossings(res.t, res.extra["u_s"], level)
    theirs = _crossings(mj["t"], mj["slip"], level)
    pairs = ours.reshape(-1, 2)
    assert len(pairs) == res.metrics["slip_events"], (pairs, res.metrics["first_slips"])
    for (on, off), (a, b) in zip(pairs, res.metrics["first_slips"], strict=True):
        assert a < on < off < b
    assert theirs.shape == ours.shape, (theirs, ours)
    assert np.abs(theirs - ours).max() < dt, theirs - ours


def test_bhq1_slips_at_a_torque_pulse_and_rolls_again_as_mujoco_does():
    """e. bhq1 from rest on a level floor, μ = 0.05, the pulse on motor 1 (its rolling motion
    needs up to μ_req = 0.10, twice μ, and after the pulse at most 0.037), 1 s. Measured:
    one slip, from where the frictionless run's μ_req reaches μ (bhq records the first
    friction step that slides: within one step h = 1e-4 s of it) to 0.2487 s; MuJoCo's slip
    speed crosses 1e-2 m/s (6 % of its 0.154 m/s peak) 9.1e-5 s and 4.1e-5 s from bhq's
    (at 3e-3 m/s: 7e-6, 1.3e-4 s; at 1e-3 m/s the re-stick is 6.3e-4 s late, the viscous
    tail); MuJoCo's friction is on the cone's edge from the first sample past the onset to
    1.2 ms before bhq's re-stick (the tail: 1/b = 0.99 ms); at 1 s y within 1.8e-6 m
    (of 0.073), φ within 7.7e-5 rad and θ within 3.0e-5 rad (at most 1.1e-4 during the
    slip); distance slipped within 1.1e-3 relative (of 0.0130 m: MuJoCo's slip speed
    includes the hops' normal velocity), friction work within 2.3e-4 relative (of 0.0133 J,
    MuJoCo's as the motor's work less T + U). The differences are mostly bhq's first-order
    friction steps where the slip starts and stops: at h = 1e-5 s they fall to 3.4e-7 m,
    3.0e-5 and 2.7e-5 rad, while MuJoCo at a 0.1 ms step changes them by < 10 %.
    Tolerances: h + 1e-6 s, 3e-4 s, the tail within 2/b, 5e-6 m, 2.5e-4 rad, 3e-3, 7e-4."""
    mj, res, free = _bhq1_pulse({})
    assert free.metrics["max_mu_req"] > 2 * MU  # the pulse needs more than the floor has
    t_on = _crossings(free.t, free.extra["mu_req"], MU)[0]  # the rigid contact's onset
    slips = res.metrics["first_slips"]
    assert len(slips) == 1 and -1e-6 < slips[0][0] - t_on < 1e-4 + 1e-6, (slips, t_on)
    _assert_slips_as_mujoco(mj, res, 1e-2, 3e-4)
    F = mj["force"]
    edge = np.nonzero((F[:, 2] > 0) & (np.hypot(F[:, 0], F[:, 1]) >= MU * (1 - 1e-9) * F[:, 2]))[0]
    assert 0 <= mj["t"][edge[0]] - t_on < H  # MuJoCo slides from the first sample past it
    one_over_b = float(mujoco_bhq1.SOLVER["solimp"][0]) * mujoco_bhq1.SOLVER["solref"][0] / 2
    assert 0 < slips[0][1] - mj["t"][edge[-1]] < 2 * one_over_b
    err = np.abs(mj["q"][-1] - res.q[-1])
    assert err[0] < 1e-12 and err[1] < 5e-6 and np.all(err[2:] < 2.5e-4), err
    distance = np.trapezoid(mj["slip"], mj["t"])
    assert res.metrics["distance_slipped"] == pytest.approx(distance, rel=3e-3)
    assert res.metrics["friction_work"] == pytest.approx(mj["friction_work"], rel=7e-4)


def test_bhq1_slips_on_a_slope_where_and_as_long_as_mujoco_does():
    """f. The same pulse on a 10° slope falling towards −y, the way the pulse drives the
    robot: from rest (μ_req 0.035 < μ) it rolls downhill, slips at the pulse, and the
    pendulum's swing makes it slip twice more: three slips, [0.114, 0.189], [0.216, 0.455],
    [0.648, 0.960] s (the run needs up to μ_req = 0.077 without friction). Measured: MuJoCo's
    six crossings of 1e-2 m/s (of a 0.19 m/s peak) within 1.2e-4 s of bhq's but the third
    onset's, 4.1e-4 s (MuJoCo's slip speed jitters by up to 1.4e-3 m/s near the crossings, a
    bounce's impulse, which at the slip's rate there, 0.7-2.3 m/s², allows 0.4-1.6 ms); at 1 s y within 1.9e-6 m (of 0.76), φ within 1.1e-4 rad, θ within
    4.6e-5 rad; distance slipped within 6.4e-4 relative (of 0.050 m), friction work within
    2.7e-4 relative (of 0.050 J). At h = 1e-5 s: 5.6e-7 m, 4.0e-5, 1.7e-5 rad (bhq's
    friction steps). Tolerances: 1e-3 s, 6e-6 m, 3e-4 rad, 2e-3, 8e-4."""
    slope = {"slope": ALPHA, "slope_dir": -math.pi / 2}
    mj, res, free = _bhq1_pulse(slope)
    assert free.extra["mu_req"][0] < MU < free.metrics["max_mu_req"]
    assert res.metrics["slip_events"] == 3
    _assert_slips_as_mujoco(mj, res, 1e-2, 1e-3)
    err = np.abs(mj["q"][-1] - res.q[-1])
    assert err[0] < 1e-12 and err[1] < 6e-6 and np.all(err[2:] < 3e-4), err
    distance = np.trapezoid(mj["slip"], mj["t"])
    assert res.metrics["distance_slipped"] == pytest.approx(distance, rel=2e-3)
    assert res.metrics["friction_work"] == pytest.approx(mj["friction_work"], rel=8e-4)


def _ball_closed_forms(R: float, m: float, I: float, mu: float, pulse: tuple) -> dict:
    """A ball on a level floor under a torque T(t) about x (rolling towards −y): it rolls
    while T ≤ μ m g R (1 + k) (k = I/(mR²): rolling, (I + mR²) ω̇ = T needs the friction
    m R T/(I + mR²)); then it slides, the rim's speed R ω less the centre's,
    u_s(t) = (R/I) ∫_{t_on}^t T dt − μ g (1 + 1/k)(t − t_on) (I ω̇ = T − μ m g R, v̇ = μ g),
    until u_s = 0 again; the distance slipped is ∫ u_s dt, the friction work μ m g times it;
    rolling on, the angular momentum about the contact line, (I + mR²) v/R, is ∫ T dt."""
    A, t1, t2, s = pulse
    k = I / (m * R**2)

    def logcosh(x: float) -> float:
        return abs(x) + math.log1p(math.exp(-2 * abs(x))) - math.log(2)

    def impulse(t: float) -> float:  # ∫₀ᵗ T dt
        return A / s * (logcosh(s * (t - t1)) - logcosh(s * (t - t2))
                        - logcosh(s * t1) + logcosh(s * t2))  # fmt: skip

    text, torque = _pulse(*pulse)
    peak = 0.5 * (t1 + t2)
    t_on = brentq(lambda t: torque(t) - mu * m * G * R * (1 + k), 0.0, peak, xtol=1e-15)

    def u_s(t: float) -> float:
        return R / I * (impulse(t) - impulse(t_on)) - mu * G * (1 + 1 / k) * (t - t_on)

    t_stick = brentq(u_s, peak, 10.0, xtol=1e-15)
    D = quad(u_s, t_on, t_stick, epsabs=1e-14, epsrel=1e-13, limit=200)[0]
    return {"t_on": t_on, "t_stick": t_stick, "u_s": u_s, "distance": D, "work": mu * m * G * D,
            "v_end": R * impulse(10.0) / (I + m * R**2), "peak": peak}  # fmt: skip


def test_a_ball_slips_under_a_torque_pulse_as_the_closed_form_and_mujoco_say():
    """g. bhq's ``ball`` (k = 0.033) from rest on a level floor, μ = 0.05, a torque pulse of
    1.5 times PULSE about x (bhq's input tau2, the generalised force of φ: at β = ψ = 0 the
    torque about the world x axis; MuJoCo's ``xfrc_applied``), 0.6 s. The rolling motion
    needs up to μ_req = 0.143; the slip's onset, re-stick, distance, friction work and final
    speed are closed forms (:func:`_ball_closed_forms`). Measured, bhq: onset within one
    friction step h = 1e-4 s (the first step that slides), re-stick 3.7e-5 s early (of
    0.372), distance and friction work 5.9e-5 relative (of 0.333 m, 0.326 J), final speed
    1.6e-5 relative: first order in h (at h = 1e-5 s: 3.3e-6 s, 5.4e-6, 1.4e-6). MuJoCo: the
    slip speed crosses 0.1 m/s (of a 2.26 m/s peak) 6.0e-5 s and 1.3e-4 s from the closed
    form's times (at 1e-2 m/s the onset is 0.7 ms early: the contact starts to chatter 4 ms
    into the slip, and 5 ms in, MuJoCo's slip is 4 % above the closed form's); distance 1.0e-4, friction work 1.9e-4 and final speed
    5.7e-6 relative; the centre within 2.2e-6 m of bhq's (the hops are 4.4e-5 m high at this
    slip speed). Tolerances: h + 1e-9 s, 1e-4 s, 1.5e-4, 4e-5; 4e-4 s, 3e-4, 5e-4, 2e-5,
    5e-6 m."""
    pulse = (1.5 * PULSE[0], *PULSE[1:])
    text, torque = _pulse(*pulse)
    mj = mujoco_ball.simulate((0.0, 0.0), (0.0, 0.0, 0.0), 0.6, H, solver=_sliding(MU),
                              torque=lambda t: (_held(torque)(t), 0.0, 0.0))  # fmt: skip
    R = mujoco_ball.PARAMETERS["R"] - mj["penetration"][0] / 2
    m, I = mujoco_ball.PARAMETERS["m"], mujoco_ball.PARAMETERS["I"]
    cf = _ball_closed_forms(R, m, I, MU, pulse)
    res = _hybrid("ball", f"0, {text}", 0.6, {"R": R}, 5, friction=MU)
    (start, end), = res.metrics["first_slips"]  # fmt: skip
    assert -1e-9 < start - cf["t_on"] < 1e-4 + 1e-9
    assert end == pytest.approx(cf["t_stick"], abs=1e-4)
    assert res.metrics["distance_slipped"] == pytest.approx(cf["distance"], rel=1.5e-4)
    assert res.metrics["friction_work"] == pytest.approx(cf["work"], rel=1.5e-4)
    assert R * res.v[-1, 1] == pytest.approx(cf["v_end"], rel=4e-5)  # rolling towards −y
    assert -mj["velocity"][-1, 1] == pytest.approx(cf["v_end"], rel=2e-5)
    level = 0.1
    expected = [brentq(lambda t: cf["u_s"](t) - level, *span, xtol=1e-15)
                for span in ((cf["t_on"], cf["peak"]), (cf["peak"], cf["t_stick"]))]  # fmt: skip
    crossings = _crossings(mj["t"], np.hypot(*mj["slip"].T), level)
    np.testing.assert_allclose(crossings, expected, atol=4e-4)
    slip = np.hypot(*mj["slip"].T)
    assert np.trapezoid(slip, mj["t"]) == pytest.approx(cf["distance"], rel=3e-4)
    tau = np.array([_held(torque)(t) for t in mj["t"][:-1]])
    work = float(tau @ (0.5 * H * (mj["omega"][:-1, 0] + mj["omega"][1:, 0])))  # ∫ T ω_x dt
    assert work - (mj["energy"][-1] - mj["energy"][0]) == pytest.approx(cf["work"], rel=5e-4)
    assert np.abs(mj["position"] - res.q[:, :2]).max() < 5e-6
