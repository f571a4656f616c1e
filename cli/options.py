"""Typer options made from :data:`bhq.engine.config.SETTINGS` (the one configuration source).

:func:`options_command` gives a command function the options of every setting in its
scope (name, flag, type and help text from the settings table), plus ``--config``,
``--print-config`` and ``--help-all``.  Unknown ``--NAME VALUE`` and ``--plant-NAME VALUE``
options are model-parameter shorthands (``--m 2.4``, ``--plant-m 2.4``): they are collected
here and checked against the model's own parameter names when the model is loaded.

The help is grouped in panels (:data:`PANELS`; each option's ``rich_help_panel``, decided
once by :func:`panel_of`).  ``--help`` shows a command's common options in one line each
and names the other options by panel; ``--help-all`` shows every option with its full text.
Both are plain text (click's formatter), on a terminal or not.
"""

from __future__ import annotations

import inspect
import math
import re
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Annotated, Any

import typer

from bhq.errors import BhqError

__all__ = [
    "options_command",
    "command_class",
    "parameter_shorthands",
    "config_from_options",
    "PANELS",
    "panel_of",
    "format_default",
    "option_help",
]

_TYPES = {"str": str, "float": float, "int": int, "vec": str, "map": list[str], "list": list[str]}
_METAVARS = {"str": "TEXT", "float": "X", "int": "N", "map": "NAME=VALUE", "list": "SPEC"}

#: The help's panels, in order.  A law's own settings are always in "Controller".
PANELS = (
    "Task",
    "Model and parameters",
    "Controller",
    "Integration",
    "Output",
    "Limits",
    "Robots and sampling",
    "Execution",
)
#: The panel of ``--config``, ``--print-config``, ``--help-all`` and ``--help``.
GENERAL = "Options"
#: Where a run-time setting missing from :data:`_PANEL_OF` is shown (a test keeps it empty).
OTHER = "Other"

# The panel of each of the run's own settings, by what the setting is about: what the run
# controls and from where (task), the robot (model), the law, the solver, what is written,
# the bounds that stop a run, and a sweep's robots and where its chunks run.
_PANEL_OF: dict[str, str] = {
    **dict.fromkeys(
        ("path", "trajectory", "goal", "goal_speed", "goal_tol", "goal_tol_attitude")
        + ("t_end", "q0", "v0"),
        "Task",
    ),
    **dict.fromkeys(
        ("model", "param", "plant", "disturbance", "slope", "slope_dir", "friction")
        + ("friction_kinetic",),
        "Model and parameters",
    ),
    **dict.fromkeys(
        ("controller", "torque", "C", "k", "eps", "eps_sing", "tau0", "inputs"), "Controller"
    ),
    **dict.fromkeys(
        ("method", "rtol", "atol", "max_step", "tol", "backend", "backend_min_t", "slip_step"),
        "Integration",
    ),
    **dict.fromkeys(("out", "plot", "animate", "dt_out"), "Output"),
    **dict.fromkeys(
        ("accel_max", "v_max", "tau_max", "time_limit", "derive_time_limit", "budget"), "Limits"
    ),
    **dict.fromkeys(
        ("n", "seed", "vary", "disturbance_amplitude", "amplitude_levels", "omega")
        + ("success_tol",),
        "Robots and sampling",
    ),
    **dict.fromkeys(
        ("workers", "scheduler", "scheduler_timeout", "chunk_size", "resume"), "Execution"
    ),
}

#: The options ``--help`` shows (the others: ``--help-all``), by command.
_COMMON: dict[str, tuple[str, ...]] = {
    "sim": ("model", "path", "trajectory", "goal", "controller", "C", "param", "plant", "t_end")
    + ("q0", "disturbance", "method", "out", "plot", "animate"),
    "sweep": ("model", "path", "trajectory", "goal", "controller", "param", "t_end", "n", "seed")
    + ("vary",)
    + ("disturbance_amplitude", "workers", "out", "plot", "resume"),
    "paper": ("out", "plot"),
}
#: One-line help of the common options (``--help-all`` gives the settings' full text).
_SHORT: dict[str, str] = {
    "model": "Built-in (ball, paper, bhq1) or a .py file",
    "path": "Built-in path (bhq paths) or f(x, y)",
    "trajectory": "Track 'XD(t), YD(t)' or a built-in one",
    "goal": "Stabilise at 'x,y' or 'x,y,psi,beta,phi'",
    "controller": "kinematic, pd, smc, ... [the model's]",
    "param": "Model parameter (repeatable; --NAME V)",
    "plant": "Plant-only parameter: a model error (repeatable)",
    "C": "Forward rate of the kinematic law (rad/s)",
    "t_end": "End time (s)",
    "q0": "Initial q (the model's Q_NAMES)",
    "disturbance": "d on the inputs: none, sin:A:F, 'a,b'",
    "method": "Integrator: DOP853, Radau, set-valued",
    "out": "Output folder [out/...]",
    "plot": "Do not write the PNG figures",
    "animate": "Also write animation.gif",
    "n": "Robots per controller",
    "seed": "Random seed",
    "vary": "NAME=MEAN:STD or NAME=LO..HI (repeatable)",
    "disturbance_amplitude": "a of d = a sin(omega t): a or LO:HI",
    "workers": "Processes (0: all cores)",
    "resume": "Continue the sweep interrupted in --out",
}
_HELP_ALL = "bhq.help_all"  # ctx.meta key: format every option, in full


def panel_of(s) -> str:
    """The help panel of setting ``s``: a law's own setting is in "Controller", a run-time
    one where :data:`_PANEL_OF` puts it (:data:`OTHER` if it is not placed yet)."""
    if s.controller is not None:
        return "Controller"
    return _PANEL_OF.get(s.name, OTHER)


def _pi_fraction(x: float) -> str | None:
    """``x`` as ``p pi/q`` (q <= 12) where it is one to rounding, else None."""
    if x == 0 or not math.isfinite(x):
        return None
    r = Fraction(x / math.pi).limit_denominator(12)
    if r.numerator == 0 or abs(r.numerator) > 12 or abs(float(r) * math.pi - x) > 1e-12 * abs(x):
        return None
    p = {1: "", -1: "-"}.get(r.numerator, str(r.numerator))
    return f"{p}pi" + ("" if r.denominator == 1 else f"/{r.denominator}")


def _number(x: Any) -> str:
    """A number for the help: 4 significant digits (``1.047 (pi/3)``, ``1e-08`` → ``1e-8``)."""
    if isinstance(x, bool) or not isinstance(x, float):
        return str(x)
    text = re.sub(r"e([+-])0*(\d)", lambda m: "e" + m.group(1).strip("+") + m.group(2), f"{x:.4g}")
    frac = _pi_fraction(x)
    return f"{text} ({frac})" if frac and float(text) != x else text


def format_default(s) -> str:
    """The default of setting ``s`` as the help shows it ('' where it has none to show)."""
    if s.default in (None, {}, ()) or s.kind == "bool":
        return ""
    if s.kind == "vec":
        text = ",".join(_number(float(x)) for x in s.default)
    else:
        text = _number(s.default)
    # A built-in model has its own default of it (its RUN_DEFAULTS, bhq.engine.config).
    return f"the model's, else {text}" if getattr(s, "by_model", False) else text


def option_help(s) -> str:
    """The full help text of setting ``s``: its help, unit and default, as sentences."""
    text = s.help[0].upper() + s.help[1:]
    if s.unit and s.unit != "-":
        text += f" ({s.unit})"
    if not text.endswith("."):
        text += "."
    default = format_default(s)
    return f"{text} Default: {default}." if default else text


def _short_help(s) -> str:
    text = _SHORT.get(s.name) or s.help.split(";")[0].split(":")[0]
    default = format_default(s)
    return f"{text} [{default}]" if default and "[" not in text else text


def _metavar(s) -> str | None:
    if s.kind == "vec":
        return ",".join("ABC"[: s.length]) if s.length in (2, 3) else "A,B,..."
    return _METAVARS.get(s.kind)


def _parameter(s) -> inspect.Parameter:
    panel = panel_of(s)
    if s.kind == "bool" and s.default is False:  # an opt-in switch: --NAME
        ann = Annotated[bool, typer.Option(s.option, help=option_help(s), rich_help_panel=panel)]
        return inspect.Parameter(
            s.name, inspect.Parameter.KEYWORD_ONLY, default=False, annotation=ann
        )
    if s.kind == "bool":
        flag = f"--no-{s.name.replace('_', '-')}"
        verb, rest = s.help.split(" ", 1)
        ann = Annotated[
            bool, typer.Option(flag, help=f"Do not {verb} {rest}.", rich_help_panel=panel)
        ]
        return inspect.Parameter(
            s.name, inspect.Parameter.KEYWORD_ONLY, default=False, annotation=ann
        )
    option = typer.Option(s.option, help=option_help(s), metavar=_metavar(s), rich_help_panel=panel)
    ann = Annotated[_TYPES[s.kind] | None, option]
    return inspect.Parameter(s.name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=ann)


def _help_all(ctx: typer.Context, value: bool) -> None:
    """``--help-all``: the help with every option in full, then exit."""
    if value and not ctx.resilient_parsing:
        ctx.meta[_HELP_ALL] = True
        typer.echo(ctx.get_help())
        ctx.exit()


def _general(name: str, flag: str, typ: Any, default: Any, help: str, **kw: Any):
    option = typer.Option(flag, help=help, rich_help_panel=GENERAL, **kw)
    return inspect.Parameter(
        name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=Annotated[typ, option]
    )


def options_command(command: str, body: Callable[..., Any], doc: str) -> Callable[..., Any]:
    """A Typer command function for ``command`` whose options are the settings in its scope.

    ``body(ctx, cfg_values: dict, config: Path | None, print_config: bool)`` receives
    the given options by setting name (``None`` where not given).
    """
    from bhq.engine.config import settings_for

    settings = settings_for(command)

    def fn(ctx: typer.Context, **kw: Any) -> Any:
        config = kw.pop("config", None)
        print_config = kw.pop("print_config", False)
        kw.pop("help_all", None)
        values = {}
        for s in settings:
            val = kw.get(s.name)
            if s.kind == "bool":
                values[s.name] = (not s.default) if val else None
            else:
                values[s.name] = val
        return body(ctx, values, config, print_config)

    params = [
        inspect.Parameter("ctx", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=typer.Context)
    ]
    params += [_parameter(s) for s in settings]
    params += [
        _general(
            "config", "--config", Path | None, None,
            "TOML file of settings (see --print-config).", metavar="FILE",
        ),
        _general(
            "print_config", "--print-config", bool, False,
            "Print the configuration as TOML and exit.",
        ),
        _general(
            "help_all", "--help-all", bool, False, "Show every option in full and exit.",
            is_eager=True, callback=_help_all,
        ),
    ]  # fmt: skip
    fn.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    fn.__doc__ = doc
    fn.__name__ = command
    return fn


def command_class(command: str) -> type:
    """The click command class of ``command``: its help in panels, the common options only
    under ``--help`` (each in one line; the others named by panel), all under ``--help-all``."""
    from typer.core import TyperCommand

    from bhq.engine.config import settings_for

    by_name = {s.name: s for s in settings_for(command)}
    common = set(_COMMON.get(command, ())) | {"config", "print_config", "help_all", "help"}

    class PanelledCommand(TyperCommand):
        def format_options(self, ctx, formatter) -> None:
            full = bool(ctx.meta.get(_HELP_ALL))
            shown: dict[str, list[tuple[str, str]]] = {}
            more: dict[str, list[str]] = {}
            for p in self.get_params(ctx):
                record = p.get_help_record(ctx)
                if record is None:
                    continue
                panel = getattr(p, "rich_help_panel", None) or GENERAL
                if full or p.name in common:
                    s = by_name.get(p.name)
                    text = record[1] if full or s is None else _short_help(s)
                    shown.setdefault(panel, []).append((record[0], text))
                else:
                    more.setdefault(panel, []).append(p.opts[0])
            _write_panels(formatter, shown)
            if more:
                title = f"More options (each in full: {ctx.command_path} --help-all)"
                _write_more(formatter, title, more)

    PanelledCommand.__name__ = f"{command.capitalize()}Command"
    return PanelledCommand


_ORDER = (*PANELS, OTHER, GENERAL)


def _write_rows(formatter, rows: list[tuple[str, str]], width: int) -> None:
    """Two columns, the first ``width`` wide (a longer entry has its text on the next line);
    the text wrapped between words, never at a hyphen of an option's name."""
    import textwrap

    indent = " " * formatter.current_indent
    avail = max(formatter.width - len(indent) - width - 2, 20)
    for first, text in rows:
        lines = textwrap.wrap(text, avail, break_on_hyphens=False) or [""]
        if len(first) > width:
            formatter.write(f"{indent}{first}\n")
            first = ""
        for line in lines:
            formatter.write(f"{indent}{first:<{width}}  {line}\n")
            first = ""


def _write_panels(formatter, shown: dict[str, list[tuple[str, str]]]) -> None:
    """One section per panel, the option column as wide in each (at most 24)."""
    width = min(24, max(len(first) for rows in shown.values() for first, _ in rows))
    for panel in (p for p in _ORDER if p in shown):
        with formatter.section(panel):
            _write_rows(formatter, shown[panel], width)


def _write_more(formatter, title: str, more: dict[str, list[str]]) -> None:
    """The options not shown, by panel."""
    with formatter.section(title):
        rows = [(p, " ".join(more[p])) for p in _ORDER if p in more]
        _write_rows(formatter, rows, max(len(p) for p in more))


def parameter_shorthands(extra: list[str]) -> tuple[dict[str, str], dict[str, str]]:
    """``--NAME VALUE`` / ``--NAME=VALUE`` → param, ``--plant-NAME VALUE`` → plant.

    Raises
    ------
    BhqError
        An argument that is not such an option (a stray word, a flag without a value).
    """
    param: dict[str, str] = {}
    plant: dict[str, str] = {}
    i = 0
    while i < len(extra):
        arg = extra[i]
        if not arg.startswith("--") or len(arg) < 3:
            raise BhqError(f"unexpected argument {arg!r}")
        name, eq, val = arg[2:].partition("=")
        if not eq:
            if i + 1 >= len(extra):
                raise BhqError(f"no such option {arg} (or it needs a value)")
            val = extra[i + 1]
            i += 1
        target = param
        if name.startswith("plant-"):
            name, target = name[len("plant-") :], plant
        target[name] = val
        i += 1
    return param, plant


def config_from_options(ctx: typer.Context, values: dict, config: Path | None, command: str):
    """defaults < ``--config`` < options < parameter shorthands; the shorthands are checked
    against the model when it is loaded (an unknown one lists the model's parameters)."""
    from bhq.engine.config import SimConfig, load_toml, merge

    cfg = SimConfig()
    if config is not None:
        cfg = load_toml(config, cfg)
    cfg = merge(cfg, values, source="options")
    sh_param, sh_plant = parameter_shorthands(list(ctx.args))
    if sh_param or sh_plant:
        cfg = merge(cfg, {"param": sh_param or None, "plant": sh_plant or None}, source="options")
    return cfg, {**sh_param, **{f"plant-{k}": v for k, v in sh_plant.items()}}
