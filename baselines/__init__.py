"""Analytic reference controllers of the paper (MODEL.md M4-M7 and M10-M16)."""

from baselines.uav import (
    avoidance,
    collision_imminent,
    tracking_rate,
    uav_reference_from_view,
    uav_reference_rate,
)
from baselines.ugv import ugv_pair_forces, ugv_reference_accel, ugv_reference_from_view

__all__ = [
    "avoidance",
    "collision_imminent",
    "tracking_rate",
    "uav_reference_from_view",
    "uav_reference_rate",
    "ugv_pair_forces",
    "ugv_reference_accel",
    "ugv_reference_from_view",
]
