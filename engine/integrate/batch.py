"""Batch integration: N robots of one closed loop integrated together, by the scheme of its law.

Each robot has its own plant parameters ``pp[i]`` and disturbance ``d[i](t)``
(:class:`bhq.engine.integrate.robots.Robots`); the controller keeps the nominal parameters
of the loop (so a spread is a model error the controller has to be robust to).

Integrators
-----------
The scheme is the law's (:data:`bhq.engine.integrate.schemes.SCHEMES`, by the kind its
generated module declares, never by its name):

* smooth and stiff loops: classical RK4 at a fixed step
  (:func:`bhq.engine.integrate.rk4.integrate_rk4`), the step chosen by step doubling on a
  pilot batch (:func:`bhq.engine.integrate.rk4.choose_dt_rk4`);
* set-valued laws (sgn(s) exact, or smoothed by a boundary layer): the set-valued /
  linear-implicit Euler (:func:`bhq.engine.integrate.setvalued.integrate_smc`; the exact sgn
  switches infinitely often once the loop slides), its macro step and reaching substep
  chosen by its own check (:func:`bhq.engine.integrate.setvalued.choose_dt_smc`).

Every scheme stops and freezes a robot by the rules of :mod:`bhq.engine.integrate.stop` and
reports a :class:`bhq.engine.integrate.robots.BatchResult` (its metrics: ``e_p0``,
``final_abs_e_p``, ``rms_e_p``, ``max_abs_tau``, ``status``, ``t_stop``).  All arithmetic is
row-wise, so a NaN in one row cannot reach another, and a robot's result does not depend
on the others in its batch.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from bhq.engine.integrate.robots import DEFAULT_BOUNDS, BatchResult, Bounds, Robots
from bhq.engine.integrate.schemes import scheme_of
from bhq.engine.model.loop import Loop

__all__ = ["integrate", "choose_dt"]


def integrate(
    loop: Loop,
    robots: Robots,
    t_end: float,
    dt: float,
    bounds: Bounds = DEFAULT_BOUNDS,
    progress: Callable[[float], None] | None = None,
    *,
    dt_reach: float | None = None,
    record: bool = False,
    backend: str = "numpy",
) -> BatchResult:
    """Integrate N robots with the batch scheme of the loop's law.

    A set-valued law: the set-valued / linear-implicit Euler scheme
    (:func:`bhq.engine.integrate.setvalued.integrate_smc`, macro step ``dt``, reaching
    substep ``dt_reach``); every other loop: RK4 at the fixed step ``dt``
    (:func:`bhq.engine.integrate.rk4.integrate_rk4`).

    Parameters
    ----------
    loop : Loop
        The closed (or open) loop.
    robots : Robots
        The robots: their plants, starts and disturbances.
    t_end : float
        The end, s.
    dt : float
        The (macro) step, s.
    bounds : Bounds
        The stop rules' bounds.
    progress : callable or None
        Called with the simulated time after each (macro) step.
    dt_reach : float or None
        The set-valued scheme's reaching substep, s (None: none).
    record : bool
        Keep every step (see the schemes).
    backend : str
        ``"numba"``: the compiled kernels (:mod:`bhq.engine.integrate.compiled`, the same
        arithmetic), as the caller chose with
        :func:`bhq.engine.integrate.compiled.backend.choose_backend`; ``"numpy"``.

    Returns
    -------
    BatchResult
        Every robot's outcome.
    """
    return scheme_of(loop).batch(loop, robots, t_end, dt, bounds, progress, dt_reach=dt_reach,
                                 record=record, backend=backend)  # fmt: skip


def choose_dt(loop: Loop, robots: Robots, t_end: float, **kw: Any) -> tuple[float, dict[str, Any]]:
    """The step of a batch by step doubling on a pilot batch (the scheme's own check).

    RK4: :func:`bhq.engine.integrate.rk4.choose_dt_rk4` with ``tol``.  A set-valued law:
    :func:`bhq.engine.integrate.setvalued.choose_dt_smc` with the settings its scheme names
    (``settings["check_tol"]``, ``settings["check_rtol"]``: ``smc_tol=``, ``smc_rtol=`` for
    the SMC); its ``info["dt_reach"]`` is the reaching substep to pass to :func:`integrate`.

    Parameters
    ----------
    loop : Loop
        The loop.
    robots : Robots
        The pilot batch.
    t_end : float
        The end, s.
    **kw
        The check's settings by name (``tol``, the set-valued law's), and ``dt0``,
        ``bounds``, ``backend`` (the pilots', as the caller chose it) and ``threads``.

    Returns
    -------
    dt : float
        The step.
    info : dict
        The check's record (see the schemes' functions).
    """
    return scheme_of(loop).choose_dt(loop, robots, t_end, kw)
