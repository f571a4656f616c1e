"""The data files of a run: ``trajectory.csv`` and ``metrics.json``, rendered to bytes.

They are written, with the figures and the run's record, as one folder by
:func:`bhq.engine.run.folders.write_run` (atomically: nothing is written until the run is done).
"""

from __future__ import annotations

import io
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bhq.errors import BhqError

__all__ = [
    "csv_columns",
    "check_writable",
    "render_csv",
    "render_metrics",
    "render_outputs",
]


def input_column(name: str) -> str:
    """The CSV column of an input: its name if it starts with ``tau``, else ``tau_<name>``."""
    return name if name.startswith("tau") else f"tau_{name}"


def csv_columns(res: Any) -> list[str]:
    """Columns of trajectory.csv: t, the model's q and v, its inputs, e_p (the task's error),
    the law's v_c, the controller's own states, and further recorded arrays (the SMC's s1, s2;
    then the task's: ``segment``; ``xd, yd``; a goal's ``xd, yd, e_track, plan,
    attitude_error_deg``), always after the columns every run has."""
    n = res.names
    cols = ["t", *n["q"], *n["v"], *(input_column(u) for u in n["inputs"]), "e_p", *n["vc"]]
    cols += list(n["states"])
    for key, arr in getattr(res, "extra", {}).items():
        a = np.asarray(arr)
        if a.ndim == 1:  # one column, named by its key (segment, xd, yd, ...)
            cols.append(key)
            continue
        k = a.reshape(len(res.t), -1).shape[1]
        cols += [f"{key}{j + 1}" for j in range(k)]
    return cols


def check_writable(outdir: str | Path, kind: str | None = None) -> None:
    """Raise :class:`BhqError` if the output folder ``outdir`` cannot be written, or is not
    bhq's to replace as a folder of ``kind`` (``"run"``, ``"sweep"``, ``"paper"``; ``None``:
    of any kind) — :func:`bhq.engine.run.folders.check_output`.  Nothing is changed.

    Checked before a run (so that nothing is computed in vain).  A run folder is written
    as a sibling temporary folder and renamed into place, so what must be writable is the
    nearest existing ancestor of its parent: it is probed by creating and removing an
    empty temporary folder there (permissions alone do not tell, e.g. under /proc).
    """
    import tempfile

    from bhq.engine.run.folders import check_output  # rundir imports this module

    check_output(outdir, kind)
    p = Path(outdir)
    anc = Path(os.path.realpath(p)).parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise BhqError(
            f"cannot create output directory {str(p)!r}: {str(anc)!r} is not a directory"
        )
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".bhq-probe-", dir=anc))
    except OSError as exc:
        raise BhqError(
            f"cannot create output directory {str(p)!r}: {str(anc)!r} is not writable "
            f"({exc.strerror or exc})"
        ) from None


def render_csv(res: Any) -> bytes:
    """``trajectory.csv``: one row per output sample, header row first."""
    cols = [res.t[:, None], res.q, res.v, res.tau, res.e_p[:, None], res.vc, res.xc]
    for arr in getattr(res, "extra", {}).values():
        cols.append(np.asarray(arr, dtype=float).reshape(len(res.t), -1))
    data = np.hstack(cols)
    header = ",".join(csv_columns(res))
    buf = io.StringIO()
    np.savetxt(buf, data, fmt="%.12g", delimiter=",", header=header, comments="")
    return buf.getvalue().encode()


def _jsonable(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "item") and callable(x.item):  # numpy scalar
        return _jsonable(x.item())
    return x


def render_metrics(res: Any) -> bytes:
    """``metrics.json`` (non-finite numbers as null)."""
    return (json.dumps(_jsonable(res.metrics), indent=2) + "\n").encode()


def render_outputs(res: Any) -> dict[str, bytes]:
    """The data files of a run, by file name."""
    return {"trajectory.csv": render_csv(res), "metrics.json": render_metrics(res)}
