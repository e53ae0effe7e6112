"""Observation rows and the autopilots' from-state paths.

``ugv_row`` / ``uav_row`` write an agent's default observation (:mod:`recon_env.task.observations`);
``ugv_accel_row`` / ``uav_rate_row`` act from such a row (the reference controllers of
:mod:`recon_env.task.controllers`); ``ugv_accel_state`` / ``uav_rate_state`` read the same values
straight from the core's tables, with the same arithmetic in the same order as building the
row and acting from it, so the autopilot's actions are the policies' bit for bit (tested)
without materializing the observations. The batched kernels at the end run them over
environments or over flattened observation rows.
"""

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
)
from recon_env.sim.kernels.equations import (
    age1,
    compensate2,
    uav_rate1,
    ugv_accel,
    ugv_accel_finish,
    ugv_pair_term,
)
from recon_env.sim.kernels.params import (
    BODY_OWN,
    BODY_SLOT,
    UAV_BODY_OWN,
    UAV_BODY_SLOT,
    UAV_OWN,
    UGV_OWN,
    I,
    P,
    SlotTables,
    UAVScratch,
    UAVSensing,
    UGVState,
    check_structures,
    uav_offsets,
    ugv_offsets,
)

# The own part of the rows, by name (recon_env.sim.kernels.params.UGV_OBS / UAV_OBS / UAV_BODY).
_VEL, _CEN, _OPOS, _OVEL, _OAGE = (
    UGV_OWN.vel, UGV_OWN.cen, UGV_OWN.own_pos, UGV_OWN.own_vel, UGV_OWN.own_age,
)  # fmt: skip
_DELTA, _DPREV, _HEAD, _DC, _RAD = (
    UAV_OWN.delta, UAV_OWN.delta_prev, UAV_OWN.heading, UAV_OWN.dc, UAV_OWN.radius,
)  # fmt: skip


# ---------------------------------------------------------------------- UGV
@jit_inline
def ugv_row(row, b, i, ugv, slots, deg, own_current):
    """Write UGV i's default observation (recon_env.task.observations) of environment b from
    ``ugv`` (:data:`~recon_env.sim.kernels.params.UGVState`), its table ``slots``
    (:data:`~recon_env.sim.kernels.params.SlotTables`) and the degrees ``deg`` (G, N)."""
    k, pos, vel, cen = ugv.k[b], ugv.ugv_pos, ugv.ugv_vel, ugv.ugv_cen
    tpos, tvel, tcen, tstamp = slots.slot_pos, slots.slot_vel, slots.slot_cen, slots.slot_stamp
    in_force, gb = slots.in_force, graph_index(b, deg.shape[0])
    S = in_force.shape[2]
    o_pos, o_vel, o_cen, o_age, o_mask, _ = ugv_offsets(S)
    px, py = pos[b, i, 0], pos[b, i, 1]
    row[_VEL], row[_VEL + 1] = vel[b, i, 0], vel[b, i, 1]
    row[_CEN], row[_CEN + 1] = cen[b, i, 0] - px, cen[b, i, 1] - py
    if own_current:
        row[_OPOS], row[_OPOS + 1] = 0.0, 0.0
        row[_OVEL], row[_OVEL + 1], row[_OAGE] = vel[b, i, 0], vel[b, i, 1], 0.0
    else:
        row[_OPOS], row[_OPOS + 1] = tpos[b, i, 0, 0] - px, tpos[b, i, 0, 1] - py
        row[_OVEL], row[_OVEL + 1] = tvel[b, i, 0, 0], tvel[b, i, 0, 1]
        row[_OAGE] = age1(k, tstamp[b, i, 0])
    n = deg[gb, i]
    for q in range(S):
        if q < n and in_force[b, i, q]:
            row[o_pos + 2 * q] = tpos[b, i, 1 + q, 0] - px
            row[o_pos + 2 * q + 1] = tpos[b, i, 1 + q, 1] - py
            row[o_vel + 2 * q] = tvel[b, i, 1 + q, 0]
            row[o_vel + 2 * q + 1] = tvel[b, i, 1 + q, 1]
            row[o_cen + 2 * q] = tcen[b, i, 1 + q, 0] - px
            row[o_cen + 2 * q + 1] = tcen[b, i, 1 + q, 1] - py
            row[o_age + q] = age1(k, tstamp[b, i, 1 + q])
            row[o_mask + q] = 1.0
        else:
            row[o_pos + 2 * q] = row[o_pos + 2 * q + 1] = 0.0
            row[o_vel + 2 * q] = row[o_vel + 2 * q + 1] = 0.0
            row[o_cen + 2 * q] = row[o_cen + 2 * q + 1] = 0.0
            row[o_age + q] = row[o_mask + q] = 0.0


@jit_inline
def ugv_accel_row(row, S, rel, vel, mask, T, a, r_d, kappa, comp):
    """M3 (the receiver's compensation) then M4-M7 from one default UGV observation row.

    rel, vel: (S, 2) and mask: (S,) scratch arrays.
    """
    o_pos, o_vel, _, o_age, o_mask, _ = ugv_offsets(S)
    own_vx, own_vy = row[_OVEL], row[_OVEL + 1]
    own_px, own_py = compensate2(row[_OPOS], row[_OPOS + 1], own_vx, own_vy, row[_OAGE], T, comp)
    for q in range(S):
        vx, vy = row[o_vel + 2 * q], row[o_vel + 2 * q + 1]
        nx, ny = compensate2(
            row[o_pos + 2 * q], row[o_pos + 2 * q + 1], vx, vy, row[o_age + q], T, comp
        )
        rel[q, 0], rel[q, 1] = nx - own_px, ny - own_py
        vel[q, 0], vel[q, 1] = vx, vy
        mask[q] = row[o_mask + q]
    return ugv_accel(rel, vel, mask, own_vx, own_vy, row[_VEL], row[_VEL + 1], T, a, r_d, kappa)


@jit_inline
def ugv_accel_state(b, i, ugv, slots, deg, own_current, prm, comp):
    """M3-M7 for UGV i of environment b straight from the core's tables (the arguments as
    :func:`ugv_row`'s): the same arithmetic, in the same order, as :func:`ugv_row` followed
    by :func:`ugv_accel_row` (so the same bits), without building the row."""
    k, pos, vel = ugv.k[b], ugv.ugv_pos, ugv.ugv_vel
    tpos, tvel, tstamp, in_force = slots.slot_pos, slots.slot_vel, slots.slot_stamp, slots.in_force
    gb = graph_index(b, deg.shape[0])
    T, a, r_d, kappa = prm[P.T], prm[P.a], prm[P.r_d], prm[P.kappa]
    px, py = pos[b, i, 0], pos[b, i, 1]
    if own_current:
        opx, opy, ovx, ovy, oage = 0.0, 0.0, vel[b, i, 0], vel[b, i, 1], 0.0
    else:
        opx, opy = tpos[b, i, 0, 0] - px, tpos[b, i, 0, 1] - py
        ovx, ovy = tvel[b, i, 0, 0], tvel[b, i, 0, 1]
        oage = np.float64(age1(k, tstamp[b, i, 0]))
    opx, opy = compensate2(opx, opy, ovx, ovy, oage, T, comp)
    sx, sy, n, fx, fy = ovx, ovy, 0, 0.0, 0.0
    for q in range(min(deg[gb, i], in_force.shape[2])):
        if in_force[b, i, q]:
            vx, vy = tvel[b, i, 1 + q, 0], tvel[b, i, 1 + q, 1]
            nx, ny = compensate2(
                tpos[b, i, 1 + q, 0] - px, tpos[b, i, 1 + q, 1] - py, vx, vy,
                np.float64(age1(k, tstamp[b, i, 1 + q])), T, comp,
            )  # fmt: skip
            ux, uy, qx, qy = ugv_pair_term(nx - opx, ny - opy, vx, vy, ovx, ovy, T, a, r_d, kappa)
            sx, sy, n, fx, fy = sx + ux, sy + uy, n + 1, fx + qx, fy + qy
    return ugv_accel_finish(sx, sy, np.int64(n), fx, fy, vel[b, i, 0], vel[b, i, 1], T)


# ---------------------------------------------------------------------- UAV
@jit_inline
def headings_cs(cs, heading, b):
    """cs (M, 2) = (cos, sin) of environment b's UAV headings."""
    for m in range(heading.shape[1]):
        cs[m, 0], cs[m, 1] = math.cos(heading[b, m]), math.sin(heading[b, m])


@jit_inline
def uav_sense(b, m, uavs, cs, V, R_c, out, offsets):
    """What UAV m of environment b senses of the others (index order, itself skipped; uavs:
    :data:`~recon_env.sim.kernels.params.UAVSensing`): p_j - p_m and u_j = V (cos, sin)
    theta_j where ||p_j - p_m|| <= R_c and j is not lost, zeros elsewhere; slot q goes to
    out[o_pos + 2q : + 2], out[o_vel + 2q : + 2], out[o_mask + q] with (o_pos, o_vel, o_mask)
    = offsets (out 1D: an observation row, or the flat scratch ``UAVScratch.sensed``)."""
    pos, alive = uavs.uav_pos, uavs.uav_alive
    out_pos = out_vel = out_mask = out
    o_pos, o_vel, o_mask = offsets
    px, py = pos[b, m, 0], pos[b, m, 1]
    q = 0
    for j in range(pos.shape[1]):
        if j == m:
            continue
        mx, my = pos[b, j, 0] - px, pos[b, j, 1] - py
        if mx * mx + my * my <= (R_c * R_c) and alive[b, j]:
            out_pos[o_pos + 2 * q], out_pos[o_pos + 2 * q + 1] = mx, my
            out_vel[o_vel + 2 * q] = V * cs[j, 0]
            out_vel[o_vel + 2 * q + 1] = V * cs[j, 1]
            out_mask[o_mask + q] = 1.0
        else:
            out_pos[o_pos + 2 * q] = out_pos[o_pos + 2 * q + 1] = 0.0
            out_vel[o_vel + 2 * q] = out_vel[o_vel + 2 * q + 1] = 0.0
            out_mask[o_mask + q] = 0.0
        q += 1


@jit_inline
def uav_row(row, b, m, uavs, cs, V, R_c):
    """Write UAV m's default observation (recon_env.task.observations) of environment b from
    ``uavs`` (:data:`~recon_env.sim.kernels.params.UAVSensing`); cs (M, 2) holds the
    environment's (cos, sin) of the headings (:func:`headings_cs`)."""
    pos, prev_pos, chat, prev_chat = uavs.uav_pos, uavs.uav_prev_pos, uavs.chat, uavs.prev_chat
    d = uavs.d
    M = pos.shape[1]
    o_pos, o_vel, o_mask, _ = uav_offsets(M - 1)
    px, py = pos[b, m, 0], pos[b, m, 1]
    cx, cy, qx, qy = chat[b, 0], chat[b, 1], prev_chat[b, 0], prev_chat[b, 1]
    row[_DELTA], row[_DELTA + 1] = px - cx, py - cy
    row[_DPREV], row[_DPREV + 1] = prev_pos[b, m, 0] - qx, prev_pos[b, m, 1] - qy
    row[_HEAD], row[_HEAD + 1] = cs[m, 0], cs[m, 1]
    row[_DC], row[_DC + 1] = cx - qx, cy - qy
    row[_RAD] = d[m]
    uav_sense(b, m, uavs, cs, V, R_c, row, (o_pos, o_vel, o_mask))


@jit
def sensed_width(K):
    """Floats of :func:`sensed_views` for K others (neighbour slots or other UAVs)."""
    return 5 * K


@jit_inline
def sensed_views(buf, K):
    """(pos (K, 2), vel (K, 2), mask (K,)): the scratch of the autopilots' sensed others as
    views of the first :func:`sensed_width` floats of buf (1-D, contiguous), one after the
    other; their contents are undefined until written."""
    return (
        buf[: 2 * K].reshape((K, 2)),
        buf[2 * K : 4 * K].reshape((K, 2)),
        buf[4 * K : 5 * K],
    )


@jit
def uav_scratch_width(M):
    """Floats of the UAV autopilot's scratch (:func:`uav_scratch_in`) for M UAVs."""
    return 2 * M + sensed_width(max(M - 1, 0))


@jit_inline
def uav_scratch_in(buf, M):
    """The UAV autopilot's scratch (:data:`~recon_env.sim.kernels.params.UAVScratch`) as
    views of the first :func:`uav_scratch_width` floats of buf (1-D, contiguous): cs (M, 2),
    sensed (5J,) = mu (J, 2), vel (J, 2) and mask (J,) one after the other
    (:func:`sensed_views`), J = M - 1. Its contents are undefined until written."""
    J = max(M - 1, 0)
    cs, sensed = buf[: 2 * M].reshape((M, 2)), buf[2 * M : 2 * M + sensed_width(J)]
    mu, vel, mask = sensed_views(sensed, J)
    return UAVScratch(cs, sensed, mu, vel, mask)


@jit_inline
def uav_rate_state(b, m, uavs, sc, prm, cpa):
    """M10-M16 for UAV m of environment b straight from the state (uavs:
    :data:`~recon_env.sim.kernels.params.UAVSensing`): the same arithmetic as :func:`uav_row`
    followed by :func:`uav_rate_row` (so the same bits), with the headings' (cos, sin)
    ``sc.cs`` (M, 2) computed once per environment; sc: :func:`uav_scratch`."""
    J = sc.mask.shape[0]
    uav_sense(b, m, uavs, sc.cs, prm[P.V], prm[P.R_c], sc.sensed, (0, 2 * J, 4 * J))
    pos, prev_pos, chat, prev_chat = uavs.uav_pos, uavs.uav_prev_pos, uavs.chat, uavs.prev_chat
    px, py = pos[b, m, 0], pos[b, m, 1]
    cx, cy, qx, qy = chat[b, 0], chat[b, 1], prev_chat[b, 0], prev_chat[b, 1]
    return uav_rate1(
        px - cx, py - cy, prev_pos[b, m, 0] - qx, prev_pos[b, m, 1] - qy, cx - qx, cy - qy,
        sc.cs[m, 0], sc.cs[m, 1], uavs.d[m], sc.mu, sc.vel, sc.mask, prm, cpa,
    )  # fmt: skip


@jit_inline
def uav_rate_row(row, J, mu, vel, mask, prm, cpa):
    """M14 from one default UAV observation row: (omega, active); mu, vel (J, 2), mask (J,)
    scratch arrays."""
    o_pos, o_vel, o_mask, _ = uav_offsets(J)
    for q in range(J):
        mu[q, 0], mu[q, 1] = row[o_pos + 2 * q], row[o_pos + 2 * q + 1]
        vel[q, 0], vel[q, 1] = row[o_vel + 2 * q], row[o_vel + 2 * q + 1]
        mask[q] = row[o_mask + q]
    return uav_rate1(
        row[_DELTA], row[_DELTA + 1], row[_DPREV], row[_DPREV + 1], row[_DC], row[_DC + 1],
        row[_HEAD], row[_HEAD + 1], row[_RAD], mu, vel, mask, prm, cpa,
    )  # fmt: skip


BODY_FINE_SCALE = 0.1  # m, recon_env.task.body_frame.FINE_SCALE


@jit_inline
def uav_body_row(out, row, J, V, step):
    """Write the body-frame features (recon_env.task.body_frame, ``"uav_body"``) of one default UAV
    observation row: axes h (the heading) and eta = (-h_y, h_x); step = V T [m]. The one
    implementation: the numpy :func:`recon_env.task.body_frame.uav_body_features` runs it over
    rows (:func:`uav_body_kernel`), the fused pass on the row it has just built."""
    o_pos, o_vel, o_mask, _ = uav_offsets(J)
    hx, hy = row[_HEAD], row[_HEAD + 1]
    ex, ey = -hy, hx
    dx, dy = row[_DELTA], row[_DELTA + 1]
    rho = math.sqrt(dx * dx + dy * dy)
    qx, qy = row[_DPREV], row[_DPREV + 1]
    rho_prev = math.sqrt(qx * qx + qy * qy)
    ux, uy = (-dx / rho, -dy / rho) if rho > 0.0 else (0.0, 0.0)
    d = row[_RAD]
    err = rho - d
    out[BODY_OWN.radius_error] = err
    out[BODY_OWN.radius_error_fine] = math.tanh(err / BODY_FINE_SCALE)
    out[BODY_OWN.radius] = d
    out[BODY_OWN.bearing_h] = ux * hx + uy * hy
    out[BODY_OWN.bearing_eta] = ux * ex + uy * ey
    out[BODY_OWN.radial_rate] = (rho - rho_prev) / step
    cx, cy = row[_DC], row[_DC + 1]
    out[BODY_OWN.dc_h] = (cx * hx + cy * hy) / step
    out[BODY_OWN.dc_eta] = (cx * ex + cy * ey) / step
    umx, umy = V * hx, V * hy
    for q in range(J):
        o = UAV_BODY_OWN + UAV_BODY_SLOT * q
        mx, my = row[o_pos + 2 * q], row[o_pos + 2 * q + 1]
        mask = row[o_mask + q]
        if mask > 0.5:
            vx, vy = (row[o_vel + 2 * q] - umx) / V, (row[o_vel + 2 * q + 1] - umy) / V
        else:
            vx, vy = 0.0, 0.0
        p, v = o + BODY_SLOT.rel_pos, o + BODY_SLOT.rel_vel
        out[p], out[p + 1] = mx * hx + my * hy, mx * ex + my * ey
        out[v], out[v + 1] = vx * hx + vy * hy, vx * ex + vy * ey
        out[o + BODY_SLOT.distance] = math.sqrt(mx * mx + my * my)
        out[o + BODY_SLOT.mask] = mask


@jit
def uav_body_kernel(out, obs, J, V, step):
    """out (P, 8 + 6 J): :func:`uav_body_row` of P default UAV observation rows (P, D)."""
    for p in range(obs.shape[0]):
        uav_body_row(out[p], obs[p], J, V, step)


# ---------------------------------------------------------------------- batched kernels
# The kernels over the core's state name their tables as recon_env.sim.kernels.params.TABLES does
# (the core hands them over by these names: recon_env.sim.core.ReconCore.KERNEL_ARGS).
@Kernel
def ugv_obs_kernel(
    out,
    k, ugv_pos, ugv_vel, ugv_cen, slot_pos, slot_vel, slot_cen, slot_stamp, in_force, deg,
    prm, ip,
):  # fmt: skip
    """out (B, N, D): the default UGV observations."""
    B, N = ugv_pos.shape[0], ugv_pos.shape[1]
    own_current = ip[I.own_current] != 0
    for b in numba.prange(B):
        ugv = UGVState(k, ugv_pos, ugv_vel, ugv_cen)
        slots = SlotTables(slot_pos, slot_vel, slot_cen, slot_stamp, in_force)
        for i in range(N):
            ugv_row(out[b, i], b, i, ugv, slots, deg, own_current)


@Kernel
def uav_obs_kernel(
    out,
    uav_pos, uav_prev_pos, uav_heading, chat, prev_chat, d, uav_alive,
    prm, ip,
    scratch,
):  # fmt: skip
    """out (B, M, D): the default UAV observations; scratch: ``scratch_rows(B, 2 M)``."""
    B, M = uav_pos.shape[0], uav_pos.shape[1]
    V, R_c = prm[P.V], prm[P.R_c]
    check_scratch(scratch, B, 2 * M)
    for c in numba.prange(_chunks(B)):
        cs = scratch[c][: 2 * M].reshape((M, 2))
        start, stop = _chunk(c, B)
        uavs = UAVSensing(uav_pos, uav_prev_pos, uav_heading, chat, prev_chat, d, uav_alive)
        for b in range(start, stop):
            headings_cs(cs, uav_heading, b)
            for m in range(M):
                uav_row(out[b, m], b, m, uavs, cs, V, R_c)


@Kernel
def ugv_reference_kernel(
    out,
    k, ugv_pos, ugv_vel, ugv_cen, slot_pos, slot_vel, slot_cen, slot_stamp, in_force, deg,
    prm, ip,
):  # fmt: skip
    """out (B, N, 2): reference accelerations (M3-M7), bit for bit those computed from the
    default observations (:func:`ugv_accel_state`)."""
    B, N = ugv_pos.shape[0], ugv_pos.shape[1]
    own_current, comp = ip[I.own_current] != 0, ip[I.delay_compensation] != 0
    for b in numba.prange(B):
        ugv = UGVState(k, ugv_pos, ugv_vel, ugv_cen)
        slots = SlotTables(slot_pos, slot_vel, slot_cen, slot_stamp, in_force)
        for i in range(N):
            out[b, i, 0], out[b, i, 1] = ugv_accel_state(
                b, i, ugv, slots, deg, own_current, prm, comp
            )


@Kernel
def uav_reference_kernel(
    omega, active,
    uav_pos, uav_prev_pos, uav_heading, chat, prev_chat, d, uav_alive,
    prm, ip,
    scratch,
):  # fmt: skip
    """omega, active (B, M): reference rates (M10-M16) and A_m non-empty, bit for bit those
    computed from the default observations (:func:`uav_rate_state`); scratch:
    ``scratch_rows(B, uav_scratch_width(M))``."""
    B, M = uav_pos.shape[0], uav_pos.shape[1]
    cpa = ip[I.cpa] != 0
    check_scratch(scratch, B, uav_scratch_width(M))
    for c in numba.prange(_chunks(B)):
        sc = uav_scratch_in(scratch[c], M)
        uavs = UAVSensing(uav_pos, uav_prev_pos, uav_heading, chat, prev_chat, d, uav_alive)
        start, stop = _chunk(c, B)
        for b in range(start, stop):
            headings_cs(sc.cs, uav_heading, b)
            for m in range(M):
                omega[b, m], active[b, m] = uav_rate_state(b, m, uavs, sc, prm, cpa)


@Kernel
def ugv_accel_obs_kernel(out, obs, S, prm, comp, scratch):
    """out (P, 2): reference accelerations from P default UGV observation rows (P, D);
    scratch: ``scratch_rows(P, sensed_width(S))``."""
    n_rows = obs.shape[0]
    T, a, r_d, kappa = prm[P.T], prm[P.a], prm[P.r_d], prm[P.kappa]
    check_scratch(scratch, n_rows, sensed_width(S))
    for c in numba.prange(_chunks(n_rows)):
        rel, vv, mask = sensed_views(scratch[c], S)
        start, stop = _chunk(c, n_rows)
        for p in range(start, stop):
            out[p, 0], out[p, 1] = ugv_accel_row(obs[p], S, rel, vv, mask, T, a, r_d, kappa, comp)


@Kernel
def uav_rate_obs_kernel(omega, active, obs, J, prm, cpa, scratch):
    """omega, active (P,): reference rates from P default UAV observation rows (P, D);
    scratch: ``scratch_rows(P, sensed_width(J))``."""
    n_rows = obs.shape[0]
    check_scratch(scratch, n_rows, sensed_width(J))
    for c in numba.prange(_chunks(n_rows)):
        mu, vv, mask = sensed_views(scratch[c], J)
        start, stop = _chunk(c, n_rows)
        for p in range(start, stop):
            omega[p], active[p] = uav_rate_row(obs[p], J, mu, vv, mask, prm, cpa)


for _kernel in (
    uav_scratch_in,
    ugv_obs_kernel,
    uav_obs_kernel,
    ugv_reference_kernel,
    uav_reference_kernel,
):
    check_structures(_kernel)
