"""The built-in paths of Eq. (36) and the derivatives the kinematic law needs.

A path is the zero set ``f(x, y) = 0`` of a function of the ground position
(Eq. 19); the tracking error is ``e_p = f(x, y)`` (Eq. 20).  The law ``v_c``
(Eqs. 22-26) needs ``f, f_x, f_y`` and its time derivative ``v̇_c`` (Eq. 28)
needs the second derivatives too, so every path is handed to the runtime as

    fv = [f, f_x, f_y, f_xx, f_xy, f_yy].

The four paths of the simulation section (Eq. 36), as reconstructed in
docs/derivation.md §6 (the extraction lost every sign and most exponents):

* ``circle``      f1 = x² + y² − 16                              [C]
* ``line``        f2 = x − 0.5 y − 3                             [U]
  (alternatives x + 0.5y − 3, x − 0.5y + 3)
* ``parabola``    f3 = x² − 0.5 y − 16                           [U]
  (alternatives x² + 0.5y − 16, x ∓ 0.5y² − 16)
* ``circle-line`` f4 = x² + y² − 16 for x > 1, y − 5 for x ≤ 1   [U]
  (a jump of 1.13 m in the path at the switch x = 1)

``circle-line`` is a *path made of pieces* (docs/tracking.md §1): the circle **until
x < 1**, then the line y − 5.  The robot follows one segment at a time and passes to
the next, once and never back, when the segment's switching condition first holds;
one discontinuous f (the Piecewise above) would instead make the law push the robot
back and forth across the jump at x = 1.

:func:`generated_files` renders ``generated/paths.py``: one function per single path
(``xy`` of shape ``(..., 2)`` → ``fv`` of shape ``(..., 6)``, and its scalar form
``<name>_1(xy)`` → a tuple of 6 floats), one per segment of a path made of pieces
(``<name>_seg<i>``) and one per switching condition (``<name>_until<i>``: ``xy`` →
``(g,)``, the condition holds where g < 0), ``PATHS``, ``FUNCTIONS``, ``SCALAR``,
``SEGMENTS`` and ``evaluate``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import sympy as sp

from bhq.codegen import emit
from bhq.codegen.kinematics import Q

__all__ = [
    "Segment",
    "BuiltinPath",
    "BuiltinTrajectory",
    "BUILTIN_TRAJECTORIES",
    "T",
    "reference_derivatives",
    "trajectory_functions",
    "BUILTIN_PATHS",
    "XY",
    "derivatives",
    "path_functions",
    "render",
    "generated_files",
    "SOURCE",
    "COMMAND",
]

x, y = Q[0], Q[1]
#: The argument of every path function: the ground position of the centre.
XY = emit.Arg("xy", (x, y), "ground position of the centre (m)")

#: Source file named in the generated header (relative to the project root).
SOURCE = "bhq_codegen/paths.py"
#: Command named in the generated header.
COMMAND = "bhq generate"

_HALF = sp.Rational(1, 2)


@dataclass(frozen=True)
class Segment:
    """One segment of a path made of pieces: ``f(x, y) = 0`` until ``until`` holds.

    ``until`` is a condition as :func:`bhq.codegen.formula.parse_condition` reads it
    (``"x < 1"``), or None for the last segment.
    """

    expr: sp.Expr
    formula: str
    until: str | None = None


@dataclass(frozen=True)
class BuiltinPath:
    """One built-in path ``f(x, y) = 0`` of Eq. (36).

    Attributes
    ----------
    name : str
        Name on the command line (``"circle-line"``); the generated function is
        named with ``-`` replaced by ``_``.
    expr : sympy.Expr
        ``f(x, y)``.
    formula : str
        ``f`` for display (and, except for ``circle-line``, a formula that
        :func:`bhq.codegen.formula.parse_formula` accepts).
    description : str
        One line.
    ref : str
        Where it comes from in the paper.
    flag : str
        ``"[C]"`` certain or ``"[U]"`` uncertain reconstruction (docs/derivation.md §6).
    segments : tuple of Segment
        For a path made of pieces, its segments in order (``expr`` is then the single
        discontinuous f the pieces replace, kept for reference); empty otherwise.
    """

    name: str
    expr: sp.Expr
    formula: str
    description: str
    ref: str
    flag: str
    segments: tuple[Segment, ...] = ()

    @property
    def python_name(self) -> str:
        """The generated function's name (``circle_line``)."""
        return self.name.replace("-", "_")


BUILTIN_PATHS: tuple[BuiltinPath, ...] = (
    BuiltinPath(
        "circle",
        x**2 + y**2 - 16,
        "x**2 + y**2 - 16",
        "circle of radius 4 m about the origin",
        "Eq. (36) f1",
        "[C]",
    ),
    BuiltinPath(
        "line",
        x - _HALF * y - 3,
        "x - 0.5*y - 3",
        "straight line through (3, 0) with slope 2",
        "Eq. (36) f2",
        "[U]",
    ),
    BuiltinPath(
        "parabola",
        x**2 - _HALF * y - 16,
        "x**2 - 0.5*y - 16",
        "parabola y = 2 x^2 - 32, opening along +y",
        "Eq. (36) f3",
        "[U]",
    ),
    BuiltinPath(
        "circle-line",
        sp.Piecewise((x**2 + y**2 - 16, x > 1), (y - 5, True)),
        "x**2 + y**2 - 16 until x < 1; y - 5",
        "circle until x < 1, then the line y = 5 (a path made of two pieces; the path jumps at x = 1)",
        "Eq. (36) f4",
        "[U]",
        (Segment(x**2 + y**2 - 16, "x**2 + y**2 - 16", "x < 1"), Segment(y - 5, "y - 5")),
    ),
)


#: The time of a trajectory formula (the same symbol as :mod:`bhq.engine.ondemand`).
T = sp.Symbol("t", real=True)


@dataclass(frozen=True)
class BuiltinTrajectory:
    """A built-in timed reference ``p_d(t) = (x_d(t), y_d(t))`` for trajectory tracking.

    ``text`` is the same reference as ``bhq sim --trajectory "XD, YD"`` would take it.
    """

    name: str
    xd: sp.Expr
    yd: sp.Expr
    text: str
    description: str

    @property
    def python_name(self) -> str:
        return "traj_" + self.name.replace("-", "_")


_W = sp.Rational(1, 20)
#: Built-in references (docs/tracking.md §2): radius/amplitude 2 m about the origin, traced
#: at 0.1 m/s (the circle; the figure-eight's mean speed is about 0.08 m/s), i.e. a rolling
#: rate of about 1 rad/s for R = 0.1 m.
BUILTIN_TRAJECTORIES: tuple[BuiltinTrajectory, ...] = (
    BuiltinTrajectory(
        "circle", 2 * sp.cos(_W * T), 2 * sp.sin(_W * T), "2*cos(0.05*t), 2*sin(0.05*t)",
        "circle of radius 2 m about the origin, counter-clockwise at 0.1 m/s (period 126 s)",
    ),
    BuiltinTrajectory(
        "figure-eight", 2 * sp.sin(_W * T), sp.sin(2 * _W * T), "2*sin(0.05*t), sin(0.1*t)",
        "figure-eight (lemniscate of Gerono) 4 m wide, 2 m high, through the origin; period 126 s",
    ),
)  # fmt: skip


def reference_derivatives(xd: sp.Expr, yd: sp.Expr) -> list[sp.Expr]:
    """``ref = [x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d]`` of a reference given as two functions of t."""
    dx, dy = sp.diff(xd, T), sp.diff(yd, T)
    return [xd, yd, dx, dy, sp.diff(dx, T), sp.diff(dy, T)]


_T_ARG = emit.Arg("t", (T,), "time (s)")


def trajectory_functions() -> list[emit.Function]:
    """One flat function per built-in reference: ``t`` → ref (6)."""
    fns = []
    for tr in BUILTIN_TRAJECTORIES:
        doc = (
            f"{tr.description[:1].upper()}{tr.description[1:]}:\n"
            f"p_d(t) = ({tr.text}).\n\n"
            "Returns ref = [xd, yd, dxd, dyd, ddxd, ddyd] at t, the input of the\n"
            "trajectory-tracking law (vc_traj) and of its time derivative (dvc_traj)."
        )
        ref = sp.Matrix(reference_derivatives(tr.xd, tr.yd))
        fns.append(emit.Function(tr.python_name, (_T_ARG,), ref, doc, flat=True))
    return fns


def derivatives(f: sp.Expr) -> list[sp.Expr]:
    """``[f, f_x, f_y, f_xx, f_xy, f_yy]`` of a path function ``f(x, y)``.

    These are what the kinematic law (Eqs. 22-26) and its time derivative
    (Eq. 28) consume as ``fv``.  For a Piecewise ``f`` the derivatives are taken
    branch by branch (the jump at a switch is not differentiated: the law only
    ever sees one branch at a time).
    """
    fx, fy = sp.diff(f, x), sp.diff(f, y)
    out = [f, fx, fy, sp.diff(fx, x), sp.diff(fx, y), sp.diff(fy, y)]
    # abs() in a formula gives sign() and then DiracDelta in the second
    # derivatives; DiracDelta is zero almost everywhere and has no numeric printer.
    return [
        e.replace(lambda a: isinstance(a, sp.DiracDelta), lambda a: sp.S.Zero)
        if e.has(sp.DiracDelta)
        else e
        for e in out
    ]


_FV_DOC = (
    "Returns fv = [f, f_x, f_y, f_xx, f_xy, f_yy] at (x, y), the input of the\n"
    "kinematic law (Eqs. 22-26) and of its time derivative (Eq. 28)."
)


def path_functions() -> list[emit.Function]:
    """The functions of ``generated/paths.py``: ``xy`` → ``fv`` per single path (Eq. 36); per
    segment of a path made of pieces, ``xy`` → ``fv`` and ``xy`` → ``(g,)`` (its switching
    condition holds where g < 0)."""
    from bhq.codegen.formula import parse_condition

    fns = []
    for p in BUILTIN_PATHS:
        head = f"{p.description[:1].upper()}{p.description[1:]} ({p.ref}, {p.flag})"
        if not p.segments:
            doc = f"{head}:\nf = {p.formula}.\n\n{_FV_DOC}"
            fv = sp.Matrix(derivatives(p.expr))
            fns.append(emit.Function(p.python_name, (XY,), fv, doc, flat=True))
            continue
        for i, seg in enumerate(p.segments):
            doc = f"Segment {i} of {p.name}, {head}:\nf = {seg.formula}.\n\n{_FV_DOC}"
            fv = sp.Matrix(derivatives(seg.expr))
            fns.append(emit.Function(f"{p.python_name}_seg{i}", (XY,), fv, doc, flat=True))
            if seg.until is not None:
                g, _ = parse_condition(seg.until)
                doc = (
                    f"Switching condition of segment {i} of {p.name}: {seg.until}.\n\n"
                    f"Returns (g,), g = {sp.sstr(g)}: the condition holds where g < 0."
                )
                fns.append(
                    emit.Function(
                        f"{p.python_name}_until{i}", (XY,), sp.Matrix([g]), doc, flat=True
                    )
                )
    return fns


def _preamble() -> str:
    names = [f.name for f in path_functions() + trajectory_functions()]
    lines = [
        '__all__ = ["PATHS", "FUNCTIONS", "SCALAR", "SEGMENTS", "TRAJECTORIES", "REFERENCES", "evaluate", '
        + ", ".join(f'"{n}"' for n in names)
        + "]",
        "",
        "#: name -> (formula, description) of the built-in paths (Eq. 36).",
        "PATHS = {",
    ]
    for p in BUILTIN_PATHS:
        desc = f"{p.description}; {p.ref} {p.flag}"
        lines.append(f"    {p.name!r}: ({p.formula!r}, {desc!r}),")
    lines.append("}")
    lines += [
        "",
        "#: name -> (formulas 'XD, YD' in t, description) of the built-in trajectories.",
        "TRAJECTORIES = {",
    ]
    for tr in BUILTIN_TRAJECTORIES:
        lines.append(f"    {tr.name!r}: ({tr.text!r}, {tr.description!r}),")
    lines.append("}")
    return "\n".join(lines)


def _function_tables() -> list[str]:
    """``FUNCTIONS`` and ``SCALAR``: the single paths' batch and scalar functions by name."""
    single = [p for p in BUILTIN_PATHS if not p.segments]
    lines = [
        "#: name -> function xy -> fv (batch), and its scalar form (a tuple of floats), of the",
        "#: single paths.",
        "FUNCTIONS = {",
    ]
    lines += [f"    {p.name!r}: {p.python_name}," for p in single]
    lines.append("}")
    lines.append("SCALAR = {")
    lines += [f"    {p.name!r}: {p.python_name}_1," for p in single]
    lines.append("}")
    return lines


def _segment_table() -> list[str]:
    """``SEGMENTS``: the pieces of each path made of pieces, with their conditions."""
    lines = [
        "#: name -> the segments of a path made of pieces, in order: (formula, fv, fv scalar,",
        "#: condition or None, g, g scalar); the robot passes to the next segment when g < 0.",
        "SEGMENTS = {",
    ]
    for p in BUILTIN_PATHS:
        if not p.segments:
            continue
        lines.append(f"    {p.name!r}: (")
        for i, seg in enumerate(p.segments):
            fn = f"{p.python_name}_seg{i}"
            if seg.until is None:
                lines.append(f"        ({seg.formula!r}, {fn}, {fn}_1, None, None, None),")
            else:
                g = f"{p.python_name}_until{i}"
                lines.append(f"        ({seg.formula!r}, {fn}, {fn}_1, {seg.until!r}, {g}, {g}_1),")
        lines.append("    ),")
    lines.append("}")
    return lines


#: The generated module's ``evaluate``, after its tables.
_EVALUATE = '''

def evaluate(name, xy):
    """fv = [f, f_x, f_y, f_xx, f_xy, f_yy] of the built-in single path ``name`` at ``xy``.

    Parameters
    ----------
    name : str
        One of ``FUNCTIONS`` (a path made of pieces has ``SEGMENTS`` instead).
    xy : array_like, shape (..., 2)
        Ground position of the centre (m).

    Returns
    -------
    numpy.ndarray, shape (..., 6)
    """
    try:
        fn = FUNCTIONS[name]
    except KeyError:
        raise KeyError(
            f"unknown path {name!r}; built-in paths: {', '.join(FUNCTIONS)}"
        ) from None
    return fn(xy)'''


def _epilogue() -> str:
    """The module's tables of paths, segments and trajectories, and ``evaluate``."""
    lines = _function_tables() + _segment_table()
    lines += ["#: name -> (t -> ref batch, its scalar form) of the built-in trajectories."]
    lines.append("REFERENCES = {")
    lines += [
        f"    {tr.name!r}: ({tr.python_name}, {tr.python_name}_1)," for tr in BUILTIN_TRAJECTORIES
    ]
    lines.append("}")
    return "\n".join(lines) + "\n" + _EVALUATE


def render(sympy_version: str, root: Path | None = None) -> str:
    """The full text of ``generated/paths.py``."""
    root = Path(__file__).resolve().parent.parent if root is None else root
    head = emit.header(
        SOURCE,
        COMMAND,
        sympy_version,
        emit.source_hash(root / SOURCE),
        "The built-in paths of BHQ-1 (Eq. 36): xy -> fv = [f, f_x, f_y, f_xx, f_xy, f_yy].",
    )
    return emit.render_module(
        head, _preamble(), path_functions() + trajectory_functions(), _epilogue()
    )


def generated_files(outdir: Path, sympy_version: str) -> dict[Path, str]:
    """``{outdir / "paths.py": text}``: the generated built-in paths module.

    The header's hash is the sha256 of this source file's bytes.  Deterministic:
    two calls give identical text.
    """
    return {Path(outdir) / "paths.py": render(sympy_version)}
