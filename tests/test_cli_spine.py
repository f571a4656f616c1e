"""`bhq generate / check / show / paths` from a fresh process, including bad input."""

from __future__ import annotations

import shutil

import pytest

from bhq.codegen.generate import GENERATED_DIR

from .conftest import MODELS, run_bhq


def _one_line_error(r):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    return lines[0]


def _snapshot():
    return {p.name: p.read_bytes() for p in GENERATED_DIR.glob("*.py")}


def _copy_generated(tmp_path):
    out = tmp_path / "gen"
    shutil.copytree(GENERATED_DIR, out, ignore=shutil.ignore_patterns("__pycache__"))
    return out


@pytest.mark.slow
def test_check_passes_on_the_committed_tree():
    r = run_bhq("check")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "FAIL" not in r.stdout and "STALE" not in r.stderr
    assert "Property 2" in r.stdout and "Property 3" in r.stdout
    for name in MODELS:  # every built-in model is checked, with every proof
        lines = [ln for ln in r.stdout.splitlines() if ln.startswith(f"ok   {name}: ")]
        text = "\n".join(lines)
        for what in ("Property 2", "Lagrange-multiplier", "SymPy expressions", "conserve T + U"):
            assert what in text, (name, what)
        assert "motors' work" in text, name
    assert "up to date and every proof passes" in r.stdout


def test_show_reports_coinciding_columns_and_latex():
    r = run_bhq("show", "--model", "ball")
    assert r.returncode == 0
    assert "coincide" in r.stdout and "I + R**2*m" in r.stdout
    r = run_bhq("show", "--model", "paper", "--latex")
    assert r.returncode == 0 and "\\cos" in r.stdout
    assert "every entry of P" in r.stdout  # the paper model's regressor has full rank


def test_show_note_for_bhq1(derivations):
    """``bhq show --model bhq1`` ends with this note (in-process: its derivation takes 6 s)."""
    from bhq.cli.show import identifiability_note

    note = identifiability_note(derivations["bhq1"])
    assert note.startswith("regressor rank 10 of 14")
    assert "the columns for R**2*m_s (column 1) and R**2*m_p (column 3) coincide" in note
    assert "R**2*m_f + R**2*m_p + R**2*m_s" in note


def test_paths_lists_the_builtin_paths():
    r = run_bhq("paths")
    assert r.returncode == 0
    for name in ("circle", "line", "parabola", "circle-line"):
        assert name in r.stdout
    assert "formula" in r.stdout


def test_unknown_model_is_one_line_exit_2():
    before = _snapshot()
    line = _one_line_error(run_bhq("generate", "--model", "nosuch"))
    assert "unknown model 'nosuch'" in line and "ball, paper, bhq1" in line
    assert _snapshot() == before


def test_model_file_that_fails_to_import(tmp_path):
    bad = tmp_path / "broken.py"
    bad.write_text("import sympy as sp\nraise ValueError('oops')\n")
    before = _snapshot()
    line = _one_line_error(run_bhq("generate", "--model", str(bad)))
    assert "fails to import" in line and "oops" in line
    assert _snapshot() == before


def test_model_whose_constraints_leave_a_3d_null_space(tmp_path):
    bad = tmp_path / "nospin_dropped.py"
    bad.write_text(
        "import sympy as sp\nfrom bhq.codegen.model import Body, ModelSpec, Parameter\n"
        "R, m, I = sp.symbols('R m I', positive=True)\n"
        "MODEL = ModelSpec(name='nospin_dropped', description='', radius=R,\n"
        "  parameters=(Parameter(R, 0.1, 'm', ''), Parameter(m, 2.0, 'kg', ''), Parameter(I, 1e-3, 'kg m^2', '')),\n"
        "  bodies=(Body('shell', m, I*sp.eye(3)),), constraints=lambda k: k.rolling)\n"
    )
    out = tmp_path / "out"
    line = _one_line_error(run_bhq("generate", "--model", str(bad), "--out", str(out)))
    assert "3-dimensional null space" in line
    assert not out.exists() or not list(out.iterdir())


@pytest.mark.parametrize("name", ["ball", pytest.param("paths", marks=pytest.mark.slow)])
def test_check_on_corrupted_file_is_one_line_exit_2(tmp_path, name):
    out = _copy_generated(tmp_path)
    target = out / f"{name}.py"
    target.write_text(target.read_text()[:5000] + "\n)))garbage(((\n")
    corrupted = target.read_bytes()
    # --model ball checks only ball.py (a whole-directory check re-derives all three models,
    # bhq1 alone takes 6 s); paths.py is checked with the directory.
    args = ("--model", "ball") if name == "ball" else ()
    line = _one_line_error(run_bhq("check", "--out", str(out), *args))
    assert f"{name}.py is corrupted" in line and "bhq generate" in line
    assert target.read_bytes() == corrupted


def test_check_on_hand_edited_file_prints_diff_and_fix(tmp_path):
    out = _copy_generated(tmp_path)
    target = out / "paper.py"
    target.write_text(target.read_text().replace("Parameter('m', 2.0", "Parameter('m', 2.4"))
    r = run_bhq("check", "--model", "paper", "--out", str(out))
    assert r.returncode == 1
    assert "-    Parameter('m', 2.4" in r.stdout and "+    Parameter('m', 2.0" in r.stdout
    assert "fix with: bhq generate --model paper" in r.stderr
    assert "STALE" in r.stderr and "paper.py" in r.stderr


@pytest.mark.slow
def test_generate_reports_up_to_date(tmp_path):
    out = tmp_path / "gen"
    r = run_bhq("generate", "--model", "paper", "--out", str(out))
    assert r.returncode == 0 and f"wrote {out / 'paper.py'}" in r.stdout
    r = run_bhq("generate", "--model", "paper", "--out", str(out))
    assert r.returncode == 0 and "up to date, nothing changed" in r.stdout
    blocker = tmp_path / "file"
    blocker.write_text("x")
    line = _one_line_error(run_bhq("generate", "--model", "paper", "--out", str(blocker)))
    assert "not a directory" in line
