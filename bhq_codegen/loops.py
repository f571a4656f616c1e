"""The closed loops: each controller's law together with the plant, written once, symbolically.

Every law of the project is a controller (one module of :mod:`bhq.codegen.controllers`,
a subclass of :class:`bhq.codegen.controllers.base.Controller`, listed in :data:`REGISTRY`
here) written as SymPy expressions over the model's derivation with the parts of
:mod:`bhq.codegen.closedloop`.  This module gathers them: each is generated into the
model's module as a *closed-loop function*: a batch function
on arrays with a leading batch axis and a scalar function ``<name>_1`` on plain floats
that returns a tuple (nothing packed into arrays), both from one CSE.  ``bhq sim`` and
``bhq sweep`` call the same generated functions; the run time writes no law.

State and arguments (n_q coordinates, n_v reduced velocities, n_u inputs, L regressor
parameters):

``y``   the state: ``[q | v | controller states]`` (kinematic loop: ``[q]``);
``fv``  the path at the contact point, ``[f, f_x, f_y, f_xx, f_xy, f_yy]`` (Eq. 19); in the
        trajectory-tracking variants (``<name>_traj``) the reference at t,
        ``ref = [x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d]`` (docs/tracking.md);
``d``   a disturbance on the inputs (N m): the plant sees B̄ (τ − d), so for the
        paper's models (B̄ = I₂) it is the τ_d of Eq. (38);
``g``   the controller's gains (names in ``GAINS[controller]`` of the module);
``pc``, ``pp``  the controller's and the plant's parameter vectors (they differ under
        model error);
``dP``  P(pc) − P(pp) (PD only, see below).

Outputs (one flat column): ``dy`` (the state's derivative), ``tau`` (n_u), ``a`` (n_v,
the acceleration the plant adds to what the controller imposes; below), ``vc`` (the
law's two velocities, Eq. 26), ``den`` (the law's normalised singular-set measure) and,
for the SMC, ``s`` (2).

The plant (Eq. 38) is M̄ₚ v̇ + V̄ₚ v + Ḡₚ = B̄ₚ (τ − d) with the plant's parameters.  A
controller that cancels the model imposes an acceleration u; the plant adds
a = M̄ₚ⁻¹ r, r = B̄ₚ(τ − d) − M̄ₚ u − V̄ₚ v − Ḡₚ, the part it did not cancel, so
v̇ = u + a is the plant for any u.  For the PD law (Eqs. 27-29) with τ = B̄꜀⁻¹(M̄꜀ u +
V̄꜀ v + Ḡ꜀) + ε and a parameter-free B̄, the regressor identity (Property 3) gives
exactly r = φ(q, v, z_r = v, ż_r = u)·(P꜀ − Pₚ) + B̄(ε − d): with an exact model, no
disturbance and ε = 0, r is zero to the last bit and v̇ = u even where M̄ is singular (the
``ball`` model's gimbal lock, M̄₂₂ = θ cos²β), which the run time detects by a ≠ 0.  The
solve M̄ₚ⁻¹ r is an LDLᵀ factorisation written out on the entries of M̄ₚ (symmetric
positive definite, proved), so it is exact in structure and costs O(n_v³) flops.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from .closedloop import Ctx, plant_function
from .controllers import kinematic, pd, pendulum, smc
from .controllers.base import Controller
from .emit import Function
from .emit import fuse as emit_fuse
from .paths import BUILTIN_PATHS, derivatives

__all__ = [
    "REGISTRY",
    "carried",
    "controllers_of",
    "gain_names",
    "state_names",
    "task_names",
    "schemes",
    "setting_rows",
    "gain_sources",
    "loop_functions",
    "fused_functions",
    "fused_name",
]

#: Every controller the code generator knows, in ``--controller`` order.  To add one, write
#: a module of :mod:`bhq.codegen.controllers` defining a subclass of
#: :class:`~bhq.codegen.controllers.base.Controller` and list its instance here.
REGISTRY: tuple[Controller, ...] = (
    kinematic.CONTROLLER,
    pd.CONTROLLER,
    smc.CONTROLLER,
    pendulum.CONTROLLER,
)


def carried(d) -> tuple[Controller, ...]:
    """The controllers the model of derivation ``d`` carries, in registry order."""
    return tuple(c for c in REGISTRY if c.applies(d))


def controllers_of(d) -> tuple[str, ...]:
    """The controllers whose closed loops the model's module carries."""
    return tuple(c.name for c in carried(d))


def gain_names(d) -> dict[str, tuple[str, ...]]:
    """Each carried controller's gain names."""
    return {c.name: c.gains for c in carried(d)}


def state_names(d) -> dict[str, tuple[str, ...]]:
    """Each carried controller's own states, after q and v in the state vector."""
    return {c.name: tuple(c.states(d)) for c in carried(d)}


def task_names(d) -> dict[str, tuple[str, ...]]:
    """Each carried controller's tasks (``trajectory`` only where the model has the law)."""
    return {
        c.name: tuple(t for t in c.tasks if t == "path" or d.tracking is not None)
        for c in carried(d)
    }


def schemes(d) -> dict[str, dict[str, Any]]:
    """Each carried controller's ``SCHEMES`` entry: what its loop asks of an integrator
    (:class:`bhq.codegen.controllers.base.Scheme`)."""
    return {c.name: c.scheme.as_dict() for c in carried(d)}


def setting_rows() -> tuple[dict[str, Any], ...]:
    """Every controller's user settings (rows of :func:`bhq.codegen.controllers.base.setting`),
    in registry order.

    Raises
    ------
    ValueError
        Two controllers declaring the same setting differently.
    """
    rows: dict[str, dict[str, Any]] = {}
    for c in REGISTRY:
        for row in c.setting_rows():
            old = rows.setdefault(row["name"], row)
            if old != row:
                raise ValueError(f"setting {row['name']} is declared twice, differently")
    return tuple(rows.values())


def gain_sources() -> dict[str, tuple[str, int | None]]:
    """Where every controller's gains come from: gain name → (setting, index or None), in
    registry and gain order.

    Raises
    ------
    ValueError
        A gain with no source, or one gain name with two sources.
    """
    out: dict[str, tuple[str, int | None]] = {}
    for c in REGISTRY:
        for gain, src in c.sources().items():
            if out.setdefault(gain, src) != src:
                raise ValueError(f"gain {gain} has two sources, {out[gain]} and {src}")
    return out


_TRAJ_NOTE = (
    "Trajectory-tracking variant (docs/tracking.md): the law's input is ref = [xd, yd, dxd,\n"
    "dyd, ddxd, ddyd] at t and vc is the tracking law vc_traj; den is 2 det J / |J|_F^2.\n\n"
)


def _traj_variant(fn: Function) -> Function:
    return replace(fn, name=f"{fn.name}_traj", doc=_TRAJ_NOTE + fn.doc)


def loop_functions(d) -> list[Function]:
    """Every closed-loop function of the model: the open loop, then each carried controller's,
    then the trajectory-tracking variants (the same controller code on the other law)."""
    cx = Ctx(d)
    fns = [plant_function(cx)]
    for c in carried(d):
        fns += c.functions(cx)
    tasks = task_names(d)
    ct = Ctx(d, "trajectory")
    for c in carried(d):
        if "trajectory" in tasks[c.name]:
            fns += [_traj_variant(f) for f in c.functions(ct)]
    return fns


def fused_name(name: str, path: str) -> str:
    """Name of the closed loop ``name`` fused with the built-in path ``path``
    (``rhs_pd__parabola``; ``circle-line`` → ``circle_line``)."""
    return f"{name}__{path.replace('-', '_')}"


def fused_functions(fns: list[Function]) -> list[Function]:
    """Every closed loop that takes the path (an ``fv`` argument), fused with each built-in path.

    ``<name>__<path>`` takes the arguments of ``<name>`` without ``fv`` and computes the
    path's derivatives [f, f_x, f_y, f_xx, f_xy, f_yy] (Eq. 19) at the state's (x, y) itself,
    in one CSE with the plant and the law (:func:`bhq.codegen.emit.fuse`): one function of
    plain floats per model, controller and path, nothing packed in between.  Any
    controller's loop gets its fused forms (nothing here names a controller).
    """
    out = []
    for p in BUILTIN_PATHS:
        if p.segments:  # a path made of pieces: its loop takes the active segment's fv
            continue
        fv = derivatives(p.expr)
        for fn in fns:
            if not fn.flat or all(a.name != "fv" for a in fn.args):
                continue
            doc = (
                f"{fn.name} on the built-in path {p.name!r} (f = {p.formula}, {p.ref}): the\n"
                "path's derivatives fv are computed inside, from one CSE with the loop.\n"
                f"Arguments and outputs as {fn.name}, without fv."
            )
            out.append(emit_fuse(fn, "fv", fv, fused_name(fn.name, p.name), doc))
    return out
