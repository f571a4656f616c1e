"""Run folders: one folder holds exactly one run, replaced as a whole or not at all.

Every file of a run (data, figures, ``config.toml`` with the effective configuration and
``command.txt`` with the exact command) is written into a sibling temporary folder
``.<name>.tmp-…``; only when all are complete is it swapped in: under an exclusive lock
on the parent folder (so runs into the same folder at once take turns), the old folder
is renamed aside, the new one renamed into place and the old one removed.  A run that
fails or is interrupted leaves the previous folder as it was and no temporary folder.

Default folder names (:func:`default_run_dir`) cannot collide: ``out/<path>-<controller>``
for the defaults (``bhq sim --path parabola`` → ``out/parabola-pd``), and a short hash
of every setting that differs from its default (and of a formula's exact text) appended
otherwise.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import re
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from bhq.errors import BhqError

from .outputs import check_writable, render_outputs

__all__ = [
    "default_run_dir",
    "path_slug",
    "write_run",
    "write_folder",
    "check_writable",
    "RECORD_FILES",
]

#: Files every run folder has besides its data and figures.
RECORD_FILES = ("config.toml", "command.txt")


def path_slug(name: str) -> str:
    """A file-name-safe slug of a path name or formula (``x**2/25 - 1`` → ``x2-25-1``)."""
    slug = re.sub(r"[^A-Za-z0-9.]+", "-", name).strip("-.").lower()
    slug = re.sub(r"-{2,}", "-", slug)[:40].strip("-.")
    return slug or "path"


def _non_defaults(cfg: Any) -> dict[str, Any]:
    from .settings import SETTINGS, SimConfig

    base = SimConfig()
    skip = {"path", "controller", "out", "plot", "model"}
    return {
        s.name: getattr(cfg, s.name)
        for s in SETTINGS
        if s.name not in skip and getattr(cfg, s.name) != getattr(base, s.name)
    }


def default_run_dir(cfg: Any, model: Any, root: str | Path = "out") -> Path:
    """``<root>/<path>-<controller>[-<model>][-<hash>]`` (see the module docstring)."""
    from .paths import builtin_names

    controller = cfg.controller or model.default_controller
    parts = [path_slug(cfg.path), controller]
    if cfg.model != "ball":
        parts.append(path_slug(model.name))
    extra = _non_defaults(cfg)
    formula = cfg.path.strip().lower().replace("_", "-") not in builtin_names()
    if extra or formula or cfg.model not in ("ball", model.name):
        key = repr(sorted(extra.items())) + "|" + cfg.path + "|" + cfg.model
        parts.append(hashlib.sha256(key.encode()).hexdigest()[:8])
    return Path(root) / "-".join(parts)


@contextlib.contextmanager
def _locked(directory: Path) -> Iterator[None]:
    """An exclusive lock on a folder (flock on its descriptor: no lock file is left)."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_folder(out: str | Path, files: Mapping[str, bytes]) -> list[Path]:
    """Replace the folder ``out`` by one holding exactly ``files`` (name → bytes), atomically.

    Raises
    ------
    BhqError
        The folder cannot be created or written (nothing changes then).
    """
    out = Path(out)
    parent = out.absolute().parent
    tmp: Path | None = None
    old: Path | None = None
    try:
        parent.mkdir(parents=True, exist_ok=True)
        if out.exists() and not out.is_dir():
            raise BhqError(f"output directory {str(out)!r} exists and is not a directory")
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
        os.chmod(tmp, 0o777 & ~_umask())
        for name, data in files.items():
            (tmp / name).write_bytes(data)
        with _locked(parent):
            if out.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=parent))
                os.rmdir(old)
                os.rename(out, old)
            try:
                os.rename(tmp, out)
            except OSError:
                if old is not None:  # put the previous run back before giving up
                    os.rename(old, out)
                    old = None
                raise
            tmp = None
    except OSError as exc:
        raise BhqError(
            f"cannot write to output directory {str(out)!r}: {exc.strerror or exc}"
        ) from None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    return [out / name for name in files]


def write_run(
    res: Any,
    out: str | Path,
    command: list[str] | None = None,
    plot: bool = True,
    figures: Any = None,
) -> list[Path]:
    """Write one run (data, figures, ``config.toml``, ``command.txt``) as its own folder.

    ``figures``: a :mod:`bhq.engine.figproc` worker; the figures are then rendered there
    while the data are rendered here (the same figures either way).
    """
    import shlex

    from .settings import to_toml

    if plot:
        from .plots import render_plots

        if figures is None:
            from .figproc import _Inline

            figures = _Inline()
        figures.submit(render_plots, res)
    files = dict(render_outputs(res))
    if plot:
        files.update(figures.collect()[-1])
    if res.config is not None:
        files["config.toml"] = to_toml(res.config, "sim").encode()
    if command is not None:
        files["command.txt"] = (shlex.join(command) + "\n").encode()
    return write_folder(out, files)
