"""The scalar equations of docs/model.md and docs/faults.md, one compiled function each.

The batched kernels (:mod:`recon_env.sim.kernels.step`, ``rows``, ``outputs``, ``maps``) call these
and nothing else for the arithmetic of an equation; :mod:`recon_env.sim.equation_table` lists which
function holds which equation, its numpy wrapper and its tests. Functions ending in ``1``
take scalars; the ones on arrays are inlined by numba (:data:`jit_inline`).

Shapes: B environments, N UGVs, M UAVs, S neighbour slots per UGV, J = M - 1 other UAVs. A UGV's
table is slot-based: entry 0 is its own, entry 1 + q the one of its q-th neighbour
``nbr[g, i, q]`` (neighbours in increasing index order; g indexes graph arrays of leading
length G, 1 for a graph fixed by the configuration or B).
"""

from __future__ import annotations

import math

import numpy as np

from recon_env.sim.kernels.compile import graph_index, jit, jit_inline
from recon_env.sim.kernels.params import P


# ---------------------------------------------------------------------- TDMA (M1-M3)
@jit_inline
def tdma_sender(k, order):
    """M1: s(k) = order[k mod N], the UGV that broadcasts at step k (order: (N,) int64)."""
    return order[k % order.shape[0]]


@jit_inline
def tdma_write(b, s, gb, ugv, slots, uav_tab, graph):
    """M1, the table write: in environment b, UGV s's packet (r_s, u_s, c_s)(k) [m, m/s, m]
    (``ugv``: :data:`~recon_env.sim.kernels.params.UGVState` at step k) overwrites s's own
    entry, the entry about s of each of its neighbours (slot 1 + rev) in ``slots``
    (:data:`~recon_env.sim.kernels.params.SlotTables`) and the UAVs' entry about s in
    ``uav_tab`` (:data:`~recon_env.sim.kernels.params.UAVTables`), each stamped sigma = k
    (M2); gb: the row of ``graph`` (:data:`~recon_env.sim.kernels.params.Graph`)."""
    pos, vel, cen, k = ugv.ugv_pos, ugv.ugv_vel, ugv.ugv_cen, ugv.k[b]
    tpos, tvel, tcen, tstamp = slots.slot_pos, slots.slot_vel, slots.slot_cen, slots.slot_stamp
    uav_tvel, uav_tcen = uav_tab.uav_tab_vel, uav_tab.uav_tab_cen
    nbr, rev, deg = graph.nbr, graph.rev, graph.deg
    S = tstamp.shape[2] - 1
    for c in range(2):
        tpos[b, s, 0, c], tvel[b, s, 0, c], tcen[b, s, 0, c] = (
            pos[b, s, c],
            vel[b, s, c],
            cen[b, s, c],
        )
        uav_tvel[b, s, c], uav_tcen[b, s, c] = vel[b, s, c], cen[b, s, c]
    tstamp[b, s, 0] = k
    uav_tab.uav_tab_stamp[b, s] = k
    for q in range(min(deg[gb, s], S)):
        j, r = nbr[gb, s, q], 1 + rev[gb, s, q]
        for c in range(2):
            tpos[b, j, r, c], tvel[b, j, r, c], tcen[b, j, r, c] = (
                pos[b, s, c],
                vel[b, s, c],
                cen[b, s, c],
            )
        tstamp[b, j, r] = k


@jit
def age1(k, stamp):
    """M2: tau = k - sigma [steps], the age at step k of a table entry stamped sigma."""
    return k - stamp


@jit
def compensate1(x, u, age, T):
    """M3, one component: x + tau T u."""
    return x + (age * T) * u


@jit
def compensate2(x, y, ux, uy, age, T, comp):
    """M3 as a receiver applies it to a table entry (x, y) [m] with velocity (ux, uy) [m/s]
    and age tau [steps]: the compensated entry if ``comp`` (``delay_compensation``), else the
    raw one."""
    if comp:
        return compensate1(x, ux, age, T), compensate1(y, uy, age, T)
    return x, y


# ---------------------------------------------------------------------- faults (F1-F6)
@jit
def splitmix_uniform(key, k, stream):
    """Uniform [0, 1) as a pure function of (key, k, stream): splitmix64 of the counter."""
    golden = np.uint64(0x9E3779B97F4A7C15)
    mix = np.uint64(0xD1B54A32D192ED03)
    x = np.uint64(key) ^ (np.uint64(k) * golden) ^ (np.uint64(stream + 1) * mix)
    x = x + golden
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    x = x ^ (x >> np.uint64(31))
    return np.float64(x >> np.uint64(11)) * 2.0**-53


@jit
def packet_lost1(key, k, p_loss):
    """F1: the packet of step k is lost iff U_0(k) < p_k (p_k from F2 while the channel is
    bad)."""
    return splitmix_uniform(key, k, np.int64(0)) < p_loss


@jit
def channel_next1(bad, key, k_next, p_enter, p_exit):
    """F2: the Gilbert-Elliott channel's state at step k + 1 from its state at k:
    U_1(k+1) >= p_exit if bad, else U_1(k+1) < p_enter."""
    u = splitmix_uniform(key, k_next, np.int64(1))
    return (u >= p_exit) if bad else (u < p_enter)


@jit
def jammed1(sender, jammed_ugv):
    """F3: the broadcast of UGV ``sender`` is lost to the jammer: its slot is the jammed one
    (``jammed_ugv``: that UGV's index, -1 for none)."""
    return jammed_ugv >= 0 and sender == jammed_ugv


@jit
def ugv_alive1(k, ugv_fail_at):
    """F4: the failing UGV still works at step k (k < f, f = ``ugv_fail_at``); from step f it
    broadcasts nothing and stands still (u = 0, r and c held)."""
    return k < ugv_fail_at


@jit
def in_force1(age, forget_after):
    """F5: a neighbour entry of age tau [steps] stays in the neighbour set: tau <= T_f
    (``forget_after``)."""
    return age <= forget_after


@jit
def uav_alive1(k, uav_lost_at):
    """F6: the lost UAV still flies at step k (k < f, f = ``uav_lost_at``); from step f it is
    frozen where it was lost and no other UAV senses it."""
    return k < uav_lost_at


# ---------------------------------------------------------------------- plants
@jit
def ugv_plant1(rx, ry, ux, uy, ax, ay, T):
    """UGV plant [1, 2]: (r, u)(k+1) = (r + T u, u + T alpha) [m, m/s] for an acceleration
    alpha [m/s^2] (already clipped)."""
    return rx + T * ux, ry + T * uy, ux + T * ax, uy + T * ay


@jit
def wrap_angle1(theta):
    """Wrap to [-pi, pi); an angle already inside is returned unchanged."""
    if -math.pi <= theta < math.pi:
        return theta
    return (theta + math.pi) % (2.0 * math.pi) - math.pi


@jit
def uav_plant1(px, py, th, omega, V, T):
    """Exact unicycle step for a rate held over [k, k+1] ([9]): (x, y, theta)(k+1).

    p(k+1) = p + V T sinc(phi) (cos(theta + phi), sin(theta + phi)), phi = omega T / 2,
    sinc(0) = 1.
    """
    phi = 0.5 * T * omega
    sinc = math.sin(phi) / phi if phi != 0.0 else 1.0
    step = V * T * sinc
    mid = th + phi
    return px + step * math.cos(mid), py + step * math.sin(mid), wrap_angle1(th + T * omega)


# ---------------------------------------------------------------------- UGV controller (M4-M7)
@jit
def pair_force(qx, qy, vx, vy, T, a, r_d, kappa):
    """M5 pair force f_ij for q = r^_ii - r^_ij [m], v = u~_ii - u~_ij [m/s]; 0 if rho = 0.

    f_ij = 2a (rho - r_d + kappa T e.v) e, e = q / rho.
    """
    rho = math.sqrt(qx * qx + qy * qy)
    if rho == 0.0:
        return 0.0, 0.0
    ex, ey = qx / rho, qy / rho
    g = 2.0 * a * (rho - r_d + kappa * T * (ex * vx + ey * vy))
    return g * ex, g * ey


@jit
def ugv_pair_term(rel_x, rel_y, vx, vy, own_vx, own_vy, T, a, r_d, kappa):
    """One neighbour's share of M4-M6: its velocity u~_ij (summed by M4) and f_ij (M5, summed
    by M6), for rel = r^_ij - r^_ii [m] and u~_ii = own_v."""
    fx, fy = pair_force(-rel_x, -rel_y, own_vx - vx, own_vy - vy, T, a, r_d, kappa)
    return vx, vy, fx, fy


@jit
def ugv_accel_finish(sum_vx, sum_vy, n, fx, fy, now_x, now_y, T):
    """M4, M6, M7 from the sums: u_bar = (u~_ii + sum u~_ij) / (1 + n_i) (sum_v includes
    u~_ii), f_i = -T sum f_ij, alpha = (u_bar + f_i - u_i(k)) / T."""
    return (sum_vx / (1.0 + n) - T * fx - now_x) / T, (sum_vy / (1.0 + n) - T * fy - now_y) / T


@jit_inline
def ugv_accel(rel, vel, mask, own_vx, own_vy, now_x, now_y, T, a, r_d, kappa):
    """M4-M7: alpha_i [m/s^2] with u_i(k+1) = u_bar_i + f_i.

    rel: (K, 2) r^_ij - r^_ii [m]; vel: (K, 2) u~_ij [m/s]; mask: (K,) > 0.5 for j in N_i;
    own_v: u~_ii; now: u_i(k). Neighbours are summed in slot order after the own entry.
    """
    sx, sy, n, fx, fy = own_vx, own_vy, 0, 0.0, 0.0
    for j in range(rel.shape[0]):
        if mask[j] > 0.5:
            ux, uy, px, py = ugv_pair_term(
                rel[j, 0], rel[j, 1], vel[j, 0], vel[j, 1], own_vx, own_vy, T, a, r_d, kappa
            )
            sx, sy, n, fx, fy = sx + ux, sy + uy, n + 1, fx + px, fy + py
    return ugv_accel_finish(sx, sy, np.int64(n), fx, fy, now_x, now_y, T)


# ---------------------------------------------------------------------- estimators (M8, M9)
@jit
def centroid_step1(sx, sy, n, ux, uy, T):
    """M8: c_i(k+1) = (c^_ii + sum_{j in N_i} c^_ij) / (1 + n_i) + T u_i(k) [m], from the sum
    (sx, sy) of the 1 + n_i compensated entries [m] and u_i(k) [m/s]."""
    return sx / (1.0 + n) + T * ux, sy / (1.0 + n) + T * uy


@jit_inline
def ugv_centroid_next(b, i, ugv, slots, deg, T, comp, own_current):
    """M8 for UGV i of environment b straight from its table ``slots``
    (:data:`~recon_env.sim.kernels.params.SlotTables`) at step k (``ugv``:
    :data:`~recon_env.sim.kernels.params.UGVState`): the own entry (c_i(k) itself with
    ``own_state="current"``) and the neighbours in force (F5), compensated by M3, summed own
    entry first then in slot order; deg (G, N): the degrees."""
    k, cen, vel, gb = ugv.k[b], ugv.ugv_cen, ugv.ugv_vel, graph_index(b, deg.shape[0])
    tcen, tvel, tstamp, in_force = slots.slot_cen, slots.slot_vel, slots.slot_stamp, slots.in_force
    if own_current:
        sx, sy = cen[b, i, 0], cen[b, i, 1]
    else:
        sx, sy = compensate2(
            tcen[b, i, 0, 0], tcen[b, i, 0, 1], tvel[b, i, 0, 0], tvel[b, i, 0, 1],
            np.float64(age1(k, tstamp[b, i, 0])), T, comp,
        )  # fmt: skip
    n = 0
    for q in range(min(deg[gb, i], in_force.shape[2])):
        if in_force[b, i, q]:
            n += 1
            cx, cy = compensate2(
                tcen[b, i, 1 + q, 0], tcen[b, i, 1 + q, 1], tvel[b, i, 1 + q, 0],
                tvel[b, i, 1 + q, 1], np.float64(age1(k, tstamp[b, i, 1 + q])), T, comp,
            )  # fmt: skip
            sx += cx
            sy += cy
    return centroid_step1(sx, sy, np.int64(n), vel[b, i, 0], vel[b, i, 1], T)


@jit_inline
def uav_centroid(b, k, uav_tab, T, comp, forget, horizon):
    """M9: c_hat(k) [m] = mean over the UGVs j of the UAVs' compensated table entries c^_j
    (index order; ``uav_tab``: :data:`~recon_env.sim.kernels.params.UAVTables`). F5: with
    ``forget`` only the entries with tau_j <= horizon, or all of them if none is that
    fresh."""
    uav_tcen, uav_tvel, uav_tstamp = uav_tab.uav_tab_cen, uav_tab.uav_tab_vel, uav_tab.uav_tab_stamp
    N = uav_tstamp.shape[1]
    n_fresh = 0
    if forget:
        for j in range(N):
            if in_force1(age1(k, uav_tstamp[b, j]), horizon):
                n_fresh += 1
    sx, sy, n = 0.0, 0.0, 0
    for j in range(N):
        age = age1(k, uav_tstamp[b, j])
        if forget and n_fresh > 0 and not in_force1(age, horizon):
            continue
        cx, cy = compensate2(
            uav_tcen[b, j, 0], uav_tcen[b, j, 1], uav_tvel[b, j, 0], uav_tvel[b, j, 1],
            np.float64(age), T, comp,
        )  # fmt: skip
        sx += cx
        sy += cy
        n += 1
    return sx / n, sy / n


# ---------------------------------------------------------------------- UAV controller
DEN_EPS = 1e-9  # M11 guard on |V delta . eta|


@jit
def tracking_rate1(dx, dy, px, py, cx, cy, c, s, d, V, q, T, omega_max):
    """omega_trk of M10-M12 [rad/s] from delta = p - c_hat (k), delta_prev (k-1) and
    dc = c_hat(k) - c_hat(k-1) [m], heading (cos, sin), radius d [m].

    dp = p(k) - p(k-1) is recovered as delta - delta_prev + dc.
    """
    r = 0.5 * (dx * dx + dy * dy)
    r_prev = 0.5 * (px * px + py * py)
    r_dot = (r - r_prev) / T
    dpx, dpy = dx - px + cx, dy - py + cy
    beta_hat = (-2.0 * (dpx * cx + dpy * cy) + (cx * cx + cy * cy)) / (T * T)
    num = -(V * V) - (q * q) * (r - 0.5 * (d * d)) - 2.0 * q * r_dot - beta_hat
    den = V * (dx * -s + dy * c)  # V delta . eta, eta = (-sin, cos)
    if abs(den) < DEN_EPS:  # M11 guard: +-1e-9, + when den is exactly 0
        den = -DEN_EPS if den < 0.0 else DEN_EPS
    return min(max(num / den, -omega_max), omega_max)  # M12


@jit
def collision_imminent1(mx, my, rx, ry, tau_h, d_safe):
    """M16 for mu = p_j - p_m, relative velocity u_j - u_m: 0 < t* < tau_h, miss < d_safe.
    Zero relative velocity is never imminent."""
    vv = rx * rx + ry * ry
    if not vv > 0.0:
        return False
    t = -(mx * rx + my * ry) / vv
    wx, wy = mx + t * rx, my + t * ry
    return t > 0.0 and t < tau_h and wx * wx + wy * wy < (d_safe * d_safe)


@jit_inline
def avoidance1(mu, vel_other, mask, c, s, V, R_c, omega_max, tau_h, d_safe, cpa):
    """M13 gyroscopic avoidance: (omega_ca, active), active = A_m non-empty.

    mu: (J, 2) p_j - p_m; vel_other: (J, 2) u_j; mask: (J,) > 0.5 for a sensed UAV. A
    coincident pair counts in A_m but adds nothing to S_m; sgn(0) = -1.
    """
    umx, umy = V * c, V * s
    total, active = 0.0, False
    for j in range(mu.shape[0]):
        if not mask[j] > 0.5:
            continue
        mx, my = mu[j, 0], mu[j, 1]
        dist2 = mx * mx + my * my
        if not dist2 <= (R_c * R_c):
            continue
        if cpa and not collision_imminent1(
            mx, my, vel_other[j, 0] - umx, vel_other[j, 1] - umy, tau_h, d_safe
        ):
            continue
        active = True
        if dist2 > 0.0:
            total += (mx * umy - my * umx) / dist2
    return (omega_max if total > 0.0 else -omega_max), active


@jit_inline
def uav_rate1(dx, dy, px, py, cx, cy, c, s, d, mu, vel, mask, prm, cpa):
    """M14 switching: (omega_ca, True) while A_m is non-empty (M13), else (omega_trk, False)
    (M10-M12). Arguments as :func:`tracking_rate1` and :func:`avoidance1`."""
    V, omega_max = prm[P.V], prm[P.omega_max]
    omega_ca, active = avoidance1(
        mu, vel, mask, c, s, V, prm[P.R_c], omega_max, prm[P.tau_h], prm[P.d_safe], cpa
    )
    if active:
        return omega_ca, True
    return tracking_rate1(dx, dy, px, py, cx, cy, c, s, d, V, prm[P.q], prm[P.T], omega_max), False
