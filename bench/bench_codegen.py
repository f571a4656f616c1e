"""``make bench``: the generated code against ``sympy.lambdify(..., cse=True)``, per closed loop
and per function, and the compiled backend.

Baseline (measured in the same run): ``sympy.lambdify(args, outputs, modules="math",
cse=True)`` of the same closed loop — plant + law + path, from the bhq.codegen objects of
the same derivation (bench/_timing.py ``lambdify_loop``) — the strongest plain alternative a
user would write.  Rows:

* per closed loop (model ``paper``; PD on the parabola, SMC on the circle): lambdify;
  the generated loop fused with the path (target: ≤ lambdify); the generic loop with the
  path as a separate call; numba's compilation of the fused scalar form called from
  Python, and inside a compiled loop (target: ≥ 10× faster than lambdify);
* per function at one state (generated public function, NumPy array out, against
  lambdify wrapped in ``numpy.array``) and on a batch of 10,000 states (against
  lambdify with ``modules="numpy"``).
"""

from __future__ import annotations

import importlib.util
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import lambdify_loop, numba_available, per_call  # noqa: E402

MODEL = "paper"


def _args(mod, loop: str):
    """A state and arguments of the closed loop ``loop`` (lists), off the path."""
    from bhq.engine.config import SimConfig, gain_vector

    y = [3.2, 2.9, 0.3, 0.7, 0.4, 0.2, 0.06]
    g = gain_vector(SimConfig(), mod.GAINS[loop])  # the run's defaults, in the loop's order
    p = mod.parameters().tolist()
    pp = mod.parameters(m=2.4).tolist()
    d = [0.3, -0.2]
    if loop == "pd":
        y = y + [0.01, -0.02]
        dP = (mod.P(p) - mod.P(pp)).tolist()
        return (y, d, g, p, pp, dP)
    y = y + [0.3, 0.69, 0.01, 0.0002]
    return (y, d, g, p, pp)


def _compiled(mod, fname: str, args):
    """(from Python, inside a compiled loop) seconds per call of numba's compilation of the
    generated scalar form ``fname`` (cut from the module's text, nothing changed)."""
    from bhq.engine.integrate.compiled.source import cut_functions as _functions
    from bhq.engine.model.fusion import module_source

    text = module_source(mod)
    need = {fname} | ({"_switch"} if "_switch(" in text else set())
    src = _functions(text, need)
    n_in = len(args)
    call = f"{fname}({', '.join(f'a{i}' for i in range(n_in))})"
    parts = ["import math", "import numba", ""]
    parts += [f"@numba.njit(cache=True)\n{s}\n" for s in src.values()]
    parts.append(f"""
@numba.njit(cache=True)
def _loop(n, {", ".join(f"a{i}" for i in range(n_in))}):
    acc = 0.0
    for _ in range(n):
        a0[0] += 1e-12
        o = {call}
        for v in o:
            acc += v
    return acc
""")
    folder = Path(tempfile.gettempdir()) / "bhq-bench-numba"
    folder.mkdir(exist_ok=True)
    path = folder / f"bench_{fname}.py"
    text_out = "\n".join(parts)
    if not path.exists() or path.read_text() != text_out:
        path.write_text(text_out)
    spec = importlib.util.spec_from_file_location(f"_bench_{fname}", path)
    m = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = m
    spec.loader.exec_module(m)
    arr = [np.array(a, dtype=float) for a in args]
    fn = getattr(m, fname)
    t_py = per_call(lambda: fn(*arr), 20000)
    m._loop(10, *arr)
    n = 1_000_000
    t_in = per_call(lambda: m._loop(n, *arr), 1, repeat=3) / n
    return t_py, t_in


def _loop_rows(loop: str, path: str) -> list[tuple[str, float, str, str]]:
    import importlib

    mod = importlib.import_module(f"bhq.generated.{MODEL}")
    from bhq.generated import paths as gp

    name = f"rhs_{loop}"
    fused = f"{name}__{path.replace('-', '_')}"
    lam, ops = lambdify_loop(MODEL, fused)
    args = _args(mod, loop)
    f1 = getattr(mod, f"{fused}_1")
    g1 = getattr(mod, f"{name}_1")
    p1 = gp.SCALAR[path]
    assert np.allclose(lam(*args), f1(*args), rtol=1e-12, atol=1e-12), "baseline differs"
    t_lam = per_call(lambda: lam(*args), 20000)
    t_fused = per_call(lambda: f1(*args), 20000)
    y = args[0]
    rest = args[1:]
    t_generic = per_call(lambda: g1(y, p1(y[:2]), *rest), 20000)
    what = f"{name} on {path} ({MODEL})"
    rows = [
        (f"{what}: lambdify(math, cse=True) [baseline]", 1e6 * t_lam, "µs",
         f"{ops} operations raw"),
        (f"{what}: generated, fused with the path", 1e6 * t_fused, "µs",
         f"{t_lam / t_fused:.2f}x lambdify (target ≥ 1x)"),
        (f"{what}: generated, path as a separate call", 1e6 * t_generic, "µs",
         f"{t_lam / t_generic:.2f}x lambdify"),
    ]  # fmt: skip
    if numba_available():
        t_py, t_in = _compiled(mod, f"{fused}_1", args)
        rows += [
            (f"{what}: numba, called from Python", 1e6 * t_py, "µs",
             f"{t_lam / t_py:.1f}x lambdify"),
            (f"{what}: numba, inside a compiled loop", 1e6 * t_in, "µs",
             f"{t_lam / t_in:.1f}x lambdify (target ≥ 10x)"),
        ]  # fmt: skip
    else:
        rows.append((f"{what}: numba", float("nan"), "", "not installed (pip install 'bhq[fast]')"))
    return rows


def _function_rows() -> list[tuple[str, float, str, str]]:
    import importlib

    import sympy as sp

    from bhq.codegen import pipeline

    mod = importlib.import_module(f"bhq.generated.{MODEL}")
    d = pipeline.derive(MODEL)
    fns = {f.name: f for f in pipeline.functions(d)}
    rng = np.random.default_rng(0)
    rows = []
    for name in ("Mbar", "Vbar", "regressor", "dvc"):
        fn = fns[name]
        args = [list(a.symbols) for a in fn.args]
        exprs = list(fn.expr) if hasattr(fn.expr, "shape") else [fn.expr]
        lam = sp.lambdify(args, exprs, modules="math", cse=True)
        lam_np = sp.lambdify(args, exprs, modules="numpy", cse=True)
        vals = [rng.uniform(0.1, 1.0, len(a.symbols)) for a in fn.args]
        gen = getattr(mod, name)
        one = [v.tolist() for v in vals]
        t_lam = per_call(lambda: np.array(lam(*one)), 20000)
        t_gen = per_call(lambda: gen(*vals), 20000)
        rows.append((f"{name}, one state: generated (array out)", 1e6 * t_gen, "µs",
                     f"{t_lam / t_gen:.2f}x lambdify(math, cse) + numpy.array "
                     f"({1e6 * t_lam:.2g} µs)"))  # fmt: skip
        N = 10_000
        bat = [rng.uniform(0.1, 1.0, (N, len(a.symbols))) for a in fn.args]
        cols = [[b[:, i] for i in range(b.shape[1])] for b in bat]
        t_lb = per_call(lambda: lam_np(*cols), 20, repeat=3)
        t_gb = per_call(lambda: gen(*bat), 20, repeat=3)
        rows.append((f"{name}, batch of 10,000: generated", 1e3 * t_gb, "ms",
                     f"{t_lb / t_gb:.2f}x lambdify(numpy, cse) ({1e3 * t_lb:.2g} ms)"))  # fmt: skip
    return rows


def bench_codegen() -> list[tuple[str, float, str, str]]:
    rows = _loop_rows("pd", "parabola") + _loop_rows("smc", "circle")
    return rows + _function_rows()


if __name__ == "__main__":
    for row in bench_codegen():
        print(row)
