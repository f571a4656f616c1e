"""MuJoCo reference simulator of the physical robot ``bhq1`` (tests only).

This module is an *independent* model of BHQ-1, a rigid multibody system in
MuJoCo with no code in common with ``bhq``'s symbolic derivation, for tests that
compare the two. It needs the ``mujoco`` package, which the product never needs
at run time: import it only from tests, after ``pytest.importorskip("mujoco")``.

The robot
---------
Ground: plane ``z = 0``, gravity ``g`` along ``-z``. World axes X, Y, Z.
Generalised coordinates ``q = [x, y, β, φ, ψ, θ, α]`` (:data:`COORDINATES`):

* shell: free body, centre at ``(x, y, ≈R)``, orientation
  ``R_shell = R_z(ψ) R_y(β) R_x(φ)`` (Z-Y-X), mass ``m_s``, central inertia
  ``I_s·1``; its sphere geom (radius ``R``) is the only thing that touches the ground;
* shaft: hinge "motor1" about ``-x`` of the shell frame through the centre,
  ``R_shaft = R_shell R_x(-θ)``; mass ``m_f`` at the centre, inertia
  ``diag(J_fx, J_fy, J_fz)`` in the shaft frame;
* pendulum: hinge "motor2" about ``y`` of the shaft frame through the centre,
  ``R_pend = R_shaft R_y(α)``; mass ``m_p`` at ``(0, 0, -l)`` of its frame,
  inertia ``J_p·1``;
* motors: actuators with gear 1 on the two hinges, so ``τ1`` acts on the shaft
  about ``-x`` of the shell and ``-τ1`` on the shell; ``τ2`` acts on the
  pendulum about ``y`` of the shaft and ``-τ2`` on the shaft.

The shell's angular velocity is ``ω = ψ̇ e_z + β̇ N + φ̇ X_b`` with
``N = (-sin ψ, cos ψ, 0)`` and ``X_b = (cos β cos ψ, cos β sin ψ, -sin β)``;
rolling is ``ṗ = ω × (R e_z)``. At ``β = ψ = 0`` the shaft turns in space at
``φ̇ - θ̇`` about X, so it is *still* for ``θ̇ = +φ̇`` (not ``-φ̇``).

Solver settings (:data:`SOLVER`) and what they give
---------------------------------------------------
Timestep 5e-4 s, RK4; elliptic friction cone, condim 3 (sliding friction only:
no torsional or rolling friction), friction coefficient 5; contact
``solref = (0.002, 1)`` (time constant 2 ms = 4 timesteps, critical damping),
``solimp = (0.99, 0.999, 1e-4)``; Newton solver, 100 iterations, tolerance 1e-10;
``noslip_iterations = 10`` (the no-slip post-solve; 3 already give the same result).
Measured with MuJoCo 4.0.1 (the tests also pass with 3.0.1 and 3.3.7) on the
scenarios of ``tests/test_mujoco_reference.py``:

* penetration: 4.909e-7 m at rest (:func:`static_penetration`), 3.9e-7..6.4e-7 m
  in all the scenarios (it follows the normal load);
* slip: the tangential speed of the shell at the contact point is ≤ 1.5e-8 m/s.
  The full speed returned as ``slip`` adds the normal velocity of the compliant
  contact: 5e-14 m/s in steady rolling, 6.5e-8 rocking, 4e-7 under constant
  motor torques, 1.8e-5 m/s at most in the first 10 ms of a start whose normal
  load differs from the static one (the penetration relaxes to the new load),
  5e-6 m/s after that;
* friction needed: |F_t|/F_n ≤ 0.059 (τ1 = 0.1 N·m), far inside the cone;
* energy, τ = 0: steady rolling at φ̇ = 1 rad/s keeps T + U to 4e-15 J (3e-13
  of T) over 2 s; rocking at amplitude 0.05 rad to 7.2e-9 J over 20 s (2e-5 of
  its largest T), bounded; a tumbling 3-D motion to 3.7e-6 J over 1 s (8e-5 of
  T), 5.5e-6 J over 3 s. These changes are the soft contact's, not the
  integrator's: the centre's height follows the load on the compliant contact
  (M g Δδ ≈ 5e-6 J for Δδ = 2.5e-7 m) and the contact's elastic energy is not in
  T + U; halving the contact time constant (4 times the stiffness) makes them
  4 times smaller. Without the no-slip post-solve the friction constraint
  creeps (slip 4e-7 m/s) and dissipates about 1e-8 J/s while rocking;
* halving or doubling the timestep changes none of these numbers at the digits
  given; ``implicitfast`` instead of RK4 loses 1.3e-6 J in 2 s of rocking.

Cost: about 26 µs of wall time per step, i.e. 1 s of simulated time in 0.05 s.

Sliding
-------
For a contact that slips, pass ``solver={"noslip_iterations": 0, "friction": μ}`` (the
no-slip post-solve would hold it) and, for a sliding start, ``centre_velocity``. While it
slides the soft contact chatters: the convex cone turns the friction's reference
acceleration into a normal push, so the shell hops (1e-6 m at μ = 0.02 and 0.8 m/s of slip)
and N at a sample jumps between 0 and a few M g. Its impulse (output ``impulse``, from the
momentum balance) is what to compare. The measurements are in tests/test_mujoco_sliding.py.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping

import mujoco
import numpy as np

__all__ = [
    "COORDINATES",
    "PARAMETERS",
    "SOLVER",
    "build_mjcf",
    "quat_from_zyx",
    "simulate",
    "static_penetration",
    "zyx_from_quat",
]

#: Names of the generalised coordinates, in the order of ``q``.
COORDINATES: tuple[str, ...] = ("x", "y", "beta", "phi", "psi", "theta", "alpha")

_R = 0.1
_M_S = 0.8

#: Physical parameters of bhq1 (SI units): shell radius ``R``, masses ``m_s``
#: (shell), ``m_f`` (shaft), ``m_p`` (pendulum), pendulum length ``l``, inertias
#: ``I_s = (2/3) m_s R²`` (thin shell), ``J_fx, J_fy, J_fz`` (shaft), ``J_p``
#: (pendulum, central), gravity ``g``, tilted by ``slope`` (rad) towards ``slope_dir`` (the
#: floor inclined: gravity ``g (sin a cos d, sin a sin d, -cos a)`` in the plane's frame,
#: docs/contact.md §2). Total mass 2.0 kg.
PARAMETERS: dict[str, float] = {
    "R": _R,
    "m_s": _M_S,
    "m_f": 0.6,
    "m_p": 0.6,
    "l": 0.05,
    "I_s": 2.0 / 3.0 * _M_S * _R**2,
    "J_fx": 2.0e-4,
    "J_fy": 2.5e-3,
    "J_fz": 2.5e-3,
    "J_p": 1.7e-4,
    "g": 9.81,
    "slope": 0.0,
    "slope_dir": 0.0,
}

#: MuJoCo solver and contact settings used by :func:`build_mjcf` (module docstring).
SOLVER: dict[str, object] = {
    "timestep": 5e-4,
    "integrator": "RK4",
    "cone": "elliptic",
    "noslip_iterations": 10,
    "iterations": 100,
    "tolerance": 1e-10,
    "friction": 5.0,
    "solref": (0.002, 1.0),
    "solimp": (0.99, 0.999, 1e-4, 0.5, 2.0),
}


def _num(v: float) -> str:
    return repr(float(v))


def _nums(values) -> str:
    return " ".join(_num(v) for v in values)


def scene_settings(s: Mapping[str, object], g: np.ndarray) -> tuple[str, str]:
    """The ``<option>`` element and a geom's contact attributes of solver settings ``s``
    (:data:`SOLVER`'s keys) with gravity ``g``: shared by every reference model."""
    contact = (
        f'condim="3" friction="{_num(s["friction"])} 0 0" '
        f'solref="{_nums(s["solref"])}" solimp="{_nums(s["solimp"])}"'
    )
    option = (
        f'<option timestep="{_num(s["timestep"])}" integrator="{s["integrator"]}"\n'
        f'          gravity="{_nums(g)}" cone="{s["cone"]}"\n'
        f'          noslip_iterations="{int(s["noslip_iterations"])}"\n'
        f'          iterations="{int(s["iterations"])}" tolerance="{_num(s["tolerance"])}"/>'
    )
    return option, contact


def build_mjcf(params: Mapping[str, float], *, solver: Mapping[str, object] | None = None) -> str:
    """MJCF XML of bhq1.

    Parameters
    ----------
    params : mapping
        Physical parameters; missing names are taken from :data:`PARAMETERS`.
    solver : mapping, optional
        Overrides of :data:`SOLVER`.

    Returns
    -------
    str
        The model: bodies ``shell`` (free joint, sphere geom), ``shaft`` (hinge
        ``motor1``, axis ``-x``) and ``pendulum`` (hinge ``motor2``, axis ``y``),
        each with an explicit ``<inertial>`` (the sphere geom has mass 0 and only
        serves contact); a ground plane; two unlimited motors of gear 1.
    """
    p = {**PARAMETERS, **params}
    s = {**SOLVER, **(solver or {})}
    option, contact = scene_settings(s, gravity(p))
    return f"""<mujoco model="bhq1">
  {option}
  <worldbody>
    <geom name="ground" type="plane" size="0 0 1" {contact}/>
    <body name="shell" pos="0 0 {_num(p["R"])}">
      <freejoint name="shell"/>
      <inertial pos="0 0 0" mass="{_num(p["m_s"])}" diaginertia="{_nums([p["I_s"]] * 3)}"/>
      <geom name="shell" type="sphere" size="{_num(p["R"])}" mass="0" {contact}/>
      <body name="shaft">
        <joint name="motor1" type="hinge" pos="0 0 0" axis="-1 0 0"/>
        <inertial pos="0 0 0" mass="{_num(p["m_f"])}"
                  diaginertia="{_nums([p["J_fx"], p["J_fy"], p["J_fz"]])}"/>
        <body name="pendulum">
          <joint name="motor2" type="hinge" pos="0 0 0" axis="0 1 0"/>
          <inertial pos="0 0 {_num(-p["l"])}" mass="{_num(p["m_p"])}"
                    diaginertia="{_nums([p["J_p"]] * 3)}"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="motor1" joint="motor1" gear="1" ctrllimited="false"/>
    <motor name="motor2" joint="motor2" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
"""


def gravity(p: Mapping[str, float]) -> np.ndarray:
    """The gravitational acceleration in the plane's frame (a floor inclined by ``slope``,
    its downhill direction ``slope_dir``)."""
    a, d = p["slope"], p["slope_dir"]
    return p["g"] * np.array([np.sin(a) * np.cos(d), np.sin(a) * np.sin(d), -np.cos(a)])


def _frozen(d: Mapping[str, object]) -> tuple:
    return tuple(sorted((k, tuple(v) if isinstance(v, list | tuple) else v) for k, v in d.items()))


@functools.lru_cache(maxsize=32)
def _settle(pkey: tuple, skey: tuple) -> float:
    p = dict(pkey)
    # On a level floor under the slope's normal load g cos(slope): on the slope itself the
    # robot would move while it settles (and a sliding contact chatters).
    level = {**p, "g": p["g"] * np.cos(p["slope"]), "slope": 0.0}
    model = mujoco.MjModel.from_xml_string(build_mjcf(level, solver=dict(skey)))
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=int(round(0.5 / model.opt.timestep)))
    return float(p["R"] - data.qpos[2])


def static_penetration(
    params: Mapping[str, float] | None = None, solver: Mapping[str, object] | None = None
) -> float:
    """Depth of the shell in the ground at rest, measured.

    The robot is dropped from contact (centre at height ``R``, at rest, τ = 0)
    and settled for 0.5 s (250 contact time constants); the result is cached. On a
    slope it is settled on a level floor under the normal load, gravity ``g cos(slope)``.

    Parameters
    ----------
    params, solver : mapping, optional
        As in :func:`build_mjcf`.

    Returns
    -------
    float
        ``R - z_centre`` at rest, in m (4.909e-7 m with the defaults).
    """
    p = _frozen({**PARAMETERS, **(params or {})})
    return _settle(p, _frozen({**SOLVER, **(solver or {})}))


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def quat_from_zyx(beta: float, phi: float, psi: float) -> np.ndarray:
    """Quaternion of the Z-Y-X shell angles.

    Parameters
    ----------
    beta, phi, psi : float
        Angles (rad) of ``R_z(ψ) R_y(β) R_x(φ)``.

    Returns
    -------
    numpy.ndarray
        Unit quaternion ``(w, x, y, z)`` (MuJoCo's order) of that rotation.
    """
    qz = np.array([np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2)])
    qy = np.array([np.cos(beta / 2), 0.0, np.sin(beta / 2), 0.0])
    qx = np.array([np.cos(phi / 2), np.sin(phi / 2), 0.0, 0.0])
    return _qmul(_qmul(qz, qy), qx)


def _rotmat(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def zyx_from_quat(quat: np.ndarray) -> tuple[float, float, float]:
    """Z-Y-X shell angles of a quaternion (inverse of :func:`quat_from_zyx`).

    Parameters
    ----------
    quat : array_like
        Quaternion ``(w, x, y, z)``, normalised here.

    Returns
    -------
    tuple of float
        ``(β, φ, ψ)`` with ``β`` in ``[-π/2, π/2]`` and ``φ, ψ`` in ``(-π, π]``.
    """
    r = _rotmat(quat)
    beta = float(np.arctan2(-r[2, 0], np.hypot(r[0, 0], r[1, 0])))
    phi = float(np.arctan2(r[2, 1], r[2, 2]))
    psi = float(np.arctan2(r[1, 0], r[0, 0]))
    return beta, phi, psi


def _omega_world(beta: float, psi: float, dbeta: float, dphi: float, dpsi: float) -> np.ndarray:
    """ω = ψ̇ e_z + β̇ N + φ̇ X_b, in the world frame."""
    n = np.array([-np.sin(psi), np.cos(psi), 0.0])
    xb = np.array([np.cos(beta) * np.cos(psi), np.cos(beta) * np.sin(psi), -np.sin(beta)])
    return np.array([0.0, 0.0, dpsi]) + dbeta * n + dphi * xb


def _euler_rates(beta: float, psi: float, omega: np.ndarray) -> tuple[float, float, float]:
    """(β̇, φ̇, ψ̇) of a world angular velocity (singular at cos β = 0)."""
    s, c = np.sin(psi), np.cos(psi)
    dbeta = -s * omega[0] + c * omega[1]
    dphi = (c * omega[0] + s * omega[1]) / np.cos(beta)
    dpsi = omega[2] + np.sin(beta) * dphi
    return float(dbeta), float(dphi), float(dpsi)


def _floor_force(model, data) -> np.ndarray:
    """The floor's force on the shell in the world frame, over all active contacts.

    ``mj_contactForce`` gives it in the contact frame (rows of ``contact.frame``: the normal,
    from geom1 to geom2, then two tangents) as the force geom1 exerts on geom2; the ground is
    geom 0, so with the ground as geom1 it is the force on the shell."""
    total, f6 = np.zeros(3), np.zeros(6)
    ground = model.geom("ground").id
    for i in range(data.ncon):
        c = data.contact[i]
        mujoco.mj_contactForce(model, data, i, f6)
        f = c.frame.reshape(3, 3).T @ f6[:3]
        total += f if c.geom1 == ground else -f
    return total


def simulate(
    q0,
    qd0,
    torque: Callable[[float], tuple[float, float]],
    t_end: float,
    dt_out: float,
    params: Mapping[str, float] | None = None,
    *,
    solver: Mapping[str, object] | None = None,
    centre_velocity: tuple[float, float] | None = None,
) -> dict[str, np.ndarray]:
    """Simulate bhq1 in MuJoCo from a state in bhq1 coordinates.

    The initial MuJoCo state: free-joint position ``(x, y, R - δ)`` with ``δ``
    the measured :func:`static_penetration`, quaternion of ``R_shell(β, φ, ψ)``,
    hinge angles ``θ, α``; angular velocity ``ω`` of the shell from
    ``β̇, φ̇, ψ̇``; hinge rates ``θ̇, α̇``. The given ``ẋ, ẏ`` are ignored:
    the centre's velocity is set by rolling at MuJoCo's contact point,
    ``ṗ = ω × (h e_z)`` with ``h = R - δ/2`` (the contact point lies midway
    between the sphere's lowest point and the plane), which differs from
    ``ω × (R e_z)`` by the relative amount ``δ/2R ≈ 2.5e-6``. With
    ``centre_velocity`` given, the centre's velocity is that instead (a sliding start).

    Parameters
    ----------
    q0, qd0 : array_like, shape (7,)
        ``[x, y, β, φ, ψ, θ, α]`` and their rates; ``|β| < π/2``.
    torque : callable
        ``torque(t) -> (τ1, τ2)`` in N·m, called once per timestep with the
        time at its start and held over the step.
    t_end : float
        Duration (s).
    dt_out : float
        Output interval (s), a whole multiple of the timestep; it must be short
        enough for φ and ψ to change by less than π between samples (unwrapping).
    params : mapping, optional
        Physical parameters, defaults :data:`PARAMETERS`.
    solver : mapping, optional
        Overrides of :data:`SOLVER` (for sliding: ``{"noslip_iterations": 0, "friction": μ}``,
        the no-slip post-solve off so that the contact can slip at the cone's edge).
    centre_velocity : (float, float), optional
        ``(ẋ, ẏ)`` of the centre at the start, in place of rolling's ``ω × (h e_z)``.

    Returns
    -------
    dict of numpy.ndarray
        With ``n = floor(t_end / dt_out) + 1`` samples, from ``t = 0``:

        ``t`` (n,)
            times (s);
        ``q`` (n, 7)
            ``x, y`` of the shell's centre, ``β, φ, ψ`` of the shell quaternion
            (Z-Y-X; ``φ, ψ`` unwrapped, starting at ``q0``'s values), hinge
            angles ``θ, α``;
        ``qd`` (n, 7)
            ``ẋ, ẏ`` of the centre, Euler rates from ``ω``, hinge rates;
        ``slip`` (n,)
            speed (m/s) of the shell's material point at the contact point;
        ``penetration`` (n,)
            ``R - z_centre`` (m), positive into the ground;
        ``energy`` (n,)
            ``T + U`` (J), ``T`` summed over the three bodies from MuJoCo's
            body velocities at their centres of mass and their masses and
            principal inertias, ``U = Σ m g z_G``;
        ``kinetic`` (n,)
            ``T`` alone (J);
        ``force`` (n, 3)
            the floor's force on the shell, summed over the contacts, in the plane's
            frame: ``[F_x, F_y, N]`` (MuJoCo's ``mj_contactForce``);
        ``impulse`` (n, 3)
            the floor's impulse ``∫₀ᵗ F dt`` from the momentum balance,
            ``M v_G(t) − M v_G(0) − M g t`` (``v_G`` the whole robot's centre of mass,
            ``mj_subtreeVel``): the floor's action on the motion where its force at a
            sample chatters (a sliding contact, tests/test_mujoco_sliding.py).
    """
    p = {**PARAMETERS, **(params or {})}
    s = {**SOLVER, **(solver or {})}
    q0 = np.asarray(q0, dtype=float).reshape(7)
    qd0 = np.asarray(qd0, dtype=float).reshape(7)
    if not (dt_out > 0 and t_end >= 0):
        raise ValueError("need dt_out > 0 and t_end >= 0")
    model = mujoco.MjModel.from_xml_string(build_mjcf(p, solver=s))
    data = mujoco.MjData(model)
    h = model.opt.timestep
    steps = int(round(dt_out / h))
    if steps < 1 or abs(steps * h - dt_out) > 1e-9 * dt_out:
        raise ValueError(f"dt_out={dt_out} is not a whole multiple of the timestep {h}")
    n = int(np.floor(t_end / dt_out + 1e-9)) + 1

    R = p["R"]
    z0 = R - static_penetration(p, s)
    x, y, beta, phi, psi, theta, alpha = q0
    _, _, dbeta, dphi, dpsi, dtheta, dalpha = qd0
    quat = quat_from_zyx(beta, phi, psi)
    omega = _omega_world(beta, psi, dbeta, dphi, dpsi)
    data.qpos[:] = [x, y, z0, *quat, theta, alpha]
    if centre_velocity is None:
        data.qvel[0:3] = np.cross(omega, [0.0, 0.0, 0.5 * (R + z0)])
    else:
        data.qvel[0:3] = [*centre_velocity, 0.0]
    data.qvel[3:6] = _rotmat(quat).T @ omega  # free-joint ω is in the body frame
    data.qvel[6:8] = [dtheta, dalpha]

    bodies = [model.body(name).id for name in ("shell", "shaft", "pendulum")]
    vel = np.zeros(6)
    out = {
        "t": np.zeros(n),
        "q": np.zeros((n, 7)),
        "qd": np.zeros((n, 7)),
        "slip": np.zeros(n),
        "penetration": np.zeros(n),
        "energy": np.zeros(n),
        "kinetic": np.zeros(n),
        "force": np.zeros((n, 3)),
        "impulse": np.zeros((n, 3)),
    }
    gvec = gravity(p)
    for k in range(n):
        if k:
            for _ in range(steps):
                data.ctrl[:] = torque(data.time)
                mujoco.mj_step(model, data)
        mujoco.mj_forward(model, data)  # derived quantities of the current state
        quat = data.qpos[3:7]
        beta, phi, psi = zyx_from_quat(quat)
        omega = _rotmat(quat) @ data.qvel[3:6]
        v, zc = data.qvel[0:3], data.qpos[2]
        out["t"][k] = data.time
        out["q"][k] = [data.qpos[0], data.qpos[1], beta, phi, psi, data.qpos[7], data.qpos[8]]
        out["qd"][k] = [v[0], v[1], *_euler_rates(beta, psi, omega), data.qvel[6], data.qvel[7]]
        out["slip"][k] = np.linalg.norm(v + np.cross(omega, [0.0, 0.0, -0.5 * (R + zc)]))
        out["penetration"][k] = R - zc
        kinetic = potential = 0.0
        for b in bodies:
            # (ω, v) of the body at its centre of mass, in its principal inertia frame
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, b, vel, 1)
            mass = model.body_mass[b]
            kinetic += 0.5 * mass * (vel[3:] @ vel[3:]) + 0.5 * (
                model.body_inertia[b] @ vel[:3] ** 2
            )
            potential -= mass * gvec @ data.xipos[b]
        out["kinetic"][k] = kinetic
        out["force"][k] = _floor_force(model, data)
        out["energy"][k] = kinetic + potential
        mujoco.mj_subtreeVel(model, data)  # the whole robot's momentum, less gravity's impulse
        out["impulse"][k] = model.body_subtreemass[0] * (data.subtree_linvel[0] - data.time * gvec)
    out["impulse"] -= out["impulse"][0]

    for i in (3, 4):  # φ, ψ: continuous, starting at the given angle (not reduced mod 2π)
        ang = np.unwrap(out["q"][:, i])
        out["q"][:, i] = ang + 2 * np.pi * np.round((q0[i] - ang[0]) / (2 * np.pi))
    return out
