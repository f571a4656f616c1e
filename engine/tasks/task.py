"""The three tracking problems as run-time tasks: what the law is fed, and the run's discrete state.

A closed loop (:class:`bhq.engine.model.loop.Loop`) is a generated function of the state and of the
law's input.  A *task* says which generated loop (``rhs_<controller>`` for a path,
``rhs_<controller>_traj`` for a timed reference) and what its input is at (t, y):

``PathTask``        fv = [f, f_x, f_y, f_xx, f_xy, f_yy] of the active segment at (x, y)
                    (a single path is one segment);
``TrajectoryTask``  ref = [x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d] of the reference at t;
``GoalTask``        ref of the active plan (:mod:`bhq.engine.tasks.planner`) at t.

The discrete part of a run — the active segment, the active plan — lives in a
:class:`TaskState` for N robots (a single run is N = 1).  It changes only at *events*,
which the integrators handle (docs/tracking.md §1):

* state events: the active segment's switching condition g(x, y) < 0 (paths made of
  pieces): the adaptive integrator (:mod:`bhq.engine.integrate.adaptive`) locates the first crossing
  g = 0 on the step's dense output by bisection, stops there and restarts the solver with
  the next segment; the fixed-step batch integrators switch each robot at the end of the
  step in which its condition first holds;
* time events: the end of a plan (goals), when the configuration is measured and, if it is
  not yet within tolerance, planned again from where the robot is.

A switch happens once and never back: the segment index only grows.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from bhq.engine.config import SimConfig
from bhq.engine.tasks.paths import PathFunction, Segment
from bhq.errors import BhqError

__all__ = [
    "Task",
    "PathTask",
    "TrajectoryTask",
    "GoalTask",
    "TaskState",
    "Event",
    "make_task",
    "kind_of",
    "tasks_key",
    "SEGMENT_CONVERGED",
    "CONVERGENCE_FRACTION",
    "CONVERGENCE_DISTANCE",
]

#: A path-following run has converged when |e_p(t_end)| ≤ this fraction of |e_p(0)| …
CONVERGENCE_FRACTION = 1e-2
#: … or its distance to the path, |e_p|/|∇f|, is at most this (m): the criterion for a start
#: on (or very near) the path.
CONVERGENCE_DISTANCE = 1e-3
#: A segment counts as converged (metrics.json) when |e_p| fell to this fraction of its value
#: on entry, or to within 1 mm of the segment's path.
SEGMENT_CONVERGED = 1e-2


@dataclass(frozen=True)
class Event:
    """A discrete event of one robot: at ``t`` (contact point ``xy``) its mode went from
    ``before`` to ``after``."""

    t: float
    row: int
    before: int
    after: int
    what: str
    xy: tuple[float, float] = (math.nan, math.nan)


def _rows_call(fn: Callable, xy: np.ndarray) -> np.ndarray:
    # A batch of one goes through the scalar form of a generated function.
    if xy.shape[0] == 1:
        return np.asarray(fn(xy[0]), dtype=float)[None, :]
    return np.asarray(fn(xy), dtype=float)


class Task:
    """What a run controls (see the module docstring).

    Attributes
    ----------
    kind : {"path", "trajectory", "goal"}
    suffix : str
        The generated closed loop is ``rhs_<controller><suffix>``.
    name, formula : str
        For records and figures.
    """

    kind = "path"
    suffix = ""
    name = ""
    formula = ""

    def start(self, t0: float, Y0: np.ndarray, loop: Any = None) -> TaskState:
        """The discrete state of the robots ``Y0`` (N, n_y) at ``t0``."""
        raise NotImplementedError

    def error(self, Y: np.ndarray, inp: np.ndarray) -> np.ndarray:
        """The task's error per row (the ``e_p`` column): f for a path, the distance to p_d
        for a trajectory, the distance to the goal position for a goal."""
        raise NotImplementedError

    def input_static(self, t: float, Y: np.ndarray) -> np.ndarray:
        """The law's input without a run's discrete state (the state a run would start in)."""
        return self.start(float(t), Y).input(t, Y, np.arange(Y.shape[0]))


class TaskState:
    """The discrete state of N robots' task (see the module docstring).

    Attributes
    ----------
    modes : ndarray of int (N,)
        The active segment (path) or plan (goal) of each robot.
    events : list of Event
    """

    #: Whether this task has events at all (a single path and a trajectory have none: the
    #: integrators then skip the per-step checks).
    has_events = False

    def __init__(self, task: Task, n: int) -> None:
        self.task = task
        self.modes = np.zeros(n, dtype=np.int64)
        self.events: list[Event] = []

    # -- what the law is fed ---------------------------------------------------------------
    def input(self, t: float, Y: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The law's input (len(rows), 6) for the robots ``rows`` in states ``Y``."""
        raise NotImplementedError

    def scalar_input(self, row: int = 0) -> Callable[[float, list], tuple] | None:
        """``inp(t, y) -> tuple of 6`` for robot ``row``'s current mode (plain floats), or
        None where the loop computes its input itself (a single path: the fused form)."""
        raise NotImplementedError

    # -- events ----------------------------------------------------------------------------
    def switch_value(self, Y: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """g per row: the active mode is left where g < 0 (NaN: no state event)."""
        return np.full(len(rows), np.nan)

    def switch_scalar(self, row: int = 0) -> Callable[[Any], float] | None:
        """``g(y) -> float`` of robot ``row``'s active mode, or None."""
        return None

    def next_time(self, rows: np.ndarray) -> np.ndarray:
        """The time of each robot's next time event (inf: none)."""
        return np.full(len(rows), np.inf)

    def fire(self, t: float, Y: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Apply the events due for ``rows`` at t in states Y; return which rows changed."""
        return np.zeros(len(rows), dtype=bool)

    def due(self, t: float, Y: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Which rows have an event due at t (a condition holding, or a time reached)."""
        g = self.switch_value(Y, rows)
        with np.errstate(invalid="ignore"):
            return (g < 0) | (self.next_time(rows) <= t * (1 + 1e-12) + 1e-12)

    # -- records ---------------------------------------------------------------------------
    def modes_along(self, t: np.ndarray, row: int = 0) -> np.ndarray:
        """Robot ``row``'s mode at the times ``t`` (from its events)."""
        m = np.zeros(len(t), dtype=np.int64)
        for ev in self.events:
            if ev.row == row:
                m[t >= ev.t] = ev.after
        return m

    def inputs_along(self, t: np.ndarray, Y: np.ndarray, row: int = 0) -> np.ndarray:
        """The law's input along robot ``row``'s recorded samples (K,), (K, n_y)."""
        raise NotImplementedError

    def extra(self, t: np.ndarray, Y: np.ndarray, inp: np.ndarray, row: int = 0) -> dict:
        """Further columns of trajectory.csv (name → (K,) array)."""
        return {}

    def summary(self, t: np.ndarray, Y: np.ndarray, e: np.ndarray, row: int = 0) -> dict:
        """The task's entries of metrics.json for robot ``row``'s record."""
        return {}

    def converged(self, t: np.ndarray, Y: np.ndarray, e: np.ndarray, row: int = 0) -> bool:
        raise NotImplementedError


# -- paths ------------------------------------------------------------------------------------
class PathTask(Task):
    """Path following (the paper's problem) on a single path or a path made of pieces."""

    kind = "path"
    suffix = ""

    def __init__(self, path: PathFunction) -> None:
        self.path = path
        self.segments: tuple[Segment, ...] = path.segments
        self.name, self.formula = path.name, path.formula

    def start(self, t0: float, Y0: np.ndarray, loop: Any = None) -> PathState:
        st = PathState(self, Y0.shape[0])
        st.fire(t0, Y0, np.arange(Y0.shape[0]))  # conditions that hold at the start
        return st

    def error(self, Y: np.ndarray, inp: np.ndarray) -> np.ndarray:
        return inp[:, 0]

    def input_static(self, t: float, Y: np.ndarray) -> np.ndarray:
        return _rows_call(self.path, Y[:, :2])


class PathState(TaskState):
    """The active segment of each robot."""

    task: PathTask

    @property
    def has_events(self) -> bool:
        return len(self.task.segments) > 1

    def input(self, t, Y, rows):
        segs = self.task.segments
        m = self.modes[rows]
        if len(segs) == 1 or np.all(m == m[0]):
            return _rows_call(segs[int(m[0]) if len(m) else 0].path, Y[:, :2])
        out = np.empty((len(rows), 6))
        for i in np.unique(m):
            sel = m == i
            out[sel] = _rows_call(segs[int(i)].path, Y[sel, :2])
        return out

    def scalar_input(self, row=0):
        if len(self.task.segments) == 1:
            return None  # the loop's own input: its form fused with the path (loop.scalar)
        f = self.task.segments[int(self.modes[row])].path.scalar
        return lambda t, y: f(y[:2])

    def switch_value(self, Y, rows):
        segs = self.task.segments
        out = np.full(len(rows), np.nan)
        m = self.modes[rows]
        for i in np.unique(m):
            g = segs[int(i)].g
            if g is None:
                continue
            sel = m == i
            with np.errstate(all="ignore"):
                out[sel] = np.asarray(g(Y[sel, :2]), dtype=float).reshape(-1)
        return out

    def switch_scalar(self, row=0):
        g1 = self.task.segments[int(self.modes[row])].g1
        if g1 is None:
            return None
        return lambda y: g1([float(y[0]), float(y[1])])

    def fire(self, t, Y, rows):
        rows = np.asarray(rows)
        changed = np.zeros(len(rows), dtype=bool)
        segs = self.task.segments
        for _ in range(len(segs)):
            g = self.switch_value(Y, rows)
            with np.errstate(invalid="ignore"):
                go = g < 0
            if not go.any():
                break
            for j in np.flatnonzero(go):
                r = int(rows[j])
                before = int(self.modes[r])
                self.modes[r] = before + 1
                xy = (float(Y[j, 0]), float(Y[j, 1]))
                self.events.append(
                    Event(float(t), r, before, before + 1, f"until {segs[before].until}", xy)
                )
            changed |= go
        return changed

    def inputs_along(self, t, Y, row=0):
        m = self.modes_along(t, row)
        out = np.empty((len(t), 6))
        segs = self.task.segments
        for i in np.unique(m):
            sel = m == i
            with np.errstate(all="ignore"):
                out[sel] = segs[int(i)].path(Y[sel, :2])
        return out

    def extra(self, t, Y, inp, row=0):
        if len(self.task.segments) == 1:
            return {}
        return {"segment": self.modes_along(t, row).astype(float)}

    def _segment_records(self, t, Y, e, row):
        segs = self.task.segments
        evs = [ev for ev in self.events if ev.row == row]
        enter = {0: float(t[0])}
        for ev in evs:
            enter[ev.after] = ev.t
        m = self.modes_along(t, row)
        out = []
        for i, seg in enumerate(segs):
            rec: dict[str, Any] = {
                "index": i,
                "formula": seg.path.formula,
                "until": seg.until,
                "t_enter": enter.get(i),
                "t_leave": enter.get(i + 1),
            }
            sel = m == i
            if i in enter and sel.any():
                ei = np.abs(e[sel])
                ti = t[sel]
                fv = seg.path(Y[sel, :2])
                grad = np.hypot(fv[:, 1], fv[:, 2])
                with np.errstate(all="ignore"):
                    dist = ei / grad
                # e on entry: the new segment's f at the switch (the first sample after it).
                e_in = float(ei[0])
                k = np.flatnonzero((ei <= SEGMENT_CONVERGED * e_in) | (dist <= 1e-3))
                rec.update(
                    {
                        "e_p_enter": e_in,
                        "final_abs_e_p": float(ei[-1]),
                        "min_distance": float(np.nanmin(dist)),
                        "final_distance": float(dist[-1]),
                        "converged": bool(k.size),
                        "t_converged": float(ti[k[0]]) if k.size else None,
                    }
                )
            else:
                rec.update({"e_p_enter": None, "final_abs_e_p": None, "min_distance": None,
                            "final_distance": None, "converged": False, "t_converged": None})  # fmt: skip
            out.append(rec)
        return out

    def summary(self, t, Y, e, row=0):
        if len(self.task.segments) == 1:
            return {}
        evs = [ev for ev in self.events if ev.row == row]
        recs = self._segment_records(t, Y, e, row)
        return {
            "segments": recs,
            "segment_final": int(self.modes[row]),
            "switch_times": [ev.t for ev in evs],
            "switch_points": [list(ev.xy) for ev in evs],
        }

    def converged(self, t, Y, e, row=0):
        """On the active segment (the last one reached), |e_p| at the end at most 1 % of its
        value on entry, or the end within 1 mm of the segment's path.  A path made of pieces
        whose later segments are not reached within the run is followed, not failed
        (``segment_final`` in metrics.json says where it ended)."""
        segs = self.task.segments
        last = int(self.modes[row])
        m = self.modes_along(t, row)
        sel = np.flatnonzero(m == last)
        e1 = abs(float(e[-1]))
        if not math.isfinite(e1):
            return False
        e0 = abs(float(e[sel[0]])) if sel.size else abs(float(e[0]))
        if e1 <= CONVERGENCE_FRACTION * e0:
            return True
        fv = segs[last].path(Y[-1, :2])
        grad = float(np.hypot(fv[1], fv[2]))
        return bool(grad > 0 and e1 / grad <= CONVERGENCE_DISTANCE)


# -- trajectories -----------------------------------------------------------------------------
#: Trajectory tracking has converged when the position error is at most this (m) at the end …
TRACKING_CONVERGED = 1e-3


class TrajectoryTask(Task):
    """Trajectory tracking of a timed reference (:mod:`bhq.engine.tasks.references`)."""

    kind = "trajectory"
    suffix = "_traj"

    def __init__(self, reference) -> None:
        self.reference = reference
        self.name, self.formula = reference.name, reference.formula

    def start(self, t0, Y0, loop=None) -> TrajectoryState:
        return TrajectoryState(self, Y0.shape[0])

    def error(self, Y, inp):
        return np.hypot(Y[:, 0] - inp[:, 0], Y[:, 1] - inp[:, 1])

    def input_static(self, t, Y):
        return np.broadcast_to(np.asarray(self.reference.scalar(float(t))), (Y.shape[0], 6)).copy()


class TrajectoryState(TaskState):
    task: TrajectoryTask

    def input(self, t, Y, rows):
        r = self.task.reference.scalar(float(t))
        return np.broadcast_to(np.asarray(r, dtype=float), (len(rows), 6)).copy()

    def scalar_input(self, row=0):
        ref = self.task.reference.scalar
        return lambda t, y: ref(t)

    def inputs_along(self, t, Y, row=0):
        return self.task.reference(t)

    def extra(self, t, Y, inp, row=0):
        return {"xd": inp[:, 0], "yd": inp[:, 1]}

    def summary(self, t, Y, e, row=0):
        return tracking_summary(t, e)

    def converged(self, t, Y, e, row=0):
        e1 = float(e[-1])
        return bool(math.isfinite(e1) and (e1 <= TRACKING_CONVERGED or e1 <= 1e-2 * float(e[0])))


def tracking_summary(t: np.ndarray, e: np.ndarray, level: float = TRACKING_CONVERGED) -> dict:
    """Settling and decay of a position error e(t) ≥ 0 (metrics.json).

    ``t_settle_1mm``: the first time after which e ≤ 1 mm for the rest of the record;
    ``max_error_after_settle``; ``error_floor``: max e over the last quarter of the record;
    ``decay_rate``: −slope of a least-squares fit of log e against t over the samples with
    e between 100 × max(floor, 1e-6 m) and half of e(0) (the exponential transient; None if
    fewer than 5 such samples).

    Parameters
    ----------
    t : ndarray
        The output times (s).
    e : ndarray
        The position error at them (m).
    level : float
        The convergence level (m).

    Returns
    -------
    dict
        ``final_position_error``, ``max_position_error`` and the entries above.
    """
    e = np.asarray(e, dtype=float)
    out: dict[str, Any] = {
        "final_position_error": float(e[-1]),
        "max_position_error": float(np.nanmax(e)),
    }
    above = np.flatnonzero(~(e <= level))
    if above.size == 0:
        ts = float(t[0])
    elif above[-1] + 1 < len(t):
        ts = float(t[above[-1] + 1])
    else:
        ts = None
    out["t_settle_1mm"] = ts
    out["max_error_after_settle"] = float(np.max(e[t >= ts])) if ts is not None else None
    q = t >= t[0] + 0.75 * (t[-1] - t[0])
    floor = float(np.max(e[q])) if q.any() else float(e[-1])
    out["error_floor"] = floor
    lo, hi = 100.0 * max(floor, 1e-6), 0.5 * float(e[0])
    k = np.flatnonzero((e >= lo) & (e <= hi))
    if k.size >= 5:
        k = k[: np.argmax(np.diff(np.r_[k, k[-1] + 2]) > 1) + 1]  # the first contiguous run
    if k.size >= 5:
        slope = np.polyfit(t[k], np.log(e[k]), 1)[0]
        out["decay_rate"] = float(-slope)
    else:
        out["decay_rate"] = None
    return out


# -- goals ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GoalSettings:
    """The planner's settings: peak speed (m/s), settling time after a plan (s), tolerances
    (m, rad), the most plans a run makes."""

    speed: float = 0.1
    settle: float = 5.0
    tol: float = 1e-2
    tol_attitude: float = math.radians(2.0)
    max_plans: int = 4
    #: Plan again while an error is above this fraction of its tolerance.
    replan_fraction: float = 0.5


class GoalTask(Task):
    """Point stabilisation to a position and, optionally, an attitude (:mod:`bhq.engine.tasks.planner`)."""

    kind = "goal"
    suffix = "_traj"

    def __init__(self, goal, model, radius: float, settings: GoalSettings) -> None:
        from bhq.engine.tasks.planner import check_goal_model

        check_goal_model(model, goal)
        self.goal, self.model, self.radius, self.settings = goal, model, float(radius), settings
        self.name = f"goal {goal.text}"
        self.formula = self.name
        self._att = model.module.attitude

    def attitudes(self, Y: np.ndarray) -> np.ndarray:
        """The shell's attitude (N, 3, 3) of the states Y."""
        with np.errstate(all="ignore"):
            a = np.asarray(self._att(Y[:, : self.model.n_q]), dtype=float)
        return a.reshape(-1, 3, 3)

    def errors(self, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance to the goal position (m), attitude error (rad; NaN without an attitude))."""
        g = np.asarray(self.goal.position)
        dp = np.hypot(Y[:, 0] - g[0], Y[:, 1] - g[1])
        if self.goal.attitude is None:
            return dp, np.full(len(dp), np.nan)
        from bhq.engine.tasks.planner import rotation_angle

        A = self.attitudes(Y)
        ang = np.array([rotation_angle(self.goal.attitude @ a.T) for a in A])
        return dp, ang

    def plan(self, t0: float, y: np.ndarray):
        from bhq.engine.tasks.planner import plan_goal

        R0 = self.attitudes(y[None, :])[0] if self.goal.attitude is not None else None
        s = self.settings
        return plan_goal(y[:2], R0, self.goal, self.radius, s.speed, t0, s.settle)

    def start(self, t0, Y0, loop=None) -> GoalState:
        return GoalState(self, float(t0), Y0)

    def error(self, Y, inp):
        g = self.goal.position
        return np.hypot(Y[:, 0] - g[0], Y[:, 1] - g[1])


class GoalState(TaskState):
    """Each robot's plans; the active one is ``plans[row][modes[row]]``."""

    task: GoalTask
    has_events = True

    def __init__(self, task: GoalTask, t0: float, Y0: np.ndarray) -> None:
        super().__init__(task, Y0.shape[0])
        self.plans = [[task.plan(t0, y)] for y in Y0]
        self.done = np.zeros(Y0.shape[0], dtype=bool)
        self.checks: list[list[dict]] = [[] for _ in range(Y0.shape[0])]
        self._table()

    def _table(self) -> None:
        K = max(len(p[m].pieces) for p, m in zip(self.plans, self.modes, strict=True)) or 1
        n = len(self.plans)
        self._pieces = np.zeros((n, K, 6))
        self._pieces[:, :, 0] = -np.inf
        self._end = np.zeros((n, 2))
        for i, (ps, m) in enumerate(zip(self.plans, self.modes, strict=True)):
            pl = ps[int(m)]
            self._pieces[i, : len(pl.pieces)] = pl.pieces
            self._end[i] = pl.end

    def input(self, t, Y, rows):
        from bhq.engine.tasks.planner import evaluate_pieces

        return evaluate_pieces(t, self._pieces[rows], self._end[rows])

    def scalar_input(self, row=0):
        ref = self.plans[row][int(self.modes[row])].scalar()
        return lambda t, y: ref(t)

    def next_time(self, rows):
        out = np.array([self.plans[r][int(self.modes[r])].t_check for r in rows], dtype=float)
        out[self.done[rows]] = np.inf
        return out

    def fire(self, t, Y, rows):
        task, s = self.task, self.task.settings
        changed = np.zeros(len(rows), dtype=bool)
        due = self.next_time(rows) <= t * (1 + 1e-12) + 1e-12
        if not due.any():
            return changed
        dp, da = task.errors(Y[due])
        for j, r, e_p, e_a in zip(np.flatnonzero(due), np.asarray(rows)[due], dp, da, strict=True):
            r = int(r)
            self.checks[r].append({"t": float(t), "position_error": float(e_p),
                                   "attitude_error_deg": None if math.isnan(e_a) else math.degrees(e_a)})  # fmt: skip
            far = e_p > s.replan_fraction * s.tol or (
                not math.isnan(e_a) and e_a > s.replan_fraction * s.tol_attitude
            )
            if not far or len(self.plans[r]) >= s.max_plans or task.goal.attitude is None:
                self.done[r] = True
                continue
            before = int(self.modes[r])
            self.plans[r].append(task.plan(float(t), Y[j]))
            self.modes[r] = before + 1
            self.events.append(Event(float(t), r, before, before + 1, "plan again",
                                     (float(Y[j, 0]), float(Y[j, 1]))))  # fmt: skip
            changed[j] = True
        if changed.any():
            self._table()
        return changed

    def inputs_along(self, t, Y, row=0):
        from bhq.engine.tasks.planner import evaluate_pieces

        m = self.modes_along(t, row)
        out = np.empty((len(t), 6))
        for i in np.unique(m):
            sel = np.flatnonzero(m == i)
            pl = self.plans[row][int(i)]
            pcs = np.broadcast_to(pl.pieces, (sel.size, *pl.pieces.shape))
            out[sel] = evaluate_pieces(t[sel], pcs, np.broadcast_to(pl.end, (sel.size, 2)))
        return out

    def extra(self, t, Y, inp, row=0):
        _, ang = self.task.errors(Y)
        out = {
            "xd": inp[:, 0],
            "yd": inp[:, 1],
            "e_track": np.hypot(Y[:, 0] - inp[:, 0], Y[:, 1] - inp[:, 1]),
            "plan": self.modes_along(t, row).astype(float),
        }
        if self.task.goal.attitude is not None:
            out["attitude_error_deg"] = np.degrees(ang)
        return out

    def summary(self, t, Y, e, row=0):
        task, s = self.task, self.task.settings
        dp, da = task.errors(Y[-1:])
        has_att = task.goal.attitude is not None
        ok_p = dp <= s.tol
        out: dict[str, Any] = {
            "goal": {
                "position": list(task.goal.position),
                "attitude_zyx_deg": list(task.goal.angles) if has_att else None,
            },  # fmt: skip
            "final_position_error": float(dp[0]),
            "final_attitude_error_deg": math.degrees(float(da[0])) if has_att else None,
            "tolerance_position": s.tol,
            "tolerance_attitude_deg": math.degrees(s.tol_attitude) if has_att else None,
            "plans": [
                {
                    "t_start": p.t0,
                    "t_end": p.t_end,
                    "t_check": p.t_check,
                    "rolls": len(p.pieces),
                    "length": p.length,
                    "kinds": p.kinds,
                }
                for p in self.plans[row]
            ],  # fmt: skip
            "checks": self.checks[row],
        }
        # The first time both errors are within tolerance for the rest of the record.
        dps, das = task.errors(Y)
        inside = dps <= s.tol
        if has_att:
            inside &= das <= s.tol_attitude
        out_idx = np.flatnonzero(~inside)
        if out_idx.size == 0:
            out["t_reached"] = float(t[0])
        elif out_idx[-1] + 1 < len(t):
            out["t_reached"] = float(t[out_idx[-1] + 1])
        else:
            out["t_reached"] = None
        out["reached"] = bool(ok_p[0] and (not has_att or da[0] <= s.tol_attitude))
        return out

    def converged(self, t, Y, e, row=0):
        return bool(self.summary(t, Y, e, row)["reached"])


def kind_of(cfg: SimConfig) -> str:
    """The task kind a configuration asks for.

    Parameters
    ----------
    cfg : SimConfig
        The configuration.

    Returns
    -------
    str
        ``trajectory``, ``goal`` or ``path``.
    """
    if getattr(cfg, "trajectory", None) is not None:
        return "trajectory"
    return "goal" if getattr(cfg, "goal", None) is not None else "path"


def tasks_key(kind: str) -> str:
    """The generated ``TASKS`` entry whose closed loop a task of ``kind`` runs on: a goal
    tracks its planned rolls on the trajectory loop.

    Parameters
    ----------
    kind : str
        ``path``, ``trajectory`` or ``goal``.

    Returns
    -------
    str
        ``path`` or ``trajectory``.
    """
    return "path" if kind == "path" else "trajectory"


def make_task(cfg: SimConfig, model: Any, pc: np.ndarray) -> Task:
    """The run's task from its settings: ``trajectory``, ``goal``, or else ``path``.

    Parameters
    ----------
    cfg : SimConfig
        The configuration.
    model : Model
        The model (a goal's radius and attitude).
    pc : ndarray
        The controller's parameter vector.

    Returns
    -------
    Task
        A :class:`PathTask`, :class:`TrajectoryTask` or :class:`GoalTask`.

    Raises
    ------
    BhqError
        Both a trajectory and a goal, a bad reference or goal.  (Whether the run's
        controller has the task's closed loop is :class:`bhq.engine.model.loop.Loop`'s check.)
    """
    traj, goal = getattr(cfg, "trajectory", None), getattr(cfg, "goal", None)
    if traj is not None and goal is not None:
        raise BhqError("give either --trajectory or --goal, not both")
    if traj is None and goal is None:
        from bhq.engine.tasks.paths import load_path

        return PathTask(load_path(cfg.path))
    if traj is not None:
        from bhq.engine.tasks.references import load_reference

        return TrajectoryTask(load_reference(traj))
    from bhq.engine.tasks.planner import parse_goal

    g = parse_goal(goal)
    radius = float(pc[int(model.module.RADIUS)])
    st = GoalSettings(
        speed=float(cfg.goal_speed),
        settle=5.0 / float(cfg.k),
        tol=float(cfg.goal_tol),
        tol_attitude=math.radians(float(cfg.goal_tol_attitude)),
    )
    return GoalTask(g, model, radius, st)
