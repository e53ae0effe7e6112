"""What a step hands out: reward terms and metrics on true states, the built-in rewards, and
the fused pass of all of a step's outputs (:data:`team_outputs_kernel`)."""

from __future__ import annotations

import math

import numba
import numpy as np

from recon_env.sim.kernels.compile import (
    Kernel,
    _chunk,
    _chunks,
    check_scratch,
    graph_index,
    jit,
    jit_inline,
    scratch_rows,
)
from recon_env.sim.kernels.params import (
    SHAPED_W,
    UAV_BODY_OWN,
    UAV_BODY_SLOT,
    UAV_OWN,
    UAV_W,
    UGV_W,
    I,
    O,
    P,
    SlotTables,
    UAVSensing,
    UGVState,
    check_structures,
    uav_offsets,
    ugv_offsets,
)
from recon_env.sim.kernels.rows import (
    headings_cs,
    uav_body_row,
    uav_rate_state,
    uav_row,
    uav_scratch_in,
    uav_scratch_width,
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
def ugv_terms1(pos, vel, nbr, deg, r_d, b, i, team):
    """UGV i of env b on true states: (||u_i - mean_{j in N_i} u_j||, mean_{j in N_i}
    | ||r_i - r_j|| - r_d |, nearest other UGV, ||u_i - team mean (tx, ty) = team||); an
    isolated UGV has mean velocity 0 and distance error 0."""
    tx, ty = team
    gb = graph_index(b, deg.shape[0])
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
    for b in numba.prange(pos.shape[0]):
        team = team_mean_velocity(vel, b)
        for i in range(pos.shape[1]):
            vel_err[b, i], dist_err[b, i], separation[b, i], team_err[b, i] = ugv_terms1(
                pos, vel, nbr, deg, r_d, b, i, team
            )


# ---------------------------------------------------------------------- rewards
@jit
def uav_orbit_reward1(err, sep, omega, w, omega_max):
    """UAVOrbitReward: -(w_radius |err| + w_near 1[sep < r_near] + w_coll 1[sep < r_coll]
    + w_effort |omega| / omega_max), w as :data:`UAV_REWARD_PARAMS`."""
    return -(
        w[UAV_W.w_radius] * abs(err)
        + w[UAV_W.w_near_miss] * (1.0 if sep < w[UAV_W.near_miss_radius] else 0.0)
        + w[UAV_W.w_collision] * (1.0 if sep < w[UAV_W.collision_radius] else 0.0)
        + w[UAV_W.w_effort] * (abs(omega) / omega_max)
    )


@jit
def ugv_flock_reward1(vel_err, dist_err, sep, w):
    """UGVFlockReward: -(w_velocity vel_err + w_distance dist_err + w_coll 1[sep < r_coll]),
    w as :data:`UGV_REWARD_PARAMS`."""
    return -(
        w[UGV_W.w_velocity] * vel_err
        + w[UGV_W.w_distance] * dist_err
        + w[UGV_W.w_collision] * (1.0 if sep < w[UGV_W.collision_radius] else 0.0)
    )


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
    e, clip = abs(err), w[SHAPED_W.radius_clip]
    prox = max(0.0, 1.0 - sep / w[SHAPED_W.proximity_radius])
    return -(
        w[SHAPED_W.w_radius] * (e if not e > clip else clip)
        + w[SHAPED_W.w_rate] * rate
        + w[SHAPED_W.w_near_miss] * (1.0 if sep < w[SHAPED_W.near_miss_radius] else 0.0)
        + w[SHAPED_W.w_collision] * (1.0 if sep < w[SHAPED_W.collision_radius] else 0.0)
        + w[SHAPED_W.w_proximity] * (prox * prox)
        + w[SHAPED_W.w_effort] * (abs(omega) / omega_max)
    ) + w[SHAPED_W.w_on_orbit] * (1.0 if e < w[SHAPED_W.on_orbit_tolerance] else 0.0)


@jit
def uav_shaped_reward_kernel(out, err, sep, obs, omega, w, omega_max, step):
    """:func:`uav_shaped_reward1` over (P,) arrays, the rate from P default UAV observation
    rows (P, D) (delta 0:2, delta_prev 2:4)."""
    for p in range(out.shape[0]):
        dx, dy = obs[p, UAV_OWN.delta], obs[p, UAV_OWN.delta + 1]
        qx, qy = obs[p, UAV_OWN.delta_prev], obs[p, UAV_OWN.delta_prev + 1]
        rate = uav_radial_rate1(dx, dy, qx, qy, step)
        out[p] = uav_shaped_reward1(err[p], sep[p], rate, omega[p], w, omega_max)


# ---------------------------------------------------------------------- the fused pass
@jit_inline
def clip_row(out, row, low, high):
    """out = clip(row, low, high), cast to out's dtype (an observation row for the APIs)."""
    for c in range(row.shape[0]):
        out[c] = min(max(row[c], low[c]), high[c])


@jit
def outputs_scratch(S, M):
    """The layout of a row of :data:`team_outputs_kernel`'s scratch for S slots and M UAVs:
    (UGV row, UAV row, body-frame row, UAV autopilot scratch, width), each an offset into
    the row, the last its length in floats."""
    urow = ugv_offsets(S)[5]
    arow = urow + uav_offsets(max(M - 1, 0))[3]
    brow = arow + UAV_BODY_OWN + UAV_BODY_SLOT * max(M - 1, 0)
    return 0, urow, arow, brow, brow + uav_scratch_width(M)


def outputs_scratch_array(B: int, S: int, M: int) -> np.ndarray:
    """A ``scratch`` for :data:`team_outputs_kernel` at B environments, S slots, M UAVs."""
    return scratch_rows(B, outputs_scratch(S, M)[4])


@Kernel
def team_outputs_kernel(
    k, ugv_pos, ugv_vel, ugv_cen, slot_pos, slot_vel, slot_cen, slot_stamp, in_force,
    nbr, deg,
    uav_pos, uav_prev_pos, uav_heading, chat, prev_chat, d, uav_alive,
    prm, ip,
    uav_omega, flags,
    ugv_ref, uav_ref, uav_active,
    ugv_obs, ugv_low, ugv_high, ugv_ages, uav_obs, uav_low, uav_high,
    ugv_terms, uav_terms, ugv_reward, ugv_w, uav_reward, uav_w,
    scratch,
):  # fmt: skip
    """Everything a step of the APIs needs with the built-in hooks, in one pass, from the
    core's state (``recon_env.sim.core.ReconCore.KERNEL_ARGS["outputs"]``);
    ``flags`` (:data:`N_OUTPUT_FLAGS` int64, indexed by :data:`recon_env.sim.kernels.params.O`)
    say what; with ``O.uav_body`` the UAV observations are the body-frame features of their
    default rows (:func:`uav_body_row`), with ``O.uav_shaped`` the UAV reward is
    :func:`uav_shaped_reward1`. The autopilots (:data:`ugv_reference_kernel` with
    ``O.ugv_autopilot``; the UAV rates and avoidance flags always), the default observations
    of the groups asked (``O.ugv_obs``, ``O.uav_obs``) clipped into their boxes and cast (the
    same rows as :data:`ugv_obs_kernel` / :data:`uav_obs_kernel`), with the UGV rows the table
    ages (B, N, S), the built-in rewards (``O.ugv_reward``, ``O.uav_reward``; uav_omega is the
    rate applied over the last step) and, for a group whose observations or rewards are
    computed, its reward terms: ugv_terms (4, B, N) of :func:`ugv_terms1`, uav_terms
    (2, B, M) of :func:`uav_terms1`. ``scratch`` (at least ``_chunks(B)`` rows of
    :func:`outputs_scratch` floats, contents undefined): the rows the pass builds, one row of
    it per chunk of environments, so that the kernel allocates nothing (compiled without
    reference counting, :class:`~recon_env.sim.kernels.compile.Kernel`)."""
    pos, vel = ugv_pos, ugv_vel
    B, N, M = pos.shape[0], pos.shape[1], uav_pos.shape[1]
    S, J = in_force.shape[2], max(M - 1, 0)
    o_age = ugv_offsets(S)[3]
    comp, own_current = ip[I.delay_compensation] != 0, ip[I.own_current] != 0
    cpa = ip[I.cpa] != 0
    V, R_c, omega_max = prm[P.V], prm[P.R_c], prm[P.omega_max]
    step = V * prm[P.T]
    body, shaped = flags[O.uav_body] != 0, flags[O.uav_shaped] != 0
    o_u, o_a, o_b, o_sc, width = outputs_scratch(S, M)
    check_scratch(scratch, B, width)
    for c in numba.prange(_chunks(B)):
        row = scratch[c]
        urow, arow, brow = row[o_u:o_a], row[o_a:o_b], row[o_b:o_sc]
        sc = uav_scratch_in(row[o_sc:width], M)
        ugv = UGVState(k, ugv_pos, ugv_vel, ugv_cen)
        slots = SlotTables(slot_pos, slot_vel, slot_cen, slot_stamp, in_force)
        uavs = UAVSensing(uav_pos, uav_prev_pos, uav_heading, chat, prev_chat, d, uav_alive)
        start, stop = _chunk(c, B)
        for b in range(start, stop):
            headings_cs(sc.cs, uav_heading, b)
            for m in range(M):
                uav_ref[b, m], uav_active[b, m] = uav_rate_state(b, m, uavs, sc, prm, cpa)
                if flags[O.uav_obs]:
                    uav_row(arow, b, m, uavs, sc.cs, V, R_c)
                    if body:
                        uav_body_row(brow, arow, J, V, step)
                        clip_row(uav_obs[b, m], brow, uav_low, uav_high)
                    else:
                        clip_row(uav_obs[b, m], arow, uav_low, uav_high)
                if flags[O.uav_obs] or flags[O.uav_reward]:
                    err, sep = uav_terms1(uav_pos, chat, d, b, m)
                    uav_terms[0, b, m], uav_terms[1, b, m] = err, sep
                    if flags[O.uav_reward] and shaped:
                        rate = uav_radial_rate1(
                            uav_pos[b, m, 0] - chat[b, 0], uav_pos[b, m, 1] - chat[b, 1],
                            uav_prev_pos[b, m, 0] - prev_chat[b, 0],
                            uav_prev_pos[b, m, 1] - prev_chat[b, 1], step,
                        )  # fmt: skip
                        uav_reward[b, m] = uav_shaped_reward1(err, sep, rate, uav_omega[b, m],
                                                              uav_w, omega_max)  # fmt: skip
                    elif flags[O.uav_reward]:
                        uav_reward[b, m] = uav_orbit_reward1(err, sep, uav_omega[b, m], uav_w,
                                                             omega_max)  # fmt: skip
            team = team_mean_velocity(vel, b)
            for i in range(N):
                if flags[O.ugv_autopilot]:
                    ugv_ref[b, i, 0], ugv_ref[b, i, 1] = ugv_accel_state(
                        b, i, ugv, slots, deg, own_current, prm, comp
                    )
                if flags[O.ugv_obs]:
                    ugv_row(urow, b, i, ugv, slots, deg, own_current)
                    for q in range(S):
                        ugv_ages[b, i, q] = np.int64(urow[o_age + q])
                    clip_row(ugv_obs[b, i], urow, ugv_low, ugv_high)
                if not (flags[O.ugv_obs] or flags[O.ugv_reward]):
                    continue
                ve, de, sep, te = ugv_terms1(pos, vel, nbr, deg, prm[P.r_d], b, i, team)
                ugv_terms[0, b, i], ugv_terms[1, b, i] = ve, de
                ugv_terms[2, b, i], ugv_terms[3, b, i] = sep, te
                if flags[O.ugv_reward]:
                    ugv_reward[b, i] = ugv_flock_reward1(ve, de, sep, ugv_w)


check_structures(team_outputs_kernel)
