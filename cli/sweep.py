"""``bhq sweep``: a Monte-Carlo robustness sweep (a thin layer over :mod:`bhq.engine.sweep`)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import typer

from bhq.errors import BhqError

__all__ = ["sweep_body", "SWEEP_DOC"]

SWEEP_DOC = (
    "Monte-Carlo robustness sweep: N robots per controller integrated as one batch (RK4 for "
    "the smooth loops, an implicit Euler scheme for smc; steps chosen by step doubling); "
    "writes runs.csv, summary.json and figures into one folder."
)


def sweep_body(ctx: typer.Context, values: dict, config: Path | None, print_config: bool) -> None:
    from bhq.engine.progress import Counter
    from bhq.engine.rundir import check_writable, write_folder
    from bhq.engine.settings import to_toml, validate
    from bhq.engine.sweep import (
        build_specs,
        default_sweep_dir,
        estimate,
        plan,
        render_sweep,
        run_sweep,
    )

    from .options import config_from_options
    from .sim import check_shorthands

    cfg, shorthands = config_from_options(ctx, values, config, "sweep")
    validate(cfg, "sweep")
    controllers = tuple(c.strip() for c in (cfg.controller or "").split(",") if c.strip())
    specs = build_specs(cfg, controllers)
    from bhq.engine.sweep import _loop

    check_shorthands(shorthands, _loop(specs[0]).model)
    if print_config:
        typer.echo(to_toml(cfg, "sweep"), nl=False)
        return
    estimate(specs, cfg.budget)
    out = Path(cfg.out) if cfg.out else default_sweep_dir(cfg, specs)
    check_writable(out)
    t0 = time.perf_counter()
    specs = [plan(s) for s in specs]
    for s in specs:
        if not s.dt_info.get("converged", True):
            print(
                f"bhq sweep: warning: {s.controller}: the step check did not settle down to "
                f"dt = {s.dt:g} s; results may be step-dependent",
                file=sys.stderr,
            )
    t1 = time.perf_counter()
    bar = Counter(sum(s.n for s in specs), "robots")
    try:
        records = run_sweep(specs, workers=cfg.workers or None, progress=bar.add)
    finally:
        bar.close()
    t2 = time.perf_counter()
    files = render_sweep(records, specs, plot=cfg.plot)
    files["config.toml"] = to_toml(cfg, "sweep").encode()
    files["command.txt"] = (" ".join(["bhq", *sys.argv[1:]]) + "\n").encode()
    written = write_folder(out, files)
    import json

    summ = json.loads(files["summary.json"])
    for c, d in summ["controllers"].items():
        lo, hi = d["success_rate_ci95"]
        reach = f", reaching substep {d['dt_reach']:.3g} s" if d.get("dt_reach") else ""
        typer.echo(
            f"{c}: success {d['success']}/{d['n']} = {d['success_rate']:.3f} "
            f"(95 % CI {lo:.3f}-{hi:.3f}), dt = {d['dt']:.3g} s{reach}; backend {d['backend']}"
        )
    typer.echo(
        f"step check {t1 - t0:.2f} s, integration {t2 - t1:.2f} s; wrote {len(written)} files to {out}"
    )
    if not records:
        raise BhqError("no robot was run")
