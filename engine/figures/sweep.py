"""The figures of a sweep: ``success_vs_amplitude.png`` (the success rate per disturbance
amplitude with its 95 % Wilson interval, per controller) and ``final_error_hist.png``
(the final path error of every robot, bins from :mod:`bhq.engine.figures.histograms`).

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

__all__ = ["sweep_data", "draw_sweep", "sweep_figures"]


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
        The sweep's summary (``controllers`` with ``by_amplitude`` rates, ``path``,
        ``model``, ``n``, ``t_end``).
    hist : tuple, optional
        (edges, log, counts by controller) of the finite final |e_p| when the records are
        not in memory (a streamed sweep counts them chunk by chunk); otherwise they come
        from ``records``.

    Returns
    -------
    dict
        ``title``, ``controllers`` (per controller: amplitudes, rates, intervals, counts),
        ``edges``, ``log``.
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
        return {
            "success_vs_amplitude.png": _draw_success(d),
            "final_error_hist.png": _draw_hist(d),
        }


def sweep_figures(
    records: list[dict[str, Any]] | None,
    summary: dict[str, Any],
    hist: tuple[np.ndarray, bool, dict[str, np.ndarray]] | None = None,
) -> dict[str, bytes]:
    """``success_vs_amplitude.png`` and ``final_error_hist.png`` of a sweep, as PNG bytes.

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
