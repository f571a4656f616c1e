"""Functions of time typed by the user (open-loop inputs), compiled by the project's emitter.

``"0.2, 0.05*sin(t)"`` → ``u(t) -> (0.2, 0.05 sin t)``: parsed by the safe parser of
:mod:`bhq.codegen.formula` (never evaluated as Python), emitted as plain-float code.  Only
here, for what the user typed, does a run import SymPy.

Bounds
------
Every formula typed for a run (``--inputs`` here, ``--trajectory`` in
:mod:`bhq.engine.tasks.references`, ``--path`` in :mod:`bhq.engine.tasks.paths`) is held to the same
bounds, :func:`bounded`: at most :data:`bhq.codegen.formula.MAX_LENGTH` characters per
formula (checked on the whole text before it is parsed), at most
:data:`bhq.codegen.formula.MAX_OPS` operations with its derivatives, and
:data:`bhq.engine.tasks.paths.FORMULA_TIME_LIMIT` seconds of parsing, differentiating and
compiling.  Whatever goes wrong inside (a ``RecursionError`` of a deep tree in the parser,
SymPy or the compiler, a ``MemoryError``) is one line (:class:`~bhq.errors.BhqError`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import TypeVar

from bhq.errors import BhqError

__all__ = ["time_functions", "bounded", "check_length", "one_line_failures"]

_T = TypeVar("_T")


def check_length(text: str, count: int, what: str) -> None:
    """Refuse a text of ``count`` comma-separated formulas longer than ``count`` formulas of
    the longest accepted length (and their separators), before anything parses it.

    Why on the whole text: :func:`bhq.codegen.formula.parse_formulas` splits the text with
    :func:`ast.parse`/:func:`ast.unparse` before each part's length is checked, and a
    2000-term sum is already too deep for ``ast.unparse``.

    Raises
    ------
    BhqError
        One line naming the length and the bound.
    """
    from bhq.codegen.formula import MAX_LENGTH

    limit = count * (MAX_LENGTH + 2)
    if isinstance(text, str) and len(text) > limit:
        raise BhqError(
            f"{what} formula: too long ({len(text)} characters; at most {MAX_LENGTH} per "
            f"formula, {limit} for the {count} of them)"
        )


def bounded(work: Callable[[], _T], what: str) -> _T:
    """``work()`` under the bounds of a typed formula (see the module docstring).

    Guaranteed: returns what ``work`` returns, or raises :class:`BhqError` (one line)
    when it raises one, runs longer than ``FORMULA_TIME_LIMIT`` (a
    :class:`bhq.engine.limits.TimeLimitError`), recurses too deeply or runs out of memory.
    """
    from bhq.engine.limits import wall_clock_limit
    from bhq.engine.tasks import paths

    limit = paths.FORMULA_TIME_LIMIT
    with (
        one_line_failures(what),
        wall_clock_limit(
            limit,
            f"{what} formula: parsing and differentiating it took longer than {limit:g} s and "
            f"was abandoned; simplify it (at most {paths._max_ops()} operations)",
        ),
    ):
        return work()


@contextlib.contextmanager
def one_line_failures(what: str) -> Iterator[None]:
    """A ``RecursionError`` (a tree too deep for the parser, SymPy or the compiler) or a
    ``MemoryError`` while a ``what`` formula is read: one line (:class:`BhqError`)."""
    try:
        yield
    except RecursionError:
        raise BhqError(f"{what} formula: nested too deeply (simplify it)") from None
    except MemoryError:
        raise BhqError(f"{what} formula: too large (out of memory); simplify it") from None


def time_functions(text: str, count: int, what: str = "inputs") -> Callable[[float], tuple]:
    """``f(t) -> tuple of count floats`` from comma-separated formulas in ``t``.

    Raises
    ------
    BhqError
        A formula that does not parse, uses a name other than ``t`` (and ``pi``, ``e``),
        is too long or too large, takes too long to compile, or a count other than
        ``count``.
    """
    check_length(text, count, what)
    return bounded(lambda: _time_functions(text, count, what), what)


def _time_functions(text: str, count: int, what: str) -> Callable[[float], tuple]:
    import sympy as sp

    from bhq.codegen import emit
    from bhq.codegen.formula import check_size, parse_formulas

    t = sp.Symbol("t", real=True)
    exprs = parse_formulas(text, {"t": t}, f"{what} formula", count=count, each="one per input")
    check_size(exprs, f"{what} formula")
    fn = emit.Function("time_function", (emit.Arg("t", (t,)),), sp.Matrix(exprs), flat=True)
    namespace: dict = {}
    exec(compile(emit.render_module("", "", [fn]), f"<bhq {what}>", "exec"), namespace)
    fb, f1 = namespace["time_function"], namespace["time_function_1"]

    def f(tt: float) -> tuple:
        try:
            return tuple(float(x) for x in f1((tt,)))
        except (ValueError, ZeroDivisionError, OverflowError):
            # Off the formula's domain (log(t - 1) at t = 0): NaN/inf as NumPy gives, so
            # that the run ends as diverged naming the input instead of a traceback.
            import numpy as np

            with np.errstate(all="ignore"):
                return tuple(float(x) for x in np.asarray(fb(np.array([[float(tt)]])))[0])

    f.text = text  # type: ignore[attr-defined]
    return f


def function_source(function: object) -> str:
    """The plain-float text of an emitted function (a formula path's, built at run time):
    :func:`bhq.codegen.emit.render_function`.

    Parameters
    ----------
    function : bhq.codegen.emit.Function
        The function, built by the emitter from what the user typed.

    Returns
    -------
    str
        Its module-level source, the batch form and the ``_1`` scalar form.
    """
    from bhq.codegen.emit import render_function

    return render_function(function)


def fusion_source(*args: object, **kwargs: object) -> str:
    """The text of a generated loop fused with a path at run time:
    :func:`bhq.codegen.emit.fuse_source` (its arguments as they are).

    Parameters
    ----------
    *args, **kwargs
        Those of :func:`bhq.codegen.emit.fuse_source`.

    Returns
    -------
    str
        The fused functions' source.
    """
    from bhq.codegen.emit import fuse_source

    return fuse_source(*args, **kwargs)


def model_spec(source: str) -> object:
    """The :class:`bhq.codegen.model.ModelSpec` of a model source file (SymPy runs: only for
    a model file the user gave, never for a generated module).

    Parameters
    ----------
    source : str
        Path of the model file.

    Returns
    -------
    bhq.codegen.model.ModelSpec
        The model as the file defines it.
    """
    from bhq.codegen.models import load_model

    return load_model(source)
