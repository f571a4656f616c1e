"""Built-in paths (bhq.codegen.paths → generated/paths.py) and the run-time loader
(bhq.engine.tasks.paths): a built-in name, a formula, or an unknown path."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

import bhq.engine.tasks.paths as cp
from bhq.codegen import paths as bp
from bhq.codegen.kinematics import Q
from bhq.errors import BhqError
from bhq.generated import paths as gp

ROOT = Path(__file__).resolve().parent.parent
x, y = Q[0], Q[1]


def _points(rng: np.random.Generator, n: int = 25) -> np.ndarray:
    pts = rng.uniform(-6.0, 6.0, size=(n, 2))
    # Both sides of the circle-line switch x = 1, close to it too.
    return np.vstack([pts, [[1.0 + 1e-9, 2.0], [1.0, 2.0], [1.0 - 1e-9, -3.0]]])


def test_builtin_paths_are_the_four_of_eq_36_with_their_flags():
    names = [p.name for p in bp.BUILTIN_PATHS]
    assert names == ["circle", "line", "parabola", "circle-line"]
    exprs = {p.name: p.expr for p in bp.BUILTIN_PATHS}
    assert sp.expand(exprs["circle"] - (x**2 + y**2 - 16)) == 0
    assert sp.expand(exprs["line"] - (x - y / 2 - 3)) == 0
    assert sp.expand(exprs["parabola"] - (x**2 - y / 2 - 16)) == 0
    cl = exprs["circle-line"]
    assert cl.subs({x: 2, y: 3}) == 2**2 + 3**2 - 16
    assert cl.subs({x: 1, y: 3}) == 3 - 5  # x <= 1 is the line branch
    assert {p.flag for p in bp.BUILTIN_PATHS} <= {"[C]", "[U]"}
    assert [p.python_name for p in bp.BUILTIN_PATHS][-1] == "circle_line"


def test_derivatives_returns_f_and_its_first_and_second_partials():
    f = sp.sin(x) * y**3
    fv = bp.derivatives(f)
    assert fv == [
        f,
        sp.cos(x) * y**3,
        3 * sp.sin(x) * y**2,
        -sp.sin(x) * y**3,
        3 * sp.cos(x) * y**2,
        6 * sp.sin(x) * y,
    ]


def test_derivatives_of_abs_drop_the_dirac_delta():
    fv = bp.derivatives(sp.Abs(x) - y)
    assert not any(e.has(sp.DiracDelta) for e in fv)
    assert fv[3] == 0


def _pieces():
    """(id, expr, batch fn, scalar fn) of every single path and every segment."""
    out = []
    for p in bp.BUILTIN_PATHS:
        if not p.segments:
            out.append((p.name, p.expr, gp.FUNCTIONS[p.name], gp.SCALAR[p.name]))
        for i, seg in enumerate(p.segments):
            _, fb, f1, *_ = gp.SEGMENTS[p.name][i]
            out.append((f"{p.name}-seg{i}", seg.expr, fb, f1))
    return out


@pytest.mark.parametrize(
    "name, expr, fn, fn1", _pieces(), ids=lambda v: v if isinstance(v, str) else ""
)
def test_generated_path_derivatives_equal_sympys_at_random_points(name, expr, fn, fn1):
    rng = np.random.default_rng(36)
    exprs = bp.derivatives(expr)
    pts = _points(rng)
    batch = fn(pts)
    assert batch.shape == (len(pts), 6)
    for pt, row in zip(pts, batch, strict=True):
        ref = np.array([float(e.subs({x: float(pt[0]), y: float(pt[1])})) for e in exprs])
        scalar = fn(pt)  # the math fast path
        np.testing.assert_allclose(row, ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(scalar, ref, rtol=1e-12, atol=1e-12)
        tup = fn1(pt.tolist())  # the closed loop's form: a tuple of floats
        assert isinstance(tup, tuple) and len(tup) == 6
        np.testing.assert_allclose(tup, ref, rtol=1e-12, atol=1e-12)


def test_generated_paths_module_has_paths_functions_and_evaluate():
    assert list(gp.PATHS) == ["circle", "line", "parabola", "circle-line"]
    assert set(gp.FUNCTIONS) == set(gp.SCALAR) == {"circle", "line", "parabola"}
    assert set(gp.FUNCTIONS) | set(gp.SEGMENTS) == set(gp.PATHS)
    # circle-line: the circle until x < 1 (g = x - 1 < 0), then y - 5.
    (f0, _, _, until0, g0, g01), (f1, _, _, until1, g1, g11) = gp.SEGMENTS["circle-line"]
    assert (f0, until0, f1, until1, g1) == ("x**2 + y**2 - 16", "x < 1", "y - 5", None, None)
    np.testing.assert_allclose(g0(np.array([[0.5, 2.0], [2.0, 0.0]]))[:, 0], [-0.5, 1.0])
    assert g01([0.25, 7.0]) == (-0.75,)
    for formula, desc in gp.PATHS.values():
        assert isinstance(formula, str) and isinstance(desc, str) and "Eq. (36)" in desc
    np.testing.assert_array_equal(gp.evaluate("circle", [3.0, 4.0]), [9.0, 6.0, 8.0, 2.0, 0.0, 2.0])
    with pytest.raises(KeyError, match="unknown path 'nope'"):
        gp.evaluate("nope", [0.0, 0.0])


def test_generated_paths_broadcast_over_any_batch_shape():
    xy = np.random.default_rng(1).normal(size=(3, 4, 2))
    for fn in gp.FUNCTIONS.values():
        out = fn(xy)
        assert out.shape == (3, 4, 6)
        np.testing.assert_allclose(out[1, 2], fn(xy[1, 2]), rtol=1e-15)


def test_generated_files_are_deterministic_and_match_the_committed_ones():
    a = bp.generated_files(ROOT / "generated", sp.__version__)
    b = bp.generated_files(ROOT / "generated", sp.__version__)
    assert a == b
    ((path, text),) = a.items()
    assert path == ROOT / "generated" / "paths.py"
    assert "import sympy" not in text and "from sympy" not in text
    assert path.read_text(encoding="utf-8") == text, "generated/paths.py is stale: regenerate"


# --- runtime loader ---------------------------------------------------------


@pytest.mark.parametrize("name", ["circle", "line", "parabola"])
def test_formula_path_and_builtin_path_give_the_same_fv_for_the_same_curve(name):
    builtin = cp.load_path(name)
    formula = cp.load_path(builtin.formula)
    assert builtin.builtin and not formula.builtin
    pts = _points(np.random.default_rng(7))
    np.testing.assert_allclose(formula(pts), builtin(pts), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(formula(pts[0]), builtin(pts[0]), rtol=1e-14, atol=1e-14)
    for pt in pts[:5]:
        np.testing.assert_allclose(
            formula.scalar(pt.tolist()), builtin.scalar(pt.tolist()), rtol=1e-14, atol=1e-14
        )


def test_formula_path_broadcasts_constant_derivatives_to_the_batch_shape():
    p = cp.load_path("x - 0.5*y - 3")
    xy = np.zeros((2, 5, 2))
    out = p(xy)
    assert out.shape == (2, 5, 6)
    np.testing.assert_array_equal(out[..., 1:], np.broadcast_to([1.0, -0.5, 0, 0, 0], (2, 5, 5)))
    assert p([0.0, 0.0]).shape == (6,)
    assert p.f(xy).shape == (2, 5)
    np.testing.assert_array_equal(p.f([4.0, 2.0]), 0.0)


def test_formula_path_derivatives_equal_sympys():
    text = "sin(x)*y**2 + exp(x*y/10) - atan2(y, x)"
    p = cp.load_path(text)
    f = sp.sin(x) * y**2 + sp.exp(x * y / 10) - sp.atan2(y, x)
    exprs = bp.derivatives(f)
    for pt in _points(np.random.default_rng(3), 8):
        ref = [float(e.subs({x: float(pt[0]), y: float(pt[1])})) for e in exprs]
        np.testing.assert_allclose(p(pt), ref, rtol=1e-12, atol=1e-12)


def test_builtin_names_are_case_and_underscore_insensitive():
    assert cp.load_path("circle_line").name == "circle-line"
    assert cp.load_path(" Circle ").name == "circle"


@pytest.mark.parametrize("spec", ["foo", "circel", "circle-lines", "pi", "circle_x", "Parabola2"])
def test_unknown_name_raises_bhq_error_listing_the_builtin_paths(spec):
    with pytest.raises(BhqError) as info:
        cp.load_path(spec)
    assert str(info.value) == (
        f"unknown path '{spec}'; built-in paths: circle, line, parabola, circle-line "
        "(or give a formula in x and y)"
    )


def test_single_variable_names_are_formulas_not_path_names():
    assert cp.load_path("x").f([2.5, 1.0]) == 2.5
    assert cp.load_path("y").f([2.5, 1.0]) == 1.0


@pytest.mark.parametrize(
    ("spec", "value"),
    [("x-3", 2.5 - 3), ("y-x", 1.0 - 2.5), ("x-y-1", 2.5 - 1.0 - 1), ("e-x", np.e - 2.5)],
)
def test_name_like_text_that_parses_is_a_formula(spec, value):
    """``x-3`` looks like a name (letters, digits, '-') but parses: it is the line x = 3."""
    p = cp.load_path(spec)
    assert not p.builtin and p.name == spec
    assert p.f([2.5, 1.0]) == pytest.approx(value, rel=1e-15)


def test_empty_path_is_an_error():
    for spec in ("", "   "):
        with pytest.raises(BhqError, match="must not be empty"):
            cp.load_path(spec)


def test_bad_formula_raises_the_parsers_bhq_error():
    with pytest.raises(BhqError, match="name 'z' is not allowed"):
        cp.load_path("z + x")
    # Not name-like (it has '*', '(' or spaces): the parser's own message, not "unknown path".
    for spec, fragment in (("foo * x", "name 'foo' is not allowed"), ("x +", "does not parse")):
        with pytest.raises(BhqError, match=fragment) as info:
            cp.load_path(spec)
        assert "unknown path" not in str(info.value) and "\n" not in str(info.value)


def test_describe_and_format_paths_table_list_every_builtin_path():
    rows = cp.describe_paths()
    assert [r[0] for r in rows] == ["circle", "line", "parabola", "circle-line"]
    table = cp.format_paths_table()
    for name, formula, desc in rows:
        assert name in table and formula in table and desc in table
    assert table.splitlines()[0].split() == ["name", "f(x,", "y)", "description"]


def test_loading_a_builtin_path_does_not_import_sympy_in_a_fresh_process():
    env = dict(os.environ)
    code = (
        "import bhq.engine.tasks.paths as p; p.load_path('parabola'); import sys; "
        "assert 'sympy' not in sys.modules, 'sympy imported'"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr


def test_formula_path_off_its_domain_gives_nan_not_an_exception():
    """The scalar math path raises on sqrt(-1); the loader falls back to NumPy's nan."""
    from bhq.engine.tasks.paths import load_path

    p = load_path("sqrt(x) - y")
    fv = p(np.array([-1.0, 0.0]))
    assert fv.shape == (6,) and np.isnan(fv[0])
    assert np.isnan(p.scalar([-1.0, 0.0])[0])  # the closed loop's scalar form too
    np.testing.assert_allclose(p(np.array([4.0, 1.0]))[:3], [1.0, 0.25, -1.0])
