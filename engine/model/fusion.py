"""A generated closed loop fused with its path: one function of plain floats, no call between.

Every closed loop that takes the path (an ``fv`` argument: ``rhs_kinematic``, ``rhs_pd``,
``rhs_smc``, ``smc_implicit``, ``smc_advance`` and any controller's loop added later) has,
in the model's generated module, a form fused with each built-in path,
``<loop>__<path>`` (:func:`bhq.codegen.loops.fused_functions`: one CSE over the path's
derivatives, the law and the plant).  For a formula path the scalar form is fused here, at
run time, by the same emitter (:func:`bhq.codegen.emit.fuse_source`; SymPy runs only for
the formula the user typed); its batch form evaluates the path and calls the generic
loop.  Either way the run time calls ``fused_1(y, <the other arguments>)``: the path is no
longer a separate call and nothing is packed between the two.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

__all__ = ["Fused", "fused", "module_source", "takes_path"]


@dataclass(frozen=True)
class Fused:
    """The fused forms of one loop on one path.

    Attributes
    ----------
    name : str
        ``<loop>__<path>`` (generated) or ``<loop>__formula`` (fused at run time).
    scalar : callable
        ``scalar(y, *args)``: lists in, a tuple out (the arguments of the loop without fv).
    batch : callable
        ``batch(Y, *args)``: the batch form, same arguments.
    source : str or None
        The scalar form's text for a loop fused at run time (the compiled backend compiles
        it); ``None`` for a generated one (it is in the module's text).
    """

    name: str
    scalar: Callable
    batch: Callable
    source: str | None = None


_CACHE: dict[tuple, Fused] = {}


def module_source(module: ModuleType) -> str:
    """The text of a generated module (its file, or the text it was made from).

    Parameters
    ----------
    module : module
        A generated model module.

    Returns
    -------
    str
        Its source.
    """
    text = getattr(module, "__bhq_source__", None)
    if text is not None:
        return text
    return Path(module.__file__).read_text(encoding="utf-8")


def takes_path(module: ModuleType, name: str) -> bool:
    """Whether the generated loop ``name`` has the path argument ``fv``.

    Parameters
    ----------
    module : module
        A generated model module.
    name : str
        One of its closed loops (``rhs_<controller>``).

    Returns
    -------
    bool
        It takes ``fv``.
    """
    import inspect

    return "fv" in inspect.signature(getattr(module, name)).parameters


def fused(module: ModuleType, name: str, path: Any) -> Fused:
    """The loop ``name`` of ``module`` fused with ``path`` (a :class:`PathFunction`).

    A built-in path uses the generated ``<name>__<path>``, a formula path the run-time
    fusion; a module generated before the fused forms existed calls the path.

    Parameters
    ----------
    module : module
        A generated model module.
    name : str
        One of its closed loops with a path argument.
    path : PathFunction
        A single path.

    Returns
    -------
    Fused
        Its scalar and batch forms without ``fv`` (cached per module, loop and path).
    """
    key = (id(module), name, path.name, path.builtin)
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    out = None
    if path.builtin:
        gen = f"{name}__{path.name.replace('-', '_')}"
        if hasattr(module, f"{gen}_1"):
            out = Fused(gen, getattr(module, f"{gen}_1"), getattr(module, gen))
    if out is None and path.function is not None:
        out = _runtime(module, name, path)
    if out is None:  # a module generated before the fused forms: the path as a call
        out = _unfused(module, name, path)
    _CACHE[key] = out
    return out


def _runtime(module: ModuleType, name: str, path: Any) -> Fused:
    from bhq.engine.ondemand import fusion_source

    fn = path.function  # the path as an emitter Function of xy
    fname = f"{name}__formula"
    text = fusion_source(module_source(module), name, fn, fname)
    namespace = dict(module.__dict__)  # math, _switch, … as the generated code expects
    exec(compile(text, f"<bhq fused {name} on {path.name}>", "exec"), namespace)
    scalar = namespace[f"{fname}_1"]
    generic = getattr(module, name)

    def batch(Y, *args):
        Y = np.asarray(Y, dtype=float)
        with np.errstate(all="ignore"):
            fv = path(Y[..., :2])
        return generic(Y, fv, *args)

    return Fused(fname, scalar, batch, text)


def _unfused(module: ModuleType, name: str, path: Any) -> Fused:
    one, generic, pscalar = getattr(module, f"{name}_1"), getattr(module, name), path.scalar

    def scalar(y, *args):
        return one(y, pscalar(y[:2]), *args)

    def batch(Y, *args):
        Y = np.asarray(Y, dtype=float)
        with np.errstate(all="ignore"):
            fv = path(Y[..., :2])
        return generic(Y, fv, *args)

    return Fused(name, scalar, batch)
