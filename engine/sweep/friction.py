"""A sweep's robots on a floor of finite friction (``--vary friction=…``): one by one, each
the ``bhq sim --friction`` run of its own configuration.

A slipping robot's integration (:func:`bhq.engine.run.slipping.integrate_on_friction`:
rolling phases on the adaptive integrator, sliding phases time-stepped, the switches
located as events) has no batch form, so a chunk of a friction sweep runs its robots one
after the other (:func:`bhq.engine.sweep.chunks.run_chunk`), each through
:func:`bhq.engine.run.simulate.run_sim` with the configuration ``bhq sim`` would be given
for it (:func:`robot_config`): its plant parameters, its start, its disturbance
a sin(ω t) and its μ.  A robot's numbers are therefore its ``bhq sim`` run's; its success
is the sweep's rule (:mod:`bhq.engine.sweep.chunks`).  The kinetic coefficient is the
setting ``friction_kinetic`` where it is given, else each robot's μ.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from bhq.engine.sweep.vary import FRICTION, Vary, lowest
from bhq.errors import BhqError

__all__ = [
    "FRICTION_CHUNK",
    "FRICTION_COST",
    "SLIP_COLUMNS",
    "on_friction",
    "check_sweep_friction",
    "robot_config",
    "run_robot",
    "slip_columns",
]

#: Robots per chunk of a friction sweep (a robot costs a run of its own, not a batch row:
#: small chunks keep the workers busy and the progress moving).
FRICTION_CHUNK = 4

#: What a robot-second of a friction sweep costs in a batch's robot-seconds (the unit of
#: ``--budget``): a ball under pd on the parabola slipping at its start runs its 3 s in
#: about 0.65 s of wall clock alone, a batch robot-second about 1/20000 s.
FRICTION_COST = 4000.0

#: The runs.csv columns of a friction sweep's robots (``bhq sim``'s metrics of the same names).
SLIP_COLUMNS = ("slip_events", "time_slipping", "distance_slipped", "max_mu_req")


def on_friction(cfg: Any, vary: tuple[Vary, ...]) -> bool:
    """Whether a sweep's robots roll on a floor of finite friction.

    Parameters
    ----------
    cfg : SimConfig
        Its setting ``friction`` (a fixed μ for every robot).
    vary : tuple of Vary
        Its sampled quantities (``friction`` among them).

    Returns
    -------
    bool
        True if ``friction`` is set or sampled.
    """
    return cfg.friction is not None or any(v.name == FRICTION for v in vary)


def _kinetic(cfg: Any, vary: tuple[Vary, ...]) -> None:
    """``friction_kinetic`` at most every μ the sweep can draw (one line otherwise)."""
    if cfg.friction_kinetic is None:
        return
    if not on_friction(cfg, vary):
        raise BhqError("--friction-kinetic needs a finite friction (--vary friction=...)")
    v = next((v for v in vary if v.name == FRICTION), None)
    mu_lo = lowest(v) if v is not None else cfg.friction
    if cfg.friction_kinetic > mu_lo:
        raise BhqError(f"--friction-kinetic {cfg.friction_kinetic:g} exceeds the lowest "
                       f"static friction of the sweep, {mu_lo:g} (kinetic friction is at "
                       "most the static)")  # fmt: skip


def check_sweep_friction(cfg: Any, model: Any, controllers: tuple[str, ...],
                         vary: tuple[Vary, ...], amplitudes: tuple[float, ...]) -> None:  # fmt: skip
    """A friction sweep's checks before any work: what ``bhq sim --friction`` would refuse
    for any of its robots, as one line now (not as failed chunks later).

    Parameters
    ----------
    cfg : SimConfig
        The sweep's configuration (the model's run defaults in).
    model : Model
        Its model.
    controllers : tuple of str
        Its controllers.
    vary : tuple of Vary
        Its sampled quantities.
    amplitudes : tuple of float
        Its disturbance levels.

    Raises
    ------
    BhqError
        ``friction_kinetic`` above a μ the sweep draws; a disturbance level besides a
        loop's own disturbance (a robot's run has one); a controller ``bhq sim --friction``
        refuses (no dynamics, the exact set-valued SMC) or a model without a sliding model.
    """
    from bhq.engine.model.disturbance import parse_disturbance
    from bhq.engine.run.simulate import build
    from bhq.engine.run.slipping import check_friction

    _kinetic(cfg, vary)
    if not on_friction(cfg, vary):
        return
    if any(a != 0 for a in amplitudes) and parse_disturbance(cfg.disturbance).kind != "none":
        raise BhqError(f"--disturbance-amplitude with --disturbance {cfg.disturbance}: a robot "
                       "on a floor of finite friction runs one disturbance; give one of them")  # fmt: skip
    varied = any(v.name == FRICTION for v in vary)
    for c in controllers:
        probe = replace(cfg, controller=c, friction=1.0, friction_kinetic=None,
                        dt_out=min(cfg.dt_out, cfg.t_end))  # fmt: skip
        b = build(probe, model=model)  # what bhq sim checks, with its integrator
        try:
            check_friction(b.cfg, b.loop, b.method)
        except BhqError as exc:
            raise BhqError(f"--vary friction: {exc}" if varied else str(exc)) from None


def robot_config(cfg: Any, controller: str, model: Any, values: dict[str, Any]) -> Any:
    """The ``bhq sim`` configuration of one robot of a friction sweep.

    Parameters
    ----------
    cfg : SimConfig
        The sweep's configuration.
    controller : str
        The robot's controller.
    model : Model
        The sweep's model.
    values : dict
        The robot's sampled values (:func:`bhq.engine.sweep.specs.sample`, one robot):
        every parameter, ``<q>0``, ``amplitude`` and ``friction``.

    Returns
    -------
    SimConfig
        ``cfg`` with the robot's plant parameters, start, μ and disturbance (its amplitude
        a as ``sin:a:omega``), no wall-clock limit, and an output grid no coarser than
        t_end.
    """
    a = float(values["amplitude"])
    return replace(
        cfg,
        controller=controller,
        plant={p: float(values[p]) for p in model.parameter_names},
        q0=tuple(float(values[f"{q}0"]) for q in model.q_names),
        friction=float(values[FRICTION]),
        disturbance=cfg.disturbance if a == 0 else f"sin:{a!r}:{float(cfg.omega)!r}",
        time_limit=None,  # a sweep's robot runs to its end (the sweep has its --budget)
        dt_out=min(cfg.dt_out, cfg.t_end),
    )


def run_robot(cfg: Any, model: Any) -> Any:
    """One robot's run on the slipping plant: ``bhq sim``'s own.

    Parameters
    ----------
    cfg : SimConfig
        Its configuration (:func:`robot_config`).
    model : Model
        The sweep's (loaded) model.

    Returns
    -------
    SimResult
        :func:`bhq.engine.run.simulate.run_sim`'s result, with its metrics.
    """
    from bhq.engine.run.simulate import run_sim

    return run_sim(cfg, progress=False, model=model)


def slip_columns(metrics: dict[str, Any]) -> dict[str, float]:
    """A robot's :data:`SLIP_COLUMNS` from its run's metrics (NaN where undefined).

    Parameters
    ----------
    metrics : dict
        The run's metrics.json content.

    Returns
    -------
    dict of str to float
        ``slip_events`` (an int), ``time_slipping`` (s), ``distance_slipped`` (m),
        ``max_mu_req``.
    """
    out: dict[str, Any] = {}
    for k in SLIP_COLUMNS:
        v = metrics.get(k)
        out[k] = int(v) if k == "slip_events" and v is not None else (
            math.nan if v is None else float(v))  # fmt: skip
    return out
