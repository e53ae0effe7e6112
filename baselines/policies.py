"""The analytic controllers acting from the default on-board observation (re-exported).

They live in :mod:`recon_env.task.controllers` (the environments fly their autopilots with them, and
``recon_env`` never imports ``baselines``); this module keeps the public ``baselines`` API
(re-exported by name, ``X as X``; the package's ``__all__`` lists them).
"""

from recon_env.task.controllers import CoreAutopilot as CoreAutopilot
from recon_env.task.controllers import UAVReferencePolicy as UAVReferencePolicy
from recon_env.task.controllers import UGVReferencePolicy as UGVReferencePolicy
from recon_env.task.controllers import uav_action_from_obs as uav_action_from_obs
from recon_env.task.controllers import ugv_action_from_obs as ugv_action_from_obs
from recon_env.task.controllers import ugv_inputs_from_obs as ugv_inputs_from_obs
