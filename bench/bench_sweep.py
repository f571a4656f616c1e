"""``make bench``: the Monte-Carlo sweep — robot-seconds per second per core and the share of
the step check, for the NumPy engine and the compiled backend (same run).

The README's sweep: model paper on the circle, N = 1000 robots per controller, m ~ N(2,
0.2²), I ~ N(6.67e-4, 1e-4²), disturbance amplitude 0..10 N m on 11 levels, t_end 60 s,
seed 1.  Per controller (PD: RK4; SMC: the set-valued implicit Euler) and backend:

* the step check (``plan``: step doubling on the distinct pilot robots) — wall time;
* the sweep's chunks on one worker (integration per core: robot-s per s per core;
  target ≥ 30,000 with the compiled backend, the NumPy engine not slower than before);
* the share of the step check in the sweep on this machine's cores (target ≤ 10 %).

The compiled backend is timed after its cache (a first run compiles: its time is shown).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import numba_available  # noqa: E402

N, T_END = 1000, 60.0


def _cfg(backend: str):
    from bhq.engine.config import SimConfig, merge

    return merge(SimConfig(), {
        "path": "circle", "model": "paper", "n": N, "vary": ("m=2:0.2", "I=6.67e-4:1e-4"),
        "disturbance_amplitude": "0:10", "t_end": T_END, "seed": 1, "backend": backend,
    })  # fmt: skip


def _one(ctrl: str, backend: str) -> list[tuple[str, float, str, str]]:
    from bhq.engine.sweep.memory import run_sweep
    from bhq.engine.sweep.specs import build_specs
    from bhq.engine.sweep.step import plan

    spec = build_specs(_cfg(backend), (ctrl,))[0]
    rows = []
    if backend == "numba":
        t0 = time.perf_counter()
        plan(spec)  # loads numba and compiles (or loads the cache)
        rows.append((f"{ctrl}, numba: first step check in a process (numba load/compile)",
                     time.perf_counter() - t0, "s", "once per process"))  # fmt: skip
    t0 = time.perf_counter()
    planned = plan(spec)
    t_plan = time.perf_counter() - t0
    t0 = time.perf_counter()
    recs = run_sweep([planned], workers=1)
    t_one = time.perf_counter() - t0
    cores = os.cpu_count() or 1
    t0 = time.perf_counter()
    run_sweep([planned], workers=cores)
    t_all = time.perf_counter() - t0
    rate = N * T_END / t_one
    ok = sum(r["success"] for r in recs)
    share = 100 * t_plan / (t_plan + t_all)
    target = " (target ≥ 30,000)" if backend == "numba" else ""
    rows += [
        (f"{ctrl}, {backend}: integration per core", rate, "robot-s/s",
         f"{t_one:.2f} s on 1 worker for {N} x {T_END:g} s; {ok}/{N} succeed{target}"),
        (f"{ctrl}, {backend}: step check", t_plan, "s",
         f"dt = {planned.dt:g} s, {len(planned.dt_info['pilots'])} distinct pilots"),
        (f"{ctrl}, {backend}: sweep on {cores} workers", t_all, "s",
         f"step check {share:.1f} % of step check + sweep (target ≤ 10 %)"),
    ]  # fmt: skip
    return rows


def bench_sweep() -> list[tuple[str, float, str, str]]:
    rows = []
    backends = ["numpy"] + (["numba"] if numba_available() else [])
    for ctrl in ("pd", "smc"):
        for backend in backends:
            rows += _one(ctrl, backend)
    if not numba_available():
        rows.append(("numba backend", float("nan"), "", "not installed (pip install 'bhq[fast]')"))
    return rows


if __name__ == "__main__":
    for row in bench_sweep():
        print(row)
