"""The step of a sweep, chosen once before the chunks: step doubling on a few pilot robots.

The pilots are the first robots and the extremes of every sampled quantity
(:func:`pilot_indices`), of which only those that differ run (:func:`distinct_pilots`);
the scheme's own check (:func:`bhq.engine.integrate.batch.choose_dt`) halves the step
until the runs at dt and dt/2 agree, on the backend the chunks will use.  A friction
sweep's robots run on ``bhq sim``'s adaptive integrator (:mod:`bhq.engine.sweep.friction`):
no step to check.
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np

from bhq.engine.sweep.specs import (
    SweepSpec,
    backend_of,
    bounds_of,
    friction_sweep,
    loop_of,
    robots_of,
    sample,
)

__all__ = ["pilot_indices", "distinct_pilots", "plan"]


def pilot_indices(spec: SweepSpec, size: int = 8) -> list[int]:
    """Robots of the accuracy check: the first ``size`` and the extremes of every sampled
    quantity (largest amplitude, smallest and largest of every varied value).

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller.
    size : int
        How many of the first robots.

    Returns
    -------
    list of int
        Robot numbers, sorted.
    """
    s = sample(spec)
    idx = set(range(min(size, spec.n)))
    for name, col in s.items():
        if name != "index" and col.size and np.ptp(col) > 0:
            idx.add(int(np.argmin(col)))
            idx.add(int(np.argmax(col)))
    return sorted(idx)


def distinct_pilots(spec: SweepSpec, indices: list[int]) -> list[int]:
    """The pilot robots that differ: of robots with equal sampled values (plant, start,
    amplitude) the first only — identical robots have identical runs (the arithmetic is
    row-wise), so checking the step on one of them checks it on all.

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller.
    indices : list of int
        Candidate robots (:func:`pilot_indices`).

    Returns
    -------
    list of int
        The first robot of each distinct sample, in the order of ``indices``.
    """
    s = sample(spec, indices)
    cols = [np.asarray(v, dtype=float) for k, v in s.items() if k != "index"]
    table = np.stack(cols, axis=-1) if cols else np.zeros((len(indices), 0))
    _, first = np.unique(table, axis=0, return_index=True)
    return [indices[i] for i in sorted(first)]


def plan(spec: SweepSpec) -> SweepSpec:
    """Choose the spec's step by step doubling on its distinct pilot robots.

    Parameters
    ----------
    spec : SweepSpec
        An unplanned spec (:func:`bhq.engine.sweep.specs.build_specs`).

    Returns
    -------
    SweepSpec
        ``spec`` with ``dt`` (and for the set-valued scheme ``dt_reach``) from
        :func:`bhq.engine.integrate.batch.choose_dt`, and ``dt_info``: the check's record,
        the ``backend`` it ran on and the ``pilots``.  A friction sweep: ``dt`` the sliding
        phases' step (``slip_step``), ``dt_info`` the robots' integrator, no check.
    """
    from bhq.engine.integrate.batch import choose_dt

    cfg = spec.cfg
    if friction_sweep(spec):
        info = {"method": f"bhq sim's, one robot at a time: adaptive rolling (rtol {cfg.rtol:g}, "
                          f"atol {cfg.atol:g}), semi-implicit Euler sliding (h = {cfg.slip_step:g} s)",
                "friction": True, "converged": True, "backend": "numpy", "pilots": []}  # fmt: skip
        return replace(spec, dt=float(cfg.slip_step), dt_info=info, dt_reach=0.0)
    pilots = distinct_pilots(spec, pilot_indices(spec))
    s = sample(spec, pilots)
    backend = backend_of(spec)  # the step check's backend, decided once: the chunks'
    from bhq.engine.run.progress import progress

    first = " (numba; compiles on first use)" if backend == "numba" else ""
    with progress(f"step check of {spec.controller}{first}", beat=1.0):  # one long call
        dt, info = choose_dt(
            loop_of(spec), robots_of(spec, s), cfg.t_end, tol=cfg.tol, smc_tol=cfg.smc_tol,
            smc_rtol=cfg.smc_rtol, bounds=bounds_of(cfg), backend=backend,
            threads=os.cpu_count() or 1,  # the pilots run before the chunks: every core is free
        )  # fmt: skip
    info["backend"] = backend
    info["pilots"] = pilots
    return replace(spec, dt=dt, dt_info=info, dt_reach=float(info.get("dt_reach", 0.0)))
