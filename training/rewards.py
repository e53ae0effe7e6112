"""Training rewards (reward hooks of :mod:`recon_env.hooks`) with shaping terms."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recon_env.hooks import World, register_reward
from recon_env.observations import uav_layout


@dataclass(frozen=True)
class ShapedUAVReward:
    """UAV reward per step (a reward hook):

        -(w_radius min(|e|, radius_clip) + w_rate |de| / (V T)
          + w_near_miss 1[sep < near_miss_radius] + w_collision 1[sep < collision_radius]
          + w_proximity max(0, 1 - sep / proximity_radius)^2 + w_effort |omega| / omega_max)
        + w_on_orbit 1[|e| < on_orbit_tolerance]

    with e = ||p - c_hat|| - d [m] the radius error, de = ||delta(k)|| - ||delta(k-1)|| its
    change over the last step, sep the distance to the nearest other UAV [m]. With the
    defaults this is :class:`recon_env.hooks.UAVOrbitReward`.
    """

    w_radius: float = 1.0
    radius_clip: float = float("inf")
    w_rate: float = 0.0
    w_on_orbit: float = 0.0
    w_near_miss: float = 1.0
    w_collision: float = 10.0
    w_effort: float = 0.01
    w_proximity: float = 0.0
    proximity_radius: float = 0.2
    near_miss_radius: float = 0.1
    collision_radius: float = 0.02
    on_orbit_tolerance: float = 0.05

    def __call__(self, world: World) -> dict[str, np.ndarray]:
        cfg = world.config
        err = np.abs(world.uav_radius_error())
        obs, lay = world.uav_obs, uav_layout(cfg)
        rho = np.linalg.norm(obs[..., lay["delta"]], axis=-1)
        rho_prev = np.linalg.norm(obs[..., lay["delta_prev"]], axis=-1)
        rate = np.abs(rho - rho_prev) / (cfg.V * cfg.T)
        sep = world.uav_separation()
        effort = np.abs(world.uav_omega) / cfg.omega_max
        r = -(
            self.w_radius * np.minimum(err, self.radius_clip)
            + self.w_rate * rate
            + self.w_near_miss * (sep < self.near_miss_radius)
            + self.w_collision * (sep < self.collision_radius)
            + self.w_proximity * np.maximum(0.0, 1.0 - sep / self.proximity_radius) ** 2
            + self.w_effort * effort
        ) + self.w_on_orbit * (err < self.on_orbit_tolerance)
        return {"uav": r}


register_reward("uav_shaped", ShapedUAVReward)
