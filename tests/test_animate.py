"""``bhq animate RUN_DIR`` (bhq.engine.figures.animation) and ``bhq sim --animate``.

Checked: on a run folder of every controller (kinematic, pd, smc, pendulum, open loop) and
every model (ball, paper, bhq1) the animation is a GIF a browser plays (GIF89a, looping) with
the frame count asked for (or every row if fewer) and the figure's size; the orientations it
draws are the model's (the shell's Z-Y-X rotation and the joint rotations agree with the
generated kinematics); bad input — a folder that is no run, a run with no frames, an output
that is not a GIF — is one line on stderr and exit code 2, leaving nothing behind.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from PIL import Image

from bhq.engine import SimConfig, run_sim
from bhq.engine.config import merge
from bhq.engine.figures.animation import animate_run, body_frames, load_run, shell_rotation
from bhq.engine.run.folders import write_run

from .conftest import run_bhq

SIZE = (800, 480)
RUNS = {
    ("ball", "pd"): dict(path="circle"),
    ("ball", "kinematic"): dict(path="line"),
    ("paper", "smc"): dict(path="circle"),
    ("bhq1", "pendulum"): dict(path="parabola", C=1.0),
    ("bhq1", "kinematic"): dict(path="circle"),
    ("bhq1", "open-loop"): dict(path="line", inputs="0.1, 0.02*sin(t)"),
}


@functools.cache
def _folder(model: str, controller: str, root: str) -> str:
    kw = dict(
        model=model, controller=controller, t_end=4.0, dt_out=0.1, **RUNS[(model, controller)]
    )
    res = run_sim(merge(SimConfig(), kw))
    out = f"{root}/{model}-{controller}"
    write_run(res, out, plot=False)
    return out


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("runs"))


def _gif(path) -> tuple[int, tuple[int, int], dict, bytes]:
    with open(path, "rb") as fh:
        head = fh.read(6)
    with Image.open(path) as im:
        return im.n_frames, im.size, dict(im.info), head


@pytest.mark.parametrize(("model", "controller"), list(RUNS))
def test_an_animation_of_every_model_and_controller(model, controller, root):
    folder = _folder(model, controller, root)
    info = animate_run(folder, frames=12, mp4=False)
    gif = info["files"][0]
    assert gif.name == "animation.gif" and gif.parent.samefile(folder)
    n, size, meta, head = _gif(gif)
    assert head == b"GIF89a" and meta.get("loop") == 0  # a looping GIF a browser plays
    assert n == info["frames"] == 12 and size == SIZE == info["size"]
    assert meta["duration"] == pytest.approx(1000 / 12, abs=10)


def test_fewer_rows_than_frames_gives_every_row(root):
    folder = _folder("ball", "pd", root)
    info = animate_run(folder, f"{folder}/all.gif", frames=500, mp4=False)
    assert info["frames"] == 41 == _gif(info["files"][0])[0]  # 4 s at dt_out 0.1: 41 rows


def test_orientations_are_the_models_kinematics(root):
    """The animation's shell rotation is the generated R_z(ψ) R_y(β) R_x(φ) and the pendulum's
    centre of mass is where the generated kinematics puts it (its height is the one U uses,
    docs/derivation.md §8.1)."""
    run = load_run(_folder("bhq1", "pendulum", root))
    c = run.columns
    R = shell_rotation(c["beta"], c["phi"], c["psi"])
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12)
    X_b = R[:, :, 0]  # the shaft X_b = (cos β cos ψ, cos β sin ψ, −sin β), §1
    expect = np.stack([np.cos(c["beta"]) * np.cos(c["psi"]), np.cos(c["beta"]) * np.sin(c["psi"]),
                       -np.sin(c["beta"])], axis=1)  # fmt: skip
    assert np.allclose(X_b, expect, atol=1e-12)
    Rp, op = body_frames(run)["pendulum"]
    l = next(j.offset for j in run.joints if j.child == "pendulum")[2]
    z = op[:, 2] + Rp[:, 2, 2] * l  # height of the mass above the centre
    gam = c["phi"] - c["theta"]
    a, b = c["alpha"], c["beta"]
    assert np.allclose(z, l * (np.cos(a) * np.cos(b) * np.cos(gam) - np.sin(a) * np.sin(b)),
                       atol=1e-12)  # fmt: skip
    assert l == pytest.approx(-0.05)


def _one_line_error(r) -> str:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bhq: error:"), r.stderr
    return lines[0]


def test_bad_input_is_one_line_and_exit_2(root, tmp_path):
    assert "not a directory" in _one_line_error(run_bhq("animate", str(tmp_path / "nosuch")))
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "not a run folder" in _one_line_error(run_bhq("animate", str(empty)))
    src = _folder("ball", "kinematic", root)
    bare = tmp_path / "no-frames"
    bare.mkdir()
    for f in ("config.toml", "metrics.json"):
        (bare / f).write_bytes((__import__("pathlib").Path(src) / f).read_bytes())
    header = open(f"{src}/trajectory.csv").readline()
    (bare / "trajectory.csv").write_text(header)
    assert "has no frames" in _one_line_error(run_bhq("animate", str(bare)))
    assert sorted(p.name for p in bare.iterdir()) == [
        "config.toml",
        "metrics.json",
        "trajectory.csv",
    ]
    line = _one_line_error(run_bhq("animate", src, "--out", str(tmp_path / "a.png")))
    assert "must end in .gif" in line
    assert "--frames" in _one_line_error(run_bhq("animate", src, "--frames", "0"))


def test_a_failed_render_leaves_nothing(root, tmp_path, monkeypatch):
    """An error while the frames are drawn leaves no GIF and no temporary file."""
    import bhq.engine.figures.animation as anim

    folder = _folder("ball", "pd", root)
    before = sorted(p.name for p in __import__("pathlib").Path(folder).iterdir())

    def boom(self, i):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(anim._Scene, "blit", boom)
    with pytest.raises(anim.BhqError, match="cannot write the animation"):
        animate_run(folder, f"{folder}/broken.gif", frames=3, mp4=False)
    assert sorted(p.name for p in __import__("pathlib").Path(folder).iterdir()) == before


def test_bhq_sim_animate_writes_the_animation(tmp_path):
    out = tmp_path / "run"
    r = run_bhq("sim", "--model", "bhq1", "--path", "circle", "--C", "1", "--t-end", "2",
                "--dt-out", "0.1", "--out", str(out), "--no-plot", "--animate")  # fmt: skip
    assert r.returncode in (0, 1), r.stderr  # 2 s do not converge: exit 1, the data written
    n, size, _, head = _gif(out / "animation.gif")
    assert head == b"GIF89a" and n == 21 and size == SIZE
    assert math.isfinite(float((out / "trajectory.csv").read_text().splitlines()[-1].split(",")[0]))
