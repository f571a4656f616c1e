"""A sweep held in memory: its records from an executor, and its files from its records.

``bhq sweep`` streams the same chunks to disk instead, resumably
(:func:`bhq.engine.sweep.store.sweep_to_folder`); both give the same runs.csv and
summary.json byte for byte.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from bhq.engine.sweep.chunks import COLUMNS, chunk_records, error_records, format_value
from bhq.engine.sweep.specs import SweepSpec, chunk_limit
from bhq.engine.sweep.statistics import histogram
from bhq.engine.sweep.summary import record_arrays, summary_doc, tallies

__all__ = ["run_sweep", "render_sweep"]


def run_sweep(
    specs: list[SweepSpec],
    *,
    workers: int | None = None,
    chunk_size: int | None = None,
    progress: Callable[[int], None] | None = None,
    scheduler: str | None = None,
    on_error: Callable[[str, int, int, str], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every robot of every (planned) spec, the records kept in memory.

    ``workers`` processes, or the Dask cluster ``scheduler``
    (:mod:`bhq.engine.sweep.executors`), map :func:`bhq.engine.sweep.chunks.run_chunk` over
    chunks of ``chunk_size`` robots.  On an interrupt the worker processes are ended before
    the exception goes on.

    Parameters
    ----------
    specs : list of SweepSpec
        Planned specs (:func:`bhq.engine.sweep.step.plan`).
    workers : int or None
        Local processes (default: the machine's cores; 1 runs in this process).
    chunk_size : int or None
        Robots per chunk (default n / workers, at most 2500; a friction sweep's at most
        :data:`~bhq.engine.sweep.friction.FRICTION_CHUNK`).
    progress : callable or None
        Called with the number of robots of each finished chunk.
    scheduler : str or None
        A Dask scheduler's address, or ``local:N``.
    on_error : callable or None
        ``on_error(controller, lo, hi, message)`` for a chunk that raised (its robots get
        records of status ``error``).

    Returns
    -------
    list of dict
        The records, sorted by (spec order, robot index).
    """
    from bhq.engine.sweep.executors import default_chunk, open_executor

    results: dict[tuple[int, int], list[dict[str, Any]]] = {}
    with open_executor(scheduler, workers) as ex:
        sizes = [chunk_size or default_chunk(s.n, ex.slots, chunk_limit(s)) for s in specs]
        tasks = [
            (k, i, min(s.n, i + sizes[k]))
            for k, s in enumerate(specs)
            for i in range(0, s.n, sizes[k])
        ]
        for item in ex.map(chunk_records, specs, tasks):
            if item is None:
                continue
            (k, lo, hi), value, failure = item
            recs, err = value if value is not None else (error_records(specs[k], lo, hi), failure)
            if err and on_error is not None:
                on_error(specs[k].controller, lo, hi, err)
            results[(k, lo)] = recs
            if progress is not None:
                progress(hi - lo)
    return [r for key in sorted(results) for r in results[key]]


def render_sweep(
    records: list[dict[str, Any]], specs: list[SweepSpec], plot: bool = True
) -> dict[str, bytes]:
    """runs.csv, summary.json and the figures from records in memory (``bhq sweep``
    streams the same files: :func:`bhq.engine.sweep.store.assemble`).

    Parameters
    ----------
    records : list of dict
        The sweep's records (:func:`run_sweep`).
    specs : list of SweepSpec
        The planned sweep.
    plot : bool
        Also the two figures (success vs amplitude, the histogram of final |e_p|).

    Returns
    -------
    dict of str to bytes
        File name → content.
    """
    cols = list(records[0]) if records else ["index", "controller", *COLUMNS]
    lines = [",".join(cols)] + [",".join(format_value(r[c]) for c in cols) for r in records]
    counts, quants = tallies(records, specs)
    summary = summary_doc(specs, counts, quants)
    files = {
        "runs.csv": ("\n".join(lines) + "\n").encode(),
        "summary.json": (json.dumps(summary, indent=2) + "\n").encode(),
    }
    if plot:
        from bhq.engine.figures.histograms import sweep_bins
        from bhq.engine.figures.sweep import sweep_figures

        edges, log = sweep_bins(counts, quants)
        hist = {
            s.controller: histogram([record_arrays(records, s.controller)[3]], edges) for s in specs
        }
        files.update(sweep_figures(records, summary, hist=(edges, log, hist)))
    return files
