"""Run folders: one folder holds exactly one run, replaced as a whole or not at all.

Every file of a run (data, figures, ``config.toml`` with the effective configuration and
``command.txt`` with the exact command) is written into a sibling temporary folder
``.<name>.tmp-…``; only when all are complete is it swapped in: under an exclusive lock
on the parent folder (so runs into the same folder at once take turns), the old folder
is renamed aside, the new one renamed into place and the old one removed, with SIGINT
and SIGTERM held back meanwhile.  A run that fails or is interrupted leaves the previous
folder as it was and no temporary folder.

Default folder names (:func:`default_run_dir`) cannot collide: ``out/<path>-<controller>``
for the defaults (``bhq sim --path parabola`` → ``out/parabola-pd``; a trajectory or a goal:
``out/trajectory-<name>-<controller>``, ``out/goal-<x-y…>-<controller>-<hash>``), and a short
hash of every setting that differs from its default (and of a formula's exact text)
appended otherwise.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import re
import shutil
import signal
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
    skip = {"path", "controller", "out", "plot", "animate", "model"}
    return {
        s.name: getattr(cfg, s.name)
        for s in SETTINGS
        if s.name not in skip and getattr(cfg, s.name) != getattr(base, s.name)
    }


def default_run_dir(cfg: Any, model: Any, root: str | Path = "out") -> Path:
    """``<root>/<path>-<controller>[-<model>][-<hash>]`` (see the module docstring)."""
    from .paths import builtin_names

    controller = cfg.controller or model.default_controller
    traj, goal = getattr(cfg, "trajectory", None), getattr(cfg, "goal", None)
    if traj is not None:
        from .references import trajectory_names

        what = traj
        parts = ["trajectory-" + path_slug(traj), controller]
        formula = traj.strip().lower().replace("_", "-") not in trajectory_names()
    elif goal is not None:
        what = goal
        parts = ["goal-" + path_slug(goal), controller]
        formula = True  # numbers: the slug alone may collide ("1,1" and "1.1")
    else:
        what = cfg.path
        parts = [path_slug(cfg.path), controller]
        formula = cfg.path.strip().lower().replace("_", "-") not in builtin_names()
    if cfg.model != "ball":
        parts.append(path_slug(model.name))
    extra = _non_defaults(cfg)
    if traj is not None or goal is not None:
        extra.pop("trajectory", None), extra.pop("goal", None)
    if extra or formula or cfg.model not in ("ball", model.name):
        key = repr(sorted(extra.items())) + "|" + what + "|" + cfg.path + "|" + cfg.model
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


@contextlib.contextmanager
def _uninterrupted() -> Iterator[None]:
    """SIGINT and SIGTERM held back meanwhile (delivered afterwards): a swap of run folders
    cut in two would lose the previous run; a clean-up cut short would leave a temporary."""
    sigs = {signal.SIGINT, signal.SIGTERM}
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    except (AttributeError, OSError, ValueError):  # pragma: no cover (no POSIX signals)
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_folder(out: str | Path, files: Mapping[str, Any]) -> list[Path]:
    """Replace the folder ``out`` by one holding exactly ``files`` (name → bytes, or a
    function that writes the file at the path it is given: a file too big to hold in
    memory is streamed), atomically.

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
            if callable(data):
                data(tmp / name)
            else:
                (tmp / name).write_bytes(data)
        with _uninterrupted(), _locked(parent):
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
        with _uninterrupted():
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
    worker: Any = None,
) -> list[Path]:
    """Write one run (data, figures, ``config.toml``, ``command.txt``) as its own folder.

    ``worker``: a :class:`bhq.engine.figworker.FigureWorker` that draws the figures while
    the data files are rendered here (default: drawn here).
    """
    import shlex

    from .settings import to_toml

    data, names = None, []
    if plot:
        from .plots import figure_data, figure_names

        data = figure_data(res)
        names = figure_names(data)
        if worker is not None:  # one job a figure: the two drawers share them
            for n in names:
                worker.submit(n, "run", (data, [n]))
    files = dict(render_outputs(res))
    if plot:
        from .plots import render_run

        if worker is None:
            files.update(render_run(data))
        for n in names if worker is not None else ():
            files.update(worker.result(n))
    if res.config is not None:
        files["config.toml"] = to_toml(res.config, "sim").encode()
    if command is not None:
        files["command.txt"] = (shlex.join(command) + "\n").encode()
    return write_folder(out, files)
