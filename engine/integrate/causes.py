"""Why a single run's loop is not finite: the message that names the value.

NaN or inf anywhere — the state, an open loop's inputs (``--inputs "log(t-1), 0"`` at
t = 0), the controller's torques, the right-hand side — ends a run of
:mod:`bhq.engine.integrate.adaptive` with status ``"diverged"`` and a message that names
what was not finite and its value, never a hang or a traceback.  The diagnosis evaluates
the loop once more (plus the inputs of an open loop) and never raises.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

from bhq.engine.model.loop import OPEN_LOOP, Loop

__all__ = ["inputs_cause", "nonfinite_cause", "failure_cause"]


def _fmt_values(pairs: Iterable[tuple[str, float]]) -> str:
    return ", ".join(f"{n} = {v:g}" for n, v in pairs)


def inputs_cause(loop: Loop, t: float) -> str | None:
    """Why an open loop's inputs are not finite at ``t`` (naming each), or None.

    Parameters
    ----------
    loop : Loop
        The open loop (its ``inputs(t)``).
    t : float
        The time, s.

    Returns
    -------
    str or None
        The message, or None where every input is finite.
    """
    try:
        u = tuple(loop.inputs(t))
    except (ArithmeticError, ValueError):
        u = (math.nan,) * loop.model.n_u
    if all(map(math.isfinite, u)):
        return None
    names = loop.model.input_names
    bad = [(n, v) for n, v in zip(names, u, strict=False) if not math.isfinite(v)]
    text = getattr(loop.inputs, "text", None)
    return f"the input {_fmt_values(bad)} is not finite at t = {t:.6g} s" + (
        f" (--inputs {text!r})" if text else ""
    )


def nonfinite_cause(loop: Loop, rhs_list: Callable, t: float, y: Any) -> str | None:
    """Why the loop is not finite at ``(t, y)`` — an open loop's inputs, the state, the
    controller's torques or the right-hand side, naming the values — or None if it is.

    Guaranteed: evaluates the loop once (plus the inputs of an open loop), never raises.

    Parameters
    ----------
    loop : Loop
        The loop.
    rhs_list : callable
        Its right-hand side on a list, which caches its whole output column
        (``rhs_list.cache["out"]``, the adaptive driver's probe).
    t : float
        The time, s.
    y : sequence of float
        The state.

    Returns
    -------
    str or None
        The message, or None where the loop is finite.
    """
    yl = list(y) if not isinstance(y, list) else y
    if loop.controller == OPEN_LOOP:  # first: a NaN input makes the state NaN after it
        why = inputs_cause(loop, t)
        if why is not None:
            return why
    if not all(map(math.isfinite, yl)):
        names = [*loop.model.q_names, *loop.model.v_names, *loop.state_names]
        bad = [(n, v) for n, v in zip(names, yl, strict=False) if not math.isfinite(v)]
        return f"the state is not finite ({_fmt_values(bad)})"
    dy = rhs_list(t, yl)
    sl = loop.slices
    if loop.controller != OPEN_LOOP and "tau" in sl and not loop.kinematic:
        # rhs_list cached the whole output column of the loop (probe's cache)
        tau = _last_out(rhs_list, sl["tau"])
        if tau is not None and not all(map(math.isfinite, tau)):
            return (
                f"the input {_fmt_values(zip(loop.model.input_names, tau, strict=False))} is not finite "
                + (f"at t = {t:.6g} s (the controller's torque)")
            )
    if not all(map(math.isfinite, dy)):
        return f"the right-hand side is not finite at t = {t:.6g} s"
    return None


def _last_out(rhs_list: Callable, sl: slice) -> Any:
    cache = getattr(rhs_list, "cache", None)
    out = cache.get("out") if cache else None
    return None if out is None else out[sl]


def failure_cause(loop: Loop, rhs_list: Callable, solver: Any, t_last: float,
                  y_last: Any) -> str | None:  # fmt: skip
    """Why a step failed, if the cause is a non-finite value: at the step's start, at the
    last trial step end whose error was NaN (:class:`bhq.engine.integrate.dop853.DOP853`),
    or just after the start (a step that shrank onto the edge of a formula's domain).

    Parameters
    ----------
    loop : Loop
        The loop.
    rhs_list : callable
        Its right-hand side on a list (see :func:`nonfinite_cause`).
    solver : Stepper
        The solver whose step failed (its ``nonfinite_at``, where it has one).
    t_last : float
        The failed step's start, s.
    y_last : ndarray
        The state there.

    Returns
    -------
    str or None
        The message, or None where the failure is not a non-finite value's.
    """
    cause = nonfinite_cause(loop, rhs_list, t_last, y_last)
    if cause is not None:
        return cause
    at = getattr(solver, "nonfinite_at", None)
    if at is not None:
        cause = nonfinite_cause(loop, rhs_list, float(at[0]), list(at[1]))
        if cause is not None:
            return cause
    t_next = math.nextafter(t_last, math.inf)
    return nonfinite_cause(loop, rhs_list, t_next, y_last)
