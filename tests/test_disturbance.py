"""The disturbance spec of `--disturbance` (Eq. 38), bhq.engine.model.disturbance: parsing, the
values on n input channels (one run and a batch), the bound, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bhq.engine.model.disturbance import MAX_TORQUE, PAPER_DISTURBANCE, parse_disturbance
from bhq.errors import BhqError

from .conftest import run_bhq

#: Channel counts: the paper's two torques, and others a model may have.
NS = (1, 2, 3)


@pytest.mark.parametrize("spec", [None, "", "none", "NONE", "  none "])
@pytest.mark.parametrize("n", NS)
def test_none(spec, n):
    d = parse_disturbance(spec)
    assert d.kind == "none" and d.spec == "none"
    assert d.channels(n)(1.0) == (0.0,) * n and d.bound(n) == 0.0
    np.testing.assert_array_equal(d.batch(n)(1.0), np.zeros((1, n)))
    np.testing.assert_array_equal(d.batch(n, np.array([1.0, 2.0]))(1.0), np.zeros((1, n)))


@pytest.mark.parametrize("n", NS)
def test_paper_sine(n):
    d = parse_disturbance(PAPER_DISTURBANCE)
    assert d.kind == "sin" and d.spec == "sin:5:1"
    one = d.channels(n)
    for t in (0.0, 0.3, 1.7, 20.0):
        assert one(t) == pytest.approx((5 * math.sin(t),) * n)
        assert all(isinstance(x, float) for x in one(t))  # plain floats: the hot path
    # the bound the SMC's eta must dominate: 5 sqrt(2) on the paper's two channels
    # (docs/derivation.md §5), 5 sqrt(n) on n
    assert d.bound(n) == pytest.approx(5 * math.sqrt(n))
    assert parse_disturbance(PAPER_DISTURBANCE).bound(2) == pytest.approx(5 * math.sqrt(2))


def test_sine_frequency():
    d = parse_disturbance("sin:2.5:3")
    assert d.channels(2)(0.4) == pytest.approx((2.5 * math.sin(1.2),) * 2)
    assert d.values == (2.5, 3.0)


def test_sine_batch_scales_the_amplitude_per_robot():
    d = parse_disturbance("sin:5:2")
    amp = np.array([0.0, 1.0, 2.5])
    for n in NS:
        got = d.batch(n, amp)(0.7)
        assert got.shape == (3, n)
        np.testing.assert_allclose(got, amp[:, None] * math.sin(1.4) * np.ones((1, n)))
        # without per-robot amplitudes: the spec's own, one row broadcast to the batch
        np.testing.assert_allclose(d.batch(n)(0.7), [[5 * math.sin(1.4)] * n])


@pytest.mark.parametrize(
    ("spec", "value"), [("5", (5.0, 5.0)), ("1.5,-2", (1.5, -2.0)), (" -0.5 , 3 ", (-0.5, 3.0))]
)
def test_constant(spec, value):
    d = parse_disturbance(spec)
    assert d.kind == "const"
    one = d.channels(2)
    assert one(0.0) == value and one(99.0) == value
    assert d.bound(2) == pytest.approx(math.hypot(*value))
    np.testing.assert_array_equal(d.batch(2, np.array([7.0, 8.0]))(3.0), [value])


def test_one_constant_fills_every_channel():
    d = parse_disturbance("2")
    for n in NS:
        assert d.channels(n)(0.0) == (2.0,) * n
        assert d.bound(n) == pytest.approx(2 * math.sqrt(n))


@pytest.mark.parametrize("n", [1, 3])
def test_constant_with_the_wrong_number_of_values_is_one_line_error(n):
    d = parse_disturbance("1.5,-2")
    with pytest.raises(BhqError) as exc:
        d.channels(n)
    msg = str(exc.value)
    assert "\n" not in msg and "disturbance" in msg and f"{n} inputs" in msg


@pytest.mark.parametrize(
    "spec",
    ["sin", "sin:5", "sin:5:1:2", "sin:a:1", "sin:5:", "cos:5:1", "1,2,,3", "1,", "abc", "nan",
     "inf,1", "sin:inf:1", "sine:5:1", f"{10 * MAX_TORQUE:g}", "sin:5:1e7"],
)  # fmt: skip
def test_malformed_is_one_line_error(spec):
    with pytest.raises(BhqError) as exc:
        parse_disturbance(spec)
    msg = str(exc.value)
    assert "\n" not in msg and "disturbance" in msg


def test_cli_malformed_disturbance_exit_2(tmp_path):
    proc = run_bhq("sim", "--path", "circle", "--controller", "smc", "--disturbance", "sin:5",
                   "--out", str(tmp_path / "o"), "--no-plot")  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "disturbance" in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()


def test_cli_constant_must_match_the_models_inputs(tmp_path, capsys):
    from bhq.cli.app import main

    out = tmp_path / "o"
    rc = main(["sim", "--path", "circle", "--disturbance", "1,2,3", "--out", str(out), "--no-plot"])
    assert rc == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "disturbance" in lines[0] and "2 inputs" in lines[0]
    assert not out.exists()
