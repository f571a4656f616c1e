"""``bhq sim``: one run, its data, figures and record (a thin layer over :mod:`bhq.engine`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from bhq.errors import BhqError

if TYPE_CHECKING:  # the engine is imported when a command runs
    from bhq.engine.config import SimConfig

__all__ = ["sim_body", "check_shorthands", "SIM_DOC"]

SIM_DOC = (
    "Simulate path following (the paper's Section 5) or an open loop: write trajectory.csv, "
    "metrics.json, config.toml and the figures into one run folder."
)


def check_shorthands(shorthands: dict[str, str], model: Any) -> None:
    """Every ``--NAME``/``--plant-NAME`` shorthand names a parameter of the model."""
    names = set(model.parameter_names)
    for flag in shorthands:
        name = flag[len("plant-") :] if flag.startswith("plant-") else flag
        if name not in names:
            raise BhqError(
                f"no such option --{flag} (and model {model.name} has no parameter {name!r}; "
                f"its parameters: {', '.join(model.parameter_names)})"
            )


#: What a run past its wall-clock limit leaves out (the data are written all the same).
_LATE = (
    "bhq sim: {what}: the run's wall-clock limit (--time-limit {limit:g} s) was reached; "
    "the data are written (raise the limit with --time-limit SECONDS)"
)


def _past_deadline() -> bool:
    """Whether this process's run is past its ``--time-limit`` (which bounds the set-up, the
    integration, the figures and the animation of a run)."""
    import time

    from bhq.engine.run.simulate import last_deadline

    deadline = last_deadline()
    return deadline is not None and time.monotonic() > deadline


def sim_body(ctx: typer.Context, values: dict, config: Path | None, print_config: bool) -> None:
    from bhq.engine.config import validate

    from .options import config_from_options

    cfg, shorthands = config_from_options(ctx, values, config, "sim")
    validate(cfg)
    if print_config or not cfg.plot:
        return _sim(ctx, cfg, shorthands, print_config, None)
    from bhq.engine.figures.worker import FigureWorker

    # Forked before NumPy is imported: the child imports Matplotlib while this process
    # imports SciPy and integrates, then draws the figures (bhq.engine.figures.worker).
    with FigureWorker() as worker:
        _sim(ctx, cfg, shorthands, print_config, worker)


def _sim(
    ctx: typer.Context, cfg: SimConfig, shorthands: dict, print_config: bool, worker: Any
) -> None:
    from bhq.engine.config import to_toml
    from bhq.engine.model.load import load_model
    from bhq.engine.run.folders import default_run_dir, write_run
    from bhq.engine.run.simulate import run_sim

    model = load_model(cfg.model, time_limit=cfg.derive_time_limit)
    check_shorthands(shorthands, model)
    if print_config:
        typer.echo(to_toml(cfg, "sim"), nl=False)
        return
    out = Path(cfg.out) if cfg.out else default_run_dir(cfg, model)
    from bhq.engine.run.folders import check_writable

    check_writable(out, kind="run")  # before the run: its folder is bhq's, or untouched
    res = run_sim(cfg, progress=None, model=model)
    argv = (ctx.obj or {}).get("argv", sys.argv[1:])
    plot = cfg.plot and not _past_deadline()
    if cfg.plot and not plot:
        print(_LATE.format(what="figures were not drawn", limit=cfg.time_limit), file=sys.stderr)
    files = write_run(res, out, command=["bhq", *argv], plot=plot, worker=worker)
    if cfg.animate and _past_deadline():
        print(_LATE.format(what="no animation was made", limit=cfg.time_limit), file=sys.stderr)
    elif cfg.animate:
        from bhq.engine.figures.animation import animate_run

        info = animate_run(out)  # stops at the run's deadline, with a note
        files += info["files"]
        if info.get("note"):
            print(f"bhq sim: animation: {info['note']}", file=sys.stderr)
    mt = res.metrics
    typer.echo(
        f"{mt['path']} / {mt['controller']} / {mt['model']}: status {res.status}; "
        f"|e_p| {abs(mt['e_p0']):.3g} -> {mt['final_abs_e_p']:.3g}; "
        f"integration {mt['wall_time_integration']:.3f} s ({mt.get('backend', 'numpy')}), "
        f"{mt['rhs_evaluations']} RHS evaluations; "
        f"wrote {len(files)} files to {out}"
    )
    if res.status != "ok":
        print(f"bhq sim: {res.message}", file=sys.stderr)
        raise typer.Exit(1)
