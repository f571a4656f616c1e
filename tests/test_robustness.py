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
from bhq.engine.models import load_model
from bhq.engine.settings import SimConfig, merge

from bhq.errors import BhqError

from .conftest import ROOT, run_bhq


def _main(*argv: str) -> int:
    from bhq.cli.app import main

    return main(list(argv))


def _one_line(capsys, rc_expected: int, *argv: str) -> str:
    """Run ``bhq ARGV`` in process; its stderr must be exactly one line."""
    capsys.readouterr()
    rc = _main(*argv)
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert rc == rc_expected, (rc, cap.err)
    assert len(lines) == 1, cap.err
    assert "Traceback" not in cap.err
    return lines[0]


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
    import bhq.engine.paths as paths

    monkeypatch.setattr(paths, "FORMULA_TIME_LIMIT", 0.5)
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
    from bhq.engine.paths import load_path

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

    import bhq.engine.progress as pr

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


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_ends_sim_with_one_line(tmp_path, sig, code):
    """Items "Ctrl-C on bhq sim prints nothing (exit 130)" and "SIGINT and SIGTERM end the
    command ... within 2 s, printing one line, leaving finished outputs intact and no
    temporary files": the signal is sent mid-run (once its progress bar shows)."""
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
        proc.send_signal(sig)
        rest, waited = _drain(master, proc, 2.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    assert proc.returncode == code and waited < 2.0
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
    import bhq.engine.run as run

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
    from bhq.engine.rundir import default_run_dir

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
    from bhq.engine.paths import load_path

    p = load_path(text)
    assert not p.builtin
    x, y = 3.0, 5.0
    assert p.f(np.array([x, y])) == pytest.approx(eval(text, {"x": x, "y": y}))  # noqa: S307


def test_minus_formulas_companion_a_misspelt_name_is_still_unknown():
    """Companion: a name-like text that is no formula is still "unknown path"."""
    from bhq.engine.paths import load_path

    with pytest.raises(BhqError, match="unknown path 'circel'"):
        load_path("circel")
    with pytest.raises(BhqError, match="unknown path 'circle-lin'"):
        load_path("circle-lin")


def test_output_folder_is_checked_before_the_run(capsys, tmp_path, monkeypatch):
    """Item "The output folder is checked only after the integration (--out /proc/x after
    7 s of work)": the folder is probed first; the run is never started."""
    import bhq.engine.run as run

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
    from bhq.engine.batch import DIVERGED, GIMBAL_LOCK, REASONS, classify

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
    from bhq.engine.run import run_sim
    from bhq.engine.settings import resolve_method, validate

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
    from bhq.engine.sweep import build_specs, default_sweep_dir

    cfg = merge(SimConfig(), {"path": "circle", "controller": "pd", "n": 10})
    d = default_sweep_dir(cfg, build_specs(cfg, ("pd",)))
    assert d.parts[0] == "out"
    assert "/out/" in (ROOT / ".gitignore").read_text().split()
