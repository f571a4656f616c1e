"""What makes two sweeps the same sweep, and the folder a sweep is named by.

A sweep's *identity* is every setting that changes a result — all but
:data:`EXECUTION_SETTINGS` —, the controllers, a SHA-256 of the generated model's source
and the bhq version.  ``--resume`` compares it with the identity a work folder or a
finished output folder holds (:func:`identity_difference`), and the default output folder
is named by a hash of it (:func:`default_sweep_dir`).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from bhq.engine.sweep.specs import SweepSpec, model_of

__all__ = [
    "EXECUTION_SETTINGS",
    "model_digest",
    "identity",
    "identity_id",
    "identity_difference",
    "default_sweep_dir",
]

#: Settings that change how or where a sweep runs, never its results.
EXECUTION_SETTINGS = (
    "out",
    "plot",
    "budget",
    "workers",
    "chunk_size",
    "scheduler",
    "scheduler_timeout",
    "resume",
)


def model_digest(spec: SweepSpec) -> str:
    """A SHA-256 prefix of the generated module the spec's model runs.

    Parameters
    ----------
    spec : SweepSpec
        Any spec of the sweep.

    Returns
    -------
    str
        16 hexadecimal digits.
    """
    if spec.model_text is not None:
        text = spec.model_text.encode()
    else:
        text = Path(model_of(spec).module.__file__).read_bytes()
    return hashlib.sha256(text).hexdigest()[:16]


def identity(specs: list[SweepSpec]) -> dict[str, str]:
    """What makes two sweeps the same sweep.

    Parameters
    ----------
    specs : list of SweepSpec
        The sweep, one spec per controller.

    Returns
    -------
    dict of str to str
        Setting → JSON text of its value (all but :data:`EXECUTION_SETTINGS`),
        ``controllers``, ``model source`` (:func:`model_digest`) and ``bhq`` (its version).
    """
    from bhq import __version__
    from bhq.engine.config import SETTINGS

    cfg = specs[0].cfg
    out = {
        s.name: json.dumps(getattr(cfg, s.name), sort_keys=True)
        for s in SETTINGS
        if s.name not in EXECUTION_SETTINGS
    }
    out.pop("controller")  # as given ("pd,smc" or none: the model's); resolved below
    out["controllers"] = ",".join(s.controller for s in specs)
    out["model source"] = model_digest(specs[0])
    out["bhq"] = __version__
    return out


def identity_id(ident: dict[str, str]) -> str:
    """A short name of an identity (summary.json's and the manifest's ``sweep_id``).

    Parameters
    ----------
    ident : dict of str to str
        An :func:`identity`.

    Returns
    -------
    str
        16 hexadecimal digits of the SHA-256 of its JSON text.
    """
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]


def identity_difference(stored: dict[str, str], current: dict[str, str]) -> str | None:
    """The first difference of two identities, for a one-line refusal.

    Parameters
    ----------
    stored, current : dict of str to str
        The identity on disk and this sweep's.

    Returns
    -------
    str or None
        ``None`` if equal, else ``"NAME = OLD there, NEW here"`` for the first difference
        (``(and k more)`` if there are others).
    """
    diffs = [k for k in dict.fromkeys([*stored, *current]) if stored.get(k) != current.get(k)]
    if not diffs:
        return None
    k = diffs[0]
    more = f" (and {len(diffs) - 1} more)" if len(diffs) > 1 else ""
    return f"{k} = {stored.get(k, 'absent')} there, {current.get(k, 'absent')} here{more}"


def default_sweep_dir(cfg: Any, specs: list[SweepSpec], root: str | Path = "out") -> Path:
    """The folder a sweep writes to when ``--out`` is not given.

    Parameters
    ----------
    cfg : SimConfig
        The sweep's configuration.
    specs : list of SweepSpec
        The sweep (its controllers).
    root : str or Path
        The folder of every output.

    Returns
    -------
    Path
        ``<root>/sweep-<path>-<controllers>-<hash>``: a hash of the whole configuration
        but the settings of how or where it runs.
    """
    from bhq.engine.run.folders import path_slug

    # How or where a sweep runs does not name it: --resume, --workers or --scheduler
    # must find the same folder.
    kept = replace(cfg, **{k: getattr(type(cfg)(), k) for k in EXECUTION_SETTINGS if k != "out"})
    key = repr(kept) + "|" + ",".join(s.controller for s in specs)
    h = hashlib.sha256(key.encode()).hexdigest()[:8]
    ctrls = "-".join(s.controller for s in specs)
    traj, goal = getattr(cfg, "trajectory", None), getattr(cfg, "goal", None)
    what = (
        f"trajectory-{path_slug(traj)}" if traj is not None
        else f"goal-{path_slug(goal)}" if goal is not None
        else path_slug(cfg.path)
    )  # fmt: skip
    return Path(root) / f"sweep-{what}-{ctrls}-{h}"
