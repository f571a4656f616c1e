"""End to end with figures: ``bhq sim --path parabola`` and ``bhq paper`` against the
import floor, measured in the same run.

The floor is what any Python program that integrates with SciPy and draws with
Matplotlib pays before doing anything: ``python -c "import numpy, scipy.integrate,
matplotlib.pyplot"``.  Each command is timed alternately with the floor, ``REPEAT`` times
(wall clock, fresh processes, output into a temporary folder); the ratio of the medians
is reported against the targets (sim ≤ 1.3, paper ≤ 3).  The host's load moves both
alike; on a loaded host (other jobs on the cores) the ratios rise, so the load average
is printed beside them.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time

REPEAT = 7
FLOOR = [sys.executable, "-c", "import numpy, scipy.integrate, matplotlib.pyplot"]


def _time(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def measure(repeat: int = REPEAT) -> dict[str, list[float]]:
    """Wall times (s) of the floor, ``bhq sim --path parabola`` and ``bhq paper``."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    bhq = [sys.executable, "-m", "bhq.cli.app"]
    out: dict[str, list[float]] = {"floor": [], "sim": [], "paper": []}
    with tempfile.TemporaryDirectory() as tmp:
        _time(FLOOR, env)  # warm the file cache
        for _ in range(repeat):
            out["floor"].append(_time(FLOOR, env))
            out["sim"].append(_time([*bhq, "sim", "--path", "parabola", "--out", f"{tmp}/s"], env))
            out["floor"].append(_time(FLOOR, env))
            out["paper"].append(_time([*bhq, "paper", "--out", f"{tmp}/p"], env))
    return out


def bench_figures():
    t = measure()
    floor = statistics.median(t["floor"])
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows = [("import floor (numpy, scipy.integrate, matplotlib.pyplot), median", floor, "s",
             f"min {min(t['floor']):.3f} s; load average {load:.1f}")]  # fmt: skip
    from bhq.engine.paper import SCENARIOS

    figs = sorted({sc.fig for sc in SCENARIOS})
    for key, target, what in (
        ("sim", 1.3, "bhq sim --path parabola, end to end with its figures"),
        ("paper", 3.0, f"bhq paper ({len(SCENARIOS)} runs, Figs {figs[0]}-{figs[-1]}, REPORT.md)"),
    ):
        med = statistics.median(t[key])
        rows.append((f"{what}, median", med, "s",
                     f"{med / floor:.2f}x the floor (target <= {target:g}x); "
                     f"min {min(t[key]):.3f} s = {min(t[key]) / min(t['floor']):.2f}x"))  # fmt: skip
    return rows


if __name__ == "__main__":
    for row in bench_figures():
        print(*row)
