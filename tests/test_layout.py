"""The shape of the run-time library, checked from the sources (ast, nothing imported).

* The import graph of ``bhq`` (every import, at module level or inside a function) has no
  cycle, and no module imports another's private name (``from X import _name``).
* Only :mod:`bhq.engine.ondemand` imports :mod:`bhq.codegen`: a run needs SymPy only for
  what the user typed or a model file not yet generated.
* The run time holds no controller name: what a law needs (its scheme, its functions, its
  settings) comes from the generated module.  :mod:`bhq.engine.paper` is the one exception:
  it is the paper's scenarios (Figs. 5-10 name the paper's PD and SMC laws), a user of the
  engine as a script would be.
* Every function outside ``generated/`` reads at once (at most :data:`MAX_LINES` lines
  without its docstring), and every public function of ``bhq.engine`` documents its
  ``Parameters`` and ``Returns`` (numpydoc).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: Source folder → import name (pyproject.toml's package-dir).
FOLDERS = {"bhq": "bhq", "bhq_codegen": "bhq.codegen", "generated": "bhq.generated",
           "engine": "bhq.engine", "cli": "bhq.cli"}  # fmt: skip
#: The longest function body (docstring excluded) that still reads at once.
MAX_LINES = 60
#: Modules that are scenarios (a user of the engine), free to name the laws they run.
SCENARIOS = {"bhq.engine.paper"}


def _modules() -> dict[str, Path]:
    out = {}
    for folder, name in FOLDERS.items():
        for p in sorted((ROOT / folder).rglob("*.py")):
            if "__pycache__" in p.parts:
                continue
            parts = list(p.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join([name, *parts])] = p
    return out


MODULES = _modules()
TREES = {m: ast.parse(p.read_text(encoding="utf-8")) for m, p in MODULES.items()}


def _imports(mod: str) -> list[tuple[str, str | None, int]]:
    """(imported module, name or None, line) of every import statement in ``mod``."""
    is_pkg = MODULES[mod].name == "__init__.py"
    out = []
    for node in ast.walk(TREES[mod]):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join([*pkg, *([node.module] if node.module else [])])
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.append(
                    (sub, None, node.lineno) if sub in MODULES else (base, a.name, node.lineno)
                )
    return out


def _graph() -> dict[str, set[str]]:
    return {m: {t for t, _, _ in _imports(m) if t in MODULES and t != m} for m in MODULES}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_cycle_finder_finds_a_cycle():
    """The finder itself: a → b → c → a is one component, d alone none."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_import_graph_has_no_cycles():
    assert _cycles(_graph()) == []


def test_no_private_name_crosses_modules():
    bad = [
        f"{m}:{line} imports {name} from {t}"
        for m in MODULES
        for t, name, line in _imports(m)
        if name and name.startswith("_") and not name.startswith("__") and t != m
    ]
    assert bad == []


def test_only_ondemand_imports_codegen():
    bad = [
        f"{m}:{line} imports {t}"
        for m in MODULES
        if m.startswith("bhq.engine") and m != "bhq.engine.ondemand"
        for t, _, line in _imports(m)
        if t == "bhq.codegen" or t.startswith("bhq.codegen.")
    ]
    assert bad == []


def _controller_names() -> set[str]:
    """The generated laws' names: the modules of ``bhq_codegen/controllers``."""
    folder = ROOT / "bhq_codegen" / "controllers"
    names = {p.stem for p in folder.glob("*.py") if not p.stem.startswith("_")}
    names -= {"base"}
    assert {"smc", "pd", "kinematic", "pendulum"} <= names
    return names


def test_engine_holds_no_controller_name():
    """No string in the engine is a law's name or a generated function named for one
    (``"smc"``, ``"smc_implicit"``); docstrings and comments may still speak of them."""
    names = _controller_names()
    bad = []
    for m, tree in TREES.items():
        if not m.startswith("bhq.engine") or m in SCENARIOS:
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                v = node.value
                if v in names or any(v.startswith(f"{n}_") for n in names):
                    bad.append(f"{m}:{node.lineno} {v!r}")
    assert bad == []


def _functions(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield node


def _body_lines(fn: ast.FunctionDef) -> int:
    first = fn.body[0]
    doc = isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
    start = fn.body[1].lineno if doc and len(fn.body) > 1 else fn.body[0].lineno
    return fn.end_lineno - start + 1


def test_functions_read_at_once():
    long = sorted(
        (_body_lines(fn), f"{m}.{fn.name}")
        for m, tree in TREES.items()
        if not m.startswith("bhq.generated")
        for fn in _functions(tree)
        if _body_lines(fn) > MAX_LINES
    )
    assert long == []


def _public_functions():
    for m, tree in TREES.items():
        if not m.startswith("bhq.engine") or any(p.startswith("_") for p in m.split(".")):
            continue
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and not node.name.startswith("_"):
                yield m, node


def _returns_value(fn: ast.FunctionDef) -> bool:
    if fn.returns is not None:
        return not (isinstance(fn.returns, ast.Constant) and fn.returns.value is None)
    return any(isinstance(n, ast.Return) and n.value is not None for n in ast.walk(fn))


@pytest.mark.parametrize("section", ["Parameters", "Returns"])
def test_public_engine_functions_have_numpydoc(section):
    bad = []
    for m, fn in _public_functions():
        args = [a.arg for a in (*fn.args.posonlyargs, *fn.args.args, *fn.args.kwonlyargs)]
        args += [a.arg for a in (fn.args.vararg, fn.args.kwarg) if a is not None]
        needed = bool(args) if section == "Parameters" else _returns_value(fn)
        doc = ast.get_docstring(fn) or ""
        if (
            needed
            and f"{section}\n{'-' * len(section)}" not in doc
            and not (section == "Returns" and "Yields\n------" in doc)
        ):
            bad.append(f"{m}.{fn.name}")
    assert bad == []
