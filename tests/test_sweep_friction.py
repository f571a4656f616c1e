"""`bhq sweep --vary friction=…` (issue 23): the success rate against the floor's friction μ.

A friction sweep's robots run one by one on the slipping plant of `bhq sim --friction`
(bhq.engine.sweep.friction); these tests check that runs.csv carries the drawn μ and the
slip columns, that the robots that must slip do, that a robot's numbers are its `bhq sim`
run's, that success against μ is binned as every varied quantity's, and the bad input.
"""

from __future__ import annotations

import csv
import json
import math
import zlib
from dataclasses import replace

import numpy as np
import pytest

from bhq.engine.config import SimConfig, merge
from bhq.engine.run.simulate import run_sim
from bhq.engine.sweep.chunks import columns, run_chunk
from bhq.engine.sweep.friction import SLIP_COLUMNS, robot_config, run_robot
from bhq.engine.sweep.specs import build_specs, estimate, loop_of, sample
from bhq.engine.sweep.step import plan
from bhq.errors import BhqError
from tests.conftest import run_bhq

#: The sweep of the tests: a ball under pd on the parabola for 3 s, μ uniform on [LO, HI].
CASE = {"model": "ball", "controller": "pd", "path": "parabola", "t_end": 3.0}
LO, HI, N, SEED = 0.01, 0.5, 8, 3


def _cfg(**kw):
    return merge(SimConfig(), {**CASE, "n": N, "seed": SEED,
                               "vary": (f"friction={LO}..{HI}",), **kw})  # fmt: skip


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """`bhq sweep --vary friction=0.01..0.5 --n 8 --t-end 3` through the CLI (two local
    worker processes): its folder and runs.csv's rows."""
    out = tmp_path_factory.mktemp("fr") / "sweep"
    r = run_bhq("sweep", "--model", "ball", "--controller", "pd", "--path", "parabola",
                "--vary", f"friction={LO}..{HI}", "--n", str(N), "--t-end", "3",
                "--seed", str(SEED), "--workers", "2", "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    return out, _rows(out / "runs.csv"), r.stdout


@pytest.fixture(scope="module")
def rolling_need():
    """The friction the rolling motion needs: max μ_req of the same run on a floor of
    unlimited friction (bhq sim without --friction)."""
    res = run_sim(merge(SimConfig(), CASE))
    return res.metrics["max_mu_req"]


def test_runs_csv_carries_the_drawn_friction_and_the_slip_columns(swept):
    """runs.csv: a friction column holding robot i's i-th draw of μ's own stream
    (default_rng([seed, crc32("friction")]), uniform on [LO, HI]: the documented sampling),
    the four slip columns before success, one row per robot."""
    _out, rows, _ = swept
    rng = np.random.default_rng([SEED, zlib.crc32(b"friction")])
    want = LO + (HI - LO) * rng.random(N)
    assert [int(r["index"]) for r in rows] == list(range(N))
    got = np.array([float(r["friction"]) for r in rows])
    assert np.array_equal(got, want)  # the same draws, to the bit (repr in runs.csv)
    header = list(rows[0])
    assert header[-5:] == [*SLIP_COLUMNS, "success"]
    assert header.index("friction") < header.index("amplitude")


def test_robots_below_the_friction_the_start_needs_slip(swept, rolling_need):
    """A robot whose μ is below the max μ_req of the rolling motion cannot roll through
    it: it slips at least once, for a positive time and distance; while it slips the
    friction it gets is at most μ, so its max μ_req column is at most μ (to round-off)."""
    _out, rows, _ = swept
    below = [r for r in rows if float(r["friction"]) < rolling_need]
    assert below, f"no robot below the rolling motion's need {rolling_need:.3g}"
    for r in below:
        mu = float(r["friction"])
        assert int(r["slip_events"]) >= 1, r
        assert float(r["time_slipping"]) > 0 and float(r["distance_slipped"]) > 0, r
        assert float(r["max_mu_req"]) <= mu * (1 + 1e-9), r
        assert r["status"] in ("ok", "diverged", "lift_off", "gimbal_lock"), r


def test_success_against_friction_is_binned_like_every_varied_quantity(swept):
    """summary.json's by_vary has friction: its bins (equal width on [LO, HI]) count the
    robots and the successes runs.csv has in them, and success_vs_parameters.png is drawn;
    the stdout line names the one-robot-at-a-time integration."""
    out, rows, stdout = swept
    s = json.loads((out / "summary.json").read_text())
    d = s["controllers"]["pd"]
    tab = d["by_vary"]["friction"]
    edges = np.asarray(tab["edges"])
    assert edges[0] == LO and edges[-1] == HI
    mu = np.array([float(r["friction"]) for r in rows])
    ok = np.array([r["success"] == "true" for r in rows])
    b = np.searchsorted(edges[1:-1], mu, side="right")
    m = len(edges) - 1
    assert tab["n"] == np.bincount(b, minlength=m).tolist()
    assert tab["success"] == np.bincount(b[ok], minlength=m).tolist()
    assert sum(d["status_counts"].values()) == N and d["backend"] == "numpy"
    assert (out / "success_vs_parameters.png").stat().st_size > 10_000
    assert "one robot at a time on a slipping floor" in stdout


@pytest.mark.parametrize("pick", ["lowest", "ran_to_the_end"])
def test_a_robot_of_the_sweep_is_its_bhq_sim_run(swept, tmp_path, pick):
    """A robot's runs.csv numbers are `bhq sim --friction MU` of the same robot (its μ as
    runs.csv holds it), and the sweep's run of it ends in the final state of the sim's
    trajectory.csv (12 significant digits there: 1e-9 relative).  `bhq sim`'s
    not_converged is the sweep's ok that failed the sweep's own success rule."""
    _out, rows, _ = swept
    if pick == "lowest":
        r = min(rows, key=lambda r: float(r["friction"]))
    else:
        r = next((r for r in rows if r["status"] == "ok"), None)
        assert r is not None, "no robot ran to t_end"
    mu = r["friction"]
    sim = tmp_path / "sim"
    p = run_bhq("sim", "--model", "ball", "--controller", "pd", "--path", "parabola",
                "--friction", mu, "--t-end", "3", "--out", str(sim))  # fmt: skip
    assert p.returncode in (0, 1), p.stderr  # 1: the run did not converge or diverged
    mt = json.loads((sim / "metrics.json").read_text())
    for k in ("final_abs_e_p", "rms_e_p", "max_abs_tau", "t_stop", *SLIP_COLUMNS):
        assert float(r[k]) == pytest.approx(mt[k], rel=1e-9, abs=1e-12), k
    assert r["status"] == ("ok" if mt["status"] == "not_converged" else mt["status"])
    # the sweep's own run of the robot: its final state
    spec = build_specs(_cfg(), ("pd",))[0]
    i = int(r["index"])
    values = {k: v[0] for k, v in sample(spec, [i]).items()}
    model = loop_of(spec).model
    res = run_robot(robot_config(spec.cfg, "pd", model, values), model)
    last = _rows(sim / "trajectory.csv")[-1]
    names = [*model.q_names, *model.v_names]
    want = np.array([float(last[n]) for n in names])
    got = np.r_[res.q[-1], res.v[-1]]
    assert float(last["t"]) == pytest.approx(res.t[-1], rel=1e-9)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_a_chunk_of_a_friction_sweep_does_not_depend_on_the_others():
    """run_chunk of robot 3 alone gives the record robot 3 gets in a chunk with robot 2
    (each robot its own run), and its keys are runs.csv's header."""
    spec = plan(build_specs(_cfg(t_end=0.5), ("pd",))[0])
    alone = run_chunk(spec, [3])[0]
    pair = run_chunk(spec, [2, 3])
    assert pair[1] == alone
    assert list(alone) == columns(spec)


def test_a_fixed_friction_is_a_column_of_one_value():
    """The setting friction (library; `bhq sweep --friction` once the setting is the
    sweep's too) gives every robot that μ, the varied plant mass still drawn."""
    cfg = merge(SimConfig(), {**CASE, "t_end": 0.3, "n": 2, "friction": 0.05,
                              "vary": ("m=1.9..2.1",)})  # fmt: skip
    spec = plan(build_specs(cfg, ("pd",))[0])
    recs = run_chunk(spec, [0, 1])
    assert [r["friction"] for r in recs] == [0.05, 0.05]
    assert recs[0]["m"] != recs[1]["m"]
    assert all(r["slip_events"] >= 1 for r in recs)  # 0.05 is below what the start needs


def test_a_task_column_is_in_the_header_too():
    """runs.csv's header is the records' keys also for a path of pieces (segment_final):
    the streamed runs.csv writes columns() as its header."""
    cfg = merge(SimConfig(), {"path": "circle until x < 2.55; y - 3.6", "controller": "kinematic",
                              "t_end": 0.5, "n": 1})  # fmt: skip
    spec = replace(build_specs(cfg, ("kinematic",))[0], dt=0.01)
    assert list(run_chunk(spec, [0])[0]) == columns(spec)
    assert "segment_final" in columns(spec)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"vary": ("friction=-1..1",)}, "friction must stay positive"),
        ({"vary": ("friction=0.1:0.02",)}, "rejected"),
        ({"vary": ("friction=0",)}, "must be positive"),
        ({"friction_kinetic": 0.2}, "exceeds the lowest static friction of the sweep, 0.01"),
        ({"controller": "kinematic"}, "needs forces"),
        ({"controller": "smc"}, "boundary-layer"),
        ({"disturbance": "sin:5:1", "disturbance_amplitude": "1"}, "one disturbance"),
    ],
)
def test_bad_friction_input_is_one_line(kw, match):
    kw = dict(kw)
    c = kw.pop("controller", "pd")
    with pytest.raises(BhqError, match=match) as ei:
        build_specs(_cfg(**kw, controller=c), (c,))
    assert "\n" not in str(ei.value)


def test_cli_bad_friction_range_exit_2(tmp_path):
    """`bhq sweep --vary friction=-1..1`: one line on stderr, exit 2, nothing written."""
    out = tmp_path / "never"
    r = run_bhq("sweep", "--model", "ball", "--controller", "pd", "--path", "parabola",
                "--vary", "friction=-1..1", "--n", "8", "--t-end", "3", "--out", str(out))  # fmt: skip
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "friction must stay positive" in lines[0], r.stderr
    assert not out.exists()


def test_the_budget_counts_a_friction_robot_as_a_run_of_its_own():
    """A friction robot's second costs FRICTION_COST batch robot-seconds in --budget."""
    from bhq.engine.sweep.friction import FRICTION_COST

    specs = build_specs(_cfg(), ("pd",))
    cost = estimate(specs, math.inf)["robot_seconds"]
    assert cost == N * CASE["t_end"] * FRICTION_COST
    with pytest.raises(BhqError, match="on a floor of finite friction"):
        estimate(specs, cost / 2)
