"""The optional compiled backend: numba (``pip install bhq[fast]``), cached on disk.

What is compiled
----------------
The generated scalar forms (the closed loop fused with its path, :mod:`bhq.engine.model.fusion`;
the path itself; ``singular_margin``; for the SMC ``smc_implicit``/``smc_advance`` and
``plant``) are plain ``math`` and arithmetic, and compile as they are in numba's nopython
mode.  Around them this module writes the drivers that :mod:`bhq.engine.integrate.batch` and
:mod:`bhq.engine.integrate.setvalued` run in NumPy, robot by robot:

* :func:`integrate_rk4` — the RK4 batch loop of :func:`bhq.engine.integrate.batch.integrate_rk4`;
* :func:`integrate_smc` — the set-valued implicit Euler of
  :func:`bhq.engine.integrate.setvalued.integrate_smc`, with its switch solve.

Each driver does the NumPy path's arithmetic in the same order on each robot's row (the
NumPy path is row-wise too), so the results agree with it to round-off (the tests ask for
1e-12 relative); a robot's result does not depend on the others in its chunk either.

Cache
-----
numba caches compiled code beside the source file it compiled, so the source is a file:
the text of the needed functions (cut from the generated module, or fused at run time for
a formula path) and the drivers, written once to ``<bhq cache>/numba/<sha256>.py``
(:func:`bhq.engine.model.load.cache_dir`), named by the hash of its text — a regenerated model
gives a new file, never a stale cache.  ``numba``'s own cache sits in its ``__pycache__``.

Choice
------
The setting ``backend`` (``auto`` | ``numpy`` | ``numba``): ``auto`` is numba where it is
installed and pays (a sweep; a single run only when asked), ``numpy`` never, ``numba``
always (an error if numba is not installed).  Without numba everything runs as before.

Interpreted
-----------
The same drivers' text also runs in CPython, numba's ``njit`` taken as the identity
(:func:`_module` with ``interpreted=True``, backend ``"python"``): for a batch of one a
step costs NumPy a few dozen array calls on rows of one, the driver a few scalar calls.
``auto`` uses it for a short ``bhq sim`` run of the set-valued SMC (3x faster than the
NumPy scheme, the same record bit for bit, tests/test_fast.py).  CPython raises where
NumPy's rules give inf or nan (a division by zero, ``math.sqrt`` of a negative number):
the caller then runs the NumPy scheme instead.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from bhq.errors import BhqError

__all__ = [
    "BACKENDS",
    "available",
    "resolve",
    "resolve_sim",
    "supported",
    "integrate_rk4",
    "integrate_smc",
    "driver_source",
]

#: Values of the setting ``backend``.
BACKENDS = ("auto", "numpy", "numba")

_AVAILABLE: bool | None = None


def available() -> bool:
    """Whether numba can be imported (it is imported only when a backend is resolved)."""
    global _AVAILABLE
    if _AVAILABLE is None:
        try:
            _AVAILABLE = importlib.util.find_spec("numba") is not None
        except (ImportError, ValueError):  # a broken or blocked installation
            _AVAILABLE = False
    return _AVAILABLE


def resolve(backend: str, *, batch: bool) -> str:
    """``"numpy"`` or ``"numba"`` for a setting value; ``batch``: a sweep (auto → numba).

    Raises
    ------
    BhqError
        ``numba`` asked for where it is not installed.
    """
    if backend not in BACKENDS:
        raise BhqError(f"backend {backend!r}: must be one of {', '.join(BACKENDS)}")
    if backend == "numpy":
        return "numpy"
    if backend == "numba":
        if not available():
            raise BhqError(
                "backend numba: numba is not installed; install the extra with "
                "pip install 'bhq[fast]' (or use --backend numpy)"
            )
        return "numba"
    return "numba" if batch and available() else "numpy"


def resolve_sim(cfg: Any, method: str, loop: Any) -> str:
    """The backend of one ``bhq sim`` run: compiled for ``numba``, and
    for ``auto`` where numba is installed and the run is long (``t_end`` at least
    ``backend_min_t``: numba's import and cache load cost about half a second): the
    set-valued scheme and DOP853 run compiled; SciPy's other solvers and loops the
    drivers do not take (:func:`supported`) never.  ``auto`` on a shorter set-valued run:
    ``"python"``, the drivers interpreted (see the module docstring)."""
    if method not in ("set-valued", "DOP853") or not supported(loop):
        if cfg.backend == "numba":
            resolve("numba", batch=True)  # installed? (one line if not)
        return "numpy"
    if cfg.backend == "auto":
        if cfg.t_end >= cfg.backend_min_t:
            return "numba" if available() else "numpy"
        return "python" if method == "set-valued" else "numpy"
    return resolve(cfg.backend, batch=True)


def supported(loop: Any) -> bool:
    """Whether the compiled drivers can run ``loop``: a closed loop (not the open loop, whose
    inputs are Python functions of t) on a single path, with a disturbance of the kinds
    none/sin/const."""
    from bhq.engine.model.loop import OPEN_LOOP

    # a loop fused with a single path (a path made of pieces, a trajectory or a goal feed
    # the generic loop from their discrete state, which the drivers do not carry)
    return (
        loop.controller != OPEN_LOOP
        and loop.fused is not None
        and loop.disturbance.kind in ("none", "sin", "const")
    )


# -- sources --------------------------------------------------------------------------------
_PARSED: dict[str, dict[str, str]] = {}


def _functions(text: str, names: set[str]) -> dict[str, str]:
    """The source of the top-level functions ``names`` of a module's text (parsed once)."""
    key = hashlib.sha256(text.encode()).hexdigest()
    table = _PARSED.get(key)
    if table is None:
        # Generated text: a top-level function runs from its "def" to the next line that
        # starts in column 0 (a line scan: ast.parse of a model module takes 0.4 s).
        lines = text.splitlines()
        table = _PARSED[key] = {}
        start = None
        for i, ln in enumerate([*lines, "#"]):
            if ln and not ln[0].isspace() and not ln.startswith(")"):
                if start is not None:
                    body = lines[start:i]
                    while body and not body[-1].strip():
                        body.pop()
                    name = body[0][4:].split("(", 1)[0]
                    table[name] = "\n".join(body)
                    start = None
                if ln.startswith("def "):
                    start = i
    out = {n: table[n] for n in sorted(names) if n in table}  # sorted: the text is stable
    missing = names - set(out)
    if missing:
        raise BhqError(f"the generated module has no {', '.join(sorted(missing))}")
    return out


def _path_source(path: Any) -> tuple[str, str]:
    """(name, text) of the path's scalar form."""
    if path.builtin:
        from bhq.generated import paths as gen

        name = f"{path.name.replace('-', '_')}_1"
        return name, _functions(Path(gen.__file__).read_text(encoding="utf-8"), {name})[name]
    from bhq.engine.ondemand import function_source

    text = function_source(path.function)
    name = f"{path.function.name}_1"
    return name, _functions(text, {name})[name]


def _loop_source(loop: Any, name: str) -> tuple[str, str]:
    """(name, text) of the scalar form of the generated loop ``name`` fused with the path."""
    from bhq.engine.model.fusion import fused, module_source

    f = fused(loop.model.module, name, loop.path)
    if f.source is not None:
        fname = f"{f.name}_1"
        return fname, _functions(f.source, {fname})[fname]
    if f.name == name:  # an old module without fused forms
        raise BhqError("the generated module has no fused loops; regenerate it")
    fname = f"{f.name}_1"
    return fname, _functions(module_source(loop.model.module), {fname})[fname]


def _call(fn: str, names: tuple[str, ...], y: str, extra: dict[str, str] | None = None) -> str:
    table = {"y": y, "d": "d", "g": "g", "pc": "pc", "pp": "ppi", "dP": "dPi", **(extra or {})}
    return f"{fn}({', '.join(table[n] for n in names)})"


_HELPERS = '''
NEAR_SINGULAR = {near!r}


@numba.njit(cache=True)
def _nmax(a, b):
    """max(a, b), NaN if either is NaN (numpy.maximum)."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@numba.njit(cache=True)
def _classify(nonfinite, vbad, taubad, accel, cross, mg):
    """(status, reason) of bhq.engine.integrate.batch.classify for one robot."""
    if not (nonfinite or vbad or taubad or accel or cross):
        return 0, 0
    near = abs(mg) < NEAR_SINGULAR
    reason = 0
    if accel and not near:
        reason = 4
    if taubad:
        reason = 3
    if vbad:
        reason = 2
    if (accel and near) or cross:
        reason = 5
    if nonfinite:
        reason = 1
    status = 2 if reason == 5 else (1 if reason > 0 else 0)
    return status, reason


@numba.njit(cache=True)
def _dist(t, dc, dA, dw, ampi, omega, d):
    """The loop's own disturbance plus a sin(omega t) of the robot (Robots.disturbance)."""
    s = math.sin(omega * t)
    own = dA * math.sin(dw * t)
    for k in range(d.shape[0]):
        d[k] = (dc[k] + own) + ampi * s
'''


def _rk4_text(loop: Any, rhs: str, path: str, margin: str) -> str:
    """The RK4 driver of :func:`bhq.engine.integrate.batch.integrate_rk4` for one loop (literal indices:
    the generated tuples may mix floats and integer constants)."""
    sl = loop.slices
    m = loop.model
    ny = loop.n_y
    kin = loop.kinematic
    a0, a1 = sl["a"].start, sl["a"].stop
    call = _call(rhs, loop._args, "y")
    ev = [
        "@numba.njit(cache=True)",
        "def _eval(y, ppi, dPi, g, pc, d, dy, tau):",
        '    """One stage: dy, tau; returns (|a|max (inf for nan), a == 0, |v|max)."""',
        f"    o = {call}",
    ]
    ev += [f"    dy[{k}] = o[{k}]" for k in range(ny)]
    if not kin:
        t0 = sl["tau"].start
        ev += [f"    tau[{k}] = o[{t0 + k}]" for k in range(m.n_u)]
    ev += ["    an = 0.0", "    rz = True"]
    for k in range(a0, a1):
        ev += [f"    an = _nmax(an, abs(o[{k}]))", f"    rz = rz and o[{k}] == 0.0"]
    ev += ["    if an != an:", "        an = math.inf", "    vn = 0.0"]
    if kin:
        v0 = sl["vc"].start
        ev += [f"    vn = _nmax(vn, abs(o[{v0 + k}]))" for k in range(2)]
    else:
        ev += [f"    vn = _nmax(vn, abs(y[{m.n_q + k}]))" for k in range(m.n_v)]
    ev += ["    return an, rz, vn"]
    nq = m.n_q
    body = f'''
@numba.njit(cache=True)
def _ep(y):
    return {path}(y[:2])[0]


@numba.njit(cache=True)
def _margin(y):
    return {margin}(y[:{nq}])[0]


@numba.njit(cache=True)
def _tmax(tau):
    r = 0.0
    for k in range(tau.shape[0]):
        r = _nmax(r, abs(tau[k]))
    return r


@numba.njit(cache=True)
def rk4(Y0, PP, DP, AMP, g, pc, dc, dA, dw, omega, h, n_steps, v_max, tau_max, accel_max,
        dyn, lock_on, status, reason, t_stop, Yout, e_p0, ep_last, acc, max_tau, bad0):
    """bhq.engine.integrate.batch.integrate_rk4, robot by robot (see there)."""
    n, ny = Y0.shape
    nu = dc.shape[0]
    d = np.empty(nu)
    k1 = np.empty(ny)
    k2 = np.empty(ny)
    k3 = np.empty(ny)
    k4 = np.empty(ny)
    k1n = np.empty(ny)
    ys = np.empty(ny)
    Y = np.empty(ny)
    Yn = np.empty(ny)
    tau1 = np.empty(nu)
    tau2 = np.empty(nu)
    tau3 = np.empty(nu)
    tau4 = np.empty(nu)
    tau1n = np.empty(nu)
    for i in range(n):
        ppi = PP[i]
        dPi = DP[i]
        ampi = AMP[i]
        for k in range(ny):
            Y[k] = Y0[i, k]
        _dist(0.0, dc, dA, dw, ampi, omega, d)
        an1, rz1, _ = _eval(Y, ppi, dPi, g, pc, d, k1, tau1)
        ep = _ep(Y)
        e_p0[i] = ep
        fin = True
        for k in range(ny):
            if not math.isfinite(k1[k]):
                fin = False
        if not fin:
            bad0[i] = True
            continue
        ep_prev = ep
        alive = True
        for j in range(n_steps):
            t = j * h
            if dyn:
                max_tau[i] = _nmax(max_tau[i], _tmax(tau1))
            for k in range(ny):
                ys[k] = Y[k] + (0.5 * h) * k1[k]
            _dist(t + 0.5 * h, dc, dA, dw, ampi, omega, d)
            an2, rz2, _ = _eval(ys, ppi, dPi, g, pc, d, k2, tau2)
            for k in range(ny):
                ys[k] = Y[k] + (0.5 * h) * k2[k]
            an3, rz3, _ = _eval(ys, ppi, dPi, g, pc, d, k3, tau3)
            for k in range(ny):
                ys[k] = Y[k] + h * k3[k]
            _dist(t + h, dc, dA, dw, ampi, omega, d)
            an4, rz4, _ = _eval(ys, ppi, dPi, g, pc, d, k4, tau4)
            nonfinite = False
            for k in range(ny):
                Yn[k] = Y[k] + (h / 6.0) * (((k1[k] + 2.0 * k2[k]) + 2.0 * k3[k]) + k4[k])
                if not math.isfinite(Yn[k]):
                    nonfinite = True
            t_new = (j + 1) * h
            _dist(t_new, dc, dA, dw, ampi, omega, d)
            an1n, rz1n, vn = _eval(Yn, ppi, dPi, g, pc, d, k1n, tau1n)
            epn = _ep(Yn)
            for k in range(ny):
                if not math.isfinite(k1n[k]):
                    nonfinite = True
            vbad = not (vn <= v_max)
            taubad = False
            accel = False
            cross = False
            mg = 1.0
            if dyn:
                taubad = (not (_tmax(tau2) <= tau_max)) or (not (_tmax(tau3) <= tau_max)) or (
                    not (_tmax(tau4) <= tau_max)) or (not (_tmax(tau1n) <= tau_max))
                if lock_on:
                    accel = (not (an1 <= accel_max)) or (not (an2 <= accel_max)) or (
                        not (an3 <= accel_max)) or (not (an4 <= accel_max)) or (
                        not (an1n <= accel_max))
                    mg = _margin(Yn)
                    cross = (mg > 0) != (_margin(Y) > 0)
                    cross = cross and not (rz1 and rz2 and rz3 and rz4 and rz1n)
            st, why = _classify(nonfinite, vbad, taubad, accel, cross, mg)
            if st != 0:
                status[i] = st
                reason[i] = why
                t_stop[i] = t
                for k in range(ny):
                    Yout[i, k] = Y[k]
                ep_last[i] = ep_prev
                alive = False
                break
            acc[i] += 0.5 * h * (ep_prev * ep_prev + epn * epn)
            for k in range(ny):
                Y[k] = Yn[k]
                k1[k] = k1n[k]
            for k in range(nu):
                tau1[k] = tau1n[k]
            an1, rz1, ep_prev = an1n, rz1n, epn
        if alive:
            for k in range(ny):
                Yout[i, k] = Y[k]
            ep_last[i] = ep_prev
            if dyn:
                max_tau[i] = _nmax(max_tau[i], _tmax(tau1))
'''
    return "\n".join(ev) + "\n\n" + body


def _smc_text(loop: Any, implicit: str, advance: str, path: str, margin: str, plant: str) -> str:
    """The set-valued driver of :func:`bhq.engine.integrate.setvalued.integrate_smc` (and its
    :class:`SMCStep` and :func:`solve_switch`) for one robot at a time."""
    m = loop.model
    ny, nq, nv = loop.n_y, m.n_q, m.n_v
    names = loop._args
    ci = _call(implicit, (*names, "h"), "y", {"h": "hv"})
    ca = _call(advance, (*names, "h", "sz"), "y", {"h": "hv", "sz": "sz"})
    nqv = nq + nv
    return f'''
@numba.njit(cache=True)
def _pattern(g00, g01, g10, g11, eta, c0, c1, w, m0, m1, sc):
    """One sign pattern of bhq.engine.integrate.setvalued.solve_switch for one robot."""
    a00, a01, a10, a11 = g00, g01, g10, g11
    e = eta
    b0, b1 = c0 - e * m0, c1 - e * m1
    if m0 == 0:
        a00, a10 = w * a00 + e, w * a10
    if m1 == 0:
        a01, a11 = w * a01, w * a11 + e
    det = a00 * a11 - a01 * a10
    x0 = (a11 * b0 - a01 * b1) / det
    x1 = (a00 * b1 - a10 * b0) / det
    if m0 == 0 and m1 == 0:
        viol = _nmax(abs(x0), abs(x1)) - 1.0
    else:
        v0 = abs(x0) - 1.0 if m0 == 0 else (w - m0 * x0) / sc
        v1 = abs(x1) - 1.0 if m1 == 0 else (w - m1 * x1) / sc
        viol = _nmax(v0, v1)
    if viol != viol:
        viol = math.inf
    return x0, x1, viol


_P0 = (1.0, -1.0, 0.0, 0.0, 1.0, 1.0, -1.0, -1.0)
_P1 = (0.0, 0.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0)


@numba.njit(cache=True)
def _switch_solve(g00, g01, g10, g11, eta, c0, c1, width):
    """bhq.engine.integrate.setvalued.solve_switch for one robot: s0, s1, z0, z1, inside."""
    x0, x1, best = _pattern(g00, g01, g10, g11, eta, c0, c1, width, 0.0, 0.0, 0.0)
    s0, s1, z0, z1 = width * x0, width * x1, x0, x1
    inside = True
    if best > 1e-13:
        a, b = abs(g00), abs(g11)
        mn = math.nan if (a != a or b != b) else (a if a <= b else b)
        sc = width + ((abs(c0) + abs(c1)) + eta) / mn
        for p in range(8):
            if not (best > 1e-13):
                break
            m0, m1 = _P0[p], _P1[p]
            y0, y1, viol = _pattern(g00, g01, g10, g11, eta, c0, c1, width, m0, m1, sc)
            if viol < best:
                best = viol
                s0 = width * y0 if m0 == 0 else y0
                s1 = width * y1 if m1 == 0 else y1
                z0 = y0 if m0 == 0 else m0
                z1 = y1 if m1 == 0 else m1
                inside = False
    return s0, s1, z0, z1, inside


@numba.njit(cache=True)
def _ep(y):
    return {path}(y[:2])[0]


@numba.njit(cache=True)
def _margin(y):
    return {margin}(y[:{nq}])[0]


@numba.njit(cache=True, inline="always")  # inlined in both of its calls: 15 % of a sweep
def _step(t, y, ep, ppi, dPi, ampi, g, pc, dc, dA, dw, omega, hh, width, lock, v_max, tau_max,
          accel_max, d, d2, sz, hv, yn, tau):
    """SMCStep for one robot from y (e_p there: ep, the last step's epn): fills yn and tau;
    returns (ep, epn, inside, status, reason)."""
    hv[0] = hh
    _dist(t, dc, dA, dw, ampi, omega, d)
    G = {ci}
    s0, s1, z0, z1, inside = _switch_solve(G[0], G[1], G[2], G[3], G[6], G[4], G[5], width)
    sz[0], sz[1], sz[2], sz[3] = s0, s1, z0, z1
    o = {ca}
    nonfinite = False
    for k in range({ny}):
        yn[k] = o[k]
        if not math.isfinite(yn[k]):
            nonfinite = True
    for k in range(tau.shape[0]):
        tau[k] = o[{ny} + k]
    epn = _ep(yn)
    if not math.isfinite(epn):
        nonfinite = True
    vm = 0.0
    for k in range({nq}, {nqv}):
        vm = _nmax(vm, abs(yn[k]))
    vbad = not (vm <= v_max)
    tm = 0.0
    for k in range(tau.shape[0]):
        tm = _nmax(tm, abs(tau[k]))
    taubad = not (tm <= tau_max)
    accel = False
    cross = False
    mg = 1.0
    if lock:
        _dist(t + hh, dc, dA, dw, ampi, omega, d2)
        a = {plant}(yn[:{nqv}], tau, d2, ppi)
        am = 0.0
        for k in range({nqv}, {nqv + nv}):
            am = _nmax(am, abs(a[k]))
        accel = not (am <= accel_max)
        mg = _margin(yn)
        cross = (mg > 0) != (_margin(y) > 0)
    st, why = _classify(nonfinite, vbad, taubad, accel, cross, mg)
    return ep, epn, inside, st, why, tm


@numba.njit(cache=True)
def smc(Y0, PP, DP, AMP, g, pc, dc, dA, dw, omega, H, n_steps, n_sub, hr, width, lock, v_max,
        tau_max, accel_max, status, reason, t_stop, Yout, ep_last, acc, max_tau, counts,
        rec_t, rec_Y, rec_tau):
    """bhq.engine.integrate.setvalued.integrate_smc, robot by robot (see there); robot 0's steps are
    recorded while rec_t has room (counts[2] counts them all)."""
    cap = rec_t.shape[0]
    n, ny = Y0.shape
    nu = dc.shape[0]
    d = np.empty(nu)
    d2 = np.empty(nu)
    sz = np.empty(4)
    hv = np.empty(1)
    y = np.empty(ny)
    yn = np.empty(ny)
    tau = np.empty(nu)
    for i in range(n):
        ppi = PP[i]
        dPi = DP[i]
        ampi = AMP[i]
        for k in range(ny):
            y[k] = Y0[i, k]
        epc = _ep(y)
        reach = True
        alive = True
        for j in range(n_steps):
            t = j * H
            if reach and n_sub > 1:
                # reaching: substeps until the robot lands, then the rest of the macro step
                for k in range(n_sub):
                    hk = hr
                    tk = t + k * hr
                    landed = False
                    for rep in range(2):
                        ep, epn, inside, st, why, tm = _step(
                            tk, y, epc, ppi, dPi, ampi, g, pc, dc, dA, dw, omega, hk, width,
                            lock, v_max, tau_max, accel_max, d, d2, sz, hv, yn, tau)
                        counts[0] += 1
                        if rep == 0:
                            counts[1] += 1
                        if st != 0:
                            status[i] = st
                            reason[i] = why
                            t_stop[i] = tk
                            alive = False
                            break
                        for q in range(ny):
                            y[q] = yn[q]
                        if i == 0 and cap > 0:
                            r = counts[2]
                            counts[2] += 1
                            if r < cap:
                                rec_t[r] = tk + hk
                                for q in range(ny):
                                    rec_Y[r, q] = yn[q]
                                for q in range(nu):
                                    rec_tau[r, q] = tau[q]
                        acc[i] += 0.5 * hk * (ep * ep + epn * epn)
                        ep_last[i] = epn
                        epc = epn
                        max_tau[i] = _nmax(max_tau[i], tm)
                        reach = not inside
                        if rep == 0 and not reach:
                            landed = True
                            if k + 1 < n_sub:
                                tk = t + (k + 1) * hr
                                hk = H - (k + 1) * hr
                                continue
                        break
                    if not alive or landed:
                        break
            else:
                ep, epn, inside, st, why, tm = _step(
                    t, y, epc, ppi, dPi, ampi, g, pc, dc, dA, dw, omega, H, width, lock, v_max,
                    tau_max, accel_max, d, d2, sz, hv, yn, tau)
                counts[0] += 1
                if st != 0:
                    status[i] = st
                    reason[i] = why
                    t_stop[i] = t
                    alive = False
                else:
                    for q in range(ny):
                        y[q] = yn[q]
                    if i == 0 and cap > 0:
                        r = counts[2]
                        counts[2] += 1
                        if r < cap:
                            rec_t[r] = t + H
                            for q in range(ny):
                                rec_Y[r, q] = yn[q]
                            for q in range(nu):
                                rec_tau[r, q] = tau[q]
                    acc[i] += 0.5 * H * (ep * ep + epn * epn)
                    ep_last[i] = epn
                    epc = epn
                    max_tau[i] = _nmax(max_tau[i], tm)
                    reach = not inside
            if not alive:
                break
        for k in range(ny):
            Yout[i, k] = y[k]
'''


def _dop853_text(loop: Any, rhs: str) -> str:
    """DOP853 of :mod:`bhq.engine.integrate.dop853` compiled: the same stages, sums in the same order
    (the same text generator's terms), the same error norm and step control."""
    from bhq.engine.integrate import dop853 as D

    ny = loop.n_y
    call = _call(rhs, loop._args, "y")
    n = D.N_STAGES

    def comb(row, upto):
        return " + ".join(f"{a!r} * K[{j}, i]" for j, a in enumerate(row[:upto]) if a != 0.0)

    L = [
        "@numba.njit(cache=True)",
        "def _fy(t, y, ppi, dPi, ampi, g, pc, dc, dA, dw, omega, d, dy, out):",
        '    """The loop at one state: dy, and the whole output column in out."""',
        "    _dist(t, dc, dA, dw, ampi, omega, d)",
        f"    o = {call}",
    ]
    n_out = max(sl.stop for sl in loop.slices.values())
    L += [f"    out[{k}] = o[{k}]" for k in range(n_out)]
    L += [f"    dy[{k}] = o[{k}]" for k in range(ny)]
    L += ["", "", "@numba.njit(cache=True)",
          "def dop_stages(t, y, h, K, ys, yn, out, ppi, dPi, ampi, g, pc, dc, dA, dw, omega, d):",
          '    """One DOP853 attempt: the stages into K, y_new into yn."""',
          "    n = y.shape[0]"]  # fmt: skip
    for st in range(1, n):
        L += ["    for i in range(n):", f"        ys[i] = y[i] + h * ({comb(D.A[st], st)})",
              f"    _fy(t + {D.C[st]!r} * h, ys, ppi, dPi, ampi, g, pc, dc, dA, dw, omega, d, "
              f"K[{st}], out)"]  # fmt: skip
    L += ["    for i in range(n):", f"        yn[i] = y[i] + h * ({comb(D.B, n)})",
          f"    _fy(t + h, yn, ppi, dPi, ampi, g, pc, dc, dA, dw, omega, d, K[{n}], out)"]  # fmt: skip
    e5 = " + ".join(f"{c!r} * K[{j}, i]" for j, c in enumerate(D.E5) if c != 0.0)
    e3 = " + ".join(f"{c!r} * K[{j}, i]" for j, c in enumerate(D.E3) if c != 0.0)
    L += ["", "", "@numba.njit(cache=True)", "def dop_err(K, h, y, yn, rtol, atol):",
          "    s5 = 0.0", "    s3 = 0.0", "    for i in range(y.shape[0]):",
          "        sc = atol + max(abs(y[i]), abs(yn[i])) * rtol",
          f"        a = ({e5}) / sc", f"        b = ({e3}) / sc", "        s5 += a * a",
          "        s3 += b * b", "    if s5 == 0.0 and s3 == 0.0:", "        return 0.0",
          "    return abs(h) * s5 / math.sqrt((s5 + 0.01 * s3) * y.shape[0])"]  # fmt: skip
    L += ["", "", "@numba.njit(cache=True)",
          "def dop_step(t, y, h_abs, min_step, max_step, t_bound, direction, rtol, atol, K, ys, "
          "yn, out, ppi, dPi, ampi, g, pc, dc, dA, dw, omega, d, nfev):",
          '    """bhq.engine.integrate.dop853.DOP853._step_impl: (ok, t_new, h, h_abs); K[0] = f on entry."""',
          "    if h_abs > max_step:", "        h_abs = max_step", "    elif h_abs < min_step:",
          "        h_abs = min_step", "    rejected = False", f"    exponent = -1.0 / {D.ERROR_ORDER + 1}.0",
          "    while True:", "        if not h_abs >= min_step:", "            return False, t, 0.0, h_abs",
          "        h = h_abs * direction", "        t_new = t + h",
          "        if direction * (t_new - t_bound) > 0:", "            t_new = t_bound",
          "        h = t_new - t", "        h_abs = abs(h)",
          "        dop_stages(t, y, h, K, ys, yn, out, ppi, dPi, ampi, g, pc, dc, dA, dw, omega, d)",
          f"        nfev[0] += {n}", "        err = dop_err(K, h, y, yn, rtol, atol)",
          "        if err < 1:",
          f"            factor = {D.MAX_FACTOR!r} if err == 0 else min({D.MAX_FACTOR!r}, "
          f"{D.SAFETY!r} * err**exponent)",
          "            if rejected:", "                factor = min(1.0, factor)",
          "            h_abs *= factor", "            return True, t_new, h, h_abs",
          f"        h_abs *= max({D.MIN_FACTOR!r}, {D.SAFETY!r} * err**exponent)",
          "        rejected = True"]  # fmt: skip
    L += ["", "", "@numba.njit(cache=True)",
          "def dop_extra(t, y, h, K, ys, out, ppi, dPi, ampi, g, pc, dc, dA, dw, omega, d):",
          "    n = y.shape[0]"]  # fmt: skip
    for st in range(n + 1, D.N_STAGES_EXTENDED):
        L += ["    for i in range(n):", f"        ys[i] = y[i] + h * ({comb(D.A[st], st)})",
              f"    _fy(t + {D.C[st]!r} * h, ys, ppi, dPi, ampi, g, pc, dc, dA, dw, omega, d, "
              f"K[{st}], out)"]  # fmt: skip
    L += _dense_lines(D.D, n)
    return "\n".join(L) + "\n"


def _dense_lines(D: Any, n: int) -> list[str]:
    """The dense output compiled: its coefficients F (SciPy's ``Dop853DenseOutput``, the
    sums written out from the tableau), samples by the nested form, and the interpolant's
    error estimate of :func:`bhq.engine.integrate.adaptive._estimate`."""
    A = "ppi, dPi, ampi, g, pc, dc, dA, dw, omega, d"
    L = ["", "", "@numba.njit(cache=True)",
         f"def dop_dense(t_old, h, y_old, y, K, ys, out, F, {A}):",
         '    """The three extra stages into K[13:16] and the 7 rows of F."""',
         f"    dop_extra(t_old, y_old, h, K, ys, out, {A})",
         "    for i in range(y.shape[0]):",
         "        delta = y[i] - y_old[i]", "        F[0, i] = delta",
         "        F[1, i] = h * K[0, i] - delta",
         f"        F[2, i] = 2 * delta - h * (K[{n}, i] + K[0, i])"]  # fmt: skip
    for r, row in enumerate(D):
        terms = " + ".join(f"{a!r} * K[{j}, i]" for j, a in enumerate(row) if a != 0.0)
        L.append(f"        F[{3 + r}, i] = h * ({terms})")
    L += ["", "", "@numba.njit(cache=True, inline=\"always\")", "def _interp(F, y_old, i, x):",
          "    u = 1.0 - x", "    p = F[5, i] + x * F[6, i]", "    p = F[4, i] + u * p",
          "    p = F[3, i] + x * p", "    p = F[2, i] + u * p", "    p = F[1, i] + x * p",
          "    p = F[0, i] + u * p", "    return y_old[i] + x * p",
          "", "", "@numba.njit(cache=True)",
          f"def dop_sample(t_old, h, y_old, F, tt, S, t0, t1, rtol, atol, ys, dy, out, {A}):",
          '    """Samples at tt into S (n, k); returns the estimate over [t0, t1]."""',
          "    n = y_old.shape[0]", "    for k in range(tt.shape[0]):",
          "        x = (tt[k] - t_old) / h", "        for i in range(n):",
          "            S[i, k] = _interp(F, y_old, i, x)", "    hh = t1 - t0", "    tm = t0 + 0.5 * hh",
          "    eps = hh * 1e-4", "    xm = (tm - t_old) / h", "    xa = (tm - eps - t_old) / h",
          "    xb = (tm + eps - t_old) / h", "    for i in range(n):",
          "        ys[i] = _interp(F, y_old, i, xm)",
          f"    _fy(tm, ys, {A}, dy, out)", "    s = 0.0", "    for i in range(n):",
          "        dp = (_interp(F, y_old, i, xb) - _interp(F, y_old, i, xa)) / (2 * eps)",
          "        v = hh * (dp - dy[i]) / (atol + rtol * abs(ys[i]))", "        s += v * v",
          "    return math.sqrt(s / n)"]  # fmt: skip
    return L


def driver_source(loop: Any) -> str:
    """The text of the compiled module for ``loop`` (its functions and drivers)."""
    from bhq.engine.integrate.stop import NEAR_SINGULAR
    from bhq.engine.model.fusion import module_source

    mod = loop.model.module
    mtext = module_source(mod)
    pname, ptext = _path_source(loop.path)
    parts = ['"""bhq compiled backend (bhq.engine.integrate.compiled): generated, do not edit."""', "",
             "import math", "", "import numba", "import numpy as np", ""]  # fmt: skip
    base = {"margin": "singular_margin_1"}
    smc = loop.controller == "smc"
    loops = {"rhs": f"rhs_{loop.controller}"}
    if smc:
        loops |= {"implicit": "smc_implicit", "advance": "smc_advance"}
        base["plant"] = "plant_1"
    names = {}
    texts = {pname: ptext}
    for key, nm in loops.items():
        fname, ftext = _loop_source(loop, nm)
        names[key] = fname
        texts[fname] = ftext
    gen = _functions(mtext, set(base.values()) | ({"_switch"} if "_switch(" in mtext else set()))
    texts |= gen
    for _name, text in texts.items():
        parts += ["", '@numba.njit(cache=True, inline="always")', text, ""]
    parts.append(_HELPERS.format(near=NEAR_SINGULAR))
    parts.append(_rk4_text(loop, names["rhs"], pname, base["margin"]))
    parts.append(_dop853_text(loop, names["rhs"]))
    if smc:
        parts.append(
            _smc_text(
                loop, names["implicit"], names["advance"], pname, base["margin"], base["plant"]
            )  # fmt: skip
        )
    # NumPy's floating-point rules (inf/nan, no ZeroDivisionError), as the NumPy path.
    text = "\n".join(parts) + "\n"
    # nogil: a step check runs its pilot robots in threads (_in_threads).
    return text.replace(
        "@numba.njit(cache=True", '@numba.njit(cache=True, nogil=True, error_model="numpy"'
    )


_MODULES: dict[str, ModuleType] = {}


class _Identity:
    """numba as far as the drivers' text uses it (``njit``), doing nothing: the text run
    by CPython."""

    @staticmethod
    def njit(*args: Any, **_kw: Any) -> Any:
        return args[0] if args and callable(args[0]) else (lambda f: f)


_SAFE_CACHE_FILE: type | None = None


def _safe_cache_file() -> type | None:
    """numba's per-function cache file (index ``.nbi`` + data ``.nbc``) that treats a file
    it cannot read back as absent: the damaged files of that function are removed and the
    function is compiled again (and cached anew).  None where numba's layout differs.

    Why: numba unpickles its index and data files without a guard, so a truncated or
    overwritten file (a full disk, a killed writer) gives an ``EOFError`` or an
    ``UnpicklingError`` at the function's first call, on every later run."""
    global _SAFE_CACHE_FILE
    if _SAFE_CACHE_FILE is not None:
        return _SAFE_CACHE_FILE
    try:
        from numba.core.caching import IndexDataCacheFile
    except ImportError:  # pragma: no cover - another numba layout: its own behaviour
        return None

    class SafeIndexDataCacheFile(IndexDataCacheFile):
        def _drop(self) -> None:
            """Remove this function's index and data files (another process may be doing
            the same: a file already gone is fine)."""
            import glob

            base = self._index_name[: -len(".nbi")]
            paths = [self._index_path, *glob.glob(os.path.join(
                glob.escape(self._cache_path), glob.escape(base) + ".*.nbc"))]  # fmt: skip
            for path in paths:
                try:
                    os.unlink(path)
                except OSError:
                    pass

        def _load_index(self) -> dict:
            try:
                return super()._load_index()
            except (KeyboardInterrupt, MemoryError):
                raise
            except Exception:  # damaged: dropped, rebuilt by the next compilation
                self._drop()
                return {}

        def _load_data(self, name: str) -> Any:
            try:
                return super()._load_data(name)
            except OSError:
                raise
            except (KeyboardInterrupt, MemoryError):
                raise
            except Exception as exc:
                self._drop()
                # load() takes an OSError for a missing entry: the function is compiled
                raise OSError(f"damaged numba cache file {name}") from exc

    _SAFE_CACHE_FILE = SafeIndexDataCacheFile
    return _SAFE_CACHE_FILE


def _guard_cache(mod: ModuleType) -> None:
    """Make every cached numba function of ``mod`` rebuild a damaged cache entry instead of
    failing (:func:`_safe_cache_file`); nothing is read or compiled here."""
    cls = _safe_cache_file()
    if cls is None:
        return
    base = cls.__mro__[1]
    for obj in list(vars(mod).values()):
        cache_file = getattr(getattr(obj, "_cache", None), "_cache_file", None)
        if type(cache_file) is base:
            cache_file.__class__ = cls


def _module(loop: Any, interpreted: bool = False) -> ModuleType:
    """The compiled module for ``loop``: written to the cache once, imported once per
    process; ``interpreted``: the same text executed by CPython (nothing written)."""
    attr = "_interpreted" if interpreted else "_compiled"
    hit = getattr(loop, attr, None)
    if hit is not None:
        return hit
    text = driver_source(loop)
    digest = hashlib.sha256(text.encode()).hexdigest()[:20]
    if interpreted:
        mod = _MODULES.get("py" + digest)
        if mod is None:
            mod = ModuleType(f"_bhq_python_{digest}")
            mod.numba = _Identity
            code = text.replace("\nimport numba\n", "\n", 1)
            exec(compile(code, f"<bhq drivers {digest}>", "exec"), mod.__dict__)
            _MODULES["py" + digest] = mod
        setattr(loop, attr, mod)
        return mod
    mod = _MODULES.get(digest)
    if mod is None:
        from bhq.engine.model.load import cache_dir

        folder = cache_dir() / "numba"
        target = folder / f"bhq_{digest}.py"
        try:
            folder.mkdir(parents=True, exist_ok=True)
            if not target.is_file() or target.read_text(encoding="utf-8") != text:
                tmp = folder / f".{target.name}.{os.getpid()}.tmp"
                tmp.write_text(text, encoding="utf-8")
                os.replace(tmp, target)
        except OSError as exc:
            raise BhqError(
                f"cannot write the compiled cache {folder}: {exc.strerror or exc}"
            ) from None
        name = f"_bhq_numba_{digest}"
        spec = importlib.util.spec_from_file_location(name, target)
        mod = importlib.util.module_from_spec(spec)
        # numba's cache rebuilds a function's environment by importing its module by name.
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
        _guard_cache(mod)
        _MODULES[digest] = mod
    loop._compiled = mod
    return mod


def _common(loop: Any, robots: Any):
    m = loop.model
    n = robots.n
    dist = loop.disturbance
    nu = m.n_u
    if dist.kind == "sin":
        dc, dA, dw = np.zeros(nu), float(dist.values[0]), float(dist.values[1])
    elif dist.kind == "const":
        vals = dist.channels(nu)(0.0)
        dc, dA, dw = np.asarray(vals, dtype=float), 0.0, 0.0
    else:
        dc, dA, dw = np.zeros(nu), 0.0, 0.0
    PP = np.ascontiguousarray(robots.pp, dtype=float)
    if "dP" in loop._args:
        DP = np.ascontiguousarray((m.P(loop.pc) - m.P(PP)).reshape(n, -1), dtype=float)
    else:
        DP = np.zeros((n, 1))
    Y0 = np.ascontiguousarray(robots.y0, dtype=float)
    AMP = np.ascontiguousarray(robots.amp, dtype=float)
    g = np.asarray(loop.g, dtype=float)
    return Y0, PP, DP, AMP, g, loop.pc.astype(float), dc, dA, dw, float(robots.omega)


def _in_threads(n: int, threads: int, run: Any) -> None:
    """``run(j, lo, hi)`` over ``parts(n, threads)`` contiguous ranges j of the n robots, at
    once in threads.  The drivers release the GIL and each robot's row is computed on its
    own, so the results do not depend on the split (a step check's few pilot robots would
    otherwise leave all cores but one idle)."""
    k = parts(n, threads)
    if k == 1:
        run(0, 0, n)
        return
    cuts = [n * j // k for j in range(k + 1)]
    ex = _thread_pool(k)
    for f in [ex.submit(run, j, cuts[j], cuts[j + 1]) for j in range(k)]:
        f.result()


_POOL: dict[tuple[int, int], Any] = {}


def _thread_pool(k: int) -> Any:
    """A pool of k threads kept for the process (a step check calls it a dozen times); one
    per process id, since a forked child has the pool's object but not its threads."""
    key = (os.getpid(), k)
    ex = _POOL.get(key)
    if ex is None:
        from concurrent.futures import ThreadPoolExecutor

        ex = _POOL[key] = ThreadPoolExecutor(k, thread_name_prefix="bhq-pilots")
    return ex


def parts(n: int, threads: int) -> int:
    """How many ranges :func:`_in_threads` cuts n robots into: one per thread (at most n)."""
    return 1 if threads <= 1 or n <= 1 else min(n, int(threads))


def integrate_rk4(
    loop: Any, robots: Any, t_end: float, dt: float, bounds: Any, threads: int = 1
) -> Any:
    """:func:`bhq.engine.integrate.batch.integrate_rk4` compiled (no progress, no record), the robots
    split over ``threads`` threads."""
    from bhq.engine.integrate.robots import batch_result, step_grid

    mod = _module(loop)
    n, n_steps, h = step_grid(robots, t_end, dt)
    Y0, PP, DP, AMP, g, pc, dc, dA, dw, om = _common(loop, robots)
    status = np.zeros(n, dtype=np.int8)
    reason = np.zeros(n, dtype=np.int8)
    t_stop = np.full(n, float(t_end))
    Yout = Y0.copy()
    e_p0 = np.full(n, np.nan)
    ep_last = np.full(n, np.nan)
    acc = np.zeros(n)
    dyn = loop.dynamic
    max_tau = np.zeros(n) if dyn else np.full(n, np.nan)
    bad0 = np.zeros(n, dtype=np.bool_)
    lock_on = dyn and loop.model.lock_capable(loop.pp)

    def run(j: int, lo: int, hi: int) -> None:
        r = slice(lo, hi)
        mod.rk4(Y0[r], PP[r], DP[r], AMP[r], g, pc, dc, dA, dw, om, h, n_steps, bounds.v_max,
                bounds.tau_max, bounds.accel_max, dyn, lock_on, status[r], reason[r], t_stop[r],
                Yout[r], e_p0[r], ep_last[r], acc[r], max_tau[r], bad0[r])  # fmt: skip

    _in_threads(n, threads, run)
    if (
        bad0.any()
    ):  # skipped by the driver: frozen at the start (bhq.engine.integrate.batch.freeze0)
        from bhq.engine.integrate.stop import freeze0

        freeze0(bad0, status, reason, t_stop, ep_last, e_p0)
        Yout[bad0] = Y0[bad0]
    n_rhs = 1 + 4 * n_steps
    return batch_result(status, t_stop, Yout, e_p0, ep_last, acc, max_tau, h, n_steps, n_rhs,
                   {"backend": "numba"}, None, reason)  # fmt: skip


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
    """:func:`bhq.engine.integrate.setvalued.integrate_smc` compiled (no progress callback and no
    deadline; ``record``: robot 0's every step, as the NumPy scheme records them; without
    a record the robots are split over ``threads`` threads).  ``interpreted``: the same
    driver run by CPython (backend ``"python"``; it raises ArithmeticError or ValueError
    where NumPy's rules give inf or nan)."""
    from bhq.engine.integrate.robots import step_grid

    mod = _module(loop, interpreted)
    n, n_steps, H = step_grid(robots, t_end, dt)
    cap = 2 * n_steps + 1024 if record else 0
    while True:
        out = _smc_run(mod, loop, robots, t_end, n_steps, H, dt_reach, bounds, cap,
                       1 if record else threads)  # fmt: skip
        needed = int(out[-1][2])
        if not record or needed <= cap:
            break
        cap = needed  # the reaching substeps outnumbered the guess: once more, with room
    res, rec_t, rec_Y, rec_tau, counts = out
    if interpreted:
        res.info["backend"] = "python"
    if record:
        k = int(counts[2])
        t0 = np.array([0.0])
        res.record = {
            "t": np.concatenate([t0, rec_t[:k]]),
            "Y": np.concatenate([np.asarray(robots.y0, dtype=float)[:1], rec_Y[:k]]),
            "tau": rec_tau[:k].copy(),
        }
    return res


def _smc_run(mod, loop, robots, t_end, n_steps, H, dt_reach, bounds, cap, threads):
    from bhq.engine.integrate.robots import batch_result

    n = robots.n
    n_sub = 1 if dt_reach is None else max(1, int(round(H / dt_reach)))
    hr = H / n_sub
    Y0, PP, DP, AMP, g, pc, dc, dA, dw, om = _common(loop, robots)
    with np.errstate(all="ignore"):
        e_p0 = loop.path(Y0[:, :2])[:, 0].copy()
    # frozen at the start after the driver (batch.freeze0)
    bad0 = ~(np.isfinite(e_p0) & np.isfinite(Y0).all(axis=1))
    gi = dict(zip(loop.model.gains("smc"), loop.g, strict=True))
    status = np.zeros(n, dtype=np.int8)
    reason = np.zeros(n, dtype=np.int8)
    t_stop = np.full(n, float(t_end))
    Yout = Y0.copy()
    ep_last = e_p0.copy()
    acc = np.zeros(n)
    max_tau = np.zeros(n)
    # counts per range, each in its own cache lines (threads writing to one line every
    # step would take turns for it)
    counts_of = np.zeros((parts(n, threads), 16), dtype=np.int64)
    lock = loop.model.lock_capable(loop.pp)
    ny, nu = Y0.shape[1], dc.shape[0]
    rec_t, rec_Y, rec_tau = np.empty(cap), np.empty((cap, ny)), np.empty((cap, nu))
    width = float(gi["width"])

    def run(j: int, lo: int, hi: int) -> None:
        r = slice(lo, hi)
        mod.smc(Y0[r], PP[r], DP[r], AMP[r], g, pc, dc, dA, dw, om, H, n_steps, n_sub, hr, width,
                lock, bounds.v_max, bounds.tau_max, bounds.accel_max, status[r], reason[r],
                t_stop[r], Yout[r], ep_last[r], acc[r], max_tau[r], counts_of[j], rec_t, rec_Y,
                rec_tau)  # fmt: skip

    if bad0.any():
        # A robot off the path's domain at the start never enters the driver (its implicit
        # solve is not asked to converge on NaN): its row runs as a copy of a good one and
        # is then frozen at the start (bhq.engine.integrate.batch.freeze0).
        good = np.flatnonzero(~bad0)
        Y0_bad = Y0[bad0].copy()
        if good.size:
            Y0[bad0] = Y0[good[0]]
    if not bad0.all():
        _in_threads(n, threads, run)
    if bad0.any():
        from bhq.engine.integrate.stop import freeze0

        freeze0(bad0, status, reason, t_stop, ep_last, e_p0)
        Y0[bad0] = Y0_bad
        Yout[bad0] = Y0_bad
    counts = counts_of[:, :3].sum(axis=0)
    info = {"dt_reach": hr, "n_sub": n_sub, "reaching_substeps": int(counts[1]),
            "backend": "numba"}  # fmt: skip
    res = batch_result(status, t_stop, Yout, e_p0, ep_last, acc, max_tau, H, n_steps,
                  int(counts[0]), info, None, reason)  # fmt: skip
    return res, rec_t, rec_Y, rec_tau, counts


def adaptive_solver(loop: Any, counter: dict, prime: Any = None) -> Any:
    """A :class:`bhq.engine.integrate.dop853.DOP853` whose steps and dense-output stages run compiled
    (the same arithmetic: the results equal the list solver's); a factory with the list
    solver's signature (its ``fun`` is used only for the initial step)."""
    from bhq.engine.integrate.dop853 import DOP853 as Base
    from bhq.engine.integrate.dop853 import DenseOutput

    mod = _module(loop)
    n = loop.n_y
    Y0 = np.zeros((1, n))
    from bhq.engine.integrate.robots import Robots

    _, PP, DP, AMP, g, pc, dc, dA, dw, om = _common(
        loop, Robots(loop.pp[None, :], Y0, np.zeros(1), 1.0)
    )
    args = (PP[0], DP[0], 0.0, g, pc, dc, dA, dw, om, np.empty(loop.model.n_u))
    n_out = max(sl.stop for sl in loop.slices.values())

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

    ws, wd, wo = np.empty(n), np.empty(n), np.empty(n_out)

    class CompiledDOP853(Base):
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
            return CompiledDense(t_old, self.t, self._y_old, F)

    return CompiledDOP853
