"""Which arithmetic a job runs on: the NumPy engine, the compiled kernels (numba) or the
kernels interpreted by CPython — decided once, at the top of a job (a ``bhq sim`` run, a
sweep's chunk or step check), and passed down.

The setting ``backend`` (``auto`` | ``numpy`` | ``numba``): ``auto`` is numba where it is
installed and pays (a sweep; a single run only when it is long), ``numpy`` never,
``numba`` always (an error if numba is not installed).  Without numba everything runs as
before.  numba is imported only when compiled code is loaded
(:func:`bhq.engine.integrate.compiled.source.load`).
"""

from __future__ import annotations

import importlib.util
import time
from typing import Any

from bhq.engine.model.loop import OPEN_LOOP
from bhq.engine.model.schemes import SET_VALUED
from bhq.errors import BhqError

__all__ = ["BACKENDS", "COMPILED_METHODS", "SIM_METHODS", "available", "resolve", "supported",
           "choose_backend", "interpreted_fits", "compiled_fits", "COMPILED_MAX_STEPS",
           "INTERPRETED_MAX_STEPS", "INTERPRETED_MARGIN"]  # fmt: skip

#: Values of the setting ``backend``.
BACKENDS = ("auto", "numpy", "numba")

#: The schemes the kernels compute (:mod:`bhq.engine.integrate.compiled.kernels_rk4`,
#: ``kernels_setvalued`` and ``kernels_dop853``); any other method runs on NumPy.
COMPILED_METHODS = ("RK4", SET_VALUED, "DOP853")
#: Those of a single run (its adaptive solver or the set-valued scheme).
SIM_METHODS = (SET_VALUED, "DOP853")

_AVAILABLE: bool | None = None


def available() -> bool:
    """Whether numba can be imported (it is imported only when compiled code is loaded).

    Returns
    -------
    bool
        numba is installed.
    """
    global _AVAILABLE
    if _AVAILABLE is None:
        try:
            _AVAILABLE = importlib.util.find_spec("numba") is not None
        except (ImportError, ValueError):  # a broken or blocked installation
            _AVAILABLE = False
    return _AVAILABLE


def resolve(backend: str, *, batch: bool) -> str:
    """``"numpy"`` or ``"numba"`` for a value of the setting.

    Parameters
    ----------
    backend : str
        ``auto``, ``numpy`` or ``numba``.
    batch : bool
        A sweep: ``auto`` is numba where it is installed.

    Returns
    -------
    str
        ``"numpy"`` or ``"numba"``.

    Raises
    ------
    BhqError
        An unknown value, or ``numba`` asked for where it is not installed.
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


def supported(loop: Any) -> bool:
    """Whether the kernels can run ``loop``: a closed loop (not the open loop, whose inputs
    are Python functions of t) fused with a single path (a path made of pieces, a trajectory
    or a goal feed the generic loop from their discrete state, which the kernels do not
    carry), with a disturbance of the kinds none/sin/const.

    Parameters
    ----------
    loop : Loop
        The closed loop.

    Returns
    -------
    bool
        The compiled (and interpreted) kernels take it.
    """
    return (
        loop.controller != OPEN_LOOP
        and loop.fused is not None
        and loop.disturbance.kind in ("none", "sin", "const")
    )


#: The longest run (macro steps) given to the compiled driver under a wall-clock deadline:
#: about 5 s of compiled work for one robot (measured 0.5 us a macro step with the record,
#: model paper, circle, 300 s), far within any sensible time limit; a longer run goes to the
#: NumPy scheme, which stops at the deadline.
COMPILED_MAX_STEPS = 1e7

#: The interpreted driver (backend "python"), which cannot look at the clock either, takes
#: runs of at most this many macro steps (measured 30 µs each: about 3 s) that end at least
#: INTERPRETED_MARGIN seconds before a deadline.
INTERPRETED_MAX_STEPS = 1e5
INTERPRETED_MARGIN = 30.0


def interpreted_fits(deadline: float | None, n_steps: float) -> bool:
    """Whether an interpreted run of ``n_steps`` macro steps ends well within ``deadline``.

    Parameters
    ----------
    deadline : float or None
        A ``time.monotonic()`` value (None: none).
    n_steps : float
        The run's macro steps.

    Returns
    -------
    bool
        At most :data:`INTERPRETED_MAX_STEPS` steps, ending :data:`INTERPRETED_MARGIN` s
        before the deadline.
    """
    if n_steps > INTERPRETED_MAX_STEPS:
        return False
    return deadline is None or deadline - time.monotonic() > INTERPRETED_MARGIN


def compiled_fits(deadline: float | None, n_steps: float) -> bool:
    """Whether a compiled run of ``n_steps`` macro steps ends well within ``deadline``: the
    kernels cannot look at the clock.

    Parameters
    ----------
    deadline : float or None
        A ``time.monotonic()`` value (None: none).
    n_steps : float
        The run's macro steps.

    Returns
    -------
    bool
        No deadline, or at most :data:`COMPILED_MAX_STEPS` steps.
    """
    return deadline is None or n_steps <= COMPILED_MAX_STEPS


def choose_backend(
    loop: Any,
    setting: str,
    *,
    sweep: bool,
    method: str,
    t_end: float,
    min_t: float,
    progress: bool,
    record: bool,
    deadline: float | None = None,
    steps: float = 0.0,
) -> str:
    """The backend of one job, decided once.

    A sweep (its chunks and step check): numba where :func:`resolve` says so and the kernels
    take the loop.  A single run: the set-valued scheme and DOP853 run compiled for
    ``numba``, and for ``auto`` where numba is installed and the run is long (``t_end`` at
    least ``min_t``: numba's import and cache load cost about half a second); ``auto`` on a
    shorter set-valued run is ``"python"``, the kernels interpreted.  SciPy's other solvers,
    and loops the kernels do not take, run on NumPy; so does a job that shows its progress
    step by step, or records every RK4 step (the kernels report at the end; the set-valued
    kernel records a batch of one).

    Parameters
    ----------
    loop : Loop
        The closed (or open) loop.
    setting : str
        The setting ``backend``.
    sweep : bool
        A sweep's job (else one ``bhq sim`` run).
    method : str
        The scheme: ``"RK4"``, ``"set-valued"``, ``"DOP853"`` or another solver's name (a
        sweep: its batch scheme's, :attr:`bhq.engine.integrate.schemes.Scheme.method`).
    t_end : float
        The simulated time, s.
    min_t : float
        The setting ``backend_min_t``, s.
    progress : bool
        Progress is shown after every step.
    record : bool
        Every step is recorded.
    deadline : float or None
        A single run's wall-clock deadline (``time.monotonic()``; None: none).  The kernels
        cannot look at the clock: under a deadline the set-valued scheme runs compiled only
        for :func:`compiled_fits` and interpreted only for :func:`interpreted_fits`, else on
        NumPy (which stops at the deadline).
    steps : float
        The set-valued scheme's macro steps, t_end / step (for the deadline's rules).

    Returns
    -------
    str
        ``"numpy"``, ``"numba"`` or ``"python"``.

    Raises
    ------
    BhqError
        ``numba`` asked for where it is not installed (or an unknown setting in a sweep).
    """
    if sweep:
        b = resolve(setting, batch=True)
        compiled = method in COMPILED_METHODS and supported(loop)
    else:
        compiled = method in SIM_METHODS and supported(loop)
        if not compiled:
            if setting == "numba":
                resolve(setting, batch=True)  # installed? (one line if not)
            return "numpy"
        if setting == "auto":
            if t_end < min_t:
                if method != SET_VALUED or progress:
                    return "numpy"
                # the interpreted kernel cannot look at the clock: only runs well within it
                return "python" if interpreted_fits(deadline, steps) else "numpy"
            b = "numba" if available() else "numpy"
        else:
            b = resolve(setting, batch=True)
    if b == "numpy" or not compiled or progress or (record and method == "RK4"):
        return "numpy"
    if b == "numba" and method == SET_VALUED and not compiled_fits(deadline, steps):
        return "numpy"
    return b
