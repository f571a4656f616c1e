"""One chunk of a sweep: robots ``lo ≤ i < hi`` of one spec, integrated as one batch.

Success
-------
A robot *succeeds* when its status is ``ok`` (no divergence, no gimbal lock) and
|e_p(t_end)| ≤ ``success_tol`` · |e_p(0)| (e_p is the task's error: f of the segment
followed, or the distance to a trajectory's reference); a goal's robot when it ends within
the goal's tolerances (``goal_tol``, ``goal_tol_attitude``).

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

from bhq.engine.sweep.specs import (
    SweepSpec,
    backend_of,
    bounds_of,
    loop_of,
    robots_of,
    sample,
)
from bhq.errors import BhqError

__all__ = [
    "COLUMNS",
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

#: Columns of runs.csv after the sampled values.
COLUMNS = ("e_p0", "final_abs_e_p", "rms_e_p", "max_abs_tau", "t_stop", "status", "success")


def columns(spec: SweepSpec) -> list[str]:
    """runs.csv's header.

    Parameters
    ----------
    spec : SweepSpec
        Any spec of the sweep (they sample the same names).

    Returns
    -------
    list of str
        ``index``, ``controller``, the sampled values, :data:`COLUMNS`.
    """
    return ["index", "controller", *(k for k in sample(spec, []) if k != "index"), *COLUMNS]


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
    :func:`bhq.engine.integrate.batch.integrate` obeys it.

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
        ``max_abs_tau`` (NaN for the kinematic loop), ``t_stop``, ``status``, the task's
        columns (:func:`task_columns`) and ``success``.

    Raises
    ------
    BhqError
        An unplanned spec (``dt <= 0``).
    """
    from bhq.engine.integrate.batch import integrate

    if spec.dt <= 0:
        raise BhqError("run_chunk needs spec.dt > 0 (use plan() to choose the step)")
    backend = backend_of(spec)
    s = sample(spec, indices)
    res = integrate(
        loop_of(spec), robots_of(spec, s), spec.cfg.t_end, spec.dt, bounds_of(spec.cfg),
        dt_reach=spec.dt_reach if spec.dt_reach > 0 else None, backend=backend,
    )  # fmt: skip
    return _records(spec, s, res)


def _records(spec: SweepSpec, s: dict[str, Any], res: Any) -> list[dict[str, Any]]:
    """The records of a chunk's batch result ``res`` for the sampled values ``s``."""
    from bhq.engine.integrate.stop import STATUS_NAMES

    names = [k for k in s if k != "index"]
    tol = spec.cfg.success_tol
    task_cols = task_columns(loop_of(spec).task, res)
    recs = []
    for j in range(len(s["index"])):
        st = STATUS_NAMES[int(res.status[j])]
        fe, e0 = float(res.final_abs_e_p[j]), float(res.e_p0[j])
        extra = {k: v[j] for k, v in task_cols.items() if k != "success"}
        ok = task_cols["success"][j] if "success" in task_cols else fe <= tol * abs(e0)
        recs.append(
            {
                "index": int(s["index"][j]),
                "controller": spec.controller,
                **{k: float(s[k][j]) for k in names},
                "e_p0": e0,
                "final_abs_e_p": fe,
                "rms_e_p": float(res.rms_e_p[j]),
                "max_abs_tau": float(res.max_abs_tau[j]),
                "t_stop": float(res.t_stop[j]),
                "status": st,
                **extra,
                "success": bool(st == "ok" and ok),
            }
        )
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
    recs = []
    for j, i in enumerate(range(lo, hi)):
        r: dict[str, Any] = {"index": i, "controller": spec.controller}
        for c in cols[2 : len(cols) - len(COLUMNS)]:
            r[c] = float(s[c][j]) if c in s else float("nan")
        r.update(dict.fromkeys(COLUMNS, float("nan")))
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
