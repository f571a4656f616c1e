"""The floor's force on the shell along a run: N, |F_t| and the friction it needs.

The generated ``contact_force(q, v, v̇, p)`` is the whole robot's momentum balance
F = M a_G − M g (docs/contact.md); here it is evaluated on a run's samples with the
plant's parameters and the plant's own acceleration v̇ (the closed loop's derivative), and
reduced to the normal force N = F_z, the friction force |F_t| = |(F_x, F_y)| and the
friction coefficient the rolling motion needs, μ_req = |F_t| / N (+inf where N ≤ 0: no
friction holds a shell that is not pressed on the floor).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "CONTACT_COLUMNS",
    "contact_records",
    "contact_metrics",
    "lift_off",
    "plant_acceleration",
]

#: The trajectory.csv columns of the contact force, in order.
CONTACT_COLUMNS = ("N", "F_t", "mu_req")


def plant_acceleration(module: Any, q: np.ndarray, v: np.ndarray, u: np.ndarray,
                       p: np.ndarray) -> np.ndarray:  # fmt: skip
    """v̇ = M̄⁻¹ (B̄ u − V̄ v − Ḡ) of the plant at every sample, for the inputs ``u`` it got.

    Used where the closed loop's derivative at a sample is not the motion's: a set-valued
    law (the exact sgn) whose applied torque, while it slides, is the implicit step's
    selection from Sgn(s), not the sgn the loop's function evaluates.

    Parameters
    ----------
    module : module
        The generated model module.
    q, v : ndarray (n, n_q), (n, n_v)
        The samples.
    u : ndarray (n, n_u)
        The inputs the plant got, τ − d.
    p : ndarray
        The plant's parameter vector.

    Returns
    -------
    ndarray (n, n_v)
        v̇.
    """
    f = np.einsum("nij,nj->ni", module.Bbar(q, p), u) - np.einsum(
        "nij,nj->ni", module.Vbar(q, v, p), v
    )
    return np.linalg.solve(module.Mbar(q, p), (f - module.Gbar(q, p))[..., None])[..., 0]


def contact_records(module: Any, q: np.ndarray, v: np.ndarray, dv: np.ndarray | None,
                    p: np.ndarray) -> dict[str, np.ndarray]:  # fmt: skip
    """N, |F_t| and μ_req at every sample.

    Parameters
    ----------
    module : module
        The generated model module (its ``contact_force``).
    q, v : ndarray (n, n_q), (n, n_v)
        The samples' configuration and reduced velocity.
    dv : ndarray (n, n_v) or None
        Their v̇ (None for a loop without dynamics: the columns are NaN).
    p : ndarray
        The plant's parameter vector.

    Returns
    -------
    dict
        ``N`` (N), ``F_t`` (N) and ``mu_req`` (1), each an ndarray (n,).
    """
    n = q.shape[0]
    if dv is None:
        return {k: np.full(n, np.nan) for k in CONTACT_COLUMNS}
    with np.errstate(all="ignore"):
        F = np.asarray(module.contact_force(q, v, dv, p), dtype=float).reshape(n, 3)
        N = F[:, 2]
        Ft = np.hypot(F[:, 0], F[:, 1])
        mu = np.where(N > 0, Ft / np.where(N > 0, N, 1.0), np.inf)
    mu = np.where(np.isfinite(N) & np.isfinite(Ft), mu, np.nan)
    return {"N": N, "F_t": Ft, "mu_req": mu}


def contact_metrics(t: np.ndarray, rec: dict[str, np.ndarray]) -> dict[str, Any]:
    """The largest μ_req and the smallest N over the run, and when.

    Parameters
    ----------
    t : ndarray (n,)
        The sample times.
    rec : dict
        :func:`contact_records`' arrays.

    Returns
    -------
    dict
        ``max_mu_req``, ``t_max_mu_req``, ``min_N``, ``t_min_N`` (None where undefined).
    """
    out: dict[str, Any] = {}
    for key, name, pick in (("mu_req", "max_mu_req", np.nanargmax), ("N", "min_N", np.nanargmin)):
        a = np.asarray(rec[key], dtype=float)
        if a.size == 0 or np.all(np.isnan(a)):
            out[name], out[f"t_{name}"] = None, None
            continue
        i = int(pick(a))
        out[name], out[f"t_{name}"] = float(a[i]), float(t[i])
    return out


def lift_off(t: np.ndarray, N: np.ndarray) -> tuple[int, float] | None:
    """Where the floor stops pressing on the shell: the first sample with N ≤ 0.

    The rolling model holds the shell on the floor whatever force that takes; where the
    force it needs is N ≤ 0 the floor would have to pull, so the shell lifts off and the
    model ends there.  The time is the zero of N interpolated linearly between the last
    sample with N > 0 and the first with N ≤ 0 (the sample time itself at the start).

    Parameters
    ----------
    t : ndarray (n,)
        The sample times.
    N : ndarray (n,)
        The normal force there.

    Returns
    -------
    tuple or None
        (number of samples kept: those before the lift-off, at least one; its time), or
        None if N > 0 throughout (NaN counts as no lift-off).
    """
    hit = np.nonzero(np.asarray(N) <= 0)[0]
    if hit.size == 0:
        return None
    i = int(hit[0])
    if i == 0:
        return 1, float(t[0])
    n0, n1 = float(N[i - 1]), float(N[i])
    return i, float(t[i - 1] + (t[i] - t[i - 1]) * n0 / (n0 - n1))
