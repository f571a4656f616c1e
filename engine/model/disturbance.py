"""The disturbance on the inputs, from a short spec.

The plant is M̄ v̇ + V̄ v + Ḡ = B̄ (τ − d) (Eq. 38 with τ_d = B̄ d): ``d`` acts on the
input channels, so for the paper's models (B̄ = I₂) it is the paper's τ_d, and for a
model with motors it is a torque disturbance on the motors.

Specs (``--disturbance``)
-------------------------
``none``
    d = 0.
``sin:AMPLITUDE:FREQUENCY``
    every channel A sin(ω t), A in N m, ω in rad/s; the paper's is ``sin:5:1``
    (5 sin t on both channels, Eq. 68).
``A`` or ``A1,A2,…``
    A constant (N m), the same on every channel or one value per channel.

A malformed spec raises :class:`BhqError` with one line.  So does a value beyond
±1e6 N m (no robot of this size meets such a torque; it only makes the run's time
scales absurd).
"""

from __future__ import annotations

import math

import numpy as np

from bhq.errors import BhqError

__all__ = ["Disturbance", "parse_disturbance", "PAPER_DISTURBANCE", "MAX_TORQUE"]

#: The paper's disturbance, Eq. (68): 5 sin t on both channels.
PAPER_DISTURBANCE = "sin:5:1"
#: Largest accepted magnitude (N m).
MAX_TORQUE = 1e6

_HELP = "expected none, sin:AMPLITUDE:FREQUENCY (e.g. sin:5:1) or a constant like 5 or 1.5,-2"


class Disturbance:
    """A parsed disturbance.

    Attributes
    ----------
    spec : str
        The normalised spec.
    kind : {"none", "sin", "const"}
    values : tuple of float
        ``(A, ω)`` for ``sin``; the constant(s) for ``const``.
    """

    def __init__(self, spec: str, kind: str, values: tuple[float, ...]) -> None:
        self.spec = spec
        self.kind = kind
        self.values = values

    def channels(self, n: int):
        """``d(t) -> tuple of n floats`` (plain floats: the closed loop's hot path).

        Raises
        ------
        BhqError
            A constant with a number of values other than 1 or ``n``.
        """
        if self.kind == "sin":
            a, w = self.values
            return lambda t: (a * math.sin(w * t),) * n
        if self.kind == "const":
            vals = self.values * n if len(self.values) == 1 else self.values
            if len(vals) != n:
                raise BhqError(
                    f"disturbance {self.spec!r} has {len(self.values)} values; the model has "
                    f"{n} inputs (give 1 or {n})"
                )
            const = tuple(float(x) for x in vals)
            return lambda t: const
        zero = (0.0,) * n
        return lambda t: zero

    def batch(self, n: int, amplitude: np.ndarray | None = None):
        """``d(t) -> (N, n)`` for a batch; ``amplitude`` (N,) scales a ``sin`` per robot."""
        one = self.channels(n)
        if amplitude is None or self.kind != "sin":
            return lambda t: np.asarray(one(t), dtype=float)[None, :]
        amp = np.asarray(amplitude, dtype=float)[:, None]
        w = self.values[1]
        return lambda t: amp * math.sin(w * t) * np.ones((1, n))

    def bound(self, n: int) -> float:
        """sup_t ‖d(t)‖₂ over n channels, the bound the SMC's η must dominate (Eqs. 57-58)."""
        if self.kind == "sin":
            return abs(self.values[0]) * math.sqrt(n)
        if self.kind == "const":
            return float(np.linalg.norm(self.channels(n)(0.0)))
        return 0.0

    def __repr__(self) -> str:
        return f"Disturbance({self.spec!r})"


def _num(text: str, what: str, spec: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise BhqError(
            f"disturbance {spec!r}: {what} {text.strip()!r} is not a number; {_HELP}"
        ) from None
    if not math.isfinite(x):
        raise BhqError(f"disturbance {spec!r}: {what} must be finite; {_HELP}")
    if abs(x) > MAX_TORQUE and what != "frequency":
        raise BhqError(f"disturbance {spec!r}: {what} {x:g} exceeds {MAX_TORQUE:g} N m")
    if what == "frequency" and abs(x) > 1e6:
        raise BhqError(f"disturbance {spec!r}: frequency {x:g} exceeds 1e6 rad/s")
    return x


def parse_disturbance(spec: str | None) -> Disturbance:
    """Parse a disturbance spec (see the module docstring).

    Parameters
    ----------
    spec : str or None
        ``None`` or ``""`` means ``none``.

    Returns
    -------
    Disturbance
        The disturbance, its spec normalised.

    Raises
    ------
    BhqError
        For a malformed spec (one line, naming the spec and the accepted forms).
    """
    if spec is None or not str(spec).strip() or str(spec).strip().lower() == "none":
        return Disturbance("none", "none", ())
    text = str(spec).strip()
    if text.lower().startswith("sin"):
        parts = text.split(":")
        if len(parts) != 3 or parts[0].lower() != "sin":
            raise BhqError(f"disturbance {spec!r}: malformed; {_HELP}")
        a = _num(parts[1], "amplitude", spec)
        w = _num(parts[2], "frequency", spec)
        return Disturbance(f"sin:{a:g}:{w:g}", "sin", (a, w))
    parts = text.split(",")
    if any(not p.strip() for p in parts):
        raise BhqError(f"disturbance {spec!r}: malformed; {_HELP}")
    vals = tuple(_num(p, "value", spec) for p in parts)
    return Disturbance(",".join(f"{v:g}" for v in vals), "const", vals)
