"""Speed figures of the physical model ``bhq1``, each beside its target or its baseline.

Rows (name, value, unit, note) of :func:`bench_bhq1`:

1. ``bhq generate --model bhq1 --out TMP``: wall time of a fresh process (target ≤ 30 s);
2. ``bhq check --model bhq1``: wall time of a fresh process (regenerate in memory, diff,
   every proof);
3. a 10 s open loop (``--inputs "0.05, 0.02*sin(t)"`` from the default start) integrated by
   the engine, i.e. the generated ``plant_1`` under SciPy's DOP853 at the engine's default
   tolerances (rtol 1e-8, atol 1e-10): integration time and RHS evaluations;
4. the baseline, measured in the same run: the same open loop, q̇ = S v,
   v̇ = M̄⁻¹(B̄τ − V̄v − Ḡ), with every matrix from ``bhq.codegen.pipeline.derive("bhq1")``
   through one plain ``sympy.lambdify(..., modules="math", cse=True)``, the solve done by
   ``numpy.linalg.solve``, integrated by ``scipy.integrate.solve_ivp`` (DOP853) at the same
   tolerances; and the ratio of the two integration times.

Run alone: ``python bench/bench_bhq1.py`` prints the rows.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

#: The open loop timed in rows 3-4: forward drive with a slow steering torque (N·m).
INPUTS = "0.05, 0.02*sin(t)"
T_END = 10.0
RTOL, ATOL = 1e-8, 1e-10


def _torque(t: float) -> tuple[float, float]:
    """:data:`INPUTS` as a plain function (the baseline's inputs)."""
    return 0.05, 0.02 * math.sin(t)


def _bhq_wall(*args: str) -> float:
    """Wall time (s) of ``bhq ARGS`` in a fresh process; raises if it fails."""
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-m", "bhq.cli.app", *args],
            cwd=d,
            capture_output=True,
            text=True,
            env={**os.environ, "MPLBACKEND": "Agg"},
        )
        wall = time.perf_counter() - t0
    if r.returncode != 0:
        tail = (r.stderr or r.stdout).strip().splitlines()
        raise RuntimeError(f"bhq {' '.join(args)}: {tail[-1] if tail else r.returncode}")
    return wall


def _engine_run(repeat: int = 3):
    """The engine's open loop, best of ``repeat``: (integration time, result)."""
    from bhq.engine import SimConfig, run_sim

    cfg = SimConfig(
        model="bhq1", controller="open-loop", inputs=INPUTS, t_end=T_END, method="DOP853",
        rtol=RTOL, atol=ATOL,
    )  # fmt: skip
    best, res = math.inf, None
    for _ in range(repeat):
        r = run_sim(cfg)
        if r.status != "ok":
            raise RuntimeError(f"engine run: {r.message}")
        if r.wall_time < best:
            best, res = r.wall_time, r
    return best, res


def _lambdified_rhs():
    """The baseline's right-hand side and the time it took to derive and lambdify it."""
    import sympy as sp

    from bhq.codegen.pipeline import derive

    t0 = time.perf_counter()
    d = derive("bhq1")
    t_derive = time.perf_counter() - t0
    q, v, p = list(d.coordinates), list(d.v), list(d.model.symbols)
    n_u = d.Bbar.cols
    tau = list(sp.symbols(f"_tau0:{n_u}", real=True))
    qdot = d.S * sp.Matrix(v)
    r = d.Bbar * sp.Matrix(tau) - d.Vbar * sp.Matrix(v) - sp.Matrix(d.Gbar)
    t0 = time.perf_counter()
    f = sp.lambdify(
        [q, v, tau, p], [list(qdot), d.Mbar.tolist(), list(r)], modules="math", cse=True
    )
    t_lambdify = time.perf_counter() - t0
    nq = len(q)

    def rhs(t, y, pv):
        qd, M, rr = f(y[:nq], y[nq:], _torque(t), pv)
        return np.concatenate([qd, np.linalg.solve(np.array(M), np.array(rr))])

    return rhs, [str(s) for s in p], t_derive, t_lambdify


def _baseline_run(rhs, y0, pv, repeat: int = 3):
    """The lambdified open loop under solve_ivp, best of ``repeat``: (time, nfev, y(T))."""
    from scipy.integrate import solve_ivp

    best, out = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        sol = solve_ivp(rhs, (0.0, T_END), y0, method="DOP853", rtol=RTOL, atol=ATOL, args=(pv,))
        wall = time.perf_counter() - t0
        if not sol.success:
            raise RuntimeError(f"baseline run: {sol.message}")
        if wall < best:
            best, out = wall, (sol.nfev, sol.y[:, -1])
    return best, out[0], out[1]


def bench_bhq1() -> list[tuple[str, float, str, str]]:
    """The rows of this benchmark: (name, value, unit, note)."""
    rows: list[tuple[str, float, str, str]] = []
    with tempfile.TemporaryDirectory() as out:
        wall = _bhq_wall("generate", "--model", "bhq1", "--out", out)
    rows.append(("bhq generate --model bhq1 --out TMP (fresh process)", wall, "s", "target ≤ 30 s"))
    wall = _bhq_wall("check", "--model", "bhq1")
    rows.append(("bhq check --model bhq1 (fresh process)", wall, "s", "regenerate, diff, proofs"))

    t_eng, res = _engine_run()
    n_eng = res.nfev
    rows.append((f"open loop {T_END:g} s, engine (generated plant_1, DOP853)", t_eng, "s",
                 f"--inputs '{INPUTS}', rtol {RTOL:g}, atol {ATOL:g}, best of 3"))  # fmt: skip
    rows.append(("  RHS evaluations", float(n_eng), "", ""))
    rows.append(("  per RHS evaluation", 1e6 * t_eng / n_eng, "µs", "includes the engine's checks"))

    rhs, names, t_derive, t_lambdify = _lambdified_rhs()
    plant = res.metrics["plant_parameters"]  # the run's parameters, by name
    pv = [float(plant[name]) for name in names]
    y0 = np.concatenate([res.q[0], res.v[0]])
    t_lam, n_lam, y_end = _baseline_run(rhs, y0, pv)
    rows.append((f"open loop {T_END:g} s, plain lambdify(math, cse) + numpy.linalg.solve", t_lam,
                 "s", "solve_ivp DOP853, same tolerances, best of 3"))  # fmt: skip
    rows.append(("  RHS evaluations", float(n_lam), "", ""))
    rows.append(("  per RHS evaluation", 1e6 * t_lam / n_lam, "µs", ""))
    rows.append(("  derive('bhq1') + lambdify (not in the run time)", t_derive + t_lambdify, "s",
                 f"derive {t_derive:.1f} s, lambdify {t_lambdify:.1f} s"))  # fmt: skip
    y_eng = np.concatenate([res.q[-1], res.v[-1]])
    rows.append(("  max |y_engine − y_lambdify| at t_end", float(np.abs(y_eng - y_end).max()),
                 "", "the same trajectory"))  # fmt: skip
    rows.append(("engine speed-up over plain lambdify", t_lam / t_eng, "x", "integration time"))
    return rows


def main() -> int:
    sys.path.insert(0, str(ROOT))
    print(f"bhq1 benchmark ({ROOT})")
    for name, value, unit, note in bench_bhq1():
        print(f"  {name:<62s} {value:>12.4g} {unit:<4s} {note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
