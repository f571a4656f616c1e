"""summary.json: per controller the success rate with its Wilson interval, the rates per
disturbance amplitude and per bin of every varied quantity, the status counts and the
failure causes, the quantiles of final |e_p| and the step.

The success rate k/n is given with a Wilson score interval (95 %, :func:`wilson`).  The
counts come from :class:`bhq.engine.sweep.statistics.Tally` (records in memory,
:func:`tallies`, or chunk files read one at a time, :func:`bhq.engine.sweep.store.assemble`):
both give the same document (:func:`summary_doc`).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

import numpy as np

from bhq.engine.sweep.identity import identity, identity_id
from bhq.engine.sweep.specs import SweepSpec, backend_of, set_valued
from bhq.engine.sweep.statistics import NOT_CONVERGED, QUANTILES, Tally, quantiles

__all__ = [
    "wilson",
    "causes_of",
    "causes_text",
    "summary_doc",
    "record_arrays",
    "tallies",
    "summarize",
]


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a proportion k/n.

    With p = k/n: centre (p + z²/2n) / (1 + z²/n), half-width
    z √(p(1 − p)/n + z²/4n²) / (1 + z²/n).

    Parameters
    ----------
    k, n : int
        Successes and trials.
    z : float
        The normal quantile (95 % for the default).

    Returns
    -------
    tuple of float
        (lo, hi) within [0, 1]; (0, 1) for n = 0.
    """
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # k = 0 and k = n have exact end points (round-off would give 1e-17 off).
    return (0.0 if k == 0 else max(0.0, c - h), 1.0 if k == n else min(1.0, c + h))


def _by_amplitude(spec: SweepSpec, t: Tally) -> list[dict[str, Any]]:
    per_amp = []
    for j, a in enumerate(spec.amplitudes):
        na, ka = int(t.level_n[j]), int(t.level_success[j])
        la, ha = wilson(ka, na)
        per_amp.append({"amplitude": a, "n": na, "success": ka,
                        "rate": ka / na if na else None, "ci95": [la, ha]})  # fmt: skip
    return per_amp


def causes_of(t: Tally) -> dict[str, int]:
    """Why the robots that failed failed: each stopping status, and :data:`NOT_CONVERGED`
    for those that ran to t_end without success; most frequent first.

    Parameters
    ----------
    t : Tally
        A controller's counts.

    Returns
    -------
    dict of str to int
        Cause → robots (causes of no robot left out).
    """
    out = {s: c for s, c in t.statuses.items() if s != "ok" and c}
    if t.ok - t.success:
        out[NOT_CONVERGED] = t.ok - t.success
    return dict(sorted(out.items(), key=lambda kv: (-kv[1], kv[0])))


def causes_text(causes: dict[str, int]) -> str:
    """``"2 diverged, 1 not_converged"`` (empty for no failure).

    Parameters
    ----------
    causes : dict of str to int
        :func:`causes_of`.

    Returns
    -------
    str
        The counts and causes, in their order.
    """
    return ", ".join(f"{n} {c}" for c, n in causes.items())


def _by_vary(t: Tally) -> dict[str, Any]:
    """Per varied quantity its bins (:meth:`bhq.engine.sweep.statistics.Binned.table`) with
    each bin's success rate and Wilson interval."""
    if t.by_vary is None:
        return {}
    out = {}
    for name in t.by_vary.edges:
        tab = t.by_vary.table(name)
        tab["rate"] = [k / n if n else None for k, n in zip(tab["success"], tab["n"], strict=True)]
        tab["ci95"] = [list(wilson(k, n)) for k, n in zip(tab["success"], tab["n"], strict=True)]
        out[name] = tab
    return out


def _controller(spec: SweepSpec, t: Tally, qs: dict[str, float] | None) -> dict[str, Any]:
    """One controller's entry of summary.json."""
    n, k = t.n, t.success
    lo, hi = wilson(k, n)
    sv = set_valued(spec)
    return {
        "n": n,
        "success": k,
        "success_rate": k / n if n else None,
        "success_rate_ci95": [lo, hi],
        "status_counts": dict(t.statuses),
        "failure_causes": causes_of(t),
        "final_abs_e_p_quantiles_ok": qs,
        "by_amplitude": _by_amplitude(spec, t),
        "by_vary": _by_vary(t),
        "dt": spec.dt,
        "backend": spec.dt_info.get("backend", backend_of(spec)),
        "dt_reach": spec.dt_reach if sv else None,
        "boundary_layer": spec.cfg.boundary_layer if sv else None,
        "dt_check": spec.dt_info,
    }


def summary_doc(
    specs: list[SweepSpec],
    tallies: list[Tally],
    quants: list[dict[str, float] | None],
    errors: list[dict[str, Any]] = (),  # type: ignore[assignment]
) -> dict[str, Any]:
    """summary.json's content.

    Parameters
    ----------
    specs : list of SweepSpec
        The planned sweep, one spec per controller.
    tallies : list of Tally
        Per controller the counts (:class:`bhq.engine.sweep.statistics.Tally`).
    quants : list of dict or None
        Per controller the quantiles of final |e_p| over the ``ok`` robots.
    errors : list of dict
        The failed chunks (controller, robots, error).

    Returns
    -------
    dict
        The success definition, the sweep's settings, per controller its entry (success
        rate with its Wilson 95 % interval, per-amplitude rates, status counts, failure
        causes, per varied quantity the success in bins of its value, the step), the failed
        chunks, and the sweep's identity (what ``--resume`` compares).
    """
    s0 = specs[0]
    out: dict[str, Any] = {
        "success_definition": (
            "status ok (no divergence, no gimbal lock, no lift-off) and |e_p(t_end)| <= "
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
        out["controllers"][spec.controller] = _controller(spec, t, qs)
    out["errors"] = list(errors)
    ident = identity(specs)
    out["sweep_id"] = identity_id(ident)
    out["identity"] = ident
    return out


def record_arrays(records: list[dict[str, Any]], c: str) -> tuple[np.ndarray, ...]:
    """One controller's columns of records in memory.

    Parameters
    ----------
    records : list of dict
        A sweep's records (:func:`bhq.engine.sweep.chunks.run_chunk`).
    c : str
        The controller.

    Returns
    -------
    tuple of numpy.ndarray
        ``index``, ``status``, ``success`` and ``final_abs_e_p`` of its robots.
    """
    rs = [r for r in records if r["controller"] == c]
    return (
        np.array([r["index"] for r in rs], dtype=np.int64),
        np.array([r["status"] for r in rs], dtype=str),
        np.array([r["success"] for r in rs], dtype=bool),
        np.array([r["final_abs_e_p"] for r in rs], dtype=float),
    )


def tallies(
    records: list[dict[str, Any]], specs: list[SweepSpec]
) -> tuple[list[Tally], list[dict[str, float] | None]]:
    """The counts and quantiles of :func:`summary_doc` from records in memory.

    Parameters
    ----------
    records : list of dict
        A sweep's records.
    specs : list of SweepSpec
        The sweep, one spec per controller.

    Returns
    -------
    tallies : list of Tally
        Per controller.
    quants : list of dict or None
        Per controller the quantiles of final |e_p| over the ``ok`` robots (NaN for each
        if one of them is NaN; ``None`` if there is none).
    """
    out_t, out_q = [], []
    for spec in specs:
        idx, st, su, e = record_arrays(records, spec.controller)
        t = Tally(len(spec.amplitudes), spec)
        t.add(idx, st, su, e)
        ok = e[st == "ok"]
        if t.ok_nan:
            q = {str(x): float("nan") for x in QUANTILES}
        else:
            q = quantiles(lambda ok=ok: [ok], t.ok, QUANTILES)
        out_t.append(t)
        out_q.append(q)
    return out_t, out_q


def summarize(records: list[dict[str, Any]], specs: list[SweepSpec]) -> dict[str, Any]:
    """summary.json's content from records in memory.

    Parameters
    ----------
    records : list of dict
        A sweep's records.
    specs : list of SweepSpec
        The planned sweep.

    Returns
    -------
    dict
        :func:`summary_doc`.
    """
    t, q = tallies(records, specs)
    return summary_doc(specs, t, q)
