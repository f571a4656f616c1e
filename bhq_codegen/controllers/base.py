"""What a controller is: the abstract base every law of :mod:`bhq.codegen.controllers` subclasses.

Mathematically a controller provides, for a model whose derivation it :meth:`applies
<Controller.applies>` to,

* a feedback law τ = κ(q, v, x_c, fv; g, p꜀) on the model's inputs, written symbolically on
  the controller's parameters p꜀ (:class:`bhq.codegen.closedloop.Ctx`), with gains g named by
  :attr:`~Controller.gains` and own states x_c (:meth:`~Controller.states`) whose dynamics
  ẋ_c = χ(q, v, x_c, fv; g, p꜀) it also writes;
* hence the closed loop ẏ = F(y, fv, d; g, p꜀, pₚ) on y = [q | v | x_c] with the plant
  M̄ₚ v̇ + V̄ₚ v + Ḡₚ = B̄ₚ (τ − d) of Eq. (38) on the plant's parameters pₚ
  (:meth:`~Controller.functions`, ``rhs_<name>`` first, then any helper a scheme needs);
* what F asks of an integrator (:attr:`~Controller.scheme`): ``smooth`` (F is smooth and
  not stiff: explicit schemes, RK4 and DOP853), ``stiff`` (smooth, but with rates far
  apart: implicit schemes, LSODA or Radau) or ``set-valued`` (F contains sgn(s): the
  differential inclusion is integrated by the set-valued implicit Euler step with the exact
  sgn, :mod:`bhq.engine.integrate.setvalued`), and which gain, when positive, smooths it;
* the user settings its gains come from (:attr:`~Controller.settings`,
  :attr:`~Controller.gain_sources`), which ``bhq generate`` writes into
  ``generated/controllers.py`` so that the run time names no law.

A controller is declared once, as a subclass whose class attributes are its description
and whose three methods build its symbols; the run time learns everything else from the
generated modules.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

from ..closedloop import TASKS, Ctx
from ..emit import Function

__all__ = [
    "KINDS",
    "COMMANDS",
    "CHECKS",
    "LAW_GAIN_SOURCES",
    "SPEED_GAIN",
    "SPEED_LIMIT",
    "Scheme",
    "setting",
    "Controller",
]

#: What a closed loop asks of an integrator (:attr:`Controller.scheme`).
KINDS = ("smooth", "stiff", "set-valued")
#: The commands a setting may be an option of (every setting can be given in TOML).
COMMANDS = ("sim", "sweep", "paper")
#: The checks a setting's value may name (``at_most:<limit>`` besides): the run time's
#: validators of the same names (:mod:`bhq.engine.config`).
CHECKS = ("positive", "positive_all", "nonneg", "finite_all")
#: The gains of the kinematic law (Eq. 23 and its damping), shared by every controller that
#: uses the law: the settings C, k and eps (the run time's own rows), and the saturation of
#: its demand, ``vmax`` from ``speed_limit`` (declared with the kinematic controller, the
#: law's own: :data:`SPEED_LIMIT`).
LAW_GAIN_SOURCES: dict[str, tuple[str, int | None]] = {
    "C": ("C", None),
    "k": ("k", None),
    "eps": ("eps", None),
    "vmax": ("speed_limit", None),
}
#: The gain that saturates the law's demand (:func:`bhq.codegen.closedloop.speed_limited`).
SPEED_GAIN = "vmax"


@dataclass(frozen=True)
class Scheme:
    """What a closed loop asks of an integrator; written into ``SCHEMES`` of the model module.

    Attributes
    ----------
    kind : {"smooth", "stiff", "set-valued"}
        See :data:`KINDS` and the module docstring.
    auto : str
        The integrator ``--method auto`` takes for it.
    smoothed_by : str or None
        A gain that, when > 0 (a boundary layer), makes the loop the ``smoothed`` kind.
    smoothed : Scheme or None
        The scheme of the smoothed loop.
    functions : dict or None
        The generated helpers the scheme's step calls, by role (set-valued: ``implicit``,
        ``advance``).
    settings : dict or None
        The settings the scheme's step reads, by role (set-valued: ``step``, ``step_reach``,
        ``check_tol``, ``check_rtol``).
    """

    kind: str
    auto: str
    smoothed_by: str | None = None
    smoothed: Scheme | None = None
    functions: dict[str, str] | None = None
    settings: dict[str, str] | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown scheme kind {self.kind!r}; kinds: {', '.join(KINDS)}")
        if (self.smoothed_by is None) != (self.smoothed is None):
            raise ValueError("a scheme names both smoothed_by and smoothed, or neither")

    def as_dict(self) -> dict[str, Any]:
        """The entry of ``SCHEMES``: the fields that are set, in declaration order."""
        out: dict[str, Any] = {"kind": self.kind, "auto": self.auto}
        if self.smoothed is not None:
            out["smoothed_by"] = self.smoothed_by
            out["smoothed"] = self.smoothed.as_dict()
        if self.functions is not None:
            out["functions"] = dict(self.functions)
        if self.settings is not None:
            out["settings"] = dict(self.settings)
        return out


def setting(
    name: str,
    default: Any,
    kind: str,
    unit: str,
    help: str,
    check: str | None = None,
    *,
    length: int | None = None,
    commands: tuple[str, ...] = ("sim", "sweep"),
) -> dict[str, Any]:
    """One user setting of a controller, as the row ``generated/controllers.py`` carries.

    The row is a plain dict with the keys name, default, kind (``float``, ``vec``, …:
    :class:`bhq.engine.config.Setting`), unit, help, check (None, one of :data:`CHECKS` or
    ``at_most:<limit>``), length (of a ``vec``; None: any), commands (those that take it
    as an option) and controller (filled in by the registry, :mod:`bhq.codegen.loops`).
    """
    if check is not None and check not in CHECKS and not check.startswith("at_most:"):
        raise ValueError(f"setting {name}: unknown check {check!r}")
    if not set(commands) <= set(COMMANDS):
        raise ValueError(f"setting {name}: unknown commands {commands!r}")
    return {
        "name": name, "default": default, "kind": kind, "unit": unit, "help": help,
        "check": check, "length": length, "commands": tuple(commands), "controller": None,
    }  # fmt: skip


#: The law's speed limit: R |v_c| never above it (absent: no limit; every controller that
#: imposes the kinematic law's demand has the gain :data:`SPEED_GAIN`).
SPEED_LIMIT = setting(
    "speed_limit", None, "float", "m/s", "saturate the kinematic law's demand so that the "
    "rolling speed R|v_c| never exceeds this (direction kept; kinematic, pd, smc); absent: no "
    "limit", "positive",
)  # fmt: skip


class Controller(ABC):
    """A controller the code generator knows (one module of :mod:`bhq.codegen.controllers`).

    Subclasses set the class attributes and implement the three methods.

    Attributes
    ----------
    name : str
        ``--controller`` name; its closed loop is generated as ``rhs_<name>``.
    gains : tuple of str
        The names of its gain vector ``g``, the law's (C, k, eps) first where it uses them.
    scheme : Scheme
        What its closed loop asks of an integrator.
    tasks : tuple of str
        The tasks of :data:`bhq.codegen.closedloop.TASKS` it is generated for; for
        ``"trajectory"`` its functions are generated again from a ``Ctx(d, "trajectory")``,
        named ``<name>_traj``.
    settings : tuple of dict
        Its own user settings (rows of :func:`setting`), in ``--help`` order.
    gain_sources : dict
        Where each of its gains not of the law (:data:`LAW_GAIN_SOURCES`) comes from:
        gain name → (setting, index into it or None).
    """

    tasks: ClassVar[tuple[str, ...]] = ("path",)
    settings: ClassVar[tuple[dict[str, Any], ...]] = ()
    gain_sources: ClassVar[dict[str, tuple[str, int | None]]] = {}

    @property
    @abstractmethod
    def name(self) -> str:
        """The ``--controller`` name."""

    @property
    @abstractmethod
    def gains(self) -> tuple[str, ...]:
        """The names of the gain vector ``g``."""

    @property
    @abstractmethod
    def scheme(self) -> Scheme:
        """What the closed loop asks of an integrator."""

    @abstractmethod
    def states(self, d) -> tuple[str, ...]:
        """Its own states for the derivation ``d``, after q and v in the state vector."""

    @abstractmethod
    def applies(self, d) -> bool:
        """Whether the model of derivation ``d`` can carry it."""

    @abstractmethod
    def functions(self, cx: Ctx) -> list[Function]:
        """The generated functions: ``rhs_<name>`` first, then any helper its scheme calls."""

    def sources(self) -> dict[str, tuple[str, int | None]]:
        """Every gain's source, in gain order: the law's, then the controller's own.

        Raises
        ------
        ValueError
            A gain no setting provides, or a task not in :data:`TASKS`.
        """
        table = LAW_GAIN_SOURCES | dict(self.gain_sources)
        missing = [g for g in self.gains if g not in table]
        if missing:
            raise ValueError(f"controller {self.name}: no setting for gain(s) {missing}")
        if not set(self.tasks) <= set(TASKS):
            raise ValueError(f"controller {self.name}: unknown tasks {self.tasks}")
        return {g: table[g] for g in self.gains}

    def setting_rows(self) -> tuple[dict[str, Any], ...]:
        """Its settings' rows with their ``controller`` filled in."""
        return tuple({**row, "controller": self.name} for row in self.settings)
