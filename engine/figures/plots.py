"""Figures of a run (like the paper's Figs. 5-8) and of a sweep, as PNG files (Matplotlib's Agg).

A figure is made in two halves:

* its **data** (NumPy only): :func:`figure_data` turns a run into a plain, picklable dict
  (decimated series, the path's zero lines in the window shown, titles), so that a
  separate process that has Matplotlib imported already can draw it
  (:mod:`bhq.engine.figures.worker`);
* its **drawing**: :func:`draw_run` turns that dict into Matplotlib figures,
  :func:`png` into bytes.  :func:`render_plots` does both, in this process.

Every figure follows the same rules (tests/test_robustness.py checks them on the drawn
figures):

* nothing cut off: fixed margins in inches leave room for the tick labels, axis labels
  and titles (no layout engine: it costs ~50 ms a figure and fixed margins suffice);
* nothing covered: every legend sits in a band below the panels, outside the data;
* every mark explained: start (●), end (■), stop (× — a run that ended before t_end),
  the zoom frame: each has a legend entry;
* scales that show what matters: the whole path near the run, with a zoom panel when
  the run is small in it; a start-up panel beside the torque when a start-up spike
  would set its scale; τ1 solid and τ2 dashed (they coincide under a common disturbance);
  log axes wherever the values span decades;
* cheap: at most a few points per pixel column (min/max decimation keeps every peak),
  log-axis labels as plain Unicode (10⁻³; no mathtext parser), no pyplot.

Figures of a run
----------------
``path.png``
    The robot's (x, y) and the reference curve f(x, y) = 0 (Eq. 19): the whole path near
    the run, and a zoom on the run; the title names path, controller, model, the
    disturbance and the model error.
``error.png``
    e_p(t) = f(x, y) (Eq. 20), and |e_p| on a log scale with 1 % of |e_p(0)|.
    A path made of pieces: each segment's curve in its own colour (a polyline: its
    waypoints), the trace coloured by the segment followed, the switch points marked; a
    trajectory: the reference p_d(t) over the run; a goal: the goal, the planned rolls.
    In ``error.png`` a trajectory shows |p − p_d|, a goal the distance to it (and the
    attitude error in a third panel); switch times and re-plans are vertical lines.
``velocity.png``
    v = [β̇, φ̇] against the law's v_c = [β̇_c, C] (Eq. 26).
``torque.png``
    τ(t) (dynamic controllers only), with the start-up at full scale beside it.
``P_hat.png``
    The adaptive controller's estimate P̂(t) (Eq. 51) against the plant's true P, and the
    sliding variable |s(t)| (Eq. 41) on a log scale (SMC only).
"""

from __future__ import annotations

import io
import math
from typing import Any

import numpy as np

__all__ = [
    "FIGURES",
    "STOPPED",
    "warm_up",
    "render_run",
    "render_plots",
    "figure_data",
    "draw_run",
    "png",
    "sweep_figures",
    "sweep_data",
    "draw_sweep",
    "path_view",
    "zero_lines",
    "decimate",
    "startup_split",
    "hist_bins",
    "startup_titles",
    "bins_from_stats",
    "sample_stats",
    "sweep_bins",
]

#: File names of the figures of a run.
FIGURES = ("path.png", "error.png", "velocity.png", "torque.png", "P_hat.png")
#: Statuses of a run that ended before t_end (marked × where its data end).
STOPPED = ("diverged", "gimbal_lock", "stalled", "interrupted", "failed")
DPI = 100
#: Decimation buckets: more than the widest panel has pixel columns.
N_BUCKETS = 800
#: Half-size (m) of the square searched for the path around a run: "near the run".
SEARCH_HALF = 5.0
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf")
#: Line styles and widths that keep coinciding curves apart (the later one dashed on top).
STYLES = (("-", 2.4), ("--", 1.5), ("-.", 1.4), (":", 1.8), ("-", 0.9))
PATH_STYLE = {"color": "0.35", "ls": (0, (5, 3)), "lw": 1.1}
#: The segments of a path made of pieces (the start and stop marks keep green and red).
SEG_COLORS = (COLORS[0], COLORS[4], COLORS[5], COLORS[7], COLORS[6])
_RC = {
    "font.size": 9.0,
    "axes.titlesize": 9.0,
    "axes.labelsize": 9.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "legend.fontsize": 8.0,
    "axes.formatter.use_mathtext": False,
    "axes.unicode_minus": True,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.4,
    "legend.frameon": False,
    "path.simplify": True,
    "axes.titley": 1.0,
    "text.hinting": "no_hinting",  # a third cheaper to lay out; at 100 dpi as legible  # a fixed title place: no search of the tick labels for room
}
_SUP = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


# == the data half (NumPy only) ==========================================================
def decimate(y: np.ndarray, n: int = N_BUCKETS) -> np.ndarray:
    """Indices of the samples worth drawing: in each of ``n`` equal buckets the first
    sample and every column's minimum and maximum (so no peak is lost), and the last.

    ``y``: (m,) or (m, k).  Short series are kept whole.
    """
    y = np.asarray(y, dtype=float)
    m = len(y)
    if m <= 4 * n:
        return np.arange(m)
    y = y.reshape(m, -1)
    b = int(math.ceil(m / n))
    rows = int(math.ceil(m / b))
    pad = rows * b - m
    base = np.arange(rows) * b
    parts = [base, np.array([m - 1])]
    for j in range(y.shape[1]):
        col = np.concatenate([y[:, j], np.full(pad, np.nan)]).reshape(rows, b)
        bad = ~np.isfinite(col)
        parts.append(base + np.where(bad, np.inf, col).argmin(axis=1))
        parts.append(base + np.where(bad, -np.inf, col).argmax(axis=1))
    idx = np.unique(np.concatenate(parts))
    return idx[idx < m]


def _series(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    i = decimate(y)
    return np.asarray(t)[i], np.asarray(y)[i]


def zero_lines(path: Any, window: tuple[float, float, float, float], n: int = 201) -> list:
    """The zero set f(x, y) = 0 of ``path`` in ``window`` (x0, x1, y0, y1) as polylines.

    Marching squares (contourpy) on an n × n grid.  A sign change across a jump of a
    piecewise f (``circle-line`` at x = 1) is no zero: vertices where |f| exceeds half a
    grid cell times |∇f| are dropped and the polyline split there.
    """
    if path is None:
        return []
    import contourpy

    x0, x1, y0, y1 = window
    xs, ys = np.linspace(x0, x1, n), np.linspace(y0, y1, n)
    X, Y = np.meshgrid(xs, ys)
    with np.errstate(all="ignore"):
        F = np.asarray(path.f(np.stack([X, Y], axis=-1)), dtype=float)
    finite = np.isfinite(F)
    if not finite.any() or not (np.nanmin(F[finite]) < 0 < np.nanmax(F[finite])):
        return []
    gen = contourpy.contour_generator(xs, ys, np.ma.masked_invalid(F), line_type="Separate")
    h = max(x1 - x0, y1 - y0) / (n - 1)
    out = []
    for line in gen.lines(0.0):
        if len(line) < 2:
            continue
        with np.errstate(all="ignore"):
            fv = np.asarray(path(line), dtype=float)
        ok = np.abs(fv[:, 0]) <= 0.5 * h * np.hypot(fv[:, 1], fv[:, 2])
        # split into runs of consecutive genuine zeros
        cuts = np.flatnonzero(np.diff(ok.astype(np.int8))) + 1
        for seg, good in zip(np.split(line, cuts), np.split(ok, cuts), strict=True):
            if good[0] and len(seg) >= 2:
                out.append(seg)
    return out


def _touches(lines: list, window, tol: float = 1e-3) -> bool:
    """Whether any polyline reaches the border of ``window``."""
    x0, x1, y0, y1 = window
    e = tol * (x1 - x0)
    for ln in lines:
        if (
            ln[:, 0].min() <= x0 + e
            or ln[:, 0].max() >= x1 - e
            or ln[:, 1].min() <= y0 + e
            or ln[:, 1].max() >= y1 - e
        ):
            return True
    return False


def _bbox(pts: np.ndarray) -> tuple[float, float, float, float]:
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    return (
        float(pts[:, 0].min()),
        float(pts[:, 0].max()),
        float(pts[:, 1].min()),
        float(pts[:, 1].max()),
    )


def _square(box, pad: float, min_half: float) -> tuple[float, float, float, float]:
    """A square around ``box``, ``pad`` (fraction) larger, half-size at least ``min_half``."""
    x0, x1, y0, y1 = box
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    half = max(0.5 * max(x1 - x0, y1 - y0) * (1 + pad), min_half)
    return (cx - half, cx + half, cy - half, cy + half)


def path_view(path: Any, xy: np.ndarray) -> dict[str, Any]:
    """What the (x, y) panels show: the whole path near the run and, if the run is small
    in that window, a zoom on the run.

    The path is sought in a square of half-size max(:data:`SEARCH_HALF`, 2.5 × the run's
    extent) around the run; if it leaves that square, in one twice as large, and if it
    is closed there (it does not reach that square's border) the whole closed curve is
    shown.  The window is the square around the run and every part of the path kept (a
    circle of radius 4 m is shown whole; an unbounded line or parabola over the first
    square).  The zoom window is the run's extent with a margin.

    Returns
    -------
    dict
        ``window``, ``lines`` (polylines of f = 0 in it), ``zoom`` (or None),
        ``zoom_lines``.
    """
    xy = np.asarray(xy, dtype=float)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if xy.size == 0:
        xy = np.zeros((1, 2))
    run = _bbox(xy)
    span = max(run[1] - run[0], run[3] - run[2])
    search = _square(run, 0.0, max(SEARCH_HALF, 2.5 * span))
    lines = zero_lines(path, search)
    open_ends = _touches(lines, search)
    if open_ends:
        wide = _square(run, 0.0, 2.0 * (search[1] - search[0]) / 2)
        wide_lines = zero_lines(path, wide, 301)
        if wide_lines and not _touches(wide_lines, wide):  # closed: show all of it
            lines, open_ends = wide_lines, False
    pts = np.concatenate([xy, *lines]) if lines else xy
    window = _square(_bbox(pts), 0.08, 0.5)
    wspan = window[1] - window[0]
    if open_ends or (lines and wspan < 0.25 * (search[1] - search[0])):
        # an open path is drawn to the window's edges (it does not end where the search
        # did); a small closed one on a finer grid
        lines = zero_lines(path, window)
    zoom, zoom_lines = None, []
    if span < 0.3 * wspan:
        zoom = _square(run, 0.35, max(0.02 * wspan, 0.05))
        zoom_lines = zero_lines(path, zoom, 121)
    return {"window": window, "lines": lines, "zoom": zoom, "zoom_lines": zoom_lines}


def startup_split(ts: list[np.ndarray], ys: list[np.ndarray]) -> dict[str, Any] | None:
    """Whether a start-up spike would set the scale of signals ``ys`` (over times ``ts``).

    A spike: the largest magnitude is more than 3 times the largest after the first 10 %
    of the run.  Then the main panel takes the range after the start-up and a start-up
    panel shows the first ``t_window`` seconds at full scale.

    Returns
    -------
    dict or None
        ``ylim`` (main panel), ``t_window``, ``peak`` (largest magnitude), ``marks`` (mark
        the samples: few in the window); None if no spike.
    """
    duration = max((float(t[-1]) for t in ts if len(t)), default=0.0)
    if not duration > 0:
        return None
    t_late = 0.1 * duration
    late = [y[t >= t_late] for t, y in zip(ts, ys, strict=True)]
    late = [v[np.isfinite(v)] for v in late if v.size]
    late = np.concatenate(late) if late else np.zeros(0)
    allv = np.concatenate([y[np.isfinite(y)].ravel() for y in ys]) if ys else np.zeros(0)
    if late.size == 0 or allv.size == 0:
        return None
    late_max = float(np.max(np.abs(late)))
    peak = float(np.max(np.abs(allv)))
    if not (late_max > 0 and peak > 3 * late_max):
        return None
    t_last = 0.0
    for t, y in zip(ts, ys, strict=True):
        a = np.abs(y).reshape(len(t), -1).max(axis=1) if len(t) else np.zeros(0)
        over = np.flatnonzero(a > 1.5 * late_max)
        if over.size:
            t_last = max(t_last, float(t[over[-1]]))
    lo, hi = float(late.min()), float(late.max())
    pad = 0.1 * max(hi - lo, late_max)
    dt = min((float(np.median(np.diff(t))) for t in ts if len(t) > 1), default=duration / 100)
    window = min(duration, max(2.5 * t_last, 20 * dt))
    # the samples themselves are marked where there are few (a spike may be one sample)
    few = window / dt <= 80
    return {"ylim": (lo - pad, hi + pad), "t_window": window, "peak": peak, "marks": few}


def disturbance_text(spec: str | None) -> str:
    """``sin:5:1`` → ``d = 5 sin(1 t) N m``; ``none`` → ``no disturbance``."""
    from bhq.engine.model.disturbance import parse_disturbance

    try:
        d = parse_disturbance(spec)
    except Exception:  # a record written by another version: show it as given
        return f"disturbance {spec}"
    if d.kind == "none":
        return "no disturbance"
    if d.kind == "sin":
        a, w = d.values
        return f"disturbance d = {a:g} sin({w:g} t) N m on every input"
    return "disturbance d = " + ", ".join(f"{v:g}" for v in d.values) + " N m (constant)"


def model_error_text(metrics: dict[str, Any]) -> str:
    """The plant parameters that differ from the controller's, or ``exact model``."""
    pc = metrics.get("controller_parameters") or {}
    pp = metrics.get("plant_parameters") or {}
    diff = [f"{k} = {pp[k]:g} (controller {pc[k]:g})" for k in pp if k in pc and pp[k] != pc[k]]
    return "model error: plant " + ", ".join(diff) if diff else "exact model"


def _stop(res: Any) -> dict[str, Any] | None:
    if res.status not in STOPPED:
        return None
    return {"status": res.status, "t": float(res.t_stop)}


class _InRegion:
    """Segment ``k`` of a path made of pieces where it is the one followed (its region:
    the earlier segments' conditions hold there, its own does not), for :func:`zero_lines`:
    outside its region it has no zero."""

    def __init__(self, path: Any, k: int) -> None:
        self.path, self.k, self.seg = path, k, path.segments[k].path

    def f(self, xy: np.ndarray) -> np.ndarray:
        return self.seg.f(xy)

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        fv = np.array(self.seg(xy), dtype=float)
        fv[self.path.region(xy) != self.k, 0] = np.inf
        return fv


def _task_marks(res: Any, t: np.ndarray, xy: np.ndarray, i: np.ndarray, view: dict) -> dict:
    """What path.png shows of a task (docs/tracking.md): the segments of a path made of
    pieces (their curves or waypoints, the mode of each drawn sample, the switches), the
    reference of a trajectory or the planned rolls of a goal, and the goal."""
    out: dict[str, Any] = {"segments": [], "modes": None, "switches": [], "reference": None,
                           "goal": None}  # fmt: skip
    task = getattr(res, "task", None)
    kind = getattr(task, "kind", "path")
    extra = getattr(res, "extra", None) or {}
    segs = getattr(res.path, "segments", ()) if res.path is not None else ()
    if len(segs) > 1:
        wp = getattr(res.path, "waypoints", None)
        if wp is not None:
            out["waypoints"] = np.asarray(wp, dtype=float)
        else:
            for k, seg in enumerate(segs):
                until = f" until {seg.until}" if seg.until else ""
                own = _InRegion(res.path, k)
                out["segments"].append({
                    "label": f"segment {k + 1}: {seg.path.formula}{until}",
                    "lines": zero_lines(own, view["window"]),
                    "zoom_lines": zero_lines(own, view["zoom"], 121) if view["zoom"] else [],
                })  # fmt: skip
        state = getattr(res, "state", None)
        m = state.modes_along(t) if state is not None else np.zeros(len(t), dtype=np.int64)
        out["modes"] = m[i]
        mt = res.metrics
        out["switches"] = [
            (float(ts), [float(v) for v in pt])
            for ts, pt in zip(mt.get("switch_times", []), mt.get("switch_points", []), strict=False)
        ]
    if kind in ("trajectory", "goal") and "xd" in extra:
        ref = np.column_stack([extra["xd"], extra["yd"]]).astype(float)
        lab = f"reference p_d(t): {task.formula}" if kind == "trajectory" else "planned rolls"
        out["reference"] = {"xy": ref[decimate(ref)], "label": lab}
    if kind == "goal":
        out["goal"] = [float(v) for v in task.goal.position[:2]]
    return out


def figure_data(res: Any) -> dict[str, Any]:
    """Everything the figures of a run show, as plain arrays and strings (picklable)."""
    mt = res.metrics
    formula = mt.get("formula") or (res.path.formula if res.path is not None else "")
    name = mt.get("path", "")
    path_txt = f"f = {formula}" if name == formula else f"{name}, f = {formula}"
    if getattr(getattr(res, "task", None), "kind", "path") != "path":
        path_txt = name  # a trajectory or a goal: its name says it (no f)
    status = "" if res.status == "ok" else f" [{res.status} at t = {res.t_stop:.3g} s]"
    title = f"{path_txt} — {mt.get('controller', '')}, model {mt.get('model', '')}{status}"
    subtitle = [disturbance_text(mt.get("disturbance")), model_error_text(mt)]
    t = np.asarray(res.t, dtype=float)
    xy = np.asarray(res.q[:, :2], dtype=float)
    i = decimate(xy)
    d: dict[str, Any] = {
        "title": title,
        "subtitle": subtitle,
        "stop": _stop(res),
        "t_end": float(t[-1]) if t.size else 0.0,
        "path": {
            "xy": xy[i],
            "start": xy[0].tolist(),
            "end": xy[-1].tolist(),
            "t_end": float(t[-1]),
            "formula": formula,
            "view": path_view(res.path, xy),
        },
    }
    d["path"].update(_task_marks(res, t, xy, i, d["path"]["view"]))
    e = np.asarray(res.e_p, dtype=float)
    ae = np.abs(e)
    pos = ae > 0
    kind = getattr(getattr(res, "task", None), "kind", "path")
    extra = getattr(res, "extra", None) or {}
    state = getattr(res, "state", None)
    d["error"] = {
        "kind": kind,
        "e": _series(t, e),
        "abs": _series(t[pos], ae[pos]),
        "e0": float(ae[0]) if ae.size else 0.0,
        "events": [float(ev.t) for ev in state.events] if state is not None else [],
    }
    if kind == "goal" and "attitude_error_deg" in extra:
        d["error"]["attitude"] = _series(t, np.asarray(extra["attitude_error_deg"], dtype=float))
    if kind == "goal" and "e_track" in extra:
        et = np.asarray(extra["e_track"], dtype=float)
        d["error"]["track"] = _series(t[et > 0], et[et > 0])
    vel = []
    for k, cname in enumerate(res.names["vc"]):
        vname = cname[:-2]
        j = list(res.names["v"]).index(vname)
        both = np.column_stack([res.v[:, j], res.vc[:, k]])
        idx = decimate(both)
        vel.append({"name": vname, "t": t[idx], "v": both[idx, 0], "vc": both[idx, 1]})
    d["velocity"] = vel
    if res.dynamic and np.isfinite(res.tau).any():
        tau = np.asarray(res.tau, dtype=float)
        idx = decimate(tau)
        d["torque"] = {
            "names": list(res.names["inputs"]),
            "t": t[idx],
            "tau": tau[idx],
            "split": startup_split([t], [tau]),
        }
    pidx = [j for j, n in enumerate(res.state_names) if n.startswith("P_hat_")]
    if pidx:
        names = mt.get("P_names") or [res.state_names[j][6:] for j in pidx]
        P = np.asarray(res.xc[:, pidx], dtype=float)
        ip = decimate(P)
        ph: dict[str, Any] = {
            "names": list(names),
            "t": t[ip],
            "P": P[ip],
            "true": mt.get("P_true_plant"),
        }
        s = res.extra.get("s") if getattr(res, "extra", None) else None
        if s is not None:
            s = np.abs(np.asarray(s, dtype=float))
            nz = s[(s > 0) & np.isfinite(s)]
            floor = 10.0 ** (math.floor(math.log10(nz.min())) - 1) if nz.size else 1e-12
            iss = decimate(np.log10(np.maximum(s, floor)))
            ph["s"] = {"t": t[iss], "abs": np.maximum(s[iss], floor), "floor": floor,
                       "zero": bool((s == 0).any())}  # fmt: skip
        d["P_hat"] = ph
    return d


# == the drawing half (Matplotlib) =======================================================
def new_figure(w: float, h: float):
    """A bare Figure on an Agg canvas (no pyplot), ``w`` × ``h`` inches."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def warm_up() -> None:
    """Import the drawing machinery and load the fonts of every size the figures use
    (what a figure child does while its parent is still computing)."""
    with rc():
        fig = new_figure(2.0, 1.5)
        ax = add_axes(fig, 0.5, 0.4, 1.3, 0.9)
        ax.plot([1.0, 10.0], [1.0, 100.0], "o-")
        log_axis(ax)
        ax.set_xlabel("t (s)")
        ax.set_title("warm")
        for size in (8.0, 8.5, 9.5):
            fig.text(0.0, 0.0, "warm-up 0123456789 ⁰¹²³⁻", fontsize=size)
        fig.legend([ax.lines[0]], ["line"])
        png(fig)


def png(fig) -> bytes:
    """The figure as PNG bytes: drawn on its Agg canvas and encoded as RGB (the alpha
    channel of an opaque figure is redundant) at zlib level 3, which costs two thirds of
    the default level 6 for files 10 % larger."""
    from PIL import Image

    fig.canvas.draw()
    w, h = fig.canvas.get_width_height()
    img = Image.frombuffer("RGBA", (w, h), fig.canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
    buf = io.BytesIO()
    img.convert("RGB").save(buf, format="png", compress_level=3)
    return buf.getvalue()


def rc():
    """The figures' Matplotlib settings, as a context."""
    import matplotlib

    return matplotlib.rc_context(_RC)


def add_axes(fig, left: float, bottom: float, width: float, height: float, **kw):
    """Axes at a fixed place, in inches from the figure's lower-left corner."""
    from matplotlib.ticker import MaxNLocator

    w, h = fig.get_size_inches()
    ax = fig.add_axes((left / w, bottom / h, width / w, height / h), **kw)
    if "sharex" not in kw:  # at most 6 ticks an axis: ticks are most of a figure's cost
        ax.xaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
    ax.yaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
    return ax


def log_label(v: float, pos: Any = None) -> str:  # noqa: ARG001
    """A decade as ``10⁻³`` in plain Unicode (no mathtext); '' between decades."""
    if not v > 0:
        return ""
    e = math.log10(v)
    if abs(e - round(e)) > 1e-6:
        return ""
    k = int(round(e))
    if 0 <= k <= 2:
        return f"{v:g}"
    return "10" + str(k).translate(_SUP)


def log_axis(ax, which: str = "y") -> None:
    """A log scale labelled by :func:`log_label` (call after plotting: a range of less than
    two decades is labelled at 1, 2 and 5 times each decade instead), minor ticks
    unlabelled."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter, NullLocator

    axis = ax.yaxis if which == "y" else ax.xaxis
    (ax.set_yscale if which == "y" else ax.set_xscale)("log")
    lo, hi = ax.get_ylim() if which == "y" else ax.get_xlim()
    if lo > 0 and hi < 100 * lo:
        axis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0), numticks=12))
        axis.set_major_formatter(FuncFormatter(lambda v, pos=None: f"{v:.3g}"))
    else:
        axis.set_major_locator(LogLocator(base=10.0, numticks=7))
        axis.set_major_formatter(FuncFormatter(log_label))
    axis.set_minor_locator(NullLocator())
    axis.set_minor_formatter(NullFormatter())


def fit(text: str, width_in: float, size: float = 9.0) -> str:
    """``text`` shortened with '…' to fit ``width_in`` inches at ``size`` pt (an estimate
    on the generous side: 0.6 em per character; DejaVu Sans averages 0.55)."""
    n = int(width_in * 72.0 / (0.6 * size))
    return text if len(text) <= n else text[: max(n - 1, 1)] + "…"


def wrap(parts: list[str], width_in: float, size: float) -> list[str]:
    """``parts`` joined by '; ' into as few lines as fit ``width_in`` (each line fitted)."""
    n = int(width_in * 72.0 / (0.6 * size))
    lines: list[str] = []
    for p in parts:
        if lines and len(lines[-1]) + 2 + len(p) <= n:
            lines[-1] += "; " + p
        else:
            lines.append(p)
    return [fit(ln, width_in, size) for ln in lines]


#: Height (in) of one title line, and of the band above panels that have titles of their own.
TITLE_LINE = 0.21
PANEL_TITLE = 0.28


def title_height(fig_width: float, title: str, sub: list[str]) -> float:  # noqa: ARG001
    """Height (in) of the title block of :func:`titles` (with a margin below it)."""
    return 0.2 + TITLE_LINE * (1 + len(wrap(sub or [], fig_width - 0.3, 8.5)))


def legend_layout(labels: list[str], width_in: float, size: float = 8.0) -> tuple[int, float]:
    """Columns and height (in) of a legend band of ``labels`` across ``width_in``."""
    em = size / 72.0
    longest = max((len(s) for s in labels), default=1)
    entry = longest * 0.6 * em + 2.2 * em + 0.8 * em + 1.0 * em
    ncol = max(1, min(len(labels), int(width_in / entry)))
    rows = math.ceil(len(labels) / ncol)
    ncol = math.ceil(len(labels) / rows)  # balanced: no column of one entry
    return ncol, rows * 1.45 * em + 0.12


def legend_below(fig, handles: list, labels: list[str], height_in: float, ncol: int) -> Any:
    """A legend band centred at the bottom of the figure, ``height_in`` tall."""
    h = fig.get_size_inches()[1]
    return fig.legend(
        handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.04 / h), ncol=ncol,
        handlelength=2.2, columnspacing=1.0, borderaxespad=0.0, borderpad=0.2,
    )  # fmt: skip


def titles(fig, title: str, sub: list[str] | None = None) -> None:
    """A centred title line at the top and the ``sub`` parts wrapped below it."""
    w, h = fig.get_size_inches()
    fig.text(0.5, 1 - 0.08 / h, fit(title, w - 0.3, 9.5), ha="center", va="top", fontsize=9.5)
    for k, line in enumerate(wrap(sub or [], w - 0.3, 8.5)):
        fig.text(0.5, 1 - (0.08 + TITLE_LINE * (k + 1)) / h, line, ha="center", va="top",
                 fontsize=8.5, color="0.25")  # fmt: skip


def legend_handle(**kw):
    """A legend entry's line or marker (drawn in the legend only)."""
    from matplotlib.lines import Line2D

    return Line2D([], [], **kw)


def square_limits(ax, window, width_in: float, height_in: float) -> None:
    """Equal scales on x and y: ``window`` widened to the panel's aspect ratio."""
    x0, x1, y0, y1 = window
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    hx, hy = 0.5 * (x1 - x0), 0.5 * (y1 - y0)
    ratio = height_in / width_in
    if hy < hx * ratio:
        hy = hx * ratio
    else:
        hx = hy / ratio
    ax.set_xlim(cx - hx, cx + hx)
    ax.set_ylim(cy - hy, cy + hy)


def _seg_style(j: int) -> dict[str, Any]:
    """Segment j's curve: dashed, in the colour its part of the trace has."""
    return {"color": SEG_COLORS[j % len(SEG_COLORS)], "ls": "--", "lw": 1.1, "alpha": 0.7}


def _draw_path(d: dict[str, Any]):
    p = d["path"]
    view = p["view"]
    zoom = view["zoom"] is not None
    side = 4.2
    segs, modes = p.get("segments", []), p.get("modes")
    labels = [] if (segs or "waypoints" in p) else [fit(f"path f = 0: {p['formula']}", 5.5, 8)]
    labels += [fit(sg["label"], 5.5, 8) for sg in segs]
    if "waypoints" in p:
        labels.append("waypoints (polyline)")
    if modes is None:
        labels.append("robot (x, y)")
    else:
        labels += [f"robot on segment {int(k) + 1}" for k in np.unique(modes)]
    labels.append(f"start ({p['start'][0]:.3g}, {p['start'][1]:.3g})")
    stop = d["stop"]
    labels.append(
        f"stop: {stop['status']} at t = {stop['t']:.3g} s"
        if stop
        else f"end, t = {p['t_end']:.3g} s"
    )
    if p.get("switches"):
        labels.append("switch (its time beside it)")
    if p.get("reference"):
        labels.append(fit(p["reference"]["label"], 5.5, 8))
    if p.get("goal"):
        labels.append(f"goal ({p['goal'][0]:g}, {p['goal'][1]:g})")
    if zoom:
        labels.append("zoom window (right)")
    width = 0.8 + side + (0.8 + side if zoom else 0.0) + 0.35
    ncol, band = legend_layout(labels, width - 0.4)
    top = title_height(width, d["title"], d["subtitle"]) + PANEL_TITLE
    height = top + side + 0.5 + band
    fig = new_figure(width, height)
    titles(fig, d["title"], d["subtitle"])
    bottom = band + 0.5
    panels = [(add_axes(fig, 0.8, bottom, side, side), view["window"], view["lines"], "lines")]
    if zoom:
        panels.append((add_axes(fig, 0.8 + side + 0.8, bottom, side, side), view["zoom"],
                       view["zoom_lines"], "zoom_lines"))  # fmt: skip
    xy = p["xy"]
    pieces = bool(segs) or "waypoints" in p  # drawn piece by piece instead of as one f
    for k, (ax, window, lines, which) in enumerate(panels):
        for seg in [] if pieces else lines:
            ax.plot(seg[:, 0], seg[:, 1], **PATH_STYLE)
        for j, sg in enumerate(segs):
            for ln in sg[which]:
                ax.plot(ln[:, 0], ln[:, 1], **_seg_style(j))
        if "waypoints" in p:
            w = p["waypoints"]
            ax.plot(w[:, 0], w[:, 1], marker="D", ms=4, **PATH_STYLE)
        if p.get("reference"):
            r = p["reference"]["xy"]
            ax.plot(r[:, 0], r[:, 1], **PATH_STYLE)
        if modes is None:
            ax.plot(xy[:, 0], xy[:, 1], color=COLORS[0], lw=1.6)
        else:
            for m in np.unique(modes):
                sel = np.flatnonzero(modes == m)
                lo, hi = sel[0], min(sel[-1] + 2, len(xy))  # join the pieces of the trace
                ax.plot(
                    xy[lo:hi, 0], xy[lo:hi, 1], color=SEG_COLORS[int(m) % len(SEG_COLORS)], lw=1.6
                )
        for ts, pt in p.get("switches", []):
            ax.plot(*pt, "X", color="k", ms=8)
            ax.annotate(f"t = {ts:.4g} s", pt, textcoords="offset points", xytext=(6, -12),
                        fontsize=7)  # fmt: skip
        if p.get("goal"):
            ax.plot(*p["goal"], "*", color=COLORS[1], ms=14)
        ax.plot(*p["start"], "o", color=COLORS[2], ms=7)
        if stop:
            ax.plot(*p["end"], "x", color=COLORS[3], ms=9, mew=2.2)
        else:
            ax.plot(*p["end"], "s", color=COLORS[3], ms=6)
        square_limits(ax, window, side, side)
        ax.set_xlabel("x (m)")
        if k == 0:
            ax.set_ylabel("y (m)")
        ax.set_title("the path near the run" if k == 0 else "zoom on the run")
    if zoom:
        from matplotlib.patches import Rectangle

        z = view["zoom"]
        panels[0][0].add_patch(
            Rectangle((z[0], z[2]), z[1] - z[0], z[3] - z[2], fill=False, ec="k", lw=0.9, ls=":")
        )
    handles = [] if (segs or "waypoints" in p) else [legend_handle(**PATH_STYLE)]
    handles += [legend_handle(**_seg_style(j)) for j in range(len(segs))]
    if "waypoints" in p:
        handles.append(legend_handle(marker="D", ms=4, **PATH_STYLE))
    if modes is None:
        handles.append(legend_handle(color=COLORS[0], lw=1.6))
    else:
        handles += [legend_handle(color=SEG_COLORS[int(m) % len(SEG_COLORS)], lw=1.6)
                    for m in np.unique(modes)]  # fmt: skip
    handles.append(legend_handle(marker="o", color=COLORS[2], ms=7, ls=""))
    handles += [
        legend_handle(marker="x", color=COLORS[3], ms=9, mew=2.2, ls="")
        if stop
        else legend_handle(marker="s", color=COLORS[3], ms=6, ls=""),
    ]
    if p.get("switches"):
        handles.append(legend_handle(marker="X", color="k", ms=8, ls=""))
    if p.get("reference"):
        handles.append(legend_handle(**PATH_STYLE))
    if p.get("goal"):
        handles.append(legend_handle(marker="*", color=COLORS[1], ms=14, ls=""))
    if zoom:
        from matplotlib.patches import Patch

        handles.append(Patch(fill=False, ec="k", lw=0.9, ls=":"))
    legend_below(fig, handles, labels, band, ncol)
    return fig


def _stacked(n: int, width: float, band: float, panel_h: float, top: float):
    """A figure with ``n`` panels stacked on a shared time axis (x labels at the bottom)."""
    gap = 0.15
    height = top + n * panel_h + (n - 1) * gap + 0.5 + band
    fig = new_figure(width, height)
    axes = []
    for k in range(n):
        b = band + 0.5 + (n - 1 - k) * (panel_h + gap)
        ax = add_axes(fig, 0.85, b, width - 0.85 - 0.3, panel_h, sharex=axes[0] if axes else None)
        if k < n - 1:
            ax.tick_params(labelbottom=False)
        axes.append(ax)
    axes[-1].set_xlabel("t (s)")
    return fig, axes


def _stop_label(stop: dict[str, Any]) -> str:
    return f"× run stopped: {stop['status']} at t = {stop['t']:.3g} s"


def _mark_stop(ax, t: np.ndarray, y: np.ndarray, color: str) -> None:
    if len(t):
        ax.plot(t[-1], y[-1], "x", color=color, ms=8, mew=2)


_ERROR_LABELS = {  # what e_p is for each task (docs/tracking.md)
    "path": ("e_p = f(x, y)", "e_p (units of f)", "|e_p| (log)", "|e_p|"),
    "trajectory": ("|p - p_d| (m)", "|p - p_d| (m)", "|p - p_d| (log)", "|p - p_d| (m)"),
    "goal": ("distance to the goal (m)", "distance (m)", "distance (log)", "distance (m)"),
}


def _draw_error(d: dict[str, Any]):
    er = d["error"]
    lab, ylab1, lab2, ylab2 = _ERROR_LABELS.get(er.get("kind", "path"), _ERROR_LABELS["path"])
    labels = [lab, lab2]
    if er["e0"] > 0:
        labels.append("1 % of the initial value")
    if er.get("track"):
        labels.append("|p - p_d| to the planned rolls (m, log)")
    if er.get("attitude"):
        labels.append("attitude error (deg)")
    if er.get("events"):
        labels.append("switch or re-plan")
    stop = d["stop"]
    if stop:
        labels.append(_stop_label(stop))
    ncol, band = legend_layout(labels, 6.0)
    n_panels = 3 if er.get("attitude") else 2
    top = title_height(6.4, d["title"], d["subtitle"])
    fig, axes = _stacked(n_panels, 6.4, band, 1.95, top)
    ax1, ax2 = axes[:2]
    titles(fig, d["title"], d["subtitle"])
    t, e = er["e"]
    ax1.plot(t, e, color=COLORS[0])
    ax1.set_ylabel(ylab1)
    ta, ae = er["abs"]
    ax2.plot(ta, ae, color=COLORS[1])
    if len(ae):
        log_axis(ax2)
    else:  # a run on the path from start to end: nothing to show on a log scale
        ax2.text(0.5, 0.5, "e_p = 0 exactly at every sample", transform=ax2.transAxes,
                 ha="center", va="center")  # fmt: skip
        ax2.set_yticks([])
    handles = [legend_handle(color=COLORS[0]), legend_handle(color=COLORS[1])]
    if er["e0"] > 0:
        ax2.axhline(0.01 * er["e0"], color="0.3", ls=":", lw=1.2)
        handles.append(legend_handle(color="0.3", ls=":", lw=1.2))
    if er.get("track"):
        ax2.plot(*er["track"], color=COLORS[2], lw=0.9)
        handles.append(legend_handle(color=COLORS[2], lw=0.9))
    if er.get("attitude"):
        axes[2].plot(*er["attitude"], color=COLORS[4])
        axes[2].set_ylabel("attitude (deg)")
        handles.append(legend_handle(color=COLORS[4]))
    if er.get("events"):
        for ax in axes:
            for te in er["events"]:
                ax.axvline(te, color="0.5", ls="--", lw=0.8)
        handles.append(legend_handle(color="0.5", ls="--", lw=0.8))
    ax2.set_ylabel(ylab2)
    if stop:
        _mark_stop(ax1, t, e, "k")
        _mark_stop(ax2, ta, ae, "k")
        handles.append(legend_handle(marker="x", color="k", ms=8, mew=2, ls=""))
    legend_below(fig, handles, labels, band, ncol)
    return fig


def _draw_velocity(d: dict[str, Any]):
    vel = d["velocity"]
    labels = ["measured v", "commanded v_c (the law, Eq. 26)"]
    stop = d["stop"]
    if stop:
        labels.append(_stop_label(stop))
    ncol, band = legend_layout(labels, 6.0)
    top = title_height(6.4, d["title"], d["subtitle"])
    fig, axes = _stacked(len(vel), 6.4, band, 1.95, top)
    titles(fig, d["title"], d["subtitle"])
    for ax, v in zip(axes, vel, strict=True):
        ax.plot(v["t"], v["v"], color=COLORS[0], lw=2.2)
        ax.plot(v["t"], v["vc"], color=COLORS[1], ls="--", lw=1.4)
        ax.set_ylabel(f"{v['name']} (rad/s)")
        if stop:
            _mark_stop(ax, v["t"], v["v"], "k")
    handles = [
        legend_handle(color=COLORS[0], lw=2.2),
        legend_handle(color=COLORS[1], ls="--", lw=1.4),
    ]
    if stop:
        handles.append(legend_handle(marker="x", color="k", ms=8, mew=2, ls=""))
    legend_below(fig, handles, labels, band, ncol)
    return fig


def tau_style(j: int) -> dict[str, Any]:
    """τ1 solid and wide, τ2 dashed on top, further inputs dash-dot/dotted."""
    ls, lw = STYLES[j % len(STYLES)]
    return {"ls": ls, "lw": lw}


def _draw_torque(d: dict[str, Any]):
    tq = d["torque"]
    split = tq["split"]
    stop = d["stop"]
    labels = [str(n) for n in tq["names"]]
    if stop:
        labels.append(_stop_label(stop))
    main_w, side_w = 5.25, 2.3
    width = 0.85 + main_w + (0.75 + side_w if split else 0.0) + 0.35
    ncol, band = legend_layout(labels, width - 0.4)
    panel_h = 3.0
    height = title_height(width, d["title"], d["subtitle"]) + PANEL_TITLE + panel_h + 0.5 + band
    fig = new_figure(width, height)
    titles(fig, d["title"], d["subtitle"])
    bottom = band + 0.5
    ax = add_axes(fig, 0.85, bottom, main_w, panel_h)
    axes = [ax]
    if split:
        axes.append(add_axes(fig, 0.85 + main_w + 0.75, bottom, side_w, panel_h))
    t, tau = tq["t"], tq["tau"]
    handles = []
    for j in range(tau.shape[1]):
        st = tau_style(j)
        for k, a in enumerate(axes):
            # the start-up panel shows the samples themselves (a spike may be one sample)
            a.plot(t, tau[:, j], color=COLORS[j % len(COLORS)],
                   marker="." if k and split["marks"] else None, ms=6, **st)  # fmt: skip
            if stop:
                _mark_stop(a, t, tau[:, j], "k")
        handles.append(legend_handle(color=COLORS[j % len(COLORS)], **st))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tau (N m)")
    if split:
        startup_titles(ax, axes[1], split, "whole run", fontsize=8.5)
    else:
        ax.set_title("whole run")
    if stop:
        handles.append(legend_handle(marker="x", color="k", ms=8, mew=2, ls=""))
    legend_below(fig, handles, labels, band, ncol)
    return fig


def startup_titles(ax, side, split: dict[str, Any], what: str, **kw) -> None:
    """A torque panel clipped to the range after the start-up, and the start-up panel
    beside it at full scale (:func:`startup_split`), with titles that say so."""
    ax.set_ylim(*split["ylim"])
    ax.set_title(f"{what}; the start-up (peak {split['peak']:.3g} N m) is clipped here")
    side.set_xlim(0.0, split["t_window"])
    side.set_xlabel("t (s)")
    dots = "; dots: samples" if split["marks"] else ""
    side.set_title(f"start-up: first {split['t_window']:.3g} s at full scale{dots}", **kw)


def _draw_p_hat(d: dict[str, Any]):
    ph = d["P_hat"]
    names, true = ph["names"], ph["true"]
    labels, handles = [], []
    for k, n in enumerate(names):
        ls, lw = STYLES[k % len(STYLES)]
        labels.append(f"P_hat {n}")
        handles.append(legend_handle(color=COLORS[k], ls=ls, lw=lw))
        if true is not None:
            labels.append(f"true {n} (plant)")
            handles.append(legend_handle(color=COLORS[k], ls=":", lw=1.2))
    s = ph.get("s")
    if s is not None:
        for j in range(s["abs"].shape[1]):
            zero = s["zero"] and bool(np.any(s["abs"][:, j] <= s["floor"]))
            labels.append(
                f"|s{j + 1}|" + (f" (s = 0 exactly drawn at {s['floor']:.0e})" if zero else "")
            )
            handles.append(legend_handle(color=COLORS[4 + j], ls=STYLES[j][0], lw=STYLES[j][1]))
    stop = d["stop"]
    if stop:
        labels.append(_stop_label(stop))
        handles.append(legend_handle(marker="x", color="k", ms=8, mew=2, ls=""))
    ncol, band = legend_layout(labels, 6.0)
    top = title_height(6.4, d["title"], d["subtitle"])
    fig, axes = _stacked(2 if s is not None else 1, 6.4, band, 2.1, top)
    titles(fig, d["title"], d["subtitle"])
    ax = axes[0]
    t, P = ph["t"], ph["P"]
    for k in range(P.shape[1]):
        ls, lw = STYLES[k % len(STYLES)]
        ax.plot(t, P[:, k], color=COLORS[k], ls=ls, lw=lw)
        if true is not None:
            ax.axhline(true[k], color=COLORS[k], ls=":", lw=1.0)
        if stop:
            _mark_stop(ax, t, P[:, k], "k")
    ax.set_ylabel("P (kg m^2)")
    if s is not None:
        ax2 = axes[1]
        for j in range(s["abs"].shape[1]):
            ax2.plot(s["t"], s["abs"][:, j], color=COLORS[4 + j], ls=STYLES[j][0], lw=STYLES[j][1])
        log_axis(ax2)
        ax2.set_ylabel("sliding variable |s| (rad/s)")
    legend_below(fig, handles, labels, band, ncol)
    return fig


_DRAW = {
    "path.png": _draw_path,
    "error.png": _draw_error,
    "velocity.png": _draw_velocity,
    "torque.png": _draw_torque,
    "P_hat.png": _draw_p_hat,
}
_NEEDS = {"torque.png": "torque", "P_hat.png": "P_hat"}


def figure_names(d: dict[str, Any]) -> list[str]:
    """The figures the data ``d`` make (no torque figure for a kinematic run, P_hat only
    for the SMC)."""
    return [n for n in FIGURES if _NEEDS.get(n, "path") in d]


def draw_run(d: dict[str, Any], names: list[str] | None = None) -> dict[str, Any]:
    """The figures of a run from :func:`figure_data`, by file name (Matplotlib Figures)."""
    with rc():
        return {n: _DRAW[n](d) for n in (names or figure_names(d))}


def render_run(d: dict[str, Any], names: list[str] | None = None) -> dict[str, bytes]:
    """The figures of a run from :func:`figure_data`, as PNG bytes by file name."""
    with rc():
        return {n: png(_DRAW[n](d)) for n in (names or figure_names(d))}


def render_plots(res: Any) -> dict[str, bytes]:
    """The figures of a run as PNG bytes, by file name (no torque figure if kinematic)."""
    return render_run(figure_data(res))


# == sweep figures ========================================================================
def sample_stats(v: np.ndarray) -> dict[str, float]:
    """What the histogram's bins need of one sample: the range, quartiles and size of its
    finite values."""
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"lo": math.inf, "hi": -math.inf, "q25": math.nan, "q75": math.nan, "m": 0}
    q25, q75 = np.percentile(v, [25, 75])
    return {"lo": float(v.min()), "hi": float(v.max()), "q25": float(q25), "q75": float(q75),
            "m": int(v.size)}  # fmt: skip


def hist_bins(samples: list[np.ndarray], n_max: int = 30) -> tuple[np.ndarray, bool]:
    """Common histogram edges for several samples, from the data (:func:`bins_from_stats`)."""
    return bins_from_stats([sample_stats(v) for v in samples], n_max)


def bins_from_stats(stats: list[dict[str, float]], n_max: int = 30) -> tuple[np.ndarray, bool]:
    """Common histogram edges for several samples, from each one's range and quartiles
    (what a streamed sweep knows without its records in memory).

    Log-spaced where the values span more than two decades, linear otherwise.  The bin
    width is the finest that any one sample asks for by the Freedman-Diaconis rule (so
    that two clusters far apart do not widen each other's bins), but at least
    1/``n_max`` of the range.  A sample whose values all lie within a hair of each other
    (SMC errors within 1e-9) still gets a visible bar: the range is never narrower than
    2 % of the values' magnitude (0.3 decade on a log scale).

    Returns
    -------
    (edges, log)
    """
    seen = [st for st in stats if st["m"]]
    if not seen:
        return np.linspace(0.0, 1.0, 11), False
    lo_v, hi_v = min(st["lo"] for st in seen), max(st["hi"] for st in seen)
    log = lo_v > 0 and hi_v > 100 * lo_v

    def w(x: float) -> float:
        return math.log10(x) if log else x

    lo, hi = w(lo_v), w(hi_v)
    mag = 1.0 if log else max(abs(lo), abs(hi), 1e-300)
    min_width = 0.3 if log else 0.02 * mag
    if hi - lo < min_width:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * min_width, mid + 0.5 * min_width
    width = hi - lo
    for st in seen:
        if st["m"] < 2:
            continue
        q25, q75 = st["q25"], st["q75"]
        if np.isfinite(q25) and np.isfinite(q75) and q75 > q25:
            width = min(width, 2 * (w(q75) - w(q25)) * st["m"] ** (-1 / 3))
        elif st["hi"] > st["lo"]:
            width = min(width, (w(st["hi"]) - w(st["lo"])) / math.sqrt(st["m"]))
        else:  # all equal: as fine as allowed
            width = 0.0
    n = int(math.ceil((hi - lo) / max(width, (hi - lo) / n_max)))
    n = min(max(n, 5), n_max)
    edges = np.linspace(lo, hi, n + 1)
    return (10.0**edges if log else edges), log


def sweep_bins(tallies: list[Any], quants: list[dict[str, float] | None]):
    """:func:`bins_from_stats` from a sweep's streamed counts
    (:class:`bhq.engine.sweep.statistics.Tally`) and the quartiles of its ``ok`` robots."""
    stats = []
    for t, q in zip(tallies, quants, strict=True):
        q = q or {}
        stats.append({"lo": t.lo, "hi": t.hi, "q25": q.get("0.25", math.nan),
                      "q75": q.get("0.75", math.nan), "m": t.finite})  # fmt: skip
    return bins_from_stats(stats)


def sweep_data(
    records: list[dict[str, Any]] | None,
    summary: dict[str, Any],
    hist: tuple[np.ndarray, bool, dict[str, np.ndarray]] | None = None,
) -> dict[str, Any]:
    """What the sweep figures show (plain data).

    ``hist`` = (edges, log, counts by controller) of the finite final |e_p| when the
    records are not in memory (a streamed sweep counts them chunk by chunk); otherwise
    they come from ``records``.
    """
    if hist is None:
        es = {
            c: np.array([r["final_abs_e_p"] for r in records or [] if r["controller"] == c])
            for c in summary["controllers"]
        }
        edges, log = hist_bins(list(es.values()))
        hist = (edges, log, {c: np.histogram(e[np.isfinite(e)], bins=edges)[0]
                             for c, e in es.items()})  # fmt: skip
    edges, log, counts = hist
    ctrl = {}
    for c, d in summary["controllers"].items():
        by = d["by_amplitude"]
        n = d.get("n", sum(x["n"] for x in by))
        st = d.get("status_counts", {"ok": n})
        ctrl[c] = {
            "a": np.array([x["amplitude"] for x in by], dtype=float),
            "rate": np.array([np.nan if x["rate"] is None else x["rate"] for x in by]),
            "ci": np.array([x["ci95"] for x in by], dtype=float).reshape(-1, 2),
            "n_each": [x["n"] for x in by],
            "counts": np.asarray(counts[c]),
            "bad": n - int(np.sum(counts[c])),
            "n_ok": st.get("ok", 0),
            "n": n,
        }
    what = summary.get("trajectory") or summary.get("goal") or summary["path"]
    title = f"{what}, model {summary['model']}, n = {summary['n']} robots per controller"
    if summary.get("t_end") is not None:
        title += f", t_end = {summary['t_end']:g} s"
    return {"title": title, "controllers": ctrl, "edges": edges, "log": log}


def _draw_success(d: dict[str, Any]):
    labels = [f"{c} (95 % Wilson interval)" for c in d["controllers"]]
    ncol, band = legend_layout(labels, 6.0)
    width, panel_h = 6.4, 3.3
    fig = new_figure(width, title_height(width, d["title"], []) + panel_h + 0.5 + band)
    titles(fig, d["title"])
    ax = add_axes(fig, 0.85, band + 0.5, width - 1.15, panel_h)
    amps = np.concatenate([c["a"] for c in d["controllers"].values()])
    spread = float(amps.max() - amps.min()) if amps.size else 0.0
    k = len(d["controllers"])
    handles = []
    for i, (_, c) in enumerate(d["controllers"].items()):
        dx = (i - 0.5 * (k - 1)) * 0.012 * (spread or 1.0)  # side by side, not on top
        r, ci = c["rate"], c["ci"]
        h = ax.errorbar(c["a"] + dx, r, yerr=[r - ci[:, 0], ci[:, 1] - r], marker="o", ms=5,
                        capsize=3, color=COLORS[i], lw=1.4)  # fmt: skip
        handles.append(h)
    ax.set_xlabel("disturbance amplitude a (N m), d = a sin(omega t) on every input")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.04, 1.04)
    legend_below(fig, handles, labels, band, ncol)
    return fig


def _draw_hist(d: dict[str, Any]):
    ctrl = d["controllers"]
    edges, log = d["edges"], d["log"]
    labels = []
    for c, v in ctrl.items():
        bad = v["bad"]
        extra = f"; {v['n'] - v['n_ok']} stopped early" if v["n"] - v["n_ok"] else ""
        extra += f"; {bad} without a finite value (not shown)" if bad else ""
        labels.append(f"{c}: {v['n']} robots{extra}")
    ncol, band = legend_layout(labels, 6.0)
    width, panel_h = 6.4, 3.3
    sub = [d["title"]]
    title = "final path error |e_p(t_stop)| of every robot"
    fig = new_figure(width, title_height(width, title, sub) + panel_h + 0.5 + band)
    titles(fig, title, sub)
    ax = add_axes(fig, 0.85, band + 0.5, width - 1.15, panel_h)
    handles = []
    for i, v in enumerate(ctrl.values()):
        # the bars matplotlib's hist(data, bins=edges) draws, from the counts
        _, _, patches = ax.hist(edges[:-1], bins=edges, weights=v["counts"], color=COLORS[i],
                                alpha=0.55, ec=COLORS[i], lw=1.0)  # fmt: skip
        handles.append(patches[0] if len(patches) else legend_handle(color=COLORS[i]))
    if log:
        log_axis(ax, "x")
    ax.set_xlim(edges[0], edges[-1])
    ax.set_xlabel("|e_p(t_stop)| (units of f)" + (", log scale" if log else ""))
    ax.set_ylabel("robots")
    legend_below(fig, handles, labels, band, ncol)
    return fig


def draw_sweep(d: dict[str, Any]) -> dict[str, Any]:
    """The sweep figures from :func:`sweep_data` (Matplotlib Figures by file name)."""
    with rc():
        return {
            "success_vs_amplitude.png": _draw_success(d),
            "final_error_hist.png": _draw_hist(d),
        }


def sweep_figures(
    records: list[dict[str, Any]] | None,
    summary: dict[str, Any],
    hist: tuple[np.ndarray, bool, dict[str, np.ndarray]] | None = None,
) -> dict[str, bytes]:
    """``success_vs_amplitude.png`` and ``final_error_hist.png`` of a sweep, as PNG bytes
    (``hist`` as in :func:`sweep_data`)."""
    figs = draw_sweep(sweep_data(records, summary, hist))
    with rc():
        return {name: png(fig) for name, fig in figs.items()}
