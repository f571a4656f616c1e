"""When a robot stops: the status and reason codes and the rule that classifies a step.

A robot is stopped and frozen at the start of the step where its state or derivative is
not finite, |v| > ``v_max`` or |τ| > ``tau_max`` (``"diverged"``), or where the uncancelled
acceleration ‖M̄⁻¹ r‖∞ exceeds ``accel_max`` at the singular set cos β = 0, or the step
crosses that set while a ≠ 0 (``"gimbal_lock"``).  Every scheme (the fixed-step RK4 of
:mod:`bhq.engine.integrate.rk4`, the set-valued scheme of :mod:`bhq.engine.integrate.setvalued`,
the adaptive driver and the compiled kernels) applies these rules; they are written here once.
"""

from __future__ import annotations

import numpy as np

__all__ = ["STATUS_NAMES", "OK", "DIVERGED", "GIMBAL_LOCK", "REASONS", "NEAR_SINGULAR",
           "classify", "freeze0"]  # fmt: skip

#: Status codes of :class:`BatchResult` (index = code).
STATUS_NAMES = ("ok", "diverged", "gimbal_lock")
OK, DIVERGED, GIMBAL_LOCK = 0, 1, 2
#: Why a robot stopped (``BatchResult.reason``; index = code).
REASONS = (
    "",
    "the state or its derivative is not finite",
    "|v| exceeds v_max",
    "|tau| exceeds tau_max",
    "the uncancelled acceleration |Mbar^-1 r| exceeds accel_max away from the singular set",
    "the gimbal lock: |Mbar^-1 r| exceeds accel_max at the singular set",
)
#: |singular margin| (|cos β|) below which an excessive uncancelled acceleration is the
#: gimbal lock (M̄ → singular there); above it, it is the controller's own doing.
NEAR_SINGULAR = 0.2


def freeze0(bad: np.ndarray, status: np.ndarray, reason: np.ndarray, t_stop: np.ndarray,
            ep_last: np.ndarray, e_p0: np.ndarray) -> None:  # fmt: skip
    """Mark the robots ``bad`` (a non-finite state, derivative or error at t = 0) as stopped
    at the start: status diverged, reason 1 (not finite), t_stop 0, their last error the
    first.  Their rows of the state stay the initial ones.

    Parameters
    ----------
    bad : ndarray of bool (N,)
        The robots not finite at the start.
    status, reason, t_stop, ep_last : ndarray (N,)
        The batch's status and reason codes, stop times and last errors, set in place.
    e_p0 : ndarray (N,)
        The errors at t = 0.
    """
    status[bad] = DIVERGED
    reason[bad] = 1
    t_stop[bad] = 0.0
    ep_last[bad] = e_p0[bad]


def classify(nonfinite: np.ndarray, vbad: np.ndarray, taubad: np.ndarray, accel: np.ndarray,
             cross: np.ndarray, margin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``(status, reason)`` codes of the robots of a step, from its checks.

    Where several checks fail the reason is the first of: not finite, the gimbal lock, |v|,
    |τ|, an excessive acceleration away from the singular set.

    Parameters
    ----------
    nonfinite, vbad, taubad : ndarray of bool (N,)
        A non-finite state or derivative; |v| > v_max; |τ| > tau_max, in the step.
    accel : ndarray of bool (N,)
        ‖a‖∞ > accel_max somewhere in the step.
    cross : ndarray of bool (N,)
        The singular set was crossed with a ≠ 0.
    margin : ndarray (N,)
        The singular margin (cos β) at the step's end.

    Returns
    -------
    status, reason : ndarray of int8 (N,)
        Indices into :data:`STATUS_NAMES` and :data:`REASONS` (0: nothing stopped).
    """
    reason = np.zeros(nonfinite.shape, dtype=np.int8)
    if not (nonfinite.any() or vbad.any() or taubad.any() or accel.any() or cross.any()):
        return reason, reason  # the common case: nothing stopped (both all OK = 0)
    near = np.abs(margin) < NEAR_SINGULAR
    for code, mask in (
        (4, accel & ~near),
        (3, taubad),
        (2, vbad),
        (5, (accel & near) | cross),
        (1, nonfinite),
    ):
        reason = np.where(mask, code, reason)
    status = np.where(reason == 5, GIMBAL_LOCK, np.where(reason > 0, DIVERGED, OK)).astype(np.int8)
    return status, reason
