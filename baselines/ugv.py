"""Reference UGV controller: velocity alignment plus potential forces (MODEL.md M4-M7).

The controller is written on the quantities a UGV holds on board, with any leading batch
shape ``...`` and K table entries per UGV, so the same function serves the batched core
(K = N, the whole table, masked by the adjacency) and a policy acting from an observation.
"""

from __future__ import annotations

import numpy as np


def ugv_pair_forces(
    nbr_rel_pos: np.ndarray,
    nbr_vel: np.ndarray,
    nbr_mask: np.ndarray,
    own_vel_tilde: np.ndarray,
    *,
    T: float,
    a: float,
    r_d: float,
    kappa: float = 1.0,
) -> np.ndarray:
    """Pair forces f_ij of M5, (..., K, 2) [m/s^2 per unit T: f_i = -T sum_j f_ij is m/s].

    nbr_rel_pos: (..., K, 2) r^_ij - r^_ii [m], neighbour's compensated position relative to
        the UGV's own entry (own last broadcast, or its current position, per ``own_state``).
    nbr_vel: (..., K, 2) u~_ij [m/s]; nbr_mask: (..., K) bool, j in N_i.
    own_vel_tilde: (..., 2) u~_ii [m/s].
    A coincident pair (rho_ij = 0) and a masked slot exert no force.
    """
    # q_ij = r^_ii - r^_ij, e_ij = q_ij / rho_ij, v_ij = u~_ii - u~_ij
    q = -nbr_rel_pos
    rho = np.sqrt(np.einsum("...c,...c->...", q, q))[..., None]  # (..., K, 1)
    apart = (rho > 0.0) & nbr_mask[..., None]
    e = np.divide(q, rho, out=np.zeros_like(q), where=apart)
    v = own_vel_tilde[..., None, :] - nbr_vel
    pred = rho - r_d + kappa * T * np.einsum("...c,...c->...", e, v)[..., None]
    return np.where(apart, 2.0 * a * pred, 0.0) * e


def ugv_reference_accel(
    nbr_rel_pos: np.ndarray,
    nbr_vel: np.ndarray,
    nbr_mask: np.ndarray,
    own_vel_tilde: np.ndarray,
    vel_now: np.ndarray,
    *,
    T: float,
    a: float,
    r_d: float,
    kappa: float = 1.0,
) -> np.ndarray:
    """Acceleration alpha_i [m/s^2] of M7, so that u_i(k+1) = u_bar_i + f_i.

    Arguments as :func:`ugv_pair_forces`, plus vel_now: (..., 2) u_i(k) [m/s].
    Returns (..., 2).
    """
    mask = nbr_mask[..., None]  # (..., K, 1)
    n_i = mask.sum(axis=-2)  # (..., 1)
    # M4 velocity alignment
    u_bar = (own_vel_tilde + np.where(mask, nbr_vel, 0.0).sum(axis=-2)) / (1.0 + n_i)
    # M5, M6 potential forces (m/s)
    f_ij = ugv_pair_forces(
        nbr_rel_pos, nbr_vel, nbr_mask, own_vel_tilde, T=T, a=a, r_d=r_d, kappa=kappa
    )
    f_i = -T * f_ij.sum(axis=-2)
    # M7
    return (u_bar + f_i - vel_now) / T
