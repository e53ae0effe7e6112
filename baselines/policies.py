"""The analytic controllers acting from the default on-board observation (re-exported).

They live in :mod:`recon_env.controllers` (the environments fly their autopilots with them, and
``recon_env`` never imports ``baselines``); this module keeps the public ``baselines`` API.
"""

from recon_env.controllers import (
    CoreAutopilot,
    UAVReferencePolicy,
    UGVReferencePolicy,
    uav_action_from_obs,
    ugv_action_from_obs,
    ugv_inputs_from_obs,
)

__all__ = [
    "CoreAutopilot",
    "UAVReferencePolicy",
    "UGVReferencePolicy",
    "uav_action_from_obs",
    "ugv_action_from_obs",
    "ugv_inputs_from_obs",
]
