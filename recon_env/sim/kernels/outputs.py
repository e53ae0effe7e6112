"""What a step hands out: reward terms and metrics on true states, the built-in rewards, and
the fused pass of all of a step's outputs (:data:`team_outputs_kernel`)."""

from __future__ import annotations

import math

import numba
import numpy as np

import recon_env.sim.kernels.params as kp
from recon_env.sim.kernels.compile import Kernel, _chunk, _chunks, graph_index, jit, jit_inline
from recon_env.sim.kernels.rows import (
    headings_cs,
    uav_body_row,
    uav_rate_state,
    uav_row,
    uav_scratch,
    ugv_accel_state,
    ugv_row,
)


# ---------------------------------------------------------------------- reward terms, metrics
@jit
def nearest1(pos, b, i):
    """Distance of vehicle i of environment b to its nearest other one [m] (inf if alone)."""
    best = np.inf
    for j in range(pos.shape[1]):
        if j != i:
            dx, dy = pos[b, i, 0] - pos[b, j, 0], pos[b, i, 1] - pos[b, j, 1]
            best = min(best, math.sqrt(dx * dx + dy * dy))
    return best


@jit
def uav_terms1(pos, chat, d, b, m):
    """(||p_m - c_hat|| - d_m, distance to the nearest other UAV) [m] of UAV m, env b."""
    dx, dy = pos[b, m, 0] - chat[b, 0], pos[b, m, 1] - chat[b, 1]
    return math.sqrt(dx * dx + dy * dy) - d[m], nearest1(pos, b, m)


@jit
def team_mean_velocity(vel, b):
    """mean_j u_j of environment b's UGVs [m/s]."""
    N = vel.shape[1]
    tx, ty = 0.0, 0.0
    for i in range(N):
        tx += vel[b, i, 0]
        ty += vel[b, i, 1]
    return tx / N, ty / N


@jit_inline
def ugv_terms1(pos, vel, nbr, deg, r_d, b, gb, i, tx, ty):
    """UGV i of env b on true states: (||u_i - mean_{j in N_i} u_j||, mean_{j in N_i}
    | ||r_i - r_j|| - r_d |, nearest other UGV, ||u_i - team mean (tx, ty)||); an isolated
    UGV has mean velocity 0 and distance error 0."""
    n = deg[gb, i]
    mx, my, de = 0.0, 0.0, 0.0
    for q in range(n):
        j = nbr[gb, i, q]
        mx += vel[b, j, 0]
        my += vel[b, j, 1]
        dx, dy = pos[b, i, 0] - pos[b, j, 0], pos[b, i, 1] - pos[b, j, 1]
        de += abs(math.sqrt(dx * dx + dy * dy) - r_d)
    w = max(n, 1)
    ex, ey = vel[b, i, 0] - mx / w, vel[b, i, 1] - my / w
    fx, fy = vel[b, i, 0] - tx, vel[b, i, 1] - ty
    return (math.sqrt(ex * ex + ey * ey), de / w, nearest1(pos, b, i), math.sqrt(fx * fx + fy * fy))


@Kernel
def uav_terms_kernel(radius_err, separation, pos, chat, d):
    """radius_err (B, M) = ||p_m - c_hat|| - d_m [m]; separation (B, M) = distance to the
    nearest other UAV [m] (inf if M < 2)."""
    for b in numba.prange(pos.shape[0]):
        for m in range(pos.shape[1]):
            radius_err[b, m], separation[b, m] = uav_terms1(pos, chat, d, b, m)


@Kernel
def ugv_terms_kernel(vel_err, dist_err, separation, team_err, pos, vel, nbr, deg, r_d):
    """Per UGV (B, N), :func:`ugv_terms1`: vel_err, dist_err, separation, team_err."""
    G = deg.shape[0]
    for b in numba.prange(pos.shape[0]):
        gb = graph_index(b, G)
        tx, ty = team_mean_velocity(vel, b)
        for i in range(pos.shape[1]):
            vel_err[b, i], dist_err[b, i], separation[b, i], team_err[b, i] = ugv_terms1(
                pos, vel, nbr, deg, r_d, b, gb, i, tx, ty
            )


# ---------------------------------------------------------------------- rewards
@jit
def uav_orbit_reward1(err, sep, omega, w, omega_max):
    """UAVOrbitReward: -(w_radius |err| + w_near 1[sep < r_near] + w_coll 1[sep < r_coll]
    + w_effort |omega| / omega_max), w as :data:`UAV_REWARD_PARAMS`."""
    return -(
        w[0] * abs(err)
        + w[1] * (1.0 if sep < w[2] else 0.0)
        + w[3] * (1.0 if sep < w[4] else 0.0)
        + w[5] * (abs(omega) / omega_max)
    )


@jit
def ugv_flock_reward1(vel_err, dist_err, sep, w):
    """UGVFlockReward: -(w_velocity vel_err + w_distance dist_err + w_coll 1[sep < r_coll]),
    w as :data:`UGV_REWARD_PARAMS`."""
    return -(w[0] * vel_err + w[1] * dist_err + w[2] * (1.0 if sep < w[3] else 0.0))


@jit
def uav_orbit_reward_kernel(out, err, sep, omega, w, omega_max):
    """:func:`uav_orbit_reward1` over (P,) arrays."""
    for p in range(out.shape[0]):
        out[p] = uav_orbit_reward1(err[p], sep[p], omega[p], w, omega_max)


@jit
def ugv_flock_reward_kernel(out, vel_err, dist_err, sep, w):
    """:func:`ugv_flock_reward1` over (P,) arrays."""
    for p in range(out.shape[0]):
        out[p] = ugv_flock_reward1(vel_err[p], dist_err[p], sep[p], w)


@jit
def uav_radial_rate1(dx, dy, qx, qy, step):
    """| ||delta|| - ||delta_prev|| | / step: the radius change over the last step, delta =
    (dx, dy) = p - c_hat now, (qx, qy) the step before, step = V T [m]."""
    return abs(math.sqrt(dx * dx + dy * dy) - math.sqrt(qx * qx + qy * qy)) / step


@jit
def uav_shaped_reward1(err, sep, rate, omega, w, omega_max):
    """ShapedUAVReward (recon_env.task.hooks): -(w_radius min(|err|, radius_clip) + w_rate rate
    + w_near 1[sep < r_near] + w_coll 1[sep < r_coll] + w_prox max(0, 1 - sep / r_prox)^2
    + w_effort |omega| / omega_max) + w_on_orbit 1[|err| < tol], w as
    :data:`SHAPED_REWARD_PARAMS`, rate of :func:`uav_radial_rate1`."""
    e = abs(err)
    prox = max(0.0, 1.0 - sep / w[8])
    return -(
        w[0] * (e if not e > w[1] else w[1])
        + w[2] * rate
        + w[4] * (1.0 if sep < w[9] else 0.0)
        + w[5] * (1.0 if sep < w[10] else 0.0)
        + w[7] * (prox * prox)
        + w[6] * (abs(omega) / omega_max)
    ) + w[3] * (1.0 if e < w[11] else 0.0)


@jit
def uav_shaped_reward_kernel(out, err, sep, obs, omega, w, omega_max, step):
    """:func:`uav_shaped_reward1` over (P,) arrays, the rate from P default UAV observation
    rows (P, D) (delta 0:2, delta_prev 2:4)."""
    for p in range(out.shape[0]):
        rate = uav_radial_rate1(obs[p, 0], obs[p, 1], obs[p, 2], obs[p, 3], step)
        out[p] = uav_shaped_reward1(err[p], sep[p], rate, omega[p], w, omega_max)


# ---------------------------------------------------------------------- the fused pass
@jit_inline
def clip_row(out, row, low, high):
    """out = clip(row, low, high), cast to out's dtype (an observation row for the APIs)."""
    for c in range(row.shape[0]):
        out[c] = min(max(row[c], low[c]), high[c])


@Kernel.allocating
def team_outputs_kernel(
    k, pos, vel, cen, tpos, tvel, tcen, tstamp, in_force,
    nbr, deg,
    uav_pos, uav_prev_pos, heading, chat, prev_chat, d, uav_alive,
    prm, ip,
    uav_omega, flags,
    ugv_ref, uav_ref, uav_active,
    ugv_obs, ugv_low, ugv_high, ugv_ages, uav_obs, uav_low, uav_high,
    ugv_terms, uav_terms, ugv_reward, ugv_w, uav_reward, uav_w,
):  # fmt: skip
    """Everything a step of the APIs needs with the built-in hooks, in one pass, from the
    core's state (``recon_env.sim.core.ReconCore.KERNEL_ARGS["outputs"]``);
    ``flags`` (:data:`N_OUTPUT_FLAGS` int64, named ``O_*`` in
    :mod:`recon_env.sim.kernels.params`) say what; with O_UAV_BODY the UAV observations are the
    body-frame features of their default rows (:func:`uav_body_row`), with O_UAV_SHAPED the
    UAV reward is :func:`uav_shaped_reward1`. The autopilots (:data:`ugv_reference_kernel`
    if O_UGV_AUTOPILOT; the UAV rates and avoidance flags always), the default observations
    of the groups asked (O_UGV_OBS, O_UAV_OBS) clipped into their boxes and cast (the same
    rows as :data:`ugv_obs_kernel` / :data:`uav_obs_kernel`), with the UGV rows the table
    ages (B, N, S), the built-in rewards (O_UGV_REWARD, O_UAV_REWARD; uav_omega is the rate
    applied over the last step) and, for a group whose observations or rewards are computed,
    its reward terms: ugv_terms (4, B, N) of :func:`ugv_terms1`, uav_terms (2, B, M) of
    :func:`uav_terms1`."""
    B, N, M = pos.shape[0], pos.shape[1], uav_pos.shape[1]
    S, J, G = in_force.shape[2], max(M - 1, 0), deg.shape[0]
    o_age = kp.ugv_offsets(S)[3]
    comp, own_current, cpa = ip[kp.I_COMP] != 0, ip[kp.I_OWN_CURRENT] != 0, ip[kp.I_CPA] != 0
    V, R_c, omega_max = prm[kp.P_V], prm[kp.P_RC], prm[kp.P_OMEGA_MAX]
    step = V * prm[kp.P_T]
    body, shaped = flags[kp.O_UAV_BODY] != 0, flags[kp.O_UAV_SHAPED] != 0
    for c in numba.prange(_chunks(B)):
        urow, arow = np.empty(kp.ugv_offsets(S)[5]), np.empty(kp.uav_offsets(J)[3])
        brow = np.empty(kp.UAV_BODY_OWN + kp.UAV_BODY_SLOT * J)
        cs, mu, vv, mu_f, vv_f, mask = uav_scratch(M)
        start, stop = _chunk(c, B)
        for b in range(start, stop):
            gb = graph_index(b, G)
            headings_cs(cs, heading, b)
            for m in range(M):
                uav_ref[b, m], uav_active[b, m] = uav_rate_state(
                    b, m, uav_pos, uav_prev_pos, cs, chat, prev_chat, uav_alive, d, mu, vv,
                    mu_f, vv_f, mask, prm, cpa,
                )  # fmt: skip
                if flags[kp.O_UAV_OBS]:
                    uav_row(arow, b, m, uav_pos, uav_prev_pos, cs, chat, prev_chat, uav_alive,
                            d, V, R_c)  # fmt: skip
                    if body:
                        uav_body_row(brow, arow, J, V, step)
                        clip_row(uav_obs[b, m], brow, uav_low, uav_high)
                    else:
                        clip_row(uav_obs[b, m], arow, uav_low, uav_high)
                if flags[kp.O_UAV_OBS] or flags[kp.O_UAV_REWARD]:
                    err, sep = uav_terms1(uav_pos, chat, d, b, m)
                    uav_terms[0, b, m], uav_terms[1, b, m] = err, sep
                    if flags[kp.O_UAV_REWARD] and shaped:
                        rate = uav_radial_rate1(
                            uav_pos[b, m, 0] - chat[b, 0], uav_pos[b, m, 1] - chat[b, 1],
                            uav_prev_pos[b, m, 0] - prev_chat[b, 0],
                            uav_prev_pos[b, m, 1] - prev_chat[b, 1], step,
                        )  # fmt: skip
                        uav_reward[b, m] = uav_shaped_reward1(err, sep, rate, uav_omega[b, m],
                                                              uav_w, omega_max)  # fmt: skip
                    elif flags[kp.O_UAV_REWARD]:
                        uav_reward[b, m] = uav_orbit_reward1(err, sep, uav_omega[b, m], uav_w,
                                                             omega_max)  # fmt: skip
            tx, ty = team_mean_velocity(vel, b)
            for i in range(N):
                if flags[kp.O_UGV_AUTOPILOT]:
                    ugv_ref[b, i, 0], ugv_ref[b, i, 1] = ugv_accel_state(
                        b, i, gb, k[b], pos, vel, tpos, tvel, tstamp, in_force, deg,
                        own_current, prm, comp,
                    )  # fmt: skip
                if flags[kp.O_UGV_OBS]:
                    ugv_row(urow, b, i, gb, k[b], pos, vel, cen, tpos, tvel, tcen, tstamp,
                            in_force, deg, own_current)  # fmt: skip
                    for q in range(S):
                        ugv_ages[b, i, q] = np.int64(urow[o_age + q])
                    clip_row(ugv_obs[b, i], urow, ugv_low, ugv_high)
                if not (flags[kp.O_UGV_OBS] or flags[kp.O_UGV_REWARD]):
                    continue
                ve, de, sep, te = ugv_terms1(pos, vel, nbr, deg, prm[kp.P_RD], b, gb, i, tx, ty)
                ugv_terms[0, b, i], ugv_terms[1, b, i] = ve, de
                ugv_terms[2, b, i], ugv_terms[3, b, i] = sep, te
                if flags[kp.O_UGV_REWARD]:
                    ugv_reward[b, i] = ugv_flock_reward1(ve, de, sep, ugv_w)
