"""The physical robot ``bhq1`` (bhq_codegen/models/bhq1.py) through the engine's open loop.

Every run here goes through ``run_sim(SimConfig(model="bhq1", controller="open-loop", ...))``,
i.e. the generated ``plant_1`` integrated by the engine's DOP853, and is checked against

a. an independent engine: MuJoCo's rigid-body model of the same robot
   (tests/reference/mujoco_bhq1.py), for forward drive, steering, both, and steering while
   rolling; a companion test shows that a 10 % error in the pendulum length fails it;
b. energy: passive motion conserves T + U (drift against T), and with inputs T + U changes
   by the motors' work ∫ (τ1 θ̇ + τ2 α̇) dt;
c. the small rocking oscillation: its period against the linearisation of the generated
   M̄ and Ḡ at the equilibrium (and the hand-derived closed form);
d. directions: motor 1 drives forward (φ̇ > 0, toward −Y at ψ = 0), motor 2 makes the
   rolling robot veer, to the side the sign of its torque says;
e. bad input: one line on stderr and exit code 2; ``bhq check --model bhq1`` passes.

Coordinates q = [x, y, β, φ, ψ, θ, α], v = [β̇, φ̇, ψ̇, θ̇, α̇], inputs (motor1, motor2).
"""

from __future__ import annotations

import functools
import math
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import bhq.generated.bhq1 as gen
from bhq.engine import SimConfig, run_sim

try:
    from .conftest import run_bhq
except ImportError:  # conftest being rewritten: the same call, made here

    def run_bhq(*args: str, env: dict | None = None, cwd: Path | None = None):
        import os

        e = {**os.environ, "MPLBACKEND": "Agg", **(env or {})}
        return subprocess.run(
            [sys.executable, "-m", "bhq.cli.app", *args],
            capture_output=True,
            text=True,
            cwd=cwd,
            env=e,
            timeout=600,
        )


P = gen.parameters()
PAR = dict(zip((p.name for p in gen.PARAMETERS), P.tolist(), strict=True))
R, L, MP = PAR["R"], PAR["l"], PAR["m_p"]
G = 9.81
Q = {name: i for i, name in enumerate(gen.Q_NAMES)}
#: The hand-derived constants of the planar rocking (tests/test_mujoco_reference.py):
#: T = ½ a φ̇² + c cos γ φ̇ γ̇ + ½ b γ̇², U = −m_p g l cos γ, with γ = φ − θ.
A_ROLL = (PAR["m_s"] + PAR["m_f"] + MP) * R**2 + PAR["I_s"]
B_ROLL = MP * L**2 + PAR["J_fx"] + PAR["J_p"]
C_ROLL = -MP * R * L

#: Reduced velocities of "rolling forward at 2 rad/s with the shaft still in space":
#: the shaft's angle in space is φ − θ, so it is still for θ̇ = φ̇.
ROLLING = (0.0, 2.0, 0.0, 2.0, 0.0)
REST = (0.0,) * 5
HANGING = (0.0,) * 7  # at the origin, shaft along X, pendulum hanging


def open_loop(
    inputs: str,
    q0=HANGING,
    v0=REST,
    t_end: float = 3.0,
    dt_out: float = 0.01,
    plant: dict | None = None,
    rtol: float = 1e-12,
    atol: float = 1e-12,
):
    """One open-loop run of bhq1 through the engine (DOP853), which must complete."""
    res = run_sim(
        SimConfig(
            model="bhq1",
            controller="open-loop",
            inputs=inputs,
            t_end=t_end,
            dt_out=dt_out,
            q0=tuple(float(x) for x in q0),
            v0=tuple(float(x) for x in v0),
            method="DOP853",
            rtol=rtol,
            atol=atol,
            plant=dict(plant or {}),
        )
    )
    assert res.status == "ok", res.message
    return res


def rates(res) -> np.ndarray:
    """q̇ = S(q) v on the run's grid."""
    return np.einsum("nij,nj->ni", gen.S(res.q, P), res.v)


# --- a. agreement with an independent engine (MuJoCo) ----------------------------------------


@dataclass(frozen=True)
class Case:
    """An open-loop torque profile: the formula bhq parses and the same function for MuJoCo."""

    inputs: str
    torque: Callable[[float], tuple[float, float]]
    v0: tuple[float, ...] = REST
    t_end: float = 3.0


#: Forward drive, steering, both (from rest, pendulum hanging) and steering while rolling.
#: Steering from rest rolls the robot sideways, i.e. turns β (x = Rβ): 0.05 cos 2t keeps
#: |β| ≤ 0.93 rad over 3 s, while a constant 0.05 N·m or 0.05 sin 2t reaches the Z-Y-X
#: angles' singular set β = −π/2 within 1.6 s.
CASES = {
    "forward": Case("0.1, 0", lambda t: (0.1, 0.0)),
    "steer": Case("0, 0.05*cos(2*t)", lambda t: (0.0, 0.05 * math.cos(2 * t))),
    "both": Case("0.1, 0.05*cos(2*t)", lambda t: (0.1, 0.05 * math.cos(2 * t))),
    "rolling-steer": Case("0, 0.05*sin(2*t)", lambda t: (0.0, 0.05 * math.sin(2 * t)), ROLLING),
}

#: Tolerances of the comparison with MuJoCo, per coordinate (rad for angles, m for x, y).
#:
#: MuJoCo differs from the rigid, hard-contact robot bhq derives in two known ways, and the
#: comparison matches both rather than absorbing them into the tolerance:
#:
#: * contact softness: the shell sinks into the floor by δ = 4.909e-7 m at rest (measured,
#:   ``static_penetration()``), and the contact point lies midway, so it rolls on the radius
#:   R − δ/2 (relative 2.45e-6 smaller). bhq is given that radius (``plant R = R − δ/2``).
#:   Unmatched, it alone makes 6.9e-5 rad in θ (forward) and 7.4e-5 rad (both), 2.6e-6 m in y;
#: * the torque's zero-order hold: MuJoCo holds the torque over each 5e-4 s step; sampled at
#:   the start of the step that delays a varying torque by h/2 = 2.5e-4 s and costs up to
#:   1.4e-3 rad (steer: β, α; rolling-steer: ψ). The reference samples it at mid-step,
#:   τ(t_k + h/2), which is the step's mean up to O(h²).
#:
#: What is left, measured with MuJoCo 4.0.1 (``python -c "from tests import test_bhq1 as t;
#: print(t.mujoco_difference('both'))"``, and likewise for each case):
#: largest angle difference 3.1e-6 rad (forward, θ), 6.3e-7 (steer, α), 4.2e-6 (both, θ),
#: 1.5e-7 (rolling-steer, θ); largest position difference 5.8e-8 m. Its sources:
#:
#: * the penetration follows the normal load: |δ(t) − δ(0)| ≤ 3.0e-8 m in these runs, so the
#:   rolling radius varies by 1.5e-7 of R; bhq's angles change by 28-30 rad per unit of
#:   relative radius change in the driven runs (measured: 6.9e-5 rad for 2.45e-6), giving
#:   4.5e-6 rad — the driven runs' residual. It is the contact's: a contact time constant of
#:   1 ms instead of 2 ms (4× stiffer, δ = 1.2e-7 m) makes it 4× smaller (7.9e-7, 1.2e-6 rad);
#: * the hold's O(h²) remainder: 1.5e-7 rad in rolling-steer, 4.1e-8 at h = 2.5e-4 s;
#: * slip: the shell's tangential speed at the contact is ≤ 1.5e-8 m/s (reference docstring),
#:   ≤ 4.5e-8 m over 3 s; RK4's own error: halving the time step changes nothing above.
#:
#: Tolerance: 2e-5 rad, 4.7× the largest residual; positions R × 2e-5 = 2e-6 m (rolling maps
#: an angle error to R times it in position). A pendulum length 10 % off (l = 0.055 m) makes
#: differences of 2e-2 to 4e-1 rad, 2800-29000 times the tolerance (test below); so do 10 %
#: errors in m_s, I_s, J_fx, J_fy or J_p (300-32000 times, in every case they act on), and
#: even m_p 1.7 % off (970-8700 times).
TOL_ANGLE = 2e-5
TOL = {n: (R * TOL_ANGLE if n in ("x", "y") else TOL_ANGLE) for n in gen.Q_NAMES}
#: The load-driven penetration change assumed above (measured ≤ 3.0e-8 m).
PENETRATION_SWING = 5e-8


def _reference():
    pytest.importorskip("mujoco")
    from .reference import mujoco_bhq1

    return mujoco_bhq1


@functools.cache
def mujoco_run(name: str) -> dict:
    """MuJoCo's run of a case, its torque sampled at mid-step (see TOL)."""
    ref = _reference()
    case = CASES[name]
    h = float(ref.SOLVER["timestep"])
    qd0 = np.concatenate([[0.0, 0.0], case.v0])  # ẋ, ẏ are set by rolling in simulate
    return ref.simulate(np.zeros(7), qd0, lambda t: case.torque(t + h / 2), case.t_end, 0.01)


def mujoco_difference(name: str, plant: dict | None = None) -> dict[str, float]:
    """Largest |q_bhq − q_mujoco| per coordinate at the common output times."""
    ref = _reference()
    case = CASES[name]
    mj = mujoco_run(name)
    delta = ref.static_penetration()
    res = open_loop(
        case.inputs, HANGING, case.v0, case.t_end, plant={"R": R - delta / 2, **(plant or {})}
    )
    assert res.t == pytest.approx(mj["t"], abs=1e-9)
    err = np.abs(res.q - mj["q"]).max(axis=0)
    return dict(zip(gen.Q_NAMES, err.tolist(), strict=True))


def excess(err: dict[str, float]) -> float:
    """The largest difference in units of its tolerance (≤ 1: the comparison passes)."""
    return max(err[n] / TOL[n] for n in gen.Q_NAMES)


@pytest.mark.parametrize("name", list(CASES))
def test_open_loop_agrees_with_mujoco_to_the_contact_compliance(name):
    """bhq's generated dynamics and MuJoCo's rigid bodies give the same x, y, β, φ, ψ, θ, α.

    3 s from rest (pendulum hanging) or rolling; tolerances and their reasons: :data:`TOL`.
    """
    ref = _reference()
    mj = mujoco_run(name)
    delta = ref.static_penetration()
    # The conditions the tolerance was derived under: a rolling contact that hardly slips,
    # whose penetration stays near its static value.
    assert mj["slip"].max() < 1e-6
    assert np.abs(mj["penetration"] - delta).max() < PENETRATION_SWING
    err = mujoco_difference(name)
    assert excess(err) <= 1.0, {n: f"{e:.2e} (tol {TOL[n]:.0e})" for n, e in err.items()}
    q = mj["q"]
    moved = np.ptp(q[:, [Q["beta"], Q["phi"]]], axis=0).max()
    assert moved > 0.5  # the robot really rolled (β or φ turned by more than 0.5 rad)


@pytest.mark.parametrize("name", list(CASES))
def test_mujoco_comparison_fails_with_a_pendulum_10_percent_long(name):
    """The comparison sees a wrong model: with l = 0.055 m instead of 0.05 in bhq's plant the
    differences exceed the tolerances ten times over (measured: 2800-29000 times)."""
    err = mujoco_difference(name, plant={"l": 1.1 * L})
    assert excess(err) > 10.0, err


# --- b. energy --------------------------------------------------------------------------------

#: A generic state: tilted shaft, spinning, pendulum swinging (the reference's tumbling state).
GENERIC_Q = (0.1, -0.2, 0.3, 0.4, 0.5, 0.6, 0.7)
GENERIC_V = (0.5, 2.0, 1.0, -1.5, 0.8)


def energy_drift(res) -> float:
    """max |E(t) − E(0)| over the largest kinetic energy of the run (E = T + U carries the
    constant M g R of the centre's height, which would make any drift look small)."""
    E = gen.energy(res.q, res.v, P)
    T = gen.kinetic_energy(res.q, res.v, P)
    return float(np.abs(E - E[0]).max() / T.max())


def test_passive_motion_conserves_T_plus_U_with_gravity():
    """τ = 0 for 10 s from a generic 3-D state: T + U is constant to the integrator's error.

    Measured drift (of max T): 4.5e-12 at rtol = atol = 1e-12, 2.7e-10 at rtol 1e-10 — it
    falls with the tolerance, so it is the integrator's, not the model's. Bounds 1e-9 and the
    ratio ≥ 10 between the two runs (a non-conservative model would keep its drift).
    """
    tight = open_loop("0, 0", GENERIC_Q, GENERIC_V, t_end=10.0)
    loose = open_loop("0, 0", GENERIC_Q, GENERIC_V, t_end=10.0, rtol=1e-10)
    T = gen.kinetic_energy(tight.q, tight.v, P)
    U = gen.energy(tight.q, tight.v, P) - T
    assert np.ptp(U) > 0.5 * T.max()  # gravity takes part: U changes by a good part of T
    assert np.ptp(tight.q[:, Q["x"]]) > 0.5  # and the robot rolls about
    assert energy_drift(tight) < 1e-9
    assert energy_drift(loose) > 10 * energy_drift(tight)


def test_with_inputs_T_plus_U_changes_by_the_motors_work():
    """d(T + U)/dt = τ1 θ̇ + τ2 α̇ (the motors' power on their joints): integrated over 5 s.

    The work is Simpson's rule on the 1 ms output grid; its error, estimated by the same
    rule on 2 ms (1.5e-9 of max T), is 9e-11 of max T on 1 ms (h⁴). Bound 1e-8 of max T
    (that of ``bhq check``'s power proof); the work done is about max T.
    """
    res = open_loop(
        "0.1, 0.05*cos(3*t)",
        (3.0, 3.0, 0.3, 0.0, 0.2, 0.2, 0.2),
        (0.4, -0.7, 0.3, -0.2, 0.25),
        t_end=5.0,
        dt_out=1e-3,
    )
    t = res.t
    assert res.tau[:, 0] == pytest.approx(0.1)
    assert res.tau[:, 1] == pytest.approx(0.05 * np.cos(3 * t), abs=1e-15)
    power = res.tau[:, 0] * res.v[:, 3] + res.tau[:, 1] * res.v[:, 4]  # θ̇, α̇
    n = (len(t) - 1) // 2 * 2 + 1
    dt = float(t[1] - t[0])
    pieces = dt / 3 * (power[0 : n - 2 : 2] + 4 * power[1 : n - 1 : 2] + power[2:n:2])
    work = np.concatenate([[0.0], np.cumsum(pieces)])
    E = gen.energy(res.q[:n:2], res.v[:n:2], P)
    T = gen.kinetic_energy(res.q, res.v, P).max()
    assert np.abs(E - E[0] - work).max() < 1e-8 * T
    assert np.abs(work).max() > 0.5 * T


# --- c. small oscillation ---------------------------------------------------------------------


def linearisation() -> tuple[np.ndarray, np.ndarray]:
    """M̄ and K = ∂Ḡ/∂q · S at the equilibrium q = 0 (pendulum hanging), v = 0.

    Linearised, M̄ δv̇ + K δz = 0 with δż = δv (the independent coordinates β, φ, ψ, θ, α:
    rows 3-7 of S are the identity). ∂Ḡ/∂q by central differences of the generated Gbar
    (step 1e-6: error ~1e-12 of the entries).
    """
    q0 = np.zeros(7)
    h = 1e-6
    jac = np.zeros((5, 7))
    for i in range(7):
        e = np.zeros(7)
        e[i] = h
        jac[:, i] = (gen.Gbar(q0 + e, P) - gen.Gbar(q0 - e, P)) / (2 * h)
    return gen.Mbar(q0, P), jac @ gen.S(q0, P)


ROCK = [1, 3]  # the rocking mode's reduced velocities: φ̇, θ̇
OTHER = [0, 2, 4]  # β̇, ψ̇, α̇


def linear_rocking_period() -> float:
    """2π/ω of the rocking mode, from the generated M̄ and Ḡ."""
    M, K = linearisation()
    w2 = np.linalg.eigvals(np.linalg.solve(M[np.ix_(ROCK, ROCK)], K[np.ix_(ROCK, ROCK)])).real
    return 2 * np.pi / math.sqrt(w2.max())


def test_linearisation_at_rest_has_the_rocking_mode_of_the_hand_derivation():
    """At the equilibrium the motion in the rolling plane (φ, θ) decouples from (β, ψ, α);
    its M̄ and K are the closed forms [[a + b + 2c, −(b + c)], [−(b + c), b]] and
    m_p g l [[1, −1], [−1, 1]] (tests/test_mujoco_reference.py), one zero mode (free
    rolling) and ω² = m_p g l a / (ab − c²)."""
    M, K = linearisation()
    assert np.abs(M[np.ix_(ROCK, OTHER)]).max() < 1e-15
    assert np.abs(K[np.ix_(ROCK, OTHER)]).max() < 1e-9
    a, b, c = A_ROLL, B_ROLL, C_ROLL
    assert M[np.ix_(ROCK, ROCK)] == pytest.approx(
        np.array([[a + b + 2 * c, -(b + c)], [-(b + c), b]]), rel=1e-12
    )
    assert K[np.ix_(ROCK, ROCK)] == pytest.approx(
        MP * G * L * np.array([[1.0, -1.0], [-1.0, 1.0]]), rel=1e-8
    )
    closed = 2 * np.pi / math.sqrt(MP * G * L * a / (a * b - c**2))
    assert linear_rocking_period() == pytest.approx(closed, rel=1e-8)  # 0.450768 s


def test_small_rocking_period_is_the_linearised_one_up_to_the_amplitude():
    """From rest with θ = 3°, τ = 0: the robot rocks about its equilibrium.

    The pendulum's angle in space γ = φ − θ swings between ∓3°, the shell rolls back and
    forth along Y (x, β, ψ, α stay 0), T + U is conserved. The period, measured from the
    upward zero crossings of γ over 5 s, is longer than the linear one by the amplitude's
    nonlinearity. Eliminating φ with its conserved momentum leaves
    T = ½ (b − (c²/a) cos² γ) γ̇², U = −m_p g l cos γ, whose period at amplitude A is
    T_lin (1 + κ A² + O(A⁴)), κ = 1/16 + μ/4, μ = (c²/a) / (b − c²/a) (1/16: the pendulum's
    cos γ; μ/4: the inertia growing as γ²): κ = 0.1211, κ A² = 3.321e-4. Measured: linear
    0.450768 s, run 0.450918 s, shift 3.3203e-4 (the exact quadrature agrees to 2e-10).
    Tolerance on the shift: 5 % of κ A² (the A⁴ term is ~1e-7 here, 0.03 % of it).
    """
    amp = math.radians(3.0)
    res = open_loop("0, 0", (0, 0, 0, 0, 0, amp, 0), REST, t_end=5.0, dt_out=1e-3)
    t, q = res.t, res.q
    gamma = q[:, Q["phi"]] - q[:, Q["theta"]]
    assert np.abs(q[:, [Q["x"], Q["beta"], Q["psi"], Q["alpha"]]]).max() < 1e-12
    assert gamma.min() == pytest.approx(-amp, rel=1e-6)
    assert gamma.max() == pytest.approx(amp, rel=1e-6)
    y = q[:, Q["y"]]
    assert np.ptp(y) > 1e-3 and y[0] == 0.0  # it rocks: y goes back and forth
    assert energy_drift(res) < 1e-8
    i = np.nonzero((gamma[:-1] < 0) & (gamma[1:] >= 0))[0]
    crossings = t[i] - gamma[i] * (t[i + 1] - t[i]) / (gamma[i + 1] - gamma[i])
    assert len(crossings) >= 10
    periods = np.diff(crossings)
    assert np.ptp(periods) < 1e-6
    period = float(periods.mean())
    a, b, c = A_ROLL, B_ROLL, C_ROLL
    mu = (c**2 / a) / (b - c**2 / a)
    shift = (1 / 16 + mu / 4) * amp**2
    linear = linear_rocking_period()
    assert period / linear - 1 == pytest.approx(shift, rel=0.05)


# --- d. directions ----------------------------------------------------------------------------

#: The reaction of the internal bodies: at t = 0 a motor torque accelerates the shaft and
#: pendulum one way and, by reaction, the shell the other (φ̈(0) = (b + c) τ1 / (ab − c²) < 0
#: for τ1 > 0, since b + c < 0); the robot first rolls back a little until the displaced
#: pendulum's gravity torque wins. Measured: 1.0 mm backward for τ1 = 0.1 N·m (at 0.12 s,
#: over by 0.17 s), 0.27 mm to the other side for τ2 = 0.02 N·m while rolling (at 0.13 s,
#: over by 0.19 s). The directions are checked after it.
TRANSIENT = 0.3


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_motor1_torque_rolls_the_robot_forward_along_minus_y(sign):
    """τ1 = +0.1 N·m from rest: motor 1 swings the mass about X_b ahead of the centre (−Y),
    its weight's torque rolls the robot forward, φ̇ > 0, which at ψ = 0 is toward −Y
    (ẏ = −R φ̇ cos β). τ1 = −0.1 N·m: backward, the mirror image."""
    res = open_loop(f"{0.1 * sign}, 0", t_end=1.5)
    t, q, v = res.t, res.q, res.v
    assert np.abs(q[:, [Q["x"], Q["beta"], Q["psi"], Q["alpha"]]]).max() < 1e-12  # straight
    y, dphi = sign * q[:, Q["y"]], sign * v[:, 1]
    assert y[t < 0.15].max() > 1e-4  # the reaction: first a short roll backward
    after = t >= TRANSIENT
    assert np.all(dphi[after] > 0)
    assert np.all(y[after] < 0) and np.all(np.diff(y[after]) < 0)
    assert y[-1] < -0.1
    assert rates(res)[:, 1] == pytest.approx(-R * v[:, 1], rel=1e-12, abs=1e-15)
    gamma = q[:, Q["phi"]] - q[:, Q["theta"]]  # the pendulum's angle in space, about X
    assert np.all(sign * L * np.sin(gamma[after]) < 0)  # the mass is ahead (toward −Y)


def test_motor2_torque_makes_the_rolling_robot_veer():
    """Rolling forward (φ̇ = θ̇ = 2 rad/s, toward −Y) with a constant motor-2 torque: the mass
    tilts along the shaft, its weight rolls the robot sideways and the heading turns, so the
    path curves — toward −X for τ2 > 0 (the mass to −X: α > 0), toward +X for τ2 < 0, the
    exact mirror image, and not at all for τ2 = 0."""
    straight = open_loop("0, 0", v0=ROLLING)
    assert np.abs(straight.q[:, [Q["x"], Q["beta"], Q["psi"], Q["alpha"]]]).max() < 1e-12
    assert straight.q[:, Q["y"]] == pytest.approx(-2.0 * R * straight.t, abs=1e-12)
    runs = {s: open_loop(f"0, {0.02 * s}", v0=ROLLING) for s in (1.0, -1.0)}
    t = runs[1.0].t
    after = t >= TRANSIENT
    for s, res in runs.items():
        q, qd = res.q, rates(res)
        x = s * q[:, Q["x"]]
        assert x[t < 0.15].max() > 1e-4  # the reaction: first a short roll the other way
        assert np.all(x[after] < 0)
        assert np.all(s * q[t <= TRANSIENT, Q["alpha"]][1:] > 0)  # the mass tilts to ∓X
        heading = np.arctan2(s * qd[:, 0], -qd[:, 1])  # 0: toward −Y; < 0: toward −s·X
        assert np.all(heading[after] < 0)
        assert heading[-1] < -0.8  # it has turned by more than 0.8 rad in 3 s: a curve
        assert np.all(s * q[after, Q["psi"]] < 0)  # the shell's heading turns with it
        assert np.all(qd[:, 1] < 0)  # still going forward
    plus, minus = runs[1.0].q, runs[-1.0].q
    mirror = np.array([-1, 1, -1, 1, -1, 1, -1])  # x, β, ψ, α change sign
    assert plus == pytest.approx(minus * mirror, abs=1e-9)


# --- e. bad input and `bhq check` -------------------------------------------------------------

ONE_JOINT = '''
"""A shell with one pendulum on one motor (one input)."""
import sympy as sp
from bhq.codegen.model import Body, Joint, ModelSpec, Parameter

R, m_s, m_p, l = sp.symbols("R m_s m_p l", positive=True)
theta = sp.Symbol("theta", real=True)
MODEL = ModelSpec(
    name="{name}",
    description="shell with a pendulum on one motor",
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m_s, 1.0, "kg", "shell mass"),
        Parameter(m_p, 0.5, "kg", "pendulum mass"),
        Parameter(l, 0.05, "m", "pendulum length"),
    ),
    radius=R,
    bodies=(Body("shell", m_s, sp.Rational(2, 3) * m_s * R**2 * sp.eye(3)),),
    joints=(
        Joint("motor", "{parent}", Body("pendulum", m_p, sp.zeros(3, 3),
              offset=sp.Matrix([0, 0, -l])), sp.Matrix([-1, 0, 0]), theta),
    ),
    no_spin=False,
)
'''


def one_error_line(r: subprocess.CompletedProcess) -> str:
    """Exit code 2 and exactly one line on stderr, ``bhq: error: …``; returns it."""
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("bhq: error: ")
    return lines[0]


SIM = ("sim", "--model", "bhq1", "--controller", "open-loop", "--t-end", "0.1", "--no-plot")


@pytest.mark.parametrize(
    "inputs, fragment",
    [("0.1", "1 formula(s) given, 2 needed"), ("0.1*x, 0", "name 'x' is not allowed")],
)
def test_bad_open_loop_inputs_are_one_line_and_exit_2(tmp_path, inputs, fragment):
    """A wrong number of formulas, or a name other than t in one."""
    r = run_bhq(*SIM, "--inputs", inputs, "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert fragment in one_error_line(r)
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_open_loop_on_a_model_with_another_input_count_is_one_line_and_exit_2(tmp_path):
    """Two formulas for a model with one actuated joint (generated into tmp_path first, so
    that the run itself prints nothing but the error)."""
    src = tmp_path / "one.py"
    src.write_text(ONE_JOINT.format(name="one", parent="shell"))
    gen_dir = tmp_path / "gen"
    r = run_bhq("generate", "--model", str(src), "--out", str(gen_dir), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    model = str(gen_dir / "one.py")
    args = ("sim", "--model", model, "--controller", "open-loop", "--t-end", "0.1", "--no-plot")
    r = run_bhq(*args, "--inputs", "0.1, 0", "--out", str(tmp_path / "bad"), cwd=tmp_path)
    assert "2 formula(s) given, 1 needed" in one_error_line(r)
    r = run_bhq(*args, "--inputs", "0.1", "--out", str(tmp_path / "ok"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr  # the model itself is fine


def test_model_with_a_joint_on_an_unknown_body_is_one_line_and_exit_2(tmp_path):
    """A joint whose parent is no body of the model: ``bhq generate`` says so in one line;
    ``bhq sim`` on the source file says the same, before any derivation (the model is
    validated first: no notice that it generates the model), and leaves no traceback."""
    src = tmp_path / "orphan.py"
    src.write_text(ONE_JOINT.format(name="orphan", parent="frame"))
    r = run_bhq("generate", "--model", str(src), "--out", str(tmp_path / "gen"), cwd=tmp_path)
    line = one_error_line(r)
    assert "hangs on body 'frame'" in line and "'motor'" in line
    env = {"BHQ_CACHE_DIR": str(tmp_path / "cache")}
    args = ("sim", "--model", str(src), "--controller", "open-loop", "--inputs", "0.1")
    r = run_bhq(*args, "--t-end", "0.1", "--no-plot", env=env, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [line] and "Traceback" not in r.stderr


@pytest.mark.slow
def test_bhq_check_passes_for_bhq1(tmp_path):
    """``bhq check --model bhq1``: generated/bhq1.py is what the derivation gives, and every
    proof passes (symbolic, numeric, Lagrange multipliers, energy, power). About 20 s."""
    r = run_bhq("check", "--model", "bhq1", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = [x for x in r.stdout.splitlines() if "bhq1:" in x]
    assert len(lines) >= 9 and all(x.startswith("ok") for x in lines), r.stdout
