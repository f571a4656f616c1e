"""The work folder of a streamed sweep: its manifest, its chunk files, its lock.

Beside the output folder ``OUT`` a hidden folder ``.OUT.work/`` holds

- ``manifest.json``: the sweep's *identity* (:func:`bhq.engine.sweep.identity.identity`:
  every setting that changes a result — all but ``out``, ``plot``, ``budget``, ``workers``,
  ``chunk_size``, ``scheduler``, ``scheduler_timeout`` and ``resume`` —, the controllers, a
  SHA-256 of the generated model's source and the bhq version) and the step each controller
  was planned with (``dt``, ``dt_reach`` and the step check's record), so a resumed sweep
  integrates with exactly the step of the first start and does not repeat the step check;
- one file ``K-LO-HI.npz`` per finished chunk (robots LO ≤ i < HI of controller number K):
  its runs.csv rows as bytes, and the final |e_p|, status and success of each robot for
  the statistics.  A chunk file is written under a temporary name and renamed, so a chunk
  is on disk completely or not at all.

While a sweep runs it holds an exclusive ``flock`` on the work folder (released by the
kernel however the process ends), so two sweeps cannot write one folder.  A folder of that
name holding anything else than a manifest, chunk files and their temporaries is not bhq's
and is never removed (one line).

A damaged work folder never gives a traceback:

- a chunk file that cannot be read whole (truncated, empty, not a zip) or does not hold
  what its name says (its arrays' names, types and lengths, one runs.csv row a robot) is
  removed with one line on stderr, and its robots are run again (:meth:`WorkFolder.verify`);
- a manifest that cannot be read or lacks what a resume needs (``format``, ``identity``,
  ``planned`` with each controller's ``dt``, ``dt_reach`` and ``dt_info``) refuses the
  ``--resume`` with one line (exit 2), nothing changed: without the manifest bhq cannot tell
  whether the chunks belong to this sweep; the same command without ``--resume`` starts
  afresh (and discards the work folder).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bhq.engine.sweep.chunks import Chunk
from bhq.errors import BhqError

__all__ = ["FORMAT", "WorkFolder"]

#: The manifest's ``format``: a work folder of this version.
FORMAT = "bhq sweep work folder 1"
_CHUNK = re.compile(r"^(\d+)-(\d+)-(\d+)\.npz$")
_TEMPORARY = re.compile(r"^\..*\.tmp$")
#: The arrays of a chunk file and the kind of each (``numpy.dtype.kind``).
_CHUNK_ARRAYS = {"csv": "u", "e": "f", "status": "U", "success": "b", "error": "U"}


class WorkFolder:
    """``.OUT.work`` beside the output folder ``OUT`` (see the module docstring)."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        target = Path(os.path.realpath(self.out))  # beside the folder write_folder replaces
        self.path = target.parent / f".{target.name}.work"
        self._fd: int | None = None

    def exists(self) -> bool:
        return (self.path / "manifest.json").is_file()

    def lock(self) -> None:
        """Hold the folder's exclusive lock until :meth:`unlock` (or the process ends)."""
        if self._fd is not None:
            return
        fd = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise BhqError(
                f"another bhq sweep is running into {self.out} (its work folder {self.path} "
                "is locked)"
            ) from None
        self._fd = fd

    def unlock(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def manifest(self) -> dict[str, Any]:
        """The manifest, checked to hold what a resume needs.

        Raises
        ------
        BhqError
            Unreadable, of another version, or lacking a key (one line; nothing changed).
        """
        fix = "run without --resume to start the sweep afresh"
        try:
            text = (self.path / "manifest.json").read_text(encoding="utf-8")
            m = json.loads(text)
        except (OSError, ValueError) as exc:
            why = " ".join(str(exc).split())
            raise BhqError(
                f"--resume: {self.path}: unreadable manifest.json ({why}); {fix}"
            ) from None
        if not isinstance(m, dict) or m.get("format") != FORMAT:
            raise BhqError(
                f"--resume: {self.path}: not a bhq sweep work folder of this version; {fix}"
            )
        why = _manifest_damage(m)
        if why is not None:
            raise BhqError(f"--resume: {self.path}/manifest.json is damaged ({why}); {fix}")
        return m

    def create(self, manifest: dict[str, Any]) -> None:
        """A new, empty work folder holding ``manifest`` (an old one is replaced), locked.
        If it cannot be written whole (a full disk), nothing of it is left."""
        self.discard()
        made = False
        try:
            self.path.mkdir(parents=True)
            made = True
            self.lock()
            self._write(
                self.path / "manifest.json", (json.dumps(manifest, indent=1) + "\n").encode()
            )
        except OSError as exc:
            if made:  # ours, and holding nothing a resume could use
                shutil.rmtree(self.path, ignore_errors=True)
            self.unlock()
            raise BhqError(
                f"cannot write the work folder {self.path}: {exc.strerror or exc}"
            ) from None

    def discard(self) -> None:
        """Remove the folder (after taking its lock: never under a running sweep).

        Raises
        ------
        BhqError
            The folder holds something else than a work folder's files (it is not bhq's).
        """
        if not os.path.lexists(self.path):
            return
        try:
            names = os.listdir(self.path)
        except OSError as exc:
            raise BhqError(
                f"{self.path} is in the way of the sweep's work folder and is not one "
                f"({exc.strerror or exc}); remove it yourself or choose another --out"
            ) from None
        foreign = sorted(
            n for n in names if not (n == "manifest.json" or _CHUNK.match(n) or _TEMPORARY.match(n))
        )
        if foreign:
            raise BhqError(
                f"{self.path} is not a bhq sweep work folder (it holds {foreign[0]}"
                f"{f' and {len(foreign) - 1} more' if len(foreign) > 1 else ''}); bhq removes "
                "only work folders it made: remove it yourself or choose another --out"
            )
        self.lock()
        shutil.rmtree(self.path, ignore_errors=True)
        self.unlock()

    def _write(self, path: Path, data: bytes | Callable[[Any], None]) -> None:
        tmp = path.with_name(f".{path.name}.tmp")
        try:
            with open(tmp, "wb") as fh:
                if callable(data):
                    data(fh)
                else:
                    fh.write(data)
            os.replace(tmp, path)
            tmp = None
        finally:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)

    def clean_temporaries(self) -> None:
        for p in self.path.glob(".*.tmp"):
            with contextlib.suppress(OSError):
                p.unlink()

    def write_chunk(self, k: int, c: Chunk) -> None:
        def save(fh: Any) -> None:
            np.savez(
                fh, csv=np.frombuffer(c.csv, dtype=np.uint8), e=c.e, status=c.status,
                success=c.success, error=np.array(c.error or ""),
            )  # fmt: skip

        self._write(self.path / f"{k}-{c.lo}-{c.hi}.npz", save)

    def chunks(self) -> dict[int, list[tuple[int, int]]]:
        """Finished chunks: controller number → sorted (lo, hi)."""
        out: dict[int, list[tuple[int, int]]] = {}
        for entry in os.scandir(self.path):
            m = _CHUNK.match(entry.name)
            if m:
                k, lo, hi = map(int, m.groups())
                out.setdefault(k, []).append((lo, hi))
        for v in out.values():
            v.sort()
        return out

    def load(self, k: int, lo: int, hi: int) -> Any:
        return np.load(self.path / f"{k}-{lo}-{hi}.npz", allow_pickle=False)

    def damage(self, k: int, lo: int, hi: int) -> str | None:
        """Why chunk file ``K-LO-HI.npz`` cannot be used, or ``None``: it must read whole
        (every array, CRCs checked) and hold :data:`_CHUNK_ARRAYS` of the right kinds, one
        value and one runs.csv row per robot."""
        n = hi - lo
        try:
            with self.load(k, lo, hi) as z:
                if sorted(z.files) != sorted(_CHUNK_ARRAYS):
                    return f"arrays {', '.join(sorted(z.files)) or 'none'}"
                arrays = {name: z[name] for name in _CHUNK_ARRAYS}
        except Exception as exc:  # a truncated or empty file: BadZipFile, EOFError, zlib.error
            text = " ".join(str(exc).split())
            return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
        for name, kind in _CHUNK_ARRAYS.items():
            if arrays[name].dtype.kind != kind:
                return f"{name} of type {arrays[name].dtype}"
        for name in ("e", "status", "success"):
            if arrays[name].shape != (n,):
                return f"{name} holds {arrays[name].size} values for {n} robots"
        csv = arrays["csv"]
        if arrays["error"].shape != () or csv.ndim != 1:
            return "misshapen arrays"
        rows = int(np.count_nonzero(csv == ord("\n")))
        if rows != n or (n and csv[-1] != ord("\n")):
            return f"{rows} runs.csv rows for {n} robots"
        return None

    def verify(self) -> list[str]:
        """Remove every damaged chunk file (:meth:`damage`): its robots are run again.
        Returns one line for each."""
        lines = []
        for k, spans in self.chunks().items():
            for lo, hi in spans:
                why = self.damage(k, lo, hi)
                if why is not None:
                    self.drop(k, lo, hi)
                    lines.append(
                        f"chunk file {k}-{lo}-{hi}.npz in {self.path} is damaged ({why}); "
                        "removed, its robots are run again"
                    )
        return lines

    def failed(self) -> list[tuple[int, int, int, str]]:
        """Chunks stored as failed: (k, lo, hi, error)."""
        out = []
        for k, spans in self.chunks().items():
            for lo, hi in spans:
                with self.load(k, lo, hi) as z:
                    err = str(z["error"])
                if err:
                    out.append((k, lo, hi, err))
        return out

    def drop(self, k: int, lo: int, hi: int) -> None:
        with contextlib.suppress(OSError):
            os.unlink(self.path / f"{k}-{lo}-{hi}.npz")

    def missing(self, ns: list[int]) -> list[tuple[int, int, int]]:
        """Robot ranges (k, lo, hi) no chunk file covers, for ``ns[k]`` robots of each spec.

        Raises
        ------
        BhqError
            Overlapping chunk files (a folder not written by one sweep at a time).
        """
        have = self.chunks()
        gaps = []
        for k, n in enumerate(ns):
            at = 0
            for lo, hi in have.get(k, []):
                if lo < at or hi > n:
                    raise BhqError(f"{self.path}: chunk files overlap or exceed n; remove it")
                if lo > at:
                    gaps.append((k, at, lo))
                at = hi
            if at < n:
                gaps.append((k, at, n))
        return gaps


def _manifest_damage(m: dict[str, Any]) -> str | None:
    """What a manifest lacks for a resume (``"no planned"``, ...), or ``None``."""
    ident = m.get("identity")
    if not isinstance(ident, dict):
        return "no identity"
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in ident.items()):
        return "identity is not text"
    planned = m.get("planned")
    if not isinstance(planned, list) or not planned:
        return "no planned"
    for i, p in enumerate(planned):
        if not isinstance(p, dict):
            return f"planned[{i}] is not a table"
        for key in ("dt", "dt_reach", "dt_info"):
            if key not in p:
                return f"no planned[{i}].{key}"
        for key in ("dt", "dt_reach"):
            v = p[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                return f"planned[{i}].{key} is {v!r}"
        if not p["dt"] > 0:
            return f"planned[{i}].dt is {p['dt']!r}"
    return None
