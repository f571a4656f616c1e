"""MuJoCo reference of bhq's ``ball`` model: one free sphere on a plane (tests only).

An *independent* model of a ball of mass ``m``, radius ``R`` and isotropic central inertia
``I`` (bhq.generated.ball's parameters), for tests that compare bhq's sliding and rolling
ball with a physics engine. Like :mod:`tests.reference.mujoco_bhq1` it needs ``mujoco``:
import it only after ``pytest.importorskip("mujoco")``.

The floor is the plane ``z = 0`` of the plane's frame; a slope is gravity tilted
(:func:`tests.reference.mujoco_bhq1.gravity`). The contact and solver settings are
:data:`tests.reference.mujoco_bhq1.SOLVER` with the caller's overrides (for sliding:
``{"noslip_iterations": 0, "friction": μ}``): elliptic cone, condim 3 (sliding friction
only: no torsional or rolling friction), contact time constant 2 ms, RK4 at 0.5 ms.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping

import mujoco
import numpy as np

from .mujoco_bhq1 import SOLVER, gravity, scene_settings

__all__ = ["PARAMETERS", "build_mjcf", "simulate"]

#: The ball's parameters (SI): radius ``R``, mass ``m``, central inertia ``I`` (bhq's
#: ``ball`` defaults), gravity ``g`` tilted by ``slope`` towards ``slope_dir`` (rad).
PARAMETERS: dict[str, float] = {
    "R": 0.1,
    "m": 2.0,
    "I": 6.67e-4,
    "g": 9.81,
    "slope": 0.0,
    "slope_dir": 0.0,
}


def _nums(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def build_mjcf(params: Mapping[str, float], *, solver: Mapping[str, object] | None = None) -> str:
    """MJCF XML of the ball.

    Parameters
    ----------
    params : mapping
        Physical parameters; missing names are taken from :data:`PARAMETERS`.
    solver : mapping, optional
        Overrides of :data:`tests.reference.mujoco_bhq1.SOLVER`.

    Returns
    -------
    str
        The model: a ground plane and a body ``ball`` (free joint, explicit ``<inertial>``,
        a sphere geom of mass 0 that serves contact only).
    """
    p = {**PARAMETERS, **params}
    s = {**SOLVER, **(solver or {})}
    option, contact = scene_settings(s, gravity(p))
    return f"""<mujoco model="ball">
  {option}
  <worldbody>
    <geom name="ground" type="plane" size="0 0 1" {contact}/>
    <body name="ball" pos="0 0 {float(p["R"])!r}">
      <freejoint name="ball"/>
      <inertial pos="0 0 0" mass="{float(p["m"])!r}" diaginertia="{_nums([p["I"]] * 3)}"/>
      <geom name="ball" type="sphere" size="{float(p["R"])!r}" mass="0" {contact}/>
    </body>
  </worldbody>
</mujoco>
"""


def _key(d: Mapping[str, object]) -> tuple:
    """A hashable form of a parameter or solver mapping (the cache's key)."""
    return tuple(sorted((k, tuple(v) if isinstance(v, list | tuple) else v) for k, v in d.items()))


@functools.lru_cache(maxsize=16)
def _penetration(pkey: tuple, skey: tuple) -> float:
    """The depth at rest under the normal load ``m g cos(slope)``: settled for 0.5 s on a
    level floor whose gravity is the slope's normal component (on the slope itself the ball
    would move while it settles)."""
    p = dict(pkey)
    level = {**p, "g": p["g"] * np.cos(p["slope"]), "slope": 0.0}
    model = mujoco.MjModel.from_xml_string(build_mjcf(level, solver=dict(skey)))
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=int(round(0.5 / model.opt.timestep)))
    return float(p["R"] - data.qpos[2])


def _floor_force(model, data) -> np.ndarray:
    """The floor's force on the ball (world frame), summed over the contacts."""
    total, f6 = np.zeros(3), np.zeros(6)
    ground = model.geom("ground").id
    for i in range(data.ncon):
        c = data.contact[i]
        mujoco.mj_contactForce(model, data, i, f6)
        f = c.frame.reshape(3, 3).T @ f6[:3]
        total += f if c.geom1 == ground else -f
    return total


def simulate(
    centre_velocity,
    omega,
    t_end: float,
    dt_out: float,
    params: Mapping[str, float] | None = None,
    *,
    solver: Mapping[str, object] | None = None,
    torque: Callable[[float], tuple[float, float, float]] | None = None,
) -> dict[str, np.ndarray]:
    """Simulate the ball in MuJoCo from the origin, pressed in by its static penetration.

    Parameters
    ----------
    centre_velocity : array_like (2,)
        ``(ẋ, ẏ)`` of the centre at the start (m/s).
    omega : array_like (3,)
        Angular velocity at the start, world frame (rad/s).
    t_end, dt_out : float
        Duration and output interval (s), ``dt_out`` a whole multiple of the timestep.
    params : mapping, optional
        Physical parameters, defaults :data:`PARAMETERS`.
    solver : mapping, optional
        Overrides of :data:`tests.reference.mujoco_bhq1.SOLVER`.
    torque : callable, optional
        ``torque(t) -> (T_x, T_y, T_z)``, an external torque on the ball (world frame, N·m,
        ``xfrc_applied``), called once per timestep with the time at its start and held over
        the step; default none.

    Returns
    -------
    dict of numpy.ndarray
        ``t`` (n,); ``position`` (n, 2) and ``velocity`` (n, 2) of the centre; ``omega``
        (n, 3) in the world frame; ``slip`` (n, 2), the velocity of the ball's material point
        at the contact point (midway between its lowest point and the plane), tangential
        part; ``force`` (n, 3), the floor's force ``[F_x, F_y, N]``; ``impulse`` (n, 3), the
        floor's impulse since the start from the momentum balance, ``m (v(t) − v(0)) − m g t``
        (its action on the motion where the force at a sample chatters); ``energy`` (n,),
        ``T + U`` with ``U = -m g·r``; ``penetration`` (n,), ``R - z``.
    """
    p = {**PARAMETERS, **(params or {})}
    s = {**SOLVER, **(solver or {})}
    model = mujoco.MjModel.from_xml_string(build_mjcf(p, solver=s))
    data = mujoco.MjData(model)
    steps = int(round(dt_out / model.opt.timestep))
    if steps < 1 or abs(steps * model.opt.timestep - dt_out) > 1e-9 * dt_out:
        raise ValueError(f"dt_out={dt_out} is not a whole multiple of the timestep")
    n = int(np.floor(t_end / dt_out + 1e-9)) + 1
    R = p["R"]
    data.qpos[:] = [0.0, 0.0, R - _penetration(_key(p), _key(s)), 1.0, 0.0, 0.0, 0.0]
    data.qvel[:] = [*centre_velocity, 0.0, *omega]  # body frame = world frame at the start
    names = ("t", "position", "velocity", "omega", "slip", "force", "impulse", "energy",
             "penetration")  # fmt: skip
    shapes = (n, (n, 2), (n, 2), (n, 3), (n, 2), (n, 3), (n, 3), n, n)
    out = {k: np.zeros(shape) for k, shape in zip(names, shapes, strict=True)}
    gvec = gravity(p)
    for k in range(n):
        if k and torque is None:
            mujoco.mj_step(model, data, nstep=steps)
        elif k:
            for _ in range(steps):
                data.xfrc_applied[1, 3:6] = torque(data.time)
                mujoco.mj_step(model, data)
        mujoco.mj_forward(model, data)
        w = data.xmat[1].reshape(3, 3) @ data.qvel[3:6]  # the free joint's ω is in the body frame
        v, z = data.qvel[0:3], data.qpos[2]
        out["t"][k] = data.time
        out["position"][k] = data.qpos[0:2]
        out["velocity"][k] = v[:2]
        out["omega"][k] = w
        out["slip"][k] = (v + np.cross(w, [0.0, 0.0, -0.5 * (R + z)]))[:2]
        out["force"][k] = _floor_force(model, data)
        out["impulse"][k] = p["m"] * (v - data.time * gvec)
        out["energy"][k] = (
            0.5 * p["m"] * v @ v + 0.5 * p["I"] * w @ w - p["m"] * gvec @ data.qpos[:3]
        )
        out["penetration"][k] = R - z
    out["impulse"] -= out["impulse"][0]
    return out
