"""Figures of a run, like the paper's Figs. 5-8: PNG files rendered with Matplotlib's Agg.

Matplotlib is imported lazily (inside :func:`render_plots`) and without ``pyplot``
(a bare :class:`~matplotlib.figure.Figure` on an Agg canvas): it is the slowest
import of a run and no GUI backend is ever needed.  Files are written atomically by
:func:`bhq.engine.rundir.write_run`.

Figures
-------
``path.png``
    The robot's (x, y) in the plane, the reference curve f(x, y) = 0 (the zero contour
    of f over the plot window) and the start marked.
``error.png``
    e_p(t) = f(x, y) (Eq. 20), with |e_p| on a log scale in a second panel.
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
    if res.path is not None:
        with np.errstate(all="ignore"):
            F = res.path.f(np.stack([X, Y], axis=-1))
        if np.isfinite(F).any() and np.nanmin(F) < 0 < np.nanmax(F):
            ax.contour(X, Y, F, levels=[0.0], colors="tab:gray", linestyles="--", linewidths=1.2)
            ax.plot([], [], "--", color="tab:gray", label=f"path f = 0: {res.path.formula}")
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


def _error_figure(res: Any) -> bytes:
    fig = _new_figure(6.4, 5.6)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(res.t, res.e_p, color="tab:blue")
    ax1.set_ylabel("e_p = f(x, y)")
    ax1.grid(True, alpha=0.3)
    ax1.set_title(_title(res), fontsize=10)
    ae = np.abs(res.e_p)
    pos = ae > 0
    ax2.semilogy(res.t[pos], ae[pos], color="tab:blue", label="|e_p|")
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


def _edges(lo: float, hi: float, n: int = 40) -> np.ndarray:
    if hi - lo < 0.5:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.25, mid + 0.25
    return np.linspace(lo, hi, n + 1)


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
    return _edges(float(np.min(allv)), float(np.max(allv)), n)


def hist_edges(tallies: list[Any], n: int = 40) -> np.ndarray:
    """The edges :func:`_bins` gives, from the streamed range of log10 |e_p| of each
    controller (:class:`bhq.engine.sweepstats.Tally`: ``lg_lo``, ``lg_hi``, ``finite``)."""
    seen = [t for t in tallies if t.finite]
    if not seen:
        return _edges(0.0, 0.0, n)
    return _edges(min(t.lg_lo for t in seen), max(t.lg_hi for t in seen), n)


def sweep_figures(
    records: list[dict[str, Any]] | None,
    summary: dict[str, Any],
    hist: tuple[np.ndarray, dict[str, np.ndarray]] | None = None,
) -> dict[str, bytes]:
    """``success_vs_amplitude.png`` and ``final_error_hist.png`` of a sweep, as PNG bytes.

    ``hist`` = (edges, counts by controller) of log10 |e_p| when the records are not in
    memory (a streamed sweep counts them chunk by chunk); otherwise from ``records``.
    """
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
    ax.set_title(f"{summary['path']}, model {summary['model']}, n = {summary['n']}", fontsize=10)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    out["success_vs_amplitude.png"] = _png(fig)

    fig = _new_figure(6.4, 4.4)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.14, top=0.92)
    ax = fig.add_subplot()
    if hist is None:
        logs = {}
        for c in summary["controllers"]:
            e = np.array([r["final_abs_e_p"] for r in records or [] if r["controller"] == c])
            e = e[np.isfinite(e)]
            logs[c] = np.log10(np.maximum(e, 1e-300))
        edges = _bins(list(logs.values()))
        hist = (edges, {c: np.histogram(lg, bins=edges)[0] for c, lg in logs.items()})
    edges, counts = hist
    for c, h in counts.items():
        if h.sum():  # the bars matplotlib's hist(data, bins=edges) draws, from the counts
            ax.hist(
                edges[:-1], bins=edges, weights=h, alpha=0.6, label=f"{c} ({int(h.sum())} robots)"
            )
    ax.set_xlabel("log10 |e_p(t_stop)| (units of f)")
    ax.set_ylabel("robots")
    ax.set_title("final path error", fontsize=10)
    ax.legend(loc="best", fontsize=8)
    out["final_error_hist.png"] = _png(fig)
    return out
