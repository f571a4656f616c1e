"""Batch engine (bhq.engine.integrate.batch, .setvalued) and `bhq sweep` (bhq.engine.sweep): equivalence
with `bhq sim`, determinism, isolation, errors."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from bhq.engine.config import SimConfig, merge
from bhq.engine.integrate.batch import choose_dt, integrate
from bhq.engine.integrate.rk4 import choose_dt_rk4
from bhq.engine.integrate.robots import Robots
from bhq.engine.integrate.setvalued import choose_dt_smc, integrate_smc
from bhq.engine.model.load import load_model
from bhq.engine.run.folders import write_folder
from bhq.engine.run.simulate import build, run_sim
from bhq.engine.sweep.chunks import run_chunk
from bhq.engine.sweep.memory import render_sweep, run_sweep
from bhq.engine.sweep.specs import build_specs, sample
from bhq.engine.sweep.step import plan
from bhq.engine.sweep.summary import wilson
from bhq.engine.sweep.vary import parse_vary
from bhq.errors import BhqError


def _cfg(**kw):
    return merge(SimConfig(), {"path": "circle", **kw})


def _batch(controller, model, *, pm=2.0, amp=0.0, bl=None, n=1):
    """The loop of a `bhq sim` configuration and n robots with its start and plant (plant
    m = pm), disturbed by a sin t per robot (the loop itself undisturbed)."""
    b = build(_cfg(controller=controller, model=model, plant={"m": pm}, boundary_layer=bl))
    amp = np.broadcast_to(np.asarray(amp, dtype=float), (n,)).copy()
    return b.loop, Robots(np.tile(b.pp, (n, 1)), np.tile(b.y0, (n, 1)), amp)


def _one(controller, model, pm=2.0, amp=0.0, t_end=10.0, tol=1e-7):
    lp, rob = _batch(controller, model, pm=pm, amp=amp)
    dt, _ = choose_dt(lp, rob, t_end, tol=tol)
    return integrate(lp, rob, t_end, dt)


@pytest.mark.parametrize(
    "controller,model,pm",
    [("pd", "ball", 2.0), ("pd", "paper", 2.4), ("kinematic", "ball", 2.0)],
)
def test_batch_of_one_agrees_with_bhq_sim(controller, model, pm):
    """A batch of one robot (RK4 at the checked step) against `bhq sim`'s adaptive run
    (DOP853, rtol 1e-8).

    Tolerance: final (q, v) within 1e-6 (m, rad, rad/s), |e_p(t_end)| within 1e-8
    (units of f), RMS e_p within 1e-3 and max |tau| within 1e-4 relative (both runs use
    the trapezoid rule for the RMS, the sim on its 0.02 s output grid, the batch on its
    step grid of up to 0.05 s: an O(h^2) quadrature difference, 8e-4 for e_p = 2 e^-t).
    The ball case crosses the gimbal lock with the exactly cancelling PD law.
    """
    res = _one(controller, model, pm=pm)
    cfg = _cfg(controller=controller, model=model, t_end=10.0, plant={"m": pm}, method="DOP853",
               rtol=1e-8, atol=1e-10)  # fmt: skip
    ref = run_sim(cfg)
    assert ref.status == "ok" and res.status_names() == ["ok"]
    nq = 7 if controller != "kinematic" else 5
    yref = np.r_[ref.q[-1], ref.v[-1]][:nq]
    assert np.max(np.abs(res.y[0, :nq] - yref)) < 1e-6
    mt = ref.metrics
    assert abs(res.final_abs_e_p[0] - mt["final_abs_e_p"]) < 1e-8
    assert res.e_p0[0] == mt["e_p0"]
    assert res.rms_e_p[0] == pytest.approx(mt["rms_e_p"], rel=1e-3)
    if controller != "kinematic":
        assert res.max_abs_tau[0] == pytest.approx(mt["max_abs_tau"], rel=1e-4)
    else:
        assert np.isnan(res.max_abs_tau[0]) and mt["max_abs_tau"] is None


def test_disturbed_divergence_matches_bhq_sim():
    """PD on the paper model with 0.5 sin t: both stop ("diverged") near t = 0.7 s; the
    batch's per-robot amplitude and the sim's --disturbance sin:0.5:1 are one disturbance."""
    res = _one("pd", "paper", amp=0.5, t_end=3.0)
    ref = run_sim(_cfg(controller="pd", model="paper", t_end=3.0, method="DOP853",
                       disturbance="sin:0.5:1"))  # fmt: skip
    assert ref.status == "diverged" and res.status_names() == ["diverged"]
    assert abs(res.t_stop[0] - ref.t_stop) < 0.05


def _specs(n=24, controllers=("pd",), t_end=3.0):
    cfg = merge(
        SimConfig(),
        {"path": "circle", "model": "paper", "n": n,
         "vary": ("m=2:0.2", "I=6.67e-4:1e-4", "psi0=-0.2..0.2"),
         "disturbance_amplitude": "0:1", "amplitude_levels": 3, "t_end": t_end, "seed": 7,
         "tol": 1e-6},
    )  # fmt: skip
    return [plan(s) for s in build_specs(cfg, controllers)]


def _csv(records, specs) -> bytes:
    return render_sweep(records, specs, plot=False)["runs.csv"]


def test_same_seed_same_csv_and_chunking_invariance():
    specs = _specs()
    a = run_sweep(specs, workers=1)
    b = run_sweep(specs, workers=1, chunk_size=5)
    c = run_sweep(specs, workers=2, chunk_size=7)
    ta = _csv(a, specs)
    assert ta == _csv(b, specs)
    assert ta == _csv(c, specs)
    # A re-planned spec from the same seed gives the same step and the same file.
    specs2 = _specs()
    assert [s.dt for s in specs2] == [s.dt for s in specs]
    d = run_sweep(specs2, workers=1)
    assert ta == _csv(d, specs)
    assert len(ta.decode().splitlines()) == 1 + 24


def test_sampling_does_not_depend_on_the_other_robots():
    spec = _specs(n=12)[0]
    full = sample(spec)
    part = sample(spec, [7, 3])
    for k in ("m", "I", "psi0", "amplitude"):
        np.testing.assert_array_equal(part[k], full[k][[7, 3]])
    np.testing.assert_array_equal(full["R"], 0.1)  # not varied: the nominal value
    np.testing.assert_array_equal(full["amplitude"][:6], [0.0, 0.5, 1.0, 0.0, 0.5, 1.0])


@pytest.mark.parametrize("amp1", [500.0, 1e300])
def test_diverging_robot_does_not_poison_others(amp1):
    """Robot 1 gets a huge disturbance and diverges (for 1e300: an inf/NaN state within its
    first step); robots 0 and 2 equal their solo runs bit for bit."""
    lp, rob = _batch("pd", "ball", amp=[0.0, amp1, 0.0], n=3)
    res = integrate(lp, rob, 2.0, 0.01)
    assert res.status_names() == ["ok", "diverged", "ok"]
    assert res.reason[1] != 0
    assert np.all(np.isfinite(res.y))
    solo = integrate(lp, rob.take(np.array([0])), 2.0, 0.01)
    np.testing.assert_array_equal(res.y[0], solo.y[0])
    np.testing.assert_array_equal(res.y[2], solo.y[0])
    assert res.rms_e_p[0] == solo.rms_e_p[0] and res.max_abs_tau[2] == solo.max_abs_tau[0]


def test_run_chunk_is_picklable_and_pure():
    spec = _specs(n=6)[0]
    spec2 = pickle.loads(pickle.dumps(spec))
    assert (
        run_chunk(spec2, (4, 1))
        == [r for r in run_chunk(spec, range(6)) if r["index"] in (4, 1)][::-1]
    )


def test_summary_and_figures(tmp_path):
    specs = _specs(n=12, controllers=("pd", "kinematic"), t_end=2.0)
    recs = run_sweep(specs, workers=1)
    files = render_sweep(recs, specs, plot=True)
    assert set(files) == {
        "runs.csv", "summary.json", "success_vs_amplitude.png", "final_error_hist.png",
        "success_vs_parameters.png",
    }  # fmt: skip
    s = json.loads(files["summary.json"])
    for c in ("pd", "kinematic"):
        d = s["controllers"][c]
        lo, hi = d["success_rate_ci95"]
        assert lo <= d["success_rate"] <= hi
        assert d["dt"] > 0 and d["n"] == 12
        assert sum(d["status_counts"].values()) == 12
    written = write_folder(tmp_path / "sweep", files)
    assert {p.name for p in written} == set(files)
    assert all(p.stat().st_size > 0 for p in written)
    assert not list(tmp_path.glob(".*tmp*"))  # atomic writes leave no temporaries


def test_wilson():
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and 0.25 < hi < 0.35
    lo, hi = wilson(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    assert wilson(10, 10)[1] == 1.0


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"n": 0}, "positive integer"),
        ({"n": -5}, "positive integer"),
        ({"vary": ("m=2:0.5",)}, "rejected"),
        ({"vary": ("I=1e-4..1e-3", "I=1e-4:1e-6")}, "twice"),
        ({"vary": ("I=-1e-4..1e-3",)}, "positive"),
        ({"vary": ("mass=2:0.1",)}, "valid: R, m, I, slope, slope_dir, x0"),
        ({"vary": ("m=2.2..1.8",)}, "lo = 2.2 > hi = 1.8"),
        ({"vary": ("m=2:x",)}, "not a number"),
        ({"disturbance_amplitude": "10:0"}, "lo = 10 > hi = 0"),
        ({"controllers": ("lqr",)}, "valid: kinematic, pd, smc"),
        ({"path": "spiral"}, "unknown path"),
    ],
)
def test_bad_input(kw, match):
    kw = dict(kw)
    controllers = kw.pop("controllers", ())
    cfg = merge(SimConfig(), {"path": "circle", "n": 10, **kw})
    with pytest.raises(BhqError, match=match) as ei:
        build_specs(cfg, controllers)
    assert "\n" not in str(ei.value)


@pytest.mark.parametrize("t_end", [0.01, 1e5])
def test_sweep_is_not_held_to_the_sims_output_grid(t_end):
    """dt_out (the sampling of trajectory.csv) is a setting of `bhq sim` only: a sweep
    has no output grid, so one shorter than dt_out = 0.02 s, or longer than 2e6 dt_out,
    is a valid sweep (`bhq sweep --t-end 0.01` must not fail on --dt-out)."""
    cfg = merge(SimConfig(), {"path": "circle", "model": "paper", "n": 2, "t_end": t_end})
    specs = build_specs(cfg, ("pd",))
    assert specs[0].cfg.t_end == t_end
    if t_end < 1.0:
        recs = run_sweep([plan(s) for s in specs], workers=1)
        assert [r["status"] for r in recs] == ["ok", "ok"]


def test_parse_vary_kinds():
    model = load_model("ball")
    assert parse_vary("m=2:0.2", model).kind == "normal"
    assert parse_vary("I=1e-4..1e-3", model).kind == "uniform"
    assert parse_vary("x0=2.5", model).kind == "fixed"


def test_cli_bad_input_exit_2():
    from tests.conftest import run_bhq

    r = run_bhq("sweep", "--n", "10", "--vary", "k=1:0.1", "--out", "/tmp/bhq-never")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "valid: R, m, I" in lines[0]


# -- the SMC in the batch: set-valued / linear-implicit Euler (engine.setvalued.integrate_smc) --
SMC_CASE = {"path": "circle", "plant": {"m": 2.4}, "disturbance": "sin:5:1"}


def _smc_one(model, bl, t_end, amp=5.0, halve=False):
    """A planned batch of one SMC robot (plant m = 2.4, 5 sin t); also at dt/2 if asked."""
    lp, rob = _batch("smc", model, pm=2.4, amp=amp, bl=bl)
    dt, info = choose_dt(lp, rob, t_end)
    res = integrate(lp, rob, t_end, dt, dt_reach=info["dt_reach"])
    half = None
    if halve:
        half = integrate(lp, rob, t_end, dt / 2, dt_reach=info["dt_reach"] / 2)
    return res, half, info


def _dist(y):
    return abs(float(np.hypot(y[0], y[1])) - 4.0)


@pytest.mark.parametrize("bl", [None, 0.1])
def test_smc_batch_of_one_agrees_with_bhq_sim_and_with_half_the_step(bl):
    """Paper model, circle, 5 sin t, plant m = 2.4, 10 s: batch against `bhq sim`.

    `bhq sim` integrates the exact sgn with the set-valued Euler (h = 1e-2 sliding,
    2e-5 reaching) and sat(s/0.1) with Radau (rtol 1e-8).  Stated tolerances (measured
    in brackets, sgn / sat): distance to the circle at t_end within 1e-6 m + 1 %
    (1.3e-7 / 8.5e-6 m, of 1.1e-5 / 1.5e-3 m); final (q, v) within 5e-3 (3.4e-4 /
    1.1e-3); P̂ within 5 % (0.6 % / 2.5 %); max |τ| within 5 % (0.02 % / 3 %: the
    reaching substep of sat is coarser); RMS e_p within 1 % (0.06 % / 0.3 %).
    Halving both steps changes the final (q, v) by < 2e-3, the distance by < 1e-6 m +
    1 % and P̂ by < 4 % (twice the check's tolerances: the scheme is first order).
    """
    res, half, info = _smc_one("paper", bl, 10.0, halve=True)
    ref = run_sim(_cfg(controller="smc", model="paper", t_end=10.0, boundary_layer=bl, **SMC_CASE))
    assert info["converged"]
    assert ref.status == "ok" and res.status_names() == ["ok"] and half.status_names() == ["ok"]
    y, yh = res.y[0], half.y[0]
    yref = np.r_[ref.q[-1], ref.v[-1]]
    d_ref = _dist(yref)
    assert abs(_dist(y) - d_ref) < 1e-6 + 0.01 * d_ref
    assert np.max(np.abs(y[:7] - yref)) < 5e-3
    np.testing.assert_allclose(y[9:], ref.xc[-1, 2:], rtol=0.05)
    mt = ref.metrics
    assert res.max_abs_tau[0] == pytest.approx(mt["max_abs_tau"], rel=0.05)
    assert res.rms_e_p[0] == pytest.approx(mt["rms_e_p"], rel=0.01)
    # step halving
    assert np.max(np.abs(y[:7] - yh[:7])) < 2e-3
    assert abs(_dist(y) - _dist(yh)) < 1e-6 + 0.01 * _dist(yh)
    np.testing.assert_allclose(y[9:], yh[9:], rtol=0.04)


def test_bhq_sim_sgn_is_the_batch_scheme_on_one_robot():
    """`bhq sim` with the exact sgn runs integrate_smc on a batch of one: at the same steps
    (smc_h, smc_h_reach) its final state is the batch's, whether the disturbance is the
    loop's (--disturbance) or the robot's amplitude."""
    t_end, h, hr = 5.0, 1e-2, 2e-5
    ref = run_sim(_cfg(controller="smc", model="paper", t_end=t_end, smc_h=h, smc_h_reach=hr,
                       **SMC_CASE))  # fmt: skip
    assert ref.status == "ok", ref.message
    lp, rob = _batch("smc", "paper", pm=2.4, amp=5.0)
    res = integrate_smc(lp, rob, t_end, h, hr)
    assert res.status_names() == ["ok"]
    np.testing.assert_allclose(res.y[0, :7], np.r_[ref.q[-1], ref.v[-1]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.y[0, 7:], ref.xc[-1], rtol=0, atol=1e-12)
    assert res.max_abs_tau[0] == pytest.approx(ref.metrics["max_abs_tau"], rel=1e-12)


@pytest.mark.parametrize("bl", [None, 0.01])
def test_smc_batch_stops_at_the_gimbal_lock_like_bhq_sim(bl):
    """Ball model: batch and `bhq sim` both stop with gimbal_lock (t ≈ 0.61 s), the batch
    within one macro step before the sim (it freezes the robot at the step's start)."""
    res, _, _ = _smc_one("ball", bl, 2.0)
    ref = run_sim(_cfg(controller="smc", model="ball", t_end=2.0, boundary_layer=bl, **SMC_CASE))
    assert ref.status == "gimbal_lock" and res.status_names() == ["gimbal_lock"]
    assert res.reason[0] == 5
    assert -1e-9 <= ref.t_stop - res.t_stop[0] <= res.dt + 1e-9
    assert np.all(np.isfinite(res.y))


def test_smc_diverging_robot_does_not_poison_others():
    lp, rob = _batch("smc", "paper", pm=2.4, amp=[5.0, 5e4, 0.0], n=3)
    res = integrate(lp, rob, 2.0, 0.02, dt_reach=1e-4)
    assert res.status_names() == ["ok", "diverged", "ok"]
    assert np.all(np.isfinite(res.y))
    for i in (0, 2):
        solo = integrate(lp, rob.take(np.array([i])), 2.0, 0.02, dt_reach=1e-4)
        np.testing.assert_array_equal(res.y[i], solo.y[0])
        assert res.rms_e_p[i] == solo.rms_e_p[0] and res.max_abs_tau[i] == solo.max_abs_tau[0]


def test_smc_sweep_chunking_invariance():
    specs = _specs(n=12, controllers=("smc",), t_end=2.0)
    assert specs[0].dt_reach > 0 and specs[0].dt_info["converged"]
    a = run_sweep(specs, workers=1)
    b = run_sweep(specs, workers=1, chunk_size=5)
    assert _csv(a, specs) == _csv(b, specs)
    assert all(r["status"] == "ok" for r in a)


def test_rk4_step_check_that_cannot_settle_is_a_one_line_error():
    lp, rob = _batch("pd", "paper")
    with pytest.raises(BhqError, match="too stiff") as ei:
        choose_dt_rk4(lp, rob, 1.0, tol=1e-300, dt_min=1e-12, max_steps=100)
    assert "\n" not in str(ei.value) and "--tol" in str(ei.value)


def test_smc_step_check_that_cannot_settle_is_a_one_line_error():
    lp, rob = _batch("smc", "paper")
    with pytest.raises(BhqError, match="has not settled") as ei:
        choose_dt_smc(lp, rob, 1.0, tol=1e-300, rtol=1e-300, dt_reach_min=1e-4, max_steps=100)
    msg = str(ei.value)
    assert "\n" not in msg and "--smc-tol" in msg and "implicit scheme" in msg
