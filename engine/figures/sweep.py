"""The figures of a sweep: ``success_vs_amplitude.png`` (the success rate per disturbance
amplitude with its 95 % Wilson interval, per controller), ``final_error_hist.png``
(the final path error of every robot, bins from :mod:`bhq.engine.figures.histograms`) and,
when something is sampled (``--vary``), ``success_vs_parameters.png`` (a panel per varied
quantity and controller: in bins of its value, the robots' fractions that succeeded and
that failed by each cause, the success rate with its Wilson interval, the robots per bin;
from summary.json's ``by_vary``).

As for a run, the data half (:func:`sweep_data`, NumPy only) and the drawing half
(:func:`draw_sweep`) are apart; :func:`sweep_figures` does both.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bhq.engine.figures.histograms import hist_bins
from bhq.engine.figures.kit import (
    COLORS,
    add_axes,
    legend_below,
    legend_handle,
    legend_layout,
    log_axis,
    new_figure,
    png,
    rc,
    title_height,
    titles,
)

__all__ = ["sweep_data", "vary_data", "draw_sweep", "sweep_figures"]

#: The colour of success and of each failure cause (other causes: the remaining colours).
CAUSE_COLORS = {"success": COLORS[2], "not_converged": COLORS[1], "diverged": COLORS[3],
                "gimbal_lock": COLORS[4], "lift_off": COLORS[5], "error": "0.55"}  # fmt: skip


def _drawn_from(v: dict[str, Any]) -> str:
    """How a quantity was sampled, in words (summary.json's ``vary`` entry)."""
    if v["kind"] == "uniform":
        return f"uniform on [{v['a']:g}, {v['b']:g}], bins of equal width"
    return f"normal N({v['a']:g}, {v['b']:g}²), bins of equal probability"


def vary_data(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """What ``success_vs_parameters.png`` shows: per varied quantity and controller, its bins.

    Parameters
    ----------
    summary : dict
        The sweep's summary (``vary``, and per controller ``by_vary``).

    Returns
    -------
    list of dict
        One entry per panel: ``name``, ``controller``, ``label`` (how it was drawn),
        ``edges``, ``n``, ``success``, ``rate`` (NaN for an empty bin), ``ci`` (n_bins, 2),
        ``fractions`` (cause → fraction of each bin's robots, ``success`` first).
    """
    how = {v["name"]: _drawn_from(v) for v in summary.get("vary") or []}
    how["amplitude"] = "of the disturbance a sin(omega t), N m; a bin per level"
    out = []
    for name in how:
        for c, d in summary["controllers"].items():
            tab = (d.get("by_vary") or {}).get(name)
            if tab is None:
                continue
            n = np.asarray(tab["n"], dtype=float)
            per = np.where(n > 0, n, 1.0)
            counts = {"success": tab["success"], **tab["causes"]}
            out.append({
                "name": name, "controller": c, "label": how[name],
                "edges": np.asarray(tab["edges"], dtype=float), "n": tab["n"],
                "success": tab["success"],
                "rate": np.array([np.nan if r is None else r for r in tab["rate"]]),
                "ci": np.asarray(tab["ci95"], dtype=float).reshape(-1, 2),
                "fractions": {k: np.asarray(v, dtype=float) / per for k, v in counts.items()},
            })  # fmt: skip
    return out


def sweep_data(
    records: list[dict[str, Any]] | None,
    summary: dict[str, Any],
    hist: tuple[np.ndarray, bool, dict[str, np.ndarray]] | None = None,
) -> dict[str, Any]:
    """What the sweep figures show (plain data).

    Parameters
    ----------
    records : list of dict or None
        The robots' records (``controller``, ``final_abs_e_p``), if in memory.
    summary : dict
        The sweep's summary (``controllers`` with ``by_amplitude`` rates and ``by_vary``
        bins, ``vary``, ``path``, ``model``, ``n``, ``t_end``).
    hist : tuple, optional
        (edges, log, counts by controller) of the finite final |e_p| when the records are
        not in memory (a streamed sweep counts them chunk by chunk); otherwise they come
        from ``records``.

    Returns
    -------
    dict
        ``title``, ``controllers`` (per controller: amplitudes, rates, intervals, counts),
        ``edges``, ``log``, ``vary`` (:func:`vary_data`).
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
    return {"title": title, "controllers": ctrl, "edges": edges, "log": log,
            "vary": vary_data(summary)}  # fmt: skip


def _draw_success(d: dict[str, Any]) -> Any:
    """``success_vs_amplitude.png``: rate and interval per amplitude, controllers side by side."""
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


def _draw_hist(d: dict[str, Any]) -> Any:
    """``final_error_hist.png``: the final |e_p| of every robot, one colour per controller."""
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


def _cause_colors(panels: list[dict[str, Any]]) -> dict[str, Any]:
    """success and every failure cause of the panels → its colour (the same in every panel)."""
    names = list(dict.fromkeys(k for p in panels for k in p["fractions"]))
    spare = iter(c for c in COLORS if c not in CAUSE_COLORS.values())
    return {k: CAUSE_COLORS.get(k) or next(spare, "0.3") for k in names}


def _draw_vary_panel(ax: Any, p: dict[str, Any], colors: dict[str, Any]) -> Any:
    """One panel: stacked fractions per bin, the success rate's interval, robots per bin."""
    e = p["edges"]
    left, width = e[:-1], np.diff(e)
    width = np.where(width > 0, width, 1e-3 * max(abs(e[0]), 1.0))  # one value: still a bar
    bottom = np.zeros(left.size)
    for k, f in p["fractions"].items():
        ax.bar(left, f, width=width, bottom=bottom, align="edge", color=colors[k],
               alpha=0.75, ec="white", lw=0.6)  # fmt: skip
        bottom = bottom + f
    mid = left + 0.5 * width
    r, ci = p["rate"], p["ci"]
    h = ax.errorbar(mid, r, yerr=[r - ci[:, 0], ci[:, 1] - r], fmt="o", ms=3.5, color="k",
                    capsize=2.5, lw=1.0)  # fmt: skip
    for x, n in zip(mid, p["n"], strict=True):
        ax.text(x, 1.03, f"{n}", ha="center", va="bottom", fontsize=7, color="0.3")
    ax.set_xlim(e[0], e[0] + float(np.sum(width)))
    ax.set_ylim(0.0, 1.16)
    ax.set_yticks([0.0, 0.25, 0.5, 0.75, 1.0])
    ax.set_xlabel(f"{p['name']} ({p['label']})", fontsize=8)
    ax.set_ylabel("fraction of the bin")
    ax.set_title(f"{p['controller']}: success against {p['name']} (numbers: robots per bin)",
                 fontsize=8.5)  # fmt: skip
    return h


def _draw_vary(d: dict[str, Any]) -> Any:
    """``success_vs_parameters.png``: a panel per varied quantity and controller, stacked."""
    from matplotlib.patches import Patch

    panels = d["vary"]
    colors = _cause_colors(panels)
    labels = [("success" if k == "success" else f"failed: {k}") for k in colors]
    labels.append("success rate, 95 % Wilson interval")
    ncol, band = legend_layout(labels, 6.0)
    width, panel_h, gap = 6.4, 2.2, 0.95
    title = "success and failure causes against each varied quantity"
    top = title_height(width, title, [d["title"]])
    fig = new_figure(width, top + len(panels) * (panel_h + gap) + band)
    titles(fig, title, [d["title"]])
    handles = [Patch(color=c, alpha=0.75) for c in colors.values()]
    for i, p in enumerate(panels):
        bottom = band + gap - 0.3 + (len(panels) - 1 - i) * (panel_h + gap)
        h = _draw_vary_panel(add_axes(fig, 0.85, bottom, width - 1.15, panel_h), p, colors)
    legend_below(fig, [*handles, h], labels, band, ncol)
    return fig


def draw_sweep(d: dict[str, Any]) -> dict[str, Any]:
    """The sweep figures from :func:`sweep_data`.

    Parameters
    ----------
    d : dict
        :func:`sweep_data`'s answer.

    Returns
    -------
    dict
        File name → Matplotlib Figure.
    """
    with rc():
        figs = {
            "success_vs_amplitude.png": _draw_success(d),
            "final_error_hist.png": _draw_hist(d),
        }
        if d.get("vary"):
            figs["success_vs_parameters.png"] = _draw_vary(d)
        return figs


def sweep_figures(
    records: list[dict[str, Any]] | None,
    summary: dict[str, Any],
    hist: tuple[np.ndarray, bool, dict[str, np.ndarray]] | None = None,
) -> dict[str, bytes]:
    """``success_vs_amplitude.png``, ``final_error_hist.png`` and (something varied)
    ``success_vs_parameters.png`` of a sweep, as PNG bytes.

    Parameters
    ----------
    records, summary, hist
        As in :func:`sweep_data`.

    Returns
    -------
    dict
        File name → PNG bytes.
    """
    figs = draw_sweep(sweep_data(records, summary, hist))
    with rc():
        return {name: png(fig) for name, fig in figs.items()}
