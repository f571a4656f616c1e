"""The committed generated code: current, deterministic, atomic, SymPy-free, right, and
self-describing (interface 2)."""

from __future__ import annotations

import importlib
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bhq.codegen import emit
from bhq.codegen.generate import GENERATED_DIR, generate
from bhq.codegen.models import BUILTIN
from bhq.codegen.proofs import numeric_proofs

from .conftest import MODELS, ROOT

#: Every closed loop a model may carry, and the generated functions each needs.
LOOPS = {
    "kinematic": ("rhs_kinematic",),
    "pd": ("rhs_pd",),
    "smc": ("rhs_smc", "smc_implicit", "smc_advance"),
}


def _mod(name: str):
    return importlib.import_module(f"bhq.generated.{name}")


def test_the_builtin_models_are_generated():
    from bhq import generated

    assert BUILTIN == MODELS
    assert generated.MODELS == MODELS
    assert sorted(p.name for p in GENERATED_DIR.glob("*.py")) == sorted(
        ["__init__.py", "paths.py", "controllers.py", *(f"{n}.py" for n in MODELS)]
    )


@pytest.mark.parametrize("name", MODELS)
def test_generated_functions_equal_sympy_and_Mbar_positive_definite(derivations, name):
    proofs = numeric_proofs(derivations[name], _mod(name), n=300)
    assert len(proofs) == 2
    assert all(p.passed for p in proofs), [(p.name, p.detail) for p in proofs]


@pytest.mark.slow
def test_committed_files_match_a_fresh_derivation(derivations, monkeypatch):
    """Every file `bhq generate` writes (expected_files: the model modules, paths.py, the
    package marker) equals the committed one; the models from the session's derivations."""
    import bhq.codegen.generate as gen

    monkeypatch.setattr(gen, "derive", derivations.__getitem__)
    texts, derivs = gen.expected_files(GENERATED_DIR)
    assert set(texts) == set(GENERATED_DIR.glob("*.py"))
    assert {d.model.name for d in derivs.values()} == set(MODELS)
    stale = emit.diff_files(texts)
    assert not stale, "generated/ is stale; run `bhq generate`:\n" + "\n".join(stale.values())


@pytest.mark.slow
def test_regenerating_twice_is_byte_identical_across_hash_seeds(tmp_path):
    """Deterministic output: two fresh processes with different hash seeds write the same bytes
    (run side by side: each derives every model)."""
    procs = {}
    for seed in ("1", "2"):
        out = tmp_path / f"g{seed}"
        env = dict(os.environ, PYTHONHASHSEED=seed)
        procs[out] = subprocess.Popen(
            [sys.executable, "-m", "bhq.cli.app", "generate", "--out", str(out)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env,
        )  # fmt: skip
    outs = []
    for out, proc in procs.items():
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
        outs.append({p.name: p.read_bytes() for p in sorted(out.glob("*.py"))})
    assert outs[0] == outs[1]
    assert outs[0] == {p.name: p.read_bytes() for p in sorted(GENERATED_DIR.glob("*.py"))}


@pytest.mark.parametrize("name", MODELS)
def test_every_module_describes_itself(derivations, name):
    """Interface 2: everything the run time knows about a model, the module says."""
    mod, d = _mod(name), derivations[name]
    assert mod.API == 4 and mod.NAME == name
    assert mod.Q_NAMES == tuple(str(c) for c in d.coordinates)
    assert len(mod.Q_UNITS) == len(mod.Q_NAMES)
    assert set(mod.Q_UNITS) <= {"m", "rad"} and mod.Q_UNITS[:2] == ("m", "m")
    assert mod.V_NAMES == tuple(str(s) for s in d.v)
    assert mod.INPUT_NAMES == d.input_names
    assert [(p.name, p.default, p.unit, p.positive) for p in mod.PARAMETERS] == [
        (p.name, p.default, p.unit, p.positive) for p in d.model.parameters
    ]
    # every built-in parameter is a size, but the floor's angles (docs/contact.md §2)
    assert all(p.positive for p in mod.PARAMETERS[:-2])
    assert [p.name for p in mod.PARAMETERS[-2:]] == ["slope", "slope_dir"]
    assert mod.CONTACT == (0, 1) and mod.Q_NAMES[mod.HEADING] == "psi"
    assert [mod.V_NAMES[i] for i in mod.LAW_V] == ["dbeta", "dphi"]
    assert [mod.Q_NAMES[i] for i in mod.LAW_Q] == ["beta", "phi"]
    assert mod.PARAMETERS[mod.RADIUS].name == "R"
    # shapes agree with the names
    q, v = np.zeros(len(mod.Q_NAMES)), np.zeros(len(mod.V_NAMES))
    p = mod.parameters()
    assert mod.S(q, p).shape == (len(mod.Q_NAMES), len(mod.V_NAMES))
    assert mod.Bbar(q, p).shape == (len(mod.V_NAMES), len(mod.INPUT_NAMES))
    assert mod.P(p).shape == (len(mod.P_NAMES),)
    assert mod.regressor(q, v, v, v, p).shape == (len(mod.V_NAMES), len(mod.P_NAMES))
    assert mod.REGRESSOR_RANK == d.regressor.rank and len(mod.IDENTIFIABLE) == mod.REGRESSOR_RANK
    # controllers: each one's gains, states and closed-loop functions, batch and scalar
    assert mod.DEFAULT_CONTROLLER in mod.CONTROLLERS
    assert set(mod.GAINS) == set(mod.STATES) == set(mod.CONTROLLERS)
    assert "kinematic" in mod.CONTROLLERS
    loops = ("plant", *(f for c in mod.CONTROLLERS for f in LOOPS.get(c, (f"rhs_{c}",))))
    for fn in loops:
        assert callable(getattr(mod, fn)) and callable(getattr(mod, f"{fn}_1")), fn
    for c in set(LOOPS) - set(mod.CONTROLLERS):
        assert not any(hasattr(mod, f) for f in LOOPS[c]), c
    # the law's gains, then the saturation of its demand (speed_limit)
    assert mod.GAINS["kinematic"] == ("C", "k", "eps", "vmax")


def test_every_carried_controller_declares_its_scheme():
    """SCHEMES: what each carried controller's loop asks of an integrator (issue 21), in
    CONTROLLERS order; a smoothing gain is one of the controller's gains and the helpers a
    scheme names are generated."""
    from bhq.codegen.controllers.base import KINDS

    for name in MODELS:
        mod = _mod(name)
        assert tuple(mod.SCHEMES) == mod.CONTROLLERS
        for c, sch in mod.SCHEMES.items():
            assert sch["kind"] in KINDS and isinstance(sch["auto"], str)
            if "smoothed_by" in sch:
                assert sch["smoothed_by"] in mod.GAINS[c] and sch["smoothed"]["kind"] in KINDS
            for fn in sch.get("functions", {}).values():
                assert callable(getattr(mod, fn)) and callable(getattr(mod, f"{fn}_1"))
    assert _mod("ball").SCHEMES["pd"] == {"kind": "smooth", "auto": "DOP853"}
    assert _mod("bhq1").SCHEMES["pendulum"] == {"kind": "stiff", "auto": "LSODA"}
    smc = _mod("paper").SCHEMES["smc"]
    assert (smc["kind"], smc["auto"], smc["smoothed_by"]) == ("set-valued", "set-valued", "width")
    assert smc["smoothed"] == {"kind": "stiff", "auto": "Radau"}
    assert smc["functions"] == {"implicit": "smc_implicit", "advance": "smc_advance"}
    assert smc["settings"] == {
        "step": "smc_h", "step_reach": "smc_h_reach", "check_tol": "smc_tol",
        "check_rtol": "smc_rtol",
    }  # fmt: skip


def test_the_controllers_module_declares_every_laws_settings_and_gain_sources():
    """generated/controllers.py: each setting row has the documented keys, names a known
    controller, and every gain of every model's controllers has a source that is a setting
    (the law's C, k, eps: the run time's own) with a valid index."""
    from bhq.generated import controllers as gc

    keys = ["name", "default", "kind", "unit", "help", "check", "length", "commands", "controller"]
    names = [r["name"] for r in gc.SETTINGS]
    assert len(set(names)) == len(names)
    rows = {r["name"]: r for r in gc.SETTINGS}
    for r in gc.SETTINGS:
        assert list(r) == keys and r["controller"] in gc.CONTROLLERS
        assert r["kind"] in ("float", "vec") and set(r["commands"]) <= {"sim", "sweep", "paper"}
        assert r["check"] in (None, "positive", "positive_all", "nonneg", "finite_all") or (
            r["check"].startswith("at_most:") and float(r["check"][8:]) > 0
        )
    for name in MODELS:
        mod = _mod(name)
        assert set(mod.CONTROLLERS) <= set(gc.CONTROLLERS)
        for gains in mod.GAINS.values():
            for g in gains:
                setting, idx = gc.GAIN_SOURCES[g]
                if setting in ("C", "k", "eps"):
                    assert idx is None
                    continue
                row = rows[setting]
                assert (idx is None) == (row["kind"] == "float")
                assert idx is None or idx < row["length"]
    assert rows["angle_limit"]["check"] == f"at_most:{np.pi / 2!r}"
    assert rows["smc_h"]["commands"] == ("sim",) and rows["smc_tol"]["commands"] == ("sweep",)
    assert gc.GAIN_SOURCES["width"] == ("boundary_layer", None)


def test_which_model_carries_which_controller():
    assert _mod("ball").CONTROLLERS == ("kinematic", "pd", "smc")
    assert _mod("paper").CONTROLLERS == ("kinematic", "pd", "smc")
    assert _mod("ball").DEFAULT_CONTROLLER == "pd"
    # bhq1 is underactuated (5 reduced velocities, 2 motors): not the paper's PD/SMC, but the
    # kinematic loop and the pendulum controller (its default).
    assert _mod("bhq1").CONTROLLERS == ("kinematic", "pendulum")
    assert _mod("bhq1").DEFAULT_CONTROLLER == "pendulum"
    assert _mod("bhq1").STATES["pendulum"] == ("w_lean",)
    assert _mod("ball").STATES["pd"] == ("eps1", "eps2")
    assert _mod("ball").STATES["smc"][:2] == ("zd1", "zd2")


@pytest.mark.parametrize("name", MODELS)
def test_batch_and_single_state_calls_agree(name):
    mod = _mod(name)
    nq, nv, npar = len(mod.Q_NAMES), len(mod.V_NAMES), len(mod.PARAMETERS)
    rng = np.random.default_rng(3)
    q = rng.normal(size=(7, nq))
    v = rng.normal(size=(7, nv))
    p = mod.parameters()
    batch = mod.Vbar(q, v, p)
    assert batch.shape == (7, nv, nv)
    for i in range(7):
        np.testing.assert_allclose(mod.Vbar(q[i], v[i], p), batch[i], rtol=1e-14, atol=0)
        np.testing.assert_allclose(mod.energy(q[i], v[i], p), mod.energy(q, v, p)[i], rtol=1e-14)
    # parameters with their own batch dimension broadcast against states
    P = np.tile(p, (7, 1)) * rng.uniform(0.5, 2, (7, npar))
    assert mod.Mbar(q, P).shape == (7, nv, nv)
    assert mod.Mbar(q[0], P).shape == (7, nv, nv)
    np.testing.assert_allclose(mod.Mbar(q[2], P[2]), mod.Mbar(q, P)[2], rtol=1e-14)
    assert mod.S(q.reshape(7, 1, nq), p).shape == (7, 1, nq, nv)
    assert mod.energy(q, v, p).shape == (7,) and mod.kinetic_energy(q, v, p).shape == (7,)
    assert mod.Bbar(q, p).dtype == float and mod.Bbar(q[0], p).dtype == float


def test_parameters_helper_builds_p_and_rejects_unknown_names():
    mod = _mod("ball")
    assert [par.name for par in mod.PARAMETERS] == ["R", "m", "I", "slope", "slope_dir"]
    np.testing.assert_array_equal(mod.parameters({"m": 2.4}), [0.1, 2.4, 6.67e-4, 0.0, 0.0])
    np.testing.assert_array_equal(mod.parameters(I=1e-3), [0.1, 2.0, 1e-3, 0.0, 0.0])
    with pytest.raises(KeyError, match="valid: R, m, I, slope, slope_dir"):
        mod.parameters(mass=3)


@pytest.mark.parametrize("name", MODELS)
def test_parameters_helper_of_every_model(name):
    mod = _mod(name)
    names = [par.name for par in mod.PARAMETERS]
    np.testing.assert_array_equal(mod.parameters(), [par.default for par in mod.PARAMETERS])
    last = names[-1]
    np.testing.assert_array_equal(mod.parameters({last: 7.0})[-1], 7.0)
    with pytest.raises(KeyError, match="valid: " + re.escape(", ".join(names))):
        mod.parameters(nosuch=1.0)


def _public_functions(text: str) -> dict[str, str]:
    """name → body of every public top-level function."""
    out = {}
    parts = re.split(r"^def ", text, flags=re.M)
    for part in parts[1:]:
        name = part.split("(", 1)[0]
        if not name.startswith("_"):
            out[name] = part
    return out


@pytest.mark.parametrize("path", sorted(GENERATED_DIR.glob("*.py")), ids=lambda p: p.name)
def test_every_file_has_the_do_not_edit_header_and_op_counts(path: Path):
    text = path.read_text()
    assert "generated by `bhq generate`" in text.splitlines()[1]
    assert "do not edit" in text.splitlines()[1]
    assert "Regenerate with: bhq generate" in text
    if path.name != "__init__.py":
        assert "SymPy " in text and "sha256" in text
    if path.name not in ("__init__.py", "controllers.py"):  # controllers.py: data, no functions
        fns = _public_functions(text)
        assert fns
        # Every generated function carries its operation count; the scalar forms <name>_1 are
        # printed from the same CSE as their batch function (which carries it), and
        # parameters()/evaluate() are not generated math.
        for name, body in fns.items():
            if name in ("parameters", "evaluate"):
                continue
            if name.endswith("_1") and name[:-2] in fns:
                continue
            assert "# Total ops:" in body, name


def test_generated_modules_do_not_import_sympy():
    mods = ", ".join(f"bhq.generated.{n}" for n in (*MODELS, "paths", "controllers"))
    code = f"import {mods}, sys; print('sympy' in sys.modules)"
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert r.stdout.strip() == "False", r.stderr


def test_failed_rename_leaves_every_file_as_it_was(tmp_path, monkeypatch):
    for p in GENERATED_DIR.glob("*.py"):
        shutil.copy(p, tmp_path / p.name)
    before = {p: p.read_bytes() for p in tmp_path.glob("*.py")}
    assert len(before) >= 3
    texts = {p: t + "# changed\n" for p, t in ((p, p.read_text()) for p in before)}
    calls = {"n": 0}
    real = os.replace

    def flaky(a, b):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("disk full")
        return real(a, b)

    monkeypatch.setattr(emit.os, "replace", flaky)
    with pytest.raises(OSError):
        emit.write_atomic(texts)
    assert calls["n"] == 3
    assert {p: p.read_bytes() for p in tmp_path.glob("*.py")} == before
    assert not list(tmp_path.glob(".*.tmp"))


def test_failed_derivation_leaves_the_output_untouched(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text(
        "from bhq.codegen.model import ModelSpec, Parameter\nimport sympy as sp\nR=sp.Symbol('R')\n"
        "def T(k):\n    raise RuntimeError('boom in the middle')\n"
        "MODEL = ModelSpec(name='bad', description='', parameters=(Parameter(R, 0.1, 'm', 'r'),), radius=R, kinetic_energy=T)\n"
    )
    out = tmp_path / "out"
    out.mkdir()
    (out / "bad.py").write_text("old contents\n")
    with pytest.raises(RuntimeError):
        generate(str(bad), out)
    assert (out / "bad.py").read_text() == "old contents\n"
    assert sorted(p.name for p in out.iterdir()) == ["bad.py"]
