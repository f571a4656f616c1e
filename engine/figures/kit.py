"""The layout kit every figure of bhq is made with: fixed-inch axes, styles, titles, legend
bands, log axes and PNG encoding (Matplotlib's Agg, no pyplot).

Every figure follows the same rules (tests/test_robustness.py checks them on the drawn
figures):

* nothing cut off: fixed margins in inches leave room for the tick labels, axis labels
  and titles (no layout engine: it costs ~50 ms a figure and fixed margins suffice);
* nothing covered: every legend sits in a band below the panels, outside the data
  (:func:`legend_layout`, :func:`legend_below`);
* every mark explained: start (●), end (■), stop (× — a run that ended before t_end),
  the zoom frame: each has a legend entry;
* scales that show what matters: τ1 solid and τ2 dashed (they coincide under a common
  disturbance, :func:`tau_style`); log axes wherever the values span decades
  (:func:`log_axis`);
* cheap: at most 6 ticks an axis, log-axis labels as plain Unicode (10⁻³; no mathtext
  parser), no pyplot.

This module imports only the standard library: Matplotlib and Pillow are imported inside
the functions, so that a process can import it before it forks a figure drawer.
"""

from __future__ import annotations

import io
import math
from typing import Any

__all__ = [
    "DPI",
    "COLORS",
    "STYLES",
    "PATH_STYLE",
    "SEG_COLORS",
    "TITLE_LINE",
    "PANEL_TITLE",
    "rc",
    "new_figure",
    "add_axes",
    "stacked",
    "square_limits",
    "log_label",
    "log_axis",
    "fit",
    "wrap",
    "title_lines",
    "title_height",
    "titles",
    "legend_layout",
    "legend_below",
    "legend_handle",
    "tau_style",
    "startup_titles",
    "png",
    "warm_up",
]

#: Resolution of every figure (pixels per inch).
DPI = 100
#: The colours of the curves, in order.
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf")
#: Line styles and widths that keep coinciding curves apart (the later one dashed on top).
STYLES = (("-", 2.4), ("--", 1.5), ("-.", 1.4), (":", 1.8), ("-", 0.9))
#: The reference path's curve: grey, dashed.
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
    "axes.titley": 1.0,  # a fixed title place: no search of the tick labels for room
    "text.hinting": "no_hinting",  # a third cheaper to lay out; at 100 dpi as legible
}
_SUP = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def new_figure(w: float, h: float) -> Any:
    """A bare Figure on an Agg canvas (no pyplot).

    Parameters
    ----------
    w, h : float
        Width and height (in).

    Returns
    -------
    matplotlib.figure.Figure
        The figure, at :data:`DPI`.
    """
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


def png(fig: Any) -> bytes:
    """The figure as PNG bytes: drawn on its Agg canvas and encoded as RGB (the alpha
    channel of an opaque figure is redundant) at zlib level 3, which costs two thirds of
    the default level 6 for files 10 % larger.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        A figure of :func:`new_figure`.

    Returns
    -------
    bytes
        The PNG file.
    """
    from PIL import Image

    fig.canvas.draw()
    w, h = fig.canvas.get_width_height()
    img = Image.frombuffer("RGBA", (w, h), fig.canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
    buf = io.BytesIO()
    img.convert("RGB").save(buf, format="png", compress_level=3)
    return buf.getvalue()


def rc() -> Any:
    """The figures' Matplotlib settings, as a context.

    Returns
    -------
    contextlib.AbstractContextManager
        ``matplotlib.rc_context`` of the settings (every figure is made inside it).
    """
    import matplotlib

    return matplotlib.rc_context(_RC)


def add_axes(fig: Any, left: float, bottom: float, width: float, height: float, **kw: Any) -> Any:
    """Axes at a fixed place, in inches from the figure's lower-left corner.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    left, bottom, width, height : float
        The panel's place and size (in).
    **kw
        Passed to ``Figure.add_axes`` (``sharex``: the axes keep the shared x ticks).

    Returns
    -------
    matplotlib.axes.Axes
        The axes, with at most 6 ticks an axis.
    """
    from matplotlib.ticker import MaxNLocator

    w, h = fig.get_size_inches()
    ax = fig.add_axes((left / w, bottom / h, width / w, height / h), **kw)
    if "sharex" not in kw:  # at most 6 ticks an axis: ticks are most of a figure's cost
        ax.xaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
    ax.yaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
    return ax


def log_label(v: float, pos: Any = None) -> str:  # noqa: ARG001
    """A decade as ``10⁻³`` in plain Unicode (no mathtext); '' between decades.

    Parameters
    ----------
    v : float
        The tick's value.
    pos : any
        The tick's position (Matplotlib's formatter argument; unused).

    Returns
    -------
    str
        ``1``, ``10``, ``100`` as numbers, other decades as ``10`` with a superscript.
    """
    if not v > 0:
        return ""
    e = math.log10(v)
    if abs(e - round(e)) > 1e-6:
        return ""
    k = int(round(e))
    if 0 <= k <= 2:
        return f"{v:g}"
    return "10" + str(k).translate(_SUP)


def log_axis(ax: Any, which: str = "y") -> None:
    """A log scale labelled by :func:`log_label` (call after plotting: a range of less than
    two decades is labelled at 1, 2 and 5 times each decade instead), minor ticks
    unlabelled.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The panel.
    which : {"y", "x"}
        The axis made logarithmic.
    """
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
    on the generous side: 0.6 em per character; DejaVu Sans averages 0.55).

    Parameters
    ----------
    text : str
        The text.
    width_in : float
        The room (in).
    size : float
        The font size (pt).

    Returns
    -------
    str
        ``text``, or its start and '…'.
    """
    n = int(width_in * 72.0 / (0.6 * size))
    return text if len(text) <= n else text[: max(n - 1, 1)] + "…"


def wrap(parts: list[str], width_in: float, size: float) -> list[str]:
    """``parts`` joined by '; ' into as few lines as fit ``width_in`` (each line fitted).

    Parameters
    ----------
    parts : list of str
        The pieces of text, in order (a piece is never broken).
    width_in : float
        The room (in).
    size : float
        The font size (pt).

    Returns
    -------
    list of str
        The lines.
    """
    return [fit(ln, width_in, size) for ln in _pack(parts, "; ", width_in, size)]


def _pack(pieces: list[str], sep: str, width_in: float, size: float) -> list[str]:
    """``pieces`` joined by ``sep`` into as few lines of at most ``width_in`` as they go
    (a character taken as 0.6 of the font size wide; a piece is never broken)."""
    n = int(width_in * 72.0 / (0.6 * size))
    lines: list[str] = []
    for p in pieces:
        if lines and len(lines[-1]) + len(sep) + len(p) <= n:
            lines[-1] += sep + p
        else:
            lines.append(p)
    return lines


#: Height (in) of one title line, and of the band above panels that have titles of their own.
TITLE_LINE = 0.21
PANEL_TITLE = 0.28


def title_lines(title: str, width_in: float, size: float = 9.5) -> list[str]:
    """``title`` broken at spaces into the lines that fit ``width_in`` (never shortened
    with '…': a title says what the figure is; only a single word wider than the line,
    which cannot be broken, is fitted).

    Parameters
    ----------
    title : str
        The title.
    width_in : float
        The room (in).
    size : float
        The font size (pt).

    Returns
    -------
    list of str
        The lines (at least one).
    """
    lines = _pack(title.split(" "), " ", width_in, size)
    return [fit(ln, width_in, size) for ln in lines] or [""]


def title_height(fig_width: float, title: str, sub: list[str]) -> float:
    """Height (in) of the title block of :func:`titles` (with a margin below it).

    Parameters
    ----------
    fig_width : float
        The figure's width (in).
    title : str
        The title (wrapped by :func:`title_lines`).
    sub : list of str
        The subtitle's parts (wrapped by :func:`wrap`).

    Returns
    -------
    float
        The height (in).
    """
    n_title = len(title_lines(title, fig_width - 0.3))
    return 0.2 + TITLE_LINE * (n_title + len(wrap(sub or [], fig_width - 0.3, 8.5)))


def legend_layout(labels: list[str], width_in: float, size: float = 8.0) -> tuple[int, float]:
    """Columns and height (in) of a legend band of ``labels`` across ``width_in``.

    Parameters
    ----------
    labels : list of str
        The entries.
    width_in : float
        The band's width (in).
    size : float
        The font size (pt).

    Returns
    -------
    (int, float)
        The columns (balanced: no column of one entry) and the band's height (in).
    """
    em = size / 72.0
    longest = max((len(s) for s in labels), default=1)
    entry = longest * 0.6 * em + 2.2 * em + 0.8 * em + 1.0 * em
    ncol = max(1, min(len(labels), int(width_in / entry)))
    rows = math.ceil(len(labels) / ncol)
    ncol = math.ceil(len(labels) / rows)  # balanced: no column of one entry
    return ncol, rows * 1.45 * em + 0.12


def legend_below(fig: Any, handles: list, labels: list[str], height_in: float, ncol: int) -> Any:
    """A legend band centred at the bottom of the figure, ``height_in`` tall.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    handles, labels : list
        The entries' lines or markers and their texts.
    height_in : float
        The band's height (in; :func:`legend_layout`).
    ncol : int
        Columns (:func:`legend_layout`).

    Returns
    -------
    matplotlib.legend.Legend
        The legend.
    """
    h = fig.get_size_inches()[1]
    return fig.legend(
        handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.04 / h), ncol=ncol,
        handlelength=2.2, columnspacing=1.0, borderaxespad=0.0, borderpad=0.2,
    )  # fmt: skip


def titles(fig: Any, title: str, sub: list[str] | None = None) -> None:
    """The centred title at the top (wrapped, never cut) and the ``sub`` parts wrapped
    below it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (its top :func:`title_height` inches are the title block's).
    title : str
        The title (wrapped by :func:`title_lines`).
    sub : list of str, optional
        The subtitle's parts.
    """
    w, h = fig.get_size_inches()
    head = title_lines(title, w - 0.3)
    for k, line in enumerate(head):
        fig.text(0.5, 1 - (0.08 + TITLE_LINE * k) / h, line, ha="center", va="top", fontsize=9.5)
    for k, line in enumerate(wrap(sub or [], w - 0.3, 8.5)):
        fig.text(0.5, 1 - (0.08 + TITLE_LINE * (k + len(head))) / h, line, ha="center",
                 va="top", fontsize=8.5, color="0.25")  # fmt: skip


def legend_handle(**kw: Any) -> Any:
    """A legend entry's line or marker (drawn in the legend only).

    Parameters
    ----------
    **kw
        ``Line2D`` properties (colour, line style and width, marker).

    Returns
    -------
    matplotlib.lines.Line2D
        A line without data.
    """
    from matplotlib.lines import Line2D

    return Line2D([], [], **kw)


def square_limits(ax: Any, window: tuple, width_in: float, height_in: float) -> None:
    """Equal scales on x and y: ``window`` widened to the panel's aspect ratio.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The panel.
    window : tuple of float
        (x0, x1, y0, y1) to show (m).
    width_in, height_in : float
        The panel's size (in).
    """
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


def stacked(n: int, width: float, band: float, panel_h: float, top: float) -> tuple[Any, list]:
    """A figure with ``n`` panels stacked on a shared time axis (x labels at the bottom).

    Parameters
    ----------
    n : int
        Panels.
    width : float
        The figure's width (in).
    band : float
        The legend band's height (in) below the panels.
    panel_h : float
        Each panel's height (in).
    top : float
        The title block's height (in).

    Returns
    -------
    (Figure, list of Axes)
        The figure and its panels, top first.
    """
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


def tau_style(j: int) -> dict[str, Any]:
    """τ1 solid and wide, τ2 dashed on top, further inputs dash-dot/dotted.

    Parameters
    ----------
    j : int
        The input's index.

    Returns
    -------
    dict
        ``ls`` and ``lw`` of its curve.
    """
    ls, lw = STYLES[j % len(STYLES)]
    return {"ls": ls, "lw": lw}


def startup_titles(ax: Any, side: Any, split: dict[str, Any], what: str, **kw: Any) -> None:
    """A torque panel clipped to the range after the start-up, and the start-up panel
    beside it at full scale (:func:`bhq.engine.figures.view.startup_split`), with titles
    that say so.

    Parameters
    ----------
    ax, side : matplotlib.axes.Axes
        The main panel and the start-up panel.
    split : dict
        :func:`bhq.engine.figures.view.startup_split`'s answer.
    what : str
        What the main panel shows (the start of its title).
    **kw
        Text properties of the start-up panel's title.
    """
    ax.set_ylim(*split["ylim"])
    ax.set_title(f"{what}; the start-up (peak {split['peak']:.3g} N m) is clipped here")
    side.set_xlim(0.0, split["t_window"])
    side.set_xlabel("t (s)")
    dots = "; dots: samples" if split["marks"] else ""
    side.set_title(f"start-up: first {split['t_window']:.3g} s at full scale{dots}", **kw)
