"""``make bench``: the sliding-mode controller's single runs.

Rows: the 30 s SMC run on the circle (model paper, τ_d = 5 sin t, plant m = 2.4 kg; the
paper's Fig. 9) with the exact sgn by the set-valued implicit Euler — ``bhq sim``'s
integration (recorded; under ``auto`` the drivers interpreted, backend python) and the same
scheme on a batch of one by the NumPy engine (baseline), interpreted and by the compiled
backend (after its cache) — and with the boundary layer sat(s/0.01) by Radau: ``bhq sim``'s
integration, and bhq's Radau against SciPy's class as solvers (both driven by the engine,
the dense-output check off: with it, SciPy's interpolant, which has no Jacobian, is
checked by the unfiltered estimate and integrated again far more often).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best, numba_available  # noqa: E402

SETTINGS = {"path": "circle", "controller": "smc", "model": "paper", "t_end": 30.0,
            "disturbance": "sin:5:1", "plant": {"m": 2.4}}  # fmt: skip


def bench_smc() -> list[tuple[str, float, str, str]]:
    import numpy as np

    from bhq.engine import SimConfig, run_sim
    from bhq.engine.config import merge
    from bhq.engine.integrate.robots import Bounds, Robots
    from bhq.engine.integrate.setvalued import integrate_smc
    from bhq.engine.run.simulate import build

    cfg = merge(SimConfig(), SETTINGS)
    res = run_sim(cfg)
    walls = [run_sim(cfg).wall_time for _ in range(3)]
    rows = [("SMC 30 s, exact sgn, bhq sim integration (set-valued, recorded)", min(walls), "s",
             f"status {res.status}, {res.n_steps} steps, backend {res.metrics['backend']}")]  # fmt: skip
    b = build(cfg)
    rob = Robots(b.pp[None, :], b.y0[None, :], np.zeros(1))
    bounds = Bounds(cfg.accel_max, cfg.v_max, cfg.tau_max)

    def run(backend):
        return integrate_smc(b.loop, rob, cfg.t_end, cfg.smc_h, cfg.smc_h_reach, bounds,
                             record=True, backend=backend)  # fmt: skip

    t_np = best(lambda: run("numpy"), 3)
    rows.append(("  the same scheme, batch of one, NumPy engine [baseline]", t_np, "s", ""))
    run("python")
    t_py = best(lambda: run("python"), 3)
    a, p = run("numpy"), run("python")
    same = bool(np.array_equal(a.record["Y"], p.record["Y"]))
    rows.append(("  the same scheme, batch of one, the drivers interpreted (python)", t_py, "s",
                 f"{t_np / t_py:.1f}x NumPy; the same record bit for bit: {same}"))  # fmt: skip
    if numba_available():
        run("numba")  # compile or load the cache
        t_nb = best(lambda: run("numba"), 5)
        a, c = run("numpy"), run("numba")
        same = float(np.max(np.abs(a.y - c.y) / np.maximum(np.abs(a.y), 1e-300)))
        rows.append(("  the same scheme, batch of one, compiled (numba, after the cache)", t_nb,
                     "s", f"{t_np / t_nb:.0f}x NumPy; max relative difference {same:.1g}"))  # fmt: skip
    cfg_sat = merge(cfg, {"boundary_layer": 0.01})
    walls = [run_sim(cfg_sat).wall_time for _ in range(3)]
    rows.append(("SMC 30 s, sat(s/0.01), bhq sim integration (Radau)", min(walls), "s", ""))
    rows += _radau_rows(cfg_sat)
    return rows


def _radau_rows(cfg) -> list[tuple[str, float, str, str]]:
    """bhq's Radau against SciPy's class, both driven by the engine's integrator (the same
    events, the dense-output check off) on the boundary-layer run."""
    import scipy.integrate as si

    from bhq.engine.integrate.adaptive import AdaptiveSettings, integrate_adaptive
    from bhq.engine.run.simulate import build

    b = build(cfg)

    def st(method):
        return AdaptiveSettings.of(cfg, method, dense_check=False)

    out = {}
    for name, method in (("bhq", "Radau"), ("scipy", si.Radau)):
        integrate_adaptive(b.loop, b.y0, st(method))
        out[name] = best(lambda m=method: integrate_adaptive(b.loop, b.y0, st(m)), 3)
    return [
        ("  solver only: scipy.integrate.Radau in the engine [baseline]", out["scipy"], "s",
         "the dense-output check off"),
        ("  solver only: bhq.engine.integrate.radau in the engine", out["bhq"], "s",
         f"{out['scipy'] / out['bhq']:.2f}x SciPy's; no import of scipy.integrate"),
    ]  # fmt: skip


if __name__ == "__main__":
    for row in bench_smc():
        print(row)
