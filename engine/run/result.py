"""The result of one run, sampled on the output grid (and the stop time)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["SimResult", "STATUSES"]

#: Every status a run can end with.
STATUSES = ("ok", "not_converged", "gimbal_lock", "diverged", "stalled", "failed", "interrupted",
            "lift_off")  # fmt: skip


@dataclass
class SimResult:
    """One run.

    Attributes
    ----------
    t : ndarray (N,)
        Times (s).
    q, v : ndarray (N, n_q), (N, n_v)
        Configuration and reduced velocity (for the kinematic loop, v holds v_c in the
        law's two entries).
    xc : ndarray (N, n)
        The controller's states, named by ``state_names``.
    tau : ndarray (N, n_u)
        Applied inputs (N m; NaN for the kinematic loop).
    vc : ndarray (N, 2)
        The law's desired velocities (Eq. 26).
    e_p, den : ndarray (N,)
        Path error f(x, y) (Eq. 20) and the law's normalised denominator.
    status, message : str
        See :data:`STATUSES`; one line.
    t_stop, beta_stop : float
        Time the run ended (t_end if it completed) and β there.
    singular_times : list of float
        Times of the entries into the law's singular band.
    nfev, n_steps : int
        Right-hand-side evaluations and accepted steps.
    wall_time : float
        Wall time of the integration (s).
    names : dict
        ``q``, ``v``, ``inputs``, ``states``, ``vc`` column names.
    extra : dict
        Further arrays a controller or task records (the SMC's ``s`` (N, 2); a path made
        of pieces' ``segment``; a trajectory's ``xd``, ``yd``; a goal's plan columns).
    path : PathFunction or None
        The path (None for a trajectory or goal run).
    task, state : Task, TaskState
        What the run controlled and its discrete state (:mod:`bhq.engine.tasks.task`).
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    xc: np.ndarray
    tau: np.ndarray
    vc: np.ndarray
    e_p: np.ndarray
    den: np.ndarray
    status: str
    message: str
    t_stop: float
    beta_stop: float
    singular_times: list[float]
    nfev: int
    n_steps: int
    wall_time: float
    names: dict[str, tuple[str, ...]]
    dynamic: bool = True
    settings: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    path: Any = None
    config: Any = None
    task: Any = None
    state: Any = None

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.names["states"]
