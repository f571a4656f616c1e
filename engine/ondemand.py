"""The one door from a run to the code generator (:mod:`bhq.codegen`): what the user typed,
compiled by the project's emitter, and a model source file generated on first use.

Nothing else in :mod:`bhq.engine` imports :mod:`bhq.codegen`, so this module is where "no
SymPy at run time" is kept: each function below imports the generator inside itself, and
only a run that needs one (a formula typed for ``--path``, ``--trajectory`` or
``--inputs``, a path made of pieces with conditions, a model file not yet in the cache, a
formula path fused with a loop, a model drawn from its source) ever loads SymPy.

Typed formulas: ``"0.2, 0.05*sin(t)"`` → ``u(t) -> (0.2, 0.05 sin t)``, parsed by the safe
parser of :mod:`bhq.codegen.formula` (never evaluated as Python), differentiated
symbolically where the law needs derivatives and emitted as plain-float code.  The code
exec'd by the callers is printed from SymPy expressions built by the whitelisting parser,
never from the user's text.

Bounds
------
Every formula typed for a run (``--inputs`` here, ``--trajectory`` in
:mod:`bhq.engine.tasks.references`, ``--path`` in :mod:`bhq.engine.tasks.paths`) is held to the
same bounds, :func:`bounded`: at most :data:`bhq.codegen.formula.MAX_LENGTH` characters per
formula (checked on the whole text before it is parsed), at most
:data:`bhq.codegen.formula.MAX_OPS` operations with its derivatives (:func:`max_ops`), and
:data:`FORMULA_TIME_LIMIT` seconds of parsing, differentiating and compiling.  Whatever goes
wrong inside (a ``RecursionError`` of a deep tree in the parser, SymPy or the compiler, a
``MemoryError``) is one line (:class:`~bhq.errors.BhqError`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from bhq.engine.limits import wall_clock_limit
from bhq.errors import BhqError

__all__ = [
    "FORMULA_TIME_LIMIT",
    "max_ops",
    "time_functions",
    "bounded",
    "check_length",
    "one_line_failures",
    "path_source",
    "condition_source",
    "reference_source",
    "function_source",
    "fusion_source",
    "model_spec",
    "import_model_toolchain",
    "derive_model",
    "heartbeat",
    "HEARTBEAT",
    "write_atomic",
    "byte_compile",
]

_T = TypeVar("_T")

#: Wall-clock bound (s) on differentiating a typed formula (the size bound MAX_OPS is checked
#: on the derivatives, so without it a formula whose derivatives explode would be refused
#: only after they are built: 10-20 s for a 480-character product of powers).
FORMULA_TIME_LIMIT = 5.0


def max_ops() -> int:
    """The most SymPy operations a typed formula may have with its derivatives.

    Returns
    -------
    int
        :data:`bhq.codegen.formula.MAX_OPS`.
    """
    from bhq.codegen.formula import MAX_OPS

    return MAX_OPS


# == Bounds on a typed formula ============================================================


def check_length(text: str, count: int, what: str) -> None:
    """Refuse a text of ``count`` comma-separated formulas longer than ``count`` formulas of
    the longest accepted length (and their separators), before anything parses it.

    Why on the whole text: :func:`bhq.codegen.formula.parse_formulas` splits the text with
    :func:`ast.parse`/:func:`ast.unparse` before each part's length is checked, and a
    2000-term sum is already too deep for ``ast.unparse``.

    Parameters
    ----------
    text : str
        The formulas as typed.
    count : int
        How many formulas the text holds.
    what : str
        What they are, for the message (``"inputs"``, ``"trajectory"``).

    Raises
    ------
    BhqError
        One line naming the length and the bound.
    """
    from bhq.codegen.formula import MAX_LENGTH

    limit = count * (MAX_LENGTH + 2)
    if isinstance(text, str) and len(text) > limit:
        raise BhqError(
            f"{what} formula: too long ({len(text)} characters; at most {MAX_LENGTH} per "
            f"formula, {limit} for the {count} of them)"
        )


def bounded(work: Callable[[], _T], what: str) -> _T:
    """``work()`` under the bounds of a typed formula (see the module docstring).

    Parameters
    ----------
    work : callable
        The parsing, differentiating and compiling, without arguments.
    what : str
        What the formula is, for the messages.

    Returns
    -------
    object
        What ``work`` returns.

    Raises
    ------
    BhqError
        When ``work`` raises one, runs longer than :data:`FORMULA_TIME_LIMIT` (a
        :class:`bhq.engine.limits.TimeLimitError`), recurses too deeply or runs out of
        memory: one line.
    """
    limit = FORMULA_TIME_LIMIT
    with (
        one_line_failures(what),
        wall_clock_limit(
            limit,
            f"{what} formula: parsing and differentiating it took longer than {limit:g} s and "
            f"was abandoned; simplify it (at most {max_ops()} operations)",
        ),
    ):
        return work()


@contextlib.contextmanager
def one_line_failures(what: str) -> Iterator[None]:
    """A ``RecursionError`` (a tree too deep for the parser, SymPy or the compiler) or a
    ``MemoryError`` while a ``what`` formula is read: one line (:class:`BhqError`).

    Parameters
    ----------
    what : str
        What the formula is, for the message.

    Yields
    ------
    None
        The body runs inside.
    """
    try:
        yield
    except RecursionError:
        raise BhqError(f"{what} formula: nested too deeply (simplify it)") from None
    except MemoryError:
        raise BhqError(f"{what} formula: too large (out of memory); simplify it") from None


# == Formulas typed for a run =============================================================


def time_functions(text: str, count: int, what: str = "inputs") -> Callable[[float], tuple]:
    """``f(t) -> tuple of count floats`` from comma-separated formulas in ``t``.

    Parameters
    ----------
    text : str
        The formulas, e.g. ``"0.2, 0.05*sin(t)"``.
    count : int
        How many there must be (one per input of the model).
    what : str
        What they are, for the messages.

    Returns
    -------
    callable
        ``f(t)``: plain floats; NaN/inf off a formula's domain.  ``f.text`` is ``text``.

    Raises
    ------
    BhqError
        A formula that does not parse, uses a name other than ``t`` (and ``pi``, ``e``),
        is too long or too large, takes too long to compile, or a count other than
        ``count``.
    """
    check_length(text, count, what)
    return bounded(lambda: _time_functions(text, count, what), what)


def _time_functions(text: str, count: int, what: str) -> Callable[[float], tuple]:
    import sympy as sp

    from bhq.codegen import emit
    from bhq.codegen.formula import check_size, parse_formulas

    t = sp.Symbol("t", real=True)
    exprs = parse_formulas(text, {"t": t}, f"{what} formula", count=count, each="one per input")
    check_size(exprs, f"{what} formula")
    fn = emit.Function("time_function", (emit.Arg("t", (t,)),), sp.Matrix(exprs), flat=True)
    namespace: dict = {}
    exec(compile(emit.render_module("", "", [fn]), f"<bhq {what}>", "exec"), namespace)
    fb, f1 = namespace["time_function"], namespace["time_function_1"]

    def f(tt: float) -> tuple:
        try:
            return tuple(float(x) for x in f1((tt,)))
        except (ValueError, ZeroDivisionError, OverflowError):
            # Off the formula's domain (log(t - 1) at t = 0): NaN/inf as NumPy gives, so
            # that the run ends as diverged naming the input instead of a traceback.
            import numpy as np

            with np.errstate(all="ignore"):
                return tuple(float(x) for x in np.asarray(fb(np.array([[float(tt)]])))[0])

    f.text = text  # type: ignore[attr-defined]
    return f


def path_source(text: str) -> tuple[str, object]:
    """The generated code of a path formula ``f(x, y)`` with its derivatives (Eq. 19).

    ``fv = [f, f_x, f_y, f_xx, f_xy, f_yy]`` is differentiated symbolically under
    :data:`FORMULA_TIME_LIMIT` and held to :func:`max_ops` operations, then emitted as the
    module-level functions ``formula_path`` (batch) and ``formula_path_1`` (scalar).

    Parameters
    ----------
    text : str
        The formula as typed (see :func:`bhq.codegen.formula.parse_formula`).

    Returns
    -------
    source : str
        The module text defining ``formula_path`` and ``formula_path_1``.
    function : bhq.codegen.emit.Function
        The emitter's function of ``xy`` (a loop is fused with it,
        :mod:`bhq.engine.model.fusion`).

    Raises
    ------
    BhqError
        A formula the parser rejects, too large, or too slow to differentiate.
    """
    import sympy as sp

    from bhq.codegen import emit
    from bhq.codegen.formula import check_size, parse_formula
    from bhq.codegen.paths import XY, derivatives

    expr = parse_formula(text)
    with wall_clock_limit(
        FORMULA_TIME_LIMIT,
        f"path formula: differentiating it took longer than {FORMULA_TIME_LIMIT:g} s and was "
        "abandoned; simplify it (f and its derivatives may have at most "
        f"{max_ops()} operations)",
    ):
        fvs = derivatives(expr)
        check_size(fvs)
    func = emit.Function("formula_path", (XY,), sp.Matrix(fvs), flat=True)
    return emit.render_module("", "", [func]), func


def condition_source(text: str, what: str) -> str:
    """The generated code of a switching condition ``A < B`` typed by the user (a path made
    of pieces, :mod:`bhq.engine.tasks.paths`): g(x, y), the condition holding where g < 0.

    Parameters
    ----------
    text : str
        One comparison of formulas in x and y (see
        :func:`bhq.codegen.formula.parse_condition`).
    what : str
        What it is, for the messages.

    Returns
    -------
    str
        The module text defining ``condition`` (batch) and ``condition_1`` (scalar).

    Raises
    ------
    BhqError
        A condition the parser rejects, or one too large.
    """
    import sympy as sp

    from bhq.codegen import emit
    from bhq.codegen.formula import check_size, parse_condition
    from bhq.codegen.paths import XY

    g, _ = parse_condition(text, what=what)
    check_size([g], what)
    func = emit.Function("condition", (XY,), sp.Matrix([g]), flat=True)
    return emit.render_module("", "", [func])


def reference_source(text: str) -> str:
    """The generated code of a timed reference ``"XD(t), YD(t)"`` typed by the user:
    ``ref = [x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d]`` (docs/tracking.md §2), differentiated
    symbolically.  Run it under :func:`bounded`.

    Parameters
    ----------
    text : str
        Two formulas in t, comma-separated (metres).

    Returns
    -------
    str
        The module text defining ``reference`` (batch) and ``reference_1`` (scalar).

    Raises
    ------
    BhqError
        Formulas the parser rejects, not two, or too large.
    """
    import sympy as sp

    from bhq.codegen import emit
    from bhq.codegen.formula import check_size, parse_formulas
    from bhq.codegen.paths import T, reference_derivatives

    xd, yd = parse_formulas(text, {"t": T}, "trajectory formula", count=2, each="x_d(t), y_d(t)")
    ref = reference_derivatives(sp.sympify(xd), sp.sympify(yd))
    check_size(ref, "trajectory formula")
    fn = emit.Function("reference", (emit.Arg("t", (T,)),), sp.Matrix(ref), flat=True)
    return emit.render_module("", "", [fn])


def function_source(function: object) -> str:
    """The plain-float text of an emitted function (a formula path's, built at run time):
    :func:`bhq.codegen.emit.render_function`.

    Parameters
    ----------
    function : bhq.codegen.emit.Function
        The function, built by the emitter from what the user typed.

    Returns
    -------
    str
        Its module-level source, the batch form and the ``_1`` scalar form.
    """
    from bhq.codegen.emit import render_function

    return render_function(function)


def fusion_source(*args: object, **kwargs: object) -> str:
    """The text of a generated loop fused with a path at run time:
    :func:`bhq.codegen.emit.fuse_source` (its arguments as they are).

    Parameters
    ----------
    *args, **kwargs
        Those of :func:`bhq.codegen.emit.fuse_source`.

    Returns
    -------
    str
        The fused functions' source.
    """
    from bhq.codegen.emit import fuse_source

    return fuse_source(*args, **kwargs)


# == A model source file, generated on first use ==========================================


def model_spec(source: str) -> object:
    """The :class:`bhq.codegen.model.ModelSpec` of a model source file (SymPy runs: only for
    a model file the user gave, never for a generated module).

    Parameters
    ----------
    source : str
        Path of the model file.

    Returns
    -------
    bhq.codegen.model.ModelSpec
        The model as the file defines it.
    """
    from bhq.codegen.models import load_model

    return load_model(source)


def import_model_toolchain() -> None:
    """Import what loading a model file needs of bhq (SymPy, the model classes, the
    kinematics): in the child of :func:`bhq.engine.model.load.run_model_file`, before its
    time limit starts, as the in-process derivation imported it before its alarm was set."""
    import bhq.codegen.kinematics  # noqa: F401
    import bhq.codegen.model  # noqa: F401
    import bhq.codegen.models  # noqa: F401


def derive_model(
    path: Path, emit: Callable[[Any], None], command: str | None = None
) -> tuple[str, str]:
    """Import a model source file, derive it and render its generated module (SymPy).

    Runs in the child of :func:`bhq.engine.model.load.derive_source` (the file is user
    code).  Emits ``("loaded", name)`` once the file has imported and its model is valid
    (its joints on known bodies), before the derivation, which is what takes time.

    Parameters
    ----------
    path : Path
        The model source file (defining ``MODEL = ModelSpec(...)``).
    emit : callable
        ``emit(event)``: sends plain data to the parent.
    command : str or None
        The header's "Regenerate with" line (default:
        :func:`bhq.codegen.pipeline.module_text`'s).

    Returns
    -------
    name : str
        The model's name.
    text : str
        The generated module's text.
    """
    from bhq.codegen.kinematics import kinematics
    from bhq.codegen.models import load_model as load_source

    spec = load_source(str(path))  # imports the file, validates its MODEL
    kinematics(spec)  # joints on unknown bodies stop here, before the notice
    emit(("loaded", spec.name))
    # Ticks only from here: an event before "loaded" would make a child that dies at
    # import look as if it had died during its derivation.
    with heartbeat(emit):
        # The pipeline is imported after the notice: its import is part of the derivation
        # (bounded with it), not of loading the user's file.
        from bhq.codegen.pipeline import derive, module_text

        d = derive(spec, source=path)
        return spec.name, module_text(d, command=command)


#: Seconds between two heartbeats of a derivation (what its parent's progress line counts).
HEARTBEAT = 1.0


@contextlib.contextmanager
def heartbeat(emit: Callable[[Any], None], every: float = HEARTBEAT) -> Iterator[Callable]:
    """``emit(("tick", seconds))`` from a thread every ``every`` s while the block runs.

    The parent of a derivation waits on its pipe; the ticks wake it to report progress
    (the SymPy derivation itself says nothing for tens of seconds).  The block gets
    ``emit`` behind the ticks' lock (one frame at a time on the pipe) and the thread is
    joined before the block's result is sent.

    Parameters
    ----------
    emit : callable
        ``emit(event)``: sends plain data to the parent.
    every : float
        Seconds between two ticks.

    Returns
    -------
    context manager
        Yields the locked ``emit``.
    """
    import threading
    import time

    lock = threading.Lock()

    def locked(event: Any) -> None:
        with lock:
            emit(event)

    stop = threading.Event()
    t0 = time.monotonic()

    def beat() -> None:
        while not stop.wait(every):
            locked(("tick", time.monotonic() - t0))

    thread = threading.Thread(target=beat, name="bhq-heartbeat", daemon=True)
    thread.start()
    try:
        yield locked
    finally:
        stop.set()
        thread.join()


def write_atomic(files: dict[Path, str]) -> list[Path]:
    """Write every file or none (:func:`bhq.codegen.emit.write_atomic`).

    Parameters
    ----------
    files : dict of Path to str
        Each file's new text.

    Returns
    -------
    list of Path
        The files whose contents changed.

    Raises
    ------
    OSError
        A file cannot be written (nothing is left changed).
    """
    from bhq.codegen.emit import write_atomic as write

    return write(files)


def byte_compile(paths: Iterable[Path]) -> None:
    """Write the bytecode cache of generated modules now, best effort
    (:func:`bhq.codegen.emit.byte_compile`).

    Parameters
    ----------
    paths : iterable of Path
        The module files (other files are skipped).
    """
    from bhq.codegen.emit import byte_compile as compile_

    compile_(paths)
