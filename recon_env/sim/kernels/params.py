"""The configuration and the fused pass's switches packed for the kernels, and the row layouts.

Float parameters ``prm`` and integer flags ``ip`` are packed once per configuration by
:func:`recon_env.sim.core.kernel_params`. The step kernels (:mod:`recon_env.sim.kernels.step`) take
them with a leading axis G (``ReconCore.env_prm`` / ``env_ip``): G = B rows, one per
environment, when the conditions (the latency and the fault models, the only fields they read
that may differ, :data:`recon_env.sim.conditions.CONDITION_FIELDS`) vary inside a batch, else
G = 1; the other kernels take the batch's 1-D vectors (they read none of the conditions).
The fused outputs of a step take the ``O_*`` switches (:data:`N_OUTPUT_FLAGS` int64 values,
set by :class:`recon_env.task.team.BatchedTeam`).
"""

from __future__ import annotations

from recon_env.sim.kernels.compile import jit

# Float parameters of a configuration (prm).
P_T, P_V, P_Q, P_A, P_RD, P_KAPPA, P_ALPHA_MAX, P_OMEGA_MAX = 0, 1, 2, 3, 4, 5, 6, 7
P_RC, P_TAU_H, P_D_SAFE, P_LOSS, P_BURST_LOSS, P_P_ENTER, P_P_EXIT = 8, 9, 10, 11, 12, 13, 14
N_FLOAT_PARAMS = 15
# Integer flags of a configuration (ip).
(
    I_COMP, I_OWN_CURRENT, I_LATENCY, I_CPA, I_FAULTS, I_FAIL_UGV, I_LOST_UAV, I_JAMMED,
    I_FORGET, I_FORGET_AFTER,
) = range(10)  # fmt: skip
N_INT_PARAMS = 10
# Switches of the fused outputs of a step (recon_env.sim.kernels.outputs.team_outputs_kernel):
# what to compute: the UGV autopilot, the UGV / UAV observations, the UGV / UAV built-in
# rewards; O_UAV_BODY: the UAV observations are the body-frame features
# (recon_env.task.body_frame, "uav_body"); O_UAV_SHAPED: the UAV reward is ShapedUAVReward.
O_UGV_AUTOPILOT, O_UGV_OBS, O_UAV_OBS, O_UGV_REWARD, O_UAV_REWARD, O_UAV_BODY, O_UAV_SHAPED = range(
    7
)
N_OUTPUT_FLAGS = 7

# Reward weights packed for the kernels (recon_env.task.hooks): UAVOrbitReward, UGVFlockReward.
UAV_REWARD_PARAMS = ("w_radius", "w_near_miss", "near_miss_radius", "w_collision",
                     "collision_radius", "w_effort")  # fmt: skip
UGV_REWARD_PARAMS = ("w_velocity", "w_distance", "w_collision", "collision_radius")
SHAPED_REWARD_PARAMS = ("w_radius", "radius_clip", "w_rate", "w_on_orbit", "w_near_miss",
                        "w_collision", "w_effort", "w_proximity", "proximity_radius",
                        "near_miss_radius", "collision_radius", "on_orbit_tolerance")  # fmt: skip


# Offsets of the default observations (recon_env.task.observations.UGV_FIELDS / UAV_FIELDS; a test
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


# The body-frame UAV features (recon_env.task.body_frame.UAV_BODY_FIELDS, then SLOT_WIDTH per other
# UAV; a test checks that they agree).
UAV_BODY_OWN, UAV_BODY_SLOT = 8, 6
