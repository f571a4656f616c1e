"""The ``bhq`` command.

Commands are thin: they parse options (those of ``sim``, ``sweep`` and ``paper`` come
from the one settings table, :mod:`bhq.engine.settings`) and call library code
(:mod:`bhq.codegen.generate`, :mod:`bhq.engine`), imported inside the function so that
``bhq --help`` stays fast.  Every user-facing error is a :class:`bhq.errors.BhqError` (or a
usage error), printed as one line on stderr with exit code 2, never a traceback; SIGINT
and SIGTERM end a command with one line and exit 130 / 143.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from bhq import __version__

__all__ = ["app", "main"]

app = typer.Typer(
    name="bhq",
    help=(
        "Symbolic-to-numeric model generator and simulator for spherical rolling robots: "
        "BHQ-1 of Zheng et al., Chinese Journal of Aeronautics 24 (2011) 337-345."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"bhq {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """Symbolic-to-numeric model generator and simulator for spherical rolling robots."""


ModelOpt = Annotated[
    str | None,
    typer.Option(
        "--model",
        help="Model: a built-in name (ball, paper, bhq1) or the path of a model source file. "
        "Default: every built-in model.",
    ),
]
_EXTRA = {"allow_extra_args": True, "ignore_unknown_options": True}
#: The wall-clock bound on a derivation (s): the ``derive_time_limit`` setting's default.
_DERIVE_LIMIT = 600.0
TimeLimitOpt = Annotated[
    float,
    typer.Option(
        "--time-limit",
        help="Wall-clock limit of the derivation (s); beyond it nothing is written.",
        min=0.001,
    ),
]


def _bounded(time_limit: float, what: str):
    """The derivation of ``what`` under a wall-clock bound (one line beyond it)."""
    from bhq.engine.limits import wall_clock_limit

    return wall_clock_limit(
        time_limit,
        f"{what} took longer than --time-limit {time_limit:g} s and was abandoned (nothing "
        "was written); raise it with --time-limit SECONDS, or simplify the model",
    )


@app.command(short_help="Derive the equations and write the generated modules.")
def generate(
    model: ModelOpt = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Output directory. Default: the package's generated/."),
    ] = None,
    time_limit: TimeLimitOpt = _DERIVE_LIMIT,
) -> None:
    """Derive the equations with SymPy and write the generated modules; print which files changed."""
    from bhq.codegen.generate import GENERATED_DIR
    from bhq.codegen.generate import generate as run

    from bhq.errors import BhqError

    outdir = out or GENERATED_DIR
    if outdir.exists() and not outdir.is_dir():
        raise BhqError(f"--out {outdir} exists and is not a directory")
    with _bounded(time_limit, f"deriving {model or 'the built-in models'}"):
        changed = run(model, outdir)
    if changed:
        for p in changed:
            typer.echo(f"wrote {p}")
    else:
        typer.echo(f"{outdir}: up to date, nothing changed")


@app.command(short_help="Re-derive, compare with generated/ and run the proofs.")
def check(
    model: ModelOpt = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Directory to check. Default: generated/.")
    ] = None,
    states: Annotated[
        int, typer.Option("--states", help="Random states for the numeric proofs.", min=1)
    ] = 300,
    time_limit: TimeLimitOpt = _DERIVE_LIMIT,
) -> None:
    """Re-derive in memory, compare byte for byte with the generated files, and run the proofs."""
    from bhq.codegen.generate import GENERATED_DIR
    from bhq.codegen.generate import check as run

    where = out or GENERATED_DIR
    with _bounded(time_limit, f"checking {model or 'the built-in models'}"):
        rep = run(where, model, n_states=states)
    for name, pr in rep.proofs:
        mark = "ok  " if pr.passed else "FAIL"
        detail = f"  [{pr.detail}]" if pr.detail else ""
        typer.echo(f"{mark} {name}: {pr.name}{detail}")
    for path, diff in rep.stale.items():
        typer.echo(diff, nl=False)
        typer.echo(
            f"STALE {path}: differs from a fresh derivation (stale or hand-edited)", err=True
        )
    if rep.stale:
        cmd = (
            "bhq generate"
            + (f" --model {model}" if model else "")
            + (f" --out {out}" if out else "")
        )
        typer.echo(f"generated code is out of date; fix with: {cmd}", err=True)
    if not rep.ok:
        raise typer.Exit(1)
    typer.echo(f"{where}: up to date and every proof passes")


@app.command(short_help="Print A, S, M̄, V̄, Ḡ, B̄, φ and P of a model.")
def show(
    model: Annotated[str, typer.Option("--model", help="Model name or source file.")] = "ball",
    latex: Annotated[bool, typer.Option("--latex", help="Print LaTeX instead of Unicode.")] = False,
    time_limit: TimeLimitOpt = _DERIVE_LIMIT,
) -> None:
    """Print A, S, M̄, V̄, Ḡ, B̄, φ and P of a model, readably (Unicode) or as LaTeX."""
    from bhq.cli.show import show_model

    with _bounded(time_limit, f"deriving {model}"):
        text = show_model(model, latex=latex)
    typer.echo(text)


@app.command(short_help="List the built-in reference paths (Eq. 36).")
def paths() -> None:
    """List the built-in reference paths f(x, y) = 0 (Eq. 36) with their formulas."""
    from bhq.engine.paths import format_paths_table

    typer.echo(format_paths_table())


@app.command(short_help="Animate a run folder: GIF (and MP4 where ffmpeg exists).")
def animate(
    run_dir: Annotated[Path, typer.Argument(help="A run folder written by bhq sim.")],
    out: Annotated[
        Path | None,
        typer.Option("--out", help="The GIF to write. Default: RUN_DIR/animation.gif."),
    ] = None,
    frames: Annotated[
        int, typer.Option("--frames", help="Frames, evenly spaced in time over the run.", min=1)
    ] = 200,
    fps: Annotated[float, typer.Option("--fps", help="Frames per second.", min=0.1)] = 12.0,
    mp4: Annotated[
        bool, typer.Option("--mp4/--no-mp4", help="Also write an MP4 where ffmpeg exists.")
    ] = True,
) -> None:
    """Animate a run: the plane with the path and the trace, and the robot (shell, meridian,
    shaft and pendulum) seen from above, from the side and from behind, with the time."""
    from bhq.engine.animate import animate_run

    info = animate_run(run_dir, out, frames=frames, fps=fps, mp4=mp4)
    w, h = info["size"]
    extra = "" if info["mp4"] or not mp4 else " (no MP4: ffmpeg not found)"
    typer.echo(
        f"wrote {', '.join(str(f) for f in info['files'])}: {info['frames']} frames, {w}x{h} px, "
        f"{info['fps']:g} fps, rendered in {info['seconds']:.2f} s{extra}"
    )


def _register() -> None:
    from bhq.cli.options import options_command
    from bhq.cli.paper import PAPER_DOC, paper_body
    from bhq.cli.sim import SIM_DOC, sim_body
    from bhq.cli.sweep import SWEEP_DOC, sweep_body

    for name, body, doc, short in (
        ("sim", sim_body, SIM_DOC, "Simulate one run; write its data and figures."),
        ("sweep", sweep_body, SWEEP_DOC, "Monte-Carlo robustness sweep over many robots."),
        ("paper", paper_body, PAPER_DOC, "Regenerate the paper's Figs. 5-10 and REPORT.md."),
    ):
        app.command(name, short_help=short, context_settings=_EXTRA)(
            options_command(name, body, doc)
        )


_register()


def _exit_soon(code: int, delay: float = 0.25) -> None:
    """After an interrupt, end the process within ``delay`` s even if a library's exit hooks
    hang (Dask's cluster shutdown can wait for seconds): everything of the command has been
    cleaned up or kept by then, and the line has been printed."""
    import os
    import threading

    def end() -> None:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)

    t = threading.Timer(delay, end)
    t.daemon = True
    t.start()


_NOTHING_KEPT = "no partial output was written (earlier outputs are intact)"


def main(argv: list[str] | None = None) -> int:
    """Console entry point: run the app, turning user errors into one line and exit 2."""
    from bhq.cli.signals import interruptible

    from bhq.errors import BhqError

    try:  # typer ≥ 0.2x vendors click; older releases use click itself
        from typer.exceptions import TyperException as UsageBase
    except ImportError:  # pragma: no cover
        from click.exceptions import ClickException as UsageBase

    with interruptible() as stop:
        try:
            args = list(sys.argv[1:] if argv is None else argv)
            # ctx.obj["argv"]: the exact command, recorded in a run's command.txt
            rv = app(args=args, standalone_mode=False, prog_name="bhq", obj={"argv": args})
        except BhqError as exc:
            typer.echo(f"bhq: error: {exc}", err=True)
            return 2
        except UsageBase as exc:
            msg = " ".join(exc.format_message().split())
            ctx = getattr(getattr(exc, "ctx", None), "command_path", None) or "bhq"
            typer.echo(f"bhq: error: {msg} (see '{ctx} --help')", err=True)
            return 2
        except typer.Exit as exc:
            if not stop.code:
                return exc.exit_code
        except (typer.Abort, KeyboardInterrupt):
            pass
        else:
            if not stop.code:  # Typer returns 130 for an interrupt: the handler's record says
                return rv if isinstance(rv, int) else 0
        # A command may say what it kept (a sweep: its chunks on disk, for --resume).
        typer.echo(
            f"bhq: {stop.reason or 'interrupted'}; {stop.kept or _NOTHING_KEPT}",
            err=True,
        )
        if stop.code:  # a signal asked the process to end: it does, promptly
            # An object the signal cut in two (a chunk's ZipFile being opened) may complain
            # from its destructor at exit: noise after the one line that says what happened.
            sys.unraisablehook = lambda _unraisable: None
            _exit_soon(stop.code)
        return stop.code or 130


if __name__ == "__main__":
    sys.exit(main())
