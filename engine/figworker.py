"""Figures drawn by a forked helper process while the run is still being computed.

Importing Matplotlib and drawing the figures is most of what ``bhq sim`` costs after
NumPy and SciPy are loaded.  :class:`FigureWorker` forks, before NumPy is imported, a
child that imports Matplotlib and warms its font cache at once, on the second core,
while the parent imports SciPy and integrates; the parent then hands it the figures'
plain data (:func:`bhq.engine.plots.figure_data`, pickled through a pipe) and gets PNG
bytes back.  ``bhq paper`` hands it each figure as soon as that figure's runs are done,
so that drawing overlaps the remaining runs.

The child never writes a file, never prints and ignores SIGINT: it is ended by its
parent (killed in :meth:`FigureWorker.close`, which every command reaches through
``finally``), and it dies with its parent however the parent dies (Linux's
``PR_SET_PDEATHSIG``; elsewhere it ends when the parent's end of the pipe closes).  For
the figures of a run it forks a second drawer for the job, so that the two cores draw at
once; that one dies with it likewise.  If the child fails for any reason the figures are drawn in the
parent instead (:meth:`FigureWorker.result` falls back), so a figure is never lost.

Where ``os.fork`` is missing (or on macOS, where forking a process that may have
loaded system frameworks is unsafe) no child is started and everything is drawn in
the calling process.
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
    """Whether a figure child can be forked here."""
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


def _draw(kind: str, data: Any, split: bool = False) -> dict[str, bytes]:
    """Draw one job: ``run`` (the figures of a run) or ``paper`` (one paper figure).

    ``split`` (in the figure child only): the figures of a run are shared with a second
    process forked from this one for the job (Matplotlib is loaded and warm here, so the
    fork costs a few milliseconds), each drawing about half: the two cores draw at once.
    """
    if kind == "run":
        from .plots import figure_names, render_run

        names = figure_names(data)
        if split and len(names) > 1:
            return _render_split(data, names)
        return render_run(data)
    if kind == "paper":
        from .paper import render_figure

        return render_figure(data)
    raise ValueError(f"unknown figure job {kind!r}")


def _die_with_parent() -> None:  # pragma: no cover (runs in a fork)
    """Linux: be killed when the parent dies (however it dies); elsewhere: nothing."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001  (the pipe's end-of-file still ends the child)
        pass
    if os.getppid() == 1:  # the parent died before the call above
        os._exit(0)


def _render_split(data: Any, names: list[str]) -> dict[str, bytes]:  # pragma: no cover
    from .plots import render_run

    theirs, mine = names[0::2], names[1::2]
    r, w = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        os.close(r)
        os.close(w)
        return render_run(data, names)
    if pid == 0:
        try:
            _die_with_parent()
            os.close(r)
            _send(w, render_run(data, theirs))
        finally:
            os._exit(0)
    os.close(w)
    out = render_run(data, mine)
    try:
        got = _recv(r)
    finally:
        os.close(r)
        os.waitpid(pid, 0)
    out.update(got if got is not None else render_run(data, theirs))
    return {n: out[n] for n in names}


def _child(jobs: int, results: int) -> None:  # pragma: no cover (runs in the fork)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        _die_with_parent()
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        import queue
        import threading
        import warnings

        warnings.simplefilter("ignore")
        # A reader thread drains the job pipe at once, so the parent never blocks on
        # handing over a job, even while this process draws or waits to send a result.
        q: queue.Queue = queue.Queue()

        def reader() -> None:
            while True:
                try:
                    job = _recv(jobs)
                except Exception:  # noqa: BLE001  (a broken pipe: the parent is gone)
                    job = None
                q.put(job)
                if job is None:
                    return

        threading.Thread(target=reader, daemon=True).start()
        from . import plots

        plots.warm_up()
        while True:
            job = q.get()
            if job is None:
                break
            key, kind, data = job
            try:
                out: Any = ("ok", _draw(kind, data, split=True))
            except BaseException as exc:  # noqa: BLE001  (reported to the parent, which redraws)
                out = ("error", f"{type(exc).__name__}: {exc}")
            _send(results, (key, out))
    finally:
        os._exit(0)


class FigureWorker:
    """A forked figure-drawing process (or, where none can be forked, this process).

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
        """Queue a job; drawn in the child if there is one (else at :meth:`result`)."""
        self._pending[key] = (kind, data)
        if self.pid is not None:
            try:
                _send(self._jobs, (key, kind, data))
            except OSError:  # the child is gone: draw here later
                self._stop()

    def result(self, key: str, fallback: Callable[[], dict[str, bytes]] | None = None):
        """The PNGs of job ``key`` (drawn here if the child failed or there is none)."""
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
        """End the child (at once: it holds nothing worth waiting for)."""
        self._stop()
