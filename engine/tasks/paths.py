"""Run-time paths: a built-in path of Eq. (36), a user formula ``f(x, y)``, a path made of
pieces, or a polyline through waypoints read from a CSV file.

A path is the zero set ``f(x, y) = 0`` (Eq. 19) and is handed to the kinematic law
(each model's ``vc``/``dvc``, Eqs. 22-26, 28) as

    fv = [f, f_x, f_y, f_xx, f_xy, f_yy]   at (x, y).

Built-in paths come from ``bhq.generated.paths`` only, so loading one does not import
SymPy.  A formula is parsed safely by :mod:`bhq.codegen.formula` (through
:mod:`bhq.engine.ondemand`: only then is SymPy loaded), differentiated symbolically and
emitted by the same emitter as the built-ins (a batch NumPy form and a scalar form
returning a tuple), under the bounds of a typed formula
(:data:`bhq.engine.ondemand.FORMULA_TIME_LIMIT`).

Paths made of pieces (docs/tracking.md §1)
------------------------------------------
``"circle until x < 1; y - 5"``: segments separated by ``;``, each a built-in name or a
formula followed, for every segment but the last, by ``until CONDITION`` (one comparison
``A < B``, ``<=``, ``>``, ``>=`` of formulas in x and y).  The robot follows segment i
until its condition first holds, then passes to segment i + 1, once and never back (the
segment index is a discrete state of the run: :mod:`bhq.engine.tasks.task`).  A file name
ending in ``.csv`` is a polyline through its waypoints (one ``x, y`` per row; an optional
header ``x,y`` and ``#`` comment lines): segment i is the line through waypoints i and
i + 1, left when the robot passes the normal line of waypoint i + 1.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bhq.engine.ondemand import condition_source, one_line_failures, path_source
from bhq.errors import BhqError
from bhq.generated import paths as _gen

__all__ = [
    "PathFunction",
    "Segment",
    "SegmentedPath",
    "load_path",
    "load_waypoints",
    "describe_paths",
    "format_paths_table",
    "builtin_names",
]

# A spec made only of letters, digits, '-' and '_' may be a (mistyped) path name.
_NAME_LIKE = re.compile(r"[A-Za-z][A-Za-z0-9_-]*")


class PathFunction:
    """A path ``f(x, y) = 0`` with its first and second derivatives.

    Attributes
    ----------
    name : str
        The built-in name, or the formula text for a user formula.
    formula : str
        ``f`` for display.
    description : str
        One line.
    builtin : bool
        Whether it is one of the built-in paths of Eq. (36).
    scalar : callable
        ``scalar([x, y]) -> (f, f_x, f_y, f_xx, f_xy, f_yy)``: plain floats, for the
        closed loop's hot path.
    function : bhq.codegen.emit.Function or None
        A formula path's derivatives as the emitter's function of ``xy`` (the closed loops
        are fused with it at run time, :mod:`bhq.engine.model.fusion`); ``None`` for a built-in.
    """

    def __init__(
        self,
        name: str,
        formula: str,
        builtin: bool,
        fv: Callable[[np.ndarray], np.ndarray],
        scalar: Callable,
        description: str = "",
        function: object = None,
    ) -> None:
        self.name = name
        self.formula = formula
        self.builtin = builtin
        self.description = description
        self._fv = fv
        self.scalar = scalar
        self.function = function
        self.source: str | None = None

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """``fv`` at ``xy`` of shape ``(..., 2)`` → ``(..., 6)``."""
        return self._fv(np.asarray(xy, dtype=float))

    def f(self, xy: np.ndarray) -> np.ndarray:
        """The path function ``f`` (the tracking error ``e_p``, Eq. 20) at ``xy``."""
        return self(xy)[..., 0]

    def __reduce__(self):
        # Picklable (a figure process gets a run's result): a built-in by its name, a
        # formula by its generated code, rebuilt without SymPy.
        if self.builtin and " segment " in self.name:  # a built-in path's segment
            key, i = self.name.rsplit(" segment ", 1)
            return (_builtin_segment, (key, int(i) - 1))
        if self.builtin:
            return (load_path, (self.name,))
        return (_from_source, (self.name, self.source))

    def __repr__(self) -> str:
        kind = "built-in" if self.builtin else "formula"
        return f"PathFunction({self.name!r}, {kind}: f = {self.formula})"

    @property
    def segments(self) -> tuple[Segment, ...]:
        """A single path is one segment that is never left."""
        return (Segment(self, None, None, None),)


class Segment:
    """One segment of a path: its ``f`` and the condition under which the robot leaves it.

    Attributes
    ----------
    path : PathFunction
    until : str or None
        The condition as typed (``"x < 1"``); None for the last segment.
    g, g1 : callable or None
        ``g(xy) -> (...,)`` (batch) and ``g1([x, y]) -> float``: the condition holds where
        g < 0.
    """

    __slots__ = ("path", "until", "g", "g1")

    def __init__(self, path: PathFunction, until: str | None, g: Callable | None,
                 g1: Callable | None) -> None:  # fmt: skip
        self.path, self.until, self.g, self.g1 = path, until, g, g1


class SegmentedPath(PathFunction):
    """A path made of pieces (see the module docstring).

    Called like a single path it gives the *static* composite: at each point the segment
    whose region holds it (the first whose condition does not hold there), which is what
    a figure draws; a run follows its segments in order instead (:mod:`bhq.engine.tasks.task`).
    """

    def __init__(self, name: str, formula: str, builtin: bool, segments: list[Segment],
                 description: str = "", waypoints: np.ndarray | None = None) -> None:  # fmt: skip
        self._segments = tuple(segments)
        #: A polyline's waypoints (n, 2), or None.
        self.waypoints = waypoints
        super().__init__(name, formula, builtin, self._composite, self._composite1, description)

    @property
    def segments(self) -> tuple[Segment, ...]:
        return self._segments

    def __reduce__(self):
        # Picklable (the paper's process pool returns a run's result): rebuilt from what
        # was typed (its name: a built-in name, the segment text or the waypoint file).
        return (load_path, (self.name,))

    def region(self, xy: np.ndarray) -> np.ndarray:
        """Index of the first segment whose condition does not hold at ``xy`` (..., 2)."""
        xy = np.asarray(xy, dtype=float)
        idx = np.zeros(xy.shape[:-1], dtype=np.int64)
        going = np.ones(xy.shape[:-1], dtype=bool)
        with np.errstate(all="ignore"):
            for i, seg in enumerate(self._segments[:-1]):
                holds = np.asarray(seg.g(xy)) < 0
                going &= holds
                idx = np.where(going, i + 1, idx)
        return idx

    def f(self, xy: np.ndarray) -> np.ndarray:
        """For figures: the product of the segments' f/|∇f|, whose zero set is the union of
        the segments' curves (the composite's own f would also vanish, falsely, along the
        jumps between regions).  A run's error is the active segment's f instead."""
        xy = np.asarray(xy, dtype=float)
        out = np.ones(xy.shape[:-1])
        with np.errstate(all="ignore"):
            for seg in self._segments:
                fv = seg.path(xy)
                out = out * fv[..., 0] / np.hypot(fv[..., 1], fv[..., 2])
        return out

    def _composite(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float)
        reg = self.region(xy)
        out = np.full(xy.shape[:-1] + (6,), np.nan)
        for i, seg in enumerate(self._segments):
            m = reg == i
            if np.any(m):
                out[m] = seg.path(xy[m])
        return out

    def _composite1(self, xy) -> tuple:
        i = int(self.region(np.asarray(xy, dtype=float)))
        return tuple(self._segments[i].path.scalar(list(xy)))

    def __repr__(self) -> str:
        return f"SegmentedPath({self.name!r}, {len(self._segments)} segments: {self.formula})"


def builtin_names() -> list[str]:
    """Names of the built-in paths, in display order.

    Returns
    -------
    list of str
        ``bhq.generated.paths.PATHS``' names.
    """
    return list(_gen.PATHS)


#: Most waypoints of a polyline file.  Each waypoint is one segment of the path, a Python
#: object with its own switching condition, and the figures' composite f evaluates every
#: segment over the drawing grid (one NumPy call each): 10,000 segments are a few seconds of
#: drawing, a million would be hours and gigabytes (and no robot run of t_end ≤ 1e6 s
#: passes a million waypoints one by one).
MAX_WAYPOINTS = 10_000
#: Largest waypoint file read, in bytes: 10,000 rows of two numbers with room for comments
#: (a 16 MB file is refused before it is read).
MAX_WAYPOINT_BYTES = 4 * 1024 * 1024


def _unknown(spec: str) -> BhqError:
    names = ", ".join(builtin_names())
    return BhqError(
        f"unknown path {spec!r}; built-in paths: {names} (or give a formula in x and y)"
    )


def _formula_path(text: str) -> PathFunction:
    # SymPy is loaded only for user formulas (bhq.engine.ondemand).
    source, func = path_source(text)
    return _from_source(text, source, func)


def _from_source(text: str, source: str, func: object = None) -> PathFunction:
    """A formula path from its generated code (no SymPy: how a pickled path is rebuilt)."""
    namespace: dict = {}
    exec(compile(source, "<bhq formula path>", "exec"), namespace)
    gen, gen1 = namespace["formula_path"], namespace["formula_path_1"]

    def fv(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float)
        if xy.shape[-1:] != (2,):
            raise ValueError(f"xy must have shape (..., 2), got {xy.shape}")
        with np.errstate(all="ignore"):  # nan/inf off the formula's domain, as numpy does
            return gen(xy[None])[0] if xy.ndim == 1 else gen(xy)

    def scalar(xy):
        try:
            return gen1(xy)
        except (ValueError, ZeroDivisionError, OverflowError):
            return tuple(fv(np.asarray(xy, dtype=float)).tolist())  # nan/inf, as numpy gives

    path = PathFunction(text, text, False, fv, scalar, "user formula", func)
    path.source = source
    return path


def _condition(text: str, what: str) -> tuple[Callable, Callable]:
    """``g`` (batch) and ``g1`` (scalar) of a switching condition typed by the user."""
    namespace: dict = {}
    exec(compile(condition_source(text, what), "<bhq condition>", "exec"), namespace)
    gb, g1 = namespace["condition"], namespace["condition_1"]

    def batch(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float)
        with np.errstate(all="ignore"):
            return (gb(xy[None]) if xy.ndim == 1 else gb(xy))[..., 0].reshape(xy.shape[:-1])

    def scalar(xy) -> float:
        try:
            return float(g1(xy)[0])
        except (ValueError, ZeroDivisionError, OverflowError):
            return math.nan

    return batch, scalar


_UNTIL = re.compile(r"\buntil\b")


def _single(text: str, what: str) -> PathFunction:
    """One segment's path: a built-in single path or a formula."""
    key = text.lower().replace("_", "-")
    if key in _gen.FUNCTIONS:
        formula, description = _gen.PATHS[key]
        return PathFunction(key, formula, True, _gen.FUNCTIONS[key], _gen.SCALAR[key], description)
    if key in _gen.SEGMENTS:
        raise BhqError(f"{what}: {key!r} is itself a path made of pieces; give its segments")
    try:
        return _formula_path(text)
    except BhqError as exc:
        if _NAME_LIKE.fullmatch(text):
            raise _unknown(text) from None
        raise BhqError(f"{what}: {exc}") from None


def _segmented(text: str) -> SegmentedPath:
    """``"A until C; B until D; E"`` (see the module docstring)."""
    parts = [p.strip() for p in text.split(";")]
    if parts and not parts[-1]:
        parts = parts[:-1]  # a trailing ';'
    n = len(parts)
    segs: list[Segment] = []
    for i, part in enumerate(parts):
        what = f"path segment {i + 1} of {n}"
        pieces = _UNTIL.split(part)
        if not part or not pieces[0].strip():
            raise BhqError(f"{what} is empty (segments are separated by ';')")
        if len(pieces) > 2:
            raise BhqError(f"{what} ({part!r}) has more than one 'until'")
        spec = pieces[0].strip()
        cond = pieces[1].strip() if len(pieces) == 2 else None
        if cond is None and i < n - 1:
            raise BhqError(
                f"{what} ({spec!r}) has no switching condition: every segment but the last "
                f"needs one, e.g. '{spec} until x < 1; ...'"
            )
        if cond is not None and i == n - 1:
            raise BhqError(
                f"{what} ({spec!r}) is the last one but has a switching condition 'until "
                f"{cond}': no segment follows it"
            )
        if cond is not None and not cond:
            raise BhqError(f"{what} ({spec!r}): 'until' needs a condition, e.g. 'until x < 1'")
        path = _single(spec, what)
        g = g1 = None
        if cond is not None:
            g, g1 = _condition(cond, f"{what}: switching condition")
        segs.append(Segment(path, " ".join(cond.split()) if cond else None, g, g1))
    if n < 2:
        raise BhqError("a path made of pieces needs at least two segments ('A until CONDITION; B')")
    formula = "; ".join(
        f"{s.path.formula} until {s.until}" if s.until else s.path.formula for s in segs
    )
    return SegmentedPath(text, formula, False, segs, f"{n} segments")


def load_waypoints(file: str | Path) -> np.ndarray:
    """The waypoints of a CSV file: ``(n, 2)``, n ≥ 2, consecutive points distinct.

    One ``x, y`` per row (metres); a first row ``x,y`` (any case) is a header; empty rows
    and rows starting with ``#`` are skipped.

    At most :data:`MAX_WAYPOINTS` waypoints in a file of at most :data:`MAX_WAYPOINT_BYTES`
    bytes: a larger file is refused at its size, or at its first row too many, before any
    other work.

    Parameters
    ----------
    file : str or Path
        The CSV file.

    Returns
    -------
    ndarray (n, 2)
        The waypoints (m).

    Raises
    ------
    BhqError
        The file cannot be read, is too large or has too many waypoints, a row is not two
        finite numbers, fewer than two rows, or two consecutive waypoints coincide.
    """
    p = Path(file)
    try:
        size = p.stat().st_size
        if size > MAX_WAYPOINT_BYTES:
            raise BhqError(
                f"waypoint file {str(p)!r} is too large ({size} bytes; at most "
                f"{MAX_WAYPOINT_BYTES} bytes and {MAX_WAYPOINTS} waypoints)"
            )
        # Read row by row: a file of too many rows is refused at its first row too many,
        # without reading the rest.
        with p.open(encoding="utf-8") as fh:
            return _parse_waypoints(fh, p)
    except OSError as exc:
        raise BhqError(f"cannot read waypoint file {str(p)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise BhqError(f"waypoint file {str(p)!r} is not UTF-8 text") from None


def _parse_waypoints(lines, p: Path) -> np.ndarray:
    """The rows of an open waypoint file (see :func:`load_waypoints`)."""
    pts: list[tuple[float, float]] = []
    first = True
    for k, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        if first and [c.lower() for c in cells] == ["x", "y"]:
            first = False
            continue
        first = False
        if len(cells) != 2:
            raise BhqError(
                f"waypoint file {str(p)!r} line {k}: expected two values x, y, got {len(cells)}"
            )
        try:
            xy = (float(cells[0]), float(cells[1]))
        except ValueError:
            raise BhqError(
                f"waypoint file {str(p)!r} line {k}: {line!r} is not two numbers x, y"
            ) from None
        if not all(math.isfinite(v) for v in xy):
            raise BhqError(f"waypoint file {str(p)!r} line {k}: {line!r} is not finite")
        if len(pts) >= MAX_WAYPOINTS:
            raise BhqError(
                f"waypoint file {str(p)!r} has more than {MAX_WAYPOINTS} waypoints (line {k}); "
                "thin the polyline (each waypoint is a segment of the run's path)"
            )
        pts.append(xy)
    if len(pts) < 2:
        raise BhqError(
            f"waypoint file {str(p)!r} has {len(pts)} waypoint(s); a polyline needs at least two"
        )
    arr = np.array(pts, dtype=float)
    step = np.hypot(*np.diff(arr, axis=0).T)
    if np.any(step <= 1e-9):
        k = int(np.argmax(step <= 1e-9))
        raise BhqError(
            f"waypoint file {str(p)!r}: waypoints {k + 1} and {k + 2} coincide "
            f"({arr[k, 0]:g}, {arr[k, 1]:g})"
        )
    return arr


def _line_segment(a: np.ndarray, b: np.ndarray, i: int, last: bool) -> Segment:
    """The line through a and b, f = n·(p − a) (the signed distance, |∇f| = 1), left when
    the robot passes the normal line of b: g = (b − p)·d < 0."""
    d = (b - a) / math.hypot(*(b - a))
    nx, ny = -float(d[1]), float(d[0])
    ax, ay = float(a[0]), float(a[1])
    c = -(nx * ax + ny * ay)

    def fv(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float)
        out = np.zeros(xy.shape[:-1] + (6,))
        out[..., 0] = nx * xy[..., 0] + ny * xy[..., 1] + c
        out[..., 1], out[..., 2] = nx, ny
        return out

    def fv1(xy) -> tuple:
        return (nx * xy[0] + ny * xy[1] + c, nx, ny, 0.0, 0.0, 0.0)

    formula = f"{nx:.6g}*(x - {ax:.6g}) + {ny:.6g}*(y - {ay:.6g})"
    path = PathFunction(f"waypoint segment {i + 1}", formula, False, fv, fv1, "line")
    if last:
        return Segment(path, None, None, None)
    dx, dy = float(d[0]), float(d[1])
    bx, by = float(b[0]), float(b[1])
    k = dx * bx + dy * by

    def g(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float)
        return k - (dx * xy[..., 0] + dy * xy[..., 1])

    def g1(xy) -> float:
        return k - (dx * xy[0] + dy * xy[1])

    until = f"past waypoint {i + 2} ({bx:g}, {by:g})"
    return Segment(path, until, g, g1)


def _polyline(text: str) -> SegmentedPath:
    pts = load_waypoints(text)
    n = len(pts) - 1
    segs = [_line_segment(pts[i], pts[i + 1], i, i == n - 1) for i in range(n)]
    if n == 1:
        return SegmentedPath(text, segs[0].path.formula, False, segs, "line through 2 waypoints",
                             pts)  # fmt: skip
    formula = f"polyline through {len(pts)} waypoints of {text}"
    return SegmentedPath(text, formula, False, segs, f"polyline, {n} segments", pts)


def _is_file(text: str) -> bool:
    """Whether ``text`` names a file (a formula too long for a file name names none)."""
    try:
        return Path(text).is_file()
    except (OSError, ValueError):
        return False


def load_path(spec: str) -> PathFunction:
    """A built-in path by name, a formula ``f(x, y)``, a path made of pieces or a waypoint file.

    Parameters
    ----------
    spec : str
        ``circle``, ``line``, ``parabola``, ``circle-line`` (also with ``_``), or a
        formula such as ``"x**2/25 + y**2/9 - 1"`` or ``x-3`` (see
        :mod:`bhq.codegen.formula`), or segments ``"circle until x < 1; y - 5"``, or the
        name of a ``.csv`` file of waypoints (see the module docstring).  A text that does
        not parse as a formula but looks like a name is reported as an unknown path.

    Returns
    -------
    PathFunction
        The path (a :class:`SegmentedPath` for pieces or waypoints).

    Raises
    ------
    BhqError
        For an unknown name, a formula or condition that is rejected, a segment list
        without a switching condition, or a bad waypoint file (more than
        :data:`MAX_WAYPOINTS` waypoints included); a formula nested too deeply for SymPy
        or the compiler.
    """
    text = spec.strip()
    if not text:
        raise BhqError("path must not be empty")
    with one_line_failures("path"):
        return _load_path(text)


def _load_path(text: str) -> PathFunction:
    key = text.lower().replace("_", "-")
    if key in _gen.FUNCTIONS:
        formula, description = _gen.PATHS[key]
        return PathFunction(key, formula, True, _gen.FUNCTIONS[key], _gen.SCALAR[key], description)
    if key in _gen.SEGMENTS:
        formula, description = _gen.PATHS[key]
        segs = [
            Segment(
                PathFunction(f"{key} segment {i + 1}", fm, True, fb, f1, "segment"),
                until,
                g and _flat0(g),
                g1 and _flat1(g1),
            )  # fmt: skip
            for i, (fm, fb, f1, until, g, g1) in enumerate(_gen.SEGMENTS[key])
        ]
        return SegmentedPath(key, formula, True, segs, description)
    if text.lower().endswith(".csv") or (";" not in text and _is_file(text)):
        return _polyline(text)
    if ";" in text or _UNTIL.search(text):
        return _segmented(text)
    try:
        return _formula_path(text)
    except BhqError:
        if _NAME_LIKE.fullmatch(text):
            raise _unknown(text) from None
        raise


def _builtin_segment(key: str, i: int) -> PathFunction:
    """Segment ``i`` of the built-in path made of pieces ``key`` (unpickling)."""
    return load_path(key).segments[i].path


class _flat0:  # noqa: N801  (a picklable closure: the paper's pool returns results)
    """A generated condition ``xy -> (..., 1)`` as ``xy -> (...)``."""

    __slots__ = ("g",)

    def __init__(self, g: Callable) -> None:
        self.g = g

    def __call__(self, xy):
        return np.asarray(self.g(np.asarray(xy, dtype=float)))[..., 0]

    def __reduce__(self):
        return (_flat0, (self.g,))


class _flat1:  # noqa: N801
    """The scalar form of :class:`_flat0`."""

    __slots__ = ("g1",)

    def __init__(self, g1: Callable) -> None:
        self.g1 = g1

    def __call__(self, xy) -> float:
        return float(self.g1(xy)[0])

    def __reduce__(self):
        return (_flat1, (self.g1,))


def describe_paths() -> list[tuple[str, str, str]]:
    """Every built-in path (Eq. 36).

    Returns
    -------
    list of tuple of str
        ``(name, formula, description)``, in display order.
    """
    return [(name, formula, desc) for name, (formula, desc) in _gen.PATHS.items()]


def format_paths_table() -> str:
    """The built-in paths as an aligned plain-text table (for ``bhq paths``).

    Returns
    -------
    str
        The table, the forms of a path and the built-in trajectories.
    """
    rows = [("name", "f(x, y)", "description"), *describe_paths()]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    lines = [f"{a:<{w0}}  {b:<{w1}}  {c}".rstrip() for a, b, c in rows]
    lines.insert(1, f"{'-' * w0}  {'-' * w1}  {'-' * len(rows[0][2])}")
    lines.append("")
    lines.append("Any other argument is read as a formula f(x, y); the path is f(x, y) = 0.")
    lines.append("Paths made of pieces: 'circle until x < 1; y - 5' (every segment but the last")
    lines.append(
        "with 'until CONDITION'); a .csv file of waypoints x, y is a polyline through them."
    )
    lines.append("")
    lines.append("Built-in trajectories (bhq sim --trajectory NAME, or 'XD(t), YD(t)'):")
    for name, (text, desc) in _gen.TRAJECTORIES.items():
        lines.append(f"  {name:<{w0}}  p_d(t) = ({text}): {desc}")
    return "\n".join(lines)
