"""The functions of one closed loop that the kernels call, bound per loop.

A kernel is written once for every loop; what differs between loops is the generated
scalar function it calls, that function's argument order and where each output lies in
its flat column.  :func:`bhq.engine.integrate.compiled.source.binding_source` writes these
functions for one loop (a few lines each: the call with the generated arguments, the
outputs copied by literal index, since a generated tuple may mix floats and integer
constants) and :func:`bhq.engine.integrate.compiled.source.bind` gives them to the kernels
in place of the stubs here, which only state the interface.

``params`` is ``(pp, dP, g, pc)`` throughout: the robot's plant parameters, the nominal
model's minus the plant's regressor parameters, the controller's gains and the
controller's nominal parameters; ``d`` the disturbance at the time of the call.
"""

from __future__ import annotations

__all__ = ["stage", "column", "path_error", "margin", "implicit", "advance", "accel_norm"]


def _unbound(name: str) -> NotImplementedError:
    return NotImplementedError(f"{name}: a kernel runs only with a loop's binding (source.bind)")


def stage(y, params, d, dy, tau):
    """One evaluation of the closed loop for RK4: its derivative and torque.

    Parameters
    ----------
    y : ndarray (n_y,)
        The state.
    params : tuple
        ``(pp, dP, g, pc)``.
    d : ndarray (n_u,)
        The disturbance.
    dy, tau : ndarray
        Filled with ẏ and the controller's torque (the kinematic loop: untouched).

    Returns
    -------
    an : float
        ‖a‖∞, the uncancelled acceleration (inf where it is NaN).
    rz : bool
        a = 0 exactly.
    vn : float
        ‖v‖∞ (the kinematic loop: ‖v_c‖∞).
    """
    raise _unbound("stage")


def column(y, params, d, dy, out):
    """The closed loop's whole output column at one state (the adaptive solver's stages).

    Parameters
    ----------
    y : ndarray (n_y,)
        The state.
    params : tuple
        ``(pp, dP, g, pc)``.
    d : ndarray (n_u,)
        The disturbance.
    dy, out : ndarray
        Filled with ẏ and with the whole column (ẏ, τ, a, v_c, …).
    """
    raise _unbound("column")


def path_error(y):
    """The path's error e_p = f(x, y) at the state.

    Parameters
    ----------
    y : ndarray (n_y,)
        The state (its first two entries are the position).

    Returns
    -------
    float
        e_p.
    """
    raise _unbound("path_error")


def margin(y):
    """The model's singular margin (cos β: zero on the singular set) at the state.

    Parameters
    ----------
    y : ndarray (n_y,)
        The state (its first n_q entries are q).

    Returns
    -------
    float
        The margin.
    """
    raise _unbound("margin")


def implicit(y, params, d, h):
    """The set-valued step's inclusion G s⁺ + η ς⁺ = c at the state, for the step h
    (:class:`bhq.engine.integrate.setvalued.SMCStep`).

    Parameters
    ----------
    y : ndarray (n_y,)
        The state.
    params : tuple
        ``(pp, dP, g, pc)``.
    d : ndarray (n_u,)
        The disturbance.
    h : ndarray (1,)
        The step.

    Returns
    -------
    tuple
        ``(G00, G01, G10, G11, c0, c1, eta)``.
    """
    raise _unbound("implicit")


def advance(y, params, d, h, sz, yn, tau):
    """The set-valued step's end state and applied torque, given the switch solve's s⁺, ς⁺.

    Parameters
    ----------
    y : ndarray (n_y,)
        The state.
    params : tuple
        ``(pp, dP, g, pc)``.
    d : ndarray (n_u,)
        The disturbance.
    h : ndarray (1,)
        The step.
    sz : ndarray (4,)
        ``(s0, s1, z0, z1)``: s⁺ and ς⁺.
    yn, tau : ndarray
        Filled with the state after the step and the torque applied over it.
    """
    raise _unbound("advance")


def accel_norm(y, tau, d, pp):
    """‖a‖∞ of the plant's acceleration at (q, v) under the torque ``tau`` (the gimbal-lock
    check of the set-valued step), NaN propagated.

    Parameters
    ----------
    y : ndarray
        The state (its first n_q + n_v entries are q, v).
    tau : ndarray (n_u,)
        The applied torque.
    d : ndarray (n_u,)
        The disturbance.
    pp : ndarray
        The plant's parameters.

    Returns
    -------
    float
        The largest |a_k|.
    """
    raise _unbound("accel_norm")
