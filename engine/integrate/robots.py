"""N robots of one closed loop and their per-robot outcome: the data every scheme shares.

:class:`Robots` holds the robots' plants, starts and disturbances; :class:`BatchResult`
their outcome; :func:`step_grid` the fixed step grid and :func:`batch_result` the result
with its metrics (``rms_e_p`` = sqrt(∫ e_p² dt / t_stop)).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bhq.engine.integrate.stop import STATUS_NAMES
from bhq.engine.model.loop import Loop

__all__ = ["Bounds", "DEFAULT_BOUNDS", "Robots", "BatchResult", "step_grid", "batch_result"]


@dataclass(frozen=True)
class Bounds:
    """Divergence and gimbal-lock bounds (rad/s², rad/s, N m)."""

    accel_max: float = 1e4
    v_max: float = 1e3
    tau_max: float = 1e3


#: The default bounds (the settings' defaults).
DEFAULT_BOUNDS = Bounds()


@dataclass
class Robots:
    """N robots of one loop: their plants, starts and disturbances.

    Attributes
    ----------
    pp : ndarray (N, n_p)
        Plant parameters.
    y0 : ndarray (N, n_y)
        Initial states.
    amp : ndarray (N,)
        Amplitude a of the disturbance d = a sin(ω t) on every input (0: the loop's own
        disturbance).
    omega : float
    """

    pp: np.ndarray
    y0: np.ndarray
    amp: np.ndarray
    omega: float = 1.0

    @property
    def n(self) -> int:
        return self.y0.shape[0]

    def take(self, rows: np.ndarray) -> Robots:
        return Robots(self.pp[rows], self.y0[rows], self.amp[rows], self.omega)

    def disturbance(self, loop: Loop) -> Callable[[float, np.ndarray], np.ndarray]:
        """``d(t, rows) -> (len(rows), n_u)``: a sin(ω t) per robot, plus the loop's own."""
        n_u = loop.model.n_u
        own = loop.disturbance.channels(n_u)
        amp, w = self.amp, self.omega

        def d(t: float, rows: np.ndarray) -> np.ndarray:
            base = np.asarray(own(t), dtype=float)[None, :]
            return base + (amp[rows] * math.sin(w * t))[:, None]

        return d


@dataclass
class BatchResult:
    """Per-robot outcome of an integration (arrays of length N).

    Attributes
    ----------
    status : ndarray of int
        Index into :data:`STATUS_NAMES`.
    t_stop : ndarray
        Time the robot stopped (t_end if ok), s.
    y : ndarray (N, n_y)
        State at ``t_stop``.
    e_p0, final_abs_e_p, rms_e_p, max_abs_tau : ndarray
        See the module docstring.
    dt : float
        The step used.
    n_steps, n_rhs : int
        Steps taken and right-hand-side evaluations (batch calls).
    record : dict or None
        With ``record=True``: ``t`` (K,), ``Y`` and ``tau`` at every step (RK4: (K, N, n_y)
        and (K, N, n_u); the SMC scheme: robot 0's, (K, n_y) and (K − 1, n_u)).
    reason : ndarray of int
        Why each robot stopped (index into :data:`REASONS`; 0 for ok).
    """

    status: np.ndarray
    t_stop: np.ndarray
    y: np.ndarray
    e_p0: np.ndarray
    final_abs_e_p: np.ndarray
    rms_e_p: np.ndarray
    max_abs_tau: np.ndarray
    dt: float
    n_steps: int
    n_rhs: int
    info: dict[str, Any] = field(default_factory=dict)
    record: dict[str, np.ndarray] | None = None
    reason: np.ndarray | None = None
    state: Any = None  # the task's discrete state of the N robots (bhq.engine.tasks.task.TaskState)

    def status_names(self) -> list[str]:
        """Statuses as strings."""
        return [STATUS_NAMES[int(s)] for s in self.status]


def step_grid(robots: Robots, t_end: float, dt: float) -> tuple[int, int, float]:
    """The fixed step grid of a batch: h = t_end / ceil(t_end / dt).

    Parameters
    ----------
    robots : Robots
        The batch.
    t_end : float
        The end, s.
    dt : float
        The step asked for, s.

    Returns
    -------
    n : int
        The number of robots.
    n_steps : int
        The number of steps (at least 1).
    h : float
        The step, s.
    """
    n_steps = max(1, int(math.ceil(t_end / dt - 1e-9)))
    return robots.n, n_steps, t_end / n_steps


def batch_result(status, t_stop, y, e_p0, ep_last, acc, max_tau, h, n_steps, n_rhs, info=None,
                 record=None, reason=None, state=None) -> BatchResult:  # fmt: skip
    """The :class:`BatchResult` of a scheme's arrays; RMS e_p = sqrt(∫ e_p² dt / t_stop)
    (|e_p(0)| if t_stop = 0).

    Parameters
    ----------
    status, reason : ndarray of int8 (N,)
        The status and reason codes (:mod:`bhq.engine.integrate.stop`).
    t_stop : ndarray (N,)
        The stop times, s.
    y : ndarray (N, n_y)
        The states at ``t_stop``.
    e_p0, ep_last : ndarray (N,)
        e_p at t = 0 and at ``t_stop``.
    acc : ndarray (N,)
        ∫ e_p² dt up to ``t_stop``.
    max_tau : ndarray (N,)
        max |τ| over the steps.
    h : float
        The (macro) step, s.
    n_steps, n_rhs : int
        The steps and the right-hand-side evaluations.
    info, record : dict or None
        The scheme's own information and its record.
    state : TaskState or None
        The task's discrete state of the robots.

    Returns
    -------
    BatchResult
        The result (see its attributes).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        rms = np.where(t_stop > 0, np.sqrt(acc / t_stop), np.abs(e_p0))
    return BatchResult(
        status=status, t_stop=t_stop, y=y, e_p0=e_p0, final_abs_e_p=np.abs(ep_last),
        rms_e_p=rms, max_abs_tau=max_tau, dt=h, n_steps=n_steps, n_rhs=n_rhs,
        info=info or {}, record=record, reason=reason, state=state,
    )  # fmt: skip
