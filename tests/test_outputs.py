"""Outputs: trajectory.csv, metrics.json, figures (bhq.engine.run.outputs) and run folders
(bhq.engine.run.folders): one folder per run, replaced as a whole, with config.toml and command.txt;
unwritable folders; the progress bar."""

from __future__ import annotations

import importlib
import io
import json
import os
import types
from pathlib import Path

import numpy as np
import pytest

from bhq.engine.config import SimConfig, load_toml, merge, with_model_defaults
from bhq.engine.model.load import load_model
from bhq.engine.run.folders import (
    MARKER,
    RECORD_FILES,
    check_writable,
    default_run_dir,
    path_slug,
    write_folder,
    write_run,
)
from bhq.engine.run.outputs import csv_columns, render_csv, render_metrics
from bhq.engine.run.simulate import run_sim
from bhq.errors import BhqError

#: k = 3 1/s: the error decays to e^-9 of its start in 3 s, so a 3 s run converges (status ok).
RUN = {"path": "circle", "t_end": 3.0, "k": 3.0}

#: (model, controller) pairs: every controller and every model once.
RUNS = [("ball", "pd"), ("paper", "smc"), ("bhq1", "kinematic")]

METRIC_KEYS = (
    "final_abs_e_p",
    "rms_e_p",
    "t_1pct",
    "max_abs_tau",
    "max_constraint_residual",
    "singular_events",
    "wall_time_integration",
    "rhs_evaluations",
    "status",
    "message",
    "max_mu_req",
    "t_max_mu_req",
    "min_N",
    "t_min_N",
)


def _cfg(**kw):
    return merge(SimConfig(), {**RUN, **kw})


def _main(*argv: str) -> int:
    from bhq.cli.app import main

    return main(list(argv))


def _snapshot(folder: Path) -> dict[str, bytes]:
    """The folder's files but bhq's marker (tests/test_robust_outputs.py checks that)."""
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.name != MARKER}


def _leftovers(parent: Path) -> list[str]:
    return [p.name for p in parent.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize(("model", "controller"), RUNS)
def test_csv_metrics_and_record(tmp_path, model, controller):
    out = tmp_path / "run"
    cfg = _cfg(model=model, controller=controller)
    res = run_sim(cfg)
    assert res.status == "ok", res.message
    command = ["bhq", "sim", "--path", "circle", "--model", model, "--note", "a b"]
    files = write_run(res, out, command=command, plot=False)
    assert sorted(p.name for p in files) == sorted(
        ["trajectory.csv", "metrics.json", *RECORD_FILES]
    )
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, *(p.name for p in files)])

    mod = importlib.import_module(f"bhq.generated.{model}")
    text = (out / "trajectory.csv").read_text()
    assert text.encode() == render_csv(res)
    header = text.splitlines()[0].split(",")
    assert header == csv_columns(res)
    taus = [u if u.startswith("tau") else f"tau_{u}" for u in mod.INPUT_NAMES]
    first = ["t", *mod.Q_NAMES, *mod.V_NAMES, *taus, "e_p", "dbeta_c", "dphi_c"]
    assert header[: len(first)] == first
    rest = list(mod.STATES[controller]) + ["N", "F_t", "mu_req"]
    rest += ["s1", "s2"] if controller == "smc" else []
    assert header[len(first) :] == rest
    if model == "ball":  # the columns the README lists
        assert header == (
            "t,x,y,beta,phi,psi,dbeta,dphi,tau1,tau2,e_p,dbeta_c,dphi_c,eps1,eps2,"
            "N,F_t,mu_req".split(",")
        )
    data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1)
    assert data.shape == (len(res.t), len(header))
    assert data[0, 0] == 0.0 and data[-1, 0] == pytest.approx(3.0)
    np.testing.assert_allclose(data[:, 1 : 1 + len(mod.Q_NAMES)], res.q, rtol=1e-11, atol=1e-12)

    m = json.loads((out / "metrics.json").read_text())
    assert (out / "metrics.json").read_bytes() == render_metrics(res)
    for key in METRIC_KEYS:
        assert key in m
    assert m["status"] == "ok" and m["model"] == model and m["controller"] == controller
    assert m["max_constraint_residual"] < 1e-9

    # The settings the run used: the given ones, the model's run defaults where none is.
    assert load_toml(out / "config.toml") == res.config
    assert res.config == with_model_defaults(cfg, load_model(model))
    assert (out / "command.txt").read_text() == (
        f"bhq sim --path circle --model {model} --note 'a b'\n"
    )
    assert not _leftovers(tmp_path)


def test_sim_command_records_its_command_and_configuration(tmp_path):
    """`bhq sim` in a fresh process: command.txt holds the exact command, config.toml the
    effective configuration (loadable, and the same run)."""
    from .conftest import run_bhq

    out = tmp_path / "run"
    args = ["sim", "--path", "circle", "--t-end", "3", "--k", "3", "--m", "2.1", "--no-plot",
            "--out", str(out)]  # fmt: skip
    r = run_bhq(*args)
    assert r.returncode == 0, r.stderr
    assert f"wrote 4 files to {out}" in r.stdout and "status ok" in r.stdout
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [MARKER, "trajectory.csv", "metrics.json", *RECORD_FILES]
    )
    import shlex

    assert (out / "command.txt").read_text() == shlex.join(["bhq", *args]) + "\n"
    cfg = load_toml(out / "config.toml")
    assert cfg == merge(SimConfig(), {**RUN, "param": {"m": 2.1}, "plot": False, "out": str(out)})
    m = json.loads((out / "metrics.json").read_text())
    assert m["plant_parameters"]["m"] == m["controller_parameters"]["m"] == 2.1


def test_figures(tmp_path):
    out = tmp_path / "run"
    write_run(run_sim(_cfg()), out)
    for name in ("path.png", "error.png", "velocity.png", "torque.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (out / "P_hat.png").exists()
    smc = tmp_path / "smc"
    write_run(run_sim(_cfg(model="paper", controller="smc")), smc)
    assert (smc / "P_hat.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("model", ["ball", "bhq1"])
def test_kinematic_has_no_torque_figure(tmp_path, model):
    out = tmp_path / "run"
    res = run_sim(_cfg(model=model, controller="kinematic"))
    write_run(res, out)
    assert (out / "path.png").exists() and not (out / "torque.png").exists()
    m = json.loads((out / "metrics.json").read_text())
    assert m["max_abs_tau"] is None
    assert np.isnan(res.tau).all()


def test_gimbal_lock_run_writes_data(tmp_path, capsys):
    out = tmp_path / "run"
    rc = _main("sim", "--path", "circle", "--t-end", "3", "--plant-m", "2.4", "--no-plot",
               "--out", str(out))  # fmt: skip
    assert rc == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "gimbal lock at t = " in err[0], err
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "gimbal_lock" and "beta" in m["message"]
    assert m["plant_parameters"]["m"] == 2.4 and m["controller_parameters"]["m"] == 2.0
    t = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)[:, 0]
    assert t[-1] == pytest.approx(m["t_stop"]) and t[-1] < 3.0
    assert (out / "config.toml").exists() and (out / "command.txt").exists()


@pytest.mark.parametrize(
    "bad",
    [
        ("--q0", "3,0,0,0,1.5707963267948966"),  # on the law's singular set
        ("--m", "-1"),
        ("--plant-I", "0"),
        ("--param", "mass=3"),
        ("--disturbance", "1,2,3"),
        ("--controller", "lqr"),
        ("--model", "bhq1", "--controller", "pd"),
        ("--path", "z + 1"),
    ],
    ids=lambda a: " ".join(a),
)
def test_failed_run_leaves_outputs_intact(tmp_path, capsys, bad):
    out = tmp_path / "run"
    args = ("sim", "--path", "circle", "--t-end", "3", "--k", "3", "--no-plot", "--out", str(out))
    assert _main(*args) == 0
    before = _snapshot(out)
    capsys.readouterr()
    assert _main(*args, *bad) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bhq: error: "), err
    assert _snapshot(out) == before
    assert not _leftovers(tmp_path)


def test_run_folder_is_replaced_as_a_whole(tmp_path):
    out = tmp_path / "run"
    write_folder(out, {"a.txt": b"a", "torque.png": b"old"})
    (out / "stray.txt").write_text("left by hand")
    write_folder(out, {"a.txt": b"new a"})
    assert _snapshot(out) == {"a.txt": b"new a"}
    # A kinematic run into a PD run's folder leaves no stale torque figure.
    write_run(run_sim(_cfg()), out)
    assert (out / "torque.png").exists()
    write_run(run_sim(_cfg(controller="kinematic")), out)
    assert not (out / "torque.png").exists()
    assert not _leftovers(tmp_path)


@pytest.mark.parametrize("failing", [1, 2], ids=["first rename", "second rename"])
def test_write_failure_keeps_old_folder(tmp_path, monkeypatch, failing):
    """Whichever rename of the swap fails, the old folder stays as it was and nothing is left."""
    out = tmp_path / "run"
    write_folder(out, {"a.txt": b"old a", "b.txt": b"old b"})
    real = os.rename
    calls = []

    def flaky(src, dst):
        calls.append(dst)
        if len(calls) == failing:
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(os, "rename", flaky)
    with pytest.raises(BhqError, match="cannot write") as exc:
        write_folder(out, {"a.txt": b"new a", "c.txt": b"new c"})
    monkeypatch.setattr(os, "rename", real)
    assert "\n" not in str(exc.value)
    assert calls[failing - 1] is not None  # the failing rename happened (a restore may follow)
    assert out.is_dir(), "the old run folder is gone"
    assert _snapshot(out) == {"a.txt": b"old a", "b.txt": b"old b"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_unwritable_out_dir(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for target in (blocker / "sub", blocker):
        with pytest.raises(BhqError) as exc:
            check_writable(target)
        assert "\n" not in str(exc.value)
        with pytest.raises(BhqError) as exc:
            write_folder(target, {"a.txt": b"a"})
        assert "\n" not in str(exc.value)
    assert _main("sim", "--path", "circle", "--t-end", "3", "--out", str(blocker / "sub")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a directory" in err[0], err
    assert blocker.read_text() == "x"


def test_default_run_dir_and_slug():
    models = {name: load_model(name) for name in ("ball", "paper", "bhq1")}

    def d(**kw):
        cfg = merge(SimConfig(), kw)
        return str(default_run_dir(cfg, models[cfg.model]))

    assert d() == "out/parabola-pd"
    assert d(path="circle", controller="smc") == "out/circle-smc"
    assert d(model="paper") == "out/parabola-pd-paper"
    # bhq1's own default controller (pendulum), from its generated module
    assert d(model="bhq1") == f"out/parabola-{models['bhq1'].default_controller}-bhq1"
    # Any non-default setting (parameters included) adds a hash: different runs, different folders.
    varied = [d(t_end=30.0), d(t_end=31.0), d(param={"m": 2.4}), d(plant={"m": 2.4}), d(k=2.0)]
    assert len(set(varied)) == len(varied)
    assert all(v.startswith("out/parabola-pd-") and v != "out/parabola-pd" for v in varied)
    assert d(t_end=30.0) == d(t_end=30.0)
    # A formula gets a hash of its exact text: formulas with the same slug do not collide.
    a, b = d(path="x**2 - y - 1"), d(path="x*2 - y - 1")
    assert a != b and a.startswith("out/x-2-y-1-pd-")
    slug = path_slug("x**2/25 + y**2/9 - 1")
    assert slug and all(c.isalnum() or c in "-." for c in slug)
    assert path_slug("../../etc") not in ("", "..", ".")
    assert "/" not in path_slug("a/b")
    assert path_slug("////") == "path"


def test_render_metrics_writes_non_finite_numbers_as_null():
    res = types.SimpleNamespace(
        metrics={"a": float("nan"), "b": np.float64(1.5), "c": [float("inf"), 2.0], "d": None}
    )
    m = json.loads(render_metrics(res))
    assert m == {"a": None, "b": 1.5, "c": [None, 2.0], "d": None}


def test_progress_quiet_without_tty():
    from bhq.engine.run.progress import Progress

    buf = io.StringIO()
    p = Progress(10.0, enabled=None, stream=buf)
    assert not p.enabled
    p.update(5.0)
    p.close()
    assert buf.getvalue() == ""


def test_progress_draws_on_tty_after_delay(monkeypatch):
    import bhq.engine.run.progress as pr

    class TTY(io.StringIO):
        def isatty(self):
            return True

    buf = TTY()
    monkeypatch.setattr(pr, "DELAY", 0.0)
    p = pr.Progress(10.0, enabled=None, stream=buf)
    p.update(5.0)
    p.close()
    assert "50.0%" in buf.getvalue() and buf.getvalue().endswith("\n")
