"""``bhq sweep``: a Monte-Carlo robustness sweep (a thin layer over :mod:`bhq.engine.sweep`)."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Any

import typer

__all__ = ["sweep_body", "SWEEP_DOC"]

SWEEP_DOC = (
    "Monte-Carlo robustness sweep: N robots per controller integrated as one batch (RK4 for "
    "the smooth loops, an implicit Euler scheme for smc; steps chosen by step doubling); "
    "writes runs.csv, summary.json and figures into one folder."
)


class _Terminal:
    """The phase, the progress bar and one-line notes on stderr (phase and bar on a terminal
    only, from the first second: the step check's phase, then the bar redrawn every 0.25 s)."""

    def __init__(self) -> None:
        try:
            self.tty = sys.stderr.isatty()
        except (AttributeError, ValueError):
            self.tty = False
        self.bar = None

    def phase(self, msg: str) -> None:
        if self.bar is not None:  # the bar's line is finished, the phase goes below it
            self.bar.close()
            self.bar = None
        if self.tty:
            sys.stderr.write(f"\r\033[K{msg} ..." if msg else "\r\033[K")
            sys.stderr.flush()

    def note(self, msg: str) -> None:
        if self.tty:
            sys.stderr.write("\r\033[K")
        print(f"bhq sweep: {msg}", file=sys.stderr, flush=True)

    def progress(self, total: int, done: int):
        from bhq.engine.run.progress import Counter

        self.phase("")
        self.bar = Counter(total, "robots")
        self.bar.add(done)
        return self.bar.add

    def close(self) -> None:
        self.phase("")


def _specs(ctx: typer.Context, values: dict, config: Path | None) -> tuple[Any, list]:
    """The configuration and the sweep's specs, every setting checked against the model."""
    from bhq.engine.config import validate
    from bhq.engine.model.load import load_model
    from bhq.engine.sweep.specs import build_specs, loop_of

    from .options import config_from_options
    from .sim import check_shorthands

    cfg, shorthands = config_from_options(ctx, values, config, "sweep")
    validate(cfg, "sweep")
    controllers = tuple(c.strip() for c in (cfg.controller or "").split(",") if c.strip())
    load_model(cfg.model, time_limit=cfg.derive_time_limit)  # a source file: derived (bounded) now
    specs = build_specs(cfg, controllers)
    check_shorthands(shorthands, loop_of(specs[0]).model)
    return specs[0].cfg, specs  # the settings the runs use (the model's run defaults in)


def _output(cfg: Any, specs: list) -> Path:
    """The output folder, after every check that needs no work (scheduler, budget, folder)."""
    from bhq.engine.run.folders import check_writable
    from bhq.engine.sweep.identity import default_sweep_dir
    from bhq.engine.sweep.specs import estimate

    if cfg.scheduler:
        from bhq.engine.sweep.executors import parse_scheduler

        parse_scheduler(cfg.scheduler)
    estimate(specs, cfg.budget)
    out = Path(cfg.out) if cfg.out else default_sweep_dir(cfg, specs)
    check_writable(out, kind="sweep")  # before any work: its folder is bhq's, or untouched
    return out


def _extra_files(ctx: typer.Context, cfg: Any) -> dict[str, bytes]:
    from dataclasses import replace

    from bhq.engine.config import to_toml

    return {
        # The sweep's configuration; --resume is how it was started, not what it is.
        "config.toml": to_toml(replace(cfg, resume=False), "sweep").encode(),
        # The exact command, as bhq sim records it (sys.argv is not it when main(argv) runs).
        "command.txt": (
            shlex.join(["bhq", *(ctx.obj or {}).get("argv", sys.argv[1:])]) + "\n"
        ).encode(),
    }


def _report(res: Any, out: Path, term: _Terminal) -> None:
    """The sweep's lines on stdout: per controller its success rate and step."""
    for s in res.summary.get("controllers", {}).values():
        check = s.get("dt_check") or {}
        if not check.get("converged", True):
            term.note(
                "warning: the step check did not settle down to "
                f"dt = {s['dt']:g} s; results may be step-dependent"
            )
    from bhq.engine.sweep.summary import causes_text

    for c, d in res.summary.get("controllers", {}).items():
        lo, hi = d["success_rate_ci95"]
        reach = f", reaching substep {d['dt_reach']:.3g} s" if d.get("dt_reach") else ""
        why = causes_text(d.get("failure_causes") or {})
        step = f"dt = {d['dt']:.3g} s{reach}"
        if (d.get("dt_check") or {}).get("friction"):  # robots one by one, as bhq sim runs them
            step = f"one robot at a time on a slipping floor (sliding step {d['dt']:.3g} s)"
        typer.echo(
            f"{c}: success {d['success']}/{d['n']} = {d['success_rate']:.3f} "
            f"(95 % CI {lo:.3f}-{hi:.3f}{'; failed: ' + why if why else ''}), "
            f"{step}; backend {d['backend']}"
        )
    if res.errors:
        typer.echo(f"{len(res.errors)} chunk(s) failed; their robots have status error in runs.csv")
    if res.written:
        start = "steps from the work folder" if res.steps_from_disk else "step check"
        typer.echo(
            f"start-up and {start} {res.seconds_plan:.2f} s, integration {res.seconds_run:.2f} s "
            f"({res.computed} robots run, {res.reused} resumed from disk); "
            f"wrote {len(res.written)} files to {out}"
        )
        typer.echo(_hint(res, out))


#: The sweep's main figure, in order of preference: success against the varied quantities,
#: against the disturbance amplitude (more than one level), the final errors.
_MAIN = ("success_vs_parameters.png", "success_vs_amplitude.png", "final_error_hist.png")


def _hint(res: Any, out: Path) -> str:
    """What to open next: the main figure (:data:`_MAIN`) if drawn, else summary.json."""
    from .sim import next_hint

    names = {Path(p).name for p in res.written}
    levels = len(res.summary.get("amplitudes") or ())
    main = [n for n in _MAIN if n in names and (n != _MAIN[1] or levels > 1)]
    return next_hint([out / (main[0] if main else "summary.json")])


def sweep_body(ctx: typer.Context, values: dict, config: Path | None, print_config: bool) -> None:
    from bhq.engine.config import to_toml
    from bhq.engine.sweep.store import StreamSettings, sweep_to_folder

    cfg, specs = _specs(ctx, values, config)
    if print_config:
        typer.echo(to_toml(cfg, "sweep"), nl=False)
        return
    out = _output(cfg, specs)
    term = _Terminal()
    settings = StreamSettings.of(cfg, extra_files=_extra_files(ctx, cfg),
                                 progress=term.progress, note=term.note, phase=term.phase)  # fmt: skip
    try:
        res = sweep_to_folder(specs, out, settings)
    except KeyboardInterrupt as exc:
        if exc.args:
            from .signals import keep

            keep(str(exc.args[0]))
        raise
    finally:
        term.close()
    _report(res, out, term)
