"""The physical models, one file each.  ``load_model`` finds one by name or path.

Only :func:`load_model` imports SymPy.  A model file is user code: :func:`load_model`
imports it in the calling process (the run
time and the commands call it inside a child process, :func:`bhq.engine.limits.run_isolated`,
so that a file that exits or never returns cannot take them along).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import traceback
from pathlib import Path
from typing import TYPE_CHECKING

from bhq.codegen.errors import BhqError

if TYPE_CHECKING:
    from bhq.codegen.model import ModelSpec

__all__ = [
    "BUILTIN",
    "load_model",
    "model_source",
    "builtin_of",
    "reserved_module_names",
    "refuse_reserved_name",
    "generated_dir",
]

#: Built-in model names, in the order they are generated.
BUILTIN: tuple[str, ...] = ("ball", "paper", "bhq1")


def model_source(name_or_path: str) -> Path:
    """The source file of a model given by built-in name or by path."""
    if name_or_path in BUILTIN:
        return Path(__file__).with_name(f"{name_or_path}.py")
    p = Path(name_or_path)
    if p.suffix == ".py" or p.exists():
        return p
    raise BhqError(
        f"unknown model '{name_or_path}'; built-in models: {', '.join(BUILTIN)} "
        "(or give the path of a model file)"
    )


def builtin_of(name_or_path: str | Path) -> str | None:
    """The built-in model ``name_or_path`` is: its name, or the path of its own source file
    (compared resolved, so ``./bhq_codegen/models/ball.py`` is ``ball``); else ``None``."""
    if isinstance(name_or_path, str) and name_or_path in BUILTIN:
        return name_or_path
    try:
        p = Path(name_or_path).resolve()
    except (OSError, RuntimeError, ValueError):
        return None
    for name in BUILTIN:
        if p == Path(__file__).with_name(f"{name}.py").resolve():
            return name
    return None


def generated_dir() -> Path | None:
    """The folder of the installed generated package ``bhq.generated`` (found without
    importing it)."""
    spec = importlib.util.find_spec("bhq.generated")
    roots = list(spec.submodule_search_locations or []) if spec else []
    return Path(roots[0]) if roots else None


def reserved_module_names() -> frozenset[str]:
    """Module names of the generated package (``bhq.generated``): the built-in models,
    ``paths``, ``controllers``, ``__init__`` and any other module there.  A user's model must not take one
    (its generated module would replace, or be taken for, the package's own)."""
    names = set(BUILTIN) | {"paths", "controllers", "__init__"}
    root = generated_dir()
    if root is not None:
        try:
            names |= {p.stem for p in root.glob("*.py")}
        except OSError:
            pass
    return frozenset(names)


def refuse_reserved_name(model_name: str, source: str | Path) -> None:
    """Refuse a model file whose model takes a module name of the generated package.

    Raises
    ------
    BhqError
        ``model_name`` is a built-in's or another module's of ``bhq.generated`` and
        ``source`` is not that built-in's own source file.
    """
    if model_name in reserved_module_names() and builtin_of(source) != model_name:
        raise BhqError(
            f"model file {source} names its model {model_name!r}, a module of bhq's generated "
            f"package (built-in models: {', '.join(BUILTIN)}; also paths, controllers); give the model "
            "another name (ModelSpec(name=...))"
        )


def _where(exc: BaseException, path: Path) -> str:
    """`` at line N`` of ``path`` where ``exc`` was raised (the innermost such frame)."""
    if isinstance(exc, SyntaxError) and exc.lineno and exc.filename == str(path):
        return f" at line {exc.lineno}"
    lines = [f.lineno for f in traceback.extract_tb(exc.__traceback__) if f.filename == str(path)]
    return f" at line {lines[-1]}" if lines else ""


def load_model(name_or_path: str) -> ModelSpec:
    """Import a model file and return its ``MODEL``.

    Raises
    ------
    BhqError
        Unknown name, missing file, a file that fails to import (its exception's type, line
        in the file and message), one that defines no ``MODEL`` of type
        :class:`ModelSpec`, or one whose model :func:`bhq.codegen.model.validate` refuses.
    """
    # Imported here: the rest of this module is SymPy-free, so that a command can decide
    # what a model is before it forks the child that imports SymPy (and the model).
    from bhq.codegen.model import ModelError, ModelSpec, validate

    path = model_source(name_or_path)
    if name_or_path in BUILTIN:
        module = importlib.import_module(f"bhq.codegen.models.{name_or_path}")
    else:
        if not path.is_file():
            raise BhqError(f"model file '{path}' does not exist")
        modname = f"_bhq_user_model_{path.stem}"
        spec = importlib.util.spec_from_file_location(modname, path)
        if spec is None or spec.loader is None:
            raise BhqError(f"model file '{path}' cannot be imported")
        module = importlib.util.module_from_spec(spec)
        sys.modules[modname] = module
        try:
            spec.loader.exec_module(module)
        except KeyboardInterrupt:
            sys.modules.pop(modname, None)
            raise
        except BaseException as exc:  # any failure in user code (SystemExit too): one line
            sys.modules.pop(modname, None)
            msg = " ".join(str(exc).split())  # one line, whatever the message holds
            what = f"{type(exc).__name__}{_where(exc, path)}" + (f": {msg}" if msg else "")
            raise BhqError(f"model file '{path}' fails to import: {what}") from None
    model = getattr(module, "MODEL", None)
    if not isinstance(model, ModelSpec):
        raise BhqError(f"model file '{path}' defines no MODEL = ModelSpec(...)")
    if not isinstance(model.name, str) or not model.name.isidentifier():
        raise BhqError(f"model name '{model.name}' is not a valid Python module name")
    try:
        validate(model)
    except ModelError as exc:
        raise BhqError(f"model file '{path}': {exc}") from None
    return model
