"""Monte-Carlo robustness sweeps: sampling, the step check, chunks, outputs.

Sampling (``vary``)
-------------------
``NAME=MEAN:STD``  normal N(MEAN, STD²);  ``NAME=LO..HI``  uniform on [LO, HI];
``NAME=VALUE``  fixed.  Names: every parameter of the model (the plant's: the controller
keeps its nominal values, so a spread is a model error) and the start, ``<q>0`` for every
coordinate (``x0``, ``y0``, ``beta0``, …).  Every name draws from its own stream
``numpy.random.default_rng([seed, crc32(name)])`` and robot i always gets the i-th draw, so
adding a ``--vary`` leaves the other columns unchanged and the result does not depend on
the chunking.  A spread that could give a non-positive value of a positive parameter
(mass, length, inertia) is *rejected* (not clipped): normal with MEAN − 6·STD ≤ 0, or a
range with LO ≤ 0.

Disturbance (``disturbance_amplitude``)
---------------------------------------
d = a sin(ω t) on every input (Eq. 68: a = 5 N m, ω = 1 rad/s for the paper's models);
``amplitude_levels`` evenly spaced levels from LO to HI, robot i gets level i mod levels
(a stratified design: every level has the same number of robots).

Success
-------
A robot *succeeds* when its status is ``ok`` (no divergence, no gimbal lock) and
|e_p(t_end)| ≤ ``success_tol`` · |e_p(0)| (e_p is the task's error: f of the segment
followed, or the distance to a trajectory's reference); a goal's robot when it ends within
the goal's tolerances (``goal_tol``, ``goal_tol_attitude``).  The success rate is given with a Wilson score
interval (95 %).

Distribution
------------
:func:`run_chunk` is a pure top-level function of picklable inputs (a :class:`SweepSpec`
and a tuple of robot indices) returning plain records; a spec carries its model by
built-in name or by the generated module's source text, so a worker needs bhq but never
SymPy.  :func:`run_sweep` maps the chunks over an executor (:mod:`bhq.engine.sweep.executors`:
this process, local processes or a Dask cluster) and keeps the records in memory;
``bhq sweep`` streams them to disk, resumably (:mod:`bhq.engine.sweep.store`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import zlib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from bhq.errors import BhqError

__all__ = [
    "Vary",
    "SweepSpec",
    "parse_vary",
    "parse_amplitudes",
    "vary_names",
    "sample",
    "run_chunk",
    "pilot_indices",
    "distinct_pilots",
    "backend_of",
    "plan",
    "run_sweep",
    "summarize",
    "summary_doc",
    "wilson",
    "render_sweep",
    "build_specs",
    "estimate",
    "default_sweep_dir",
    "COLUMNS",
]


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
    """The names ``vary`` accepts for a model → whether the value must stay positive."""
    out = {p.name: bool(p.positive) for p in model.module.PARAMETERS}
    out.update({f"{q}0": False for q in model.q_names})
    return out


def parse_vary(text: str, model: Any) -> Vary:
    """Parse ``NAME=MEAN:STD`` | ``NAME=LO..HI`` | ``NAME=VALUE`` (see the module docstring).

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
            f"--vary: model {model.name} has no parameter or start {name!r}; valid: {', '.join(names)}"
        )
    positive = names[name]
    what = f"--vary {text}"
    if ".." in val:
        lo_s, _, hi_s = val.partition("..")
        lo, hi = _num(lo_s, what), _num(hi_s, what)
        if lo > hi:
            raise BhqError(f"{what}: range lo = {lo:g} > hi = {hi:g}")
        v = Vary(name, "uniform", lo, hi)
        if positive and lo <= 0:
            raise BhqError(f"{what}: {name} must stay positive; the range starts at {lo:g} <= 0")
    elif ":" in val:
        mu_s, _, sd_s = val.partition(":")
        mu, sd = _num(mu_s, what), _num(sd_s, what)
        if sd < 0:
            raise BhqError(f"{what}: std = {sd:g} < 0")
        v = Vary(name, "normal", mu, sd)
        if positive and mu - 6 * sd <= 0:
            raise BhqError(
                f"{what}: {name} must stay positive but mean - 6 std = {mu - 6 * sd:.3g} <= 0 "
                "(rejected, not clipped); narrow the spread or give a range LO..HI with LO > 0"
            )
    else:
        v = Vary(name, "fixed", _num(val, what))
        if positive and v.a <= 0:
            raise BhqError(f"{what}: {name} must be positive")
    return v


def parse_amplitudes(text: str, levels: int) -> tuple[float, ...]:
    """Disturbance amplitude levels (N m) from ``LO:HI`` / ``LO..HI`` / ``VALUE``."""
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


@dataclass(frozen=True)
class SweepSpec:
    """A sweep of one controller (picklable: what :func:`run_chunk` needs).

    Attributes
    ----------
    cfg : SimConfig
        Path, model, nominal parameters, gains, bounds, t_end.
    controller : str
    model_text : str or None
        The generated module's source for a model that is not built in (a worker execs it;
        no SymPy, no file needed); ``None`` for a built-in model.
    n, seed : int
    dt, dt_reach : float
        The step (RK4, or the SMC's macro step) and the SMC's reaching substep (0: none),
        from :func:`plan`.
    vary : tuple of Vary
    amplitudes : tuple of float
        Disturbance levels (N m).
    q0 : tuple of float
        Start where not varied.
    """

    cfg: Any
    controller: str
    model_text: str | None
    n: int
    seed: int = 1
    dt: float = 0.0
    vary: tuple[Vary, ...] = ()
    amplitudes: tuple[float, ...] = (0.0,)
    q0: tuple[float, ...] = ()
    dt_info: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)
    dt_reach: float = 0.0

    @property
    def key(self) -> str:
        """Identifies what a worker must build (model, controller, settings)."""
        text = repr((self.cfg, self.controller)) + (self.model_text or "")
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# One loop per process and spec: building it loads the path and the model.
_LOOPS: dict[str, Any] = {}


def _model(spec: SweepSpec) -> Any:
    from bhq.engine.model.load import load_model, model_from_text

    if spec.model_text is None:
        return load_model(spec.cfg.model)
    return model_from_text(spec.model_text, spec.cfg.model)


def _loop(spec: SweepSpec) -> Any:
    from dataclasses import replace as dc_replace

    from bhq.engine.run.simulate import build

    lp = _LOOPS.get(spec.key)
    if lp is None:
        b = build(
            dc_replace(spec.cfg, controller=spec.controller), model=_model(spec), command="sweep"
        )
        lp = _LOOPS[spec.key] = b.loop
    return lp


def sample(spec: SweepSpec, indices: Any = None) -> dict[str, Any]:
    """The sampled values of robots ``indices`` (default all): arrays by name.

    Keys: ``index``, every parameter of the model, ``amplitude`` and ``<q>0``.  The draws of
    robot i do not depend on which other robots are sampled (see the module docstring).
    """
    lp = _loop(spec)
    m = lp.model
    idx = np.arange(spec.n) if indices is None else np.asarray(indices, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= spec.n):
        raise BhqError(f"robot indices must lie in [0, {spec.n})")
    m_needed = int(idx.max()) + 1 if idx.size else 0
    base = dict(zip(m.parameter_names, lp.pp.tolist(), strict=True))
    base.update({f"{q}0": v for q, v in zip(m.q_names, spec.q0, strict=True)})
    by_name = {v.name: v for v in spec.vary}
    out: dict[str, Any] = {"index": idx}
    for name in base:
        v = by_name.get(name)
        if v is None or v.kind == "fixed":
            out[name] = np.full(idx.size, base[name] if v is None else v.a)
            continue
        rng = np.random.default_rng([spec.seed, zlib.crc32(name.encode())])
        if v.kind == "normal":
            draws = v.a + v.b * rng.standard_normal(m_needed)
        else:
            draws = v.a + (v.b - v.a) * rng.random(m_needed)
        out[name] = draws[idx]
    amps = np.asarray(spec.amplitudes, dtype=float)
    out["amplitude"] = amps[idx % amps.size]
    return out


def _robots(spec: SweepSpec, s: dict[str, Any]) -> Any:
    from bhq.engine.integrate.robots import Robots

    lp = _loop(spec)
    m = lp.model
    pp = np.stack([s[n] for n in m.parameter_names], axis=-1)
    q0 = np.stack([s[f"{q}0"] for q in m.q_names], axis=-1)
    y0 = np.stack([lp.initial_state(q, None) for q in q0]) if q0.size else np.zeros((0, lp.n_y))
    return Robots(pp, y0, np.asarray(s["amplitude"], dtype=float), spec.cfg.omega)


def _bounds(cfg: Any) -> Any:
    from bhq.engine.integrate.robots import Bounds

    return Bounds(cfg.accel_max, cfg.v_max, cfg.tau_max)


#: Columns of runs.csv after the sampled values.
COLUMNS = ("e_p0", "final_abs_e_p", "rms_e_p", "max_abs_tau", "t_stop", "status", "success")


def run_chunk(spec: SweepSpec, indices: Any) -> list[dict[str, Any]]:
    """Simulate the robots ``indices`` of ``spec``; one record (dict) per robot.

    A pure function of picklable inputs, so any executor can map it.  Records hold the
    sampled values, ``e_p0``, ``final_abs_e_p``, ``rms_e_p``, ``max_abs_tau`` (NaN for the
    kinematic loop), ``t_stop``, ``status`` and ``success``.
    """
    from bhq.engine.integrate.batch import integrate
    from bhq.engine.integrate.stop import STATUS_NAMES

    if spec.dt <= 0:
        raise BhqError("run_chunk needs spec.dt > 0 (use plan() to choose the step)")
    s = sample(spec, indices)
    res = integrate(
        _loop(spec), _robots(spec, s), spec.cfg.t_end, spec.dt, _bounds(spec.cfg),
        dt_reach=spec.dt_reach if spec.dt_reach > 0 else None, backend=backend_of(spec),
    )  # fmt: skip
    names = [k for k in s if k != "index"]
    tol = spec.cfg.success_tol
    task_cols = _task_columns(_loop(spec).task, res)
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


def _task_columns(task: Any, res: Any) -> dict[str, Any]:
    """Per-robot columns a task adds to runs.csv, and its success rule where it has its own.

    A path made of pieces: ``segment_final`` (index reached); a goal: the final attitude
    error, and success = within the goal's position and attitude tolerances.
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


def backend_of(spec: SweepSpec) -> str:
    """The backend a sweep's chunks and step check run on (:func:`bhq.engine.integrate.compiled.resolve`:
    ``auto`` is numba where it is installed and the loop is one the compiled drivers take)."""
    from bhq.engine.integrate.compiled import resolve, supported

    b = resolve(spec.cfg.backend, batch=True)
    return b if b == "numpy" or supported(_loop(spec)) else "numpy"


def pilot_indices(spec: SweepSpec, size: int = 8) -> list[int]:
    """Robots of the accuracy check: the first ``size`` and the extremes of every sampled
    quantity (largest amplitude, smallest and largest of every varied value)."""
    s = sample(spec)
    idx = set(range(min(size, spec.n)))
    for name, col in s.items():
        if name != "index" and col.size and np.ptp(col) > 0:
            idx.add(int(np.argmin(col)))
            idx.add(int(np.argmax(col)))
    return sorted(idx)


def distinct_pilots(spec: SweepSpec, indices: list[int]) -> list[int]:
    """The pilot robots that differ: of robots with equal sampled values (plant, start,
    amplitude) the first only — identical robots have identical runs (the arithmetic is
    row-wise), so checking the step on one of them checks it on all."""
    s = sample(spec, indices)
    cols = [np.asarray(v, dtype=float) for k, v in s.items() if k != "index"]
    table = np.stack(cols, axis=-1) if cols else np.zeros((len(indices), 0))
    _, first = np.unique(table, axis=0, return_index=True)
    return [indices[i] for i in sorted(first)]


def plan(spec: SweepSpec) -> SweepSpec:
    """``spec`` with ``dt`` (and for the SMC ``dt_reach``) chosen by step doubling on the
    distinct pilot robots (:func:`pilot_indices`, :func:`distinct_pilots`;
    :func:`bhq.engine.integrate.batch.choose_dt`), on the sweep's backend."""
    from bhq.engine.integrate.batch import choose_dt

    cfg = spec.cfg
    pilots = distinct_pilots(spec, pilot_indices(spec))
    s = sample(spec, pilots)
    backend = backend_of(spec)
    dt, info = choose_dt(
        _loop(spec), _robots(spec, s), cfg.t_end, tol=cfg.tol, smc_tol=cfg.smc_tol,
        smc_rtol=cfg.smc_rtol, bounds=_bounds(cfg), backend=backend,
        threads=os.cpu_count() or 1,  # the pilots run before the chunks: every core is free
    )  # fmt: skip
    info["backend"] = backend
    info["pilots"] = pilots
    return replace(spec, dt=dt, dt_info=info, dt_reach=float(info.get("dt_reach", 0.0)))


def run_sweep(
    specs: list[SweepSpec],
    *,
    workers: int | None = None,
    chunk_size: int | None = None,
    progress: Any = None,
    scheduler: str | None = None,
    on_error: Any = None,
) -> list[dict[str, Any]]:
    """Run every robot of every (planned) spec; records sorted by (spec order, index), in
    memory (``bhq sweep`` streams them to disk instead: :mod:`bhq.engine.sweep.store`).

    ``workers`` processes (default: the machine's cores; 1 runs in this process), or the
    Dask cluster ``scheduler`` (:mod:`bhq.engine.sweep.executors`), map :func:`run_chunk` over
    chunks of ``chunk_size`` robots (default n / workers, at most 2500).  ``progress(k)`` is
    called with the number of robots of each finished chunk; a chunk that raises gives
    records of status ``error`` and ``on_error(controller, lo, hi, message)``.  On an
    interrupt the worker processes are ended before the exception goes on.
    """
    from bhq.engine.sweep.executors import default_chunk, open_executor
    from bhq.engine.sweep.store import chunk_records, error_records

    results: dict[tuple[int, int], list[dict[str, Any]]] = {}
    with open_executor(scheduler, workers) as ex:
        tasks = [
            (k, i, min(s.n, i + (chunk_size or default_chunk(s.n, ex.slots))))
            for k, s in enumerate(specs)
            for i in range(0, s.n, chunk_size or default_chunk(s.n, ex.slots))
        ]
        for item in ex.map(chunk_records, specs, tasks):
            if item is None:
                continue
            (k, lo, hi), value, failure = item
            recs, err = value if value is not None else (error_records(specs[k], lo, hi), failure)
            if err and on_error is not None:
                on_error(specs[k].controller, lo, hi, err)
            results[(k, lo)] = recs
            if progress is not None:
                progress(hi - lo)
    return [r for key in sorted(results) for r in results[key]]


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a proportion k/n (95 % for the default z)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # k = 0 and k = n have exact end points (round-off would give 1e-17 off).
    return (0.0 if k == 0 else max(0.0, c - h), 1.0 if k == n else min(1.0, c + h))


def summary_doc(
    specs: list[SweepSpec],
    tallies: list[Any],
    quants: list[dict[str, float] | None],
    errors: list[dict[str, Any]] = (),  # type: ignore[assignment]
) -> dict[str, Any]:
    """summary.json's content from the per-controller counts
    (:class:`bhq.engine.sweep.statistics.Tally`) and quantiles of final |e_p| over the ``ok``
    robots: per controller success rate (Wilson 95 %), per-amplitude rates, status counts,
    the step; the failed chunks; the sweep's identity (what ``--resume`` compares)."""
    from bhq.engine.sweep.store import identity, identity_id

    s0 = specs[0]
    out: dict[str, Any] = {
        "success_definition": (
            "status ok (no divergence, no gimbal lock) and |e_p(t_end)| <= "
            f"{s0.cfg.success_tol:g} * |e_p(0)|"
        ),
        "confidence_interval": "Wilson score interval, 95 %",
        "n": s0.n,
        "seed": s0.seed,
        "t_end": s0.cfg.t_end,
        "path": s0.cfg.path,
        "trajectory": getattr(s0.cfg, "trajectory", None),
        "goal": getattr(s0.cfg, "goal", None),
        "model": s0.cfg.model,
        "vary": [asdict(v) for v in s0.vary],
        "amplitudes": list(s0.amplitudes),
        "controllers": {},
    }
    for spec, t, qs in zip(specs, tallies, quants, strict=True):
        c = spec.controller
        n, k = t.n, t.success
        lo, hi = wilson(k, n)
        per_amp = []
        for j, a in enumerate(spec.amplitudes):
            na, ka = int(t.level_n[j]), int(t.level_success[j])
            la, ha = wilson(ka, na)
            per_amp.append({"amplitude": a, "n": na, "success": ka,
                            "rate": ka / na if na else None, "ci95": [la, ha]})  # fmt: skip
        out["controllers"][c] = {
            "n": n,
            "success": k,
            "success_rate": k / n if n else None,
            "success_rate_ci95": [lo, hi],
            "status_counts": dict(t.statuses),
            "final_abs_e_p_quantiles_ok": qs,
            "by_amplitude": per_amp,
            "dt": spec.dt,
            "backend": spec.dt_info.get("backend", backend_of(spec)),
            "dt_reach": spec.dt_reach if c == "smc" else None,
            "boundary_layer": spec.cfg.boundary_layer if c == "smc" else None,
            "dt_check": spec.dt_info,
        }
    out["errors"] = list(errors)
    ident = identity(specs)
    out["sweep_id"] = identity_id(ident)
    out["identity"] = ident
    return out


def _arrays(records: list[dict[str, Any]], c: str) -> tuple[np.ndarray, ...]:
    rs = [r for r in records if r["controller"] == c]
    return (
        np.array([r["index"] for r in rs], dtype=np.int64),
        np.array([r["status"] for r in rs], dtype=str),
        np.array([r["success"] for r in rs], dtype=bool),
        np.array([r["final_abs_e_p"] for r in rs], dtype=float),
    )


def _tallies(records: list[dict[str, Any]], specs: list[SweepSpec]) -> tuple[list, list]:
    from bhq.engine.sweep.statistics import QUANTILES, Tally, quantiles

    tallies, quants = [], []
    for spec in specs:
        idx, st, su, e = _arrays(records, spec.controller)
        t = Tally(len(spec.amplitudes))
        t.add(idx, st, su, e)
        ok = e[st == "ok"]
        if t.ok_nan:
            q = {str(x): float("nan") for x in QUANTILES}
        else:
            q = quantiles(lambda ok=ok: [ok], t.ok, QUANTILES)
        tallies.append(t)
        quants.append(q)
    return tallies, quants


def summarize(records: list[dict[str, Any]], specs: list[SweepSpec]) -> dict[str, Any]:
    """summary.json's content from records in memory (:func:`summary_doc`)."""
    tallies, quants = _tallies(records, specs)
    return summary_doc(specs, tallies, quants)


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def render_sweep(
    records: list[dict[str, Any]], specs: list[SweepSpec], plot: bool = True
) -> dict[str, bytes]:
    """runs.csv, summary.json and (if ``plot``) the two figures, by file name, from records
    in memory (``bhq sweep`` streams the same files: :func:`bhq.engine.sweep.store.assemble`)."""
    cols = list(records[0]) if records else ["index", "controller", *COLUMNS]
    lines = [",".join(cols)] + [",".join(_fmt(r[c]) for c in cols) for r in records]
    tallies, quants = _tallies(records, specs)
    summary = summary_doc(specs, tallies, quants)
    files = {
        "runs.csv": ("\n".join(lines) + "\n").encode(),
        "summary.json": (json.dumps(summary, indent=2) + "\n").encode(),
    }
    if plot:
        from bhq.engine.figures.plots import sweep_bins, sweep_figures
        from bhq.engine.sweep.statistics import histogram

        edges, log = sweep_bins(tallies, quants)
        hist = {s.controller: histogram([_arrays(records, s.controller)[3]], edges) for s in specs}
        files.update(sweep_figures(records, summary, hist=(edges, log, hist)))
    return files


def build_specs(cfg: Any, controllers: tuple[str, ...]) -> list[SweepSpec]:
    """Validate the sweep settings and build one (unplanned) spec per controller."""
    from bhq.engine.integrate.compiled import resolve
    from bhq.engine.model.load import load_model
    from bhq.engine.run.simulate import controller_of

    resolve(cfg.backend, batch=True)  # numba asked for but not installed: one line, now
    model = load_model(cfg.model)
    n = cfg.n
    if isinstance(n, bool) or not isinstance(n, int) or n <= 0:
        raise BhqError(f"--n must be a positive integer, got {n!r}")
    if not controllers:
        controllers = (controller_of(cfg, model),)
    for c in controllers:
        if c not in model.controllers:
            raise BhqError(
                f"unknown controller {c!r} for model {model.name}; valid: {', '.join(model.controllers)}"
            )
    parsed = tuple(parse_vary(v, model) for v in cfg.vary)
    names = [v.name for v in parsed]
    dup = {x for x in names if names.count(x) > 1}
    if dup:
        raise BhqError(f"--vary given twice for {', '.join(sorted(dup))}")
    amps = parse_amplitudes(cfg.disturbance_amplitude, cfg.amplitude_levels)
    q0 = tuple(cfg.q0) if cfg.q0 is not None else model.default_q0()
    if len(q0) != model.n_q:
        raise BhqError(
            f"q0 must have {model.n_q} values ({', '.join(model.q_names)}), got {len(q0)}"
        )
    text = None
    if model.origin != "built-in":
        text = Path(model.module.__file__).read_text(encoding="utf-8")
    specs = [
        SweepSpec(cfg, c, text, n, cfg.seed, 0.0, parsed, amps, tuple(map(float, q0)))
        for c in dict.fromkeys(controllers)
    ]
    _loop(specs[0])  # fail now (not in a worker) on an unknown path or a bad start
    return specs


def estimate(specs: list[SweepSpec], budget: float) -> dict[str, float]:
    """The sweep's cost before any work: robot-seconds and the memory of the records.

    Raises
    ------
    BhqError
        More robot-seconds than ``budget`` (one line naming the limit and how to raise it).
    """
    robot_s = sum(s.n * s.cfg.t_end for s in specs)
    records_mb = sum(s.n for s in specs) * 600 / 1e6  # one record ≈ 600 bytes in memory
    if robot_s > budget:
        raise BhqError(
            f"the sweep is {robot_s:.3g} robot-seconds ({len(specs)} controller(s) x n x t_end), "
            f"more than --budget {budget:.3g} (about {budget / 2e4:.0f} s of work on 2 cores, "
            f"{records_mb:.0f} MB of records); raise --budget to run it"
        )
    return {"robot_seconds": robot_s, "records_mb": records_mb}


def default_sweep_dir(cfg: Any, specs: list[SweepSpec], root: str | Path = "out") -> Path:
    """``<root>/sweep-<path>-<controllers>-<hash>``: a hash of the whole configuration."""
    from bhq.engine.run.folders import path_slug
    from bhq.engine.sweep.store import EXECUTION_SETTINGS

    # How or where a sweep runs does not name it: --resume, --workers or --scheduler
    # must find the same folder.
    kept = replace(cfg, **{k: getattr(type(cfg)(), k) for k in EXECUTION_SETTINGS if k != "out"})
    key = repr(kept) + "|" + ",".join(s.controller for s in specs)
    h = hashlib.sha256(key.encode()).hexdigest()[:8]
    ctrls = "-".join(s.controller for s in specs)
    traj, goal = getattr(cfg, "trajectory", None), getattr(cfg, "goal", None)
    what = (
        f"trajectory-{path_slug(traj)}" if traj is not None
        else f"goal-{path_slug(goal)}" if goal is not None
        else path_slug(cfg.path)
    )  # fmt: skip
    return Path(root) / f"sweep-{what}-{ctrls}-{h}"
