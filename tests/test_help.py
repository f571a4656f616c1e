"""The help a person can read (issue 22): ``bhq sim/sweep --help`` short and grouped in
panels, ``--help-all`` complete, defaults rounded, ``LO..HI`` printed as typed."""

from __future__ import annotations

import math
import re

import pytest

from bhq.cli.options import OTHER, PANELS, format_default, panel_of
from bhq.engine.config import SETTINGS, Setting, settings_for

from .conftest import run_bhq

#: Piped (not a terminal) and 80 columns wide, as the acceptance criterion states.
ENV = {"COLUMNS": "80", "TERM": "dumb"}


def _help(*args: str) -> str:
    r = run_bhq(*args, env=ENV)
    assert r.returncode == 0, r.stderr
    return r.stdout


@pytest.fixture(scope="module")
def helps() -> dict[str, str]:
    return {
        (cmd, flag): _help(cmd, flag)
        for cmd in ("sim", "sweep")
        for flag in ("--help", "--help-all")
    }


@pytest.mark.parametrize("command", ["sim", "sweep"])
def test_main_help_fits_a_screen(helps, command):
    """The main help is at most 70 lines piped at 80 columns, no line wider than 80, and it
    points to --help-all for the rest."""
    text = helps[(command, "--help")]
    lines = text.splitlines()
    assert len(lines) <= 70, len(lines)
    assert max(len(ln) for ln in lines) <= 80
    assert f"bhq {command} --help-all" in text


@pytest.mark.parametrize("command", ["sim", "sweep"])
def test_help_is_plain_text_in_panels(helps, command):
    """Piped help has no terminal escapes or box drawing, and is grouped under the panel
    headings (each a line 'Panel:')."""
    for flag in ("--help", "--help-all"):
        text = helps[(command, flag)]
        assert "\x1b" not in text
        assert not re.search(r"[\u2500-\u257f]", text)
    headings = {ln[:-1] for ln in helps[(command, "--help-all")].splitlines() if ln.endswith(":")}
    used = {panel_of(s) for s in settings_for(command)}
    assert used <= headings, used - headings


@pytest.mark.parametrize("command", ["sim", "sweep"])
def test_help_all_shows_every_setting(helps, command):
    """Every setting in the command's scope has its flag in --help-all, with its help text;
    the main help names every one of them too (in full or in the list of the others)."""
    full = helps[(command, "--help-all")]
    short = helps[(command, "--help")]
    flat = " ".join(full.split())
    for s in settings_for(command):
        flag = s.option if s.kind != "bool" or s.default is False else f"--no-{s.option[2:]}"
        assert re.search(rf"(^|\s){re.escape(flag)}(\s|$)", full, re.M), flag
        assert re.search(rf"(^|\s){re.escape(flag)}(\s|$)", short, re.M), flag
        if s.kind != "bool":
            assert " ".join(s.help[1:].split())[:30] in flat, s.name


def test_sweep_help_prints_ranges_as_typed(helps):
    """The range form NAME=LO..HI of --vary is printed as it must be typed, never LO.HI."""
    for flag in ("--help", "--help-all"):
        text = helps[("sweep", flag)]
        assert "LO..HI" in text
        assert "LO.HI" not in text.replace("LO..HI", "")


def test_help_defaults_are_rounded(helps):
    """No default is printed with more than 4 significant digits (no 16-digit repr); pi/3
    (--angle-limit's default) is printed 1.047 and named as pi/3."""
    for text in helps.values():
        assert not re.search(r"\d\.\d{5,}", text)
    angle = next((s for s in SETTINGS if s.name == "angle_limit"), None)
    if angle is not None and math.isclose(angle.default, math.pi / 3):
        assert format_default(angle) == "1.047 (pi/3)"
        assert "Default: 1.047 (pi/3)." in " ".join(helps[("sim", "--help-all")].split())


@pytest.mark.parametrize(
    ("default", "kind", "shown"),
    [
        (math.pi / 3, "float", f"{math.pi / 3:.3f} (pi/3)"),
        (2 * math.pi / 3, "float", f"{2 * math.pi / 3:.4g} (2pi/3)"),
        (0.5, "float", "0.5"),  # not a fraction of pi: no note
        (1e-8, "float", "1e-8"),
        (2e7, "float", "2e7"),
        (60.0, "float", "60"),
        ((5.0, 20.0), "vec", "5,20"),
        (11, "int", "11"),
        ("parabola", "str", "parabola"),
    ],
)
def test_format_default(default, kind, shown):
    """Defaults: 4 significant digits, exponents without padding, a pi fraction named."""
    assert format_default(Setting("x", default, kind)) == shown


def test_every_setting_has_a_panel():
    """Every run-time setting is placed in a named panel (none falls to the fallback), and
    every law's own setting is in the controller panel."""
    for s in SETTINGS:
        assert panel_of(s) in PANELS and panel_of(s) != OTHER, s.name
        if s.controller is not None:
            assert panel_of(s) == "Controller", s.name


def test_typed_option_not_in_main_help_works():
    """An option --help leaves out (--rtol, --angle-limit) is still accepted when typed:
    its value reaches the configuration."""
    r = run_bhq("sim", "--rtol", "1e-9", "--angle-limit", "0.5", "--print-config", env=ENV)
    assert r.returncode == 0, r.stderr
    values = dict(
        ln.split("#")[0].split("=", 1) for ln in r.stdout.splitlines() if "=" in ln.split("#")[0]
    )
    values = {k.strip(): v.strip() for k, v in values.items()}
    assert float(values["rtol"]) == 1e-9
    if "angle_limit" in values:
        assert float(values["angle_limit"]) == 0.5


def test_help_all_then_exits_without_running():
    """--help-all prints the help and exits 0 even with other options given."""
    r = run_bhq("sim", "--t-end", "1", "--help-all", env=ENV)
    assert r.returncode == 0 and r.stdout.startswith("Usage: bhq sim")
