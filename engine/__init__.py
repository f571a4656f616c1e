"""The run-time library of bhq (import name ``bhq.engine``): plant, laws, integrators, batch,
outputs and figures, on top of the generated code.

Everything a run knows about a model it learns from the model's generated module
(:mod:`bhq.engine.model.load`); every law is generated (:mod:`bhq.codegen.loops`) and bound here
(:mod:`bhq.engine.model.loop`).  The commands in :mod:`bhq.cli` are thin layers over this::

    from bhq.engine import SimConfig, run_sim, write_run
    res = run_sim(SimConfig(path="circle", model="paper", controller="smc", t_end=30.0,
                            disturbance="sin:5:1", plant={"m": 2.4}))
    print(res.status, res.metrics["final_abs_e_p"])
    write_run(res, "out/my-run")

Where things live::

    config.py      every setting in one table, the typed SimConfig, the method a law asks for
    ondemand.py    the only importer of bhq.codegen: typed formulas, first-use generation
    limits.py      wall-clock bounds; work isolated in a forked child
    model/         loading a generated module (load), what a law asks of an integrator
                   (schemes), the closed loop (loop), fusion with a path, disturbances
    tasks/         paths (also pieces and waypoints), timed references, the goal planner,
                   the tasks and their discrete state (task)
    integrate/     the integrators: adaptive driver, DOP853, Radau, RK4, set-valued, stop
                   rules; compiled/ (numba: the backend chosen once, the kernels)
    run/           one run: simulate, metrics, result, outputs, run folders, progress
    sweep/         N robots: specs, chunks, the step check, the store, statistics, executors
    figures/       the figures of a run, a sweep and the paper; the drawer; the animation
    paper.py       the paper's scenarios and REPORT.md

The names below are imported on first use, so ``import bhq.engine`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "SimConfig",
    "SETTINGS",
    "load_toml",
    "merge",
    "load_model",
    "load_path",
    "load_reference",
    "parse_goal",
    "build",
    "run_sim",
    "SimResult",
    "write_run",
    "Robots",
    "integrate",
    "choose_dt",
    "build_specs",
    "plan",
    "run_chunk",
    "run_sweep",
    "render_sweep",
    "sweep_to_folder",
    "run_paper",
]

_WHERE = {
    "SimConfig": "config",
    "SETTINGS": "config",
    "load_toml": "config",
    "merge": "config",
    "load_model": "model.load",
    "load_path": "tasks.paths",
    "load_reference": "tasks.references",
    "parse_goal": "tasks.planner",
    "build": "run.simulate",
    "run_sim": "run.simulate",
    "SimResult": "run.result",
    "write_run": "run.folders",
    "Robots": "integrate.robots",
    "integrate": "integrate.batch",
    "choose_dt": "integrate.batch",
    "build_specs": "sweep.specs",
    "plan": "sweep.step",
    "run_chunk": "sweep.chunks",
    "run_sweep": "sweep.memory",
    "render_sweep": "sweep.memory",
    "sweep_to_folder": "sweep.store",
    "run_paper": "paper",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
