"""Typer options made from :data:`bhq.engine.config.SETTINGS` (the one configuration source).

:func:`options_command` gives a command function the options of every setting in its
scope (name, flag, type and help text from the settings table), plus ``--config`` and
``--print-config``.  Unknown ``--NAME VALUE`` and ``--plant-NAME VALUE`` options are
model-parameter shorthands (``--m 2.4``, ``--plant-m 2.4``): they are collected here and
checked against the model's own parameter names when the model is loaded.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from bhq.errors import BhqError

__all__ = ["options_command", "parameter_shorthands", "config_from_options"]

_TYPES = {"str": str, "float": float, "int": int, "vec": str, "map": list[str], "list": list[str]}


def _help(s) -> str:
    unit = f" ({s.unit})" if s.unit and s.unit != "-" else ""
    if s.default in (None, {}, ()) or s.kind == "bool":
        default = ""
    elif s.kind == "vec":
        default = " Default: " + ",".join(f"{x:g}" for x in s.default) + "."
    else:
        default = f" Default: {s.default}."
    text = s.help[0].upper() + s.help[1:]
    return f"{text}{unit}.{default}".replace("..", ".")


def _parameter(s) -> inspect.Parameter:
    if s.kind == "bool" and s.default is False:  # an opt-in switch: --NAME
        ann = Annotated[bool, typer.Option(s.option, help=_help(s))]
        return inspect.Parameter(
            s.name, inspect.Parameter.KEYWORD_ONLY, default=False, annotation=ann
        )
    if s.kind == "bool":
        flag = f"--no-{s.name.replace('_', '-')}"
        ann = Annotated[
            bool,
            typer.Option(flag, help=f"Do not {s.help.split(' ', 1)[0]} {s.help.split(' ', 1)[1]}."),
        ]
        return inspect.Parameter(
            s.name, inspect.Parameter.KEYWORD_ONLY, default=False, annotation=ann
        )
    typ = _TYPES[s.kind]
    ann = Annotated[typ | None, typer.Option(s.option, help=_help(s))]
    return inspect.Parameter(s.name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=ann)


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
    params.append(
        inspect.Parameter(
            "config",
            inspect.Parameter.KEYWORD_ONLY,
            default=None,
            annotation=Annotated[
                Path | None,
                typer.Option(
                    "--config", help="TOML file with any of the settings (see --print-config)."
                ),
            ],
        )  # fmt: skip
    )
    params.append(
        inspect.Parameter(
            "print_config",
            inspect.Parameter.KEYWORD_ONLY,
            default=False,
            annotation=Annotated[
                bool,
                typer.Option(
                    "--print-config", help="Print the effective configuration as TOML and exit."
                ),
            ],
        )  # fmt: skip
    )
    fn.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    fn.__doc__ = doc
    fn.__name__ = command
    return fn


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
