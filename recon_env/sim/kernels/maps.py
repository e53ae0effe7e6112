"""Elementwise maps behind the numpy-facing functions, and array utilities.

The wrappers of :mod:`recon_env.sim.core` (``compensate``, ``uav_plant``, ``wrap_angle``,
``counter_uniform``) and :mod:`baselines` (``ugv``, ``uav``) call these on flattened,
broadcast inputs (P rows), so the numpy API and the simulator run the same compiled equations.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from recon_env.sim.kernels.compile import Kernel, jit
from recon_env.sim.kernels.equations import (
    avoidance1,
    collision_imminent1,
    compensate1,
    pair_force,
    splitmix_uniform,
    tracking_rate1,
    uav_plant1,
    uav_rate1,
    ugv_accel,
    wrap_angle1,
)


@Kernel
def pair_forces_map(out, rel, vel, mask, own_vel, T, a, r_d, kappa):
    """out (P, K, 2): f_ij of M5 (0 for masked slots)."""
    for p in numba.prange(rel.shape[0]):
        for j in range(rel.shape[1]):
            if mask[p, j] > 0.5:
                out[p, j, 0], out[p, j, 1] = pair_force(
                    -rel[p, j, 0], -rel[p, j, 1], own_vel[p, 0] - vel[p, j, 0],
                    own_vel[p, 1] - vel[p, j, 1], T, a, r_d, kappa,
                )  # fmt: skip
            else:
                out[p, j, 0] = out[p, j, 1] = 0.0


@Kernel
def ugv_accel_map(out, rel, vel, mask, own_vel, now, T, a, r_d, kappa):
    """out (P, 2): alpha of M4-M7."""
    for p in numba.prange(rel.shape[0]):
        out[p, 0], out[p, 1] = ugv_accel(
            rel[p], vel[p], mask[p], own_vel[p, 0], own_vel[p, 1], now[p, 0], now[p, 1],
            T, a, r_d, kappa,
        )  # fmt: skip


@Kernel
def tracking_map(out, delta, prev, dc, c, s, d, V, q, T, omega_max):
    """out (P,): omega_trk of M10-M12."""
    for p in numba.prange(out.shape[0]):
        out[p] = tracking_rate1(
            delta[p, 0], delta[p, 1], prev[p, 0], prev[p, 1], dc[p, 0], dc[p, 1], c[p], s[p],
            d[p], V, q, T, omega_max,
        )  # fmt: skip


@Kernel
def imminent_map(out, mu, rv, tau_h, d_safe):
    """out (P,): M16."""
    for p in numba.prange(out.shape[0]):
        out[p] = collision_imminent1(mu[p, 0], mu[p, 1], rv[p, 0], rv[p, 1], tau_h, d_safe)


@Kernel
def avoidance_map(omega, active, mu, vel, mask, c, s, V, R_c, omega_max, tau_h, d_safe, cpa):
    """omega, active (P,): M13."""
    for p in numba.prange(omega.shape[0]):
        omega[p], active[p] = avoidance1(
            mu[p], vel[p], mask[p], c[p], s[p], V, R_c, omega_max, tau_h, d_safe, cpa
        )


@Kernel
def uav_rate_map(omega, active, delta, prev, dc, c, s, d, mu, vel, mask, prm, cpa):
    """omega, active (P,): M14 (M10-M13, M16)."""
    for p in numba.prange(omega.shape[0]):
        omega[p], active[p] = uav_rate1(
            delta[p, 0], delta[p, 1], prev[p, 0], prev[p, 1], dc[p, 0], dc[p, 1], c[p], s[p],
            d[p], mu[p], vel[p], mask[p], prm, cpa,
        )  # fmt: skip


@Kernel
def plant_map(out_pos, out_th, pos, th, omega, V, T):
    """The exact UAV plant over P rows."""
    for p in numba.prange(th.shape[0]):
        out_pos[p, 0], out_pos[p, 1], out_th[p] = uav_plant1(
            pos[p, 0], pos[p, 1], th[p], omega[p], V, T
        )


@Kernel
def wrap_map(out, theta):
    for p in numba.prange(theta.shape[0]):
        out[p] = wrap_angle1(theta[p])


@Kernel
def compensate_map(out, x, u, age, T):
    for p in numba.prange(out.shape[0]):
        out[p] = compensate1(x[p], u[p], age[p], T)


@Kernel
def uniform_map(out, key, k, stream):
    for p in numba.prange(out.shape[0]):
        out[p] = splitmix_uniform(key[p], k[p], stream)


# ---------------------------------------------------------------------- array utilities
@jit
def prepare_kernel(out, over, raw, bound, scale):
    """Learner actions: out = clip(raw, -bound, bound) * scale (raw read as float64), over
    (B, n) = some entry of the agent's action was outside the box; raw, out (B, n, dim).
    Returns the first agent b n + i with a non-finite entry, or -1 (then out is complete)."""
    B, n, dim = raw.shape[0], raw.shape[1], raw.shape[2]
    for b in range(B):
        for i in range(n):
            flag = False
            for c in range(dim):
                x = np.float64(raw[b, i, c])
                if not math.isfinite(x):
                    return b * n + i
                if abs(x) > bound:
                    flag = True
                out[b, i, c] = min(max(x, -bound), bound) * scale
            over[b, i] = flag
    return -1


@Kernel.allocating
def count_nonfinite(x):
    """Number of NaN or inf entries of a flat float array (allocating: the parallel build's
    reduction over ``prange`` keeps its partial sums in an array numba allocates)."""
    bad = 0
    for p in numba.prange(x.shape[0]):
        if not math.isfinite(x[p]):
            bad += 1
    return bad


def all_finite(x: np.ndarray) -> bool:
    """True if a float64 array holds no NaN or inf (a compiled, parallel check)."""
    flat = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
    return count_nonfinite(flat.size // 8, flat) == 0


@Kernel
def clip_cast(out, x, low, high):
    """out (P, D) = clip(x (P, D), low (D,), high (D,)), cast to out's dtype."""
    for p in numba.prange(x.shape[0]):
        for c in range(x.shape[1]):
            out[p, c] = min(max(x[p, c], low[c]), high[c])
