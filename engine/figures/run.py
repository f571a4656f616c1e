"""The figures of a run drawn from their data (:func:`bhq.engine.figures.data.figure_data`):
``path.png``, ``error.png``, ``velocity.png``, ``torque.png``, ``contact.png``,
``P_hat.png`` (what each shows: :mod:`bhq.engine.figures.data`), with the layout kit of
:mod:`bhq.engine.figures.kit`.

:func:`draw_run` gives Matplotlib figures (the tests measure their layout),
:func:`render_run` PNG bytes (what the figure drawers of :mod:`bhq.engine.figures.worker`
call), :func:`render_plots` both halves in this process.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bhq.engine.figures.data import figure_data, figure_names
from bhq.engine.figures.kit import (
    COLORS,
    PANEL_TITLE,
    PATH_STYLE,
    SEG_COLORS,
    STYLES,
    TITLE_LINE,
    add_axes,
    fit,
    legend_below,
    legend_handle,
    legend_layout,
    log_axis,
    log_label,
    new_figure,
    png,
    rc,
    square_limits,
    stacked,
    startup_titles,
    tau_style,
    title_height,
    title_lines,
    titles,
)

__all__ = ["draw_run", "render_run", "render_plots"]


def _seg_style(j: int) -> dict[str, Any]:
    """Segment j's curve: dashed, in the colour its part of the trace has."""
    return {"color": SEG_COLORS[j % len(SEG_COLORS)], "ls": "--", "lw": 1.1, "alpha": 0.7}


#: A trajectory's reference p_d(t) or a goal's planned rolls: black, dashed, drawn above
#: the trace (a robot on its reference would otherwise hide it).
_REF_STYLE = {"color": "k", "ls": (0, (4, 2.5)), "lw": 1.2, "zorder": 3.0}


def _seg_color(m: Any) -> str:
    """The colour of the trace where the robot follows segment ``m``."""
    return SEG_COLORS[int(m) % len(SEG_COLORS)]


def _path_legend(p: dict[str, Any], stop: dict | None, zoom: bool) -> tuple[list[str], list]:
    """The labels and handles of ``path.png``'s legend, in order: the path (as one f, its
    segments or its waypoints), the trace, start, end or stop, switches, the reference,
    the goal and the zoom frame."""
    from matplotlib.patches import Patch

    labels: list[str] = []
    handles: list = []

    def add(label: str, handle: Any) -> None:
        labels.append(label)
        handles.append(handle)

    segs, modes = p.get("segments", []), p.get("modes")
    if p.get("formula") is not None and not (segs or "waypoints" in p):
        add(fit(f"path f = 0: {p['formula']}", 5.5, 8), legend_handle(**PATH_STYLE))
    for j, sg in enumerate(segs):
        add(fit(sg["label"], 5.5, 8), legend_handle(**_seg_style(j)))
    if "waypoints" in p:
        add("waypoints (polyline)", legend_handle(marker="D", ms=4, **PATH_STYLE))
    if modes is None:
        add("robot (x, y)", legend_handle(color=COLORS[0], lw=1.6))
    for m in np.unique(modes) if modes is not None else ():
        add(f"robot on segment {int(m) + 1}", legend_handle(color=_seg_color(m), lw=1.6))
    start = f"start ({p['start'][0]:.3g}, {p['start'][1]:.3g})"
    add(start, legend_handle(marker="o", color=COLORS[2], ms=7, ls=""))
    if stop:
        add(f"stop: {stop['status']} at t = {stop['t']:.3g} s",
            legend_handle(marker="x", color=COLORS[3], ms=9, mew=2.2, ls=""))  # fmt: skip
    else:
        add(f"end, t = {p['t_end']:.3g} s", legend_handle(marker="s", color=COLORS[3], ms=6, ls=""))
    if p.get("switches"):
        add("switch (its time beside it)", legend_handle(marker="X", color="k", ms=8, ls=""))
    if p.get("reference"):
        add(fit(p["reference"]["label"], 5.5, 8), legend_handle(**_REF_STYLE))
    if p.get("goal"):
        add(f"goal ({p['goal'][0]:g}, {p['goal'][1]:g})",
            legend_handle(marker="*", color=COLORS[1], ms=14, ls=""))  # fmt: skip
    if zoom:
        add("zoom window (right)", Patch(fill=False, ec="k", lw=0.9, ls=":"))
    return labels, handles


def _path_panel(ax: Any, p: dict[str, Any], lines: list, which: str, stop: dict | None) -> None:
    """One (x, y) panel of ``path.png``: the path (``lines`` of f = 0, or the segments'
    ``which`` lines, the waypoints, the reference), the trace (coloured by the segment
    followed), the switches, the goal, the start and the end or stop."""
    segs, modes, xy = p.get("segments", []), p.get("modes"), p["xy"]
    pieces = bool(segs) or "waypoints" in p  # drawn piece by piece instead of as one f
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
        ax.plot(r[:, 0], r[:, 1], **_REF_STYLE)
    if modes is None:
        ax.plot(xy[:, 0], xy[:, 1], color=COLORS[0], lw=1.6)
    else:
        for m in np.unique(modes):
            sel = np.flatnonzero(modes == m)
            lo, hi = sel[0], min(sel[-1] + 2, len(xy))  # join the pieces of the trace
            ax.plot(xy[lo:hi, 0], xy[lo:hi, 1], color=_seg_color(m), lw=1.6)
    for ts, pt in p.get("switches", []):
        ax.plot(*pt, "X", color="k", ms=8, zorder=4.0)
        ax.annotate(f"t = {ts:.4g} s", pt, textcoords="offset points", xytext=(6, -12),
                    fontsize=7)  # fmt: skip
    if p.get("goal"):
        ax.plot(*p["goal"], "*", color=COLORS[1], ms=14)
    ax.plot(*p["start"], "o", color=COLORS[2], ms=7)
    if stop:
        ax.plot(*p["end"], "x", color=COLORS[3], ms=9, mew=2.2)
    else:
        ax.plot(*p["end"], "s", color=COLORS[3], ms=6)


def _panel_title(p: dict[str, Any]) -> str:
    """What the first (x, y) panel shows: a path near the run, a trajectory's reference or
    a goal's plan near it, or (an open loop) the run alone."""
    if p.get("formula") is not None or p.get("segments") or "waypoints" in p:
        return "the path near the run"
    if p.get("goal"):
        return "the goal and the planned rolls"
    return "the run and its reference" if p.get("reference") else "the run (x, y)"


def _draw_path(d: dict[str, Any]) -> Any:
    """``path.png``: the path near the run and, when the run is small in it, a zoom."""
    from matplotlib.patches import Rectangle

    p = d["path"]
    view = p["view"]
    zoom = view["zoom"] is not None
    side = 4.2
    stop = d["stop"]
    labels, handles = _path_legend(p, stop, zoom)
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
    for k, (ax, window, lines, which) in enumerate(panels):
        _path_panel(ax, p, lines, which, stop)
        square_limits(ax, window, side, side)
        ax.set_xlabel("x (m)")
        if k == 0:
            ax.set_ylabel("y (m)")
        ax.set_title(_panel_title(p) if k == 0 else "zoom on the run")
    if zoom:
        z = view["zoom"]
        panels[0][0].add_patch(
            Rectangle((z[0], z[2]), z[1] - z[0], z[3] - z[2], fill=False, ec="k", lw=0.9, ls=":")
        )
    legend_below(fig, handles, labels, band, ncol)
    return fig


def _stop_label(stop: dict[str, Any]) -> str:
    """The legend entry of the × where a run stopped."""
    return f"× run stopped: {stop['status']} at t = {stop['t']:.3g} s"


def _mark_stop(ax: Any, t: np.ndarray, y: np.ndarray, color: str) -> None:
    """A × on the last sample of a curve (where the run stopped)."""
    if len(t):
        ax.plot(t[-1], y[-1], "x", color=color, ms=8, mew=2)


_ERROR_LABELS = {  # what e_p is for each task (docs/tracking.md)
    "path": ("e_p = f(x, y)", "e_p (units of f)", "|e_p| (log)", "|e_p|"),
    "trajectory": ("|p - p_d| (m)", "|p - p_d| (m)", "|p - p_d| (log)", "|p - p_d| (m)"),
    "goal": ("distance to the goal (m)", "distance (m)", "distance (log)", "distance (m)"),
}


def _draw_error(d: dict[str, Any]) -> Any:
    """``error.png``: e_p, |e_p| on a log scale and, for a goal, the attitude error."""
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
    fig, axes = stacked(n_panels, 6.4, band, 1.95, top)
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


def _draw_velocity(d: dict[str, Any]) -> Any:
    """``velocity.png``: each measured velocity against the law's command (an open loop
    has no command: its velocities alone)."""
    vel = d["velocity"]
    commanded = any(v["vc"] is not None for v in vel)
    labels = ["measured v"] + (["commanded v_c (the law, Eq. 26)"] if commanded else [])
    handles = [legend_handle(color=COLORS[0], lw=2.2)]
    if commanded:
        handles.append(legend_handle(color=COLORS[1], ls="--", lw=1.4))
    stop = d["stop"]
    if stop:
        labels.append(_stop_label(stop))
        handles.append(legend_handle(marker="x", color="k", ms=8, mew=2, ls=""))
    ncol, band = legend_layout(labels, 6.0)
    top = title_height(6.4, d["title"], d["subtitle"])
    fig, axes = stacked(len(vel), 6.4, band, 1.95, top)
    titles(fig, d["title"], d["subtitle"])
    for ax, v in zip(axes, vel, strict=True):
        ax.plot(v["t"], v["v"], color=COLORS[0], lw=2.2)
        if v["vc"] is not None:
            ax.plot(v["t"], v["vc"], color=COLORS[1], ls="--", lw=1.4)
        ax.set_ylabel(f"{v['name']} (rad/s)")
        if stop:
            _mark_stop(ax, v["t"], v["v"], "k")
    legend_below(fig, handles, labels, band, ncol)
    return fig


def _draw_torque(d: dict[str, Any]) -> Any:
    """``torque.png``: the torques over the whole run, the start-up beside it if needed."""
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


def _draw_p_hat(d: dict[str, Any]) -> Any:
    """``P_hat.png``: the estimates P̂ against the true P, and |s| on a log scale."""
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
    fig, axes = stacked(2 if s is not None else 1, 6.4, band, 2.1, top)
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


#: The contact figure's sliding intervals: shaded, edged so that a short one still shows.
_SLIDE_STYLE = {"color": COLORS[3], "alpha": 0.15, "lw": 0.6, "zorder": 0.5}
#: Its friction coefficient's line (μ_s solid, μ_k dashed where it differs).
_MU_STYLE = {"color": "k", "lw": 1.1}
#: Its marks: the least N and the largest μ_req.
_MIN_N = {"marker": "v", "color": COLORS[0], "ms": 8, "mec": "k", "mew": 0.6}
_MAX_MU = {"marker": "*", "color": COLORS[2], "ms": 12, "mec": "k", "mew": 0.6}
#: A log panel of the contact figure shows at most this many decades below its top.
_DECADES = 4


def _decade(v: float) -> float:
    """The power of ten at or below ``v`` > 0."""
    return 10.0 ** math.floor(math.log10(v))


def _y_scale(ys: list) -> dict[str, Any]:
    """How a panel of non-negative curves ``ys`` is scaled: on a log axis where their
    positive values span more than two decades, from a ``floor`` (the decade of the least
    positive value, a decade lower if some are 0, but at most 10⁻⁴ below the top) at
    which the values below it are drawn; else linear from 0."""
    v = np.concatenate([np.ravel(np.asarray(y, dtype=float)) for y in ys] or [np.zeros(0)])
    v = v[np.isfinite(v)]
    pos = v[v > 0]
    if not pos.size or pos.max() <= 100.0 * pos.min():
        return {"log": False, "top": float(pos.max()) if pos.size else 1.0}
    top, least = float(pos.max()), float(pos.min())
    floor = _decade(least) / (10.0 if (v <= 0).any() else 1.0)
    floor = max(floor, _decade(top * 10.0**-_DECADES))
    return {"log": True, "top": top, "floor": floor, "clamped": bool((v < floor).any())}


def _scale_note(sc: dict[str, Any]) -> str:
    """What a panel's title says of its scale: a log axis, and the floor if values were
    raised to it."""
    if not sc["log"]:
        return ""
    floor = log_label(sc["floor"])
    return f" (log; values below {floor} drawn at {floor})" if sc["clamped"] else " (log)"


def _scaled(y: Any, sc: dict[str, Any]) -> Any:
    """The values drawn: on a log panel those below its floor at the floor."""
    return np.maximum(y, sc["floor"]) if sc["log"] else y


def _apply_scale(axes: list, sc: dict[str, Any]) -> None:
    """The panels' y axis: a log axis from just below the floor, or linear from 0."""
    for a in axes:
        if sc["log"]:
            log_axis(a)
            a.set_ylim(sc["floor"] / 1.6, sc["top"] * 2.5)
        else:
            a.set_ylim(0.0, 1.08 * sc["top"])


def _curves(axes: list, t: np.ndarray, curves: list, sc: dict, marks: bool) -> None:
    """Each (y, style, is-data) curve on every panel of a row (the start-up panel marks
    the samples of the data curves where there are few)."""
    for k, a in enumerate(axes):
        for y, st, data in curves:
            dots = {"marker": ".", "ms": 5} if k and marks and data else {}
            a.plot(t, _scaled(y, sc), **st, **dots)


def _shade(axes: list, slip: dict | None) -> None:
    """The sliding intervals, shaded on every panel of a row."""
    for iv in (slip or {}).get("intervals", []):
        for a in axes:
            a.axvspan(iv[0], iv[1], **_SLIDE_STYLE)


def _mark(axes: list, pt: list | None, sc: dict, style: dict) -> None:
    """A point (t, value) on every panel of a row whose time range has it (drawn whole
    on an edge: the largest μ_req is often at t = 0)."""
    for a in axes if pt is not None else ():
        lo, hi = a.get_xlim()
        if lo <= pt[0] <= hi:
            a.plot(pt[0], _scaled(pt[1], sc), ls="", zorder=4.0, clip_on=False, **style)


def _stop_marks(axes: list, t: np.ndarray, ys: list, sc: dict, stop: dict | None) -> None:
    """The × of a run that stopped early, on the last sample of each data curve."""
    for a in axes if stop else ():
        for y in ys:
            _mark_stop(a, t, _scaled(y, sc), "k")


def _force_curves(c: dict) -> list:
    """The force panel's (y, style, is-data) curves: N, |F_t| and, with friction, μ_k N
    (and μ_s N where it differs)."""
    N = c["N"]
    curves = [(N, {"color": COLORS[0], "lw": 1.6}, True), (c["F_t"], {"color": COLORS[1]}, True)]
    if c["mu_s"] is not None:
        curves.append((c["mu_k"] * N, {"color": COLORS[1], "ls": "--", "lw": 1.0}, False))
        if c["mu_s"] != c["mu_k"]:
            curves.append((c["mu_s"] * N, {"color": COLORS[1], "ls": ":", "lw": 1.2}, False))
    return curves


def _contact_rows(c: dict) -> list[tuple]:
    """(draw, scale, title) of each row of ``contact.png``, top first."""
    sc_f = _y_scale([y for y, _, _ in _force_curves(c)])
    mus = [m for m in (c["mu_s"], c["mu_k"]) if m is not None]
    sc_m = _y_scale([c["mu_req"], np.asarray(mus, dtype=float)])
    rows = [(_force_row, sc_f, "the floor's force on the shell" + _scale_note(sc_f)),
            (_mu_row, sc_m, "the friction the motion needs, μ_req = |F_t| / N"
             + _scale_note(sc_m))]  # fmt: skip
    s = c["slip"]
    if s is not None:  # |u_s| is 0 while rolling: a linear axis from 0
        top = float(np.nanmax(s["u_s"])) if len(s["u_s"]) else 0.0
        n = s["events"]
        title = f"slip speed: {n} slip{'' if n == 1 else 's'}, {s['time']:.3g} s slipping in all"
        rows.append((_slip_row, {"log": False, "top": top if top > 0 else 1.0}, title))
    return rows


def _force_row(axes: list, c: dict, sc: dict, stop: dict | None, marks: bool) -> None:
    """The floor's force (:func:`_force_curves`), the least N marked."""
    _shade(axes, c["slip"])
    _curves(axes, c["t"], _force_curves(c), sc, marks)
    _mark(axes, c["min_N"], sc, _MIN_N)
    _stop_marks(axes, c["t"], [c["N"], c["F_t"]], sc, stop)
    axes[0].set_ylabel("force (N)")


def _mu_row(axes: list, c: dict, sc: dict, stop: dict | None, marks: bool) -> None:
    """The friction needed μ_req against the friction coefficient (μ_s, μ_k dashed where
    it differs), the largest μ_req marked."""
    _shade(axes, c["slip"])
    _curves(axes, c["t"], [(c["mu_req"], {"color": COLORS[2]}, True)], sc, marks)
    for a in axes if c["mu_s"] is not None else ():
        a.axhline(c["mu_s"], **_MU_STYLE)
        if c["mu_k"] != c["mu_s"]:
            a.axhline(c["mu_k"], ls="--", **_MU_STYLE)
    _mark(axes, c["max_mu"], sc, _MAX_MU)
    _stop_marks(axes, c["t"], [c["mu_req"]], sc, stop)
    axes[0].set_ylabel("μ_req")


def _slip_row(axes: list, c: dict, sc: dict, stop: dict | None, marks: bool) -> None:
    """The slip speed |u_s| (0 while rolling)."""
    s = c["slip"]
    _shade(axes, s)
    _curves(axes, s["t"], [(s["u_s"], {"color": COLORS[4]}, True)], sc, marks)
    _stop_marks(axes, s["t"], [s["u_s"]], sc, stop)
    axes[0].set_ylabel("|u_s| (m/s)")


def _contact_legend(c: dict, stop: dict | None) -> tuple[list[str], list]:
    """The labels and handles of ``contact.png``'s legend, in the rows' order."""
    from matplotlib.patches import Patch

    fr, slip = c["mu_s"] is not None, c["slip"]
    out = [("normal force N", legend_handle(color=COLORS[0], lw=1.6)),
           ("tangential force |F_t|", legend_handle(color=COLORS[1]))]  # fmt: skip
    if fr:
        out.append((f"μ_k N: the kinetic friction bound on |F_t| (μ_k = {c['mu_k']:g})",
                    legend_handle(color=COLORS[1], ls="--", lw=1.0)))  # fmt: skip
        if c["mu_s"] != c["mu_k"]:
            out.append((f"μ_s N: the static bound (μ_s = {c['mu_s']:g})",
                        legend_handle(color=COLORS[1], ls=":", lw=1.2)))  # fmt: skip
    if c["min_N"] is not None:
        tm, v = c["min_N"]
        out.append((f"least N: {v:.3g} N at t = {tm:.3g} s", legend_handle(ls="", **_MIN_N)))
    sliding = " (while sliding: the friction acting)" if slip and slip["intervals"] else ""
    out.append(("μ_req = |F_t| / N" + sliding, legend_handle(color=COLORS[2])))
    if fr:
        out.append((f"friction coefficient μ_s = {c['mu_s']:g}", legend_handle(**_MU_STYLE)))
        if c["mu_k"] != c["mu_s"]:
            out.append((f"kinetic μ_k = {c['mu_k']:g}", legend_handle(ls="--", **_MU_STYLE)))
    if c["max_mu"] is not None:
        tm, v = c["max_mu"]
        out.append((f"largest μ_req: {v:.3g} at t = {tm:.3g} s", legend_handle(ls="", **_MAX_MU)))
    if slip and slip["intervals"]:
        out.append(("sliding (shaded)", Patch(fc=COLORS[3], alpha=0.15, ec=COLORS[3], lw=0.6)))
    if slip:
        lab = f"slip speed |u_s| ({slip['distance']:.3g} m slipped in all)"
        out.append((lab, legend_handle(color=COLORS[4])))
    if stop:
        out.append((_stop_label(stop), legend_handle(marker="x", color="k", ms=8, mew=2, ls="")))
    return [lab for lab, _ in out], [h for _, h in out]


#: The contact figure's panels (in): main and start-up panel widths, panel height, the
#: gap between rows.
_CONTACT_GEO = {"main_w": 5.25, "side_w": 2.3, "panel_h": 1.9, "gap": 0.15}


def _contact_axes(fig: Any, heads: list[float], bottom: float, split: dict | None) -> list:
    """The rows of panels, top first, each under its title band (``heads``, in): a main
    panel (the whole run) and, with a start-up, one beside it; shared time axes, tick
    labels on the bottom row only."""
    g = _CONTACT_GEO
    rows: list = []
    b = bottom + sum(heads[1:]) + (len(heads) - 1) * (g["panel_h"] + g["gap"])
    for k in range(len(heads)):
        if k:
            b -= heads[k] + g["panel_h"] + g["gap"]
        share = [{"sharex": a} for a in rows[0]] if rows else [{}, {}]
        row = [add_axes(fig, 0.85, b, g["main_w"], g["panel_h"], **share[0])]
        if split:
            x = 0.85 + g["main_w"] + 0.75
            row.append(add_axes(fig, x, b, g["side_w"], g["panel_h"], **share[1]))
        for a in row if k < len(heads) - 1 else ():
            a.tick_params(labelbottom=False)
        rows.append(row)
    for a in rows[-1]:
        a.set_xlabel("t (s)")
    return rows


def _side_title(split: dict | None) -> str:
    """The start-up panel's title."""
    if not split:
        return ""
    dots = "; dots: samples" if split["marks"] else ""
    return f"start-up: the first {split['t_window']:.3g} s{dots}"


def _draw_contact(d: dict[str, Any]) -> Any:
    """``contact.png``: the floor's force, the friction the motion needs and (with
    friction) the slip speed, a row each, the start-up beside the whole run if it is short."""
    c, stop, split = d["contact"], d["stop"], d["contact"]["split"]
    g = _CONTACT_GEO
    rows = _contact_rows(c)
    width = 0.85 + g["main_w"] + (0.75 + g["side_w"] if split else 0.0) + 0.35
    labels, handles = _contact_legend(c, stop)
    ncol, band = legend_layout(labels, width - 0.4)
    heads = [title_lines(title, g["main_w"], 9.0) for _, _, title in rows]
    side = title_lines(_side_title(split), g["side_w"], 9.0) if split else [""]
    n_lines = [max(len(h), len(side) if k == 0 else 1) for k, h in enumerate(heads)]
    bands = [PANEL_TITLE + TITLE_LINE * (m - 1) for m in n_lines]
    top = title_height(width, d["title"], d["subtitle"])
    n = len(rows)
    height = top + sum(bands) + n * g["panel_h"] + (n - 1) * g["gap"] + 0.5 + band
    fig = new_figure(width, height)
    titles(fig, d["title"], d["subtitle"])
    axes = _contact_axes(fig, bands, band + 0.5, split)
    t0, t1 = float(c["t"][0]), float(c["t"][-1])
    for row, (draw, sc, _), head in zip(axes, rows, heads, strict=True):
        if t1 > t0:  # the time ranges first: a mark is drawn where its panel has it
            row[0].set_xlim(t0, t1 + (0.015 * (t1 - t0) if stop else 0.0))  # room for ×
        if split:
            row[1].set_xlim(t0, t0 + split["t_window"])
        draw(row, c, sc, stop, bool(split and split["marks"]))
        _apply_scale(row, sc)
        row[0].set_title("\n".join(head))
    if split:
        axes[0][1].set_title("\n".join(side))
    legend_below(fig, handles, labels, band, ncol)
    return fig


_DRAW = {
    "path.png": _draw_path,
    "error.png": _draw_error,
    "velocity.png": _draw_velocity,
    "torque.png": _draw_torque,
    "contact.png": _draw_contact,
    "P_hat.png": _draw_p_hat,
}


def draw_run(d: dict[str, Any], names: list[str] | None = None) -> dict[str, Any]:
    """The figures of a run from :func:`~bhq.engine.figures.data.figure_data`, by file name.

    Parameters
    ----------
    d : dict
        :func:`~bhq.engine.figures.data.figure_data`'s answer.
    names : list of str, optional
        The figures to draw (default: all that ``d`` makes,
        :func:`~bhq.engine.figures.data.figure_names`).

    Returns
    -------
    dict
        File name → Matplotlib Figure.
    """
    with rc():
        return {n: _DRAW[n](d) for n in (names or figure_names(d))}


def render_run(d: dict[str, Any], names: list[str] | None = None) -> dict[str, bytes]:
    """The figures of a run from :func:`~bhq.engine.figures.data.figure_data`, as PNG bytes.

    Parameters
    ----------
    d : dict
        :func:`~bhq.engine.figures.data.figure_data`'s answer.
    names : list of str, optional
        The figures to draw (default: all that ``d`` makes).

    Returns
    -------
    dict
        File name → PNG bytes.
    """
    with rc():
        return {n: png(_DRAW[n](d)) for n in (names or figure_names(d))}


def render_plots(res: Any) -> dict[str, bytes]:
    """The figures of a run as PNG bytes, by file name (no torque figure if kinematic).

    Parameters
    ----------
    res : SimResult
        A finished run.

    Returns
    -------
    dict
        File name → PNG bytes, both halves made in this process.
    """
    return render_run(figure_data(res))
