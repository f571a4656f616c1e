"""The safe formula parser (bhq.codegen.formula): path formulas f(x, y), formulas in other
variables (open-loop inputs in t), lists of formulas, size and number limits."""

from __future__ import annotations

import builtins
import time

import pytest
import sympy as sp

from bhq.codegen.formula import MAX_LENGTH, MAX_OPS, check_size, parse_formula, parse_formulas
from bhq.codegen.kinematics import Q
from bhq.errors import BhqError

x, y = Q[0], Q[1]
t = sp.Symbol("t", real=True)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("x**2/25 + y**2/9 - 1", x**2 / 25 + y**2 / 9 - 1),
        ("sin(x) - y", sp.sin(x) - y),
        ("x^2+y^2-4", x**2 + y**2 - 4),
        ("-x + +y", -x + y),
        ("atan2(y, x) - pi/4", sp.atan2(y, x) - sp.pi / 4),
        ("exp(x) * log(e) - sqrt(abs(y))", sp.exp(x) - sp.sqrt(sp.Abs(y))),
        (
            "sinh(x) + cosh(y) - tanh(x*y) + tan(x) + asin(y/9) + acos(x/9) + atan(y)",
            sp.sinh(x)
            + sp.cosh(y)
            - sp.tanh(x * y)
            + sp.tan(x)
            + sp.asin(y / 9)
            + sp.acos(x / 9)
            + sp.atan(y),
        ),
        ("x - 0.5*y - 3", x - sp.Rational(1, 2) * y - 3),
        ("1e-3*x + 2.5e2*y", sp.Rational(1, 1000) * x + 250 * y),
    ],
)
def test_parser_accepts_elementary_formulas_and_builds_the_same_sympy_expression(text, expected):
    assert sp.simplify(parse_formula(text) - expected) == 0


def test_caret_is_power_with_power_precedence_not_xor():
    # In Python's grammar ^ binds looser than +: "x^2+y" would be x ^ (2 + y).
    assert parse_formula("x^2+y") == x**2 + y
    assert parse_formula("2*x^3") == 2 * x**3


def test_decimal_literals_become_exact_rationals():
    assert parse_formula("0.1*x") == sp.Rational(1, 10) * x


def test_parsed_symbols_are_the_kinematics_symbols():
    assert parse_formula("x + y").free_symbols == {x, y}


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("__import__('os')", "function '__import__' is not allowed"),
        ("x.real", "attribute access is not allowed"),
        ("z + 1", "name 'z' is not allowed (use x, y, pi, e)"),
        ("().__class__", "attribute access is not allowed"),
        ("lambda: 1", "a lambda is not allowed"),
        ("x if y else 1", "a conditional expression is not allowed"),
        ("'abc'", "a string literal is not allowed"),
        ("x + 'a'", "a string literal is not allowed"),
        ("b'x'", "a string literal is not allowed"),
        ("f'{x}'", "a string literal is not allowed"),
        ("x[0]", "subscripting is not allowed"),
        ("x < 1", "a comparison is not allowed"),
        ("x and y", "a boolean operator is not allowed"),
        ("(y := 1) + x", "an assignment is not allowed"),
        ("x // 2", "the operator // is not allowed"),
        ("x % 2", "the operator % is not allowed"),
        ("~x", "the operator ~ is not allowed"),
        ("[x]", "a list is not allowed"),
        ("(x, y)", "a tuple is not allowed"),
        ("sin(x=1)", "a keyword argument is not allowed"),
        ("sin(*[x])", "a starred argument is not allowed"),
        ("sin(x, y)", "sin() takes 1 argument, got 2"),
        ("atan2(x)", "atan2() takes 2 arguments, got 1"),
        ("gamma(x)", "function 'gamma' is not allowed"),
        ("sin + x", "'sin' is a function"),
        ("__builtins__", "name '__builtins__' is not allowed"),
        ("x.__class__.__bases__", "attribute access is not allowed"),
        ("(lambda: x)()", "only calls of a function by name are allowed"),
        ("True + x", "the constant True is not allowed"),
        ("1j * x", "the constant 1j is not allowed"),
        ("pi + 1", "must depend on x or y"),
        ("2x + 1", "does not parse"),
        ("x +", "does not parse"),
        ("", "is empty"),
        ("1/0 + x", "is undefined"),
        ("sqrt(-1) * x", "is not real"),
        ("x * 9**9**9", "is too large"),
        ("x" + " + x" * 200, "too long"),
        ("x * 1e-13", "is out of range"),
        ("x * 1e13", "is out of range"),
        ("x * 1e300 - 3e300", "is out of range"),
        ("sin(1e308*x)", "is out of range"),
        ("x * 1000000000001", "is too large"),
        ("x * 1e999", "is not finite"),
    ],
)
def test_parser_rejects_everything_outside_the_whitelist_with_a_one_line_bhq_error(text, fragment):
    with pytest.raises(BhqError) as info:
        parse_formula(text)
    msg = str(info.value)
    assert msg.startswith("path formula")
    assert "\n" not in msg
    assert fragment in msg


def test_length_limit_is_500_characters():
    assert MAX_LENGTH == 500
    ok = "x" + " " * (MAX_LENGTH - 1)
    assert parse_formula(ok) == x
    with pytest.raises(BhqError, match="too long"):
        parse_formula(ok + " ")


def test_huge_numeric_powers_are_rejected_fast_instead_of_evaluated():
    t0 = time.perf_counter()
    with pytest.raises(BhqError):
        parse_formula("x + 9**9**9**9")
    assert time.perf_counter() - t0 < 1.0


def test_deep_nesting_raises_bhq_error_not_recursion_error():
    with pytest.raises(BhqError):
        parse_formula("(" * 240 + "x" + ")" * 240)
    # Deep but legal: 490 unary minuses are an even number of negations.
    assert parse_formula("-" * 490 + "x") == x


def test_parser_never_calls_eval_or_exec(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("eval/exec called")

    monkeypatch.setattr(builtins, "eval", forbidden)
    monkeypatch.setattr(builtins, "exec", forbidden)
    assert parse_formula("x**2/25 + y^2/9 - 0.5") == x**2 / 25 + y**2 / 9 - sp.Rational(1, 2)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("1e-12*x", x / 10**12),
        ("1e12*x", 10**12 * x),
        ("1000000000000*x", 10**12 * x),
        ("-1e12*x", -(10**12) * x),
        ("0.0*x + y", y),
        ("0*x + y", y),
    ],
)
def test_number_range_is_1e_minus_12_to_1e12_and_zero(text, expected):
    assert parse_formula(text) == expected


def test_other_variables_and_what_the_formula_is():
    """``variables`` names the formula's variables, ``what`` prefixes its messages."""
    assert parse_formula("0.05*sin(t) + t^2", {"t": t}, what="input") == sp.sin(t) / 20 + t**2
    with pytest.raises(BhqError) as info:
        parse_formula("x + t", {"t": t}, what="input")
    assert str(info.value) == "input: name 'x' is not allowed (use t, pi, e)"
    with pytest.raises(BhqError, match="^input: must depend on t$"):
        parse_formula("pi", {"t": t}, what="input")
    with pytest.raises(BhqError, match="^input does not parse"):
        parse_formula("sin(t", {"t": t}, what="input")
    # The default is the path's x and y, and the default prefix "path formula".
    assert parse_formula("x*y", None) == x * y


def test_parse_formulas_splits_on_top_level_commas_only():
    assert parse_formulas("0.2, 0.05*sin(t)", {"t": t}, "inputs") == [
        sp.Rational(1, 5),
        sp.sin(t) / 20,
    ]
    assert parse_formulas("atan2(t, 1), t", {"t": t}, "inputs", count=2) == [sp.atan(t), t]
    assert parse_formulas("t^2", {"t": t}, "inputs", count=1) == [t**2]
    assert parse_formulas("1, 2", {"t": t}, "inputs") == [1, 2]  # constants are inputs too


@pytest.mark.parametrize(
    ("text", "count", "fragment"),
    [
        ("0.2, z", 2, "inputs 2: name 'z' is not allowed (use t, pi, e)"),
        ("0.2", 2, "inputs: 1 formula(s) given, 2 needed"),
        ("t, t, t", 2, "inputs: 3 formula(s) given, 2 needed"),
        ("", None, "inputs: is empty"),
        ("  ", 1, "inputs: is empty"),
        ("sin(t", None, "inputs does not parse"),
        ("__import__('os'), t", 2, "inputs 1: function '__import__' is not allowed"),
        ("t.real, 1", 2, "attribute access is not allowed"),
    ],
)
def test_parse_formulas_rejects_with_one_line(text, count, fragment):
    with pytest.raises(BhqError) as info:
        parse_formulas(text, {"t": t}, "inputs", count)
    msg = str(info.value)
    assert "\n" not in msg and fragment in msg


def test_check_size_refuses_expressions_beyond_max_ops():
    assert MAX_OPS == 4000
    check_size([x**2 + y, sp.sin(x * y)])
    big = (x + y + 1) ** 2
    for _ in range(11):  # a tree of > 14000 operations, built in milliseconds
        big = sp.sin(big) * sp.cos(big) + x
    with pytest.raises(BhqError, match="too large") as info:
        check_size([big])
    assert str(info.value).startswith("path formula") and "\n" not in str(info.value)
    with pytest.raises(BhqError, match="^input: too large"):
        check_size([big], what="input")
    # The total counts: many small expressions add up.
    with pytest.raises(BhqError):
        check_size([sp.sin(x * y) + y] * 1500)  # 3 operations each
    check_size([sp.sin(x * y) + y] * 1300)


def test_a_formula_whose_derivatives_are_too_large_is_rejected_fast():
    """12 nested sines are 111 characters; their first and second derivatives are > 6000
    operations: refused before the (slow) code generation."""
    from bhq.engine.tasks.paths import load_path

    text = "x*y"
    for _ in range(12):
        text = f"sin({text}+x*y)"
    t0 = time.perf_counter()
    with pytest.raises(BhqError, match="too large"):
        load_path(text)
    assert time.perf_counter() - t0 < 5.0
    short = "x*y"
    for _ in range(4):
        short = f"sin({short}+x*y)"
    assert load_path(short).f([0.0, 0.0]) == pytest.approx(0.0)
