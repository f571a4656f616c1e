"""Shared fixtures.

Derivations are slow (ball ≈ 0.5 s, paper ≈ 0.1 s, bhq1 ≈ 6 s), so each is derived once per
session, on first use: ``derivations[name]`` derives ``name`` the first time it is asked for.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: The built-in models, in the order they are generated.
MODELS = ("ball", "paper", "bhq1")

ANISO_MODEL = '''
"""Edited model: the shell's central inertia made anisotropic, diag(Ix, Iy, Iz) in the shell frame."""
import sympy as sp
from bhq.codegen.model import Body, ModelSpec, Parameter

R, m, Ix, Iy, Iz = sp.symbols("R m Ix Iy Iz", positive=True)
MODEL = ModelSpec(
    name="aniso",
    description="ball with anisotropic shell inertia diag(Ix, Iy, Iz)",
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m, 2.0, "kg", "mass"),
        Parameter(Ix, 6.0e-4, "kg m^2", "inertia about the shaft Xb"),
        Parameter(Iy, 7.0e-4, "kg m^2", "inertia about Yb"),
        Parameter(Iz, 8.0e-4, "kg m^2", "inertia about Zb"),
    ),
    radius=R,
    bodies=(Body("shell", m, sp.diag(Ix, Iy, Iz)),),
)
'''


class _Derivations(dict):
    """``name → Derivation``, derived on first access and kept for the session."""

    def __missing__(self, name: str):
        from bhq.codegen.pipeline import derive

        d = self[name] = derive(name)
        return d


@pytest.fixture(scope="session")
def derivations() -> _Derivations:
    """The built-in models' derivations (and any model file's, by path), each derived once."""
    return _Derivations()


@pytest.fixture(scope="session")
def aniso_file(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("aniso")
    p = d / "aniso.py"
    p.write_text(ANISO_MODEL)
    return p


def bhq_main(*argv: str) -> int:
    """``bhq ARGV`` in this process (:func:`bhq.cli.app.main`): its exit code."""
    from bhq.cli.app import main

    return main(list(argv))


def one_line(capsys, rc_expected: int, *argv: str) -> str:
    """``bhq ARGV`` in this process: exit code ``rc_expected`` and exactly one line on
    stderr (returned), never a traceback."""
    capsys.readouterr()
    rc = bhq_main(*argv)
    cap = capsys.readouterr()
    lines = error_lines(cap.err)
    assert rc == rc_expected, (rc, cap.err)
    assert len(lines) == 1, cap.err
    assert "Traceback" not in cap.err
    return lines[0]


def error_lines(err: str) -> list[str]:
    """The lines of ``err`` but bhq's progress reports (work over 2 s reports on stderr:
    :data:`bhq.engine.run.progress.REPORT_LINE`)."""
    from bhq.engine.run.progress import REPORT_LINE

    return [ln for ln in err.strip().splitlines() if not REPORT_LINE.match(ln)]


def group_members(pgid: int) -> list[int]:
    """Live (not zombie) processes of the process group ``pgid`` (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] != "Z" and int(fields[2]) == pgid:
            out.append(int(d.name))
    return out


def run_bhq(
    *args: str, env: dict | None = None, cwd: Path | None = None
) -> subprocess.CompletedProcess:
    """Run the ``bhq`` command (``python -m bhq.cli.app``) in a fresh process."""
    e = dict(os.environ)
    e.pop("PYTHONHASHSEED", None)
    e.setdefault("MPLBACKEND", "Agg")
    if env:
        e.update(env)
    return subprocess.run(
        [sys.executable, "-m", "bhq.cli.app", *args],
        capture_output=True,
        text=True,
        cwd=cwd or ROOT,
        env=e,
        timeout=600,
    )
