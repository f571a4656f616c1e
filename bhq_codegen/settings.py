"""``generated/controllers.py``: every controller's user settings and its gains' sources.

The run time's settings table (:mod:`bhq.engine.config`) holds the settings of a run that
name no law; the settings of a law's gains are the law's own, declared with it
(:attr:`bhq.codegen.controllers.base.Controller.settings`), and reach the run time through
this generated module, so that the engine names no controller.  The module is plain data
(no SymPy, no NumPy), deterministic (registry order, fixed key order, ``repr`` of each
value), and regenerated with the model modules by ``bhq generate``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from . import emit
from .loops import REGISTRY, gain_sources, setting_rows

__all__ = ["SOURCE", "COMMAND", "render", "generated_files"]

#: The folder the module is generated from (shown in its header) and the command that
#: regenerates it.
SOURCE = "bhq_codegen/controllers"
COMMAND = "bhq generate"

_DOC = """Every controller's user settings and the sources of its gains (plain data).

``SETTINGS``: a tuple of rows, one per setting a controller declares, in registry and
``--help`` order.  Each row is a dict with exactly these keys:

``name``        the TOML key and SimConfig attribute (str);
``default``     its default: a float, a tuple of floats (kind ``vec``) or None (absent);
``kind``        ``"float"`` or ``"vec"`` (as bhq.engine.config.Setting.kind);
``unit``        its unit (str, may be empty);
``help``        its one-line help (str);
``check``       None, or the name of the check of its value: ``"positive"``,
                ``"positive_all"``, ``"nonneg"``, ``"finite_all"`` or
                ``"at_most:<limit>"`` (in (0, limit]; limit the float's repr);
``length``      the number of entries of a ``vec`` (int), or None (any);
``commands``    the commands that take it as an option, a tuple of ``"sim"``,
                ``"sweep"``, ``"paper"`` (always explicit; every setting can be given in
                TOML);
``controller``  the controller that declares it (its ``--controller`` name).

``GAIN_SOURCES``: gain name (an entry of a model module's ``GAINS[controller]``) ->
(setting name, index into the setting's vector or None for a scalar); the law's gains
C, k, eps come from the run time's own settings of those names.

``CONTROLLERS``: every controller the code generator knows, in registry order (a model
module's ``CONTROLLERS`` are those it carries).
"""


def _row_text(row: dict[str, Any]) -> str:
    items = "".join(f"        {k!r}: {v!r},\n" for k, v in row.items())
    return "    {\n" + items + "    },\n"


def render(sympy_version: str, root: Path | None = None) -> str:
    """The full text of ``generated/controllers.py``.

    Parameters
    ----------
    sympy_version : str
        Shown in the header, as in every generated file.
    root : Path, optional
        The repository root (default: this package's parent), for the header's hash over
        the controllers' sources and the registry (:mod:`bhq.codegen.loops`).

    Returns
    -------
    str
        The module's text; two calls give identical text.
    """
    root = Path(__file__).resolve().parent.parent if root is None else root
    sources = sorted((root / SOURCE).glob("*.py")) + [root / "bhq_codegen" / "loops.py"]
    head = emit.header(SOURCE, COMMAND, sympy_version, emit.source_hash(*sources), _DOC)
    rows = "".join(_row_text(r) for r in setting_rows())
    gains = "".join(f"    {g!r}: {src!r},\n" for g, src in gain_sources().items())
    names = tuple(c.name for c in REGISTRY)
    return (
        f"{head}\nCONTROLLERS = {names!r}\n\nSETTINGS = (\n{rows})\n\n"
        f"GAIN_SOURCES = {{\n{gains}}}\n"
    )


def generated_files(outdir: Path, sympy_version: str) -> dict[Path, str]:
    """``{outdir / "controllers.py": text}``: the generated controllers' settings module.

    Parameters
    ----------
    outdir : Path
        The generated package's folder.
    sympy_version : str
        Shown in the header.

    Returns
    -------
    dict of Path to str
        The one file and its text.
    """
    return {Path(outdir) / "controllers.py": render(sympy_version)}
