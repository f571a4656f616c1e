"""``make bench``: the three tracking problems against path following (issue "three tracking problems").

Rows: the integration time (``metrics.json``'s ``wall_time_integration``, median of 5 runs in
this process) of a 60 s trajectory-tracking run (PD, model ball, the built-in circle
reference) beside a 60 s path-following run (PD, ball, the circle path: the baseline,
measured in the same run), and of one point stabilisation to a position and an attitude
(PD, ball, from the default start) beside a path-following run of the same length.  The
ratio is the note; a tracking loop integrates a larger generated function (the damped
inverse of J and its derivative) and the goal run restarts the solver at each plan's end.
"""

from __future__ import annotations

import statistics

from bhq.engine.config import SimConfig, merge
from bhq.engine.run.simulate import run_sim

GOAL = "0.5,0.5,30,20,90"


def _wall(repeat: int = 5, **kw) -> tuple[float, dict]:
    cfg = merge(SimConfig(), {"plot": False, **kw})
    walls, res = [], None
    for _ in range(repeat):
        res = run_sim(cfg)
        if res.status != "ok":
            raise RuntimeError(f"{kw}: {res.status}: {res.message}")
        walls.append(res.metrics["wall_time_integration"])
    return statistics.median(walls), res.metrics


def bench_tracking() -> list[tuple[str, float, str, str]]:
    base60, mb = _wall(path="circle", controller="pd", t_end=60)
    traj60, mt = _wall(trajectory="circle", controller="pd", t_end=60)
    goal_t = 150.0
    goal, mg = _wall(goal=GOAL, controller="pd", t_end=goal_t)
    base_g, _ = _wall(path="circle", controller="pd", t_end=goal_t)
    return [
        (f"path following, PD, circle, 60 s ({mb['rhs_evaluations']} RHS)", base60, "s",
         "baseline"),
        (f"trajectory tracking, PD, circle reference, 60 s ({mt['rhs_evaluations']} RHS)", traj60,
         "s", f"{traj60 / base60:.2f}x the path run"),
        (f"path following, PD, circle, {goal_t:g} s", base_g, "s", "baseline"),
        (f"point stabilisation '{GOAL}', PD, {goal_t:g} s ({mg['rhs_evaluations']} RHS, "
         f"{len(mg['plans'])} plan)", goal, "s", f"{goal / base_g:.2f}x the path run"),
    ]  # fmt: skip


if __name__ == "__main__":
    for row in bench_tracking():
        print(row)
