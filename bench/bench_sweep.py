"""Sweep throughput: robot-seconds simulated per wall second per core.

The NumPy batch (cli.batch, RK4 at the step the accuracy check chooses) for N = 1,000
and 10,000 robots in one process (one core), beside a loop of single `bhq sim`
solve_ivp runs (cli.sim.run_sim, DOP853) of the same case measured in the same run.
Case: circle, PD (Eqs. 27-29), paper model, m ~ N(2, 0.2), I ~ N(6.67e-4, 1e-4),
no disturbance (every robot stays in the batch for the whole run), t_end = 20 s.
"""

from __future__ import annotations

import time

__all__ = ["bench_sweep"]

T_END = 20.0


def bench_sweep() -> list[tuple[str, float, str]]:
    """Rows ``(name, value, unit)``; also printed."""
    import numpy as np

    from cli.batch import integrate
    from cli.config import SimConfig
    from cli.sim import run_sim
    from cli.sweep import _arrays, _system, build_specs, plan, sample

    rows: list[tuple[str, float, str]] = []
    spec = build_specs(
        path="circle", controllers=("pd",), model="paper", n=10_000,
        vary=("m=2:0.2", "I=6.67e-4:1e-4"), t_end=T_END, seed=1,
    )[0]  # fmt: skip
    t = time.perf_counter()
    spec = plan(spec)
    t_plan = time.perf_counter() - t
    rows.append(("sweep: step check (pilot batch, once per sweep)", t_plan, "s"))
    rows.append(("sweep: RK4 step chosen", spec.dt, "s"))
    sysm = _system(spec.batch)
    for n in (1_000, 10_000):
        pp, q0, v0, amp = _arrays(sample(spec, range(n)))
        t = time.perf_counter()
        res = integrate(sysm, pp, q0, v0, amp, T_END, spec.dt)
        w = time.perf_counter() - t
        assert np.all(res.status == 0)
        rows.append((f"sweep: NumPy batch N={n}, 1 core", n * T_END / w, "robot-s/s"))
    # Baseline: single solve_ivp runs, in a loop.
    s = sample(spec, range(5))
    t = time.perf_counter()
    for i in range(5):
        run_sim(
            SimConfig(path="circle", controller="pd", model="paper", t_end=T_END,
                      plant_m=float(s["m"][i]), plant_I=float(s["I"][i]),
                      method="DOP853", rtol=1e-8, atol=1e-10)
        )  # fmt: skip
    w = time.perf_counter() - t
    rows.append(
        ("sweep: loop of single solve_ivp runs (bhq sim), 1 core", 5 * T_END / w, "robot-s/s")
    )
    for r in rows:
        print(f"  {r[0]:<58s} {r[1]:>12.4g} {r[2]}")
    return rows


if __name__ == "__main__":
    bench_sweep()
