"""Reference UAV controller: feedback-linearizing orbit tracking with gyroscopic collision
avoidance (docs/model.md M10-M14 and M16).

The equations are the compiled scalar functions of :mod:`recon_env.sim.kernels`
(``tracking_rate1``: M10-M12, ``collision_imminent1``: M16, ``avoidance1``: M13, ``uav_rate1``:
M14); the functions here apply them to arrays of any leading batch shape ``...`` with J other
UAVs, for users and tests. The environments' autopilots and :mod:`baselines.policies` run the
same scalar functions on the on-board observation rows.
"""

from __future__ import annotations

import numpy as np

from recon_env.policies.shield import avoidance  # M13 (the shield's wrapper; re-exported here)
from recon_env.sim import kernels as kn
from recon_env.sim.config import ReconConfig
from recon_env.sim.core import broadcast_rows, kernel_params

DEN_EPS = kn.DEN_EPS  # M11 guard on |V delta . eta|

__all__ = ["DEN_EPS", "avoidance", "collision_imminent", "tracking_rate", "uav_reference_rate"]


def tracking_rate(
    delta: np.ndarray,
    delta_prev: np.ndarray,
    dc: np.ndarray,
    cos_th: np.ndarray,
    sin_th: np.ndarray,
    d: np.ndarray,
    *,
    V: float,
    q: float,
    T: float,
    omega_max: float,
) -> np.ndarray:
    """omega_trk of M10-M12 [rad/s].

    delta, delta_prev: (..., 2) p - c_hat at k and k-1 [m]; dc: (..., 2) c_hat(k) - c_hat(k-1)
    [m]; cos_th, sin_th: (...) heading; d: (...) orbit radius [m].
    dp = p(k) - p(k-1) is recovered as delta - delta_prev + dc.
    """
    lead, (dl, pr, c_, c, s, dd) = broadcast_rows(
        delta, delta_prev, dc, cos_th, sin_th, d, trailing=(1, 1, 1, 0, 0, 0)
    )
    out = np.empty(c.shape[0])
    kn.tracking_map(out.size, out, dl, pr, c_, c, s, dd, V, q, T, omega_max)
    return out.reshape(lead)


def collision_imminent(
    mu: np.ndarray, rel_vel: np.ndarray, *, tau_h: float, d_safe: float
) -> np.ndarray:
    """M16 closest point of approach: 0 < t* < tau_h and miss < d_safe.

    mu: (..., 2) p_j - p_m [m]; rel_vel: (..., 2) u_j - u_m [m/s]. A pair with zero relative
    velocity keeps its distance and is never imminent (t* is undefined).
    """
    lead, (m, rv) = broadcast_rows(mu, rel_vel, trailing=(1, 1))
    out = np.empty(m.shape[0], dtype=bool)
    kn.imminent_map(out.size, out, m, rv, tau_h, d_safe)
    return out.reshape(lead)


def uav_reference_rate(
    delta: np.ndarray,
    delta_prev: np.ndarray,
    dc: np.ndarray,
    cos_th: np.ndarray,
    sin_th: np.ndarray,
    d: np.ndarray,
    mu: np.ndarray,
    vel_other: np.ndarray,
    other_mask: np.ndarray,
    config: ReconConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """M14 switching: omega_ca while A_m is non-empty, else omega_trk. Returns (omega, active)."""
    mask = np.asarray(other_mask, dtype=np.float64)
    lead, (dl, pr, c_, c, s, dd, m, v, k) = broadcast_rows(
        delta, delta_prev, dc, cos_th, sin_th, d, mu, vel_other, mask,
        trailing=(1, 1, 1, 0, 0, 0, 2, 2, 1),
    )  # fmt: skip
    prm, ip = kernel_params(config)
    omega, active = np.empty(c.shape[0]), np.empty(c.shape[0], dtype=bool)
    kn.uav_rate_map(
        omega.size, omega, active, dl, pr, c_, c, s, dd, m, v, k, prm, bool(ip[kn.I.cpa])
    )
    return omega.reshape(lead), active.reshape(lead)
