"""Issue 22: metrics that do not mislead, and runs that say what to open next.

* ``t_settle`` (the last entry into the 1 % band) beside ``t_1pct`` (the first), both
  interpolated between samples, on signals whose crossings are known in closed form and on
  the bhq1 parabola run that rebounds out of the band after its first entry;
* a goal run's line gives its final position and attitude errors (from metrics.json);
* a sweep's line gives its failure causes, summary.json bins the success of every varied
  quantity, and ``success_vs_parameters.png``'s data are the rates of the per-robot table;
* every command ends with one ``next:`` line naming what to open.
"""

from __future__ import annotations

import csv
import json
import math
import shlex
import sys
from statistics import NormalDist

import numpy as np
import pytest

from bhq.engine.config import SimConfig, merge
from bhq.engine.figures.sweep import sweep_data
from bhq.engine.run.metrics import band_times
from bhq.engine.sweep.memory import render_sweep, run_sweep
from bhq.engine.sweep.specs import build_specs
from bhq.engine.sweep.statistics import vary_edges
from bhq.engine.sweep.step import plan
from bhq.engine.sweep.store import sweep_to_folder
from tests.conftest import run_bhq

#: h(t) = 1 − K (t − 4)(t − 6)(t − 9) with h(0) = 100: |e| / |e(0)| = h / 100 enters the 1 %
#: band (|h| < 1) at t = 4, leaves it at t = 6 and enters it for good at t = 9 (h = −1 is
#: reached only after t = 9.1, the end).
K = 99.0 / 216.0
ROOTS = (4.0, 6.0, 9.0)


def _h(t: np.ndarray) -> np.ndarray:
    return 1.0 - K * (t - ROOTS[0]) * (t - ROOTS[1]) * (t - ROOTS[2])


def test_cubic_signal_first_entry_and_settling_at_its_roots():
    """Sampled every 0.01 s, e = −8.5 h(t)/100: t_1pct = 4, t_settle = 9 (the roots), to
    within the linear interpolation's error (≤ dt² max|h''| / (8 min|h'|) ≈ 1e-4)."""
    t = np.linspace(0.0, 9.1, 911)
    e = -8.5 * _h(t) / 100.0
    assert e[0] == pytest.approx(-8.5)
    t1, ts = band_times(t, e)
    assert t1 == pytest.approx(ROOTS[0], abs=2e-4)
    assert ts == pytest.approx(ROOTS[2], abs=2e-4)


def test_piecewise_linear_signal_exact_entry_times():
    """|e| / e0 linear between (0, 1), (10, 0.005), (15, 0.05), (25, 0): linear interpolation
    is exact, so t_1pct = 10 (1 − 0.01)/(1 − 0.005) and t_settle = 15 + 10 (0.05 − 0.01)/0.05."""
    t = np.linspace(0.0, 30.0, 301)  # the corners 10, 15, 25 are samples
    e = 2.0 * np.interp(t, [0.0, 10.0, 15.0, 25.0, 30.0], [1.0, 0.005, 0.05, 0.0, 0.0])
    t1, ts = band_times(t, e)
    assert t1 == pytest.approx(10.0 * 0.99 / 0.995, rel=1e-12)
    assert ts == pytest.approx(15.0 + 10.0 * 0.04 / 0.05, rel=1e-12)


@pytest.mark.parametrize(
    ("tail", "want_first", "want_settle"),
    [
        ("monotone", True, "first"),  # one entry: it is also the last
        ("outside_at_end", True, None),  # rebounds and ends outside: never settles
        ("never", None, None),  # never inside
        ("nan_at_end", True, None),  # a NaN is outside the band
    ],
)
def test_band_times_edge_cases(tail, want_first, want_settle):
    """A single entry settles at it; a run outside the band at its end (or ending NaN) has
    t_settle None; a run never inside has both None."""
    t = np.linspace(0.0, 10.0, 101)
    e = {
        "monotone": np.exp(-t),
        "outside_at_end": np.where(t < 8.0, np.exp(-t), 0.5),
        "never": 1.0 - 0.05 * t,
        "nan_at_end": np.where(t < 10.0, np.exp(-t), np.nan),
    }[tail]
    t1, ts = band_times(t, e)
    if want_first is None:
        assert t1 is None
    else:
        # e^-t = 0.01 at t = ln 100, within the chord's error at dt = 0.1
        assert t1 == pytest.approx(math.log(100.0), abs=5e-3)
    assert (ts == t1) if want_settle == "first" else (ts is want_settle)


@pytest.fixture(scope="module")
def bhq1_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("m1") / "m1"
    r = run_bhq("sim", "--model", "bhq1", "--path", "parabola", "--C", "1", "--t-end", "60",
                "--no-plot", "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    return r, out


def test_bhq1_parabola_settles_after_its_rebound(bhq1_run):
    """The run enters the band, rebounds out of it and comes back: t_settle > t_1pct, a
    sample between them is outside, every sample after t_settle is inside, and the sample
    before t_settle is outside (it is the last entry)."""
    _, out = bhq1_run
    mt = json.loads((out / "metrics.json").read_text())
    with open(out / "trajectory.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t"]) for r in rows])
    ae = np.abs(np.array([float(r["e_p"]) for r in rows]))
    band = 0.01 * ae[0]
    t1, ts = mt["t_1pct"], mt["t_settle"]
    assert t1 is not None and ts is not None and ts > t1
    assert np.any(ae[(t > t1) & (t < ts)] >= band)  # the rebound
    assert np.all(ae[t > ts] <= band)
    assert ae[np.nonzero(t <= ts)[0][-1]] >= band
    # the interpolated entries lie between the samples around them
    k = int(np.argmax(ae < band))
    assert t[k - 1] <= t1 <= t[k]


def test_run_ends_with_one_next_line(bhq1_run):
    """The summary line, then one line naming what to open next (the run without figures:
    its animation command); stderr stays empty."""
    r, out = bhq1_run
    lines = r.stdout.splitlines()
    assert len(lines) == 2 and f"wrote 4 files to {out}" in lines[0], r.stdout
    assert lines[1] == "next: " + shlex.join(["bhq", "animate", str(out)])
    assert r.stderr == ""


def test_goal_line_gives_final_position_and_attitude_error(tmp_path):
    """A goal run's line reports the final position error (m) and attitude error (deg) as
    metrics.json has them; with its figures, the next line opens path.png."""
    out = tmp_path / "g"
    r = run_bhq("sim", "--goal", "1,-1,45,-30,120", "--t-end", "200", "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    mt = json.loads((out / "metrics.json").read_text())
    line, nxt = r.stdout.splitlines()
    assert f"-> {mt['final_position_error']:.3g} m" in line
    assert f"attitude error {mt['final_attitude_error_deg']:.3g} deg" in line
    assert nxt.startswith("next: ") and str(out / "path.png") in nxt
    assert f"bhq animate {out}" in nxt


# -- sweeps ------------------------------------------------------------------------------
N = 30
VARY = ("m=2:0.2", "psi0=-0.4..0.4")


@pytest.fixture(scope="module")
def swept():
    cfg = merge(
        SimConfig(),
        {"path": "circle", "model": "paper", "n": N, "vary": VARY,
         "disturbance_amplitude": "0:4", "amplitude_levels": 3, "t_end": 4.0, "seed": 5},
    )  # fmt: skip
    specs = [plan(s) for s in build_specs(cfg, ("pd", "kinematic"))]
    records = run_sweep(specs, workers=1)
    files = render_sweep(records, specs, plot=True)
    return specs, records, files, json.loads(files["summary.json"])


def _cause(r: dict) -> str:
    return "" if r["success"] else ("not_converged" if r["status"] == "ok" else r["status"])


def test_bins_are_fixed_by_the_draws():
    """round(sqrt(n / 2)) bins: a normal draw at its k/bins quantiles, a uniform one in equal
    widths; a quantity that does not vary has none."""
    bins = round(math.sqrt(N / 2))
    nd = NormalDist(2.0, 0.2)
    np.testing.assert_allclose(vary_edges("normal", 2.0, 0.2, N),
                               [nd.inv_cdf(k / bins) for k in range(1, bins)])  # fmt: skip
    np.testing.assert_allclose(vary_edges("uniform", -0.4, 0.4, N),
                               -0.4 + 0.8 * np.arange(1, bins) / bins)  # fmt: skip
    assert vary_edges("fixed", 2.0, 0.0, N) is None and vary_edges("normal", 2.0, 0.0, N) is None


def test_binned_success_equals_the_per_robot_table(swept):
    """For every varied quantity (and the amplitude levels) and controller: the robots, the
    successes and each failure cause per bin of summary.json, and the rates and fractions
    success_vs_parameters.png draws, are those counted from the records (runs.csv's rows)."""
    _, records, files, summ = swept
    panels = {(p["name"], p["controller"]): p for p in sweep_data(records, summ)["vary"]}
    assert {n for n, _ in panels} == {"m", "psi0", "amplitude"}
    for c, d in summ["controllers"].items():
        rs = [r for r in records if r["controller"] == c]
        for name, tab in d["by_vary"].items():
            v = np.array([r[name] for r in rs])
            edges = np.asarray(tab["edges"])
            assert np.all(v >= edges[0]) and np.all(v <= edges[-1])
            b = np.searchsorted(edges[1:-1], v, side="right")
            n = np.bincount(b, minlength=edges.size - 1)
            ok = np.bincount(b[[r["success"] for r in rs]], minlength=edges.size - 1)
            assert tab["n"] == n.tolist() and tab["success"] == ok.tolist()
            causes = np.array([_cause(r) for r in rs])
            for cause, counts in tab["causes"].items():
                assert counts == np.bincount(b[causes == cause], minlength=n.size).tolist()
            assert set(tab["causes"]) == set(causes[causes != ""])
            p = panels[(name, c)]
            want = np.where(n > 0, ok / np.maximum(n, 1), np.nan)
            np.testing.assert_array_equal(p["rate"], want)
            total = sum(p["fractions"].values())
            np.testing.assert_allclose(total[n > 0], 1.0)
    assert "success_vs_parameters.png" in files


def test_parameters_figure_reads_at_once(swept):
    """success_vs_parameters.png: a panel per varied quantity and controller, nothing cut off
    or overlapping, every mark in the legend (the checks of the other figures)."""
    from bhq.engine.figures.kit import rc
    from bhq.engine.figures.sweep import draw_sweep
    from tests.test_robustness import _layout_problems

    _, records, _, summ = swept
    with rc():
        fig = draw_sweep(sweep_data(records, summ))["success_vs_parameters.png"]
        assert len(fig.axes) == 3 * len(summ["controllers"])
        assert _layout_problems(fig) == []


def test_failure_causes_add_up_and_streamed_summary_is_the_same(swept, tmp_path):
    """failure_causes count every robot that did not succeed, by cause; the sweep streamed
    in chunks of 7 writes the same summary.json (and the same figure names)."""
    specs, records, files, summ = swept
    for c, d in summ["controllers"].items():
        rs = [r for r in records if r["controller"] == c]
        want: dict[str, int] = {}
        for r in rs:
            if _cause(r):
                want[_cause(r)] = want.get(_cause(r), 0) + 1
        assert d["failure_causes"] == want and sum(want.values()) == d["n"] - d["success"]
    out = tmp_path / "s"
    sweep_to_folder(specs, out, workers=1, chunk_size=7, plot=True, plan=lambda s: s)
    assert (out / "summary.json").read_bytes() == files["summary.json"]
    assert {p.name for p in out.glob("*.png")} == {n for n in files if n.endswith(".png")}


def test_sweep_line_names_failure_causes_and_next_figure(tmp_path):
    """`bhq sweep`'s controller line lists the failure causes of summary.json; its last line
    opens success_vs_parameters.png."""
    out = tmp_path / "s1"
    r = run_bhq("sweep", "--path", "circle", "--controller", "pd", "--model", "paper", "--n",
                "12", "--vary", "m=2:0.2", "--disturbance-amplitude", "0:10", "--t-end", "5",
                "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    d = json.loads((out / "summary.json").read_text())["controllers"]["pd"]
    assert d["failure_causes"], "the disturbance up to 10 N m makes some robots fail"
    why = ", ".join(f"{k} {c}" for c, k in d["failure_causes"].items())
    lines = r.stdout.splitlines()
    assert f"success {d['success']}/{d['n']} " in lines[0] and f"failed: {why})" in lines[0]
    viewer = "open" if sys.platform == "darwin" else "xdg-open"
    assert lines[-1] == "next: " + shlex.join([viewer, str(out / "success_vs_parameters.png")])
