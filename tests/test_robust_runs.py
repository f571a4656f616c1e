"""Issue 20, the run-time classes: every failure of a run is one line, never a hang.

Formulas typed for ``--inputs``/``--trajectory`` are held to the bounds of ``--path``;
NaN/inf in a run's state or inputs ends it as ``diverged`` naming the value (the adaptive
solvers, the batch engine); a waypoint file, ``--workers`` and ``--frames`` have caps
refused in one line before any work; an animation streams its frames (its memory does
not grow with them) and honours the umask; a damaged numba cache is rebuilt; SIGINT and
SIGTERM end ``bhq paper`` and every one of its children within 2 s.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bhq.errors import BhqError

from .conftest import ROOT, run_bhq
from .conftest import bhq_main as _main
from .conftest import group_members as _group_members
from .conftest import one_line as _one_line

#: A sum of 2000 terms (3999 characters): formerly a RecursionError traceback.
_LONG = "+".join(["t"] * 2000)


def _env(**extra: str) -> dict[str, str]:
    e = dict(os.environ)
    e.pop("PYTHONHASHSEED", None)
    e.setdefault("MPLBACKEND", "Agg")
    e.update(extra)
    return e


# == Formulas: the bounds of --path for --inputs and --trajectory ========================
def test_inputs_formula_of_2000_terms_is_one_line(capsys, tmp_path):
    """``--inputs "<2000-term sum>, 0"`` (formerly a RecursionError traceback): exit 2, one
    line naming the length bound, before the run."""
    out = tmp_path / "r"
    line = _one_line(capsys, 2, "sim", "--model", "bhq1", "--controller", "open-loop",
                     "--inputs", f"{_LONG}, 0", "--no-plot", "--out", str(out))  # fmt: skip
    assert "inputs formula" in line and "too long" in line and "at most 500" in line
    assert not out.exists()


def test_trajectory_formula_of_2000_terms_is_one_line(capsys, tmp_path):
    """``--trajectory "<2000 terms>, 0"`` (formerly a RecursionError traceback)."""
    out = tmp_path / "r"
    line = _one_line(capsys, 2, "sim", "--trajectory", f"{_LONG}, 0", "--no-plot",
                     "--out", str(out))  # fmt: skip
    assert "trajectory formula" in line and "too long" in line
    assert not out.exists()


@pytest.mark.parametrize("what", ["inputs", "trajectory", "path"])
def test_recursion_error_anywhere_in_parsing_is_one_line(monkeypatch, what):
    """A RecursionError raised anywhere while a typed formula is parsed, differentiated or
    compiled (here: in the size check, after the parser's own guard) is a BhqError."""
    import bhq.codegen.formula as formula

    def deep(*a, **k):
        raise RecursionError("maximum recursion depth exceeded")

    monkeypatch.setattr(formula, "check_size", deep)
    with pytest.raises(BhqError, match="nested too deeply"):
        if what == "inputs":
            from bhq.engine.ondemand import time_functions

            time_functions("0.1*t, 0", 2)
        elif what == "trajectory":
            from bhq.engine.tasks.references import load_reference

            load_reference("cos(t), sin(t)")
        else:
            from bhq.engine.tasks.paths import load_path

            load_path("x**2 + y**2 - 4")


def test_trajectory_formula_has_the_time_bound_of_a_path(monkeypatch):
    """--trajectory is differentiated under ``FORMULA_TIME_LIMIT`` like --path: work that
    does not end is abandoned with one line naming the bound."""
    import bhq.codegen.paths as cpaths
    import bhq.engine.ondemand as ondemand

    def forever(*a, **k):  # 20 s of work (not endless: without the bound the test fails)
        end = time.monotonic() + 20
        while time.monotonic() < end:
            time.sleep(0.01)

    monkeypatch.setattr(ondemand, "FORMULA_TIME_LIMIT", 0.3)
    monkeypatch.setattr(cpaths, "reference_derivatives", forever)
    from bhq.engine.tasks.references import load_reference

    t0 = time.monotonic()
    with pytest.raises(BhqError, match="longer than 0.3 s"):
        load_reference("cos(t), sin(t)")
    assert time.monotonic() - t0 < 5


# == NaN/inf: diverged, never a hang =====================================================
def test_input_nan_at_the_start_ends_diverged_promptly(tmp_path):
    """``--inputs "log(t-1), 0"`` (NaN at t = 0) formerly hung the step loop, ignoring
    ``--time-limit``: now the run ends at once with status diverged, exit 1, and one line
    naming the input that is not finite."""
    out = tmp_path / "r"
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "bhq.cli.app", "sim", "--model", "bhq1", "--controller",
         "open-loop", "--inputs", "log(t-1), 0", "--no-plot", "--out", str(out)],
        capture_output=True, text=True, timeout=60, cwd=ROOT, env=_env(),
    )  # fmt: skip
    assert time.monotonic() - t0 < 60
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "diverged" in lines[0] and "not finite" in lines[0] and "nan" in lines[0]
    assert "log(t-1)" in lines[0]  # the formula that gave it
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "diverged" and "not finite" in m["message"]


def test_input_nan_in_the_run_ends_diverged_naming_the_input(capsys, tmp_path):
    """An input that becomes NaN during the run (``sqrt(0.3 - t)`` past t = 0.3): status
    diverged there, the message names the input (formerly "integrator failed")."""
    out = tmp_path / "r"
    line = _one_line(capsys, 1, "sim", "--model", "bhq1", "--controller", "open-loop",
                     "--inputs", "0.001*sqrt(0.3-t), 0", "--no-plot", "--out", str(out))  # fmt: skip
    assert "diverged" in line and "= nan is not finite" in line
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "diverged" and m["t_stop"] == pytest.approx(0.3, abs=1e-3)


@pytest.mark.parametrize("solver", ["DOP853", "Radau"])
def test_solver_with_a_nan_right_hand_side_fails_instead_of_shrinking_forever(solver):
    """The step control with a NaN error norm (a NaN initial step) used to loop forever;
    now ``step()`` fails at once with a reason (bounded here by an alarm: a hang fails)."""
    from bhq.engine.limits import wall_clock_limit

    if solver == "DOP853":
        from bhq.engine.integrate.dop853 import DOP853 as cls
    else:
        from bhq.engine.integrate.radau import Radau as cls

    def fun(t, y):
        return [math.nan, 0.0] if solver == "DOP853" else np.array([math.nan, 0.0])

    with wall_clock_limit(10.0, "the solver hung on a NaN right-hand side"):
        s = cls(fun, 0.0, np.array([1.0, 0.0]), 1.0, rtol=1e-8, atol=1e-10)
        msg = s.step()
    assert s.status == "failed" and "not finite" in msg


def _batch(controller: str, n: int = 3):
    from bhq.engine.config import SimConfig
    from bhq.engine.integrate.robots import Robots
    from bhq.engine.run.simulate import build

    b = build(SimConfig(path="circle", controller=controller, model="paper", t_end=1.0))
    Y0 = np.repeat(b.y0[None, :], n, axis=0)
    Y0[1, 0] = np.nan  # robot 1 starts with a NaN state
    return b, Robots(np.repeat(b.pp[None, :], n, axis=0), Y0, np.zeros(n))


@pytest.mark.parametrize("controller", ["pd", "smc"])
def test_batch_freezes_a_nan_robot_as_diverged(controller):
    """A robot whose state is NaN in the batch engine (RK4; the SMC's set-valued scheme) is
    frozen at once as diverged, its reason "not finite", and the others run on (formerly
    the whole batch was refused)."""
    from bhq.engine.integrate.rk4 import integrate_rk4
    from bhq.engine.integrate.robots import Bounds
    from bhq.engine.integrate.setvalued import integrate_smc
    from bhq.engine.integrate.stop import REASONS

    b, robots = _batch(controller)
    if controller == "pd":
        res = integrate_rk4(b.loop, robots, 1.0, 0.01)
    else:
        res = integrate_smc(b.loop, robots, 1.0, 0.01, 1e-3, Bounds())
    assert res.status_names() == ["ok", "diverged", "ok"]
    assert REASONS[int(res.reason[1])] == "the state or its derivative is not finite"
    assert res.t_stop[1] == 0.0 and res.t_stop[0] == res.t_stop[2] == 1.0
    np.testing.assert_array_equal(res.y[0], res.y[2])


# == --time-limit covers set-up and animation ============================================
def test_time_limit_counts_from_the_start_of_the_run(monkeypatch):
    """The run's wall-clock bound covered the integration only: set-up (formulas compiled,
    the loop built) now counts too, so a set-up that used the whole limit leaves the
    integration one step, status interrupted."""
    import bhq.engine.run.simulate as run
    from bhq.engine.config import SimConfig, merge

    real = run.build

    def slow_build(*a, **k):
        time.sleep(0.5)
        return real(*a, **k)

    monkeypatch.setattr(run, "build", slow_build)
    cfg = merge(SimConfig(), {"path": "circle", "t_end": 3.0, "k": 3.0, "time_limit": 0.3})
    res = run.run_sim(cfg)
    assert res.status == "interrupted" and res.t_stop < 3.0
    assert "time_limit = 0.3 s" in res.message


def test_animation_stops_at_the_runs_deadline(run_dir, tmp_path):
    """The animation of ``bhq sim --animate`` is inside the run's ``--time-limit``: past the
    deadline no more frames are drawn, the GIF is whole and the note says why."""
    from PIL import Image, ImageSequence

    from bhq.engine.figures.animation import animate_run

    info = animate_run(run_dir, tmp_path / "a.gif", frames=50, mp4=False,
                       deadline=time.monotonic() - 1.0)  # fmt: skip
    assert info["frames"] == 1 and "wall-clock limit" in info["note"]
    assert sum(1 for _ in ImageSequence.Iterator(Image.open(tmp_path / "a.gif"))) == 1


# == Caps refused in one line before any work ============================================
def test_waypoint_file_of_a_million_points_is_refused_before_any_work(capsys, tmp_path):
    """``--path big.csv`` with 10^6 waypoints was neither refused nor finished: one line,
    exit 2, at once (the file is not even read)."""
    big = tmp_path / "big.csv"
    with big.open("w") as fh:
        fh.write("x,y\n")
        fh.writelines(f"{0.01 * i:.2f},{math.sin(0.01 * i):.6f}\n" for i in range(10**6))
    t0 = time.monotonic()
    line = _one_line(capsys, 2, "sim", "--path", str(big), "--no-plot", "--out",
                     str(tmp_path / "r"))  # fmt: skip
    assert time.monotonic() - t0 < 5
    assert "waypoint file" in line and "10000 waypoints" in line
    assert not (tmp_path / "r").exists()


def test_waypoint_file_over_the_row_cap_is_refused_at_its_first_row_too_many(tmp_path):
    """Companion: a file small in bytes but of more than MAX_WAYPOINTS rows is refused at
    the first row beyond the cap, naming it."""
    from bhq.engine.tasks.paths import MAX_WAYPOINTS, load_path

    f = tmp_path / "many.csv"
    f.write_text("".join(f"{i},{i % 2}\n" for i in range(MAX_WAYPOINTS + 5)))
    with pytest.raises(BhqError, match=f"more than {MAX_WAYPOINTS} waypoints \\(line "):
        load_path(str(f))


def test_workers_beyond_the_cores_are_refused(capsys, tmp_path):
    """``--workers 300`` on this machine forked 300 processes: refused in one line naming
    the cores, before any work."""
    from bhq.engine.config import usable_cores

    line = _one_line(capsys, 2, "sweep", "--path", "circle", "--controller", "pd", "--model",
                     "paper", "--n", "4", "--t-end", "1", "--workers", str(usable_cores() + 1),
                     "--no-plot", "--out", str(tmp_path / "s"))  # fmt: skip
    assert "workers" in line and f"at most the {usable_cores()} core" in line
    assert not (tmp_path / "s").exists()


def test_local_pool_never_starts_more_processes_than_chunks_or_cores():
    """A library caller asking for 300 workers gets at most the cores, and a pool never
    starts more processes than it has chunks."""
    from bhq.engine.config import usable_cores
    from bhq.engine.sweep.executors import InProcess, LocalPool, open_executor

    ex = open_executor(None, 300)
    assert isinstance(ex, InProcess) or ex.slots <= usable_cores()
    pool = LocalPool(4)
    with pool:
        items = [i for i in pool.map(_square, [3], [(0, 0, 1)]) if i is not None]
    assert items == [((0, 0, 1), 9, None)]
    assert pool.slots == 1


def _square(spec, lo, hi):
    return spec * spec


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A short run folder to animate."""
    out = tmp_path_factory.mktemp("anim") / "r"
    r = run_bhq("sim", "--path", "circle", "--k", "3", "--t-end", "4", "--dt-out", "0.01",
                "--no-plot", "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    return out


def test_frames_beyond_the_cap_are_refused(capsys, run_dir):
    """``bhq animate --frames`` had no cap: beyond MAX_FRAMES, one line, nothing written."""
    from bhq.engine.figures.animation import MAX_FRAMES

    line = _one_line(capsys, 2, "animate", str(run_dir), "--frames", str(MAX_FRAMES + 1))
    assert "--frames" in line and f"at most {MAX_FRAMES}" in line
    assert not (run_dir / "animation.gif").exists()


def test_animation_gif_honours_the_umask(run_dir, tmp_path):
    """animation.gif was written with mkstemp's mode 0600: under umask 022 it is 0644.  The
    streamed GIF holds every frame drawn, at the frame rate asked for."""
    from PIL import Image, ImageSequence

    from bhq.engine.figures.animation import animate_run

    old = os.umask(0o022)
    try:
        info = animate_run(run_dir, tmp_path / "a.gif", frames=8, fps=10, mp4=False)
    finally:
        os.umask(old)
    gif = tmp_path / "a.gif"
    assert (gif.stat().st_mode & 0o777) == 0o644
    im = Image.open(gif)
    assert info["frames"] == 8 and sum(1 for _ in ImageSequence.Iterator(im)) == 8
    assert im.info["duration"] == 100 and im.info["loop"] == 0


# The peak RSS of this process image: VmHWM (ru_maxrss would carry over the high-water
# mark of the forking parent across exec).
_RSS = """
import sys
from bhq.engine.figures.animation import animate_run
animate_run(sys.argv[1], sys.argv[2], frames=int(sys.argv[3]), mp4=False)
status = open("/proc/self/status").read().split("VmHWM:")[1]
print(int(status.split()[0]))
"""


@pytest.mark.slow
def test_animation_memory_does_not_grow_with_frames(run_dir, tmp_path):
    """``bhq animate`` kept every frame in memory (~750 kB each at 800x480: +270 MB from 50
    to 400 frames); streamed, the peak RSS of 400 frames is that of 50 within 40 MB."""
    peaks = {}
    for frames in (50, 400):
        r = subprocess.run(
            [sys.executable, "-c", _RSS, str(run_dir), str(tmp_path / f"{frames}.gif"),
             str(frames)],
            capture_output=True, text=True, timeout=300, cwd=ROOT, env=_env(),
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        peaks[frames] = int(r.stdout.split()[-1]) / 1024  # MB (VmHWM is in kB)
    assert peaks[400] - peaks[50] < 40, peaks


# == The numba cache: a damaged index is dropped and rebuilt =============================
@pytest.mark.slow
def test_damaged_numba_cache_index_is_rebuilt(tmp_path):
    """A truncated numba cache index (``.nbi``) gave a traceback (or "bhq: interrupted",
    exit 130: an EOFError taken for Ctrl-D): the damaged index is dropped, the function
    compiled again, the run succeeds and the cache is whole again."""
    pytest.importorskip("numba")
    env = _env(BHQ_CACHE_DIR=str(tmp_path / "cache"))
    args = (
        "sim",
        "--path",
        "circle",
        "--k",
        "3",
        "--backend",
        "numba",
        "--t-end",
        "4",
        "--no-plot",
    )
    first = run_bhq(*args, "--out", str(tmp_path / "a"), env=env)
    assert first.returncode == 0, first.stderr
    index = sorted((tmp_path / "cache").rglob("*.nbi"))
    assert index
    for f in index:
        f.write_bytes(b"")  # truncated
    again = run_bhq(*args, "--out", str(tmp_path / "b"), env=env)
    assert again.returncode == 0, again.stderr
    assert "(numba)" in again.stdout and again.stderr == ""
    assert all(f.stat().st_size > 0 for f in index)  # rebuilt


# == bhq paper: a signal ends every child ===============================================


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_ends_paper_and_every_child_within_2s(tmp_path, sig, code):
    """SIGINT or SIGTERM to ``bhq paper`` left its pool workers running after bhq had exited
    (they inherited the command's handler, which turned the pool's SIGTERM into a task's
    KeyboardInterrupt): now bhq and every process of its group are gone within 2 s."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "bhq.cli.app", "paper", "--out", str(tmp_path / "p")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT, env=_env(),
        start_new_session=True,
    )  # fmt: skip
    try:
        t0 = time.monotonic()
        # the pool's workers and the figure child: at least three processes besides bhq
        while len(_group_members(proc.pid)) < 4 and time.monotonic() - t0 < 30:
            time.sleep(0.05)
        assert len(_group_members(proc.pid)) >= 3, "the paper's pool did not start"
        proc.send_signal(sig)
        t_sig = time.monotonic()
        while _group_members(proc.pid) and time.monotonic() - t_sig < 5:
            time.sleep(0.02)
        waited = time.monotonic() - t_sig
        left = _group_members(proc.pid)
    finally:
        for pid in _group_members(proc.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        proc.kill()
        _, err = proc.communicate(timeout=30)
    assert left == [] and waited < 2.0, (left, waited)
    assert proc.returncode == code
    assert err.decode().strip().splitlines() == [
        f"bhq: interrupted by {sig.name}; no partial output was written (earlier outputs are intact)"
    ]


# == bhq animate writes only over what it made; a model file is read in a child ===========
def test_animate_never_overwrites_a_users_file(capsys, run_dir, tmp_path):
    """``bhq animate RUN --out movie.gif`` over a GIF the user made: one line, exit 2, the
    file byte for byte as it was; an animation bhq wrote there before (it carries
    :data:`~bhq.engine.figures.animation.MARK`) is replaced."""
    from bhq.engine.figures.animation import MARK

    mine = tmp_path / "movie.gif"
    mine.write_bytes(b"GIF89a my own animation")
    line = _one_line(capsys, 2, "animate", str(run_dir), "--out", str(mine), "--frames", "3")
    assert "was not written by bhq animate" in line, line
    assert mine.read_bytes() == b"GIF89a my own animation"
    ours = tmp_path / "ours.gif"
    for _ in range(2):  # the second time over its own earlier GIF
        assert _main("animate", str(run_dir), "--out", str(ours), "--frames", "3") == 0
        assert MARK in ours.read_bytes()


def test_animate_reads_a_model_file_in_a_child(run_dir, tmp_path):
    """A run whose model file ends the process at import (``os._exit(0)``): the animation
    is still made, without the internal bodies (formerly bhq exited 0 silently, no GIF)."""
    import shutil

    run = tmp_path / "r"
    shutil.copytree(run_dir, run)
    hostile = ROOT / "tests" / "models" / "hostile" / "exit_at_import.py"
    cfg = (run / "config.toml").read_text()
    (run / "config.toml").write_text(cfg.replace('model = "ball"', f'model = "{hostile}"'))
    assert f'model = "{hostile}"' in (run / "config.toml").read_text()
    r = run_bhq("animate", str(run), "--frames", "3", "--no-mp4",
                env={"BHQ_CACHE_DIR": str(tmp_path / "cache")})  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert (run / "animation.gif").is_file() and "Traceback" not in r.stderr


def test_time_limit_covers_the_figures(capsys, tmp_path):
    """A run that reaches ``--time-limit``: its data are written, its figures are not (one
    line says so), so the limit bounds the whole command and not the integration alone."""
    out = tmp_path / "r"
    capsys.readouterr()
    rc = _main("sim", "--path", "parabola", "--t-end", "600", "--time-limit", "0.05",
               "--out", str(out))  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "figures were not drawn" in err and "Traceback" not in err
    names = {p.name for p in out.iterdir()}
    assert "trajectory.csv" in names and not any(n.endswith(".png") for n in names), names


def test_a_non_finite_controller_torque_is_named():
    """A closed loop whose state is finite but whose torque is not: the cause names the
    input and its value (the message was built with a wrong call and raised instead)."""
    from types import SimpleNamespace

    from bhq.engine.integrate.causes import nonfinite_cause as _nonfinite_cause

    model = SimpleNamespace(input_names=("tau1", "tau2"), q_names=("x",), v_names=("v",))
    loop = SimpleNamespace(controller="pd", slices={"tau": slice(2, 4)}, kinematic=False,
                           model=model, state_names=())  # fmt: skip

    def rhs_list(t, y):
        return [0.0, 0.0]

    rhs_list.cache = {"out": [0.0, 0.0, math.nan, 1.0]}
    cause = _nonfinite_cause(loop, rhs_list, 0.5, [1.0, 2.0])
    assert (
        cause
        == "the input tau1 = nan, tau2 = 1 is not finite at t = 0.5 s (the controller's torque)"
    )
