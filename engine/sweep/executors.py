"""Where a sweep's chunks run: this process, a local process pool, or a Dask cluster.

Every executor maps a top-level function ``fn(spec, lo, hi)`` over tasks ``(k, lo, hi)``
(robots ``lo ≤ i < hi`` of spec ``k``) and yields each result as it finishes, in whatever
order the chunks finish.  The specs go to the workers once (a pool's initializer, a Dask
``scatter``), a task carries three integers, and at most a bounded window of tasks is in
flight, so the client's memory does not grow with the number of chunks.

Faults
------
A worker process that dies (killed, out of memory) loses nothing: the chunks it was running
are run again on a fresh process (the local pool) or on another worker (Dask's scheduler
does this itself).  A chunk whose worker dies :data:`MAX_ATTEMPTS` times is given up and
reported as a failure, so one chunk that kills its worker cannot stop a sweep.

Interrupts
----------
Leaving the executor's ``with`` block on an exception (SIGINT / SIGTERM arrive as
:class:`KeyboardInterrupt`) ends every worker process it started at once: the pool's
processes and a ``local:N`` cluster's worker processes are killed, not waited for.  Worker
processes ignore SIGINT (a Ctrl-C on the terminal reaches the whole process group; the
client decides) and die with their parent (Linux ``PR_SET_PDEATHSIG``), so a client that
is itself killed leaves no worker behind.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import logging
import math
import os
import re
import shutil
import signal
import tempfile
from collections.abc import Callable, Generator, Iterator, Sequence
from typing import Any

from bhq.errors import BhqError

__all__ = [
    "Task",
    "Item",
    "InProcess",
    "LocalPool",
    "DaskExecutor",
    "open_executor",
    "parse_scheduler",
    "MAX_ATTEMPTS",
    "TICK",
    "INSTALL_HINT",
    "default_chunk",
    "worker_init",
    "kill_pool",
]

#: A chunk: (spec number, first robot, one past the last robot).
Task = tuple[int, int, int]
#: What an executor yields: ``None`` (nothing finished within :data:`TICK` s: a chance to
#: redraw the progress), or ``(task, value, failure)`` with exactly one of value / failure.
Item = tuple[Task, Any, str | None] | None

#: Times a chunk may lose its worker process before it is given up (Dask's default too).
MAX_ATTEMPTS = 3
#: Longest wait (s) for a chunk before the executor yields control back.
TICK = 0.25
INSTALL_HINT = "--scheduler needs Dask distributed: pip install 'bhq[cluster]'"


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


# -- worker-process side ------------------------------------------------------------------
_WORKER_SPECS: Sequence[Any] = ()


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (no orphans; elsewhere no-op)."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass


def worker_init() -> None:
    """What every forked worker process of bhq does first (a pool's initializer): ignore
    SIGINT (a Ctrl-C on the terminal reaches the whole process group; the client decides),
    take SIGTERM's default action (a handler inherited from the client would turn it into
    a KeyboardInterrupt, which the pool's worker loop returns as the task's result and
    goes on: the worker would outlive the client), and die with the client."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent()


def kill_pool(pool: cf.ProcessPoolExecutor, wait: float = 1.0) -> None:
    """End a process pool now: SIGKILL every worker process (a busy worker would finish its
    task first otherwise), cancel what is queued, and reap them.  Guaranteed not to raise.

    Parameters
    ----------
    pool : concurrent.futures.ProcessPoolExecutor
        The pool to end.
    wait : float
        Longest wait (s) for each worker process to be reaped.
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        with contextlib.suppress(Exception):
            p.kill()
    with contextlib.suppress(Exception):
        pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(wait)


def _pool_init(specs: Sequence[Any]) -> None:
    global _WORKER_SPECS
    _WORKER_SPECS = specs
    worker_init()


def _pool_call(fn: Callable[..., Any], k: int, lo: int, hi: int) -> Any:
    return fn(_WORKER_SPECS[k], lo, hi)


def _dask_call(fn: Callable[..., Any], specs: Sequence[Any], k: int, lo: int, hi: int) -> Any:
    return fn(specs[k], lo, hi)


class _LocalWorkerSetup:
    """A Dask worker plugin for the workers of a ``local:N`` cluster (also those the nanny
    restarts): ignore SIGINT like the pool's workers (a Ctrl-C reaches the whole process
    group; the client ends them) and die with this process."""

    name = "bhq-local-worker"

    def setup(self, worker: Any) -> None:
        with contextlib.suppress(ValueError):  # not the worker's main thread
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        _die_with_parent()


# -- executors ----------------------------------------------------------------------------
class InProcess:
    """Every chunk in this process, one after the other (``--workers 1``)."""

    slots = 1
    name = "this process"

    def __enter__(self) -> InProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def map(
        self,
        fn: Callable[..., Any],
        specs: Sequence[Any],
        tasks: Sequence[Task],
        note: Callable[[str], None] | None = None,
    ) -> Iterator[Item]:
        for k, lo, hi in tasks:
            try:
                value = fn(specs[k], lo, hi)
            except Exception as exc:  # a raising chunk is reported, the sweep goes on
                yield (k, lo, hi), None, _describe(exc)
            else:
                yield (k, lo, hi), value, None


class LocalPool:
    """``workers`` forked processes of this machine (:class:`concurrent.futures.ProcessPoolExecutor`).

    A pool whose process died is replaced by a new one and the chunks that were running
    are submitted again (each at most :data:`MAX_ATTEMPTS` times).
    """

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise BhqError(f"workers must be >= 1, got {workers}")
        self.slots = self._asked = workers
        self.name = f"{workers} local processes"
        self._pool: cf.ProcessPoolExecutor | None = None
        self._specs: Sequence[Any] = ()

    def __enter__(self) -> LocalPool:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self._close(kill=exc_type is not None)

    def _start(self) -> cf.ProcessPoolExecutor:
        import multiprocessing as mp

        try:
            ctx = mp.get_context("fork")  # the workers inherit the built loops: no warm-up
        except ValueError:  # pragma: no cover - no fork on this platform
            ctx = mp.get_context()
        self._pool = cf.ProcessPoolExecutor(
            max_workers=self.slots, mp_context=ctx, initializer=_pool_init,
            initargs=(self._specs,),
        )  # fmt: skip
        return self._pool

    def _close(self, kill: bool) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if not kill:
            pool.shutdown(wait=True)
            return
        kill_pool(pool)

    def map(
        self,
        fn: Callable[..., Any],
        specs: Sequence[Any],
        tasks: Sequence[Task],
        note: Callable[[str], None] | None = None,
    ) -> Iterator[Item]:
        self._specs = specs
        # Never more processes than chunks: a forked pool starts all its workers at once,
        # and a worker without a chunk only costs its fork.
        self.slots = max(1, min(self._asked, len(tasks)))
        pool = self._start()
        fl = _Flight(tasks)
        while fl.pending():
            broken = not self._submit_more(pool, fn, fl)
            if broken:
                done = set()
            else:
                done, _ = cf.wait(fl.inflight, timeout=TICK, return_when=cf.FIRST_COMPLETED)
                fl.started.update(f for f in fl.inflight if f.running())
                if not done:
                    yield None
                    continue
            broken = (yield from self._finished(done, fl)) or broken
            if not broken:
                continue
            yield from self._lost(fl, note)
            pool = self._start()

    def _submit_more(self, pool: Any, fn: Callable[..., Any], fl: _Flight) -> bool:
        """Fill the window of chunks in flight; False if the pool broke meanwhile.

        A chunk that was running when a worker died runs alone, so that a second death is
        its own and charges no other chunk."""
        if fl.suspects:
            if not fl.inflight:
                return fl.submit(pool, fn, fl.suspects.popleft(), fl.suspects)
            return True
        while fl.queue and len(fl.inflight) < 2 * self.slots:
            if not fl.submit(pool, fn, fl.queue.popleft(), fl.queue):
                return False
        return True

    @staticmethod
    def _finished(done: set[cf.Future], fl: _Flight) -> Generator[Item, None, bool]:
        """Yield the finished chunks' items; returns whether the pool broke (a chunk lost
        with its worker stays in flight, for :meth:`_lost`)."""
        broken = False
        for f in done:
            t = fl.inflight.pop(f)
            try:
                value = f.result()
            except cf.process.BrokenProcessPool:
                broken = True
                fl.inflight[f] = t  # handled by _lost with the rest of the broken pool
            except Exception as exc:
                yield t, None, _describe(exc)
            else:
                yield t, value, None
            fl.started.discard(f)
        return broken

    def _lost(self, fl: _Flight, note: Callable[[str], None] | None) -> Iterator[Item]:
        """A worker process died: every chunk in flight is lost.  Those seen running (all,
        if none was seen) are charged an attempt and become suspects, or are given up after
        :data:`MAX_ATTEMPTS`; the others go back to the queue as they were."""
        lost = sorted(fl.inflight.items(), key=lambda x: x[1])
        charged = [t for f, t in lost if f in fl.started] or [t for _, t in lost]
        fl.inflight.clear()
        fl.started.clear()
        self._close(kill=True)
        fl.queue.extendleft(reversed([t for _, t in lost if t not in charged]))
        for t in charged:
            fl.attempts[t] += 1
            if fl.attempts[t] >= MAX_ATTEMPTS:
                yield (
                    t,
                    None,
                    f"its worker process died {fl.attempts[t]} times (killed? out of memory?)",
                )
            else:
                fl.suspects.append(t)
        if note is not None:
            note(f"a worker process died; {len(lost)} chunk(s) in flight run again")


class _Flight:
    """The chunks of one :meth:`LocalPool.map`: queued, suspected (running when a worker
    died), in flight (and which of those were seen running), and how many times each lost
    its worker."""

    def __init__(self, tasks: Sequence[Task]) -> None:
        self.queue: collections.deque[Task] = collections.deque(tasks)
        self.suspects: collections.deque[Task] = collections.deque()
        self.inflight: dict[cf.Future, Task] = {}
        self.started: set[cf.Future] = set()
        self.attempts: collections.Counter[Task] = collections.Counter()

    def pending(self) -> bool:
        return bool(self.queue or self.suspects or self.inflight)

    def submit(self, pool: Any, fn: Callable[..., Any], t: Task, source: collections.deque) -> bool:
        """Submit ``t``; False (``t`` back at the front of ``source``) if the pool broke
        since it was last looked at: a worker can die between two submissions."""
        try:
            self.inflight[pool.submit(_pool_call, fn, *t)] = t
        except cf.process.BrokenProcessPool:
            source.appendleft(t)
            return False
        return True


_LOCAL = re.compile(r"local:(\d+)$")


def parse_scheduler(text: str) -> tuple[str, int | str]:
    """What a ``--scheduler`` value names.

    Parameters
    ----------
    text : str
        ``local:N``, or a scheduler's address ``tcp://host:port`` (any ``scheme://``, or
        ``host:port``).

    Returns
    -------
    tuple
        ``("local", N)`` or ``("address", text)``.

    Raises
    ------
    BhqError
        ``local:`` without a positive whole number, or an empty address.
    """
    text = text.strip()
    if text.startswith("local"):
        m = _LOCAL.match(text)
        if not m or int(m.group(1)) < 1:
            raise BhqError(
                f"--scheduler {text!r}: expected local:N with N >= 1 worker processes, "
                "or a scheduler address tcp://HOST:PORT"
            )
        return "local", int(m.group(1))
    if not text or ("://" not in text and ":" not in text):
        raise BhqError(
            f"--scheduler {text!r}: expected a scheduler address tcp://HOST:PORT or local:N"
        )
    return "address", text


class DaskExecutor:
    """Chunks on a Dask distributed cluster: a running one (``tcp://host:port``) or a
    ``LocalCluster`` of N worker processes started here (``local:N``, one thread each).

    The specs are scattered to every worker once; a worker builds each spec's closed loop
    once (the generated model comes by name or as source text: bhq, never SymPy).
    """

    def __init__(self, scheduler: str, timeout: float = 10.0) -> None:
        self.kind, self.target = parse_scheduler(scheduler)
        self.timeout = float(timeout)
        self.address = scheduler
        self.client: Any = None
        self.cluster: Any = None
        self._scratch: str | None = None
        self._config: Any = None
        self._futures: list[Any] = []
        self.slots = 0
        self.name = scheduler

    def __enter__(self) -> DaskExecutor:
        try:
            import distributed
        except ImportError:
            raise BhqError(INSTALL_HINT) from None
        for name in ("distributed", "tornado", "asyncio"):
            logging.getLogger(name).setLevel(logging.CRITICAL)
        try:
            if self.kind == "local":
                self._start_local(distributed, int(self.target))
            else:
                self._connect(distributed, str(self.target))
        except BaseException:
            self._close(kill=True)
            raise
        return self

    @staticmethod
    def _quiet_resource_tracker() -> None:
        """Start multiprocessing's resource tracker with its stderr on /dev/null.  After an
        interrupt the cluster's worker processes are killed and the process ends without
        unregistering their semaphores; the tracker unlinks them then and would say so
        on the terminal, below the one line of the interrupt."""
        from multiprocessing import resource_tracker

        saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 2)
            resource_tracker.ensure_running()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            os.close(devnull)

    def _start_local(self, distributed: Any, n: int) -> None:
        import dask

        self._quiet_resource_tracker()

        # Every scratch file of the cluster (worker spaces, their locks) in one folder
        # that is removed with the cluster.
        self._scratch = tempfile.mkdtemp(prefix="bhq-dask-")
        self._config = dask.config.set({"temporary-directory": self._scratch})
        self.cluster = distributed.LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None, local_directory=self._scratch, silence_logs=logging.CRITICAL,
            # No dashboard; the scheduler's HTTP endpoint on a free port, not on 8787.
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
        )  # fmt: skip
        self.client = distributed.Client(self.cluster, timeout=self.timeout)
        plugin = type("Plugin", (_LocalWorkerSetup, distributed.WorkerPlugin), {})
        self.client.register_plugin(plugin())
        self.name = f"a local Dask cluster of {n} worker processes"
        self.slots = n

    def _connect(self, distributed: Any, address: str) -> None:
        try:
            self.client = distributed.Client(address, timeout=self.timeout)
        except (OSError, TimeoutError) as exc:
            raise BhqError(
                f"cannot reach the Dask scheduler at {address} within {self.timeout:g} s "
                f"({_describe(exc)}); start one with `dask scheduler` and give its address"
            ) from None
        except ValueError as exc:
            raise BhqError(f"--scheduler {address!r}: {_describe(exc)}") from None
        try:
            self.client.wait_for_workers(1, timeout=self.timeout)
        except (OSError, TimeoutError):
            raise BhqError(
                f"the Dask scheduler at {address} has no worker after {self.timeout:g} s; "
                f"start some with `dask worker {address}`"
            ) from None
        self.slots = max(1, sum(self.client.nthreads().values()))
        self.name = f"the Dask cluster at {address} ({self.slots} worker threads)"

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self._close(kill=exc_type is not None)

    def _kill_local_workers(self) -> None:
        for nanny in list(getattr(self.cluster, "workers", {}).values()):
            pid = getattr(nanny, "pid", None)
            if pid:
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGKILL)

    def _close(self, kill: bool) -> None:
        client, cluster = self.client, self.cluster
        self.client = self.cluster = None
        if kill and cluster is not None:
            self._kill_local_workers()  # now: they may be busy for seconds in a chunk
        if client is not None:
            with contextlib.suppress(Exception):
                if self._futures:
                    client.cancel(self._futures, force=True)
            with contextlib.suppress(Exception):
                client.close(timeout=0.5 if kill else 10)
        self._futures = []
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close(timeout=0.5 if kill else 10)
        if self._config is not None:
            self._config.__exit__(None, None, None)  # the caller's Dask settings back
            self._config = None
        if self._scratch is not None:
            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None

    def map(
        self,
        fn: Callable[..., Any],
        specs: Sequence[Any],
        tasks: Sequence[Task],
        note: Callable[[str], None] | None = None,
    ) -> Iterator[Item]:
        import time

        import distributed

        client = self.client
        shared = client.scatter(list(specs), broadcast=True, hash=False)
        self._futures = [shared]
        queue = collections.deque(tasks)
        window = max(2 * self.slots, 4)
        inflight: dict[Any, Task] = {}
        workers, checked = set(client.nthreads()), time.monotonic()
        while queue or inflight:
            while queue and len(inflight) < window:
                t = queue.popleft()
                f = client.submit(
                    _dask_call, fn, shared, *t, pure=False, key=f"bhq-chunk-{t[0]}-{t[1]}-{t[2]}"
                )
                inflight[f] = t
                self._futures.append(f)
            try:
                done = distributed.wait(
                    list(inflight), timeout=TICK, return_when="FIRST_COMPLETED"
                ).done
            except TimeoutError:
                done = set()
            if note is not None and time.monotonic() - checked > 1.0:
                now, checked = set(client.nthreads()), time.monotonic()
                if workers - now:
                    note(
                        f"{len(workers - now)} Dask worker(s) left the cluster; their chunks "
                        "run again on the others"
                    )
                workers = now
            if not done:
                yield None
                continue
            finished = [f for f in done if f.status == "finished"]
            try:  # one round trip for every finished chunk
                values = dict(zip(finished, client.gather(finished), strict=True))
            except Exception:  # pragma: no cover - a result lost between status and fetch
                values = {}
            for f in done:
                t = inflight.pop(f)
                self._futures.remove(f)
                if f.status == "cancelled":  # the scheduler forgot it (a restart): again
                    queue.appendleft(t)
                elif f in values:
                    yield t, values[f], None
                else:
                    try:
                        item: Item = (t, f.result(), None)
                    except Exception as exc:  # the chunk raised, or KilledWorker
                        item = (t, None, _describe(exc))
                    yield item
                f.release()


def open_executor(scheduler: str | None, workers: int | None, timeout: float = 10.0) -> Any:
    """The executor of a sweep: Dask for ``scheduler``, else ``workers`` local processes.

    Guaranteed: never more local processes than the cores this process may use
    (:func:`bhq.engine.config.usable_cores`; a larger ``workers`` is clamped to them —
    ``bhq sweep --workers`` refuses it in its settings before any work) nor than the
    chunks of the sweep (:meth:`LocalPool.map`).

    Parameters
    ----------
    scheduler : str or None
        A Dask scheduler's address or ``local:N`` (:func:`parse_scheduler`).
    workers : int or None
        Local processes (``None`` / 0: the machine's cores; 1: this process).
    timeout : float
        Give up reaching the scheduler after this long (s).

    Returns
    -------
    InProcess, LocalPool or DaskExecutor
        A context manager whose ``map`` yields the chunks' items as they finish.

    Raises
    ------
    BhqError
        A negative ``workers``.
    """
    if scheduler:
        return DaskExecutor(scheduler, timeout)
    from bhq.engine.config import usable_cores

    if workers is not None and workers < 0:
        raise BhqError(f"workers must be >= 1, got {workers}")
    workers = min(workers or usable_cores(), usable_cores())
    return InProcess() if workers == 1 else LocalPool(workers)


def default_chunk(n: int, slots: int, limit: int = 2500) -> int:
    """Robots per chunk: n / slots, at most ``limit`` (a batch of fewer than a few hundred
    robots pays NumPy's per-call overhead on every step; see ``bench/bench_cluster.py``).

    Parameters
    ----------
    n : int
        Robots of the spec.
    slots : int
        Chunks the executor runs at once.
    limit : int
        The largest chunk.

    Returns
    -------
    int
        ⌈n / slots⌉, between 1 and ``limit``.
    """
    return max(1, min(limit, math.ceil(n / max(1, slots))))
