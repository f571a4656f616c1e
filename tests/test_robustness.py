"""Issue 9, "Nothing runs away, nothing mixes, nothing crashes": one test (or more) per item.

Each docstring names the issue's item it covers.  The items on sweep execution and sweep
interrupts (SIGINT/SIGTERM to a sweep and its workers) belong to the sweep's own tests.
"""

from __future__ import annotations

import json
import os
import pty
import select
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from bhq.engine.config import SimConfig, merge
from bhq.engine.model.load import load_model
from bhq.errors import BhqError

from .conftest import ROOT, run_bhq
from .conftest import bhq_main as _main
from .conftest import group_members as _group_members
from .conftest import one_line as _one_line


def _leftovers(parent: Path) -> list[str]:
    return [p.name for p in parent.iterdir() if p.name.startswith(".")]


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _bhq_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "bhq.cli.app", *args]


def _env() -> dict[str, str]:
    e = dict(os.environ)
    e.setdefault("MPLBACKEND", "Agg")
    return e


# == Runs that run away or will not stop =================================================
@pytest.mark.parametrize(
    "args, fragment",
    [
        (("--n", "10000000", "--t-end", "5"), "--budget"),
        (("--t-end", "1e9"), "t_end must be in (0, 1e+06]"),
    ],
    ids=["n=1e7", "t_end=1e9"],
)
def test_sweep_cost_is_refused_before_any_work(capsys, tmp_path, args, fragment):
    """Item "bhq sweep ... --n 10000000 --t-end 5 is accepted ...; --t-end 1e9 is accepted
    too": the cost is estimated before any work and refused in one line naming the limit."""
    t0 = time.monotonic()
    line = _one_line(
        capsys, 2, "sweep", "--path", "circle", "--controller", "pd", *args,
        "--out", str(tmp_path / "sw"),
    )  # fmt: skip
    assert fragment in line
    assert time.monotonic() - t0 < 30  # refused up front, not after the work
    assert not (tmp_path / "sw").exists()


@pytest.mark.parametrize(
    "flag, value", [("--plant-m", "1e300"), ("--plant-m", "1e200"), ("--plant-I", "1e200"),
                    ("--plant-R", "1e100"), ("--m", "1e-300")],
)  # fmt: skip
def test_absurd_parameters_are_refused(capsys, tmp_path, flag, value):
    """Item "bhq sim --path circle --t-end 10 --plant-m 1e300 runs for over 400 s with no
    output (likewise plant m or I >= 1e200, R >= 1e100)": refused at once, one line."""
    line = _one_line(capsys, 2, "sim", "--path", "circle", "--t-end", "10", flag, value,
                     "--out", str(tmp_path / "r"))  # fmt: skip
    assert "factor 1e6 off its default" in line


def test_parameter_bound_companion_a_large_but_sane_value_runs():
    """Companion of the parameter bound: a value within a factor 1e6 of its default is taken."""
    p = load_model("ball").parameter_vector({"m": 2.0e5})
    assert p[list(load_model("ball").parameter_names).index("m")] == 2.0e5


def _product_formula() -> str:
    return "*".join(f"sin(x*y+{i})**64" for i in range(1, 31))[:480]


def test_runaway_formula_is_refused_within_its_time_bound(capsys, tmp_path, monkeypatch):
    """Item "A 485-character formula of sin(x*y+i)**64 terms takes 48 s before it is
    rejected; a 427-character one takes 40 s and then gives a traceback": differentiating a
    formula is under a time bound (and its derivatives under MAX_OPS); one line, exit 2.
    The bound is lowered here to keep the test short (its default is 5 s)."""
    import bhq.engine.ondemand as ondemand

    monkeypatch.setattr(ondemand, "FORMULA_TIME_LIMIT", 0.5)
    t0 = time.monotonic()
    line = _one_line(capsys, 2, "sim", "--path", _product_formula(), "--out", str(tmp_path / "r"))
    assert time.monotonic() - t0 < 5
    assert "took longer than 0.5 s" in line and "simplify it" in line


def test_formula_whose_derivatives_are_too_large_is_refused(capsys, tmp_path):
    """Same item: a formula whose derivatives exceed MAX_OPS is refused by size, one line."""
    text = " + ".join(f"sin(x*y+{i})**64*cos(x-y+{i})**64" for i in range(1, 14))
    line = _one_line(capsys, 2, "sim", "--path", text, "--out", str(tmp_path / "r"))
    assert "too large" in line and "operations" in line


def test_formula_bounds_companion_a_long_sane_formula_is_accepted():
    """Companion: a 442-character sum of the same terms is differentiated within the bound."""
    from bhq.engine.tasks.paths import load_path

    text = " + ".join(f"sin(x*y+{i})**64" for i in range(1, 26)) + " - 1"
    assert len(text) > 400
    assert not load_path(text).builtin


def test_run_has_a_wall_clock_limit(capsys, tmp_path):
    """Item "every work loop ... under a time ... bound" (a run): ``time_limit`` stops the
    integration with status ``interrupted``, keeps the data and says so in one line."""
    out = tmp_path / "r"
    t0 = time.monotonic()
    line = _one_line(
        capsys, 1, "sim", "--path", "circle", "--t-end", "1e5", "--dt-out", "1",
        "--time-limit", "0.3", "--no-plot", "--out", str(out),
    )  # fmt: skip
    assert time.monotonic() - t0 < 20
    assert "time_limit = 0.3 s" in line and "--time-limit" in line
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "interrupted"
    t = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1, usecols=0)
    assert 0 < t[-1] < 1e5 and t[-1] == pytest.approx(m["t_stop"])
    assert "time_limit = 0.3" in (out / "config.toml").read_text()


def test_time_limit_default_is_recorded_and_sane():
    """Same item: the default limit exists, is positive and leaves a default run alone."""
    cfg = SimConfig()
    assert 60 <= cfg.time_limit <= 3600 and 60 <= cfg.derive_time_limit <= 3600


_LOOPING_MODEL = "import time\nwhile True:\n    time.sleep(0.01)\n"


def test_runaway_model_file_stops_at_the_derive_time_limit(capsys, tmp_path, monkeypatch):
    """Item "every symbolic step under a time or size bound": a model file whose import
    (user code) never ends stops at ``derive_time_limit`` with one line naming it and how
    to raise it; nothing is cached."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("BHQ_CACHE_DIR", str(cache))
    model = tmp_path / "loops.py"
    model.write_text(_LOOPING_MODEL)
    t0 = time.monotonic()
    line = _one_line(capsys, 2, "sim", "--model", str(model), "--derive-time-limit", "0.3",
                     "--out", str(tmp_path / "r"))  # fmt: skip
    assert time.monotonic() - t0 < 10
    assert "derive_time_limit = 0.3 s" in line and "--derive-time-limit" in line
    assert not list(cache.rglob("*.py"))
    assert not (tmp_path / "r").exists()


def test_slow_derivation_stops_at_the_derive_time_limit(capsys, tmp_path, monkeypatch):
    """Same item, a real SymPy derivation (bhq1 takes ~6 s): bounded to 0.5 s, abandoned in
    one line (after the first-use notice), nothing cached; ``bhq generate --time-limit``
    likewise writes nothing."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("BHQ_CACHE_DIR", str(cache))
    model = tmp_path / "mybhq.py"
    shutil.copy(ROOT / "bhq_codegen" / "models" / "bhq1.py", model)
    capsys.readouterr()
    t0 = time.monotonic()
    rc = _main("sim", "--model", str(model), "--derive-time-limit", "0.5", "--out",
               str(tmp_path / "r"))  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and time.monotonic() - t0 < 10
    assert err[0].startswith("bhq: generating") and len(err) == 2, err
    assert "derive_time_limit = 0.5 s" in err[1]
    assert not list(cache.rglob("*.py"))
    out = tmp_path / "gen"
    line = _one_line(capsys, 2, "generate", "--model", str(model), "--out", str(out),
                     "--time-limit", "0.5")  # fmt: skip
    assert "--time-limit 0.5 s" in line and not out.exists()


def test_wall_clock_limit_companion_work_within_the_bound_completes():
    """Companion: work shorter than the bound is not disturbed, and the alarm is disarmed."""
    from bhq.engine.limits import TimeLimitError, wall_clock_limit

    with wall_clock_limit(5.0, "too slow"):
        x = sum(range(1000))
    assert x == 499500 and signal.getitimer(signal.ITIMER_REAL)[0] == 0
    with pytest.raises(TimeLimitError, match="too slow"):
        with wall_clock_limit(0.05, "too slow"):
            try:
                while True:
                    pass
            except Exception:  # a library's broad except must not swallow the bound
                pass


def test_progress_is_drawn_after_one_second(monkeypatch):
    """Item "progress shown from the first second": the bar is drawn once a run has taken
    DELAY = 1 s, not before (a fake clock)."""
    import io

    import bhq.engine.run.progress as pr

    class TTY(io.StringIO):
        def isatty(self):
            return True

    clock = [100.0]
    monkeypatch.setattr(pr.time, "perf_counter", lambda: clock[0])
    buf = TTY()
    bar = pr.Progress(10.0, enabled=None, stream=buf)
    clock[0] += 0.9
    bar.update(1.0)
    assert buf.getvalue() == ""
    clock[0] += 0.2
    bar.update(2.0)
    assert "20.0%" in buf.getvalue()
    assert pr.DELAY <= 1.0


def _pty_run(args: list[str], until: bytes, timeout: float):
    """Start ``args`` with stderr on a terminal; return (process, master fd, output so far,
    seconds until ``until`` appeared or None)."""
    master, slave = pty.openpty()
    t0 = time.monotonic()
    proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=slave, cwd=ROOT, env=_env(), start_new_session=True)  # fmt: skip
    os.close(slave)
    buf = b""
    seen = None
    while time.monotonic() - t0 < timeout:
        r, _, _ = select.select([master], [], [], 0.05)
        if r:
            try:
                chunk = os.read(master, 4096)
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
            if until in buf:
                seen = time.monotonic() - t0
                break
        elif proc.poll() is not None:
            break
    return proc, master, buf, seen


def _drain(master: int, proc: subprocess.Popen, timeout: float) -> tuple[bytes, float]:
    t0 = time.monotonic()
    buf = b""
    while time.monotonic() - t0 < timeout:
        r, _, _ = select.select([master], [], [], 0.05)
        if r:
            try:
                chunk = os.read(master, 4096)
            except OSError:
                chunk = b""
            buf += chunk
            if not chunk and proc.poll() is not None:
                break
        elif proc.poll() is not None:
            break
    try:
        proc.wait(timeout=max(0.0, timeout - (time.monotonic() - t0)))
    except subprocess.TimeoutExpired:
        pass
    return buf, time.monotonic() - t0


def test_sim_shows_progress_on_a_terminal(tmp_path):
    """Item "progress shown from the first second": a long ``bhq sim`` on a terminal draws
    its bar while it runs (from the first second of the integration)."""
    out = tmp_path / "r"
    proc, master, buf, seen = _pty_run(
        _bhq_cmd("sim", "--path", "circle", "--t-end", "1e5", "--dt-out", "1", "--time-limit",
                 "20", "--no-plot", "--out", str(out)),
        b"%  t = ", timeout=30,
    )  # fmt: skip
    try:
        assert seen is not None, buf.decode(errors="replace")
    finally:
        proc.kill()
        proc.wait()
        os.close(master)


def test_an_object_the_signal_cut_in_two_says_nothing_at_exit():
    """A signal that lands inside a constructor (CI: the sweep's client opening a chunk's
    ZipFile) leaves an object whose destructor raises at exit; after the one line, that
    is noise: stderr keeps the one line (without the fix: "Exception ignored in ...")."""
    code = (
        "import os, signal, sys\n"
        "import bhq.cli.app as A\n"
        "class Cut:\n"
        "    def __del__(self):\n"
        "        raise AttributeError('half-built')\n"
        "def command(**kw):\n"
        "    c = Cut(); c.me = c  # a cycle, collected at exit\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "A.app = command\n"
        "sys.exit(A.main(['x']))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 143
    assert out.stderr.strip().splitlines() == [
        "bhq: interrupted by SIGTERM; no partial output was written (earlier outputs are intact)"
    ]


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_ends_sim_with_one_line(tmp_path, sig, code):
    """Items "Ctrl-C on bhq sim prints nothing (exit 130)" and "SIGINT and SIGTERM end the
    command and every child within 2 s, printing one line, leaving finished outputs intact
    and no temporary files": the signal is sent mid-run (once its progress bar shows); no
    process of the run's group (its figure child) is left."""
    out = tmp_path / "r"
    first = run_bhq("sim", "--path", "circle", "--t-end", "3", "--k", "3", "--no-plot",
                    "--out", str(out))  # fmt: skip
    assert first.returncode == 0, first.stderr
    before = _files(out)
    proc, master, buf, seen = _pty_run(
        _bhq_cmd("sim", "--path", "circle", "--t-end", "1e5", "--dt-out", "1", "--time-limit",
                 "60", "--out", str(out)),
        b"%  t = ", timeout=30,
    )  # fmt: skip
    try:
        assert seen is not None, "the run did not start: " + buf.decode(errors="replace")
        # the check below can fail: the run and its figure child are in the group now
        assert len(_group_members(proc.pid)) >= 2
        proc.send_signal(sig)
        rest, waited = _drain(master, proc, 2.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    assert proc.returncode == code and waited < 2.0
    assert _group_members(proc.pid) == [], "a process of the run is left (its figure child?)"
    text = (buf + rest).decode(errors="replace").replace("\r", "\n")
    lines = [ln for ln in text.splitlines() if ln.startswith("bhq")]
    assert lines == [
        f"bhq: interrupted by {sig.name}; no partial output was written (earlier outputs are intact)"
    ], text
    assert _files(out) == before
    assert not _leftovers(tmp_path)


def test_numpy_warnings_never_reach_the_terminal(capsys, tmp_path, monkeypatch):
    """Item "numpy RuntimeWarnings leak to the terminal": a NumPy floating-point warning
    raised inside a command is not printed (the engine reports non-finite values itself)."""
    import bhq.engine.run.simulate as run

    real = run.compute_metrics

    def noisy(*a, **k):
        np.log(np.zeros(1))  # RuntimeWarning: divide by zero
        np.float64(1e308) * 10  # RuntimeWarning: overflow
        return real(*a, **k)

    monkeypatch.setattr(run, "compute_metrics", noisy)
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("always")  # as if the user had asked for every warning
        rc = _main("sim", "--path", "circle", "--t-end", "3", "--k", "3", "--no-plot",
                   "--out", str(tmp_path / "r"))  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 0 and "RuntimeWarning" not in err and "divide by zero" not in err, err
    # Companion: the same run outside a command does warn (the test above can fail).
    with pytest.warns(RuntimeWarning):
        run.run_sim(merge(SimConfig(), {"path": "circle", "t_end": 3.0, "k": 3.0}))


# == Results that mix ====================================================================
def _run_files(folder: Path) -> dict[str, bytes]:
    """A run folder's deterministic content: every file but metrics.json's wall times."""
    out = {}
    for name, data in _files(folder).items():
        if name == "metrics.json":
            m = json.loads(data)
            for key in list(m):
                if key.startswith("wall_time"):
                    del m[key]
            data = json.dumps(m, sort_keys=True).encode()
        out[name] = data
    return out


@pytest.mark.slow
def test_concurrent_runs_into_one_folder_leave_one_whole_run(tmp_path):
    """Item "Several bhq sim --out SAME at once: ... the folder held error.png and torque.png
    of one run and trajectory.csv and path.png of another" (the acceptance test): 4
    concurrent ``bhq sim --out SAME`` (four different runs, by k), 10 times; every time the
    folder holds one whole run: command.txt, config.toml, the data and every figure of the
    same run, byte for byte those of that run made alone."""
    ks = ("1.0", "1.5", "2.0", "2.5")
    same = tmp_path / "same"

    def args(k: str, out: Path) -> list[str]:
        return _bhq_cmd("sim", "--path", "parabola", "--t-end", "4", "--k", k, "--out", str(out))

    def run_all(outs: dict[str, Path]) -> None:
        procs = [
            subprocess.Popen(
                args(k, o), cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE
            )  # fmt: skip
            for k, o in outs.items()
        ]
        for p in procs:
            _, err = p.communicate(timeout=300)
            assert p.returncode in (0, 1), err.decode()

    refs_dir = tmp_path / "refs"
    run_all({k: refs_dir / k for k in ks})
    refs = {k: _run_files(refs_dir / k) for k in ks}
    for k in ks:
        assert {"trajectory.csv", "path.png", "error.png", "torque.png"} <= set(refs[k])
    assert len({r["trajectory.csv"] for r in refs.values()}) == len(ks)  # the runs differ
    for _ in range(10):
        run_all(dict.fromkeys(ks, same))
        got = _run_files(same)
        command = got["command.txt"].decode()
        k = command.split("--k ")[1].split()[0]
        ref = refs[k]
        assert set(got) == set(ref)
        assert got["command.txt"] == " ".join(["bhq", *args(k, same)[3:]]).encode() + b"\n"
        config = got["config.toml"].decode()
        assert f"k = {float(k)!r}" in config and str(same) in config
        for name in got:
            if name not in ("command.txt", "config.toml"):
                assert got[name] == ref[name], f"{name} is not from the run with k = {k}"
        assert _leftovers(tmp_path) == []


def test_later_runs_leave_nothing_of_earlier_ones(capsys, tmp_path):
    """Item "Runs one after another into the same folder leave files of the earlier run (an
    SMC run's P_hat.png stays after a kinematic run; a failed --no-plot run leaves the old
    PNGs beside the new CSV)"."""
    out = tmp_path / "r"
    base = ("sim", "--path", "circle", "--t-end", "2", "--out", str(out))
    assert _main(*base, "--controller", "smc", "--model", "paper", "--k", "3") in (0, 1)
    assert (out / "P_hat.png").exists()
    assert _main(*base, "--controller", "kinematic", "--k", "3") in (0, 1)
    names = set(os.listdir(out))
    assert "P_hat.png" not in names and "torque.png" not in names and "path.png" in names
    # A failed (not converged) run without figures: no PNG of the earlier run is left.
    assert _main(*base, "--controller", "kinematic", "--k", "0.1", "--no-plot") == 1
    names = set(os.listdir(out))
    assert not {n for n in names if n.endswith(".png")}, names
    assert json.loads((out / "metrics.json").read_text())["status"] == "not_converged"
    assert "--no-plot" in (out / "command.txt").read_text()
    assert not _leftovers(tmp_path)


def test_default_folder_names_do_not_collide():
    """Item "Default folder names collide: "x**2/36 + y**2/16 - 1" and "x*2/36 + y*2/16 - 1"
    both write to out/x-2-36-y-2-16-1-pd; the README's three circle-SMC commands overwrite
    one another"."""
    from bhq.engine.run.folders import default_run_dir

    def folder(**kw) -> Path:
        cfg = merge(SimConfig(), kw)
        return default_run_dir(cfg, load_model(cfg.model))

    a = folder(path="x**2/36 + y**2/16 - 1")
    b = folder(path="x*2/36 + y*2/16 - 1")
    assert a != b
    smc = {"path": "circle", "controller": "smc", "model": "paper"}
    readme = [
        folder(**smc, disturbance="sin:5:1", plant={"m": 2.4}),
        folder(**smc, disturbance="sin:5:1", plant={"m": 2.4}, t_end=30.0),
        folder(**smc, disturbance="sin:5:1", boundary_layer=0.01),
    ]
    assert len(set(readme)) == 3
    # Companion: the same run gets the same folder (names are a function of the run).
    assert folder(path="x**2/36 + y**2/16 - 1") == a
    assert folder(path="parabola") == Path("out/parabola-pd")


# == Crashes and wrong words =============================================================
def _corrupted_module(tmp_path: Path, kind: str) -> Path:
    src = (ROOT / "generated" / "paper.py").read_text()
    p = tmp_path / f"{kind}.py"
    if kind == "syntax":
        p.write_text(src[:6000] + "\n)))garbage(((\n")
    elif kind == "raises":
        p.write_text(src + "\nraise RuntimeError('half-written')\n")
    elif kind == "foreign":  # the header, but none of the self-description
        p.write_text(src[:400] + "\nX = 1\n")
    return p


@pytest.mark.parametrize(
    "args, fragment",
    [
        (("--path", "x*1e-300"), "out of range"),
        (("--path", "x*1e300 - 3e300"), "out of range"),
        (("--path", "sin(1e308*x)"), "out of range"),
        (("--disturbance", "1e300"), "exceeds 1e+06 N m"),
        (("--out", ""), "--out must not be empty"),
    ],
    ids=["x*1e-300", "x*1e300-3e300", "sin(1e308x)", "disturbance 1e300", "out empty"],
)
def test_former_tracebacks_are_one_line(capsys, tmp_path, args, fragment):
    """Item "Tracebacks: --path "x*1e-300", "x*1e300 - 3e300", "sin(1e308*x)",
    --disturbance 1e300 ..." and "--out "" writes into the current folder": one line, exit 2."""
    base = ("sim", "--t-end", "2")
    if "--out" not in args:
        base += ("--out", str(tmp_path / "r"))
    line = _one_line(capsys, 2, *base, *args)
    assert line.startswith("bhq: error: ") and fragment in line
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("command", ["sweep", "paper"])
def test_empty_out_is_refused_by_every_command(capsys, tmp_path, command, monkeypatch):
    """Item "--out "" writes into the current folder", for sweep and paper too."""
    monkeypatch.chdir(tmp_path)
    line = _one_line(capsys, 2, command, "--out", "")
    assert "--out must not be empty" in line and not list(tmp_path.iterdir())


def test_config_not_utf8_is_one_line(capsys, tmp_path):
    """Item "a config file that is not UTF-8" (formerly a traceback)."""
    cfg = tmp_path / "run.toml"
    cfg.write_bytes(b'path = "circle"\nt_end = 3.0 # \xff\xfe\n')
    line = _one_line(capsys, 2, "sim", "--config", str(cfg), "--out", str(tmp_path / "r"))
    assert "not UTF-8" in line


def test_generate_out_at_a_file_is_one_line(capsys, tmp_path):
    """Item "bhq generate --out at a regular file" (formerly a traceback)."""
    f = tmp_path / "afile"
    f.write_text("mine")
    line = _one_line(capsys, 2, "generate", "--model", "paper", "--out", str(f))
    assert "not a directory" in line and f.read_text() == "mine"


@pytest.mark.parametrize("kind", ["syntax", "raises", "foreign"])
def test_corrupted_generated_module_at_sim_time_is_one_line(capsys, tmp_path, kind):
    """Item "a corrupted generated module at bhq sim time" (formerly a traceback)."""
    p = _corrupted_module(tmp_path, kind)
    line = _one_line(capsys, 2, "sim", "--model", str(p), "--out", str(tmp_path / "r"))
    assert str(p) in line and "bhq generate" in line


@pytest.mark.parametrize("text", ["x-3", "x-y", "y-5", "x-3.5", "y-x"])
def test_minus_formulas_are_formulas_not_names(text):
    """Item "--path x-3 (no spaces) is taken for a path name ("unknown path 'x-3'"), as are
    x-y, y-5"."""
    from bhq.engine.tasks.paths import load_path

    p = load_path(text)
    assert not p.builtin
    x, y = 3.0, 5.0
    assert p.f(np.array([x, y])) == pytest.approx(eval(text, {"x": x, "y": y}))  # noqa: S307


def test_minus_formulas_companion_a_misspelt_name_is_still_unknown():
    """Companion: a name-like text that is no formula is still "unknown path"."""
    from bhq.engine.tasks.paths import load_path

    with pytest.raises(BhqError, match="unknown path 'circel'"):
        load_path("circel")
    with pytest.raises(BhqError, match="unknown path 'circle-lin'"):
        load_path("circle-lin")


def test_output_folder_is_checked_before_the_run(capsys, tmp_path, monkeypatch):
    """Item "The output folder is checked only after the integration (--out /proc/x after
    7 s of work)": the folder is probed first; the run is never started."""
    import bhq.engine.run.simulate as run

    def never(*a, **k):
        raise AssertionError("the run started although its folder cannot be written")

    monkeypatch.setattr(run, "run_sim", never)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for target in ("/proc/x", str(blocker / "sub")):
        line = _one_line(capsys, 2, "sim", "--path", "circle", "--out", target)
        assert "cannot create output directory" in line or "not a directory" in line


def test_a_run_that_does_not_converge_does_not_say_ok(capsys, tmp_path):
    """Item "--plant-m 1e6 reports "status ok" with |e_p| going from 2 to 2: a run that does
    not converge must not say ok"."""
    out = tmp_path / "r"
    line = _one_line(capsys, 1, "sim", "--path", "circle", "--t-end", "10", "--plant-m", "1e6",
                     "--no-plot", "--out", str(out))  # fmt: skip
    assert "did not converge" in line
    assert json.loads((out / "metrics.json").read_text())["status"] == "not_converged"


def test_regular_model_does_not_report_a_gimbal_lock(capsys, tmp_path):
    """Item "A paper-model run reports "gimbal lock ... Mbar is singular" near beta ~ 0, where
    that model's Mbar is regular: name the real cause"."""
    from bhq.engine.integrate.stop import DIVERGED, GIMBAL_LOCK, REASONS, classify

    f = np.zeros(2, dtype=bool)
    accel = np.array([True, True])
    margin = np.array([1.0, 1e-4])  # |cos beta|: far from the lock, at the lock
    status, reason = classify(f, f, f, accel, f, margin)
    assert status.tolist() == [DIVERGED, GIMBAL_LOCK]
    assert "away from the singular set" in REASONS[reason[0]] and "accel_max" in REASONS[reason[0]]
    # The paper model's SMC, driven beyond tau_max: diverged, for that reason, no lock.
    out = tmp_path / "r"
    line = _one_line(capsys, 1, "sim", "--path", "circle", "--controller", "smc", "--model",
                     "paper", "--disturbance", "900", "--t-end", "3", "--no-plot", "--out",
                     str(out))  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "diverged" and "tau_max" in line and "gimbal" not in line.lower()
    assert not load_model("paper").lock_capable(load_model("paper").parameter_vector())


def test_boundary_layer_zero_is_the_exact_sgn(tmp_path):
    """Item "--boundary-layer 0 is exact sgn in sweep and an error in sim": 0 is the exact
    sgn in sim (the set-valued scheme) as in sweep."""
    from bhq.engine.config import resolve_method, validate
    from bhq.engine.run.simulate import run_sim

    cfg = merge(SimConfig(), {"path": "circle", "controller": "smc", "model": "paper",
                              "boundary_layer": 0.0, "t_end": 1.0})  # fmt: skip
    validate(cfg)
    assert resolve_method(cfg) == "set-valued"
    assert run_sim(cfg).metrics["integrator_method"] == "set-valued"
    sweep_cfg = merge(cfg, {"n": 2})
    validate(sweep_cfg, "sweep")


def test_model_file_raising_system_exit_is_one_line(capsys, tmp_path):
    """Item "a model file that calls raise SystemExit(0) makes generate exit 0 having written
    nothing"."""
    bad = tmp_path / "exits.py"
    bad.write_text("raise SystemExit(0)\n")
    out = tmp_path / "gen"
    line = _one_line(capsys, 2, "generate", "--model", str(bad), "--out", str(out))
    assert str(bad) in line and not out.exists()
    line = _one_line(capsys, 2, "sim", "--model", str(bad), "--out", str(tmp_path / "r"))
    assert str(bad) in line


@pytest.mark.slow
def test_check_out_names_its_folder(capsys, tmp_path):
    """Item "bhq check --out DIR says "generated/ is up to date"": it names DIR."""
    out = tmp_path / "gen"
    assert _main("generate", "--model", "paper", "--out", str(out)) == 0
    capsys.readouterr()
    assert _main("check", "--model", "paper", "--out", str(out), "--states", "20") == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == f"{out}: up to date and every proof passes"


def test_version_and_uncut_command_summaries():
    """Items "No bhq --version" and "bhq --help cuts its summaries mid-sentence ("(Eq.",
    "Figs.")"."""
    from bhq import __version__

    r = run_bhq("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"bhq {__version__}"
    r = run_bhq("--help")
    assert r.returncode == 0
    lines = r.stdout.split("Commands:")[1].strip().splitlines()
    summaries = {ln.split()[0]: ln.split(None, 1)[1].strip() for ln in lines if ln.strip()}
    assert set(summaries) >= {"generate", "check", "show", "paths", "sim", "sweep", "paper"}
    for name, text in summaries.items():
        assert text.endswith("."), (name, text)
        assert not text.endswith(("(Eq.", "Figs.", "...")), (name, text)
    assert summaries["paths"].endswith("(Eq. 36).")
    assert summaries["paper"].endswith("Figs. 5-10 and REPORT.md.")


def test_default_sweep_folder_is_ignored_by_git():
    """Item "the README's sweep writes sweep/ into the checkout, which .gitignore does not
    cover": a sweep's default folder is under out/, which .gitignore covers."""
    from bhq.engine.sweep.identity import default_sweep_dir
    from bhq.engine.sweep.specs import build_specs

    cfg = merge(SimConfig(), {"path": "circle", "controller": "pd", "n": 10})
    d = default_sweep_dir(cfg, build_specs(cfg, ("pd",)))
    assert d.parts[0] == "out"
    assert "/out/" in (ROOT / ".gitignore").read_text().split()


# == Figures =============================================================================
def _layout_problems(fig) -> list[str]:
    """What a reader would object to in a drawn figure: text outside the canvas, panels
    (with their tick labels, axis labels and titles) overlapping each other or the titles,
    a legend over a panel, a point mark or a frame in a panel without a legend entry."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    W, H = fig.canvas.get_width_height()
    out = []

    def cut(bb) -> bool:
        return bb.x0 < -0.5 or bb.y0 < -0.5 or bb.x1 > W + 0.5 or bb.y1 > H + 0.5

    # What is drawn: the figure's own texts, the legends, and each panel with its tick
    # labels, axis labels and title (a panel's tight box; unused tick labels excluded).
    for t in fig.texts:
        if t.get_text().strip() and cut(t.get_window_extent(r)):
            out.append(f"text {t.get_text()!r} is cut off")
    for ax in fig.axes:
        for t in (ax.xaxis.label, ax.yaxis.label, ax.title):
            if t.get_text().strip() and cut(t.get_window_extent(r)):
                out.append(f"text {t.get_text()!r} is cut off")
    boxes = [ax.get_tightbbox(r) for ax in fig.axes]
    for k, b in enumerate(boxes):
        if cut(b):
            out.append(f"panel {k} (with its labels) is cut off: {b.bounds} in {W}x{H}")
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            if boxes[i].overlaps(boxes[j]):
                out.append(f"panels {i} and {j} overlap")
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    for leg in legends:
        lb = leg.get_window_extent(r)
        if cut(lb):
            out.append("a legend is cut off")
        for k, ax in enumerate(fig.axes):
            if lb.overlaps(ax.get_window_extent(r)):
                out.append(f"a legend covers panel {k}")
    for t in fig.texts:
        tb = t.get_window_extent(r)
        for k, b in enumerate(boxes):
            if t.get_text().strip() and tb.overlaps(b):
                out.append(f"title {t.get_text()!r} overlaps panel {k}")
    explained = set()
    frame = False
    for leg in legends:  # what the legend draws (an errorbar's marker is drawn, not a handle)
        for h in leg.findobj(Line2D):
            if h.get_marker() not in (None, "None", ""):
                explained.add(h.get_marker())
        for h in leg.legend_handles:
            if not isinstance(h, Line2D) and hasattr(h, "get_fill") and not h.get_fill():
                frame = True
    for k, ax in enumerate(fig.axes):
        for ln in ax.lines:
            mk = ln.get_marker()
            if mk not in (None, "None", "", ".") and len(ln.get_xdata()) <= 2:
                if mk not in explained:
                    out.append(f"mark {mk!r} in panel {k} has no legend entry")
        for p in ax.patches:
            if isinstance(p, Rectangle) and not p.get_fill() and not frame:
                out.append(f"a frame in panel {k} has no legend entry")
    return out


_FIG_RUNS = {
    "pd-parabola": {"path": "parabola"},
    "smc-disturbed": {"path": "circle", "controller": "smc", "model": "paper",
                      "disturbance": "sin:5:1", "plant": {"m": 2.4}, "t_end": 30.0},
    "gimbal-lock": {"path": "circle", "t_end": 3.0, "plant": {"m": 2.4}},
    "kinematic-line": {"path": "line", "controller": "kinematic", "t_end": 20.0},
    "formula": {"path": "x**2/36 + y**2/16 - 1", "t_end": 20.0},
}  # fmt: skip
_RESULTS: dict[str, object] = {}


def _res(key: str):
    from bhq.engine.run.simulate import run_sim

    if key not in _RESULTS:
        _RESULTS[key] = run_sim(merge(SimConfig(), _FIG_RUNS[key]))
    return _RESULTS[key]


def _run_figs(key: str) -> dict:
    from bhq.engine.figures import run as plots

    return plots.draw_run(plots.figure_data(_res(key)))


@pytest.mark.parametrize("key", list(_FIG_RUNS))
def test_run_figures_nothing_cut_off_covered_or_unexplained(key):
    """Items "axis labels cut off at the bottom; legends cover the path and the first
    seconds of the curves; the stop markers (x) are not in the legend" for every figure of
    a run (engine/plots.py): no text off the canvas, no panel over another or under a
    legend, every point mark and frame in a legend."""
    figs = _run_figs(key)
    assert {"path.png", "error.png", "velocity.png"} <= set(figs)
    for name, fig in figs.items():
        assert _layout_problems(fig) == [], name


@pytest.mark.parametrize(
    "kw",
    [
        {"path": "x-3", "controller": "kinematic", "t_end": 2.0},  # e_p = 0 throughout
        {"path": "circle", "disturbance": "900", "t_end": 3.0},  # stops at t = 0
        {"path": "circle", "controller": "open-loop", "inputs": "0.01, 0", "t_end": 5.0},
    ],
    ids=["on-the-path", "stopped-at-0", "open-loop"],
)
def test_degenerate_runs_still_get_their_figures(kw):
    """Item "nothing crashes" for the figures: a run that never leaves its path, one whose
    data end at t = 0 and an open loop are drawn without an error, and readably."""
    from bhq.engine.figures import run as plots
    from bhq.engine.run.simulate import run_sim

    res = run_sim(merge(SimConfig(), kw))
    figs = plots.draw_run(plots.figure_data(res))
    assert "path.png" in figs
    for name, fig in figs.items():
        assert _layout_problems(fig) == [], name
    assert all(
        b[:8] == b"\x89PNG\r\n\x1a\n" for b in plots.render_run(plots.figure_data(res)).values()
    )


def test_layout_check_companion_flags_a_bad_figure():
    """Companion: the checker above flags a label off the canvas, a legend over the data
    and an unexplained stop marker (it can fail)."""
    from bhq.engine.figures.kit import new_figure

    fig = new_figure(4.0, 3.0)
    ax = fig.add_axes((0.15, 0.02, 0.8, 0.9))  # no room for the x label
    ax.plot([0, 1], [0, 1], label="data")
    ax.plot([1], [1], "x")
    ax.set_xlabel("t (s)")
    ax.legend(loc="center")
    problems = " | ".join(_layout_problems(fig))
    assert "'t (s)' is cut off" in problems
    assert "legend covers panel 0" in problems
    assert "mark 'x' in panel 0 has no legend entry" in problems


def test_stop_marker_is_in_every_figure_and_legend():
    """Item "the stop markers (x) are not in the legend": a run that stops early marks its
    last point with x in each figure, and each legend says so with its status and time."""
    figs = _run_figs("gimbal-lock")
    for name, fig in figs.items():
        marks = [ln for ax in fig.axes for ln in ax.lines if ln.get_marker() == "x"]
        assert marks, name
        texts = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
        assert any("gimbal_lock at t = " in t for t in texts), (name, texts)


def test_smc_torque_start_up_has_its_own_panel_and_tau1_tau2_differ():
    """Items "in SMC runs tau1 lies under tau2 and the start-up spike sets the scale": the
    torque figure has a start-up panel at full scale and a main panel scaled to the rest
    of the run; tau1 and tau2 differ in style (they coincide under the common 5 sin t)."""
    res = _res("smc-disturbed")
    fig = _run_figs("smc-disturbed")["torque.png"]
    main, side = fig.axes
    peak = float(np.nanmax(np.abs(res.tau)))
    late = float(np.nanmax(np.abs(res.tau[res.t > 3.0])))
    lo, hi = main.get_ylim()
    assert hi < 0.5 * peak and hi >= late  # the rest of the run fills the main panel
    slo, shi = side.get_ylim()
    assert shi >= peak * 0.99 or slo <= -peak * 0.99
    assert side.get_xlim()[1] < 0.1 * res.t[-1]
    t1, t2 = main.lines[0], main.lines[1]
    assert (t1.get_linestyle(), t1.get_color()) != (t2.get_linestyle(), t2.get_color())
    assert t1.get_linestyle() != t2.get_linestyle() and t1.get_linewidth() > t2.get_linewidth()


def test_start_up_split_companion_no_spike_no_panel():
    """Companion: a torque without a start-up spike keeps one panel (the rule can say no)."""
    from bhq.engine.figures.view import startup_split

    t = np.linspace(0, 30, 1501)
    assert startup_split([t], [np.column_stack([5 * np.sin(t), 5 * np.cos(t)])]) is None
    spiky = np.column_stack([5 * np.sin(t), 5 * np.sin(t)])
    spiky[0] = (-46.0, 43.0)
    sp = startup_split([t], [spiky])
    assert sp is not None and sp["peak"] == 46.0 and sp["ylim"][1] < 6.0


def test_path_figure_shows_the_whole_path_and_names_disturbance_and_model_error():
    """Item "path.png zooms to 2.5 m so only a short arc of the path shows, and the title
    omits disturbance and model error": the circle is shown whole beside a zoom on the
    run, and the titles name the disturbance and the model error."""
    from matplotlib.text import Text

    res = _res("smc-disturbed")
    fig = _run_figs("smc-disturbed")["path.png"]
    whole, zoom = fig.axes
    x0, x1 = whole.get_xlim()
    y0, y1 = whole.get_ylim()
    assert x0 < -4 and x1 > 4 and y0 < -4 and y1 > 4  # the circle of radius 4, all of it
    drawn = np.concatenate([ln.get_xydata() for ln in whole.lines if len(ln.get_xdata()) > 50])
    r = np.hypot(drawn[:, 0], drawn[:, 1])
    assert np.sum(np.abs(r - 4) < 0.05) > 200 and drawn[:, 0].min() < -3.9
    zx = zoom.get_xlim()
    run = res.q[:, 0]
    assert zx[0] <= run.min() and zx[1] >= run.max() and zx[1] - zx[0] < 1.5
    texts = " ".join(t.get_text() for t in fig.findobj(Text))
    assert "d = 5 sin(1 t) N m" in texts and "model error: plant m = 2.4 (controller 2)" in texts


def test_whole_path_companion_unbounded_paths_and_jumps():
    """Companion: an unbounded path is shown over the square near the run, not its whole
    length; the jump of circle-line at x = 1 is not drawn as a piece of the path."""
    from bhq.engine.figures.view import SEARCH_HALF, path_view
    from bhq.engine.tasks.paths import load_path

    xy = np.array([[3.0, 3.0], [2.6, 3.05]])
    v = path_view(load_path("line"), xy)
    assert v["window"][1] - v["window"][0] <= 2 * SEARCH_HALF * 1.2

    class Jump:  # f = circle for x > 1, line y = 5 for x <= 1: a sign change, no zero, at x = 1
        def f(self, xy):
            x, y = xy[..., 0], xy[..., 1]
            return np.where(x > 1, x**2 + y**2 - 16, y - 5)

        def __call__(self, xy):
            x, y = xy[:, 0], xy[:, 1]
            circ = x > 1
            one = np.ones_like(x)
            return np.column_stack([self.f(xy), np.where(circ, 2 * x, 0 * one),
                                    np.where(circ, 2 * y, one)])  # fmt: skip

    v = path_view(Jump(), xy)
    pts = np.concatenate(v["lines"])
    on_line = pts[np.abs(pts[:, 1] - 5) < 1e-6]
    assert on_line.size and on_line[:, 0].max() <= 1.0 + 0.1
    jump = pts[(np.abs(pts[:, 0] - 1) < 0.06) & (pts[:, 1] > 4.1) & (pts[:, 1] < 4.8)]
    assert jump.size == 0, jump


def _paper_runs(keys: tuple[str, ...]):
    from bhq.engine.paper import SCENARIOS, PaperRun, _summarise
    from bhq.engine.run.simulate import run_sim

    out = []
    for sc in SCENARIOS:
        if sc.key in keys:
            res = run_sim(merge(SimConfig(), {**sc.settings, "plot": False}))
            out.append(PaperRun(sc, res, _summarise(sc, res)))
    return out


_FIG9 = ("fig9-smc-paper", "fig9-smc-sat-paper", "fig9-smc-ball", "fig9-smc-sat-ball",
         "fig9-smc-ball-nodist")  # fmt: skip


def test_paper_figures_nothing_cut_off_covered_or_unexplained():
    """Items "Paper Figs 5-10: axis labels cut off at the bottom; legends cover the path and
    the first seconds of the curves; the stop markers (x) are not in the legend; in SMC
    runs tau1 lies under tau2 and the start-up spike sets the scale" for Fig. 9 (five runs,
    three of them stopped) and Fig. 5 (engine/paper.py)."""
    from bhq.engine import paper
    from bhq.engine.figures.kit import rc
    from bhq.engine.figures.paper import draw_figure

    runs9 = _paper_runs(_FIG9)
    with rc():
        fig9 = draw_figure(paper.figure_data(9, runs9))
    assert _layout_problems(fig9) == []
    texts = [t.get_text() for t in fig9.legends[0].get_texts()]
    assert (
        any(t.startswith("×") for t in texts) and sum("gimbal_lock at t" in t for t in texts) == 3
    )
    # path, zoom, distance; velocities dbeta, dphi, speed; torques, P_hat
    assert len(fig9.axes) == 8
    tau_axes = fig9.axes[6]
    peak = max(float(np.nanmax(np.abs(r.res.tau))) for r in runs9)
    assert tau_axes.get_ylim()[1] < 0.5 * peak
    styles = {ln.get_linestyle() for ln in tau_axes.lines if len(ln.get_xdata()) > 2}
    assert len(styles) >= 2  # tau1 and tau2 drawn differently
    with rc():
        fig5 = draw_figure(paper.figure_data(5, _paper_runs(("fig5-pd-paper", "fig5-pd-ball"))))
    assert _layout_problems(fig5) == []


def test_fig5_and_fig8_do_not_look_the_same():
    """Item "Figs 5 and 8 look the same": each shows its whole path near the runs; Fig. 5
    the whole circle, Fig. 8 the circle's arc and the line y = 5 (and not the circle's far
    side, which is not part of f4)."""
    from bhq.engine import paper

    d5 = paper.figure_data(5, _paper_runs(("fig5-pd-paper",)))
    d8 = paper.figure_data(8, _paper_runs(("fig8-pd-paper",)))
    p5, p8 = np.concatenate(d5["view"]["lines"]), np.concatenate(d8["view"]["lines"])
    assert p5[:, 0].min() < -3.9  # the whole circle
    # the line y = 5 (the zero contour of the segments' product: a grid's interpolation off)
    assert np.any(np.abs(p8[:, 1] - 5.0) < 1e-2)
    assert not np.any((p8[:, 0] < 0.9) & (np.abs(np.hypot(p8[:, 0], p8[:, 1]) - 4) < 0.05))


def _hist_inputs(samples: dict[str, np.ndarray]):
    records, ctrl = [], {}
    for c, e in samples.items():
        records += [{"controller": c, "final_abs_e_p": float(v), "status": "ok"} for v in e]
        ctrl[c] = {"by_amplitude": [{"amplitude": 0.0, "n": len(e), "rate": 1.0,
                                     "ci95": [0.8, 1.0]}]}  # fmt: skip
    summary = {"path": "circle", "model": "paper", "n": 30, "t_end": 10.0, "controllers": ctrl}
    return records, summary


def _bar_widths(fig, color_index: int) -> list[float]:
    from matplotlib.colors import to_rgb

    from bhq.engine.figures.kit import COLORS

    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    ax = fig.axes[0]
    want = to_rgb(COLORS[color_index])
    return [p.get_window_extent(r).width for p in ax.patches
            if p.get_height() > 0 and np.allclose(p.get_facecolor()[:3], want)]  # fmt: skip


def test_histogram_bins_come_from_the_data():
    """Item "final_error_hist.png shows no SMC bars when all values lie within 1e-9 of each
    other (bins thinner than a pixel): choose bins from the data, log-scaled where the
    values span decades"."""
    from bhq.engine.figures.histograms import hist_bins
    from bhq.engine.figures.sweep import draw_sweep, sweep_data

    rng = np.random.default_rng(1)
    pd_e = 10.0 ** rng.uniform(-4, 1.7, 30)  # spans decades
    smc_e = 8.8e-5 + 1e-10 * rng.uniform(0, 1, 30)  # within 1e-9 of each other
    edges, log = hist_bins([pd_e, smc_e])
    assert log and edges[0] <= smc_e.min() and edges[-1] >= pd_e.max()
    for samples in ({"pd": pd_e, "smc": smc_e}, {"smc": smc_e}):
        fig = draw_sweep(sweep_data(*_hist_inputs(samples)))["final_error_hist.png"]
        assert _layout_problems(fig) == []
        k = list(samples).index("smc")
        widths = _bar_widths(fig, k)
        assert widths and max(widths) >= 3.0, widths  # a bar a reader sees
    fig = draw_sweep(sweep_data(*_hist_inputs({"pd": pd_e, "smc": smc_e})))
    assert fig["final_error_hist.png"].axes[0].get_xscale() == "log"
    assert _layout_problems(fig["success_vs_amplitude.png"]) == []


def test_histogram_bins_companion_linear_when_no_decades():
    """Companion: values within one decade get linear bins spanning them."""
    from bhq.engine.figures.histograms import hist_bins

    e = np.linspace(1.0, 3.0, 50)
    edges, log = hist_bins([e])
    assert not log and edges[0] <= 1.0 and edges[-1] >= 3.0 and 5 <= len(edges) - 1 <= 40


def test_decimation_keeps_every_peak():
    """Same figures item ("scales that show the part that matters", kept cheap): the
    decimated series keep each bucket's minimum and maximum, so a one-sample spike stays."""
    from bhq.engine.figures.view import decimate

    t = np.linspace(0, 1, 200001)
    y = np.sin(40 * t)
    y[12345] = 50.0
    i = decimate(y)
    assert len(i) < 5000 and 12345 in i and i[0] == 0 and i[-1] == len(t) - 1
    assert y[i].max() == 50.0 and y[i].min() == y.min()
