"""`bhq paper` (bhq.engine.paper.run_paper): the paper's Figs. 5-10 and REPORT.md, measured
numbers beside the claims."""

from __future__ import annotations

import time

import pytest

from bhq.engine.paper import SCENARIOS, run_paper
from bhq.engine.run.folders import MARKER, write_folder
from bhq.errors import BhqError

from .conftest import run_bhq


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper") / "paper"
    t0 = time.perf_counter()
    proc = run_bhq("paper", "--out", str(out))
    wall = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr
    return out, wall, proc


def test_writes_figures_and_report(paper_out):
    out, wall, proc = paper_out
    for fig in range(5, 11):
        png = out / f"fig{fig}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "REPORT.md").exists()
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [MARKER, "REPORT.md", *(f"fig{k}.png" for k in range(5, 11))]
    )
    assert str(out / "REPORT.md") in proc.stdout
    # the budget: under a minute (measured about 3 s)
    assert wall < 60.0


def test_report_puts_measured_numbers_beside_the_claims(paper_out):
    out, _, _ = paper_out
    rep = (out / "REPORT.md").read_text()
    for fig in range(5, 11):
        assert f"## Fig. {fig}" in rep
    assert "pretty well" in rep and "cannot deal with such bounded" in rep
    # Fig. 9, paper model: SMC follows; ball model: the gimbal lock, side by side
    assert "Fig. 9 (SMC, sgn, `paper`): follows" in rep
    assert "Fig. 9 (SMC, sgn, `ball`): **gimbal lock** at t = " in rep
    # Fig. 10: PD fails with either model
    line = next(ln for ln in rep.splitlines() if ln.startswith("- Fig. 10 (PD, `paper`)"))
    assert "diverged" in line or "failed" in line
    line = next(ln for ln in rep.splitlines() if ln.startswith("- Fig. 10 (PD, `ball`)"))
    assert "follows" not in line
    assert "hidden assumption" in rep
    assert f"Total: {len(SCENARIOS)} runs" in rep


def test_progress_lines_name_every_run(paper_out):
    _, _, proc = paper_out
    for sc in SCENARIOS:
        assert sc.key in proc.stderr


def test_library_subset(tmp_path):
    out = tmp_path / "paper"
    # bhq's own paper folder is replaced as a whole (a folder bhq did not make is refused)
    write_folder(out, {"fig9.png": b"stale"}, kind="paper")
    lines = []
    runs = run_paper(
        out, plot=False, only=("fig9-smc-paper", "fig10-pd-paper"), progress=lines.append
    )
    assert set(runs) == {"fig9-smc-paper", "fig10-pd-paper"}
    s9 = runs["fig9-smc-paper"].summary
    assert s9["status"] == "ok" and s9["max_distance_window"] < 1e-5
    assert s9["method"] == "set-valued"
    assert runs["fig10-pd-paper"].summary["status"] != "ok"
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "REPORT.md"])
    # one line per run, as each ends (the order of their ends)
    assert sorted(line.split(":")[0] for line in lines) == ["fig10-pd-paper", "fig9-smc-paper"]
    assert any(line.startswith("fig9-smc-paper: ok") for line in lines)


def test_unwritable_out_is_an_error(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    for target in (f, f / "sub"):
        with pytest.raises(BhqError) as exc:
            run_paper(target, plot=False, only=("fig9-smc-paper",))
        assert "\n" not in str(exc.value)
    assert f.read_text() == "x"
