"""The data files of a run: ``trajectory.csv`` and ``metrics.json``, rendered to bytes.

They are written, with the figures and the run's record, as one folder by
:func:`bhq.engine.run.folders.write_run` (atomically: nothing is written until the run is done).
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = [
    "csv_columns",
    "render_csv",
    "render_metrics",
    "render_outputs",
]


def input_column(name: str) -> str:
    """The CSV column of an input: its name if it starts with ``tau``, else ``tau_<name>``.

    Parameters
    ----------
    name : str
        The model's input name.

    Returns
    -------
    str
        The column.
    """
    return name if name.startswith("tau") else f"tau_{name}"


def csv_columns(res: Any) -> list[str]:
    """Columns of trajectory.csv: t, the model's q and v, its inputs, e_p (the task's error),
    the law's v_c, the controller's own states, and further recorded arrays (the SMC's s1, s2;
    then the task's: ``segment``; ``xd, yd``; a goal's ``xd, yd, e_track, plan,
    attitude_error_deg``), always after the columns every run has.

    Parameters
    ----------
    res : SimResult
        The run.

    Returns
    -------
    list of str
        The header's columns.
    """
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


def render_csv(res: Any) -> bytes:
    """``trajectory.csv``: one row per output sample, header row first.

    Parameters
    ----------
    res : SimResult
        The run.

    Returns
    -------
    bytes
        The file.
    """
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
    """``metrics.json`` (non-finite numbers as null).

    Parameters
    ----------
    res : SimResult
        The run.

    Returns
    -------
    bytes
        The file.
    """
    return (json.dumps(_jsonable(res.metrics), indent=2) + "\n").encode()


def render_outputs(res: Any) -> dict[str, bytes]:
    """The data files of a run, by file name.

    Parameters
    ----------
    res : SimResult
        The run.

    Returns
    -------
    dict of str to bytes
        ``trajectory.csv`` and ``metrics.json``.
    """
    return {"trajectory.csv": render_csv(res), "metrics.json": render_metrics(res)}
