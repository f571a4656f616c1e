"""The written-out DOP853 of :mod:`bhq.engine.integrate.dop853` is its Butcher tableau.

The stages, the error norm and the dense output's extra stages are straight-line code over
lists in the module (ruff sees every line; nothing is generated at import).  This test derives
that text from the tableau's coefficients (A, B, C, E3, E5: Hairer's, SciPy's) term by term and
asserts the module holds exactly it, and that one step of it integrates y' = -y to 8th order.
"""

from __future__ import annotations

import inspect
import math

from bhq.engine.integrate import dop853
from bhq.engine.integrate.dop853 import E3, E5, N_STAGES, N_STAGES_EXTENDED, A, B, C


def _stage_source() -> str:
    """The stages and the error norm as straight-line code over lists, from the tableau."""
    n = N_STAGES
    L = ["def _rk(fun, t, y, f, h):", "    k0 = f"]

    def comb(row, upto):
        terms = [(j, row[j]) for j in range(upto) if row[j] != 0.0]
        names = ", ".join(f"q{j}" for j, _ in terms)
        s = " + ".join(f"{a!r} * q{j}" for j, a in terms)
        return names, s, ", ".join(f"k{j}" for j, _ in terms)

    for s in range(1, n):
        names, expr, ks = comb(A[s], s)
        L.append(
            f"    k{s} = fun(t + {C[s]!r} * h, [y_ + h * ({expr}) for y_, {names} in zip(y, {ks})])"
        )
    names, expr, ks = comb(B, n)
    L.append(f"    y_new = [y_ + h * ({expr}) for y_, {names} in zip(y, {ks})]")
    L.append("    f_new = fun(t + h, y_new)")
    L.append(f"    return y_new, f_new, [{', '.join(f'k{j}' for j in range(n))}, f_new]")
    L.append("")
    L.append("")
    L.append("def _err(K, h, y, y_new, rtol, atol):")
    L.append('    """SciPy\'s DOP853 error norm (RMS, 5th- and 3rd-order estimators)."""')
    L.append(f"    {', '.join(f'k{j}' for j in range(n + 1))} = K")
    e5 = [(j, E5[j]) for j in range(n + 1) if E5[j] != 0.0]
    e3 = [(j, E3[j]) for j in range(n + 1) if E3[j] != 0.0]
    qs = sorted({j for j, _ in e5} | {j for j, _ in e3})
    L.append("    s5 = s3 = 0.0")
    L.append(
        f"    for y0_, y1_, {', '.join(f'q{j}' for j in qs)} in zip(y, y_new, "
        f"{', '.join(f'k{j}' for j in qs)}):"
    )
    L.append("        sc = atol + max(abs(y0_), abs(y1_)) * rtol")
    L.append(f"        a = ({' + '.join(f'{c!r} * q{j}' for j, c in e5)}) / sc")
    L.append(f"        b = ({' + '.join(f'{c!r} * q{j}' for j, c in e3)}) / sc")
    L.append("        s5 += a * a")
    L.append("        s3 += b * b")
    L.append("    if s5 == 0.0 and s3 == 0.0:")
    L.append("        return 0.0")
    L.append("    return abs(h) * s5 / math.sqrt((s5 + 0.01 * s3) * len(y))")
    L.append("")
    L.append("")
    L.append("def _extra(fun, t, y, h, K):")
    L.append('    """The dense output\'s three extra stages: K extended to 16 rows."""')
    L.append(f"    {', '.join(f'k{j}' for j in range(n + 1))} = K")
    for s in range(n + 1, N_STAGES_EXTENDED):
        names, expr, ks = comb(A[s], s)
        L.append(
            f"    k{s} = fun(t + {C[s]!r} * h, [y_ + h * ({expr}) for y_, {names} in zip(y, {ks})])"
        )
    L.append(f"    return [{', '.join(f'k{j}' for j in range(N_STAGES_EXTENDED))}]")
    return "\n".join(L) + "\n"


def _without_docstrings(text: str) -> list[str]:
    return [
        ln
        for ln in text.splitlines()
        if ln.strip() and '"""' not in ln and "over lists (no" not in ln
    ]


def test_written_out_stages_are_the_tableau():
    derived = _stage_source()
    written = "\n\n\n".join(inspect.getsource(f) for f in (dop853._rk, dop853._err, dop853._extra))
    assert _without_docstrings(written) == _without_docstrings(derived)


def test_one_step_is_eighth_order():
    """y' = -y from 1: the local error of one step of h falls as h^9 (halving h: /512)."""

    def fun(t, y):
        return [-v for v in y]

    errs = []
    for h in (0.4, 0.2):
        y, _, _ = dop853._rk(fun, 0.0, [1.0], [-1.0], h)
        errs.append(abs(y[0] - math.exp(-h)))
    assert 2**8.5 < errs[0] / errs[1] < 2**9.5
