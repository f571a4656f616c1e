"""The floor's force on the shell (issue 23, step 1): generated, proved, recorded.

a. the proof ``bhq check`` runs (generated contact force = the multipliers of the rolling and
   height constraints of the full Euler-Lagrange equations) passes for every model and fails
   for a force 0.1 % off;
b. on a run, N, |F_t| and μ_req agree with the momentum balance M a_G = F + M g formed in the
   test from the recorded motion alone: the centre of mass from the bodies' positions
   (rotation matrices written here), a_G by central differences of it;
c. trajectory.csv has the columns N, F_t, mu_req and metrics.json max μ_req, min N and when.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from bhq.engine import SimConfig, run_sim, write_run

G = 9.81


def _module(name: str):
    import importlib

    return importlib.import_module(f"bhq.generated.{name}")


# --- a. the proof -------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["ball", "paper", pytest.param("bhq1", marks=pytest.mark.slow)])
def test_contact_force_equals_the_constraint_multipliers(name, derivations):
    from bhq.codegen.proofs import contact_force_proof

    pr = contact_force_proof(derivations[name], _module(name))
    assert pr.passed, pr.detail


def test_the_proof_fails_for_a_wrong_contact_force(derivations):
    """A normal force 0.1 % too large is caught."""
    from types import SimpleNamespace

    from bhq.codegen.proofs import contact_force_proof

    mod = _module("ball")

    def wrong(q, v, dv, p):
        return mod.contact_force(q, v, dv, p) * np.array([1.0, 1.0, 1.001])

    fake = SimpleNamespace(S=mod.S, contact_force=wrong)
    assert not contact_force_proof(derivations["ball"], fake).passed


# --- b. against the momentum balance formed here ------------------------------------------


def _rot(axis: int, a: np.ndarray) -> np.ndarray:
    """Rotations about x (0), y (1), z (2) by the angles ``a`` (n,), shape (n, 3, 3)."""
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((a.size, 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[:, axis, axis] = 1
    out[:, i, i], out[:, j, j], out[:, i, j], out[:, j, i] = c, c, -s, s
    return out


def _bhq1_centre(q: np.ndarray, par: dict) -> tuple[float, np.ndarray]:
    """bhq1's total mass and centre of mass: shell and shaft at the centre, the pendulum at
    R_z(ψ) R_y(β) R_x(φ) R_x(−θ) R_y(α) (0, 0, −l) from it (bhq_codegen/models/bhq1.py)."""
    x, y, beta, phi, psi, theta, alpha = q.T
    rot = _rot(2, psi) @ _rot(1, beta) @ _rot(0, phi - theta) @ _rot(1, alpha)
    arm = rot @ np.array([0.0, 0.0, -par["l"]])
    centre = np.column_stack([x, y, np.full_like(x, par["R"])])
    M = par["m_s"] + par["m_f"] + par["m_p"]
    return M, centre + par["m_p"] / M * arm


def _balance(t: np.ndarray, rG: np.ndarray, M: float) -> tuple[np.ndarray, np.ndarray]:
    """N and |F_t| from F = M a_G − M g, a_G by central differences (inner samples)."""
    h = t[1] - t[0]
    a = (rG[2:] - 2 * rG[1:-1] + rG[:-2]) / h**2
    F = M * a + M * G * np.array([0.0, 0.0, 1.0])
    return F[:, 2], np.hypot(F[:, 0], F[:, 1])


def test_bhq1_contact_force_is_the_momentum_balance_of_its_motion():
    """Open loop, both motors, 2 s: the recorded N and |F_t| equal M(a_G + g e_z) of the
    recorded motion to the differencing error O(h²) (h = 2 ms)."""
    res = run_sim(SimConfig(model="bhq1", controller="open-loop", inputs="0.05, 0.03*sin(3*t)",
                            t_end=2.0, dt_out=0.002, method="DOP853", rtol=1e-11,
                            atol=1e-12))  # fmt: skip
    assert res.status == "ok", res.message
    mod = _module("bhq1")
    par = {p.name: p.default for p in mod.PARAMETERS}
    M, rG = _bhq1_centre(res.q, par)
    N, Ft = _balance(res.t, rG, M)
    scale = M * G
    np.testing.assert_allclose(res.extra["N"][1:-1], N, atol=2e-5 * scale)
    np.testing.assert_allclose(res.extra["F_t"][1:-1], Ft, atol=2e-5 * scale)
    assert np.ptp(res.extra["N"]) > 1e-3 * scale and np.max(res.extra["F_t"]) > 1e-2 * scale
    np.testing.assert_allclose(res.extra["mu_req"], res.extra["F_t"] / res.extra["N"], rtol=1e-14)


@pytest.mark.parametrize("model", ["ball", "paper"])
def test_a_ball_on_a_level_floor_is_pressed_by_its_weight_and_pushed_by_m_a(model):
    """Centre of mass at the centre, at height R: N = m g exactly, and |F_t| = m |ẍ, ÿ|."""
    res = run_sim(SimConfig(path="circle", model=model, controller="pd", t_end=4.0,
                            dt_out=0.002, rtol=1e-11, atol=1e-12))  # fmt: skip
    m = float(_module(model).parameters()[1])
    np.testing.assert_allclose(res.extra["N"], m * G, rtol=1e-14)
    centre = np.column_stack([res.q[:, :2], np.zeros(len(res.t))])
    N, Ft = _balance(res.t, centre, m)
    np.testing.assert_allclose(res.extra["F_t"][1:-1], Ft, atol=1e-4 * np.max(Ft))


def test_a_run_without_dynamics_records_no_contact_force():
    res = run_sim(SimConfig(path="circle", model="ball", controller="kinematic", t_end=1.0))
    assert np.all(np.isnan(res.extra["N"]))
    assert res.metrics["max_mu_req"] is None and res.metrics["min_N"] is None


# --- b'. against MuJoCo's contact force ---------------------------------------------------

#: (torque formula for bhq, the same for MuJoCo, slope in degrees downhill +y)
MUJOCO_CASES = {
    "level, both motors": ("0.1, 0.05*cos(2*t)", lambda t: (0.1, 0.05 * math.cos(2 * t)), 0.0),
    "5 degree slope, forward": ("0.1, 0", lambda t: (0.1, 0.0), 5.0),
}


@pytest.mark.parametrize("case", list(MUJOCO_CASES))
def test_mujoco_agrees_on_the_contact_force_and_the_motion(case):
    """The project's MuJoCo reference (tests/reference/mujoco_bhq1.py, gravity tilted for
    the slope) against bhq1 over 2 s from rest: the motion within test_bhq1's tolerances
    (2e-5 rad, 2e-6 m; the rolling radius matched to the soft contact's, R − δ/2, δ the
    static penetration scaled by cos α with the load) and N, |F_t| within 2e-5 M g after the
    first 50 ms (measured: level 5.8e-6 and 5.2e-6, slope 9.0e-7 and 1.4e-7 of M g).

    Why that tolerance: MuJoCo's force at a sample is the one of its last step's torque, held
    from τ(t − h/2), where bhq's is of τ(t); the steering torque 0.05 cos 2t moves by up to
    2.5e-5 N m in h/2 = 2.5e-4 s, i.e. ≈ 1.3e-5 M g of friction force at R = 0.1 m. The first
    50 ms are the soft contact's own: it starts with the level floor's penetration and relaxes
    to the new load with its 2 ms time constant; bhq's contact is rigid."""
    pytest.importorskip("mujoco")
    from .reference import mujoco_bhq1 as ref

    inputs, torque, slope = MUJOCO_CASES[case]
    a, d = math.radians(slope), math.pi / 2
    h = float(ref.SOLVER["timestep"])
    mj = ref.simulate(np.zeros(7), np.zeros(7), lambda t: torque(t + h / 2), 2.0, 0.01,
                      {"slope": a, "slope_dir": d})  # fmt: skip
    delta = ref.static_penetration() * math.cos(a)
    res = run_sim(SimConfig(model="bhq1", controller="open-loop", inputs=inputs, t_end=2.0,
                            dt_out=0.01, q0=(0.0,) * 7, v0=(0.0,) * 5, slope=slope,
                            slope_dir=90.0, plant={"R": 0.1 - delta / 2}, method="DOP853",
                            rtol=1e-12, atol=1e-12))  # fmt: skip
    assert res.status == "ok", res.message
    err = np.abs(res.q - mj["q"]).max(axis=0)
    assert np.all(err[2:] < 2e-5) and np.all(err[:2] < 2e-6), err
    after = mj["t"] > 0.05
    Mg = 2.0 * G
    F = mj["force"][after]
    assert np.max(np.abs(res.extra["N"][after] - F[:, 2])) < 2e-5 * Mg
    assert np.max(np.abs(res.extra["F_t"][after] - np.hypot(F[:, 0], F[:, 1]))) < 2e-5 * Mg
    assert np.max(res.extra["F_t"]) > 0.05 * Mg  # a force worth comparing


# --- c. the files ---------------------------------------------------------------------------


def test_trajectory_and_metrics_record_the_contact_force(tmp_path: Path):
    res = run_sim(SimConfig(path="circle", model="ball", controller="pd", t_end=3.0))
    out = tmp_path / "run"
    write_run(res, out, plot=False)
    text = (out / "trajectory.csv").read_text()
    header = text.splitlines()[0].split(",")
    data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1)
    cols = {name: data[:, header.index(name)] for name in ("t", "N", "F_t", "mu_req")}
    np.testing.assert_allclose(cols["mu_req"], cols["F_t"] / cols["N"], rtol=1e-10)
    m = json.loads((out / "metrics.json").read_text())
    i = int(np.argmax(cols["mu_req"]))
    assert m["max_mu_req"] == pytest.approx(cols["mu_req"][i], rel=1e-10)
    assert m["t_max_mu_req"] == pytest.approx(cols["t"][i])
    assert m["min_N"] == pytest.approx(2.0 * G) and math.isfinite(m["t_min_N"])
