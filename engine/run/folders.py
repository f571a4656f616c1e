"""Output folders: one folder holds exactly one run (or sweep, or paper report), replaced as
a whole or not at all, and only if bhq made it.

Writing
-------
Every file of a run (data, figures, ``config.toml`` with the effective configuration and
``command.txt`` with the exact command) is written into a sibling temporary folder
``.<name>.tmp-…``; only when all are complete is it swapped in: under an exclusive lock
on the parent folder (so runs into the same folder at once take turns), the old folder
is renamed aside, the new one renamed into place and the old one removed, with SIGINT
and SIGTERM held back meanwhile.  A run that fails (a full disk included) or is
interrupted leaves the previous folder as it was and no temporary folder.  Files and
folders are created with the modes the umask gives (0644 and 0755 under umask 022).

Whose folder it is
------------------
Every output folder bhq writes carries a marker, the file ``.bhq-output`` (:data:`MARKER`):
JSON ``{"kind": KIND, "bhq": VERSION}`` with ``KIND`` one of ``run`` (``bhq sim``,
:func:`write_run`), ``sweep`` (``bhq sweep``) and ``paper`` (``bhq paper``); the version is
a record only (a marker of any bhq version counts).  It is written into the temporary
folder with the other files, so a folder swapped in always carries it.  bhq replaces a
folder only if

- it does not exist, or
- it is an empty folder, or
- it carries a marker of the same kind (anything put into such a folder afterwards is
  replaced with it: the folder is bhq's).

Anything else — a folder holding the user's files, a folder of another kind (``bhq sweep
--out`` or ``--resume`` on a ``bhq sim`` run folder), a folder written by a bhq older than the
marker — is refused with one line naming the folder and what it holds, and nothing is
changed.  Never replaced, even when empty or bhq's: the current folder or any folder that
contains it (the process and the user's shell would be left in a deleted folder), and a
folder at, inside or containing the installed ``bhq`` packages' own source folders
(``bhq``, ``bhq.codegen``, ``bhq.generated``, ``bhq.engine``, ``bhq.cli``, found from the
import system, so the project's source tree and an installed ``site-packages`` alike).
The check is made before any work (:func:`check_output`, called by ``bhq sim``, ``bhq
sweep`` and ``bhq paper`` through :func:`check_writable`) and again
under the lock just before the swap, since the folder may have changed meanwhile.  A symbolic
link as the output folder is followed: the folder it points to is checked and replaced,
the link stays.

There is no ``--force``: the folders bhq may replace need none, and a folder that is not
bhq's is the user's to empty or remove (``rm -r DIR``) — bhq does not delete it on a flag
that a pasted command or a script can carry by mistake.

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
import importlib.util
import json
import os
import re
import shutil
import signal
import stat
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bhq.engine.config import SETTINGS, SimConfig, to_toml, with_model_defaults
from bhq.engine.run.outputs import render_outputs
from bhq.errors import BhqError

__all__ = [
    "default_run_dir",
    "path_slug",
    "write_run",
    "write_folder",
    "check_writable",
    "check_output",
    "current_umask",
    "output_kind",
    "MARKER",
    "KINDS",
    "RECORD_FILES",
]

#: Files every run folder has besides its data and figures.
RECORD_FILES = ("config.toml", "command.txt")
#: The marker file of every output folder bhq writes (see the module docstring).
MARKER = ".bhq-output"
#: Kind of output folder → how messages name it.
KINDS = {"run": "run folder", "sweep": "sweep folder", "paper": "paper report folder"}
#: The import names whose source folders are never an output folder.
_PACKAGES = ("bhq", "bhq.codegen", "bhq.generated", "bhq.engine", "bhq.cli")


def path_slug(name: str) -> str:
    """A file-name-safe slug of a path name or formula (``x**2/25 - 1`` → ``x2-25-1``).

    Parameters
    ----------
    name : str
        The name or formula.

    Returns
    -------
    str
        At most 40 characters of letters, digits, ``.`` and ``-`` (``path`` if none).
    """
    slug = re.sub(r"[^A-Za-z0-9.]+", "-", name).strip("-.").lower()
    slug = re.sub(r"-{2,}", "-", slug)[:40].strip("-.")
    return slug or "path"


def _non_defaults(cfg: SimConfig, model: Any) -> dict[str, Any]:
    # The settings the run uses against the model's defaults: those name no folder.
    cfg, base = with_model_defaults(cfg, model), with_model_defaults(SimConfig(), model)
    skip = {"path", "controller", "out", "plot", "animate", "model"}
    return {
        s.name: getattr(cfg, s.name)
        for s in SETTINGS
        if s.name not in skip and getattr(cfg, s.name) != getattr(base, s.name)
    }


def default_run_dir(cfg: SimConfig, model: Any, root: str | Path = "out") -> Path:
    """``<root>/<path>-<controller>[-<model>][-<hash>]`` (see the module docstring).

    Parameters
    ----------
    cfg : SimConfig
        The run's configuration.
    model : Model
        Its model (for the default controller and the name).
    root : str or Path
        The folder of the run folders.

    Returns
    -------
    Path
        The run's default folder.
    """
    from bhq.engine.tasks.paths import builtin_names

    controller = cfg.controller or model.default_controller
    traj, goal = getattr(cfg, "trajectory", None), getattr(cfg, "goal", None)
    if traj is not None:
        from bhq.engine.tasks.references import trajectory_names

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
    extra = _non_defaults(cfg, model)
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


def current_umask() -> int:
    """The process's umask (read by setting it and putting it back at once): the modes a
    file bhq creates itself (mkstemp's are 0600, mkdtemp's 0700) are given from it.

    Returns
    -------
    int
        The umask.
    """
    mask = os.umask(0)
    os.umask(mask)
    return mask


def output_kind(folder: str | Path) -> str | None:
    """The kind (a key of :data:`KINDS`) in ``folder``'s marker, or ``None``: no marker, or
    one that is not a regular file (a symbolic link is not followed: a link to another
    folder's marker proves nothing about this one), unreadable, or not bhq's JSON.

    Parameters
    ----------
    folder : str or Path
        The folder.

    Returns
    -------
    str or None
        ``run``, ``sweep``, ``paper`` or None.
    """
    p = Path(folder) / MARKER
    try:
        st = os.lstat(p)
        if not stat.S_ISREG(st.st_mode) or st.st_size > 4096:
            return None
        doc = json.loads(p.read_bytes().decode("utf-8"))
    except (OSError, ValueError):
        return None
    kind = doc.get("kind") if isinstance(doc, dict) else None
    return kind if kind in KINDS else None


def _marker(kind: str) -> bytes:
    from bhq import __version__

    return (json.dumps({"kind": kind, "bhq": __version__}) + "\n").encode()


def _target(out: str | Path) -> Path:
    """Where ``out`` really is: symbolic links followed, ``.`` and ``..`` resolved (so that
    ``--out .`` is judged as the folder it names, not as a folder called "")."""
    return Path(os.path.realpath(out))


def _package_dirs() -> list[Path]:
    """The source folders of bhq's packages, as the import system finds them (an editable
    install's mapped folders, or ``site-packages/bhq/…``)."""
    dirs = []
    for name in _PACKAGES:
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):  # pragma: no cover (bhq itself runs this)
            spec = None
        for loc in (spec.submodule_search_locations or []) if spec is not None else []:
            dirs.append(Path(os.path.realpath(loc)))
    return dirs


def _protected(target: Path) -> str | None:
    """Why the resolved folder ``target`` can never be an output folder, or ``None``."""
    try:
        cwd = Path(os.path.realpath(os.getcwd()))
    except OSError:  # the current folder was removed: nothing of it to protect
        cwd = None
    if cwd is not None and (target == cwd or target in cwd.parents):
        return "it is the current folder or contains it, and replacing it would remove it"
    for d in _package_dirs():
        if target == d or d in target.parents:
            return f"it is inside bhq's own source folder {d}"
        if target in d.parents:
            return f"it contains bhq's own source folder {d}"
    return None


def _holds(folder: Path, shown: int = 3) -> str:
    """``"src/ and thesis.tex"``, ``"a, b, c and 3 more"``: what a folder holds, sorted,
    folders marked with ``/``."""
    with os.scandir(folder) as it:
        names = sorted(e.name + ("/" if e.is_dir(follow_symlinks=False) else "") for e in it)
    if len(names) <= shown:
        return " and ".join([", ".join(names[:-1]), names[-1]] if len(names) > 1 else names)
    return f"{', '.join(names[:shown])} and {len(names) - shown} more"


def _looks_like_old_bhq(folder: Path) -> bool:
    """A folder written by a bhq older than the marker (its command.txt is a bhq command):
    only to say so in the refusal, never to replace it."""
    try:
        with open(folder / "command.txt", "rb") as fh:
            return fh.read(4) == b"bhq "
    except OSError:
        return False


def check_output(out: str | Path, kind: str | None = "run") -> None:
    """Raise :class:`BhqError` unless bhq may replace ``out`` by an output folder of
    ``kind`` (``None``: of any kind); nothing is changed either way.

    Allowed (see the module docstring): ``out`` does not exist, is an empty folder, or
    carries bhq's marker of that kind; and it is neither the current folder nor one that
    contains it, nor at, inside or containing one of bhq's own source folders.  ``out``
    under a regular file is left to the caller's own check (it cannot be created).

    Parameters
    ----------
    out : str or Path
        The output folder.
    kind : str or None
        ``run``, ``sweep``, ``paper``, or None (any kind).

    Raises
    ------
    BhqError
        One line naming the folder and why bhq may not replace it.
    """
    if kind is not None and kind not in KINDS:
        raise ValueError(f"unknown kind of output folder {kind!r}")
    shown = str(out)
    target = _target(out)
    why = _protected(target)
    if why is not None:
        raise BhqError(f"{shown} cannot be an output folder: {why}; choose another --out")
    try:
        st = os.stat(target)
    except (FileNotFoundError, NotADirectoryError):
        return
    except OSError as exc:
        raise BhqError(f"cannot read output directory {shown!r}: {exc.strerror or exc}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise BhqError(f"output directory {shown!r} exists and is not a directory")
    try:
        with os.scandir(target) as it:
            empty = next(it, None) is None
        if empty:
            return
        have = output_kind(target)
        if have is not None and (kind is None or have == kind):
            return
        holds = _holds(target)
    except OSError as exc:
        raise BhqError(f"cannot read output directory {shown!r}: {exc.strerror or exc}") from None
    what = KINDS[kind] if kind is not None else "output folder"
    if have is not None:
        raise BhqError(
            f"{shown} is a bhq {KINDS[have]}, not a bhq {what}; bhq replaces only its own "
            f"{what}s: choose another --out, or remove it yourself"
        )
    old = ", made by an earlier bhq that wrote no marker" if _looks_like_old_bhq(target) else ""
    raise BhqError(
        f"{shown} is not a bhq {what} (it holds {holds}{old}); bhq replaces only folders it "
        "made: choose another --out, or empty or remove it yourself"
    )


def check_writable(outdir: str | Path, kind: str | None = None) -> None:
    """Raise :class:`BhqError` if the output folder ``outdir`` cannot be written, or is not
    bhq's to replace as a folder of ``kind`` (``"run"``, ``"sweep"``, ``"paper"``; ``None``:
    of any kind) — :func:`check_output`.  Nothing is changed.

    Checked before a run (so that nothing is computed in vain).  A run folder is written
    as a sibling temporary folder and renamed into place, so what must be writable is the
    nearest existing ancestor of its parent: it is probed by creating and removing an
    empty temporary folder there (permissions alone do not tell, e.g. under /proc).

    Parameters
    ----------
    outdir : str or Path
        The output folder.
    kind : str or None
        ``run``, ``sweep``, ``paper``, or None (any kind).

    Raises
    ------
    BhqError
        One line: not bhq's to replace, or not creatable.
    """
    check_output(outdir, kind)
    p = Path(outdir)
    anc = Path(os.path.realpath(p)).parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise BhqError(
            f"cannot create output directory {str(p)!r}: {str(anc)!r} is not a directory"
        )
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".bhq-probe-", dir=anc))
    except OSError as exc:
        raise BhqError(
            f"cannot create output directory {str(p)!r}: {str(anc)!r} is not writable "
            f"({exc.strerror or exc})"
        ) from None


def write_folder(out: str | Path, files: Mapping[str, Any], *, kind: str = "run") -> list[Path]:
    """Replace the folder ``out`` by one holding exactly ``files`` (name → bytes, or a
    function that writes the file at the path it is given: a file too big to hold in
    memory is streamed) and bhq's marker of ``kind`` (:data:`MARKER`), atomically.

    Guaranteed: ``out`` is replaced only if :func:`check_output` allows it, checked before
    anything is written and again under the lock just before the swap; whatever fails (a
    full disk, a refusal, a signal), the previous folder stays as it was and no temporary
    folder is left.  Files are created with the umask's modes.

    Parameters
    ----------
    out : str or Path
        The output folder.
    files : mapping
        File name → bytes, or a function writing the file at the path it is given.
    kind : str
        ``run``, ``sweep`` or ``paper`` (the marker's).

    Returns
    -------
    list of Path
        ``out / name`` for each of ``files`` (the marker is not listed).

    Raises
    ------
    BhqError
        ``out`` is not bhq's to replace, or cannot be created or written (nothing changes).
    """
    if kind not in KINDS:
        raise ValueError(f"unknown kind of output folder {kind!r}")
    if MARKER in files:
        raise ValueError(f"{MARKER} is bhq's marker, written by write_folder itself")
    out = Path(out)
    staging = _Staging(_target(out))
    try:
        check_output(out, kind)
        staging.target.parent.mkdir(parents=True, exist_ok=True)
        staging.fill(files, kind)
        with _uninterrupted(), _locked(staging.target.parent):
            check_output(out, kind)  # the folder may have changed while the files were written
            staging.swap()
    except OSError as exc:
        raise BhqError(
            f"cannot write to output directory {str(out)!r}: {exc.strerror or exc}"
        ) from None
    finally:
        with _uninterrupted():
            staging.clean()
    return [out / name for name in files]


@dataclass
class _Staging:
    """The temporary folders of one :func:`write_folder`: the new folder being filled
    (``tmp``) and, during the swap, the previous one renamed aside (``old``)."""

    target: Path
    tmp: Path | None = None
    old: Path | None = None

    def fill(self, files: Mapping[str, Any], kind: str) -> None:
        """Make the temporary folder beside the target (the umask's mode) and write
        ``files`` and the marker into it."""
        parent = self.target.parent
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.tmp-", dir=parent))
        os.chmod(self.tmp, 0o777 & ~current_umask())  # mkdtemp makes it 0700
        for name, data in files.items():
            if callable(data):
                data(self.tmp / name)
            else:
                (self.tmp / name).write_bytes(data)
        (self.tmp / MARKER).write_bytes(_marker(kind))

    def swap(self) -> None:
        """Rename the previous folder aside and the new one into place (the previous one
        put back if that fails)."""
        parent = self.target.parent
        if self.target.exists():
            self.old = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.old-", dir=parent))
            os.rmdir(self.old)
            os.rename(self.target, self.old)
        try:
            os.rename(self.tmp, self.target)
        except OSError:
            if self.old is not None:  # put the previous run back before giving up
                os.rename(self.old, self.target)
                self.old = None
            raise
        self.tmp = None

    def clean(self) -> None:
        """Remove what is left: a temporary folder not swapped in, the previous folder."""
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
        if self.old is not None:
            shutil.rmtree(self.old, ignore_errors=True)


def write_run(
    res: Any,
    out: str | Path,
    command: list[str] | None = None,
    plot: bool = True,
    worker: Any = None,
) -> list[Path]:
    """Write one run (data, figures, ``config.toml``, ``command.txt``) as its own folder,
    marked as a run folder (:func:`write_folder` with ``kind="run"``: ``out`` must be absent,
    empty or a run folder of bhq's, else :class:`BhqError` and nothing changes).

    Parameters
    ----------
    res : SimResult
        The run.
    out : str or Path
        Its folder.
    command : list of str, optional
        The command line, for ``command.txt``.
    plot : bool
        Draw the figures.
    worker : FigureWorker, optional
        A :class:`bhq.engine.figures.worker.FigureWorker` that draws the figures while the
        data files are rendered here (default: drawn here).

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    BhqError
        ``out`` is not bhq's to replace, or cannot be written (nothing changes).
    """
    import shlex

    data, names = None, []
    if plot:
        from bhq.engine.figures.data import figure_data, figure_names

        data = figure_data(res)
        names = figure_names(data)
        if worker is not None:  # one job a figure: the two drawers share them
            for n in names:
                worker.submit(n, "run", (data, [n]))
    files = dict(render_outputs(res))
    if plot:
        from bhq.engine.figures.run import render_run

        if worker is None:
            files.update(render_run(data))
        for n in names if worker is not None else ():
            files.update(worker.result(n))
    if res.config is not None:
        files["config.toml"] = to_toml(res.config, "sim").encode()
    if command is not None:
        files["command.txt"] = (shlex.join(command) + "\n").encode()
    return write_folder(out, files, kind="run")
