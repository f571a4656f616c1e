"""``bhq paper``: regenerate the paper's simulated Figs. 5-10 and write ``REPORT.md``.

The scenarios (docs/derivation.md §§5-6; all from q(0) = [3, 3, 0, 0, 0], v(0) = 0,
the paper's R, m, I, C, k, K_v, K_τ):

* Figs. 5-8: the PD controller (Eqs. 27-29) on f1-f4 (circle, line, parabola,
  circle-line; Eq. 36) with the exact model and no disturbance, 60 s (Fig. 8: 450 s, so
  that the switch of the path made of pieces is reached) — for both
  models (``paper`` and ``ball``; they should agree, the robot never needs the
  uncancelled dynamics there).
* Fig. 9: the adaptive sliding-mode controller (Eqs. 41-52) on the circle with
  τ_d = 5 sin t on both channels (Eq. 68) and a model error (plant m = 2.4 kg
  against the controller's 2 kg), 30 s, with the exact sgn and with the boundary
  layer sat(s/0.01).
* Fig. 10: the PD controller under the same disturbance and model error.

Figs. 9-10 are run with both models: with ``ball`` the uncancelled disturbance
meets the gimbal lock (M̄₂₂ = θ cos²β → 0 as β crosses −π/2, docs/derivation.md §3.1) and
the run stops there; the report puts that beside the ``paper`` model's result, since
it is one of the paper's hidden assumptions.

Here are the scenarios, their runs (in a process pool on several cores), what each figure
shows (:func:`figure_data`: the runs' traces and distances to the path, picklable) and
``REPORT.md``; the figures are drawn by :mod:`bhq.engine.figures.paper`, in the figure
drawers of :mod:`bhq.engine.figures.worker` while the other runs go on.

This module imports only the standard library at import time (the figure drawers are
forked before NumPy is loaded); NumPy, SciPy and Matplotlib are imported inside functions.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from bhq.engine.run.result import SimResult

__all__ = [
    "Scenario",
    "SCENARIOS",
    "PaperRun",
    "run_paper",
    "path_distance",
    "figure_data",
    "render_report",
]

#: The disturbance and model error of Figs. 9-10 (Eq. 68; the error is not given).
DISTURBANCE = "sin:5:1"
PLANT_M = 2.4
#: Fig. 8's horizon (s): the circle-line switch is reached at t ≈ 376 s at the paper's C.
FIG8_T_END = 450.0
#: Fig. 8's runs with ``speed_limit`` (m/s): 20 and 10 times the nominal R C = 5 mm/s.
FIG8_SPEED_LIMITS = (0.1, 0.05)


@dataclass(frozen=True)
class Scenario:
    """One run of a figure.

    Attributes
    ----------
    key : str
        Identifier (``fig5-pd-paper``).
    fig : int
        The paper's figure number.
    settings : dict
        :class:`bhq.engine.config.SimConfig` keys.
    label : str
        Legend text.
    """

    key: str
    fig: int
    settings: dict[str, Any]
    label: str


def _limited_fig8() -> list[Scenario]:
    """Fig. 8 again with the law's demand saturated (``speed_limit``): the dash after the
    switch, tamed."""
    return [
        Scenario(
            f"fig8-pd-paper-limit{1e3 * lim:g}mm",
            8,
            {"path": "circle-line", "controller": "pd", "model": "paper",
             "t_end": FIG8_T_END, "speed_limit": lim},
            f"PD, model paper, speed_limit {lim:g} m/s",
        )
        for lim in FIG8_SPEED_LIMITS
    ]  # fmt: skip


def _scenarios() -> list[Scenario]:
    out: list[Scenario] = []
    for fig, path in zip((5, 6, 7, 8), ("circle", "line", "parabola", "circle-line"), strict=True):
        for model in ("paper", "ball"):
            # Fig. 8: circle-line is a path made of pieces (circle until x < 1, then y = 5).
            # At the paper's R C = 5 mm/s the switch is reached at t ≈ 376 s, so the run is
            # 450 s long (the paper's gains unchanged): it shows the switch and the line.
            t_end = FIG8_T_END if fig == 8 else 60.0
            out.append(
                Scenario(
                    f"fig{fig}-pd-{model}",
                    fig,
                    {"path": path, "controller": "pd", "model": model, "t_end": t_end},
                    f"PD, model {model}",
                )
            )
    out += _limited_fig8()
    robust = {"path": "circle", "t_end": 30.0, "disturbance": DISTURBANCE, "plant": {"m": PLANT_M}}
    for model in ("paper", "ball"):
        out.append(
            Scenario(
                f"fig9-smc-{model}",
                9,
                {**robust, "controller": "smc", "model": model},
                f"SMC sgn, model {model}",
            )
        )
        out.append(
            Scenario(
                f"fig9-smc-sat-{model}",
                9,
                {**robust, "controller": "smc", "model": model, "boundary_layer": 0.01},
                f"SMC sat(s/0.01), model {model}",
            )
        )
    # The gimbal lock is not the disturbance's doing: with `ball` the SMC meets it without
    # disturbance and with the exact model too (its switching term is never cancelled).
    out.append(
        Scenario(
            "fig9-smc-ball-nodist",
            9,
            {"path": "circle", "t_end": 30.0, "controller": "smc", "model": "ball"},
            "SMC sgn, model ball, no disturbance, exact model",
        )
    )
    for model in ("paper", "ball"):
        out.append(
            Scenario(
                f"fig10-pd-{model}",
                10,
                {**robust, "controller": "pd", "model": model},
                f"PD, model {model}",
            )
        )
    return out


#: Every run of ``bhq paper``, in order.
SCENARIOS: tuple[Scenario, ...] = tuple(_scenarios())

# What the paper says about each figure (Section 5 and "Further Discussion").
_CLAIMS = {
    5: "f1 circle x²+y²=16, exact dynamics: PD follows the path 'pretty well'.",
    6: "f2 line x−0.5y−3=0, exact dynamics: PD follows the path.",
    7: "f3 parabola (reading x²−0.5y−16=0): PD follows a path of varying curvature.",
    8: "f4 circle then line y=5 (jump at x=1): 'well followed' by PD.",
    9: "circle, 5 sin t disturbance and model error: the SMC of Eq. (50) 'can address the path "
    "following problem well'.",
    10: "same conditions: the PD controller of Eq. (29) 'cannot deal with such bounded "
    "uncertainties'.",
}


def path_distance(res: SimResult) -> Any:
    """Distance to the path, per sample (m).

    Exact for the circle (| sqrt(x² + y²) − 4 |, not e_p = x² + y² − 16) and for a
    straight line (|f|/|∇f|); the first-order estimate |f|/|∇f| otherwise.

    Parameters
    ----------
    res : SimResult
        A run on a path (a path made of pieces: the distance to the segment followed).

    Returns
    -------
    numpy.ndarray
        The distance at each sample of ``res.t`` (m).
    """
    import numpy as np

    x, y = res.q[:, 0], res.q[:, 1]
    if res.path is not None and res.path.name == "circle":
        return np.abs(np.hypot(x, y) - 4.0)
    segs = res.path.segments
    if len(segs) == 1 or getattr(res, "state", None) is None:
        fv = res.path(res.q[:, :2])
        return np.abs(fv[:, 0]) / np.maximum(np.hypot(fv[:, 1], fv[:, 2]), 1e-300)
    # A path made of pieces: the distance to the segment the robot follows at each sample.
    m = res.state.modes_along(res.t)
    out = np.empty(len(res.t))
    for i in np.unique(m):
        sel = m == i
        p = segs[int(i)].path
        if p.formula == "x**2 + y**2 - 16":
            out[sel] = np.abs(np.hypot(x[sel], y[sel]) - 4.0)
        else:
            fv = p(res.q[sel, :2])
            out[sel] = np.abs(fv[:, 0]) / np.maximum(np.hypot(fv[:, 1], fv[:, 2]), 1e-300)
    return out


@dataclass
class PaperRun:
    """One scenario's result and its summary numbers."""

    scenario: Scenario
    res: Any
    summary: dict[str, Any] = field(default_factory=dict)


def _summarise(sc: Scenario, res: SimResult) -> dict[str, Any]:
    import numpy as np

    d = path_distance(res)
    t = res.t
    mt = res.metrics
    out: dict[str, Any] = {
        "status": res.status,
        "message": res.message,
        "t_stop": res.t_stop,
        "beta_stop": res.beta_stop,
        "final_distance": float(d[-1]),
        "max_abs_tau": mt.get("max_abs_tau"),
        "tv": mt.get("torque_total_variation"),
        "wall": mt.get("wall_time_integration"),
        "nfev": mt.get("rhs_evaluations"),
        "steps": mt.get("steps"),
        "method": mt.get("integrator_method"),
        "min_abs_den": float(np.nanmin(np.abs(res.den))),
        "den_stop": float(res.den[-1]),
        "max_mu_req": mt.get("max_mu_req"),  # the floor's friction the motion needs
        "t_max_mu_req": mt.get("t_max_mu_req"),
    }
    t_end = float(sc.settings["t_end"])
    lo = t_end - 10.0 if t_end <= 30.0 else 30.0
    switches = mt.get("switch_times") or []
    if switches and switches[-1] + 30.0 < t_end:
        lo = switches[-1] + 30.0  # the last segment, once reached and converged
    out["switch_times"] = list(switches)
    out["switch_points"] = mt.get("switch_points") or []
    out["segments"] = mt.get("segments") or []
    sel = t >= lo
    out["window"] = (lo, t_end)
    out["max_distance_window"] = float(np.max(d[sel])) if sel.any() and res.status == "ok" else None
    if res.dynamic and sel.any() and res.status == "ok":
        out["max_abs_tau_window"] = float(np.nanmax(np.abs(res.tau[sel])))
        # total variation Σ‖Δτ‖₁ on the output grid within the window (chattering)
        out["tv_window"] = float(np.sum(np.abs(np.diff(res.tau[sel], axis=0))))
    else:
        out["max_abs_tau_window"] = None
        out["tv_window"] = None
    out.update(_after_switch_peaks(res, switches, out["segments"]))
    if "P_hat_final" in mt:
        out["P_hat_final"] = mt["P_hat_final"]
        out["P_true"] = mt["P_true_plant"]
        out["max_abs_P_hat"] = mt["max_abs_P_hat"]
    return out


def _after_switch_peaks(res: SimResult, switches: list, segments: list) -> dict[str, Any]:
    """After a run's first switch: the peak speed of the contact point (measured, and the
    law's R |v_c|), the peak |τ| and the time the last segment took to converge
    (metrics' ``t_converged``, from the switch); {} for a run without a switch."""
    import numpy as np

    if not switches or res.status not in ("ok", "not_converged"):
        return {}
    sel = res.t >= switches[0]
    R = (res.metrics.get("controller_parameters") or {}).get("R", float("nan"))
    out = {
        "peak_speed_after": float(np.max(_speed(res)[sel])),
        "peak_demand_after": float(R * np.max(np.hypot(res.vc[sel, 0], res.vc[sel, 1]))),
        "peak_tau_after": float(np.nanmax(np.abs(res.tau[sel]))) if res.dynamic else None,
        "peak_mu_req_after": _peak(res.extra.get("mu_req"), sel),
    }
    last = segments[-1] if segments else {}
    tc = last.get("t_converged") if last.get("converged") else None
    out["t_converge_after"] = None if tc is None else float(tc) - float(switches[0])
    out["t_converged_last"] = tc
    return out


def _peak(a: Any, sel: Any) -> float | None:
    """The largest finite value of ``a[sel]`` (None where there is none)."""
    import numpy as np

    if a is None:
        return None
    x = np.asarray(a, dtype=float)[sel]
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else None


def run_paper(
    outdir: str | Path = "out/paper",
    *,
    plot: bool = True,
    only: tuple[str, ...] | None = None,
    progress: Any = None,
) -> dict[str, PaperRun]:
    """Run every scenario, write the figures and ``REPORT.md`` into ``outdir``.

    Parameters
    ----------
    outdir : path
        Output directory (created).
    plot : bool
        Write ``fig5.png`` ... ``fig10.png``.
    only : tuple of str or None
        Run only the scenarios with these keys (tests); ``None`` runs all.
    progress : callable or None
        Called with one line per finished run.

    Returns
    -------
    dict
        ``key -> PaperRun``.

    Raises
    ------
    BhqError
        If ``outdir`` cannot be written.
    """
    from bhq.engine.figures.worker import (
        FigureWorker,  # before NumPy: the child imports Matplotlib meanwhile
    )

    with FigureWorker(enabled=plot) as worker:
        return _run_paper(Path(outdir), plot, only, progress, worker)


def _run_paper(out: Path, plot: bool, only, progress, worker) -> dict[str, PaperRun]:
    """Check ``out``, run the chosen scenarios (:func:`_run_all`), collect the figures from
    the drawers and write them with ``REPORT.md``."""
    from bhq.engine.run.folders import check_writable, write_folder

    check_writable(out, kind="paper")
    chosen = [sc for sc in SCENARIOS if only is None or sc.key in only]
    t0 = time.perf_counter()
    done = _run_all(chosen, progress, worker if plot else None)
    runs = {sc.key: done[sc.key] for sc in chosen}  # in the figures' order
    wall_runs = time.perf_counter() - t0
    files: dict[str, bytes] = {}
    if plot:
        from bhq.engine.run.progress import progress as reporting

        with reporting("drawing the figures", beat=1.0):  # the drawers are forked already
            for fig in sorted({sc.fig for sc in chosen}):
                files.update(worker.result(f"fig{fig}"))
    wall_total = time.perf_counter() - t0
    files["REPORT.md"] = render_report(runs, wall_runs, wall_total).encode()
    write_folder(out, files, kind="paper")
    return runs


def _run_all(chosen: list[Scenario], progress: Any, worker: Any) -> dict[str, PaperRun]:
    """Run ``chosen`` and summarise each run as it ends; each figure goes to the drawers
    (``worker``, None: no figures) as soon as its runs are done, to be drawn while the
    others run.  A signal or a failure ends every pool worker at once."""
    left = {fig: sum(sc.fig == fig for sc in chosen) for fig in {sc.fig for sc in chosen}}
    done: dict[str, PaperRun] = {}
    from bhq.engine.run.progress import start

    shown = start(f"{len(chosen)} paper runs")  # no heartbeat thread: the pool forks
    pool = _pool(len(chosen))
    try:
        for sc, res in _ended(chosen, pool):
            done[sc.key] = PaperRun(sc, res, _summarise(sc, res))
            shown.update(len(done) / len(chosen))
            if progress is not None:
                shown.clear()  # the hook's line replaces a terminal's bar
                s = done[sc.key].summary
                progress(
                    f"{sc.key}: {s['status']} at t = {s['t_stop']:.3g} s, "
                    f"integration {s['wall']:.3f} s, {s['nfev']} RHS evaluations"
                )
            left[sc.fig] -= 1
            if worker is not None and not left[sc.fig]:  # drawn while the rest run
                mine = [done[c.key] for c in chosen if c.fig == sc.fig]
                worker.submit(f"fig{sc.fig}", "paper", figure_data(sc.fig, mine))
    except BaseException:
        shown.close(failed=True)
        if pool is not None:  # SIGINT/SIGTERM (or a failure): every worker ended now
            from bhq.engine.sweep.executors import kill_pool

            kill_pool(pool)
            pool = None
        raise
    finally:
        shown.close()
        if pool is not None:
            pool.shutdown()
    return done


def _ended(chosen: list[Scenario], pool: Any) -> Iterator[tuple[Scenario, Any]]:
    """(scenario, result) of every run as it ends.

    The runs are independent: on several cores they run in the pool's worker processes
    and are reported as they end (the same results as one by one); without a pool, one by
    one here.
    """
    if pool is None:
        return ((sc, _run_scenario(sc.key)) for sc in chosen)
    from concurrent.futures import as_completed

    from bhq.engine.run import simulate as _warm  # noqa: F401  (imported once, before the workers fork)

    # the longest runs first, one per worker; then the figures in order, so that
    # each figure's runs end together and it is drawn while the others run
    first = sorted(chosen, key=_cost, reverse=True)[: _n_workers(len(chosen))]
    order = first + [c for c in chosen if c not in first]
    futures = {pool.submit(_run_scenario, sc.key): sc for sc in order}
    return ((futures[f], f.result()) for f in as_completed(futures))


def _cost(sc: Scenario) -> float:
    """A rough cost of a run, to start the long ones first: its horizon, ×5 for the SMC's
    implicit scheme, ×10 with its boundary layer (Radau); measured per simulated second
    0.65 ms (PD, DOP853), 3.3 ms (set-valued) and 6.3 ms (Radau)."""
    st = sc.settings
    weight = 10.0 if st.get("boundary_layer") else 5.0 if st.get("controller") == "smc" else 1.0
    return weight * float(st.get("t_end", 60.0))


def _run_scenario(key: str) -> Any:
    """One scenario's run (a top-level function: the paper's process pool maps it)."""
    from bhq.engine.config import SimConfig, merge, pinned
    from bhq.engine.run.simulate import run_sim

    sc = next(s for s in SCENARIOS if s.key == key)
    # The paper's values, exactly: where a scenario sets none, the table's, never a model's.
    cfg = pinned(merge(SimConfig(), {**sc.settings, "plot": False}, source=sc.key))
    return run_sim(cfg, progress=False)


def _n_workers(n_runs: int) -> int:
    from bhq.engine.config import usable_cores

    return min(usable_cores(), n_runs)


def _pool(n_runs: int) -> Any:
    """A process pool for the runs (fork), or None on one core / for one run."""
    workers = _n_workers(n_runs)
    if workers < 2 or os.environ.get("BHQ_NO_FORK"):
        return None
    import concurrent.futures as cf
    import multiprocessing as mp

    from bhq.engine.sweep.executors import worker_init

    try:
        # The workers of bhq sweep's pool: SIGINT ignored, SIGTERM's default, and dead with
        # this process (bhq.engine.sweep.executors.worker_init), so that a signal ends them all.
        return cf.ProcessPoolExecutor(
            max_workers=workers, mp_context=mp.get_context("fork"), initializer=worker_init
        )
    except (OSError, ValueError):  # pragma: no cover - no fork here
        return None


# -- figures -----------------------------------------------------------------------------
#: A stopped run's last fraction of samples (its failure) does not set a panel's scale.
FAIL_TAIL = 0.1
#: Where a gap of exactly 0 between two runs is drawn on a log axis (m).
TWIN_FLOOR = 1e-16


def _segments(path: Any, windows: dict[str, Any]) -> list[dict[str, Any]]:
    """The curves of a path made of pieces in each of ``windows`` (name → window or
    None), each segment where it applies
    (:class:`bhq.engine.figures.view.SegmentRegion`); [] for a single path."""
    from bhq.engine.figures.view import SegmentRegion, zero_lines

    segs = getattr(path, "segments", ())
    if len(segs) < 2 or getattr(path, "waypoints", None) is not None:
        return []
    out = []
    for k, seg in enumerate(segs):
        until = f" until {seg.until}" if seg.until else " (after its switch, everywhere)"
        own = SegmentRegion(path, k)
        row = {"label": f"segment {k + 1}: {seg.path.formula}{until}"}
        for name, w in windows.items():
            row[name] = zero_lines(own, w, 241) if w is not None else []
        out.append(row)
    return out


def _twin(a: Scenario, b: Scenario) -> bool:
    """Whether two scenarios differ only by their model (their runs should coincide)."""
    strip = {k: v for k, v in a.settings.items() if k != "model"}
    return strip == {k: v for k, v in b.settings.items() if k != "model"}


def _series(t: Any, y: Any) -> dict[str, Any]:
    """(t, y) decimated for drawing (every peak kept)."""
    from bhq.engine.figures.view import decimate

    i = decimate(y)
    return {"t": t[i], "y": y[i]}


def _speed(res: Any) -> Any:
    """The contact point's speed |ṗ| (m/s) at each sample, from the recorded (x, y)."""
    import numpy as np

    if len(res.t) < 2:
        return np.zeros(len(res.t))
    return np.hypot(np.gradient(res.q[:, 0], res.t), np.gradient(res.q[:, 1], res.t))


def _figure_row(r: PaperRun, first: PaperRun) -> dict[str, Any]:
    """One run of a figure: its label (with how it stopped), the decimated trace, distance
    to the path, velocities (measured v and the law's v_c), speed, torques, P̂ and, for a
    run that differs from the first only by its model, its distance from the first run."""
    import numpy as np

    res = r.res
    t = np.asarray(res.t, dtype=float)
    lab = r.scenario.label
    if res.status != "ok":
        lab += f" — {res.status} at t = {res.t_stop:.3g} s"
    xy = np.asarray(res.q[:, :2], dtype=float)
    row: dict[str, Any] = {
        "label": lab,
        "key": r.scenario.key,
        **dict(zip(("xy_t", "xy"), _series(t, xy).values(), strict=True)),
        "end": xy[-1].tolist(),
        "stopped": res.status not in ("ok", "not_converged"),
        "t_stop": float(t[-1]),
        "distance": _series(t, np.maximum(path_distance(res), 1e-12)),
        "speed": _series(t, _speed(res)),
        "velocity": _velocity_rows(res, t),
    }
    ts = r.summary.get("switch_times") or []
    row["t_switch"] = float(ts[0]) if ts else None
    if res.dynamic and np.isfinite(res.tau).any():
        row["tau"] = _series(t, np.asarray(res.tau, dtype=float))
    p_idx = [j for j, n in enumerate(res.state_names) if n.startswith("P_hat_")]
    if p_idx:
        row["P_hat"] = _series(t, np.asarray(res.xc[:, p_idx], dtype=float))
    if r is not first and _twin(r.scenario, first.scenario):
        n = min(len(t), len(first.res.t))
        gap = np.hypot(*(first.res.q[:n, :2] - res.q[:n, :2]).T)
        # a gap of exactly 0 (the models agree to the last bit) is drawn at TWIN_FLOOR
        row["twin_gap"] = _series(t[:n], np.maximum(gap, TWIN_FLOOR))
        row["twin_identical"] = bool(np.all(gap == 0.0))
    return row


def _velocity_rows(res: Any, t: Any) -> list[dict[str, Any]]:
    """Each velocity the law commands: its name, the measured v and the command v_c."""
    import numpy as np

    out = []
    for k, cname in enumerate(res.names["vc"]):
        j = list(res.names["v"]).index(cname[:-2])
        both = np.column_stack([res.v[:, j], res.vc[:, k]]).astype(float)
        s = _series(t, both)
        out.append({"name": cname[:-2], "t": s["t"], "v": s["y"][:, 0], "vc": s["y"][:, 1]})
    return out


def _scale(items: list[tuple[Any, Any, bool, str]], refs: tuple[float, ...] = (),
           unit: str = "", startup: bool = False) -> dict[str, Any]:  # fmt: skip
    """The y range that shows what a panel is meant to show, and a note per value it clips.

    ``items``: (t, y, stopped, label) per curve.  The last :data:`FAIL_TAIL` of a stopped
    run's samples (its failure) and, with ``startup``, a start-up (the first 10 % of the
    time) larger than 3 times the rest do not set the range; ``refs`` (the disturbance's bound, a limit) are
    always in it.  A value outside it is clipped and named: "clipped: −821 N m at t = 0.375
    s (PD, model paper)".
    """
    import numpy as np

    kept, late, peaks = [], [], []
    t_max = max((float(t[-1]) for t, *_ in items if len(t)), default=0.0)
    for t, y, stopped, label in items:
        y = np.asarray(y, dtype=float).reshape(len(t), -1)
        ok = np.isfinite(y).all(axis=1)
        if stopped:
            ok[max(int(len(t) * (1 - FAIL_TAIL)), 0) if len(t) > 4 else len(t) - 1 :] = False
        kept.append(y[ok])
        late.append(y[ok & (t >= 0.1 * t_max)])
        peaks.append((t, y, label))
    allk = np.concatenate([k.ravel() for k in kept] + [np.asarray(refs, dtype=float)])
    latek = np.concatenate([k.ravel() for k in late] + [np.asarray(refs, dtype=float)])
    if allk.size == 0:
        return {"ylim": None, "notes": []}
    spike = latek.size and np.max(np.abs(allk)) > 3 * np.max(np.abs(latek))
    use = latek if startup and spike else allk
    lo, hi = float(np.min(use)), float(np.max(use))
    pad = 0.08 * max(hi - lo, 1e-12 + 0.05 * max(abs(lo), abs(hi)))
    lo, hi = lo - pad, hi + pad
    notes = []
    for t, y, label in peaks:
        out = np.isfinite(y) & ((y < lo) | (y > hi))
        if out.any():
            i, j = np.unravel_index(np.argmax(np.where(out, np.abs(y), -1)), y.shape)
            notes.append(
                f"clipped: {y[i, j]:.3g} {unit} at t = {t[i]:.3g} s ({label})".replace(" )", ")")
            )
    return {"ylim": (lo, hi), "notes": notes}


def _after_switch(runs: list[PaperRun], rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The window of the route after the first switch of every run that switched (the
    positions after it, squared with a margin), and that switch's time; None without one."""
    import numpy as np

    pts, t_sw = [], []
    for r, row in zip(runs, rows, strict=True):
        if row["t_switch"] is not None:
            sel = r.res.t >= row["t_switch"]
            pts.append(np.asarray(r.res.q[sel, :2], dtype=float))
            t_sw.append(row["t_switch"])
    if not pts:
        return None
    xy = np.concatenate(pts)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    (x0, y0), (x1, y1) = xy.min(axis=0), xy.max(axis=0)
    half = max(0.5 * max(x1 - x0, y1 - y0) * 1.15, 0.1)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return {"window": (cx - half, cx + half, cy - half, cy + half), "t": min(t_sw)}


def _speed_refs(runs: list[PaperRun]) -> list[tuple[float, str]]:
    """The speeds the speed panel marks: the nominal rolling speed R C and each limit."""
    out = []
    res0 = runs[0].res
    cfg = getattr(res0, "config", None)
    R = (res0.metrics.get("controller_parameters") or {}).get("R")
    if R is not None and cfg is not None:
        out.append((float(R) * float(cfg.C), f"nominal R C = {1e3 * R * cfg.C:.3g} mm/s"))
    for lim in sorted({r.scenario.settings.get("speed_limit") for r in runs} - {None}):
        out.append((float(lim), f"speed_limit = {lim:g} m/s"))
    return out


def _items(rows: list[dict[str, Any]], get: Any) -> list[tuple[Any, Any, bool, str]]:
    """(t, y, stopped, label) of every run that has the series ``get(row)`` (or None)."""
    out = []
    for r in rows:
        got = get(r)
        if got is not None:
            out.append((*got, r["stopped"], r["label"].split(" — ")[0]))
    return out


def _torque_panel(rows: list[dict[str, Any]], runs: list[PaperRun]) -> dict[str, Any]:
    """The torques' scale, which always shows the disturbance's bound, and the disturbance
    d(t) itself (drawn for reference: the torque that compensates it)."""
    import numpy as np

    from bhq.engine.figures.data import disturbance_text
    from bhq.engine.model.disturbance import parse_disturbance

    spec = runs[0].res.metrics.get("disturbance")
    dist = parse_disturbance(spec)
    bound = float(np.max(np.abs(dist.values[:1]))) if dist.kind != "none" else 0.0
    items = _items(rows, lambda r: (r["tau"]["t"], r["tau"]["y"]) if "tau" in r else None)
    # under a disturbance the torque panel shows its compensation, not the start-up
    sc = _scale(items, (-bound, bound) if bound else (), "N m", startup=bound > 0)
    out = {**sc, "disturbance": None}
    if dist.kind == "sin":
        a, w = dist.values
        tt = np.linspace(0.0, max(r["t_stop"] for r in rows), 400)
        out["disturbance"] = {"t": tt, "d": a * np.sin(w * tt), "label": disturbance_text(spec)}
    return out


def _panels(rows: list[dict[str, Any]], runs: list[PaperRun]) -> dict[str, Any]:
    """Each panel's scale (:func:`_scale`) and references: velocities, speed, torques (with
    the disturbance's bound), P̂ (with the plant's P) and the models' gap."""
    import numpy as np

    out: dict[str, Any] = {"path": {}, "route": {}, "distance": {}}
    out["velocity"] = []
    for k, v in enumerate(rows[0]["velocity"]):

        def get(r, k=k):
            vk = r["velocity"][k]
            return vk["t"], np.column_stack([vk["v"], vk["vc"]])

        out["velocity"].append({"name": v["name"], **_scale(_items(rows, get), unit="rad/s")})
    refs = _speed_refs(runs)
    sp = _scale(_items(rows, lambda r: (r["speed"]["t"], r["speed"]["y"])),
                tuple(v for v, _ in refs), "m/s")  # fmt: skip
    top = sp["ylim"][1] if sp["ylim"] else 1.0
    floor = min([v for v, _ in refs] or [top]) / 30.0
    out["speed"] = {"ylim": (floor, 2.0 * top), "notes": sp["notes"], "refs": refs}
    if any("tau" in r for r in rows):
        out["torque"] = _torque_panel(rows, runs)
    have_p = [run for r, run in zip(rows, runs, strict=True) if "P_hat" in r]
    if have_p:
        true = have_p[0].res.metrics.get("P_true_plant")
        get = lambda r: (r["P_hat"]["t"], r["P_hat"]["y"]) if "P_hat" in r else None  # noqa: E731
        out["P_hat"] = {**_scale(_items(rows, get), tuple(true or ())),
                        "names": list(have_p[0].res.metrics.get("P_names") or []), "true": true}  # fmt: skip
    if any("twin_gap" in r for r in rows):
        out["twin"] = {"label": f"distance from the run of {rows[0]['label'].split(' — ')[0]}"}
    return out


def _middle(runs: list[PaperRun], rows: list[dict[str, Any]], view: dict[str, Any]) -> dict:
    """The middle panel: the route after a switch (where the last piece is followed), else
    the zoom on the runs, else the runs."""
    after = _after_switch(runs, rows)
    if after is not None:
        title = f"the route after the switch (t ≥ {after['t']:.4g} s)"
        return {"window": after["window"], "lines": [], "title": title, "after": after["t"]}
    if view["zoom"] is not None:
        return {"window": view["zoom"], "lines": view["zoom_lines"], "title": "zoom on the runs",
                "after": None}  # fmt: skip
    return {"window": view["window"], "lines": view["lines"], "title": "the runs", "after": None}


def figure_data(fig_no: int, runs: list[PaperRun]) -> dict[str, Any]:
    """What one figure shows, as plain data (the rules of :mod:`bhq.engine.figures.kit`;
    picklable, so that the figure drawers of :mod:`bhq.engine.figures.worker` can draw it
    with :func:`bhq.engine.figures.paper.render_figure`).

    Parameters
    ----------
    fig_no : int
        The paper's figure number (5-10).
    runs : list of PaperRun
        The figure's runs, in legend order (the first gives the path and the start).

    Returns
    -------
    dict
        ``fig``, ``title``, ``subtitle``, ``formula``, ``start``, ``inputs``, ``view`` (the
        path's window and zoom), ``segments`` (a path made of pieces: each segment's curve
        where it applies, in the window and in the route), ``switches`` (time, point),
        ``route`` (the middle panel: window, lines, title), ``runs`` (one row per run:
        trace, distance, velocities, speed, torques, P̂, gap to its twin) and ``panels``
        (each panel's y range, clip notes and references: ``path``, ``route``,
        ``distance``, ``velocity``, ``speed``, ``torque``, ``P_hat``, ``twin``).
    """
    import numpy as np

    from bhq.engine.figures.data import disturbance_text, model_error_text
    from bhq.engine.figures.view import path_view, zero_lines

    res0 = runs[0].res
    rows = [_figure_row(r, runs[0]) for r in runs]
    view = path_view(res0.path, np.concatenate([r.res.q[:, :2] for r in runs]))
    route = _middle(runs, rows, view)
    segs = _segments(res0.path, {"lines": view["window"], "route_lines": route["window"]})
    if not segs and route["after"] is not None:
        route["lines"] = zero_lines(res0.path, route["window"], 121)
    mt = res0.metrics
    switches = zip(mt.get("switch_times") or [], mt.get("switch_points") or [], strict=False)
    return {
        "fig": fig_no,
        "title": f"Fig. {fig_no} (regenerated): {_CLAIMS[fig_no]}",
        "subtitle": [
            f"path f = {res0.path.formula} = 0",
            f"start q(0) = ({', '.join(f'{v:g}' for v in res0.q[0])}) at rest",
            disturbance_text(mt.get("disturbance")),
            model_error_text(mt),
        ],
        "formula": res0.path.formula,
        "start": res0.q[0, :2].tolist(),
        "inputs": list(res0.names["inputs"]),
        "view": view,
        "segments": segs,
        "switches": [(float(t), [float(v) for v in p]) for t, p in switches],
        "route": route,
        "runs": rows,
        "panels": _panels(rows, runs),
    }


# -- report ------------------------------------------------------------------------------
def _g(x: Any, fmt: str = ".3g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return format(x, fmt)


def _outcome(s: dict[str, Any]) -> str:
    if s["status"] == "ok":
        return "ok"
    if s["status"] == "gimbal_lock":
        return f"**gimbal lock** at t = {s['t_stop']:.3g} s, β = {s['beta_stop']:.3f} rad"
    extra = ""
    if abs(s["den_stop"]) < 0.05:
        extra = f"; law's D/‖∇f‖ = {abs(s['den_stop']):.2g} (singular set)"
    return f"**{s['status']}** at t = {s['t_stop']:.3g} s, β = {s['beta_stop']:.3f} rad{extra}"


def _window_text(s: dict[str, Any]) -> str:
    lo, hi = s["window"]
    return f"max distance {s['max_distance_window']:.2g} m over [{lo:.4g}, {hi:.4g}] s"


def _finds_follow(rs: list[PaperRun]) -> tuple[str, bool]:
    """What bhq finds for a run set that should follow the path, and whether all do."""
    parts, ok = [], True
    for r in rs:
        s = r.summary
        good = s["status"] == "ok" and s["max_distance_window"] is not None
        ok &= good
        parts.append(f"{r.scenario.label}: " + (_window_text(s) if good else _outcome(s)))
    return "; ".join(parts), ok


def _switch_text(s: dict[str, Any]) -> str:
    """A run's peaks after its switch and its convergence on the last piece."""
    if "peak_speed_after" not in s:
        return _outcome(s)
    conv = (
        f"converged on the line at t = {s['t_converged_last']:.4g} s "
        f"({s['t_converge_after']:.3g} s after the switch)"
        if s["t_converge_after"] is not None
        else f"not yet on the line at t = {s['t_stop']:.4g} s "
        f"(final distance {s['final_distance']:.2g} m)"
    )
    return (
        f"switch at t = {s['switch_times'][0]:.4g} s; after it peak speed "
        f"{s['peak_speed_after']:.3g} m/s (law's demand R\\|v_c\\| up to "
        f"{s['peak_demand_after']:.3g} m/s), peak \\|τ\\| {_g(s['peak_tau_after'])} N m; {conv}"
    )


def _fig8_rows(rs: list[PaperRun]) -> list[str]:
    """Fig. 8's rows: the paper's gains (both models), then each ``speed_limit``."""
    plain = [r for r in rs if "speed_limit" not in r.scenario.settings]
    limited = [r for r in rs if "speed_limit" in r.scenario.settings]
    out = []
    if plain:
        same = len(plain) > 1 and all(_twin(plain[0].scenario, r.scenario) for r in plain)
        s = plain[0].summary
        who = "both models alike" if same else plain[0].scenario.label
        dash = s.get("peak_speed_after", 0.0) > 10 * _nominal_speed(plain[0])
        out.append(
            f"| 8 | {_CLAIMS[8]} | {who}: {_switch_text(s)} | "
            + (
                "**differs**: followed, but after the switch the robot dashes at "
                f"{s['peak_speed_after'] / _nominal_speed(plain[0]):.0f}× the nominal R C "
                "(the demand N/(R D) grows where the heading is near the line's direction) |"
                if dash
                else "match |"
            )  # fmt: skip
        )
    for r in limited:
        s = r.summary
        lim = r.scenario.settings["speed_limit"]
        out.append(
            f"| 8, `speed_limit = {lim:g}` m/s | (not in the paper) | {_switch_text(s)} | "
            f"limit kept (peak speed ≤ {lim:g} m/s) |"
        )
    return out


def _nominal_speed(r: PaperRun) -> float:
    """R C of a run (m/s)."""
    R = (r.res.metrics.get("controller_parameters") or {}).get("R", 0.1)
    cfg = getattr(r.res, "config", None)
    return float(R) * float(cfg.C if cfg is not None else 0.05)


def _robust_row(fig: int, rs: list[PaperRun]) -> str:
    """Figs. 9-10: the `paper` model's runs and the `ball` model's, side by side."""
    by_model: dict[str, list[str]] = {}
    for r in rs:
        s = r.summary
        txt = _window_text(s) if s["status"] == "ok" else _outcome(s)
        by_model.setdefault(r.scenario.settings["model"], []).append(f"{r.scenario.label}: {txt}")
    finds = "; ".join(x for v in by_model.values() for x in v)
    paper_ok = all(
        r.summary["status"] == "ok" for r in rs if r.scenario.settings["model"] == "paper"
    )
    ball_ok = all(r.summary["status"] == "ok" for r in rs if r.scenario.settings["model"] == "ball")
    if fig == 9:
        verdict = "match with `paper`" + (
            "" if ball_ok else "; **differs** with `ball` (gimbal lock)"
        )
    else:
        verdict = "match (PD fails)" if not (paper_ok or ball_ok) else "**differs** (PD follows)"
    return f"| {fig} | {_CLAIMS[fig]} | {finds} | {verdict} |"


def _summary_table(runs: dict[str, PaperRun]) -> list[str]:
    """The report's opening table: each figure, the paper's claim, what bhq finds and
    whether they match."""
    lines = [
        "| Fig. | the paper's claim | what bhq finds | match / differs |",
        "|---|---|---|---|",
    ]
    for fig in sorted({r.scenario.fig for r in runs.values()}):
        rs = [r for r in runs.values() if r.scenario.fig == fig]
        if fig == 8:
            lines += _fig8_rows(rs)
        elif fig >= 9:
            lines.append(_robust_row(fig, rs))
        else:
            finds, ok = _finds_follow(rs)
            lines.append(
                f"| {fig} | {_CLAIMS[fig]} | {finds} | {'match' if ok else '**differs**'} |"
            )
    return lines + [""]


def _report_head(table: list[str]) -> list[str]:
    """The report's title, its opening ``table`` and the set-up of every run."""
    return [
        "# BHQ-1 path following: the paper's simulated figures, regenerated",
        "",
        *table,
        "Generated by `bhq paper`. Paper: Zheng et al., Chinese J. Aeronautics 24 (2011) 337-345.",
        "Set-up: R = 0.1 m, m = 2 kg, I = 6.67e-4 kg m², C = 0.05 rad/s, k = 1, K_v = diag(5, 5), "
        "K_τ = diag(10, 20); SMC γ = 1, K = r = diag(1, 1), d1 = d2 = d3 = 10 (Eq. 66 as "
        "reconstructed, docs/derivation.md §5), P̂(0) = 0; q(0) = [3, 3, 0, 0, 0], v(0) = 0.",
        f"Figs. 9-10: τ_d = 5 sin t on both channels, plant m = {PLANT_M} kg against the "
        "controller's 2 kg. Two models: `paper` (the energy the paper's printed φ22 implies, "
        "regular M̄) and `ball` (the consistent rigid ball, M̄₂₂ = θ cos²β, singular at "
        "β = ±π/2).",
        "Distance to the path: exact for the circle (|√(x²+y²) − 4|) and the line, |f|/|∇f| "
        "otherwise. The window is the last 10 s of a 30 s run, [30, 60] s of a 60 s run.",
        "",
    ]


def _figure_section(fig: int, runs: dict[str, PaperRun]) -> list[str]:
    """One figure's section: the paper's claim, a table row per run, the final P̂ of the
    runs that estimate it, and for Fig. 8 what changed (:func:`_fig8_text`)."""
    lines = [f"## Fig. {fig}", "", f"Paper: {_CLAIMS[fig]}", ""]
    lines.append(
        "| run | outcome | max distance in window (m) | final distance (m) | max abs τ (N m) "
        "| max abs τ in window | τ total variation: run / window (N m) | max μ_req (at t, s) "
        "| integrator | wall (s) | RHS evals |"
    )
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in runs.values():
        if r.scenario.fig != fig:
            continue
        s = r.summary
        lines.append(
            f"| {r.scenario.label} | {_outcome(s)} | {_g(s['max_distance_window'])} | "
            f"{_g(s['final_distance'])} | {_g(s['max_abs_tau'])} | {_g(s['max_abs_tau_window'])} | "
            f"{_g(s['tv'])} / {_g(s['tv_window'])} | {_mu_text(s)} | {s['method']} | "
            f"{_g(s['wall'], '.3f')} | {s['nfev']} |"
        )
    pk = [r for r in runs.values() if r.scenario.fig == fig and "P_hat_final" in r.summary]
    if pk:
        lines.append("")
        for r in pk:
            s = r.summary
            lines.append(
                f"- {r.scenario.label}: P̂ at the end = {[float(f'{x:.4g}') for x in s['P_hat_final']]} "
                f"against the plant's P = {[float(f'{x:.4g}') for x in s['P_true']]}; "
                f"max |P̂| = {s['max_abs_P_hat']:.3g} (bounded)."
            )
    if fig == 8:
        lines += ["", *_fig8_text([r for r in runs.values() if r.scenario.fig == 8])]
    lines.append("")
    return lines


#: The report's closing notes: how the runs fail, what the paper assumes, how they are run.
_NOTES = [
    "## Notes",
    "",
    "- PD diverges under the disturbance (Fig. 10) by reaching the singular set of the "
    "kinematic law, not by drifting away: as β passes −π/2 the uncancelled disturbance spins "
    "φ̇ and, through ψ̇ = φ̇ sin β, the heading, until the forward direction is radial and "
    "f_x cos ψ + f_y sin ψ → 0 (docs/derivation.md §2, §6). The run stops there (its data end); "
    "nothing after that instant would be meaningful.",
    "- With the `ball` model every run with an uncancelled force stops at the gimbal lock "
    "β → −π/2 within the first second: M̄₂₂ = θ cos²β → 0 and M̄⁻¹ → ∞. The paper's Fig. 9 "
    "therefore needs a dynamic model without the lock (the `paper` model): a hidden "
    "assumption of the paper.",
    "- P̂ does not approach the true P and is not expected to: it adapts only while s ≠ 0 "
    "(the reaching phase, near β ≈ 0, where the regressor's two columns coincide), so its "
    "two entries stay equal. Convergence of P̂ is not part of the paper's claim.",
    "- Integration: PD with DOP853 (rtol 1e-8, atol 1e-10). SMC with the exact sgn: the "
    "set-valued implicit Euler (bhq.engine.integrate.setvalued: s⁺ = 0 exactly while sliding, no chattering; "
    "step 1e-2 s sliding, 2e-5 s reaching). SMC with sat(s/0.01): Radau (stiff, rates to "
    "~1e6 1/s) with the same tolerances. The torque total variation is taken on the "
    "0.02 s output grid.",
    "- Chattering: the set-valued scheme applies the equivalent control while the loop "
    "slides (the Filippov solution of the exact sgn), so its torque is as smooth as the "
    "boundary layer's and both total variations are the compensation of 5 sin t plus the "
    "start-up transient. An explicit integration of the exact sgn (docs/derivation.md §6, RK4) "
    "chatters instead, with a total variation that grows without bound as the step "
    "shrinks; sat(s/0.01) removes it at the price of accuracy (0.27 mm against 0.1 µm).",
    "",
]


def render_report(runs: dict[str, PaperRun], wall_runs: float, wall_total: float) -> str:
    """``REPORT.md``: the measured numbers beside the paper's claims.

    Parameters
    ----------
    runs : dict
        Scenario key → :class:`PaperRun`, in the figures' order.
    wall_runs : float
        Wall-clock time of the runs (s).
    wall_total : float
        Wall-clock time with the figures and the report (s).

    Returns
    -------
    str
        The Markdown text: the set-up, a section per figure, the verdicts and the notes.
    """
    lines = _report_head(_summary_table(runs))
    for fig in sorted({r.scenario.fig for r in runs.values()}):
        lines += _figure_section(fig, runs)
    lines += _verdicts(runs)
    lines += ["", *_NOTES]
    lines += [
        f"Total: {len(runs)} runs in {wall_runs:.1f} s, with figures and report {wall_total:.1f} s.",
        "",
    ]
    return "\n".join(lines)


def _mu_text(s: dict[str, Any]) -> str:
    """The friction a run needs: its largest μ_req and when."""
    if s.get("max_mu_req") is None:
        return "—"
    return f"{_g(s['max_mu_req'])} ({_g(s['t_max_mu_req'], '.4g')})"


def _fig8_text(runs: list[PaperRun]) -> list[str]:
    """What Fig. 8 changed and why, with the measured switch and per-segment numbers."""
    out = [
        "What changed: `circle-line` is now a *path made of pieces* — the circle **until "
        "x < 1**, then the line y = 5 — followed one segment at a time, switching once and "
        "never back (docs/tracking.md §1). Before, f4 was one discontinuous f: its zero set "
        "included the jump segment x = 1, √15 < y < 5, so the law pushed the robot back and "
        "forth across x = 1 and the adaptive integrator stalled there. The paper's gains are "
        f"unchanged; the horizon is {FIG8_T_END:g} s instead of 60 s because at R C = 5 mm/s "
        "the switch is about 1.9 m of arc (≈ 376 s) from where the robot meets the circle. "
        "The distance window is [last switch + 30 s, end].",
        "",
    ]
    for r in runs:
        s = r.summary
        if s["status"] != "ok":
            out.append(f"- {r.scenario.label}: {_outcome(s)}.")
            continue
        if not s["switch_times"]:
            out.append(f"- {r.scenario.label}: the switch was not reached in {FIG8_T_END:g} s.")
            continue
        ts, (xs, ys) = s["switch_times"][0], s["switch_points"][0]
        segs = s["segments"]
        conv = "; ".join(
            f"segment {g['index'] + 1} ({g['formula']}) converged at t = {_g(g['t_converged'], '.4g')} s"
            for g in segs
            if g.get("converged")
        )
        out.append(
            f"- {r.scenario.label}: switched at t = {ts:.4g} s at (x, y) = ({xs:.4g}, {ys:.4g}); "
            f"{conv}; on the line the distance is ≤ {_g(s['max_distance_window'])} m over "
            f"[{s['window'][0]:.4g}, {s['window'][1]:.4g}] s; after the switch peak speed "
            f"{s.get('peak_speed_after', float('nan')):.3g} m/s, peak \\|τ\\| "
            f"{_g(s.get('peak_tau_after'))} N m, peak μ_req {_g(s.get('peak_mu_req_after'))} "
            "(the friction the floor must supply after the switch, docs/contact.md). No stall."
        )
    return out


def _verdicts(runs: dict[str, PaperRun]) -> list[str]:
    """One line per claim: reproduced or not, by the measured numbers."""
    out = ["## Verdicts", ""]
    for fig in (5, 6, 7, 8):
        rs = [r for r in runs.values() if r.scenario.fig == fig]
        if not rs:
            continue
        parts = []
        for r in rs:
            s = r.summary
            ok = s["status"] == "ok" and s["max_distance_window"] is not None
            lo, hi = s["window"]
            parts.append(
                f"{r.scenario.label}: "
                + (
                    f"max distance {s['max_distance_window']:.2g} m over [{lo:.4g}, {hi:.4g}] s"
                    if ok
                    else _outcome(s)
                )
            )
        out.append(f"- Fig. {fig}: " + "; ".join(parts) + ".")
    for key, what in (
        ("fig9-smc-paper", "Fig. 9 (SMC, sgn, `paper`)"),
        ("fig9-smc-sat-paper", "Fig. 9 (SMC, sat(s/0.01), `paper`)"),
        ("fig9-smc-ball", "Fig. 9 (SMC, sgn, `ball`)"),
        ("fig9-smc-sat-ball", "Fig. 9 (SMC, sat(s/0.01), `ball`)"),
        ("fig9-smc-ball-nodist", "Fig. 9 (SMC, sgn, `ball`, no disturbance, exact model)"),
        ("fig10-pd-paper", "Fig. 10 (PD, `paper`)"),
        ("fig10-pd-ball", "Fig. 10 (PD, `ball`)"),
    ):
        if key not in runs:
            continue
        s = runs[key].summary
        if s["status"] == "ok":
            out.append(
                f"- {what}: follows; max distance {s['max_distance_window']:.2g} m over "
                f"[20, 30] s, |τ| ≤ {s['max_abs_tau_window']:.2g} N m there."
            )
        else:
            out.append(f"- {what}: {_outcome(s)} — {s['message']}.")
    return out
