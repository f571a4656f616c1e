"""What a sweep samples: the ``--vary`` quantities and the disturbance levels.

Sampling (``vary``)
-------------------
``NAME=MEAN:STD``  normal N(MEAN, STD²);  ``NAME=LO..HI``  uniform on [LO, HI];
``NAME=VALUE``  fixed.  Names: every parameter of the model (the plant's: the controller
keeps its nominal values, so a spread is a model error) and the start, ``<q>0`` for every
coordinate (``x0``, ``y0``, ``beta0``, …), and ``friction``: the floor's static friction
coefficient μ (:data:`FRICTION`; its robots run one by one on the slipping plant of
``bhq sim --friction``, :mod:`bhq.engine.sweep.friction`).  The draws themselves are
:func:`bhq.engine.sweep.specs.sample`'s.  A spread that could give a non-positive value of a
positive quantity (mass, length, inertia, friction) is *rejected* (not clipped): normal with
MEAN − 6·STD ≤ 0, or a range with LO ≤ 0.

Disturbance (``disturbance_amplitude``)
---------------------------------------
d = a sin(ω t) on every input (Eq. 68: a = 5 N m, ω = 1 rad/s for the paper's models);
``amplitude_levels`` evenly spaced levels from LO to HI, robot i gets level i mod levels
(a stratified design: every level has the same number of robots).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bhq.errors import BhqError

__all__ = ["FRICTION", "Vary", "vary_names", "parse_vary", "parse_amplitudes", "lowest"]

#: The name of the floor's static friction coefficient among the sampled quantities.
FRICTION = "friction"


@dataclass(frozen=True)
class Vary:
    """One sampled quantity: ``kind`` is ``"normal"`` (a = mean, b = std), ``"uniform"``
    (a = lo, b = hi) or ``"fixed"`` (a = value)."""

    name: str
    kind: str
    a: float
    b: float = 0.0


def _num(text: str, what: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise BhqError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(x):
        raise BhqError(f"{what}: {text!r} is not finite")
    return x


def vary_names(model: Any) -> dict[str, bool]:
    """The names ``vary`` accepts for a model.

    Parameters
    ----------
    model : Model
        A loaded model (:func:`bhq.engine.model.load.load_model`).

    Returns
    -------
    dict of str to bool
        Every parameter, every start ``<q>0`` and :data:`FRICTION` → whether its value
        must stay positive.
    """
    out = {p.name: bool(p.positive) for p in model.module.PARAMETERS}
    out.update({f"{q}0": False for q in model.q_names})
    out[FRICTION] = True
    return out


def lowest(v: Vary) -> float:
    """The smallest value a sampled quantity is taken to reach (what the positivity check
    bounds): a range's LO, a normal draw's mean − 6 std, a fixed value.

    Parameters
    ----------
    v : Vary
        The sampled quantity.

    Returns
    -------
    float
        Its lowest value.
    """
    if v.kind == "normal":
        return v.a - 6 * v.b
    return v.a


def _uniform(name: str, val: str, what: str, positive: bool) -> Vary:
    lo_s, _, hi_s = val.partition("..")
    lo, hi = _num(lo_s, what), _num(hi_s, what)
    if lo > hi:
        raise BhqError(f"{what}: range lo = {lo:g} > hi = {hi:g}")
    if positive and lo <= 0:
        raise BhqError(f"{what}: {name} must stay positive; the range starts at {lo:g} <= 0")
    return Vary(name, "uniform", lo, hi)


def _normal(name: str, val: str, what: str, positive: bool) -> Vary:
    mu_s, _, sd_s = val.partition(":")
    mu, sd = _num(mu_s, what), _num(sd_s, what)
    if sd < 0:
        raise BhqError(f"{what}: std = {sd:g} < 0")
    if positive and mu - 6 * sd <= 0:
        raise BhqError(
            f"{what}: {name} must stay positive but mean - 6 std = {mu - 6 * sd:.3g} <= 0 "
            "(rejected, not clipped); narrow the spread or give a range LO..HI with LO > 0"
        )
    return Vary(name, "normal", mu, sd)


def parse_vary(text: str, model: Any) -> Vary:
    """Parse ``NAME=MEAN:STD`` | ``NAME=LO..HI`` | ``NAME=VALUE`` (see the module docstring).

    Parameters
    ----------
    text : str
        One ``--vary`` value.
    model : Model
        The sweep's model: the names it accepts (:func:`vary_names`).

    Returns
    -------
    Vary
        The sampled quantity.

    Raises
    ------
    BhqError
        Unknown name (lists the valid ones), a malformed number, STD < 0, LO > HI, or a
        spread of a positive parameter that can give a non-positive value.
    """
    if "=" not in text:
        raise BhqError(f"--vary {text!r}: expected NAME=MEAN:STD, NAME=LO..HI or NAME=VALUE")
    name, _, val = (s.strip() for s in text.partition("="))
    names = vary_names(model)
    if name not in names:
        raise BhqError(
            f"--vary: model {model.name} has no parameter, start or friction {name!r}; "
            f"valid: {', '.join(names)}"
        )
    positive = names[name]
    what = f"--vary {text}"
    if ".." in val:
        return _uniform(name, val, what, positive)
    if ":" in val:
        return _normal(name, val, what, positive)
    v = Vary(name, "fixed", _num(val, what))
    if positive and v.a <= 0:
        raise BhqError(f"{what}: {name} must be positive")
    return v


def parse_amplitudes(text: str, levels: int) -> tuple[float, ...]:
    """Disturbance amplitude levels from ``LO:HI`` / ``LO..HI`` / ``VALUE``.

    Parameters
    ----------
    text : str
        The setting ``disturbance_amplitude``.
    levels : int
        The setting ``amplitude_levels``: levels of a range LO < HI.

    Returns
    -------
    tuple of float
        The amplitudes a (N m), evenly spaced from LO to HI (one level for LO = HI or a
        single VALUE).

    Raises
    ------
    BhqError
        A malformed number, LO > HI, a negative amplitude, or ``levels`` < 1.
    """
    what = f"--disturbance-amplitude {text}"
    sep = ".." if ".." in text else (":" if ":" in text else None)
    if sep is None:
        a = _num(text, what)
        if a < 0:
            raise BhqError(f"{what}: the amplitude must be >= 0")
        return (a,)
    lo_s, _, hi_s = text.partition(sep)
    lo, hi = _num(lo_s, what), _num(hi_s, what)
    if lo > hi:
        raise BhqError(f"{what}: range lo = {lo:g} > hi = {hi:g}")
    if lo < 0:
        raise BhqError(f"{what}: the amplitude must be >= 0")
    if levels < 1:
        raise BhqError(f"--amplitude-levels must be >= 1, got {levels}")
    if lo == hi:
        return (lo,)
    return tuple(float(x) for x in np.linspace(lo, hi, levels))
