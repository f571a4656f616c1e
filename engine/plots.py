"""Figures of a run, like the paper's Figs. 5-8: PNG files rendered with Matplotlib's Agg.

Matplotlib is imported lazily (inside :func:`render_plots`) and without ``pyplot``
(a bare :class:`~matplotlib.figure.Figure` on an Agg canvas): it is the slowest
import of a run and no GUI backend is ever needed.  Files are written atomically by
:func:`bhq.engine.rundir.write_run`.

Figures
-------
``path.png``
    The robot's (x, y) in the plane, the reference curve f(x, y) = 0 (the zero contour
    of f over the plot window) and the start marked.  A path made of pieces: each
    segment's curve in its own colour (a polyline: its waypoints), the trace coloured by
    the segment followed, and the switch points marked; a trajectory: the reference
    p_d(t) over the run; a goal: the goal, the planned rolls and the trace.
``error.png``
    e_p(t) = f(x, y) (Eq. 20), with |e_p| on a log scale in a second panel (a trajectory:
    the position error |p − p_d|; a goal: the distance to the goal and the attitude error);
    switch times and re-plans as vertical lines.
``velocity.png``
    v = [β̇, φ̇] against v_c = [β̇_c, C] (Eq. 26).
``torque.png``
    τ(t) (dynamic controllers only).
``P_hat.png``
    The adaptive controller's estimate P̂(t) (Eq. 51) against the plant's true P
    (dashed), and the sliding variable s(t) (Eq. 41) on a log scale (SMC only).
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np

__all__ = ["render_plots", "sweep_figures", "FIGURES"]

#: File names of the figures.
FIGURES = ("path.png", "error.png", "velocity.png", "torque.png", "P_hat.png")
_DPI = 100


def _new_figure(w: float = 6.4, h: float = 4.8):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    # No constrained layout: it costs ~50 ms a figure; fixed margins suffice here.
    fig = Figure(figsize=(w, h), dpi=_DPI)
    fig.subplots_adjust(left=0.13, right=0.97, bottom=0.1, top=0.93, hspace=0.12)
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    return buf.getvalue()


def _title(res: Any) -> str:
    mt = res.metrics
    name = mt.get("path", "")
    ctrl = mt.get("controller", "")
    model = mt.get("model", "")
    st = "" if res.status == "ok" else f" [{res.status} at t = {res.t_stop:.3g} s]"
    return f"{name} — {ctrl}, model {model}{st}"


def _path_figure(res: Any) -> bytes:
    x, y = res.q[:, 0], res.q[:, 1]
    fig = _new_figure(6.4, 6.0)
    ax = fig.add_subplot()
    # Window: the trajectory with a margin, so the reference curve is seen around it.
    xmin, xmax, ymin, ymax = x.min(), x.max(), y.min(), y.max()
    span = max(xmax - xmin, ymax - ymin, 1.0)
    cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
    half = 0.6 * span + 0.5
    X, Y = np.meshgrid(
        np.linspace(cx - half, cx + half, 241), np.linspace(cy - half, cy + half, 241)
    )
    kind = getattr(res.task, "kind", "path")
    segs = res.path.segments if res.path is not None else ()
    if res.path is not None and len(segs) > 1:
        _segments_on(ax, res, X, Y)
    elif res.path is not None:
        with np.errstate(all="ignore"):
            F = res.path.f(np.stack([X, Y], axis=-1))
        if np.isfinite(F).any() and np.nanmin(F) < 0 < np.nanmax(F):
            ax.contour(X, Y, F, levels=[0.0], colors="tab:gray", linestyles="--", linewidths=1.2)
            ax.plot([], [], "--", color="tab:gray", label=f"path f = 0: {res.path.formula}")
    if kind in ("trajectory", "goal") and "xd" in res.extra:
        lab = f"reference p_d(t): {res.task.formula}" if kind == "trajectory" else "planned rolls"
        ax.plot(res.extra["xd"], res.extra["yd"], "--", color="tab:gray", lw=1.2, label=lab)
    if kind == "goal":
        g = res.task.goal.position
        ax.plot(g[0], g[1], "*", color="tab:orange", ms=14, label=f"goal ({g[0]:g}, {g[1]:g})")
    if len(segs) <= 1:
        ax.plot(x, y, color="tab:blue", lw=1.5, label="robot (x, y)")
    ax.plot(x[0], y[0], "o", color="tab:green", ms=7, label=f"start ({x[0]:g}, {y[0]:g})")
    ax.plot(x[-1], y[-1], "s", color="tab:red", ms=6, label=f"end, t = {res.t[-1]:.3g} s")
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)  # "best" scans the data: slow
    ax.set_title(_title(res), fontsize=10)
    return _png(fig)


_SEG_COLOURS = ("tab:blue", "tab:purple", "tab:brown", "tab:olive", "tab:cyan", "tab:pink")


def _segments_on(ax, res: Any, X: np.ndarray, Y: np.ndarray) -> None:
    """A path made of pieces: its segments, the trace by segment, the switch points."""
    segs = res.path.segments
    wp = getattr(res.path, "waypoints", None)
    if wp is not None:
        ax.plot(wp[:, 0], wp[:, 1], "--", color="tab:gray", lw=1.2, label="waypoints (polyline)")
        ax.plot(wp[:, 0], wp[:, 1], "D", color="tab:gray", ms=5)
    else:
        for i, seg in enumerate(segs):
            with np.errstate(all="ignore"):
                F = seg.path.f(np.stack([X, Y], axis=-1))
            c = _SEG_COLOURS[i % len(_SEG_COLOURS)]
            if np.isfinite(F).any() and np.nanmin(F) < 0 < np.nanmax(F):
                ax.contour(X, Y, F, levels=[0.0], colors=c, linestyles="--", linewidths=1.0,
                           alpha=0.6)  # fmt: skip
            until = f" until {seg.until}" if seg.until else ""
            ax.plot(
                [],
                [],
                "--",
                color=c,
                alpha=0.6,
                label=f"segment {i + 1}: {seg.path.formula}{until}",
            )
    m = res.state.modes_along(res.t) if res.state is not None else np.zeros(len(res.t), int)
    for i in np.unique(m):
        sel = np.flatnonzero(m == i)
        lo, hi = sel[0], min(sel[-1] + 2, len(res.t))  # join the pieces of the trace
        c = _SEG_COLOURS[int(i) % len(_SEG_COLOURS)]
        ax.plot(res.q[lo:hi, 0], res.q[lo:hi, 1], color=c, lw=1.5,
                label=f"robot on segment {int(i) + 1}")  # fmt: skip
    for k, (ts, pt) in enumerate(
        zip(res.metrics.get("switch_times", []), res.metrics.get("switch_points", []), strict=False)
    ):
        ax.plot(pt[0], pt[1], "X", color="black", ms=8, label="switch" if k == 0 else None)
        ax.annotate(f"t = {ts:.4g} s", (pt[0], pt[1]), textcoords="offset points", xytext=(6, -12),
                    fontsize=7)  # fmt: skip


_ERROR_LABELS = {
    "path": "e_p = f(x, y)",
    "trajectory": "|p - p_d| (m)",
    "goal": "distance to goal (m)",
}


def _error_figure(res: Any) -> bytes:
    fig = _new_figure(6.4, 5.6)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    kind = getattr(res.task, "kind", "path")
    ax1.plot(res.t, res.e_p, color="tab:blue")
    ax1.set_ylabel(_ERROR_LABELS.get(kind, "e_p"))
    ax1.grid(True, alpha=0.3)
    if kind == "goal" and "attitude_error_deg" in res.extra:
        fig.subplots_adjust(right=0.86)
        axa = ax1.twinx()
        axa.plot(res.t, res.extra["attitude_error_deg"], color="tab:orange", lw=1.0)
        axa.set_ylabel("attitude error (deg)", color="tab:orange")
    for ev in getattr(res.state, "events", []) if res.state is not None else []:
        for ax in (ax1, ax2):
            ax.axvline(ev.t, color="tab:gray", ls="--", lw=0.8)
    ax1.set_title(_title(res), fontsize=10)
    ae = np.abs(res.e_p)
    pos = ae > 0
    ax2.semilogy(
        res.t[pos], ae[pos], color="tab:blue", label="|e_p|" if kind == "path" else "error"
    )
    if kind == "goal" and "e_track" in res.extra:
        et = res.extra["e_track"]
        ax2.semilogy(res.t[et > 0], et[et > 0], color="tab:green", lw=0.8, label="|p - p_d| (m)")
    if ae[0] > 0:
        ax2.axhline(0.01 * ae[0], color="tab:gray", ls=":", label="1 % of |e_p(0)|")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("|e_p| (log)")
    ax2.grid(True, alpha=0.3)  # major lines only: minor log grid lines are slow to draw
    ax2.legend(loc="upper right", fontsize=8)
    return _png(fig)


def _velocity_figure(res: Any) -> bytes:
    fig = _new_figure(6.4, 5.6)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for ax, i, cname in ((ax1, 0, res.names["vc"][0]), (ax2, 1, res.names["vc"][1])):
        name = cname[:-2]
        j = list(res.names["v"]).index(name)
        ax.plot(res.t, res.v[:, j], color="tab:blue", label=f"{name} (v)")
        ax.plot(res.t, res.vc[:, i], color="tab:orange", ls="--", label=f"{cname} (v_c)")
        ax.set_ylabel(f"{name} (rad/s)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)  # "best" scans the data: slow
    ax1.set_title(_title(res), fontsize=10)
    ax2.set_xlabel("t (s)")
    return _png(fig)


def _torque_figure(res: Any) -> bytes:
    fig = _new_figure(6.4, 4.2)
    ax = fig.add_subplot()
    for j, name in enumerate(res.names["inputs"]):
        ax.plot(res.t, res.tau[:, j], label=name)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tau (N m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)  # "best" scans the data: slow
    ax.set_title(_title(res), fontsize=10)
    return _png(fig)


def _p_hat_figure(res: Any) -> bytes:
    idx = [j for j, n in enumerate(res.state_names) if n.startswith("P_hat_")]
    names = res.metrics.get("P_names") or [res.state_names[j][6:] for j in idx]
    P_true = res.metrics.get("P_true_plant")
    fig = _new_figure(6.4, 6.0)
    ax = fig.add_subplot(2, 1, 1)
    for k, j in enumerate(idx):
        (line,) = ax.plot(res.t, res.xc[:, j], label=f"P_hat {names[k]}")
        if P_true is not None:
            ax.axhline(P_true[k], ls="--", color=line.get_color(), lw=1, label=f"true {names[k]}")
    ax.set_ylabel("P (kg m^2)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(_title(res), fontsize=10)
    ax2 = fig.add_subplot(2, 1, 2, sharex=ax)
    s = res.extra.get("s") if getattr(res, "extra", None) else None
    if s is not None:
        for j in range(s.shape[1]):
            ax2.semilogy(res.t, np.maximum(np.abs(s[:, j]), 1e-18), label=f"|s{j + 1}|")
        ax2.legend(loc="upper right", fontsize=8)
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("|s| (rad/s)")
    ax2.grid(True, alpha=0.3)
    return _png(fig)


def render_plots(res: Any) -> dict[str, bytes]:
    """The figures of a run as PNG bytes, by file name (no torque figure if kinematic)."""
    out = {
        "path.png": _path_figure(res),
        "error.png": _error_figure(res),
        "velocity.png": _velocity_figure(res),
    }
    if res.dynamic:
        out["torque.png"] = _torque_figure(res)
    if any(n.startswith("P_hat_") for n in res.state_names):
        out["P_hat.png"] = _p_hat_figure(res)
    return out


def _bins(values: list[np.ndarray], n: int = 40) -> np.ndarray:
    """Common histogram edges for several samples, from the data.

    On log10 of the values; a sample whose values all lie within a hair of each other
    still gets a visible bar (the edges are widened to half a decade around it).
    """
    allv = (
        np.concatenate([v for v in values if v.size])
        if any(v.size for v in values)
        else np.zeros(1)
    )
    lo, hi = float(np.min(allv)), float(np.max(allv))
    if hi - lo < 0.5:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.25, mid + 0.25
    return np.linspace(lo, hi, n + 1)


def sweep_figures(records: list[dict[str, Any]], summary: dict[str, Any]) -> dict[str, bytes]:
    """``success_vs_amplitude.png`` and ``final_error_hist.png`` of a sweep, as PNG bytes."""
    out = {}
    fig = _new_figure(6.4, 4.4)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.14, top=0.92)
    ax = fig.add_subplot()
    for c, d in summary["controllers"].items():
        a = np.array([x["amplitude"] for x in d["by_amplitude"]])
        r = np.array([x["rate"] if x["rate"] is not None else np.nan for x in d["by_amplitude"]])
        ci = np.array([x["ci95"] for x in d["by_amplitude"]])
        ax.errorbar(a, r, yerr=[r - ci[:, 0], ci[:, 1] - r], marker="o", capsize=3, label=c)
    ax.set_xlabel("disturbance amplitude a (N m), d = a sin(omega t)")
    ax.set_ylabel("success rate (95 % Wilson CI)")
    ax.set_ylim(-0.02, 1.02)
    what = summary.get("trajectory") or summary.get("goal") or summary["path"]
    ax.set_title(f"{what}, model {summary['model']}, n = {summary['n']}", fontsize=10)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    out["success_vs_amplitude.png"] = _png(fig)

    fig = _new_figure(6.4, 4.4)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.14, top=0.92)
    ax = fig.add_subplot()
    logs = {}
    for c in summary["controllers"]:
        e = np.array([r["final_abs_e_p"] for r in records if r["controller"] == c], dtype=float)
        e = e[np.isfinite(e)]
        logs[c] = np.log10(np.maximum(e, 1e-300))
    edges = _bins(list(logs.values()))
    for c, lg in logs.items():
        if lg.size:
            ax.hist(lg, bins=edges, alpha=0.6, label=f"{c} ({lg.size} robots)")
    ax.set_xlabel("log10 |e_p(t_stop)| (units of f)")
    ax.set_ylabel("robots")
    ax.set_title("final path error", fontsize=10)
    ax.legend(loc="best", fontsize=8)
    out["final_error_hist.png"] = _png(fig)
    return out
