"""One loop's compiled module: its generated functions and bindings as text, cached on disk,
and the kernels bound to it.

Text
----
The generated scalar forms a loop needs (the closed loop fused with its path,
:mod:`bhq.engine.model.fusion`; the path itself; ``singular_margin``; for a set-valued law
its implicit and advance pieces and ``plant``) are plain ``math`` and arithmetic, and
compile as they are in numba's nopython mode.  :func:`binding_source` cuts their text from
the generated module (or takes the run-time fusion's), and adds the few lines that bind
them to the kernels (:mod:`bhq.engine.integrate.compiled.bound`: each call with the
generated argument order, each output copied by literal index).

Kernels
-------
:func:`bind` puts every kernel (the ``__all__`` of :data:`KERNELS`' modules) into the loop's
module: a copy of the kernel's function whose globals are that module's, so that a kernel's
call of ``stage`` or ``nmax`` is the loop's binding or the bound kernel, compiled with
``numba.njit`` (backend ``"numba"``) or run by CPython as it is (``"python"``).  The kernels
are written once, in ordinary modules; the text holds only what differs between loops.

Cache
-----
numba caches compiled code beside the source file it compiled, so the text is a file,
written once to ``<bhq cache>/numba/bhq_<sha256>.py`` (:func:`bhq.engine.model.load.cache_dir`),
named by the hash of its text, which names the hash of the kernels' sources too
(:func:`kernel_digest`): a regenerated model or an edited kernel gives a new file, never a
stale cache.  The kernels' copies are compiled as functions of that file (their code
object's file name is the text's), so numba's own cache for all of them sits in its
``__pycache__``; a damaged cache entry is compiled again (:func:`guard_cache`).

Interpreted
-----------
The same module also runs in CPython, numba's ``njit`` taken as the identity (backend
``"python"``): for a batch of one a step costs NumPy a few dozen array calls on rows of
one, the kernels a few scalar calls.  CPython raises where NumPy's rules give inf or nan
(a division by zero, ``math.sqrt`` of a negative number): the caller then runs the NumPy
scheme instead.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import sys
import types
import weakref
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

from bhq.engine.integrate.compiled import (
    bound,
    common,
    kernels_dop853,
    kernels_rk4,
    kernels_setvalued,
)
from bhq.engine.model.schemes import law_scheme
from bhq.errors import BhqError

__all__ = ["KERNELS", "JIT", "jit_options", "cut_functions", "parameters", "path_source",
           "loop_source", "setvalued_scheme", "binding_source", "kernel_digest", "bind", "load",
           "guard_cache"]  # fmt: skip

#: The modules whose ``__all__`` are kernels, bound into every loop's module.
KERNELS = (common, kernels_rk4, kernels_setvalued, kernels_dop853)

#: numba's options for everything compiled: cached on disk; the GIL released (a step check
#: runs its pilot robots in threads); NumPy's floating-point rules (inf/nan, no
#: ZeroDivisionError), as the NumPy path; and no reference counting (numba's runtime, NRT,
#: off): the kernels never allocate, every array is the caller's, so counting references
#: to them is pure cost — an atomic increment and decrement for every array a kernel
#: passes on or takes out of a tuple, a third of a set-valued step's time.
JIT = {"cache": True, "nogil": True, "error_model": "numpy", "_nrt": False}

_HEADER = '"""bhq compiled backend (bhq.engine.integrate.compiled): generated, do not edit."""'
#: What a binding may pass to a generated loop (names of the generated arguments).
_LOOP_ARGS = {"y", "d", "g", "pc", "pp", "dP"}
_SETVALUED_ARGS = _LOOP_ARGS | {"h", "sz"}


def jit_options() -> dict[str, Any]:
    """:data:`JIT` for the installed numba (which is imported): without ``_nrt`` where numba
    does not know that option (the kernels, which never allocate, run with reference
    counting then, only slower).

    Returns
    -------
    dict
        Keyword arguments of ``numba.njit``.
    """
    from numba.core.options import DefaultOptions

    return {k: v for k, v in JIT.items() if k != "_nrt" or hasattr(DefaultOptions, "_nrt")}


def _decorator(options: dict[str, Any], inline: bool) -> str:
    args = [f"{k}={v!r}" for k, v in options.items()] + (['inline="always"'] if inline else [])
    return f"@numba.njit({', '.join(args)})"


# -- cutting the generated text ----------------------------------------------------------------
_PARSED: dict[str, dict[str, str]] = {}


def cut_functions(text: str, names: set[str]) -> dict[str, str]:
    """The source of the top-level functions ``names`` of a module's text (parsed once).

    Parameters
    ----------
    text : str
        A generated module's text.
    names : set of str
        The functions wanted.

    Returns
    -------
    dict
        Name → source, in sorted order (the text is stable).

    Raises
    ------
    BhqError
        A function is not in the text.
    """
    key = hashlib.sha256(text.encode()).hexdigest()
    table = _PARSED.get(key)
    if table is None:
        table = _PARSED[key] = _split(text)
    out = {n: table[n] for n in sorted(names) if n in table}
    missing = names - set(out)
    if missing:
        raise BhqError(f"the generated module has no {', '.join(sorted(missing))}")
    return out


def _split(text: str) -> dict[str, str]:
    # Generated text: a top-level function runs from its "def" to the next line that starts
    # in column 0 (a line scan: ast.parse of a model module takes 0.4 s).
    lines = text.splitlines()
    table: dict[str, str] = {}
    start = None
    for i, ln in enumerate([*lines, "#"]):
        if ln and not ln[0].isspace() and not ln.startswith(")"):
            if start is not None:
                body = lines[start:i]
                while body and not body[-1].strip():
                    body.pop()
                table[body[0][4:].split("(", 1)[0]] = "\n".join(body)
                start = None
            if ln.startswith("def "):
                start = i
    return table


def parameters(source: str) -> tuple[str, ...]:
    """The parameter names of a generated function, from its source.

    Parameters
    ----------
    source : str
        The function's text (``def name(a, b, ...):`` first).

    Returns
    -------
    tuple of str
        Its parameters, in order.
    """
    match = re.match(r"def \w+\(([^)]*)\)", source)
    if match is None:
        raise BhqError(f"cannot read the arguments of {source.splitlines()[0]!r}")
    return tuple(p.strip() for p in match.group(1).split(",") if p.strip())


def path_source(path: Any) -> tuple[str, str]:
    """The path's scalar form: ``(name, text)``.

    Parameters
    ----------
    path : PathFunction
        A built-in path or a formula.

    Returns
    -------
    tuple of str
        Its generated function's name and source.
    """
    if path.builtin:
        from bhq.generated import paths as gen

        name = f"{path.name.replace('-', '_')}_1"
        text = Path(gen.__file__).read_text(encoding="utf-8")
        return name, cut_functions(text, {name})[name]
    from bhq.engine.ondemand import function_source

    name = f"{path.function.name}_1"
    return name, cut_functions(function_source(path.function), {name})[name]


def loop_source(loop: Any, name: str) -> tuple[str, str]:
    """The scalar form of the generated loop ``name`` fused with the loop's path.

    Parameters
    ----------
    loop : Loop
        A closed loop on a single path.
    name : str
        The generated loop (``rhs_<controller>`` or a set-valued law's piece).

    Returns
    -------
    tuple of str
        The fused function's name and source.
    """
    from bhq.engine.model.fusion import fused, module_source

    f = fused(loop.model.module, name, loop.path)
    fname = f"{f.name}_1"
    if f.source is not None:
        return fname, cut_functions(f.source, {fname})[fname]
    if f.name == name:  # an old module without fused forms
        raise BhqError("the generated module has no fused loops; regenerate it")
    return fname, cut_functions(module_source(loop.model.module), {fname})[fname]


def setvalued_scheme(loop: Any) -> dict[str, Any] | None:
    """The loop's set-valued step, or None for a law without one.

    Parameters
    ----------
    loop : Loop
        The loop.

    Returns
    -------
    dict or None
        ``functions`` (``{"implicit": name, "advance": name}``, the generated pieces of the
        step) and, where the law has one, ``smoothed_by`` (the gain that is the boundary
        layer's width): the law's ``SCHEMES`` entry, also where a boundary layer smooths the
        loop, whose resolved ``loop.scheme`` is then the smoothed one (a batch of it still
        runs the linear-implicit Euler on these pieces).
    """
    scheme = law_scheme(loop)
    if not scheme.get("functions"):
        return None
    return {k: scheme[k] for k in ("functions", "smoothed_by") if k in scheme}


# -- the loop's text ---------------------------------------------------------------------------
def _call(fn: str, names: tuple[str, ...], allowed: set[str]) -> str:
    """``fn(<its generated arguments>)``: the binding's variables are named as the generated
    arguments."""
    bad = [n for n in names if n not in allowed]
    if bad:
        raise BhqError(f"the compiled backend cannot pass {', '.join(bad)} to {fn}")
    return f"{fn}({', '.join(names)})"


def _stage_lines(loop: Any, fn: str, names: tuple[str, ...]) -> list[str]:
    """:func:`bhq.engine.integrate.compiled.bound.stage` for the loop."""
    sl, m = loop.slices, loop.model
    L = ["def stage(y, params, d, dy, tau):", "    pp, dP, g, pc = params",
         f"    o = {_call(fn, names, _LOOP_ARGS)}"]  # fmt: skip
    L += [f"    dy[{k}] = o[{k}]" for k in range(loop.n_y)]
    if not loop.kinematic:
        L += [f"    tau[{k}] = o[{sl['tau'].start + k}]" for k in range(m.n_u)]
    L += ["    an = 0.0", "    rz = True"]
    for k in range(sl["a"].start, sl["a"].stop):
        L += [f"    an = nmax(an, abs(o[{k}]))", f"    rz = rz and o[{k}] == 0.0"]
    L += ["    if an != an:", "        an = math.inf", "    vn = 0.0"]
    if loop.kinematic:
        L += [f"    vn = nmax(vn, abs(o[{sl['vc'].start + k}]))" for k in range(2)]
    else:
        L += [f"    vn = nmax(vn, abs(y[{m.n_q + k}]))" for k in range(m.n_v)]
    return [*L, "    return an, rz, vn"]


def _column_lines(loop: Any, fn: str, names: tuple[str, ...]) -> list[str]:
    """:func:`bhq.engine.integrate.compiled.bound.column` for the loop."""
    n_out = max(s.stop for s in loop.slices.values())
    L = ["def column(y, params, d, dy, out):", "    pp, dP, g, pc = params",
         f"    o = {_call(fn, names, _LOOP_ARGS)}"]  # fmt: skip
    L += [f"    out[{k}] = o[{k}]" for k in range(n_out)]
    return L + [f"    dy[{k}] = o[{k}]" for k in range(loop.n_y)]


def _setvalued_lines(loop: Any, fns: dict[str, tuple[str, tuple[str, ...]]], dec: str) -> list[str]:
    """``implicit``, ``advance`` and ``accel_norm`` of :mod:`bhq.engine.integrate.compiled.bound`
    for the loop (inlined into the step, as the generated functions they call)."""
    m = loop.model
    ny, nqv = loop.n_y, m.n_q + m.n_v
    imp, adv, plant = fns["implicit"], fns["advance"], fns["plant"]
    L = [dec, "def implicit(y, params, d, h):", "    pp, dP, g, pc = params",
         f"    return {_call(imp[0], imp[1], _SETVALUED_ARGS)}", "", "",
         dec, "def advance(y, params, d, h, sz, yn, tau):", "    pp, dP, g, pc = params",
         f"    o = {_call(adv[0], adv[1], _SETVALUED_ARGS)}"]  # fmt: skip
    L += [f"    yn[{k}] = o[{k}]" for k in range(ny)]
    L += [f"    tau[{k}] = o[{ny + k}]" for k in range(m.n_u)]
    args = {"y": f"y[:{nqv}]", "tau": "tau", "d": "d", "pp": "pp"}
    call = f"{plant[0]}({', '.join(args[n] for n in plant[1])})"
    L += ["", "", dec, "def accel_norm(y, tau, d, pp):", f"    a = {call}", "    r = 0.0"]
    L += [f"    r = nmax(r, abs(a[{k}]))" for k in range(nqv, nqv + m.n_v)]
    return [*L, "    return r"]


def binding_source(loop: Any, options: dict[str, Any] = JIT) -> str:
    """The text of the loop's compiled module: its generated functions and their bindings.

    Parameters
    ----------
    loop : Loop
        A closed loop the compiled backend takes
        (:func:`bhq.engine.integrate.compiled.backend.supported`).
    options : dict
        numba's options in the text's decorators (:func:`jit_options`).

    Returns
    -------
    str
        The module's text (the kernels are bound to it when it is loaded, :func:`load`).
    """
    from bhq.engine.model.fusion import module_source

    mtext = module_source(loop.model.module)
    pname, ptext = path_source(loop.path)
    texts = {pname: ptext}
    rhs, rtext = loop_source(loop, f"rhs_{loop.controller}")
    texts[rhs] = rtext
    base = {"singular_margin_1"}
    setvalued = setvalued_scheme(loop)
    fns: dict[str, tuple[str, tuple[str, ...]]] = {}
    if setvalued is not None:
        base.add("plant_1")
        for key, name in setvalued["functions"].items():
            fname, ftext = loop_source(loop, name)
            texts[fname] = ftext
            fns[key] = (fname, parameters(ftext))
    gen = cut_functions(mtext, base | ({"_switch"} if "_switch(" in mtext else set()))
    texts |= gen
    args = parameters(rtext)[1:]
    parts = [_HEADER, f"# kernels {kernel_digest()}", "", "import math", "", "import numba",
             "import numpy as np", "", f"ARGS = {args!r}", ""]  # fmt: skip
    for text in texts.values():
        parts += ["", _decorator(options, True), text, ""]
    dec = _decorator(options, False)
    nq = loop.model.n_q
    parts += ["", dec, "def path_error(y):", f"    return {pname}(y[:2])[0]", "", "",
              dec, "def margin(y):", f"    return singular_margin_1(y[:{nq}])[0]", "", "",
              dec, *_stage_lines(loop, rhs, ("y", *args)), "", "",
              dec, *_column_lines(loop, rhs, ("y", *args))]  # fmt: skip
    if setvalued is not None:
        fns["plant"] = ("plant_1", parameters(gen["plant_1"]))
        parts += ["", "", *_setvalued_lines(loop, fns, _decorator(options, True))]
    return "\n".join(parts) + "\n"


# -- the kernels -------------------------------------------------------------------------------
_DIGEST: list[str] = []


def kernel_digest() -> str:
    """The hash of the kernels' sources and of this module (the options they compile with).

    Returns
    -------
    str
        A sha256 hex digest.
    """
    if not _DIGEST:
        h = hashlib.sha256()
        for mod in (*KERNELS, bound, sys.modules[__name__]):
            h.update(Path(mod.__file__).read_bytes())
        _DIGEST.append(h.hexdigest())
    return _DIGEST[0]


def _kernels() -> dict[str, tuple[ModuleType, Callable]]:
    """Every kernel by name, with its module (a name is one kernel across the modules)."""
    out: dict[str, tuple[ModuleType, Callable]] = {}
    for mod in KERNELS:
        for name in mod.__all__:
            if name in out:
                raise RuntimeError(f"kernel {name} of {mod.__name__} is also in {out[name][0]}")
            out[name] = (mod, getattr(mod, name))
    return out


def bind(namespace: dict, options: dict[str, Any] | None) -> None:
    """Put every kernel into a loop's module, its globals that module's.

    A kernel's global names resolve in ``namespace``: the other kernels, the loop's bindings
    (a stub of :mod:`bhq.engine.integrate.compiled.bound` the text does not define stays a
    stub, which raises if called), and its own module's constants and modules, copied in.

    Parameters
    ----------
    namespace : dict
        The loop's module's ``__dict__`` (its text executed).
    options : dict or None
        Compile each kernel with ``numba.njit(**options)`` (:func:`jit_options`; a kernel
        marked :func:`bhq.engine.integrate.compiled.common.inlined` inline) as a function of
        the module's file (``namespace["__file__"]``); None: leave it to CPython.
    """
    kernels = _kernels()
    stubs = [getattr(bound, n) for n in bound.__all__]
    clash = set(kernels) & set(namespace)
    if clash:
        raise RuntimeError(f"the loop's module defines the kernels {sorted(clash)}")
    for mod, fn in kernels.values():
        home = vars(mod)
        for g in fn.__code__.co_names:
            if g in kernels or g not in home:
                continue
            have = namespace.setdefault(g, home[g])
            if have is not home[g] and not any(home[g] is s for s in stubs):
                raise RuntimeError(f"{mod.__name__}.{g} and the loop's {g} differ")
    if options is not None:
        import numba
    for name, (_, fn) in kernels.items():
        code = fn.__code__
        if options is not None:  # numba's cache sits beside the file of the code it compiles
            code = code.replace(co_filename=namespace["__file__"])
        f = types.FunctionType(code, namespace, name, fn.__defaults__)
        f.__doc__ = fn.__doc__
        if options is not None:
            inline = getattr(fn, "inline", None)
            f = numba.njit(**options, **({"inline": inline} if inline else {}))(f)
        namespace[name] = f


# -- loading -----------------------------------------------------------------------------------
_MODULES: dict[tuple[str, bool], ModuleType] = {}
_LOADED: dict[tuple[int, bool], tuple[weakref.ref, ModuleType]] = {}


class _Identity:
    """numba as far as the loop's text uses it (``njit``), doing nothing: the text run by
    CPython."""

    @staticmethod
    def njit(*args: Any, **_kw: Any) -> Any:
        return args[0] if args and callable(args[0]) else (lambda f: f)


def load(loop: Any, interpreted: bool = False) -> ModuleType:
    """The loop's module with the kernels bound: written to the cache once, imported once per
    process (and kept for the loop).

    Parameters
    ----------
    loop : Loop
        A closed loop the compiled backend takes.
    interpreted : bool
        The same text executed by CPython, the kernels left as they are (nothing written,
        numba not imported).

    Returns
    -------
    module
        The module: its kernels (``rk4``, ``setvalued``, ``dop_step``, …) and ``ARGS``, the
        generated loop's arguments.

    Raises
    ------
    BhqError
        The cache folder cannot be written.
    """
    key = (id(loop), interpreted)
    hit = _LOADED.get(key)
    if hit is not None and hit[0]() is loop:
        return hit[1]
    options = None if interpreted else jit_options()
    text = binding_source(loop, options or JIT)
    digest = hashlib.sha256(text.encode()).hexdigest()[:20]
    mod = _MODULES.get((digest, interpreted))
    if mod is None:
        mod = (
            _exec_interpreted(text, digest)
            if options is None
            else _import_compiled(text, digest, options)
        )
        _MODULES[(digest, interpreted)] = mod
    _LOADED[key] = (weakref.ref(loop, lambda _ref: _LOADED.pop(key, None)), mod)
    return mod


def _exec_interpreted(text: str, digest: str) -> ModuleType:
    mod = ModuleType(f"_bhq_python_{digest}")
    mod.numba = _Identity
    code = text.replace("\nimport numba\n", "\n", 1)
    exec(compile(code, f"<bhq compiled {digest}>", "exec"), mod.__dict__)
    bind(mod.__dict__, None)
    return mod


def _import_compiled(text: str, digest: str, options: dict[str, Any]) -> ModuleType:
    from bhq.engine.model.load import cache_dir

    folder = cache_dir() / "numba"
    target = folder / f"bhq_{digest}.py"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not target.is_file() or target.read_text(encoding="utf-8") != text:
            tmp = folder / f".{target.name}.{os.getpid()}.tmp"
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, target)
    except OSError as exc:
        raise BhqError(f"cannot write the compiled cache {folder}: {exc.strerror or exc}") from None
    name = f"_bhq_numba_{digest}"
    spec = importlib.util.spec_from_file_location(name, target)
    mod = importlib.util.module_from_spec(spec)
    # numba's cache rebuilds a function's environment by importing its module by name.
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    bind(mod.__dict__, options)
    guard_cache(mod)
    return mod


_SAFE_CACHE_FILE: list[type | None] = []


def _safe_cache_file() -> type | None:
    """numba's per-function cache file (index ``.nbi`` + data ``.nbc``) that treats a file
    it cannot read back as absent: the damaged files of that function are removed and the
    function is compiled again (and cached anew).  None where numba's layout differs.

    Why: numba unpickles its index and data files without a guard, so a truncated or
    overwritten file (a full disk, a killed writer) gives an ``EOFError`` or an
    ``UnpicklingError`` at the function's first call, on every later run."""
    if _SAFE_CACHE_FILE:
        return _SAFE_CACHE_FILE[0]
    try:
        from numba.core.caching import IndexDataCacheFile
    except ImportError:  # pragma: no cover - another numba layout: its own behaviour
        _SAFE_CACHE_FILE.append(None)
        return None

    class SafeIndexDataCacheFile(IndexDataCacheFile):
        def _drop(self) -> None:
            """Remove this function's index and data files (another process may be doing
            the same: a file already gone is fine)."""
            import glob

            base = self._index_name[: -len(".nbi")]
            paths = [self._index_path, *glob.glob(os.path.join(
                glob.escape(self._cache_path), glob.escape(base) + ".*.nbc"))]  # fmt: skip
            for path in paths:
                try:
                    os.unlink(path)
                except OSError:
                    pass

        def _load_index(self) -> dict:
            try:
                return super()._load_index()
            except (KeyboardInterrupt, MemoryError):
                raise
            except Exception:  # damaged: dropped, rebuilt by the next compilation
                self._drop()
                return {}

        def _load_data(self, name: str) -> Any:
            try:
                return super()._load_data(name)
            except OSError:
                raise
            except (KeyboardInterrupt, MemoryError):
                raise
            except Exception as exc:
                self._drop()
                # load() takes an OSError for a missing entry: the function is compiled
                raise OSError(f"damaged numba cache file {name}") from exc

    _SAFE_CACHE_FILE.append(SafeIndexDataCacheFile)
    return SafeIndexDataCacheFile


def guard_cache(mod: ModuleType) -> None:
    """Make every cached numba function of ``mod`` rebuild a damaged cache entry instead of
    failing (numba's cache file class swapped for a guarded one); nothing is read or
    compiled here.

    Parameters
    ----------
    mod : module
        A loaded module of compiled functions.
    """
    cls = _safe_cache_file()
    if cls is None:
        return
    base = cls.__mro__[1]
    for obj in list(vars(mod).values()):
        cache_file = getattr(getattr(obj, "_cache", None), "_cache_file", None)
        if type(cache_file) is base:
            cache_file.__class__ = cls
