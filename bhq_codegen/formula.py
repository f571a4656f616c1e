"""A safe parser for user-typed path formulas ``f(x, y)`` (the path ``f(x, y) = 0``, Eq. 19).

The text is parsed with :func:`ast.parse` in ``"eval"`` mode and the tree is walked
against a whitelist; the SymPy expression is built node by node.  Nothing is ever
evaluated as Python: ``eval``, :func:`sympy.sympify` and :func:`sympy.parse_expr`
all execute (parts of) their input and are never applied to user text.

Accepted grammar
----------------
* numbers: integer and decimal literals (``3``, ``0.5``, ``1e-3``); decimals are
  taken as exact rationals (``0.1`` → 1/10), so the printed code is what was typed;
* names: ``x``, ``y`` (the ground position of the centre, Eq. 1), ``pi``, ``e``;
* unary ``+``/``-``; binary ``+ - * /`` and ``**`` (``^`` is accepted as power);
* calls, by plain name and with positional arguments only, of
  ``sin cos tan asin acos atan atan2 sinh cosh tanh exp log sqrt abs``.

Everything else (attributes, subscripts, keywords, lambdas, strings, comparisons,
conditionals, other names) raises :class:`~bhq.codegen.errors.BhqError` with a
one-line message.
"""

from __future__ import annotations

import ast
import math

import sympy as sp

from bhq.codegen.errors import BhqError
from bhq.codegen.kinematics import Q

__all__ = [
    "MAX_LENGTH",
    "MAX_OPS",
    "FUNCTIONS",
    "parse_formula",
    "parse_formulas",
    "parse_condition",
    "check_size",
]

#: Longest accepted formula, in characters.
MAX_LENGTH = 500

#: Largest accepted |exponent| when the exponent is a number: SymPy evaluates
#: numeric powers exactly, so ``9**9**9`` would otherwise hang the parser.
_MAX_EXPONENT = 64
#: Accepted magnitudes of a number literal: beyond them the path's values over/underflow
#: double precision (``x*1e300 - 3e300``, ``sin(1e308*x)``) and its derivatives are noise.
_MIN_NUMBER, _MAX_NUMBER = 1e-12, 1e12
#: Largest accepted size of a formula with its derivatives (SymPy operations): above it the
#: symbolic differentiation and code generation take seconds to minutes.
MAX_OPS = 4000

# The same x, y symbols as the kinematics (real=True), so a formula and a built-in
# path for the same curve are the same SymPy expression.
_X, _Y = Q[0], Q[1]

#: Whitelisted functions: name → (SymPy constructor, number of arguments).
FUNCTIONS: dict[str, tuple[object, int]] = {
    "sin": (sp.sin, 1),
    "cos": (sp.cos, 1),
    "tan": (sp.tan, 1),
    "asin": (sp.asin, 1),
    "acos": (sp.acos, 1),
    "atan": (sp.atan, 1),
    "atan2": (sp.atan2, 2),
    "sinh": (sp.sinh, 1),
    "cosh": (sp.cosh, 1),
    "tanh": (sp.tanh, 1),
    "exp": (sp.exp, 1),
    "log": (sp.log, 1),
    "sqrt": (sp.sqrt, 1),
    "abs": (sp.Abs, 1),
}

_PREFIX = "path formula"

# What to call the node types a user is most likely to try, for the error message.
_FORBIDDEN: dict[type, str] = {
    ast.Attribute: "attribute access",
    ast.Subscript: "subscripting",
    ast.Lambda: "a lambda",
    ast.IfExp: "a conditional expression",
    ast.Compare: "a comparison",
    ast.BoolOp: "a boolean operator",
    ast.NamedExpr: "an assignment",
    ast.JoinedStr: "a string literal",
    ast.Tuple: "a tuple",
    ast.List: "a list",
    ast.Dict: "a dict",
    ast.Set: "a set",
    ast.ListComp: "a comprehension",
    ast.SetComp: "a comprehension",
    ast.DictComp: "a comprehension",
    ast.GeneratorExp: "a comprehension",
    ast.Starred: "a starred argument",
    ast.Await: "await",
    ast.Yield: "yield",
    ast.YieldFrom: "yield",
}

_BINOPS = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: None,  # handled by _power (exponent guard)
}


class _Parser:
    """The tree walk, with the names a formula may use and the prefix of its errors."""

    def __init__(self, names: dict[str, sp.Expr], prefix: str) -> None:
        self.names = names
        self.prefix = prefix

    def fail(self, message: str) -> BhqError:
        return BhqError(f"{self.prefix}: {message}")

    def power(self, base: sp.Expr, exponent: sp.Expr) -> sp.Expr:
        if exponent.is_Number and abs(float(exponent)) > _MAX_EXPONENT:
            raise self.fail(
                f"exponent {exponent} is too large (at most {_MAX_EXPONENT} in magnitude)"
            )
        return base**exponent

    def number(self, value: object) -> sp.Expr:
        # bool is an int subclass: True/False are not numbers here.
        if isinstance(value, bool) or not isinstance(value, int | float):
            kind = (
                "a string literal" if isinstance(value, str | bytes) else f"the constant {value!r}"
            )
            raise self.fail(f"{kind} is not allowed")
        if isinstance(value, int):
            if abs(value) > _MAX_NUMBER:
                raise self.fail(f"the number {value} is too large (at most {_MAX_NUMBER:g})")
            return sp.Integer(value)
        if not math.isfinite(value):
            raise self.fail(f"the number {value!r} is not finite")
        if value != 0 and not (_MIN_NUMBER <= abs(value) <= _MAX_NUMBER):
            raise self.fail(
                f"the number {value!r} is out of range (its magnitude must lie in "
                f"[{_MIN_NUMBER:g}, {_MAX_NUMBER:g}] or be 0: a path in metres needs no more)"
            )
        # repr() is the shortest string that round-trips, i.e. what the user typed.
        return sp.Rational(repr(value))

    def build(self, node: ast.AST) -> sp.Expr:
        if isinstance(node, ast.Constant):
            return self.number(node.value)
        if isinstance(node, ast.Name):
            if node.id in self.names:
                return self.names[node.id]
            if node.id in FUNCTIONS:
                raise self.fail(f"'{node.id}' is a function: call it as {node.id}(...)")
            raise self.fail(f"name '{node.id}' is not allowed (use {', '.join(self.names)})")
        if isinstance(node, ast.UnaryOp):
            operand = self.build(node.operand)
            if isinstance(node.op, ast.UAdd):
                return operand
            if isinstance(node.op, ast.USub):
                return -operand
            raise self.fail(f"the operator {_op_text(node.op)} is not allowed")
        if isinstance(node, ast.BinOp):
            if type(node.op) not in _BINOPS:
                raise self.fail(f"the operator {_op_text(node.op)} is not allowed")
            left, right = self.build(node.left), self.build(node.right)
            if isinstance(node.op, ast.Pow):
                return self.power(left, right)
            return _BINOPS[type(node.op)](left, right)
        if isinstance(node, ast.Call):
            return self.call(node)
        what = _FORBIDDEN.get(type(node), f"the construct '{type(node).__name__}'")
        raise self.fail(f"{what} is not allowed")

    def call(self, node: ast.Call) -> sp.Expr:
        if not isinstance(node.func, ast.Name):
            # e.g. "x.real()" or "(lambda: 1)()": report what the callee is.
            if isinstance(node.func, ast.Attribute):
                raise self.fail("attribute access is not allowed")
            raise self.fail("only calls of a function by name are allowed")
        name = node.func.id
        if name not in FUNCTIONS:
            allowed = ", ".join(FUNCTIONS)
            raise self.fail(f"function '{name}' is not allowed (allowed: {allowed})")
        if node.keywords:
            raise self.fail("a keyword argument is not allowed")
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise self.fail("a starred argument is not allowed")
        ctor, arity = FUNCTIONS[name]
        if len(node.args) != arity:
            plural = "" if arity == 1 else "s"
            raise self.fail(f"{name}() takes {arity} argument{plural}, got {len(node.args)}")
        return ctor(*(self.build(a) for a in node.args))


def _op_text(op: ast.AST) -> str:
    return {
        ast.FloorDiv: "//",
        ast.Mod: "%",
        ast.MatMult: "@",
        ast.LShift: "<<",
        ast.RShift: ">>",
        ast.BitOr: "|",
        ast.BitAnd: "&",
        ast.BitXor: "^",
        ast.Invert: "~",
        ast.Not: "not",
    }.get(type(op), type(op).__name__)


def parse_formula(
    text: str, variables: dict[str, sp.Expr] | None = None, what: str = _PREFIX
) -> sp.Expr:
    """Parse a formula into a SymPy expression, safely.

    Parameters
    ----------
    text : str
        The formula, e.g. ``"x**2/25 + y**2/9 - 1"`` (an ellipse) or ``"x^2+y^2-4"``.
        A path is the zero set ``f(x, y) = 0`` (Eq. 19) and its tracking error is
        ``e_p = f(x, y)`` (Eq. 20), so a path formula must depend on ``x`` or ``y``.
    variables : dict, optional
        The variable names the formula may use and their symbols (default ``x``, ``y``);
        ``pi`` and ``e`` are always known.  The formula must use one of them.
    what : str
        What the formula is, for the error messages (default ``"path formula"``).

    Returns
    -------
    sympy.Expr

    Raises
    ------
    BhqError
        One-line message naming the offending construct, e.g.
        ``path formula: name 'z' is not allowed (use x, y, pi, e)``.
    """
    variables = {"x": _X, "y": _Y} if variables is None else dict(variables)
    parser = _Parser({**variables, "pi": sp.pi, "e": sp.E}, what)
    if not isinstance(text, str):
        raise parser.fail("must be a string")
    if len(text) > MAX_LENGTH:
        raise parser.fail(f"too long ({len(text)} characters, at most {MAX_LENGTH})")
    if not text.strip():
        raise parser.fail("is empty")
    # "^" as power: replaced in the text, because in Python's grammar "^" binds more
    # loosely than "+" ("x^2+y" would be x ^ (2+y)).  Safe: string literals, the only
    # place a "^" could mean something else, are rejected anyway.
    source = text.strip().replace("^", "**")
    try:
        tree = ast.parse(source, mode="eval")
    except SyntaxError as exc:
        where = f" at column {exc.offset}" if exc.offset else ""
        msg = " ".join(str(exc.msg).split())
        raise BhqError(
            f"{what} does not parse: {msg}{where} (write products as 2*x, powers as x**2 or x^2)"
        ) from None
    except (ValueError, RecursionError, MemoryError) as exc:
        raise BhqError(f"{what} does not parse: {type(exc).__name__}") from None
    try:
        expr = parser.build(tree.body)
    except RecursionError:
        raise parser.fail("nested too deeply") from None
    if expr.has(sp.zoo, sp.oo, -sp.oo, sp.nan):
        raise parser.fail("is undefined (division by zero or log(0) among the constants)")
    if expr.has(sp.I):
        raise parser.fail("is not real (e.g. a fractional power of a negative number)")
    syms = set(variables.values())
    if not (expr.free_symbols & syms):
        raise parser.fail(f"must depend on {' or '.join(variables)}")
    return expr


def parse_formulas(
    text: str,
    variables: dict[str, sp.Expr],
    what: str,
    count: int | None = None,
    each: str = "",
) -> list[sp.Expr]:
    """Parse comma-separated formulas (``"0.2, 0.05*sin(t)"``), each as :func:`parse_formula`.

    A comma inside a call (``atan2(t, 1)``) does not separate.  Each formula must use
    one of ``variables``, unless it is a constant.

    ``each`` says what the formulas are, for the error that finds another number of them.

    Raises
    ------
    BhqError
        A formula that is rejected, or ``count`` given and a different number of formulas.
    """
    if not isinstance(text, str) or not text.strip():
        raise BhqError(f"{what}: is empty")
    try:
        tree = ast.parse(text.strip().replace("^", "**"), mode="eval")
    except SyntaxError:
        tree = None
    body = getattr(tree, "body", None)
    parts = [ast.unparse(e) for e in body.elts] if isinstance(body, ast.Tuple) else [text]
    if count is not None and len(parts) != count:
        raise BhqError(
            f"{what}: {len(parts)} formula(s) given, {count} needed, separated by commas"
            + (f" ({each})" if each else "")
        )
    out = []
    for k, part in enumerate(parts):
        label = f"{what} {k + 1}" if len(parts) > 1 else what
        try:
            out.append(parse_formula(part, variables, label))
        except BhqError as exc:
            if "must depend on" not in str(exc):
                raise
            out.append(_Parser({**variables, "pi": sp.pi, "e": sp.E}, label).build(
                ast.parse(part.strip().replace("^", "**"), mode="eval").body))  # fmt: skip
    return out


_COMPARE = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">="}


def parse_condition(
    text: str, variables: dict[str, sp.Expr] | None = None, what: str = "switching condition"
) -> tuple[sp.Expr, str]:
    """Parse a switching condition ``A < B`` (or ``<=``, ``>``, ``>=``) into ``(g, text)``.

    The condition holds where ``g < 0`` (``g = A − B`` for ``<``/``<=``, ``B − A`` for
    ``>``/``>=``; on ``g = 0`` itself, a set of measure zero a trajectory crosses, the two
    readings agree).  Both sides are formulas as :func:`parse_formula` accepts them (in
    ``x``, ``y`` by default); together they must use a variable.  ``text`` is the
    condition as normalised for display (``"x < 1"``).

    Raises
    ------
    BhqError
        Not exactly one comparison of the four kinds, or a side that is rejected.
    """
    variables = {"x": _X, "y": _Y} if variables is None else dict(variables)
    parser = _Parser({**variables, "pi": sp.pi, "e": sp.E}, what)
    if not isinstance(text, str) or not text.strip():
        raise parser.fail("is empty")
    if len(text) > MAX_LENGTH:
        raise parser.fail(f"too long ({len(text)} characters, at most {MAX_LENGTH})")
    source = text.strip().replace("^", "**")
    try:
        tree = ast.parse(source, mode="eval")
    except SyntaxError as exc:
        msg = " ".join(str(exc.msg).split())
        raise BhqError(f"{what} {text.strip()!r} does not parse: {msg}") from None
    except (ValueError, RecursionError, MemoryError) as exc:
        raise BhqError(f"{what} does not parse: {type(exc).__name__}") from None
    node = tree.body
    if not isinstance(node, ast.Compare) or len(node.ops) != 1 or type(node.ops[0]) not in _COMPARE:
        raise parser.fail(
            f"{text.strip()!r} must be one comparison A < B, A <= B, A > B or A >= B (e.g. 'x < 1')"
        )
    try:
        left, right = parser.build(node.left), parser.build(node.comparators[0])
    except RecursionError:
        raise parser.fail("nested too deeply") from None
    g = left - right if isinstance(node.ops[0], ast.Lt | ast.LtE) else right - left
    if g.has(sp.zoo, sp.oo, -sp.oo, sp.nan, sp.I):
        raise parser.fail("is undefined or not real")
    if not (g.free_symbols & set(variables.values())):
        raise parser.fail(f"must depend on {' or '.join(variables)}")
    return g, " ".join(text.split())


def check_size(exprs, what: str = _PREFIX) -> None:
    """Refuse expressions whose total size (SymPy operations) exceeds :data:`MAX_OPS`.

    Counted on the expression tree without expanding it (``count_ops(visual=False)`` is
    linear in the tree), before any expensive step.
    """
    total = 0
    for e in exprs:
        total += int(sp.count_ops(e))
        if total > MAX_OPS:
            raise BhqError(
                f"{what}: too large (its derivatives exceed {MAX_OPS} operations); simplify it"
            )
