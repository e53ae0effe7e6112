"""Reference UGV controller: velocity alignment plus potential forces (docs/model.md M4-M7).

The equations are the compiled scalar functions :func:`recon_env.sim.kernels.pair_force` (M5) and
:func:`recon_env.sim.kernels.ugv_accel` (M4, M6, M7); the functions here apply them to arrays of
any leading batch shape ``...`` with K table entries per UGV, for users and tests. The
environments' autopilots and :mod:`baselines.policies` run the same scalar functions on the
on-board observation rows.
"""

from __future__ import annotations

import numpy as np

from recon_env.sim import kernels as kn
from recon_env.sim.core import broadcast_rows


def _inputs(*arrays: np.ndarray) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """(rel, vel, mask, own_vel[, vel_now]) flattened to rows, the mask as 0/1 floats."""
    rel, vel, mask, *rest = arrays
    mask = np.asarray(mask, dtype=np.float64)
    return broadcast_rows(rel, vel, mask, *rest, trailing=(2, 2, 1, 1, 1)[: len(arrays)])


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
    lead, (rel, vel, mask, own) = _inputs(nbr_rel_pos, nbr_vel, nbr_mask, own_vel_tilde)
    out = np.empty_like(rel)
    kn.pair_forces_map(rel.shape[0], out, rel, vel, mask, own, T, a, r_d, kappa)
    return out.reshape(*lead, *rel.shape[1:])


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
    lead, (rel, vel, mask, own, now) = _inputs(
        nbr_rel_pos, nbr_vel, nbr_mask, own_vel_tilde, vel_now
    )
    out = np.empty((rel.shape[0], 2))
    kn.ugv_accel_map(rel.shape[0], out, rel, vel, mask, own, now, T, a, r_d, kappa)
    return out.reshape(*lead, 2)
