"""Cheap, exact canonical forms for trigonometric polynomials.

The quantities of this project (M, V, S, M̄, V̄, φ …) are polynomials in the
velocities, the parameters and ``sin``/``cos`` of the angles.  Modulo the
identity ``sin² a + cos² a = 1`` every such polynomial has exactly one
representation in which no ``sin a`` appears to a power above one.  Reducing to
that form (:func:`trig_normal`) is a handful of ``expand`` calls, far cheaper
than ``simplify()`` and, unlike it, a *complete* zero test: an expression
vanishes identically iff its normal form is ``0``.  The symbolic proofs
(A·S = 0, M̄ = M̄ᵀ, Property 2, the regressor identity) rest on this.

Rational expressions are handled by normalising numerator and denominator.
"""

from __future__ import annotations

import sympy as sp

__all__ = ["trig_normal", "is_zero", "normal_matrix"]


def _reduce_sin_powers(e: sp.Expr) -> sp.Expr:
    def is_sin_pow(a: sp.Basic) -> bool:
        return a.is_Pow and isinstance(a.base, sp.sin) and a.exp.is_Integer and a.exp >= 2

    def rewrite(a: sp.Pow) -> sp.Expr:
        k = int(a.exp)
        arg = a.base.args[0]
        return sp.sin(arg) ** (k % 2) * (1 - sp.cos(arg) ** 2) ** (k // 2)

    return e.replace(is_sin_pow, rewrite)


def trig_normal(e: sp.Expr) -> sp.Expr:
    """Canonical form of a trigonometric polynomial (``sin`` degree ≤ 1 per angle).

    Compound angles are first expanded (``sin 2β → 2 sin β cos β``) so the
    form depends only on the single angles.
    """
    e = sp.sympify(e)
    if e.has(sp.sin, sp.cos) and any(not (a.args[0].is_Symbol) for a in e.atoms(sp.sin, sp.cos)):
        e = sp.expand_trig(e)
    num, den = sp.fraction(sp.together(e)) if _has_denominator(e) else (e, sp.S.One)
    num = sp.expand(_reduce_sin_powers(sp.expand(num)))
    if den != 1:
        den = sp.expand(_reduce_sin_powers(sp.expand(den)))
        return num / den
    return num


def _has_denominator(e: sp.Expr) -> bool:
    return any(p.exp.is_negative for p in e.atoms(sp.Pow) if p.exp.is_number)


def normal_matrix(m: sp.MatrixBase) -> sp.Matrix:
    """:func:`trig_normal` applied entry by entry."""
    return sp.Matrix(m.shape[0], m.shape[1], [trig_normal(v) for v in m])


def is_zero(e: sp.Basic) -> bool:
    """Exact zero test for trigonometric polynomials (and matrices of them)."""
    if isinstance(e, sp.MatrixBase):
        return all(is_zero(v) for v in e)
    return trig_normal(e) == 0
