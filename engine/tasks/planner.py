"""Point stabilisation to a full configuration: a planner of straight rolls (docs/tracking.md §3).

The configuration of a ball rolling without slipping or spinning is its contact point and
its attitude, ℝ² × SO(3): five dimensions driven by two rates.  It is completely
nonholonomic (the Lie brackets of S's columns span all five directions away from
cos β = 0, :mod:`bhq.codegen.controllability`), yet by Brockett's condition no smooth
static feedback can stabilise a configuration.  bhq therefore plans and feeds back: a
*plan* is a sequence of straight rolls, each a timed reference for the contact point,
tracked by the trajectory-tracking law (:mod:`bhq.engine.tasks.references`, docs/tracking.md
§2); at the end of a plan the configuration is measured and, if it is not yet within
tolerance, planned again from where the robot is (iterative steering).

Geometry of a straight roll [exact]
-----------------------------------
Rolling without spin a distance L along the unit vector d turns the ball about the
horizontal axis h = e_z × d by L / R (ω = e_z × ṗ / R):

    R_after = Rot(e_z × d, L / R) · R_before   (rotations of the ground frame).

The plan (all rolls in the ground frame, R the radius):

1. roll straight from the start to the goal position; the attitude is then R₁;
2. the remaining rotation E = R_goal R₁ᵀ is written E = Rot(h, a) Rz(γ) with h horizontal
   (h, a tilt e_z onto E e_z; Rz(γ) = Rot(h, a)ᵀ E then fixes e_z);
3. Rz(γ), a turn about the vertical that no single roll gives, is two half turns about
   horizontal axes γ/2 apart: Rot(h₁, π) Rot(h₂, π) = Rz(2 ∠(h₂, h₁)) — two rolls of
   length πR (the spherical-triangle idea of Mukherjee, Minor & Pukrushpan 2002, here
   with the triangle degenerate into two half turns);
4. Rot(h, a) is one roll of length aR along h × e_z (a ∈ [0, π]);
5. the displacement D of rolls 3-4 (|D| ≤ 3πR) is undone by two rolls of length 2πR each
   (full turns: no rotation) along two unit vectors summing to −D / (2πR).

Every roll starts and ends at rest: p_d moves along it by L s(τ), s(τ) = τ − sin(2πτ)/(2π),
τ = (t − t₀)/T, whose velocity and acceleration vanish at both ends (p_d is C², as the
dynamic layers' v̇_c needs); T = max(2L / v_max, √(2πL / a_max), 0.5 s).  Rolls 3-5 add at
most 8πR (2.5 m for R = 0.1 m) to the straight distance.

References
----------
R. Mukherjee, M. A. Minor, J. T. Pukrushpan, "Motion planning for a spherical mobile robot:
revisiting the classical ball-plate problem", ASME J. Dyn. Syst. Meas. Control 124(4),
502-511, 2002.  S. Das, R. Mukherjee, "Exponential stabilization of the rolling sphere",
Automatica 40(11), 1877-1889, 2004.  R. W. Brockett, "Asymptotic stability and feedback
stabilization", in Differential Geometric Control Theory, Birkhäuser, 1983.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bhq.errors import BhqError

__all__ = [
    "Goal",
    "Plan",
    "parse_goal",
    "rotation",
    "zyx",
    "rotation_angle",
    "plan_goal",
    "evaluate_pieces",
    "A_MAX",
    "T_MIN",
]

#: Peak acceleration of a roll's reference (m/s²) and its shortest duration (s).
A_MAX = 0.1
T_MIN = 0.5
_EZ = np.array([0.0, 0.0, 1.0])


def rotation(axis, angle: float) -> np.ndarray:
    """Rot(axis, angle) (Rodrigues); the identity for a zero axis.

    Parameters
    ----------
    axis : array_like (3,)
        The axis (any length).
    angle : float
        The angle (rad).

    Returns
    -------
    ndarray (3, 3)
        The rotation matrix.
    """
    u = np.asarray(axis, dtype=float)
    n = float(np.linalg.norm(u))
    if n == 0.0:
        return np.eye(3)
    u = u / n
    K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def zyx(psi: float, beta: float, phi: float) -> np.ndarray:
    """R = Rz(ψ) Ry(β) Rx(φ): the shell's attitude for its Z-Y-X angles (docs/derivation.md §1).

    Parameters
    ----------
    psi, beta, phi : float
        The angles (rad).

    Returns
    -------
    ndarray (3, 3)
        The attitude.
    """
    return rotation(_EZ, psi) @ rotation([0.0, 1.0, 0.0], beta) @ rotation([1.0, 0.0, 0.0], phi)


def rotation_angle(A: np.ndarray) -> float:
    """The angle of the rotation A; for A = R_goal Rᵀ the attitude error.

    Parameters
    ----------
    A : ndarray (3, 3)
        A rotation matrix.

    Returns
    -------
    float
        Its angle (rad, in [0, π]).
    """
    c = 0.5 * (float(np.trace(A)) - 1.0)
    s = 0.5 * math.sqrt(
        (A[2, 1] - A[1, 2]) ** 2 + (A[0, 2] - A[2, 0]) ** 2 + (A[1, 0] - A[0, 1]) ** 2
    )
    return math.atan2(s, c)


@dataclass(frozen=True)
class Goal:
    """A target configuration: the contact point and, optionally, the shell's attitude.

    ``angles`` are the Z-Y-X angles (ψ, β, φ) in degrees as given; ``attitude`` the matrix.
    """

    position: tuple[float, float]
    angles: tuple[float, float, float] | None
    attitude: np.ndarray | None = field(default=None, compare=False)
    text: str = ""


def parse_goal(text: str) -> Goal:
    """``"x,y"`` or ``"x,y,psi,beta,phi"``: metres, then the shell's Z-Y-X angles in degrees.

    The attitude is R = Rz(ψ) Ry(β) Rx(φ), the same convention as the coordinates q
    (docs/derivation.md §1): ψ the heading, β the tilt of the shaft, φ the roll about it.

    Parameters
    ----------
    text : str
        The goal as typed.

    Returns
    -------
    Goal
        The target position and, for five numbers, its attitude.

    Raises
    ------
    BhqError
        Not 2 or 5 comma-separated numbers, or a value that is not finite.
    """
    if not isinstance(text, str) or not text.strip():
        raise BhqError("goal must not be empty: give 'x,y' or 'x,y,psi,beta,phi'")
    parts = [p.strip() for p in text.replace(";", ",").split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise BhqError(
            f"goal {text!r} must be numbers 'x,y' (m) or 'x,y,psi,beta,phi' (m, degrees)"
        ) from None
    if len(vals) not in (2, 5):
        raise BhqError(
            f"goal {text!r} has {len(vals)} values; give 'x,y' (m) or 'x,y,psi,beta,phi' "
            "(m, then the Z-Y-X angles of the shell in degrees)"
        )
    if not all(math.isfinite(v) for v in vals):
        raise BhqError(f"goal {text!r} must be finite numbers")
    if any(abs(v) > 1e6 for v in vals):
        raise BhqError(f"goal {text!r}: values beyond 1e6 are not a sensible target")
    if len(vals) == 2:
        return Goal((vals[0], vals[1]), None, None, text.strip())
    ang = (vals[2], vals[3], vals[4])
    R = zyx(*(math.radians(a) for a in ang))
    return Goal((vals[0], vals[1]), ang, R, text.strip())


@dataclass
class Plan:
    """A sequence of straight rolls as a timed reference for the contact point.

    Attributes
    ----------
    t0 : float
        When the plan starts (s).
    pieces : ndarray (K, 6)
        Per roll: start time, duration T, start point (x, y), displacement (Dx, Dy).
    kinds : list of str
        What each roll is for.
    end : ndarray (2,)
        The point the plan ends at (the goal position).
    t_end : float
        The end of the last roll; after it the reference rests at ``end``.
    t_check : float
        ``t_end`` plus the settling time: when the outcome is measured.
    attitude : ndarray (3, 3) or None
        The attitude the plan ends with if it is tracked exactly (None without an attitude
        goal).
    """

    t0: float
    pieces: np.ndarray
    kinds: list[str]
    end: np.ndarray
    t_end: float
    t_check: float
    attitude: np.ndarray | None = None

    @property
    def length(self) -> float:
        return float(np.sum(np.hypot(self.pieces[:, 4], self.pieces[:, 5])))

    def scalar(self):
        """``ref(t) -> tuple of 6`` with plain floats (the closed loop's hot path)."""
        rows = [tuple(float(v) for v in r) for r in self.pieces]
        ex, ey = float(self.end[0]), float(self.end[1])
        two_pi = 2.0 * math.pi
        rest = (ex, ey, 0.0, 0.0, 0.0, 0.0)

        def ref(t: float) -> tuple:
            for ts, T, px, py, dx, dy in rows:
                if t < ts + T:
                    tau = (t - ts) / T
                    if tau <= 0.0:
                        return (px, py, 0.0, 0.0, 0.0, 0.0)
                    a = two_pi * tau
                    s = tau - math.sin(a) / two_pi
                    ds = (1.0 - math.cos(a)) / T
                    dds = two_pi * math.sin(a) / (T * T)
                    return (px + s * dx, py + s * dy, ds * dx, ds * dy, dds * dx, dds * dy)
            return rest

        return ref


def evaluate_pieces(t, pieces: np.ndarray, end: np.ndarray) -> np.ndarray:
    """The references of M plans at the times ``t`` (M,): ``pieces`` (M, K, 6), ``end`` (M, 2).

    A padding roll has start −inf and duration 0 (it is never active).

    Parameters
    ----------
    t : float or ndarray (M,)
        The times (s).
    pieces : ndarray (M, K, 6)
        Each plan's rolls (:attr:`Plan.pieces`).
    end : ndarray (M, 2)
        Each plan's end point.

    Returns
    -------
    ndarray (M, 6)
        ``ref = [x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d]`` of each plan at its time.
    """
    t = np.broadcast_to(np.asarray(t, dtype=float), (pieces.shape[0],))
    ts, T = pieces[..., 0], pieces[..., 1]
    active = t[:, None] < ts + T
    has = active.any(axis=1)
    k = np.argmax(active, axis=1)
    rows = np.arange(pieces.shape[0])
    pc = pieces[rows, k]
    with np.errstate(all="ignore"):
        tau = np.clip((t - pc[:, 0]) / pc[:, 1], 0.0, 1.0)
    a = 2.0 * math.pi * tau
    s = tau - np.sin(a) / (2.0 * math.pi)
    with np.errstate(all="ignore"):
        ds = (1.0 - np.cos(a)) / pc[:, 1]
        dds = 2.0 * math.pi * np.sin(a) / pc[:, 1] ** 2
    D = pc[:, 4:6]
    out = np.empty((pieces.shape[0], 6))
    out[:, 0:2] = pc[:, 2:4] + s[:, None] * D
    out[:, 2:4] = ds[:, None] * D
    out[:, 4:6] = dds[:, None] * D
    rest = ~has
    out[rest, 0:2] = end[rest]
    out[rest, 2:] = 0.0
    return out


def _duration(L: float, v_max: float) -> float:
    return max(2.0 * L / v_max, math.sqrt(2.0 * math.pi * L / A_MAX), T_MIN)


def _roll(d: np.ndarray, L: float) -> np.ndarray:
    """The rotation of rolling L along the unit vector d (2,): Rot(e_z × d, L / R) · R."""
    return np.array([-d[1], d[0], 0.0]), L


class _Rolls:
    """The rolls of a plan as they are added: where the ball is and, for an attitude goal,
    its attitude after them (rolling without spin: Rot(e_z × d, L / R) · R)."""

    def __init__(self, p0, R0: np.ndarray | None, radius: float) -> None:
        self.p = np.asarray(p0, dtype=float).copy()
        self.R = None if R0 is None else np.asarray(R0, dtype=float).copy()
        self.radius = radius
        self.rolls: list[tuple[np.ndarray, np.ndarray, str]] = []

    def add(self, D: np.ndarray, kind: str) -> None:
        """Roll by the displacement ``D`` (2,) (nothing for a zero one)."""
        L = float(math.hypot(D[0], D[1]))
        if L < 1e-12:
            return
        self.rolls.append((self.p.copy(), np.asarray(D, dtype=float).copy(), kind))
        if self.R is not None:
            axis, _ = _roll(D / L, L)
            self.R = rotation(axis, L / self.radius) @ self.R
        self.p = self.p + D


def _attitude_rolls(rolls: _Rolls, attitude: np.ndarray) -> None:
    """Rolls 2-5 of the plan (the module docstring): the turn about the vertical as two half
    turns, the tilt, and two full turns back to the position reached."""
    radius = rolls.radius
    E = attitude @ rolls.R.T
    n = E @ _EZ
    c = np.cross(_EZ, n)
    sa = float(np.linalg.norm(c))
    a = math.atan2(sa, float(n[2]))
    h = c / sa if sa > 1e-12 else np.array([1.0, 0.0, 0.0])
    M = rotation(h, a).T @ E
    gamma = math.atan2(M[1, 0], M[0, 0])
    start = rolls.p.copy()
    if abs(gamma) > 1e-12:
        # Rot(h1, π) Rot(h2, π) = Rz(2 (θ1 − θ2)): roll along h2 × e_z, then h1 × e_z.
        for th in (0.0, 0.5 * gamma):
            hh = np.array([math.cos(th), math.sin(th), 0.0])
            d = np.cross(hh, _EZ)[:2]
            rolls.add(math.pi * radius * d, "half turn (turn about the vertical)")
    if a > 1e-12:
        d = np.cross(h, _EZ)[:2]
        rolls.add(a * radius * d, "tilt")
    D = rolls.p - start
    nD = float(np.hypot(*D))
    if nD > 1e-12:
        m = -D / (2.0 * math.pi * radius)
        mm = float(np.hypot(*m))
        w = np.array([-m[1], m[0]]) / mm * math.sqrt(max(0.0, 1.0 - 0.25 * mm * mm))
        rolls.add(2.0 * math.pi * radius * (0.5 * m + w), "full turn (back to the goal)")
        rolls.add(2.0 * math.pi * radius * (0.5 * m - w), "full turn (back to the goal)")


def plan_goal(
    p0, R0: np.ndarray | None, goal: Goal, radius: float, v_max: float, t0: float,
    settle: float,
) -> Plan:  # fmt: skip
    """The plan from the contact point ``p0`` and attitude ``R0`` to ``goal`` (module docstring).

    Parameters
    ----------
    p0 : array_like (2,)
        The contact point now (m).
    R0 : ndarray (3, 3) or None
        The attitude now; None for a goal without an attitude (then only roll 1 is planned).
    goal : Goal
        The target.
    radius : float
        The ball's radius R (m).
    v_max : float
        The rolls' peak speed (m/s).
    t0 : float
        When the plan starts (s).
    settle : float
        The settling time after its last roll (s).

    Returns
    -------
    Plan
        The rolls, timed one after the other.
    """
    rolls = _Rolls(p0, R0, radius)
    pg = np.asarray(goal.position, dtype=float)
    rolls.add(pg - rolls.p, "to the goal position")
    if goal.attitude is not None and rolls.R is not None:
        _attitude_rolls(rolls, goal.attitude)
    t = float(t0)
    pieces = []
    for start_p, D, _ in rolls.rolls:
        T = _duration(float(np.hypot(*D)), v_max)
        pieces.append([t, T, start_p[0], start_p[1], D[0], D[1]])
        t += T
    arr = np.array(pieces, dtype=float).reshape(-1, 6)
    return Plan(float(t0), arr, [r[2] for r in rolls.rolls], pg.copy(), t, t + settle,
                rolls.R if goal.attitude is not None else None)  # fmt: skip


def check_goal_model(model, goal: Goal) -> None:
    """An attitude goal needs a model whose attitude follows from its path (no spin).

    Parameters
    ----------
    model : Model
        The model.
    goal : Goal
        The target.

    Raises
    ------
    BhqError
        An attitude goal on a model without the no-spin constraint, or one without the
        generated ``attitude`` function (generated by an older bhq).
    """
    mod = model.module
    if not hasattr(mod, "attitude"):
        raise BhqError(
            f"model {model.name} has no generated attitude(q) (generated by an older bhq); "
            "regenerate it with bhq generate"
        )
    if goal.attitude is not None and not getattr(mod, "NO_SPIN", False):
        raise BhqError(
            f"an attitude goal needs a model with the no-spin constraint (Eq. 6): model "
            f"{model.name} may spin about the vertical, so its attitude does not follow from "
            "its path; give a position goal 'x,y'"
        )
