"""The paper's Figs. 5-10 read through their data (bhq.engine.paper.figure_data, not pixels):
the paper's panel set, Fig. 8's pieces where they apply, Fig. 10's torque axis set by the
disturbance and not by the failure; and the law's ``speed_limit`` (issue 22)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bhq.engine import paper
from bhq.engine.config import SimConfig, merge
from bhq.engine.model.disturbance import parse_disturbance
from bhq.engine.run.simulate import run_sim

from .test_robustness import _layout_problems


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every scenario of ``bhq paper`` once (no figures drawn): key -> PaperRun."""
    return paper.run_paper(tmp_path_factory.mktemp("paper") / "p", plot=False)


def _fig(runs, fig_no: int) -> dict:
    return paper.figure_data(fig_no, [r for r in runs.values() if r.scenario.fig == fig_no])


@pytest.mark.parametrize("fig_no", [5, 6, 7, 8, 9, 10])
def test_every_figure_has_the_papers_panels(runs, fig_no):
    """Path, errors (distance to the path), velocities, torques in every figure, P̂ where a
    run estimates it (the SMC's, Fig. 9); every run carries the series of each panel."""
    d = _fig(runs, fig_no)
    assert {"path", "route", "distance", "velocity", "speed", "torque"} <= set(d["panels"])
    smc = [r for r in runs.values() if r.scenario.fig == fig_no
           and r.scenario.settings["controller"] == "smc"]  # fmt: skip
    assert ("P_hat" in d["panels"]) == bool(smc)
    n_v = len(runs[next(iter(runs))].res.names["vc"])
    assert len(d["panels"]["velocity"]) == n_v
    for row, r in zip(d["runs"], [r for r in runs.values() if r.scenario.fig == fig_no],
                      strict=True):  # fmt: skip
        assert len(row["distance"]["t"]) and len(row["velocity"]) == n_v
        assert row["tau"]["y"].shape[1] == len(r.res.names["inputs"])
        if r.scenario.settings["controller"] == "smc":
            n_p = sum(n.startswith("P_hat_") for n in r.res.state_names)
            assert row["P_hat"]["y"].shape[1] == n_p > 0
    from bhq.engine.figures.kit import rc
    from bhq.engine.figures.paper import draw_figure

    with rc():
        fig = draw_figure(d)
    # three panels a row, the third row: torques and P̂ or the models' gap
    assert len(fig.axes) == 8
    assert _layout_problems(fig) == []


def test_runs_that_coincide_are_told_apart(runs):
    """Figs. 5-7: the two models' runs coincide; the second has markers and a panel of its
    distance from the first (the same to the last bit: drawn at the floor, said so)."""
    d = _fig(runs, 5)
    a, b = d["runs"]
    assert "twin" in d["panels"] and "twin_gap" in b and "twin_gap" not in a
    ra, rb = runs["fig5-pd-paper"].res, runs["fig5-pd-ball"].res
    n = min(len(ra.t), len(rb.t))
    gap = np.hypot(*(ra.q[:n, :2] - rb.q[:n, :2]).T)
    assert b["twin_identical"] == bool(np.all(gap == 0))
    assert np.max(b["twin_gap"]["y"]) == pytest.approx(max(gap.max(), paper.TWIN_FLOOR))


def test_fig8_second_piece_reaches_where_the_robot_went(runs):
    """Fig. 8: the line y = 5 applies after the switch wherever the robot goes (it went
    right, x > 1): drawn beyond x = 1 to the robot's largest x; the circle only where it
    applies (x ≥ 1); the switch marked at x = 1; the middle panel shows the route after the
    switch, not the whole path again."""
    d = _fig(runs, 8)
    circle, line = d["segments"]
    res = runs["fig8-pd-paper"].res
    t_sw = res.metrics["switch_times"][0]
    x_after = res.q[res.t >= t_sw, 0]
    pts = np.concatenate(line["lines"])
    assert np.allclose(pts[:, 1], 5.0, atol=1e-6)
    assert pts[:, 0].max() >= x_after.max() > 1.0
    h = (d["view"]["window"][1] - d["view"]["window"][0]) / 240  # the grid's cell
    assert np.concatenate(circle["lines"])[:, 0].min() >= 1.0 - h
    (t_mark, (xs, _)) = d["switches"][0]
    assert t_mark == pytest.approx(t_sw) and xs == pytest.approx(1.0, abs=1e-3)
    route = d["route"]
    assert route["window"] != d["view"]["window"] and "after the switch" in route["title"]
    x0, x1, y0, y1 = route["window"]
    after = res.q[res.t >= t_sw, :2]
    assert after[:, 0].min() >= x0 and after[:, 0].max() <= x1
    assert after[:, 1].min() >= y0 and after[:, 1].max() <= y1
    assert np.concatenate(line["route_lines"])[:, 0].max() >= x_after.max()


def test_fig10_torque_axis_shows_the_disturbance(runs):
    """Fig. 10: the torque axis contains ±A of τ_d = A sin t and is not set by the failure
    (|τ| of hundreds of N m at the divergence): at most a few A, the spike clipped and
    named; drawn, the panel's limits are those."""
    d = _fig(runs, 10)
    amp = parse_disturbance(paper.DISTURBANCE).values[0]
    lo, hi = d["panels"]["torque"]["ylim"]
    assert lo <= -amp and hi >= amp and max(-lo, hi) < 2 * amp
    peak = max(float(np.nanmax(np.abs(r.res.tau))) for r in runs.values() if r.scenario.fig == 10)
    assert peak > 10 * hi  # the failure would have set the scale
    assert any(f"{-peak:.3g}" in n or f"{peak:.3g}" in n for n in d["panels"]["torque"]["notes"])
    from bhq.engine.figures.kit import rc
    from bhq.engine.figures.paper import draw_figure

    with rc():
        fig = draw_figure(d)
    tau_ax = next(ax for ax in fig.axes if ax.get_ylabel() == "tau (N m)")
    assert tau_ax.get_ylim() == pytest.approx((lo, hi))


def test_report_opens_with_one_table_and_fig8_peaks(runs):
    """REPORT.md opens with one table (figure, claim, finding, verdict); Fig. 8's rows give
    the peak speed and torque after the switch, with and without ``speed_limit``."""
    rep = paper.render_report(runs, 1.0, 1.0)
    lines = rep.splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.startswith("|"))
    assert all(not ln.startswith("#") for ln in lines[1:first])
    assert lines[first].startswith("| Fig. | the paper's claim | what bhq finds |")
    table = lines[first : first + next(i for i, ln in enumerate(lines[first:]) if not ln)]
    figs = [ln.split("|")[1].strip() for ln in table[2:]]
    assert [f.split(",")[0] for f in figs][:4] == ["5", "6", "7", "8"]
    s = runs["fig8-pd-paper"].summary
    row8 = next(ln for ln in table if ln.startswith("| 8 |"))
    assert f"{s['peak_speed_after']:.3g} m/s" in row8 and "differs" in row8
    for lim in paper.FIG8_SPEED_LIMITS:
        row = next(ln for ln in table if ln.startswith(f"| 8, `speed_limit = {lim:g}`"))
        key = f"fig8-pd-paper-limit{1e3 * lim:g}mm"
        assert f"{runs[key].summary['peak_speed_after']:.3g} m/s" in row


# -- speed_limit ---------------------------------------------------------------------------
def _run(**kw):
    base = {"path": "circle-line", "controller": "pd", "model": "paper", "t_end": 400.0,
            "plot": False}  # fmt: skip
    return run_sim(merge(SimConfig(), {**base, **kw}, source="test"), progress=False)


def _contact_speed(res) -> np.ndarray:
    """R sqrt(β̇² + cos²β φ̇²): the contact point's speed of the paper's shell (bhq_codegen/
    laws.py: ẋ = R cos ψ β̇ + R sin ψ cos β φ̇, ẏ = R sin ψ β̇ − R cos ψ cos β φ̇)."""
    R = res.metrics["controller_parameters"]["R"]
    return R * np.hypot(res.v[:, 0], np.cos(res.q[:, 2]) * res.v[:, 1])


@pytest.mark.parametrize("controller", ["kinematic", "pd", "smc"])
def test_speed_limit_bounds_the_rolling_speed(controller):
    """With ``speed_limit`` L the law's demand R|v_c| never exceeds L; the PD's measured speed
    exceeds it by at most its lag: ė = −K_v e for e = v_c − v (exact model), e(0) = v_c(0)
    (from rest), so R|v| ≤ L (1 + exp(−min K_v t))."""
    lim = 0.05
    kw = {"controller": controller, "speed_limit": lim}
    if controller == "smc":
        kw.update(path="circle", t_end=5.0)
    res = _run(**kw)
    assert res.status in ("ok", "not_converged"), res.message
    R = res.metrics["controller_parameters"]["R"]
    demand = R * np.hypot(res.vc[:, 0], res.vc[:, 1])
    assert demand.max() <= lim * (1 + 1e-12)
    if controller == "pd":
        kv = min(SimConfig().Kv)
        bound = lim * (1 + np.exp(-kv * res.t)) + 1e-9
        assert np.all(_contact_speed(res) <= bound)
        free = _run()  # the same run without the limit dashes far beyond it
        assert (R * np.hypot(free.vc[:, 0], free.vc[:, 1])).max() > 10 * lim


def test_without_speed_limit_the_law_is_unchanged():
    """Absent (the default) the loop's command is the law's own v_c (the model's generated
    ``vc``, unsaturated) at every recorded state, and a limit above every demand changes
    nothing at all (σ = 1 exactly)."""
    import importlib

    res = _run(path="circle", t_end=20.0)
    assert SimConfig().speed_limit is None
    mod = importlib.import_module("bhq.generated.paper")
    cfg = SimConfig()
    fv = np.asarray(res.path(res.q[:, :2]), dtype=float)
    fv = np.concatenate([fv, np.zeros((len(fv), 6 - fv.shape[1]))], axis=1)
    pc = list(res.metrics["controller_parameters"].values())
    vc = np.asarray(mod.vc(res.q, fv, [cfg.C, cfg.k, cfg.eps], pc), dtype=float)
    vc = vc.reshape(len(res.t), -1) if vc.shape[0] == len(res.t) else vc.T
    assert np.allclose(vc, res.vc, rtol=1e-12, atol=1e-15)
    R = res.metrics["controller_parameters"]["R"]
    high = 10 * R * float(np.max(np.hypot(res.vc[:, 0], res.vc[:, 1])))
    same = _run(path="circle", t_end=20.0, speed_limit=high)
    assert np.array_equal(same.q, res.q) and np.array_equal(same.tau, res.tau)
    assert math.isfinite(high)


@pytest.mark.parametrize("value", ["0", "-1", "abc"])
def test_bad_speed_limit_is_one_line_and_exit_2(capsys, value):
    """``bhq sim --speed-limit`` takes a positive speed (m/s): anything else, one line on
    stderr and exit code 2."""
    from .conftest import one_line

    msg = one_line(capsys, 2, "sim", "--speed-limit", value, "--no-plot", "--t-end", "1")
    assert "speed" in msg.lower()


def test_speed_limit_at_rest_divides_by_nothing():
    """A robot at rest (|v_c| = 0: a goal's zero-speed reference) with and without a limit:
    the saturation's denominators stay positive (at least L, or 1 without a limit), so the
    run goes on (a division by zero would end it as an internal error)."""
    for kw in ({}, {"speed_limit": 0.05}):
        res = run_sim(merge(SimConfig(), {"goal": "1,-1,45,-30,120", "t_end": 5.0, "plot": False,
                                          **kw}, source="test"), progress=False)  # fmt: skip
        assert res.status in ("ok", "not_converged"), res.message
        assert np.isfinite(res.vc).all()
