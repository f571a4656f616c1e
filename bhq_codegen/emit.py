"""Code emission: SymPy expressions → plain NumPy/``math`` Python modules.

Every generated function is emitted twice from one common-subexpression
elimination (CSE) of its outputs:

* a batch version on NumPy arrays, where each argument may carry leading batch
  dimensions (``q`` of shape ``(5,)`` or ``(N, 5)``) that broadcast against each
  other, and
* a scalar version on Python floats with :mod:`math`, which the batch version
  dispatches to when every argument is one-dimensional: for a single state the
  per-call cost of NumPy ufuncs on 0-d arrays dominates, and ``math`` is several
  times faster.

``Min``/``Max`` (the saturations of a law) print as Python's ``min``/``max`` in the scalar
version and as nested ``numpy.minimum``/``numpy.maximum`` (which broadcast) in the batch
version; on finite inputs both give the same numbers.

The emitted text is deterministic: CSE symbols are numbered in order, outputs
are emitted in row-major order and nothing depends on hash order.  Files are
written atomically (all files are first written to temporary names in the
target directory, then renamed), so a failure halfway through leaves the
previous files in place.
"""

from __future__ import annotations

import difflib
import hashlib
import os
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import sympy as sp
from sympy.printing.numpy import NumPyPrinter
from sympy.printing.pycode import PythonCodePrinter

__all__ = [
    "Switch",
    "Arg",
    "Function",
    "header",
    "render_function",
    "render_module",
    "write_atomic",
    "diff_files",
    "count_ops",
    "source_hash",
    "fuse",
    "fuse_source",
    "byte_compile",
]


@dataclass(frozen=True)
class Arg:
    """One argument of a generated function: a vector of scalar symbols.

    Parameters
    ----------
    name : str
        Argument name in the generated signature (``"q"``).
    symbols : sequence of sympy.Symbol
        The symbols the vector holds, in order; ``q[..., i]`` is ``symbols[i]``.
    doc : str
        One line for the docstring (units, meaning).
    """

    name: str
    symbols: tuple[sp.Symbol, ...]
    doc: str = ""


@dataclass(frozen=True)
class Function:
    """A function to generate.

    Parameters
    ----------
    name : str
        Public name.
    args : sequence of Arg
        Arguments, in signature order.
    expr : sympy.Matrix or sympy.Expr
        Output.  A scalar expression gives a scalar (or batch of scalars); a
        column matrix ``(n, 1)`` gives a vector of shape ``(..., n)``; any other
        matrix gives an array of shape ``(..., rows, cols)``.
    doc : str
        Docstring body (the mathematics, with the paper's equation numbers).
    stages : sequence of sequence of (Symbol, Expr)
        A straight-line program computed before the outputs: each stage is a block of
        named intermediate values (in the arguments and earlier stages), CSE'd as one;
        the outputs may use the names.  Used where a structure must survive (e.g. a
        linear solve on the entries of a matrix, not on their expressions).
    flat : bool
        Closed-loop style: the output is a column of scalars, returned by the scalar
        version ``<name>_1`` (public) as a plain tuple of floats, by the batch version
        as an array ``(..., n)``.  The scalar version takes sequences of floats
        (lists; NumPy arrays work, slower) and packs nothing.
    """

    name: str
    args: tuple[Arg, ...]
    expr: sp.Basic
    doc: str = ""
    extra: dict = field(default_factory=dict)
    stages: tuple = ()
    flat: bool = False

    @property
    def scalar_name(self) -> str:
        return f"{self.name}_1" if self.flat else f"_{self.name}_1"


def count_ops(exprs: Iterable[sp.Basic]) -> int:
    """Number of arithmetic operations and function calls (``sympy.count_ops``)."""
    return int(sum(sp.count_ops(e) for e in exprs))


class Switch(sp.Function):
    """The sliding-mode switching function: sat(s/w) = clip(s/w, −1, 1) for w > 0, sgn(s) for w = 0.

    Printed as a call of the helpers ``_switch`` (scalar) / ``_switch_np`` (batch), which
    :func:`render_module` adds to any module that uses it.
    """

    nargs = 2


_HELPERS = {
    "_switch(": '''
def _switch(s, w):
    """sat(s/w) for w > 0, sgn(s) (sgn(0) = 0) for w = 0."""
    if w > 0:
        return min(1.0, max(-1.0, s / w))
    return 1.0 if s > 0 else (-1.0 if s < 0 else 0.0)
''',
    "_switch_np(": '''
def _switch_np(s, w):
    """Batch form of _switch."""
    s, w = numpy.broadcast_arrays(numpy.asarray(s, dtype=float), numpy.asarray(w, dtype=float))
    pos = w > 0
    return numpy.where(pos, numpy.clip(s / numpy.where(pos, w, 1.0), -1.0, 1.0), numpy.sign(s))
''',
}


class _MathPrinter(PythonCodePrinter):
    """Prints ``math.sin(x)`` etc.; integer powers as repeated products are left to Python."""

    def _print_Switch(self, expr):
        return f"_switch({self._print(expr.args[0])}, {self._print(expr.args[1])})"

    def _print_Pow(self, expr, rational=False):
        # sqrt via math.sqrt is faster and exact-rounded; x**-1 as 1/x.
        if expr.exp == sp.S.Half:
            return f"math.sqrt({self._print(expr.base)})"
        # The square of a name as a product (parenthesised: it may stand in a denominator):
        # one rounding, like pow, at a third of its cost on floats (the scalar forms' hot
        # path); other powers stay pow.
        if isinstance(expr.base, sp.Symbol) and expr.exp == 2:
            b = self._print(expr.base)
            return f"({b}*{b})"
        return super()._print_Pow(expr, rational=rational)


class _NumpyPrinter(NumPyPrinter):
    def __init__(self, settings=None):
        super().__init__(settings={"fully_qualified_modules": True, **(settings or {})})

    def _print_Switch(self, expr):
        return f"_switch_np({self._print(expr.args[0])}, {self._print(expr.args[1])})"

    # SymPy prints Min/Max as functools.reduce(numpy.minimum, [...]), which needs an import the
    # generated modules do not have; nested numpy.minimum/maximum broadcast the same way.
    def _nested(self, fn: str, args) -> str:
        out = self._print(args[-1])
        for a in reversed(args[:-1]):
            out = f"numpy.{fn}({self._print(a)}, {out})"
        return out

    def _print_Min(self, expr):
        return self._nested("minimum", expr.args)

    def _print_Max(self, expr):
        return self._nested("maximum", expr.args)


def _shape(expr: sp.Basic) -> tuple[int, ...]:
    if isinstance(expr, sp.MatrixBase):
        if expr.cols == 1:
            return (expr.rows,)
        return (expr.rows, expr.cols)
    return ()


def _entries(expr: sp.Basic) -> list[sp.Expr]:
    if isinstance(expr, sp.MatrixBase):
        return list(expr)  # row-major
    return [sp.sympify(expr)]


def _index(shape: tuple[int, ...], k: int) -> tuple[int, ...]:
    if len(shape) == 0:
        return ()
    if len(shape) == 1:
        return (k,)
    return divmod(k, shape[1])


def _cse(entries: list[sp.Expr], syms=None):
    syms = sp.numbered_symbols("_x") if syms is None else syms
    repl, reduced = sp.cse(entries, symbols=syms, optimizations="basic", order="canonical")
    return repl, reduced


def _propagate(named, outputs):
    """Constants and aliases of a program folded into what uses them.

    A named value that is a number or a bare symbol (``_m01 = 0``, ``_dq2 = dbeta``) is
    substituted into the later values and the outputs instead of being assigned, so that
    SymPy drops what it zeroes (an LDLᵀ solve of a diagonal M̄ keeps no off-diagonal work).
    Values are taken in program order; a stage may only use earlier names.
    """
    sub: dict = {}
    kept = []
    for a, b in named:
        b = b.xreplace(sub) if sub else b
        if b.is_number or isinstance(b, sp.Symbol):
            sub[a] = b
        else:
            kept.append((a, b))
    if sub:
        outputs = [e.xreplace(sub) for e in outputs]
    return kept, outputs


def _program(fn: Function):
    """The function as a straight-line program: a list of (symbol, expr) and the outputs.

    One CSE runs over every named intermediate of the stages and the outputs; the
    common subexpressions and the named values are then emitted in a dependency order
    (stable: CSE's order wherever it is already valid), since a named value may use
    earlier names and a common subexpression may contain a name.
    """
    named, outputs = _propagate(
        [(a, b) for stage in fn.stages for (a, b) in stage], _entries(fn.expr)
    )
    names = [a for a, _ in named]
    prefix = fn.extra.get("cse_prefix", "_x")
    repl, reduced = _cse([b for _, b in named] + outputs, sp.numbered_symbols(prefix))
    items = list(repl) + list(zip(names, reduced[: len(names)], strict=True))
    keys = {s for s, _ in items}
    order: list[tuple[sp.Symbol, sp.Expr]] = []
    defined: set[sp.Symbol] = set()
    pending = items
    while pending:
        rest = []
        for sym, val in pending:
            if (val.free_symbols & keys) - defined:
                rest.append((sym, val))
            else:
                order.append((sym, val))
                defined.add(sym)
        if len(rest) == len(pending):
            raise ValueError(f"{fn.name}: the program's stages depend on each other cyclically")
        pending = rest
    return order, reduced[len(names) :]


def _used(exprs: Sequence[sp.Basic]) -> set[sp.Symbol]:
    out: set[sp.Symbol] = set()
    for e in exprs:
        out |= e.free_symbols
    return out


@dataclass
class _Body:
    """What both versions of a generated function are printed from: one CSE'd program."""

    fn: Function
    shape: tuple[int, ...]
    prog: list  # (symbol, expr) in dependency order
    reduced: list  # the outputs, in the program's symbols
    used: set  # the argument symbols the program reads
    clash: set  # argument names a used symbol shares (the coordinate y and the state y)

    @property
    def argnames(self) -> str:
        return ", ".join(a.name for a in self.fn.args)

    @property
    def ops(self) -> int:
        return count_ops([r for _, r in self.prog]) + count_ops(self.reduced)


def _unpack(b: _Body, numpy_form: bool) -> list[str]:
    """The lines that bind the used symbols from the arguments."""
    fn, used, clash = b.fn, b.used, b.clash
    lines = []
    if not numpy_form and fn.flat:
        lines += [f"    _in_{n} = {n}" for n in (a.name for a in fn.args) if n in clash]
    for a in fn.args:
        if not numpy_form and fn.flat:
            if any(s in used for s in a.symbols):
                names = [str(s) if s in used else "_" for s in a.symbols]
                src = f"_in_{a.name}" if a.name in clash else a.name
                lines.append(f"    {', '.join(names)}{',' if len(names) == 1 else ''} = {src}")
            continue
        for i, s in enumerate(a.symbols):
            if s in used:
                # From a private alias: a symbol may share an argument's name (the
                # coordinate y and the state y).
                src = f"_in_{a.name}[..., {i}]" if numpy_form else f"_in_{a.name}[{i}]"
                lines.append(f"    {s} = {src}")
    return lines


def _scalar_return(b: _Body, mp: _MathPrinter) -> list[str]:
    """The scalar version's return: a tuple (flat), a float, or a NumPy vector or matrix."""
    shape, reduced = b.shape, b.reduced
    if b.fn.flat:
        items = ", ".join(mp.doprint(r) for r in reduced)
        return [f"    return ({items}{',' if len(reduced) == 1 else ''})"]
    if shape == ():
        return [f"    return {mp.doprint(reduced[0])}"]
    if len(shape) == 1:
        items = ", ".join(mp.doprint(r) for r in reduced)
        return [f"    return numpy.array([{items}], dtype=float)"]
    rows = []
    for r in range(shape[0]):
        items = ", ".join(mp.doprint(reduced[r * shape[1] + c]) for c in range(shape[1]))
        rows.append(f"        [{items}],")
    return ["    return numpy.array([", *rows, "    ], dtype=float)"]


def _scalar_version(b: _Body) -> list[str]:
    """``<name>_1``: the program on floats with :mod:`math`."""
    fn, mp = b.fn, _MathPrinter()
    lines = [f"def {fn.scalar_name}({b.argnames}):"]
    if fn.flat:
        lines.append(
            f'    """Scalar form of :func:`{fn.name}`: sequences of floats in, a tuple out."""'
        )
    else:
        for a in fn.args:
            if any(s in b.used for s in a.symbols):
                lines.append(f"    _in_{a.name} = {a.name}.tolist()")
    lines += _unpack(b, False)
    lines += [f"    {sym} = {mp.doprint(val)}" for sym, val in b.prog]
    return lines + _scalar_return(b, mp)


def _batch_docstring(b: _Body) -> list[str]:
    """The batch version's numpydoc docstring: the mathematics, arguments and output shape."""
    fn, shape = b.fn, b.shape
    doc = fn.doc.strip("\n")
    argdoc = "\n".join(
        f"    {a.name} : array_like, shape (..., {len(a.symbols)})\n"
        f"        [{', '.join(str(s) for s in a.symbols)}]{'; ' + a.doc if a.doc else ''}"
        for a in fn.args
    )
    out_shape = "(...)" if shape == () else "(..., " + ", ".join(str(n) for n in shape) + ")"
    lines = [("    " + ln).rstrip() for ln in doc.split("\n")] if doc else [""]
    lines[0] = '    """' + lines[0].strip()
    lines += ["", "    Parameters", "    ----------", *argdoc.split("\n"), ""]
    lines += ["    Returns", "    -------", f"    numpy.ndarray, shape {out_shape}", '    """']
    return lines


def _batch_version(b: _Body) -> list[str]:
    """``<name>``: the program on NumPy arrays with leading batch dimensions, dispatching to
    the scalar version for one-dimensional arguments."""
    fn, shape, reduced, npp = b.fn, b.shape, b.reduced, _NumpyPrinter()
    lines = [f"def {fn.name}({b.argnames}):", *_batch_docstring(b), f"    # Total ops: {b.ops}"]
    lines += [f"    _in_{a.name} = numpy.asarray({a.name}, dtype=float)" for a in fn.args]
    cond = " and ".join(f"_in_{a.name}.ndim == 1" for a in fn.args)
    lines.append(f"    if {cond}:")
    if fn.flat:
        targs = ", ".join(f"_in_{a.name}.tolist()" for a in fn.args)
        lines.append(f"        return numpy.array({fn.scalar_name}({targs}), dtype=float)")
    else:
        lines.append(
            f"        return {fn.scalar_name}({', '.join(f'_in_{a.name}' for a in fn.args)})"
        )
    bshape = ", ".join(f"_in_{a.name}.shape[:-1]" for a in fn.args)
    lines.append(f"    _shape = numpy.broadcast_shapes({bshape})")
    lines += _unpack(b, True)
    lines += [f"    {sym} = {npp.doprint(val)}" for sym, val in b.prog]
    if shape == ():
        return lines + [
            f"    return numpy.broadcast_to({npp.doprint(reduced[0])}, _shape).astype(float)"
        ]
    lines.append(f"    _out = numpy.zeros(_shape + {shape!r})")
    for k, r in enumerate(reduced):
        if r == 0:
            continue
        idx = ", ".join(str(i) for i in _index(shape, k))
        lines.append(f"    _out[..., {idx}] = {npp.doprint(r)}")
    return lines + ["    return _out"]


def render_function(fn: Function) -> str:
    """Return the source text of ``fn`` (batch version and scalar version)."""
    prog, reduced = _program(fn)
    used = _used([r for _, r in prog] + list(reduced))
    # A symbol may share an argument's name (the coordinate y and the state y): the scalar
    # form then unpacks from a private alias, so that no name changes its type (numba).
    clash = {str(s) for s in used} & {a.name for a in fn.args}
    b = _Body(fn, _shape(fn.expr), prog, list(reduced), used, clash)
    return "\n".join(_batch_version(b)) + "\n\n\n" + "\n".join(_scalar_version(b)) + "\n"


def fuse(fn: Function, arg: str, values: Sequence[sp.Expr], name: str, doc: str = "") -> Function:
    """``fn`` with the vector argument ``arg`` computed inside it from the other arguments.

    ``values[i]`` (an expression in the other arguments' symbols) replaces ``arg``'s i-th
    symbol: a constant is substituted into every expression (SymPy drops what it zeroes), any
    other value becomes a named intermediate of a first stage, so the result is one
    straight-line program from one CSE over the values, the stages and the outputs (no
    call, no tuple in between).  Used to fuse a built-in path's derivatives into a closed
    loop (:mod:`bhq.codegen.loops`).
    """
    a = next(x for x in fn.args if x.name == arg)
    vals = [sp.sympify(v) for v in values]
    if len(vals) != len(a.symbols):
        raise ValueError(f"{fn.name}: {len(vals)} values for the {len(a.symbols)} of {arg}")
    const = {s: v for s, v in zip(a.symbols, vals, strict=True) if v.is_number}
    first = tuple((s, v) for s, v in zip(a.symbols, vals, strict=True) if not v.is_number)
    stages = tuple(tuple((k, e.xreplace(const)) for k, e in st) for st in fn.stages)
    if first:
        stages = (first + (stages[0] if stages else ()),) + stages[1:]
    args = tuple(x for x in fn.args if x.name != arg)
    expr = fn.expr.xreplace(const)
    return Function(name, args, expr, doc or fn.doc, dict(fn.extra), stages, fn.flat)


def fuse_source(loop_source: str, loop_name: str, path: Function, name: str) -> str:
    """The scalar form of a generated closed loop with a path argument, fused with a path
    given as a :class:`Function` of ``xy`` (run time: a formula path, SymPy only for it).

    ``loop_source`` is the text of the generated module holding ``<loop_name>_1(y, fv, …)``
    (flat, :func:`render_function`); the result is the text of ``<name>_1`` taking the same
    arguments without ``fv``: the path's straight-line program (its own CSE, on private
    names) at the state's (x, y), then the loop's program.  No call and no tuple in between,
    the same as the built-in paths' fused forms (:func:`fuse`), whose single CSE the run
    time cannot redo without the model's derivation.
    """
    import ast

    tree = ast.parse(loop_source)
    node = next(
        (n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == f"{loop_name}_1"),
        None,
    )
    if node is None:
        raise ValueError(f"no scalar form {loop_name}_1 in the module")
    lines = loop_source.splitlines()[node.lineno - 1 : node.end_lineno]
    argnames = [a.arg for a in node.args.args]
    if "fv" not in argnames or argnames[0] != "y":
        raise ValueError(f"{loop_name}_1 has no path argument fv after the state y")
    unpack = [i for i, ln in enumerate(lines) if ln.endswith(" = fv")]
    if len(unpack) != 1:
        raise ValueError(f"{loop_name}_1 does not unpack fv once")
    targets = lines[unpack[0]].strip()[: -len(" = fv")]
    (xy,) = path.args
    priv = tuple(sp.Symbol(f"_p{s.name}", real=True) for s in xy.symbols)
    pfn = Function(
        "_path", (Arg("xy", priv),), path.expr.xreplace(dict(zip(xy.symbols, priv, strict=True))),
        stages=path.stages, flat=True, extra={"cse_prefix": "_pc"},
    )  # fmt: skip
    prog, reduced = _program(pfn)
    mp = _MathPrinter()
    used = _used([r for _, r in prog] + list(reduced))
    body = []
    if any(s in used for s in priv):
        names = [str(s) if s in used else "_" for s in priv]
        body.append(f"    {', '.join(names)} = y[0], y[1]")
    body += [f"    {sym} = {mp.doprint(val)}" for sym, val in prog]
    body.append(f"    {targets} = {', '.join(mp.doprint(r) for r in reduced)}")
    rest = [a for a in argnames if a != "fv"]
    head = [
        f"def {name}_1({', '.join(rest)}):",
        f'    """{loop_name}_1 fused with a path: the arguments without fv, a tuple out."""',
    ]
    start = 1
    if len(lines) > 1 and lines[1].lstrip().startswith('"""'):
        start = 2
    # The path first: the loop may rebind the name y (a coordinate) when it unpacks the state.
    out = head + body + lines[start : unpack[0]] + lines[unpack[0] + 1 :]
    return "\n".join(out) + "\n"


def source_hash(*files: Path) -> str:
    """First 16 hex digits of the sha256 over the files' bytes, in order (for headers)."""
    h = hashlib.sha256()
    for f in files:
        h.update(Path(f).read_bytes())
    return h.hexdigest()[:16]


def header(source: str, command: str, sympy_version: str, source_hash: str, title: str) -> str:
    """The "generated — do not edit" header put at the top of every generated file."""
    return (
        "# " + "-" * 76 + "\n"
        f"# generated by `bhq generate` from {source} — do not edit.\n"
        f"# Regenerate with: {command}\n"
        f"# SymPy {sympy_version}; source sha256 {source_hash}\n"
        "# " + "-" * 76 + "\n"
        f'"""{title}"""\n'
    )


def render_module(
    head: str, preamble: str, functions: Sequence[Function], epilogue: str = ""
) -> str:
    """Assemble a module: header, imports/constants (``preamble``), functions."""
    parts = [head, "\nimport math  # noqa: F401\n\nimport numpy\n"]
    if preamble.strip():
        parts.append("\n" + preamble.strip("\n") + "\n")
    bodies = [render_function(fn) for fn in functions]
    for key, helper in _HELPERS.items():
        if any(key in b for b in bodies):
            parts.append("\n\n" + helper.strip("\n") + "\n")
    for body in bodies:
        parts.append("\n\n" + body)
    if epilogue:
        parts.append("\n\n" + epilogue.strip("\n") + "\n")
    return "".join(parts)


def _umask() -> int:
    """The process's umask (read by setting it and setting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomic(files: dict[Path, str]) -> list[Path]:
    """Write every file or none; return the files whose contents changed.

    All new contents are first written to temporary files beside their targets
    (same file system, so each rename is atomic).  Only when every temporary
    file is complete are they renamed over the targets; if a rename fails, the
    files already replaced are restored from their previous contents, so the
    directory is left exactly as it was.

    Guarantees: no temporary file is left behind, whatever fails (a full disk while
    writing one included); every file written has mode ``0o666 & ~umask`` (0644 under
    umask 022), as any file a program creates, not mkstemp's private 0600.
    """
    changed = [p for p, text in files.items() if not p.exists() or _read(p) != text]
    previous = {p: (p.read_bytes() if p.exists() else None) for p in changed}
    mode = 0o666 & ~_umask()
    tmps: list[tuple[Path, Path]] = []
    done: list[Path] = []
    try:
        for p in changed:
            p.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
            # Registered before the first byte: a write that fails (ENOSPC) must still
            # have its temporary file removed below.
            tmps.append((Path(tmp), p))
            with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
                os.fchmod(fh.fileno(), mode)
                fh.write(files[p])
        for tmp, p in tmps:
            os.replace(tmp, p)
            done.append(p)
    except BaseException:
        for p in done:
            old = previous[p]
            if old is None:
                p.unlink(missing_ok=True)
            else:
                p.write_bytes(old)
        raise
    finally:
        for tmp, _ in tmps:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
    return changed


def _read(p: Path) -> str | None:
    """A file's text, or ``None`` where it is not UTF-8 text (a binary file: it differs)."""
    try:
        return p.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError):
        return None


def byte_compile(paths: Iterable[Path]) -> None:
    """Write the bytecode cache of generated modules now (best effort).

    A generated model module is large (its fused closed loops); compiling its source costs
    a run a tenth of a second each time where Python does not write bytecode by itself
    (``PYTHONDONTWRITEBYTECODE``, read-only trees), and reading a cached one costs nothing.
    """
    import py_compile

    for p in paths:
        if str(p).endswith(".py"):
            try:
                py_compile.compile(str(p), doraise=True)
            except (OSError, py_compile.PyCompileError):
                pass


def diff_files(files: dict[Path, str]) -> dict[Path, str]:
    """Unified diffs between the files on disk and the expected texts (only differing ones)."""
    out: dict[Path, str] = {}
    for p, text in files.items():
        old = p.read_text(encoding="utf-8", errors="replace") if p.exists() else ""
        if old != text:
            d = difflib.unified_diff(
                old.splitlines(keepends=True),
                text.splitlines(keepends=True),
                fromfile=f"{p} (on disk)",
                tofile=f"{p} (derived now)",
            )
            out[p] = "".join(d)
    return out
