"""Every command of README.md works as pasted (issue 22: "the first hour").

The commands of the README's first table (those in its first column that are not a syntax
summary with ``[...]``), then each ```sh block of README.md cut into its command lines (a
trailing ``\\`` joins the next line): each line runs in ``bash`` in order, in a copy of the
repository's files (as a clean clone has them), with this checkout's installed ``bhq`` first on
PATH and an empty model cache, so that one block's files (``my_ball.py``, ``gen/``,
``run.toml``) are the next block's.  A command must exit 0, unless its comment says what it shows on purpose:
``# expect exit N: TEXT`` asks for exit code N and TEXT in its output.

Not run here, and why: ``make ...`` lines (the set-up and development targets: CI runs
``make test``, ``make test-slow`` and ``make lint`` itself, and what ``make sim`` installs is
checked below from ``make -n``), and ``source .venv/bin/activate`` (the test's environment is
that venv already).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import ROOT

README = ROOT / "README.md"
#: ``# expect exit N: TEXT`` at the end of a command line.
EXPECT = re.compile(r"#\s*expect exit (\d+):\s*(.+?)\s*$")
#: Lines the test leaves to CI or to its own environment (see the module docstring).
NOT_RUN = re.compile(r"^(make\b|source \.venv/bin/activate)")
#: A README command runs for at most this long (the slowest, `bhq paper`, takes about a minute).
COMMAND_LIMIT = 600.0


def sh_blocks(text: str) -> list[list[str]]:
    """The command lines of every ```sh block of ``text``, in order (continuations joined,
    blank and comment-only lines dropped)."""
    blocks, current, inside = [], [], False
    for line in text.splitlines():
        if line.startswith("```"):
            if inside:
                blocks.append(current)
            current, inside = [], line.strip() == "```sh"
            continue
        if inside:
            current.append(line)
    return [_commands(b) for b in blocks]


def _commands(lines: list[str]) -> list[str]:
    """Join ``\\`` continuations; drop blank and comment-only lines."""
    out, pending = [], ""
    for line in lines:
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        cmd = (pending + line).strip()
        pending = ""
        if cmd and not cmd.startswith("#"):
            out.append(cmd)
    return out


def table_commands(text: str) -> list[str]:
    """The ``bhq`` commands in the first column of the README's first table that are runnable
    as written (a syntax summary such as ``bhq generate [--model NAME|FILE]`` is not)."""
    out = []
    for line in text.splitlines():
        cell = re.match(r"^\| `(bhq [^`]*)` \|", line)
        if cell and "[" not in cell.group(1):
            out.append(cell.group(1).replace("\\|", "|"))
        elif out and not line.startswith("|"):
            break  # the table's end
    return out


_TEXT = README.read_text(encoding="utf-8")
BLOCKS = [table_commands(_TEXT), *sh_blocks(_TEXT)]


def test_the_readme_has_no_placeholder_in_a_command():
    """A command that cannot run as pasted (a literal `...`, a `…`) is not in an sh block."""
    for block in BLOCKS:
        for cmd in block:
            code = cmd.split("#", 1)[0]
            assert "..." not in code and "…" not in code, cmd


@pytest.fixture(scope="module")
def clone(tmp_path_factory) -> Path:
    """A copy of the repository's files, as a clean clone has them (tracked and new files;
    not .venv, out/ or caches)."""
    files = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    ).stdout.split("\0")  # fmt: skip
    d = tmp_path_factory.mktemp("clone")
    for name in filter(None, files):
        src = ROOT / name
        if src.is_file():
            (d / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, d / name)
    return d


def _env(clone: Path) -> dict[str, str]:
    bindir = str(Path(sys.executable).parent)
    return dict(
        os.environ,
        PATH=bindir + os.pathsep + os.environ.get("PATH", ""),
        BHQ_CACHE_DIR=str(clone / ".cache-bhq"),
        MPLBACKEND="Agg",
        COLUMNS="100",
    )


def _run(cmd: str, clone: Path) -> None:
    """One README line in bash: exit 0, or what its ``# expect exit N: TEXT`` says."""
    want = EXPECT.search(cmd)
    r = subprocess.run(["bash", "-c", cmd], cwd=clone, env=_env(clone), capture_output=True,
                       text=True, timeout=COMMAND_LIMIT)  # fmt: skip
    said = r.stdout + r.stderr
    assert "Traceback" not in said, f"{cmd}\n{said}"
    if want is None:
        assert r.returncode == 0, f"{cmd}: exit {r.returncode}\n{said[-3000:]}"
        return
    code, text = int(want.group(1)), want.group(2).strip("\"'")
    assert r.returncode == code, f"{cmd}: exit {r.returncode}, README says {code}\n{said[-3000:]}"
    assert text in said, f"{cmd}: README says it prints {text!r}\n{said[-3000:]}"


@pytest.mark.slow
@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_every_sh_block_of_the_readme_runs_as_pasted(k, clone):
    """Block k's commands, in order, after blocks 0..k-1 (pytest runs them in order)."""
    for cmd in BLOCKS[k]:
        if not NOT_RUN.match(cmd):
            _run(cmd, clone)


def test_make_sim_installs_only_the_run_time(tmp_path):
    """`make sim` on a fresh checkout installs the project without an extra (no pytest, ruff,
    mujoco, dask or numba), while `make test` installs `[dev]`."""
    shutil.copy(ROOT / "Makefile", tmp_path / "Makefile")
    (tmp_path / "pyproject.toml").write_text("")

    def plan(target: str) -> str:
        r = subprocess.run(["make", "-n", target], cwd=tmp_path, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        return r.stdout

    sim = plan("sim")
    installs = [ln for ln in sim.splitlines() if "pip install" in ln]
    assert installs and all("-e ." in ln and "[" not in ln for ln in installs), sim
    assert "-e '.[dev]'" in plan("test")
