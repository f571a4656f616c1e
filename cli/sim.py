"""``bhq sim``: one run, its data, figures and record (a thin layer over :mod:`bhq.engine`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from bhq.errors import BhqError

if TYPE_CHECKING:  # the engine is imported when a command runs
    from bhq.engine.config import SimConfig

__all__ = ["sim_body", "check_shorthands", "next_hint", "SIM_DOC"]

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


def next_hint(view: list[Path], commands: list[list[str]] = ()) -> str:  # type: ignore[assignment]
    """The one line a command ends with: what to open next (``next: open FILE; bhq ...``).

    ``open`` on macOS, ``xdg-open`` elsewhere; every path shell-quoted, so the line pastes.
    """
    import shlex

    viewer = "open" if sys.platform == "darwin" else "xdg-open"
    parts = [shlex.join([viewer, str(p)]) for p in view]
    parts += [shlex.join(c) for c in commands]
    return "next: " + "; ".join(parts)


def _run_hint(out: Path, files: list[Path]) -> str:
    """The main figure (the path, else the error) and the animation, or how to make it."""
    names = {Path(f).name: Path(f) for f in files}
    view = [names[n] for n in ("path.png", "error.png") if n in names][:1]
    gif = [p for n, p in names.items() if n.endswith(".gif")]
    return next_hint(view + gif[:1], [] if gif else [["bhq", "animate", str(out)]])


def _error_text(mt: dict[str, Any]) -> str:
    """|e_p| from start to end; for a goal, the position error (m) and the final attitude
    error (deg), from the metrics."""
    from bhq.engine.model.loop import OPEN_LOOP

    if mt["controller"] == OPEN_LOOP:  # no path is followed: where the robot went
        return f"travelled {mt['distance_travelled']:.3g} m"
    e0, e1 = abs(mt["e_p0"]), mt["final_abs_e_p"]
    if mt.get("task") != "goal" or mt.get("final_position_error") is None:
        return f"|e_p| {e0:.3g} -> {e1:.3g}"
    text = f"position error {e0:.3g} -> {mt['final_position_error']:.3g} m"
    if mt.get("final_attitude_error_deg") is not None:
        text += f", attitude error {mt['final_attitude_error_deg']:.3g} deg"
    return text


def _summary_line(mt: dict[str, Any], status: str, n_files: int, out: Path) -> str:
    """The run's line on stdout: status, the error from start to end, the integration, the
    files."""
    from bhq.engine.model.loop import OPEN_LOOP

    head = f"{mt['controller']} / {mt['model']}"  # an open loop follows no path
    if mt["controller"] != OPEN_LOOP:
        head = f"{mt['path']} / {head}"
    return (
        f"{head}: status {status}; "
        f"{_error_text(mt)}; "
        f"integration {mt['wall_time_integration']:.3f} s ({mt.get('backend', 'numpy')}), "
        f"{mt['rhs_evaluations']} RHS evaluations; "
        f"wrote {n_files} files to {out}"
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
    from bhq.engine.config import to_toml, with_model_defaults
    from bhq.engine.model.load import load_model
    from bhq.engine.run.folders import default_run_dir, write_run
    from bhq.engine.run.simulate import run_sim

    model = load_model(cfg.model, time_limit=cfg.derive_time_limit)
    check_shorthands(shorthands, model)
    cfg = with_model_defaults(cfg, model)  # the settings the run uses: printed, recorded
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
    typer.echo(_summary_line(res.metrics, res.status, len(files), out))
    typer.echo(_run_hint(out, files))
    if res.status != "ok":
        print(f"bhq sim: {res.message}", file=sys.stderr)
        raise typer.Exit(1)
