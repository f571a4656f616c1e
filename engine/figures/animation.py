"""Animations of a run folder: ``bhq animate RUN_DIR`` (and ``bhq sim --animate``).

A run folder (:mod:`bhq.engine.run.folders`) holds ``trajectory.csv``, ``config.toml`` and
``metrics.json``; the animation is drawn from them alone.  ``config.toml`` names the model
and the path; ``trajectory.csv`` has q at every output sample; ``metrics.json`` the plant's
parameters (the radius, the lengths of the internal bodies), its status and title.

What is drawn (one figure per frame, four panels):

* **the plane**, from above: the reference path f(x, y) = 0 (the zero contour of f over the
  window; a path made of pieces each segment where the robot may follow it, as in
  ``path.png``), or a trajectory's reference p_d(t) or a goal's planned rolls (an open loop
  follows none), the trace of the contact point up to the frame's time, the robot and its
  direction of forward rolling; the time in the title; the legend below the panel (outside
  it: it covers no part of the run);
* **close-ups** following the robot, ±1.6 R about its centre: from **above** (ground x, y),
  from the **side** (the vertical plane of forward rolling, t = (sin ψ, −cos ψ, 0) to the right)
  and from **behind** (the vertical plane of the shaft's heading n = (cos ψ, sin ψ, 0): the
  lean β and the tilt α).  Each shows the shell, a **marked meridian** (the great circle of
  the shell frame's x-z plane, with a dot at its +z pole; it shows the shell's orientation for
  every model, a ball without internals too), the ground and, for a model with joints, every
  body on them: a joint on the shell is drawn as the shaft along its axis, a body whose centre
  of mass is off its joint as a link and a mass.

Orientations are rebuilt from the columns of ``trajectory.csv``: the shell's Z-Y-X angles,
R_shell = R_z(ψ) R_y(β) R_x(φ) (docs/derivation.md §1), and each joint's rotation about its
axis by its coordinate, R_child = R_parent Rot(axis, q_j) (Rodrigues, §8.1), the joint axes,
origins and offsets from the model's source (:mod:`bhq.codegen.models`; a model given only as
a generated module has no joint description: its shell is drawn alone).

Output: ``RUN_DIR/animation.gif`` (matplotlib's Pillow writer) and, where ffmpeg exists,
``animation.mp4``; written atomically (a temporary file renamed into place).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bhq.errors import BhqError

__all__ = [
    "Joint3D",
    "RunData",
    "load_run",
    "shell_rotation",
    "rotation_about",
    "body_frames",
    "frame_indices",
    "animate_run",
    "check_replaceable",
    "MARK",
    "DEFAULT_FRAMES",
    "DEFAULT_FPS",
    "MAX_FRAMES",
    "StreamingGifWriter",
]

#: Frames of an animation (evenly spaced in time over the run) and its frame rate.
DEFAULT_FRAMES = 200
DEFAULT_FPS = 12.0
#: Most frames of an animation.  Each frame is drawn and encoded in about 25 ms and adds
#: 30-100 kB to the GIF: 2000 frames are about a minute of work, a GIF of tens of MB and
#: nearly 3 minutes at 12 frames per second, which shows any run; 10x more would be a
#: GIF no viewer plays smoothly, after 10 minutes of drawing.
MAX_FRAMES = 2000
_DPI = 80
_CLOSE = 1.6  # half-width of the close-ups, in radii


@dataclass(frozen=True)
class Joint3D:
    """A joint of the model, numeric: ``parent``/``child`` body names, unit ``axis``, ``origin``
    (parent frame), the child's centre-of-mass ``offset`` (child frame), its ``coordinate``
    (a column of trajectory.csv) and ``kind``; ``mass`` of the child (kg)."""

    name: str
    parent: str
    child: str
    axis: np.ndarray
    origin: np.ndarray
    offset: np.ndarray
    coordinate: str
    kind: str
    mass: float


@dataclass
class RunData:
    """What an animation needs from a run folder."""

    folder: Path
    t: np.ndarray
    columns: dict[str, np.ndarray]
    model: str
    radius: float
    path: Any
    joints: list[Joint3D] = field(default_factory=list)
    fixed: list[tuple[str, np.ndarray, float]] = field(default_factory=list)  # shell bodies
    title: str = ""
    note: str = ""
    #: A trajectory's reference or a goal's planned rolls: (x, y, label), or None.
    reference: tuple[np.ndarray, np.ndarray, str] | None = None

    @property
    def n(self) -> int:
        return int(self.t.size)


# -- reading a run folder ------------------------------------------------------------------
def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    try:
        with open(path, encoding="utf-8") as fh:
            header = fh.readline().strip()
            rows = [ln for ln in fh if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise BhqError(f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}") from None
    names = [c.strip() for c in header.split(",")] if header else []
    if not rows:
        return names, np.zeros((0, len(names)))
    try:
        data = np.array([[float(x) for x in ln.split(",")] for ln in rows], dtype=float)
    except ValueError:
        raise BhqError(f"{path} is not a bhq trajectory (a row is not numbers)") from None
    if data.shape[1] != len(names):
        raise BhqError(
            f"{path} is not a bhq trajectory ({data.shape[1]} values, {len(names)} columns)"
        )
    return names, data


#: The wall-clock bound (s) on reading a model file's joints for the picture.
_READ_LIMIT = 60.0


def _model_joints(model: str, values: dict[str, float]):
    """The joints and shell-fixed bodies of a model source, numeric.

    A model file is user code: it is read in a child process under :data:`_READ_LIMIT`
    (:func:`bhq.engine.limits.run_isolated`), so nothing it does at import can end or hang
    the animation; a built-in's source is bhq's own and is read here.

    Raises
    ------
    BhqError
        The model has no source to read (a generated module file), or reading it failed.
    """
    from bhq.engine.model.load import builtin_models

    if model in builtin_models():
        return _joints_of(model, values)
    from bhq.engine.limits import run_isolated

    why = f"reading model file {model} took longer than {_READ_LIMIT:g} s"
    return run_isolated(lambda emit: _joints_of(model, values), _READ_LIMIT, why)


def _joints_of(model: str, values: dict[str, float]):
    import sympy as sp

    from bhq.engine.ondemand import model_spec

    spec = model_spec(model)
    sub = {p.symbol: values.get(p.name, p.default) for p in spec.parameters}

    def num(m) -> np.ndarray:
        return np.array([float(sp.sympify(e).xreplace(sub)) for e in m], dtype=float)

    joints = []
    for j in spec.joints:
        axis = num(j.axis)
        nrm = float(np.linalg.norm(axis))
        joints.append(
            Joint3D(
                j.name, j.parent, j.child.name, axis / (nrm or 1.0), num(j.origin),
                num(j.child.offset), str(j.coordinate), j.kind,
                float(sp.sympify(j.child.mass).xreplace(sub)),
            )
        )  # fmt: skip
    fixed = [(b.name, num(b.offset), float(sp.sympify(b.mass).xreplace(sub))) for b in spec.bodies]
    return joints, fixed


def _run_files(d: Path) -> None:
    """Raise :class:`BhqError` unless ``d`` is a folder with trajectory.csv and config.toml."""
    if not d.is_dir():
        raise BhqError(f"{str(d)!r} is not a directory (bhq animate needs a run folder)")
    missing = [f for f in ("trajectory.csv", "config.toml") if not (d / f).is_file()]
    if missing:
        raise BhqError(
            f"{str(d)!r} is not a run folder: it has no {' and no '.join(missing)} "
            "(bhq sim writes one)"
        )


#: The columns of trajectory.csv an animation needs (the shell's position and angles).
_NEED = ("t", "x", "y", "beta", "phi", "psi")


def _trajectory(d: Path) -> tuple[list[str], dict[str, np.ndarray]]:
    """The column names of ``d/trajectory.csv`` and its columns by name, checked."""
    names, data = _read_csv(d / "trajectory.csv")
    lacking = [c for c in _NEED if c not in names]
    if lacking:
        raise BhqError(f"{d / 'trajectory.csv'} has no column {', '.join(lacking)}: not a bhq run")
    if data.shape[0] == 0:
        raise BhqError(f"the run in {str(d)!r} has no frames: trajectory.csv has no rows")
    return names, {n: data[:, i] for i, n in enumerate(names)}


def _metrics(d: Path) -> dict[str, Any]:
    """``d/metrics.json`` (an empty dict if it is missing or unreadable)."""
    if not (d / "metrics.json").is_file():
        return {}
    try:
        return json.loads((d / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return {}


def _shell(model: str, values: dict[str, float]) -> tuple[float, str, str]:
    """The shell's radius (the plant's value, else the model's default), the model's name
    and a note if the model cannot be loaded (then R = 0.1 m unless the run says)."""
    from bhq.engine.model.load import load_model

    try:
        mod = load_model(model, quiet=True).module
        pnames = [p.name for p in mod.PARAMETERS]
        defaults = {p.name: p.default for p in mod.PARAMETERS}
        radius = float(values.get(pnames[mod.RADIUS], defaults[pnames[mod.RADIUS]]))
        return radius, mod.NAME, ""
    except BhqError:
        radius = float(values.get("R", 0.1))
        return (
            radius,
            str(model),
            f"model {model!r} not loadable: shell drawn with R = {radius:g} m",
        )


def load_run(folder: str | Path) -> RunData:
    """Read a run folder (see the module docstring).

    Parameters
    ----------
    folder : path
        A run folder (trajectory.csv, config.toml and, if there, metrics.json).

    Returns
    -------
    RunData
        The trajectory's columns, the model's shell radius, joints and shell-fixed bodies
        (none if the model has no source to read), the path (None if it cannot be
        loaded), the title and a note on what is not drawn.

    Raises
    ------
    BhqError
        One line: not a folder, not a run (no trajectory.csv or config.toml), a trajectory
        without the shell's columns, or one with no rows (no frames).
    """
    from bhq.engine.config import load_toml

    d = Path(folder)
    _run_files(d)
    names, cols = _trajectory(d)
    cfg = load_toml(d / "config.toml")
    metrics = _metrics(d)
    values = dict(metrics.get("plant_parameters") or {})
    radius, model_name, note = _shell(cfg.model, values)
    joints, fixed = [], []
    try:
        joints, fixed = _model_joints(cfg.model, values)
    except BhqError:
        if any(c not in _NEED and c in names for c in ("theta", "alpha")):
            note = note or "no model source: internal bodies not drawn"
    joints = [j for j in joints if j.coordinate in cols]
    ctrl = metrics.get("controller") or cfg.controller or ""
    path, reference, what = _followed(cfg, metrics, cols, ctrl)
    status = metrics.get("status", "")
    title = f"{what} — {ctrl}, model {model_name}"
    if status and status != "ok":
        title += f" [{status}]"
    return RunData(d, cols["t"], cols, model_name, radius, path, joints, fixed, title, note,
                   reference)  # fmt: skip


def _followed(cfg: Any, metrics: dict[str, Any], cols: dict[str, np.ndarray], ctrl: str):
    """What the run followed, for the plane: (the path or None, the reference or None,
    its name for the title).  A path task's path (None if it cannot be loaded); a
    trajectory's reference p_d(t) or a goal's planned rolls from their columns; an open
    loop follows nothing (its path only measured e_p)."""
    from bhq.engine.model.loop import OPEN_LOOP
    from bhq.engine.tasks.paths import load_path

    task = metrics.get("task", "path")
    name = metrics.get("path", cfg.path)
    if ctrl == OPEN_LOOP:
        return None, None, f"inputs {metrics.get('inputs', cfg.inputs or '')}"
    if task != "path":
        ref = None
        if "xd" in cols and "yd" in cols:
            label = "reference p_d(t)" if task == "trajectory" else "planned rolls"
            ref = (cols["xd"], cols["yd"], label)
        return None, ref, name
    try:
        return load_path(cfg.path), None, name
    except BhqError:
        return None, None, name


# -- orientations --------------------------------------------------------------------------
def shell_rotation(beta: np.ndarray, phi: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """R_shell = R_z(ψ) R_y(β) R_x(φ) (docs/derivation.md §1).

    Parameters
    ----------
    beta, phi, psi : numpy.ndarray
        The shell's Z-Y-X angles (rad), shape (N,).

    Returns
    -------
    numpy.ndarray
        The rotations, shape (N, 3, 3).
    """
    cb, sb, cf, sf, cp, sp_ = (np.cos(beta), np.sin(beta), np.cos(phi), np.sin(phi),
                               np.cos(psi), np.sin(psi))  # fmt: skip
    R = np.empty(beta.shape + (3, 3))
    R[..., 0, 0] = cp * cb
    R[..., 0, 1] = cp * sb * sf - sp_ * cf
    R[..., 0, 2] = cp * sb * cf + sp_ * sf
    R[..., 1, 0] = sp_ * cb
    R[..., 1, 1] = sp_ * sb * sf + cp * cf
    R[..., 1, 2] = sp_ * sb * cf - cp * sf
    R[..., 2, 0] = -sb
    R[..., 2, 1] = cb * sf
    R[..., 2, 2] = cb * cf
    return R


def rotation_about(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rot(axis, angle) = I + sin a K + (1 − cos a) K² (Rodrigues), K the cross-product
    matrix of the unit ``axis``.

    Parameters
    ----------
    axis : numpy.ndarray
        Unit axis, shape (3,).
    angle : numpy.ndarray
        Angles (rad), shape (N,).

    Returns
    -------
    numpy.ndarray
        The rotations, shape (N, 3, 3).
    """
    u = np.asarray(axis, dtype=float)
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    a = np.asarray(angle, dtype=float)[..., None, None]
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)


def body_frames(run: RunData) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every body's rotation and origin relative to the shell's centre: the shell's from its
    angles, each joint's child R_child = R_parent Rot(axis, q_j) (revolute) or shifted by
    q_j along its axis (prismatic).

    Parameters
    ----------
    run : RunData
        The run (its columns and joints, parents before children).

    Returns
    -------
    dict
        Body name → (rotations (N, 3, 3), origins (N, 3)).
    """
    c = run.columns
    R = shell_rotation(c["beta"], c["phi"], c["psi"])
    frames = {"shell": (R, np.zeros((run.n, 3)))}
    for j in run.joints:
        Rp, op = frames[j.parent]
        q = c[j.coordinate]
        if j.kind == "revolute":
            rel, off = rotation_about(j.axis, q), np.broadcast_to(j.origin, (run.n, 3))
        else:  # prismatic: a slide along the axis
            rel, off = np.broadcast_to(np.eye(3), (run.n, 3, 3)), j.origin + q[:, None] * j.axis
        frames[j.child] = (Rp @ rel, op + np.einsum("nij,nj->ni", Rp, off))
    return frames


def _check_frames(frames: Any) -> None:
    if isinstance(frames, bool) or not isinstance(frames, int | np.integer) or frames < 1:
        raise BhqError(f"--frames must be >= 1, got {frames}")
    if frames > MAX_FRAMES:
        raise BhqError(
            f"--frames must be at most {MAX_FRAMES} (about {MAX_FRAMES / DEFAULT_FPS / 60:.0f} "
            f"minutes at {DEFAULT_FPS:g} frames per second), got {frames}"
        )


def frame_indices(n_rows: int, frames: int) -> np.ndarray:
    """Rows of trajectory.csv drawn: ``frames`` rows evenly spaced in time (all if fewer).

    Parameters
    ----------
    n_rows : int
        Rows of trajectory.csv.
    frames : int
        Frames wanted.

    Returns
    -------
    numpy.ndarray
        Increasing row indices (at most ``frames``).

    Raises
    ------
    BhqError
        ``frames`` below 1 or above :data:`MAX_FRAMES`.
    """
    _check_frames(frames)
    return np.unique(np.round(np.linspace(0, n_rows - 1, min(frames, n_rows))).astype(int))


# -- drawing -------------------------------------------------------------------------------
def _window(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    span = max(float(np.ptp(x)), float(np.ptp(y)), 1.0)
    return 0.5 * (x.min() + x.max()), 0.5 * (y.min() + y.max()), 0.6 * span + 0.5


def _figure(run: RunData):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 6.0), dpi=_DPI)
    FigureCanvasAgg(fig)
    # the bottom 17 % holds the plane's axis labels and, below them, its legend (outside
    # the axes: a legend inside would cover the robot wherever the run passes under it)
    gs = fig.add_gridspec(3, 2, width_ratios=(2.3, 1.0), left=0.07, right=0.99, bottom=0.17,
                          top=0.92, wspace=0.08, hspace=0.3)  # fmt: skip
    plane = fig.add_subplot(gs[:, 0])
    views = [fig.add_subplot(gs[k, 1]) for k in range(3)]
    return fig, plane, views


def _path_fields(path: Any, xy: np.ndarray) -> list[np.ndarray]:
    """The path's f on the grid ``xy``, one field a curve to draw: a path made of pieces
    gives each segment's f where the robot may follow it (from its switch on, until its
    own condition holds: NaN there), as in ``path.png``; a single path its f."""
    segs = getattr(path, "segments", ())
    with np.errstate(all="ignore"):
        if len(segs) < 2:
            return [np.asarray(path.f(xy), dtype=float)]
        out = []
        for seg in segs:
            F = np.asarray(seg.path.f(xy), dtype=float)
            if seg.g is not None:
                F[np.asarray(seg.g(xy)) < 0] = np.nan
            out.append(F)
    return out


def _draw_path(ax: Any, path: Any, window: tuple[float, float, float]) -> bool:
    """The path on the plane (a polyline through its waypoints, else the zero contours of
    :func:`_path_fields` over the ``window`` (cx, cy, half)); whether anything was drawn."""
    style = {"color": "tab:gray", "ls": "--", "lw": 1.2}
    wp = getattr(path, "waypoints", None)
    if wp is not None:
        ax.plot(wp[:, 0], wp[:, 1], marker="D", ms=3, **style)
        return True
    cx, cy, half = window
    X, Y = np.meshgrid(np.linspace(cx - half, cx + half, 161),
                       np.linspace(cy - half, cy + half, 161))  # fmt: skip
    drawn = False
    for F in _path_fields(path, np.stack([X, Y], axis=-1)):
        ok = np.isfinite(F)
        if ok.any() and np.min(F[ok]) < 0 < np.max(F[ok]):
            ax.contour(X, Y, np.ma.masked_invalid(F), levels=[0.0], colors=style["color"],
                       linestyles=style["ls"], linewidths=style["lw"])  # fmt: skip
            drawn = True
    return drawn


class _Scene:
    """The artists of the four panels, created once and updated per frame."""

    VIEWS = ("from above (x, y)", "from the side (forward, up)", "from behind (shaft, up)")

    def __init__(self, run: RunData) -> None:
        self.run = run
        self.fig, self.plane, self.views = _figure(run)
        self.frames = body_frames(run)
        self._draw_plane()
        R = run.radius
        s = np.linspace(0, 2 * np.pi, 73)
        self.meridian = R * np.stack([np.cos(s), np.zeros_like(s), np.sin(s)], axis=-1)
        self.pole = np.array([0.0, 0.0, R])
        self.art = [self._draw_view(k, v, s) for k, v in enumerate(self.views)]
        if run.note:
            self.fig.text(0.01, 0.01, run.note, fontsize=7, color="0.4")
        # Blitting: the static figure is drawn once; a frame redraws only what moves.
        self.dynamic = [self.trace, self.dot, self.arrow, self.title]
        if self.ref_line is not None:  # a robot on its reference would hide it
            self.dynamic.insert(1, self.ref_line)
        for a in self.art:
            self.dynamic += [a["meridian"], a["pole"], *a["shafts"], *a["links"], *a["masses"]]
            self.dynamic += [a["trail"]] if "trail" in a else []
        for art in self.dynamic:
            art.set_animated(True)
        self.fig.canvas.draw()
        self.background = self.fig.canvas.copy_from_bbox(self.fig.bbox)

    def _draw_plane(self) -> None:
        """The plane from above: the path's zero contour (or a trajectory's reference, a
        goal's plan), the whole trace faint, the artists that move (the trace so far, the
        robot, its rolling direction, the title) and the legend below the panel."""
        from bhq.engine.figures.kit import fit

        run, ax = self.run, self.plane
        x, y = run.columns["x"], run.columns["y"]
        cx, cy, half = _window(x, y)
        if run.path is not None and _draw_path(ax, run.path, (cx, cy, half)):
            ax.plot([], [], "--", color="tab:gray",
                    label=fit(f"path f = 0: {run.path.formula}", 3.2, 8))  # fmt: skip
        self.ref_line = None
        if run.reference is not None:  # above the trace (redrawn after it each frame)
            xr, yr, label = run.reference
            (self.ref_line,) = ax.plot(xr, yr, color="k", ls=(0, (4, 2.5)), lw=1.1, zorder=3,
                                       label=label)  # fmt: skip
        ax.plot(x, y, color="tab:blue", lw=0.6, alpha=0.25)
        (self.trace,) = ax.plot([], [], color="tab:blue", lw=1.6, label="trace")
        (self.dot,) = ax.plot([], [], "o", color="tab:red", ms=7, label="robot")
        (self.arrow,) = ax.plot([], [], "-", color="tab:red", lw=2)
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(True, alpha=0.3)
        self.legend = self._legend_below()
        self.arrow_len = 0.08 * half
        self.title = ax.set_title("", fontsize=10)

    def _legend_below(self) -> Any:
        """The plane's legend in one row under its axis label (centred on the panel, in
        the figure's bottom band: outside every panel)."""
        from matplotlib.transforms import blended_transform_factory

        ax = self.plane
        handles, labels = ax.get_legend_handles_labels()
        where = blended_transform_factory(ax.transAxes, self.fig.transFigure)
        return ax.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.045),
                         bbox_transform=where, ncol=len(labels), fontsize=8, frameon=False,
                         borderaxespad=0.0)  # fmt: skip

    def _draw_view(self, k: int, v: Any, s: np.ndarray) -> dict[str, Any]:
        """Close-up ``k`` (:attr:`VIEWS`) on axes ``v``: the shell's outline (``s``: the
        angles of its polygon), the ground, and the artists that move (meridian, pole,
        shafts, links and masses; from above, the recent trail)."""
        R = self.run.radius
        v.set_xlim(-_CLOSE * R, _CLOSE * R)
        v.set_ylim(-_CLOSE * R, _CLOSE * R)
        v.set_aspect("equal")
        v.set_xticks([])
        v.set_yticks([])
        v.set_title(self.VIEWS[k], fontsize=8)
        circ = np.stack([np.cos(s), np.sin(s)], axis=-1) * R
        v.plot(circ[:, 0], circ[:, 1], color="0.35", lw=1.2)
        if k > 0:
            v.axhline(-R, color="tab:brown", lw=1.5)
        a = {
            "meridian": v.plot([], [], color="tab:orange", lw=1.2)[0],
            "pole": v.plot([], [], "o", color="tab:orange", ms=4)[0],
            "shafts": [v.plot([], [], color="0.2", lw=3)[0] for j in self.run.joints
                       if j.parent == "shell"],
            "links": [v.plot([], [], color="tab:purple", lw=1.5)[0] for _ in self._masses()],
            "masses": [v.plot([], [], "o", color="tab:purple", ms=8)[0] for _ in self._masses()],
        }  # fmt: skip
        if k == 0:
            a["trail"] = v.plot([], [], color="tab:blue", lw=1.0, alpha=0.7)[0]
        return a

    def blit(self, i: int) -> None:
        """Draw frame ``i`` onto the canvas (the background restored, the moving artists drawn)."""
        self.draw(i)
        canvas = self.fig.canvas
        canvas.restore_region(self.background)
        for art in self.dynamic:
            art.axes.draw_artist(art)

    def _masses(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(body, joint origin in its parent frame, centre-of-mass offset) of every body drawn
        as a link and a mass (an offset centre of mass)."""
        out = [(j.child, j.origin, j.offset) for j in self.run.joints
               if np.linalg.norm(j.offset) > 1e-12]  # fmt: skip
        out += [("shell", np.zeros(3), off) for _, off, _ in self.run.fixed
                if np.linalg.norm(off) > 1e-12]  # fmt: skip
        return out

    def _project(self, p: np.ndarray, k: int, t: np.ndarray, n: np.ndarray) -> tuple:
        """Points p (…, 3) relative to the centre in view k: (horizontal, vertical)."""
        if k == 0:
            return p[..., 0], p[..., 1]
        axis = t if k == 1 else n
        return p @ axis, p[..., 2]

    def draw(self, i: int) -> None:
        run, c, R = self.run, self.run.columns, self.run.radius
        x, y, psi = c["x"][i], c["y"][i], c["psi"][i]
        t = np.array([math.sin(psi), -math.cos(psi), 0.0])
        n = np.array([math.cos(psi), math.sin(psi), 0.0])
        self.trace.set_data(c["x"][: i + 1], c["y"][: i + 1])
        self.dot.set_data([x], [y])
        self.arrow.set_data([x, x + self.arrow_len * t[0]], [y, y + self.arrow_len * t[1]])
        self.title.set_text(f"{run.title}\nt = {run.t[i]:7.2f} s")
        Rs = self.frames["shell"][0][i]
        mer = self.meridian @ Rs.T
        pole = Rs @ self.pole
        shafts = [
            np.stack([-0.95 * R * (Rs @ j.axis), 0.95 * R * (Rs @ j.axis)])
            for j in run.joints if j.parent == "shell"
        ]  # fmt: skip
        links = []
        for body, origin, off in self._masses():
            Rb, ob = self.frames[body][0][i], self.frames[body][1][i]
            parent = next((j.parent for j in run.joints if j.child == body), "shell")
            o = self.frames[parent][1][i] + self.frames[parent][0][i] @ origin
            if body == "shell":
                o, ob = np.zeros(3), np.zeros(3)
            links.append(np.stack([o, ob + Rb @ off]))
        lo = max(0, i - 400)
        for k, a in enumerate(self.art):
            a["meridian"].set_data(*self._project(mer, k, t, n))
            a["pole"].set_data(*[[v] for v in self._project(pole, k, t, n)])
            for art, seg in zip(a["shafts"], shafts, strict=True):
                art.set_data(*self._project(seg, k, t, n))
            for art, m, seg in zip(a["links"], a["masses"], links, strict=True):
                art.set_data(*self._project(seg, k, t, n))
                m.set_data(*[[v] for v in self._project(seg[1], k, t, n)])
            if k == 0:
                a["trail"].set_data(c["x"][lo : i + 1] - x, c["y"][lo : i + 1] - y)


#: The palette index of a frame's unchanged pixels (the palette has at most this many
#: colours of its own).
_TRANSPARENT = 127


class StreamingGifWriter:
    """A GIF written frame by frame as the scene blits them: memory holds the frame being
    encoded and the previous one (for its changed rectangle), not the animation.

    matplotlib's ``PillowWriter`` keeps every frame until ``finish`` (and Pillow's
    ``save(append_images=...)`` does too, to compare them), ~750 kB a frame: 573 MB for 600.
    Here each frame is written as soon as it is grabbed, with Pillow's own GIF encoder
    (:func:`PIL.GifImagePlugin.getheader` / :func:`~PIL.GifImagePlugin.getdata`): the
    global palette from the first frame (every artist is in it: no colour flicker), each
    later frame as the rectangle where its pixels differ from the previous one, drawn over
    it (disposal 0) — what Pillow's multi-frame save writes.
    """

    def __init__(self, fps: float) -> None:
        self.fps = fps
        self._ms = int(1000 / fps)  # as matplotlib's PillowWriter
        self._fp: Any = None
        self._palette: Any = None
        self._prev: np.ndarray | None = None
        self.frames = 0

    def setup(self, fig: Any, outfile: str, dpi: float | None = None) -> None:
        self.fig = fig
        self._fp = open(outfile, "wb")  # noqa: SIM115  (closed in finish/close)

    def grab_frame(self, **savefig_kwargs: Any) -> None:
        from PIL import GifImagePlugin, Image

        canvas = self.fig.canvas
        size = canvas.get_width_height()
        im = Image.frombuffer("RGBA", size, bytes(canvas.buffer_rgba()), "raw", "RGBA", 0, 1)
        im = im.convert("RGB")
        if self._palette is None:
            # One palette for the whole animation; mapping to it costs a fifth of Pillow's
            # median-cut quantisation of every frame.  At most 127 colours, padded to 128
            # with copies of the first (a tie maps to the first): index 127 is then free
            # for the transparency of the frames' unchanged pixels.
            pal = im.quantize(_TRANSPARENT, method=Image.Quantize.FASTOCTREE,
                              dither=Image.Dither.NONE)  # fmt: skip
            rgb = pal.getpalette()[: 3 * _TRANSPARENT]
            rgb += rgb[:3] * (_TRANSPARENT + 1 - len(rgb) // 3)
            pal.putpalette(rgb)
            self._palette = pal
        q = im.quantize(palette=self._palette, dither=Image.Dither.NONE)
        idx = np.asarray(q)
        fp = self._fp
        params: dict[str, Any] = {"duration": self._ms}
        if self._prev is None:
            info = {"loop": 0, "duration": self._ms, "optimize": False, "comment": MARK}
            header, _ = GifImagePlugin.getheader(q, None, info)
            fp.write(b"".join(header))
            part, offset = q, (0, 0)
        else:
            diff = idx != self._prev
            rows, cols = np.flatnonzero(diff.any(axis=1)), np.flatnonzero(diff.any(axis=0))
            if rows.size == 0:  # the same picture: one unchanged pixel keeps its time
                r0, r1, c0, c1 = 0, 1, 0, 1
            else:
                r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
            sub = idx[r0:r1, c0:c1]
            offset = (c0, r0)
            if not (sub == _TRANSPARENT).any():
                # The unchanged pixels of the rectangle transparent (they show the previous
                # frame): long runs of one index, which LZW compresses (as Pillow does).
                sub = np.where(diff[r0:r1, c0:c1], sub, np.uint8(_TRANSPARENT))
                params["transparency"] = _TRANSPARENT
            part = Image.fromarray(np.ascontiguousarray(sub, dtype=np.uint8), mode="P")
            part.putpalette(self._palette.getpalette())
        for chunk in GifImagePlugin.getdata(part, offset=offset, **params):
            fp.write(chunk)
        self._prev = idx
        self.frames += 1

    def finish(self) -> None:
        if self._fp is not None:
            self._fp.write(b";")  # the GIF trailer
            self.close()

    def close(self) -> None:
        fp, self._fp = self._fp, None
        if fp is not None:
            fp.close()


def _writers(gif: Path, mp4: Path | None, fps: float):
    """The GIF streamed frame by frame (:class:`StreamingGifWriter`) and matplotlib's FFmpeg
    writer, both taking each frame from the canvas the scene has blitted (matplotlib's own
    ``grab_frame`` would redraw the whole figure: ~10x slower)."""
    from matplotlib.animation import FFMpegWriter

    class BlitFFMpegWriter(FFMpegWriter):
        def grab_frame(self, **savefig_kwargs):
            self._proc.stdin.write(bytes(self.fig.canvas.buffer_rgba()))

    out: list[tuple[Any, Path]] = [(StreamingGifWriter(fps), gif)]
    if mp4 is not None and FFMpegWriter.isAvailable():
        w = BlitFFMpegWriter(fps=fps, codec="libx264", metadata={"comment": MARK.decode()},
                             extra_args=["-pix_fmt", "yuv420p"])  # fmt: skip
        out.append((w, mp4))
    return out


#: What every animation bhq writes carries (the GIF's comment extension, the MP4's comment
#: metadata): a file at ``--out`` is replaced only if it has it, or lies in a run folder.
MARK = b"made by bhq animate"
#: A file larger than this is no animation of bhq's (600 frames: 1.4 MB): not read whole.
_MARK_SCAN = 64 << 20


def check_replaceable(path: Path) -> None:
    """Raise :class:`BhqError` unless bhq may write its animation at ``path``: nothing is
    there, or bhq made it — it lies in a bhq run folder (:data:`bhq.engine.run.folders.MARKER`
    of kind ``run``) or it carries :data:`MARK`.  A user's ``--out movie.gif`` is never
    overwritten.

    Parameters
    ----------
    path : Path
        Where the animation would be written.

    Raises
    ------
    BhqError
        Something is there that bhq did not make (or it cannot be read).
    """
    from bhq.engine.run.folders import output_kind

    if not os.path.lexists(path):
        return
    if not path.is_file():
        raise BhqError(f"{str(path)!r} exists and is not a file; choose another --out")
    if output_kind(path.parent) == "run":
        return
    try:
        if path.stat().st_size <= _MARK_SCAN and MARK in path.read_bytes():
            return
    except OSError as exc:
        raise BhqError(f"cannot read {str(path)!r}: {exc.strerror or exc}") from None
    raise BhqError(
        f"{str(path)!r} exists and was not written by bhq animate; bhq does not overwrite a "
        "file it did not make: choose another --out, or remove it yourself"
    )


def _run_deadline() -> float | None:
    """The deadline of this process's last run, if a run was made here (no import)."""
    import sys

    run_mod = sys.modules.get("bhq.engine.run.simulate")
    return run_mod.last_deadline() if run_mod is not None else None


def animate_run(
    folder: str | Path,
    out: str | Path | None = None,
    *,
    frames: int = DEFAULT_FRAMES,
    fps: float = DEFAULT_FPS,
    mp4: bool = True,
    deadline: float | None = None,
) -> dict[str, Any]:
    """Write the animation of the run in ``folder``; return what was written.

    Frames are streamed to the file as they are drawn (:class:`StreamingGifWriter`): the
    memory used does not grow with ``frames``.  The files get the mode the umask gives a
    new file (0644 under umask 022).

    Parameters
    ----------
    folder : path
        A run folder (trajectory.csv, config.toml, metrics.json).
    out : path, optional
        The GIF (default ``folder/animation.gif``); the MP4 goes beside it (same stem).
    frames, fps : int, float
        Frames (evenly spaced in time over the run; all rows if fewer) and frames per second.
    mp4 : bool
        Also write an MP4 where ffmpeg exists.
    deadline : float, optional
        A ``time.monotonic()`` value after which no more frames are drawn (the animation
        ends there, whole, and ``note`` says so); default the deadline of this process's
        last run (:func:`bhq.engine.run.simulate.last_deadline`: ``bhq sim --animate`` stays within
        its ``--time-limit``), none for a folder animated on its own.

    Returns
    -------
    dict
        ``files`` (paths written), ``frames``, ``size`` (width, height in pixels), ``fps``,
        ``seconds`` (the whole call), ``frame_seconds`` (drawing and encoding the frames),
        ``mp4`` (whether one was written), ``note``.

    Raises
    ------
    BhqError
        A folder that is no run, a run with no frames, bad ``frames``/``fps``, an output
        that cannot be written (nothing is left behind then).
    """
    _check_fps(fps)
    t0 = time.perf_counter()
    _check_frames(frames)  # before any work
    if deadline is None:
        deadline = _run_deadline()
    run = load_run(folder)
    rows = frame_indices(run.n, frames)
    gif = _gif_path(out, run)
    mp4_path = gif.with_suffix(".mp4") if mp4 else None
    scene = _Scene(run)
    writers = _writers(gif, mp4_path, fps)
    for _, target in writers:  # before any frame is drawn
        check_replaceable(target)
    tmps: list[tuple[Path, Path]] = []
    try:
        _temporaries(writers, tmps)
        for (w, _), (tmp, _) in zip(writers, tmps, strict=True):
            w.setup(scene.fig, str(tmp), dpi=_DPI)
        t_frames = time.perf_counter()
        from bhq.engine.run.progress import progress

        with progress(f"animating {rows.size} frames") as shown:
            drawn = _draw_frames(scene, writers, rows, deadline, shown.update)
        for w, _ in writers:
            w.finish()
        t_frames = time.perf_counter() - t_frames
        _install(tmps)
    except OSError as exc:
        raise BhqError(f"cannot write the animation: {exc.strerror or exc}") from None
    finally:
        for w, _ in writers:
            if isinstance(w, StreamingGifWriter):
                w.close()
        for tmp, _ in tmps:
            if tmp.exists():
                tmp.unlink()
    w_px, h_px = (int(round(v * _DPI)) for v in scene.fig.get_size_inches())
    return {
        "files": [target for _, target in tmps],
        "frames": int(drawn),
        "size": (w_px, h_px),
        "fps": float(fps),
        "seconds": time.perf_counter() - t0,
        "frame_seconds": t_frames,
        "mp4": len(writers) > 1 if mp4 else False,
        "note": run.note,
    }


def _check_fps(fps: Any) -> None:
    """Raise :class:`BhqError` unless ``fps`` is a positive finite number."""
    if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
        raise BhqError(f"--fps must be a positive number, got {fps!r}")


def _gif_path(out: str | Path | None, run: RunData) -> Path:
    """The GIF to write: ``out`` (a .gif, not a folder) or the run folder's animation.gif."""
    gif = Path(out) if out is not None else run.folder / "animation.gif"
    if gif.suffix.lower() != ".gif":
        raise BhqError(f"the animation is a GIF: --out must end in .gif, got {str(gif)!r}")
    if gif.exists() and gif.is_dir():
        raise BhqError(f"{str(gif)!r} is a directory")
    return gif


def _temporaries(writers: list[tuple[Any, Path]], tmps: list[tuple[Path, Path]]) -> None:
    """A temporary file beside each writer's target, appended to ``tmps`` as (temporary,
    target) one by one (so that those made before a failure are removed too)."""
    for _, target in writers:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}-", suffix=target.suffix,
                                   dir=target.parent)  # fmt: skip
        os.close(fd)
        tmps.append((Path(tmp), target))


def _draw_frames(
    scene: _Scene, writers: list[tuple[Any, Path]], rows: np.ndarray, deadline: float | None,
    done: Any = None,
) -> int:  # fmt: skip
    """Blit each row's frame and hand it to every writer until the rows or the time run
    out (at least one frame is drawn); the number of frames drawn.  ``done(fraction)``
    after each frame (the progress line)."""
    drawn = 0
    for i in rows:
        if deadline is not None and drawn and time.monotonic() > deadline:
            # The run's wall-clock limit covers its animation: the frames drawn so far
            # are a whole, shorter GIF.
            note = (f"animation stopped after {drawn} of {rows.size} frames: the run's "
                    "wall-clock limit was reached (raise it with --time-limit SECONDS)")  # fmt: skip
            run = scene.run
            run.note = f"{run.note}; {note}" if run.note else note
            break
        scene.blit(int(i))
        for w, _ in writers:
            w.grab_frame()
        drawn += 1
        if done is not None:
            done(drawn / rows.size)
    return drawn


def _install(tmps: list[tuple[Path, Path]]) -> None:
    """Each finished temporary file renamed onto its target, with the umask's mode."""
    from bhq.engine.run.folders import current_umask

    mode = 0o666 & ~current_umask()  # mkstemp's files are 0600: the umask's mode
    for tmp, target in tmps:
        os.chmod(tmp, mode)
        os.replace(tmp, target)
