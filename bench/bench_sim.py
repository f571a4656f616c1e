"""``make bench``: one run — the 60 s parabola PD integration (``bhq sim`` and ``bhq paper``
end to end against the import floor: bench_figures).

Rows, each beside its baseline measured in the same run:

* the integration of ``bhq sim --path parabola`` (model ball, PD, 60 s, rtol 1e-8, atol
  1e-10) by the engine (DOP853 on lists over the generated loop fused with the path, with
  its event checks and the checked dense output) against ``scipy.integrate.solve_ivp``
  (DOP853, same tolerances) over ``sympy.lambdify(..., modules="math", cse=True)`` of the
  same closed loop (target ≤ 30 ms);
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best, lambdify_loop, numba_available  # noqa: E402


def _integration_rows() -> list[tuple[str, float, str, str]]:
    from scipy.integrate import solve_ivp

    from bhq.engine import SimConfig
    from bhq.engine.integrate.adaptive import AdaptiveSettings, integrate_adaptive
    from bhq.engine.run.simulate import build

    cfg = SimConfig(path="parabola", controller="pd", model="ball")
    b = build(cfg)
    st = AdaptiveSettings.of(cfg, "DOP853")
    res = [None]

    def engine():
        res[0] = integrate_adaptive(b.loop, b.y0, st)

    t_eng = best(engine, 7)
    r = res[0]
    lam, _ = lambdify_loop("ball", "rhs_pd__parabola")
    lp = b.loop
    g, pc, pp, dP = list(lp.g), lp.pc.tolist(), lp.pp.tolist(), lp.dP.tolist()
    ny, d0 = lp.n_y, [0.0, 0.0]

    def fun(t, y):
        return lam(y.tolist(), d0, g, pc, pp, dP)[:ny]

    sol = [None]

    def baseline():
        sol[0] = solve_ivp(fun, (0.0, cfg.t_end), b.y0, method="DOP853", rtol=cfg.rtol,
                           atol=cfg.atol, t_eval=r.t)  # fmt: skip

    t_lam = best(baseline, 7)
    diff = float(np.max(np.abs(sol[0].y.T - r.Y)))
    rows = []
    if numba_available():
        from dataclasses import replace

        stn = replace(st, backend="numba")
        integrate_adaptive(b.loop, b.y0, stn)  # compile or load the cache
        t_nb = best(lambda: integrate_adaptive(b.loop, b.y0, stn), 7)
        rows.append(("60 s parabola PD: bhq engine integration, compiled (after the cache)",
                     1e3 * t_nb, "ms", f"{t_lam / t_nb:.2f}x the baseline (target ≤ 10 ms)"))  # fmt: skip
    return [
        ("60 s parabola PD: solve_ivp(DOP853) + lambdify(math, cse) [baseline]", 1e3 * t_lam,
         "ms", f"{sol[0].nfev} RHS evaluations, the same output grid"),
        ("60 s parabola PD: bhq engine integration", 1e3 * t_eng, "ms",
         f"{t_lam / t_eng:.2f}x the baseline; {r.nfev} RHS evaluations incl. the dense-output "
         f"check (target ≤ 30 ms)"),
        ("  max |y_engine - y_baseline| on the grid", diff, "", "same trajectory within rtol"),
    ] + rows  # fmt: skip


def bench_sim() -> list[tuple[str, float, str, str]]:
    return _integration_rows()


if __name__ == "__main__":
    for row in bench_sim():
        print(row)
