"""Training rewards (reward hooks of :mod:`recon_env.task.hooks`) with shaping terms.

:class:`ShapedUAVReward` (registered reward ``"uav_shaped"``) lives in :mod:`recon_env.task.hooks`
beside the built-in rewards, so that the fused compiled pass of a step computes it; it is
re-exported here for the training configurations and scripts that import it from here.
"""

from __future__ import annotations

from recon_env.task.hooks import ShapedUAVReward

__all__ = ["ShapedUAVReward"]
