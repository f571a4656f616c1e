"""The cost of a floor of finite friction (``--friction``), beside the same run without it.

Rows (name, value, unit, note) of :func:`bench_friction`, all a 60 s ``bhq1`` parabola run
with the pendulum controller (the model's defaults, C = 1 rad/s), best of 3 of the
integration time, measured in this run:

1. the baseline: no friction (it always rolls);
2. ``--friction 2`` (above the run's largest μ_req, 0.77: it never slips; the onset of slip is
   checked on every step): target ≤ 1.2× the baseline;
3. ``--friction 0.05`` (it slips at the start: the slip events are in the note; the sliding
   phases are time-stepped at 1e-4 s): the issue's target is ≤ 2× the baseline for a run that
   slips 10 times;
4. stick-slip: an open-loop motor pulse, 0.1 (tanh 40(t − 0.1) − tanh 40(t − 0.4)) N m, 2 s on
   a level floor of μ = 0.05, after which the swinging pendulum needs μ_req ≈ μ again and again
   (13 slips, 1.5 s of the 2 s slipping), against the same run without friction.

Run alone: ``python bench/bench_friction.py``.
"""

from __future__ import annotations

import math

T_END = 60.0


PULSE = "0.1*(tanh(40*(t-0.1)) - tanh(40*(t-0.4))), 0"


def _best(repeat: int = 3, **kw):
    """Best of ``repeat``: (integration time, result)."""
    from bhq.engine import SimConfig, run_sim

    best, res = math.inf, None
    kw = {"path": "parabola", "t_end": T_END, **kw}
    for _ in range(repeat):
        r = run_sim(SimConfig(model="bhq1", **kw))
        if r.status != "ok":
            raise RuntimeError(f"bhq1 run: {r.message}")
        if r.wall_time < best:
            best, res = r.wall_time, r
    return best, res


def bench_friction() -> list[tuple[str, float, str, str]]:
    """The rows of this benchmark: (name, value, unit, note)."""
    t0, r0 = _best()
    rows = [(f"bhq1 parabola {T_END:g} s, no friction (baseline)", t0, "s",
             f"{r0.nfev} RHS evaluations; max mu_req {r0.metrics['max_mu_req']:.2f}")]  # fmt: skip
    for mu, target in ((2.0, 1.2), (0.05, 2.0)):
        t, r = _best(friction=mu)
        m = r.metrics
        rows.append((f"  --friction {mu:g}", t, "s",
                     f"{t / t0:.2f}x the baseline (target ≤ {target:g}x); {m['slip_events']} "
                     f"slips, {m['time_slipping']:.3f} s slipping"))  # fmt: skip
    pulse = {"controller": "open-loop", "inputs": PULSE, "t_end": 2.0}
    t1, _ = _best(**pulse)
    t2, r2 = _best(**pulse, friction=0.05)
    m = r2.metrics
    rows.append(("stick-slip: open-loop pulse 2 s, --friction 0.05", t2, "s",
                 f"{t2 / t1:.1f}x the same run without friction ({t1:.3f} s); "
                 f"{m['slip_events']} slips, {m['time_slipping']:.2f} s slipping"))  # fmt: skip
    return rows


if __name__ == "__main__":
    for row in bench_friction():
        print(row)
