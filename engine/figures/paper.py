"""The paper's simulated Figs. 5-10 drawn from their data (:func:`bhq.engine.paper.figure_data`).

One figure per paper figure, every run of it in its own colour and line style: the whole
path near the runs, a zoom on the runs and the distance to the path (log), and for
Figs. 9-10 (runs with torques) the torques below, with the start-up at full scale beside
them when a start-up spike would set their scale
(:func:`bhq.engine.figures.view.startup_split`).  The rules of every bhq figure hold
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
    startup_titles,
    tau_style,
    title_height,
    titles,
)

__all__ = ["draw_figure", "render_figure"]

#: Side of the three square panels, the gap between them and the left margin (in).
SIDE, GAP, LEFT = 3.9, 0.85, 0.8
#: Height (in) of the torque panels.
TAU_H = 2.6


def _with_torques(d: dict[str, Any]) -> bool:
    """Whether the figure has torque panels (Figs. 9-10: runs with torques)."""
    return d["split"] is not None or any("tau" in r for r in d["runs"])


def _legend(d: dict[str, Any]) -> tuple[list[str], list]:
    """The labels and handles of the legend band: each run, the path, the start, the × of
    a stopped run, the zoom frame and, with torque panels, the style of each input."""
    from matplotlib.patches import Patch

    labels, handles = [], []
    for i, r in enumerate(d["runs"]):
        ls, lw = STYLES[i % len(STYLES)]
        labels.append(r["label"])
        handles.append(legend_handle(color=COLORS[i], ls=ls, lw=lw))
    labels += [fit(f"path f = 0: {d['formula']}", 5.0, 8), "start"]
    handles += [
        legend_handle(**PATH_STYLE),
        legend_handle(marker="o", color=COLORS[2], ms=7, ls=""),
    ]
    if any(r["stopped"] for r in d["runs"]):
        labels.append("× where a run stopped (its status in its entry)")
        handles.append(legend_handle(marker="x", color="k", ms=8, mew=2, ls=""))
    if d["view"]["zoom"] is not None:
        labels.append("zoom window (middle panel)")
        handles.append(Patch(fill=False, ec="k", lw=0.9, ls=":"))
    if _with_torques(d):
        for j, name in enumerate(d["inputs"]):
            st = tau_style(j)
            labels.append(f"{name} (torque panels)")
            handles.append(legend_handle(color="k", **st))
    return labels, handles


def _xy_panels(ax_xy: Any, ax_z: Any, d: dict[str, Any]) -> None:
    """The path near the runs and the zoom on them (the runs alone if no zoom is needed),
    the zoom window framed in the first."""
    from matplotlib.patches import Rectangle

    v = d["view"]
    zoom = v["zoom"] is not None
    for ax, window, lines in (
        (ax_xy, v["window"], v["lines"]),
        (ax_z, v["zoom"] or v["window"], v["zoom_lines"] if zoom else v["lines"]),
    ):
        for seg in lines:
            ax.plot(seg[:, 0], seg[:, 1], **PATH_STYLE)
        for i, r in enumerate(d["runs"]):
            ls, lw = STYLES[i % len(STYLES)]
            ax.plot(r["xy"][:, 0], r["xy"][:, 1], color=COLORS[i], ls=ls, lw=lw)
            if r["stopped"]:
                ax.plot(*r["end"], "x", color=COLORS[i], ms=9, mew=2.2)
        ax.plot(*d["start"], "o", color=COLORS[2], ms=7, zorder=5)
        square_limits(ax, window, SIDE, SIDE)
        ax.set_xlabel("x (m)")
    ax_xy.set_ylabel("y (m)")
    ax_xy.set_title("the path near the runs")
    ax_z.set_title("zoom on the runs" if zoom else "the runs")
    if zoom:
        z = v["zoom"]
        ax_xy.add_patch(Rectangle((z[0], z[2]), z[1] - z[0], z[3] - z[2], fill=False, ec="k",
                                  lw=0.9, ls=":"))  # fmt: skip


def _distance_panel(ax_d: Any, d: dict[str, Any]) -> None:
    """The distance to the path of every run, on a log scale."""
    for i, r in enumerate(d["runs"]):
        ls, lw = STYLES[i % len(STYLES)]
        ax_d.plot(r["t_d"], r["d"], color=COLORS[i], ls=ls, lw=lw)
        if r["stopped"]:
            ax_d.plot(r["t_d"][-1], r["d"][-1], "x", color=COLORS[i], ms=8, mew=2)
    log_axis(ax_d)
    ax_d.set_xlabel("t (s)")
    ax_d.set_ylabel("distance to the path (m)")
    ax_d.set_title("distance to the path")


def _torque_panels(fig: Any, d: dict[str, Any], bottom: float) -> None:
    """The torques of every run below the square panels (``bottom`` inches up), and the
    start-up at full scale beside them if a spike would set their scale."""
    split = d["split"]
    main_w = 2 * SIDE + GAP
    ax_t = add_axes(fig, LEFT, bottom, main_w, TAU_H)
    axes = [ax_t]
    if split:
        axes.append(add_axes(fig, LEFT + 2 * (SIDE + GAP), bottom, SIDE, TAU_H))
    for i, r in enumerate(d["runs"]):
        if "tau" not in r:
            continue
        for j in range(r["tau"].shape[1]):
            # colour: the run; style: the input; earlier runs wider, so that runs
            # whose torques coincide (sgn and sat) both stay visible
            st = {"ls": tau_style(j)["ls"], "lw": max(2.8 - 0.55 * i, 0.8) * (1 - 0.3 * j)}
            for k, a in enumerate(axes):
                a.plot(r["t_tau"], r["tau"][:, j], color=COLORS[i],
                       marker="." if k and split["marks"] else None, ms=5, **st)  # fmt: skip
                if r["stopped"]:
                    a.plot(r["t_tau"][-1], r["tau"][-1, j], "x", color=COLORS[i], ms=7,
                           mew=1.8)  # fmt: skip
    ax_t.set_xlabel("t (s)")
    ax_t.set_ylabel("tau (N m)")
    if split:
        startup_titles(ax_t, axes[1], split, "torques")
    else:
        ax_t.set_title("torques")


def draw_figure(d: dict[str, Any]) -> Any:
    """One of Figs. 5-10: the whole path near the runs, a zoom on the runs and the distance
    to the path (log), and for Figs. 9-10 the torques with the start-up at full scale.

    Parameters
    ----------
    d : dict
        :func:`bhq.engine.paper.figure_data`'s answer.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (drawn inside :func:`bhq.engine.figures.kit.rc`).
    """
    robust = _with_torques(d)
    width = LEFT + 3 * SIDE + 2 * GAP + 0.35
    labels, handles = _legend(d)
    ncol, band = legend_layout(labels, width - 0.4)
    top = title_height(width, d["title"], d["subtitle"]) + PANEL_TITLE
    below = (TAU_H + 0.5 + PANEL_TITLE) if robust else 0.0  # the torque panels' room
    height = top + SIDE + 0.5 + band + below
    fig = new_figure(width, height)
    titles(fig, d["title"], d["subtitle"])
    y_row = band + 0.5 + below
    ax_xy = add_axes(fig, LEFT, y_row, SIDE, SIDE)
    ax_z = add_axes(fig, LEFT + SIDE + GAP, y_row, SIDE, SIDE)
    ax_d = add_axes(fig, LEFT + 2 * (SIDE + GAP), y_row, SIDE, SIDE)
    _xy_panels(ax_xy, ax_z, d)
    _distance_panel(ax_d, d)
    if robust:
        _torque_panels(fig, d, band + 0.5)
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
