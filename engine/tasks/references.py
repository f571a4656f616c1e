"""Timed references for trajectory tracking: ``p_d(t) = (x_d(t), y_d(t))`` and its derivatives.

A reference is handed to the trajectory-tracking law (each model's ``vc_traj``/``dvc_traj``
and closed loops ``rhs_<controller>_traj``, docs/tracking.md §2) as

    ref = [x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d]   at t,

just as a path is handed to the path law as fv at (x, y).  ``--trajectory`` takes a built-in
name (``circle``, ``figure-eight``; from ``bhq.generated.paths``, so no SymPy is imported) or
two formulas in t, ``"XD(t), YD(t)"`` (metres), parsed by the safe parser
(:func:`bhq.codegen.formula.parse_formulas`: never evaluated as Python), differentiated
symbolically and emitted by the project's emitter (:func:`bhq.engine.ondemand.reference_source`).
"""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np

from bhq.engine.ondemand import bounded, check_length, reference_source
from bhq.errors import BhqError
from bhq.generated import paths as _gen

__all__ = ["Reference", "load_reference", "trajectory_names"]

_NAME_LIKE = re.compile(r"[A-Za-z][A-Za-z0-9_-]*")


class Reference:
    """A timed reference.

    Attributes
    ----------
    name : str
        The built-in name, or the formulas as typed.
    formula : str
        ``"XD, YD"`` for display.
    builtin : bool
    scalar : callable
        ``scalar(t) -> tuple of 6 floats`` (the closed loop's hot path).
    """

    def __init__(self, name: str, formula: str, builtin: bool, batch: Callable,
                 scalar: Callable, description: str = "") -> None:  # fmt: skip
        self.name, self.formula, self.builtin = name, formula, builtin
        self.description = description
        self._batch, self._one = batch, scalar

    def scalar(self, t: float) -> tuple:
        return self._one([t])

    def __call__(self, t) -> np.ndarray:
        """``ref`` at the times ``t`` (any shape) → ``t.shape + (6,)``."""
        tt = np.asarray(t, dtype=float)
        with np.errstate(all="ignore"):
            out = np.asarray(self._batch(tt.reshape(-1, 1)), dtype=float)
        return out.reshape(tt.shape + (6,))

    def __repr__(self) -> str:
        return f"Reference({self.name!r}: p_d(t) = ({self.formula}))"


def trajectory_names() -> list[str]:
    """Names of the built-in references.

    Returns
    -------
    list of str
        ``bhq.generated.paths.TRAJECTORIES``' names.
    """
    return list(_gen.TRAJECTORIES)


def _formula_reference(text: str) -> Reference:
    namespace: dict = {}
    exec(compile(reference_source(text), "<bhq trajectory>", "exec"), namespace)
    batch, one = namespace["reference"], namespace["reference_1"]

    def scalar(t):
        try:
            return one(t)
        except (ValueError, ZeroDivisionError, OverflowError):
            with np.errstate(all="ignore"):
                return tuple(
                    np.asarray(batch(np.asarray([t], dtype=float).reshape(1, 1)))[0].tolist()
                )

    shown = ", ".join(" ".join(p.split()) for p in _split_two(text))
    return Reference(text, shown, False, batch, scalar, "user formulas")


def _split_two(text: str) -> list[str]:
    import ast

    try:
        body = ast.parse(text.strip().replace("^", "**"), mode="eval").body
    except SyntaxError:
        return [text]
    return [ast.unparse(e) for e in body.elts] if isinstance(body, ast.Tuple) else [text]


def load_reference(spec: str) -> Reference:
    """A built-in reference by name, or two formulas ``"XD(t), YD(t)"``.

    Parameters
    ----------
    spec : str
        ``circle``, ``figure-eight`` (also ``figure8``, ``eight``), or two formulas in t.

    Returns
    -------
    Reference
        The reference.

    Raises
    ------
    BhqError
        An unknown name, formulas that do not parse, use a name other than ``t`` (and
        ``pi``, ``e``), are too long or too large, take too long to differentiate (the
        bounds of :func:`bhq.engine.ondemand.bounded`, the same as a path formula's), or
        are not two.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise BhqError("trajectory must not be empty")
    text = spec.strip()
    key = text.lower().replace("_", "-")
    if key in ("figure8", "eight"):
        key = "figure-eight"
    if key in _gen.REFERENCES:
        formula, description = _gen.TRAJECTORIES[key]
        batch, one = _gen.REFERENCES[key]
        return Reference(key, formula, True, batch, one, description)
    if _NAME_LIKE.fullmatch(text) and text not in ("t",):
        raise BhqError(
            f"unknown trajectory {text!r}; built-in trajectories: {', '.join(trajectory_names())} "
            "(or give two formulas in t, 'XD(t), YD(t)')"
        )
    check_length(text, 2, "trajectory")
    ref = bounded(lambda: _formula_reference(text), "trajectory")
    with np.errstate(all="ignore"):
        r0 = np.asarray(ref.scalar(0.0), dtype=float)
    if not np.all(np.isfinite(r0)):
        raise BhqError(f"the trajectory ({ref.formula}) is not defined (or not finite) at t = 0")
    return ref
