"""The paper's simulated Figs. 5-10 drawn from their data (:func:`bhq.engine.paper.figure_data`).

One figure per paper figure with the paper's panel set, every run of it in its own colour,
line style and (after the first) sparse marker, so that runs which coincide stay apart:

* row 1: the whole path near the runs (a path made of pieces: each segment where it
  applies, the switch marked), the middle panel (the route after a switch, else a zoom
  on the runs) and the distance to the path (log);
* row 2: the velocities v = [β̇, φ̇] (thick) against the law's command v_c (thin), and the
  contact point's speed (log) beside the nominal R C and any ``speed_limit``;
* row 3: the torques (τ1 solid, τ2 dashed; the disturbance d(t) in grey where there is
  one) and, beside them, P̂ against the plant's P (runs that estimate it) or the distance
  between the two models' runs (log), which would otherwise lie on top of each other.

Each axis is scaled to what it is meant to show (:func:`bhq.engine.paper._scale`): a
failure or a start-up spike is clipped and named in the panel ("clipped: −821 N m at t =
0.375 s (PD, model paper)").  The rules of every bhq figure hold
(:mod:`bhq.engine.figures.kit`): nothing cut off or covered, every mark in the legend.

The data are plain and picklable, so that the figure drawers of
:mod:`bhq.engine.figures.worker` draw a figure (:func:`render_figure`) while the paper's
other runs are still being computed.
"""

from __future__ import annotations

from typing import Any

from bhq.engine.figures.kit import (
    COLORS,
    PANEL_TITLE,
    PATH_STYLE,
    SEG_COLORS,
    STYLES,
    add_axes,
    fit,
    legend_below,
    legend_handle,
    legend_layout,
    log_axis,
    new_figure,
    png,
    rc,
    square_limits,
    tau_style,
    title_height,
    titles,
)

__all__ = ["draw_figure", "render_figure", "RUN_MARKERS"]

#: Side of the three square panels, the gap between them and the left margin (in).
SIDE, GAP, LEFT = 3.9, 0.85, 0.8
#: Height (in) of the panels of rows 2 and 3, and the room between rows (x labels, titles).
ROW_H, ROW_GAP = 2.4, 0.55 + PANEL_TITLE
#: Markers of the runs after the first (sparse on their curves).
RUN_MARKERS = ("", "o", "s", "^", "D", "v", "P")
#: Each run's marks along a curve.
N_MARKS = 12
#: The disturbance's and the references' style.
DIST_STYLE = {"color": "0.55", "lw": 1.0, "ls": (0, (1, 1.5))}
REF_STYLES = ({"color": "0.3", "lw": 1.0, "ls": ":"}, {"color": COLORS[3], "lw": 1.0, "ls": "-."},
              {"color": COLORS[5], "lw": 1.0, "ls": "-."})  # fmt: skip


def _run_style(i: int, n: int) -> dict[str, Any]:
    """Run ``i``'s line: colour, style and width, a sparse marker after the first run."""
    ls, lw = STYLES[i % len(STYLES)]
    st = {"color": COLORS[i % len(COLORS)], "ls": ls, "lw": lw}
    mk = RUN_MARKERS[i % len(RUN_MARKERS)]
    if mk:
        st.update(marker=mk, ms=5, mfc="none", markevery=max(n // N_MARKS, 1))
    return st


def _seg_style(j: int) -> dict[str, Any]:
    return {"color": SEG_COLORS[j % len(SEG_COLORS)], "ls": "--", "lw": 1.2, "alpha": 0.8}


def _legend(d: dict[str, Any]) -> tuple[list[str], list]:
    """The labels and handles of the legend band: each run, the path or its segments, the
    start, the switch, the × of a stopped run, the zoom frame, and the panels' styles."""
    from matplotlib.patches import Patch

    labels, handles = [], []

    def add(label: str, **kw: Any) -> None:
        labels.append(label)
        handles.append(legend_handle(**kw))

    for i, r in enumerate(d["runs"]):
        st = _run_style(i, 100)
        st.pop("markevery", None)
        add(r["label"], **st)
    if d["segments"]:
        for j, sg in enumerate(d["segments"]):
            add(fit(sg["label"], 5.0, 8), **_seg_style(j))
    else:
        add(fit(f"path f = 0: {d['formula']}", 5.0, 8), **PATH_STYLE)
    add("start", marker="o", color=COLORS[2], ms=7, ls="")
    if d["switches"]:
        add("switch to the next piece", marker="X", color="k", ms=8, ls="")
    if any(r["stopped"] for r in d["runs"]):
        add("× where a run stopped (its status in its entry)", marker="x", color="k", ms=8,
            mew=2, ls="")  # fmt: skip
    if d["view"]["zoom"] is not None and d["route"]["title"] == "zoom on the runs":
        labels.append("zoom window (middle panel)")
        handles.append(Patch(fill=False, ec="k", lw=0.9, ls=":"))
    if d["route"].get("after") is not None:
        add("middle panel: faint, each run before its switch", color="k", lw=0.8, alpha=0.35)
    add("velocity panels: measured v (thick), command v_c (thin, same colour)", color="k", lw=0.8)
    for k, (_, lab) in enumerate(d["panels"]["speed"]["refs"]):
        add(f"speed panel: {lab}", **REF_STYLES[k % len(REF_STYLES)])
    tq = d["panels"].get("torque")
    if tq is not None:
        for j, name in enumerate(d["inputs"]):
            add(f"{name} (torque panel)", color="k", **tau_style(j))
        if tq["disturbance"] is not None:
            add(f"torque panel: {tq['disturbance']['label']}", **DIST_STYLE)
    if "P_hat" in d["panels"]:
        add("P̂ panel: the plant's true P (dotted)", color="k", lw=1.0, ls=":")
    return labels, handles


def _notes(ax: Any, notes: list[str]) -> None:
    """What a panel clips, written inside it (top left, on a white ground)."""
    if notes:
        text = "\n".join(fit(n, 3.6, 7) for n in notes[:3])
        ax.text(0.02, 0.97, text, transform=ax.transAxes, ha="left", va="top", fontsize=7,
                bbox={"fc": "white", "ec": "0.7", "alpha": 0.85, "pad": 2})  # fmt: skip


def _draw_path_lines(ax: Any, d: dict[str, Any], which: str, lines: list) -> None:
    """The path in one (x, y) panel: its segments' curves where they apply, or f = 0."""
    if d["segments"]:
        for j, sg in enumerate(d["segments"]):
            for ln in sg[which]:
                ax.plot(ln[:, 0], ln[:, 1], **_seg_style(j))
    else:
        for ln in lines:
            ax.plot(ln[:, 0], ln[:, 1], **PATH_STYLE)


def _xy_panels(ax_xy: Any, ax_m: Any, d: dict[str, Any]) -> None:
    """The path near the runs and the middle panel (the route after a switch, or the zoom
    on the runs), with the start, the switches and where a run stopped."""
    from matplotlib.patches import Rectangle

    v, route = d["view"], d["route"]
    for ax, window, which, lines in (
        (ax_xy, v["window"], "lines", v["lines"]),
        (ax_m, route["window"], "route_lines", route["lines"]),
    ):
        _draw_path_lines(ax, d, which, lines)
        for i, r in enumerate(d["runs"]):
            xy = r["xy"]
            if ax is ax_m and route.get("after") is not None:  # the route after the switch
                t_sw = r["t_switch"] if r["t_switch"] is not None else route["after"]
                k = int((r["xy_t"] < t_sw).sum())
                ax.plot(xy[: k + 1, 0], xy[: k + 1, 1], color=COLORS[i], lw=0.8, alpha=0.35)
                xy = xy[k:]
            ax.plot(xy[:, 0], xy[:, 1], **_run_style(i, len(xy)))
            if r["stopped"]:
                ax.plot(*r["end"], "x", color=COLORS[i], ms=9, mew=2.2)
        for _, pt in d["switches"]:
            ax.plot(*pt, "X", color="k", ms=9, zorder=6)
        ax.plot(*d["start"], "o", color=COLORS[2], ms=7, zorder=5)
        square_limits(ax, window, SIDE, SIDE)
        ax.set_xlabel("x (m)")
    ax_xy.set_ylabel("y (m)")
    ax_xy.set_title("the path near the runs")
    ax_m.set_title(fit(route["title"], SIDE, 9))
    if route["title"] == "zoom on the runs":
        z = v["zoom"]
        ax_xy.add_patch(Rectangle((z[0], z[2]), z[1] - z[0], z[3] - z[2], fill=False, ec="k",
                                  lw=0.9, ls=":"))  # fmt: skip


def _time_panel(ax: Any, d: dict[str, Any], key: str, log: bool = False) -> None:
    """One series of every run against t (``key``: an entry of a run's row with t, y)."""
    for i, r in enumerate(d["runs"]):
        if key not in r:
            continue
        s = r[key]
        ax.plot(s["t"], s["y"], **_run_style(i, len(s["t"])))
        if r["stopped"]:
            ax.plot(s["t"][-1], s["y"][-1], "x", color=COLORS[i], ms=8, mew=2)
    if log:
        log_axis(ax)
    ax.set_xlabel("t (s)")


def _velocity_panel(ax: Any, d: dict[str, Any], k: int) -> None:
    """Velocity ``k``: each run's measured v (thick) and the law's command v_c (thin)."""
    p = d["panels"]["velocity"][k]
    for i, r in enumerate(d["runs"]):
        v = r["velocity"][k]
        ax.plot(v["t"], v["v"], **_run_style(i, len(v["t"])))
        ax.plot(v["t"], v["vc"], color=COLORS[i], lw=0.7, alpha=0.9)
        if r["stopped"]:
            ax.plot(v["t"][-1], v["v"][-1], "x", color=COLORS[i], ms=8, mew=2)
    if p["ylim"]:
        ax.set_ylim(*p["ylim"])
    _notes(ax, p["notes"])
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"{p['name']} (rad/s)")
    ax.set_title(f"velocity {p['name']} and its command")


def _speed_panel(ax: Any, d: dict[str, Any]) -> None:
    """The contact point's speed (log) with the nominal R C and the limits."""
    p = d["panels"]["speed"]
    _time_panel(ax, d, "speed")
    for k, (val, _) in enumerate(p["refs"]):
        ax.axhline(val, **REF_STYLES[k % len(REF_STYLES)])
    ax.set_yscale("log")
    ax.set_ylim(*p["ylim"])
    log_axis(ax)
    _notes(ax, p["notes"])
    ax.set_ylabel("speed |dp/dt| (m/s)")
    ax.set_title("rolling speed of the contact point")


def _torque_panel(ax: Any, d: dict[str, Any]) -> None:
    """Every run's torques (colour: the run; style: the input), the disturbance in grey."""
    p = d["panels"]["torque"]
    if p["disturbance"] is not None:
        ax.plot(p["disturbance"]["t"], p["disturbance"]["d"], **DIST_STYLE)
    for i, r in enumerate(d["runs"]):
        if "tau" not in r:
            continue
        t, tau = r["tau"]["t"], r["tau"]["y"]
        for j in range(tau.shape[1]):
            st = _run_style(i, len(t))
            # earlier runs wider, so that runs whose torques coincide both stay visible
            st.update(ls=tau_style(j)["ls"], lw=max(2.6 - 0.5 * i, 0.8) * (1 - 0.3 * j))
            ax.plot(t, tau[:, j], **st)
            if r["stopped"]:
                ax.plot(t[-1], tau[-1, j], "x", color=COLORS[i], ms=7, mew=1.8)
    if p["ylim"]:
        ax.set_ylim(*p["ylim"])
    _notes(ax, p["notes"])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tau (N m)")
    ax.set_title("torques")


def _p_hat_panel(ax: Any, d: dict[str, Any]) -> None:
    """P̂ of every run that estimates it (style: the entry), the plant's true P dotted."""
    p = d["panels"]["P_hat"]
    for i, r in enumerate(d["runs"]):
        if "P_hat" not in r:
            continue
        t, P = r["P_hat"]["t"], r["P_hat"]["y"]
        for j in range(P.shape[1]):
            st = _run_style(i, len(t))
            st.update(ls=tau_style(j)["ls"], lw=max(2.4 - 0.4 * i, 0.8) * (1 - 0.3 * j))
            ax.plot(t, P[:, j], **st)
    for val in p["true"] or ():
        ax.axhline(val, color="k", lw=1.0, ls=":")
    if p["ylim"]:
        ax.set_ylim(*p["ylim"])
    _notes(ax, p["notes"])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("P̂ (" + ", ".join(p["names"]) + ")" if p["names"] else "P̂")
    ax.set_title(fit("estimates P̂ (solid: 1st, dashed: 2nd entry)", SIDE, 9))


def _twin_panel(ax: Any, d: dict[str, Any]) -> None:
    """The distance between each run and the first (same settings, other model), log."""
    _time_panel(ax, d, "twin_gap", log=False)
    ax.set_yscale("log")
    same = [r["label"].split(" — ")[0] for r in d["runs"] if r.get("twin_identical")]
    if same:
        _notes(ax, [f"{lab}: the same to the last bit (drawn at 1e-16 m)" for lab in same])
    log_axis(ax)
    ax.set_ylabel("|p - p_1| (m)")
    ax.set_title(fit(d["panels"]["twin"]["label"], SIDE, 9))


def draw_figure(d: dict[str, Any]) -> Any:
    """One of Figs. 5-10: path, middle panel (route after the switch or zoom), distance;
    velocities and speed; torques and P̂ or the models' gap.

    Parameters
    ----------
    d : dict
        :func:`bhq.engine.paper.figure_data`'s answer.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (drawn inside :func:`bhq.engine.figures.kit.rc`).
    """
    panels = d["panels"]
    width = LEFT + 3 * SIDE + 2 * GAP + 0.35
    labels, handles = _legend(d)
    ncol, band = legend_layout(labels, width - 0.4)
    top = title_height(width, d["title"], d["subtitle"]) + PANEL_TITLE
    row3 = "torque" in panels or "P_hat" in panels or "twin" in panels
    y3 = band + 0.5
    y2 = y3 + (ROW_H + ROW_GAP if row3 else 0.0)
    y1 = y2 + ROW_H + ROW_GAP
    fig = new_figure(width, y1 + SIDE + top)
    titles(fig, d["title"], d["subtitle"])
    col = [LEFT + k * (SIDE + GAP) for k in range(3)]
    ax_xy, ax_m, ax_d = (add_axes(fig, c, y1, SIDE, SIDE) for c in col)
    _xy_panels(ax_xy, ax_m, d)
    _time_panel(ax_d, d, "distance", log=True)
    ax_d.set_ylabel("distance to the path (m)")
    ax_d.set_title("distance to the path")
    for k in range(min(len(panels["velocity"]), 2)):
        _velocity_panel(add_axes(fig, col[k], y2, SIDE, ROW_H), d, k)
    _speed_panel(add_axes(fig, col[2], y2, SIDE, ROW_H), d)
    if "torque" in panels:
        _torque_panel(add_axes(fig, col[0], y3, 2 * SIDE + GAP, ROW_H), d)
    if "P_hat" in panels:
        _p_hat_panel(add_axes(fig, col[2], y3, SIDE, ROW_H), d)
    elif "twin" in panels:
        _twin_panel(add_axes(fig, col[2], y3, SIDE, ROW_H), d)
    legend_below(fig, handles, labels, band, ncol)
    return fig


def render_figure(d: dict[str, Any]) -> dict[str, bytes]:
    """One of Figs. 5-10 as a PNG file.

    Parameters
    ----------
    d : dict
        :func:`bhq.engine.paper.figure_data`'s answer.

    Returns
    -------
    dict
        ``{"figN.png": PNG bytes}``.
    """
    with rc():
        return {f"fig{d['fig']}.png": png(draw_figure(d))}
