"""Reference UAV controller: feedback-linearizing orbit tracking with gyroscopic collision
avoidance (MODEL.md M10-M14 and M16).

Written on what a UAV holds on board, with any leading batch shape ``...`` and J other UAVs,
so that the batched core and a policy acting from an observation share it.
"""

from __future__ import annotations

import numpy as np

from recon_env.config import ReconConfig

DEN_EPS = 1e-9  # M11 guard on |V delta . eta|


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """2-D cross product a x b = a_x b_y - a_y b_x over the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...c,...c->...", a, b)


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
    eta = np.stack((-sin_th, cos_th), axis=-1)  # (..., 2)
    r = 0.5 * _dot(delta, delta)
    r_prev = 0.5 * _dot(delta_prev, delta_prev)
    r_dot = (r - r_prev) / T
    dp = delta - delta_prev + dc
    beta_hat = (-2.0 * _dot(dp, dc) + _dot(dc, dc)) / T**2
    num = -(V**2) - q**2 * (r - 0.5 * d**2) - 2.0 * q * r_dot - beta_hat
    den = V * _dot(delta, eta)
    # M11 guard: |den| < 1e-9 -> +-1e-9, + when den is exactly 0
    small = np.abs(den) < DEN_EPS
    den = np.where(small, np.where(den < 0.0, -DEN_EPS, DEN_EPS), den)
    return np.clip(num / den, -omega_max, omega_max)  # M12


def collision_imminent(
    mu: np.ndarray, rel_vel: np.ndarray, *, tau_h: float, d_safe: float
) -> np.ndarray:
    """M16 closest point of approach: 0 < t* < tau_h and miss < d_safe.

    mu: (..., 2) p_j - p_m [m]; rel_vel: (..., 2) u_j - u_m [m/s]. A pair with zero relative
    velocity keeps its distance and is never imminent (t* is undefined).
    """
    vv = _dot(rel_vel, rel_vel)
    moving = vv > 0.0
    t_star = np.divide(-_dot(mu, rel_vel), vv, out=np.zeros_like(vv), where=moving)
    miss = mu + t_star[..., None] * rel_vel
    return moving & (t_star > 0.0) & (t_star < tau_h) & (_dot(miss, miss) < d_safe**2)


def avoidance(
    mu: np.ndarray,
    vel_other: np.ndarray,
    other_mask: np.ndarray,
    cos_th: np.ndarray,
    sin_th: np.ndarray,
    *,
    V: float,
    R_c: float,
    omega_max: float,
    tau_h: float,
    d_safe: float,
    trigger: str = "cpa",
) -> tuple[np.ndarray, np.ndarray]:
    """M13 gyroscopic avoidance: (omega_ca, active) with active = A_m non-empty.

    mu: (..., J, 2) p_j - p_m [m]; vel_other: (..., J, 2) u_j [m/s]; other_mask: (..., J)
    bool, the slots that hold another UAV. A coincident pair (mu = 0) counts in A_m but adds
    nothing to S_m. sgn(0) = -1.
    """
    u_m = V * np.stack((cos_th, sin_th), axis=-1)[..., None, :]  # (..., 1, 2)
    dist2 = _dot(mu, mu)  # (..., J)
    near = other_mask & (dist2 <= R_c**2)
    if trigger == "cpa":
        near &= collision_imminent(mu, vel_other - u_m, tau_h=tau_h, d_safe=d_safe)
    terms = np.divide(_cross(mu, u_m), dist2, out=np.zeros_like(dist2), where=near & (dist2 > 0))
    s = terms.sum(axis=-1)
    omega_ca = np.where(s > 0.0, omega_max, -omega_max)
    return omega_ca, near.any(axis=-1)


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
    omega_trk = tracking_rate(
        delta, delta_prev, dc, cos_th, sin_th, d,
        V=config.V, q=config.q, T=config.T, omega_max=config.omega_max,
    )  # fmt: skip
    omega_ca, active = avoidance(
        mu, vel_other, other_mask, cos_th, sin_th,
        V=config.V, R_c=config.R_c, omega_max=config.omega_max,
        tau_h=config.tau_h, d_safe=config.d_safe, trigger=config.avoidance_trigger,
    )  # fmt: skip
    return np.where(active, omega_ca, omega_trk), active
