"""Timing helpers shared by the bench sections (best of several runs; fresh processes)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

__all__ = ["ROOT", "per_call", "best", "numba_available", "lambdify_loop"]


def per_call(fn: Callable[[], object], n: int, repeat: int = 5) -> float:
    """Seconds per call of ``fn()``: the best of ``repeat`` loops of ``n`` calls."""
    fn()
    out = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        out = min(out, (time.perf_counter() - t0) / n)
    return out


def best(fn: Callable[[], object], repeat: int = 5) -> float:
    """Seconds of the fastest of ``repeat`` calls of ``fn()``."""
    out = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t0)
    return out


def numba_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("numba") is not None


def lambdify_loop(model: str, name: str, modules: str = "math"):
    """The baseline: ``sympy.lambdify(..., modules=modules, cse=True)`` of a generated closed
    loop (plant + law + path), built from the bhq.codegen objects of the same derivation.

    The closed loop's named stages are substituted into its outputs (the plain SymPy
    expressions a user would hand to lambdify) and lambdify runs its own CSE.  Returns
    ``(function, count_ops of the raw outputs)``; the function takes the loop's arguments
    (lists) and returns a list.
    """
    import sympy as sp

    from bhq.codegen import emit, pipeline

    d = pipeline.derive(model)
    fn = next(f for f in pipeline.functions(d) if f.name == name)
    sub: dict = {}
    for stage in fn.stages:
        for a, b in stage:
            sub[a] = b.xreplace(sub)
    outs = [e.xreplace(sub) for e in (list(fn.expr) if hasattr(fn.expr, "shape") else [fn.expr])]
    ops = emit.count_ops(outs)
    args = [list(a.symbols) for a in fn.args]
    printer_mods = [modules, {"Switch": _switch}] if modules == "math" else modules
    f = sp.lambdify(args, outs, modules=printer_mods, cse=True)
    return f, ops


def _switch(s, w):  # the sliding-mode switch, as the generated code's _switch
    if w > 0:
        return min(1.0, max(-1.0, s / w))
    return 1.0 if s > 0 else (-1.0 if s < 0 else 0.0)
