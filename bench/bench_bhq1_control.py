"""Speed of the pendulum controller on ``bhq1`` and of the animation, beside their baselines.

Rows (name, value, unit, note) of :func:`bench_bhq1_control`:

1. a 60 s path-following run (``bhq1``, parabola, C = 1 rad/s, pendulum controller, the
   engine's defaults: LSODA, rtol 1e-8, atol 1e-10): integration time (best of 3), RHS
   evaluations, RHS rate; target ≤ 1 s;
2. baselines in the same run: the same loop under DOP853 (the engine's integrator for smooth
   loops) and the paper's C = 0.05 rad/s (the default ``bhq sim --model bhq1 --path parabola``);
   one ``rhs_pendulum_1`` call against one ``plant_1`` call (what the controller adds);
3. the animation of that run's folder (``bhq animate``'s library call, 200 frames):
   render time in total and per frame; target ≤ 15 s for a 60 s run;
4. its baseline: matplotlib's own ``PillowWriter.grab_frame`` (a full ``savefig`` per frame,
   Pillow's median-cut quantisation at save), timed on 20 frames of the same scene, per frame.

Run alone: ``python bench/bench_bhq1_control.py``.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
T_END = 60.0
C_FAST = 1.0
TARGET_RUN, TARGET_ANIM = 1.0, 15.0


def _run(repeat: int = 3, **kw):
    """Best of ``repeat`` of a 60 s bhq1 parabola run: (integration time, result)."""
    from bhq.engine import SimConfig, run_sim
    from bhq.engine.config import merge

    cfg = merge(SimConfig(), dict(model="bhq1", path="parabola", t_end=T_END, **kw))
    best, res = math.inf, None
    for _ in range(repeat):
        r = run_sim(cfg)
        if r.status not in ("ok", "not_converged"):
            raise RuntimeError(f"bhq1 run: {r.message}")
        if r.wall_time < best:
            best, res = r.wall_time, r
    return best, res


def _call_times() -> tuple[float, float]:
    """µs per call of rhs_pendulum_1 and of plant_1 at one state (best of 5 × 2000)."""
    import bhq.generated.bhq1 as g
    import bhq.generated.paths as P

    p = g.parameters().tolist()
    y = [3.1, 2.9, 0.1, 0.5, 0.2, 0.4, -0.1, 0.1, 1.0, 0.05, 0.9, 0.1, 0.01]
    fv, d = list(P.parabola_1(y[:2])), [0.0, 0.0]
    gains = [1.0, 1.0, 0.75, 3.0, 40.0, 0.5, math.pi / 3, 1.0]
    n = 2000
    t_c = min(timeit.repeat(lambda: g.rhs_pendulum_1(y, fv, d, gains, p, p), number=n, repeat=5))
    t_p = min(timeit.repeat(lambda: g.plant_1(y[:12], [0.1, 0.1], d, p), number=n, repeat=5))
    return 1e6 * t_c / n, 1e6 * t_p / n


def _plain_pillow_per_frame(folder: Path, frames: int = 20) -> float:
    """Seconds per frame with matplotlib's own PillowWriter (full redraw, quantised at save)."""
    from matplotlib.animation import PillowWriter

    from bhq.engine.figures.animation import _Scene, frame_indices, load_run

    run = load_run(folder)
    scene = _Scene(run)
    for art in scene.dynamic:
        art.set_animated(False)  # drawn by savefig with the rest
    with tempfile.TemporaryDirectory() as d:
        w = PillowWriter(fps=12)
        t0 = time.perf_counter()
        w.setup(scene.fig, str(Path(d) / "plain.gif"), dpi=80)
        for i in frame_indices(run.n, frames):
            scene.draw(int(i))
            w.grab_frame()
        w.finish()
        return (time.perf_counter() - t0) / frames


def bench_bhq1_control() -> list[tuple[str, float, str, str]]:
    """The rows of this benchmark: (name, value, unit, note)."""
    from bhq.engine.figures.animation import animate_run
    from bhq.engine.run.folders import write_run

    rows: list[tuple[str, float, str, str]] = []
    t_run, res = _run(C=C_FAST)
    n = res.nfev
    rows.append((f"bhq1 parabola {T_END:g} s, pendulum controller, C = {C_FAST:g} (LSODA)", t_run,
                 "s", f"target ≤ {TARGET_RUN:g} s ({t_run / TARGET_RUN:.2f} of it), best of 3, "
                 f"status {res.status}"))  # fmt: skip
    rows.append(("  RHS evaluations", float(n), "", f"{res.n_steps} steps"))
    rows.append(("  RHS rate", n / t_run, "1/s", f"{1e6 * t_run / n:.1f} µs each with the solver"))
    t_dop, r_dop = _run(repeat=1, C=C_FAST, method="DOP853")
    rows.append(("  the same run under DOP853 (baseline)", t_dop, "s",
                 f"{r_dop.nfev} RHS evaluations; LSODA is {t_dop / t_run:.1f}x faster"))  # fmt: skip
    t_slow, r_slow = _run(repeat=1)
    rows.append(("  the default run, C = 0.05 rad/s (bhq sim --model bhq1 --path parabola)",
                 t_slow, "s", f"status {r_slow.status} at 60 s (converges by ~600 s)"))  # fmt: skip
    us_c, us_p = _call_times()
    rows.append(("  one rhs_pendulum_1 call", us_c, "µs", f"plant_1 alone {us_p:.1f} µs "
                 f"(the controller adds {us_c / us_p - 1:.0%})"))  # fmt: skip

    with tempfile.TemporaryDirectory() as d:
        folder = Path(d) / "run"
        write_run(res, folder, plot=False)
        info = animate_run(folder, mp4=False)
        per = info["frame_seconds"] / info["frames"]
        rows.append((f"animation of the {T_END:g} s run ({info['frames']} frames, "
                     f"{info['size'][0]}x{info['size'][1]})", info["seconds"], "s",
                     f"target ≤ {TARGET_ANIM:g} s ({info['seconds'] / TARGET_ANIM:.2f} of it), "
                     "bhq animate's library call"))  # fmt: skip
        rows.append(("  per frame (drawing and GIF encoding)", 1e3 * per, "ms",
                     f"blitted, one palette; setup {info['seconds'] - info['frame_seconds']:.2f} s"))  # fmt: skip
        plain = _plain_pillow_per_frame(folder)
        rows.append(("  matplotlib PillowWriter.grab_frame per frame (baseline)", 1e3 * plain, "ms",
                     f"full savefig, median-cut at save: {plain / per:.1f}x slower"))  # fmt: skip
    return rows


def main() -> int:
    sys.path.insert(0, str(ROOT))
    for name, value, unit, note in bench_bhq1_control():
        print(f"  {name:<64s} {value:>12.4g} {unit:<4s} {note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
