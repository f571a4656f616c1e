"""``make bench``: speed figures, each beside a baseline measured in the same run.

Every section is a module ``bench/<name>.py`` with a function ``<name>()`` returning rows
``(name, value, unit, note)``; the note carries the ratio against the section's baseline
and the target.  A section that fails prints one line and the others go on.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

#: (module, title), in print order; a module that is not present is skipped.
SECTIONS = (
    ("bench_models", "a user's model against a built-in one"),
    ("bench_bhq1", "the physical model bhq1"),
    ("bench_cluster", "a sweep on a Dask LocalCluster against the local pool; memory against n"),
    ("bench_figures", "end to end with figures, against the import floor"),
    ("bench_bhq1_control", "bhq1 path following (pendulum controller) and its animation"),
    ("bench_friction", "bhq1 on a floor of finite friction against the same run without"),
    ("bench_tracking", "trajectory tracking and point stabilisation against path following"),
    ("bench_codegen", "generated code against sympy.lambdify(cse=True), and compiled"),
    ("bench_sim", "one run: the 60 s parabola integration, bhq sim and bhq paper end to end"),
    ("bench_smc", "the sliding-mode controller's single runs"),
    ("bench_sweep", "the sweep: robot-s per s per core and the step check's share"),
)


def _row(name: str, value: float, unit: str, note: str = "") -> None:
    print(f"  {name:<64s} {value:>12.4g} {unit:<12s} {note}")


def _load(module: str):
    path = ROOT / "bench" / f"{module}.py"
    if not path.exists():
        return None
    spec = importlib.util.spec_from_file_location(module, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return getattr(mod, module, None)


def main(only: list[str] | None = None) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    print(f"bhq benchmarks — {os.cpu_count()} cores, Python {sys.version.split()[0]}, "
          f"NumPy {np.__version__}")  # fmt: skip
    failed = 0
    for num, (module, title) in enumerate(SECTIONS, start=1):
        if only and module not in only:
            continue
        print(f"{num}. {title}")
        fn = _load(module)
        if fn is None:
            print("  (skipped: not present)")
            continue
        try:
            for row in fn() or []:
                _row(*row)
        except Exception as exc:  # one section's failure must not hide the others
            failed += 1
            print(f"  (failed: {type(exc).__name__}: {exc})")
            traceback.print_exc(limit=2, file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] or None))
