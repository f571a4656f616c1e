"""Controllability of the rolling shell: the Lie brackets of S's columns (docs/tracking.md §3).

The kinematics q̇ = S(q) v = g₁(q) β̇ + g₂(q) φ̇ (Eqs. 2, 9) is a driftless system with two
inputs on the five coordinates q = [x, y, β, φ, ψ].  By Chow's theorem it is controllable
(every configuration reachable from every other: position *and* attitude) where the
vector fields g₁, g₂ and their iterated Lie brackets

    [f, g] = (∂g/∂q) f − (∂f/∂q) g

span all five directions.  For the paper's shell

    g₁ = (R cos ψ, R sin ψ, 1, 0, 0),   g₂ = (R sin ψ cos β, −R cos ψ cos β, 0, 1, sin β),
    [g₁, g₂] = (0, 0, 0, 0, cos β),
    [g₁, [g₁, g₂]] = (R sin ψ cos β, −R cos ψ cos β, 0, 0, −sin β),
    [g₂, [g₁, g₂]] = (−R cos² β cos ψ, −R cos² β sin ψ, 0, 0, 0),

and det[g₁, g₂, [g₁, g₂], [g₁, [g₁, g₂]], [g₂, [g₁, g₂]]] = −R² cos⁴ β: the rank is 5
wherever cos β ≠ 0 (the degree of nonholonomy is 3).  On cos β = 0 the coordinates
themselves are singular (the gimbal lock of the Z-Y-X angles, docs/derivation.md §1), not
the robot.  Two inputs for five directions: Brockett's necessary condition fails (the map
(q, v) ↦ S(q) v cannot cover a neighbourhood of 0 in ℝ⁵), so no continuous static
feedback stabilises a configuration; :mod:`bhq.engine.tasks.planner` plans and feeds back.

Everything here is exact: the determinant is reduced to the trigonometric normal form of
:mod:`bhq.codegen.algebra` (no ``simplify``).
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from .algebra import normal_matrix, trig_normal

__all__ = ["lie_bracket", "Brackets", "brackets"]


def lie_bracket(f: sp.Matrix, g: sp.Matrix, q) -> sp.Matrix:
    """[f, g] = (∂g/∂q) f − (∂f/∂q) g, in trigonometric normal form."""
    qs = sp.Matrix(list(q))
    return normal_matrix(g.jacobian(qs) * f - f.jacobian(qs) * g)


@dataclass(frozen=True)
class Brackets:
    """The fields of S (the law's two columns), their brackets up to depth 3 and the span.

    Attributes
    ----------
    fields : tuple of sympy.Matrix
        g₁, g₂, [g₁, g₂], [g₁, [g₁, g₂]], [g₂, [g₁, g₂]] (columns of length n_q).
    matrix : sympy.Matrix n_q × 5
    determinant : sympy.Expr or None
        det of ``matrix`` when n_q = 5 (trigonometric normal form), else None.
    """

    fields: tuple[sp.Matrix, ...]
    matrix: sp.Matrix
    determinant: sp.Expr | None


def brackets(S: sp.Matrix, q, columns: tuple[int, int] = (0, 1)) -> Brackets:
    """The Lie brackets of two columns of ``S`` (default the law's β̇ and φ̇ columns)."""
    g1, g2 = S[:, columns[0]], S[:, columns[1]]
    g12 = lie_bracket(g1, g2, q)
    g112 = lie_bracket(g1, g12, q)
    g212 = lie_bracket(g2, g12, q)
    fields = (g1, g2, g12, g112, g212)
    M = sp.Matrix.hstack(*fields)
    det = trig_normal(M.det(method="berkowitz")) if M.rows == 5 else None
    return Brackets(fields, M, det)
