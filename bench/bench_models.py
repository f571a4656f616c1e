"""``make bench``: a user's model against a built-in one, end to end (issue "Any model runs").

Rows: ``bhq sim --path parabola --no-plot`` in a fresh process with ``--model ball``
(the baseline, measured in the same run) and with a model source file holding the same
model (a copy of bhq_codegen/models/ball.py) whose generated module is already in the cache
(target: ≤ 5 % more: what loading a user's model costs, the equations being equal); then a
different model, docs/examples/my_ball.py (anisotropic inertia, offset centre of mass):
its first use (generation into the cache, then the run) and its cached run, whose larger
closed loop costs more per evaluation (not an overhead).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "docs" / "examples" / "my_ball.py"
SAME = ROOT / "bhq_codegen" / "models" / "ball.py"


def _bhq(args, cwd, env, repeat=5) -> float:
    exe = ROOT / ".venv" / "bin" / "bhq"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "bhq.cli.app"]
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        r = subprocess.run([*cmd, *args], cwd=cwd, env=env, capture_output=True, text=True)
        best = min(best, time.perf_counter() - t)
        if r.returncode != 0:
            raise RuntimeError(r.stderr.strip().splitlines()[-1])
    return best


def bench_models() -> list[tuple[str, float, str, str]]:
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        shutil.copy(MODEL, d / "my_ball.py")
        shutil.copy(SAME, d / "same_ball.py")
        env = dict(os.environ, BHQ_CACHE_DIR=str(d / "cache"), MPLBACKEND="Agg")
        run = ["sim", "--path", "parabola", "--no-plot", "--controller", "pd"]
        first = _bhq([*run, "--model", "my_ball.py"], d, env, repeat=1)
        _bhq([*run, "--model", "same_ball.py"], d, env, repeat=1)  # generated into the cache
        # interleaved, best of 7 each: the host's drift moves the three alike
        builtin = same = other = float("inf")
        for _ in range(7):
            builtin = min(builtin, _bhq([*run, "--model", "ball"], d, env, repeat=1))
            same = min(same, _bhq([*run, "--model", "same_ball.py"], d, env, repeat=1))
            other = min(other, _bhq([*run, "--model", "my_ball.py"], d, env, repeat=1))
    extra = 100 * (same / builtin - 1)
    return [
        ("bhq sim --model ball (parabola, --no-plot), fresh process", builtin, "s", "baseline"),
        (
            "bhq sim --model FILE (the same model as a file), generated module cached",
            same,
            "s",
            f"{extra:+.1f} % vs built-in (target ≤ +5 %)",
        ),  # fmt: skip
        ("bhq sim --model my_ball.py, first use (generation + run)", first, "s", ""),
        (
            "bhq sim --model my_ball.py, cached",
            other,
            "s",
            f"{100 * (other / builtin - 1):+.1f} % vs ball: a larger closed loop",
        ),  # fmt: skip
    ]


if __name__ == "__main__":
    for row in bench_models():
        print(row)
