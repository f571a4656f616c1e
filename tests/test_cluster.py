"""`bhq sweep` beyond one process pool: a Dask cluster (--scheduler), chunks streamed to a
resumable work folder (--resume), faults (a killed worker, a chunk that raises), interrupts,
bad input.  Tests that need Dask are skipped cleanly when `distributed` is not installed.

Every sweep is small (200 robots per controller, t_end 1 s, chunks of 20 robots so that a
sweep is still running when it is interrupted or loses a worker).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bhq.engine.config import SimConfig, merge
from bhq.engine.sweep.memory import render_sweep, run_sweep
from bhq.engine.sweep.specs import build_specs
from bhq.engine.sweep.step import plan
from bhq.engine.sweep.store import sweep_to_folder
from bhq.engine.sweep.workfolder import WorkFolder
from tests.conftest import ROOT, error_lines, run_bhq

#: The sweep of these tests, as settings and as `bhq sweep` options.
SETTINGS = {
    "path": "circle", "model": "paper", "controller": "pd,smc", "n": 200, "t_end": 1.0,
    "vary": ("m=2:0.2",), "disturbance_amplitude": "0:5", "seed": 3,
}  # fmt: skip
ARGS = [
    "--path", "circle", "--model", "paper", "--controller", "pd,smc", "--n", "200",
    "--t-end", "1", "--vary", "m=2:0.2", "--disturbance-amplitude", "0:5", "--seed", "3",
    "--chunk-size", "20", "--no-plot",
]  # fmt: skip


def _specs(**kw):
    cfg = merge(SimConfig(), {**SETTINGS, **kw})
    return build_specs(cfg, tuple(cfg.controller.split(",")))


@pytest.fixture(scope="module")
def planned():
    return [plan(s) for s in _specs()]


@pytest.fixture(scope="module")
def reference(planned, tmp_path_factory) -> bytes:
    """runs.csv of the sweep in this process (one chunk of 200 per controller)."""
    out = tmp_path_factory.mktemp("ref") / "ref"
    sweep_to_folder(planned, out, workers=1, plot=False, plan=lambda s: s)
    return (out / "runs.csv").read_bytes()


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
    ) as c, distributed.Client(c) as client:  # fmt: skip
        yield c, client


def _sweep(tmp_path: Path, *extra: str, name: str = "out") -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONHASHSEED"}
    env["MPLBACKEND"] = "Agg"
    (tmp_path / "tmp").mkdir(exist_ok=True)
    env["TMPDIR"] = str(tmp_path / "tmp")  # where a local cluster keeps its scratch files
    return subprocess.Popen(
        [sys.executable, "-m", "bhq.cli.app", "sweep", *ARGS, "--out", str(tmp_path / name), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env,
    )  # fmt: skip


def _wait_for_chunks(tmp_path: Path, k: int, proc: subprocess.Popen, name: str = "out") -> None:
    work = tmp_path / f".{name}.work"
    t0 = time.monotonic()
    while len(list(work.glob("*.npz"))) < k:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 120, "the sweep wrote no chunk in 120 s"
        time.sleep(0.02)


def _descendants(pid: int) -> list[int]:
    psutil = pytest.importorskip("psutil")
    return [p.pid for p in psutil.Process(pid).children(recursive=True)]


def _alive(pids: list[int]) -> list[int]:
    psutil = pytest.importorskip("psutil")
    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    return out


def _no_temporaries(tmp_path: Path) -> None:
    left = [p.name for p in tmp_path.iterdir() if ".tmp" in p.name or ".old-" in p.name]
    if (tmp_path / "tmp").exists():
        left += [p.name for p in (tmp_path / "tmp").iterdir()]
    assert not left
    work = tmp_path / ".out.work"
    if work.exists():
        assert not list(work.glob(".*.tmp"))


# -- the same runs.csv whichever executor ------------------------------------------------
@pytest.mark.slow
def test_local_cluster_gives_the_local_pools_runs_csv_byte_for_byte(
    planned, reference, cluster, tmp_path
):
    """200 robots of PD and of SMC on a LocalCluster of 2 worker processes, on the local pool
    and in this process with other chunkings: one runs.csv, one summary.json.  The workers
    never import SymPy (the model travels by name)."""
    c, client = cluster
    outs = {}
    for name, kw in {
        "pool": {"workers": 2},
        "cluster": {"scheduler": c.scheduler_address, "chunk_size": 30},
        "inproc": {"workers": 1, "chunk_size": 45},
    }.items():
        sweep_to_folder(planned, tmp_path / name, plot=False, plan=lambda s: s, **kw)
        outs[name] = {f: (tmp_path / name / f).read_bytes() for f in ("runs.csv", "summary.json")}
    assert outs["pool"]["runs.csv"] == reference
    assert outs["cluster"] == outs["pool"] == outs["inproc"]
    assert len(reference.decode().splitlines()) == 1 + 400
    assert not any(client.run(lambda: "sympy" in sys.modules).values())
    # The in-memory API gives the same bytes as the streamed folder.
    recs = run_sweep(planned, scheduler=c.scheduler_address)
    assert render_sweep(recs, planned, plot=False)["runs.csv"] == reference


def test_equality_is_not_vacuous(planned, reference, tmp_path):
    """Companion: another seed gives another runs.csv (the comparison above can fail)."""
    other = [plan(s) for s in _specs(seed=4)]
    sweep_to_folder(other, tmp_path / "o", workers=1, plot=False, plan=lambda s: s)
    assert (tmp_path / "o" / "runs.csv").read_bytes() != reference


def test_user_model_runs_on_the_cluster_without_sympy(aniso_file, cluster, tmp_path):
    """A model file outside the repository: the chunks carry the generated module's source,
    the workers exec it (no SymPy, no file) and agree with this process byte for byte."""
    c, client = cluster
    cfg = merge(SimConfig(), {"path": "circle", "model": str(aniso_file), "n": 12,
                              "t_end": 0.5, "vary": ("m=2:0.1",)})  # fmt: skip
    specs = [plan(s) for s in build_specs(cfg, ("pd",))]
    assert specs[0].model_text is not None
    a = render_sweep(run_sweep(specs, workers=1), specs, plot=False)["runs.csv"]
    b = render_sweep(run_sweep(specs, scheduler=c.scheduler_address, chunk_size=5), specs,
                     plot=False)["runs.csv"]  # fmt: skip
    assert a == b
    assert not any(client.run(lambda: "sympy" in sys.modules).values())


# -- faults -------------------------------------------------------------------------------
@pytest.mark.slow
def test_killed_worker_loses_nothing(reference, tmp_path):
    """SIGKILL to one of the two worker processes of `--scheduler local:2` mid-sweep: its
    chunks run again on the other (and the restarted) worker; runs.csv is the reference."""
    pytest.importorskip("distributed")
    psutil = pytest.importorskip("psutil")
    # NumPy backend: its chunks take long enough that the killed worker has one in flight
    # (compiled, the sweep can finish first); runs.csv is the same bytes on either backend.
    proc = _sweep(tmp_path, "--scheduler", "local:2", "--backend", "numpy")
    _wait_for_chunks(tmp_path, 2, proc)
    workers = [
        p for p in psutil.Process(proc.pid).children()
        if "resource_tracker" not in " ".join(p.cmdline())
    ]  # fmt: skip
    assert len(workers) == 2
    workers[0].kill()
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert "left the cluster; their chunks run again" in err
    assert (tmp_path / "out" / "runs.csv").read_bytes() == reference
    assert not (tmp_path / ".out.work").exists()


def _die_once(marker: str):
    """A run_chunk that kills its own worker process the first time it runs robot 40
    (every time, for a marker named ``always``)."""
    from bhq.engine.sweep import chunks as sweep

    real = sweep.run_chunk

    def run_chunk(spec, indices):
        idx = list(indices)
        if 40 in idx and not os.path.exists(marker):
            Path(marker).touch()
            os.kill(os.getpid(), signal.SIGKILL)
        if 40 in idx and marker.endswith("always"):
            os.kill(os.getpid(), signal.SIGKILL)
        return real(spec, indices)

    return run_chunk


def test_local_pool_replaces_a_dead_worker(planned, reference, tmp_path, monkeypatch):
    """The local pool: a worker process that dies takes no chunk with it; a chunk that kills
    its worker every time is given up after 3 attempts and marked error, the rest kept."""
    from bhq.engine.sweep import chunks as sweep

    notes = []
    monkeypatch.setattr(sweep, "run_chunk", _die_once(str(tmp_path / "once")))
    sweep_to_folder(planned, tmp_path / "a", workers=2, chunk_size=50, plot=False,
                    plan=lambda s: s, note=notes.append)  # fmt: skip
    assert (tmp_path / "a" / "runs.csv").read_bytes() == reference
    assert any("worker process died" in n for n in notes)

    monkeypatch.setattr(sweep, "run_chunk", _die_once(str(tmp_path / "always")))
    res = sweep_to_folder(planned, tmp_path / "b", workers=2, chunk_size=50, plot=False,
                          plan=lambda s: s, note=notes.append)  # fmt: skip
    assert [e["robots"] for e in res.errors] == [[0, 50], [0, 50]]  # pd and smc
    assert "died 3 times" in res.errors[0]["error"]
    _compare_with_errors(tmp_path / "b" / "runs.csv", reference, range(0, 50))


def test_local_pool_survives_a_pool_that_broke_between_two_submissions(
    planned, reference, tmp_path, monkeypatch
):
    """A worker can die after the pool was last waited on and before the next chunk is
    submitted: that submission raises BrokenProcessPool.  The chunk goes back to the queue,
    the pool is replaced as for any dead worker, and runs.csv is the reference."""
    import concurrent.futures as cf

    from bhq.engine.sweep import executors

    real_start = executors.LocalPool._start
    calls = {"submit": 0, "raised": 0}

    class BreaksOnce:
        def __init__(self, pool):
            self._pool = pool

        def submit(self, *a, **kw):
            calls["submit"] += 1
            if calls["submit"] == 3 and not calls["raised"]:
                calls["raised"] += 1
                raise cf.process.BrokenProcessPool("a worker died")
            return self._pool.submit(*a, **kw)

        def __getattr__(self, name):
            return getattr(self._pool, name)

    def start(self):
        pool = real_start(self)
        self._pool = BreaksOnce(pool)
        return self._pool

    monkeypatch.setattr(executors.LocalPool, "_start", start)
    notes = []
    sweep_to_folder(planned, tmp_path / "a", workers=2, chunk_size=50, plot=False,
                    plan=lambda s: s, note=notes.append)  # fmt: skip
    assert calls["raised"] == 1
    assert (tmp_path / "a" / "runs.csv").read_bytes() == reference
    assert any("worker process died" in n for n in notes)


def _compare_with_errors(path: Path, reference: bytes, bad: range) -> None:
    got = path.read_bytes().decode().splitlines()
    ref = reference.decode().splitlines()
    assert got[0] == ref[0] and len(got) == len(ref)
    status = ref[0].split(",").index("status")
    for g, r in zip(got[1:], ref[1:], strict=True):
        i = int(r.split(",")[0])
        if i in bad:
            f, fr = g.split(","), r.split(",")
            assert f[status] == "error" and f[-1] == "false"
            assert f[status - 5 : status] == [""] * 5  # no result
            assert f[: status - 5] == fr[: status - 5]  # the sampled values are kept
        else:
            assert g == r


def _raise_on_robot_5():
    from bhq.engine.sweep import chunks as sweep

    real = sweep.run_chunk

    def run_chunk(spec, indices):
        if 5 in list(indices):
            raise FloatingPointError("injected fault")
        return real(spec, indices)

    sweep.run_chunk = run_chunk


@pytest.mark.parametrize("where", ["inproc", "pool", "cluster"])
def test_chunk_that_raises_is_reported_and_the_sweep_goes_on(
    where, planned, reference, tmp_path, monkeypatch, request
):
    from bhq.engine.sweep import chunks as sweep

    kw: dict = {"chunk_size": 50}
    if where == "cluster":
        c, client = request.getfixturevalue("cluster")
        client.run(_raise_on_robot_5)
        kw["scheduler"] = c.scheduler_address
    else:
        monkeypatch.setattr(sweep, "run_chunk", sweep.run_chunk)
        _raise_on_robot_5()
        kw["workers"] = 1 if where == "inproc" else 2
    notes = []
    try:
        res = sweep_to_folder(planned, tmp_path / "o", plot=True, plan=lambda s: s,
                              note=notes.append, **kw)  # fmt: skip
    finally:
        if where == "cluster":
            client.restart()  # fresh workers for the other tests
    assert [(e["controller"], e["robots"]) for e in res.errors] == [
        ("pd", [0, 50]),
        ("smc", [0, 50]),
    ]
    assert all("FloatingPointError: injected fault" in e["error"] for e in res.errors)
    assert sum("robots 0-49 failed (FloatingPointError: injected fault)" in n for n in notes) == 2
    _compare_with_errors(tmp_path / "o" / "runs.csv", reference, range(0, 50))
    summ = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summ["controllers"]["pd"]["status_counts"]["error"] == 50
    assert summ["errors"] == res.errors


# -- interrupt and resume -----------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("executor", [["--workers", "2"], ["--scheduler", "local:2"]])
def test_interrupted_sweep_resumes_to_the_same_runs_csv(executor, reference, tmp_path):
    """Ctrl-C (SIGINT) mid-sweep: exit 130, one line saying what is kept; the work folder
    holds the finished chunks and no temporary file, no output folder exists.  The same
    command with --resume runs only the rest and ends with the uninterrupted runs.csv."""
    if "--scheduler" in executor:
        pytest.importorskip("distributed")
    proc = _sweep(tmp_path, *executor)
    _wait_for_chunks(tmp_path, 3, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130
    lines = error_lines(err)
    assert len(lines) == 1 and "interrupted by SIGINT" in lines[0] and "--resume" in lines[0]
    assert not (tmp_path / "out").exists()
    _no_temporaries(tmp_path)
    kept = len(list((tmp_path / ".out.work").glob("*.npz")))
    assert kept >= 3

    proc = _sweep(tmp_path, *executor, "--resume")
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert f"resuming: {20 * kept} of 400 robots are on disk" in err
    assert (tmp_path / "out" / "runs.csv").read_bytes() == reference
    assert not (tmp_path / ".out.work").exists()
    _no_temporaries(tmp_path)


@pytest.mark.parametrize("executor", [["--workers", "2"], ["--scheduler", "local:2"]])
def test_sigterm_ends_the_sweep_and_every_child_within_2_s(executor, tmp_path):
    if "--scheduler" in executor:
        pytest.importorskip("distributed")
    proc = _sweep(tmp_path, *executor)
    _wait_for_chunks(tmp_path, 1, proc)
    children = _descendants(proc.pid)
    assert children
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    took = time.monotonic() - t0
    assert proc.returncode == 143 and took < 2.0, (took, err)
    deadline = t0 + 2.0
    while _alive(children) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(children)
    lines = error_lines(err)
    assert len(lines) == 1 and "interrupted by SIGTERM" in lines[0]
    _no_temporaries(tmp_path)
    assert not list((tmp_path / "tmp").iterdir())  # the cluster's scratch folder is gone


# -- bad input ----------------------------------------------------------------------------
def test_unreachable_scheduler_is_one_line_within_the_timeout(tmp_path):
    pytest.importorskip("distributed")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    r = run_bhq("sweep", *ARGS, "--out", str(tmp_path / "out"), "--scheduler",
                f"tcp://127.0.0.1:{port}", "--scheduler-timeout", "1")  # fmt: skip
    took = time.monotonic() - t0
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert (
        len(lines) == 1
        and f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port} within 1 s" in lines[0]
    )
    assert took < 1 + 10  # the timeout plus the command's start-up
    assert list(tmp_path.iterdir()) == []


def test_scheduler_without_dask_says_what_to_install(tmp_path):
    """`distributed` made unimportable: --scheduler is one line naming the extra; the local
    pool still works."""
    shadow = tmp_path / "shadow" / "distributed"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ImportError('not installed')\n")
    env = {"PYTHONPATH": str(tmp_path / "shadow")}
    r = run_bhq("sweep", *ARGS, "--n", "4", "--out", str(tmp_path / "o"), "--scheduler", "local:2", env=env)  # fmt: skip
    assert r.returncode == 2
    assert (
        r.stderr.strip()
        == "bhq: error: --scheduler needs Dask distributed: pip install 'bhq[cluster]'"
    )
    assert not (tmp_path / "o").exists()
    r = run_bhq("sweep", *ARGS, "--n", "4", "--controller", "pd", "--out", str(tmp_path / "o"), env=env)  # fmt: skip
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("bad", ["local:0", "local:two", "nowhere"])
def test_malformed_scheduler_is_one_line(bad, tmp_path):
    r = run_bhq("sweep", *ARGS, "--out", str(tmp_path / "o"), "--scheduler", bad)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "--scheduler" in r.stderr and not (tmp_path / "o").exists()


def _snapshot(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_resume_with_other_arguments_is_refused(planned, tmp_path):
    """--resume on a work folder, or on a finished output folder, of another sweep: one
    line naming the first differing setting, exit 2, every file as it was."""
    specs = _specs()
    # An interrupted sweep: its work folder with one chunk.
    work = WorkFolder(tmp_path / "w")
    from bhq.engine.sweep.chunks import compute_chunk
    from bhq.engine.sweep.identity import identity
    from bhq.engine.sweep.workfolder import FORMAT

    work.create({"format": FORMAT, "identity": identity(specs), "planned": [
        {"controller": s.controller, "dt": s.dt, "dt_reach": s.dt_reach, "dt_info": s.dt_info}
        for s in planned]})  # fmt: skip
    work.write_chunk(0, compute_chunk(planned[0], 0, 10))
    work.unlock()
    sweep_to_folder(planned, tmp_path / "f", workers=1, plot=False, plan=lambda s: s)
    before = _snapshot(tmp_path)
    for out, what in (("w", "work folder"), ("f", "finished")):
        r = run_bhq("sweep", *ARGS, "--n", "300", "--out", str(tmp_path / out), "--resume")
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "holds another sweep: n = 200 there, 300 here" in lines[0], what
        r = run_bhq("sweep", *ARGS, "--vary", "I=6.67e-4:1e-4", "--out", str(tmp_path / out), "--resume")  # fmt: skip
        assert r.returncode == 2 and "vary = " in r.stderr, r.stderr
    assert _snapshot(tmp_path) == before
    # Companion: the same arguments are accepted (the finished folder: nothing to do).
    r = run_bhq("sweep", *ARGS, "--out", str(tmp_path / "f"), "--resume", "--workers", "1")
    assert r.returncode == 0 and "already holds this sweep" in r.stderr, r.stderr
    assert _snapshot(tmp_path) == before


def test_summary_statistics_are_streamed_exactly(planned, tmp_path):
    """summary.json of the streamed folder equals the in-memory summary of the
    same records (chunks of 33, two processes), and its quantiles are NumPy's on the whole column."""
    recs = run_sweep(planned, workers=1)
    mem = render_sweep(recs, planned, plot=False)
    sweep_to_folder(planned, tmp_path / "s", workers=2, chunk_size=33, plot=True, plan=lambda s: s)
    assert (tmp_path / "s" / "summary.json").read_bytes() == mem["summary.json"]
    summ = json.loads(mem["summary.json"])
    for c, d in summ["controllers"].items():
        ok = np.array(
            [r["final_abs_e_p"] for r in recs if r["controller"] == c and r["status"] == "ok"]
        )
        want = (
            {str(q): float(np.quantile(ok, q)) for q in (0.05, 0.25, 0.5, 0.75, 0.95)}
            if ok.size
            else None
        )
        assert d["final_abs_e_p_quantiles_ok"] == want
    assert {p.name for p in (tmp_path / "s").iterdir()} == {
        ".bhq-output", "runs.csv", "summary.json", "success_vs_amplitude.png",
        "final_error_hist.png", "success_vs_parameters.png",
    }  # fmt: skip


def test_resume_reruns_failed_chunks_and_reuses_the_steps(
    planned, reference, tmp_path, monkeypatch
):
    """In this process: a sweep whose chunk 0-49 raises is interrupted after 4 chunks; the
    work folder keeps the failed chunk (status error) and the planned steps.  --resume
    without the fault runs the failed chunk again and the missing ones, without a second
    step check, and ends with the reference runs.csv."""
    from bhq.engine.sweep import chunks as sweep

    monkeypatch.setattr(sweep, "run_chunk", sweep.run_chunk)
    _raise_on_robot_5()
    done = []

    def progress(total, already):
        def add(k):
            done.append(k)
            if sum(done) >= 200:
                raise KeyboardInterrupt

        return add

    with pytest.raises(KeyboardInterrupt, match="200 of 400 robots are kept"):
        sweep_to_folder(planned, tmp_path / "out", workers=1, chunk_size=50, plot=False,
                        plan=lambda s: s, progress=progress)  # fmt: skip
    work = WorkFolder(tmp_path / "out")
    assert [f[:3] for f in work.failed()] == [(0, 0, 50)]
    monkeypatch.undo()

    def no_plan(s):
        raise AssertionError("the step check ran again")

    notes = []
    res = sweep_to_folder(_specs(), tmp_path / "out", resume=True, workers=1, chunk_size=50,
                          plot=False, plan=no_plan, note=notes.append)  # fmt: skip
    assert (res.computed, res.reused, res.errors) == (250, 150, [])
    assert "resuming: 150 of 400 robots are on disk" in notes[0]
    assert (tmp_path / "out" / "runs.csv").read_bytes() == reference
    assert not work.path.exists()
