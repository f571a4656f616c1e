"""Issue 20: the command's last line of defence — whatever a command raises, the user sees one
line on stderr and an exit code that says whose fault it was, never a traceback.

Each failure is injected into ``bhq paths`` (the command with the least work of its own), so
the test checks :func:`bhq.cli.app.main` alone; the classes the commands handle themselves
(output folders, model files, runs) have their own tests beside this one.
"""

from __future__ import annotations

import errno

import pytest

from bhq.cli.app import EXIT_INTERNAL, main


def _raise(exc: BaseException):
    def fail(*_args, **_kwargs):
        raise exc

    return fail


@pytest.mark.parametrize(
    "exc, code, words",
    [
        (EOFError("Ran out of input"), 2, "ended before its end"),
        (OSError(errno.ENOSPC, "No space left on device", "out/x.csv"), 2, "no space left"),
        (PermissionError(errno.EACCES, "Permission denied", "/ro/x"), 2, "Permission denied"),
        (RecursionError("maximum recursion depth exceeded"), 2, "nested too deeply"),
        (MemoryError(), 2, "out of memory"),
        (ZeroDivisionError("float division by zero"), EXIT_INTERNAL, "internal error"),
    ],
)
def test_an_unforeseen_failure_is_one_line_and_never_an_interrupt(
    monkeypatch, capsys, exc, code, words
):
    """EOFError in particular: Click takes it for Ctrl-D and aborts; without a signal bhq
    must not say "interrupted" nor exit 130 (a damaged cache or chunk file ends early)."""
    import bhq.engine.tasks.paths as paths

    monkeypatch.delenv("BHQ_TRACEBACK", raising=False)
    monkeypatch.setattr(paths, "format_paths_table", _raise(exc))
    assert main(["paths"]) == code
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("bhq: error: ") and words in lines[0], err
    assert "interrupted" not in err and "Traceback" not in err


def test_the_traceback_is_there_for_a_report_when_asked(monkeypatch, capsys):
    import bhq.engine.tasks.paths as paths

    monkeypatch.setenv("BHQ_TRACEBACK", "1")
    monkeypatch.setattr(paths, "format_paths_table", _raise(ZeroDivisionError("x")))
    assert main(["paths"]) == EXIT_INTERNAL
    err = capsys.readouterr().err
    assert "Traceback" in err and err.rstrip().splitlines()[-1].startswith("bhq: error: ")
