"""Radau IIA of order 5 without SciPy: the stiff solver of the SMC with a boundary layer.

Why not SciPy's class
---------------------
On the small stiff closed loops of bhq (10 states) :class:`scipy.integrate.Radau` spends
most of its time around the arithmetic: an LU solve through SciPy's wrappers (each
checking its input for finite values) per Newton iteration and stage pair, and a
finite-difference Jacobian in NumPy calls per column; ``import scipy.integrate`` adds
0.3 s to a run.  This solver is the same method with the same control, on NumPy arrays
alone.

Same method, same control
-------------------------
The three-stage Radau IIA collocation method of order 5 (Hairer & Wanner, *Solving
Ordinary Differential Equations II*, Sec. IV.8) as SciPy implements it: the transformed
Newton iteration (one real and one complex n×n iteration matrix, from the eigen
decomposition of the method's matrix A = T Λ T⁻¹; its stopping rule on the estimated
convergence rate), the embedded third-order error estimate (with the extra solve after a
rejection), the predictive step control of Gustafsson (Sec. IV.8, Eq. 8.25), the reuse of
the Jacobian and of the iteration matrices while the step changes by less than 20 %, the
collocation polynomial as the dense output, and the same constants.

Two things differ, neither changing the method: the iteration matrices are inverted once
per factorization instead of LU-factored (a 10×10 matrix-vector product per solve is
cheaper here than a call into LAPACK through SciPy), and the Jacobian is a plain forward
difference, column by column on the closed loop's list form, with increment
√ε · max(1, |y_j|) (SciPy adapts its increments from one Jacobian to the next).  The
solution agrees with SciPy's to within the tolerances (tests/test_smc.py).

The interface is :class:`bhq.engine.integrate.stepper.Stepper`'s (``step()``, ``status``,
``t``, ``t_old``, ``y``, ``dense_output()``), as DOP853's: :mod:`bhq.engine.integrate.adaptive`
drives both the same way.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from bhq.engine.integrate.stepper import Stepper, initial_step

__all__ = ["Radau", "RadauDenseOutput"]

S6 = 6**0.5
#: Nodes and the error estimator's weights.
C = np.array([(4 - S6) / 10, (4 + S6) / 10, 1.0])
E = np.array([-13 - 7 * S6, -13 + 7 * S6, -1.0]) / 3
#: The eigenvalues of A⁻¹: one real and a complex conjugate pair.
MU_REAL = 3 + 3 ** (2 / 3) - 3 ** (1 / 3)
MU_COMPLEX = 3 + 0.5 * (3 ** (1 / 3) - 3 ** (2 / 3)) - 0.5j * (3 ** (5 / 6) + 3 ** (7 / 6))
# fmt: off
#: The transformation A = T Λ T⁻¹ and its inverse.
T = np.array([
    [0.09443876248897524, -0.14125529502095421, 0.03002919410514742],
    [0.25021312296533332, 0.20412935229379994, -0.38294211275726192],
    [1.0, 1.0, 0.0]])
TI = np.array([
    [4.17871859155190428, 0.32768282076106237, 0.52337644549944951],
    [-4.17871859155190428, -0.32768282076106237, 0.47662355450055044],
    [0.50287263494578682, -2.57192694985560522, 0.59603920482822492]])
#: The collocation polynomial's coefficients (dense output).
P = np.array([
    [13 / 3 + 7 * S6 / 3, -23 / 3 - 22 * S6 / 3, 10 / 3 + 5 * S6],
    [13 / 3 - 7 * S6 / 3, -23 / 3 + 22 * S6 / 3, 10 / 3 - 5 * S6],
    [1 / 3, -8 / 3, 10 / 3]])
# fmt: on
TI_REAL = TI[0]
TI_COMPLEX = TI[1] + 1j * TI[2]
NEWTON_MAXITER = 6
MIN_FACTOR = 0.2
MAX_FACTOR = 10.0
EPS = float(np.finfo(float).eps)


def _norm(x: np.ndarray) -> float:
    """The RMS norm the solver controls."""
    return float(np.linalg.norm(x)) / math.sqrt(x.size)


def predict_factor(h_abs: float, h_abs_old: float | None, error_norm: float,
                   error_norm_old: float | None) -> float:  # fmt: skip
    """The step-size factor of the predictive (Gustafsson) controller, Sec. IV.8.

    Parameters
    ----------
    h_abs, h_abs_old : float
        The step's size and the last accepted step's (None: no history).
    error_norm, error_norm_old : float
        The step's error norm and the last accepted step's (None: no history).

    Returns
    -------
    float
        min(1, h/h_old (e_old/e)^¼) e^-¼ (inf for e = 0).
    """
    if error_norm_old is None or h_abs_old is None or error_norm == 0:
        multiplier = 1.0
    else:
        multiplier = h_abs / h_abs_old * (error_norm_old / error_norm) ** 0.25
    return min(1.0, multiplier) * (error_norm**-0.25 if error_norm > 0 else math.inf)


class RadauDenseOutput:
    """The step's collocation polynomial: ``sol(t)`` is (n,) for a scalar t and (n, k)
    for k times."""

    #: its error falls as h⁴ (cubic; bhq.engine.integrate.adaptive: how finely a step is integrated
    #: again)
    error_order = 4

    def __init__(self, t_old: float, t: float, y_old: np.ndarray, Q: np.ndarray,
                 J: np.ndarray | None = None) -> None:  # fmt: skip
        self.t_old, self.t, self.h = t_old, t, t - t_old
        self.y_old, self.Q = y_old, Q
        #: the Jacobian the step used: a solver started within the step may begin with it
        self.jac = J

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        x = np.atleast_1d((t - self.t_old) / self.h)
        p = np.cumprod(np.tile(x, (3, 1)), axis=0)  # x, x², x³ (not times h: the form of Q)
        y = self.Q @ p + self.y_old[:, None]
        return y[:, 0] if t.ndim == 0 else y


class Radau(Stepper):
    """Radau IIA (order 5) driven step by step (see the module docstring).

    Parameters
    ----------
    fun : callable
        ``fun(t, y)`` with ``y`` a 1-D array, returning a sequence of n floats.
    t0, y0, t_bound : the start, the initial state and the end.
    rtol, atol : float
    max_step, first_step : float, optional
    jac : ndarray, optional
        A Jacobian to begin with (a step's, for a finer run within it: see
        :func:`bhq.engine.integrate.dense.checked_samples`); it is recomputed where Newton's
        iteration does not converge with it.  Default: computed at (t0, y0).
    """

    def __init__(
        self,
        fun: Callable,
        t0: float,
        y0,
        t_bound: float,
        *,
        rtol: float = 1e-3,
        atol: float = 1e-6,
        max_step: float = math.inf,
        first_step: float | None = None,
        jac: np.ndarray | None = None,
    ) -> None:
        self._fun = fun
        self._begin(t0, t_bound, rtol, atol, max_step)
        self.y = np.array(y0, dtype=float)
        self.n = self.y.size
        self.y_old: np.ndarray | None = None
        self.f = self.fun(self.t, self.y)
        self.h_abs = (
            initial_step(lambda t, y: self._fun(t, np.asarray(y)), self.t, self.y.tolist(),
                         self.f.tolist(), self.t_bound, self.max_step, 3, self.rtol, self.atol)
            if first_step is None
            else float(first_step)
        )  # fmt: skip
        self.h_abs_old: float | None = None
        self.error_norm_old: float | None = None
        self.newton_tol = max(10 * EPS / self.rtol, min(0.03, self.rtol**0.5))
        self.sol: RadauDenseOutput | None = None
        self.J = self._jacobian(self.t, self.y, self.f) if jac is None else jac
        self.current_jac = jac is None
        self.inv_real: np.ndarray | None = None
        self.inv_complex: np.ndarray | None = None

    def fun(self, t: float, y: np.ndarray) -> np.ndarray:
        return np.asarray(self._fun(t, y), dtype=float)

    def _jacobian(self, t: float, y: np.ndarray, f: np.ndarray) -> np.ndarray:
        """∂f/∂y by forward differences, one column per evaluation."""
        J = np.empty((self.n, self.n))
        step = math.sqrt(EPS)
        for j in range(self.n):
            d = step * max(1.0, abs(y[j]))
            yj = y.copy()
            yj[j] += d
            J[:, j] = (self.fun(t, yj) - f) / (yj[j] - y[j])
        return J

    def _invert(self, h: float) -> None:
        eye = np.identity(self.n)
        self.inv_real = np.linalg.inv(MU_REAL / h * eye - self.J)
        self.inv_complex = np.linalg.inv(MU_COMPLEX / h * eye - self.J)

    def _collocation(self, t: float, h: float, Z0: np.ndarray, scale: np.ndarray):
        """The simplified Newton iteration for the stages: (converged, n_iter, Z, rate)."""
        y, n = self.y, self.n
        m_real, m_complex = MU_REAL / h, MU_COMPLEX / h
        W = TI @ Z0
        Z = Z0
        F = np.empty((3, n))
        ch = h * C
        dW = np.empty_like(W)
        norm_old, rate, converged = None, None, False
        for k in range(NEWTON_MAXITER):
            for i in range(3):
                F[i] = self.fun(t + ch[i], y + Z[i])
            if not np.all(np.isfinite(F)):
                break
            f_real = F.T @ TI_REAL - m_real * W[0]
            f_complex = F.T @ TI_COMPLEX - m_complex * (W[1] + 1j * W[2])
            dW[0] = self.inv_real @ f_real
            dc = self.inv_complex @ f_complex
            dW[1], dW[2] = dc.real, dc.imag
            dW_norm = _norm(dW / scale)
            if norm_old is not None:
                rate = dW_norm / norm_old
            if rate is not None and (
                rate >= 1 or rate ** (NEWTON_MAXITER - k) / (1 - rate) * dW_norm > self.newton_tol
            ):
                break
            W = W + dW
            Z = T @ W
            if dW_norm == 0 or (rate is not None and rate / (1 - rate) * dW_norm < self.newton_tol):
                converged = True
                break
            norm_old = dW_norm
        return converged, k + 1, Z, rate

    def _step_impl(self) -> tuple[bool, str | None]:
        """One step: trial steps from ``h_abs``, halved where Newton's iteration does not
        converge, shrunk by the predictive controller where the error norm exceeds 1."""
        t = self.t
        min_step = self._min_step()
        if self.h_abs > self.max_step:
            h_abs, h_abs_old, error_norm_old = self.max_step, None, None
        elif self.h_abs < min_step:
            h_abs, h_abs_old, error_norm_old = min_step, None, None
        else:
            h_abs, h_abs_old, error_norm_old = self.h_abs, self.h_abs_old, self.error_norm_old
        current_jac = self.current_jac
        rejected = False
        while True:
            why = self._too_small(h_abs, min_step)
            if why is not None:
                return False, why
            t_new, h, h_abs = self._clip(t, h_abs)
            converged, n_iter, Z, rate, current_jac = self._stages(t, h, current_jac)
            if not converged:
                h_abs *= 0.5
                self.inv_real = None
                continue
            y_new = self.y + Z[-1]
            error_norm, safety = self._error(t, h, Z, y_new, n_iter, rejected)
            if error_norm > 1:
                factor = predict_factor(h_abs, h_abs_old, error_norm, error_norm_old)
                h_abs *= max(MIN_FACTOR, safety * factor)
                self.inv_real = None
                rejected = True
                continue
            break
        recompute_jac = n_iter > 2 and rate > 1e-3
        factor = min(MAX_FACTOR, safety * predict_factor(h_abs, h_abs_old, error_norm,
                                                         error_norm_old))  # fmt: skip
        self._accept(t, t_new, y_new, Z, h_abs, factor, recompute_jac, error_norm)
        return True, None

    def _stages(self, t: float, h: float, current_jac: bool):
        """The stages Z of a trial step of size ``h`` by Newton's iteration, from the last
        step's collocation polynomial; where it does not converge with an old Jacobian, once
        more with a new one.  Returns ``(converged, n_iter, Z, rate, current_jac)``."""
        y, f = self.y, self.f
        Z0 = np.zeros((3, self.n)) if self.sol is None else self.sol(t + h * C).T - y
        scale = self.atol + np.abs(y) * self.rtol
        while True:
            if self.inv_real is None:
                self._invert(h)
            converged, n_iter, Z, rate = self._collocation(t, h, Z0, scale)
            if converged or current_jac:
                break
            self.J = self._jacobian(t, y, f)
            current_jac = True
            self.inv_real = None
        return converged, n_iter, Z, rate, current_jac

    def _error(self, t: float, h: float, Z: np.ndarray, y_new: np.ndarray, n_iter: int,
               rejected: bool) -> tuple[float, float]:  # fmt: skip
        """``(error_norm, safety)`` of the trial step: the embedded third-order estimate
        (after a rejection, improved by one more solve), and the safety factor of its step
        control (smaller the more Newton iterations the step took)."""
        y, f = self.y, self.f
        ZE = Z.T @ E / h
        error = self.inv_real @ (f + ZE)
        scale = self.atol + np.maximum(np.abs(y), np.abs(y_new)) * self.rtol
        error_norm = _norm(error / scale)
        safety = 0.9 * (2 * NEWTON_MAXITER + 1) / (2 * NEWTON_MAXITER + n_iter)
        if rejected and error_norm > 1:
            error = self.inv_real @ (self.fun(t, y + error) + ZE)
            error_norm = _norm(error / scale)
        return error_norm, safety

    def _accept(self, t: float, t_new: float, y_new: np.ndarray, Z: np.ndarray, h_abs: float,
                factor: float, recompute_jac: bool, error_norm: float) -> None:  # fmt: skip
        """Take the step to ``(t_new, y_new)``: the next step's size (kept where it would
        change by less than 20 % and the Jacobian stays, so that the iteration matrices are
        reused), a new Jacobian where Newton's iteration converged slowly, the dense output."""
        y = self.y
        if not recompute_jac and factor < 1.2:
            factor = 1.0
        else:
            self.inv_real = None
        f_new = self.fun(t_new, y_new)
        if recompute_jac:
            self.J = self._jacobian(t_new, y_new, f_new)
            current_jac = True
        else:
            current_jac = False
        self.h_abs_old, self.error_norm_old = self.h_abs, error_norm
        self.h_abs = h_abs * factor
        self.y_old, self.t, self.y, self.f = y, t_new, y_new, f_new
        self.current_jac = current_jac
        self.t_old = t
        self.sol = RadauDenseOutput(t, t_new, y, Z.T @ P, self.J)

    def dense_output(self) -> RadauDenseOutput:
        """The last step's collocation polynomial."""
        return self.sol
