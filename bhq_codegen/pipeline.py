"""The derivation, end to end: model file → SymPy objects → generated module text.

``derive(model)`` runs the steps in order, each a named function of its own
module:

1. :func:`bhq.codegen.kinematics.kinematics` — angles, ω, rolling and no-spin
   (Eqs. 1, 4, 6), and the frame of every body on its joints;
2. :mod:`bhq.codegen.lagrangian` — T, U, then M, V (Christoffel), G and B (Eq. 3);
3. :mod:`bhq.codegen.constraints` — A(q) and its null space S(q) (Eqs. 4-9);
4. :mod:`bhq.codegen.reduction` — Ṡ, M̄, V̄, B̄, Ḡ (Eqs. 10, 15);
5. :mod:`bhq.codegen.regressor` — φ, P and identifiability (Property 3, Eq. 44);
6. :mod:`bhq.codegen.laws` — the kinematic law v_c, v̇_c on this model's S (Eqs. 20-28);
7. :mod:`bhq.codegen.loops` — the closed loops of the model's controllers.

``module_text(derivation)`` then prints the generated module; it is a pure
function of the derivation, the model's source bytes and the SymPy version.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import sympy as sp

from . import constraints, contact, lagrangian, loops, reduction, sliding
from . import laws as laws_mod
from . import regressor as regressor_mod
from .algebra import trig_normal
from .emit import Arg, Function, header, render_module, source_hash
from .errors import BhqError
from .kinematics import Kinematics, kinematics
from .model import ModelError, ModelSpec, check_run_defaults
from .models import BUILTIN, load_model, model_source
from .paths import BUILTIN_PATHS
from .regressor import Regressor, reference_symbols

__all__ = [
    "API",
    "Derivation",
    "derive",
    "functions",
    "module_text",
    "model_files",
    "setting_kinds",
    "run_defaults",
]

#: Version of the generated modules' interface; the run time refuses another one.
API = 4

#: Units of the shell's coordinates (a joint's unit follows from its kind).
_SHELL_UNITS = ("m", "m", "rad", "rad", "rad")


@dataclass(frozen=True)
class Derivation:
    """Every symbolic object of one model.

    ``coordinates``/``rates`` are q and q̇, ``v`` the reduced velocities (a subset of
    the rates), ``zr``/``dzr`` the regressor's reference velocity symbols.
    """

    model: ModelSpec
    source: Path
    kin: Kinematics
    T: sp.Expr
    U: sp.Expr
    M: sp.Matrix
    V: sp.Matrix
    G: sp.Matrix
    B: sp.Matrix
    A: sp.Matrix
    S: sp.Matrix
    Sdot: sp.Matrix
    Mbar: sp.Matrix
    Vbar: sp.Matrix
    Bbar: sp.Matrix
    Gbar: sp.Matrix
    regressor: Regressor
    energy: sp.Expr
    kinetic: sp.Expr
    law: laws_mod.KinematicLaw
    v: tuple[sp.Symbol, ...]
    law_v: tuple[int, int]
    input_names: tuple[str, ...]
    #: The trajectory-tracking law on this model's S (None if ṗ is not linear in the law's
    #: two velocities alone).
    tracking: laws_mod.TrackingLaw | None = None
    #: The contact force [F_x, F_y, N] in (q, v, v̇) (:mod:`bhq.codegen.contact`).
    contact: sp.Matrix | None = None
    #: The sliding model: rolling rows dropped, Coulomb friction (:mod:`bhq.codegen.sliding`).
    sliding: sliding.Sliding | None = None

    @property
    def shell(self):
        return self.kin.shell

    @property
    def coordinates(self) -> tuple[sp.Symbol, ...]:
        return self.kin.coordinates

    @property
    def rates(self) -> tuple[sp.Symbol, ...]:
        return self.kin.rates

    @property
    def zr(self) -> tuple[sp.Symbol, ...]:
        return reference_symbols(len(self.v))[0]

    @property
    def dzr(self) -> tuple[sp.Symbol, ...]:
        return reference_symbols(len(self.v))[1]

    @property
    def dv(self) -> tuple[sp.Symbol, ...]:
        return contact.acceleration_symbols(self.v)

    @property
    def gravity(self) -> sp.Matrix:
        """The gravitational acceleration vector g (the floor's frame)."""
        return contact.gravity_acceleration(self.model)

    @property
    def q_units(self) -> tuple[str, ...]:
        joints = tuple("rad" if j.kind == "revolute" else "m" for j in self.model.joints)
        return _SHELL_UNITS + joints


def _input_names(model: ModelSpec, n: int) -> tuple[str, ...]:
    if model.input_names is not None:
        names = tuple(model.input_names)
    elif any(j.actuated for j in model.joints) and model.inputs is None:
        names = tuple(j.name for j in model.joints if j.actuated)
    else:
        names = tuple(f"tau{i + 1}" for i in range(n))
    if len(names) != n:
        raise ValueError(f"model '{model.name}': {len(names)} input names for {n} inputs")
    return names


#: The run time's settings table, read (never imported: the code generator is the layer
#: above the run time) for the names and kinds of the run's own settings.
_RUN_SETTINGS_FILE = Path(__file__).resolve().parent.parent / "engine" / "config.py"


def setting_kinds() -> dict[str, str]:
    """Every setting of a run, name → kind: the run's own (the ``_S(name, default, kind, …)``
    rows of ``engine/config.py``'s table, read with :mod:`ast`) and the controllers'
    (:func:`bhq.codegen.loops.setting_rows`, which that table takes in as they are).

    Raises
    ------
    BhqError
        The run time's table cannot be read, or holds no rows.
    """
    try:
        tree = ast.parse(_RUN_SETTINGS_FILE.read_text(encoding="utf-8"))
    except (OSError, SyntaxError, UnicodeDecodeError) as exc:
        raise BhqError(
            f"cannot read the run's settings table {_RUN_SETTINGS_FILE}: {exc}"
        ) from None
    kinds = {
        node.args[0].value: node.args[2].value
        for node in ast.walk(tree)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "_S"
        and len(node.args) >= 3 and all(isinstance(a, ast.Constant) for a in (node.args[0], node.args[2]))
    }  # fmt: skip
    if not kinds:
        raise BhqError(f"{_RUN_SETTINGS_FILE} holds no _S(name, default, kind, ...) settings rows")
    return {**kinds, **{row["name"]: row["kind"] for row in loops.setting_rows()}}


def run_defaults(model: ModelSpec) -> dict[str, Any]:
    """The model's run defaults as its generated ``RUN_DEFAULTS`` (sorted, checked against
    :func:`setting_kinds` by :func:`bhq.codegen.model.check_run_defaults`).

    Raises
    ------
    BhqError
        One line: a key that is not a setting a model may default, or a value of the wrong
        kind.
    """
    try:
        return check_run_defaults(model, setting_kinds())
    except ModelError as exc:
        raise BhqError(str(exc)) from None


def derive(model: ModelSpec | str, source: Path | None = None) -> Derivation:
    """Run the whole derivation for a model (a :class:`ModelSpec`, a built-in name or a path).

    ``source``: the model's file, for a :class:`ModelSpec` loaded from one (it is hashed
    into the generated header).
    """
    if isinstance(model, str):
        src = model_source(model)
        model = load_model(model)
    elif source is not None:
        src = Path(source)
    else:
        src = model_source(model.name) if model.name in BUILTIN else Path(model.name)
    run_defaults(model)  # a wrong key fails here, before the (slow) derivation
    own = model.symbols  # the regressor's parameters: the floor's angles stay in φ
    model = contact.with_gravity_parameters(model)
    kin = kinematics(model)
    q, qd = kin.coordinates, kin.rates
    T = lagrangian.kinetic_energy(model, kin)
    U = lagrangian.potential_energy(model, kin)
    M = lagrangian.mass_matrix(T, qd)
    Vc = lagrangian.coriolis_matrix(M, q, qd)
    G = lagrangian.gravity_vector(U, q)
    B = lagrangian.input_matrix(model, kin)
    A = constraints.constraint_matrix(model, kin)
    S = constraints.null_space_basis(model, kin, A)
    ind = constraints.independent_indices(model, kin)
    v = tuple(qd[i] for i in ind)
    red = reduction.reduce_dynamics(M, Vc, G, B, S, q, qd, v)
    rg = regressor_mod.regressor(red["Mbar"], red["Vbar"], red["Gbar"], own)
    names = [str(c) for c in q]
    try:
        law_v = tuple(ind.index(names.index(c)) for c in model.law)
    except ValueError:
        raise BhqError(
            f"model '{model.name}': the law's coordinates {model.law} must be independent"
        ) from None
    law = laws_mod.derive_law(S, model.radius, q, v, law_v)
    try:
        tracking = laws_mod.derive_tracking_law(S, model.radius, q, v, law_v)
    except ValueError:
        tracking = None
    energy = trig_normal(reduction.on_manifold(T + U, S, qd, v))
    kinetic = trig_normal(reduction.on_manifold(T, S, qd, v))
    gravity = contact.gravity_acceleration(model)
    force = contact.contact_force(model, kin, S, v, contact.acceleration_symbols(v), gravity)
    return Derivation(
        model, src, kin, T, U, M, Vc, G, B, A, S, red["Sdot"], red["Mbar"], red["Vbar"],
        red["Bbar"], red["Gbar"], rg, energy, kinetic, law, v, law_v,
        _input_names(model, B.cols), tracking, force,
        sliding.derive_sliding(model, kin, M, Vc, G, B, gravity),
    )  # fmt: skip


def args(d: Derivation) -> dict[str, Arg]:
    """The generated functions' argument vectors, by name."""
    units = ", ".join(f"{c} ({u})" for c, u in zip(d.coordinates, d.q_units, strict=True))
    return {
        "q": Arg("q", d.coordinates, f"configuration: {units}"),
        "v": Arg("v", d.v, "reduced velocity, the rates of the independent coordinates"),
        "dv": Arg("dv", d.dv, "its time derivative v̇"),
        "p": Arg("p", d.model.symbols, "parameters, see PARAMETERS"),
        "zr": Arg("zr", d.zr, "reference velocity z_r"),
        "dzr": Arg("dzr", d.dzr, "its derivative"),
    }


def functions(d: Derivation) -> list[Function]:
    """The generated functions of one model, in file order."""
    a = args(d)
    q, v, p, zr, dzr = a["q"], a["v"], a["p"], a["zr"], a["dzr"]
    rg = d.regressor
    beta = d.coordinates[2]
    fns = [
        Function("A", (q, p), d.A, "Constraint matrix A(q), A q̇ = 0: rolling without slip (rows 1-2,\nEq. 4) and, if the model has it, no spin about the vertical (row 3, Eq. 6)."),
        Function("S", (q, p), d.S, "Null-space basis S(q), q̇ = S(q) v (Eqs. 2, 9); A S = 0."),
        Function("Sdot", (q, v, p), d.Sdot, "Ṡ = Σ ∂S/∂q_i q̇_i along q̇ = S v (Eq. 10)."),
        Function("M", (q, p), d.M, "Full inertia matrix M(q) = ∂²T/∂q̇² (Eq. 3)."),
        Function("Mbar", (q, p), d.Mbar, "Reduced inertia M̄ = SᵀMS (Eq. 15)."),
        Function("Vbar", (q, v, p), d.Vbar, "Reduced Coriolis/centripetal matrix V̄ = Sᵀ(MṠ + VS) (Eq. 15),\nV in Christoffel form so that dM̄/dt − 2V̄ is skew-symmetric (Property 2)."),
        Function("Bbar", (q, p), d.Bbar, "Reduced input matrix B̄ = SᵀB (Eq. 15)."),
        Function("Gbar", (q, p), sp.Matrix(d.Gbar), "Reduced gravity vector Ḡ = Sᵀ ∂U/∂q."),
        Function("regressor", (q, v, zr, dzr, p), rg.phi, f"Regressor φ(q, q̇, z_r, ż_r) with M̄ ż_r + V̄ z_r + Ḡ = φ P (Property 3,\nEqs. 43-44); P = [{', '.join(str(e) for e in rg.P)}]."),
        Function("P", (p,), sp.Matrix(rg.P), "The parameter combinations P of the regressor (Eq. 43)."),
        Function("energy", (q, v, p), d.energy, "Total energy T + U on q̇ = S v."),
        Function("kinetic_energy", (q, v, p), d.kinetic, "Kinetic energy T on q̇ = S v."),
        Function("contact_force", (q, a["v"], a["dv"], p), d.contact, "Force of the floor on the shell at the contact point, [F_x, F_y, N] (N):\nthe whole robot's momentum balance F = M a_G − M g on q̇ = S v, q̈ = Ṡ v + S v̇\n(docs/contact.md). N is the normal force, (F_x, F_y) the friction force rolling needs;\nthe friction coefficient it needs is μ_req = |(F_x, F_y)| / N."),
        Function("singular_margin", (q,), sp.Matrix([sp.cos(beta)]), "cos β: zero on the singular set of the Z-Y-X angles (the shaft vertical,\nthe gimbal lock); its sign changes where a trajectory crosses it.", flat=True),
        Function("attitude", (q,), sp.Matrix(list(d.shell.rotation)), "The shell's attitude R = Rz(psi) Ry(beta) Rx(phi) (shell frame -> ground, docs/derivation.md §1),\nrow-major: [R11, R12, R13, R21, ..., R33].", flat=True),
    ]  # fmt: skip
    fns += sliding_functions(d)
    fns += laws_mod.law_functions(d.law, q, v, p)
    if d.tracking is not None:
        fns += laws_mod.tracking_functions(d.tracking, q, v, p)
    closed = loops.loop_functions(d)
    fns += closed
    fns += loops.fused_functions(closed)
    return fns


def sliding_functions(d: Derivation) -> list[Function]:
    """The sliding model's generated functions (none for a model without one)."""
    s = d.sliding
    if s is None:
        return []
    q, p = args(d)["q"], args(d)["p"]
    w = Arg("w", s.w, "sliding velocity: (dx, dy), then the rates of v")
    dw = Arg("dw", s.dw, "its time derivative")
    return [
        Function("S_slide", (q, p), s.S, "Sliding: q̇ = S_s(q) w, x and y free (the no-spin row kept where the model has it)."),
        Function("Mbar_slide", (q, p), s.Mbar, "Sliding: M̄_s = S_sᵀ M S_s."),
        Function("Vbar_slide", (q, w, p), s.Vbar, "Sliding: V̄_s = S_sᵀ(M Ṡ_s + V S_s), Christoffel form."),
        Function("Gbar_slide", (q, p), sp.Matrix(s.Gbar), "Sliding: Ḡ_s = S_sᵀ ∂U/∂q."),
        Function("Bbar_slide", (q, p), s.Bbar, "Sliding: B̄_s = S_sᵀ B."),
        Function("slip_jacobian", (q, p), s.J, "Slip velocity of the contact point u_s = J_s(q) w (the rolling rows of A times S_s);\nJ_sᵀ F is the generalised force of a force F at the contact point."),
        Function("contact_force_slide", (q, w, dw, p), s.force, "Sliding: the floor's force [F_x, F_y, N] = M a_G − M g on q̇ = S_s w, q̈ = Ṡ_s w + S_s ẇ."),
        Function("slide_terms", (q, w, p), slide_terms(s), "Sliding, one state's terms at once (what a run steps on, engine/run/sliding.py), flat:\nM̄_s (row-major), B̄_s (row-major), V̄_s w + Ḡ_s, J_s (row-major), n₀ and n₁ of\nN = n₀ + n₁·ẇ (the momentum balance's normal force, affine in ẇ)."),
    ]  # fmt: skip


def slide_terms(s: sliding.Sliding) -> sp.Matrix:
    """The flat column of ``slide_terms``: M̄_s, B̄_s, V̄_s w + Ḡ_s, J_s, n₀, n₁ (row-major)."""
    w = sp.Matrix(s.w)
    N = s.force[2]
    zero = {d: 0 for d in s.dw}
    n1 = [sp.diff(N, d) for d in s.dw]
    parts = [*s.Mbar, *s.Bbar, *(s.Vbar * w + s.Gbar), *s.J, N.subs(zero), *n1]
    return sp.Matrix(parts)


_PREAMBLE = '''
from collections import namedtuple

Parameter = namedtuple("Parameter", "name default unit description positive")

#: Interface version of this generated module (the run time checks it).
API = {api}

#: Model name and description.
NAME = {name!r}
DESCRIPTION = {description!r}

#: Physical parameters, in the order of the vector ``p``; ``positive``: must be > 0.
PARAMETERS = (
{params}
)

#: Generalised coordinates q (with units), reduced velocities v and inputs.
Q_NAMES = {qnames!r}
Q_UNITS = {qunits!r}
V_NAMES = {vnames!r}
INPUT_NAMES = {inames!r}

#: Indices into q of the contact point's centre (x, y) and of the heading psi; into v of the
#: kinematic law's (steer, drive) rates (Eq. 23) and into q of their coordinates; into p of
#: the radius.
CONTACT = (0, 1)
HEADING = 4
LAW_V = {law_v!r}
LAW_Q = {law_q!r}
RADIUS = {radius}
NO_SPIN = {no_spin!r}
SINGULAR_SET = "cos(beta) = 0: the shaft is vertical (gimbal lock of the Z-Y-X angles)"

#: Entries of the regressor's parameter vector P (Eq. 43), and a basis of the
#: combinations of P that the dynamics can identify (rank of φ over states).
P_NAMES = {pnames!r}
IDENTIFIABLE = {ident!r}
REGRESSOR_RANK = {rank}

#: Controllers whose closed loops (``rhs_<controller>``) this module carries, the default
#: one, each one's gain names (the vector ``g``) and own states (after q and v in ``y``).
CONTROLLERS = {controllers!r}
DEFAULT_CONTROLLER = {default!r}
#: The model's own defaults of run-time settings (bhq.engine.config.SETTINGS names): a run
#: takes them for every setting its user did not set (bhq.engine.config.with_model_defaults).
RUN_DEFAULTS = {run_defaults!r}
GAINS = {gains!r}
STATES = {states!r}
#: The tasks each controller's closed loop is generated for: ``path`` (``rhs_<controller>``,
#: the law of Eqs. 20-26 on fv) and ``trajectory`` (``rhs_<controller>_traj``, the
#: trajectory-tracking law on ref, docs/tracking.md).
TASKS = {tasks!r}
#: What each controller's closed loop asks of an integrator (bhq.codegen.controllers.base):
#: ``kind`` smooth (explicit schemes), stiff (implicit schemes) or set-valued (the set-valued
#: implicit Euler step with the exact sgn), ``auto`` the integrator ``--method auto`` takes;
#: ``smoothed_by`` a gain that, when > 0 (a boundary layer), makes the loop the ``smoothed``
#: scheme; ``functions`` and ``settings`` the generated helpers and the settings its step uses.
SCHEMES = {schemes!r}

#: Built-in paths every closed loop with a path argument is also generated fused with:
#: ``<loop>__<path>`` (e.g. ``rhs_pd__parabola``), the arguments of ``<loop>`` without ``fv``.
FUSED_PATHS = {fused!r}


def parameters(overrides=None, **kwargs):
    """Parameter vector ``p`` from the defaults and a mapping (or keywords) of overrides.

    Raises ``KeyError`` naming the valid parameters for an unknown name.
    """
    values = {{par.name: par.default for par in PARAMETERS}}
    for key, val in {{**dict(overrides or {{}}), **kwargs}}.items():
        if key not in values:
            raise KeyError(f"unknown parameter {{key!r}}; valid: {{', '.join(values)}}")
        values[key] = float(val)
    return numpy.array([values[par.name] for par in PARAMETERS])
'''


def module_text(d: Derivation, command: str | None = None) -> str:
    """Full text of ``generated/<model>.py``."""
    m = d.model
    try:
        shown = d.source.resolve().relative_to(Path(__file__).resolve().parent.parent)
    except ValueError:
        shown = d.source.name
    cmd = command or (
        f"bhq generate --model {m.name}" if m.name in BUILTIN else f"bhq generate --model {shown}"
    )
    head = header(
        source=f"{shown} (model '{m.name}')",
        command=cmd,
        sympy_version=sp.__version__,
        source_hash=source_hash(d.source),
        title=f"Model '{m.name}': kinematics, reduced dynamics, regressor, kinematic law and closed loops.\n\n{m.description}\n",
    )
    params = "\n".join(
        f"    Parameter({p.name!r}, {p.default!r}, {p.unit!r}, {p.description!r}, {p.positive!r}),"
        for p in m.parameters
    )
    rg = d.regressor
    ctrls = loops.controllers_of(d)
    pre = _PREAMBLE.format(
        api=API,
        name=m.name,
        description=m.description,
        params=params,
        qnames=tuple(str(c) for c in d.coordinates),
        qunits=d.q_units,
        vnames=tuple(str(s) for s in d.v),
        inames=d.input_names,
        law_v=d.law_v,
        law_q=tuple(list(d.rates).index(d.v[i]) for i in d.law_v),
        radius=list(m.symbols).index(m.radius),
        no_spin=bool(m.no_spin and m.constraints is None),
        pnames=tuple(str(e) for e in rg.P),
        ident=tuple(str(e) for e in rg.identifiable),
        rank=rg.rank,
        controllers=ctrls,
        default=m.default_controller or ("pd" if "pd" in ctrls else ctrls[0]),
        run_defaults=run_defaults(m),
        gains=loops.gain_names(d),
        states=loops.state_names(d),
        tasks=loops.task_names(d),
        schemes=loops.schemes(d),
        fused=tuple(p.name for p in BUILTIN_PATHS if not p.segments),
    )
    return render_module(head, pre, functions(d))


def model_files(names: list[str], outdir: Path) -> dict[Path, str]:
    """Texts of the generated modules for the given models, keyed by target path."""
    out: dict[Path, str] = {}
    for name in names:
        d = derive(name)
        out[outdir / f"{d.model.name}.py"] = module_text(d)
    return out
