"""Configuration (bhq.engine.config): paper defaults, TOML loading, unknown keys, the
parameter maps ``param``/``plant``, validation, --print-config."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from bhq.engine.config import SETTINGS, SimConfig, load_toml, merge, to_toml, valid_keys, validate
from bhq.engine.model.load import load_model
from bhq.engine.run.simulate import build
from bhq.errors import BhqError

from .conftest import MODELS

#: A short run on the circle (a start that is not on the law's singular set for every model).
CIRCLE = {"path": "circle", "t_end": 3.0}


def _toml(tmp_path, text: str):
    f = tmp_path / "c.toml"
    f.write_text(text)
    return f


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert msg and "\n" not in msg
    return msg


def test_defaults_are_the_papers():
    c = SimConfig()
    assert (c.C, c.k) == (0.05, 1.0)
    assert c.Kv == (5.0, 5.0) and c.Ktau == (10.0, 20.0)
    assert (c.gamma, c.smc_K, c.smc_r, c.d1, c.d2, c.d3) == (
        1.0,
        (1.0, 1.0),
        (1.0, 1.0),
        10,
        10,
        10,
    )
    assert c.model == "ball" and c.torque == "filter" and c.disturbance == "none"
    # Derived defaults: the model's controller (PD for ball) and q0 = (3, 3) at rest (Eq. 67).
    assert c.controller is None and c.q0 is None
    assert c.param == {} and c.plant == {}
    assert c.t_end >= 30.0
    validate(c)
    b = build(c)
    assert b.loop.controller == "pd"
    np.testing.assert_array_equal(b.y0[:5], [3.0, 3.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("name", MODELS)
def test_parameter_defaults_are_the_generated_models(name):
    """Model parameters are no settings: their defaults come from the generated module."""
    import importlib

    mod = importlib.import_module(f"bhq.generated.{name}")
    b = build(merge(SimConfig(), {**CIRCLE, "model": name}))
    defaults = [p.default for p in mod.PARAMETERS]
    np.testing.assert_array_equal(b.pc, defaults)
    np.testing.assert_array_equal(b.pp, defaults)
    assert load_model(name).default_q0() == (3.0, 3.0) + (0.0,) * (len(mod.Q_NAMES) - 2)
    if name in ("ball", "paper"):  # the paper's R, m, I (Section 5)
        assert {p.name: p.default for p in mod.PARAMETERS} == {
            "R": 0.1, "m": 2.0, "I": 6.67e-4, "slope": 0.0, "slope_dir": 0.0,
        }  # fmt: skip


def test_load_toml(tmp_path):
    f = _toml(
        tmp_path,
        'path = "circle"\nt_end = 12\nKv = [1, 2]\nplot = false\n[param]\nI = 1e-3\n'
        "[plant]\nm = 2.4\n",
    )
    c = load_toml(f)
    assert c.path == "circle" and c.t_end == 12.0 and c.Kv == (1.0, 2.0)
    assert c.plot is False
    assert c.param == {"I": 1e-3} and c.plant == {"m": 2.4}
    b = build(c)  # param: controller and plant; plant: the plant only (a model error)
    np.testing.assert_array_equal(b.pc, [0.1, 2.0, 1e-3, 0.0, 0.0])  # level: slope 0
    np.testing.assert_array_equal(b.pp, [0.1, 2.4, 1e-3, 0.0, 0.0])


def test_unknown_key_lists_valid_keys(tmp_path):
    with pytest.raises(BhqError) as exc:
        load_toml(_toml(tmp_path, "t_ned = 3\n"))
    msg = _one_line(exc)
    assert "t_ned" in msg and "t_end" in msg and "controller" in msg


def test_table_other_than_param_and_plant_rejected(tmp_path):
    with pytest.raises(BhqError, match="valid keys") as exc:
        load_toml(_toml(tmp_path, "[solver]\nrtol = 1e-6\n"))
    assert "[param], [plant]" in _one_line(exc)


def test_old_flat_parameter_keys_are_unknown(tmp_path):
    """``plant_m`` (the old flat key) is not silently ignored: the map is ``[plant]``."""
    with pytest.raises(BhqError, match="unknown key 'plant_m'") as exc:
        load_toml(_toml(tmp_path, "plant_m = 2.4\n"))
    _one_line(exc)


@pytest.mark.parametrize(
    "text",
    [
        't_end = "long"',
        "q0 = [1, true]",
        "Kv = [1, 2, 3]",
        "plot = 1",
        "controller = 3",
        "Kv = [1, true]",
        "t_end =",
        "n = 1.5",
        '[plant]\nm = "heavy"',
        "[param]\nm = true",
        "param = 3",
        "[param.m]\nvalue = 2",
    ],
)
def test_bad_values(tmp_path, text):
    with pytest.raises(BhqError) as exc:
        load_toml(_toml(tmp_path, text + "\n"))
    _one_line(exc)


def test_not_utf8(tmp_path):
    f = tmp_path / "c.toml"
    f.write_bytes(b't_end = 3\npath = "\xff"\n')
    with pytest.raises(BhqError, match="UTF-8") as exc:
        load_toml(f)
    _one_line(exc)


def test_missing_file(tmp_path):
    with pytest.raises(BhqError, match="cannot read"):
        load_toml(tmp_path / "none.toml")


def test_to_toml_round_trip(tmp_path):
    c = merge(
        SimConfig(),
        {
            "path": "x**2 + y**2 - 4",
            "plant": {"I": 1e-3},
            "param": {"m": 2.2},
            "tau0": (0.0, 1.0),
            "q0": (1.0, 2.0, 0.0, 0.0, 0.5),
            "controller": "smc",
            "boundary_layer": 0.01,
            "t_end": float("inf"),
        },
    )
    text = to_toml(c)
    tomllib.loads(text)
    assert load_toml(_toml(tmp_path, text)) == c
    # Absent values are comments, not keys; the parameter maps are tables.
    default = to_toml(SimConfig())
    assert "# q0 =" in default and "# controller =" in default
    assert "[param]" in default and "[plant]" in default
    assert load_toml(_toml(tmp_path, default)) == SimConfig()
    # A sweep's configuration round-trips too (its own keys).
    s = merge(SimConfig(), {"n": 7, "vary": ("m=2:0.1",), "seed": 3})
    assert load_toml(_toml(tmp_path, to_toml(s, "sweep"))) == s


def test_flag_strings_parse():
    c = merge(SimConfig(), {"q0": "1, 2, 0, 0, 0.5", "Kv": "3,4"})
    assert c.q0 == (1.0, 2.0, 0.0, 0.0, 0.5) and c.Kv == (3.0, 4.0)
    with pytest.raises(BhqError):
        merge(SimConfig(), {"Kv": "1,2,3"})
    with pytest.raises(BhqError):
        merge(SimConfig(), {"q0": "1, a"})


def test_parameter_maps_merge_key_by_key():
    c = merge(SimConfig(), {"param": ["m=2.4", "I = 1e-3"]})
    assert c.param == {"m": 2.4, "I": 1e-3}
    c = merge(c, {"param": ["m=2.2"], "plant": {"m": 2.5}})
    assert c.param == {"m": 2.2, "I": 1e-3} and c.plant == {"m": 2.5}
    assert merge(c, {"param": []}) == c  # an empty repeatable option changes nothing
    for bad in (["m"], ["=2"], ["m=abc"]):
        with pytest.raises(BhqError) as exc:
            merge(SimConfig(), {"param": bad})
        _one_line(exc)


@pytest.mark.parametrize(
    "kw",
    [
        {"t_end": 0.0},
        {"t_end": float("inf")},
        {"method": "Euler"},
        {"rtol": 0.0},
        {"Kv": (5.0, 0.0)},
        {"dt_out": 100.0},
        {"eps": -1.0},
        {"q0": (float("nan"), 0, 0, 0, 0)},
        {"torque": "pwm"},
        {"path": "  "},
        {"controller": "smc", "method": "DOP853"},
        {"controller": "pd", "method": "set-valued"},
    ],
)
def test_validate_rejects(kw):
    with pytest.raises(BhqError) as exc:
        validate(merge(SimConfig(), kw))
    _one_line(exc)


def _model_rejections():
    """What only the model can reject: its parameters (each positive one), vector lengths,
    the controllers it carries."""
    import importlib

    out = []
    for name in MODELS:
        mod = importlib.import_module(f"bhq.generated.{name}")
        nq = len(mod.Q_NAMES)
        for par in mod.PARAMETERS:
            if par.positive:
                out.append((name, {"param": {par.name: 0.0}}, "must be positive"))
                out.append((name, {"plant": {par.name: -par.default}}, "must be positive"))
        out += [
            (name, {"param": {"mass": 2.0}}, "unknown parameter 'mass'"),
            (name, {"plant": {"R": float("nan")}}, "finite"),
            (name, {"q0": (3.0, 3.0)}, f"q0 must have {nq} values"),
            (name, {"q0": (3.0,) * (nq + 1)}, f"q0 must have {nq} values"),
            (name, {"controller": "lqr"}, "no controller 'lqr'"),
        ]
    # bhq1 is underactuated: it carries the kinematic loop only.
    out.append(("bhq1", {"controller": "pd"}, "no controller 'pd'"))
    out.append(("ball", {"tau0": (0.0, 0.0, 0.0)}, "tau0 must have 2 values"))
    out.append(("paper", {"controller": "smc", "P0": (0.0,)}, "P0 must have 3 values"))
    # A start on the law's singular set (D = f_x cos psi + f_y sin psi = 0 on the circle).
    out.append(("ball", {"q0": (3.0, 0.0, 0.0, 0.0, np.pi / 2)}, "singular set"))
    return out


@pytest.mark.parametrize(("name", "kw", "fragment"), _model_rejections(), ids=lambda x: str(x)[:40])
def test_build_rejects_what_the_model_cannot_take(name, kw, fragment):
    with pytest.raises(BhqError) as exc:
        build(merge(SimConfig(), {**CIRCLE, "model": name, **kw}))
    assert fragment in _one_line(exc)


def test_unknown_parameter_lists_the_models_parameters():
    with pytest.raises(BhqError) as exc:
        build(merge(SimConfig(), {**CIRCLE, "model": "bhq1", "plant": {"m": 2.4}}))
    msg = _one_line(exc)
    assert "unknown plant parameter 'm'" in msg and "m_p (kg)" in msg and "J_fx" in msg


def test_every_setting_documented():
    assert valid_keys() == [s.name for s in SETTINGS]
    assert len(set(valid_keys())) == len(valid_keys())
    for s in SETTINGS:
        assert s.help.strip(), s.name
        assert s.kind in ("str", "float", "int", "bool", "vec", "map", "list"), s.name
        assert s.option.startswith("--")


def test_simconfig_fields_are_the_settings_table():
    """SimConfig is a real dataclass whose fields are the settings: every setting is a field
    with the table's default, and every field a setting; a law's settings come from the
    generated controllers (bhq.generated.controllers) and name their law."""
    import dataclasses

    from bhq.generated import controllers

    fields = {f.name: f for f in dataclasses.fields(SimConfig)}
    assert set(fields) == set(valid_keys())
    base = SimConfig()
    for s in SETTINGS:
        f = fields[s.name]
        assert f.type != "Any", s.name  # typed
        want = {} if s.kind == "map" else s.default
        assert getattr(base, s.name) == want, s.name
        if s.kind == "map":
            assert f.default_factory is dict, s.name
        else:
            assert f.default == s.default, s.name
    rows = {r["name"]: r for r in controllers.SETTINGS}
    by_name = {s.name: s for s in SETTINGS}
    for name, row in rows.items():
        s = by_name[name]
        assert (s.default, s.kind, s.unit, s.help, s.scope, s.length, s.controller) == (
            row["default"], row["kind"], row["unit"], row["help"], tuple(row["commands"]),
            row["length"], row["controller"],
        )  # fmt: skip
    assert {s.name for s in SETTINGS if s.controller is not None} == set(rows)
    for gain, (key, idx) in controllers.GAIN_SOURCES.items():
        assert key in by_name, gain
        assert idx is None or by_name[key].kind == "vec", gain


def _main(*argv: str) -> int:
    from bhq.cli.app import main

    return main(list(argv))


def test_print_config(capsys):
    assert _main("sim", "--path", "circle", "--t-end", "7", "--print-config") == 0
    out = capsys.readouterr().out
    d = tomllib.loads(out)
    assert d["path"] == "circle" and d["t_end"] == 7.0 and d["model"] == "ball"
    assert "controller" not in d  # absent: the model's default controller
    assert d["param"] == {} and d["plant"] == {}
    assert _main("sim", "--path", "circle", "--controller", "pd", "--print-config") == 0
    assert tomllib.loads(capsys.readouterr().out)["controller"] == "pd"


def test_print_config_takes_parameter_shorthands(capsys):
    assert _main("sim", "--m", "2.4", "--plant-I=1e-3", "--param", "R=0.11", "--print-config") == 0
    d = tomllib.loads(capsys.readouterr().out)
    assert d["param"] == {"m": 2.4, "R": 0.11} and d["plant"] == {"I": 1e-3}
    assert (
        _main("sim", "--model", "bhq1", "--plant-m_p", "0.7", "--plant", "l=0.04", "--print-config")
        == 0
    )
    d = tomllib.loads(capsys.readouterr().out)
    assert d["model"] == "bhq1" and d["plant"] == {"m_p": 0.7, "l": 0.04}


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (("--mass", "2.4"), "model ball has no parameter 'mass'"),
        (("--model", "bhq1", "--plant-m", "2.4"), "model bhq1 has no parameter 'm'"),
        (("--m",), "needs a value"),
        (("stray",), "unexpected argument 'stray'"),
    ],
)
def test_bad_shorthand_is_one_line_exit_2(capsys, argv, fragment):
    assert _main("sim", *argv, "--print-config") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0], err


def test_config_file_then_flags(tmp_path, capsys):
    f = _toml(tmp_path, 'path = "line"\nt_end = 5.0\nk = 2.0\n[plant]\nm = 2.4\nI = 1e-3\n')
    assert (
        _main("sim", "--config", str(f), "--t-end", "9", "--plant-m", "2.5", "--print-config") == 0
    )
    d = tomllib.loads(capsys.readouterr().out)
    assert d["path"] == "line" and d["t_end"] == 9.0 and d["k"] == 2.0
    assert d["plant"] == {"m": 2.5, "I": 1e-3}
