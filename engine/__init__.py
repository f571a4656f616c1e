"""The run-time library of bhq (import name ``bhq.engine``): plant, laws, integrators, batch,
outputs and figures, on top of the generated code.

Everything a run knows about a model it learns from the model's generated module
(:mod:`bhq.engine.model.load`); every law is generated (:mod:`bhq.codegen.loops`) and bound here
(:mod:`bhq.engine.model.loop`).  The commands in :mod:`bhq.cli` are thin layers over this::

    from bhq.engine import SimConfig
    from bhq.engine import run_sim
    from bhq.engine import write_run
    res = run_sim(SimConfig(path="circle", model="paper", controller="smc", t_end=30.0,
                            disturbance="sin:5:1", plant={"m": 2.4}))
    print(res.status, res.metrics["final_abs_e_p"])
    write_run(res, "out/my-run")

Modules: ``settings`` (every setting, one table), ``models`` (loading, the model cache),
``paths`` (also paths made of pieces and waypoint polylines), ``references`` (timed
references), ``planner`` (point stabilisation), ``tasks`` (what a run controls and its
discrete state), ``disturbance``, ``formulas``, ``loop`` (a closed loop), ``adaptive`` (one run,
adaptive SciPy solver), ``batch`` (N robots, fixed-step RK4), ``setvalued`` (the SMC's
set-valued implicit Euler), ``run`` (a run from a configuration), ``metrics``, ``result``,
``outputs``, ``rundir`` (run folders), ``plots``, ``sweep``, ``executors`` (where a sweep's
chunks run), ``sweepstore`` (a sweep streamed to a resumable work folder), ``sweepstats``,
``paper``, ``progress``.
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
    "build_specs": "sweep.core",
    "plan": "sweep.core",
    "run_chunk": "sweep.core",
    "run_sweep": "sweep.core",
    "render_sweep": "sweep.core",
    "sweep_to_folder": "sweep.store",
    "run_paper": "paper",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
