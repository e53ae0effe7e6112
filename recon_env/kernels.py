"""Compiled kernels: the one implementation of MODEL.md's equations (numba).

Every equation is written once, as a scalar function compiled by numba (``@jit``), and used by
the batched kernels below: the core's step (M1-M3, M8, M9, the plants and the fault models of
docs/faults.md), the on-board observations, the reference controllers (M4-M7, M10-M16) acting
from an observation row, and the reward terms. The numpy-facing functions of
:mod:`recon_env.core` and :mod:`baselines` are thin wrappers over the same kernels, so a
policy acting from an observation and the core's autopilot run the same machine code.

Batched kernels loop over a leading environment axis; :class:`Kernel` compiles each twice from
one source, serial (for small batches, where starting threads costs more than it saves) and
with ``prange`` over environments. Environments never share data, so both give the same bits.
No ``fastmath``: IEEE arithmetic as numpy's. ``error_model="numpy"``: a division by zero gives
inf/nan instead of raising (the equations guard every singular denominator explicitly).

Shapes: B environments, N UGVs, M UAVs, S neighbour slots per UGV, J = M - 1 other UAVs.
Neighbour tables are slot-based: entry 0 of a UGV's table is its own, entry 1 + q the one of
its q-th neighbour (neighbours in increasing index order). Graph arrays have a leading axis of
length G, 1 for a graph fixed by the configuration (shared by all environments) or B.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable
from typing import Any

import numpy as np

try:
    import numba
except ImportError as exc:  # pragma: no cover - numba is a dependency of the package
    raise ImportError(
        "recon-env needs numba (a dependency of the package, pinned in constraints.txt): "
        "install it with `pip install -c constraints.txt -e .` or `pip install numba`"
    ) from exc

_OPTIONS: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy"}
jit = numba.njit(**_OPTIONS)  # scalar equations (LLVM inlines them into the kernels)
# Helpers that take arrays are inlined by numba itself: a call with array arguments would
# pay reference counting on every array, which costs more than the arithmetic here.
jit_inline = numba.njit(inline="always", **_OPTIONS)

from recon_env import threads  # noqa: E402  (the policy: which build, how many threads)

PARALLEL_MIN_BATCH = threads.PARALLEL_MIN_BATCH  # below this many environments: serial


def _twin(fn: Callable) -> Callable:
    """A copy of ``fn`` under another name, so numba caches its parallel build separately."""
    twin = types.FunctionType(
        fn.__code__, fn.__globals__, fn.__name__ + "_parallel", fn.__defaults__, fn.__closure__
    )
    twin.__qualname__ = fn.__qualname__ + "_parallel"
    return twin


class Kernel:
    """A batched kernel compiled from one source, serial and parallel over environments.

    ``kernel(batch, *args)`` runs the build :class:`recon_env.threads.Dispatch` chooses (the
    serial one below ``PARALLEL_MIN_BATCH`` environments or with one thread).
    """

    def __init__(self, fn: Callable) -> None:
        self.__doc__, self.__name__ = fn.__doc__, fn.__name__
        self.serial = numba.njit(**_OPTIONS)(fn)
        self.parallel = numba.njit(parallel=True, **_OPTIONS)(_twin(fn))
        self.dispatch = threads.Dispatch(fn.__name__)

    def __call__(self, batch: int, *args: Any) -> Any:
        if batch < PARALLEL_MIN_BATCH:  # no policy to ask (a B = 1 step pays nothing more)
            return self.serial(*args)
        return self.dispatch(self.serial, self.parallel, batch, args)


# ---------------------------------------------------------------------- parameters
# Float parameters of a configuration, packed once (recon_env.core.kernel_params).
P_T, P_V, P_Q, P_A, P_RD, P_KAPPA, P_ALPHA_MAX, P_OMEGA_MAX = 0, 1, 2, 3, 4, 5, 6, 7
P_RC, P_TAU_H, P_D_SAFE, P_LOSS, P_BURST_LOSS, P_P_ENTER, P_P_EXIT = 8, 9, 10, 11, 12, 13, 14
N_FLOAT_PARAMS = 15
# Integer flags.
(
    I_COMP, I_OWN_CURRENT, I_LATENCY, I_CPA, I_FAULTS, I_FAIL_UGV, I_LOST_UAV, I_JAMMED,
    I_FORGET, I_FORGET_AFTER,
) = range(10)  # fmt: skip
N_INT_PARAMS = 10


# ---------------------------------------------------------------------- layouts
# Offsets of the default observations (recon_env.observations.UGV_FIELDS / UAV_FIELDS; a test
# checks that they agree).
@jit
def ugv_offsets(S):
    """(nbr_pos, nbr_vel, nbr_cen, nbr_age, nbr_mask, D) offsets of a UGV row with S slots;
    the own part is vel 0:2, cen 2:4, own_pos 4:6, own_vel 6:8, own_age 8."""
    return 9, 9 + 2 * S, 9 + 4 * S, 9 + 6 * S, 9 + 7 * S, 9 + 8 * S


@jit
def uav_offsets(J):
    """(other_pos, other_vel, other_mask, D) offsets of a UAV row with J other UAVs; the own
    part is delta 0:2, delta_prev 2:4, heading 4:6, dc 6:8, radius 8."""
    return 9, 9 + 2 * J, 9 + 4 * J, 9 + 5 * J


# ---------------------------------------------------------------------- scalar equations
@jit
def compensate1(x, u, age, T):
    """M3, one component: x + tau T u."""
    return x + (age * T) * u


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
    return ugv_accel_finish(sx, sy, n, fx, fy, now_x, now_y, T)


@jit_inline
def ugv_accel_state(
    b, i, gb, k, pos, vel, tpos, tvel, tstamp, in_force, deg, own_current, prm, comp
):
    """M3-M7 for UGV i of environment b straight from the core's tables: the same arithmetic,
    in the same order, as :func:`ugv_row` followed by :func:`ugv_accel_row` (so the same
    bits), without building the row."""
    T, a, r_d, kappa = prm[P_T], prm[P_A], prm[P_RD], prm[P_KAPPA]
    px, py = pos[b, i, 0], pos[b, i, 1]
    if own_current:
        opx, opy, ovx, ovy, oage = 0.0, 0.0, vel[b, i, 0], vel[b, i, 1], 0.0
    else:
        opx, opy = tpos[b, i, 0, 0] - px, tpos[b, i, 0, 1] - py
        ovx, ovy, oage = tvel[b, i, 0, 0], tvel[b, i, 0, 1], np.float64(k - tstamp[b, i, 0])
    if comp:
        opx, opy = compensate1(opx, ovx, oage, T), compensate1(opy, ovy, oage, T)
    sx, sy, n, fx, fy = ovx, ovy, 0, 0.0, 0.0
    for q in range(min(deg[gb, i], in_force.shape[2])):
        if in_force[b, i, q]:
            vx, vy = tvel[b, i, 1 + q, 0], tvel[b, i, 1 + q, 1]
            nx, ny = tpos[b, i, 1 + q, 0] - px, tpos[b, i, 1 + q, 1] - py
            if comp:
                age = np.float64(k - tstamp[b, i, 1 + q])
                nx, ny = compensate1(nx, vx, age, T), compensate1(ny, vy, age, T)
            ux, uy, qx, qy = ugv_pair_term(nx - opx, ny - opy, vx, vy, ovx, ovy, T, a, r_d, kappa)
            sx, sy, n, fx, fy = sx + ux, sy + uy, n + 1, fx + qx, fy + qy
    return ugv_accel_finish(sx, sy, n, fx, fy, vel[b, i, 0], vel[b, i, 1], T)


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


# ---------------------------------------------------------------------- rows
@jit_inline
def ugv_row(row, b, i, gb, k, pos, vel, cen, tpos, tvel, tcen, tstamp, in_force, deg, own_current):
    """Write UGV i's default observation (recon_env.observations) of environment b."""
    S = in_force.shape[2]
    o_pos, o_vel, o_cen, o_age, o_mask, _ = ugv_offsets(S)
    px, py = pos[b, i, 0], pos[b, i, 1]
    row[0], row[1] = vel[b, i, 0], vel[b, i, 1]
    row[2], row[3] = cen[b, i, 0] - px, cen[b, i, 1] - py
    if own_current:
        row[4], row[5], row[6], row[7], row[8] = 0.0, 0.0, vel[b, i, 0], vel[b, i, 1], 0.0
    else:
        row[4], row[5] = tpos[b, i, 0, 0] - px, tpos[b, i, 0, 1] - py
        row[6], row[7] = tvel[b, i, 0, 0], tvel[b, i, 0, 1]
        row[8] = k - tstamp[b, i, 0]
    n = deg[gb, i]
    for q in range(S):
        if q < n and in_force[b, i, q]:
            row[o_pos + 2 * q] = tpos[b, i, 1 + q, 0] - px
            row[o_pos + 2 * q + 1] = tpos[b, i, 1 + q, 1] - py
            row[o_vel + 2 * q] = tvel[b, i, 1 + q, 0]
            row[o_vel + 2 * q + 1] = tvel[b, i, 1 + q, 1]
            row[o_cen + 2 * q] = tcen[b, i, 1 + q, 0] - px
            row[o_cen + 2 * q + 1] = tcen[b, i, 1 + q, 1] - py
            row[o_age + q] = k - tstamp[b, i, 1 + q]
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
    own_px, own_py, own_vx, own_vy = row[4], row[5], row[6], row[7]
    if comp:
        own_px = compensate1(own_px, own_vx, row[8], T)
        own_py = compensate1(own_py, own_vy, row[8], T)
    for q in range(S):
        vx, vy = row[o_vel + 2 * q], row[o_vel + 2 * q + 1]
        nx, ny = row[o_pos + 2 * q], row[o_pos + 2 * q + 1]
        if comp:
            nx = compensate1(nx, vx, row[o_age + q], T)
            ny = compensate1(ny, vy, row[o_age + q], T)
        rel[q, 0], rel[q, 1] = nx - own_px, ny - own_py
        vel[q, 0], vel[q, 1] = vx, vy
        mask[q] = row[o_mask + q]
    return ugv_accel(rel, vel, mask, own_vx, own_vy, row[0], row[1], T, a, r_d, kappa)


@jit_inline
def headings_cs(cs, heading, b):
    """cs (M, 2) = (cos, sin) of environment b's UAV headings."""
    for m in range(heading.shape[1]):
        cs[m, 0], cs[m, 1] = math.cos(heading[b, m]), math.sin(heading[b, m])


@jit_inline
def uav_sense(b, m, pos, cs, alive, V, R_c, out_pos, out_vel, out_mask, o_pos, o_vel, o_mask):
    """What UAV m of environment b senses of the others (index order, itself skipped):
    p_j - p_m and u_j = V (cos, sin) theta_j where ||p_j - p_m|| <= R_c and j is not lost,
    zeros elsewhere; slot q goes to out_pos[o_pos + 2q : + 2], out_vel[o_vel + 2q : + 2],
    out_mask[o_mask + q] (1D arrays: an observation row, or flat scratch arrays)."""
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
def uav_row(row, b, m, pos, prev_pos, cs, chat, prev_chat, alive, d, V, R_c):
    """Write UAV m's default observation (recon_env.observations) of environment b; cs (M, 2)
    holds the environment's (cos, sin) of the headings (:func:`headings_cs`)."""
    M = pos.shape[1]
    o_pos, o_vel, o_mask, _ = uav_offsets(M - 1)
    px, py = pos[b, m, 0], pos[b, m, 1]
    cx, cy, qx, qy = chat[b, 0], chat[b, 1], prev_chat[b, 0], prev_chat[b, 1]
    row[0], row[1] = px - cx, py - cy
    row[2], row[3] = prev_pos[b, m, 0] - qx, prev_pos[b, m, 1] - qy
    row[4], row[5] = cs[m, 0], cs[m, 1]
    row[6], row[7] = cx - qx, cy - qy
    row[8] = d[m]
    uav_sense(b, m, pos, cs, alive, V, R_c, row, row, row, o_pos, o_vel, o_mask)


@jit_inline
def uav_rate1(dx, dy, px, py, cx, cy, c, s, d, mu, vel, mask, prm, cpa):
    """M14 switching: (omega_ca, True) while A_m is non-empty (M13), else (omega_trk, False)
    (M10-M12). Arguments as :func:`tracking_rate1` and :func:`avoidance1`."""
    V, omega_max = prm[P_V], prm[P_OMEGA_MAX]
    omega_ca, active = avoidance1(
        mu, vel, mask, c, s, V, prm[P_RC], omega_max, prm[P_TAU_H], prm[P_D_SAFE], cpa
    )
    if active:
        return omega_ca, True
    return tracking_rate1(dx, dy, px, py, cx, cy, c, s, d, V, prm[P_Q], prm[P_T], omega_max), False


@jit_inline
def uav_scratch(M):
    """Scratch arrays of the UAV autopilot: cs (M, 2), mu, vel (J, 2), their flat views and
    mask (J,), J = M - 1 (allocated once per chunk of environments)."""
    J = max(M - 1, 0)
    mu_flat, vel_flat = np.empty(2 * J), np.empty(2 * J)
    return (
        np.empty((M, 2)), mu_flat.reshape((J, 2)), vel_flat.reshape((J, 2)), mu_flat,
        vel_flat, np.empty(J),
    )  # fmt: skip


@jit_inline
def uav_rate_state(
    b, m, pos, prev_pos, cs, chat, prev_chat, alive, d, mu, vel, mu_flat, vel_flat, mask, prm,
    cpa,
):  # fmt: skip
    """M10-M16 for UAV m of environment b straight from the state: the same arithmetic as
    :func:`uav_row` followed by :func:`uav_rate_row` (so the same bits), with the headings'
    (cos, sin) ``cs`` (M, 2) computed once per environment. Scratch: mu, vel (J, 2) and their
    flat (2J,) views mu_flat, vel_flat (:func:`uav_scratch`), mask (J,)."""
    uav_sense(b, m, pos, cs, alive, prm[P_V], prm[P_RC], mu_flat, vel_flat, mask, 0, 0, 0)
    px, py = pos[b, m, 0], pos[b, m, 1]
    cx, cy, qx, qy = chat[b, 0], chat[b, 1], prev_chat[b, 0], prev_chat[b, 1]
    return uav_rate1(
        px - cx, py - cy, prev_pos[b, m, 0] - qx, prev_pos[b, m, 1] - qy, cx - qx, cy - qy,
        cs[m, 0], cs[m, 1], d[m], mu, vel, mask, prm, cpa,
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
        row[0], row[1], row[2], row[3], row[6], row[7], row[4], row[5], row[8], mu, vel, mask,
        prm, cpa,
    )  # fmt: skip


# ---------------------------------------------------------------------- batched kernels
@jit
def graph_index(b, G):
    """Index into graph arrays of leading length G (1: shared, B: per environment)."""
    return np.int64(b) if G > 1 else np.int64(0)


@jit
def _chunks(n):
    """Number of contiguous work chunks over n rows (each allocates its scratch once)."""
    return min(n, 64)


@jit
def _chunk(c, n):
    """Rows [start, stop) of chunk c of :func:`_chunks` (n)."""
    nc = _chunks(n)
    return c * n // nc, (c + 1) * n // nc


@jit_inline
def step_env(
    b,
    k, pos, vel, cen, tvel, tcen, tstamp, in_force, deg, alive_ugv,
    uav_pos, heading, pending, alive_uav, channel_bad, fault_key,
    alpha, omega, prm, ip,
    pos_n, vel_n, cen_n, alpha_n, uav_pos_n, heading_n, pending_n, omega_n, channel_n,
):  # fmt: skip
    """M8, the UGV plant, the UAV plant with the actuation latency, the F4/F6 freezes and the
    F2 channel for environment b: the step-(k+1) state into the ``*_n`` arrays."""
    N, M = pos.shape[1], uav_pos.shape[1]
    S = in_force.shape[2]
    G = deg.shape[0]
    T, am, wm = prm[P_T], prm[P_ALPHA_MAX], prm[P_OMEGA_MAX]
    comp, own_current, faults = ip[I_COMP] != 0, ip[I_OWN_CURRENT] != 0, ip[I_FAULTS] != 0
    gb = graph_index(b, G)
    kb = k[b]
    for i in range(N):
        # M8: c_i(k+1) = (c^_ii + sum_{j in N_i} c^_ij) / (1 + n_i) + T u_i(k)
        if own_current:
            sx, sy = cen[b, i, 0], cen[b, i, 1]
        elif comp:
            age = kb - tstamp[b, i, 0]
            sx = compensate1(tcen[b, i, 0, 0], tvel[b, i, 0, 0], age, T)
            sy = compensate1(tcen[b, i, 0, 1], tvel[b, i, 0, 1], age, T)
        else:
            sx, sy = tcen[b, i, 0, 0], tcen[b, i, 0, 1]
        n = 0
        for q in range(min(deg[gb, i], S)):
            if in_force[b, i, q]:
                n += 1
                if comp:
                    age = kb - tstamp[b, i, 1 + q]
                    sx += compensate1(tcen[b, i, 1 + q, 0], tvel[b, i, 1 + q, 0], age, T)
                    sy += compensate1(tcen[b, i, 1 + q, 1], tvel[b, i, 1 + q, 1], age, T)
                else:
                    sx += tcen[b, i, 1 + q, 0]
                    sy += tcen[b, i, 1 + q, 1]
        ax = min(max(alpha[b, i, 0], -am), am)
        ay = min(max(alpha[b, i, 1], -am), am)
        alpha_n[b, i, 0], alpha_n[b, i, 1] = ax, ay
        if faults and not alive_ugv[b, i]:  # F4: a failed UGV stands still
            pos_n[b, i, 0], pos_n[b, i, 1] = pos[b, i, 0], pos[b, i, 1]
            vel_n[b, i, 0] = vel_n[b, i, 1] = 0.0
            cen_n[b, i, 0], cen_n[b, i, 1] = cen[b, i, 0], cen[b, i, 1]
            continue
        cen_n[b, i, 0] = sx / (1.0 + n) + T * vel[b, i, 0]
        cen_n[b, i, 1] = sy / (1.0 + n) + T * vel[b, i, 1]
        # UGV plant [1, 2]
        pos_n[b, i, 0] = pos[b, i, 0] + T * vel[b, i, 0]
        pos_n[b, i, 1] = pos[b, i, 1] + T * vel[b, i, 1]
        vel_n[b, i, 0] = vel[b, i, 0] + T * ax
        vel_n[b, i, 1] = vel[b, i, 1] + T * ay
    for m in range(M):
        w = min(max(omega[b, m], -wm), wm)
        applied = pending[b, m] if ip[I_LATENCY] else w
        pending_n[b, m] = w
        omega_n[b, m] = applied
        if faults and not alive_uav[b, m]:  # F6: a lost UAV is frozen where it was lost
            uav_pos_n[b, m, 0], uav_pos_n[b, m, 1] = uav_pos[b, m, 0], uav_pos[b, m, 1]
            heading_n[b, m] = heading[b, m]
            continue
        x, y, th = uav_plant1(
            uav_pos[b, m, 0], uav_pos[b, m, 1], heading[b, m], applied, prm[P_V], T
        )
        uav_pos_n[b, m, 0], uav_pos_n[b, m, 1], heading_n[b, m] = x, y, th
    if faults:  # F2: the Gilbert-Elliott channel moves to its state of step k+1
        u = splitmix_uniform(fault_key[b], kb + 1, 1)
        channel_n[b] = (u >= prm[P_P_EXIT]) if channel_bad[b] else (u < prm[P_P_ENTER])
    else:
        channel_n[b] = channel_bad[b]


@jit_inline
def broadcast_env(
    b,
    k, pos, vel, cen, tpos, tvel, tcen, tstamp, in_force, nbr, rev, deg, order,
    uav_tvel, uav_tcen, uav_tstamp, alive_ugv, alive_uav, channel_bad, fault_key,
    fail_at, lost_at, prev_chat, prm, ip, chat, chat_prev_view,
):  # fmt: skip
    """The TDMA broadcast of the current step k[b] in environment b (M1), the F5 neighbour
    sets in force, and M9 (c_hat and the c_hat(k-1) the UAVs see)."""
    N = pos.shape[1]
    S = in_force.shape[2]
    G = deg.shape[0]
    T = prm[P_T]
    faults, comp, forget = ip[I_FAULTS] != 0, ip[I_COMP] != 0, ip[I_FORGET] != 0
    horizon = ip[I_FORGET_AFTER]
    gb = graph_index(b, G)
    kb = k[b]
    s = order[kb % N]  # M1: s(k) = order[k mod N]
    delivered = True
    if faults:  # F1-F4, F6 (docs/faults.md)
        if ip[I_FAIL_UGV] >= 0:
            alive_ugv[b, ip[I_FAIL_UGV]] = kb < fail_at[b]
        if ip[I_LOST_UAV] >= 0:
            alive_uav[b, ip[I_LOST_UAV]] = kb < lost_at[b]
        p_loss = prm[P_BURST_LOSS] if channel_bad[b] else prm[P_LOSS]
        lost = splitmix_uniform(fault_key[b], kb, 0) < p_loss
        if ip[I_JAMMED] >= 0 and s == ip[I_JAMMED]:
            lost = True
        delivered = not lost and alive_ugv[b, s]  # a failed UGV broadcasts nothing
    if delivered:  # s and its neighbours store s's state of step k, stamped k (M2)
        for c in range(2):
            tpos[b, s, 0, c], tvel[b, s, 0, c], tcen[b, s, 0, c] = (
                pos[b, s, c],
                vel[b, s, c],
                cen[b, s, c],
            )
            uav_tvel[b, s, c], uav_tcen[b, s, c] = vel[b, s, c], cen[b, s, c]
        tstamp[b, s, 0] = kb
        uav_tstamp[b, s] = kb
        for q in range(min(deg[gb, s], S)):
            j, r = nbr[gb, s, q], 1 + rev[gb, s, q]
            for c in range(2):
                tpos[b, j, r, c], tvel[b, j, r, c], tcen[b, j, r, c] = (
                    pos[b, s, c],
                    vel[b, s, c],
                    cen[b, s, c],
                )
            tstamp[b, j, r] = kb
    if forget:  # F5: entries older than forget_after leave the neighbour sets
        for i in range(N):
            for q in range(min(deg[gb, i], S)):
                in_force[b, i, q] = kb - tstamp[b, i, 1 + q] <= horizon
    # M9: c_hat = mean_j of the compensated UAV-table centroids (F5: the fresh ones)
    n_fresh = 0
    if forget:
        for j in range(N):
            if kb - uav_tstamp[b, j] <= horizon:
                n_fresh += 1
    sx, sy, n = 0.0, 0.0, 0
    for j in range(N):
        age = kb - uav_tstamp[b, j]
        if forget and n_fresh > 0 and not age <= horizon:
            continue
        if comp:
            sx += compensate1(uav_tcen[b, j, 0], uav_tvel[b, j, 0], age, T)
            sy += compensate1(uav_tcen[b, j, 1], uav_tvel[b, j, 1], age, T)
        else:
            sx += uav_tcen[b, j, 0]
            sy += uav_tcen[b, j, 1]
        n += 1
    chat[b, 0], chat[b, 1] = sx / n, sy / n
    if kb == 0:  # M10: at k = 0 the k-1 values are the k = 0 values
        chat_prev_view[b, 0], chat_prev_view[b, 1] = chat[b, 0], chat[b, 1]
    else:
        chat_prev_view[b, 0], chat_prev_view[b, 1] = prev_chat[b, 0], prev_chat[b, 1]


@Kernel
def broadcast_kernel(
    envs,
    k, pos, vel, cen, tpos, tvel, tcen, tstamp, in_force, nbr, rev, deg, order,
    uav_tvel, uav_tcen, uav_tstamp, alive_ugv, alive_uav, channel_bad, fault_key,
    fail_at, lost_at, prev_chat, prm, ip, chat, chat_prev_view,
):  # fmt: skip
    """:func:`broadcast_env` in the environments ``envs``."""
    for e in numba.prange(envs.shape[0]):
        broadcast_env(
            envs[e], k, pos, vel, cen, tpos, tvel, tcen, tstamp, in_force, nbr, rev, deg, order,
            uav_tvel, uav_tcen, uav_tstamp, alive_ugv, alive_uav, channel_bad, fault_key,
            fail_at, lost_at, prev_chat, prm, ip, chat, chat_prev_view,
        )  # fmt: skip


@Kernel
def advance_kernel(
    k, pos, vel, cen, tpos, tvel, tcen, tstamp, in_force, nbr, rev, deg, order, alive_ugv,
    uav_pos, heading, pending, alive_uav, channel_bad, fault_key, uav_tvel, uav_tcen,
    uav_tstamp, fail_at, lost_at, chat, alpha, omega, prm, ip,
    k_n, pos_n, vel_n, cen_n, alpha_n, uav_pos_n, heading_n, pending_n, omega_n, channel_n,
    chat_n, chat_prev_view_n,
):  # fmt: skip
    """One step of every environment, k to k+1: :func:`step_env`, then the broadcast of k+1
    (:func:`broadcast_env`) on the new state (MODEL.md 4, items 3 and 1), in one pass."""
    for b in numba.prange(pos.shape[0]):
        step_env(
            b, k, pos, vel, cen, tvel, tcen, tstamp, in_force, deg, alive_ugv, uav_pos,
            heading, pending, alive_uav, channel_bad, fault_key, alpha, omega, prm, ip, pos_n,
            vel_n, cen_n, alpha_n, uav_pos_n, heading_n, pending_n, omega_n, channel_n,
        )  # fmt: skip
        k_n[b] = k[b] + 1
        broadcast_env(
            b, k_n, pos_n, vel_n, cen_n, tpos, tvel, tcen, tstamp, in_force, nbr, rev, deg,
            order, uav_tvel, uav_tcen, uav_tstamp, alive_ugv, alive_uav, channel_n, fault_key,
            fail_at, lost_at, chat, prm, ip, chat_n, chat_prev_view_n,
        )  # fmt: skip


@Kernel
def ugv_obs_kernel(out, k, pos, vel, cen, tpos, tvel, tcen, tstamp, in_force, deg, own_current):
    """out (B, N, D): the default UGV observations."""
    B, N = pos.shape[0], pos.shape[1]
    G = deg.shape[0]
    for b in numba.prange(B):
        gb = graph_index(b, G)
        for i in range(N):
            ugv_row(
                out[b, i], b, i, gb, k[b], pos, vel, cen, tpos, tvel, tcen, tstamp, in_force,
                deg, own_current,
            )  # fmt: skip


@Kernel
def uav_obs_kernel(out, pos, prev_pos, heading, chat, prev_chat, alive, d, V, R_c):
    """out (B, M, D): the default UAV observations."""
    B, M = pos.shape[0], pos.shape[1]
    for c in numba.prange(_chunks(B)):
        cs = np.empty((M, 2))
        start, stop = _chunk(c, B)
        for b in range(start, stop):
            headings_cs(cs, heading, b)
            for m in range(M):
                uav_row(out[b, m], b, m, pos, prev_pos, cs, chat, prev_chat, alive, d, V, R_c)


@Kernel
def ugv_reference_kernel(
    out, k, pos, vel, tpos, tvel, tstamp, in_force, deg, own_current, prm, comp
):  # fmt: skip
    """out (B, N, 2): reference accelerations (M3-M7), bit for bit those computed from the
    default observations (:func:`ugv_accel_state`)."""
    B, N = pos.shape[0], pos.shape[1]
    G = deg.shape[0]
    for b in numba.prange(B):
        gb = graph_index(b, G)
        for i in range(N):
            out[b, i, 0], out[b, i, 1] = ugv_accel_state(
                b, i, gb, k[b], pos, vel, tpos, tvel, tstamp, in_force, deg, own_current, prm,
                comp,
            )  # fmt: skip


@Kernel
def uav_reference_kernel(
    omega, active, pos, prev_pos, heading, chat, prev_chat, alive, d, prm, cpa
):  # fmt: skip
    """omega, active (B, M): reference rates (M10-M16) and A_m non-empty, bit for bit those
    computed from the default observations (:func:`uav_rate_state`)."""
    B, M = pos.shape[0], pos.shape[1]
    for c in numba.prange(_chunks(B)):
        cs, mu, vv, mu_f, vv_f, mask = uav_scratch(M)
        start, stop = _chunk(c, B)
        for b in range(start, stop):
            headings_cs(cs, heading, b)
            for m in range(M):
                omega[b, m], active[b, m] = uav_rate_state(
                    b, m, pos, prev_pos, cs, chat, prev_chat, alive, d, mu, vv, mu_f, vv_f,
                    mask, prm, cpa,
                )  # fmt: skip


@Kernel
def ugv_accel_obs_kernel(out, obs, S, prm, comp):
    """out (P, 2): reference accelerations from P default UGV observation rows (P, D)."""
    P = obs.shape[0]
    T, a, r_d, kappa = prm[P_T], prm[P_A], prm[P_RD], prm[P_KAPPA]
    for c in numba.prange(_chunks(P)):
        rel, vv, mask = np.empty((S, 2)), np.empty((S, 2)), np.empty(S)
        start, stop = _chunk(c, P)
        for p in range(start, stop):
            out[p, 0], out[p, 1] = ugv_accel_row(obs[p], S, rel, vv, mask, T, a, r_d, kappa, comp)


@Kernel
def uav_rate_obs_kernel(omega, active, obs, J, prm, cpa):
    """omega, active (P,): reference rates from P default UAV observation rows (P, D)."""
    P = obs.shape[0]
    for c in numba.prange(_chunks(P)):
        mu, vv, mask = np.empty((J, 2)), np.empty((J, 2)), np.empty(J)
        start, stop = _chunk(c, P)
        for p in range(start, stop):
            omega[p], active[p] = uav_rate_row(obs[p], J, mu, vv, mask, prm, cpa)


# ---------------------------------------------------------------------- elementwise maps
# The numpy-facing functions of recon_env.core and baselines call these on flattened,
# broadcast inputs (P rows).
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


@jit
def prepare_kernel(out, over, raw, bound, scale):
    """Learner actions: out = clip(raw, -bound, bound) * scale, over (P,) = some entry of the
    row was outside the box; raw, out (P, dim). Returns the first row with a non-finite
    entry, or -1 (then out is complete)."""
    P, dim = raw.shape[0], raw.shape[1]
    for p in range(P):
        flag = False
        for c in range(dim):
            x = raw[p, c]
            if not math.isfinite(x):
                return p
            if abs(x) > bound:
                flag = True
            out[p, c] = min(max(x, -bound), bound) * scale
        over[p] = flag
    return -1


# ---------------------------------------------------------------------- rewards, metrics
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


# Reward weights packed for the kernels (recon_env.hooks): UAVOrbitReward, UGVFlockReward.
UAV_REWARD_PARAMS = ("w_radius", "w_near_miss", "near_miss_radius", "w_collision",
                     "collision_radius", "w_effort")  # fmt: skip
UGV_REWARD_PARAMS = ("w_velocity", "w_distance", "w_collision", "collision_radius")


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


@jit_inline
def clip_row(out, row, low, high):
    """out = clip(row, low, high), cast to out's dtype (an observation row for the APIs)."""
    for c in range(row.shape[0]):
        out[c] = min(max(row[c], low[c]), high[c])


@Kernel
def team_outputs_kernel(
    k, pos, vel, cen, tpos, tvel, tcen, tstamp, in_force, nbr, deg,
    uav_pos, uav_prev_pos, heading, chat, prev_chat, uav_alive, d, uav_omega, prm, flags,
    ugv_ref, uav_ref, uav_active,
    ugv_obs, ugv_low, ugv_high, ugv_ages, uav_obs, uav_low, uav_high,
    ugv_terms, uav_terms, ugv_reward, ugv_w, uav_reward, uav_w,
):  # fmt: skip
    """Everything a step of the APIs needs with the built-in hooks, in one pass: the
    autopilots (:data:`ugv_reference_kernel` when flags[0], the UAV rates and flags), the
    default observations of the groups asked (flags[1] UGV, flags[2] UAV) clipped into their
    boxes and cast (the same rows as :data:`ugv_obs_kernel` / :data:`uav_obs_kernel`), with
    the UGV rows the table ages (B, N, S), the built-in rewards (flags[3] UGV, flags[4] UAV;
    uav_omega is the rate applied over the last step) and, for a group whose observations or
    rewards are computed, its reward terms: ugv_terms (4, B, N) of :func:`ugv_terms1`,
    uav_terms (2, B, M) of :func:`uav_terms1`."""
    B, N, M = pos.shape[0], pos.shape[1], uav_pos.shape[1]
    S, J, G = in_force.shape[2], max(M - 1, 0), deg.shape[0]
    o_age = ugv_offsets(S)[3]
    comp, own_current, cpa = flags[5] != 0, flags[6] != 0, flags[7] != 0
    V, R_c, omega_max = prm[P_V], prm[P_RC], prm[P_OMEGA_MAX]
    for c in numba.prange(_chunks(B)):
        urow, arow = np.empty(ugv_offsets(S)[5]), np.empty(uav_offsets(J)[3])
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
                if flags[2]:
                    uav_row(arow, b, m, uav_pos, uav_prev_pos, cs, chat, prev_chat, uav_alive,
                            d, V, R_c)  # fmt: skip
                    clip_row(uav_obs[b, m], arow, uav_low, uav_high)
                if flags[2] or flags[4]:
                    err, sep = uav_terms1(uav_pos, chat, d, b, m)
                    uav_terms[0, b, m], uav_terms[1, b, m] = err, sep
                    if flags[4]:
                        uav_reward[b, m] = uav_orbit_reward1(err, sep, uav_omega[b, m], uav_w,
                                                             omega_max)  # fmt: skip
            tx, ty = team_mean_velocity(vel, b)
            for i in range(N):
                if flags[0]:
                    ugv_ref[b, i, 0], ugv_ref[b, i, 1] = ugv_accel_state(
                        b, i, gb, k[b], pos, vel, tpos, tvel, tstamp, in_force, deg,
                        own_current, prm, comp,
                    )  # fmt: skip
                if flags[1]:
                    ugv_row(urow, b, i, gb, k[b], pos, vel, cen, tpos, tvel, tcen, tstamp,
                            in_force, deg, own_current)  # fmt: skip
                    for q in range(S):
                        ugv_ages[b, i, q] = np.int64(urow[o_age + q])
                    clip_row(ugv_obs[b, i], urow, ugv_low, ugv_high)
                if not (flags[1] or flags[3]):
                    continue
                ve, de, sep, te = ugv_terms1(pos, vel, nbr, deg, prm[P_RD], b, gb, i, tx, ty)
                ugv_terms[0, b, i], ugv_terms[1, b, i] = ve, de
                ugv_terms[2, b, i], ugv_terms[3, b, i] = sep, te
                if flags[3]:
                    ugv_reward[b, i] = ugv_flock_reward1(ve, de, sep, ugv_w)


@Kernel
def count_nonfinite(x):
    """Number of NaN or inf entries of a flat float array."""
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


# ---------------------------------------------------------------------- graphs
@jit
def neighbour_slots(adj, S):
    """Slot form of (G, N, N) bool adjacency: nbr (G, N, S) int64 (neighbours in increasing
    index, -1 after the last), rev (G, N, S) (the slot of i in nbr[j]), deg (G, N)."""
    G, N = adj.shape[0], adj.shape[1]
    nbr = np.full((G, N, S), -1, dtype=np.int64)
    rev = np.full((G, N, S), -1, dtype=np.int64)
    deg = np.zeros((G, N), dtype=np.int64)
    for g in range(G):
        for i in range(N):
            for j in range(N):
                if adj[g, i, j] and j != i:
                    if deg[g, i] >= S:
                        raise ValueError("a UGV has more neighbours than table slots")
                    nbr[g, i, deg[g, i]] = j
                    deg[g, i] += 1
        for i in range(N):
            for q in range(deg[g, i]):
                j = nbr[g, i, q]
                for r in range(deg[g, j]):
                    if nbr[g, j, r] == i:
                        rev[g, i, q] = r
    return nbr, rev, deg
