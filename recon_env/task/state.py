"""The global state for centralized critics, batched.

:func:`global_state` is :meth:`recon_env.envs.environment.ReconParallelEnv.state` for every
environment of a :class:`recon_env.sim.core.ReconCore` at once (the ParallelEnv's is row 0 of a
batch of one, bit for bit); its Box is :func:`recon_env.envs.environment.state_space`.
"""

from __future__ import annotations

import numpy as np

from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore


def state_dim(config: ReconConfig) -> int:
    """Length of the global state: 6 N + 4 M + 3."""
    return 6 * config.n_ugv + 4 * config.n_uav + 3


def state_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 of the global state (the ParallelEnv's ``state_space``)."""
    from recon_env.envs.environment import state_space

    box = state_space(config)
    return box.low, box.high


def global_state(
    core: ReconCore,
    config: ReconConfig,
    limits: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """(B, 6 N + 4 M + 3) float32: per environment the UGV positions, velocities and centroid
    estimates (N x 2 each), the UAV positions (M x 2), cos/sin headings (M x 2), c_hat (2)
    and k / episode_steps, clipped into ``limits`` (default :func:`state_limits`)."""
    if not core._ready:
        raise RuntimeError("reset the core before reading the global state")
    B = core.B
    th = core.uav_heading
    s = np.concatenate(
        [
            core.ugv_pos.reshape(B, -1),
            core.ugv_vel.reshape(B, -1),
            core.ugv_cen.reshape(B, -1),
            core.uav_pos.reshape(B, -1),
            np.stack((np.cos(th), np.sin(th)), axis=-1).reshape(B, -1),
            core.chat.reshape(B, -1),
            (np.asarray(core.k, dtype=np.float64) / config.episode_steps)[:, None],
        ],
        axis=1,
    )
    low, high = state_limits(config) if limits is None else limits
    return np.clip(s, low, high).astype(np.float32)


__all__ = ["global_state", "state_dim", "state_limits"]
