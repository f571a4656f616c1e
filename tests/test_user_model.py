"""Any model runs: a model file outside the repository, end to end (issue "Any model runs").

The model (docs/examples/my_ball.py, copied to a temporary folder) is the shell with
anisotropic inertia diag(Ix, Iy, Iz) and its centre of mass offset by e along X_b, so that
gravity enters Ḡ.  It is shown, generated and checked, simulated with every controller on
the parabola from the paper's start, swept over Iz, and run again from its generated
module file in a fresh process that never imports SymPy.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import ROOT, run_bhq

SOURCE = ROOT / "docs" / "examples" / "my_ball.py"


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A folder outside the repository with the model file and an empty model cache."""
    d = tmp_path_factory.mktemp("user")
    shutil.copy(SOURCE, d / "my_ball.py")
    return d


@pytest.fixture(scope="module")
def generated_file(work) -> Path:
    """The model's generated module, written by `bhq generate --model FILE --out DIR`."""
    out = work / "gen"
    r = _run(work, "generate", "--model", "my_ball.py", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out / "my_ball.py"


def _run(work: Path, *args: str) -> subprocess.CompletedProcess:
    return run_bhq(*args, cwd=work, env={"BHQ_CACHE_DIR": str(work / "cache")})


def _one_line_error(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def test_show_prints_a_gravity_term_in_Gbar(work):
    r = _run(work, "show", "--model", "my_ball.py")
    assert r.returncode == 0, r.stderr
    gbar = r.stdout.split("Ḡ = SᵀG")[1].split("φ(q")[0]
    assert "e" in gbar and "m" in gbar  # Ḡ = m g e (…): not zero


@pytest.mark.slow
def test_generate_and_check_pass_every_proof(work, generated_file):
    out = generated_file.parent
    r = _run(work, "check", "--model", "my_ball.py", "--out", str(out), "--states", "60")
    assert r.returncode == 0, r.stdout + r.stderr
    for name in ("Property 2", "Property 3", "Lagrange-multiplier", "conserve", "motors' work"):
        assert any(name in ln and ln.startswith("ok") for ln in r.stdout.splitlines()), name


@pytest.mark.slow
def test_sim_generates_on_first_use_then_reuses_the_cache(work):
    r = _run(work, "sim", "--model", "my_ball.py", "--controller", "kinematic", "--t-end", "20")
    assert r.returncode == 0, r.stderr
    assert "(first use)" in r.stderr and str(work / "cache") in r.stderr
    cached = list((work / "cache" / "models").glob("my_ball-*.py"))
    assert len(cached) == 1
    r = _run(work, "sim", "--model", "my_ball.py", "--controller", "kinematic", "--t-end", "20")
    assert r.returncode == 0 and "first use" not in r.stderr


@pytest.mark.slow
def test_an_edited_source_is_generated_again(tmp_path):
    src = tmp_path / "my_ball.py"
    shutil.copy(SOURCE, src)
    env = {"BHQ_CACHE_DIR": str(tmp_path / "cache")}
    args = ("sim", "--model", str(src), "--controller", "kinematic", "--t-end", "1", "--no-plot")
    assert "first use" in run_bhq(*args, env=env, cwd=tmp_path).stderr
    src.write_text(src.read_text().replace("Parameter(e, 0.002", "Parameter(e, 0.003"))
    assert "first use" in run_bhq(*args, env=env, cwd=tmp_path).stderr
    assert len(list((tmp_path / "cache" / "models").glob("*.py"))) == 2


def _metrics(work: Path, out: str) -> dict:
    return json.loads((work / out / "metrics.json").read_text())


def test_pd_converges_on_the_parabola_from_the_papers_start(work):
    r = _run(work, "sim", "--model", "my_ball.py", "--controller", "pd", "--out", "pd")
    assert r.returncode == 0, r.stderr
    m = _metrics(work, "pd")
    assert m["status"] == "ok" and m["converged"]
    assert m["final_abs_e_p"] <= 1e-3 * abs(m["e_p0"])
    assert m["plant_parameters"]["e"] == 0.002  # the model's own parameter, by name


def test_smc_stops_with_the_documented_reason(work):
    """The SMC's switching gain η = d1 + d2|e| + d3|ė| is about 150 N m at the parabola's
    start (v_c(0) ≈ 14 rad/s): with the centre of mass off the centre, the acceleration that
    torque gives would need the floor to pull the shell down (N < 0 at t = 0: lift-off,
    docs/contact.md §3), before its torque leaves tau_max; on the circle the uncancelled
    switching meets the gimbal lock of this ball-like model at β → −π/2, as for `ball`."""
    r = _run(work, "sim", "--model", "my_ball.py", "--controller", "smc", "--out", "smc")
    assert r.returncode == 1
    m = _metrics(work, "smc")
    assert m["status"] == "lift_off" and m["t_stop"] == 0.0 and m["min_N"] < 0
    r = _run(work, "sim", "--model", "my_ball.py", "--controller", "smc", "--path", "circle",
             "--t-end", "5", "--out", "smc-circle", "--no-plot")  # fmt: skip
    m = _metrics(work, "smc-circle")
    assert m["status"] == "gimbal_lock" and abs(abs(m["beta_stop"]) - 1.5708) < 0.05


def test_sweep_varies_a_parameter_of_the_model(work):
    r = _run(work, "sweep", "--model", "my_ball.py", "--controller", "pd", "--n", "12",
             "--vary", "Iz=6e-4..1e-3", "--t-end", "10", "--out", "sw", "--workers", "1",
             "--no-plot")  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = (work / "sw" / "runs.csv").read_text().splitlines()
    head = lines[0].split(",")
    iz = [float(ln.split(",")[head.index("Iz")]) for ln in lines[1:]]
    assert len(iz) == 12 and len(set(iz)) == 12 and all(6e-4 <= x <= 1e-3 for x in iz)
    assert "e" in head  # every parameter of the model is a column


def test_the_generated_module_runs_in_a_fresh_process_without_sympy(work, generated_file):
    gen = generated_file
    code = (
        "import sys\n"
        "from bhq.engine import SimConfig, run_sim\n"
        f"res = run_sim(SimConfig(model={str(gen)!r}, controller='pd', t_end=5.0))\n"
        "print(res.status, 'sympy' in sys.modules)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=work)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["ok", "False"]


def test_bad_model_files_and_parameters_are_one_line_errors(work, generated_file, tmp_path):
    cases = {
        "nomodel.py": "x = 1\n",
        "wrongmodel.py": "MODEL = 3\n",
        "exits.py": "raise SystemExit(0)\n",
    }
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        line = _one_line_error(_run(work, "sim", "--model", str(tmp_path / name)))
        assert "MODEL" in line or "fails to import" in line, line
    gen = generated_file
    old = tmp_path / "old_api.py"
    old.write_text(gen.read_text().replace("API = 4", "API = 3"))
    assert "interface" in _one_line_error(_run(work, "sim", "--model", str(old)))
    broken = tmp_path / "broken_gen.py"
    broken.write_text(gen.read_text()[:3000] + "\n)))(((\n")
    assert "corrupted" in _one_line_error(_run(work, "sim", "--model", str(broken)))
    for cmd, args, words in (
        ("sim", ("--param", "Iq=1"), ("unknown parameter 'Iq'", "Iz")),
        ("sim", ("--param", "Iz=abc"), ("must be a number",)),
        ("sim", ("--param", "Iz=-1e-4"), ("must be positive",)),
        ("sim", ("--plant", "m=0"), ("must be positive",)),
        ("sweep", ("--vary", "Iq=1..2"), ("no parameter, start or friction 'Iq'", "Iz")),
    ):
        line = _one_line_error(_run(work, cmd, "--model", "my_ball.py", *args))
        assert all(w in line for w in words), line
