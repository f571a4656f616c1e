"""The generated closed loops and the batch machinery built on them (bhq.engine.model.loop, .batch,
.setvalued): one implementation of every law, checked against itself and its mathematics.

Every law is generated once (bhq.codegen.loops) as a batch function and a scalar form
``<name>_1``; ``bhq sim`` (adaptive, one state) and ``bhq sweep`` (batches) call the same
functions.  These tests replace the old comparisons of two hand-written implementations of
one law (cli.smc against cli.batch, cli.simulate.Plant against the batch plant).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bhq.engine.config import SimConfig, gain_vector, merge
from bhq.engine.integrate.batch import integrate
from bhq.engine.integrate.rk4 import integrate_rk4
from bhq.engine.integrate.robots import Bounds, Robots
from bhq.engine.integrate.setvalued import SMCStep, integrate_smc, solve_switch
from bhq.engine.integrate.stop import (
    DIVERGED,
    GIMBAL_LOCK,
    NEAR_SINGULAR,
    OK,
    REASONS,
    STATUS_NAMES,
    classify,
)
from bhq.engine.model.load import load_model
from bhq.engine.run.simulate import build
from bhq.engine.tasks.paths import load_path

N = 24


def _cfg(**kw):
    return merge(SimConfig(), {"path": "circle", **kw})


def _states(rng, model, controller, n=N):
    """Random states y of a controller's loop near the paper's workspace."""
    nq, nv = model.n_q, model.n_v
    q = np.c_[
        rng.uniform(2, 4, (n, 2)), rng.uniform(-1.4, 1.4, (n, 1)), rng.uniform(-2, 2, (n, nq - 3))
    ]
    if controller == "kinematic":
        return q
    v = rng.normal(size=(n, nv))
    if controller == "pd":
        return np.c_[q, v, rng.normal(scale=0.1, size=(n, 2))]
    L = len(model.module.P_NAMES)
    zd = q[:, list(model.module.LAW_Q)] + rng.normal(scale=0.2, size=(n, 2))
    return np.c_[q, v, zd, rng.normal(scale=0.01, size=(n, L))]


def _args(rng, name, model, width=0.0, n=N):
    """Arguments (batch form) of a generated loop function: per-robot plant parameters and
    disturbance, shared gains and controller parameters (as the engine calls them)."""
    mod = model.module
    ctrl = {"plant": "pd", "smc_implicit": "smc", "smc_advance": "smc"}.get(name, name[4:])
    Y = _states(rng, model, ctrl, n)
    if name == "plant":
        Y = Y[:, : model.n_q + model.n_v]
    fv = load_path("circle")(Y[:, :2])
    d = rng.normal(size=(n, model.n_u))
    pc = model.parameter_vector({})
    pp = np.stack([model.parameter_vector({"m": m}) for m in rng.uniform(1.6, 2.6, n)])
    if name == "plant":
        return (Y, rng.normal(size=(n, model.n_u)), d, pp)
    cfg = _cfg(boundary_layer=width)
    g = np.array(gain_vector(cfg, model.gains(ctrl)))
    if name == "rhs_kinematic":
        return (Y, fv, g, pc, pp)
    if name == "rhs_pd":
        return (Y, fv, d, g, pc, pp, np.asarray(mod.P(pc)) - np.asarray(mod.P(pp)))
    if name == "rhs_smc":
        return (Y, fv, d, g, pc, pp)
    h = np.array([1e-3])
    if name == "smc_implicit":
        return (Y, fv, d, g, pc, pp, h)
    sz = np.c_[rng.normal(size=(n, 2)), rng.uniform(-1, 1, (n, 2))]
    return (Y, fv, d, g, pc, pp, h, sz)


FUNCTIONS = [
    ("plant", 0.0),
    ("rhs_kinematic", 0.0),
    ("rhs_pd", 0.0),
    ("rhs_smc", 0.0),
    ("rhs_smc", 0.1),
    ("smc_implicit", 0.0),
    ("smc_advance", 0.0),
    ("smc_advance", 0.1),
]


@pytest.mark.parametrize("model_name", ["ball", "paper"])
@pytest.mark.parametrize(("name", "width"), FUNCTIONS)
def test_generated_batch_form_equals_scalar_form_row_by_row(model_name, name, width):
    """Each generated law has a batch form (sweep, records) and a scalar form ``<name>_1``
    (the adaptive integrator of bhq sim): they agree row by row (rtol 1e-10, atol 1e-12,
    the tolerances of the old cli.smc/cli.batch comparison)."""
    model = load_model(model_name)
    mod = model.module
    rng = np.random.default_rng(3)
    args = _args(rng, name, model, width)
    batch = getattr(mod, name)(*args)
    one = getattr(mod, f"{name}_1")
    n = args[0].shape[0]
    assert batch.shape[0] == n
    for i in range(n):
        row = [a[i] if a.ndim == 2 and a.shape[0] == n else a for a in args]
        ref = np.asarray(one(*[r.tolist() for r in row]), dtype=float)
        np.testing.assert_allclose(batch[i], ref, rtol=1e-10, atol=1e-12, equal_nan=True)


def test_loop_binds_the_same_function_for_one_state_and_a_batch():
    """Loop.scalar (bhq sim's right-hand side) and Loop.batch (records, sweeps) bind the same
    generated loop with the same gains, parameters and disturbance."""
    for ctrl, model in (("kinematic", "ball"), ("pd", "paper"), ("smc", "paper"), ("pd", "ball")):
        b = build(_cfg(controller=ctrl, model=model, plant={"m": 2.4}, disturbance="sin:5:1"))
        lp = b.loop
        rng = np.random.default_rng(11)
        Y = _states(rng, b.model, ctrl, 10)
        t = 0.7
        out = lp.batch(t, Y)
        f = lp.scalar()
        for i in range(Y.shape[0]):
            np.testing.assert_allclose(out[i], f(t, Y[i].tolist()), rtol=1e-10, atol=1e-12)


def test_pd_filter_state_decays_at_ktau():
    """eps' = -K_tau eps (Eq. 29 in the eps = tau - tau_c form), for any state."""
    b = build(_cfg(controller="pd", model="paper", Ktau=(10.0, 20.0)))
    Y = _states(np.random.default_rng(1), b.model, "pd", 20)
    dy = b.loop.evaluate(0.0, Y)["dy"]
    np.testing.assert_allclose(dy[:, 7:9], -np.array([10.0, 20.0]) * Y[:, 7:9], rtol=1e-14)


def _near_lock_states(rng, n):
    """States of the ball model with the shaft (nearly) vertical, cos(beta) -> 0."""
    beta = np.array([math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-9, -math.pi / 2 + 1e-7,
                     math.pi / 2 + 1e-6, 1.5, -1.55, 0.3])  # fmt: skip
    beta = np.resize(beta, n)
    q = np.c_[rng.uniform(2, 4, (n, 2)), beta, rng.uniform(-2, 2, (n, 2))]
    return np.c_[q, rng.normal(size=(n, 2)), np.zeros((n, 2))]


def test_pd_with_an_exact_model_cancels_exactly_even_at_the_gimbal_lock():
    """With an exact model, no disturbance and eps = 0, r = phi (Pc - Pp) + B(eps - d) is
    zero to the last bit, so a = Mbar^-1 r = 0 exactly and v' = u, even where Mbar is
    singular (model ball, cos(beta) = 0); with plant m = 2.4 a != 0 (and grows like
    1/cos(beta) at the lock): the rule by which the run time tells a harmless crossing
    from the gimbal lock."""
    rng = np.random.default_rng(2)
    Y = _near_lock_states(rng, 16)
    exact = build(_cfg(controller="pd", model="ball")).loop
    sl = exact.slices
    out = exact.batch(0.0, Y)
    assert np.all(out[:, sl["a"]] == 0.0)
    assert np.all(np.isfinite(out[:, sl["dy"]]))
    f = exact.scalar()
    for i in range(Y.shape[0]):
        a1 = f(0.0, Y[i].tolist())[sl["a"]]
        assert all(x == 0.0 for x in a1)
    wrong = build(_cfg(controller="pd", model="ball", plant={"m": 2.4})).loop
    a = wrong.batch(0.0, Y)[:, sl["a"]]
    assert np.all(np.max(np.abs(a), axis=1) > 0)
    lock = np.abs(np.cos(Y[:, 2])) < 1e-8
    assert np.all(np.max(np.abs(a[lock]), axis=1) > 1e4)  # beyond accel_max at the lock


def test_pd_rhs_is_the_plant_under_the_applied_torque_with_disturbance():
    """v' = u + a of rhs_pd (the regressor form of the uncancelled force) equals the plant's
    v' = Mbar_p^-1 (Bbar_p (tau - d) - Vbar_p v - Gbar_p) under rhs_pd's own torque, with a
    model error and the disturbance d = a sin t given per robot (Robots) or by the loop."""
    a_amp = 3.0
    for dist, amp in (("none", a_amp), (f"sin:{a_amp:g}:1", 0.0)):
        b = build(_cfg(controller="pd", model="paper", plant={"m": 2.4}, disturbance=dist))
        lp, mod = b.loop, b.model.module
        Y = _states(np.random.default_rng(4), b.model, "pd", 12)
        rob = Robots(np.tile(b.pp, (12, 1)), Y, np.full(12, amp))
        t = 0.7
        d = rob.disturbance(lp)(t, np.arange(12))
        np.testing.assert_allclose(d, a_amp * math.sin(t), rtol=1e-15)
        out = lp.evaluate(t, Y, pp=rob.pp, d=d)
        ref = mod.plant(Y[:, :7], out["tau"], d, rob.pp)
        np.testing.assert_allclose(out["dy"][:, :7], ref[:, :7], rtol=1e-11, atol=1e-13)


# -- the SMC's set-valued step ----------------------------------------------------------------
def _smc(width, model="paper", **kw):
    b = build(_cfg(controller="smc", model=model, boundary_layer=width, plant={"m": 2.4},
                   disturbance="sin:5:1", **kw))  # fmt: skip
    return b


@pytest.mark.parametrize("width", [0.1, 0.0])
def test_one_set_valued_step_is_an_euler_step_of_rhs_smc_to_second_order(width):
    """One step of the scheme (smc_implicit + solve_switch + smc_advance, via SMCStep) of a
    small h agrees with an explicit Euler step of the generated rhs_smc to O(h^2): the two
    discretise the same law.  With the boundary layer from any state; with the exact sgn
    from states whose s stays away from 0 over the step (sgn(s+) = sgn(s)).  (The fast
    rates of the loop reach (K + d3) / Mbar ~ 5e4 1/s, so "small" is h <= 1e-7 s.)"""
    b = _smc(width)
    lp = b.loop
    rng = np.random.default_rng(7)
    n = 16
    Y = _states(rng, b.model, "smc", n)
    if width == 0.0:
        s = lp.evaluate(0.0, Y)["s"]  # s = (v - vc) + r e; vc does not depend on v
        Y[:, 5:7] += np.where(np.abs(s) < 0.5, np.sign(s) * 0.5, 0.0)
        assert np.all(np.abs(lp.evaluate(0.0, Y)["s"]) >= 0.5)
    pp = np.tile(b.pp, (n, 1))
    step = SMCStep(lp, Robots(pp, Y, np.zeros(n)), Bounds())
    rows = np.arange(n)
    t = 0.3
    ev = lp.evaluate(t, Y, pp=pp)
    errs, dtaus, moves = [], [], []
    for h in (1e-7, 5e-8, 2.5e-8):
        out = step(t, Y, pp, rows, h)
        assert not out["bad"].any() and not out["lock"].any()
        errs.append(np.max(np.abs(out["Yn"] - (Y + h * ev["dy"])), axis=1))
        moves.append(np.max(np.abs(out["Yn"] - Y), axis=1))
        dtaus.append(np.max(np.abs(out["tau"] - ev["tau"]), axis=1))
    errs, dtaus, moves = np.array(errs), np.array(dtaus), np.array(moves)
    # second order: halving h divides the difference by 4 (the torque's by 2: tau+ uses s+)
    r1, r2 = errs[0] / errs[1], errs[1] / errs[2]
    assert np.all((r1 > 3.5) & (r1 < 4.5) & (r2 > 3.5) & (r2 < 4.5)), (r1, r2)
    assert np.all(errs < 0.05 * moves)
    t1 = dtaus[0] / dtaus[1]
    assert np.all((t1 > 1.8) & (t1 < 2.2)), t1


def test_set_valued_scheme_slides_without_chattering():
    """Exact sgn, circle, 5 sin t, plant m = 2.4: after the reaching phase every step ends
    on the surface (s+ = 0 exactly, zeta+ the equivalent control), and the applied torque
    changes smoothly from step to step (a chattering sgn would jump by about 2 eta = 20 N m)."""
    b = _smc(0.0)
    lp = b.loop
    res = integrate_smc(lp, Robots(b.pp[None], b.y0[None], np.zeros(1)), 2.0, 1e-2, 2e-5,
                        record=True)  # fmt: skip
    assert res.status_names() == ["ok"]
    t, Yr, tau = res.record["t"], res.record["Y"], res.record["tau"]
    late = t[1:] >= 0.5
    assert np.max(np.abs(np.diff(tau[late], axis=0))) < 0.2
    step = SMCStep(lp, Robots(b.pp[None], Yr[-1:], np.zeros(1)), Bounds())
    out = step(float(t[-1]), Yr[-1:], b.pp[None], np.arange(1), 1e-2)
    assert out["inside"].all()


def test_solve_switch_solves_the_inclusion():
    """G s + eta z = c with z in Sgn(s) (width 0), or z = sat(s/width): row-wise, for
    random well-posed G (not symmetric: Bbar_c Bbar_p^-1 Mbar may not be), on the surface,
    partly saturated and fully saturated rows."""
    rng = np.random.default_rng(5)
    n = 400
    L = rng.normal(size=(n, 2, 2))
    G = np.einsum("nij,nkj->nik", L, L) + 0.1 * np.eye(2)
    G[:, 0, 1] *= 0.7
    eta = rng.uniform(0.5, 5, n)
    c = rng.normal(size=(n, 2)) * rng.choice([0.3, 3.0, 30.0], size=(n, 1))
    g = (G[:, 0, 0], G[:, 0, 1], G[:, 1, 0], G[:, 1, 1])
    scale = np.max(np.abs(c))
    s0, s1, z0, z1, inside = solve_switch(*g, eta, c[:, 0], c[:, 1], 0.0)
    res0 = g[0] * s0 + g[1] * s1 + eta * z0 - c[:, 0]
    res1 = g[2] * s0 + g[3] * s1 + eta * z1 - c[:, 1]
    assert np.max(np.abs(np.r_[res0, res1])) < 1e-10 * scale
    for s, z in ((s0, z0), (s1, z1)):
        assert np.all(np.abs(z) <= 1 + 1e-12)
        nz = s != 0
        np.testing.assert_array_equal(z[nz], np.sign(s[nz]))
    np.testing.assert_array_equal(inside, (s0 == 0) & (s1 == 0))
    assert inside.any() and (~inside).any() and ((s0 == 0) != (s1 == 0)).any()
    # the few cases of the old single-state solver's test, G = [[3, .5], [.5, 2]], eta = 1
    G1 = np.array([3.0, 0.5, 0.5, 2.0])
    cs = np.array([(0.3, -0.2), (5.0, 0.1), (-4.0, 6.0), (0.2, -9.0), (7.0, 7.0)])
    k = len(cs)
    out = solve_switch(*(np.full(k, x) for x in G1), np.ones(k), cs[:, 0], cs[:, 1], 0.0)
    a0, a1, w0, w1, _ = out
    np.testing.assert_allclose(3 * a0 + 0.5 * a1 + w0, cs[:, 0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(0.5 * a0 + 2 * a1 + w1, cs[:, 1], rtol=1e-12, atol=1e-14)
    assert a0[0] == 0.0 and a1[0] == 0.0  # |c| small: sliding
    for width in (0.01, 1.0):
        s0, s1, z0, z1, _ = solve_switch(*g, eta, c[:, 0], c[:, 1], width)
        np.testing.assert_allclose(z0, np.clip(s0 / width, -1, 1), atol=1e-12)
        np.testing.assert_allclose(z1, np.clip(s1 / width, -1, 1), atol=1e-12)
        res0 = g[0] * s0 + g[1] * s1 + eta * z0 - c[:, 0]
        res1 = g[2] * s0 + g[3] * s1 + eta * z1 - c[:, 1]
        assert np.max(np.abs(np.r_[res0, res1])) < 1e-10 * scale


# -- statuses ---------------------------------------------------------------------------------
def test_classify_divergence_against_gimbal_lock():
    """An excessive uncancelled acceleration is the gimbal lock only near cos(beta) = 0
    (|cos beta| < NEAR_SINGULAR); away from it the robot diverged (reason 4).  A crossing
    of the singular set with a != 0 is the lock; a non-finite state always diverged."""
    F, T = False, True
    cases = [
        # nonfinite, vbad, taubad, accel, cross, margin -> status, reason
        ((F, F, F, F, F, 1.0), OK, 0),
        ((F, F, F, T, F, 0.9), DIVERGED, 4),
        ((F, F, F, T, F, NEAR_SINGULAR), DIVERGED, 4),
        ((F, F, F, T, F, 0.5 * NEAR_SINGULAR), GIMBAL_LOCK, 5),
        ((F, F, F, T, F, -1e-3), GIMBAL_LOCK, 5),
        ((F, F, F, F, T, 1e-3), GIMBAL_LOCK, 5),
        ((F, T, F, F, F, 1.0), DIVERGED, 2),
        ((F, F, T, F, F, 1.0), DIVERGED, 3),
        ((T, F, F, T, F, 1e-3), DIVERGED, 1),
        ((T, T, T, F, T, 0.9), DIVERGED, 1),
    ]
    cols = [np.array([c[0][k] for c in cases]) for k in range(6)]
    status, reason = classify(*cols)
    np.testing.assert_array_equal(status, [c[1] for c in cases])
    np.testing.assert_array_equal(reason, [c[2] for c in cases])
    assert STATUS_NAMES[GIMBAL_LOCK] == "gimbal_lock" and "away from" in REASONS[4]


def _ball_robots(controller, amp, n=1, **kw):
    b = build(_cfg(controller=controller, model="ball", **kw))
    return b.loop, Robots(np.tile(b.pp, (n, 1)), np.tile(b.y0, (n, 1)), np.full(n, amp))


@pytest.mark.parametrize("controller", ["pd", "smc"])
def test_batch_excessive_acceleration_away_from_the_lock_is_divergence(controller):
    """Ball model, 5 sin t: with accel_max = 1 rad/s^2 the uncancelled acceleration is
    over the bound at once, with the shaft far from vertical: "diverged" (reason 4), in
    RK4 and in the set-valued scheme; with the default bound the same robot runs into the
    gimbal lock (reason 5)."""
    lp, rob = _ball_robots(controller, 5.0)
    dt, dtr = (0.01, None) if controller == "pd" else (0.01, 1e-4)
    res = integrate(lp, rob, 1.0, dt, Bounds(accel_max=1.0), dt_reach=dtr)
    assert res.status_names() == ["diverged"] and res.reason[0] == 4
    assert res.t_stop[0] < 0.1 and abs(math.cos(res.y[0, 2])) > 0.9
    res = integrate(lp, rob, 2.0, dt, dt_reach=dtr)
    assert res.status_names() == ["gimbal_lock"] and res.reason[0] == 5
    assert abs(math.cos(res.y[0, 2])) < NEAR_SINGULAR


def test_rk4_batch_of_an_exact_pd_crosses_the_lock():
    """The exactly cancelling PD law on the ball passes cos(beta) = 0 in the batch too."""
    lp, rob = _ball_robots("pd", 0.0)
    res = integrate_rk4(lp, rob, 3.0, 0.01, record=True)
    assert res.status_names() == ["ok"]
    beta = res.record["Y"][:, 0, 2]
    assert np.min(beta) < -math.pi / 2
