"""DOP853 on plain lists: the explicit Runge-Kutta method of order 8(5, 3) of Dormand and
Prince with its 7th-order dense output, stepped like :class:`scipy.integrate.DOP853`.

Why not SciPy's class
---------------------
For the small closed loops of bhq (5 to 20 states) SciPy's solver spends more time in
NumPy calls on tiny arrays (a ``numpy.dot`` and a conversion of the right-hand side's
tuple per stage) than in the right-hand side, and ``import scipy.integrate`` is 0.4 s of
every ``bhq sim``.  This solver keeps the state as a list, calls the generated closed
loop's scalar form on lists (it returns a tuple: nothing is converted), and runs the
stages as straight-line code written from the tableau at import time.

Same method, same control
-------------------------
Tableau (``C``, ``A``, ``B``, the error weights ``E3``, ``E5`` and the dense-output
coefficients ``D``: the method's published coefficients, in SciPy's arrangement), the
error norm (the 5th- and 3rd-order estimators combined, Hairer, Nørsett & Wanner,
*Solving Ordinary Differential Equations I*, Sec. II.10), the initial step (ibid.,
Sec. II.4), the step-size factors (safety 0.9, between 0.2 and 10, no growth right
after a rejection) and the dense output are those of SciPy's ``DOP853``; the interface is
the part of :class:`scipy.integrate.OdeSolver` that :mod:`bhq.engine.integrate.adaptive` uses
(:class:`bhq.engine.integrate.stepper.Stepper`: ``step()``, ``status``, ``t``, ``t_old``,
``y``, ``dense_output()``).  Sums run in
another order than ``numpy.dot``'s, so the two agree to round-off per step, and over a
run to well within the tolerance (tests/test_fast.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from bhq.engine.integrate.stepper import Stepper, initial_step

__all__ = ["DOP853", "DenseOutput"]

SAFETY = 0.9
MIN_FACTOR = 0.2
MAX_FACTOR = 10.0
#: Order of the error estimator (the step-size exponent is -1/(order + 1)).
ERROR_ORDER = 7

# fmt: off
N_STAGES = 12
N_STAGES_EXTENDED = 16
C = (0.0, 0.05260015195876773, 0.0789002279381516, 0.1183503419072274, 0.2816496580927726, 0.3333333333333333, 0.25, 0.3076923076923077, 0.6512820512820513, 0.6, 0.8571428571428571, 1.0, 1.0, 0.1, 0.2, 0.7777777777777778)
A = (
    (),
    (0.05260015195876773,),
    (0.0197250569845379, 0.0591751709536137),
    (0.02958758547680685, 0.0, 0.08876275643042054),
    (0.2413651341592667, 0.0, -0.8845494793282861, 0.924834003261792),
    (0.037037037037037035, 0.0, 0.0, 0.17082860872947386, 0.12546768756682242),
    (0.037109375, 0.0, 0.0, 0.17025221101954405, 0.06021653898045596, -0.017578125),
    (0.03709200011850479, 0.0, 0.0, 0.17038392571223998, 0.10726203044637328, -0.015319437748624402, 0.008273789163814023),
    (0.6241109587160757, 0.0, 0.0, -3.3608926294469414, -0.868219346841726, 27.59209969944671, 20.154067550477894, -43.48988418106996),
    (0.47766253643826434, 0.0, 0.0, -2.4881146199716677, -0.590290826836843, 21.230051448181193, 15.279233632882423, -33.28821096898486, -0.020331201708508627),
    (-0.9371424300859873, 0.0, 0.0, 5.186372428844064, 1.0914373489967295, -8.149787010746927, -18.52006565999696, 22.739487099350505, 2.4936055526796523, -3.0467644718982196),
    (2.273310147516538, 0.0, 0.0, -10.53449546673725, -2.0008720582248625, -17.9589318631188, 27.94888452941996, -2.8589982771350235, -8.87285693353063, 12.360567175794303, 0.6433927460157636),
    (0.054293734116568765, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585, 0.3111643669578199, -0.1521609496625161, 0.20136540080403034, 0.04471061572777259),
    (0.056167502283047954, 0.0, 0.0, 0.0, 0.0, 0.0, 0.25350021021662483, -0.2462390374708025, -0.12419142326381637, 0.15329179827876568, 0.00820105229563469, 0.007567897660545699, -0.008298),
    (0.03183464816350214, 0.0, 0.0, 0.0, 0.0, 0.028300909672366776, 0.053541988307438566, -0.05492374857139099, 0.0, 0.0, -0.00010834732869724932, 0.0003825710908356584, -0.00034046500868740456, 0.1413124436746325),
    (-0.42889630158379194, 0.0, 0.0, 0.0, 0.0, -4.697621415361164, 7.683421196062599, 4.06898981839711, 0.3567271874552811, 0.0, 0.0, 0.0, -0.0013990241651590145, 2.9475147891527724, -9.15095847217987),
)
B = (0.054293734116568765, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585, 0.3111643669578199, -0.1521609496625161, 0.20136540080403034, 0.04471061572777259)
E3 = (-0.18980075407240762, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585, -0.4226823213237919, -0.1521609496625161, 0.20136540080403034, 0.02265179219836082, 0.0)
E5 = (0.01312004499419488, 0.0, 0.0, 0.0, 0.0, -1.2251564463762044, -0.4957589496572502, 1.6643771824549864, -0.35032884874997366, 0.3341791187130175, 0.08192320648511571, -0.022355307863886294, 0.0)
D = (
    (-8.428938276109013, 0.0, 0.0, 0.0, 0.0, 0.5667149535193777, -3.0689499459498917, 2.38466765651207, 2.117034582445028, -0.871391583777973, 2.2404374302607883, 0.6315787787694688, -0.08899033645133331, 18.148505520854727, -9.194632392478356, -4.436036387594894),
    (10.427508642579134, 0.0, 0.0, 0.0, 0.0, 242.28349177525817, 165.20045171727028, -374.5467547226902, -22.113666853125306, 7.733432668472264, -30.674084731089398, -9.332130526430229, 15.697238121770845, -31.139403219565178, -9.35292435884448, 35.81684148639408),
    (19.985053242002433, 0.0, 0.0, 0.0, 0.0, -387.0373087493518, -189.17813819516758, 527.8081592054236, -11.57390253995963, 6.8812326946963, -1.0006050966910838, 0.7777137798053443, -2.778205752353508, -60.19669523126412, 84.32040550667716, 11.99229113618279),
    (-25.69393346270375, 0.0, 0.0, 0.0, 0.0, -154.18974869023643, -231.5293791760455, 357.6391179106141, 93.40532418362432, -37.45832313645163, 104.0996495089623, 29.8402934266605, -43.53345659001114, 96.32455395918828, -39.17726167561544, -149.72683625798564),
)
# fmt: on


# The stages and the error norm written out from the tableau above, term by term in the
# tableau's order (zeros left out); tests/test_dop853.py re-derives this text from A, B,
# C, E3 and E5 and compares.
# fmt: off
def _rk(fun, t, y, f, h):
    """One step: the 12 stages of A, C and the 8th-order solution of B, as straight-line code
    over lists (no loop over the tableau: a third of the time of a step on a few states)."""
    k0 = f
    k1 = fun(t + 0.05260015195876773 * h, [y_ + h * (0.05260015195876773 * q0) for y_, q0 in zip(y, k0)])
    k2 = fun(t + 0.0789002279381516 * h, [y_ + h * (0.0197250569845379 * q0 + 0.0591751709536137 * q1) for y_, q0, q1 in zip(y, k0, k1)])
    k3 = fun(t + 0.1183503419072274 * h, [y_ + h * (0.02958758547680685 * q0 + 0.08876275643042054 * q2) for y_, q0, q2 in zip(y, k0, k2)])
    k4 = fun(t + 0.2816496580927726 * h, [y_ + h * (0.2413651341592667 * q0 + -0.8845494793282861 * q2 + 0.924834003261792 * q3) for y_, q0, q2, q3 in zip(y, k0, k2, k3)])
    k5 = fun(t + 0.3333333333333333 * h, [y_ + h * (0.037037037037037035 * q0 + 0.17082860872947386 * q3 + 0.12546768756682242 * q4) for y_, q0, q3, q4 in zip(y, k0, k3, k4)])
    k6 = fun(t + 0.25 * h, [y_ + h * (0.037109375 * q0 + 0.17025221101954405 * q3 + 0.06021653898045596 * q4 + -0.017578125 * q5) for y_, q0, q3, q4, q5 in zip(y, k0, k3, k4, k5)])
    k7 = fun(t + 0.3076923076923077 * h, [y_ + h * (0.03709200011850479 * q0 + 0.17038392571223998 * q3 + 0.10726203044637328 * q4 + -0.015319437748624402 * q5 + 0.008273789163814023 * q6) for y_, q0, q3, q4, q5, q6 in zip(y, k0, k3, k4, k5, k6)])
    k8 = fun(t + 0.6512820512820513 * h, [y_ + h * (0.6241109587160757 * q0 + -3.3608926294469414 * q3 + -0.868219346841726 * q4 + 27.59209969944671 * q5 + 20.154067550477894 * q6 + -43.48988418106996 * q7) for y_, q0, q3, q4, q5, q6, q7 in zip(y, k0, k3, k4, k5, k6, k7)])
    k9 = fun(t + 0.6 * h, [y_ + h * (0.47766253643826434 * q0 + -2.4881146199716677 * q3 + -0.590290826836843 * q4 + 21.230051448181193 * q5 + 15.279233632882423 * q6 + -33.28821096898486 * q7 + -0.020331201708508627 * q8) for y_, q0, q3, q4, q5, q6, q7, q8 in zip(y, k0, k3, k4, k5, k6, k7, k8)])
    k10 = fun(t + 0.8571428571428571 * h, [y_ + h * (-0.9371424300859873 * q0 + 5.186372428844064 * q3 + 1.0914373489967295 * q4 + -8.149787010746927 * q5 + -18.52006565999696 * q6 + 22.739487099350505 * q7 + 2.4936055526796523 * q8 + -3.0467644718982196 * q9) for y_, q0, q3, q4, q5, q6, q7, q8, q9 in zip(y, k0, k3, k4, k5, k6, k7, k8, k9)])
    k11 = fun(t + 1.0 * h, [y_ + h * (2.273310147516538 * q0 + -10.53449546673725 * q3 + -2.0008720582248625 * q4 + -17.9589318631188 * q5 + 27.94888452941996 * q6 + -2.8589982771350235 * q7 + -8.87285693353063 * q8 + 12.360567175794303 * q9 + 0.6433927460157636 * q10) for y_, q0, q3, q4, q5, q6, q7, q8, q9, q10 in zip(y, k0, k3, k4, k5, k6, k7, k8, k9, k10)])
    y_new = [y_ + h * (0.054293734116568765 * q0 + 4.450312892752409 * q5 + 1.8915178993145003 * q6 + -5.801203960010585 * q7 + 0.3111643669578199 * q8 + -0.1521609496625161 * q9 + 0.20136540080403034 * q10 + 0.04471061572777259 * q11) for y_, q0, q5, q6, q7, q8, q9, q10, q11 in zip(y, k0, k5, k6, k7, k8, k9, k10, k11)]
    f_new = fun(t + h, y_new)
    return y_new, f_new, [k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11, f_new]


def _err(K, h, y, y_new, rtol, atol):
    """SciPy's DOP853 error norm (RMS, 5th- and 3rd-order estimators)."""
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11, k12 = K
    s5 = s3 = 0.0
    for y0_, y1_, q0, q5, q6, q7, q8, q9, q10, q11 in zip(y, y_new, k0, k5, k6, k7, k8, k9, k10, k11):
        sc = atol + max(abs(y0_), abs(y1_)) * rtol
        a = (0.01312004499419488 * q0 + -1.2251564463762044 * q5 + -0.4957589496572502 * q6 + 1.6643771824549864 * q7 + -0.35032884874997366 * q8 + 0.3341791187130175 * q9 + 0.08192320648511571 * q10 + -0.022355307863886294 * q11) / sc
        b = (-0.18980075407240762 * q0 + 4.450312892752409 * q5 + 1.8915178993145003 * q6 + -5.801203960010585 * q7 + -0.4226823213237919 * q8 + -0.1521609496625161 * q9 + 0.20136540080403034 * q10 + 0.02265179219836082 * q11) / sc
        s5 += a * a
        s3 += b * b
    if s5 == 0.0 and s3 == 0.0:
        return 0.0
    return abs(h) * s5 / math.sqrt((s5 + 0.01 * s3) * len(y))


def _extra(fun, t, y, h, K):
    """The dense output's three extra stages: K extended to 16 rows."""
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11, k12 = K
    k13 = fun(t + 0.1 * h, [y_ + h * (0.056167502283047954 * q0 + 0.25350021021662483 * q6 + -0.2462390374708025 * q7 + -0.12419142326381637 * q8 + 0.15329179827876568 * q9 + 0.00820105229563469 * q10 + 0.007567897660545699 * q11 + -0.008298 * q12) for y_, q0, q6, q7, q8, q9, q10, q11, q12 in zip(y, k0, k6, k7, k8, k9, k10, k11, k12)])
    k14 = fun(t + 0.2 * h, [y_ + h * (0.03183464816350214 * q0 + 0.028300909672366776 * q5 + 0.053541988307438566 * q6 + -0.05492374857139099 * q7 + -0.00010834732869724932 * q10 + 0.0003825710908356584 * q11 + -0.00034046500868740456 * q12 + 0.1413124436746325 * q13) for y_, q0, q5, q6, q7, q10, q11, q12, q13 in zip(y, k0, k5, k6, k7, k10, k11, k12, k13)])
    k15 = fun(t + 0.7777777777777778 * h, [y_ + h * (-0.42889630158379194 * q0 + -4.697621415361164 * q5 + 7.683421196062599 * q6 + 4.06898981839711 * q7 + 0.3567271874552811 * q8 + -0.0013990241651590145 * q12 + 2.9475147891527724 * q13 + -9.15095847217987 * q14) for y_, q0, q5, q6, q7, q8, q12, q13, q14 in zip(y, k0, k5, k6, k7, k8, k12, k13, k14)])
    return [k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11, k12, k13, k14, k15]
# fmt: on
_D = np.array(D)


class DenseOutput:
    """The step's interpolant of order 7 (SciPy's ``Dop853DenseOutput``): ``sol(t)`` is
    (n,) for a scalar t and (n, k) for k times."""

    #: its error falls as h⁸ (bhq.engine.integrate.adaptive: how finely a step is integrated again)
    error_order = 8

    def __init__(self, t_old: float, t: float, y_old: np.ndarray, F: np.ndarray) -> None:
        self.t_old, self.t, self.h = t_old, t, t - t_old
        self.y_old, self.F = y_old, F

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        x = np.atleast_1d((t - self.t_old) / self.h)
        # SciPy's nested form y_old + x(F0 + (1-x)(F1 + x(F2 + (1-x)(F3 + ...)))) as weights
        # of the rows of F, so that all the times are one product (k, 7) @ (7, n).
        M = np.empty((x.size, 7))
        M[:, 0::2] = x[:, None]
        M[:, 1::2] = (1.0 - x)[:, None]
        y = np.cumprod(M, axis=1) @ self.F + self.y_old
        return y[0] if t.ndim == 0 else y.T


class DOP853(Stepper):
    """DOP853 on lists, driven step by step (see the module docstring).

    Parameters
    ----------
    fun : callable
        ``fun(t, y)`` with ``y`` a list of floats, returning a sequence of floats.
    t0, y0, t_bound : the start, the initial state and the end.
    rtol, atol : float
    max_step, first_step : float, optional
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
    ) -> None:
        self.fun = fun
        self._begin(t0, t_bound, rtol, atol, max_step)
        self._y = [float(v) for v in np.asarray(y0, dtype=float).tolist()]
        self.n = len(self._y)
        self._y_old: list[float] | None = None
        self.f = list(fun(self.t, self._y))
        self.h_abs = (
            initial_step(fun, self.t, self._y, self.f, self.t_bound, self.max_step,
                         ERROR_ORDER, self.rtol, self.atol)
            if first_step is None
            else float(first_step)
        )  # fmt: skip
        self._K: list | None = None
        self.h_previous: float | None = None
        #: The last trial step end ``(t, y)`` whose error was NaN (a right-hand side that is
        #: not finite there), for the run's message when the step fails; None if none.
        self.nonfinite_at: tuple[float, list] | None = None

    @property
    def y(self) -> np.ndarray:
        return np.array(self._y)

    @property
    def y_list(self) -> list[float]:
        """The state as the list the last evaluation of ``fun`` was given (no copy)."""
        return self._y

    def _step_impl(self) -> tuple[bool, str | None]:
        """One step: trial steps from ``h_abs``, shrunk until the error norm is below 1."""
        t, y, f = self.t, self._y, self.f
        self.nonfinite_at = None
        min_step = self._min_step()
        if self.h_abs > self.max_step:
            h_abs = self.max_step
        elif self.h_abs < min_step:
            h_abs = min_step
        else:
            h_abs = self.h_abs
        rejected = False
        exponent = -1.0 / (ERROR_ORDER + 1)
        while True:
            why = self._too_small(h_abs, min_step)
            if why is not None:
                return False, why
            t_new, h, h_abs = self._clip(t, h_abs)
            y_new, f_new, K = _rk(self.fun, t, y, f, h)
            err = _err(K, h, y, y_new, self.rtol, self.atol)
            if not err == err:  # NaN: a stage off the loop's domain; shrunk, and remembered
                self.nonfinite_at = (t_new, y_new)
            if err < 1:
                factor = MAX_FACTOR if err == 0 else min(MAX_FACTOR, SAFETY * err**exponent)
                if rejected:
                    factor = min(1.0, factor)
                h_abs *= factor
                break
            h_abs *= max(MIN_FACTOR, SAFETY * err**exponent)
            rejected = True
        self.h_previous = h
        self._y_old = y
        self.t, self._y, self.f = t_new, y_new, f_new
        self.h_abs = h_abs
        self._K = K
        return True, None

    def dense_output(self) -> DenseOutput:
        """The last step's interpolant (three more evaluations, as SciPy's)."""
        h, t_old = self.h_previous, self.t_old
        Kl = _extra(self.fun, t_old, self._y_old, h, self._K)
        K = np.array(Kl)
        y_old = np.array(self._y_old)
        f_old = K[0]
        y = np.array(self._y)
        delta = y - y_old
        F = np.empty((7, self.n))
        F[0] = delta
        F[1] = h * f_old - delta
        F[2] = 2 * delta - h * (np.array(self.f) + f_old)
        F[3:] = h * np.dot(_D, K)
        return DenseOutput(t_old, self.t, y_old, F)
