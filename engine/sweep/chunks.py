"""One chunk of a sweep: robots ``lo ≤ i < hi`` of one spec, integrated as one batch (a
friction sweep's one by one, each its ``bhq sim --friction`` run:
:mod:`bhq.engine.sweep.friction`).

Success
-------
A robot *succeeds* when its status is ``ok`` (no divergence, no gimbal lock, no lift-off)
and |e_p(t_end)| ≤ ``success_tol`` · |e_p(0)| (e_p is the task's error: f of the segment
followed, or the distance to a trajectory's reference); a goal's robot when it ends
within the goal's tolerances (``goal_tol``, ``goal_tol_attitude``).

Distribution
------------
:func:`run_chunk` is a pure top-level function of picklable inputs (a
:class:`~bhq.engine.sweep.specs.SweepSpec` and a tuple of robot indices) returning plain
records, so any executor (:mod:`bhq.engine.sweep.executors`: this process, local processes
or a Dask cluster) can map it; :func:`compute_chunk` is what a worker runs: the records
packed as a :class:`Chunk`, the runs.csv rows already formatted.  A chunk that raises gives
records of status ``error`` (:func:`error_records`), and the sweep goes on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bhq.engine.sweep.friction import SLIP_COLUMNS, robot_config, run_robot, slip_columns
from bhq.engine.sweep.specs import (
    SweepSpec,
    backend_of,
    bounds_of,
    friction_sweep,
    loop_of,
    robots_of,
    sample,
)
from bhq.errors import BhqError

__all__ = [
    "COLUMNS",
    "extra_columns",
    "columns",
    "format_value",
    "run_chunk",
    "task_columns",
    "error_records",
    "chunk_records",
    "Chunk",
    "pack",
    "compute_chunk",
]

#: Columns of runs.csv after the sampled values (a task's and a friction sweep's own
#: columns, :func:`extra_columns`, go before ``success``).
COLUMNS = ("e_p0", "final_abs_e_p", "rms_e_p", "max_abs_tau", "t_stop", "status", "success")


def extra_columns(spec: SweepSpec) -> list[str]:
    """The columns a spec's robots add before ``success``: its task's
    (:func:`task_columns`) and a friction sweep's
    (:data:`~bhq.engine.sweep.friction.SLIP_COLUMNS`).

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller.

    Returns
    -------
    list of str
        Column names, in runs.csv's order.
    """
    task = loop_of(spec).task
    out = []
    if task.kind == "path" and len(task.segments) > 1:
        out.append("segment_final")
    if task.kind == "goal" and task.goal.attitude is not None:
        out.append("final_attitude_error_deg")
    return out + (list(SLIP_COLUMNS) if friction_sweep(spec) else [])


def columns(spec: SweepSpec) -> list[str]:
    """runs.csv's header: the keys of every record, in their order.

    Parameters
    ----------
    spec : SweepSpec
        Any spec of the sweep (they sample the same names and follow the same task).

    Returns
    -------
    list of str
        ``index``, ``controller``, the sampled values, :data:`COLUMNS` with
        :func:`extra_columns` before ``success``.
    """
    sampled = [k for k in sample(spec, []) if k != "index"]
    return ["index", "controller", *sampled, *COLUMNS[:-1], *extra_columns(spec), "success"]


def format_value(v: Any) -> str:
    """One runs.csv cell: ``true``/``false``, a float's ``repr`` (empty for NaN), else ``str``.

    Parameters
    ----------
    v : bool, float, int or str
        A record's value.

    Returns
    -------
    str
        Its text in runs.csv.
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def run_chunk(spec: SweepSpec, indices: Any) -> list[dict[str, Any]]:
    """Simulate the robots ``indices`` of ``spec``; one record (dict) per robot.

    A pure function of picklable inputs, so any executor can map it.  The backend is
    decided here, once for the chunk (:func:`bhq.engine.sweep.specs.backend_of`), and
    :func:`bhq.engine.integrate.batch.integrate` obeys it.  A friction sweep's robots run
    one by one instead, each its ``bhq sim --friction`` run
    (:mod:`bhq.engine.sweep.friction`).

    Parameters
    ----------
    spec : SweepSpec
        A planned spec (``dt > 0``: :func:`bhq.engine.sweep.step.plan`).
    indices : iterable of int
        Robot numbers in ``[0, spec.n)``.

    Returns
    -------
    list of dict
        Per robot: the sampled values, ``e_p0``, ``final_abs_e_p``, ``rms_e_p``,
        ``max_abs_tau`` (NaN for the kinematic loop), ``t_stop``, ``status``, the
        :func:`extra_columns` (the task's, a friction sweep's slip columns) and ``success``.

    Raises
    ------
    BhqError
        An unplanned spec (``dt <= 0``).
    """
    from bhq.engine.integrate.batch import integrate

    if spec.dt <= 0:
        raise BhqError("run_chunk needs spec.dt > 0 (use plan() to choose the step)")
    s = sample(spec, indices)
    if friction_sweep(spec):
        return _records(spec, s, _friction_outcome(spec, s))
    backend = backend_of(spec)
    res = integrate(
        loop_of(spec), robots_of(spec, s), spec.cfg.t_end, spec.dt, bounds_of(spec.cfg),
        dt_reach=spec.dt_reach if spec.dt_reach > 0 else None, backend=backend,
    )  # fmt: skip
    return _records(spec, s, _batch_outcome(spec, res))


#: A chunk's outcome per robot: :data:`COLUMNS` but ``success`` (``status`` as names), the
#: extra columns, and ``success`` where the task decides it (None: the sweep's rule).
Outcome = dict[str, list[Any]]


def _batch_outcome(spec: SweepSpec, res: Any) -> Outcome:
    """The outcome of a chunk's batch result."""
    from bhq.engine.integrate.stop import STATUS_NAMES

    out: Outcome = {k: [float(x) for x in getattr(res, k)] for k in COLUMNS[:-2]}
    out["status"] = [STATUS_NAMES[int(c)] for c in res.status]
    out.update(task_columns(loop_of(spec).task, res))
    return out


def _friction_outcome(spec: SweepSpec, s: dict[str, Any]) -> Outcome:
    """The outcome of a friction sweep's chunk: robot by robot, each its ``bhq sim`` run
    (a run that raises fails the chunk, as a batch that raises does)."""
    out: Outcome = {k: [] for k in (*COLUMNS[:-1], *extra_columns(spec), "success")}
    for j in range(len(s["index"])):
        row = _friction_row(spec, {k: v[j] for k, v in s.items()})
        for k, col in out.items():
            col.append(row.get(k, None if k == "success" else math.nan))
    return out


def _friction_row(spec: SweepSpec, values: dict[str, Any]) -> dict[str, Any]:
    """One robot of a friction sweep: its run's numbers (and the task's success rule)."""
    from types import SimpleNamespace

    model = loop_of(spec).model
    res = run_robot(robot_config(spec.cfg, spec.controller, model, values), model)
    mt = res.metrics
    tau = mt.get("max_abs_tau")
    row = {
        "e_p0": float(mt["e_p0"]), "final_abs_e_p": float(mt["final_abs_e_p"]),
        "rms_e_p": float(mt["rms_e_p"]), "max_abs_tau": math.nan if tau is None else float(tau),
        "t_stop": float(res.t_stop),
        # ran to t_end: "ok", as a batch robot's (bhq sim's not_converged is its own rule)
        "status": "ok" if res.status in ("ok", "not_converged") else res.status,
        **slip_columns(mt),
    }  # fmt: skip
    y = np.concatenate([res.q[-1], res.v[-1], res.xc[-1]])[None, :]
    cols = task_columns(res.task, SimpleNamespace(state=res.state, y=y))
    row.update({k: v[0] for k, v in cols.items()})
    return row


def _records(spec: SweepSpec, s: dict[str, Any], out: Outcome) -> list[dict[str, Any]]:
    """The records of a chunk's outcome ``out`` for the sampled values ``s``, their keys
    :func:`columns`'s."""
    names = [k for k in s if k != "index"]
    tol = spec.cfg.success_tol
    extra = extra_columns(spec)
    recs = []
    for j in range(len(s["index"])):
        st = out["status"][j]
        fe, e0 = out["final_abs_e_p"][j], out["e_p0"][j]
        told = out["success"][j] if "success" in out else None
        ok = fe <= tol * abs(e0) if told is None else told
        recs.append({
            "index": int(s["index"][j]), "controller": spec.controller,
            **{k: float(s[k][j]) for k in names},
            **{k: out[k][j] for k in COLUMNS[:-1]},
            **{k: out[k][j] if k in out else math.nan for k in extra},
            "success": bool(st == "ok" and ok),
        })  # fmt: skip
    return recs


def task_columns(task: Any, res: Any) -> dict[str, Any]:
    """Per-robot columns a task adds to runs.csv, and its success rule where it has its own.

    A path made of pieces: ``segment_final`` (index reached); a goal: the final attitude
    error, and success = within the goal's position and attitude tolerances.

    Parameters
    ----------
    task : Task
        The loop's task (:mod:`bhq.engine.tasks.task`).
    res : BatchResult
        The chunk's batch result (its final discrete ``state`` and states ``y``).

    Returns
    -------
    dict of str to list
        Column name → one value per robot; ``success`` where the task decides it.
    """
    st = res.state
    if st is None or task.kind == "trajectory":
        return {}
    if task.kind == "path":
        return {"segment_final": [int(m) for m in st.modes]} if len(task.segments) > 1 else {}
    dp, da = task.errors(res.y)
    s = task.settings
    ok = dp <= s.tol
    out: dict[str, Any] = {}
    if task.goal.attitude is not None:
        ok &= da <= s.tol_attitude
        out["final_attitude_error_deg"] = [float(math.degrees(a)) for a in da]
    out["success"] = [bool(v) for v in ok]
    return out


def error_records(spec: SweepSpec, lo: int, hi: int) -> list[dict[str, Any]]:
    """Records of robots ``lo..hi-1`` whose chunk failed.

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller.
    lo, hi : int
        The chunk's robots, ``lo ≤ i < hi``.

    Returns
    -------
    list of dict
        Per robot: the sampled values (NaN if the sampling itself failed), no results,
        status ``error``, not a success.
    """
    cols = columns(spec)
    try:
        s = sample(spec, range(lo, hi))
    except Exception:  # the sampling may be what failed
        s = {}
    sampled = cols[2 : cols.index(COLUMNS[0])]
    recs = []
    for j, i in enumerate(range(lo, hi)):
        r: dict[str, Any] = dict.fromkeys(cols, float("nan"))
        r["index"], r["controller"] = i, spec.controller
        r.update({c: float(s[c][j]) if c in s else float("nan") for c in sampled})
        r["status"], r["success"] = "error", False
        recs.append(r)
    return recs


def chunk_records(spec: SweepSpec, lo: int, hi: int) -> tuple[list[dict[str, Any]], str | None]:
    """:func:`run_chunk` of robots ``lo..hi-1``, a failure caught.

    Parameters
    ----------
    spec : SweepSpec
        A planned spec.
    lo, hi : int
        The chunk's robots, ``lo ≤ i < hi``.

    Returns
    -------
    records : list of dict
        :func:`run_chunk`'s, or :func:`error_records` if it raised.
    error : str or None
        The error's one-line description, ``None`` if the chunk ran.
    """
    try:
        # run_chunk looked up when called: a test (or a worker plugin) may replace it.
        return run_chunk(spec, range(lo, hi)), None
    except Exception as exc:
        text = " ".join(str(exc).split())
        return error_records(spec, lo, hi), f"{type(exc).__name__}: {text}"


@dataclass
class Chunk:
    """A finished chunk as stored: runs.csv rows and what the statistics need."""

    lo: int
    hi: int
    csv: bytes
    e: np.ndarray
    status: np.ndarray
    success: np.ndarray
    error: str | None = None


def pack(records: list[dict[str, Any]], lo: int, hi: int, error: str | None = None) -> Chunk:
    """Records → a :class:`Chunk`, the rows formatted exactly as
    :func:`bhq.engine.sweep.memory.render_sweep` formats them (:func:`format_value`).

    Parameters
    ----------
    records : list of dict
        The chunk's records, in robot order.
    lo, hi : int
        The chunk's robots, ``lo ≤ i < hi``.
    error : str or None
        Why the chunk failed (its records are then :func:`error_records`).

    Returns
    -------
    Chunk
        The runs.csv rows as bytes, final |e_p|, status and success per robot.
    """
    cols = list(records[0]) if records else []
    rows = "".join(",".join(format_value(r[c]) for c in cols) + "\n" for r in records)
    return Chunk(
        lo, hi, rows.encode(),
        np.array([r["final_abs_e_p"] for r in records], dtype=float),
        np.array([r["status"] for r in records], dtype=str),
        np.array([r["success"] for r in records], dtype=bool),
        error,
    )  # fmt: skip


def compute_chunk(spec: SweepSpec, lo: int, hi: int) -> Chunk:
    """What a worker runs: robots ``lo..hi-1`` of ``spec`` → a :class:`Chunk`.

    Parameters
    ----------
    spec : SweepSpec
        A planned spec.
    lo, hi : int
        The chunk's robots, ``lo ≤ i < hi``.

    Returns
    -------
    Chunk
        The chunk as stored (a failed chunk: status ``error`` rows and its ``error``).
    """
    recs, err = chunk_records(spec, lo, hi)
    return pack(recs, lo, hi, err)
