"""A sweep streamed to disk: chunk files in a work folder, resumable, assembled at the end.

The work folder (``.OUT.work/`` beside the output folder ``OUT``: the manifest, one file a
finished chunk, the lock) is :mod:`bhq.engine.sweep.workfolder`'s.

Resume
------
A sweep started again with ``--resume`` and the same identity
(:func:`bhq.engine.sweep.identity.identity`) computes only the robots not covered by a chunk
file (chunked anew: another ``--workers``, ``--chunk-size`` or ``--scheduler`` is fine) and
chunks that had failed, with the steps the manifest holds (no second step check).  Another
identity is refused with one line naming the first differing setting, before anything is
written.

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

import json
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from bhq.engine.run.folders import check_output
from bhq.engine.sweep import step
from bhq.engine.sweep.chunks import columns, compute_chunk, error_records, pack
from bhq.engine.sweep.identity import identity, identity_difference, identity_id
from bhq.engine.sweep.specs import SweepSpec, chunk_limit
from bhq.engine.sweep.statistics import QUANTILES, Tally, histogram, quantiles
from bhq.engine.sweep.summary import summary_doc
from bhq.engine.sweep.workfolder import FORMAT, WorkFolder
from bhq.errors import BhqError

__all__ = ["StreamSettings", "Outcome", "assemble", "sweep_to_folder"]


def _silent(msg: str) -> None:
    return None


@dataclass(frozen=True)
class StreamSettings:
    """How a streamed sweep runs and what its caller hears of it; none of it changes a
    result (the settings of :data:`bhq.engine.sweep.identity.EXECUTION_SETTINGS`).

    Attributes
    ----------
    resume : bool
        Continue the work folder of an interrupted sweep with the same identity.
    scheduler, scheduler_timeout, workers :
        The executor (:func:`bhq.engine.sweep.executors.open_executor`).
    chunk_size : int or None
        Robots per chunk (default: :func:`~bhq.engine.sweep.executors.default_chunk`).
    plot : bool
        Write the figures.
    extra_files : dict
        Written into ``OUT`` beside the results (config.toml, command.txt).
    plan : callable or None
        Chooses a spec's step (default :func:`bhq.engine.sweep.step.plan`).
    progress : callable or None
        ``progress(total, done)`` → a function called with each finished chunk's size.
    note, phase : callable
        One-line messages (a failed chunk, a lost worker) and the current phase.
    """

    resume: bool = False
    scheduler: str | None = None
    scheduler_timeout: float = 10.0
    workers: int | None = None
    chunk_size: int | None = None
    plot: bool = True
    extra_files: dict[str, bytes] = field(default_factory=dict)
    plan: Callable[[Any], Any] | None = None
    progress: Callable[[int, int], Callable[[int], None]] | None = None
    note: Callable[[str], None] = _silent
    phase: Callable[[str], None] = _silent

    def __post_init__(self) -> None:
        # None is "not given" for every hook, as for the keyword form of sweep_to_folder.
        for name in ("note", "phase"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, _silent)
        if self.extra_files is None:
            object.__setattr__(self, "extra_files", {})

    @classmethod
    def of(cls, cfg: Any, **hooks: Any) -> StreamSettings:
        """The settings of a configuration's ``resume``, ``scheduler``,
        ``scheduler_timeout``, ``workers`` and ``chunk_size`` (0: the default) and
        ``plot``, with ``hooks`` (any other field by name)."""
        return cls(
            resume=bool(cfg.resume), scheduler=cfg.scheduler,
            scheduler_timeout=cfg.scheduler_timeout, workers=cfg.workers or None,
            chunk_size=cfg.chunk_size or None, plot=cfg.plot, **hooks,
        )  # fmt: skip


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


def _planned(specs: list[SweepSpec], manifest: dict[str, Any], where: Path) -> list[SweepSpec]:
    """The specs with the steps a manifest holds."""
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


# -- assembly -----------------------------------------------------------------------------
def _statistics(
    work: WorkFolder, specs: list[SweepSpec], spans: dict[int, list[tuple[int, int]]]
) -> tuple[list[Tally], list[dict[str, float] | None], list[dict[str, Any]]]:
    """Per controller the counts and the exact quantiles of its ``ok`` robots, and the
    failed chunks, from the chunk files (read one at a time)."""
    tallies, quants, errors = [], [], []
    for k, spec in enumerate(specs):
        t = Tally(len(spec.amplitudes), spec)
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
    return tallies, quants, errors


def _figures(
    work: WorkFolder,
    specs: list[SweepSpec],
    spans: dict[int, list[tuple[int, int]]],
    stats: tuple[list[Tally], list[dict[str, float] | None]],
    summary: dict[str, Any],
) -> dict[str, bytes]:
    """The two figures, their histograms streamed from the chunk files."""
    from bhq.engine.figures.histograms import sweep_bins
    from bhq.engine.figures.sweep import sweep_figures

    edges, log = sweep_bins(*stats)
    hist = {}
    for k, spec in enumerate(specs):
        data = (z["e"] for _lo, _hi, z in _iter_chunk_data(work, k, spans.get(k, [])))
        hist[spec.controller] = histogram(data, edges)
    return sweep_figures(None, summary, hist=(edges, log, hist))


def assemble(
    work: WorkFolder, specs: list[SweepSpec], plot: bool
) -> tuple[dict[str, Any], dict[str, Any], list[dict[str, Any]]]:
    """The output files from the chunk files of a finished sweep.

    Parameters
    ----------
    work : WorkFolder
        The sweep's work folder, every robot on disk.
    specs : list of SweepSpec
        The planned sweep.
    plot : bool
        Also the figures.

    Returns
    -------
    files : dict
        File name → bytes, or for runs.csv a writer ``f(path)`` that streams it chunk file
        by chunk file.
    summary : dict
        summary.json's content (:func:`bhq.engine.sweep.summary.summary_doc`).
    errors : list of dict
        The failed chunks.
    """
    spans = work.chunks()
    cols = columns(specs[0])
    tallies, quants, errors = _statistics(work, specs, spans)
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
        files.update(_figures(work, specs, spans, (tallies, quants), summary))
    return files, summary, errors


# -- the streamed sweep -------------------------------------------------------------------
class _Stream:
    """One run of :func:`sweep_to_folder`: its work folder, its identity, its counts."""

    def __init__(self, specs: list[SweepSpec], out: Path, settings: StreamSettings) -> None:
        self.specs = specs
        self.out = out
        self.settings = settings
        self.work = WorkFolder(out)
        self.ident = identity(specs)
        self.manifest: dict[str, Any] | None = None
        self.total = sum(s.n for s in specs)
        self.reused = self.computed = 0

    def open(self) -> Outcome | None:
        """Before any work: the resumed manifest (the work folder then locked), or the
        finished folder's outcome if ``OUT`` already holds this sweep."""
        work = self.work
        if not self.settings.resume:
            if work.exists():
                work.lock()  # refuses if a sweep is running into it
                work.unlock()
            return None
        if work.exists():
            self.manifest = self._locked_manifest()
        elif (self.out / "summary.json").exists():
            return self._finished()
        return None

    def _locked_manifest(self) -> dict[str, Any]:
        work = self.work
        work.lock()
        try:
            manifest = work.manifest()
        except BhqError:
            work.unlock()
            raise
        diff = identity_difference(manifest["identity"], self.ident)
        if diff:
            work.unlock()
            raise BhqError(
                f"--resume: {work.path} holds another sweep: {diff}; run without --resume "
                "to start afresh, or choose another --out"
            )
        return manifest

    def _finished(self) -> Outcome:
        out = self.out
        done = _finished_identity(out)
        if not done:
            raise BhqError(
                f"--resume: {out} holds no sweep this bhq can resume (no identity in its "
                "summary.json); run without --resume to replace it, or choose another --out"
            )
        diff = identity_difference(done, self.ident)
        if diff:
            raise BhqError(
                f"--resume: {out} holds another sweep: {diff}; run without --resume to "
                "replace it, or choose another --out"
            )
        self.settings.note(f"{out} already holds this sweep, complete; nothing to resume")
        summ = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        return Outcome({}, [], summ, summ.get("errors", []), 0, 0, 0.0, 0.0)

    def plan(self) -> None:
        """The steps: from the resumed manifest, or by the step check into a new work folder."""
        if self.manifest is not None:
            self.specs = _planned(self.specs, self.manifest, self.work.path)
            return
        s = self.settings
        plan = s.plan or step.plan  # looked up now: a test may replace step.plan
        planned = []
        for spec in self.specs:
            s.phase(f"step check: {spec.controller}")
            planned.append(plan(spec))
        self.specs = planned
        if self.work.exists():
            s.note(
                f"discarding the unfinished sweep in {self.work.path} (use --resume to continue one)"
            )
        self.work.create({
            "format": FORMAT, "identity": self.ident, "id": identity_id(self.ident),
            "planned": [{"controller": p.controller, "dt": p.dt, "dt_reach": p.dt_reach,
                         "dt_info": p.dt_info} for p in planned],
            "columns": columns(planned[0]),
        })  # fmt: skip

    def todo(self, slots: int) -> list[tuple[int, int, int]]:
        """The chunks still to run: damaged and failed chunk files dropped, the robots no
        chunk file covers chunked for ``slots`` workers."""
        from bhq.engine.sweep.executors import default_chunk

        work = self.work
        work.clean_temporaries()
        for line in work.verify() if self.manifest is not None else ():
            self.settings.note(line)
        for k, lo, hi, _err in work.failed():
            work.drop(k, lo, hi)
        gaps = work.missing([s.n for s in self.specs])
        sizes = [self.settings.chunk_size or default_chunk(s.n, slots, chunk_limit(s))
                 for s in self.specs]  # fmt: skip
        tasks = _tasks(gaps, sizes)
        self.reused = self.total - sum(hi - lo for _k, lo, hi in tasks)
        return tasks

    def run(self, ex: Any, tasks: list[tuple[int, int, int]]) -> None:
        """Map the chunks over the executor ``ex``, each stored as it finishes."""
        s = self.settings
        if self.reused:
            s.note(
                f"resuming: {self.reused} of {self.total} robots are on disk, "
                f"{self.total - self.reused} to run on {ex.name}"
            )
        add = s.progress(self.total, self.reused) if s.progress else (lambda k: None)
        try:
            for item in ex.map(compute_chunk, self.specs, tasks, note=s.note):
                if item is None:
                    add(0)
                    continue
                (k, lo, hi), chunk, failure = item
                self._store(k, lo, hi, chunk, failure)
                add(hi - lo)
        except KeyboardInterrupt as exc:
            raise KeyboardInterrupt(
                f"{self.reused + self.computed} of {self.total} robots are kept in "
                f"{self.work.path}; the same command with --resume finishes the sweep"
            ) from exc

    def _store(self, k: int, lo: int, hi: int, chunk: Any, failure: str | None) -> None:
        spec = self.specs[k]
        if chunk is None:
            chunk = pack(error_records(spec, lo, hi), lo, hi, failure)
        if chunk.error:
            self.settings.note(
                f"chunk {spec.controller} robots {lo}-{hi - 1} failed "
                f"({chunk.error}); marked status error, the sweep goes on"
            )
        try:
            self.work.write_chunk(k, chunk)
        except OSError as exc:  # a full disk: one line, what is on disk is kept
            raise _write_failure(self.work, exc, self.reused + self.computed, self.total) from None
        self.computed += hi - lo

    def write(self) -> tuple[dict[str, Any], dict[str, Any], list[dict[str, Any]], list[Path]]:
        """Assemble the results, swap them into ``OUT`` and remove the work folder."""
        from bhq.engine.run.folders import write_folder

        kept = f"all {self.total} robots are kept in {self.work.path}"
        try:
            files, summary, errors = assemble(self.work, self.specs, self.settings.plot)
            files.update(self.settings.extra_files)
            written = write_folder(self.out, files, kind="sweep")
        except BhqError as exc:  # a full disk, or OUT changed meanwhile: the robots are kept
            raise BhqError(
                f"{exc}; {kept}: the same command with --resume writes the results"
            ) from None
        except KeyboardInterrupt as exc:
            raise KeyboardInterrupt(
                f"{kept}; the same command with --resume writes the results"
            ) from exc
        shutil.rmtree(self.work.path, ignore_errors=True)
        return files, summary, errors, written


def _stream(st: _Stream) -> Outcome:
    from bhq.engine.sweep.executors import open_executor

    s = st.settings
    t0 = time.perf_counter()
    with open_executor(s.scheduler, s.workers, s.scheduler_timeout) as ex:
        st.plan()
        t1 = time.perf_counter()
        st.run(ex, st.todo(ex.slots))
    t2 = time.perf_counter()
    s.phase("writing the results")
    files, summary, errors, written = st.write()
    return Outcome(files, written, summary, errors, st.computed, st.reused, t1 - t0, t2 - t1,
                   st.manifest is not None)  # fmt: skip


def sweep_to_folder(
    specs: list[SweepSpec],
    out: str | Path,
    settings: StreamSettings | None = None,
    **options: Any,
) -> Outcome:
    """Run a sweep into the folder ``out``, streamed through a resumable work folder.

    Parameters
    ----------
    specs : list of SweepSpec
        Unplanned (``plan`` chooses the steps, unless a resumed work folder has them).
    out : str or Path
        The output folder (checked before any work, replaced as a whole at the end).
    settings : StreamSettings or None
        How it runs and what the caller hears (default: :class:`StreamSettings`'s).
    **options
        Any field of :class:`StreamSettings` by name (``resume``, ``workers``,
        ``chunk_size``, ``plot``, ``plan``, ``note``, ...), over ``settings``.

    Returns
    -------
    Outcome
        The files written, summary.json's content, the failed chunks, the robots computed
        and reused, the seconds of the step check and of the integration.

    Raises
    ------
    BhqError
        ``resume`` on a folder of another sweep (naming the first difference), an
        unreachable scheduler, a locked work folder; nothing is written then.
    KeyboardInterrupt
        With a one-line message saying what was kept for ``--resume``.
    """
    settings = replace(settings or StreamSettings(), **options)
    out = Path(out)
    check_output(out, "sweep")  # before any work; write_folder checks again at the swap
    st = _Stream(specs, out, settings)
    finished = st.open()
    if finished is not None:
        return finished
    try:
        return _stream(st)
    finally:
        st.work.unlock()  # the kernel would drop it at exit; a library caller goes on
