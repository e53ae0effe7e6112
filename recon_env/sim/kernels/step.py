"""One step of the core: the plants, M8, the TDMA broadcast (M1, M2), F1-F6 and M9.

:func:`step_env` advances environment b from k to k+1, :func:`broadcast_env` runs the
broadcast of its current step; :data:`advance_kernel` runs both in one pass (docs/model.md,
one step, items 3 and 1) and :data:`broadcast_kernel` the broadcast alone (the reset's
k = 0).
The equations are the functions of :mod:`recon_env.sim.kernels.equations`.
"""

from __future__ import annotations

import numba
import numpy as np

from recon_env.sim.kernels.compile import Kernel, graph_index, jit_inline
from recon_env.sim.kernels.equations import (
    age1,
    channel_next1,
    in_force1,
    jammed1,
    packet_lost1,
    tdma_sender,
    tdma_write,
    uav_alive1,
    uav_centroid,
    uav_plant1,
    ugv_alive1,
    ugv_centroid_next,
    ugv_plant1,
)
from recon_env.sim.kernels.params import (
    Actions,
    Centroids,
    Conditions,
    FaultState,
    Graph,
    I,
    P,
    SlotTables,
    StepNext,
    UAVPlant,
    UAVTables,
    UGVState,
    check_structures,
)


@jit_inline
def step_env(b, ugv, slots, graph, uav, faults, act, conf, nxt):
    """M8, the UGV plant, the UAV plant with the actuation latency, the F4/F6 freezes and the
    F2 channel for environment b: the step-(k+1) state into ``nxt`` (:data:`StepNext`).

    ugv (:data:`UGVState`), slots (:data:`SlotTables`), graph (:data:`Graph`), uav
    (:data:`UAVPlant`), faults (:data:`FaultState`): step k; act (:data:`Actions`): the
    actions chosen at k; conf (:data:`Conditions`): the packed configuration of each
    environment (G = B) or of all (G = 1). uav.uav_pending (B, M, W): the rates chosen at
    k-L..k-1 (oldest first, L = the environment's actuation latency <= W, zeros before
    anything was chosen, zeros in the columns L..W-1); the one chosen at k-L is flown over
    [k, k+1]."""
    pos, vel, cen = ugv.ugv_pos, ugv.ugv_vel, ugv.ugv_cen
    pos_n, vel_n, cen_n = nxt.ugv.ugv_pos, nxt.ugv.ugv_vel, nxt.ugv.ugv_cen
    alpha, alpha_n, omega, omega_n = act.alpha, nxt.alpha, act.omega, nxt.omega
    uav_pos, uav_heading, uav_pending = uav.uav_pos, uav.uav_heading, uav.uav_pending
    uav_pos_n, heading_n, pending_n = nxt.uav.uav_pos, nxt.uav.uav_heading, nxt.uav.uav_pending
    env_prm, env_ip = conf.env_prm, conf.env_ip
    N, M = pos.shape[1], uav_pos.shape[1]
    c = graph_index(b, env_prm.shape[0])
    T, am, wm = env_prm[c, P.T], env_prm[c, P.alpha_max], env_prm[c, P.omega_max]
    comp, own_current = env_ip[c, I.delay_compensation] != 0, env_ip[c, I.own_current] != 0
    has_faults = env_ip[c, I.has_faults] != 0
    kb = ugv.k[b]
    for i in range(N):
        ax = min(max(alpha[b, i, 0], -am), am)
        ay = min(max(alpha[b, i, 1], -am), am)
        alpha_n[b, i, 0], alpha_n[b, i, 1] = ax, ay
        if has_faults and not faults.ugv_alive[b, i]:  # F4: a failed UGV stands still
            pos_n[b, i, 0], pos_n[b, i, 1] = pos[b, i, 0], pos[b, i, 1]
            vel_n[b, i, 0] = vel_n[b, i, 1] = 0.0
            cen_n[b, i, 0], cen_n[b, i, 1] = cen[b, i, 0], cen[b, i, 1]
            continue
        cen_n[b, i, 0], cen_n[b, i, 1] = ugv_centroid_next(
            b, i, ugv, slots, graph.deg, T, comp, own_current
        )
        pos_n[b, i, 0], pos_n[b, i, 1], vel_n[b, i, 0], vel_n[b, i, 1] = ugv_plant1(
            pos[b, i, 0], pos[b, i, 1], vel[b, i, 0], vel[b, i, 1], ax, ay, T
        )
    W = uav_pending.shape[2]  # the commands in flight, oldest first, in the first L columns
    L = min(env_ip[c, I.actuation_latency], W)
    for m in range(M):
        w = min(max(omega[b, m], -wm), wm)
        if L > 0:  # fly the command chosen at k-L, shift the others, append the new one
            applied = uav_pending[b, m, 0]
            for j in range(L - 1):
                pending_n[b, m, j] = uav_pending[b, m, j + 1]
            pending_n[b, m, L - 1] = w
        else:
            applied = w
        for j in range(L, W):  # the columns beyond this environment's latency stay 0
            pending_n[b, m, j] = 0.0
        omega_n[b, m] = applied
        if has_faults and not faults.uav_alive[b, m]:  # F6: a lost UAV is frozen where it was
            uav_pos_n[b, m, 0], uav_pos_n[b, m, 1] = uav_pos[b, m, 0], uav_pos[b, m, 1]
            heading_n[b, m] = uav_heading[b, m]
            continue
        x, y, th = uav_plant1(
            uav_pos[b, m, 0], uav_pos[b, m, 1], uav_heading[b, m], applied, env_prm[c, P.V], T
        )
        uav_pos_n[b, m, 0], uav_pos_n[b, m, 1], heading_n[b, m] = x, y, th
    if has_faults:  # F2: the Gilbert-Elliott channel moves to its state of step k+1
        nxt.channel_bad[b] = channel_next1(
            faults.channel_bad[b], faults.fault_key[b], kb + 1, env_prm[c, P.burst_p_enter],
            env_prm[c, P.burst_p_exit],
        )  # fmt: skip
    else:
        nxt.channel_bad[b] = faults.channel_bad[b]


@jit_inline
def broadcast_env(b, ugv, slots, graph, uav_tab, faults, conf, uav_prev_chat, out):
    """The TDMA broadcast of the current step ugv.k[b] in environment b (M1, M2), the faults
    F1-F4 and F6 of the step, the F5 neighbour sets in force, and M9: c_hat and the c_hat(k-1)
    the UAVs see (uav_prev_chat at k > 0) into ``out`` (:data:`Centroids`). The structures as
    for :func:`step_env`; uav_tab: :data:`UAVTables`."""
    in_force, tstamp, deg = slots.in_force, slots.slot_stamp, graph.deg
    env_prm, env_ip = conf.env_prm, conf.env_ip
    N, S = ugv.ugv_pos.shape[1], in_force.shape[2]
    c = graph_index(b, env_prm.shape[0])
    has_faults, comp = env_ip[c, I.has_faults] != 0, env_ip[c, I.delay_compensation] != 0
    forget, forget_after = env_ip[c, I.forget] != 0, env_ip[c, I.forget_after]
    gb = graph_index(b, deg.shape[0])
    kb = ugv.k[b]
    s = tdma_sender(kb, graph.order)
    delivered = True
    if has_faults:  # F1-F4, F6 (docs/faults.md)
        if env_ip[c, I.ugv_failure] >= 0:  # F4
            faults.ugv_alive[b, env_ip[c, I.ugv_failure]] = ugv_alive1(kb, faults.ugv_fail_at[b])
        if env_ip[c, I.uav_lost] >= 0:  # F6
            faults.uav_alive[b, env_ip[c, I.uav_lost]] = uav_alive1(kb, faults.uav_lost_at[b])
        bad = faults.channel_bad[b]  # F2
        p_loss = env_prm[c, P.burst_loss] if bad else env_prm[c, P.packet_loss]
        lost = packet_lost1(faults.fault_key[b], kb, p_loss)  # F1
        if jammed1(s, env_ip[c, I.jammed_ugv]):  # F3
            lost = True
        delivered = not lost and faults.ugv_alive[b, s]  # F4: a failed UGV broadcasts nothing
    if delivered:
        tdma_write(b, s, gb, ugv, slots, uav_tab, graph)
    if forget:  # F5: entries older than forget_after leave the neighbour sets
        for i in range(N):
            for q in range(min(deg[gb, i], S)):
                in_force[b, i, q] = in_force1(age1(kb, tstamp[b, i, 1 + q]), forget_after)
    chat, chat_prev_view = out.chat, out.prev_chat
    chat[b, 0], chat[b, 1] = uav_centroid(
        b, kb, uav_tab, env_prm[c, P.T], comp, forget, forget_after
    )
    if kb == 0:  # M10: at k = 0 the k-1 values are the k = 0 values
        chat_prev_view[b, 0], chat_prev_view[b, 1] = chat[b, 0], chat[b, 1]
    else:
        chat_prev_view[b, 0], chat_prev_view[b, 1] = uav_prev_chat[b, 0], uav_prev_chat[b, 1]


# The kernels over the core's state name their tables as recon_env.sim.kernels.params.TABLES
# does (the core hands them over by these names: recon_env.sim.core.ReconCore.KERNEL_ARGS),
# and build the structures of recon_env.sim.kernels.params.STRUCTURES from them, each field
# from the parameter of its name (check_structures), inside the prange body (numba hands a
# structure to a parallel loop's body only as a value it cannot write through).
@Kernel
def broadcast_kernel(
    envs,
    k, ugv_pos, ugv_vel, ugv_cen, slot_pos, slot_vel, slot_cen, slot_stamp, in_force,
    nbr, rev, deg, order,
    uav_tab_vel, uav_tab_cen, uav_tab_stamp, uav_prev_chat, uav_alive,
    ugv_alive, channel_bad, fault_key, ugv_fail_at, uav_lost_at,
    env_prm, env_ip,
    chat_n, prev_chat_n,
):  # fmt: skip
    """:func:`broadcast_env` in the environments ``envs`` (int64), then the outputs
    c_hat (chat_n) and the c_hat(k-1) the UAVs see (prev_chat_n), (B, 2)."""
    for e in numba.prange(envs.shape[0]):
        broadcast_env(
            envs[e],
            UGVState(k, ugv_pos, ugv_vel, ugv_cen),
            SlotTables(slot_pos, slot_vel, slot_cen, slot_stamp, in_force),
            Graph(nbr, rev, deg, order),
            UAVTables(uav_tab_vel, uav_tab_cen, uav_tab_stamp),
            FaultState(ugv_alive, uav_alive, channel_bad, fault_key, ugv_fail_at, uav_lost_at),
            Conditions(env_prm, env_ip),
            uav_prev_chat,
            Centroids(chat_n, prev_chat_n),
        )


@Kernel
def advance_kernel(
    k, ugv_pos, ugv_vel, ugv_cen, slot_pos, slot_vel, slot_cen, slot_stamp, in_force,
    nbr, rev, deg, order,
    uav_pos, uav_heading, chat, uav_alive,
    uav_tab_vel, uav_tab_cen, uav_tab_stamp,
    uav_pending,
    ugv_alive, channel_bad, fault_key, ugv_fail_at, uav_lost_at,
    env_prm, env_ip,
    alpha, omega,
    k_n, ugv_pos_n, ugv_vel_n, ugv_cen_n, alpha_n, uav_pos_n, uav_heading_n, uav_pending_n,
    omega_n, channel_bad_n, chat_n, prev_chat_n,
):  # fmt: skip
    """One step of every environment, k to k+1: :func:`step_env`, then the broadcast of k+1
    (:func:`broadcast_env`) on the new state (docs/model.md 4, items 3 and 1), in one pass.

    Arguments: the state, the actions alpha (B, N, 2), omega (B, M), then the arrays of step
    k+1 it fills (``*_n``)."""
    for b in numba.prange(ugv_pos.shape[0]):
        slots = SlotTables(slot_pos, slot_vel, slot_cen, slot_stamp, in_force)
        graph = Graph(nbr, rev, deg, order)
        conf = Conditions(env_prm, env_ip)
        ugv_n = UGVState(k_n, ugv_pos_n, ugv_vel_n, ugv_cen_n)
        step_env(
            b,
            UGVState(k, ugv_pos, ugv_vel, ugv_cen),
            slots,
            graph,
            UAVPlant(uav_pos, uav_heading, uav_pending),
            FaultState(ugv_alive, uav_alive, channel_bad, fault_key, ugv_fail_at, uav_lost_at),
            Actions(alpha, omega),
            conf,
            StepNext(ugv_n, UAVPlant(uav_pos_n, uav_heading_n, uav_pending_n), channel_bad_n,
                     alpha_n, omega_n),
        )  # fmt: skip
        k_n[b] = k[b] + 1
        broadcast_env(
            b,
            ugv_n,
            slots,
            graph,
            UAVTables(uav_tab_vel, uav_tab_cen, uav_tab_stamp),
            FaultState(ugv_alive, uav_alive, channel_bad_n, fault_key, ugv_fail_at, uav_lost_at),
            conf,
            chat,
            Centroids(chat_n, prev_chat_n),
        )


check_structures(broadcast_kernel)
check_structures(advance_kernel)


# ---------------------------------------------------------------------- graphs
def neighbour_slots(adj, S):
    """Slot form of (G, N, N) adjacency (nonzero: an edge): nbr (G, N, S) int64 (the
    neighbours j != i in increasing index, -1 after the last), rev (G, N, S) (the slot of i
    in nbr[j], -1 where j does not list i or after the last), deg (G, N) int64. Raises
    ValueError when a UGV has more neighbours than S slots.

    numpy, not a kernel: it runs once per reset, and compiling it cost a fresh process
    more (about 0.6 s, its allocations' callees included) than all its calls save."""
    adj = np.asarray(adj)
    if adj.ndim != 3 or adj.shape[1] != adj.shape[2]:
        raise ValueError(f"neighbour_slots: adj must be (G, N, N), not {adj.shape}")
    G, N = adj.shape[0], adj.shape[1]
    edge = (adj != 0) & ~np.eye(N, dtype=bool)  # (G, N, N): j is a neighbour of i
    deg = edge.sum(axis=2, dtype=np.int64)
    if (deg > S).any():
        raise ValueError("a UGV has more neighbours than table slots")
    nbr = np.full((G, N, S), -1, dtype=np.int64)
    rev = np.full((G, N, S), -1, dtype=np.int64)
    w = min(S, N)
    slot = np.arange(w)
    used = slot < deg[:, :, None]  # (G, N, w): the slots in use
    # the neighbours first, each group in increasing index (a stable sort of "not an edge")
    order = np.argsort(~edge, axis=2, kind="stable")[:, :, :w]
    nbr[:, :, :w] = np.where(used, order, -1)
    # the slot of i in nbr[j]: how many neighbours of j have a lower index than i
    rank = np.cumsum(edge, axis=2, dtype=np.int64) - edge  # (G, N, N): rank[g, j, i]
    g_ix = np.arange(G)[:, None, None]
    i_ix = np.arange(N)[None, :, None]
    j = np.where(used, order, 0)
    listed = used & edge[g_ix, j, i_ix]  # j lists i
    rev[:, :, :w] = np.where(listed, rank[g_ix, j, i_ix], -1)
    return nbr, rev, deg
