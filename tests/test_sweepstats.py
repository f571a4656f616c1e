"""Streaming statistics of a sweep (bhq.engine.sweep.statistics): exact order statistics and
quantiles from chunks, counts in the order robots are counted one by one; and the
progress of `bhq sweep` on a terminal from the first second."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys
import time

import numpy as np
import pytest

from bhq.engine.sweep.statistics import QUANTILES, Tally, order_statistics, quantiles
from tests.conftest import ROOT


def _split(x: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    cuts = np.sort(rng.integers(0, x.size + 1, size=rng.integers(0, 6)))
    return np.split(x, cuts)


@pytest.mark.parametrize("m", [1, 2, 3, 7, 100, 1001])
@pytest.mark.parametrize("kind", ["lognormal", "ties", "signed", "tiny"])
def test_quantiles_from_chunks_equal_numpys_bit_for_bit(m, kind):
    """Radix selection over arbitrary chunks gives numpy.quantile (method linear) of the
    whole column exactly: ties, zeros, negative values, subnormals."""
    rng = np.random.default_rng([m, len(kind)])
    x = {
        "lognormal": rng.lognormal(-3, 4, m),
        "ties": rng.integers(0, 3, m).astype(float) * 0.1,
        "signed": rng.standard_normal(m) * 10.0 ** rng.integers(-5, 5, m),
        "tiny": rng.random(m) * 5e-324 * 8 - 2e-323,
    }[kind]
    chunks = _split(x, rng)
    got = quantiles(lambda: iter(chunks), m, QUANTILES)
    want = {str(q): float(np.quantile(x, q)) for q in QUANTILES}
    assert got == want
    xs = np.sort(x)
    ranks = sorted({0, m - 1, m // 2, int(rng.integers(0, m))})
    assert order_statistics(lambda: iter(chunks), ranks) == {r: float(xs[r]) for r in ranks}


def test_order_statistics_see_every_chunk():
    """Companion: a source that drops a chunk gives other values (the passes read the data)."""
    x = np.arange(10.0)
    full = order_statistics(lambda: iter([x[:5], x[5:]]), [7])
    assert full == {7: 7.0}
    with pytest.raises(ValueError, match="rank 7"):
        order_statistics(lambda: iter([x[:5]]), [7])
    assert quantiles(lambda: iter([]), 0) is None


def test_tally_counts_like_one_robot_at_a_time():
    rng = np.random.default_rng(5)
    n, levels = 97, 4
    status = rng.choice(["ok", "diverged", "gimbal_lock", "error"], n, p=[0.7, 0.1, 0.1, 0.1])
    success = (status == "ok") & (rng.random(n) < 0.5)
    e = np.where(status == "error", np.nan, rng.lognormal(0, 2, n))
    t = Tally(levels)
    for part in np.split(np.arange(n), [10, 11, 50]):
        t.add(part, status[part], success[part], e[part])
    seen: dict[str, int] = {}
    for s in status:
        seen[s] = seen.get(s, 0) + 1
    assert list(t.statuses.items()) == list(seen.items())  # same counts, same order
    assert t.n == n and t.success == int(success.sum()) and t.ok == int((status == "ok").sum())
    for j in range(levels):
        assert t.level_n[j] == np.sum(np.arange(n) % levels == j)
        assert t.level_success[j] == np.sum(success[np.arange(n) % levels == j])
    fin = e[np.isfinite(e)]
    assert (t.lo, t.hi, t.finite) == (fin.min(), fin.max(), fin.size)


def test_sweep_shows_progress_on_a_terminal_from_the_first_second(tmp_path):
    """On a terminal (a pty), `bhq sweep` writes its phase within 1 s of its start-up and
    then the progress bar; piped (every other test) it writes no bar."""
    master, slave = pty.openpty()
    env = {**os.environ, "MPLBACKEND": "Agg"}
    args = ["--path", "circle", "--model", "paper", "--controller", "pd", "--n", "400",
            "--t-end", "2", "--chunk-size", "50", "--workers", "2", "--no-plot"]  # fmt: skip
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "bhq.cli.app", "sweep", *args, "--out", str(tmp_path / "o")],
        stdout=subprocess.DEVNULL, stderr=slave, cwd=ROOT, env=env,
    )  # fmt: skip
    os.close(slave)
    seen, first = b"", None
    while True:
        r, _, _ = select.select([master], [], [], 60)
        try:
            data = os.read(master, 4096) if r else b""
        except OSError:
            data = b""
        if not data:
            break
        if first is None:
            first = time.monotonic() - t0
        seen += data
    proc.wait(timeout=60)
    os.close(master)
    assert proc.returncode == 0
    text = seen.decode(errors="replace")
    assert "step check: pd" in text and "/400 robots" in text and "100.0%" in text
    # Start-up (Python, NumPy, the model) is under a second on its own; allow a loaded CI.
    assert first is not None and first < 3.0, first
