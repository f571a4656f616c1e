"""``bhq paper``: regenerate the paper's simulated Figs. 5-10 and write ``REPORT.md``.

The scenarios (docs/derivation.md §§5-6; all from q(0) = [3, 3, 0, 0, 0], v(0) = 0,
the paper's R, m, I, C, k, K_v, K_τ):

* Figs. 5-8: the PD controller (Eqs. 27-29) on f1-f4 (circle, line, parabola,
  circle-line; Eq. 36) with the exact model and no disturbance, 60 s — for both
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

This module imports only the standard library at import time; NumPy, SciPy and
Matplotlib are imported inside functions.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .result import SimResult

__all__ = ["Scenario", "SCENARIOS", "run_paper", "path_distance", "render_report"]

#: The disturbance and model error of Figs. 9-10 (Eq. 68; the error is not given).
DISTURBANCE = "sin:5:1"
PLANT_M = 2.4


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
        :class:`bhq.engine.settings.SimConfig` keys.
    label : str
        Legend text.
    """

    key: str
    fig: int
    settings: dict[str, Any]
    label: str


def _scenarios() -> list[Scenario]:
    out: list[Scenario] = []
    for fig, path in zip((5, 6, 7, 8), ("circle", "line", "parabola", "circle-line"), strict=True):
        for model in ("paper", "ball"):
            out.append(
                Scenario(
                    f"fig{fig}-pd-{model}",
                    fig,
                    {"path": path, "controller": "pd", "model": model, "t_end": 60.0},
                    f"PD, model {model}",
                )
            )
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
    """
    import numpy as np

    x, y = res.q[:, 0], res.q[:, 1]
    if res.path is not None and res.path.name == "circle":
        return np.abs(np.hypot(x, y) - 4.0)
    fv = res.path(res.q[:, :2])
    return np.abs(fv[:, 0]) / np.maximum(np.hypot(fv[:, 1], fv[:, 2]), 1e-300)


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
    }
    t_end = float(sc.settings["t_end"])
    lo = t_end - 10.0 if t_end <= 30.0 else 30.0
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
    if "P_hat_final" in mt:
        out["P_hat_final"] = mt["P_hat_final"]
        out["P_true"] = mt["P_true_plant"]
        out["max_abs_P_hat"] = mt["max_abs_P_hat"]
    return out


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
    from .outputs import check_writable
    from .rundir import write_folder

    out = Path(outdir)
    check_writable(out)
    runs: dict[str, PaperRun] = {}
    t0 = time.perf_counter()
    # Each figure is rendered in a worker process (bhq.engine.figproc) as soon as its runs
    # are done, while the next figure's runs compute; the figures are the same.
    from .figproc import start

    worker = start() if plot else None
    done: list[int] = []

    def submit(fig: int) -> None:
        worker.submit(_figure, fig, [r for r in runs.values() if r.scenario.fig == fig])
        done.append(fig)

    files: dict[str, bytes] = {}
    todo = [sc for sc in SCENARIOS if only is None or sc.key in only]
    # The runs are independent: on several cores they run in worker processes, in order of
    # submission, and are taken in scenario order (the same results as one by one).
    pool = _pool(len(todo))
    try:
        futures = [pool.submit(_run_scenario, sc.key) for sc in todo] if pool else []
        for i, sc in enumerate(todo):
            if worker is not None and runs and sc.fig not in done:
                last = list(runs.values())[-1].scenario.fig
                if last != sc.fig and last not in done:
                    submit(last)
            res = futures[i].result() if pool else _run_scenario(sc.key)
            runs[sc.key] = PaperRun(sc, res, _summarise(sc, res))
            if progress is not None:
                s = runs[sc.key].summary
                progress(
                    f"{sc.key}: {s['status']} at t = {s['t_stop']:.3g} s, "
                    f"integration {s['wall']:.3f} s, {s['nfev']} RHS evaluations"
                )
        wall_runs = time.perf_counter() - t0
        if worker is not None:
            for fig in sorted({r.scenario.fig for r in runs.values()}):
                if fig not in done:
                    submit(fig)
            for fig, png in zip(done, worker.collect(), strict=True):
                files[f"fig{fig}.png"] = png
            files = dict(sorted(files.items(), key=lambda kv: int(kv[0][3:-4])))
    except BaseException:
        if pool is not None:
            for p in list(getattr(pool, "_processes", {}).values()):
                p.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            pool = None
        raise
    finally:
        if pool is not None:
            pool.shutdown()
        if worker is not None:
            worker.close()
    wall_total = time.perf_counter() - t0
    files["REPORT.md"] = render_report(runs, wall_runs, wall_total).encode()
    write_folder(out, files)
    return runs


def _run_scenario(key: str) -> Any:
    """One scenario's run (a top-level function: the paper's process pool maps it)."""
    from .run import run_sim
    from .settings import SimConfig, merge

    sc = next(s for s in SCENARIOS if s.key == key)
    cfg = merge(SimConfig(), {**sc.settings, "plot": False}, source=sc.key)
    return run_sim(cfg, progress=False)


def _pool(n_runs: int) -> Any:
    """A process pool for the runs (fork), or None on one core / for one run."""
    import os

    workers = min(os.cpu_count() or 1, n_runs)
    if workers < 2 or os.environ.get("BHQ_FIGURE_PROCESS", "1") == "0":
        return None
    import concurrent.futures as cf
    import multiprocessing as mp

    try:
        return cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork"))
    except (OSError, ValueError):  # pragma: no cover - no fork here
        return None


# -- figures -----------------------------------------------------------------------------
def _figure(fig_no: int, runs: list[PaperRun]) -> bytes:
    """One figure: the paths in the plane (left), the distance to the path (right, log)
    and, for Figs. 9-10, the torque (below)."""
    import numpy as np

    from .plots import _new_figure, _png

    robust = fig_no >= 9
    fig = _new_figure(12.0, 8.0 if robust else 5.0)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.08, top=0.92, wspace=0.25, hspace=0.3)
    if robust:
        ax_xy = fig.add_subplot(2, 2, 1)
        ax_d = fig.add_subplot(2, 2, 2)
        ax_tau = fig.add_subplot(2, 1, 2)
    else:
        ax_xy = fig.add_subplot(1, 2, 1)
        ax_d = fig.add_subplot(1, 2, 2)
        ax_tau = None
    res0 = runs[0].res
    xs = np.concatenate([r.res.q[:, 0] for r in runs])
    ys = np.concatenate([r.res.q[:, 1] for r in runs])
    cx, cy = 0.5 * (xs.min() + xs.max()), 0.5 * (ys.min() + ys.max())
    half = 0.6 * max(xs.max() - xs.min(), ys.max() - ys.min(), 1.0) + 0.5
    X, Y = np.meshgrid(
        np.linspace(cx - half, cx + half, 241), np.linspace(cy - half, cy + half, 241)
    )
    with np.errstate(all="ignore"):
        F = res0.path.f(np.stack([X, Y], axis=-1))
    if np.isfinite(F).any() and np.nanmin(F) < 0 < np.nanmax(F):
        ax_xy.contour(X, Y, F, levels=[0.0], colors="tab:gray", linestyles="--", linewidths=1.2)
    ax_xy.plot([], [], "--", color="tab:gray", label=f"f = 0: {res0.path.formula}")
    styles = ["-", "--", "-.", ":"]
    for i, r in enumerate(runs):
        res = r.res
        ls = styles[i % len(styles)]
        (ln,) = ax_xy.plot(res.q[:, 0], res.q[:, 1], ls, lw=1.4, label=r.scenario.label)
        if res.status != "ok":
            ax_xy.plot(res.q[-1, 0], res.q[-1, 1], "x", color=ln.get_color(), ms=9, mew=2)
        d = path_distance(res)
        lab = r.scenario.label
        if res.status != "ok":
            lab += f" — {res.status} at t = {res.t_stop:.3g} s"
        ax_d.semilogy(res.t, np.maximum(d, 1e-12), ls, color=ln.get_color(), lw=1.2, label=lab)
        if ax_tau is not None:
            ax_tau.plot(
                res.t, res.tau[:, 0], ls, color=ln.get_color(), lw=0.9, label=f"tau1, {lab}"
            )
            ax_tau.plot(res.t, res.tau[:, 1], ls, color=ln.get_color(), lw=0.9, alpha=0.5)
    ax_xy.plot(res0.q[0, 0], res0.q[0, 1], "o", color="tab:green", ms=7, label="start")
    ax_xy.set_xlim(cx - half, cx + half)
    ax_xy.set_ylim(cy - half, cy + half)
    ax_xy.set_aspect("equal")
    ax_xy.set_xlabel("x (m)")
    ax_xy.set_ylabel("y (m)")
    ax_xy.grid(True, alpha=0.3)
    ax_xy.legend(loc="upper right", fontsize=7)
    ax_d.set_xlabel("t (s)")
    ax_d.set_ylabel("distance to the path (m)")
    ax_d.grid(True, alpha=0.3)
    ax_d.legend(loc="upper right", fontsize=7)
    if ax_tau is not None:
        ax_tau.set_xlabel("t (s)")
        ax_tau.set_ylabel("tau (N m) (tau2 faint)")
        ax_tau.set_ylim(-50, 50)
        ax_tau.grid(True, alpha=0.3)
        ax_tau.legend(loc="upper right", fontsize=7)
    fig.suptitle(f"Fig. {fig_no} (regenerated): {_CLAIMS[fig_no]}", fontsize=9)
    return _png(fig)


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


def render_report(runs: dict[str, PaperRun], wall_runs: float, wall_total: float) -> str:
    """``REPORT.md``: the measured numbers beside the paper's claims."""
    lines = [
        "# BHQ-1 path following: the paper's simulated figures, regenerated",
        "",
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
    for fig in sorted({r.scenario.fig for r in runs.values()}):
        lines += [f"## Fig. {fig}", "", f"Paper: {_CLAIMS[fig]}", ""]
        lines.append(
            "| run | outcome | max distance in window (m) | final distance (m) | max abs τ (N m) "
            "| max abs τ in window | τ total variation: run / window (N m) | integrator | wall (s) "
            "| RHS evals |"
        )
        lines.append("|---|---|---|---|---|---|---|---|---|---|")
        for r in runs.values():
            if r.scenario.fig != fig:
                continue
            s = r.summary
            lines.append(
                f"| {r.scenario.label} | {_outcome(s)} | {_g(s['max_distance_window'])} | "
                f"{_g(s['final_distance'])} | {_g(s['max_abs_tau'])} | {_g(s['max_abs_tau_window'])} | "
                f"{_g(s['tv'])} / {_g(s['tv_window'])} | {s['method']} | {_g(s['wall'], '.3f')} | {s['nfev']} |"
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
            lines += [
                "",
                "Within 60 s the robot does not reach the switch at x = 1: it rolls along the "
                "circle at only R C ≈ 5 mm/s, and the switch is about 2 m of arc away (~400 s). "
                "Fig. 8 therefore shows the circle part only; docs/derivation.md §6 found that a longer "
                "run stalls the adaptive integrator at the switch (f jumps by 1.13 m there) and "
                "then drives ψ toward the singular set of the law: the paper's 'well followed' "
                "could not be confirmed.",
            ]
        lines.append("")
    lines += _verdicts(runs)
    lines += [
        "",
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
        "set-valued implicit Euler (bhq.engine.setvalued: s⁺ = 0 exactly while sliding, no chattering; "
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
        f"Total: {len(runs)} runs in {wall_runs:.1f} s, with figures and report {wall_total:.1f} s.",
        "",
    ]
    return "\n".join(lines)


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
            parts.append(
                f"{r.scenario.label}: "
                + (
                    f"max distance {s['max_distance_window']:.2g} m over [30, 60] s"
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
