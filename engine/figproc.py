"""Figures off the critical path: a child process that imports Matplotlib while the run
computes, then renders the figures while the parent writes the data.

``bhq sim`` spends as long on its figures (Matplotlib's import and the rendering) as on
everything else together.  On a machine with a second core the two need not wait for each
other: :func:`start` forks a worker at the start of a command (Matplotlib's import then
overlaps the run), :meth:`FigureWorker.submit` hands it a rendering task — a module-level
function and its (picklable) arguments, e.g. ``bhq.engine.plots.render_plots(result)`` —
and :meth:`FigureWorker.collect` returns the PNG bytes.  What the figures show is exactly
what the same function renders in the parent: the worker calls it.

Where a worker cannot be had (one core, no ``fork``, ``BHQ_FIGURE_PROCESS=0``) or dies,
the task runs in the parent, so the figures are always written.
"""

from __future__ import annotations

import importlib
import os
import pickle
import queue
import signal
import sys
from typing import Any

__all__ = ["FigureWorker", "start"]


def _serve(tasks, results) -> None:  # pragma: no cover - runs in the child
    # The parent handles Ctrl-C and the errors; it stops this process with SIGTERM (the
    # default action: no handler inherited from the command's signal handling), and nothing
    # of this process reaches the terminal (a command's error stays one line).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
        os.dup2(devnull, 1)
    except OSError:
        pass
    try:
        # Import, and draw one small figure with text and a log axis: the font manager, the
        # Agg renderer and the tick machinery are then ready before the first task comes.
        import io

        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=(1, 1), dpi=20)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
        ax.semilogy([1.0, 2.0], [1.0, 10.0], label="x")
        ax.set_title("warm-up")
        ax.legend()
        fig.savefig(io.BytesIO(), format="png")
    except Exception:  # noqa: BLE001 - the task will report it
        pass
    while True:
        msg = tasks.get()
        if msg is None:
            return
        try:
            modname, fname, args = pickle.loads(msg)
            fn = getattr(importlib.import_module(modname), fname)
            out = (True, fn(*args))
        except BaseException as exc:  # noqa: BLE001 - sent back, the parent decides
            out = (False, f"{type(exc).__name__}: {exc}")
        results.put(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))


class FigureWorker:
    """One child process rendering tasks in the order they are submitted.

    Tasks and results travel by queues, whose feeder threads write the pipes: neither side
    ever blocks on a full pipe while the other is writing too (a task is large: a run's
    arrays; a result is the PNG bytes).
    """

    def __init__(self) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        self._tasks, self._results = ctx.Queue(), ctx.Queue()
        # A worker stopped while a task is still being written is no error of the command.
        self._tasks._ignore_epipe = True  # type: ignore[attr-defined]
        self._proc = ctx.Process(target=_serve, args=(self._tasks, self._results), daemon=True)
        self._proc.start()
        self._pending: list[tuple[Any, tuple]] = []

    def submit(self, fn: Any, *args: Any) -> int:
        """Queue ``fn(*args)`` (``fn`` a module-level function); returns a ticket."""
        task = (fn, args)
        try:
            data = pickle.dumps((fn.__module__, fn.__name__, args), pickle.HIGHEST_PROTOCOL)
            self._tasks.put(data)
            self._pending.append(task)
        except Exception:  # noqa: BLE001 - not picklable or the worker is gone: run here
            self._pending.append((None, task))
        return len(self._pending) - 1

    def collect(self) -> list[Any]:
        """The results of every submitted task, in order (a failed one is rerun here, so
        that its error, if any, is the parent's own)."""
        out = []
        for task in self._pending:
            if task[0] is None:
                fn, args = task[1]
                out.append(fn(*args))
                continue
            fn, args = task
            ok, value = False, "the figure process ended"
            while True:
                try:
                    ok, value = pickle.loads(self._results.get(timeout=1.0))
                    break
                except queue.Empty:
                    if not self._proc.is_alive():
                        break
                except (EOFError, OSError, pickle.UnpicklingError):
                    break
            out.append(value if ok else fn(*args))
        self._pending = []
        return out

    def close(self) -> None:
        """Stop the worker now (it has no side effects; pending tasks are dropped)."""
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join(timeout=1.0)
        for q in (self._tasks, self._results):
            q.close()
            q.cancel_join_thread()


class _Inline:
    """The same interface, rendering in the parent (no second core or no fork)."""

    def __init__(self) -> None:
        self._pending: list[tuple[Any, tuple]] = []

    def submit(self, fn: Any, *args: Any) -> int:
        self._pending.append((fn, args))
        return len(self._pending) - 1

    def collect(self) -> list[Any]:
        out = [fn(*args) for fn, args in self._pending]
        self._pending = []
        return out

    def close(self) -> None:
        pass


def start() -> FigureWorker | _Inline:
    """A figure worker, or the inline fallback (one core, no fork, ``BHQ_FIGURE_PROCESS=0``)."""
    if os.environ.get("BHQ_FIGURE_PROCESS", "1") == "0" or (os.cpu_count() or 1) < 2:
        return _Inline()
    if sys.platform == "win32":  # pragma: no cover
        return _Inline()
    try:
        return FigureWorker()
    except (OSError, ValueError):  # pragma: no cover - no fork here
        return _Inline()
