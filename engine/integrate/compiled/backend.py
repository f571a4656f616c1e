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
from typing import Any

from bhq.engine.model.loop import OPEN_LOOP
from bhq.engine.model.schemes import SET_VALUED
from bhq.errors import BhqError

__all__ = ["BACKENDS", "COMPILED_METHODS", "SIM_METHODS", "available", "resolve", "supported",
           "choose_backend"]  # fmt: skip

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
                return "python" if method == SET_VALUED and not progress else "numpy"
            b = "numba" if available() else "numpy"
        else:
            b = resolve(setting, batch=True)
    if b == "numpy" or not compiled or progress or (record and method == "RK4"):
        return "numpy"
    return b
