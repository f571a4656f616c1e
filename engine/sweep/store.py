"""A sweep streamed to disk: chunk files in a work folder, resumable, assembled at the end.

Work folder
-----------
Beside the output folder ``OUT`` a hidden folder ``.OUT.work/`` holds

- ``manifest.json``: the sweep's *identity* (every setting that changes a result — all but
  ``out``, ``plot``, ``budget``, ``workers``, ``chunk_size``, ``scheduler``,
  ``scheduler_timeout`` and ``resume`` —, the controllers, a SHA-256 of the generated
  model's source and the bhq version) and the step each controller was planned with
  (``dt``, ``dt_reach`` and the step check's record), so a resumed sweep integrates with
  exactly the step of the first start and does not repeat the step check;
- one file ``K-LO-HI.npz`` per finished chunk (robots LO ≤ i < HI of controller number K):
  its runs.csv rows as bytes, and the final |e_p|, status and success of each robot for
  the statistics.  A chunk file is written under a temporary name and renamed, so a chunk
  is on disk completely or not at all.

While a sweep runs it holds an exclusive ``flock`` on the work folder (released by the
kernel however the process ends), so two sweeps cannot write one folder.  A folder of that
name holding anything else than a manifest, chunk files and their temporaries is not bhq's
and is never removed (one line).

Resume
------
A sweep started again with ``--resume`` and the same identity computes only the robots not
covered by a chunk file (chunked anew: another ``--workers``, ``--chunk-size`` or
``--scheduler`` is fine) and chunks that had failed.  Another identity is refused with one
line naming the first differing setting, before anything is written.

A damaged work folder never gives a traceback:

- a chunk file that cannot be read whole (truncated, empty, not a zip) or does not hold
  what its name says (its arrays' names, types and lengths, one runs.csv row a robot) is
  removed with one line on stderr, and its robots are run again;
- a manifest that cannot be read or lacks what a resume needs (``format``, ``identity``,
  ``planned`` with each controller's ``dt``, ``dt_reach`` and ``dt_info``) refuses the
  ``--resume`` with one line (exit 2), nothing changed: without the manifest bhq cannot tell
  whether the chunks belong to this sweep; the same command without ``--resume`` starts
  afresh (and discards the work folder).

Output folder and full disk
---------------------------
``OUT`` is checked before any work to be bhq's to replace as a sweep folder
(:func:`bhq.engine.run.folders.check_output`: absent, empty, or a sweep folder; a ``bhq sim`` run
folder or a folder of the user's is refused, ``--resume`` too), and again when the results
are swapped in.  A disk that fills up ends the sweep with one line (exit 2); the previous
``OUT`` is intact and no temporary folder is left.  Robots already on disk stay in the work
folder, and the line says so: freeing space and the same command with ``--resume`` finish the
sweep without running them again (removing the work folder discards them); a work folder
that holds no robot yet is removed.

Assembly
--------
When every robot is on disk, ``runs.csv`` is streamed chunk file by chunk file in (controller,
robot) order into the new output folder, ``summary.json`` is computed by
:mod:`bhq.engine.sweep.statistics` (exact quantiles by radix selection over the chunk files), the
figures from streamed histograms; then the folder is swapped in
(:func:`bhq.engine.run.folders.write_folder`) and the work folder removed.  The client holds one
chunk at a time: its memory does not grow with the number of robots.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from bhq.engine.run.folders import check_output
from bhq.errors import BhqError

__all__ = [
    "Chunk",
    "columns",
    "chunk_records",
    "error_records",
    "compute_chunk",
    "pack",
    "identity",
    "identity_difference",
    "WorkFolder",
    "sweep_to_folder",
    "EXECUTION_SETTINGS",
]

#: Settings that change how or where a sweep runs, never its results.
EXECUTION_SETTINGS = (
    "out",
    "plot",
    "budget",
    "workers",
    "chunk_size",
    "scheduler",
    "scheduler_timeout",
    "resume",
)
_FORMAT = "bhq sweep work folder 1"
_CHUNK = re.compile(r"^(\d+)-(\d+)-(\d+)\.npz$")
_TEMPORARY = re.compile(r"^\..*\.tmp$")
#: The arrays of a chunk file and the kind of each (``numpy.dtype.kind``).
_CHUNK_ARRAYS = {"csv": "u", "e": "f", "status": "U", "success": "b", "error": "U"}


# -- one chunk ----------------------------------------------------------------------------
def columns(spec: Any) -> list[str]:
    """runs.csv's header: index, controller, the sampled values, :data:`~bhq.engine.sweep.core.COLUMNS`."""
    from bhq.engine.sweep.core import COLUMNS, sample

    return ["index", "controller", *(k for k in sample(spec, []) if k != "index"), *COLUMNS]


def error_records(spec: Any, lo: int, hi: int) -> list[dict[str, Any]]:
    """Records of robots ``lo..hi-1`` whose chunk failed: the sampled values (NaN if the
    sampling itself failed), no results, status ``error``, not a success."""
    from bhq.engine.sweep.core import COLUMNS

    cols = columns(spec)
    try:
        from bhq.engine.sweep.core import sample

        s = sample(spec, range(lo, hi))
    except Exception:  # the sampling may be what failed
        s = {}
    recs = []
    for j, i in enumerate(range(lo, hi)):
        r: dict[str, Any] = {"index": i, "controller": spec.controller}
        for c in cols[2 : len(cols) - len(COLUMNS)]:
            r[c] = float(s[c][j]) if c in s else float("nan")
        r.update(dict.fromkeys(COLUMNS, float("nan")))
        r["status"], r["success"] = "error", False
        recs.append(r)
    return recs


def chunk_records(spec: Any, lo: int, hi: int) -> tuple[list[dict[str, Any]], str | None]:
    """:func:`~bhq.engine.sweep.core.run_chunk` of robots ``lo..hi-1``; a chunk that raises gives
    :func:`error_records` and the error's one-line description instead."""
    from bhq.engine.sweep import core as sweep

    try:
        return sweep.run_chunk(spec, range(lo, hi)), None
    except Exception as exc:
        text = " ".join(str(exc).split())
        return error_records(spec, lo, hi), f"{type(exc).__name__}: {text}"


@dataclass
class Chunk:
    """A finished chunk as stored: runs.csv rows and what the statistics need."""

    lo: int
    hi: int
    csv: bytes
    e: np.ndarray
    status: np.ndarray
    success: np.ndarray
    error: str | None = None


def pack(records: list[dict[str, Any]], lo: int, hi: int, error: str | None = None) -> Chunk:
    """Records → a :class:`Chunk` (rows formatted exactly as :func:`~bhq.engine.sweep.core.render_sweep`)."""
    from bhq.engine.sweep.core import _fmt

    cols = list(records[0]) if records else []
    rows = "".join(",".join(_fmt(r[c]) for c in cols) + "\n" for r in records)
    return Chunk(
        lo, hi, rows.encode(),
        np.array([r["final_abs_e_p"] for r in records], dtype=float),
        np.array([r["status"] for r in records], dtype=str),
        np.array([r["success"] for r in records], dtype=bool),
        error,
    )  # fmt: skip


def compute_chunk(spec: Any, lo: int, hi: int) -> Chunk:
    """What a worker runs: robots ``lo..hi-1`` of ``spec`` → a :class:`Chunk`."""
    recs, err = chunk_records(spec, lo, hi)
    return pack(recs, lo, hi, err)


# -- identity -----------------------------------------------------------------------------
def _model_digest(spec: Any) -> str:
    from bhq.engine.sweep.core import _model

    if spec.model_text is not None:
        text = spec.model_text.encode()
    else:
        text = Path(_model(spec).module.__file__).read_bytes()
    return hashlib.sha256(text).hexdigest()[:16]


def identity(specs: list[Any]) -> dict[str, str]:
    """What makes two sweeps the same sweep: setting → JSON text of its value (all but
    :data:`EXECUTION_SETTINGS`), ``controllers``, ``model source`` (a SHA-256 prefix of the
    generated module) and ``bhq`` (its version)."""
    from bhq import __version__
    from bhq.engine.config import SETTINGS

    cfg = specs[0].cfg
    out = {
        s.name: json.dumps(getattr(cfg, s.name), sort_keys=True)
        for s in SETTINGS
        if s.name not in EXECUTION_SETTINGS
    }
    out.pop("controller")  # as given ("pd,smc" or none: the model's); resolved below
    out["controllers"] = ",".join(s.controller for s in specs)
    out["model source"] = _model_digest(specs[0])
    out["bhq"] = __version__
    return out


def identity_id(ident: dict[str, str]) -> str:
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]


def identity_difference(stored: dict[str, str], current: dict[str, str]) -> str | None:
    """``None`` if equal, else ``"NAME = OLD there, NEW here"`` for the first difference
    (``(and k more)`` if there are others)."""
    diffs = [k for k in dict.fromkeys([*stored, *current]) if stored.get(k) != current.get(k)]
    if not diffs:
        return None
    k = diffs[0]
    more = f" (and {len(diffs) - 1} more)" if len(diffs) > 1 else ""
    return f"{k} = {stored.get(k, 'absent')} there, {current.get(k, 'absent')} here{more}"


# -- the work folder ----------------------------------------------------------------------
class WorkFolder:
    """``.OUT.work`` beside the output folder ``OUT`` (see the module docstring)."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        target = Path(os.path.realpath(self.out))  # beside the folder write_folder replaces
        self.path = target.parent / f".{target.name}.work"
        self._fd: int | None = None

    def exists(self) -> bool:
        return (self.path / "manifest.json").is_file()

    def lock(self) -> None:
        """Hold the folder's exclusive lock until :meth:`unlock` (or the process ends)."""
        if self._fd is not None:
            return
        fd = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise BhqError(
                f"another bhq sweep is running into {self.out} (its work folder {self.path} "
                "is locked)"
            ) from None
        self._fd = fd

    def unlock(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def manifest(self) -> dict[str, Any]:
        """The manifest, checked to hold what a resume needs.

        Raises
        ------
        BhqError
            Unreadable, of another version, or lacking a key (one line; nothing changed).
        """
        fix = "run without --resume to start the sweep afresh"
        try:
            text = (self.path / "manifest.json").read_text(encoding="utf-8")
            m = json.loads(text)
        except (OSError, ValueError) as exc:
            why = " ".join(str(exc).split())
            raise BhqError(
                f"--resume: {self.path}: unreadable manifest.json ({why}); {fix}"
            ) from None
        if not isinstance(m, dict) or m.get("format") != _FORMAT:
            raise BhqError(
                f"--resume: {self.path}: not a bhq sweep work folder of this version; {fix}"
            )
        why = _manifest_damage(m)
        if why is not None:
            raise BhqError(f"--resume: {self.path}/manifest.json is damaged ({why}); {fix}")
        return m

    def create(self, manifest: dict[str, Any]) -> None:
        """A new, empty work folder holding ``manifest`` (an old one is replaced), locked.
        If it cannot be written whole (a full disk), nothing of it is left."""
        self.discard()
        made = False
        try:
            self.path.mkdir(parents=True)
            made = True
            self.lock()
            self._write(
                self.path / "manifest.json", (json.dumps(manifest, indent=1) + "\n").encode()
            )
        except OSError as exc:
            if made:  # ours, and holding nothing a resume could use
                shutil.rmtree(self.path, ignore_errors=True)
            self.unlock()
            raise BhqError(
                f"cannot write the work folder {self.path}: {exc.strerror or exc}"
            ) from None

    def discard(self) -> None:
        """Remove the folder (after taking its lock: never under a running sweep).

        Raises
        ------
        BhqError
            The folder holds something else than a work folder's files (it is not bhq's).
        """
        if not os.path.lexists(self.path):
            return
        try:
            names = os.listdir(self.path)
        except OSError as exc:
            raise BhqError(
                f"{self.path} is in the way of the sweep's work folder and is not one "
                f"({exc.strerror or exc}); remove it yourself or choose another --out"
            ) from None
        foreign = sorted(
            n for n in names if not (n == "manifest.json" or _CHUNK.match(n) or _TEMPORARY.match(n))
        )
        if foreign:
            raise BhqError(
                f"{self.path} is not a bhq sweep work folder (it holds {foreign[0]}"
                f"{f' and {len(foreign) - 1} more' if len(foreign) > 1 else ''}); bhq removes "
                "only work folders it made: remove it yourself or choose another --out"
            )
        self.lock()
        shutil.rmtree(self.path, ignore_errors=True)
        self.unlock()

    def _write(self, path: Path, data: bytes | Callable[[Any], None]) -> None:
        tmp = path.with_name(f".{path.name}.tmp")
        try:
            with open(tmp, "wb") as fh:
                if callable(data):
                    data(fh)
                else:
                    fh.write(data)
            os.replace(tmp, path)
            tmp = None
        finally:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)

    def clean_temporaries(self) -> None:
        for p in self.path.glob(".*.tmp"):
            with contextlib.suppress(OSError):
                p.unlink()

    def write_chunk(self, k: int, c: Chunk) -> None:
        def save(fh: Any) -> None:
            np.savez(
                fh, csv=np.frombuffer(c.csv, dtype=np.uint8), e=c.e, status=c.status,
                success=c.success, error=np.array(c.error or ""),
            )  # fmt: skip

        self._write(self.path / f"{k}-{c.lo}-{c.hi}.npz", save)

    def chunks(self) -> dict[int, list[tuple[int, int]]]:
        """Finished chunks: controller number → sorted (lo, hi)."""
        out: dict[int, list[tuple[int, int]]] = {}
        for entry in os.scandir(self.path):
            m = _CHUNK.match(entry.name)
            if m:
                k, lo, hi = map(int, m.groups())
                out.setdefault(k, []).append((lo, hi))
        for v in out.values():
            v.sort()
        return out

    def load(self, k: int, lo: int, hi: int) -> Any:
        return np.load(self.path / f"{k}-{lo}-{hi}.npz", allow_pickle=False)

    def damage(self, k: int, lo: int, hi: int) -> str | None:
        """Why chunk file ``K-LO-HI.npz`` cannot be used, or ``None``: it must read whole
        (every array, CRCs checked) and hold :data:`_CHUNK_ARRAYS` of the right kinds, one
        value and one runs.csv row per robot."""
        n = hi - lo
        try:
            with self.load(k, lo, hi) as z:
                if sorted(z.files) != sorted(_CHUNK_ARRAYS):
                    return f"arrays {', '.join(sorted(z.files)) or 'none'}"
                arrays = {name: z[name] for name in _CHUNK_ARRAYS}
        except Exception as exc:  # a truncated or empty file: BadZipFile, EOFError, zlib.error
            text = " ".join(str(exc).split())
            return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
        for name, kind in _CHUNK_ARRAYS.items():
            if arrays[name].dtype.kind != kind:
                return f"{name} of type {arrays[name].dtype}"
        for name in ("e", "status", "success"):
            if arrays[name].shape != (n,):
                return f"{name} holds {arrays[name].size} values for {n} robots"
        csv = arrays["csv"]
        if arrays["error"].shape != () or csv.ndim != 1:
            return "misshapen arrays"
        rows = int(np.count_nonzero(csv == ord("\n")))
        if rows != n or (n and csv[-1] != ord("\n")):
            return f"{rows} runs.csv rows for {n} robots"
        return None

    def verify(self) -> list[str]:
        """Remove every damaged chunk file (:meth:`damage`): its robots are run again.
        Returns one line for each."""
        lines = []
        for k, spans in self.chunks().items():
            for lo, hi in spans:
                why = self.damage(k, lo, hi)
                if why is not None:
                    self.drop(k, lo, hi)
                    lines.append(
                        f"chunk file {k}-{lo}-{hi}.npz in {self.path} is damaged ({why}); "
                        "removed, its robots are run again"
                    )
        return lines

    def failed(self) -> list[tuple[int, int, int, str]]:
        """Chunks stored as failed: (k, lo, hi, error)."""
        out = []
        for k, spans in self.chunks().items():
            for lo, hi in spans:
                with self.load(k, lo, hi) as z:
                    err = str(z["error"])
                if err:
                    out.append((k, lo, hi, err))
        return out

    def drop(self, k: int, lo: int, hi: int) -> None:
        with contextlib.suppress(OSError):
            os.unlink(self.path / f"{k}-{lo}-{hi}.npz")

    def missing(self, ns: list[int]) -> list[tuple[int, int, int]]:
        """Robot ranges (k, lo, hi) no chunk file covers, for ``ns[k]`` robots of each spec.

        Raises
        ------
        BhqError
            Overlapping chunk files (a folder not written by one sweep at a time).
        """
        have = self.chunks()
        gaps = []
        for k, n in enumerate(ns):
            at = 0
            for lo, hi in have.get(k, []):
                if lo < at or hi > n:
                    raise BhqError(f"{self.path}: chunk files overlap or exceed n; remove it")
                if lo > at:
                    gaps.append((k, at, lo))
                at = hi
            if at < n:
                gaps.append((k, at, n))
        return gaps


# -- the streamed sweep -------------------------------------------------------------------
@dataclass
class Outcome:
    """What :func:`sweep_to_folder` did."""

    files: dict[str, Any]
    written: list[Path]
    summary: dict[str, Any]
    errors: list[dict[str, Any]]
    computed: int
    reused: int
    seconds_plan: float
    seconds_run: float
    steps_from_disk: bool = False


def _manifest_damage(m: dict[str, Any]) -> str | None:
    """What a manifest lacks for a resume (``"no planned"``, ...), or ``None``."""
    ident = m.get("identity")
    if not isinstance(ident, dict):
        return "no identity"
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in ident.items()):
        return "identity is not text"
    planned = m.get("planned")
    if not isinstance(planned, list) or not planned:
        return "no planned"
    for i, p in enumerate(planned):
        if not isinstance(p, dict):
            return f"planned[{i}] is not a table"
        for key in ("dt", "dt_reach", "dt_info"):
            if key not in p:
                return f"no planned[{i}].{key}"
        for key in ("dt", "dt_reach"):
            v = p[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                return f"planned[{i}].{key} is {v!r}"
        if not p["dt"] > 0:
            return f"planned[{i}].dt is {p['dt']!r}"
    return None


def _planned(specs: list[Any], manifest: dict[str, Any], where: Path) -> list[Any]:
    if len(manifest["planned"]) != len(specs):
        raise BhqError(
            f"--resume: {where}/manifest.json is damaged ({len(manifest['planned'])} planned "
            f"steps for {len(specs)} controllers); run without --resume to start the sweep afresh"
        )
    out = []
    for s, p in zip(specs, manifest["planned"], strict=True):
        out.append(
            replace(s, dt=float(p["dt"]), dt_reach=float(p["dt_reach"]), dt_info=p["dt_info"])
        )
    return out


def _finished_identity(out: Path) -> dict[str, str] | None:
    try:
        return json.loads((out / "summary.json").read_text(encoding="utf-8")).get("identity")
    except (OSError, ValueError, AttributeError):
        return None


def _write_failure(work: WorkFolder, exc: OSError, kept: int, total: int) -> BhqError:
    """The one line of a chunk that could not be written; a work folder holding no robot
    yet is removed (nothing of it is worth keeping)."""
    why = exc.strerror or str(exc)
    if not kept:
        work.discard()
        return BhqError(f"cannot write the work folder {work.path}: {why}; nothing was kept")
    return BhqError(
        f"cannot write the work folder {work.path}: {why}; {kept} of {total} robots are kept "
        "there: free space and run the same command with --resume (or remove it to discard them)"
    )


def _tasks(gaps: list[tuple[int, int, int]], sizes: list[int]) -> list[tuple[int, int, int]]:
    return [(k, i, min(hi, i + sizes[k])) for k, lo, hi in gaps for i in range(lo, hi, sizes[k])]


def _iter_chunk_data(work: WorkFolder, k: int, spans: list[tuple[int, int]]) -> Iterator[Any]:
    for lo, hi in spans:
        with work.load(k, lo, hi) as z:
            yield lo, hi, z


def assemble(
    work: WorkFolder, specs: list[Any], plot: bool
) -> tuple[dict[str, Any], dict[str, Any], list[dict[str, Any]]]:
    """runs.csv (a writer, streamed), summary.json and the figures from the chunk files."""
    from bhq.engine.sweep.core import summary_doc
    from bhq.engine.sweep.statistics import QUANTILES, Tally, histogram, quantiles

    spans = work.chunks()
    cols = columns(specs[0])
    tallies, quants, errors = [], [], []
    for k, spec in enumerate(specs):
        t = Tally(len(spec.amplitudes))
        for lo, hi, z in _iter_chunk_data(work, k, spans.get(k, [])):
            t.add(np.arange(lo, hi), z["status"], z["success"], z["e"])
            err = str(z["error"])
            if err:
                errors.append({"controller": spec.controller, "robots": [lo, hi], "error": err})
        tallies.append(t)

        def ok_values(k: int = k) -> Iterator[np.ndarray]:
            for _lo, _hi, z in _iter_chunk_data(work, k, spans.get(k, [])):
                yield z["e"][z["status"] == "ok"]

        quants.append(None if t.ok_nan else quantiles(ok_values, t.ok, QUANTILES))
        if t.ok_nan and t.ok:
            quants[-1] = {str(q): float("nan") for q in QUANTILES}
    summary = summary_doc(specs, tallies, quants, errors)

    def write_csv(path: Path) -> None:
        with open(path, "wb") as fh:
            fh.write((",".join(cols) + "\n").encode())
            for k in range(len(specs)):
                for _lo, _hi, z in _iter_chunk_data(work, k, spans.get(k, [])):
                    fh.write(z["csv"].tobytes())

    files: dict[str, Any] = {
        "runs.csv": write_csv,
        "summary.json": (json.dumps(summary, indent=2) + "\n").encode(),
    }
    if plot:
        from bhq.engine.figures.plots import sweep_bins, sweep_figures

        edges, log = sweep_bins(tallies, quants)
        hist = {}
        for k, spec in enumerate(specs):
            data = (z["e"] for _lo, _hi, z in _iter_chunk_data(work, k, spans.get(k, [])))
            hist[spec.controller] = histogram(data, edges)
        files.update(sweep_figures(None, summary, hist=(edges, log, hist)))
    return files, summary, errors


def sweep_to_folder(
    specs: list[Any],
    out: str | Path,
    *,
    resume: bool = False,
    scheduler: str | None = None,
    scheduler_timeout: float = 10.0,
    workers: int | None = None,
    chunk_size: int | None = None,
    plot: bool = True,
    extra_files: dict[str, bytes] | None = None,
    plan: Callable[[Any], Any] | None = None,
    progress: Callable[[int, int], Callable[[int], None]] | None = None,
    note: Callable[[str], None] | None = None,
    phase: Callable[[str], None] | None = None,
) -> Outcome:
    """Run a sweep into the folder ``out``, streamed through a resumable work folder.

    Parameters
    ----------
    specs : list of SweepSpec
        Unplanned (``plan`` chooses the steps, unless a resumed work folder has them).
    resume : bool
        Continue the work folder of an interrupted sweep with the same identity.
    scheduler, scheduler_timeout, workers :
        The executor (:func:`bhq.engine.sweep.executors.open_executor`).
    chunk_size : int or None
        Robots per chunk (default: :func:`~bhq.engine.sweep.executors.default_chunk`).
    extra_files : dict
        Written into ``out`` beside the results (config.toml, command.txt).
    progress : callable
        ``progress(total, done)`` → a function called with each finished chunk's size.
    note, phase : callable
        One-line messages (a failed chunk, a lost worker) and the current phase.

    Raises
    ------
    BhqError
        ``resume`` on a folder of another sweep (naming the first difference), an
        unreachable scheduler, a locked work folder; nothing is written then.
    KeyboardInterrupt
        With a one-line message saying what was kept for ``--resume``.
    """
    import time

    from bhq.engine.run.folders import write_folder
    from bhq.engine.sweep.executors import default_chunk, open_executor

    note = note or (lambda msg: None)
    phase = phase or (lambda msg: None)
    out = Path(out)
    check_output(out, "sweep")  # before any work; write_folder checks again at the swap
    work = WorkFolder(out)
    ident = identity(specs)
    manifest = None
    if resume:
        if work.exists():
            work.lock()
            try:
                manifest = work.manifest()
            except BhqError:
                work.unlock()
                raise
            diff = identity_difference(manifest["identity"], ident)
            if diff:
                work.unlock()
                raise BhqError(
                    f"--resume: {work.path} holds another sweep: {diff}; run without --resume "
                    "to start afresh, or choose another --out"
                )
        elif (out / "summary.json").exists():
            done = _finished_identity(out)
            if not done:
                raise BhqError(
                    f"--resume: {out} holds no sweep this bhq can resume (no identity in its "
                    "summary.json); run without --resume to replace it, or choose another --out"
                )
            diff = identity_difference(done, ident)
            if diff:
                raise BhqError(
                    f"--resume: {out} holds another sweep: {diff}; run without --resume to "
                    "replace it, or choose another --out"
                )
            note(f"{out} already holds this sweep, complete; nothing to resume")
            summ = json.loads((out / "summary.json").read_text(encoding="utf-8"))
            return Outcome({}, [], summ, summ.get("errors", []), 0, 0, 0.0, 0.0)
    elif work.exists():
        work.lock()  # refuses if a sweep is running into it
        work.unlock()
    try:
        t0 = time.perf_counter()
        with open_executor(scheduler, workers, scheduler_timeout) as ex:
            if manifest is not None:
                specs = _planned(specs, manifest, work.path)
            else:
                from bhq.engine.sweep import core as sweep

                plan = plan or sweep.plan
                planned = []
                for s in specs:
                    phase(f"step check: {s.controller}")
                    planned.append(plan(s))
                specs = planned
                if work.exists():
                    note(
                        f"discarding the unfinished sweep in {work.path} (use --resume to continue one)"
                    )
                work.create({
                    "format": _FORMAT, "identity": ident, "id": identity_id(ident),
                    "planned": [{"controller": s.controller, "dt": s.dt, "dt_reach": s.dt_reach,
                                 "dt_info": s.dt_info} for s in specs],
                    "columns": columns(specs[0]),
                })  # fmt: skip
            t1 = time.perf_counter()
            work.clean_temporaries()
            for line in work.verify() if manifest is not None else ():
                note(line)
            retried = work.failed()
            for k, lo, hi, _err in retried:
                work.drop(k, lo, hi)
            ns = [s.n for s in specs]
            gaps = work.missing(ns)
            sizes = [chunk_size or default_chunk(s.n, ex.slots) for s in specs]
            tasks = _tasks(gaps, sizes)
            total = sum(ns)
            todo = sum(hi - lo for _k, lo, hi in tasks)
            reused = total - todo
            if reused:
                note(
                    f"resuming: {reused} of {total} robots are on disk, {todo} to run on {ex.name}"
                )
            add = progress(total, reused) if progress else (lambda k: None)
            computed = 0
            try:
                for item in ex.map(compute_chunk, specs, tasks, note=note):
                    if item is None:
                        add(0)
                        continue
                    (k, lo, hi), chunk, failure = item
                    if chunk is None:
                        chunk = pack(error_records(specs[k], lo, hi), lo, hi, failure)
                    if chunk.error:
                        note(
                            f"chunk {specs[k].controller} robots {lo}-{hi - 1} failed "
                            f"({chunk.error}); marked status error, the sweep goes on"
                        )
                    try:
                        work.write_chunk(k, chunk)
                    except OSError as exc:  # a full disk: one line, what is on disk is kept
                        raise _write_failure(work, exc, reused + computed, total) from None
                    computed += hi - lo
                    add(hi - lo)
            except KeyboardInterrupt as exc:
                kept = reused + computed
                raise KeyboardInterrupt(
                    f"{kept} of {total} robots are kept in {work.path}; the same command with "
                    "--resume finishes the sweep"
                ) from exc
        t2 = time.perf_counter()
        phase("writing the results")
        try:
            files, summary, errors = assemble(work, specs, plot)
            files.update(extra_files or {})
            written = write_folder(out, files, kind="sweep")
        except BhqError as exc:  # a full disk, or OUT changed meanwhile: the robots are kept
            raise BhqError(
                f"{exc}; all {total} robots are kept in {work.path}: the same command with "
                "--resume writes the results"
            ) from None
        except KeyboardInterrupt as exc:
            raise KeyboardInterrupt(
                f"all {total} robots are kept in {work.path}; the same command with --resume "
                "writes the results"
            ) from exc
        shutil.rmtree(work.path, ignore_errors=True)
        return Outcome(
            files,
            written,
            summary,
            errors,
            computed,
            reused,
            t1 - t0,
            t2 - t1,
            manifest is not None,
        )
    finally:
        work.unlock()  # the kernel would drop it at exit; a library caller goes on
