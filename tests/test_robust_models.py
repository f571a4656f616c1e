"""Issue 20, "Nothing of the user's is ever deleted, and every failure is one line": model
files and the model cache.

* hostile model files (tests/models/hostile/) through ``bhq sim``, ``generate``, ``show`` and
  ``check``: one line, exit 2, nothing cached, within the limit plus 2 s;
* the child process a model file runs in (:func:`bhq.engine.limits.run_isolated`);
* validation of a model before anything is generated (:func:`bhq.codegen.model.validate`);
* a user's model never writes into the package, nor over a file that is not a generated module;
* the cache heals (an entry checked on load, moved aside and regenerated once);
* full disks, read-only folders and the umask.

Derivations are slow (a paper-like model: ~5 s), so one real derivation (the ``mini``
fixture) is shared; the tests of the cache's logic replace the derivation in the child by
that fixture's module text (the child is forked: it sees the test's monkeypatches).
"""

from __future__ import annotations

import ast
import builtins
import errno
import hashlib
import itertools
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sympy as sp

from bhq.codegen.model import (
    RESERVED_NAMES,
    RESERVED_PATTERN,
    Body,
    Joint,
    ModelError,
    ModelSpec,
    Parameter,
    validate,
)
from bhq.errors import BhqError

from .conftest import ROOT, one_line
from .conftest import bhq_main as _main

HOSTILE = ROOT / "tests" / "models" / "hostile"
LIMIT = 3.0

#: Each hostile file and a fragment its one line must hold.
CASES = {
    "exit_at_import": "exited with code 0 at import, before defining MODEL",
    "c_loop": "took longer than",
    "raises": "ValueError at line 5: the inertia table is missing",
    "nan_default": "parameter I has default nan, not finite",
    "keyword_name": "parameter name 'lambda' is a Python keyword",
    "duplicate_names": "parameter 'm' is declared twice",
    "no_bodies": "has no bodies",
    "missing_parent": "hangs on body 'nosuch'",
    "zero_axis": "has a zero axis",
    "named_paths": "names its model 'paths', a module of bhq's generated package",
    "named_ball": "names its model 'ball', a module of bhq's generated package",
}


def _bhq(
    *args: str, cache: Path, cwd: Path | None = None
) -> tuple[subprocess.CompletedProcess, float]:
    env = dict(os.environ, BHQ_CACHE_DIR=str(cache), MPLBACKEND="Agg")
    env.pop("PYTHONHASHSEED", None)
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "bhq.cli.app", *args],
        capture_output=True, text=True, cwd=cwd or ROOT, env=env, timeout=120,
    )  # fmt: skip
    return r, time.monotonic() - t0


def _one_line(r: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def _command(cmd: str, model: Path, tmp: Path) -> tuple[str, ...]:
    lim = f"{LIMIT:g}"
    if cmd == "sim":
        return ("sim", "--model", str(model), "--derive-time-limit", lim, "--time-limit", lim,
                "--no-plot", "--out", str(tmp / "run"))  # fmt: skip
    if cmd == "check":
        return ("check", "--model", str(model), "--out", str(tmp / "gen"), "--time-limit", lim)
    return (cmd, "--model", str(model), "--time-limit", lim)


# == Hostile model files ==================================================================
_RUNS = [(name, cmd) for name in CASES for cmd in ("sim", "generate")]
# A model named like a module of the package is refused where a module would be written
# (generate); a run only caches it under its file's name, so it is not refused there.
_RUNS = [(n, c) for n, c in _RUNS if not (n.startswith("named_") and c == "sim")]
_RUNS += [(n, c) for n in ("exit_at_import", "c_loop", "raises") for c in ("show", "check")]


@pytest.mark.parametrize("name, cmd", _RUNS, ids=[f"{n}-{c}" for n, c in _RUNS])
def test_hostile_model_file_is_one_line_exit_2_nothing_cached(tmp_path, name, cmd):
    """Item "a model file is executed in the main process without isolation" and "bad
    models are not refused before generation": each hostile file gives one line naming what
    it did, exit 2, no cache entry and no output, within the limit plus 2 s (the C loop
    ignores every alarm: only the child process can be bounded)."""
    cache = tmp_path / "cache"
    model = HOSTILE / f"{name}.py"
    r, took = _bhq(*_command(cmd, model, tmp_path), cache=cache)
    line = _one_line(r)
    assert CASES[name] in line, line
    assert str(model) in line
    assert took < LIMIT + 2, took
    assert not [p for p in cache.rglob("*") if p.is_file()], list(cache.rglob("*"))
    assert not (tmp_path / "run").exists() and not (tmp_path / "gen").exists()


def test_hostile_files_are_never_collected_by_pytest():
    """The hostile files must only ever be imported by bhq (in its child process)."""
    assert not list(HOSTILE.glob("test_*.py")) and not list(HOSTILE.glob("*_test.py"))
    assert sorted(p.stem for p in HOSTILE.glob("*.py")) == sorted(CASES)


def test_sigterm_kills_a_child_stuck_in_c_within_2_s(tmp_path):
    """Item "a C-level endless loop at import ignores --derive-time-limit and SIGTERM": the
    parent's SIGTERM ends the command with its one line and exit 143 within 2 s, and the
    child deriving the file is gone (killed and reaped)."""
    env = dict(os.environ, BHQ_CACHE_DIR=str(tmp_path / "cache"), MPLBACKEND="Agg")
    proc = subprocess.Popen(
        [sys.executable, "-m", "bhq.cli.app", "sim", "--model", str(HOSTILE / "c_loop.py"),
         "--derive-time-limit", "60", "--no-plot", "--out", str(tmp_path / "r")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env,
    )  # fmt: skip
    children: list[int] = []
    deadline = time.monotonic() + 30
    while not children and time.monotonic() < deadline:  # the child that runs the file
        time.sleep(0.1)
        try:
            text = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text()
        except OSError:
            pytest.skip("no /proc children list here")
        children = [int(c) for c in text.split()]
    assert children, "no child process was started for the model file"
    time.sleep(0.5)  # inside the loop by now
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert time.monotonic() - t0 < 2.0
    assert proc.returncode == 143, err
    assert err.strip().splitlines() == [
        "bhq: interrupted by SIGTERM; no partial output was written (earlier outputs are intact)"
    ]
    for pid in children:
        assert not Path(f"/proc/{pid}").exists(), f"child {pid} outlived its parent"


# == The child process ====================================================================
def test_run_isolated_bounds_a_loop_in_c_and_reports_how_the_child_ended():
    """The limit holds for work that never returns to the interpreter; a child that exits
    says its code; one that raises says its exception; events and the result arrive."""
    from bhq.engine.limits import ChildDied, ChildRaised, TimeLimitError, run_isolated

    t0 = time.monotonic()
    with pytest.raises(TimeLimitError, match="too slow"):
        run_isolated(lambda emit: sum(itertools.repeat(0)), 0.5, "too slow")
    assert time.monotonic() - t0 < 1.5
    with pytest.raises(ChildDied, match="exited with code 3") as died:
        run_isolated(lambda emit: (emit("imported"), os._exit(3)), 5, "")
    assert died.value.events == ["imported"]
    with pytest.raises(ChildRaised, match="ZeroDivisionError: division by zero"):
        run_isolated(lambda emit: 1 / 0, 5, "")
    seen = []

    def work(emit):
        emit(("loaded", "x"))
        return {"text": "y" * 300_000}  # more than a pipe holds

    assert run_isolated(work, 5, "", seen.append) == {"text": "y" * 300_000}
    assert seen == [("loaded", "x")]


def test_run_isolated_limit_bounds_the_work_not_bhqs_own_imports():
    """``prepare`` (bhq's imports in the child) runs before the limit starts, as the imports
    of the in-process derivation ran before its alarm; the work itself is still bounded."""
    from bhq.engine.limits import TimeLimitError, run_isolated

    assert run_isolated(lambda emit: "done", 0.3, "", prepare=lambda: time.sleep(0.6)) == "done"
    t0 = time.monotonic()
    with pytest.raises(TimeLimitError):
        run_isolated(lambda emit: time.sleep(30), 0.3, "", prepare=lambda: time.sleep(0.2))
    assert time.monotonic() - t0 < 2


def test_run_isolated_kills_the_child_when_the_parent_stops_waiting():
    """An ``on_event`` that raises (a refused model name) stops the child at once: the call
    returns long before the child's work would end, and the child is reaped."""
    from bhq.engine.limits import run_isolated

    def work(emit):
        emit(os.getpid())
        time.sleep(60)

    pids = []

    def stop(pid):
        pids.append(pid)
        raise BhqError("refused")

    t0 = time.monotonic()
    with pytest.raises(BhqError, match="refused"):
        run_isolated(work, 30, "", stop)
    assert time.monotonic() - t0 < 5
    with pytest.raises(ChildProcessError):
        os.waitpid(pids[0], os.WNOHANG)  # already reaped


def test_run_isolated_kills_what_the_child_started_too():
    """A model file that starts a process of its own (a pool, a subprocess) and then hangs:
    at the limit the child's whole process group is killed, the grandchild included."""
    from bhq.engine.limits import TimeLimitError, run_isolated

    pids = []

    def work(emit):
        p = subprocess.Popen(["sleep", "60"])
        emit(p.pid)
        sum(itertools.repeat(0))

    with pytest.raises(TimeLimitError):
        run_isolated(work, 1.0, "too slow", pids.append)
    assert pids
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and _alive(pids[0]):
        time.sleep(0.05)
    assert not _alive(pids[0]), f"grandchild {pids[0]} outlived the child"


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting to be reaped by init does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


# == Validation ===========================================================================
R, m, I = sp.symbols("R m I", positive=True)
_STD = (Parameter(R, 0.1, "m", "radius"), Parameter(m, 2.0, "kg", "mass"),
        Parameter(I, 6.67e-4, "kg m^2", "inertia"))  # fmt: skip
_SHELL = (Body("shell", m, I * sp.eye(3)),)


def _spec(params=_STD, bodies=_SHELL, joints=(), **kw) -> ModelSpec:
    return ModelSpec("v", "d", tuple(params), R, tuple(bodies), tuple(joints), **kw)


def _par(name: str, default=1.0, **assumptions) -> Parameter:
    return Parameter(sp.Symbol(name, **assumptions), default, "1", name)


def _joint(parent="shell", axis=(1, 0, 0), coord="alpha", child="bob", mass=m):
    return Joint("motor1", parent, Body(child, mass, I * sp.eye(3)), sp.Matrix(axis),
                 sp.Symbol(coord))  # fmt: skip


_BAD = {
    "nan default": (dict(params=_STD + (_par("c0", float("nan")),)), "not finite"),
    "inf default": (dict(params=_STD + (_par("c0", float("inf")),)), "not finite"),
    "text default": (dict(params=_STD + (_par("c0", "abc"),)), "not a number"),
    "positive declared, negative default": (
        dict(params=_STD + (_par("c0", -1.0, positive=True),)), "declared positive"),
    "keyword": (dict(params=_STD + (_par("lambda"),)), "is a Python keyword"),
    "soft keyword": (dict(params=_STD + (_par("match"),)), "is a Python keyword"),
    "not an identifier": (dict(params=_STD + (_par("a b"),)), "not a valid Python identifier"),
    "underscore": (dict(params=_STD + (_par("_x0"),)), "starts with '_'"),
    "numpy": (dict(params=_STD + (_par("numpy"),)), "uses itself"),
    "q": (dict(params=_STD + (_par("q"),)), "uses itself"),
    "a gain": (dict(params=_STD + (_par("g_C"),)), "uses itself"),
    "a built-in": (dict(params=_STD + (_par("max"),)), "built-in"),
    "duplicate": (dict(params=_STD + (_par("m"),)), "declared twice"),
    "suffix clash": (dict(params=_STD + (_par("m_c"),)), "clashes with the name"),
    "shell coordinate": (dict(params=_STD + (_par("beta"),)), "coordinate of the shell"),
    "shell rate": (dict(params=_STD + (_par("dphi"),)), "coordinate of the shell"),
    "radius not a parameter": (dict(params=_STD[1:]), "radius R is not one of its parameters"),
    "no bodies": (dict(bodies=()), "has no bodies"),
    "missing parent": (dict(joints=(_joint(parent="nosuch"),)), "hangs on body 'nosuch'"),
    "zero axis": (dict(joints=(_joint(axis=(0, 0, 0)),)), "has a zero axis"),
    "nan axis": (dict(joints=(_joint(axis=(sp.nan, 0, 0)),)), "axis"),
    "symbolic axis": (dict(joints=(_joint(axis=(sp.Symbol("zz"), 0, 0)),)), "not a number"),
    "coordinate keyword": (dict(joints=(_joint(coord="for"),)), "is a Python keyword"),
    "coordinate is a parameter": (dict(joints=(_joint(coord="m"),)), "already a coordinate"),
    "coordinate is a shell coordinate": (dict(joints=(_joint(coord="psi"),)), "already"),
    "parameter is a joint rate": (
        dict(params=_STD + (_par("dalpha"),), joints=(_joint(),)), "the rate dalpha of its coordinate"),
    "duplicate body": (dict(joints=(_joint(child="shell"),)), "body 'shell' is declared twice"),
    "massless body": (dict(bodies=(Body("shell", 0, I * sp.eye(3)),)), "mass that is not"),
    "nan gravity": (dict(gravity=sp.nan), "gravity"),
}  # fmt: skip


@pytest.mark.parametrize("kw, fragment", list(_BAD.values()), ids=list(_BAD))
def test_a_model_that_cannot_be_generated_is_refused_in_one_line(kw, fragment):
    """Item "bad models are not refused before generation": each is a ModelError of one
    line naming the problem (validate runs before any derivation)."""
    with pytest.raises(ModelError) as exc:
        validate(_spec(**kw))
    msg = str(exc.value)
    assert fragment in msg and "\n" not in msg, msg


def test_validation_companion_every_real_model_passes():
    """Companion: the built-ins, the tests' own models and a jointed model pass."""
    from bhq.codegen.models import load_model

    for name in ("ball", "paper", "bhq1", str(ROOT / "docs" / "examples" / "my_ball.py")):
        validate(load_model(name))
    validate(_spec(joints=(_joint(),)))
    validate(_spec(params=_STD + (_par("e", 0.002, positive=True), _par("Iz"))))


def _model_own_names(mod) -> set[str]:
    own = {p.name for p in mod.PARAMETERS}
    own |= {f"{n}{s}" for n in own for s in ("_c", "_p")}
    return own | set(mod.Q_NAMES) | {f"d{q}" for q in mod.Q_NAMES}


@pytest.mark.parametrize("name", ["ball", "paper", "bhq1"])
def test_reserved_names_cover_every_name_of_a_generated_module(name):
    """Every name a committed generated module uses that is not the model's own (its
    parameters, coordinates and rates) is reserved: a parameter of that name is refused."""
    import importlib

    mod = importlib.import_module(f"bhq.generated.{name}")
    tree = ast.parse(Path(mod.__file__).read_text(encoding="utf-8"))
    used: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            used.add(node.id)
        elif isinstance(node, ast.arg):
            used.add(node.arg)
        elif isinstance(node, ast.FunctionDef):
            used.add(node.name)
        elif isinstance(node, ast.alias):
            used.add(node.asname or node.name)
    own = _model_own_names(mod)
    loose = sorted(
        n for n in used - own
        if not n.startswith("_") and n not in RESERVED_NAMES and not RESERVED_PATTERN.match(n)
        and not hasattr(builtins, n)
    )  # fmt: skip
    assert not loose, loose


def test_a_reserved_model_name_is_refused_unless_it_is_the_builtins_own_source(tmp_path):
    from bhq.codegen.models import refuse_reserved_name

    refuse_reserved_name("ball", ROOT / "bhq_codegen" / "models" / "ball.py")
    refuse_reserved_name("ball", "./bhq_codegen/models/../models/ball.py")
    copy = tmp_path / "ball.py"
    shutil.copy(ROOT / "bhq_codegen" / "models" / "ball.py", copy)
    for name in ("ball", "paths", "__init__", "bhq1"):
        with pytest.raises(BhqError, match="a module of bhq's generated package"):
            refuse_reserved_name(name, copy)
    refuse_reserved_name("my_ball", copy)


# == One real derivation, shared ==========================================================
def _package_bytes() -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((ROOT / "generated").glob("*.py"))}


@pytest.fixture(scope="module")
def mini(tmp_path_factory):
    """A paper-like model file ``mini.py`` outside the repository, generated once with
    ``bhq generate --model mini.py`` (no --out) into its own cache: the folder, the cache,
    the run's output and the package's generated/ bytes just before."""
    d = tmp_path_factory.mktemp("mini")
    src = (ROOT / "bhq_codegen" / "models" / "paper.py").read_text(encoding="utf-8")
    (d / "mini.py").write_text(src.replace('name="paper"', 'name="mini"'), encoding="utf-8")
    before = _package_bytes()
    r, took = _bhq("generate", "--model", "mini.py", cache=d / "cache", cwd=d)
    assert r.returncode == 0, r.stderr
    (entry,) = (d / "cache" / "models").glob("mini-*.py")
    return {"dir": d, "src": d / "mini.py", "cache": d / "cache", "entry": entry,
            "body": entry.read_text(encoding="utf-8").partition("\n")[2], "run": r,
            "before": before, "took": took}  # fmt: skip


@pytest.mark.slow
def test_generate_without_out_writes_the_cache_not_the_package(mini):
    """Item "bhq generate --model FILE without --out writes into the installed package": it
    writes the cache entry a run uses (and says where); generated/ is unchanged byte for
    byte; a run then finds the entry (no "first use")."""
    assert _package_bytes() == mini["before"]
    assert not (ROOT / "generated" / "mini.py").exists()
    out = mini["run"].stdout
    assert f"wrote {mini['entry']}" in out and "model cache" in out
    head = mini["entry"].read_text(encoding="utf-8").partition("\n")[0]
    assert head.startswith("# bhq model cache entry: key ") and " sha256 " in head
    from bhq.engine.model.load import cache_entry

    os.environ["BHQ_CACHE_DIR"], old = str(mini["cache"]), os.environ.get("BHQ_CACHE_DIR")
    try:
        assert cache_entry(mini["src"])[0] == mini["entry"]
    finally:
        if old is None:
            os.environ.pop("BHQ_CACHE_DIR")
        else:
            os.environ["BHQ_CACHE_DIR"] = old
    r, _ = _bhq("generate", "--model", "mini.py", cache=mini["cache"], cwd=mini["dir"])
    assert r.returncode == 0 and "up to date" in r.stdout, r.stdout + r.stderr


@pytest.fixture
def cache(mini, tmp_path, monkeypatch):
    """A copy of the mini model's cache, and the derivation in the child replaced by the
    fixture's module text (the cache's logic is under test, not SymPy)."""
    c = tmp_path / "cache"
    shutil.copytree(mini["cache"], c)
    monkeypatch.setenv("BHQ_CACHE_DIR", str(c))
    import bhq.codegen.pipeline as pipeline

    log = tmp_path / "derived.txt"  # the child's record (a list would stay in the child)

    def fake_derive(spec, source=None):
        with open(log, "a", encoding="utf-8") as fh:
            fh.write(spec.name + "\n")
        return spec

    monkeypatch.setattr(pipeline, "derive", fake_derive)
    monkeypatch.setattr(pipeline, "module_text", lambda d, command=None: mini["body"])
    return {"dir": c, "entry": c / "models" / mini["entry"].name, "src": mini["src"],
            "calls": lambda: log.read_text().split() if log.exists() else []}  # fmt: skip


def _load(capsys, src: Path):
    from bhq.engine.model.load import load_model

    capsys.readouterr()
    model = load_model(str(src))
    return model, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("damage", ["truncated", "hand-edited", "no header", "not utf-8"])
def test_a_damaged_cache_entry_is_moved_aside_and_regenerated(capsys, cache, damage):
    """Item "the model cache does not heal": a damaged entry is noticed on load, moved aside
    (kept as ``.bad-1``, never deleted) and regenerated, in one line; the run goes on."""
    entry = cache["entry"]
    good = entry.read_bytes()
    bad = {
        "truncated": good[: len(good) // 2],
        "hand-edited": good.replace(b"Parameter('I', 0.000667", b"Parameter('I', 0.000999"),
        "no header": good.partition(b"\n")[2],
        "not utf-8": good[:-10] + b"\xff\xfe\n",
    }[damage]
    assert bad != good
    entry.write_bytes(bad)
    model, err = _load(capsys, cache["src"])
    assert len(err) == 1 and "moved aside" in err[0] and "regenerating" in err[0], err
    assert model.name == "mini"
    assert model.parameter_names == ("R", "m", "I", "slope", "slope_dir")
    assert entry.read_bytes() == good
    assert (entry.parent / f"{entry.name}.bad-1").read_bytes() == bad
    assert cache["calls"]() == ["mini"]
    _, err = _load(capsys, cache["src"])  # healed: loaded as it is
    assert err == [] and cache["calls"]() == ["mini"]


def test_a_sound_cache_entry_is_loaded_without_deriving(capsys, cache):
    """Companion: an intact entry is verified and used as it is: no derivation, no line."""
    model, err = _load(capsys, cache["src"])
    assert err == [] and cache["calls"]() == [] and model.name == "mini"


def test_generation_that_fails_twice_names_the_source_not_the_cache(capsys, cache, monkeypatch):
    """A fresh entry that does not load either is an error naming the model file; nothing
    is cached (the damaged entry stays aside)."""
    import bhq.codegen.pipeline as pipeline

    cache["entry"].write_bytes(b"# bhq model cache entry: key 00 sha256 " + b"0" * 64 + b"\n")
    broken = "# generated by `bhq generate` from x\nAPI = 2\nraise RuntimeError('half')\n"
    monkeypatch.setattr(pipeline, "module_text", lambda d, command=None: broken)
    with pytest.raises(BhqError) as exc:
        _load(capsys, cache["src"])
    msg = str(exc.value)
    assert str(cache["src"]) in msg and "does not load" in msg and "RuntimeError" in msg, msg
    assert "nothing was cached" in msg and "\n" not in msg
    assert sorted(p.name for p in cache["entry"].parent.glob("mini-*")) == [
        f"{cache['entry'].name}.bad-1"
    ]


def _full_disk(monkeypatch, after: int = 1000) -> None:
    """Writes into files opened by bhq.codegen.emit fail with ENOSPC after ``after`` chars."""
    import bhq.codegen.emit as emit

    real = os.fdopen

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def fileno(self):
            return self.fh.fileno()

        def write(self, text):
            self.fh.write(text[:after])
            self.fh.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(emit.os, "fdopen", lambda fd, *a, **k: Full(real(fd, *a, **k)))


def test_full_disk_on_the_cache_is_one_line_and_leaves_no_temporary_file(
    capsys, cache, monkeypatch
):
    """Item "temporary files are left behind after a full disk": none is, and the error is
    one line naming the cache."""
    cache["entry"].unlink()
    _full_disk(monkeypatch)
    with pytest.raises(BhqError) as exc:
        _load(capsys, cache["src"])
    msg = str(exc.value)
    assert "cannot write the model cache" in msg and "No space left" in msg and "\n" not in msg
    assert [p.name for p in cache["entry"].parent.iterdir() if p.is_file()] == []


# == bhq generate --out ===================================================================
def _one_line_main(capsys, *argv: str) -> str:
    return one_line(capsys, 2, *argv)


@pytest.mark.parametrize(
    "content",
    [b"\x7fELF\x02\x01\x01\x00\xff\xfe" * 50, b"# my own mini.py\nprint('hello')\n"],
    ids=["binary", "a user's .py"],
)
def test_generate_out_does_not_overwrite_a_file_that_is_not_generated(capsys, cache, tmp_path,
                                                                      content):  # fmt: skip
    """Item "bhq generate --out over a binary file" (formerly a traceback): refused in one
    line, the file unchanged byte for byte."""
    out = tmp_path / "gen"
    out.mkdir()
    (out / "mini.py").write_bytes(content)
    line = _one_line_main(capsys, "generate", "--model", str(cache["src"]), "--out", str(out))
    assert "is not a generated bhq module; not overwriting it" in line, line
    assert (out / "mini.py").read_bytes() == content
    assert sorted(p.name for p in out.iterdir()) == ["mini.py"]


def test_generate_out_replaces_its_own_earlier_module(capsys, cache, tmp_path):
    """Companion: a generated module in --out (an earlier, stale one) is replaced."""
    out = tmp_path / "gen"
    out.mkdir()
    (out / "mini.py").write_text(cache["entry"].read_text().partition("\n")[2] + "# stale\n")
    capsys.readouterr()
    assert _main("generate", "--model", str(cache["src"]), "--out", str(out)) == 0
    assert (out / "mini.py").read_text() == cache["entry"].read_text().partition("\n")[2]


@pytest.mark.parametrize("code", [errno.EACCES, errno.EROFS, errno.ENOSPC])
def test_generate_out_unwritable_is_one_line_and_leaves_nothing(capsys, cache, tmp_path,
                                                                monkeypatch, code):  # fmt: skip
    """Item "tracebacks on bhq generate --out on a read-only folder, on a full disk": one
    line, exit 2, the folder as it was (no temporary file).  As root, chmod stops no write,
    so the failures are injected where bhq.codegen.emit creates and writes files."""
    import tempfile

    out = tmp_path / "gen"
    out.mkdir()
    if code == errno.ENOSPC:
        _full_disk(monkeypatch)
    else:

        def refuse(*a, **k):
            raise OSError(code, os.strerror(code), str(out))

        monkeypatch.setattr(tempfile, "mkstemp", refuse)
    line = _one_line_main(capsys, "generate", "--model", str(cache["src"]), "--out", str(out))
    assert f"cannot write into {out}: {os.strerror(code)}" in line, line
    assert list(out.iterdir()) == []


def test_generate_out_into_the_package_is_refused_for_a_model_file(capsys, tmp_path):
    """A user's model never writes into the package, not even with --out pointing there;
    refused before the file is imported."""
    f = tmp_path / "mine.py"
    f.write_text("raise RuntimeError('never imported')\n")
    before = _package_bytes()
    line = _one_line_main(capsys, "generate", "--model", str(f), "--out", str(ROOT / "generated"))
    assert "is bhq's own generated package" in line, line
    assert _package_bytes() == before


def test_check_of_a_model_file_needs_out(capsys, tmp_path):
    """A model file's module lives in the cache (checked on every load) or where --out put
    it: ``bhq check --model FILE`` without --out says so in one line."""
    f = tmp_path / "m.py"
    f.write_text("x = 1\n")
    line = _one_line_main(capsys, "check", "--model", str(f))
    assert "needs --out DIR" in line


# == The umask ============================================================================
@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o027, 0o640), (0o002, 0o664)])
def test_generated_modules_honour_the_umask(tmp_path, mask, mode):
    """Item "generated modules are written with mode 0600 (mkstemp's) under umask 022":
    every file write_atomic writes (the modules, the cache entries) has 0666 & ~umask."""
    from bhq.codegen.emit import write_atomic
    from bhq.engine.model.load import write_entry

    old = os.umask(mask)
    try:
        write_atomic({tmp_path / "a.py": "# generated by `bhq generate`\nX = 1\n"})
        write_entry(tmp_path / "c" / "b-00.py", "00", "# generated by `bhq generate`\nX = 1\n")
    finally:
        os.umask(old)
    for p in (tmp_path / "a.py", tmp_path / "c" / "b-00.py"):
        assert p.stat().st_mode & 0o777 == mode, (p, oct(p.stat().st_mode))


def test_cache_entry_header_holds_the_key_and_the_sha256_of_the_body():
    from bhq.engine.model.load import entry_text

    body = "# generated by `bhq generate`\nX = 1\n"
    head, _, rest = entry_text("abc123", body).partition("\n")
    assert rest == body
    assert (
        head
        == f"# bhq model cache entry: key abc123 sha256 {hashlib.sha256(body.encode()).hexdigest()}"
    )
