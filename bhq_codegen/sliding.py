"""The sliding model beside the rolling one (docs/contact.md §4).

When the friction a rolling motion needs exceeds what the floor gives (μ_req > μ), the two
rolling rows of A(q) no longer hold: the contact point slips.  The sliding model keeps the
same Lagrangian and the model's other constraints (the no-spin row of ``ball`` and ``paper``;
none for ``bhq1``), frees x and y, and applies Coulomb friction at the contact point:

    w = (ẋ, ẏ, v),   q̇ = S_s(q) w,   u_s = J_s(q) w   (the slip velocity, J_s = A_roll S_s),
    M̄_s ẇ + V̄_s w + Ḡ_s = B̄_s τ + J_sᵀ F_f,   F_f = −μ_k N u_s/|u_s|,

with M̄_s = S_sᵀ M S_s, V̄_s = S_sᵀ(M Ṡ_s + V S_s), Ḡ_s = S_sᵀ G, B̄_s = S_sᵀ B (Eq. 15 on
the larger null space): the rolling rows are the contact point's velocity, so J_sᵀ F is the
generalised force of a force F there.  The normal force is the momentum balance's again,
N = [M a_G − M g]_z, affine in ẇ: N = n₀(q, w) + n₁(q)·ẇ, so at each state

    (M̄_s + μ_k J_sᵀ û n₁) ẇ = B̄_s τ − V̄_s w − Ḡ_s − μ_k J_sᵀ û n₀,    û = u_s/|u_s|,

one linear system (solved at run time, :mod:`bhq.engine.run.sliding`).  The generated
pieces: ``S_slide``, ``Mbar_slide``, ``Vbar_slide``, ``Gbar_slide``, ``Bbar_slide``,
``slip_jacobian`` (J_s) and ``contact_force_slide`` (the balance's [F_x, F_y, N] in (q, w, ẇ)).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import sympy as sp

from . import constraints, contact, reduction
from .algebra import normal_matrix
from .errors import BhqError
from .kinematics import Kinematics
from .model import ModelSpec

__all__ = ["Sliding", "derive_sliding"]


@dataclass(frozen=True)
class Sliding:
    """The sliding model's symbolic pieces (see the module docstring)."""

    w: tuple[sp.Symbol, ...]
    dw: tuple[sp.Symbol, ...]
    S: sp.Matrix
    Mbar: sp.Matrix
    Vbar: sp.Matrix
    Gbar: sp.Matrix
    Bbar: sp.Matrix
    J: sp.Matrix
    force: sp.Matrix


def _free_model(model: ModelSpec) -> ModelSpec:
    """The model with the rolling rows dropped: its other constraint (no spin) kept, x and y
    independent."""
    names = ["x", "y", "beta", "phi"] + ([] if model.no_spin else ["psi"])
    names += [str(j.coordinate) for j in model.joints]
    if model.no_spin:
        return replace(model, constraints=lambda k: k.no_spin, independent=tuple(names))
    return replace(model, constraints=lambda k: sp.zeros(0, 1), independent=tuple(names))


def derive_sliding(
    model: ModelSpec, kin: Kinematics, M, Vc, G, B, gravity: sp.Matrix
) -> Sliding | None:
    """The sliding model of ``model`` (None for a model with its own constraints or
    independent velocities: which of its rows are rolling is not known)."""
    if model.constraints is not None or model.independent is not None:
        return None
    free = _free_model(model)
    A = constraints.constraint_matrix(free, kin)
    try:
        S = constraints.null_space_basis(free, kin, A)
    except BhqError:
        return None
    q, qd = kin.coordinates, kin.rates
    w = tuple(qd[i] for i in constraints.independent_indices(free, kin))
    dw = contact.acceleration_symbols(w)
    red = reduction.reduce_dynamics(M, Vc, G, B, S, q, qd, w)
    J = normal_matrix(kin.rolling.jacobian(list(qd)) * S)
    force = contact.contact_force(model, kin, S, w, dw, gravity)
    return Sliding(w, dw, S, red["Mbar"], red["Vbar"], red["Gbar"], red["Bbar"], J, force)
