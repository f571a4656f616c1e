"""Run-time paths: a built-in path of Eq. (36) or a user formula ``f(x, y)``.

A path is the zero set ``f(x, y) = 0`` (Eq. 19) and is handed to the kinematic law
(each model's ``vc``/``dvc``, Eqs. 22-26, 28) as

    fv = [f, f_x, f_y, f_xx, f_xy, f_yy]   at (x, y).

Built-in paths come from ``bhq.generated.paths`` only, so loading one does not import
SymPy.  A formula is parsed safely by :mod:`bhq.codegen.formula` (imported lazily: only
then is SymPy loaded), differentiated symbolically and emitted by the same emitter as
the built-ins (a batch NumPy form and a scalar form returning a tuple).
"""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np
from bhq.generated import paths as _gen

from bhq.errors import BhqError

__all__ = ["PathFunction", "load_path", "describe_paths", "format_paths_table", "builtin_names"]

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
        are fused with it at run time, :mod:`bhq.engine.fusion`); ``None`` for a built-in.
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
        if self.builtin:
            return (load_path, (self.name,))
        return (_from_source, (self.name, self.source))

    def __repr__(self) -> str:
        kind = "built-in" if self.builtin else "formula"
        return f"PathFunction({self.name!r}, {kind}: f = {self.formula})"


def builtin_names() -> list[str]:
    """Names of the built-in paths, in display order."""
    return list(_gen.PATHS)


def _unknown(spec: str) -> BhqError:
    names = ", ".join(builtin_names())
    return BhqError(
        f"unknown path {spec!r}; built-in paths: {names} (or give a formula in x and y)"
    )


def _formula_path(text: str) -> PathFunction:
    # Lazy: SymPy is loaded only for user formulas.
    import sympy as sp
    from bhq.codegen import emit
    from bhq.codegen.formula import check_size, parse_formula
    from bhq.codegen.paths import XY, derivatives

    expr = parse_formula(text)
    fvs = derivatives(expr)
    check_size(fvs)
    # The code exec'd is printed from SymPy expressions built by the whitelisting
    # parser, never from the user's text.
    func = emit.Function("formula_path", (XY,), sp.Matrix(fvs), flat=True)
    return _from_source(text, emit.render_module("", "", [func]), func)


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


def load_path(spec: str) -> PathFunction:
    """A built-in path by name, or a formula ``f(x, y)``.

    Parameters
    ----------
    spec : str
        ``circle``, ``line``, ``parabola``, ``circle-line`` (also with ``_``), or a
        formula such as ``"x**2/25 + y**2/9 - 1"`` or ``x-3`` (see
        :mod:`bhq.codegen.formula`).  A text that does not parse as a formula but looks
        like a name is reported as an unknown path.

    Raises
    ------
    BhqError
        For an unknown name or a formula that is rejected.
    """
    text = spec.strip()
    if not text:
        raise BhqError("path must not be empty")
    key = text.lower().replace("_", "-")
    if key in _gen.PATHS:
        formula, description = _gen.PATHS[key]
        return PathFunction(key, formula, True, _gen.FUNCTIONS[key], _gen.SCALAR[key], description)
    try:
        return _formula_path(text)
    except BhqError:
        if _NAME_LIKE.fullmatch(text):
            raise _unknown(text) from None
        raise


def describe_paths() -> list[tuple[str, str, str]]:
    """``(name, formula, description)`` of every built-in path (Eq. 36)."""
    return [(name, formula, desc) for name, (formula, desc) in _gen.PATHS.items()]


def format_paths_table() -> str:
    """The built-in paths as an aligned plain-text table (for ``bhq paths``)."""
    rows = [("name", "f(x, y)", "description"), *describe_paths()]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    lines = [f"{a:<{w0}}  {b:<{w1}}  {c}".rstrip() for a, b, c in rows]
    lines.insert(1, f"{'-' * w0}  {'-' * w1}  {'-' * len(rows[0][2])}")
    lines.append("")
    lines.append("Any other argument is read as a formula f(x, y); the path is f(x, y) = 0.")
    return "\n".join(lines)
