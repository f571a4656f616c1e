"""The compiled schemes as the engine calls them: the arrays in, the kernels over the robots
(in threads), the :class:`bhq.engine.integrate.robots.BatchResult` out.

* :func:`integrate_rk4` — :func:`bhq.engine.integrate.rk4.integrate_rk4` compiled
  (:mod:`bhq.engine.integrate.compiled.kernels_rk4`);
* :func:`integrate_smc` — :func:`bhq.engine.integrate.setvalued.integrate_smc`, compiled or
  interpreted (:mod:`bhq.engine.integrate.compiled.kernels_setvalued`);
* :func:`adaptive_solver` — :class:`bhq.engine.integrate.dop853.DOP853` whose steps and dense
  output run compiled (:mod:`bhq.engine.integrate.compiled.kernels_dop853`).

Each kernel does the NumPy path's arithmetic in the same order on each robot's row (the
NumPy path is row-wise too), so the results agree with it to round-off (the tests ask for
1e-12 relative); a robot's result does not depend on the others in its chunk either.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from bhq.engine.integrate.compiled.source import load, setvalued_scheme
from bhq.engine.integrate.dop853 import DOP853, DenseOutput
from bhq.engine.integrate.robots import Robots, batch_result, step_grid
from bhq.engine.integrate.stop import freeze0

__all__ = ["integrate_rk4", "integrate_smc", "adaptive_solver", "robot_arrays", "parts",
           "in_threads"]  # fmt: skip


def robot_arrays(loop: Any, robots: Any, args: tuple[str, ...]) -> tuple:
    """The kernels' tuples for the robots of a loop.

    Parameters
    ----------
    loop : Loop
        The closed loop.
    robots : Robots
        Its robots.
    args : tuple of str
        The generated loop's arguments (the regressor differences only where it takes
        ``dP``).

    Returns
    -------
    robots : tuple
        ``(Y0, PP, DP, AMP)``, contiguous float arrays.
    law : tuple
        ``(g, pc)``.
    dz : tuple
        The disturbance ``(dc, dA, dw, omega)``
        (:func:`bhq.engine.integrate.compiled.common.dist`).
    """
    m = loop.model
    n, nu = robots.n, m.n_u
    dist = loop.disturbance
    if dist.kind == "sin":
        dc, dA, dw = np.zeros(nu), float(dist.values[0]), float(dist.values[1])
    elif dist.kind == "const":
        dc, dA, dw = np.asarray(dist.channels(nu)(0.0), dtype=float), 0.0, 0.0
    else:
        dc, dA, dw = np.zeros(nu), 0.0, 0.0
    PP = np.ascontiguousarray(robots.pp, dtype=float)
    if "dP" in args:
        DP = np.ascontiguousarray((m.P(loop.pc) - m.P(PP)).reshape(n, -1), dtype=float)
    else:
        DP = np.zeros((n, 1))
    Y0 = np.ascontiguousarray(robots.y0, dtype=float)
    AMP = np.ascontiguousarray(robots.amp, dtype=float)
    law = (np.asarray(loop.g, dtype=float), loop.pc.astype(float))
    return (Y0, PP, DP, AMP), law, (dc, dA, dw, float(robots.omega))


def parts(n: int, threads: int) -> int:
    """How many ranges :func:`in_threads` cuts n robots into: one per thread (at most n).

    Parameters
    ----------
    n : int
        The robots.
    threads : int
        The threads asked for.

    Returns
    -------
    int
        The number of ranges.
    """
    return 1 if threads <= 1 or n <= 1 else min(n, int(threads))


def in_threads(n: int, threads: int, run: Any) -> None:
    """``run(j, lo, hi)`` over ``parts(n, threads)`` contiguous ranges j of the n robots, at
    once in threads.  The kernels release the GIL and each robot's row is computed on its
    own, so the results do not depend on the split (a step check's few pilot robots would
    otherwise leave all cores but one idle).

    Parameters
    ----------
    n : int
        The robots.
    threads : int
        The threads.
    run : callable
        ``run(j, lo, hi)``: the robots lo … hi − 1 as range j.
    """
    k = parts(n, threads)
    if k == 1:
        run(0, 0, n)
        return
    cuts = [n * j // k for j in range(k + 1)]
    ex = _thread_pool(k)
    for f in [ex.submit(run, j, cuts[j], cuts[j + 1]) for j in range(k)]:
        f.result()


_POOL: dict[tuple[int, int], Any] = {}


def _empty(*sizes: int) -> tuple[np.ndarray, ...]:
    """Buffers of these sizes for a kernel (the kernels never allocate)."""
    return tuple(np.empty(k) for k in sizes)


def _thread_pool(k: int) -> Any:
    """A pool of k threads kept for the process (a step check calls it a dozen times); one
    per process id, since a forked child has the pool's object but not its threads."""
    key = (os.getpid(), k)
    ex = _POOL.get(key)
    if ex is None:
        from concurrent.futures import ThreadPoolExecutor

        ex = _POOL[key] = ThreadPoolExecutor(k, thread_name_prefix="bhq-pilots")
    return ex


def integrate_rk4(
    loop: Any, robots: Any, t_end: float, dt: float, bounds: Any, threads: int = 1
) -> Any:
    """:func:`bhq.engine.integrate.rk4.integrate_rk4` compiled (no progress, no record).

    Parameters
    ----------
    loop : Loop
        A loop the kernels take (:func:`bhq.engine.integrate.compiled.backend.supported`).
    robots : Robots
        The robots.
    t_end, dt : float
        The end and the step asked for (the step used is t_end / ceil(t_end / dt)).
    bounds : Bounds
        The stop rule's bounds.
    threads : int
        The robots are split over this many threads.

    Returns
    -------
    BatchResult
        As the NumPy scheme's; ``info["backend"]`` is ``"numba"``.
    """
    mod = load(loop)
    n, n_steps, h = step_grid(robots, t_end, dt)
    rob, law, dz = robot_arrays(loop, robots, mod.ARGS)
    Y0 = rob[0]
    dyn = loop.dynamic
    out = (np.zeros(n, dtype=np.int8), np.zeros(n, dtype=np.int8), np.full(n, float(t_end)),
           Y0.copy(), np.full(n, np.nan), np.full(n, np.nan), np.zeros(n),
           np.zeros(n) if dyn else np.full(n, np.nan), np.zeros(n, dtype=np.bool_))  # fmt: skip
    steps = (h, n_steps, dyn, bool(dyn and loop.model.lock_capable(loop.pp)))
    lims = (bounds.v_max, bounds.tau_max, bounds.accel_max)
    ny, nu = Y0.shape[1], dz[0].shape[0]

    def run(j: int, lo: int, hi: int) -> None:
        r = slice(lo, hi)
        # the kernel's buffers (it never allocates): Y, Yn, a stage's state, d, k1-k4 and
        # the next k1, and their torques
        buf = (*_empty(ny, ny, ny, nu), _empty(*[ny] * 5), _empty(*[nu] * 5))
        mod.rk4(tuple(a[r] for a in rob), law, dz, steps, lims, tuple(a[r] for a in out), buf)

    in_threads(n, threads, run)
    status, reason, t_stop, Yout, e_p0, ep_last, acc, max_tau, bad0 = out
    if bad0.any():  # skipped by the kernel: frozen at the start
        freeze0(bad0, status, reason, t_stop, ep_last, e_p0)
        Yout[bad0] = Y0[bad0]
    return batch_result(status, t_stop, Yout, e_p0, ep_last, acc, max_tau, h, n_steps,
                        1 + 4 * n_steps, {"backend": "numba"}, None, reason)  # fmt: skip


def integrate_smc(
    loop: Any,
    robots: Any,
    t_end: float,
    dt: float,
    dt_reach: float | None,
    bounds: Any,
    record: bool = False,
    threads: int = 1,
    interpreted: bool = False,
) -> Any:
    """:func:`bhq.engine.integrate.setvalued.integrate_smc` compiled (no progress callback and
    no deadline).

    Parameters
    ----------
    loop : Loop
        A set-valued loop the kernels take.
    robots : Robots
        The robots.
    t_end, dt : float
        The end and the macro step asked for.
    dt_reach : float or None
        The reaching substep asked for (None: none).
    bounds : Bounds
        The stop rule's bounds.
    record : bool
        Robot 0's every step, as the NumPy scheme records them (the robots then run in one
        thread).
    threads : int
        Without a record the robots are split over this many threads.
    interpreted : bool
        The same kernels run by CPython (backend ``"python"``; it raises ArithmeticError or
        ValueError where NumPy's rules give inf or nan).

    Returns
    -------
    BatchResult
        As the NumPy scheme's (its ``n_rhs`` counts robot-steps); ``info["backend"]``.
    """
    mod = load(loop, interpreted)
    n, n_steps, H = step_grid(robots, t_end, dt)
    cap = 2 * n_steps + 1024 if record else 0
    while True:
        grid = (n_steps, H, dt_reach)
        res, rec = _setvalued_run(mod, loop, robots, t_end, grid, bounds, cap,
                                  1 if record else threads)  # fmt: skip
        needed = int(rec[0][2])
        if not record or needed <= cap:
            break
        cap = needed  # the reaching substeps outnumbered the guess: once more, with room
    counts, rec_t, rec_Y, rec_tau = rec
    if interpreted:
        res.info["backend"] = "python"
    if record:
        k = int(counts[2])
        res.record = {
            "t": np.concatenate([np.array([0.0]), rec_t[:k]]),
            "Y": np.concatenate([np.asarray(robots.y0, dtype=float)[:1], rec_Y[:k]]),
            "tau": rec_tau[:k].copy(),
        }
    return res


def _setvalued_run(mod, loop, robots, t_end, grid, bounds, cap, threads):
    """One run of the set-valued kernel with a record of ``cap`` steps: (result, record)."""
    n_steps, H, dt_reach = grid
    n = robots.n
    n_sub = 1 if dt_reach is None else max(1, int(round(H / dt_reach)))
    hr = H / n_sub
    rob, law, dz = robot_arrays(loop, robots, mod.ARGS)
    Y0 = rob[0]
    with np.errstate(all="ignore"):
        e_p0 = loop.path(Y0[:, :2])[:, 0].copy()
    # frozen at the start after the kernel (bhq.engine.integrate.stop.freeze0)
    bad0 = ~(np.isfinite(e_p0) & np.isfinite(Y0).all(axis=1))
    by = setvalued_scheme(loop).get("smoothed_by")  # the boundary layer's width (0: sgn)
    width = dict(zip(loop.model.gains(loop.controller), loop.g, strict=True))[by] if by else 0.0
    res = (np.zeros(n, dtype=np.int8), np.zeros(n, dtype=np.int8), np.full(n, float(t_end)),
           Y0.copy(), e_p0.copy(), np.zeros(n), np.zeros(n))  # fmt: skip
    # counts per range, each in its own cache lines (threads writing to one line every
    # step would take turns for it)
    counts_of = np.zeros((parts(n, threads), 16), dtype=np.int64)
    ny, nu = Y0.shape[1], dz[0].shape[0]
    rec = (np.empty(cap), np.empty((cap, ny)), np.empty((cap, nu)))
    m = loop.model
    cfg = (float(width), bool(m.lock_capable(loop.pp)), m.n_q, m.n_v)
    lims = (bounds.v_max, bounds.tau_max, bounds.accel_max)
    steps = (H, n_steps, n_sub, hr)

    def run(j: int, lo: int, hi: int) -> None:
        r = slice(lo, hi)
        work = _empty(ny, nu, nu, 4, 1, ny, nu)  # y, d, d2, s and sgn, h, y_new, tau
        mod.setvalued(tuple(a[r] for a in rob), law, dz, steps, cfg, lims,
                      tuple(a[r] for a in res), (counts_of[j], *rec), work)  # fmt: skip

    _run_good(n, threads, run, Y0, bad0)
    status, reason, t_stop, Yout, ep_last, acc, max_tau = res
    if bad0.any():
        freeze0(bad0, status, reason, t_stop, ep_last, e_p0)
        Yout[bad0] = Y0[bad0]
    counts = counts_of[:, :3].sum(axis=0)
    info = {"dt_reach": hr, "n_sub": n_sub, "reaching_substeps": int(counts[1]),
            "backend": "numba"}  # fmt: skip
    out = batch_result(status, t_stop, Yout, e_p0, ep_last, acc, max_tau, H, n_steps,
                       int(counts[0]), info, None, reason)  # fmt: skip
    return out, (counts, *rec)


def _run_good(n: int, threads: int, run: Any, Y0: np.ndarray, bad0: np.ndarray) -> None:
    """``run`` over the robots, those off the path's domain at the start (``bad0``) never
    stepped: their rows run as a copy of a good one (their implicit solve is not asked to
    converge on NaN) and get their own start back (the caller freezes them there)."""
    if bad0.all():
        return
    if not bad0.any():
        in_threads(n, threads, run)
        return
    Y0_bad = Y0[bad0].copy()
    Y0[bad0] = Y0[np.flatnonzero(~bad0)[0]]
    in_threads(n, threads, run)
    Y0[bad0] = Y0_bad


def adaptive_solver(loop: Any, counter: dict, prime: Any = None) -> Any:
    """A :class:`bhq.engine.integrate.dop853.DOP853` whose steps and dense-output stages run
    compiled (the same arithmetic: the results equal the list solver's).

    Parameters
    ----------
    loop : Loop
        A loop the kernels take.
    counter : dict
        ``counter["n"]`` counts the evaluations of the loop.
    prime : callable, optional
        ``prime(t, y, column)``: given every accepted step's end and its output column (the
        run's checks read it instead of evaluating the loop again).

    Returns
    -------
    type
        A solver class with the list solver's signature (its ``fun`` is used only for the
        initial step).
    """
    mod = load(loop)
    n = loop.n_y
    one = Robots(loop.pp[None, :], np.zeros((1, n)), np.zeros(1), 1.0)
    (_, PP, DP, _), (g, pc), dz = robot_arrays(loop, one, mod.ARGS)
    args = ((PP[0], DP[0], g, pc), dz, 0.0, np.empty(loop.model.n_u))
    n_out = max(sl.stop for sl in loop.slices.values())
    dense = _dense_class(mod, n, n_out, args, counter)
    return _solver_class(mod, n, n_out, args, counter, prime, dense)


def _dense_class(mod: Any, n: int, n_out: int, args: tuple, counter: dict) -> type:
    ws, wd, wo = np.empty(n), np.empty(n), np.empty(n_out)

    class CompiledDense(DenseOutput):
        """The step's interpolant; its samples and their error estimate
        (:func:`bhq.engine.integrate.adaptive._estimate`) run compiled."""

        def checked(self, tt, t0, t1, rhs, rtol, atol):
            tt = np.ascontiguousarray(tt, dtype=float)
            S = np.empty((n, tt.size))
            est = mod.dop_sample(self.t_old, self.h, self.y_old, self.F, tt, S, t0, t1, rtol,
                                 atol, ws, wd, wo, *args)  # fmt: skip
            counter["n"] += 1
            return S, est

    return CompiledDense


def _solver_class(mod, n, n_out, args, counter, prime, dense) -> type:
    class CompiledDOP853(DOP853):
        def __init__(self, fun, t0, y0, t_bound, **kw) -> None:
            super().__init__(fun, t0, y0, t_bound, **kw)
            # Two stage buffers: the last step's (its dense output) and the next one's.
            self._K, self._Kd = np.empty((16, n)), np.empty((16, n))
            self._ya = np.array(self._y, dtype=float)
            self._ys, self._yn, self._out = np.empty(n), np.empty(n), np.empty(n_out)
            self._K[0] = self.f
            self._nfev = np.zeros(1, dtype=np.int64)

        def _step_impl(self):
            t = self.t
            min_step = 10 * abs(math.nextafter(t, self.direction * math.inf) - t)
            if not self.h_abs == self.h_abs:  # a NaN step (a non-finite rhs at the start)
                return False, "the step size is not a number (the right-hand side is not finite)"
            self._nfev[0] = 0
            ok, t_new, h, h_abs = mod.dop_step(
                t, self._ya, self.h_abs, min_step, self.max_step, self.t_bound, self.direction,
                self.rtol, self.atol, self._K, self._ys, self._yn, self._out, *args, self._nfev,
            )  # fmt: skip
            counter["n"] += int(self._nfev[0])
            if not ok:
                return False, "Required step size is less than spacing between numbers."
            self.h_previous = h
            self._y_old = self._ya
            self._ya = self._yn.copy()
            self.t, self.h_abs = t_new, h_abs
            self._y = self._ya.tolist()
            K = self._K
            self.f = K[12].tolist()
            if prime is not None:  # the step end's whole output column, for the run's checks
                prime(t_new, self._y, tuple(self._out.tolist()))
            self._K, self._Kd = self._Kd, K
            self._K[0] = K[12]
            return True, None

        def dense_output(self) -> Any:
            h, t_old = self.h_previous, self.t_old
            F = np.empty((7, n))
            mod.dop_dense(t_old, h, self._y_old, self._ya, self._Kd, self._ys, self._out, F,
                          *args)  # fmt: skip
            counter["n"] += 3
            return dense(t_old, self.t, self._y_old, F)

    return CompiledDOP853
