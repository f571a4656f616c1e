"""Which scheme integrates which loop: the registry :data:`SCHEMES`, by the kind of the law.

Every closed loop says what its law asks of an integrator (``loop.scheme["kind"]``, from
its generated module's ``SCHEMES``; :mod:`bhq.engine.model.schemes`):

========== ===================================== ============================================
kind       a batch (``bhq sweep``)                one run (``bhq sim``)
========== ===================================== ============================================
smooth     RK4 at a fixed step                    the adaptive driver, ``auto``: DOP853
           (:mod:`bhq.engine.integrate.rk4`)      (:mod:`bhq.engine.integrate.adaptive`)
stiff      RK4 at a fixed step, its step check    the adaptive driver, ``auto``: LSODA or
           shrinking it to what the loop needs    Radau (:mod:`bhq.engine.integrate.radau`)
set-valued the set-valued implicit Euler          the same scheme on a batch of one
           (:mod:`bhq.engine.integrate.setvalued`)
========== ===================================== ============================================

A set-valued law smoothed by its boundary layer (kind ``stiff`` once resolved for its
gains) still runs its own step in a batch: the linear-implicit Euler on the same generated
pieces (sat(s/ε) for sgn(s)), stable at any step for the layer's fast rates (up to
η/(ε M̄)), which an explicit fixed step would have to resolve (:func:`batch_kind`).

Each kind's step is not set by hand in a batch: its ``choose_dt`` runs a pilot batch at
halving steps until two resolutions agree (its own check, with its own settings).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from bhq.engine.integrate.adaptive import integrate_adaptive
from bhq.engine.integrate.rk4 import choose_dt_rk4, integrate_rk4
from bhq.engine.integrate.robots import DEFAULT_BOUNDS, BatchResult, Bounds, Robots
from bhq.engine.integrate.setvalued import choose_dt_smc, integrate_smc, law_scheme
from bhq.engine.model.loop import Loop
from bhq.engine.model.schemes import SET_VALUED

__all__ = ["Scheme", "SCHEMES", "batch_kind", "scheme_of"]


def _batch_rk4(loop: Loop, robots: Robots, t_end: float, dt: float, bounds: Bounds,
               progress: Callable[[float], None] | None, *, dt_reach: float | None,
               record: bool, backend: str) -> BatchResult:  # fmt: skip
    """RK4 at the fixed step ``dt`` (no reaching substep)."""
    return integrate_rk4(loop, robots, t_end, dt, bounds, progress, record, backend=backend)


def _batch_setvalued(loop: Loop, robots: Robots, t_end: float, dt: float, bounds: Bounds,
                     progress: Callable[[float], None] | None, *, dt_reach: float | None,
                     record: bool, backend: str) -> BatchResult:  # fmt: skip
    """The set-valued scheme at the macro step ``dt`` with the reaching substep ``dt_reach``."""
    return integrate_smc(loop, robots, t_end, dt, dt_reach, bounds, progress, record,
                         backend=backend)  # fmt: skip


def _check_rk4(loop: Loop, robots: Robots, t_end: float,
               kw: Mapping[str, Any]) -> tuple[float, dict[str, Any]]:  # fmt: skip
    """RK4's step check with the setting ``tol``."""
    return choose_dt_rk4(
        loop, robots, t_end, tol=kw.get("tol", 1e-6), dt0=kw.get("dt0"),
        bounds=kw.get("bounds", DEFAULT_BOUNDS), backend=kw.get("backend", "numpy"),
        threads=kw.get("threads", 1),
    )  # fmt: skip


def _check_setvalued(loop: Loop, robots: Robots, t_end: float,
                     kw: Mapping[str, Any]) -> tuple[float, dict[str, Any]]:  # fmt: skip
    """The set-valued scheme's step check with the law's own settings (``settings``:
    ``check_tol``, ``check_rtol`` name them)."""
    names = law_scheme(loop)["settings"]
    return choose_dt_smc(
        loop, robots, t_end, tol=kw.get(names["check_tol"], 1e-3),
        rtol=kw.get(names["check_rtol"], 2e-2), dt0=kw.get("dt0"),
        bounds=kw.get("bounds", DEFAULT_BOUNDS), backend=kw.get("backend", "numpy"),
        threads=kw.get("threads", 1),
    )  # fmt: skip


@dataclass(frozen=True)
class Scheme:
    """How loops of one kind are integrated.

    Attributes
    ----------
    method : str
        The batch scheme's name (the ``method`` of
        :func:`bhq.engine.integrate.compiled.backend.choose_backend` for a sweep).
    batch : callable
        ``batch(loop, robots, t_end, dt, bounds, progress, *, dt_reach, record, backend)
        -> BatchResult``: N robots at a fixed (macro) step.
    choose_dt : callable
        ``choose_dt(loop, robots, t_end, kw) -> (dt, info)``: the batch's step by step
        doubling on a pilot batch, its settings read from ``kw``.
    single : callable
        What integrates one run of the kind: the adaptive driver (its method the scheme's
        ``auto``, or the one asked for) or the set-valued scheme on a batch of one.
    """

    method: str
    batch: Callable[..., BatchResult]
    choose_dt: Callable[..., tuple[float, dict[str, Any]]]
    single: Callable[..., Any]


_RK4 = Scheme("RK4", _batch_rk4, _check_rk4, integrate_adaptive)

#: The scheme of each kind of law (``loop.scheme["kind"]``; see the module docstring).
SCHEMES: dict[str, Scheme] = {
    "smooth": _RK4,
    "stiff": _RK4,
    SET_VALUED: Scheme(SET_VALUED, _batch_setvalued, _check_setvalued, integrate_smc),
}


def batch_kind(loop: Loop) -> str:
    """The kind a batch of the loop is integrated as: its scheme's kind, but
    ``"set-valued"`` for every set-valued law, its sgn exact or smoothed by a boundary
    layer (which still runs its own implicit step, see the module docstring).

    Parameters
    ----------
    loop : Loop
        The loop.

    Returns
    -------
    str
        A key of :data:`SCHEMES`.
    """
    return SET_VALUED if loop.switching else loop.scheme["kind"]


def scheme_of(loop: Loop) -> Scheme:
    """The scheme that integrates a batch of the loop (:func:`batch_kind`).

    Parameters
    ----------
    loop : Loop
        The loop.

    Returns
    -------
    Scheme
        Its entry of :data:`SCHEMES`.
    """
    return SCHEMES[batch_kind(loop)]
