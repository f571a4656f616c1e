"""Issue 20, "Nothing of the user's is ever deleted": the output folders of bhq sim, bhq sweep
and bhq paper (bhq.engine.run.folders, bhq.engine.sweep.store).

An output folder is bhq's (absent, empty, or carrying bhq's marker ``.bhq-output`` of the same
kind) or it is not touched; the current folder, the folders holding it and bhq's own source
folders never are; a damaged sweep work folder never gives a traceback; a full disk is one
line with the previous output intact; files follow the umask.  Commands run in this process
through ``bhq.cli.app.main`` (fast); each test compares the user's files byte for byte.
"""

from __future__ import annotations

import builtins
import errno
import importlib.util
import io
import json
import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Callable
from pathlib import Path

import pytest

from bhq.engine.run.folders import MARKER, check_output, write_folder
from bhq.errors import BhqError

from .conftest import bhq_main as _main
from .conftest import one_line

#: A short run that converges (status ok, exit 0), without figures.
SIM = ("sim", "--path", "circle", "--t-end", "3", "--k", "3", "--no-plot")
#: A short sweep: 4 robots in 2 chunks, in this process (so that injected faults reach it).
SWEEP = ("sweep", "--n", "4", "--t-end", "1", "--no-plot", "--chunk-size", "2", "--workers", "1")
#: bhq paper without figures (refused before any run in these tests).
PAPER = ("paper", "--no-plot")
COMMANDS = {"sim": SIM, "sweep": SWEEP, "paper": PAPER}
#: bhq's import names whose source folders are never an output folder.
PACKAGES = ("bhq", "bhq.codegen", "bhq.generated", "bhq.engine", "bhq.cli")


def _one_line(capsys, rc_expected: int, *argv: str) -> str:
    """:func:`tests.conftest.one_line`, and never an "interrupted"."""
    line = one_line(capsys, rc_expected, *argv)
    assert "interrupted" not in line, line
    return line


def _tree(folder: Path) -> dict[str, bytes | None]:
    """Every entry under ``folder`` (hidden ones too): files with their bytes, folders None."""
    out: dict[str, bytes | None] = {}
    for p in sorted(folder.rglob("*")):
        out[str(p.relative_to(folder))] = None if p.is_dir() else p.read_bytes()
    return out


def _leftovers(parent: Path) -> list[str]:
    """bhq's temporary and set-aside folders (and work folders) left in ``parent``."""
    return [p.name for p in parent.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


def _users_folder(path: Path) -> dict[str, bytes | None]:
    """A folder of the user's: thesis.tex and src/robot.py."""
    (path / "src").mkdir(parents=True)
    (path / "thesis.tex").write_bytes(b"\\documentclass{book} % mine\n")
    (path / "src" / "robot.py").write_bytes(b"print('my robot')\n")
    return _tree(path)


def _no_work(monkeypatch) -> None:
    """Any run, step check or paper scenario fails loudly: a refusal must come before them."""

    def work(*args, **kwargs):
        raise AssertionError("work started before the output folder was checked")

    import bhq.engine.paper as paper
    import bhq.engine.run.simulate as run
    import bhq.engine.sweep.step as sweep

    monkeypatch.setattr(run, "run_sim", work)
    monkeypatch.setattr(sweep, "plan", work)
    monkeypatch.setattr(paper, "_run_scenario", work)
    monkeypatch.setattr(paper, "_pool", lambda n: None)  # scenarios in this process


def _marker(folder: Path) -> dict:
    return json.loads((folder / MARKER).read_text())


def _full_disk(monkeypatch, where: Callable[[str], bool]) -> None:
    """Writing a file whose path satisfies ``where`` fails as on a full disk: the file is
    created, then ENOSPC (pathlib's writes go through io.open, the others through open)."""
    real = builtins.open

    def full_open(file, mode="r", *args, **kwargs):
        if isinstance(file, (str, os.PathLike)) and set(mode) & set("wax"):
            if where(os.fspath(file)):
                real(file, mode, *args, **kwargs).close()
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), os.fspath(file))
        return real(file, mode, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", full_open)
    monkeypatch.setattr(io, "open", full_open)


def _package_dirs() -> list[Path]:
    dirs = []
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        dirs += [Path(os.path.realpath(p)) for p in spec.submodule_search_locations]
    return dirs


# -- rule 1: bhq's folder, or not touched -------------------------------------------------
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_users_folder_is_never_replaced(command, capsys, tmp_path, monkeypatch):
    """Item "--out on an existing folder that is not a bhq output replaces it whole": exit 2,
    one line naming the folder and what it holds, the files intact byte for byte, and the
    refusal comes before any work."""
    thesis = tmp_path / "thesis"
    before = _users_folder(thesis)
    _no_work(monkeypatch)
    line = _one_line(capsys, 2, *COMMANDS[command], "--out", str(thesis))
    assert str(thesis) in line and "src/" in line and "thesis.tex" in line, line
    assert "choose another --out" in line
    assert _tree(thesis) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_out_dot_is_refused(command, capsys, tmp_path, monkeypatch):
    """Item "bhq sim --out . deletes the current folder's files": refused, nothing changed."""
    cwd = tmp_path / "work"
    cwd.mkdir()
    (cwd / "notes.txt").write_bytes(b"mine\n")
    monkeypatch.chdir(cwd)
    _no_work(monkeypatch)
    line = _one_line(capsys, 2, *COMMANDS[command], "--out", ".")
    assert "current folder" in line, line
    assert _tree(cwd) == {"notes.txt": b"mine\n"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work"]


def test_the_current_folder_and_its_parents_are_refused_even_when_bhq_made_them(
    capsys, tmp_path, monkeypatch
):
    """Replacing a folder that holds the current folder would remove it: refused even when
    the folder is bhq's own run folder (``--out ..`` from inside it, ``--out .`` in it)."""
    run = tmp_path / "r"
    assert _main(*SIM, "--out", str(run)) == 0
    (run / "sub").mkdir()
    before = _tree(run)
    for cwd, out in ((run / "sub", ".."), (run, "."), (run / "sub", str(run))):
        monkeypatch.chdir(cwd)
        line = _one_line(capsys, 2, *SIM, "--out", out)
        assert "current folder" in line, line
        assert _tree(run) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_bhqs_own_folder_is_marked_and_replaced_whole(capsys, tmp_path):
    """A second run into bhq's own run folder replaces it (the existing behaviour), whatever
    was put into it since; the folder carries the marker {"kind": "run", "bhq": version}."""
    from bhq import __version__

    out = tmp_path / "r"
    assert _main(*SIM, "--out", str(out)) == 0
    assert _marker(out) == {"kind": "run", "bhq": __version__}
    (out / "stray.txt").write_bytes(b"put here by hand")
    assert _main(*SIM, "--k", "2.5", "--out", str(out)) == 0
    assert not (out / "stray.txt").exists()
    assert "--k 2.5" in (out / "command.txt").read_text()
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [MARKER, "command.txt", "config.toml", "metrics.json", "trajectory.csv"]
    )
    assert _marker(out)["kind"] == "run"
    assert not _leftovers(tmp_path)


def test_bhqs_own_sweep_folder_is_marked_and_replaced_whole(capsys, tmp_path):
    """A second sweep into bhq's own sweep folder replaces it; the folder is marked "sweep"
    and no work folder is left."""
    out = tmp_path / "s"
    assert _main(*SWEEP, "--out", str(out)) == 0
    assert _marker(out)["kind"] == "sweep"
    first = (out / "runs.csv").read_bytes()
    (out / "stray.txt").write_bytes(b"put here by hand")
    assert _main(*SWEEP, "--k", "2", "--out", str(out)) == 0
    assert _marker(out)["kind"] == "sweep"
    assert (out / "runs.csv").read_bytes() != first
    assert "--k 2" in (out / "command.txt").read_text()
    assert not (out / "stray.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]


def test_bhqs_own_paper_folder_is_marked_and_replaced_whole(tmp_path):
    """run_paper into bhq's own paper folder replaces it; the folder is marked "paper"."""
    from bhq.engine.paper import run_paper

    out = tmp_path / "paper"
    run_paper(out, plot=False, only=("fig10-pd-paper",))
    assert _marker(out)["kind"] == "paper"
    (out / "fig9.png").write_bytes(b"stale")
    run_paper(out, plot=False, only=("fig10-pd-paper",))
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "REPORT.md"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["paper"]


@pytest.mark.parametrize("resume", [False, True], ids=["sweep", "sweep --resume"])
def test_a_sweep_into_a_sim_run_folder_is_refused(resume, capsys, tmp_path, monkeypatch):
    """Item "bhq sweep --resume on a bhq sim run folder silently replaces it": a marker of
    another kind is refused like a user's folder, before any work."""
    run = tmp_path / "r"
    assert _main(*SIM, "--out", str(run)) == 0
    before = _tree(run)
    _no_work(monkeypatch)
    line = _one_line(capsys, 2, *SWEEP, *(["--resume"] if resume else []), "--out", str(run))
    assert "is a bhq run folder, not a bhq sweep folder" in line, line
    assert _tree(run) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_sim_into_a_sweep_folder_and_paper_into_a_run_folder_are_refused(
    capsys, tmp_path, monkeypatch
):
    """The other kinds likewise, each before any run: bhq sim on a sweep folder, run_paper on
    a run folder; nothing changed."""
    from bhq.engine.paper import run_paper

    sweep = tmp_path / "s"
    write_folder(sweep, {"runs.csv": b"index\n", "summary.json": b"{}\n"}, kind="sweep")
    before = _tree(sweep)
    line = _one_line(capsys, 2, *SIM, "--out", str(sweep))
    assert "is a bhq sweep folder, not a bhq run folder" in line, line
    assert _tree(sweep) == before
    run = tmp_path / "r"
    assert _main(*SIM, "--out", str(run)) == 0
    before = _tree(run)
    _no_work(monkeypatch)
    with pytest.raises(BhqError, match="is a bhq run folder, not a bhq paper report folder"):
        run_paper(run, plot=False, only=("fig10-pd-paper",))
    assert _tree(run) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r", "s"]


@pytest.mark.parametrize(
    "marker",
    [b'{"kind": "thesis"}', b"not json", b'["run"]', "link"],
    ids=["unknown kind", "not json", "not an object", "a symbolic link"],
)
def test_a_broken_or_borrowed_marker_is_not_bhqs(marker, capsys, tmp_path):
    """Only bhq's own marker, a regular file of this folder, makes a folder bhq's."""
    users = tmp_path / "mine"
    _users_folder(users)
    if marker == "link":  # a link to a real run folder's marker proves nothing about this one
        assert _main(*SIM, "--out", str(tmp_path / "r")) == 0
        (users / MARKER).symlink_to(tmp_path / "r" / MARKER)
    else:
        (users / MARKER).write_bytes(marker)
    before = _tree(users)
    line = _one_line(capsys, 2, *SIM, "--out", str(users))
    assert "is not a bhq run folder" in line, line
    assert _tree(users) == before


def test_a_folder_of_an_older_bhq_is_refused_and_said_so(capsys, tmp_path):
    """A run folder written before the marker existed is not replaced either (nothing tells
    it from a user's folder for sure); the line says what it looks like."""
    old = tmp_path / "old"
    old.mkdir()
    (old / "command.txt").write_bytes(b"bhq sim --path circle\n")
    (old / "metrics.json").write_bytes(b"{}\n")
    before = _tree(old)
    line = _one_line(capsys, 2, *SIM, "--out", str(old))
    assert "earlier bhq that wrote no marker" in line, line
    assert _tree(old) == before


def test_an_empty_folder_is_used(capsys, tmp_path):
    """An empty folder is bhq's to fill (``mkdir out && bhq sim --out out``)."""
    out = tmp_path / "out"
    out.mkdir()
    assert _main(*SIM, "--out", str(out)) == 0
    assert _marker(out)["kind"] == "run" and (out / "trajectory.csv").is_file()


def test_a_symbolic_link_is_followed(capsys, tmp_path):
    """--out a link to a run folder replaces the folder it points to and keeps the link;
    a link to a user's folder is refused."""
    real = tmp_path / "real"
    assert _main(*SIM, "--out", str(real)) == 0
    link = tmp_path / "link"
    link.symlink_to(real)
    assert _main(*SIM, "--k", "2.5", "--out", str(link)) == 0
    assert link.is_symlink() and "--k 2.5" in (real / "command.txt").read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]
    users = tmp_path / "mine"
    before = _users_folder(users)
    (tmp_path / "mylink").symlink_to(users)
    line = _one_line(capsys, 2, *SIM, "--out", str(tmp_path / "mylink"))
    assert "is not a bhq run folder" in line, line
    assert _tree(users) == before


def test_the_folder_is_checked_again_at_the_swap(capsys, tmp_path, monkeypatch):
    """The check before the run is made again under the lock at the swap: a folder that
    became the user's meanwhile is not replaced (one line, exit 2, no temporary left)."""
    import bhq.engine.run.simulate as run

    out = tmp_path / "r"
    real = run.run_sim

    def run_then_the_user_writes(*args, **kwargs):
        res = real(*args, **kwargs)
        out.mkdir()
        (out / "thesis.tex").write_bytes(b"written during the run\n")
        return res

    monkeypatch.setattr(run, "run_sim", run_then_the_user_writes)
    line = _one_line(capsys, 2, *SIM, "--out", str(out))
    assert "is not a bhq run folder (it holds thesis.tex)" in line, line
    assert _tree(out) == {"thesis.tex": b"written during the run\n"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_write_folder_refuses_a_folder_that_became_the_users_while_written(tmp_path):
    """The library call too: a file appearing in ``out`` while the new files are written
    stops the swap; the user's file stays, no temporary is left."""
    out = tmp_path / "r"

    def meanwhile(path: Path) -> None:
        path.write_bytes(b"data")
        out.mkdir()
        (out / "mine.txt").write_bytes(b"mine")

    with pytest.raises(BhqError, match="is not a bhq run folder"):
        write_folder(out, {"a.csv": meanwhile})
    assert _tree(out) == {"mine.txt": b"mine"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_a_foreign_folder_in_place_of_the_work_folder_is_not_removed(capsys, tmp_path):
    """A folder named like a sweep's work folder (``.OUT.work``) but holding something else is
    not bhq's: the sweep is refused and the folder kept."""
    work = tmp_path / ".s.work"
    work.mkdir()
    (work / "mine.txt").write_bytes(b"mine")
    line = _one_line(capsys, 2, *SWEEP, "--out", str(tmp_path / "s"))
    assert "is not a bhq sweep work folder" in line, line
    assert _tree(work) == {"mine.txt": b"mine"}


# -- rule 2: bhq's own source folders ------------------------------------------------------
@pytest.mark.parametrize("package", PACKAGES)
def test_out_inside_the_package_is_refused(package, capsys, monkeypatch):
    """Item "--out inside the installed package deletes the package's sources": a folder at
    or inside one of bhq's source folders (found by the import system) is refused before any
    work, even a new one; nothing is created."""
    (pkg,) = importlib.util.find_spec(package).submodule_search_locations
    pkg = Path(pkg)
    before = sorted(p.name for p in pkg.iterdir())
    new = pkg / f"bhq-test-out-{uuid.uuid4().hex[:8]}"
    _no_work(monkeypatch)
    try:
        line = _one_line(capsys, 2, *SIM, "--out", str(new))
        assert "bhq's own source folder" in line, line
        assert not new.exists()
        assert sorted(p.name for p in pkg.iterdir()) == before
    finally:  # only the new folder this test named (if a broken check created it)
        if new.is_dir():
            shutil.rmtree(new)


def test_folders_at_or_holding_the_packages_are_refused():
    """A source folder itself and any folder holding one (the project's root, site-packages,
    /) are never an output folder of any kind.  Only the check is called here: a check that
    let one through must not go on to replace the project."""
    for pkg in _package_dirs():
        for folder in (pkg, pkg.parent, pkg.parent.parent, Path("/")):
            for kind in ("run", "sweep", "paper", None):
                with pytest.raises(BhqError, match="bhq's own source folder|current folder"):
                    check_output(folder, kind)


# -- rule 3: the umask ---------------------------------------------------------------------
@pytest.mark.parametrize(("umask", "file_mode", "dir_mode"), [(0o022, 0o644, 0o755),
                                                              (0o027, 0o640, 0o750)])  # fmt: skip
def test_files_follow_the_umask(umask, file_mode, dir_mode, capsys, tmp_path):
    """Every file of a run folder and of a sweep folder, the marker included, has the mode
    the umask gives (0644 under umask 022), and the folders too (0755)."""
    old = os.umask(umask)
    try:
        assert _main(*SIM, "--out", str(tmp_path / "r")) == 0
        assert _main(*SWEEP, "--out", str(tmp_path / "s")) == 0
    finally:
        os.umask(old)
    for folder, names in (
        ("r", [MARKER, "command.txt", "config.toml", "metrics.json", "trajectory.csv"]),
        ("s", [MARKER, "command.txt", "config.toml", "runs.csv", "summary.json"]),
    ):
        d = tmp_path / folder
        assert sorted(p.name for p in d.iterdir()) == sorted(names)
        assert d.stat().st_mode & 0o777 == dir_mode
        for p in d.iterdir():
            assert p.stat().st_mode & 0o777 == file_mode, (p, oct(p.stat().st_mode))


# -- rule 4: a damaged work folder under --resume ------------------------------------------
@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """A sweep interrupted after its 2 chunks were stored (at the assembly), and the same
    sweep's runs.csv run through without interruption."""
    import bhq.engine.sweep.store as store

    ref = tmp_path_factory.mktemp("ref") / "s"
    assert _main(*SWEEP, "--out", str(ref)) == 0
    base = tmp_path_factory.mktemp("interrupted")
    with pytest.MonkeyPatch.context() as mp:

        def stop(*args, **kwargs):
            raise KeyboardInterrupt

        mp.setattr(store, "assemble", stop)
        assert _main(*SWEEP, "--out", str(base / "s")) == 130
    work = base / ".s.work"
    assert sorted(p.name for p in work.iterdir()) == ["0-0-2.npz", "0-2-4.npz", "manifest.json"]
    return base, (ref / "runs.csv").read_bytes()


def _copy(interrupted, tmp_path: Path) -> Path:
    base, _ = interrupted
    shutil.copytree(base / ".s.work", tmp_path / ".s.work")
    return tmp_path / ".s.work"


@pytest.mark.parametrize("damage", ["truncated", "empty", "garbage", "wrong length"])
def test_resume_runs_a_damaged_chunk_again(damage, interrupted, capsys, tmp_path):
    """Item "a truncated or empty chunk file under --resume gives a traceback or
    "interrupted"": the damaged chunk is dropped with one line on stderr and run again; the
    results are those of the sweep run through."""
    work = _copy(interrupted, tmp_path)
    chunk = work / "0-2-4.npz"
    data = chunk.read_bytes()
    if damage == "wrong length":  # a whole zip, but 2 robots' rows under a 1-robot name
        chunk.unlink()
        chunk = work / "0-2-3.npz"
        chunk.write_bytes(data)
    else:
        chunk.write_bytes({"truncated": data[: len(data) // 2], "empty": b"",
                           "garbage": b"PK\x03\x04" + b"\x00" * 64}[damage])  # fmt: skip
    capsys.readouterr()
    rc = _main(*SWEEP, "--resume", "--out", str(tmp_path / "s"))
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert rc == 0, err
    damaged = [ln for ln in err if "damaged" in ln]
    assert len(damaged) == 1 and chunk.name in damaged[0] and "run again" in damaged[0], err
    assert not [ln for ln in err if "Traceback" in ln or "interrupted" in ln], err
    assert (tmp_path / "s" / "runs.csv").read_bytes() == interrupted[1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]


@pytest.mark.parametrize(
    "edit",
    ["no planned", "no identity", "no planned[0].dt", "planned[0].dt is 'x'", "not json",
     "planned for 2 controllers"],
)  # fmt: skip
def test_resume_with_a_damaged_manifest_is_one_line(edit, interrupted, capsys, tmp_path):
    """Item "a manifest missing a key under --resume gives a traceback": one line, exit 2,
    naming what is wrong; the work folder is left as it was."""
    work = _copy(interrupted, tmp_path)
    path = work / "manifest.json"
    m = json.loads(path.read_text())
    if edit == "not json":
        path.write_text(path.read_text()[:100])
    else:
        if edit == "no planned":
            del m["planned"]
        elif edit == "no identity":
            del m["identity"]
        elif edit == "no planned[0].dt":
            del m["planned"][0]["dt"]
        elif edit == "planned for 2 controllers":
            m["planned"] = m["planned"] * 2  # two steps for one controller
        else:
            m["planned"][0]["dt"] = "x"
        path.write_text(json.dumps(m))
    before = _tree(work)
    line = _one_line(capsys, 2, *SWEEP, "--resume", "--out", str(tmp_path / "s"))
    assert str(work) in line and "run without --resume" in line, line
    if edit not in ("not json", "planned for 2 controllers"):
        assert edit in line, line
    assert _tree(work) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [".s.work"]


# -- rule 5: a full disk -------------------------------------------------------------------
@pytest.mark.parametrize("command", ["sim", "sweep"])
def test_a_full_disk_is_one_line_and_keeps_the_previous_output(command, capsys, tmp_path,
                                                               monkeypatch):  # fmt: skip
    """Item "full disk": one line, exit 2, the previous output intact, no temporary folder.
    A sweep keeps its robots in the work folder and says so; --resume then writes the
    results without running them again.  (The sim case held before issue 20 too.)"""
    out = tmp_path / "o"
    args = COMMANDS[command]
    assert _main(*args, "--out", str(out)) == 0
    before = _tree(out)
    with monkeypatch.context() as mp:
        _full_disk(mp, lambda p: f"/.{out.name}.tmp-" in p)
        line = _one_line(capsys, 2, *args, "--seed" if command == "sweep" else "--k", "2",
                         "--out", str(out))  # fmt: skip
    assert "No space left on device" in line and str(out) in line, line
    assert _tree(out) == before
    assert not _leftovers(tmp_path)
    if command == "sim":
        assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]
        return
    work = tmp_path / ".o.work"
    assert f"all 4 robots are kept in {work}" in line and "--resume" in line, line
    capsys.readouterr()
    assert _main(*args, "--seed", "2", "--resume", "--out", str(out)) == 0
    assert "(0 robots run, 4 resumed from disk)" in capsys.readouterr().out
    assert "--seed 2" in (out / "command.txt").read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


def test_a_full_disk_at_the_first_chunk_leaves_no_work_folder(capsys, tmp_path, monkeypatch):
    """A sweep whose first chunk cannot be stored: one line, exit 2, and nothing left (its
    work folder held no robot)."""
    _full_disk(monkeypatch, lambda p: p.endswith(".npz.tmp"))
    line = _one_line(capsys, 2, *SWEEP, "--out", str(tmp_path / "s"))
    assert "No space left on device" in line and "nothing was kept" in line, line
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_after_some_chunks_keeps_them_for_resume(capsys, tmp_path, monkeypatch):
    """The second chunk cannot be stored: the first stays for --resume, and the line says so."""
    _full_disk(monkeypatch, lambda p: p.endswith("0-2-4.npz.tmp"))
    line = _one_line(capsys, 2, *SWEEP, "--out", str(tmp_path / "s"))
    assert "No space left on device" in line and "2 of 4 robots are kept" in line, line
    work = tmp_path / ".s.work"
    assert sorted(p.name for p in work.iterdir()) == ["0-0-2.npz", "manifest.json"]
    monkeypatch.undo()
    capsys.readouterr()
    assert _main(*SWEEP, "--resume", "--out", str(tmp_path / "s")) == 0
    assert "(2 robots run, 2 resumed from disk)" in capsys.readouterr().out


def _mount_tmpfs(where: Path, size: str) -> bool:
    if sys.platform != "linux" or os.geteuid() != 0 or not shutil.which("mount"):
        return False
    where.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                       capture_output=True)  # fmt: skip
    return r.returncode == 0


def _fill(folder: Path) -> None:
    """Fill the file system of ``folder`` to the last byte (unbuffered: a short write
    fills the last block, the next one fails)."""
    with open(folder / "filler", "wb", buffering=0) as fh:
        with pytest.raises(OSError) as exc:
            while True:
                fh.write(b"\0" * 4096)
    assert exc.value.errno == errno.ENOSPC


@pytest.mark.parametrize("command", ["sim", "sweep"])
def test_a_really_full_disk(command, capsys, tmp_path):
    """The same on a real full file system (a 2 MB tmpfs; root only, else skipped)."""
    fs = tmp_path / "fs"
    if not _mount_tmpfs(fs, "2m"):
        pytest.skip("cannot mount a tmpfs here (not root, or not allowed)")
    try:
        out = fs / "o"
        args = COMMANDS[command]
        assert _main(*args, "--out", str(out)) == 0
        before = _tree(out)
        _fill(fs)
        line = _one_line(capsys, 2, *args, "--seed" if command == "sweep" else "--k", "2",
                         "--out", str(out))  # fmt: skip
        assert "No space left on device" in line, line
        assert _tree(out) == before
        assert not _leftovers(fs)
        left = {p.name for p in fs.iterdir()}
        assert left in ({"filler", "o"}, {"filler", "o", ".o.work"}), left
        if ".o.work" in left:  # only where robots were stored, and the line says so
            assert "robots are kept" in line, line
    finally:
        subprocess.run(["umount", str(fs)], check=False)
