"""Progress of long work on stderr (issue 22): the reporter of
:mod:`bhq.engine.run.progress`, its threshold and throttling, its silence in library calls,
and the lines a command prints off a terminal."""

from __future__ import annotations

import io
import threading
import time

import pytest

import bhq.engine.run.progress as pr
from bhq.engine.ondemand import heartbeat

from .conftest import bhq_main


class Clock:
    """A fake clock: ``clock.t`` seconds, moved by the test."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class TTY(io.StringIO):
    def isatty(self) -> bool:
        return True


def _plain_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln]


def test_a_long_task_prints_plain_lines_off_a_terminal():
    """Off a terminal: nothing before the threshold, then one line at most every
    interval, and a last line with the task's duration."""
    out, clock = io.StringIO(), Clock()
    with pr.reporting(out, threshold=2.0, interval=5.0, clock=clock):
        with pr.progress("deriving my_ball.py") as p:
            for t in (0.5, 1.9):  # before the threshold
                clock.t = 100 + t
                p.update()
            assert out.getvalue() == ""
            clock.t = 102.5
            p.update(0.25)  # past it: a line
            clock.t = 106.0
            p.update(0.5)  # 3.5 s later: throttled
            clock.t = 107.6
            p.update(0.75)  # 5.1 s after the first line: another
            clock.t = 110.0
    lines = _plain_lines(out.getvalue())
    assert lines == [
        "bhq: deriving my_ball.py: 25 % (2 s)",
        "bhq: deriving my_ball.py: 75 % (8 s)",
        "bhq: deriving my_ball.py: done in 10.0 s",
    ]


def test_a_quick_task_prints_nothing():
    """A task that ends before the threshold writes nothing at all, even updated often."""
    out, clock = io.StringIO(), Clock()
    with pr.reporting(out, threshold=2.0, interval=0.0, clock=clock):
        with pr.progress("animating 10 frames") as p:
            for k in range(19):
                clock.t = 100 + 0.1 * k
                p.update(k / 19)
    assert out.getvalue() == ""


def test_silent_unless_turned_on_or_when_quiet(capsys):
    """The engine's library calls report nothing unless the reporter is on; quiet turns it
    off inside an enabled block."""
    clock = Clock()
    with pr.progress("step check") as p:  # no reporting(): a library call
        p.update(0.5)
    out = io.StringIO()
    with pr.reporting(out, threshold=0.0, interval=0.0, clock=clock):
        with pr.reporting(out, quiet=True):
            with pr.progress("step check") as p:
                clock.t += 10
                p.update(0.5)
    assert out.getvalue() == "" and capsys.readouterr().err == ""


def test_terminal_line_is_redrawn_and_throttled():
    """On a terminal the line is redrawn in place (carriage return, erase) at most every
    interval, with a bar when the fraction is known, and ended with a newline."""
    out, clock = TTY(), Clock()
    with pr.reporting(out, threshold=0.0, interval=0.1, clock=clock):
        with pr.progress("animating 200 frames") as p:
            for k in range(1, 11):  # 10 updates 0.06 s apart: every second one is due
                clock.t = 100 + 0.06 * k
                p.update(k / 10)
    text = out.getvalue()
    assert text.count("\r\033[K") == 5 + 1  # five redraws and the final line
    fill = round(24 * 0.9)  # the last redraw: k = 9
    assert "[" + "#" * fill + "-" * (24 - fill) + "]  90 %" in text
    assert text.endswith("animating 200 frames: done in 0.6 s\n")


def test_inner_task_is_the_one_shown():
    """While an inner task runs the outer one draws nothing (one line at a time)."""
    out, clock = io.StringIO(), Clock()
    with pr.reporting(out, threshold=0.0, interval=0.0, clock=clock):
        with pr.progress("sweep start-up") as outer:
            with pr.progress("deriving m.py") as inner:
                clock.t += 1
                outer.update()
                inner.update()
            clock.t += 1
            outer.update()
    lines = _plain_lines(out.getvalue())
    assert lines[0].startswith("bhq: deriving m.py ...")
    assert not any("sweep start-up ..." in ln for ln in lines[:2])
    assert lines[-2].startswith("bhq: sweep start-up ...")


def test_failed_task_ends_without_done_line():
    """A task ended by an exception does not claim to be done."""
    out, clock = io.StringIO(), Clock()
    with pytest.raises(RuntimeError):
        with pr.reporting(out, threshold=0.0, interval=0.0, clock=clock):
            with pr.progress("drawing the figures") as p:
                clock.t += 3
                p.update()
                raise RuntimeError("boom")
    assert "done" not in out.getvalue()


def test_beat_reports_a_single_long_call():
    """With a heartbeat a task that makes no calls (one long compilation) still gets its
    lines; the thread is gone after the block."""
    out = io.StringIO()
    with pr.reporting(out, threshold=0.0, interval=0.0):
        with pr.progress("step check of pd", beat=0.01):
            time.sleep(0.2)
    assert out.getvalue().count("step check of pd ...") >= 2
    assert not [t for t in threading.enumerate() if t.name == "bhq-progress"]


def test_counter_off_a_terminal_prints_plain_lines():
    """The sweep's robot counter, drawn only on a terminal, prints plain lines off one
    while the reporter is on."""
    out, clock = io.StringIO(), Clock()
    with pr.reporting(out, threshold=2.0, interval=5.0, clock=clock):
        c = pr.Counter(100, "robots", stream=out)
        clock.t += 3
        c.add(40)
        c.close()
    assert _plain_lines(out.getvalue()) == [
        "bhq: 100 robots: 40 % (3 s)",
        "bhq: 100 robots: done in 3.0 s",
    ]


def test_derivation_heartbeat_ticks_until_the_block_ends():
    """A derivation's child sends a tick every period while it works (what wakes its
    parent to report), and none after the block."""
    events: list = []
    with heartbeat(events.append, every=0.01) as emit:
        time.sleep(0.15)
        emit(("loaded", "m"))
    n = len(events)
    time.sleep(0.05)
    assert len(events) == n
    ticks = [e for e in events if e[0] == "tick"]
    assert len(ticks) >= 3 and ("loaded", "m") in events
    assert [t for _, t in ticks] == sorted(t for _, t in ticks)


def test_a_command_reports_long_work_off_a_terminal(tmp_path, capsys, monkeypatch):
    """``bhq animate`` (in this process, stderr not a terminal) prints its progress when
    the work takes longer than the threshold (made 0 here), and nothing with the real
    threshold for a few frames."""
    run = tmp_path / "run"
    args = ("--path", "circle", "--t-end", "2", "--no-plot", "--out", str(run))
    assert bhq_main("sim", *args) in (0, 1)  # 1: not converged in 2 s; the folder is made
    capsys.readouterr()
    assert bhq_main("animate", str(run), "--frames", "3", "--no-mp4") == 0
    assert "bhq: animating" not in capsys.readouterr().err
    monkeypatch.setattr(pr, "THRESHOLD", 0.0)
    monkeypatch.setattr(pr, "PLAIN_INTERVAL", 0.0)
    assert bhq_main("animate", str(run), "--frames", "3", "--no-mp4") == 0
    err = capsys.readouterr().err
    assert "bhq: animating 3 frames: 33 %" in err
    assert "bhq: animating 3 frames: done in" in err
