"""What an adaptive solver is to the run that drives it: SciPy's ``OdeSolver`` shape.

:class:`Stepper` is the part of :class:`scipy.integrate.OdeSolver` that
:mod:`bhq.engine.integrate.adaptive` drives: :meth:`Stepper.step` takes one accepted step
(or fails, saying why) over a subclass's ``_step_impl() -> (success, message)``, and the
solver exposes ``t``, ``t_old``, ``y``, ``status`` and ``dense_output()``.
:class:`bhq.engine.integrate.dop853.DOP853` and :class:`bhq.engine.integrate.radau.Radau`
subclass it; SciPy's own solver classes have the same shape, so the driver takes either.

:func:`initial_step` is the starting step size both of bhq's solvers use (SciPy's).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

__all__ = ["Stepper", "initial_step"]


def rms(x: Sequence[float]) -> float:
    """The root mean square of ``x`` (0 for an empty sequence).

    Parameters
    ----------
    x : sequence of float
        The values.

    Returns
    -------
    float
        sqrt(Σ x² / n).
    """
    return math.sqrt(sum(v * v for v in x) / len(x)) if len(x) else 0.0


def initial_step(fun: Callable, t0: float, y0: Sequence[float], f0: Sequence[float],
                 t_bound: float, max_step: float, order: int, rtol: float,
                 atol: float) -> float:  # fmt: skip
    """SciPy's ``select_initial_step`` (Hairer, Nørsett & Wanner, *Solving Ordinary
    Differential Equations I*, Sec. II.4) for a method whose error estimator has ``order``;
    ``fun`` is called once, on a list.

    Parameters
    ----------
    fun : callable
        ``fun(t, y)`` with ``y`` a list of floats, returning a sequence of floats.
    t0 : float
        The start.
    y0, f0 : sequence of float
        The state and its derivative at ``t0``.
    t_bound : float
        The end of the integration.
    max_step : float
        The largest step allowed.
    order : int
        The order of the method's error estimator.
    rtol, atol : float
        The tolerances.

    Returns
    -------
    float
        The first step's size (0 if ``t_bound == t0``, inf for an empty state).
    """
    n = len(y0)
    if n == 0:
        return math.inf
    length = abs(t_bound - t0)
    if length == 0.0:
        return 0.0
    direction = 1.0 if t_bound >= t0 else -1.0
    scale = [atol + abs(v) * rtol for v in y0]
    d0 = rms([v / s for v, s in zip(y0, scale, strict=True)])
    d1 = rms([v / s for v, s in zip(f0, scale, strict=True)])
    h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    h0 = min(h0, length)
    y1 = [v + h0 * direction * f for v, f in zip(y0, f0, strict=True)]
    f1 = fun(t0 + h0 * direction, y1)
    d2 = rms([(a - b) / s for a, b, s in zip(f1, f0, scale, strict=True)]) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1 / (order + 1))
    return min(100 * h0, h1, length, max_step)


class Stepper:
    """The part of :class:`scipy.integrate.OdeSolver` that :mod:`bhq.engine.integrate.adaptive`
    drives: :meth:`step` (as SciPy's), over a subclass's ``_step_impl() -> (ok, message)`` and
    its ``t``, ``t_bound``, ``n``, ``direction`` and ``status``."""

    t: float
    t_bound: float
    n: int
    direction: float
    status: str
    t_old: float | None

    def _begin(self, t0: float, t_bound: float, rtol: float, atol: float, max_step: float) -> None:
        """The bookkeeping both solvers start with (SciPy's ``OdeSolver.__init__``)."""
        self.t, self.t_bound = float(t0), float(t_bound)
        self.rtol, self.atol = float(rtol), float(atol)
        self.max_step = float(max_step)
        self.direction = 1.0 if t_bound >= t0 else -1.0
        self.status = "running"
        self.t_old = None

    def _step_impl(self) -> tuple[bool, str | None]:
        """One step from ``t``: ``(True, None)`` having advanced ``t`` and the state, or
        ``(False, why)``."""
        raise NotImplementedError

    def _min_step(self) -> float:
        """The smallest step from ``t`` (SciPy's: ten spacings of floats at t)."""
        t = self.t
        return 10 * abs(math.nextafter(t, self.direction * math.inf) - t)

    def _clip(self, t: float, h_abs: float) -> tuple[float, float, float]:
        """``(t_new, h, |h|)`` of a trial step of size ``h_abs`` from ``t``, ending at
        ``t_bound`` where it would pass it."""
        h = h_abs * self.direction
        t_new = t + h
        if self.direction * (t_new - self.t_bound) > 0:
            t_new = self.t_bound
        h = t_new - t
        return t_new, h, abs(h)

    @staticmethod
    def _too_small(h_abs: float, min_step: float) -> str | None:
        """Why no step of size ``h_abs`` can be tried (SciPy's message), or None.  A NaN
        step (a right-hand side that is not finite) fails at once: shrinking it never
        reaches ``min_step``."""
        if h_abs >= min_step:
            return None
        if h_abs != h_abs:
            return "the step size is not a number (the right-hand side is not finite)"
        return "Required step size is less than spacing between numbers."

    def step(self) -> str | None:
        """One accepted step (or ``status = "failed"`` and the reason)."""
        if self.status != "running":
            raise RuntimeError("attempt to step on a failed or finished solver")
        if self.n == 0 or self.t == self.t_bound:
            self.t_old, self.t, self.status = self.t, self.t_bound, "finished"
            return None
        t = self.t
        ok, message = self._step_impl()
        if not ok:
            self.status = "failed"
            return message
        self.t_old = t
        if self.direction * (self.t - self.t_bound) >= 0:
            self.status = "finished"
        return None
