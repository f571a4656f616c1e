"""``bhq paper``: the paper's simulated Figs. 5-10 and REPORT.md (a thin layer over
:mod:`bhq.engine.paper`)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

__all__ = ["paper_body", "PAPER_DOC"]

PAPER_DOC = "Regenerate the paper's simulated Figs. 5-10 (PNG) and REPORT.md with measured numbers."


def paper_body(ctx: typer.Context, values: dict, config: Path | None, print_config: bool) -> None:
    from bhq.engine.config import to_toml
    from bhq.engine.paper import run_paper

    from .options import config_from_options

    cfg, _ = config_from_options(ctx, values, config, "paper")
    if cfg.out is not None and not cfg.out.strip():
        from bhq.errors import BhqError

        raise BhqError("--out must not be empty (omit it for the default folder)")
    if print_config:
        typer.echo(to_toml(cfg, "paper"), nl=False)
        return
    out = Path(cfg.out or "out/paper")
    run_paper(out, plot=cfg.plot, progress=lambda line: print(line, file=sys.stderr))
    typer.echo(
        f"wrote {out / 'REPORT.md'}" + ("" if not cfg.plot else " and fig5.png ... fig10.png")
    )
    from .sim import next_hint

    typer.echo(next_hint([out / "REPORT.md"]))
