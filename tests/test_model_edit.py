"""A model edit: the shell's inertia made anisotropic, generated in a temporary directory."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from bhq.codegen.generate import check, expected_files

from .conftest import run_bhq


def _load(path):
    spec = importlib.util.spec_from_file_location("aniso_gen", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_edited_model_generates_and_passes_every_proof(aniso_file, tmp_path):
    out = tmp_path / "gen"
    r = run_bhq("generate", "--model", str(aniso_file), "--out", str(out))
    assert r.returncode == 0, r.stderr
    # the module (and its bytecode: generated modules are byte-compiled when written)
    assert sorted(p.name for p in out.iterdir() if p.name != "__pycache__") == ["aniso.py"]
    rep = check(out, str(aniso_file), n_states=200)
    assert not rep.stale
    names = {p.name for _, p in rep.proofs}
    for what in ("Property 2", "Property 3", "SymPy", "Lagrange-multiplier", "conserve T + U",
                 "motors' work"):  # fmt: skip
        assert any(what in n for n in names), what
    assert all(p.passed for _, p in rep.proofs), [
        (p.name, p.detail) for _, p in rep.proofs if not p.passed
    ]
    assert rep.ok
    mod = _load(out / "aniso.py")
    assert mod.API == 4 and mod.NAME == "aniso"
    assert [p.name for p in mod.PARAMETERS] == ["R", "m", "Ix", "Iy", "Iz", "slope", "slope_dir"]
    assert all(p.positive for p in mod.PARAMETERS[:5])  # the floor's angles may be 0
    assert mod.Q_NAMES == ("x", "y", "beta", "phi", "psi") and mod.V_NAMES == ("dbeta", "dphi")
    # the regressor has more columns than the isotropic ball's three (R²m, Rm: gravity on a
    # slope, I): one inertia per axis
    assert mod.P_NAMES == ("R**2*m", "R*m", "Ix", "Iy", "Iz")
    assert mod.regressor(
        [0, 0, 0.3, 0.1, 0.2], [0.1, 0.2], [1, 2], [3, 4], mod.parameters()
    ).shape == (2, 5)
    assert mod.REGRESSOR_RANK == 4
    # fully actuated like the ball: it carries every controller, with the law generated on its S
    assert mod.CONTROLLERS == ("kinematic", "pd", "smc")
    q, fv, g = np.array([3.0, 3.0, 0.2, 0.0, 0.1]), np.array([2.0, 6, 6, 2, 0, 2]), [0.05, 1, 0]
    import bhq.generated.ball as ball

    np.testing.assert_allclose(
        mod.vc(q, fv, g, mod.parameters()), ball.vc(q, fv, g, ball.parameters())
    )


@pytest.mark.slow
def test_edited_model_text_does_not_depend_on_where_it_is_written(aniso_file, tmp_path):
    a, _ = expected_files(tmp_path / "a", str(aniso_file))
    b, _ = expected_files(tmp_path / "b", str(aniso_file))
    assert [p.name for p in a] == [p.name for p in b] == ["aniso.py"]
    assert list(a.values()) == list(b.values())
