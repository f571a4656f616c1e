"""``make bench``: a sweep on a 2-worker Dask LocalCluster against the local process pool
(issue "Sweeps that outgrow one machine"), and the client's memory against n.

Rows
----
- The same 2,000-robot SMC sweep (model paper, circle, m and I varied, disturbance 0..10 N m,
  t_end 10 s, the default chunking: 1,000 robots per chunk) streamed to a folder by
  :func:`bhq.engine.sweep.store.sweep_to_folder` on the local pool (2 forked processes: the
  baseline, what ``bhq sweep`` does without ``--scheduler``) and on a LocalCluster of 2
  worker processes that is already running and has run one sweep before (a user's cluster);
  target: within 10 % of the pool.  The step check is done once beforehand and not timed.
  Best of 5, interleaved (other work on the machine slows both alike; the section
  gives the load average it started under).  The cluster's start
  and its first sweep (workers import bhq and build the loop) are given apart.
- Per-chunk overhead: 200 chunks of one robot over 0.01 s through each executor's ``map``
  with one worker, per chunk, minus the same chunks run in this process.
- The client's peak RSS (VmHWM) for n = 10⁵ and 10⁶ (PD, t_end 0.01 s, 2 local processes): each in
  a fresh process that is handed the planned sweep and only streams it (the executor,
  the chunk files, the assembly of runs.csv and summary.json); target: independent of n.
  And the whole ``bhq sweep`` command for the same n, whose step check's pilot selection
  samples all n robots at once (see the note on that row).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# The peak RSS of this process alone: VmHWM (getrusage's ru_maxrss would carry the parent's
# figure across fork + exec, and RUSAGE_CHILDREN would count the workers).
_HWM = "print([l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')][0])"
_MEASURE = (
    """
import pickle, sys
from bhq.engine.sweep.store import sweep_to_folder
specs = pickle.load(open(sys.argv[1], "rb"))
sweep_to_folder(specs, sys.argv[2], workers=2, plot=False, plan=lambda s: s)
"""
    + _HWM
)
_COMMAND = (
    """
import sys
from bhq.cli.app import main
assert main(sys.argv[1:]) == 0
"""
    + _HWM
)


def _specs(n: int, controller: str, t_end: float, **kw):
    from bhq.engine.config import SimConfig, merge
    from bhq.engine.sweep.specs import build_specs
    from bhq.engine.sweep.step import plan

    cfg = merge(SimConfig(), {"path": "circle", "model": "paper", "n": n, "t_end": t_end, **kw})
    return [plan(s) for s in build_specs(cfg, (controller,))]


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _rss(script: str, *args: str) -> float:
    env = dict(os.environ, MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True,
                       env=env, cwd=ROOT)  # fmt: skip
    if r.returncode != 0:
        raise RuntimeError(r.stderr.strip().splitlines()[-1])
    return int(r.stdout.splitlines()[-1]) / 1024  # kB


def _overhead(distributed) -> list[tuple[str, float, str, str]]:
    """Executor cost per chunk with one worker (so the machine's other load does not enter
    as a parallel speed-up): 200 one-robot chunks through ``map``, minus in this process."""
    from bhq.engine.sweep.chunks import compute_chunk
    from bhq.engine.sweep.executors import DaskExecutor, InProcess, LocalPool

    tiny = _specs(200, "pd", 0.01)
    tasks = [(0, i, i + 1) for i in range(200)]

    def per_chunk(ex) -> float:
        with ex:
            list(ex.map(compute_chunk, tiny, tasks[:4]))  # the worker's imports and loop
            t = time.perf_counter()
            n = sum(1 for item in ex.map(compute_chunk, tiny, tasks) if item is not None)
            assert n == len(tasks)
            return (time.perf_counter() - t) / len(tasks)

    base = min(per_chunk(InProcess()) for _ in range(3))
    pool = min(per_chunk(LocalPool(1)) for _ in range(3))
    dask = min(per_chunk(DaskExecutor("local:1")) for _ in range(3))
    return [
        ("per-chunk overhead, local pool (1 process, 200 chunks of 1 robot)", 1e3 * (pool - base),
         "ms", f"a one-robot chunk takes {1e3 * base:.1f} ms in this process"),
        ("per-chunk overhead, LocalCluster (1 worker, 200 chunks of 1 robot)", 1e3 * (dask - base),
         "ms", ""),
    ]  # fmt: skip


def bench_cluster() -> list[tuple[str, float, str, str]]:
    import distributed

    from bhq.engine.sweep.store import sweep_to_folder

    load = os.getloadavg()[0]
    rows = [("load average (1 min) at the start: other work on this machine", load, "", "")]
    vary = {"vary": ("m=2:0.2", "I=6.67e-4:1e-4"), "disturbance_amplitude": "0:10"}
    specs = _specs(2000, "smc", 10.0, **vary)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        t = time.perf_counter()
        cluster = distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
        )  # fmt: skip
        client = distributed.Client(cluster)
        t_start = time.perf_counter() - t
        try:
            addr = cluster.scheduler_address

            def run(name, **kw):
                return _timed(
                    lambda: sweep_to_folder(specs, d / name, plot=False, plan=lambda s: s, **kw)
                )

            cold = run("cold", scheduler=addr)
            pool, dask = [], []
            for _ in range(5):
                pool.append(run("pool", workers=2))
                dask.append(run("dask", scheduler=addr))
            same = (d / "pool" / "runs.csv").read_bytes() == (d / "dask" / "runs.csv").read_bytes()
            tp, td = min(pool), min(dask)
            robot_s = 2000 * 10.0
            rows += [
                ("sweep 2,000 robots (smc, t_end 10 s), local pool of 2 processes", tp, "s",
                 f"baseline; {robot_s / tp / 2:.0f} robot-s per s per core"),
                ("same sweep, running 2-worker LocalCluster", td, "s",
                 f"{100 * (td / tp - 1):+.1f} % vs pool (target ≤ +10 %); runs.csv "
                 f"{'identical' if same else 'DIFFERENT'}"),
                ("same sweep, the cluster's first sweep (workers import bhq)", cold, "s", ""),
                ("LocalCluster start (2 worker processes)", t_start, "s", "once per cluster"),
            ]  # fmt: skip

            over = _overhead(distributed)
            # One default chunk (1,000 robots) per worker: the pool's wall time is one chunk's.
            over[-1] = (
                *over[-1][:3],
                f"{over[-1][1] / 1e3 / tp:.2%} of a default chunk ({tp:.1f} s)",
            )
            rows += over
        finally:
            client.close()
            cluster.close()

        rss = {}
        for n in (100_000, 1_000_000):
            planned = _specs(n, "pd", 0.01, vary=("m=2:0.2",))
            p = d / f"specs-{n}.pkl"
            p.write_bytes(pickle.dumps(planned))
            t = time.perf_counter()
            rss[n] = _rss(_MEASURE, str(p), str(d / f"m{n}"))
            dt = time.perf_counter() - t
            rows.append((f"client peak RSS, streamed sweep n = {n:.0e} (pd, t_end 0.01 s)",
                         rss[n], "MiB", f"{dt:.1f} s wall"))  # fmt: skip
        rows[-1] = (*rows[-1][:3], rows[-1][3] + f"; {rss[10**6] / rss[10**5]:.2f}x the n = 1e5 "
                    "figure (target: independent of n)")  # fmt: skip
        for n in (100_000, 1_000_000):
            args = ["sweep", "--path", "circle", "--model", "paper", "--controller", "pd",
                    "--n", str(n), "--t-end", "0.01", "--vary", "m=2:0.2", "--no-plot",
                    "--workers", "2", "--out", str(d / f"c{n}")]  # fmt: skip
            mib = _rss(_COMMAND, *args)
            rows.append((f"client peak RSS, whole bhq sweep n = {n:.0e}", mib, "MiB",
                         "includes the step check's pilot selection, which samples all n"
                         if n == 10**6 else ""))  # fmt: skip
    return rows


if __name__ == "__main__":
    for row in bench_cluster():
        print(row)
