"""Issue 23, ``contact.png``: the floor's force N and |F_t|, the friction the motion needs
μ_req against the floor's friction with the sliding intervals shaded, and (with friction)
the slip speed |u_s| (bhq.engine.figures.data, bhq.engine.figures.run).

Checked:

* ``bhq sim`` writes it for a run whose model has dynamics (N finite) and not for the
  kinematic controller (N is NaN);
* with ``--friction`` it has a third row, the slip speed, whose title gives the slip count
  and time of the metrics; without, two rows and no friction line;
* the shaded intervals are the run's slips (``first_slips``), and slips beyond those the
  metrics name are shaded from the sliding samples, within half a sample of the slips;
* the kinetic bound μ_k N, the friction coefficient's line and the largest μ_req mark are
  where the run's data put them; nothing cut off, covered or unexplained.
"""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest

from bhq.engine import SimConfig, run_sim
from bhq.engine.config import merge
from bhq.engine.figures.data import figure_data, figure_names
from bhq.engine.figures.run import draw_run

from .test_robustness import _layout_problems

MU = 0.05
#: bhq1 on the parabola at μ = 0.05 slips three times in its first 0.27 s (issue 23);
#: 2 s of it leave the start-up panel its own (the slips end well within a quarter).
SLIPPING = {"model": "bhq1", "path": "parabola", "friction": MU, "t_end": 2.0}
ROLLING = {"model": "bhq1", "path": "parabola", "t_end": 4.0}


@functools.cache
def _res(key: str):
    return run_sim(merge(SimConfig(), {"slipping": SLIPPING, "rolling": ROLLING}[key]))


def _fig(key: str):
    return draw_run(figure_data(_res(key)), ["contact.png"])["contact.png"]


def _rows(fig) -> list[list]:
    """The figure's panels as rows (main panel, start-up panel beside it if any), top first."""
    axes = sorted(fig.axes, key=lambda a: (-a.get_position().y0, a.get_position().x0))
    ys = sorted({round(a.get_position().y0, 6) for a in axes}, reverse=True)
    return [[a for a in axes if round(a.get_position().y0, 6) == y] for y in ys]


def _spans(ax) -> list[tuple[float, float]]:
    """The (start, end) times of the shaded spans in a panel (axvspan's patches)."""
    out = []
    for p in ax.patches:
        xy = p.get_xy() if hasattr(p, "get_xy") and np.ndim(p.get_xy()) == 2 else None
        if xy is not None:  # a Polygon (older Matplotlib)
            out.append((float(np.min(xy[:, 0])), float(np.max(xy[:, 0]))))
        else:  # a Rectangle
            out.append((float(p.get_x()), float(p.get_x() + p.get_width())))
    return sorted(out)


def _main(*argv: str) -> int:
    from bhq.cli.app import main

    return main(list(argv))


# -- which runs have it ------------------------------------------------------------------
def test_bhq_sim_writes_contact_png_for_a_dynamic_run_and_not_a_kinematic_one(tmp_path):
    """A PD run of bhq1 has the floor's force (its N is finite): ``bhq sim`` writes
    contact.png; the kinematic controller's run has none (N is NaN), so no contact.png."""
    dyn, kin = tmp_path / "pd", tmp_path / "kinematic"
    base = ["sim", "--model", "bhq1", "--path", "parabola", "--t-end", "1"]
    _main(*base, "--out", str(dyn))
    _main(*base, "--controller", "kinematic", "--out", str(kin))
    assert (dyn / "contact.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (kin / "path.png").exists() and not (kin / "contact.png").exists()


def test_contact_png_is_in_the_figure_list_exactly_where_n_is_finite():
    """figure_names lists contact.png for a dynamic run and not for a kinematic one (the
    list ``bhq sim`` writes from)."""
    kin = run_sim(merge(SimConfig(), {**ROLLING, "controller": "kinematic", "t_end": 1.0}))
    assert not np.isfinite(np.asarray(kin.extra["N"])).any()  # the premise
    assert "contact.png" not in figure_names(figure_data(kin))
    assert "contact.png" in figure_names(figure_data(_res("rolling")))


# -- the panels ----------------------------------------------------------------------------
def test_with_friction_a_third_row_shows_the_slip_speed_with_the_slip_count_and_time():
    """With --friction: three rows (force, μ_req, slip speed), each with a start-up panel
    beside it (the slips end within a quarter of the run); the slip row's title gives the
    metrics' slip count and time slipping."""
    res = _res("slipping")
    m = res.metrics
    assert m["slip_events"] >= 1 and max(b for _, b in m["first_slips"]) < 0.25 * 2.0
    rows = _rows(_fig("slipping"))
    assert [len(r) for r in rows] == [2, 2, 2]
    assert rows[2][0].get_ylabel().startswith("|u_s|")
    title = rows[2][0].get_title()
    assert f"{m['slip_events']} slips" in title and f"{m['time_slipping']:.3g} s" in title
    side = rows[0][1]
    assert side.get_xlim()[1] >= max(b for _, b in m["first_slips"])  # every slip in it


def test_without_friction_two_rows_no_slip_speed_and_no_friction_line():
    """Unlimited friction: the force and μ_req rows only, no shaded span, no horizontal
    friction line and no sliding entry in the legend."""
    fig = _fig("rolling")
    rows = _rows(fig)
    assert len(rows) == 2
    assert not any(a.patches for r in rows for a in r)
    flat = [ln for ln in rows[1][0].lines if np.ptp(np.asarray(ln.get_ydata(), float)) == 0
            and len(ln.get_xdata()) == 2]  # fmt: skip
    assert flat == []
    texts = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert not any("sliding" in t or "friction coefficient" in t for t in texts)


def test_the_shaded_intervals_are_the_runs_slips():
    """Every panel shades exactly the run's slips [start, end] (``first_slips``: all of
    them, fewer than ten), and every sample flagged sliding lies in one of them."""
    res = _res("slipping")
    slips = sorted((float(a), float(b)) for a, b in res.metrics["first_slips"])
    assert len(slips) == res.metrics["slip_events"]
    for row in _rows(_fig("slipping")):
        for ax in row:
            assert np.allclose(_spans(ax), slips, rtol=0, atol=1e-12)
    t = np.asarray(res.t)[np.asarray(res.extra["slipping"]) > 0.5]
    assert t.size and all(any(a - 1e-9 <= s <= b + 1e-9 for a, b in slips) for s in t)


def test_slips_beyond_those_the_metrics_name_are_shaded_from_the_samples():
    """When the metrics name only the first slip of three, the other two are shaded from
    the sliding samples: each within half a sample spacing of the slip it stands for
    (a sampled run starts at most one spacing after the slip does, and is widened by half)."""
    res = copy.copy(_res("slipping"))
    slips = [tuple(s) for s in res.metrics["first_slips"]]
    res.metrics = {**res.metrics, "first_slips": [list(slips[0])]}
    got = figure_data(res)["contact"]["slip"]["intervals"]
    h = float(np.median(np.diff(np.asarray(res.t))))
    assert got[0] == list(slips[0]) and len(got) == len(slips)
    for (a, b), (ga, gb) in zip(slips[1:], got[1:], strict=True):
        assert abs(ga - a) <= h / 2 + 1e-9 and abs(gb - b) <= h / 2 + 1e-9


def test_kinetic_bound_friction_line_and_largest_mu_req_are_where_the_data_put_them():
    """The force panel has |F_t| and μ_k N (μ_k times the N curve drawn), the μ_req panel
    the friction coefficient's horizontal line at μ and its ★ at the largest recorded μ_req
    and its time."""
    res = _res("slipping")
    rows = _rows(_fig("slipping"))
    force = rows[0][0]
    N = next(np.asarray(ln.get_ydata(), float) for ln in force.lines if ln.get_linewidth() == 1.6)
    bound = [ln for ln in force.lines if ln.get_linestyle() == "--"]
    assert len(bound) == 1 and np.allclose(bound[0].get_ydata(), MU * N, rtol=1e-12)
    mu_ax = rows[1][0]
    hlines = [ln for ln in mu_ax.lines if list(ln.get_xdata()) == [0, 1]]
    assert [float(ln.get_ydata()[0]) for ln in hlines] == [MU]
    mu = np.asarray(res.extra["mu_req"], dtype=float)
    k = int(np.nanargmax(mu))
    star = [ln for ln in mu_ax.lines if ln.get_marker() == "*"]
    assert len(star) == 1
    assert float(star[0].get_ydata()[0]) == pytest.approx(mu[k], rel=1e-12)
    assert float(star[0].get_xdata()[0]) == pytest.approx(float(res.t[k]), abs=1e-12)


@pytest.mark.parametrize("key", ["slipping", "rolling"])
def test_contact_figure_nothing_cut_off_covered_or_unexplained(key):
    """The layout rules of every run figure (tests/test_robustness.py), and titles whole."""
    fig = _fig(key)
    assert _layout_problems(fig) == []
    heads = [a.get_title() for a in fig.axes] + [t.get_text() for t in fig.texts]
    assert not any("…" in h for h in heads)
