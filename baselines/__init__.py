"""Analytic reference controllers of the paper (docs/model.md M4-M7 and M10-M16)."""

from baselines.policies import (
    CoreAutopilot,
    UAVReferencePolicy,
    UGVReferencePolicy,
    uav_action_from_obs,
    ugv_action_from_obs,
    ugv_inputs_from_obs,
)
from baselines.uav import avoidance, collision_imminent, tracking_rate, uav_reference_rate
from baselines.ugv import ugv_pair_forces, ugv_reference_accel

__all__ = [
    "CoreAutopilot",
    "UAVReferencePolicy",
    "UGVReferencePolicy",
    "avoidance",
    "collision_imminent",
    "tracking_rate",
    "uav_action_from_obs",
    "uav_reference_rate",
    "ugv_action_from_obs",
    "ugv_inputs_from_obs",
    "ugv_pair_forces",
    "ugv_reference_accel",
]
