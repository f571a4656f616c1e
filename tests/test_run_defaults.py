"""A model's own run defaults (its ``RUN_DEFAULTS``): generated from its ``run_defaults``,
checked at generation, applied by the run time to every setting the user did not set, and
recorded as the values the run used."""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import replace
from types import SimpleNamespace

import pytest

from bhq.codegen.model import ModelError, check_run_defaults
from bhq.codegen.models import load_model as load_spec
from bhq.codegen.pipeline import setting_kinds
from bhq.engine.config import (
    SETTINGS,
    SimConfig,
    load_toml,
    merge,
    pinned,
    to_toml,
    validate,
    with_model_defaults,
)
from bhq.engine.model.load import Model, load_model

from .conftest import ANISO_MODEL, MODELS, bhq_main, one_line

TABLE = {s.name: s.default for s in SETTINGS}


def _printed(capsys, *argv: str) -> dict:
    """``bhq sim ARGV --print-config`` as TOML."""
    capsys.readouterr()
    assert bhq_main("sim", *argv, "--print-config") == 0
    return tomllib.loads(capsys.readouterr().out)


def _fake(**defaults) -> SimpleNamespace:
    """A loaded model as with_model_defaults reads it: its name and run defaults."""
    return SimpleNamespace(name="fake", run_defaults=defaults)


# -- generation ---------------------------------------------------------------------------


def test_codegen_knows_every_setting_of_the_run_time_with_its_kind():
    """The code generator reads the run time's settings table without importing it; what
    it reads is that table, name and kind."""
    assert setting_kinds() == {s.name: s.kind for s in SETTINGS}


@pytest.mark.parametrize("name", MODELS)
def test_generated_run_defaults_are_the_models_own_sorted(name):
    """Each generated module's RUN_DEFAULTS is its model's run_defaults, checked, in sorted
    key order ({} for a model without any)."""
    mod = load_model(name).module
    spec = load_spec(name)
    assert mod.RUN_DEFAULTS == check_run_defaults(spec, setting_kinds())
    assert list(mod.RUN_DEFAULTS) == sorted(mod.RUN_DEFAULTS)
    assert mod.RUN_DEFAULTS == dict(spec.run_defaults)


def test_bhq1_rolls_faster_and_the_paper_models_keep_the_table():
    """bhq1 declares its forward rate and horizon; ball and paper declare none."""
    assert set(load_model("bhq1").run_defaults) == {"C", "t_end"}
    assert load_model("bhq1").run_defaults["C"] != TABLE["C"]
    assert load_model("ball").run_defaults == {} and load_model("paper").run_defaults == {}


def test_every_builtin_run_default_passes_the_settings_checks():
    """A built-in model's run defaults are valid values of their settings (validate)."""
    for name in MODELS:
        model = load_model(name)
        cfg = with_model_defaults(SimConfig(model=name), model)
        assert validate(cfg) is cfg
        for key, val in model.run_defaults.items():
            assert getattr(cfg, key) == val


def _spec_with(**defaults):
    return replace(load_spec("ball"), run_defaults=defaults)


@pytest.mark.parametrize(
    ("defaults", "fragment"),
    [
        ({"t_ned": 5.0}, "'t_ned' is not a setting of a run; did you mean 't_end'?"),
        ({"no_such_thing": 1.0}, "'no_such_thing' is not a setting of a run"),
        ({"model": "ball"}, "'model' cannot be a model's default"),
        ({"controller": "pd"}, "declare default_controller instead"),
        ({"C": "fast"}, "C = 'fast' is not a value of a float setting"),
        ({"Kv": (1.0,) * 0}, "is not a value of a vec setting"),
        ({"C": math.inf}, "is not a value of a float setting"),
    ],
)
def test_a_run_default_that_is_not_a_setting_value_is_refused(defaults, fragment):
    """A key that is not a setting a model may default, or a value not of its kind: one
    line naming the model and the key."""
    with pytest.raises(ModelError) as exc:
        check_run_defaults(_spec_with(**defaults), setting_kinds())
    msg = str(exc.value)
    assert fragment in msg and msg.startswith("model 'ball': run_defaults") and "\n" not in msg


def test_generating_a_model_file_with_a_wrong_key_fails_in_one_line(tmp_path, capsys):
    """``bhq generate`` of a model file whose run_defaults names no setting: exit 2 and
    one line (before any derivation), nothing written."""
    src = tmp_path / "aniso.py"
    src.write_text(ANISO_MODEL.replace("\n)\n", '\n    run_defaults={"C_typo": 1.0},\n)\n'))
    out = tmp_path / "gen"
    line = one_line(capsys, 2, "generate", "--model", str(src), "--out", str(out))
    assert "model 'aniso': run_defaults: 'C_typo' is not a setting of a run" in line
    assert not out.exists() or not list(out.glob("*.py"))


@pytest.mark.slow  # derives the model file: about 2 minutes
def test_a_model_files_run_defaults_reach_its_runs(tmp_path, monkeypatch, capsys):
    """A model file's run_defaults, generated on first use, are what its run prints."""
    monkeypatch.setenv("BHQ_CACHE_DIR", str(tmp_path / "cache"))
    src = tmp_path / "aniso.py"
    src.write_text(
        ANISO_MODEL.replace("\n)\n", '\n    run_defaults={"C": 0.2, "Kv": [4, 6]},\n)\n')
    )
    d = _printed(capsys, "--model", str(src))
    assert (d["C"], d["Kv"], d["t_end"]) == (0.2, [4.0, 6.0], TABLE["t_end"])


# -- the run time -------------------------------------------------------------------------


def test_defaults_go_where_the_user_set_nothing():
    """The model's value replaces the table's; what the user set (by merge, by name to
    SimConfig, or any value other than the table's) stays; twice is once."""
    model = _fake(C=1.0, t_end=30.0, k=2.0)
    cfg = merge(SimConfig(), {"t_end": TABLE["t_end"]})  # the table's value, set explicitly
    used = with_model_defaults(cfg, model)
    assert (used.C, used.t_end, used.k) == (1.0, TABLE["t_end"], 2.0)
    assert with_model_defaults(used, model) == used
    assert with_model_defaults(SimConfig(C=TABLE["C"]), model).C == TABLE["C"]
    assert with_model_defaults(replace(SimConfig(), k=3.0), model).k == 3.0
    assert with_model_defaults(pinned(SimConfig()), model) == SimConfig()


def test_explicit_marks_survive_replace_and_leave_equality_alone():
    """``explicit`` is carried by dataclasses.replace and is not part of a config's value."""
    cfg = merge(SimConfig(), {"C": 0.05})
    assert "C" in replace(cfg, t_end=5.0).explicit
    assert cfg == SimConfig() and "C" not in SimConfig().explicit


def test_a_module_without_run_defaults_has_none():
    """A module generated before RUN_DEFAULTS existed: no run defaults, nothing changes."""
    model = Model(SimpleNamespace(NAME="old"), "old", "generated file")
    assert model.run_defaults == {}
    assert with_model_defaults(SimConfig(), model) == SimConfig()


def test_a_module_with_a_run_default_that_is_no_setting_is_one_error():
    from bhq.errors import BhqError

    with pytest.raises(BhqError, match="'nope' is not a setting a model can default"):
        with_model_defaults(SimConfig(), _fake(nope=1.0))


def test_the_ball_model_keeps_the_table_defaults(capsys):
    """``bhq sim`` on ball prints the table's C and t_end."""
    d = _printed(capsys)
    assert (d["model"], d["C"], d["t_end"]) == ("ball", TABLE["C"], TABLE["t_end"])


def test_print_config_shows_bhq1s_values_and_an_explicit_one(capsys, tmp_path):
    """On bhq1: the model's C unless given, on the command line or in a --config TOML,
    even when what is given is the table's own value."""
    own = load_model("bhq1").run_defaults
    assert _printed(capsys, "--model", "bhq1")["C"] == own["C"]
    assert _printed(capsys, "--model", "bhq1", "--C", str(TABLE["C"]))["C"] == TABLE["C"]
    toml = tmp_path / "c.toml"
    toml.write_text(f'model = "bhq1"\nC = {TABLE["C"]!r}\n')
    assert _printed(capsys, "--config", str(toml))["C"] == TABLE["C"]


def test_sweep_specs_carry_the_models_defaults():
    """A sweep's runs use the model's defaults too, and an explicit value over them."""
    from bhq.engine.sweep.specs import build_specs

    own = load_model("bhq1").run_defaults
    base = merge(SimConfig(), {"model": "bhq1", "n": 2})
    assert build_specs(base, ())[0].cfg.C == own["C"]
    assert build_specs(merge(base, {"C": TABLE["C"]}), ())[0].cfg.C == TABLE["C"]


def test_the_papers_scenarios_run_on_their_own_values():
    """A scenario's configuration is pinned: a model's run defaults never enter it."""
    from bhq.engine.paper import SCENARIOS

    for sc in SCENARIOS:
        cfg = pinned(merge(SimConfig(), sc.settings, source=sc.key))
        assert with_model_defaults(cfg, _fake(C=9.0, t_end=1.0, k=3.0)) == cfg


def test_help_says_which_defaults_a_model_may_change(capsys):
    """The settings the built-in models default are the ones the help marks, as "the
    model's, else <the table's>"."""
    marked = {s.name for s in SETTINGS if s.by_model}
    assert marked == {k for name in MODELS for k in load_model(name).run_defaults}
    capsys.readouterr()
    assert bhq_main("sim", "--help-all") == 0
    text = " ".join(capsys.readouterr().out.split())
    for name in sorted(marked):
        assert f"the model's, else {TABLE[name]:g}" in text, name


# -- runs ---------------------------------------------------------------------------------


def _run(tmp_path, name: str, *argv: str) -> tuple[int, dict, dict]:
    out = tmp_path / name
    rc = bhq_main("sim", "--model", "bhq1", "--path", "parabola", "--no-plot", "--out", str(out),
                  *argv)  # fmt: skip
    metrics = json.loads((out / "metrics.json").read_text())
    return rc, metrics, tomllib.loads((out / "config.toml").read_text())


def test_bhq1_parabola_with_no_options_converges_and_records_its_settings(tmp_path):
    """The paper's robot on the main job with no options: status ok, exit 0; its
    config.toml holds the values used (the model's C and t_end), and reading it back gives
    the same configuration the run used, which the model's defaults no longer change."""
    own = load_model("bhq1").run_defaults
    rc, metrics, used = _run(tmp_path, "plain")
    assert rc == 0 and metrics["status"] == "ok" and metrics["converged"]
    assert (used["C"], used["t_end"]) == (own["C"], own["t_end"])
    again = load_toml(tmp_path / "plain" / "config.toml")
    assert with_model_defaults(again, load_model("bhq1")) == again
    assert to_toml(again) == (tmp_path / "plain" / "config.toml").read_text()


def test_an_explicit_C_on_bhq1_is_honoured(tmp_path):
    """``--C 0.05`` (the table's value) on bhq1 is the user's: the run's config says so."""
    rc, metrics, used = _run(tmp_path, "slow-roll", "--C", str(TABLE["C"]), "--t-end", "2")
    assert used["C"] == TABLE["C"] and used["t_end"] == 2.0
    assert rc == (0 if metrics["status"] == "ok" else 1)
