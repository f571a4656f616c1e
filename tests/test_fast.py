"""Issue 12: the fused closed loops, the DOP853 on lists, the checked dense output, the
compiled backend (where numba is installed), the step check's distinct pilots and the
figure worker."""

from __future__ import annotations

import importlib
import importlib.util
import json
import pickle

import numpy as np
import pytest

from bhq.engine.config import SimConfig, merge
from bhq.engine.integrate.adaptive import AdaptiveSettings, integrate_adaptive
from bhq.engine.run.simulate import build, run_sim
from bhq.errors import BhqError

HAS_NUMBA = importlib.util.find_spec("numba") is not None
needs_numba = pytest.mark.skipif(not HAS_NUMBA, reason="numba not installed (bhq[fast])")

PATHS = ("circle", "line", "parabola")  # the fused ones (a path made of pieces is not)


def _cfg(**kw):
    return merge(SimConfig(), kw)


def _states(mod, loop: str, rng, n: int = 5):
    """Argument lists of the generated loop ``loop`` (without fv) at random states."""
    nq, nv = len(mod.Q_NAMES), len(mod.V_NAMES)
    ctrl = loop.split("_", 1)[1] if loop.startswith("rhs_") else "smc"
    nx = len(mod.STATES[ctrl])
    p = mod.parameters().tolist()
    pp = mod.parameters().tolist()
    pp[1] *= 1.2
    for _ in range(n):
        q = [rng.uniform(-4, 4), rng.uniform(-4, 4), *rng.uniform(-1.2, 1.2, nq - 2)]
        ctrl_nx = 0 if ctrl == "kinematic" else nv + (0 if loop == "plant" else nx)
        y = q + rng.uniform(-1, 1, ctrl_nx).tolist()
        g = rng.uniform(0.2, 2.0, len(mod.GAINS[ctrl])).tolist()
        d = rng.uniform(-1, 1, len(mod.INPUT_NAMES)).tolist()
        vals = {"y": y, "d": d, "g": g, "pc": p, "pp": pp, "dP": (mod.P(p) - mod.P(pp)).tolist(),
                "h": [0.01], "sz": rng.uniform(-1, 1, 4).tolist()}  # fmt: skip
        from bhq.generated import paths as gp

        vals["fv"] = list(gp.parabola_1(y[:2]))
        yield vals


def _loops(mod):
    import inspect

    return [
        n for n, f in vars(mod).items()
        if callable(f) and not n.endswith("_1") and "__" not in n and not n.startswith("_")
        and "fv" in getattr(inspect.signature(f), "parameters", {}) and hasattr(mod, f"{n}_1")
        and n not in ("vc", "dvc", "denominator")
    ]  # fmt: skip


@pytest.mark.parametrize("model", ["ball", "paper"])
def test_fused_loops_equal_the_generic_loop_with_the_path(model):
    """Every generated ``<loop>__<path>`` equals ``<loop>`` given the path's fv, at random
    states (1e-12 relative); a loop fused with another path differs (the comparison can
    fail)."""
    import inspect

    from bhq.generated import paths as gp

    mod = importlib.import_module(f"bhq.generated.{model}")
    rng = np.random.default_rng(3)
    loops = _loops(mod)
    assert {"rhs_kinematic", "rhs_pd", "rhs_smc", "smc_implicit", "smc_advance"} <= set(loops)
    for loop in loops:
        names = list(inspect.signature(getattr(mod, loop)).parameters)
        for vals in _states(mod, loop, rng, 3):
            for path in PATHS:
                fv = list(gp.SCALAR[path](vals["y"][:2]))
                ref = getattr(mod, f"{loop}_1")(*[fv if n == "fv" else vals[n] for n in names])
                fused = getattr(mod, f"{loop}__{path.replace('-', '_')}_1")
                got = fused(*[vals[n] for n in names if n != "fv"])
                np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
            other = mod.rhs_pd__circle_1 if loop == "rhs_pd" else None
            if other is not None:
                fv = list(gp.SCALAR["parabola"](vals["y"][:2]))
                ref = mod.rhs_pd_1(*[fv if n == "fv" else vals[n] for n in names])
                got = other(*[vals[n] for n in names if n != "fv"])
                assert not np.allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_formula_path_is_fused_at_run_time_and_equals_the_generic_loop():
    """A formula path's loops are fused by the emitter at run time (no call in between)
    and equal the generic loop with the path's fv."""
    b = build(_cfg(path="x**2/36 + y**2/16 - 1", controller="pd", model="paper"))
    lp = b.loop
    assert lp.fused.name == "rhs_pd__formula" and lp.fused.source is not None
    assert "fv" not in lp.fused.source.split("\n")[0]
    mod = lp.model.module
    y = b.y0.tolist()
    y[4] = 0.3
    ref = mod.rhs_pd_1(y, b.path.scalar(y[:2]), [0.1, -0.1], lp.g, lp.pc.tolist(),
                       lp.pp.tolist(), lp.dP.tolist())  # fmt: skip
    got = lp.fused.scalar(y, [0.1, -0.1], lp.g, lp.pc.tolist(), lp.pp.tolist(), lp.dP.tolist())
    np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-13)


def test_a_single_path_run_integrates_the_fused_loop(monkeypatch):
    """bhq sim on a built-in path evaluates ``<loop>__<path>`` and never the generic loop
    with the path apart (the task's input is the loop's own: ``scalar_input`` is None); a
    path made of pieces feeds the generic loop segment by segment."""
    from bhq.engine.integrate.adaptive import AdaptiveSettings, integrate_adaptive

    cfg = _cfg(path="parabola", controller="pd", model="ball", t_end=2.0)
    b = build(cfg)
    mod = b.loop.model.module
    calls = {"fused": 0, "generic": 0}
    for name, key in (("rhs_pd__parabola_1", "fused"), ("rhs_pd_1", "generic")):
        fn = getattr(mod, name)

        def counted(*a, _fn=fn, _k=key):
            calls[_k] += 1
            return _fn(*a)

        monkeypatch.setattr(mod, name, counted)
    from bhq.engine.model import fusion

    monkeypatch.setattr(fusion, "_CACHE", {})
    b = build(cfg)  # the loop binds the counted functions
    assert b.loop.task.start(0.0, b.y0[None, :]).scalar_input(0) is None
    run = integrate_adaptive(b.loop, b.y0, AdaptiveSettings.of(cfg, "DOP853"))
    assert calls["fused"] == run.nfev > 0 and calls["generic"] == 0
    seg = build(_cfg(path="circle-line", controller="pd", model="paper", t_end=1.0))
    assert callable(seg.loop.task.start(0.0, seg.y0[None, :]).scalar_input(0))


def test_formula_path_pickles_without_sympy_and_evaluates_the_same():
    from bhq.engine.tasks.paths import load_path

    p = load_path("x**2/25 + y**2/9 - 1")
    q = pickle.loads(pickle.dumps(p))
    xy = np.array([[1.0, 2.0], [0.5, -1.0]])
    np.testing.assert_array_equal(q(xy), p(xy))
    assert q.scalar([1.0, 2.0]) == p.scalar([1.0, 2.0])


# -- DOP853 on lists -----------------------------------------------------------------------
def test_dop853_tableau_is_scipys():
    from scipy.integrate._ivp import dop853_coefficients as c

    from bhq.engine.integrate import dop853 as d

    np.testing.assert_array_equal(np.array(d.C), c.C)
    np.testing.assert_array_equal(np.array(d.B), c.B)
    np.testing.assert_array_equal(np.array(d.E3), c.E3)
    np.testing.assert_array_equal(np.array(d.E5), c.E5)
    np.testing.assert_array_equal(np.array(d.D), c.D)
    for i, row in enumerate(d.A):
        np.testing.assert_array_equal(np.array(row), c.A[i, :i])
        assert not np.any(c.A[i, i:])


@pytest.mark.parametrize("rtol,atol,tol", [(1e-8, 1e-10, 1e-9), (1e-12, 1e-14, 1e-11)])
def test_dop853_on_lists_agrees_with_scipys(rtol, atol, tol):
    """The list solver against scipy.integrate.DOP853 on the 60 s parabola PD loop: as many
    steps (±1), final states within ``tol`` (they differ by the order of the sums only) and
    the two last steps' interpolants within 10 ``tol`` where both are defined.

    The step sequences themselves part where a step's error norm is round-off: at rtol 1e-12
    the first step's is 4.3e-8 (SciPy), its step factor 0.9 err^(-1/8) 7.50 against 8.57
    (an AVX2 machine), so the two runs take 771 steps each but end with the steps
    [59.938, 60] and [59.990, 60]; SciPy's whole last step would read the list solver's
    interpolant 52 ms outside its own step (9.2e-10 off).  Measured on the common part:
    1.2e-13 (rtol 1e-8; final states 2.7e-14) and 6.6e-14 (rtol 1e-12; final 6.6e-14)."""
    import scipy.integrate as si

    from bhq.engine.integrate.dop853 import DOP853

    b = build(_cfg(path="parabola", controller="pd", model="paper"))
    f, ny = b.loop.scalar(), b.loop.n_y
    a = si.DOP853(lambda t, y: f(t, y.tolist())[:ny], 0.0, b.y0, 60.0, rtol=rtol, atol=atol)
    c = DOP853(lambda t, y: f(t, y)[:ny], 0.0, b.y0, 60.0, rtol=rtol, atol=atol)
    na = nc = 0
    while a.status == "running":
        a.step()
        na += 1
    while c.status == "running":
        c.step()
        nc += 1
    assert abs(na - nc) <= 1 and c.status == a.status == "finished"
    np.testing.assert_allclose(c.y, a.y, rtol=0, atol=tol)
    sa, sc = a.dense_output(), c.dense_output()
    tt = np.linspace(max(a.t_old, c.t_old), 60.0, 5)  # within both last steps
    np.testing.assert_allclose(sc(tt), sa(tt), rtol=0, atol=10 * tol)


# -- Radau without SciPy ------------------------------------------------------------------
def test_radau_agrees_with_scipys_on_a_stiff_oscillator():
    """bhq.engine.integrate.radau against scipy.integrate.Radau (an independent engine) on the Van der
    Pol oscillator with mu = 1000 (stiff): the same solution within the tolerance over
    relaxation cycles, in a comparable number of steps."""
    from scipy.integrate import solve_ivp

    from bhq.engine.integrate.radau import Radau

    mu = 1000.0

    def f(t, y):
        return [y[1], mu * (1 - y[0] ** 2) * y[1] - y[0]]

    s = Radau(f, 0.0, [2.0, 0.0], 3000.0, rtol=1e-8, atol=1e-10)
    steps = 0
    while s.status == "running":
        s.step()
        steps += 1
    assert s.status == "finished"
    ref = solve_ivp(f, (0, 3000.0), [2.0, 0.0], method="Radau", rtol=1e-11, atol=1e-13)
    sci = solve_ivp(f, (0, 3000.0), [2.0, 0.0], method="Radau", rtol=1e-8, atol=1e-10)
    assert abs(s.y[0] - ref.y[0, -1]) < 1e-5  # x, of size 2 (the velocity jumps by ~1e3)
    assert 0.95 < steps / (sci.t.size - 1) < 1.05  # the same step control
    # the dense output is the collocation polynomial: it meets the step's ends
    sol = s.dense_output()
    np.testing.assert_allclose(sol(s.t), s.y, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sol(s.t_old), s.y_old, rtol=1e-12, atol=1e-12)


def test_radau_agrees_with_scipys_on_the_smc_boundary_layer():
    """The SMC with sat(s/0.01) (stiff: rates to ~1e6 1/s), 10 s: bhq's Radau and SciPy's,
    driven by the same integrator (events, dense-output check), give the same samples
    within the tolerance; without the check (whose estimate differs: bhq's interpolant
    carries the step's Jacobian) a comparable count of steps and evaluations."""
    import scipy.integrate as si

    cfg = _BOUNDARY_LAYER
    b = build(cfg)

    def run(method, chk):
        return integrate_adaptive(b.loop, b.y0, AdaptiveSettings.of(cfg, method, dense_check=chk))

    a, c = run("Radau", True), run(si.Radau, True)
    assert a.status == c.status == "ok" and a.t.shape == c.t.shape
    scale = cfg.atol + cfg.rtol * np.abs(c.Y)
    # measured 1.8 tolerance units (an AVX2 machine; 34 before bhq's check probed the
    # samples of its steps: bhq.engine.integrate.adaptive._estimate)
    assert np.max(np.abs(a.Y - c.Y) / scale) < 20
    a, c = run("Radau", False), run(si.Radau, False)
    assert 0.9 < a.nfev / c.nfev < 1.1 and abs(a.n_steps - c.n_steps) <= 0.05 * c.n_steps


def _fresh(code: str) -> list[str]:
    """The words ``code`` prints in a fresh interpreter (what it imports is its own)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_a_boundary_layer_run_does_not_import_scipy():
    code = (
        "import sys; from bhq.engine.run.simulate import run_sim; from bhq.engine.config import "
        "SimConfig, merge; r = run_sim(merge(SimConfig(), {'controller': 'smc', "
        "'boundary_layer': 0.01, 't_end': 1.0, 'plot': False}), progress=False); "
        "print(r.metrics['integrator_method'], 'scipy.integrate' in sys.modules)"
    )
    assert _fresh(code) == ["Radau", "False"]


_BOUNDARY_LAYER = _cfg(path="circle", controller="smc", model="paper", t_end=10.0,
                       disturbance="sin:5:1", boundary_layer=0.01, plant={"m": 2.4})  # fmt: skip


def _scaled_errors(dense_check: bool, cfg=None, method: str = "DOP853"):
    """(max error of the written samples, max error of the step ends), both against a
    tight-tolerance run (SciPy's solver of the same name), in the solver's units
    atol + rtol |y|; default the 60 s parabola PD run."""
    import scipy.integrate as si

    from bhq.engine.integrate.dop853 import DOP853
    from bhq.engine.integrate.radau import Radau

    cfg = cfg or _cfg(path="parabola", controller="pd", model="ball")
    b = build(cfg)
    f, ny = b.loop.scalar(), b.loop.n_y
    ref = si.solve_ivp(lambda t, y: f(t, y.tolist())[:ny], (0, cfg.t_end), b.y0, method=method,
                       rtol=1e-13 if method == "DOP853" else 1e-12,
                       atol=1e-15 if method == "DOP853" else 1e-14, dense_output=True)  # fmt: skip
    st = AdaptiveSettings.of(cfg, method, dense_check=dense_check)
    run = integrate_adaptive(b.loop, b.y0, st)
    yr = ref.sol(run.t).T
    grid = np.max(np.abs(run.Y - yr) / (cfg.atol + cfg.rtol * np.abs(yr)))
    cls = DOP853 if method == "DOP853" else Radau
    s = cls(lambda t, y: np.asarray(f(t, list(y))[:ny]), 0.0, b.y0, cfg.t_end, rtol=cfg.rtol,
            atol=cfg.atol)  # fmt: skip
    ends = 0.0
    while s.status == "running":
        s.step()
        ye = ref.sol(s.t)
        ends = max(ends, float(np.max(np.abs(s.y - ye) / (cfg.atol + cfg.rtol * np.abs(ye)))))
    return grid, ends


def test_written_samples_are_as_accurate_as_the_step_ends():
    """60 s parabola: every CSV sample is within 1.5x the step ends' own error (against
    rtol 1e-13); without the dense-output check the samples are far worse (> 5x), so the
    test can fail."""
    grid, ends = _scaled_errors(True)
    assert grid <= 1.5 * ends
    grid0, ends0 = _scaled_errors(False)
    assert grid0 > 5 * ends0


def test_radau_samples_are_as_accurate_as_its_step_ends_on_the_boundary_layer():
    """SMC with sat(s/0.01), 10 s, Radau: the estimate filtered by the step's Jacobian,
    (I − hJ)⁻¹ h δ, at the middle and at the samples, per component, and the finer runs
    checked in turn keep every sample within 3x the step ends' error.  Measured on an AVX2
    machine: 1.46 against 1.49 units (0.98x); with the middle alone 34 units, at t = 8.64 in
    dbeta, 1 ms before a kink of f (the SMC gain's velocity-error norm near zero, at 0.994
    of the step), whose middle it did not see.  Without the check 18-34 units (19x since the
    laws carry the speed-limit form of v_c, which moves the kinks a little; 23x before, 63x
    on another machine): an order of magnitude, so the test can fail."""
    grid, ends = _scaled_errors(True, _BOUNDARY_LAYER, "Radau")
    assert grid <= 3 * ends
    grid0, ends0 = _scaled_errors(False, _BOUNDARY_LAYER, "Radau")
    assert grid0 > 10 * ends0


def test_bhq_sim_with_dop853_does_not_import_scipy():
    code = (
        "import sys; from bhq.engine import SimConfig, run_sim; "
        "r = run_sim(SimConfig(path='parabola', t_end=5.0)); "
        "print(r.status, 'scipy.integrate' in sys.modules)"
    )
    assert _fresh(code) == ["ok", "False"]


# -- the compiled backend --------------------------------------------------------------------
def _sweep(controller: str, model: str, n: int, t_end: float, **kw):
    from bhq.engine.sweep.specs import build_specs, sample
    from bhq.engine.sweep.specs import loop_of as _loop
    from bhq.engine.sweep.specs import robots_of as _robots

    cfg = _cfg(path="circle", model=model, n=n, vary=("m=2:0.2", "I=6.67e-4:1e-4"),
               disturbance_amplitude="0:6", amplitude_levels=4, t_end=t_end, seed=2, **kw)  # fmt: skip
    spec = build_specs(cfg, (controller,))[0]
    return _loop(spec), _robots(spec, sample(spec))


def _same(a, c):
    assert np.array_equal(a.status, c.status) and np.array_equal(a.reason, c.reason)
    for k in ("t_stop", "y", "e_p0", "final_abs_e_p", "rms_e_p", "max_abs_tau"):
        x, y = np.asarray(getattr(a, k)), np.asarray(getattr(c, k))
        assert np.array_equal(np.isnan(x), np.isnan(y)), k
        m = ~np.isnan(x)
        np.testing.assert_allclose(y[m], x[m], rtol=1e-12, atol=1e-300, err_msg=k)


@needs_numba
@pytest.mark.parametrize(
    "controller,model", [("pd", "paper"), ("kinematic", "paper"), ("pd", "ball")]
)
def test_compiled_rk4_equals_the_numpy_engine(controller, model):
    """The compiled RK4 batch loop against the NumPy engine: statuses and reasons equal,
    every per-robot figure within 1e-12 relative (diverging and locking robots included)."""
    from bhq.engine.integrate.compiled import backend as compiled
    from bhq.engine.integrate.rk4 import integrate_rk4
    from bhq.engine.integrate.robots import Bounds

    lp, rob = _sweep(controller, model, 24, 8.0)
    a = integrate_rk4(lp, rob, 8.0, 0.025, Bounds(), backend="numpy")
    c = integrate_rk4(lp, rob, 8.0, 0.025, Bounds(), backend="numba")
    assert c.info.get("backend") == "numba" and "backend" not in a.info
    _same(a, c)
    assert compiled.supported(lp)


def _identical(a, c):
    assert np.array_equal(a.status, c.status) and np.array_equal(a.reason, c.reason)
    for k in ("t_stop", "y", "e_p0", "final_abs_e_p", "rms_e_p", "max_abs_tau"):
        assert np.array_equal(getattr(a, k), getattr(c, k), equal_nan=True), k
    assert a.n_rhs == c.n_rhs


@needs_numba
@pytest.mark.parametrize("controller", ["pd", "smc"])
def test_compiled_pilots_split_over_threads_give_the_same_runs(controller):
    """The step check's pilots run in threads (the drivers release the GIL): every robot's
    result, and the counts, are bit for bit those of one thread (each row on its own)."""
    from bhq.engine.integrate.rk4 import integrate_rk4
    from bhq.engine.integrate.robots import Bounds
    from bhq.engine.integrate.setvalued import integrate_smc

    lp, rob = _sweep(controller, "paper", 13, 4.0)
    if controller == "smc":
        one = integrate_smc(lp, rob, 4.0, 0.0125, 2e-4, Bounds(), backend="numba")
        par = integrate_smc(lp, rob, 4.0, 0.0125, 2e-4, Bounds(), backend="numba", threads=3)
        assert one.info["reaching_substeps"] == par.info["reaching_substeps"] > 0
    else:
        one = integrate_rk4(lp, rob, 4.0, 0.025, Bounds(), backend="numba")
        par = integrate_rk4(lp, rob, 4.0, 0.025, Bounds(), backend="numba", threads=3)
    _identical(one, par)


@needs_numba
@pytest.mark.parametrize("model,bl", [("paper", None), ("paper", 0.02), ("ball", None)])
def test_compiled_smc_equals_the_numpy_scheme(model, bl):
    """The compiled set-valued step (switch solve included) against the NumPy scheme."""
    from bhq.engine.integrate.robots import Bounds
    from bhq.engine.integrate.setvalued import integrate_smc

    lp, rob = _sweep("smc", model, 12, 4.0, boundary_layer=bl)
    a = integrate_smc(lp, rob, 4.0, 0.0125, 2e-4, Bounds(), backend="numpy")
    c = integrate_smc(lp, rob, 4.0, 0.0125, 2e-4, Bounds(), backend="numba")
    assert c.info["backend"] == "numba"
    _same(a, c)


@needs_numba
def test_compiled_bhq_sim_smc_records_what_the_numpy_scheme_records():
    base = {"path": "circle", "controller": "smc", "model": "paper", "t_end": 5.0,
            "disturbance": "sin:5:1", "plant": {"m": 2.4}}  # fmt: skip
    a = run_sim(_cfg(**base, backend="numpy"))
    c = run_sim(_cfg(**base, backend="numba"))
    assert a.metrics["backend"] == "numpy" and c.metrics["backend"] == "numba"
    assert a.t.shape == c.t.shape
    for k in ("q", "v", "xc", "tau", "e_p"):
        np.testing.assert_allclose(getattr(c, k), getattr(a, k), rtol=1e-12, atol=1e-14)


@needs_numba
@pytest.mark.parametrize("model,path", [("ball", "parabola"), ("paper", "circle")])
def test_compiled_dop853_equals_the_list_solver(model, path):
    """The compiled DOP853 steps (bhq sim with the numba backend) against the list solver:
    the same steps, evaluations and samples (1e-12; the arithmetic is the same)."""
    cfg = _cfg(path=path, controller="pd", model=model, t_end=20.0, disturbance="sin:0.02:1")
    b = build(cfg)

    def st(backend):
        return AdaptiveSettings.of(cfg, "DOP853", backend=backend)

    a = integrate_adaptive(b.loop, b.y0, st("numpy"))
    c = integrate_adaptive(b.loop, b.y0, st("numba"))
    assert (a.status, a.n_steps, a.nfev) == (c.status, c.n_steps, c.nfev)
    np.testing.assert_allclose(c.Y, a.Y, rtol=1e-12, atol=1e-14)
    res = run_sim(merge(cfg, {"backend": "numba"}))
    assert res.metrics["backend"] == "numba"


@needs_numba
@pytest.mark.parametrize("model", ["ball", "paper"])
def test_generated_scalar_forms_compile_in_nopython_mode(model):
    """Every flat generated function the compiled drivers use (math.*, arithmetic, _switch
    with min/max) compiles with numba.njit and gives the Python result."""
    import inspect

    import numba

    mod = importlib.import_module(f"bhq.generated.{model}")
    rng = np.random.default_rng(5)
    jit_switch = numba.njit(mod._switch)
    # What the compiled drivers compile: the loops fused with a path, the generic SMC
    # (_switch), the plant and the singular margin.
    names = [n for n in vars(mod) if n.endswith("__parabola_1")]
    names += ["rhs_smc_1", "plant_1", "singular_margin_1"]
    assert len(names) == 8
    for name in names:
        fn = getattr(mod, name)
        g = dict(fn.__globals__, _switch=jit_switch)
        import types

        jf = numba.njit(types.FunctionType(fn.__code__, g, name))
        params = list(inspect.signature(fn).parameters)
        base = name[:-2].split("__")[0]
        vals = next(_states(mod, base, rng, 1))
        vals["tau"] = [0.1, -0.1]
        vals["q"] = vals["y"][: len(mod.Q_NAMES)]
        args = [vals[p] for p in params]
        got = jf(*[np.array(a, dtype=float) for a in args])
        np.testing.assert_allclose(got, fn(*args), rtol=1e-12, atol=1e-12, err_msg=name)


@needs_numba
def test_compiled_sweep_writes_the_same_runs_csv(tmp_path):
    """`bhq sweep` with --backend numba and numpy: byte-identical runs.csv, the backend named
    in summary.json and on stdout."""
    from tests.conftest import run_bhq

    args = ["sweep", "--path", "circle", "--model", "paper", "--controller", "pd", "--n",
            "8", "--vary", "m=2:0.2", "--disturbance-amplitude", "0:4", "--t-end", "1",
            "--no-plot", "--workers", "2"]  # fmt: skip
    outs = {}
    for be in ("numpy", "numba"):
        r = run_bhq(*args, "--backend", be, "--out", str(tmp_path / be), cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert f"backend {be}" in r.stdout
        summ = json.loads((tmp_path / be / "summary.json").read_text())
        assert {c["backend"] for c in summ["controllers"].values()} == {be}
        outs[be] = (tmp_path / be / "runs.csv").read_bytes()
    assert outs["numpy"] == outs["numba"]


def test_backend_numba_without_numba_is_a_one_line_error(monkeypatch):
    from bhq.engine.integrate.compiled import backend as compiled

    monkeypatch.setattr(compiled, "_AVAILABLE", False)
    with pytest.raises(BhqError, match="numba is not installed"):
        compiled.resolve("numba", batch=True)
    assert compiled.resolve("auto", batch=True) == "numpy"
    with pytest.raises(BhqError, match="backend"):
        compiled.resolve("fortran", batch=True)


def test_choose_backend_decides_once_from_the_job(monkeypatch):
    """The one choice of backend: a sweep is numba where resolve says so and the kernels
    take the loop; a single run compiles the set-valued scheme and DOP853 only, for auto
    when long (short set-valued: the kernels interpreted); progress shown per step, or an
    RK4 record, keep NumPy; numba asked for without numba is the one-line error."""
    from types import SimpleNamespace

    from bhq.engine.integrate.compiled import backend

    def loop(fused=True, kind="none"):
        return SimpleNamespace(controller="pd", fused=object() if fused else None,
                               disturbance=SimpleNamespace(kind=kind))  # fmt: skip

    def choose(lp, setting, **kw):
        job = {"sweep": False, "method": "DOP853", "t_end": 10.0, "min_t": 600.0,
               "progress": False, "record": True, **kw}  # fmt: skip
        return backend.choose_backend(lp, setting, **job)

    monkeypatch.setattr(backend, "_AVAILABLE", True)
    assert choose(loop(), "auto", sweep=True, method="RK4", record=False) == "numba"
    assert choose(loop(), "auto", sweep=True, method="RK4", progress=True) == "numpy"
    assert choose(loop(fused=False), "numba", sweep=True, method="set-valued") == "numpy"
    assert choose(loop(kind="formula"), "auto", sweep=True, method="RK4") == "numpy"
    assert choose(loop(), "auto", method="set-valued") == "python"
    assert choose(loop(), "auto", method="set-valued", progress=True) == "numpy"
    assert choose(loop(), "auto") == "numpy"
    assert choose(loop(), "auto", t_end=600.0) == "numba"
    assert choose(loop(), "numba") == "numba"
    assert choose(loop(), "numba", method="Radau") == "numpy"
    assert choose(loop(), "numpy", method="set-valued") == "numpy"
    monkeypatch.setattr(backend, "_AVAILABLE", False)
    assert choose(loop(), "auto", t_end=600.0) == "numpy"
    assert choose(loop(), "auto", sweep=True, method="RK4") == "numpy"
    with pytest.raises(BhqError, match="numba is not installed"):
        choose(loop(), "numba", method="Radau")


def test_auto_backend_of_a_short_sim_does_not_load_numba():
    """A short `bhq sim` never loads numba under auto (its import would cost more than the
    run): the set-valued SMC runs the drivers interpreted, DOP853 on lists."""
    code = (
        "import sys; from bhq.engine.run.simulate import run_sim; from bhq.engine.config import "
        "SimConfig, merge; r = [run_sim(merge(SimConfig(), {'path': 'circle', 'controller': c, "
        "'model': 'paper', 't_end': 2.0, 'plot': False})) for c in ('smc', 'pd')]; "
        "print(*[x.metrics['backend'] for x in r], 'numba' in sys.modules)"
    )
    assert _fresh(code) == ["python", "numpy", "False"]


_FIG9 = {"path": "circle", "controller": "smc", "t_end": 5.0, "disturbance": "sin:5:1",
         "plant": {"m": 2.4}}  # fmt: skip


@pytest.mark.parametrize("model", ["paper", "ball"])
def test_interpreted_smc_driver_records_what_the_numpy_scheme_records(model):
    """The compiled drivers' text run by CPython (backend python, a batch of one) against
    the NumPy scheme: the same status, stop time and record bit for bit (ball: the run
    ends in the gimbal lock)."""
    a = run_sim(_cfg(**_FIG9, model=model, backend="numpy"))
    c = run_sim(_cfg(**_FIG9, model=model))
    assert a.metrics["backend"] == "numpy" and c.metrics["backend"] == "python"
    assert (a.status, a.t_stop, a.nfev) == (c.status, c.t_stop, c.nfev)
    assert a.t.shape == c.t.shape
    for k in ("q", "v", "xc", "tau", "e_p"):
        np.testing.assert_array_equal(getattr(c, k), getattr(a, k))


def test_interpreted_driver_falls_back_to_numpy_where_cpython_raises(monkeypatch):
    """CPython raises where NumPy's rules give inf/nan: the run is the NumPy scheme's."""
    from bhq.engine.integrate.compiled import drivers as compiled

    def boom(*args, **kw):
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(compiled, "integrate_smc", boom)
    one = {**_FIG9, "model": "paper", "t_end": 1.0}
    a = run_sim(_cfg(**one, backend="numpy"))
    c = run_sim(_cfg(**one))
    assert c.metrics["backend"] == "numpy"
    np.testing.assert_array_equal(c.q, a.q)


def test_interpreted_driver_takes_only_runs_that_end_well_within_the_deadline():
    from bhq.engine.integrate.compiled import backend as setvalued

    assert setvalued.interpreted_fits(None, 1e4)
    assert not setvalued.interpreted_fits(None, 2 * setvalued.INTERPRETED_MAX_STEPS)
    import time

    assert not setvalued.interpreted_fits(time.monotonic() + 1.0, 1e3)
    assert setvalued.interpreted_fits(time.monotonic() + 600.0, 1e3)


def test_a_run_too_long_for_the_interpreted_driver_is_the_numpy_schemes(monkeypatch):
    """bhq sim decides before the run (so that the NumPy scheme shows its progress)."""
    from bhq.engine.integrate.compiled import backend as setvalued

    monkeypatch.setattr(setvalued, "INTERPRETED_MAX_STEPS", 10)
    res = run_sim(_cfg(**{**_FIG9, "model": "paper", "t_end": 1.0}))
    assert res.metrics["backend"] == "numpy" and res.t_stop == 1.0


# -- the step check ----------------------------------------------------------------------------
def test_step_check_runs_identical_pilots_once():
    """Robots with equal sampled values are one pilot; varied robots stay distinct."""
    from bhq.engine.sweep.specs import build_specs
    from bhq.engine.sweep.step import distinct_pilots, pilot_indices, plan

    same = build_specs(_cfg(path="circle", model="paper", n=50, t_end=2.0), ("pd",))[0]
    assert len(pilot_indices(same)) == 8
    assert distinct_pilots(same, pilot_indices(same)) == [0]
    assert plan(same).dt_info["pilots"] == [0]
    varied = build_specs(_cfg(path="circle", model="paper", n=50, t_end=2.0,
                              vary=("m=2:0.2",)), ("pd",))[0]  # fmt: skip
    idx = pilot_indices(varied)
    assert distinct_pilots(varied, idx) == idx


# -- figures -------------------------------------------------------------------------------------
def test_figures_from_the_worker_are_the_inline_figures():
    """The figure drawers (bhq.engine.figures.worker) give the same PNG bytes as drawing here."""
    from bhq.engine.figures.data import figure_data, figure_names
    from bhq.engine.figures.run import render_run
    from bhq.engine.figures.worker import FigureWorker, usable

    res = run_sim(_cfg(path="x**2/25 + y**2/9 - 1", controller="pd", model="paper", t_end=4.0))
    data = figure_data(res)
    names = figure_names(data)
    with FigureWorker() as w:
        assert (w.pid is not None) == usable()
        for n in names:
            w.submit(n, "run", (data, [n]))
        got = {k: v for n in names for k, v in w.result(n).items()}
    ref = render_run(data)
    assert set(got) == set(ref) and all(got[k] == ref[k] for k in ref)
