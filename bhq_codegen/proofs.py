"""The proofs that the derivation and the generated code are right.

Symbolic (exact, by the trigonometric normal form of :mod:`bhq_codegen.algebra`):

* ``A S = 0`` — S spans the null space of the constraints (Eq. 7);
* ``M̄ = M̄ᵀ``;
* ``dM̄/dt − 2V̄`` skew-symmetric along q̇ = S v (Property 2);
* ``M̄ ż_r + V̄ z_r + Ḡ − φ P = 0`` (Property 3).

Numeric, at random states:

* M̄ positive definite;
* every generated function, on its batch path and its scalar path, equals the
  SymPy expression (evaluated by a plain ``lambdify``) to 1e-12 relative.

Each proof returns a :class:`Proof` (name, passed, detail) so that ``bhq check``
and pytest report the same things.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
import sympy as sp

from .algebra import is_zero, normal_matrix
from .kinematics import V, time_derivative
from .pipeline import Derivation, functions
from .regressor import DZR, ZR

__all__ = ["Proof", "symbolic_proofs", "numeric_proofs", "load_generated", "random_states"]


@dataclass(frozen=True)
class Proof:
    name: str
    passed: bool
    detail: str = ""


def symbolic_proofs(d: Derivation) -> list[Proof]:
    """A·S = 0, M̄ symmetric, Property 2, regressor identity — exactly."""
    out = []
    out.append(Proof("A·S = 0 (S spans the null space, Eq. 7)", is_zero(d.A * d.S)))
    out.append(Proof("M̄ = M̄ᵀ", is_zero(d.Mbar - d.Mbar.T)))
    dMbar = normal_matrix(time_derivative(d.Mbar, d.S * sp.Matrix(V)))
    N = dMbar - 2 * d.Vbar
    out.append(Proof("dM̄/dt − 2V̄ skew-symmetric (Property 2)", is_zero(N + N.T)))
    rg = d.regressor
    lhs = d.Mbar * sp.Matrix(DZR) + d.Vbar * sp.Matrix(ZR) + d.Gbar
    out.append(Proof("M̄ ż_r + V̄ z_r + Ḡ = φ P (Property 3)", is_zero(lhs - rg.phi * rg.P)))
    return out


def random_states(
    n: int, n_params: int, defaults: np.ndarray, seed: int = 0
) -> dict[str, np.ndarray]:
    """Random q, v, z_r, ż_r and parameters (defaults × U(0.5, 2)) for numeric checks."""
    rng = np.random.default_rng(seed)
    return {
        "q": np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 3))]),
        "v": rng.normal(0, 2, (n, 2)),
        "zr": rng.normal(0, 2, (n, 2)),
        "dzr": rng.normal(0, 2, (n, 2)),
        "p": defaults * rng.uniform(0.5, 2.0, (n, n_params)),
    }


def load_generated(path: Path) -> ModuleType:
    """Import a generated module from its file (without touching ``sys.modules``)."""
    spec = importlib.util.spec_from_file_location(f"_bhq_check_{path.stem}", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def numeric_proofs(d: Derivation, module: ModuleType, n: int = 300, seed: int = 0) -> list[Proof]:
    """M̄ positive definite, and generated == SymPy at ``n`` random states."""
    defaults = np.array([p.default for p in d.model.parameters])
    st = random_states(n, len(defaults), defaults, seed)
    out = []
    Mb = module.Mbar(st["q"], st["p"])
    eig = np.linalg.eigvalsh(Mb)
    out.append(
        Proof(
            f"M̄ positive definite at {n} random states",
            bool(np.all(eig[:, 0] > 0)),
            f"smallest eigenvalue {eig[:, 0].min():.3e}",
        )
    )
    worst = 0.0
    worst_name = ""
    for fn in functions(d):
        syms = [s for a in fn.args for s in a.symbols]
        ref = sp.lambdify(syms, fn.expr, modules="numpy")
        gen = getattr(module, fn.name)
        argv = [st[a.name] for a in fn.args]
        batch = gen(*argv)
        for i in range(0, n, max(1, n // 30)):
            flat = [x for a in argv for x in a[i]]
            expect = np.asarray(ref(*flat), dtype=float)
            if expect.ndim == 2 and expect.shape[1] == 1:
                expect = expect[:, 0]
            for got in (batch[i], gen(*[a[i] for a in argv])):
                err = np.max(np.abs(got - expect)) / max(1.0, np.max(np.abs(expect)))
                if not np.isfinite(err) or err > worst:
                    worst, worst_name = (np.inf if not np.isfinite(err) else err), fn.name
    out.append(
        Proof(
            "generated functions equal the SymPy expressions (1e-12 relative)",
            worst <= 1e-12,
            f"largest relative difference {worst:.1e}" + (f" ({worst_name})" if worst_name else ""),
        )
    )
    return out
