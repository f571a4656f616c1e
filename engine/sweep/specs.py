"""A sweep's specification: one :class:`SweepSpec` per controller, its closed loop and its robots.

A spec is picklable and small: the configuration, the controller, the sampled quantities
(:mod:`bhq.engine.sweep.vary`), the disturbance levels, the start and, once planned
(:func:`bhq.engine.sweep.step.plan`), the step.  It carries its model by built-in name or
by the generated module's source text, so a worker needs bhq but never SymPy; a worker
builds a spec's closed loop once (:func:`loop_of`).

Sampling
--------
Every varied name draws from its own stream ``numpy.random.default_rng([seed,
crc32(name)])`` and robot i always gets the i-th draw, so adding a ``--vary`` leaves the
other columns unchanged and the result does not depend on the chunking (:func:`sample`).

Friction
--------
A sweep with ``--vary friction=…`` (or the setting ``friction``) runs its robots on a floor
of finite friction, one by one (:mod:`bhq.engine.sweep.friction`); ``sample`` then gives
each robot's ``friction`` too, and its backend is NumPy (:func:`backend_of`).
"""

from __future__ import annotations

import hashlib
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from bhq.engine.sweep.friction import (
    FRICTION_CHUNK,
    FRICTION_COST,
    check_sweep_friction,
    on_friction,
)
from bhq.engine.sweep.vary import FRICTION, Vary, parse_amplitudes, parse_vary
from bhq.errors import BhqError

__all__ = [
    "SweepSpec",
    "model_of",
    "loop_of",
    "sample",
    "robots_of",
    "bounds_of",
    "set_valued",
    "backend_of",
    "friction_sweep",
    "chunk_limit",
    "build_specs",
    "estimate",
]


@dataclass(frozen=True)
class SweepSpec:
    """A sweep of one controller (picklable: what :func:`bhq.engine.sweep.chunks.run_chunk` needs).

    Attributes
    ----------
    cfg : SimConfig
        Path, model, nominal parameters, gains, bounds, t_end.
    controller : str
    model_text : str or None
        The generated module's source for a model that is not built in (a worker execs it;
        no SymPy, no file needed); ``None`` for a built-in model.
    n, seed : int
    dt, dt_reach : float
        The step (RK4, or the set-valued scheme's macro step) and the set-valued scheme's
        reaching substep (0: none), from :func:`bhq.engine.sweep.step.plan`.
    vary : tuple of Vary
    amplitudes : tuple of float
        Disturbance levels (N m).
    q0 : tuple of float
        Start where not varied.
    """

    cfg: Any
    controller: str
    model_text: str | None
    n: int
    seed: int = 1
    dt: float = 0.0
    vary: tuple[Vary, ...] = ()
    amplitudes: tuple[float, ...] = (0.0,)
    q0: tuple[float, ...] = ()
    dt_info: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)
    dt_reach: float = 0.0

    @property
    def key(self) -> str:
        """Identifies what a worker must build (model, controller, settings)."""
        text = repr((self.cfg, self.controller)) + (self.model_text or "")
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# One loop per process and spec: building it loads the path and the model.
_LOOPS: dict[str, Any] = {}


def model_of(spec: SweepSpec) -> Any:
    """The spec's model: built in by name, or executed from its generated source text.

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller.

    Returns
    -------
    Model
        The loaded model (:mod:`bhq.engine.model.load`).
    """
    from bhq.engine.model.load import load_model, model_from_text

    if spec.model_text is None:
        return load_model(spec.cfg.model)
    return model_from_text(spec.model_text, spec.cfg.model)


def loop_of(spec: SweepSpec) -> Any:
    """The spec's closed loop, built once per process (:func:`bhq.engine.run.simulate.build`).

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller.

    Returns
    -------
    Loop
        The closed loop of ``spec.controller`` on the sweep's task and nominal parameters.
    """
    from bhq.engine.run.simulate import build

    lp = _LOOPS.get(spec.key)
    if lp is None:
        b = build(replace(spec.cfg, controller=spec.controller), model=model_of(spec),
                  command="sweep")  # fmt: skip
        lp = _LOOPS[spec.key] = b.loop
    return lp


def _draws(spec: SweepSpec, v: Vary, count: int) -> np.ndarray:
    """The first ``count`` draws of ``v``'s own stream (see the module docstring)."""
    rng = np.random.default_rng([spec.seed, zlib.crc32(v.name.encode())])
    if v.kind == "normal":
        return v.a + v.b * rng.standard_normal(count)
    return v.a + (v.b - v.a) * rng.random(count)


def sample(spec: SweepSpec, indices: Any = None) -> dict[str, Any]:
    """The sampled values of robots ``indices``.

    The draws of robot i do not depend on which other robots are sampled (see the module
    docstring).

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller.
    indices : array_like of int, optional
        Robot numbers in ``[0, spec.n)``; default all.

    Returns
    -------
    dict of str to numpy.ndarray
        ``index``, every parameter of the model, ``<q>0``, ``friction`` (a friction sweep
        only: :func:`friction_sweep`) and ``amplitude``, one value per robot.

    Raises
    ------
    BhqError
        An index outside ``[0, spec.n)``.
    """
    lp = loop_of(spec)
    m = lp.model
    idx = np.arange(spec.n) if indices is None else np.asarray(indices, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= spec.n):
        raise BhqError(f"robot indices must lie in [0, {spec.n})")
    m_needed = int(idx.max()) + 1 if idx.size else 0
    base = dict(zip(m.parameter_names, lp.pp.tolist(), strict=True))
    base.update({f"{q}0": v for q, v in zip(m.q_names, spec.q0, strict=True)})
    if friction_sweep(spec):
        base[FRICTION] = spec.cfg.friction  # None where every robot draws its own
    by_name = {v.name: v for v in spec.vary}
    out: dict[str, Any] = {"index": idx}
    for name in base:
        v = by_name.get(name)
        if v is None or v.kind == "fixed":
            out[name] = np.full(idx.size, base[name] if v is None else v.a)
        else:
            out[name] = _draws(spec, v, m_needed)[idx]
    amps = np.asarray(spec.amplitudes, dtype=float)
    out["amplitude"] = amps[idx % amps.size]
    return out


def robots_of(spec: SweepSpec, s: dict[str, Any]) -> Any:
    """The batch of robots of sampled values ``s``: plant parameters, initial states and
    disturbance amplitudes.

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller.
    s : dict
        Sampled values (:func:`sample`).

    Returns
    -------
    Robots
        One row per robot (:class:`bhq.engine.integrate.robots.Robots`).
    """
    from bhq.engine.integrate.robots import Robots

    lp = loop_of(spec)
    m = lp.model
    pp = np.stack([s[n] for n in m.parameter_names], axis=-1)
    q0 = np.stack([s[f"{q}0"] for q in m.q_names], axis=-1)
    y0 = np.stack([lp.initial_state(q, None) for q in q0]) if q0.size else np.zeros((0, lp.n_y))
    return Robots(pp, y0, np.asarray(s["amplitude"], dtype=float), spec.cfg.omega)


def bounds_of(cfg: Any) -> Any:
    """The divergence bounds of a configuration.

    Parameters
    ----------
    cfg : SimConfig
        Its ``accel_max``, ``v_max`` and ``tau_max``.

    Returns
    -------
    Bounds
        :class:`bhq.engine.integrate.robots.Bounds`.
    """
    from bhq.engine.integrate.robots import Bounds

    return Bounds(cfg.accel_max, cfg.v_max, cfg.tau_max)


def set_valued(spec: SweepSpec) -> bool:
    """Whether the spec's batch runs the set-valued implicit Euler scheme (with its
    reaching substep ``dt_reach``), not RK4.

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller.

    Returns
    -------
    bool
        True for a set-valued law, also when a boundary layer smooths it (the loop's
        ``switching``: its law's ``SCHEMES`` kind is set-valued, :mod:`bhq.engine.model.schemes`).
    """
    return bool(loop_of(spec).switching)


def backend_of(spec: SweepSpec) -> str:
    """The backend a sweep's chunks and step check run on
    (:func:`bhq.engine.integrate.compiled.backend.choose_backend` for a sweep, the method
    the batch's fixed-step scheme): decided once at the top of each job
    (:func:`bhq.engine.sweep.chunks.run_chunk`, :func:`bhq.engine.sweep.step.plan`) and
    passed down.

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller (its setting ``backend`` and its loop).

    Returns
    -------
    str
        ``"numpy"`` or ``"numba"`` (``auto`` is numba where it is installed and the loop is
        one the kernels take); ``"numpy"`` for a friction sweep.

    Raises
    ------
    BhqError
        ``numba`` asked for where it is not installed.
    """
    from bhq.engine.integrate.compiled.backend import choose_backend
    from bhq.engine.integrate.schemes import scheme_of

    if friction_sweep(spec):
        return "numpy"  # its robots run as bhq sim --friction runs (the hybrid: NumPy)
    loop, cfg = loop_of(spec), spec.cfg
    return choose_backend(
        loop,
        cfg.backend,
        sweep=True,
        method=scheme_of(loop).method,
        t_end=cfg.t_end,
        min_t=cfg.backend_min_t,
        progress=False,
        record=False,
    )


def friction_sweep(spec: SweepSpec) -> bool:
    """Whether the spec's robots roll on a floor of finite friction (one by one, each a
    ``bhq sim --friction`` run: :mod:`bhq.engine.sweep.friction`).

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller.

    Returns
    -------
    bool
        True if ``friction`` is sampled (``--vary friction=…``) or set.
    """
    return on_friction(spec.cfg, spec.vary)


def chunk_limit(spec: SweepSpec) -> int:
    """The largest default chunk of a spec
    (:func:`bhq.engine.sweep.executors.default_chunk`'s ``limit``).

    Parameters
    ----------
    spec : SweepSpec
        The sweep of one controller.

    Returns
    -------
    int
        :data:`~bhq.engine.sweep.friction.FRICTION_CHUNK` robots for a friction sweep (each
        robot a run of its own), else 2500 (a batch).
    """
    return FRICTION_CHUNK if friction_sweep(spec) else 2500


def _controllers(cfg: Any, model: Any, controllers: tuple[str, ...]) -> tuple[str, ...]:
    from bhq.engine.run.simulate import controller_of

    if not controllers:
        controllers = (controller_of(cfg, model),)
    for c in controllers:
        if c not in model.controllers:
            raise BhqError(
                f"unknown controller {c!r} for model {model.name}; valid: {', '.join(model.controllers)}"
            )
    return tuple(dict.fromkeys(controllers))


def _vary(cfg: Any, model: Any) -> tuple[Vary, ...]:
    parsed = tuple(parse_vary(v, model) for v in cfg.vary)
    names = [v.name for v in parsed]
    dup = {x for x in names if names.count(x) > 1}
    if dup:
        raise BhqError(f"--vary given twice for {', '.join(sorted(dup))}")
    return parsed


def build_specs(cfg: Any, controllers: tuple[str, ...]) -> list[SweepSpec]:
    """Validate the sweep settings and build one (unplanned) spec per controller.

    Parameters
    ----------
    cfg : SimConfig
        The sweep's configuration (``n``, ``seed``, ``vary``, ``disturbance_amplitude``,
        ``amplitude_levels``, ``q0`` and the run's settings).
    controllers : tuple of str
        The controllers to compare (duplicates once); empty: the model's default for the
        task.

    Returns
    -------
    list of SweepSpec
        One per controller, in the order given, not yet planned (``dt = 0``); their
        ``cfg`` is ``cfg`` with the model's run defaults
        (:func:`bhq.engine.config.with_model_defaults`).

    Raises
    ------
    BhqError
        ``numba`` asked for but not installed, ``n`` not a positive integer, an unknown
        controller, a bad ``--vary`` (or one given twice), bad amplitudes, a start of the
        wrong length, a path or start the loop cannot be built on, or a friction sweep
        ``bhq sim --friction`` would refuse
        (:func:`bhq.engine.sweep.friction.check_sweep_friction`).
    """
    from bhq.engine.config import with_model_defaults
    from bhq.engine.integrate.compiled.backend import resolve
    from bhq.engine.model.load import load_model

    resolve(cfg.backend, batch=True)  # numba asked for but not installed: one line, now
    model = load_model(cfg.model)
    cfg = with_model_defaults(cfg, model)  # the specs carry the settings the runs use
    n = cfg.n
    if isinstance(n, bool) or not isinstance(n, int) or n <= 0:
        raise BhqError(f"--n must be a positive integer, got {n!r}")
    controllers = _controllers(cfg, model, controllers)
    parsed = _vary(cfg, model)
    amps = parse_amplitudes(cfg.disturbance_amplitude, cfg.amplitude_levels)
    q0 = tuple(cfg.q0) if cfg.q0 is not None else model.default_q0()
    if len(q0) != model.n_q:
        raise BhqError(
            f"q0 must have {model.n_q} values ({', '.join(model.q_names)}), got {len(q0)}"
        )
    text = None
    if model.origin != "built-in":
        text = Path(model.module.__file__).read_text(encoding="utf-8")
    specs = [
        SweepSpec(cfg, c, text, n, cfg.seed, 0.0, parsed, amps, tuple(map(float, q0)))
        for c in controllers
    ]
    loop_of(specs[0])  # fail now (not in a worker) on an unknown path or a bad start
    check_sweep_friction(cfg, model, controllers, parsed, amps)
    return specs


def _cost_note(specs: list[SweepSpec]) -> str:
    if not any(friction_sweep(s) for s in specs):
        return ""
    return f", x {FRICTION_COST:g} on a floor of finite friction: its robots run one by one"


def estimate(specs: list[SweepSpec], budget: float) -> dict[str, float]:
    """The sweep's cost before any work: robot-seconds and the memory of the records.

    Parameters
    ----------
    specs : list of SweepSpec
        The sweep, one spec per controller.
    budget : float
        The largest accepted robot-seconds (the setting ``budget``).

    Returns
    -------
    dict of str to float
        ``robot_seconds`` (robots × simulated seconds, summed over the controllers; a
        friction sweep's robot, which runs alone, counts
        :data:`~bhq.engine.sweep.friction.FRICTION_COST` times) and ``records_mb`` (about
        600 bytes a record in memory).

    Raises
    ------
    BhqError
        More robot-seconds than ``budget`` (one line naming the limit and how to raise it).
    """
    robot_s = sum(s.n * s.cfg.t_end * (FRICTION_COST if friction_sweep(s) else 1.0) for s in specs)
    records_mb = sum(s.n for s in specs) * 600 / 1e6  # one record ≈ 600 bytes in memory
    if robot_s > budget:
        raise BhqError(
            f"the sweep is {robot_s:.3g} robot-seconds ({len(specs)} controller(s) x n x t_end"
            f"{_cost_note(specs)}), "
            f"more than --budget {budget:.3g} (about {budget / 2e4:.0f} s of work on 2 cores, "
            f"{records_mb:.0f} MB of records); raise --budget to run it"
        )
    return {"robot_seconds": robot_s, "records_mb": records_mb}
