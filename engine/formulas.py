"""Functions of time typed by the user (open-loop inputs), compiled by the project's emitter.

``"0.2, 0.05*sin(t)"`` → ``u(t) -> (0.2, 0.05 sin t)``: parsed by the safe parser of
:mod:`bhq.codegen.formula` (never evaluated as Python), emitted as plain-float code.  Only
here, for what the user typed, does a run import SymPy.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["time_functions"]


def time_functions(text: str, count: int, what: str = "inputs") -> Callable[[float], tuple]:
    """``f(t) -> tuple of count floats`` from comma-separated formulas in ``t``.

    Raises
    ------
    BhqError
        A formula that does not parse, uses a name other than ``t`` (and ``pi``, ``e``),
        is too large, or a count other than ``count``.
    """
    import sympy as sp
    from bhq.codegen import emit
    from bhq.codegen.formula import check_size, parse_formulas

    t = sp.Symbol("t", real=True)
    exprs = parse_formulas(text, {"t": t}, f"{what} formula", count=count, each="one per input")
    check_size(exprs, f"{what} formula")
    fn = emit.Function("time_function", (emit.Arg("t", (t,)),), sp.Matrix(exprs), flat=True)
    namespace: dict = {}
    exec(compile(emit.render_module("", "", [fn]), f"<bhq {what}>", "exec"), namespace)
    f1 = namespace["time_function_1"]

    def f(tt: float) -> tuple:
        return tuple(float(x) for x in f1((tt,)))

    f.text = text  # type: ignore[attr-defined]
    return f
