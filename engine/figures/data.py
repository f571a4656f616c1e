"""What each figure of a run shows, as plain data (NumPy only): :func:`figure_data` turns a
run into a picklable dict (decimated series, the path's zero lines in the window shown,
titles), so that a separate process that has Matplotlib imported already can draw it
(:mod:`bhq.engine.figures.worker`, :mod:`bhq.engine.figures.run`).

Figures of a run
----------------
``path.png``
    The robot's (x, y) and the reference curve f(x, y) = 0 (Eq. 19): the whole path near
    the run, and a zoom on the run; the title names path, controller, model, the
    disturbance and the model error.
``error.png``
    e_p(t) = f(x, y) (Eq. 20), and |e_p| on a log scale with 1 % of |e_p(0)|.
    A path made of pieces: each segment's curve in its own colour wherever the robot may
    follow it (from its switch on, until its own condition holds; a polyline: its
    waypoints), the trace coloured by the segment followed, the switch points marked; a
    trajectory: the reference p_d(t) over the run; a goal: the goal, the planned rolls
    (the references above the trace); an open loop follows no path: the trace alone.
    In ``error.png`` a trajectory shows |p − p_d|, a goal the distance to it (and the
    attitude error in a third panel); switch times and re-plans are vertical lines.  An
    open loop has no ``error.png``: it follows no path.
``velocity.png``
    v = [β̇, φ̇] against the law's v_c = [β̇_c, C] (Eq. 26) (an open loop: v alone).
``torque.png``
    τ(t) (dynamic controllers only), with the start-up at full scale beside it.
``contact.png``
    The floor's force on the shell (a run whose model has dynamics): the normal force N(t)
    and the tangential force |F_t|(t) (with μ_k N, the kinetic bound, on a floor of finite
    friction), the friction the motion needs μ_req(t) = |F_t|/N against the friction
    coefficient with the sliding intervals shaded and the largest μ_req marked, and (with
    friction) the slip speed |u_s|(t); the start-up beside the whole run when it is short.
``P_hat.png``
    The adaptive controller's estimate P̂(t) (Eq. 51) against the plant's true P, and the
    sliding variable |s(t)| (Eq. 41) on a log scale (a law with ``P_hat_`` states).

Which figures a run has follows from its data alone (:func:`figure_names`): an error
figure where a law follows a task, a torque figure where the run has torques, a contact figure where it has a finite
normal force (a model with dynamics), a P̂ figure
where its controller has ``P_hat_`` states; no law is named here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bhq.engine.figures.view import (
    SegmentRegion,
    decimate,
    path_view,
    startup_split,
    zero_lines,
)

__all__ = [
    "FIGURES",
    "STOPPED",
    "figure_data",
    "figure_names",
    "disturbance_text",
    "model_error_text",
]

#: File names of the figures of a run.
FIGURES = ("path.png", "error.png", "velocity.png", "torque.png", "contact.png", "P_hat.png")
#: Statuses of a run that ended before t_end (marked × where its data end).
STOPPED = ("diverged", "gimbal_lock", "stalled", "interrupted", "failed", "lift_off")


def _series(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) at the samples :func:`decimate` keeps."""
    i = decimate(y)
    return np.asarray(t)[i], np.asarray(y)[i]


def disturbance_text(spec: str | None) -> str:
    """``sin:5:1`` → ``d = 5 sin(1 t) N m``; ``none`` → ``no disturbance``.

    Parameters
    ----------
    spec : str or None
        A disturbance as ``--disturbance`` takes it (:mod:`bhq.engine.model.disturbance`).

    Returns
    -------
    str
        The disturbance in words (a spec it cannot read, as given).
    """
    from bhq.engine.model.disturbance import parse_disturbance

    try:
        d = parse_disturbance(spec)
    except Exception:  # a record written by another version: show it as given
        return f"disturbance {spec}"
    if d.kind == "none":
        return "no disturbance"
    if d.kind == "sin":
        a, w = d.values
        return f"disturbance d = {a:g} sin({w:g} t) N m on every input"
    return "disturbance d = " + ", ".join(f"{v:g}" for v in d.values) + " N m (constant)"


def model_error_text(metrics: dict[str, Any]) -> str:
    """The plant parameters that differ from the controller's, or ``exact model``.

    Parameters
    ----------
    metrics : dict
        A run's metrics (``controller_parameters``, ``plant_parameters``).

    Returns
    -------
    str
        ``model error: plant m = 2.4 (controller 2)``, or ``exact model``.
    """
    pc = metrics.get("controller_parameters") or {}
    pp = metrics.get("plant_parameters") or {}
    diff = [f"{k} = {pp[k]:g} (controller {pc[k]:g})" for k in pp if k in pc and pp[k] != pc[k]]
    return "model error: plant " + ", ".join(diff) if diff else "exact model"


def _stop(res: Any) -> dict[str, Any] | None:
    """Where a run that ended before t_end stopped (its status and time), or None."""
    if res.status not in STOPPED:
        return None
    return {"status": res.status, "t": float(res.t_stop)}


def _open_loop(res: Any) -> bool:
    """Whether the run is an open loop (inputs given as functions of t: no law, so no
    path followed and no commanded v_c)."""
    from bhq.engine.model.loop import OPEN_LOOP

    return res.metrics.get("controller") == OPEN_LOOP


def _task_marks(res: Any, path: Any, t: np.ndarray, i: np.ndarray, view: dict) -> dict:
    """What path.png shows of a task (docs/tracking.md): the segments of ``path`` if it is
    made of pieces (their curves or waypoints, the mode of each drawn sample, the
    switches), the reference of a trajectory or the planned rolls of a goal, and the goal."""
    out: dict[str, Any] = {"segments": [], "modes": None, "switches": [], "reference": None,
                           "goal": None}  # fmt: skip
    task = getattr(res, "task", None)
    kind = getattr(task, "kind", "path")
    extra = getattr(res, "extra", None) or {}
    segs = getattr(path, "segments", ()) if path is not None else ()
    if len(segs) > 1:
        wp = getattr(path, "waypoints", None)
        if wp is not None:
            out["waypoints"] = np.asarray(wp, dtype=float)
        else:
            for k, seg in enumerate(segs):
                until = f" until {seg.until}" if seg.until else ""
                own = SegmentRegion(path, k)
                out["segments"].append({
                    "label": f"segment {k + 1}: {seg.path.formula}{until}",
                    "lines": zero_lines(own, view["window"]),
                    "zoom_lines": zero_lines(own, view["zoom"], 121) if view["zoom"] else [],
                })  # fmt: skip
        state = getattr(res, "state", None)
        m = state.modes_along(t) if state is not None else np.zeros(len(t), dtype=np.int64)
        out["modes"] = m[i]
        mt = res.metrics
        out["switches"] = [
            (float(ts), [float(v) for v in pt])
            for ts, pt in zip(mt.get("switch_times", []), mt.get("switch_points", []), strict=False)
        ]
    if kind in ("trajectory", "goal") and "xd" in extra:
        ref = np.column_stack([extra["xd"], extra["yd"]]).astype(float)
        lab = f"reference p_d(t): {task.formula}" if kind == "trajectory" else "planned rolls"
        out["reference"] = {"xy": ref[decimate(ref)], "label": lab}
    if kind == "goal":
        out["goal"] = [float(v) for v in task.goal.position[:2]]
    return out


def figure_data(res: Any) -> dict[str, Any]:
    """Everything the figures of a run show, as plain arrays and strings (picklable).

    Parameters
    ----------
    res : SimResult
        A finished run (:class:`bhq.engine.run.result.SimResult`).

    Returns
    -------
    dict
        ``title``, ``subtitle``, ``stop`` (or None), ``t_end``, and one entry per figure:
        ``path``, ``error`` (a run with a law: an open loop follows no path), ``velocity``,
        ``torque`` (a run with torques), ``contact`` (a run with a finite normal force N),
        ``P_hat`` (a law with ``P_hat_`` states);
        :func:`figure_names` lists the figures they make.
    """
    t = np.asarray(res.t, dtype=float)
    title, subtitle, formula = _titles(res)
    open_loop = _open_loop(res)
    d: dict[str, Any] = {
        "title": title,
        "subtitle": subtitle,
        "stop": _stop(res),
        "t_end": float(t[-1]) if t.size else 0.0,
        "path": _path_data(res, t, formula, None if open_loop else res.path),
        "velocity": _velocity_data(res, t),
    }
    if not open_loop:  # an open loop follows no path: its e_p would measure nothing
        d["error"] = _error_data(res, t)
    if res.dynamic and np.isfinite(res.tau).any():
        d["torque"] = _torque_data(res, t)
    contact = _contact_data(res, t)
    if contact is not None:
        d["contact"] = contact
    p_hat = _p_hat_data(res, t)
    if p_hat is not None:
        d["P_hat"] = p_hat
    return d


def _titles(res: Any) -> tuple[str, list[str], str]:
    """The title (path, controller, model, how the run ended), the subtitle's parts (the
    disturbance and the model error) and the path's formula."""
    mt = res.metrics
    formula = mt.get("formula") or (res.path.formula if res.path is not None else "")
    name = mt.get("path", "")
    path_txt = f"f = {formula}" if name == formula else f"{name}, f = {formula}"
    if getattr(getattr(res, "task", None), "kind", "path") != "path":
        path_txt = name  # a trajectory or a goal: its name says it (no f)
    elif len(getattr(res.path, "segments", ())) > 1:
        path_txt = name  # pieces: the legend gives each segment's f
    status = "" if res.status == "ok" else f" [{res.status} at t = {res.t_stop:.3g} s]"
    if _open_loop(res):  # no path followed: the inputs say what the run is
        path_txt = f"inputs {mt.get('inputs', '')}"
    title = f"{path_txt} — {mt.get('controller', '')}, model {mt.get('model', '')}{status}"
    subtitle = [disturbance_text(mt.get("disturbance")), model_error_text(mt)]
    return title, subtitle, formula


def _path_data(res: Any, t: np.ndarray, formula: str, path: Any) -> dict[str, Any]:
    """``path.png``: the decimated trace, its start and end, the window (:func:`path_view`
    of the path followed, ``path``: None for a trajectory, a goal or an open loop), the
    path's formula (None without a path) and the task's marks (:func:`_task_marks`)."""
    xy = np.asarray(res.q[:, :2], dtype=float)
    i = decimate(xy)
    p: dict[str, Any] = {
        "xy": xy[i],
        "start": xy[0].tolist(),
        "end": xy[-1].tolist(),
        "t_end": float(t[-1]),
        "formula": formula if path is not None else None,
        "view": path_view(path, _shown(res, xy)),
    }
    p.update(_task_marks(res, path, t, i, p["view"]))
    return p


def _shown(res: Any, xy: np.ndarray) -> np.ndarray:
    """The points the (x, y) panels must show: the run's and, for a goal, the goal (a run
    stopped short of it would otherwise leave it off the figure)."""
    task = getattr(res, "task", None)
    if getattr(task, "kind", "path") != "goal":
        return xy
    return np.vstack([xy, np.asarray(task.goal.position[:2], dtype=float)[None]])


def _error_data(res: Any, t: np.ndarray) -> dict[str, Any]:
    """``error.png``: e_p and |e_p| (where it is not 0), the switch and re-plan times, and
    for a goal the attitude error and the distance to the planned rolls."""
    e = np.asarray(res.e_p, dtype=float)
    ae = np.abs(e)
    pos = ae > 0
    kind = getattr(getattr(res, "task", None), "kind", "path")
    extra = getattr(res, "extra", None) or {}
    state = getattr(res, "state", None)
    er = {
        "kind": kind,
        "e": _series(t, e),
        "abs": _series(t[pos], ae[pos]),
        "e0": float(ae[0]) if ae.size else 0.0,
        "events": [float(ev.t) for ev in state.events] if state is not None else [],
    }
    if kind == "goal" and "attitude_error_deg" in extra:
        er["attitude"] = _series(t, np.asarray(extra["attitude_error_deg"], dtype=float))
    if kind == "goal" and "e_track" in extra:
        et = np.asarray(extra["e_track"], dtype=float)
        er["track"] = _series(t[et > 0], et[et > 0])
    return er


def _velocity_data(res: Any, t: np.ndarray) -> list[dict[str, Any]]:
    """``velocity.png``: each commanded velocity ``X_c`` beside the measured ``X`` (``vc``
    None where the run has no command: an open loop's are NaN throughout)."""
    vel = []
    for k, cname in enumerate(res.names["vc"]):
        vname = cname[:-2]
        j = list(res.names["v"]).index(vname)
        both = np.column_stack([res.v[:, j], res.vc[:, k]])
        idx = decimate(both)
        vc = both[idx, 1] if np.isfinite(both[:, 1]).any() else None
        vel.append({"name": vname, "t": t[idx], "v": both[idx, 0], "vc": vc})
    return vel


def _torque_data(res: Any, t: np.ndarray) -> dict[str, Any]:
    """``torque.png``: the inputs' torques and the start-up split (:func:`startup_split`)."""
    tau = np.asarray(res.tau, dtype=float)
    idx = decimate(tau)
    return {
        "names": list(res.names["inputs"]),
        "t": t[idx],
        "tau": tau[idx],
        "split": startup_split([t], [tau]),
    }


def _contact_data(res: Any, t: np.ndarray) -> dict[str, Any] | None:
    """``contact.png``: N, |F_t| and μ_req (decimated together), the friction coefficients
    (None: unlimited friction), the least N and the largest μ_req with their times, the
    slips (:func:`_slips`) and the start-up window (:func:`_contact_window`); None for a
    run without a finite normal force (a kinematic model has none)."""
    extra = getattr(res, "extra", None) or {}
    if not getattr(res, "dynamic", False) or "N" not in extra:
        return None
    N = np.asarray(extra["N"], dtype=float)
    if not np.isfinite(N).any():
        return None
    t = t[: len(N)]
    Ft = np.abs(np.asarray(extra["F_t"], dtype=float))
    mu = np.asarray(extra["mu_req"], dtype=float)
    mt = res.metrics
    mu_s = mt.get("friction")
    mu_k = mt.get("friction_kinetic", mu_s)
    idx = decimate(np.column_stack([N, Ft, mu]))
    c: dict[str, Any] = {
        "t": t[idx], "N": N[idx], "F_t": Ft[idx], "mu_req": mu[idx],
        "mu_s": None if mu_s is None else float(mu_s),
        "mu_k": None if mu_k is None else float(mu_k),
        "min_N": _extreme(t, N, mt.get("min_N"), mt.get("t_min_N"), np.argmin),
        "max_mu": _extreme(t, mu, mt.get("max_mu_req"), mt.get("t_max_mu_req"), np.argmax),
        "slip": _slips(res, t),
    }  # fmt: skip
    c["split"] = _contact_window(t, mu, c["slip"])
    return c


def _extreme(t: np.ndarray, y: np.ndarray, value: Any, when: Any, arg: Any) -> list | None:
    """[time, value] of the run's extreme of ``y``: the metrics' (``value`` at ``when``)
    where they are finite, else ``arg`` (argmin or argmax) of the finite samples."""
    if value is not None and when is not None and math.isfinite(value):
        return [float(when), float(value)]
    ok = np.flatnonzero(np.isfinite(y))
    if not ok.size:
        return None
    k = ok[arg(y[ok])]
    return [float(t[k]), float(y[k])]


def _slips(res: Any, t: np.ndarray) -> dict[str, Any] | None:
    """On a floor of finite friction: the slip speed |u_s| (decimated), the slip metrics
    and the sliding intervals: the first slips' [start, end] as the run located them
    (``first_slips``) and, beyond those, each run of sliding samples widened by half a
    sample either way; None with unlimited friction."""
    mt, extra = res.metrics, getattr(res, "extra", None) or {}
    if mt.get("friction") is None or "slipping" not in extra:
        return None
    n = len(t)
    on = np.asarray(extra["slipping"], dtype=float)[:n] > 0.5
    us = np.abs(np.asarray(extra.get("u_s", np.zeros(n)), dtype=float))[:n]
    first = [[float(a), float(b)] for a, b in mt.get("first_slips") or []]
    events = int(mt.get("slip_events", len(first)))
    intervals = list(first)
    if events > len(first):  # the metrics name only the first ones: the rest from samples
        after = first[-1][1] if first else -math.inf
        intervals += [iv for iv in _sample_runs(t, on) if iv[0] > after]
    iu = decimate(us)
    return {"t": t[iu], "u_s": us[iu], "events": events, "intervals": intervals,
            "time": float(mt.get("time_slipping", 0.0)),
            "distance": float(mt.get("distance_slipped", 0.0))}  # fmt: skip


def _sample_runs(t: np.ndarray, on: np.ndarray) -> list[list[float]]:
    """[start, end] of each run of consecutive samples where ``on`` holds, widened by half
    a sample spacing either way (within the run's times)."""
    if not on.any():
        return []
    h = 0.5 * float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    edges = np.diff(np.concatenate([[0], on.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [[max(float(t[a]) - h, float(t[0])), min(float(t[b]) + h, float(t[-1]))]
            for a, b in zip(starts, ends, strict=True)]  # fmt: skip


#: The contact figure's start-up: where μ_req exceeds this fraction of its peak.
_MU_HIGH = 0.1


def _contact_window(t: np.ndarray, mu: np.ndarray, slip: dict | None) -> dict | None:
    """The contact figure's start-up panel, or None: the first max(1.25 × the last slip's
    end, 20 samples) seconds of a run that slips, else of max(2.5 × the last time μ_req
    exceeds a tenth of its peak, 20 samples) (while sliding μ_req is the friction acting,
    not a peak of the motion's need), if that is at most a quarter of the run (else the
    whole run shows it); ``marks``: few samples in it (they are drawn)."""
    if len(t) < 3 or not t[-1] > t[0]:
        return None
    dt = float(np.median(np.diff(t)))
    ends = [20.0 * dt]
    fin = np.isfinite(mu)
    if slip and slip["intervals"]:
        ends.append(1.25 * (max(b for _, b in slip["intervals"]) - float(t[0])))
    elif fin.any() and mu[fin].max() > 0:
        high = np.flatnonzero(fin & (mu > _MU_HIGH * mu[fin].max()))
        ends.append(2.5 * float(t[high[-1]] - t[0]))
    window = max(ends)
    if window > 0.25 * float(t[-1] - t[0]):
        return None
    return {"t_window": window, "marks": bool(window / dt <= 80)}


def _p_hat_data(res: Any, t: np.ndarray) -> dict[str, Any] | None:
    """``P_hat.png``: the estimates P̂ (the ``P_hat_`` states, Eq. 51) against the plant's
    true P and, where the run recorded it, |s| (Eq. 41) with s = 0 drawn a decade below
    its least non-zero value; None for a law without ``P_hat_`` states."""
    pidx = [j for j, n in enumerate(res.state_names) if n.startswith("P_hat_")]
    if not pidx:
        return None
    mt = res.metrics
    names = mt.get("P_names") or [res.state_names[j][6:] for j in pidx]
    P = np.asarray(res.xc[:, pidx], dtype=float)
    ip = decimate(P)
    ph: dict[str, Any] = {
        "names": list(names),
        "t": t[ip],
        "P": P[ip],
        "true": mt.get("P_true_plant"),
    }
    s = res.extra.get("s") if getattr(res, "extra", None) else None
    if s is not None:
        s = np.abs(np.asarray(s, dtype=float))
        nz = s[(s > 0) & np.isfinite(s)]
        floor = 10.0 ** (math.floor(math.log10(nz.min())) - 1) if nz.size else 1e-12
        iss = decimate(np.log10(np.maximum(s, floor)))
        ph["s"] = {"t": t[iss], "abs": np.maximum(s[iss], floor), "floor": floor,
                   "zero": bool((s == 0).any())}  # fmt: skip
    return ph


#: The entry of :func:`figure_data` each figure needs (the others need ``path``).
_NEEDS = {"error.png": "error", "torque.png": "torque", "contact.png": "contact",
          "P_hat.png": "P_hat"}  # fmt: skip


def figure_names(d: dict[str, Any]) -> list[str]:
    """The figures the data ``d`` make (no error figure for an open loop, no torque or
    contact figure for a kinematic run, P_hat only for a law that estimates P).

    Parameters
    ----------
    d : dict
        :func:`figure_data`'s answer.

    Returns
    -------
    list of str
        File names, in the order of :data:`FIGURES`.
    """
    return [n for n in FIGURES if _NEEDS.get(n, "path") in d]
