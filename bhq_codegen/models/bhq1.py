"""Model ``bhq1``: the physical robot of the paper's Section 2 — shell, shaft, pendulum, two motors.

BHQ-1 is a spherical shell of radius R = 0.1 m with a hollow shaft on bearings along a
diameter (the shaft axis X_b); the shaft carries the motors and electronics.  Motor 1,
whose output axle is fixed to the shell, turns the shaft (and everything on it) about
X_b relative to the shell; motor 2 swings a mass on a link relative to the shaft.  The
robot rolls because the displaced mass makes a gravity torque: turning the mass about
X_b drives it forward or backward, tilting it sideways makes it veer (Section 2).

Coordinates q = [x, y, β, φ, ψ, θ, α]:

* x, y, and the shell's Z-Y-X angles (ψ heading, β tilt of the shaft, φ roll about it),
  exactly as for the paper's models (Eq. 1, docs/derivation.md §1);
* θ, motor 1's angle: the shaft frame is R_shell R_x(−θ) (the joint axis is −X_b, so
  that a positive motor-1 torque drives the robot forward, φ̇ > 0, see below);
* α, motor 2's angle: the pendulum frame is R_shaft R_y(α); the mass hangs at
  (0, 0, −l) in it, so α swings it along the shaft, i.e. sideways.

The robot's absolute pitch of the mass about the shaft is φ − θ; in normal motion the
shaft is near horizontal (β ≈ 0), φ − θ and α stay within about ±60°, and the shell
rolls (φ grows without bound, θ with it).  None of that is near a singular set.
**Singular set**: cos β = 0, the shaft vertical (the Z-Y-X gimbal lock: ψ̇ and φ̇ then
turn about the same axis).  The run time detects it like the ``ball`` model's lock.

Constraints: rolling without slip only.  A real ball on a hard floor can spin about the
vertical (the friction torque about the contact normal is small), so bhq1 has **no
no-spin constraint** (unlike ``ball`` and ``paper``, which take the paper's Eq. 6): its
reduced velocities are v = [β̇, φ̇, ψ̇, θ̇, α̇], five of them, driven by two motors — the
system is underactuated (B̄ is 5×2).

Parameters (assumptions where the paper is silent; R and the total mass of 2 kg are the
paper's, Section 5):

============  ========  ==========================================================
shell m_s      0.8 kg   an acrylic shell 3-4 mm thick, 0.2 m across (0.126 m² of
                        PMMA at 1.18 g/cm³: about 0.15 kg per mm, so ≈ 0.5-0.6 kg for
                        3.5 mm) plus flanges and bearings
I_s            (2/3) m_s R² = 5.33e-3 kg m², a thin spherical shell
shaft m_f      0.6 kg   hollow shaft, two geared DC motors (≈ 0.15 kg each), camera,
                        electronics; centre of mass on the centre
J_fx           2e-4     about the shaft axis: compact masses near the axis
J_fy, J_fz     2.5e-3   about the cross axes: 0.6 kg spread along ±0.09 m
                        (≈ m_f (2R)²/12 = 2e-3, plus the motors near the ends)
mass m_p       0.6 kg   the battery pack, the heaviest single part (≈ 30 % of the mass)
l              0.05 m   its centre of mass half-way between centre and shell: the link
                        must clear the shaft and swing ±60° inside R = 0.1 m
J_p            1.7e-4   a 5 × 5 × 3 cm block of 0.6 kg: (1/12) m (a² + b²)
============  ========  ==========================================================

Inputs: τ1 = motor 1 (on the shaft about −X_b, reaction on the shell), τ2 = motor 2 (on
the pendulum about the shaft's y axis, reaction on the shaft).  The dynamics come from
the bodies' energies through the same pipeline as every model (docs/derivation.md §8).
Its default controller is ``pendulum`` (the paper's law steered by the pendulum,
docs/pendulum-control.md).

Run defaults: the paper's forward rate C = 0.05 rad/s suits the paper's models, whose law
decays e_p at k = 1 1/s whatever C; bhq1 steers by leaning while it rolls, and its law's
decay rate is k_eff = min(k, ½ κ₀ |C| sin β_max, K_he/4) (docs/pendulum-control.md §2,
κ₀ = 0.667, β_max = 0.5 rad): 0.008 1/s at C = 0.05, |e_p| down to 1 % only after
ln(100)/0.008 ≈ 580 s.  At C = 1 rad/s (rolling at R C = 0.1 m/s, which the mass's
m_p g l = 0.29 N m drives) k_eff = 0.16 1/s: 1 % after 29 s, inside t_end = 60 s with
twice the margin.  Measured (``bhq sim --model bhq1 --path parabola``): |e_p| 8.5 → 0.002 m,
converged.
"""

import sympy as sp

from bhq.codegen.model import Body, Joint, ModelSpec, Parameter

R, m_s, m_f, m_p, l = sp.symbols("R m_s m_f m_p l", positive=True)
I_s, J_fx, J_fy, J_fz, J_p = sp.symbols("I_s J_fx J_fy J_fz J_p", positive=True)
theta, alpha = sp.symbols("theta alpha", real=True)

shaft = Body("shaft", m_f, sp.diag(J_fx, J_fy, J_fz))
pendulum = Body("pendulum", m_p, J_p * sp.eye(3), offset=sp.Matrix([0, 0, -l]))

MODEL = ModelSpec(
    name="bhq1",
    description=(
        "The physical BHQ-1 (Section 2): spherical shell, hollow shaft on bearings along X_b "
        "with motor 1 (theta, axis -X_b), pendulum mass on motor 2's link (alpha, swinging "
        "along the shaft), gravity; rolling without slip, spin about the vertical free; "
        "underactuated (5 reduced velocities, 2 motors). Singular set: cos(beta) = 0."
    ),
    parameters=(
        Parameter(R, 0.1, "m", "shell radius"),
        Parameter(m_s, 0.8, "kg", "shell mass"),
        Parameter(m_f, 0.6, "kg", "shaft mass (with motors and electronics)"),
        Parameter(m_p, 0.6, "kg", "pendulum mass"),
        Parameter(l, 0.05, "m", "pendulum length (centre to its centre of mass)"),
        Parameter(I_s, 0.8 * 0.1**2 * 2 / 3, "kg m^2", "shell central inertia (thin shell)"),
        Parameter(J_fx, 2e-4, "kg m^2", "shaft inertia about its axis"),
        Parameter(J_fy, 2.5e-3, "kg m^2", "shaft inertia about its y axis"),
        Parameter(J_fz, 2.5e-3, "kg m^2", "shaft inertia about its z axis"),
        Parameter(J_p, 1.7e-4, "kg m^2", "pendulum central inertia"),
    ),
    radius=R,
    bodies=(Body("shell", m_s, I_s * sp.eye(3)),),
    joints=(
        Joint("motor1", "shell", shaft, sp.Matrix([-1, 0, 0]), theta),
        Joint("motor2", "shaft", pendulum, sp.Matrix([0, 1, 0]), alpha),
    ),
    no_spin=False,
    default_controller="pendulum",
    # See the docstring: the forward rate that makes the law converge within the run.
    run_defaults={"C": 1.0, "t_end": 60.0},
)
