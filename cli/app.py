"""The ``bhq`` command.

Commands are thin: they parse options (those of ``sim``, ``sweep`` and ``paper`` come
from the one settings table, :mod:`bhq.engine.config`) and call library code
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

    return wall_clock_limit(time_limit, _too_slow(time_limit, what))


def _too_slow(time_limit: float, what: str) -> str:
    return (
        f"{what} took longer than --time-limit {time_limit:g} s and was abandoned (nothing "
        "was written); raise it with --time-limit SECONDS, or simplify the model"
    )


def _model_file(model: str | None) -> Path | None:
    """The user's model file ``model`` names (derived in a child process), or ``None`` for
    every built-in (by name, or by its own source file: our code, derived in process)."""
    from bhq.codegen.models import builtin_of, model_source

    if model is None or builtin_of(model) is not None:
        return None
    return model_source(model)  # an unknown name (not a .py, not a file) is refused here


def _builtin(model: str | None) -> str | None:
    from bhq.codegen.models import builtin_of

    return None if model is None else builtin_of(model)


@app.command(short_help="Derive the equations and write the generated modules.")
def generate(
    model: ModelOpt = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Output directory. Default: the package's generated/ for the built-in "
            "models, the model cache for a model file.",
        ),
    ] = None,
    time_limit: TimeLimitOpt = _DERIVE_LIMIT,
) -> None:
    """Derive the equations with SymPy and write the generated modules; print which files changed.

    A model file is imported and derived in a child process; without ``--out`` its module
    goes into the model cache (where ``bhq sim --model FILE`` finds it), never into the
    package."""
    from bhq.errors import BhqError

    if out is not None and out.exists() and not out.is_dir():
        raise BhqError(f"--out {out} exists and is not a directory")
    path = _model_file(model)
    if path is None:
        from bhq.codegen.generate import GENERATED_DIR
        from bhq.codegen.generate import generate as run

        outdir = out or GENERATED_DIR
        with _bounded(time_limit, f"deriving {model or 'the built-in models'}"):
            changed = run(_builtin(model), outdir)
        if changed:
            for p in changed:
                typer.echo(f"wrote {p}")
        else:
            typer.echo(f"{outdir}: up to date, nothing changed")
        return
    _generate_file(path, out, time_limit)


def _generate_file(path: Path, out: Path | None, time_limit: float) -> None:
    """``bhq generate --model FILE``: derived in a child; written into ``out`` or the cache."""
    from bhq.codegen.models import generated_dir, refuse_reserved_name
    from bhq.engine.model.load import cache_entry, derive_source, entry_text, write_entry
    from bhq.errors import BhqError

    if not path.is_file():
        raise BhqError(f"model file {str(path)!r} does not exist")
    package = generated_dir()
    if out is not None and package is not None and _same_dir(out, package):
        raise BhqError(
            f"--out {out} is bhq's own generated package: a model file's module is written "
            "into the model cache (no --out) or into a folder of yours"
        )
    # A name of the generated package is refused before anything is written; without --out
    # already before the (slow) derivation.  (With --out the derivation's own bound comes
    # first: a slow model's limit is reported as such, tests/test_robustness.py.)
    _, body = derive_source(
        path,
        time_limit,
        _too_slow(time_limit, f"deriving {path}"),
        on_loaded=(lambda name: refuse_reserved_name(name, path)) if out is None else None,
        # the cache entry a run would write, byte for byte
        command=None if out is not None else f"bhq generate --model {path}",
    )
    name = _body_name(body)
    refuse_reserved_name(name, path)
    if out is not None:
        from bhq.codegen.generate import write_modules  # SymPy: only after the child is done

        target = out / f"{name}.py"
        changed = write_modules({target: body})
        typer.echo(f"wrote {target}" if changed else f"{out}: up to date, nothing changed")
        return
    target, key = cache_entry(path)
    if target.is_file() and target.read_bytes() == entry_text(key, body).encode("utf-8"):
        typer.echo(f"{target}: up to date, nothing changed (the model cache)")
        return
    write_entry(target, key, body)
    typer.echo(
        f"wrote {target} (the model cache, where bhq sim --model {path} finds it; "
        "--out DIR writes a module of your own)"
    )


def _same_dir(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return False


def _body_name(body: str) -> str:
    """The ``NAME`` a generated module's text declares (its file name)."""
    import re

    found = re.search(r"^NAME = '([A-Za-z_][A-Za-z0-9_]*)'$", body, re.MULTILINE)
    if not found:  # pragma: no cover (module_text always writes it)
        from bhq.errors import BhqError

        raise BhqError("the generated module declares no NAME")
    return found.group(1)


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
    from bhq.errors import BhqError

    path = _model_file(model)
    if path is None:
        from bhq.codegen.generate import GENERATED_DIR
        from bhq.codegen.generate import check as run

        where = out or GENERATED_DIR
        with _bounded(time_limit, f"checking {model or 'the built-in models'}"):
            rep = run(where, _builtin(model), n_states=states)
    else:
        if out is None:
            raise BhqError(
                f"bhq check --model {path} needs --out DIR, the folder `bhq generate --model "
                f"{path} --out DIR` wrote (a model file's cache entry is checked on every load)"
            )
        where = out
        rep = _check_file(path, where, states, time_limit)
    for name, pr in rep.proofs:
        mark = "ok  " if pr.passed else "FAIL"
        detail = f"  [{pr.detail}]" if pr.detail else ""
        typer.echo(f"{mark} {name}: {pr.name}{detail}")
    for path_, diff in rep.stale.items():
        typer.echo(diff, nl=False)
        typer.echo(
            f"STALE {path_}: differs from a fresh derivation (stale or hand-edited)", err=True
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


def _check_file(path: Path, where: Path, states: int, time_limit: float):
    """``bhq check --model FILE``: the derivation, the comparison and the proofs in a child
    process (the file is user code); the report comes back through a pipe."""
    from bhq.engine.model.load import run_model_file

    def work(emit):  # runs in the child
        from bhq.codegen.models import load_model as load_source
        from bhq.codegen.models import refuse_reserved_name

        spec = load_source(str(path))
        emit(("loaded", spec.name))
        refuse_reserved_name(spec.name, path)
        from bhq.codegen.generate import check as run

        return run(where, str(path), n_states=states)

    slow = _too_slow(time_limit, f"checking {path}")
    return run_model_file(path, work, time_limit, slow, task=("check", "checked"))


@app.command(short_help="Print A, S, M̄, V̄, Ḡ, B̄, φ and P of a model.")
def show(
    model: Annotated[str, typer.Option("--model", help="Model name or source file.")] = "ball",
    latex: Annotated[bool, typer.Option("--latex", help="Print LaTeX instead of Unicode.")] = False,
    time_limit: TimeLimitOpt = _DERIVE_LIMIT,
) -> None:
    """Print A, S, M̄, V̄, Ḡ, B̄, φ and P of a model, readably (Unicode) or as LaTeX."""
    from bhq.cli.show import show_model

    typer.echo(show_model(model, latex=latex, time_limit=time_limit))


@app.command(short_help="List the built-in reference paths (Eq. 36).")
def paths() -> None:
    """List the built-in reference paths f(x, y) = 0 (Eq. 36) with their formulas."""
    from bhq.engine.tasks.paths import format_paths_table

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
    from bhq.engine.figures.animation import animate_run

    info = animate_run(run_dir, out, frames=frames, fps=fps, mp4=mp4)
    w, h = info["size"]
    extra = "" if info["mp4"] or not mp4 else " (no MP4: ffmpeg not found)"
    typer.echo(
        f"wrote {', '.join(str(f) for f in info['files'])}: {info['frames']} frames, {w}x{h} px, "
        f"{info['fps']:g} fps, rendered in {info['seconds']:.2f} s{extra}"
    )


def _register() -> None:
    from bhq.cli.options import command_class, options_command
    from bhq.cli.paper import PAPER_DOC, paper_body
    from bhq.cli.sim import SIM_DOC, sim_body
    from bhq.cli.sweep import SWEEP_DOC, sweep_body

    for name, body, doc, short in (
        ("sim", sim_body, SIM_DOC, "Simulate one run; write its data and figures."),
        ("sweep", sweep_body, SWEEP_DOC, "Monte-Carlo robustness sweep over many robots."),
        ("paper", paper_body, PAPER_DOC, "Regenerate the paper's Figs. 5-10 and REPORT.md."),
    ):
        app.command(name, cls=command_class(name), short_help=short, context_settings=_EXTRA)(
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

#: Exit code of an error that is bhq's own fault (BSD's EX_SOFTWARE), not the input's.
EXIT_INTERNAL = 70


def _oserror_line(exc: OSError) -> str:
    """An operating-system failure the command did not foresee (a full disk, a read-only or
    vanished folder) in one line: what failed and where, never a traceback."""
    import errno

    where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
    if exc.errno == errno.ENOSPC:
        return f"no space left on the device{where}; free some space and run again"
    return f"{exc.strerror or type(exc).__name__}{where}"


def _failure_line(exc: BaseException) -> tuple[str, int]:
    """The one line and exit code of an exception no command turned into a BhqError.

    Resource failures (the disk, memory, an input nested beyond Python's recursion limit)
    are the environment's or the input's: exit 2.  Anything else is a bug in bhq: exit 70,
    and ``BHQ_TRACEBACK=1`` shows its traceback for a report.
    """
    if isinstance(exc, OSError):
        return _oserror_line(exc), 2
    if isinstance(exc, RecursionError):
        return "the input is nested too deeply to be read (Python's recursion limit)", 2
    if isinstance(exc, MemoryError):
        return "out of memory; make the run smaller (fewer samples, robots or frames)", 2
    if isinstance(exc, EOFError):
        return f"a file ended before its end (truncated or empty): {exc or 'EOFError'}", 2
    text = " ".join(str(exc).split())[:300]
    return (
        f"internal error: {type(exc).__name__}: {text} (a bug in bhq; run again with "
        "BHQ_TRACEBACK=1 for the traceback and report it)",
        EXIT_INTERNAL,
    )


def _report_failure(exc: BaseException) -> int:
    import os

    if os.environ.get("BHQ_TRACEBACK"):
        import traceback

        traceback.print_exception(exc)
    line, code = _failure_line(exc)
    typer.echo(f"bhq: error: {line}", err=True)
    return code


def main(argv: list[str] | None = None) -> int:
    """Console entry point: run the app, turning every failure into one line.

    A :class:`BhqError` or a usage error exits 2; SIGINT/SIGTERM exit 130/143 with what was
    kept; any other exception is one line too (:func:`_failure_line`), never a traceback.
    Click turns an ``EOFError`` into an abort, as if Ctrl-D had been typed: bhq reads no
    terminal, so such an abort without a signal is a file that ended early, not an
    interrupt.
    """
    from bhq.cli.signals import interruptible
    from bhq.engine.run.progress import reporting
    from bhq.errors import BhqError

    try:  # typer ≥ 0.2x vendors click; older releases use click itself
        from typer.exceptions import TyperException as UsageBase
    except ImportError:  # pragma: no cover
        from click.exceptions import ClickException as UsageBase

    # The progress of long work (a derivation, frames, a start-up) on stderr: the engine's
    # library calls report it only inside this block.
    with interruptible() as stop, reporting():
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
        except (typer.Abort, KeyboardInterrupt) as exc:
            cause = exc.__cause__ or exc.__context__
            if not stop.code and isinstance(cause, EOFError):
                return _report_failure(cause)
        except Exception as exc:
            if not stop.code:
                return _report_failure(exc)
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
