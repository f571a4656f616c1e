"""The kinematic law, Eqs. 20-26 and 28: derived on each model's S (bhq.codegen.laws) and
generated into each model module (``vc``, ``dvc``, ``denominator``)."""

from __future__ import annotations

import functools
import importlib

import numpy as np
import pytest
import sympy as sp

import bhq.engine.tasks.paths as cp
from bhq.codegen import emit, laws
from bhq.codegen.kinematics import Q, V
from bhq.codegen.pipeline import args as fn_args

from .conftest import MODELS, ROOT

#: Not the default 0.1 m: the law must take the radius from p (at RADIUS), not a constant.
RADIUS = 0.13
x, y, beta, phi, psi = Q
PATHS = ["circle", "line", "parabola", "sin(x)*y + x**2*y/7 - 1"]


@functools.cache
def _mod(name: str):
    return importlib.import_module(f"bhq.generated.{name}")


@functools.cache
def _path(spec: str) -> cp.PathFunction:
    return cp.load_path(spec)


def _p(mod) -> np.ndarray:
    p = mod.parameters({mod.PARAMETERS[mod.RADIUS].name: RADIUS})
    assert p[mod.RADIUS] == RADIUS
    return p


def S_num(q: np.ndarray, n_v: int, radius: float = RADIUS) -> np.ndarray:
    """S(q) typed in independently (docs/derivation.md §1), shape (..., n_q, n_v).

    With no spin (ball, paper: v = [β̇, φ̇]) it is Eq. (9); without (bhq1: v = [β̇, φ̇, ψ̇,
    joint rates]) the rolling rows x, y are the same and every other coordinate's rate is
    its own entry of v (a ψ̇ spin moves the centre not at all).
    """
    b, p = q[..., 2], q[..., 4]
    n_q = q.shape[-1]
    out = np.zeros(q.shape[:-1] + (n_q, n_v))
    out[..., 0, 0] = radius * np.cos(p)
    out[..., 0, 1] = radius * np.sin(p) * np.cos(b)
    out[..., 1, 0] = radius * np.sin(p)
    out[..., 1, 1] = -radius * np.cos(p) * np.cos(b)
    if n_v == 2:
        out[..., 2, 0] = 1.0
        out[..., 3, 1] = 1.0
        out[..., 4, 1] = np.sin(b)
    else:
        for i in range(2, n_q):
            out[..., i, i - 2] = 1.0
    return out


def _random_q(rng: np.random.Generator, n_q: int) -> np.ndarray:
    return np.array([*rng.uniform(-5, 5, 2), *rng.uniform(-np.pi, np.pi, n_q - 2)])


def _states(rng, mod, path: cp.PathFunction, n: int, min_cos: float = 0.0) -> np.ndarray:
    """Random states q whose normalised denominator |D|/|∇f| is at least ``min_cos``."""
    out = []
    while len(out) < n:
        q = _random_q(rng, len(mod.Q_NAMES))
        fv = path(q[:2])
        if abs(mod.denominator(q, fv)) >= min_cos and np.hypot(fv[1], fv[2]) > 1e-3:
            out.append(q)
    return np.array(out)


def _eq22(d):
    """Eq. (22) in the derivation's own symbols: the law's (steer, drive) rates."""
    f, fx, fy, *_ = laws.FV
    R = d.model.radius
    b, ps = d.coordinates[2], d.coordinates[4]
    steer, drive = d.v[d.law_v[0]], d.v[d.law_v[1]]
    return steer * R * (fx * sp.cos(ps) + fy * sp.sin(ps)) + drive * R * sp.cos(b) * (
        fx * sp.sin(ps) - fy * sp.cos(ps)
    )


# -- the derivation ------------------------------------------------------------------------
def test_S_derived_from_the_constraints_is_the_matrix_of_eqs_2_and_9():
    R = laws.R
    expected = sp.Matrix(
        [
            [R * sp.cos(psi), R * sp.sin(psi) * sp.cos(beta)],
            [R * sp.sin(psi), -R * sp.cos(psi) * sp.cos(beta)],
            [1, 0],
            [0, 1],
            [0, sp.sin(beta)],
        ]
    )
    assert (laws.rolling_S() - expected).applyfunc(sp.simplify) == sp.zeros(5, 2)


def test_derived_error_rate_is_eq_22_for_the_shell():
    law = laws.derive_law()
    f, fx, fy, *_ = laws.FV
    R = laws.R
    eq22 = V[0] * R * (fx * sp.cos(psi) + fy * sp.sin(psi)) + V[1] * R * sp.cos(beta) * (
        fx * sp.sin(psi) - fy * sp.cos(psi)
    )
    assert sp.simplify(law.de_p - eq22) == 0
    assert sp.simplify(law.D - (fx * sp.cos(psi) + fy * sp.sin(psi))) == 0


@pytest.mark.parametrize("name", MODELS)
def test_each_models_law_is_derived_on_its_own_S_and_its_error_rate_is_eq_22(derivations, name):
    d = derivations[name]
    law = d.law
    assert law.S == d.S and law.R == d.model.radius
    assert [str(d.v[i]) for i in d.law_v] == ["dbeta", "dphi"]
    assert sp.simplify(law.de_p - _eq22(d)) == 0
    # ė_p is free of the model's other velocities (bhq1: ψ̇ and the joint rates).
    others = set(d.v) - {d.v[i] for i in d.law_v}
    assert not (law.de_p.free_symbols & others)
    assert not ((law.vc.free_symbols | law.denominator.free_symbols) & set(d.v))
    f, fx, fy, *_ = laws.FV
    ps = d.coordinates[4]
    assert sp.simplify(law.D - (fx * sp.cos(ps) + fy * sp.sin(ps))) == 0


@pytest.mark.parametrize("name", MODELS)
def test_exact_law_for_the_circle_is_eq_26_without_the_spurious_R_of_eq_25(derivations, name):
    d = derivations[name]
    law = d.law
    f, fx, fy, *_ = laws.FV
    C, k, eps = laws.GAINS
    R, rc = d.model.radius, sp.Symbol("r_c", positive=True)
    b, ps = d.coordinates[2], d.coordinates[4]
    X, Y = d.coordinates[0], d.coordinates[1]
    circle = {f: X**2 + Y**2 - rc**2, fx: 2 * X, fy: 2 * Y, eps: 0}
    eq26 = (
        -k * (X**2 + Y**2 - rc**2) - 2 * C * R * (X * sp.sin(ps) - Y * sp.cos(ps)) * sp.cos(b)
    ) / (2 * X * R * sp.cos(ps) + 2 * Y * R * sp.sin(ps))
    assert sp.simplify(law.beta_c.subs(circle) - eq26) == 0
    assert law.vc[1] == C and law.dvc[1] == 0


def test_law_accepts_an_explicit_S_and_finds_its_radius_symbol():
    R2 = sp.Symbol("R")  # no assumptions: a different symbol from laws.R
    S = laws.rolling_S(R2)
    law = laws.derive_law(S)
    assert law.R == R2
    q, v, p = emit.Arg("q", Q), emit.Arg("v", V), emit.Arg("p", (R2,))
    fns = laws.law_functions(law, q, v, p)
    assert [f.name for f in fns] == ["vc", "dvc", "denominator"]
    assert [[a.name for a in f.args] for f in fns] == [
        ["q", "fv", "gains", "p"],
        ["q", "v", "fv", "gains", "p"],
        ["q", "fv"],
    ]
    assert fns[0].args[-1].symbols == (R2,)
    assert R2 in law.beta_c.free_symbols and laws.R not in law.beta_c.free_symbols


def test_law_needs_exactly_one_radius_symbol_in_S():
    S = laws.rolling_S()
    with pytest.raises(ValueError, match="exactly one symbol named 'R'"):
        laws.derive_law(S.subs(laws.R, sp.Rational(1, 10)))
    two = S.copy()  # laws.R (positive) and a real R: two different symbols named R
    two[0, 0] = two[0, 0] + sp.Symbol("R", real=True) * sp.cos(psi)
    with pytest.raises(ValueError, match="exactly one symbol named 'R'"):
        laws.derive_law(two)


def test_law_rejects_an_error_rate_that_depends_on_a_third_velocity():
    """The law commands (β̇, φ̇) only: an S whose ẋ depends on another velocity is refused."""
    dpsi = sp.Symbol("dpsi", real=True)
    S = laws.rolling_S().row_join(sp.zeros(5, 1))
    S[0, 2] = laws.R  # ẋ = … + R ψ̇: the centre would move with the spin
    S[4, 2] = 1
    with pytest.raises(ValueError, match="linear in the law's two velocities"):
        laws.derive_law(S, laws.R, Q, (*V, dpsi))


# -- the generated law, every model --------------------------------------------------------
@pytest.mark.parametrize("name", MODELS)
def test_generated_S_rows_are_the_independent_S(name):
    mod = _mod(name)
    p = _p(mod)
    qs = np.array([_random_q(np.random.default_rng(i), len(mod.Q_NAMES)) for i in range(20)])
    ref = S_num(qs, len(mod.V_NAMES))
    np.testing.assert_allclose(mod.S(qs, p), ref, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(mod.S(qs[3], p), ref[3], rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("spec", PATHS)
@pytest.mark.parametrize("eps", [0.0, 1e-7])
def test_along_qdot_equal_S_vc_the_error_obeys_de_p_equal_minus_k_e_p(name, spec, eps):
    mod, path = _mod(name), _path(spec)
    p = _p(mod)
    rng = np.random.default_rng(22)
    C, k = 0.05, 1.3
    qs = _states(rng, mod, path, 40, min_cos=0.2)
    fv = path(qs[:, :2])
    vc = mod.vc(qs, fv, [C, k, eps], p)
    np.testing.assert_array_equal(vc[:, 1], C)
    # The law's two entries of v are v_c; any others (bhq1: spin, joints) are arbitrary.
    v = rng.normal(size=(len(qs), len(mod.V_NAMES)))
    v[:, list(mod.LAW_V)] = vc
    qdot = np.einsum("nij,nj->ni", S_num(qs, v.shape[1]), v)
    de_p = fv[:, 1] * qdot[:, 0] + fv[:, 2] * qdot[:, 1]
    # Relative to the size of the terms that cancel.
    scale = np.abs(k * fv[:, 0]) + np.abs(fv[:, 1] * qdot[:, 0]) + np.abs(fv[:, 2] * qdot[:, 1])
    assert np.all(np.abs(de_p + k * fv[:, 0]) <= 1e-9 * scale)


@pytest.mark.parametrize("name", MODELS)
def test_damped_law_equals_the_exact_law_where_D_is_large_against_delta(name):
    mod, path = _mod(name), _path("parabola")
    p = _p(mod)
    qs = _states(np.random.default_rng(5), mod, path, 30, min_cos=0.3)
    fv = path(qs[:, :2])
    eps = 1e-3
    exact = mod.vc(qs, fv, [0.05, 1.0, 0.0], p)[:, 0]
    damped = mod.vc(qs, fv, [0.05, 1.0, eps], p)[:, 0]
    # β̇_damped = β̇_exact / (1 + δ²/D²), δ/|D| <= eps/0.3.
    np.testing.assert_allclose(damped, exact, rtol=2 * (eps / 0.3) ** 2)


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("spec", ["circle", "line", "circle-line"])
def test_damped_law_is_finite_and_bounded_by_N_over_2_R_delta_near_D_equal_zero(name, spec):
    mod, path = _mod(name), _path(spec)
    p = _p(mod)
    n_q = len(mod.Q_NAMES)
    C, k, eps = 0.05, 1.0, 1e-3
    rng = np.random.default_rng(0)
    for xy in rng.uniform(-5, 5, size=(10, 2)):
        fv = path(xy)
        fx, fy = fv[1], fv[2]
        psi0 = np.arctan2(-fx, fy)  # D = fx cos ψ + fy sin ψ = 0 exactly
        offsets = np.concatenate(
            [[0.0], np.geomspace(1e-12, 1e-1, 23), -np.geomspace(1e-12, 1e-1, 23)]
        )
        b = rng.uniform(-np.pi, np.pi)
        joints = list(rng.uniform(-np.pi, np.pi, n_q - 5))
        qs = np.array([[xy[0], xy[1], b, 0.3, psi0 + d, *joints] for d in offsets])
        fvs = np.broadcast_to(fv, (len(qs), 6))
        bc = mod.vc(qs, fvs, [C, k, eps], p)[:, 0]
        assert np.all(np.isfinite(bc))
        ps = qs[:, 4]
        N = -k * fv[0] - C * RADIUS * np.cos(b) * (fx * np.sin(ps) - fy * np.cos(ps))
        delta = eps * np.hypot(fx, fy)
        assert np.all(np.abs(bc) <= np.abs(N) / (2 * RADIUS * delta) * (1 + 1e-12))
        # On D = 0 the damped law gives 0.
        assert abs(bc[0]) < 1e-6 * np.abs(N[0]) / (RADIUS * delta)
        den = mod.denominator(qs[:3], fvs[:3])
        assert abs(den[0]) < 1e-12


def _vc_along(mod, path, q, gains, p, t: float, qdot: np.ndarray):
    qt = q + t * qdot
    return mod.vc(qt, path(qt[:2]), gains, p)


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("spec", PATHS)
@pytest.mark.parametrize("eps", [1e-3, 0.3])
def test_dvc_equals_the_finite_difference_derivative_of_vc_along_qdot_equal_S_v(name, spec, eps):
    mod, path = _mod(name), _path(spec)
    p = _p(mod)
    n_v = len(mod.V_NAMES)
    rng = np.random.default_rng(28)
    gains = np.array([0.05, 1.0, eps])
    # eps = 0.3 also tests states close to the singular set, where the damping matters.
    qs = _states(rng, mod, path, 15, min_cos=0.2 if eps < 0.1 else 0.0)
    h = 1e-6
    for q in qs:
        v = rng.normal(scale=2.0, size=n_v)
        qdot = S_num(q, n_v) @ v
        fd = (
            _vc_along(mod, path, q, gains, p, h, qdot) - _vc_along(mod, path, q, gains, p, -h, qdot)
        ) / (2 * h)
        dv = mod.dvc(q, v, path(q[:2]), gains, p)
        assert dv[1] == 0.0
        scale = max(abs(dv[0]), abs(mod.vc(q, path(q[:2]), gains, p)[0]) * np.linalg.norm(v), 1e-6)
        assert abs(dv[0] - fd[0]) <= 1e-6 * scale, (q, v, dv, fd)


@pytest.mark.parametrize("name", MODELS)
def test_batch_and_scalar_versions_agree(name):
    mod, path = _mod(name), _path("parabola")
    p = _p(mod)
    rng = np.random.default_rng(11)
    qs = _states(rng, mod, path, 12)
    vs = rng.normal(size=(12, len(mod.V_NAMES)))
    fv = path(qs[:, :2])
    gains = np.array([0.05, 1.0, 1e-3])
    vb = mod.vc(qs, fv, gains, p)
    db = mod.dvc(qs, vs, fv, gains, p)
    nb = mod.denominator(qs, fv)
    assert vb.shape == (12, 2) and db.shape == (12, 2) and nb.shape == (12,)
    for i in range(12):
        np.testing.assert_allclose(vb[i], mod.vc(qs[i], fv[i], gains, p), rtol=1e-14)
        np.testing.assert_allclose(db[i], mod.dvc(qs[i], vs[i], fv[i], gains, p), rtol=1e-13)
        np.testing.assert_allclose(nb[i], mod.denominator(qs[i], fv[i]), rtol=1e-14)


@pytest.mark.parametrize("name", MODELS)
def test_denominator_is_the_cosine_between_sideways_direction_and_path_normal(name):
    mod = _mod(name)
    q = np.zeros(len(mod.Q_NAMES))
    q[2], q[4] = 0.4, 0.3
    fv = np.array([1.0, 3.0, 4.0, 0, 0, 0])
    expected = (3 * np.cos(0.3) + 4 * np.sin(0.3)) / 5
    np.testing.assert_allclose(mod.denominator(q, fv), expected, rtol=1e-15)


def test_the_law_is_the_same_in_every_model():
    """It depends on S's rolling rows only, which every model shares (same R, same shell)."""
    path = _path("parabola")
    rng = np.random.default_rng(4)
    ref = _mod("ball")
    qs = _states(rng, ref, path, 20, min_cos=0.05)
    vs = rng.normal(size=(20, 2))
    fv = path(qs[:, :2])
    gains = [0.05, 1.0, 1e-3]
    want = (
        ref.vc(qs, fv, gains, _p(ref)),
        ref.dvc(qs, vs, fv, gains, _p(ref)),
        ref.denominator(qs, fv),
    )
    for name in MODELS[1:]:
        mod = _mod(name)
        extra = len(mod.Q_NAMES) - 5
        q = np.hstack([qs, rng.uniform(-1, 1, (20, extra))])
        # bhq1's ψ̇ = φ̇ sin β is what no-spin would give; vc does not depend on it anyway.
        v = np.zeros((20, len(mod.V_NAMES)))
        v[:, list(mod.LAW_V)] = vs
        if len(mod.V_NAMES) > 2:
            v[:, 2] = vs[:, 1] * np.sin(qs[:, 2])
            v[:, 3:] = rng.normal(size=(20, len(mod.V_NAMES) - 3))
        got = (
            mod.vc(q, fv, gains, _p(mod)),
            mod.dvc(q, v, fv, gains, _p(mod)),
            mod.denominator(q, fv),
        )
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", MODELS)
def test_generated_law_is_deterministic_and_matches_the_committed_module(derivations, name):
    """``generated/laws.py`` is gone: each model module carries its own law, printed from the
    derivation's law on that model's S."""
    d = derivations[name]
    a = fn_args(d)
    fns = laws.law_functions(d.law, a["q"], a["v"], a["p"])
    texts = [emit.render_function(fn) for fn in fns]
    assert texts == [
        emit.render_function(fn) for fn in laws.law_functions(d.law, a["q"], a["v"], a["p"])
    ]
    committed = (ROOT / "generated" / f"{name}.py").read_text(encoding="utf-8")
    assert "import sympy" not in committed and "from sympy" not in committed
    for fn, text in zip(fns, texts, strict=True):
        assert text in committed, f"generated/{name}.py: {fn.name} is stale: regenerate"
    assert not (ROOT / "generated" / "laws.py").exists()
