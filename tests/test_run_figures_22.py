"""Issue 22, "run figures that show what happened": the figures of a run (their data,
bhq.engine.figures.data, and the drawn Matplotlib objects, bhq.engine.figures.run) and the
plane of ``bhq animate`` (bhq.engine.figures.animation).

Checked, on the runs a new user made:

* a path made of pieces (``circle until x < 1; y - 5``): a later segment is drawn wherever
  the robot went after its switch (it applies from its switch on, not only where the
  earlier conditions hold), an earlier one not where its own condition holds; the switch
  point is in the data and marked in every (x, y) panel;
* a trajectory, a goal and an open loop have no "path f = 0" legend entry (they follow no
  path f); an open loop has no commanded v_c and no error figure of a path it does not
  follow; the reference p_d(t) and the planned rolls are drawn above the trace; a goal
  short of reach is still in the window;
* no title is cut: every title line is whole (no '…' or '...') and the lines are the title;
* the animation's legend is outside the plane's axes (so over no position of the robot)
  and inside the figure.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from bhq.engine import SimConfig, run_sim
from bhq.engine.config import merge
from bhq.engine.figures.data import figure_data, figure_names
from bhq.engine.figures.run import draw_run

from .test_robustness import _layout_problems

#: The user's runs (issue 22), kept short where the length does not matter.
RUNS = {
    "pieces": {"path": "circle until x < 1; y - 5", "t_end": 450.0},
    "trajectory": {"trajectory": "figure-eight", "t_end": 30.0},
    "goal": {"goal": "1,-1", "t_end": 20.0},
    "open-loop": {"model": "bhq1", "controller": "open-loop", "inputs": "0.1, 0.05*sin(t)",
                  "t_end": 5.0},
    "path": {"path": "parabola", "t_end": 10.0},
    "long-title": {"trajectory": "2*sin(0.05*t) + 0.3*cos(0.2*t) + 0.01*t, sin(0.1*t) + "
                   "0.1*cos(0.3*t)", "disturbance": "sin:5:1", "plant": {"m": 2.4},
                   "t_end": 5.0},
}  # fmt: skip


@functools.cache
def _res(key: str):
    return run_sim(merge(SimConfig(), RUNS[key]))


@functools.cache
def _data(key: str) -> dict:
    return figure_data(_res(key))


def _figs(key: str) -> dict:
    return draw_run(_data(key))


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for leg in fig.legends for t in leg.get_texts()]


# -- a path made of pieces ---------------------------------------------------------------
def test_a_later_segment_is_drawn_wherever_the_robot_went_after_its_switch():
    """The robot after its switch follows y = 5 to the right (x > 1, where the first
    condition x < 1 no longer holds): every sample it took on segment 2 is within the
    grid's resolution of segment 2's drawn curve, beyond its own distance to y = 5."""
    p = _data("pieces")["path"]
    res = _res("pieces")
    modes = res.state.modes_along(np.asarray(res.t))
    after = np.asarray(res.q[:, :2])[modes == 1]
    assert len(after) > 10 and after[:, 0].max() > 1.5  # it went right of x = 1
    drawn = np.concatenate(p["segments"][1]["lines"])
    x0, x1, y0, y1 = p["view"]["window"]
    h = max(x1 - x0, y1 - y0) / 200  # a cell of zero_lines' 201-point grid
    inside = after[(after[:, 0] > x0) & (after[:, 0] < x1)]
    gap = np.min(np.linalg.norm(inside[:, None, :] - drawn[None, :, :], axis=2), axis=1)
    assert np.all(gap <= np.abs(inside[:, 1] - 5.0) + 2 * h)


def test_an_earlier_segment_is_not_drawn_where_its_condition_holds():
    """Segment 1 (the circle) is left once x < 1: it is drawn only where x >= 1, and on
    the circle of radius 4."""
    p = _data("pieces")["path"]
    x0, x1, y0, y1 = p["view"]["window"]
    h = max(x1 - x0, y1 - y0) / 200
    pts = np.concatenate(p["segments"][0]["lines"])
    assert pts[:, 0].min() >= 1.0 - h
    assert np.allclose(np.hypot(pts[:, 0], pts[:, 1]), 4.0, atol=h)


def test_the_switch_point_is_in_the_data_and_marked_in_every_panel():
    """The run's switch (metrics.json's switch point, where x = 1: its condition's
    boundary) is in the figure's data and drawn as an X in each (x, y) panel."""
    d, res = _data("pieces"), _res("pieces")
    (ts, pt), *rest = d["path"]["switches"]
    assert not rest and pt == pytest.approx(res.metrics["switch_points"][0])
    assert pt[0] == pytest.approx(1.0, abs=1e-3)
    fig = _figs("pieces")["path.png"]
    for ax in fig.axes:
        marks = [ln for ln in ax.lines if ln.get_marker() == "X"]
        assert any(np.allclose(np.ravel(ln.get_xydata()), pt) for ln in marks)


def test_the_pieces_title_names_the_path_once():
    """The title of a path made of pieces is its name (each segment's f is in the
    legend), not the name and the same text again."""
    d = _data("pieces")
    assert d["title"].startswith(RUNS["pieces"]["path"] + " — ")
    assert d["title"].count("until") == 1


# -- runs that follow no path f ----------------------------------------------------------
@pytest.mark.parametrize("key", ["trajectory", "goal", "open-loop"])
def test_no_path_f_legend_entry_without_a_path(key):
    """A trajectory, a goal and an open loop follow no path f = 0: no legend entry says
    so, no such curve is drawn, and the panel is not titled a path."""
    fig = _figs(key)["path.png"]
    assert not any(t.startswith("path f = 0") for t in _legend_texts(fig))
    assert _data(key)["path"]["formula"] is None and _data(key)["path"]["view"]["lines"] == []
    assert fig.axes[0].get_title() != "the path near the run"


def test_companion_a_path_run_has_its_path_f_entry():
    """Companion: a path run keeps its "path f = 0" entry (the check above can fail)."""
    texts = _legend_texts(_figs("path")["path.png"])
    assert any(t.startswith("path f = 0: x**2 - 0.5*y - 16") for t in texts)


def test_an_open_loop_has_no_commanded_velocity():
    """An open loop has no law, so no v_c: no "commanded v_c" entry, one curve a panel
    (the measured v); a closed loop keeps both (companion)."""
    fig = _figs("open-loop")["velocity.png"]
    assert not any("commanded" in t for t in _legend_texts(fig))
    assert all(len(ax.lines) == 1 for ax in fig.axes)
    closed = _figs("path")["velocity.png"]
    assert any("commanded v_c" in t for t in _legend_texts(closed))
    assert all(len(ax.lines) == 2 for ax in closed.axes)


def test_an_open_loop_has_no_error_figure_of_a_path_it_does_not_follow():
    """e_p of an open loop measures the distance to a path nobody follows: no
    error.png, and the title names the inputs instead of the path."""
    d = _data("open-loop")
    assert "error.png" not in figure_names(d)
    assert "parabola" not in d["title"] and RUNS["open-loop"]["inputs"] in d["title"]
    assert "error.png" in figure_names(_data("path"))  # companion


@pytest.mark.parametrize("key", ["trajectory", "goal"])
def test_the_reference_is_drawn_above_the_trace(key):
    """The reference p_d(t) (a goal: the planned rolls) is drawn above the robot's trace,
    dashed: a robot on its reference does not hide it."""
    fig = _figs(key)["path.png"]
    p = _data(key)["path"]
    ax = fig.axes[0]

    def line_of(xy):
        return next(ln for ln in ax.lines if ln.get_xydata().shape == xy.shape
                    and np.array_equal(ln.get_xydata(), xy))  # fmt: skip

    ref, trace = line_of(p["reference"]["xy"]), line_of(p["xy"])
    assert ref is not trace
    assert ref.get_zorder() > trace.get_zorder()
    assert ref.get_linestyle() not in ("-", "solid")


def test_a_goal_out_of_reach_is_in_the_window():
    """A goal run stopped before the goal (20 s of a longer plan) still shows the goal."""
    fig = _figs("goal")["path.png"]
    gx, gy = _data("goal")["path"]["goal"]
    ax = fig.axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 < gx < x1 and y0 < gy < y1


# -- titles and layout -------------------------------------------------------------------
@pytest.mark.parametrize("key", list(RUNS))
def test_titles_are_whole_and_nothing_is_cut_or_covered(key):
    """No title line ends in '…' or '...' and the title lines, joined, are the title;
    the layout rules of every figure hold (tests/test_robustness.py)."""
    d = _data(key)
    for name, fig in _figs(key).items():
        lines = [t.get_text() for t in fig.texts if t.get_fontsize() == 9.5]
        assert " ".join(lines) == d["title"], name
        assert not any(t.get_text().endswith(("…", "...")) for t in fig.texts), name
        assert _layout_problems(fig) == [], name


def test_a_long_title_wraps_instead_of_being_cut():
    """kit.title_lines breaks a title too long for its line at spaces, every line within
    the width (the kit's estimate: 0.6 em a character), none shortened."""
    from bhq.engine.figures.kit import title_lines

    title = "a very long title " * 12
    lines = title_lines(title.strip(), 6.1)
    n = int(6.1 * 72 / (0.6 * 9.5))
    assert len(lines) > 1 and all(len(ln) <= n for ln in lines)
    assert " ".join(lines) == title.strip()


# -- the animation's legend --------------------------------------------------------------
@functools.cache
def _scene(root: str, key: str):
    import bhq.engine.figures.animation as anim
    from bhq.engine.run.folders import write_run

    kw = {
        "bhq1": {"model": "bhq1", "path": "parabola", "C": 1.0, "t_end": 20.0},
        "trajectory": {"trajectory": "figure-eight", "t_end": 10.0},
        "pieces": RUNS["pieces"],
    }[key]
    folder = f"{root}/{key}"
    write_run(run_sim(merge(SimConfig(), kw)), folder, plot=False)
    return anim._Scene(anim.load_run(folder))


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("anim22"))


def test_the_animation_legend_covers_no_position_of_the_robot(root):
    """The plane's legend lies outside its axes and inside the figure, so no position of
    the robot (drawn at every frame) is under it; checked frame by frame too."""
    scene = _scene(root, "bhq1")
    fig, ax = scene.fig, scene.plane
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    leg = ax.get_legend()
    lb, axb = leg.get_window_extent(r), ax.get_window_extent(r)
    assert not lb.overlaps(axb)
    assert lb.x0 >= 0 and lb.y0 >= 0 and lb.x1 <= fig.bbox.x1 and lb.y1 <= fig.bbox.y1
    c = scene.run.columns
    for i in np.linspace(0, scene.run.n - 1, 25).astype(int):
        scene.draw(int(i))
        px, py = ax.transData.transform((c["x"][i], c["y"][i]))
        assert not (lb.x0 <= px <= lb.x1 and lb.y0 <= py <= lb.y1)


def test_the_animation_of_a_trajectory_shows_its_reference_not_a_path(root):
    """A trajectory run's animation: the reference p_d(t) in the legend, no "path f = 0"
    (config.toml's default path is no part of the run)."""
    scene = _scene(root, "trajectory")
    texts = [t.get_text() for t in scene.plane.get_legend().get_texts()]
    assert scene.run.path is None
    assert not any(t.startswith("path f = 0") for t in texts)
    assert any(t.startswith("reference p_d(t)") for t in texts)


def test_the_animation_draws_each_segment_where_the_robot_may_follow_it(root):
    """The plane of a path made of pieces, as path.png: the circle not where x < 1 (it is
    left there), the line y = 5 also right of x = 1, where the robot went after its
    switch."""
    scene = _scene(root, "pieces")
    pts = np.concatenate([p.vertices for c in scene.plane.collections for p in c.get_paths()])
    x0, x1 = scene.plane.get_xlim()
    h = (x1 - x0) / 160  # a cell of the plane's 161-point grid
    on_circle = pts[np.abs(np.hypot(pts[:, 0], pts[:, 1]) - 4.0) < h]
    on_line = pts[np.abs(pts[:, 1] - 5.0) < h]
    assert len(on_circle) and on_circle[:, 0].min() >= 1.0 - h
    went = _res("pieces").q[:, 0].max()
    assert on_line[:, 0].max() >= went - h
