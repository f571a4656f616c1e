"""Every setting of a run, in one place: name, default, unit, validation and help.

The command line (``bhq sim``, ``bhq sweep``, ``bhq paper``), TOML files, the sweep and
the paper's scenarios all read :data:`SETTINGS`: the run's own settings (below) and each
law's, which the law declares with itself and ``bhq generate`` writes into
:mod:`bhq.generated.controllers` (``SETTINGS`` rows and ``GAIN_SOURCES``), so that this module
names no law.  :class:`SimConfig` holds one typed field per setting (a test keeps the two
in step).  Model parameters are not settings: their names, defaults and units come from the
generated module (``PARAMETERS``); a run sets them by name in two maps, ``param``
(controller and plant) and ``plant`` (plant only: a model error).

Precedence: defaults < ``--config FILE`` (TOML) < command-line options.  A TOML file
holds the keys at top level and the parameter maps as tables::

    path = "circle"
    controller = "pd"
    t_end = 30.0
    Kv = [5.0, 5.0]
    [param]
    m = 2.0
    [plant]
    m = 2.4

A model may carry its own defaults of some settings (its generated ``RUN_DEFAULTS``, e.g.
``bhq1``'s forward rate C): :func:`with_model_defaults` puts them, once the model is
loaded, in every setting the user did not set, so the precedence is: the table's defaults
< the model's < ``--config FILE`` < options.  What the user set is what
:attr:`SimConfig.explicit` names (:func:`merge`, :func:`load_toml`, the command line and
``SimConfig(NAME=...)`` fill it) or any value other than the table's.

An unknown key is an error that lists the valid keys (a misspelled key must not be
silently ignored: the run would use the default the user meant to change).  Defaults
are the paper's (Section 5; docs/derivation.md §6): C = 0.05 rad/s, k = 1 1/s (Eq. 23),
K_v = diag(5, 5), K_τ = diag(10, 20) (Eqs. 28-29); the SMC's of Eq. (66) (§5).

The integrator of a run comes from what its law asks for (the generated ``SCHEMES``,
:mod:`bhq.engine.model.schemes`): :func:`resolve_method` and the checks of
:func:`validate` read the scheme, never the controller's name.
"""

from __future__ import annotations

import functools
import importlib
import math
from collections.abc import Callable, Mapping
from dataclasses import InitVar, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from bhq.engine.model.schemes import check_method, resolve_scheme, set_valued_laws
from bhq.errors import BhqError
from bhq.generated import controllers as laws

__all__ = [
    "Setting",
    "SETTINGS",
    "SimConfig",
    "TORQUE_MODES",
    "METHODS",
    "CHECKS",
    "settings_for",
    "load_toml",
    "merge",
    "with_model_defaults",
    "pinned",
    "validate",
    "valid_keys",
    "to_toml",
    "gain_vector",
    "gain_value",
    "law_scheme",
    "resolve_method",
    "check_run_method",
    "smoothing_setting",
    "smoothing_option",
    "path_from_tables",
    "usable_cores",
    "slope_angle",
    "floor_parameters",
]

#: ``torque``: the first-order torque filter of Eq. (29) or τ = τ_c.
TORQUE_MODES = ("filter", "direct")
#: ``method``: ``auto`` takes what the law asks for (:func:`resolve_method`); ``set-valued``
#: is the implicit scheme of a set-valued law's exact sgn (:mod:`bhq.engine.integrate.setvalued`).
METHODS = ("auto", "RK45", "DOP853", "RK23", "Radau", "BDF", "LSODA", "set-valued")

Check = Callable[[Any], str | None]


# -- validators (each returns an error text or None) ----------------------------------------
def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def positive(x: Any) -> str | None:
    """A positive finite number.

    Parameters
    ----------
    x : object
        The value.

    Returns
    -------
    str or None
        The error text, or None if ``x`` passes.
    """
    return None if _finite(x) and x > 0 else "must be a positive finite number"


def nonneg(x: Any) -> str | None:
    """A finite number >= 0.

    Parameters
    ----------
    x : object
        The value.

    Returns
    -------
    str or None
        The error text, or None if ``x`` passes.
    """
    return None if _finite(x) and x >= 0 else "must be a finite number >= 0"


def finite(x: Any) -> str | None:
    """A finite number.

    Parameters
    ----------
    x : object
        The value.

    Returns
    -------
    str or None
        The error text, or None if ``x`` passes.
    """
    return None if _finite(x) else "must be a finite number"


def positive_all(x: Any) -> str | None:
    """Positive finite numbers.

    Parameters
    ----------
    x : iterable
        The values.

    Returns
    -------
    str or None
        The error text, or None if every value passes.
    """
    return None if all(_finite(v) and v > 0 for v in x) else "must be positive finite numbers"


def finite_all(x: Any) -> str | None:
    """Finite numbers.

    Parameters
    ----------
    x : iterable
        The values.

    Returns
    -------
    str or None
        The error text, or None if every value passes.
    """
    return None if all(_finite(v) for v in x) else "must be finite numbers"


def usable_cores() -> int:
    """The cores this process may run on.

    Returns
    -------
    int
        Its CPU affinity where the platform tells it, else ``os.cpu_count()``; at least 1.
    """
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def workers_check(x: Any) -> str | None:
    """``--workers``: 0 (all cores) up to the usable cores.  More processes than cores only
    share them (each forked worker costs its memory and start-up and runs no faster), and
    300 forks on 2 cores is a mistake to report, not to carry out.

    Parameters
    ----------
    x : object
        The value.

    Returns
    -------
    str or None
        The error text, or None if ``x`` passes.
    """
    if isinstance(x, bool) or not isinstance(x, int) or x < 0:
        return "must be an integer >= 0 (0: all cores)"
    cores = usable_cores()
    if x > cores:
        return f"must be at most the {cores} core(s) this machine lets bhq use (0: all of them)"
    return None


def choice(*options: str) -> Check:
    """The check "one of ``options``".

    Parameters
    ----------
    *options : str
        The values allowed.

    Returns
    -------
    callable
        The check (an error text or None).
    """

    def check(x: Any) -> str | None:
        return None if x in options else f"must be one of {', '.join(options)}"

    return check


def slope_angle(x: Any) -> str | None:
    """The check "an angle in [0, 90) degrees" (a floor steeper than vertical is a ceiling).

    Parameters
    ----------
    x : Any
        The value.

    Returns
    -------
    str or None
        The error text, or None if valid.
    """
    return None if _finite(x) and 0 <= x < 90 else "must be in [0, 90) degrees"


def floor_parameters(cfg: Any) -> dict[str, float]:
    """The model parameters of the floor's inclination (radians) from ``--slope`` and
    ``--slope-dir`` (degrees): gravity's direction in the plane's frame (docs/contact.md §2).

    Parameters
    ----------
    cfg : SimConfig
        The run.

    Returns
    -------
    dict
        ``slope`` and ``slope_dir`` (rad), the generated modules' parameters.
    """
    return {"slope": math.radians(cfg.slope), "slope_dir": math.radians(cfg.slope_dir)}


def at_most(limit: float) -> Check:
    """The check "a number in (0, ``limit``]".

    Parameters
    ----------
    limit : float
        The largest value allowed.

    Returns
    -------
    callable
        The check (an error text or None).
    """

    def check(x: Any) -> str | None:
        return None if _finite(x) and 0 < x <= limit else f"must be in (0, {limit:g}]"

    return check


#: The checks a generated setting row may name (``at_most:<limit>`` besides).
CHECKS: dict[str, Check] = {
    "positive": positive,
    "positive_all": positive_all,
    "nonneg": nonneg,
    "finite_all": finite_all,
}


def _check_named(text: str | None, setting: str) -> Check | None:
    """The check a generated row names (see :data:`CHECKS`)."""
    if text is None:
        return None
    if text.startswith("at_most:"):
        return at_most(float(text.split(":", 1)[1]))
    if text not in CHECKS:
        raise BhqError(
            f"setting {setting} of bhq.generated.controllers names an unknown check {text!r}; "
            "regenerate it with bhq generate"
        )
    return CHECKS[text]


@dataclass(frozen=True)
class Setting:
    """One setting.

    Attributes
    ----------
    name : str
        TOML key and :class:`SimConfig` attribute.
    default : Any
        ``None`` means "derived" (e.g. the model's default controller, q0 at rest).
    kind : {"str", "float", "int", "bool", "vec", "map", "list"}
        ``vec``: numbers (``length`` of them, or any number if None), given on the
        command line as ``"a,b"``; ``map``: NAME=VALUE pairs; ``list``: strings.
    unit, help : str
        For ``--help``, ``--print-config`` and the docs.
    check : callable or None
        Returns an error text (completed to one line) or None.
    scope : tuple of str
        Commands that take it as an option (``sim``, ``sweep``); every setting can be
        given in TOML.
    flag : str or None
        Command-line flag (default ``--name`` with ``_`` → ``-``).
    length : int or None
        The number of entries of a ``vec`` (None: any).
    controller : str or None
        The law that declares it (a row of :mod:`bhq.generated.controllers`); None for the
        run's own settings.
    by_model : bool
        A built-in model has its own default of it (its ``RUN_DEFAULTS``): ``--help``
        says "the model's, else <default>" (a test keeps it in step with the models).
    """

    name: str
    default: Any
    kind: str
    unit: str = ""
    help: str = ""
    check: Check | None = None
    scope: tuple[str, ...] = ("sim", "sweep")
    flag: str | None = None
    length: int | None = None
    controller: str | None = None
    by_model: bool = False

    @property
    def option(self) -> str:
        """The command-line flag."""
        return self.flag or "--" + self.name.replace("_", "-")

    @classmethod
    def from_row(cls, row: Mapping[str, Any]) -> Setting:
        """A law's setting from its generated row (:mod:`bhq.generated.controllers`).

        Parameters
        ----------
        row : mapping
            name, default, kind, unit, help, check (a name of :data:`CHECKS` or
            ``at_most:<limit>``), length, commands, controller.

        Returns
        -------
        Setting
            The row as a setting.
        """
        return cls(row["name"], row["default"], row["kind"], row["unit"], row["help"],
                   _check_named(row["check"], row["name"]), tuple(row["commands"]),
                   length=row["length"], controller=row["controller"])  # fmt: skip


_S = Setting
SIM = ("sim",)
SWEEP = ("sweep",)
#: The run's own settings before the laws' (in ``--help`` and ``--print-config`` order).
_RUN: tuple[Setting, ...] = (
    _S("model", "ball", "str", "", "model: a built-in name (ball, paper, bhq1), a model source file "
       "(.py defining MODEL; generated on first use into the cache) or a generated module file"),
    _S("path", "parabola", "str", "", "reference path f(x, y) = 0: a built-in name (circle, line, "
       "parabola, circle-line; see `bhq paths`) or a formula in x and y (m), e.g. 'x**2/36 + y**2/16 - 1'; "
       "or segments 'circle until x < 1; y - 5' (a path made of pieces; in TOML also [[path]] "
       "tables with f and until); or a .csv file of waypoints x, y (a polyline)"),
    _S("trajectory", None, "str", "m", "trajectory tracking instead of a path: a timed reference "
       "'XD(t), YD(t)' (formulas in t) or a built-in name (circle, figure-eight)", None),
    _S("goal", None, "str", "m, deg", "point stabilisation instead of a path: 'x,y' or "
       "'x,y,psi,beta,phi' (the target position and the shell's Z-Y-X angles in degrees)", None),
    _S("controller", None, "str", "", "controller: kinematic (q' = S(q) v_c, the paper's Step 1), "
       "pd (computed torque, Eqs. 27-29), smc (adaptive sliding mode, Eqs. 41-52), or another the "
       "model carries (its CONTROLLERS); default: the model's"),
    _S("param", {}, "map", "", "model parameter NAME=VALUE for controller and plant (repeatable; "
       "also --NAME VALUE); names and units: bhq show --model M", flag="--param"),
    _S("plant", {}, "map", "", "plant-only parameter NAME=VALUE, a model error the controller does "
       "not know (repeatable; also --plant-NAME VALUE)", flag="--plant"),
    _S("t_end", 60.0, "float", "s", "end time", at_most(1e6), by_model=True),
    _S("dt_out", 0.02, "float", "s", "output sampling interval of trajectory.csv", positive, SIM),
    _S("torque", "filter", "str", "", "PD torque: filter (Eq. 29, eps = tau - tau_c form) or direct "
       "(tau = tau_c)", choice(*TORQUE_MODES)),
    _S("C", 0.05, "float", "rad/s", "forward rolling rate dphi_c, Eq. (23)", finite, by_model=True),
    _S("k", 1.0, "float", "1/s", "error decay rate, de_p/dt = -k e_p, Eq. (23)", positive),
    _S("eps", 1e-2, "float", "-", "damping of the law's inverse, delta = eps |grad f| (§2.1)", nonneg),
    _S("eps_sing", 1e-2, "float", "-", "band |D|/|grad f| < eps_sing counted as a singular event",
       positive, SIM),
    _S("goal_speed", 0.1, "float", "m/s", "goal: peak speed of the planned rolls", positive),
    _S("goal_tol", 1e-2, "float", "m", "goal: position tolerance (plan again above half of it)",
       positive),
    _S("goal_tol_attitude", 2.0, "float", "deg", "goal: attitude tolerance, the angle of the "
       "relative rotation (plan again above half of it)", positive),
    _S("q0", None, "vec", "m, rad", "initial q (the model's Q_NAMES); default: (3, 3) at rest, every "
       "angle 0", finite_all),
    _S("v0", None, "vec", "rad/s", "initial v (the model's V_NAMES); default: 0", finite_all, SIM),
    _S("tau0", None, "vec", "N m", "PD initial torque; default tau_c(0), i.e. eps(0) = 0",
       finite_all, SIM),
    _S("inputs", None, "str", "N m", "open loop (--controller open-loop): the inputs as formulas in "
       "t, one per input of the model, comma-separated, e.g. '0.2, 0.05*sin(t)'", None, SIM),
    _S("disturbance", "none", "str", "N m", "disturbance d on the inputs, M v' + V v + G = B (tau - d) "
       "(Eq. 38): none, sin:AMPLITUDE:FREQUENCY (the paper's sin:5:1) or a constant 'a' or 'a,b'", None, SIM),
    _S("slope", 0.0, "float", "deg", "inclination of the floor (0: level): gravity tilts, x, y, the "
       "path and references are the plane's coordinates (the parameters slope, slope_dir in rad)",
       slope_angle),
    _S("slope_dir", 0.0, "float", "deg", "downhill direction on the inclined floor, from its x axis",
       finite),
    _S("friction", None, "float", "-", "static friction coefficient of the floor: where the rolling "
       "motion needs more (mu_req > friction) the shell slides (Coulomb friction) until the slip "
       "stops; default unlimited (it always rolls)", positive),
    _S("friction_kinetic", None, "float", "-", "kinetic friction coefficient while sliding "
       "(at most --friction); default --friction", positive),
    _S("slip_step", 1e-4, "float", "s", "time step of the sliding phases (semi-implicit Euler, "
       "the friction implicit) on a floor of finite --friction", positive),
)  # fmt: skip
#: The run's own settings after the laws'.
_RUN_AFTER: tuple[Setting, ...] = (
    _S("method", "auto", "str", "", "integrator: auto, DOP853 or Radau (bhq's own), another "
       "scipy.integrate solver (LSODA, BDF, ...) or set-valued (SMC, exact sgn)", choice(*METHODS), SIM),
    _S("rtol", 1e-8, "float", "-", "integrator relative tolerance", positive, SIM),
    _S("atol", 1e-10, "float", "", "integrator absolute tolerance (state units)", positive, SIM),
    _S("max_step", None, "float", "s", "largest integrator step; default unbounded", positive, SIM),
    _S("accel_max", 1e4, "float", "rad/s^2", "bound on the uncancelled acceleration |Mbar^-1 r| "
       "(gimbal lock)", positive),
    _S("v_max", 1e3, "float", "rad/s", "divergence bound on |v|", positive),
    _S("tau_max", 1e3, "float", "N m", "divergence bound on |tau|", positive),
    _S("time_limit", 600.0, "float", "s", "wall-clock limit of a run (its set-up, integration, "
       "figures and animation): the integration stops there with status interrupted, keeping "
       "the data up to that instant; figures not yet drawn are left out", positive, SIM),
    _S("derive_time_limit", 600.0, "float", "s", "wall-clock limit for deriving a model source "
       "file on first use (importing it and the SymPy derivation)", positive),
    _S("out", None, "str", "", "output folder, replaced as a whole if bhq made it (or it is empty "
       "or new; any other folder is refused, untouched); default: sim out/<path>-<controller> plus "
       "the model and a hash of the other non-default settings, sweep "
       "out/sweep-<path>-<controllers>-<hash>, paper out/paper", None, ("sim", "sweep", "paper")),
    _S("plot", True, "bool", "", "write the PNG figures", None, ("sim", "sweep", "paper")),
    _S("animate", False, "bool", "", "write animation.gif (and .mp4 where ffmpeg exists) into the "
       "run folder at the end, as bhq animate does", None, SIM),
    _S("budget", 2e7, "float", "robot-s", "largest sweep accepted: robots x simulated seconds per "
       "controller (about 1000 s of work on 2 cores); raise it for a bigger study", positive, SWEEP),
    # -- sweep ------------------------------------------------------------------------------
    _S("n", 100, "int", "", "robots per controller", None, SWEEP),
    _S("seed", 1, "int", "", "random seed; the same seed gives the same runs.csv however it is "
       "chunked", None, SWEEP),
    _S("vary", (), "list", "", "sampled plant parameter or start, repeatable: NAME=MEAN:STD (normal), "
       "NAME=LO..HI (uniform), NAME=VALUE; names: the model's parameters and x0, y0, ... (its "
       "Q_NAMES + 0). A spread that can make a positive parameter non-positive is rejected", None, SWEEP),
    _S("disturbance_amplitude", "0", "str", "N m", "amplitude a of d = a sin(omega t) on every input: "
       "LO:HI (or LO..HI) = amplitude_levels levels, robot i gets level i mod levels; or one VALUE",
       None, SWEEP),
    _S("amplitude_levels", 11, "int", "", "number of amplitude levels of a LO:HI range", None, SWEEP),
    _S("omega", 1.0, "float", "rad/s", "disturbance frequency omega", positive, SWEEP),
    _S("success_tol", 1e-2, "float", "-", "success: status ok and |e_p(t_end)| <= this * |e_p(0)|",
       positive, SWEEP),
    _S("tol", 1e-6, "float", "", "RK4 step check: final states of dt and dt/2 agree within tol",
       positive, SWEEP),
    _S("workers", 0, "int", "", "processes (0: all cores; at most the cores this process may "
       "use, and never more than the sweep's chunks)", workers_check, SWEEP),
    _S("scheduler", None, "str", "", "run the chunks on a Dask cluster: the scheduler's address "
       "tcp://HOST:PORT (see `dask scheduler`, `dask worker`), or local:N for N worker processes "
       "here; needs pip install 'bhq[cluster]'. Default: local processes (--workers)", None, SWEEP),
    _S("scheduler_timeout", 10.0, "float", "s", "give up reaching the --scheduler after this long",
       positive, SWEEP),
    _S("chunk_size", 0, "int", "", "robots per chunk (0: n / workers, at most 2500); chunks are "
       "streamed to disk as they finish", nonneg, SWEEP),
    _S("resume", False, "bool", "", "continue the interrupted sweep of the same arguments in "
       "--out: only the chunks not yet on disk are run", None, SWEEP),
    _S("backend", "auto", "str", "", "arithmetic: numpy, numba (the compiled backend, pip install "
       "'bhq[fast]'; compiled code cached on disk) or auto (numba where installed, for sweeps and "
       "for sim runs of at least backend_min_t simulated seconds; shorter set-valued SMC runs: the "
       "same drivers interpreted, python)", choice("auto", "numpy", "numba")),
    _S("backend_min_t", 600.0, "float", "s", "auto backend: the shortest bhq sim run (t_end) that "
       "uses numba (its import and cache load cost about 0.5 s)", positive, SIM),
)  # fmt: skip

#: Every setting, in ``--help`` and ``--print-config`` order: the run's own, each law's
#: (generated, in registry order), the integrator's, the records' and the sweep's.
SETTINGS: tuple[Setting, ...] = (
    *_RUN,
    *(Setting.from_row(row) for row in laws.SETTINGS),
    *_RUN_AFTER,
)

_BY_NAME = {s.name: s for s in SETTINGS}


@dataclass(frozen=True)
class SimConfig:
    """A run's configuration: one field per :data:`SETTINGS` entry, its default the table's
    (``tests/test_config.py`` checks the two against each other).  ``None``: absent, a
    derived default.  Units and meanings: :data:`SETTINGS` (``bhq sim --help``).

    ``explicit`` (not a field: an init-only value kept as an attribute, which
    :func:`dataclasses.replace` carries over) names the settings the user set, which a
    model's run defaults leave alone (:func:`with_model_defaults`).  ``SimConfig(C=0.05)``
    marks the settings it is given by name; :func:`merge` those it sets."""

    # -- what is run -----------------------------------------------------------------------
    model: str = "ball"
    path: str = "parabola"
    trajectory: str | None = None
    goal: str | None = None
    controller: str | None = None
    param: dict[str, float] = field(default_factory=dict)
    plant: dict[str, float] = field(default_factory=dict)
    t_end: float = 60.0
    dt_out: float = 0.02
    torque: str = "filter"
    # -- the kinematic law (Eq. 23) and the tasks ------------------------------------------
    C: float = 0.05
    k: float = 1.0
    eps: float = 1e-2
    eps_sing: float = 1e-2
    goal_speed: float = 0.1
    goal_tol: float = 1e-2
    goal_tol_attitude: float = 2.0
    # -- the start, the inputs, the disturbance --------------------------------------------
    q0: tuple[float, ...] | None = None
    v0: tuple[float, ...] | None = None
    tau0: tuple[float, ...] | None = None
    inputs: str | None = None
    disturbance: str = "none"
    slope: float = 0.0
    slope_dir: float = 0.0
    friction: float | None = None
    friction_kinetic: float | None = None
    slip_step: float = 1e-4
    # -- the laws' own settings (their rows: bhq.generated.controllers.SETTINGS) -----------
    speed_limit: float | None = None
    Kv: tuple[float, ...] = (5.0, 5.0)
    Ktau: tuple[float, ...] = (10.0, 20.0)
    boundary_layer: float | None = None
    gamma: float = 1.0
    smc_K: tuple[float, ...] = (1.0, 1.0)
    smc_r: tuple[float, ...] = (1.0, 1.0)
    d1: float = 10.0
    d2: float = 10.0
    d3: float = 10.0
    P0: tuple[float, ...] | None = None
    smc_h: float = 1e-2
    smc_h_reach: float = 2e-5
    smc_tol: float = 1e-3
    smc_rtol: float = 2e-2
    torque_limit: float = 1.0
    angle_limit: float = math.pi / 3
    lean_limit: float = 0.5
    steer_rate: float = 0.75
    lean_rate: float = 3.0
    joint_rate: float = 40.0
    # -- the integrator and its bounds -----------------------------------------------------
    method: str = "auto"
    rtol: float = 1e-8
    atol: float = 1e-10
    max_step: float | None = None
    accel_max: float = 1e4
    v_max: float = 1e3
    tau_max: float = 1e3
    time_limit: float = 600.0
    derive_time_limit: float = 600.0
    # -- the records -----------------------------------------------------------------------
    out: str | None = None
    plot: bool = True
    animate: bool = False
    # -- the sweep -------------------------------------------------------------------------
    budget: float = 2e7
    n: int = 100
    seed: int = 1
    vary: tuple[str, ...] = ()
    disturbance_amplitude: str = "0"
    amplitude_levels: int = 11
    omega: float = 1.0
    success_tol: float = 1e-2
    tol: float = 1e-6
    workers: int = 0
    scheduler: str | None = None
    scheduler_timeout: float = 10.0
    chunk_size: int = 0
    resume: bool = False
    backend: str = "auto"
    backend_min_t: float = 600.0
    # -- which of them the user set (init-only; see the docstring) -----------------------
    explicit: InitVar[frozenset[str]] = frozenset()

    def __post_init__(self, explicit: frozenset[str]) -> None:
        object.__setattr__(self, "explicit", frozenset(explicit))


def _marking(init: Callable[..., None]) -> Callable[..., None]:
    """The dataclass's ``__init__``, marking the settings given to it by name or place as
    explicit unless ``explicit`` is given (as :func:`dataclasses.replace` gives it)."""
    names = tuple(f.name for f in fields(SimConfig))

    @functools.wraps(init)
    def __init__(self: SimConfig, *args: Any, explicit: Any = None, **kwargs: Any) -> None:
        if explicit is None:
            explicit = frozenset(names[: len(args)]) | frozenset(kwargs)
        init(self, *args, explicit=explicit, **kwargs)

    return __init__


SimConfig.__init__ = _marking(SimConfig.__init__)  # type: ignore[method-assign]


def _check_fields() -> None:
    """SimConfig and SETTINGS name the same settings (an import-time guard: a law added to
    the generated settings needs its field here)."""
    have, want = {f.name for f in fields(SimConfig)}, set(_BY_NAME)
    if have != want:
        raise BhqError(
            "bhq.engine.config: SimConfig and SETTINGS disagree (fields without a setting: "
            f"{sorted(have - want)}; settings without a field: {sorted(want - have)})"
        )


_check_fields()
#: The table's defaults (what a model's run defaults replace).
_TABLE = SimConfig()


def settings_for(command: str) -> list[Setting]:
    """The settings a command takes as options.

    Parameters
    ----------
    command : str
        ``sim``, ``sweep`` or ``paper``.

    Returns
    -------
    list of Setting
        In :data:`SETTINGS` order.
    """
    return [s for s in SETTINGS if command in s.scope]


def valid_keys() -> list[str]:
    """The keys a TOML file may set.

    Returns
    -------
    list of str
        Every setting's name, in :data:`SETTINGS` order.
    """
    return [s.name for s in SETTINGS]


def _parse_map(items: Any, key: str, source: str) -> dict[str, float]:
    """NAME=VALUE strings (or a mapping) → {name: float}."""
    if isinstance(items, Mapping):
        pairs = list(items.items())
    elif not isinstance(items, str | list | tuple):
        raise BhqError(f"{source}: {key} must be a [{key}] table of NAME = VALUE, got {items!r}")
    else:
        pairs = []
        for it in [items] if isinstance(items, str) else list(items):
            text = str(it)
            name, sep, val = text.partition("=")
            if not sep or not name.strip():
                raise BhqError(f"{source}: {key} expects NAME=VALUE, got {text!r}")
            pairs.append((name.strip(), val.strip()))
    out = {}
    for name, val in pairs:
        if isinstance(val, bool):
            raise BhqError(f"{source}: {key} {name} must be a number, got {val!r}")
        try:
            out[str(name)] = float(val)
        except (TypeError, ValueError):
            raise BhqError(f"{source}: {key} {name} must be a number, got {val!r}") from None
    return out


def _coerce_scalar(s: Setting, val: Any, source: str) -> Any:
    """A ``str``, ``bool``, ``int`` or ``float`` value checked (an int becomes a float)."""
    key, kind = s.name, s.kind
    if kind == "str":
        if not isinstance(val, str):
            raise BhqError(f"{source}: {key} must be a string, got {val!r}")
        return val
    if kind == "bool":
        if not isinstance(val, bool):
            raise BhqError(f"{source}: {key} must be true or false, got {val!r}")
        return val
    if kind == "int":
        if isinstance(val, bool) or not isinstance(val, int):
            raise BhqError(f"{source}: {key} must be an integer, got {val!r}")
        return val
    if isinstance(val, bool) or not isinstance(val, int | float):
        raise BhqError(f"{source}: {key} must be a number, got {val!r}")
    return float(val)


def _coerce_vector(s: Setting, val: Any, source: str) -> tuple[float, ...]:
    """A ``vec`` value: a number, a list of numbers or ``"a,b"`` → a tuple of floats."""
    key, n = s.name, s.length
    if isinstance(val, int | float) and not isinstance(val, bool):
        val = [val]
    if isinstance(val, str):  # "3,3,0,0,0" from a flag
        try:
            val = [float(x) for x in val.replace(";", ",").split(",") if x.strip()]
        except ValueError:
            what = "comma-separated numbers" if n is None else f"{n} comma-separated numbers"
            raise BhqError(f"{source}: {key} must be {what}") from None
    if (
        not isinstance(val, list | tuple)
        or (n is not None and len(val) != n)
        or any(isinstance(x, bool) or not isinstance(x, int | float) for x in val)
    ):
        what = "a list of numbers" if n is None else f"a list of {n} numbers"
        raise BhqError(f"{source}: {key} must be {what}, got {val!r}")
    return tuple(float(x) for x in val)


def _coerce(key: str, val: Any, source: str) -> Any:
    """Check the type of one value; numbers become float, vectors tuples of float."""
    s = _BY_NAME[key]
    if val is None:
        return None
    if s.kind == "map":
        return _parse_map(val, key, source)
    if s.kind == "list":
        items = [val] if isinstance(val, str) else list(val)
        if any(not isinstance(x, str) for x in items):
            raise BhqError(f"{source}: {key} must be strings, got {val!r}")
        return tuple(items)
    if s.kind == "vec":
        return _coerce_vector(s, val, source)
    return _coerce_scalar(s, val, source)


def merge(base: SimConfig, values: Mapping[str, Any], source: str = "options") -> SimConfig:
    """``base`` with the entries of ``values`` replaced (``None`` values are skipped).

    ``param`` and ``plant`` maps are merged key by key into the base's.

    Parameters
    ----------
    base : SimConfig
        The configuration to start from.
    values : mapping
        Setting name → value (TOML's types, or the text of a command-line option).
    source : str
        Where the values come from, for the messages (a file name, ``"options"``).

    Returns
    -------
    SimConfig
        The merged configuration (``base`` is unchanged).

    Raises
    ------
    BhqError
        For an unknown key (the message lists the valid keys) or a value of the wrong type.
    """
    changes: dict[str, Any] = {}
    for key, val in values.items():
        if key not in _BY_NAME:
            raise BhqError(f"{source}: unknown key {key!r}; valid keys: {', '.join(valid_keys())}")
        if val is None or (
            isinstance(val, list | tuple) and not val and _BY_NAME[key].kind == "map"
        ):
            continue
        v = _coerce(key, val, source)
        if _BY_NAME[key].kind == "map":
            v = {**getattr(base, key), **v}
        changes[key] = v
    return replace(base, **changes, explicit=base.explicit | set(changes))


def with_model_defaults(cfg: SimConfig, model: Any) -> SimConfig:
    """``cfg`` with the model's run defaults in every setting the user did not set.

    The user set a setting if :attr:`SimConfig.explicit` names it or its value is not the
    table's default; a run default goes everywhere else.  Applying it twice changes
    nothing more.

    Parameters
    ----------
    cfg : SimConfig
        The configuration as given.
    model : Model
        The loaded model (:class:`bhq.engine.model.load.Model`): its ``run_defaults``
        (the generated module's ``RUN_DEFAULTS``) and ``name``.

    Returns
    -------
    SimConfig
        The configuration the run uses (``cfg`` itself if nothing changes); not validated.

    Raises
    ------
    BhqError
        A run default that is not a setting, or of the wrong type (a module generated by
        another bhq).
    """
    source = f"model {model.name}'s RUN_DEFAULTS"
    changes = {}
    for key, val in dict(model.run_defaults).items():
        if key not in _BY_NAME or _BY_NAME[key].kind == "map":
            raise BhqError(f"{source}: {key!r} is not a setting a model can default; regenerate it")
        if key not in cfg.explicit and getattr(cfg, key) == getattr(_TABLE, key):
            changes[key] = _coerce(key, val, source)
    return replace(cfg, **changes) if changes else cfg


def pinned(cfg: SimConfig) -> SimConfig:
    """``cfg`` with every setting marked as the user's: no model's run defaults apply (the
    paper's scenarios run on the table's values where they set none).

    Parameters
    ----------
    cfg : SimConfig
        The configuration.

    Returns
    -------
    SimConfig
        The same values, every setting explicit.
    """
    return replace(cfg, explicit=frozenset(_BY_NAME))


def load_toml(path: str | Path, base: SimConfig | None = None) -> SimConfig:
    """Read a TOML configuration file on top of ``base`` (default: the defaults).

    Parameters
    ----------
    path : str or Path
        The TOML file.
    base : SimConfig, optional
        The configuration its keys replace.

    Returns
    -------
    SimConfig
        ``base`` with the file's keys.

    Raises
    ------
    BhqError
        If the file cannot be read, is not UTF-8, does not parse, has a sub-table other
        than ``[param]``/``[plant]``, an unknown key or a value of the wrong type.
    """
    import tomllib

    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise BhqError(f"cannot read config file {str(p)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise BhqError(f"{p}: not UTF-8 text (byte {exc.start}); a config file is TOML") from None
    except tomllib.TOMLDecodeError as exc:
        raise BhqError(f"{p}: invalid TOML: {str(exc).splitlines()[0]}") from None
    if isinstance(data.get("path"), list):
        data["path"] = path_from_tables(data["path"], str(p))
    for key, val in data.items():
        if isinstance(val, dict) and key not in ("param", "plant"):
            raise BhqError(
                f"{p}: unexpected table [{key}]; tables: [param], [plant]; other keys go at top "
                "level; valid keys: " + ", ".join(valid_keys())
            )
    return merge(base or SimConfig(), data, source=str(p))


def path_from_tables(tables: Any, source: str) -> str:
    """A path made of pieces given in TOML as an array of tables, as its one-line form.

    ::

        [[path]]
        f = "circle"          # a built-in name or a formula in x and y
        until = "x < 1"       # every segment but the last
        [[path]]
        f = "y - 5"

    is ``"circle until x < 1; y - 5"`` (:mod:`bhq.engine.tasks.paths`).

    Parameters
    ----------
    tables : list of mapping
        The ``[[path]]`` tables.
    source : str
        The file, for the messages.

    Returns
    -------
    str
        The path's one-line form.

    Raises
    ------
    BhqError
        An entry that is not a table of ``f`` (and ``until``), or text with a ``;``.
    """
    parts = []
    for i, tab in enumerate(tables):
        if not isinstance(tab, Mapping) or "f" not in tab or set(tab) - {"f", "until"}:
            raise BhqError(
                f"{source}: [[path]] entry {i + 1} must be a table with f (and until), got {tab!r}"
            )
        f, until = tab["f"], tab.get("until")
        for what, v in (("f", f), ("until", until)):
            if v is not None and (not isinstance(v, str) or ";" in v or "until" in v.split()):
                raise BhqError(
                    f"{source}: [[path]] entry {i + 1}: {what} must be one formula, got {v!r}"
                )
        parts.append(f"{f} until {until}" if until is not None else str(f))
    if not parts:
        raise BhqError(f"{source}: [[path]] has no segments")
    return "; ".join(parts)


def _toml_value(val: Any) -> str:
    if isinstance(val, bool):
        return "true" if val else "false"
    if isinstance(val, str):
        return '"' + val.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(val, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in val) + "]"
    if isinstance(val, float):
        if math.isinf(val):
            return "inf" if val > 0 else "-inf"
        return "nan" if math.isnan(val) else repr(val)
    return repr(val)


def to_toml(cfg: SimConfig, command: str = "sim") -> str:
    """The configuration as TOML (``--print-config``), loadable by :func:`load_toml`.

    Keys whose value is ``None`` ("absent": a derived default) are written as comments,
    since TOML has no null; the parameter maps come last, as tables.

    Parameters
    ----------
    cfg : SimConfig
        The configuration.
    command : str
        Whose settings are written (those in its scope).

    Returns
    -------
    str
        The TOML text.
    """
    lines = [f"# bhq {command} configuration (TOML); every key is optional"]
    for s in SETTINGS:
        if command not in s.scope or s.kind == "map":
            continue
        val = getattr(cfg, s.name)
        doc = f"{s.help} ({s.unit})" if s.unit else s.help
        if val is None:
            lines.append(f"# {s.name} =   # {doc}")
        else:
            lines.append(f"{s.name} = {_toml_value(val)}   # {doc}")
    for key in ("param", "plant"):
        lines.append(f"[{key}]   # {_BY_NAME[key].help}")
        lines += [f"{k} = {_toml_value(v)}" for k, v in getattr(cfg, key).items()]
    return "\n".join(lines) + "\n"


def validate(cfg: SimConfig, command: str = "sim") -> SimConfig:
    """Check every value's own rule; return ``cfg`` unchanged.

    What depends on the model (parameter names, vector lengths of q0/v0/P0, whether the
    model carries the controller, the method its loop needs when the controller is the
    model's default) is checked where the model is loaded
    (:func:`bhq.engine.run.simulate.build`).

    Parameters
    ----------
    cfg : SimConfig
        The configuration.
    command : str
        ``sim`` also checks the output grid and the method against the law's scheme
        (:func:`check_run_method`, where ``cfg.controller`` is given).

    Returns
    -------
    SimConfig
        ``cfg``.

    Raises
    ------
    BhqError
        One line naming the first offending key and the rule it breaks.
    """
    for s in SETTINGS:
        val = getattr(cfg, s.name)
        if val is None or s.check is None:
            continue
        msg = s.check(val)
        if msg:
            shown = list(val) if isinstance(val, tuple) else val
            raise BhqError(f"{s.name} {msg}, got {shown!r}")
    if not str(cfg.path).strip():
        raise BhqError("path must not be empty")
    if cfg.out is not None and not str(cfg.out).strip():
        raise BhqError("--out must not be empty (omit it for the default folder)")
    if command == "sim":
        if cfg.dt_out > cfg.t_end:
            raise BhqError(f"dt_out ({cfg.dt_out} s) must not exceed t_end ({cfg.t_end} s)")
        if cfg.t_end / cfg.dt_out > 2e6:
            raise BhqError(
                f"t_end / dt_out = {cfg.t_end / cfg.dt_out:.3g} samples is too many (max 2e6); "
                "raise --dt-out"
            )
        if cfg.controller is not None and cfg.method != "auto":
            scheme = law_scheme(cfg)
            if scheme is not None:
                able = set_valued_laws(_law_schemes(cfg) or {})
                check_run_method(cfg, scheme, cfg.controller, able)
    return cfg


# -- the law's gains and scheme, from the settings ------------------------------------------


def gain_value(cfg: SimConfig, name: str) -> float:
    """One gain of a generated closed loop, from the settings (:data:`GAIN_SOURCES
    <bhq.generated.controllers.GAIN_SOURCES>`): an absent setting is 0.

    Parameters
    ----------
    cfg : SimConfig
        The configuration.
    name : str
        A gain name (an entry of a model module's ``GAINS[controller]``).

    Returns
    -------
    float
        Its value.

    Raises
    ------
    BhqError
        A gain name no setting provides (a model generated by a newer bhq).
    """
    if name not in laws.GAIN_SOURCES:
        raise BhqError(f"the model's controller needs a gain {name!r} that no setting provides")
    key, idx = laws.GAIN_SOURCES[name]
    val = getattr(cfg, key)
    val = 0.0 if val is None else (val[idx] if idx is not None else val)
    return float(val)


def gain_vector(cfg: SimConfig, names: tuple[str, ...]) -> list[float]:
    """The gain vector ``g`` of a generated closed loop, from the settings, by gain name.

    Parameters
    ----------
    cfg : SimConfig
        The configuration.
    names : tuple of str
        The loop's gain names (``model.gains(controller)``).

    Returns
    -------
    list of float
        ``g`` in the order of ``names``.

    Raises
    ------
    BhqError
        A gain name no setting provides (a model generated by a newer bhq).
    """
    return [gain_value(cfg, n) for n in names]


def smoothing_setting(scheme: Mapping[str, Any]) -> str | None:
    """The setting whose gain smooths a law (its scheme's ``smoothed_by``).

    Parameters
    ----------
    scheme : mapping
        A law's scheme (raw or resolved).

    Returns
    -------
    str or None
        The setting's name (``boundary_layer``), or None for a law without smoothing.
    """
    by = scheme.get("smoothed_by")
    source = laws.GAIN_SOURCES.get(by) if by is not None else None
    return source[0] if source is not None and source[0] in _BY_NAME else None


def smoothing_option(scheme: Mapping[str, Any]) -> str | None:
    """The command-line flag of :func:`smoothing_setting`.

    Parameters
    ----------
    scheme : mapping
        A law's scheme (raw or resolved).

    Returns
    -------
    str or None
        The flag (``--boundary-layer``), or None for a law without smoothing.
    """
    name = smoothing_setting(scheme)
    return None if name is None else _BY_NAME[name].option


def _law_schemes(cfg: SimConfig) -> Mapping[str, Any] | None:
    """The ``SCHEMES`` table a configuration's laws are found in without loading a model:
    the generated controllers' (plain data) where it has one, else the built-in model's."""
    table = getattr(laws, "SCHEMES", None)
    if table is not None:
        return table
    from bhq import generated

    if cfg.model not in getattr(generated, "MODELS", ()):
        return None
    return getattr(importlib.import_module(f"bhq.generated.{cfg.model}"), "SCHEMES", None)


def law_scheme(cfg: SimConfig) -> dict[str, Any] | None:
    """The scheme of ``cfg.controller``'s law for these settings, without loading a model:
    from the generated controllers' ``SCHEMES`` (plain data), else from the built-in
    model's module; None where neither knows the controller (then the loop's scheme rules,
    :attr:`bhq.engine.model.loop.Loop.scheme`).

    Parameters
    ----------
    cfg : SimConfig
        The configuration.

    Returns
    -------
    dict or None
        The resolved scheme (:func:`bhq.engine.model.schemes.resolve_scheme`).
    """
    table = _law_schemes(cfg) or {}
    entry = table.get(cfg.controller) if cfg.controller is not None else None
    if entry is None:
        return None
    return resolve_scheme(entry, lambda name: gain_value(cfg, name))


def resolve_method(cfg: SimConfig, scheme: Mapping[str, Any] | None = None) -> str:
    """The integrator of a run: ``cfg.method``, with ``auto`` the one the law asks for.

    ``auto``: the scheme's ``auto`` — DOP853 for smooth loops (kinematic, PD, open loop: not
    stiff); LSODA for a stiff loop such as the pendulum controller's (joint loops of 40 1/s
    under a path loop of ~0.1 1/s: DOP853's steps are held near 0.02 s while the robot
    turns, measured 3-6x LSODA's time); for a set-valued law (the SMC) the set-valued
    implicit Euler with the exact sgn (the discontinuous switching, handled exactly) and
    Radau with a boundary layer (smooth but stiff, rates up to η/(ε M̄) ~ 1e6 1/s); see
    :mod:`bhq.engine.integrate.setvalued`.

    Parameters
    ----------
    cfg : SimConfig
        The configuration.
    scheme : mapping, optional
        The loop's resolved scheme (:attr:`bhq.engine.model.loop.Loop.scheme`); default:
        :func:`law_scheme` of ``cfg`` (a smooth loop where it is unknown).

    Returns
    -------
    str
        One of :data:`METHODS` but ``auto``.
    """
    if cfg.method != "auto":
        return cfg.method
    if scheme is None:
        scheme = law_scheme(cfg)
    return "DOP853" if scheme is None else str(scheme["auto"])


def check_run_method(
    cfg: SimConfig, scheme: Mapping[str, Any], controller: str, able: tuple[str, ...] = ()
) -> str:
    """The run's method (:func:`resolve_method`), checked against the loop's scheme
    (:func:`bhq.engine.model.schemes.check_method`).

    Parameters
    ----------
    cfg : SimConfig
        The configuration.
    scheme : mapping
        The loop's resolved scheme.
    controller : str
        The loop's controller, for the messages.
    able : tuple of str
        The model's controllers whose law is set-valued, for the messages.

    Returns
    -------
    str
        The method.

    Raises
    ------
    BhqError
        A method that cannot integrate the loop (one line).
    """
    method = resolve_method(cfg, scheme)
    check_method(method, scheme, controller, smoothing_option(scheme), able)
    return method
