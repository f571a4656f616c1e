"""How a physical model is declared.

A model is one Python file defining ``MODEL = ModelSpec(...)``.  It declares

* its parameters (symbols with defaults and units; a symbol declared
  ``positive=True`` must stay positive at run time);
* its rigid bodies: each has a mass, a central inertia tensor (constant in its own
  frame) and a centre-of-mass offset from its frame's origin.  A body listed in
  ``bodies`` is fixed in the shell; a body that is the child of a :class:`Joint`
  moves relative to its parent (the shell or another body), and the joint adds one
  generalised coordinate.  Gravity acts on every body;
* or, for a model defined by its energy (``paper``), the kinetic and potential
  energy as functions of the shell kinematics;
* its constraints: rolling without slip always (Eq. 4), and no spin about the
  vertical (Eq. 6) unless ``no_spin=False``;
* its inputs: by default the torques of the actuated joints (equal and opposite on
  the two bodies a motor joins, mapped to generalised forces by virtual work), or,
  for a model without joints, the paper's two torques acting directly as
  generalised forces on β and φ (so that B̄ = I₂, as Eq. (47) implies;
  docs/derivation.md §3).

The generalised coordinates are the shell's ``[x, y, β, φ, ψ]`` (Eq. 1) followed by
one coordinate per joint, in declaration order.  The reduced velocities ``v`` are the
rates of the independent coordinates: by default β̇, φ̇, then ψ̇ if the ball may spin,
then the joint rates.  The derivation in :mod:`bhq.codegen.pipeline` is generic over
all of this.
"""

from __future__ import annotations

import builtins
import difflib
import keyword
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import sympy as sp

__all__ = [
    "Parameter",
    "Body",
    "Joint",
    "ModelSpec",
    "ModelError",
    "RESERVED_NAMES",
    "RUN_DEFAULT_REFUSED",
    "check_run_defaults",
    "default_constraints",
    "shell_torques",
    "validate",
]


@dataclass(frozen=True)
class Parameter:
    """A physical parameter: its symbol, default value, unit and meaning.

    A symbol declared ``positive=True`` (a length, a mass, an inertia) must be
    positive: the run time refuses a non-positive value for it.
    """

    symbol: sp.Symbol
    default: float
    unit: str
    description: str

    @property
    def name(self) -> str:
        return str(self.symbol)

    @property
    def positive(self) -> bool:
        return bool(self.symbol.is_positive)


@dataclass(frozen=True)
class Body:
    """A rigid body.

    Parameters
    ----------
    name : str
        Unique among the model's bodies (``"shell"`` is the shell's frame).
    mass : sympy.Expr
        Its mass.
    inertia : sympy.Matrix 3×3
        Central inertia tensor, in the body's own frame (constant there).  For a body
        fixed in the shell that frame is the shell frame.
    offset : sympy.Matrix 3×1
        Its centre of mass relative to its frame's origin, in that frame (for a body
        fixed in the shell: relative to the shell's centre).
    """

    name: str
    mass: sp.Expr
    inertia: sp.Matrix
    offset: sp.Matrix = field(default_factory=lambda: sp.zeros(3, 1))


@dataclass(frozen=True)
class Joint:
    """A joint that adds one generalised coordinate.

    The child's frame is the parent's frame, moved to ``origin`` and then rotated by
    ``coordinate`` about ``axis`` (revolute) or translated by ``coordinate`` along
    ``axis`` (prismatic).  An actuated joint carries a motor: its torque (or force)
    acts with + on the child and − on the parent, and by virtual work its
    generalised force is the torque times the joint rate's coefficient in the
    relative angular (or linear) velocity along the axis.

    Parameters
    ----------
    name : str
        The input's name (``"motor1"``).
    parent : str
        ``"shell"`` or the name of another joint's child body.
    child : Body
        The moving body (its inertia and offset are in the child frame).
    axis : sympy.Matrix 3×1
        Unit axis, in the parent frame (and, being the rotation axis, in the child frame).
    coordinate : sympy.Symbol
        The joint coordinate (rad or m); its rate is ``d<name>``.
    kind : {"revolute", "prismatic"}
    origin : sympy.Matrix 3×1
        The joint point in the parent frame.
    actuated : bool
        Whether a motor drives it (an input of the model).
    """

    name: str
    parent: str
    child: Body
    axis: sp.Matrix
    coordinate: sp.Symbol
    kind: str = "revolute"
    origin: sp.Matrix = field(default_factory=lambda: sp.zeros(3, 1))
    actuated: bool = True


def default_constraints(k: Any, no_spin: bool = True) -> sp.Matrix:
    """Rolling without slipping (two rows, Eq. 4) and, if ``no_spin``, no spin (Eq. 6)."""
    return k.rolling.col_join(k.no_spin) if no_spin else k.rolling


def shell_torques(k: Any) -> sp.Matrix:
    """B(q): the paper's two torques as generalised forces on β and φ (B̄ = I₂, Eq. 47)."""
    B = sp.zeros(len(k.coordinates), 2)
    names = [str(c) for c in k.coordinates]
    B[names.index("beta"), 0] = 1
    B[names.index("phi"), 1] = 1
    return B


@dataclass(frozen=True)
class ModelSpec:
    """A physical model of a spherical rolling robot.

    Parameters
    ----------
    name : str
        Module name of the generated code (``generated/<name>.py``).
    description : str
        One paragraph: what the model is and where it comes from.
    parameters : tuple of Parameter
        In the order of the generated ``p`` vector.
    radius : sympy.Symbol
        The shell radius symbol (one of the parameters).
    bodies : tuple of Body
        Rigid bodies fixed in the shell.
    joints : tuple of Joint
        Bodies moving relative to the shell or to each other, one coordinate each.
    kinetic_energy, potential_energy : callable(Shell) -> Expr, optional
        Energy added on top of the bodies' (a model defined by its energy, like
        ``paper``, gives no bodies and only these).
    gravity : sympy.Expr
        Gravitational acceleration (m/s²), acting on every body along −z.
    no_spin : bool
        Add the no-spin constraint ω·e_z = 0 (Eq. 6) to rolling.  The paper's models
        assume it (their two torques then control both reduced velocities); a real
        ball on a floor can spin, so a physical model may leave it out.
    constraints : callable(Kinematics) -> Matrix, optional
        Constraint expressions, linear in q̇ (their Jacobian is A(q)); overrides
        ``no_spin``.
    inputs : callable(Kinematics) -> Matrix, optional
        B(q), n_q × n_inputs.  Default: the actuated joints' torques, or
        :func:`shell_torques` for a model without actuated joints.
    input_names : tuple of str, optional
        Names of the inputs (default: the joints' names, or ``tau1, tau2``).
    independent : tuple of str, optional
        Names of the coordinates whose rates are the reduced velocities v (default:
        beta, phi, then psi unless ``no_spin``, then the joint coordinates).
    law : tuple of 2 str
        The coordinates whose rates the kinematic law commands: (steer, drive), the
        sideways roll β̇ (solved for) and the forward roll φ̇ (set to C), Eq. (23).
    default_controller : str, optional
        The controller ``bhq sim`` uses for this model when none is given.
    mass : sympy.Expr, optional
        Mass carried at the shell's centre besides the bodies' (a model defined by its
        energy, like ``paper``, has no bodies: its mass enters the momentum balance that
        gives the contact force, :mod:`bhq.codegen.contact`).
    run_defaults : mapping of str to value, optional
        The model's own defaults of run-time settings (keys of
        ``bhq.engine.config.SETTINGS``, e.g. ``C``, ``t_end``, a law's gains): a run takes
        them for every setting its user did not set (``bhq.engine.config.with_model_defaults``).
        Generated as the module's ``RUN_DEFAULTS``; every key is checked to be a setting
        when the model is generated (:func:`check_run_defaults`).
    """

    name: str
    description: str
    parameters: tuple[Parameter, ...]
    radius: sp.Symbol
    bodies: tuple[Body, ...] = ()
    joints: tuple[Joint, ...] = ()
    kinetic_energy: Callable[[Any], sp.Expr] | None = None
    potential_energy: Callable[[Any], sp.Expr] | None = None
    gravity: sp.Expr = sp.Float(9.81)
    no_spin: bool = True
    constraints: Callable[[Any], sp.Matrix] | None = None
    inputs: Callable[[Any], sp.Matrix] | None = None
    input_names: tuple[str, ...] | None = None
    independent: tuple[str, ...] | None = None
    law: tuple[str, str] = ("beta", "phi")
    default_controller: str | None = None
    mass: sp.Expr | None = None
    run_defaults: Mapping[str, Any] = field(default_factory=dict)

    @property
    def symbols(self) -> tuple[sp.Symbol, ...]:
        return tuple(p.symbol for p in self.parameters)


# == Validation ==========================================================================

#: Names a generated model module uses for itself (module-level names, function arguments,
#: locals of the laws and closed loops): a parameter or joint coordinate with one of these
#: names would be shadowed by them, or shadow them, inside the generated functions.  Found
#: by walking the committed modules (tests/test_robust_models.py keeps the two in step).
RESERVED_NAMES: frozenset[str] = frozenset(
    """
    A API Bbar C CONTACT CONTROLLERS DEFAULT_CONTROLLER DESCRIPTION FUSED_PATHS GAINS Gbar
    HEADING IDENTIFIABLE INPUT_NAMES LAW_Q LAW_V M Mbar NAME NO_SPIN P PARAMETERS P_NAMES
    Parameter Q_NAMES Q_UNITS RADIUS REGRESSOR_RANK RUN_DEFAULTS S SCHEMES SINGULAR_SET STATES
    Sdot TASKS V_NAMES contact_force dv slope slope_dir dw S_slide Mbar_slide Vbar_slide
    Gbar_slide Bbar_slide slip_jacobian contact_force_slide slide_terms
    Vbar attitude attitude_1 d dP ddxd ddyd denominator dvc dvc_traj dxd dyd dzr energy eps f
    fv fx fxx fxy fy fyy g gains h h_step k key kinetic_energy kwargs math namedtuple np numpy
    overrides p par parameters pc plant plant_1 pos pp q ref regressor s singular_margin
    singular_margin_1 sz tau v val values vc vc_traj w xd yd zr
    """.split()
)
#: Families of generated names that grow with the model (gains ``g_<gain>``, closed loops
#: ``rhs_…``/``smc_…``, numbered reference, disturbance, input and state entries, and the
#: accelerations ``dd<coordinate>`` of the contact force).
RESERVED_PATTERN = re.compile(
    r"^(?:g_.+|rhs_.+|smc_.+|d?zr\d+|dP\d+|dist\d+|u\d+|sp\d+|zeta\d+|xc\d+|dd.+)$"
)
#: The shell's coordinates (docs/derivation.md §1): their names and their rates' are taken.
_SHELL_Q = ("x", "y", "beta", "phi", "psi")


class ModelError(ValueError):
    """A model that cannot be generated (one line: what is wrong and where)."""


def _name_problem(name: str) -> str | None:
    """Why ``name`` cannot name a parameter or a coordinate in generated code (or None)."""
    if not name.isidentifier() or not name.isascii():
        return "is not a valid Python identifier"
    if keyword.iskeyword(name) or keyword.issoftkeyword(name):
        return "is a Python keyword"
    if name.startswith("_"):
        return "starts with '_' (reserved for the generated code's own names)"
    if name in RESERVED_NAMES or RESERVED_PATTERN.match(name):
        return "is a name the generated code uses itself"
    if hasattr(builtins, name):
        return "is a Python built-in name"
    return None


def _number(expr: Any, subs: dict, what: str) -> float:
    """``expr`` with the parameters at their defaults, as a finite float."""
    try:
        x = float(sp.sympify(expr).xreplace(subs))
    except (TypeError, ValueError, sp.SympifyError):
        raise ModelError(
            f"{what} is not a number once the parameters take their defaults: {expr}"
        ) from None
    if not math.isfinite(x):
        raise ModelError(f"{what} is not finite at the parameters' defaults ({x})")
    return x


def _vector(m: Any, shape: tuple[int, int], subs: dict, what: str) -> list[float]:
    """The entries of matrix ``m`` (of ``shape``) at the defaults, as finite floats."""
    try:
        mat = sp.Matrix(m)
    except (TypeError, ValueError, sp.SympifyError):
        raise ModelError(f"{what} is not a matrix: {m!r}") from None
    if mat.shape != shape:
        raise ModelError(f"{what} has shape {mat.shape}, not {shape}")
    return [_number(e, subs, what) for e in mat]


def _check_parameter(spec: ModelSpec, par: Any, names: list[str]) -> float:
    """One parameter's name and default (its value), given the names declared before it."""
    if not isinstance(par, Parameter) or not isinstance(par.symbol, sp.Symbol):
        raise ModelError(f"model '{spec.name}': parameter {par!r} is not a Parameter(symbol, …)")
    name = par.name
    why = _name_problem(name)
    if why:
        raise ModelError(f"model '{spec.name}': parameter name {name!r} {why}; rename it")
    if name in names:
        raise ModelError(f"model '{spec.name}': parameter {name!r} is declared twice")
    try:
        value = float(par.default)
    except (TypeError, ValueError):
        raise ModelError(
            f"model '{spec.name}': parameter {name} has default {par.default!r}, not a number"
        ) from None
    if not math.isfinite(value):
        raise ModelError(
            f"model '{spec.name}': parameter {name} has default {par.default!r}, not finite"
        )
    if par.positive and not value > 0:
        raise ModelError(
            f"model '{spec.name}': parameter {name} is declared positive but its default "
            f"is {value:g}"
        )
    return value


def _check_parameters(spec: ModelSpec) -> dict:
    """Every parameter (:func:`_check_parameter`) and the ``_c``/``_p`` names of the closed
    loops; returns the substitution symbol → default."""
    names: list[str] = []
    subs: dict = {}
    for par in tuple(spec.parameters):
        subs[par.symbol] = _check_parameter(spec, par, names)
        names.append(par.name)
    suffixed = {f"{n}{s}": n for n in names for s in ("_c", "_p")}
    for n in names:
        if n in suffixed:
            raise ModelError(
                f"model '{spec.name}': parameter name {n!r} clashes with the name the "
                f"generated closed loops give parameter {suffixed[n]!r}; rename it"
            )
    return subs


def _check_bodies(spec: ModelSpec, subs: dict) -> None:
    """Every body (fixed or on a joint): unique name, positive mass, finite inertia, offset."""
    bodies = list(spec.bodies) + [j.child for j in spec.joints if isinstance(j, Joint)]
    seen_bodies: set[str] = set()
    for b in bodies:
        if not isinstance(b, Body):
            raise ModelError(f"model '{spec.name}': {b!r} is not a Body")
        if b.name in seen_bodies:
            raise ModelError(f"model '{spec.name}': body {b.name!r} is declared twice")
        seen_bodies.add(b.name)
        what = f"model '{spec.name}': body {b.name!r}"
        if not _number(b.mass, subs, f"{what}: its mass") > 0:
            raise ModelError(f"{what} has a mass that is not positive at the defaults")
        _vector(b.inertia, (3, 3), subs, f"{what}: its inertia")
        _vector(b.offset, (3, 1), subs, f"{what}: its offset")


def _check_coordinate(what: str, j: Joint, coords: list[str], taken: set[str]) -> str:
    """A joint's coordinate: a SymPy symbol with a fresh valid name whose rate is fresh too."""
    if not isinstance(j.coordinate, sp.Symbol):
        raise ModelError(f"{what}: its coordinate {j.coordinate!r} is not a SymPy symbol")
    c = str(j.coordinate)
    why = _name_problem(c)
    if why:
        raise ModelError(f"{what}: coordinate name {c!r} {why}; rename it")
    rates = {f"d{x}" for x in coords}
    if c in coords or c in taken or c in rates:
        raise ModelError(
            f"{what}: coordinate name {c!r} is already a coordinate, a rate or a "
            "parameter of the model; rename it"
        )
    if f"d{c}" in taken | set(coords):
        raise ModelError(
            f"{what}: the rate d{c} of its coordinate {c!r} is already a parameter or a "
            "coordinate of the model; rename one of them"
        )
    return c


def _check_joints(spec: ModelSpec, subs: dict, taken: set[str]) -> None:
    """Every joint: unique name, a known parent, a kind, a coordinate, finite axis and origin."""
    coords = list(_SHELL_Q)
    children = {j.child.name for j in spec.joints if isinstance(j, Joint)}
    joint_names: set[str] = set()
    for j in spec.joints:
        if not isinstance(j, Joint):
            raise ModelError(f"model '{spec.name}': {j!r} is not a Joint")
        what = f"model '{spec.name}': joint {j.name!r}"
        if j.name in joint_names:
            raise ModelError(f"{what} is declared twice")
        joint_names.add(j.name)
        if j.parent != "shell" and j.parent not in children:
            raise ModelError(
                f"{what} hangs on body {j.parent!r}, which is not the shell nor any joint's "
                f"child (bodies on joints: {', '.join(sorted(children)) or 'none'})"
            )
        if j.kind not in ("revolute", "prismatic"):
            raise ModelError(f"{what} has kind {j.kind!r}; revolute or prismatic")
        coords.append(_check_coordinate(what, j, coords, taken))
        axis = _vector(j.axis, (3, 1), subs, f"{what}: its axis")
        if not math.hypot(*axis) > 0:
            raise ModelError(f"{what} has a zero axis {tuple(axis)}")
        _vector(j.origin, (3, 1), subs, f"{what}: its origin")


def validate(spec: ModelSpec) -> None:
    """Refuse a model that cannot be generated into a module that imports and runs.

    Guarantees, when this returns: the name is a module name; every parameter is a
    :class:`Parameter` on a SymPy symbol whose name is a valid Python identifier, not a
    keyword, not starting with ``_``, not a name the generated code uses
    (:data:`RESERVED_NAMES`, :data:`RESERVED_PATTERN`) nor a built-in; parameter names are
    unique (also with the ``_c``/``_p`` suffixes the closed loops give them), and none is
    a coordinate or a coordinate's rate; every default is a finite number, positive where
    the symbol is declared positive; the radius is one of the parameters; the model has a
    body (fixed or on a joint) or an energy function; body and joint names are unique; each
    joint's coordinate is a fresh valid name, its parent is the shell or another joint's
    child, its kind is revolute or prismatic and its axis and origin are finite 3-vectors
    at the defaults, the axis non-zero; every body's mass is finite and positive and its
    inertia and offset finite at the defaults; gravity is finite.

    Raises
    ------
    ModelError
        One line naming the first problem found.
    """
    if (
        not isinstance(spec.name, str)
        or not spec.name.isidentifier()
        or keyword.iskeyword(spec.name)
    ):
        raise ModelError(f"model name {spec.name!r} is not a valid Python module name")
    subs = _check_parameters(spec)
    names = [par.name for par in spec.parameters]
    if spec.radius not in subs:
        raise ModelError(
            f"model '{spec.name}': its radius {spec.radius} is not one of its parameters"
        )
    if not spec.bodies and not spec.joints and spec.kinetic_energy is None:
        raise ModelError(
            f"model '{spec.name}' has no bodies (and no kinetic_energy): nothing to derive"
        )
    for n in names:
        if n in _SHELL_Q or n in {f"d{c}" for c in _SHELL_Q}:
            raise ModelError(
                f"model '{spec.name}': parameter name {n!r} is a coordinate of the shell "
                "(or its rate); rename it"
            )
    _check_bodies(spec, subs)
    _check_joints(spec, subs, set(names))
    _number(spec.gravity, subs, f"model '{spec.name}': its gravity")


# == Run defaults ========================================================================

#: Settings a model may not give a default of its own: what chooses the model, its law and
#: its parameters (``default_controller`` and the parameters' defaults are the model's
#: say there), where the run is written, and the wall-clock limits, which count from
#: before the model is loaded.
RUN_DEFAULT_REFUSED: dict[str, str] = {
    "model": "a model cannot choose the model",
    "controller": "declare default_controller instead",
    "param": "a parameter's default is its Parameter's",
    "plant": "a parameter's default is its Parameter's",
    "out": "the output folder is the user's",
    "time_limit": "it counts from before the model is loaded",
    "derive_time_limit": "it counts from before the model is loaded",
}


def _run_default_value(kind: str, val: Any) -> Any:
    """``val`` as a value of a setting of ``kind`` (the settings table's kinds), or None."""

    def real(x: Any) -> bool:
        return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)

    if kind == "float" and real(val):
        return float(val)
    if kind == "vec" and isinstance(val, list | tuple) and val and all(real(x) for x in val):
        return tuple(float(x) for x in val)
    if kind == "int" and isinstance(val, int) and not isinstance(val, bool):
        return val
    if (kind, type(val)) in (("str", str), ("bool", bool)):
        return val
    if kind == "list" and isinstance(val, list | tuple) and all(isinstance(x, str) for x in val):
        return tuple(val)
    return None


def check_run_defaults(spec: ModelSpec, kinds: Mapping[str, str]) -> dict[str, Any]:
    """The model's run defaults, checked: every key a setting a model may default, every
    value of that setting's kind.

    Parameters
    ----------
    spec : ModelSpec
        The model (its ``run_defaults``).
    kinds : mapping of str to str
        Every run-time setting's name and kind (``float``, ``vec``, ``int``, ``str``,
        ``bool``, ``list``, ``map``), as the run time's settings table has them.

    Returns
    -------
    dict
        The defaults by sorted name, numbers as floats and vectors as tuples of floats
        (what the generated ``RUN_DEFAULTS`` holds).

    Raises
    ------
    ModelError
        One line naming the first key that is not such a setting, or the first value of
        the wrong kind.
    """
    what = f"model '{spec.name}': run_defaults"
    if not isinstance(spec.run_defaults, Mapping):
        raise ModelError(f"{what} must be a mapping of setting name to value")
    out: dict[str, Any] = {}
    for key in sorted(spec.run_defaults, key=str):
        val = spec.run_defaults[key]
        if key in RUN_DEFAULT_REFUSED:
            raise ModelError(
                f"{what}: {key!r} cannot be a model's default ({RUN_DEFAULT_REFUSED[key]})"
            )
        if key not in kinds:
            near = difflib.get_close_matches(str(key), list(kinds), n=1)
            hint = (
                f"; did you mean {near[0]!r}?"
                if near
                else " (the settings: bhq sim --print-config)"
            )
            raise ModelError(f"{what}: {key!r} is not a setting of a run{hint}")
        value = _run_default_value(kinds[key], val)
        if value is None:
            raise ModelError(f"{what}: {key} = {val!r} is not a value of a {kinds[key]} setting")
        out[key] = value
    return out
