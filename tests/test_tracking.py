"""The three tracking problems (docs/tracking.md): paths made of pieces, trajectory tracking,
point stabilisation to a full configuration; their symbolic parts, outputs and bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import sympy as sp

from bhq.codegen.controllability import brackets
from bhq.codegen.kinematics import Q
from bhq.codegen.laws import R as R_SYM
from bhq.codegen.laws import rolling_S
from bhq.engine.config import SimConfig, load_toml, merge
from bhq.engine.integrate.rk4 import integrate_rk4
from bhq.engine.integrate.robots import Robots
from bhq.engine.run.simulate import build, run_sim
from bhq.engine.tasks.paths import load_path, load_waypoints
from bhq.engine.tasks.planner import parse_goal, plan_goal, rotation, rotation_angle, zyx
from bhq.errors import BhqError

from .conftest import run_bhq

#: trajectory.csv's first columns for a run of the two-input models: time, state, torques, e_p
FIRST_COLUMNS = ["t", "x", "y", "beta", "phi", "psi", "dbeta", "dphi", "tau1", "tau2", "e_p"]


def _run(**kw):
    return run_sim(merge(SimConfig(), kw))


def _dist_circle(q):
    return np.abs(np.hypot(q[:, 0], q[:, 1]) - 4.0)


# -- 1. paths made of pieces ------------------------------------------------------------------
@pytest.fixture(scope="module")
def circle_line():
    """Fig. 8 for real: PD, model ball, the paper's gains, 450 s (the switch is at ≈ 376 s)."""
    return _run(path="circle-line", controller="pd", t_end=450)


def test_circle_line_follows_the_circle_switches_at_x_1_then_reaches_and_follows_the_line(
    circle_line,
):
    res = circle_line
    assert res.status == "ok", res.message  # no stall (one f with the jump stalls: test_sim.py)
    mt = res.metrics
    assert len(mt["switch_times"]) == 1 and mt["segment_final"] == 1
    ts = mt["switch_times"][0]
    assert 300 < ts < 450
    xs, ys = mt["switch_points"][0]
    assert abs(xs - 1.0) < 1e-3 and abs(ys - math.sqrt(15)) < 0.02  # on the circle, at x = 1
    before = (res.t > 30) & (res.t < ts)
    assert np.max(_dist_circle(res.q[before])) < 1e-4  # followed the circle
    assert np.all(res.q[before, 0] >= 1.0 - 1e-9)  # the condition x < 1 held first at ts
    after = res.t > ts + 30
    assert np.max(np.abs(res.q[after, 1] - 5.0)) < 1e-4  # reached y = 5 and follows it
    assert np.all(res.extra["segment"][res.t < ts] == 0)
    assert np.all(res.extra["segment"][res.t > ts] == 1)  # never back
    seg = mt["segments"]
    assert [s["converged"] for s in seg] == [True, True]
    assert seg[1]["t_enter"] == ts and seg[0]["t_leave"] == ts
    assert ts < seg[1]["t_converged"] < ts + 10
    assert seg[1]["e_p_enter"] == pytest.approx(5 - math.sqrt(15), abs=0.02)  # |e_p| on entry


def test_switch_is_located_on_the_dense_output_and_batch_robots_switch_one_by_one():
    """The adaptive run stops at the crossing x = 2.55 and restarts; the RK4 batch switches each
    robot at the end of the step in which its condition first holds (within one step)."""
    spec = "circle until x < 2.55; y - 3.6"
    res = _run(path=spec, controller="kinematic", t_end=40)
    assert res.status == "ok", res.message
    (ts,) = res.metrics["switch_times"]
    assert abs(res.metrics["switch_points"][0][0] - 2.55) < 1e-4
    b = build(merge(SimConfig(), {"path": spec, "controller": "kinematic"}))
    y0 = np.stack([b.y0, b.y0 + np.array([0.0, 0.05, 0.0, 0.0, 0.0])])
    dt = 0.01
    out = integrate_rk4(b.loop, Robots(np.tile(b.pp, (2, 1)), y0, np.zeros(2)), 40.0, dt)
    evs = {ev.row: ev.t for ev in out.state.events}
    assert set(evs) == {0, 1} and list(out.state.modes) == [1, 1]
    assert ts <= evs[0] <= ts + dt + 1e-9  # the step's end, never before the crossing
    assert evs[1] != evs[0]  # each robot at its own time
    # The batch switched up to one step late (its lateral transient then runs a little later):
    np.testing.assert_allclose(out.y[0, :2], res.q[-1, :2], atol=1e-3)


def test_segments_switch_in_the_set_valued_smc_scheme_too():
    res = _run(path="circle until x < 2.55; y - 3.6", controller="smc", model="paper", t_end=40)
    assert res.status == "ok", res.message
    (ts,) = res.metrics["switch_times"]
    assert 5 < ts < 40
    assert abs(res.q[-1, 1] - 3.6) < 1e-3


def test_polyline_from_a_csv_file_is_followed_segment_by_segment(tmp_path):
    """Three waypoints, a 45° turn at the second; the start lies on the first segment and the
    robot's forward direction (ψ = 0: −y) points along it."""
    f = tmp_path / "route.csv"
    f.write_text("x,y\n3,4\n3,2\n1.5,0.5\n")
    res = _run(path=str(f), controller="pd", C=0.5, t_end=60)
    assert res.status == "ok", res.message
    mt = res.metrics
    assert mt["segment_final"] == 1 and len(mt["switch_times"]) == 1
    xs, ys = mt["switch_points"][0]
    assert abs(ys - 2.0) < 1e-3  # passed the normal line of waypoint 2 (y = 2)
    ts = mt["switch_times"][0]
    first = (res.t > 1) & (res.t < ts)
    assert np.max(np.abs(res.q[first, 0] - 3.0)) < 1e-3  # on x = 3
    late = res.t > ts + 15
    # on the line through (3, 2) and (1.5, 0.5): x - y - 1 = 0, moving towards waypoint 3
    assert np.max(np.abs(res.q[late, 0] - res.q[late, 1] - 1.0) / math.sqrt(2)) < 1e-3
    assert res.q[-1, 1] < 1.5
    assert [s["converged"] for s in mt["segments"]] == [True, True]


def test_waypoint_file_rules(tmp_path):
    f = tmp_path / "w.csv"
    f.write_text("# route\n0, 0\n\n1, 2\n")
    np.testing.assert_array_equal(load_waypoints(f), [[0, 0], [1, 2]])
    for text, frag in (
        ("1,2\n", "has 1 waypoint"),
        ("x,y\n", "has 0 waypoint"),
        ("0,0\n1,b\n", "line 2: '1,b' is not two numbers"),
        ("0,0\n1,2,3\n", "expected two values"),
        ("0,0\n0,0\n", "coincide"),
        ("0,0\nnan,1\n", "not finite"),
    ):
        f.write_text(text)
        with pytest.raises(BhqError, match=frag):
            load_path(str(f))
    with pytest.raises(BhqError, match="cannot read waypoint file"):
        load_path(str(tmp_path / "missing.csv"))


def test_segment_list_rules():
    p = load_path("circle until x < 1; y - 5")
    assert [s.until for s in p.segments] == ["x < 1", None]
    assert p.formula == load_path("circle-line").formula
    # The static composite (what a figure draws) is the old f4, region by region.
    xy = np.array([[0.5, 2.0], [2.0, 2.0]])
    np.testing.assert_allclose(p(xy)[:, 0], [2.0 - 5.0, 4.0 + 4.0 - 16.0])
    for spec, frag in (
        ("circle; y - 5", "has no switching condition"),
        ("circle until x < 1; y - 5 until y > 1", "no segment follows it"),
        ("circle until ; y - 5", "'until' needs a condition"),
        ("circle until x; y - 5", "must be one comparison"),
        ("circle until z < 1; y - 5", "name 'z' is not allowed"),
        ("circle until x < 1", "no segment follows it"),
        ("circle;", "at least two segments"),
        ("circle until x < 1; ; y", "is empty"),
        ("circle-line until x < 1; y", "itself a path made of pieces"),
    ):
        with pytest.raises(BhqError, match=frag):
            load_path(spec)


def test_toml_list_of_tables_is_the_same_path(tmp_path):
    f = tmp_path / "run.toml"
    f.write_text('[[path]]\nf = "circle"\nuntil = "x < 1"\n[[path]]\nf = "y - 5"\n')
    assert load_toml(f).path == "circle until x < 1; y - 5"
    f.write_text('[[path]]\nf = "circle"\nwhen = "x < 1"\n')
    with pytest.raises(BhqError, match="must be a table with f"):
        load_toml(f)


def test_outputs_of_a_path_made_of_pieces(tmp_path, circle_line):
    from bhq.engine.run.folders import write_run
    from bhq.engine.run.outputs import csv_columns

    res = circle_line
    cols = csv_columns(res)
    assert cols[:11] == FIRST_COLUMNS
    assert cols[-1] == "segment"
    files = write_run(res, tmp_path / "cl", plot=True)
    names = {p.name for p in files}
    assert {"path.png", "error.png", "metrics.json", "trajectory.csv"} <= names
    mt = json.loads((tmp_path / "cl" / "metrics.json").read_text())
    assert mt["switch_times"] == res.metrics["switch_times"]
    assert len(mt["segments"]) == 2


# -- 2. trajectory tracking -------------------------------------------------------------------
@pytest.mark.parametrize("traj", ["circle", "figure-eight"])
@pytest.mark.parametrize("controller", ["kinematic", "pd"])
def test_trajectory_error_decays_exponentially_to_1_mm_and_stays(traj, controller):
    res = _run(trajectory=traj, controller=controller, t_end=60)
    assert res.status == "ok", res.message
    mt = res.metrics
    e = res.e_p
    assert e[0] > 3.0  # from (3, 3), the reference starting at (2, 0) or (0, 0)
    k = 1.0
    assert mt["decay_rate"] == pytest.approx(k, rel=0.05)  # e(t) ~ e(0) exp(-k t)
    assert mt["t_settle_1mm"] is not None and mt["t_settle_1mm"] < 25.0
    assert mt["max_error_after_settle"] <= 1e-3
    assert np.max(e[res.t > 30]) <= 1e-3 and mt["error_floor"] <= 1e-3


def test_trajectory_formula_in_t_is_the_same_as_the_builtin():
    a = _run(trajectory="circle", controller="kinematic", t_end=20)
    b = _run(trajectory="2*cos(t/20), 2*sin(t/20)", controller="kinematic", t_end=20)
    np.testing.assert_allclose(a.q, b.q, atol=1e-9)
    np.testing.assert_allclose(a.extra["xd"], 2 * np.cos(a.t / 20), atol=1e-12)


@pytest.fixture(scope="module")
def disturbed():
    """5 sin t on both inputs and a 20 % mass error (plant m = 2.4 kg), model paper, 60 s,
    from 0.14 m off the circle reference (the Fig. 9-10 conditions for a trajectory)."""
    base = dict(trajectory="circle", model="paper", t_end=60, disturbance="sin:5:1",
                plant={"m": 2.4}, q0=(2.1, 0.1, 0.0, 0.0, 0.0))  # fmt: skip
    return {c: _run(controller=c, **base) for c in ("smc", "pd")}


def test_smc_keeps_the_disturbed_trajectory_error_bounded_as_in_fig_9(disturbed):
    res = disturbed["smc"]
    assert res.status == "ok", res.message
    late = res.t >= 20
    assert np.max(res.e_p[late]) < 1e-4
    assert np.max(np.abs(res.tau[late])) < 10.0


def test_pd_under_the_same_disturbance_fails_as_in_fig_10(disturbed):
    """Companion: the disturbance is not harmless — the PD layer does not survive it."""
    res = disturbed["pd"]
    assert res.status == "diverged", res.message
    assert res.t_stop < 5.0


def test_trajectory_tracking_on_any_model_bhq1_kinematic():
    """bhq1 (no no-spin constraint; its kinematic loop keeps ψ̇ = 0), from 0.14 m off the start
    of the reference (from (3, 3) the law would ask for 4 m/s and, through the gimbal lock
    with the heading fixed, a forward rate beyond v_max: docs/tracking.md §2)."""
    res = _run(trajectory="figure-eight", model="bhq1", t_end=60, q0=(0.1, 0.1, 0, 0, 0, 0, 0))
    assert res.status == "ok", res.message
    # Its heading never turns, so the reference keeps crossing the sideways direction and
    # β keeps passing the lock, where the forward rate fades out: a floor of a few mm
    # (measured 3-9 mm over 120 s) instead of the ball's 0.01 mm.
    late = res.t > 20
    assert np.max(res.e_p[late]) < 1e-2
    assert np.min(np.abs(np.cos(res.q[late, 2]))) < 1e-2  # the lock passes are the cause


def test_tracking_law_is_the_damped_inverse_and_dvc_its_derivative():
    """vc_traj = (JᵀJ + δ²I)⁻¹Jᵀu with J from S (ball), and dvc_traj = d/dt vc_traj along
    q̇ = S v and the reference (central differences along a random motion)."""
    import bhq.generated.ball as mod

    rng = np.random.default_rng(13)
    p = mod.parameters()
    R = p[0]
    g = [0.05, 1.3, 0.02]
    for _ in range(20):
        q = rng.uniform(-2, 2, 5)
        ref = rng.uniform(-1, 1, 6)
        b, ps = q[2], q[4]
        J = R * np.array(
            [[np.cos(ps), np.sin(ps) * np.cos(b)], [np.sin(ps), -np.cos(ps) * np.cos(b)]]
        )
        u = ref[2:4] - g[1] * (q[:2] - ref[:2])
        w = np.linalg.solve(J.T @ J + (g[2] * R) ** 2 * np.eye(2), J.T @ u)
        np.testing.assert_allclose(mod.vc_traj(q, ref, g, p), w, rtol=1e-12, atol=1e-14)
        v = rng.uniform(-1, 1, 2)
        h = 1e-6
        qd = mod.S(q, p) @ v
        rd = np.r_[ref[2:6], 0.0, 0.0]  # the reference moves with its own derivatives

        def at(s, q=q, ref=ref, qd=qd, rd=rd):
            r = ref + s * rd
            r[4:] = ref[4:]  # ẍ_d, ÿ_d enter vc_traj not at all
            return mod.vc_traj(q + s * qd, r, g, p)

        num = (at(h) - at(-h)) / (2 * h)
        np.testing.assert_allclose(mod.dvc_traj(q, v, ref, g, p), num, rtol=1e-6, atol=1e-7)


# -- 3. point stabilisation ---------------------------------------------------------------------
def test_lie_brackets_span_all_five_directions_away_from_cos_beta_zero():
    """det[g1, g2, [g1,g2], [g1,[g1,g2]], [g2,[g1,g2]]] = -R² cos⁴β (exact), for S of the shell."""
    br = brackets(rolling_S(), Q)
    beta = Q[2]
    assert sp.expand(br.determinant + R_SYM**2 * sp.cos(beta) ** 4) == 0
    assert br.matrix.subs({beta: 0.3, Q[4]: 0.7, R_SYM: 0.1}).rank() == 5


def test_brackets_of_a_holonomic_pair_do_not_span():
    """Companion: without the heading's coupling ψ̇ = φ̇ sin β (and cos β in the rolling rows)
    the fields commute and the span collapses: the rank test can fail."""
    x, y, b, ph, ps = Q
    S = sp.Matrix([[R_SYM, 0], [0, R_SYM], [1, 0], [0, 1], [0, 0]])
    br = brackets(S, Q)
    assert br.determinant == 0
    assert br.matrix.rank() == 2


def test_generated_attitude_is_the_zyx_rotation():
    import bhq.generated.paper as mod

    rng = np.random.default_rng(3)
    for q in rng.uniform(-3, 3, (10, 5)):
        A = np.array(mod.attitude_1(q.tolist())).reshape(3, 3)
        np.testing.assert_allclose(A, zyx(q[4], q[2], q[3]), atol=1e-14)


def test_a_straight_roll_turns_the_model_about_e_z_cross_d_by_L_over_R():
    """The planner's geometry against the model's own S: integrate q̇ = S v for a roll along d
    (the kinematic law of trajectory tracking on a line) and compare the attitudes."""
    res = _run(goal="1.2,2.1", controller="kinematic", t_end=60, q0=(0.0, 0.0, 0.4, -0.3, 0.9),
               eps=1e-4, k=5.0)  # fmt: skip
    assert res.status == "ok", res.message
    import bhq.generated.ball as mod

    A0 = np.array(mod.attitude_1(list(res.q[0]))).reshape(3, 3)
    A1 = np.array(mod.attitude_1(list(res.q[-1]))).reshape(3, 3)
    D = np.array([1.2, 2.1])
    L = float(np.hypot(*D))
    pred = rotation([-D[1] / L, D[0] / L, 0.0], L / 0.1) @ A0
    assert rotation_angle(pred @ A1.T) < 1e-5


def test_plans_end_exactly_at_the_goal_configuration():
    rng = np.random.default_rng(7)
    for _ in range(50):
        g = parse_goal(
            ",".join(f"{v:.6g}" for v in (*rng.uniform(-2, 2, 2), *rng.uniform(-180, 180, 3)))
        )
        R0 = zyx(*rng.uniform(-3, 3, 3))
        pl = plan_goal(rng.uniform(-3, 3, 2), R0, g, 0.1, 0.1, 0.0, 5.0)
        assert rotation_angle(g.attitude @ pl.attitude.T) < 1e-9
        np.testing.assert_allclose(pl.pieces[0, 2:4] + pl.pieces[:, 4:6].sum(axis=0), g.position,
                                   atol=1e-12)  # fmt: skip
        assert pl.length <= np.hypot(*(pl.pieces[0, 2:4] - g.position)) + 8 * math.pi * 0.1 + 1e-9


GOAL = "1,-1,45,-30,120"
#: The time a goal takes from the starts below (README): at most this (s).
GOAL_TIME = 150.0


@pytest.mark.parametrize("controller", ["kinematic", "pd"])
def test_goal_from_ten_seeded_random_starts_within_1_cm_and_2_degrees(controller):
    rng = np.random.default_rng(2011)
    worst_p = worst_a = worst_t = 0.0
    for _ in range(10):
        q0 = (*rng.uniform(-3, 3, 2), *rng.uniform(-math.pi, math.pi, 3))
        res = _run(goal=GOAL, controller=controller, q0=q0, t_end=GOAL_TIME + 30)
        assert res.status == "ok", res.message
        mt = res.metrics
        worst_p = max(worst_p, mt["final_position_error"])
        worst_a = max(worst_a, mt["final_attitude_error_deg"])
        worst_t = max(worst_t, mt["t_reached"])
    assert worst_p <= 0.01 and worst_a <= 2.0
    assert worst_t <= GOAL_TIME


def test_planning_again_is_the_feedback_that_removes_a_model_error():
    """The plant's radius 1 % larger than the controller's: the first plan ends far off the
    attitude (each roll turns the ball by L/R_plant, not L/R); measured there, planned again
    from where the robot is, the error shrinks plan by plan into the tolerance."""
    res = _run(goal=GOAL, controller="pd", plant={"R": 0.101}, t_end=260)
    assert res.status == "ok", res.message
    errs = [c["attitude_error_deg"] for c in res.metrics["checks"]]
    assert errs[0] > 10.0  # without planning again the goal would be missed
    assert len(res.metrics["plans"]) >= 2 and all(
        b < a for a, b in zip(errs[:-1], errs[1:], strict=True)
    )
    assert res.metrics["final_attitude_error_deg"] <= 2.0
    assert res.metrics["final_position_error"] <= 0.01
    assert {ev.what for ev in res.state.events} == {"plan again"}


def test_goal_not_reached_in_time_is_not_converged_and_says_how_long_the_plan_is():
    res = _run(goal=GOAL, controller="kinematic", t_end=20)
    assert res.status == "not_converged"
    assert "the plan needs t_end >=" in res.message


def test_position_goal_works_on_bhq1_and_an_attitude_goal_is_refused():
    res = _run(goal="2,2.5", model="bhq1", t_end=40)
    assert res.status == "ok", res.message
    assert res.metrics["final_position_error"] < 1e-3
    with pytest.raises(BhqError, match="no-spin constraint"):
        _run(goal="2,2.5,0,0,0", model="bhq1", t_end=40)


# -- 4. bad input and the command line ---------------------------------------------------------
def _one_line_exit_2(r):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--path", "circle; y - 5"], "has no switching condition"),
        (["--path", "{one_row}"], "has 1 waypoint(s)"),
        (["--path", "{words}"], "is not two numbers"),
        (["--trajectory", "2*cos(t), x"], "name 'x' is not allowed"),
        (["--goal", "1,nan"], "must be finite"),
        (["--goal", "1,inf,0,0,0"], "must be finite"),
        (["--goal", "1,2,3"], "has 3 values"),
        (["--trajectory", "circle", "--goal", "1,1"], "not both"),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path, args, fragment):
    (tmp_path / "one.csv").write_text("1,2\n")
    (tmp_path / "words.csv").write_text("0,0\nnorth,east\n")
    args = [a.format(one_row=tmp_path / "one.csv", words=tmp_path / "words.csv") for a in args]
    before = set(tmp_path.iterdir())
    line = _one_line_exit_2(run_bhq("sim", *args, "--out", str(tmp_path / "o"), cwd=tmp_path))
    assert fragment in line
    assert set(tmp_path.iterdir()) == before  # nothing written


def test_sim_command_writes_a_trajectory_run(tmp_path):
    r = run_bhq("sim", "--trajectory", "circle", "--t-end", "30", "--out", "tr", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    cols = (tmp_path / "tr" / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert cols[:11] == FIRST_COLUMNS
    assert cols[-2:] == ["xd", "yd"]
    mt = json.loads((tmp_path / "tr" / "metrics.json").read_text())
    assert mt["task"] == "trajectory" and mt["decay_rate"] == pytest.approx(1.0, rel=0.05)
    assert (tmp_path / "tr" / "path.png").stat().st_size > 10_000


# -- 5. sweeps ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kw, vary, column",
    [
        # The plant's radius sets the rolling speed (the direction of travel along the circle
        # depends on the start, so the start is kept): each robot switches at its own time.
        ({"path": "circle until x < 2.55; y - 3.6", "controller": "kinematic", "t_end": 40.0},
         "R=0.098..0.102", "segment_final"),
        ({"trajectory": "circle", "controller": "pd", "t_end": 30.0}, "x0=2.8..3.2", None),
        pytest.param({"goal": GOAL, "controller": "kinematic", "t_end": GOAL_TIME}, "x0=2.8..3.2",
                     "final_attitude_error_deg", marks=pytest.mark.slow),
    ],
    ids=["pieces", "trajectory", "goal"],
)  # fmt: skip
def test_a_sweep_runs_each_task_per_robot(kw, vary, column):
    """The batch engine (RK4 at a fixed step here, no step check) on three different robots:
    each switches / tracks / plans on its own, and succeeds by its task's rule."""
    from dataclasses import replace

    from bhq.engine.sweep.chunks import run_chunk
    from bhq.engine.sweep.specs import build_specs

    cfg = merge(SimConfig(), {**kw, "n": 3, "vary": (vary,), "seed": 4})
    spec = replace(build_specs(cfg, (kw["controller"],))[0], dt=0.01)
    recs = run_chunk(spec, (0, 1, 2))
    name = vary.split("=")[0]
    assert len({r[name] for r in recs}) == 3
    assert all(r["status"] == "ok" and r["success"] for r in recs), recs
    if column == "segment_final":
        assert all(r[column] == 1 for r in recs)
    elif column is not None:
        assert all(r[column] <= 2.0 for r in recs)


@pytest.mark.parametrize("task", [{"trajectory": "circle"}, {"goal": "1,1"}])
def test_a_controller_without_the_tasks_loop_names_one_that_has_it(task):
    """Bad input: bhq1's pendulum controller follows paths only (its generated TASKS); a
    trajectory or a goal with it is one error naming the controller that can."""
    with pytest.raises(BhqError, match=r"follows path only.*--controller kinematic"):
        _run(model="bhq1", controller="pendulum", **task)
