"""Figures drawn by forked helper processes while the run is still being computed.

Importing Matplotlib and drawing the figures is most of what ``bhq sim`` costs after
NumPy and SciPy are loaded.  :class:`FigureWorker` forks, before NumPy is imported, a
child that imports Matplotlib and warms its font cache at once, on the second core,
while the parent imports NumPy and SciPy and integrates.  The parent then hands
it jobs — one figure each, as plain data (:func:`bhq.engine.figures.data.figure_data`,
:func:`bhq.engine.paper.figure_data`; pickled through a pipe) — and gets PNG bytes back.  ``bhq sim`` hands over every figure of the
run at once; ``bhq paper`` each figure as soon as that figure's runs are done, so that
drawing overlaps the remaining runs.

Two drawers
-----------
Once warm, the child forks a second drawer (a copy with Matplotlib loaded: a few
milliseconds).  The child dispatches: a job goes to the second drawer when it is idle
and is drawn by the child itself otherwise, so that both cores draw once the parent
waits.  Results come back to the parent through the child alone.

Ending
------
The drawers never write a file, never print and ignore SIGINT.  The parent kills the
child in :meth:`FigureWorker.close` (every command reaches it through ``finally``); each
drawer dies with its parent however that one dies (Linux's ``PR_SET_PDEATHSIG``;
elsewhere the end-of-file of its pipe ends it).  If the child fails for any reason the
figures are drawn in the parent instead (:meth:`FigureWorker.result` falls back), so a
figure is never lost.

Where ``os.fork`` is missing (or on macOS, where forking a process that may have loaded
system frameworks is unsafe), or ``BHQ_NO_FORK`` is set, no child is started and
everything is drawn in the calling process.
"""

from __future__ import annotations

import os
import pickle
import signal
import struct
import sys
from collections.abc import Callable
from typing import Any

__all__ = ["FigureWorker", "usable"]

_HEADER = struct.Struct("!Q")


def usable() -> bool:
    """Whether a figure child can be forked here.

    Returns
    -------
    bool
        ``os.fork`` exists, this is not macOS and ``BHQ_NO_FORK`` is not set.
    """
    return hasattr(os, "fork") and sys.platform != "darwin" and not os.environ.get("BHQ_NO_FORK")


def _send(fd: int, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _recv(fd: int) -> Any:
    head = _read_exact(fd, _HEADER.size)
    if head is None:
        return None
    (n,) = _HEADER.unpack(head)
    data = _read_exact(fd, n)
    return None if data is None else pickle.loads(data)


def _read_exact(fd: int, n: int) -> bytes | None:
    chunks = []
    while n:
        b = os.read(fd, min(n, 1 << 20))
        if not b:
            return None
        chunks.append(b)
        n -= len(b)
    return b"".join(chunks)


def _draw(kind: str, data: Any) -> dict[str, bytes]:
    """Draw one job: ``run`` (``(figure_data, names)``: figures of a run) or ``paper``
    (one paper figure's data)."""
    if kind == "run":
        from bhq.engine.figures.run import render_run

        d, names = data
        return render_run(d, names)
    if kind == "paper":
        from bhq.engine.figures.paper import render_figure

        return render_figure(data)
    raise ValueError(f"unknown figure job {kind!r}")


def _attempt(kind: str, data: Any) -> tuple[str, Any]:
    try:
        return ("ok", _draw(kind, data))
    except BaseException as exc:  # noqa: BLE001  (reported to the parent, which redraws)
        return ("error", f"{type(exc).__name__}: {exc}")


def _die_with_parent() -> None:  # pragma: no cover (runs in a fork)
    """Linux: be killed when the parent dies (however it dies); elsewhere: nothing."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001  (the pipe's end-of-file still ends the drawer)
        pass
    if os.getppid() == 1:  # the parent died before the call above
        os._exit(0)


def _quiet() -> None:  # pragma: no cover (runs in a fork)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent()
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    import warnings

    warnings.simplefilter("ignore")


def _second(jobs: int, results: int) -> None:  # pragma: no cover (runs in a fork)
    """The second drawer: one job at a time from the child, each result back to it."""
    try:
        _die_with_parent()
        while True:
            job = _recv(jobs)
            if job is None:
                break
            key, kind, data = job
            _send(results, (key, _attempt(kind, data)))
    finally:
        os._exit(0)


def _fork_second() -> tuple[int, int, int] | None:  # pragma: no cover (runs in a fork)
    jr, jw = os.pipe()
    rr, rw = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        for fd in (jr, jw, rr, rw):
            os.close(fd)
        return None
    if pid == 0:
        os.close(jw)
        os.close(rr)
        _second(jr, rw)
    os.close(jr)
    os.close(rw)
    return pid, jw, rr


def _child(jobs: int, results: int) -> None:  # pragma: no cover (runs in the fork)
    try:
        _quiet()
        import queue
        import threading

        from bhq.engine.figures import paper, run  # noqa: F401  (imported before the jobs come)
        from bhq.engine.figures.kit import warm_up

        warm_up()
        second = _fork_second()  # before any thread is started here
        # Reader threads drain the parent's job pipe and the second drawer's results at
        # once, so that neither side ever blocks on handing something over.
        q: queue.Queue = queue.Queue()

        def pump(fd: int, tag: str) -> None:
            while True:
                try:
                    item = _recv(fd)
                except Exception:  # noqa: BLE001  (a broken pipe: the other side is gone)
                    item = None
                q.put((tag, item))
                if item is None:
                    return

        threading.Thread(target=pump, args=(jobs, "job"), daemon=True).start()
        if second is not None:
            threading.Thread(target=pump, args=(second[2], "done"), daemon=True).start()
        # Results go back through a sender thread: a pipe holds 64 KiB, less than one PNG,
        # and the parent reads only when it wants a figure (bhq paper: after its runs), so
        # a drawer writing directly would wait there instead of drawing the next figure.
        outbox: queue.Queue = queue.Queue()

        def sender() -> None:
            while (item := outbox.get()) is not None:
                _send(results, item)

        mailer = threading.Thread(target=sender, daemon=True)
        mailer.start()
        try:
            _dispatch(q, second, outbox.put)
        finally:
            outbox.put(None)
            mailer.join()
    finally:
        os._exit(0)


def _dispatch(
    q: Any, second: tuple[int, int, int] | None, reply: Callable
) -> None:  # pragma: no cover
    """The child's loop: each job to the second drawer when it is idle, else drawn here;
    every result to ``reply``."""
    lent: tuple | None = None  # the job the second drawer has
    eof = False
    while not (eof and lent is None):
        tag, item = q.get()
        if tag == "done":
            if item is None:  # the second drawer is gone: draw its job here
                second = None
                if lent is not None:
                    key, kind, data = lent
                    reply((key, _attempt(kind, data)))
            else:
                reply(item)
            lent = None
        elif item is None:
            eof = True
        elif second is not None and lent is None:
            lent = item
            try:
                _send(second[1], item)
            except OSError:
                second, lent = None, None
                key, kind, data = item
                reply((key, _attempt(kind, data)))
        else:
            key, kind, data = item
            reply((key, _attempt(kind, data)))


class FigureWorker:
    """Forked figure-drawing processes (or, where none can be forked, this process).

    Use as a context manager; :meth:`submit` a job, :meth:`result` to get its PNGs.
    """

    def __init__(self, enabled: bool = True) -> None:
        self.pid: int | None = None
        self._jobs = self._results = -1
        self._pending: dict[str, tuple[str, Any]] = {}
        self._done: dict[str, dict[str, bytes]] = {}
        if enabled and usable():
            self._start()

    def _start(self) -> None:
        # Before NumPy is imported here: a child forked after NumPy has loaded OpenBLAS
        # (and started its thread pool) draws ten times slower (measured: 0.9 s a figure
        # against 0.1 s), so the child imports NumPy itself.
        jr, jw = os.pipe()
        rr, rw = os.pipe()
        try:
            pid = os.fork()
        except OSError:
            for fd in (jr, jw, rr, rw):
                os.close(fd)
            return
        if pid == 0:  # pragma: no cover (the child)
            os.close(jw)
            os.close(rr)
            _child(jr, rw)
        os.close(jr)
        os.close(rw)
        self.pid, self._jobs, self._results = pid, jw, rr

    def __enter__(self) -> FigureWorker:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def forked(self) -> bool:
        return self.pid is not None

    def submit(self, key: str, kind: str, data: Any) -> None:
        """Queue a job; drawn by the drawers if there are any (else at :meth:`result`)."""
        self._pending[key] = (kind, data)
        if self.pid is not None:
            try:
                _send(self._jobs, (key, kind, data))
            except OSError:  # the child is gone: draw here later
                self._stop()

    def result(self, key: str, fallback: Callable[[], dict[str, bytes]] | None = None):
        """The PNGs of job ``key`` (drawn here if the drawers failed or there are none)."""
        while key not in self._done and self.pid is not None:
            try:
                got = _recv(self._results)
            except OSError:
                got = None
            if got is None:
                self._stop()
                break
            k, (state, value) = got
            if state == "ok":
                self._done[k] = value
            else:  # drawn here instead (the drawer said why it failed)
                self._done[k] = _draw(*self._pending[k])
        if key in self._done:
            self._pending.pop(key, None)
            return self._done.pop(key)
        kind, data = self._pending.pop(key)
        return fallback() if fallback is not None else _draw(kind, data)

    def _stop(self) -> None:
        if self.pid is None:
            return
        for fd in (self._jobs, self._results):
            try:
                os.close(fd)
            except OSError:
                pass
        try:
            os.kill(self.pid, signal.SIGKILL)
        except OSError:
            pass
        try:
            os.waitpid(self.pid, 0)
        except OSError:
            pass
        self.pid = None

    def close(self) -> None:
        """End the drawers (at once: they hold nothing worth waiting for)."""
        self._stop()
