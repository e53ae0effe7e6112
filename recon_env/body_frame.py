"""The UAV body-frame observation (registered observation hook ``"uav_body"``) and the
observation transforms a learned policy can be trained on (:data:`OBS_TRANSFORMS`).

``"uav_body"`` (:class:`UAVBodyFrameObservation`): the same on-board data as the default UAV
observation, turned into the UAV's body frame (axes: heading h and its left normal eta), a
fixed parameter-free transform. The orbit-tracking problem is invariant under rotations of the
world; in the body frame the policy does not have to learn that invariance. Per UAV,
:data:`UAV_BODY_FIELDS`:

- ``radius_error``: ||delta|| - d [m]; ``radius_error_fine``: tanh((||delta|| - d) / 0.1);
- ``radius``: d [m];
- ``bearing``: (u . h, u . eta) with u = -delta / ||delta||, the direction to c_hat (2);
- ``radial_rate``: (||delta|| - ||delta_prev||) / (V T), the radius change per step over the
  largest possible one;
- ``dc``: the c_hat increment in body axes / (V T) (2);
- per other UAV slot: relative position in body axes [m] (2), relative velocity
  (u_j - u_m) in body axes / V (2), its distance [m], and the sensed mask (R_c).

UGV observations are passed through unchanged. Importing :mod:`recon_env` registers the hook.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces

from recon_env.config import ReconConfig
from recon_env.hooks import register_observation
from recon_env.observations import bounds, uav_layout, uav_limits, ugv_limits

UAV_BODY_FIELDS = (
    "radius_error",
    "radius_error_fine",
    "radius",
    "bearing_h",
    "bearing_eta",
    "radial_rate",
    "dc_h",
    "dc_eta",
)
SLOT_WIDTH = 6  # other_pos (2), other_vel (2), distance, mask
FINE_SCALE = 0.1  # m


def uav_body_dim(config: ReconConfig) -> int:
    return len(UAV_BODY_FIELDS) + SLOT_WIDTH * max(config.n_uav - 1, 0)


def uav_body_features(obs: np.ndarray, config: ReconConfig) -> np.ndarray:
    """(..., D_default) default UAV observations -> (..., :func:`uav_body_dim`) features."""
    lay = uav_layout(config)
    obs = np.asarray(obs, dtype=np.float64)
    lead = obs.shape[:-1]
    J = max(config.n_uav - 1, 0)
    g = lambda name: obs[..., lay[name]]  # noqa: E731
    delta, delta_prev, heading, dc = g("delta"), g("delta_prev"), g("heading"), g("dc")
    d = g("radius")[..., 0]
    h = heading
    eta = np.stack((-h[..., 1], h[..., 0]), axis=-1)

    def body(v: np.ndarray) -> np.ndarray:  # (..., [J,] 2) world -> body axes
        hh = h if v.ndim == h.ndim else h[..., None, :]
        ee = eta if v.ndim == eta.ndim else eta[..., None, :]
        return np.stack(((v * hh).sum(-1), (v * ee).sum(-1)), axis=-1)

    rho = np.sqrt((delta * delta).sum(-1))
    rho_prev = np.sqrt((delta_prev * delta_prev).sum(-1))
    safe = np.where(rho > 0.0, rho, 1.0)
    u = np.where((rho > 0.0)[..., None], -delta / safe[..., None], 0.0)
    step = config.V * config.T
    err = rho - d
    own = np.concatenate(
        (
            err[..., None],
            np.tanh(err / FINE_SCALE)[..., None],
            d[..., None],
            body(u),
            ((rho - rho_prev) / step)[..., None],
            body(dc) / step,
        ),
        axis=-1,
    )
    mu = g("other_pos").reshape(*lead, J, 2)
    vel = g("other_vel").reshape(*lead, J, 2)
    mask = g("other_mask")[..., None]
    u_m = config.V * h[..., None, :]
    rel_vel = np.where(mask > 0.5, (vel - u_m) / config.V, 0.0)
    dist = np.sqrt((mu * mu).sum(-1, keepdims=True))
    slots = np.concatenate((body(mu), body(rel_vel), dist, mask), axis=-1)
    return np.concatenate((own, slots.reshape(*lead, J * SLOT_WIDTH)), axis=-1)


def uav_body_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """Finite (low, high) of the body-frame features."""
    b = bounds(config)
    dmax = max(config.d, default=1.0)
    own_hi = np.array([b.pos, 1.0, dmax, 1.0, 1.0, 2.0, b.pos, b.pos])
    own_lo = np.array([-b.pos, -1.0, 0.0, -1.0, -1.0, -2.0, -b.pos, -b.pos])
    R = config.R_c
    slot_hi = np.array([R, R, 2.0, 2.0, R, 1.0])
    slot_lo = np.array([-R, -R, -2.0, -2.0, 0.0, 0.0])
    J = max(config.n_uav - 1, 0)
    return (
        np.concatenate((own_lo, np.tile(slot_lo, J))),
        np.concatenate((own_hi, np.tile(slot_hi, J))),
    )


class UAVBodyFrameObservation:
    """Observation hook: UAVs see :func:`uav_body_features`, UGVs the default observation."""

    def spaces(self, config: ReconConfig) -> dict[str, spaces.Box]:
        ulo, uhi = ugv_limits(config)
        alo, ahi = uav_body_limits(config)
        return {
            "ugv": spaces.Box(ulo, uhi, dtype=np.float64),
            "uav": spaces.Box(alo, ahi, dtype=np.float64),
        }

    def __call__(self, world: Any) -> dict[str, np.ndarray]:
        feats = uav_body_features(world.uav_obs, world.config)
        lo, hi = uav_body_limits(world.config)
        return {"ugv": world.ugv_obs, "uav": np.clip(feats, lo, hi)}


register_observation("uav_body", UAVBodyFrameObservation)

#: Observation transforms a learned policy can be trained on: name -> f(group, obs, config),
#: from the default on-board observation (..., D) of the group to what the policy sees.
OBS_TRANSFORMS: dict[str, Callable[[str, np.ndarray, ReconConfig], np.ndarray]] = {
    "default": lambda group, obs, config: np.asarray(obs, dtype=np.float64),
    "uav_body": lambda group, obs, config: (
        np.clip(uav_body_features(obs, config), *uav_body_limits(config))
        if group == "uav"
        else np.asarray(obs, dtype=np.float64)
    ),
}


def default_obs_dim(group: str, config: ReconConfig) -> int:
    """Width of the default on-board observation of ``group`` ("uav" | "ugv")."""
    limits = uav_limits if group == "uav" else ugv_limits
    return int(limits(config)[0].size)


def observation_limits(
    observation: str, group: str, config: ReconConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The Box (low, high) of what a policy trained on ``observation`` sees for ``group``: the
    hook's space, into which the VecEnv clipped the observations it trained on."""
    if observation == "uav_body" and group == "uav":
        return uav_body_limits(config)
    return (uav_limits if group == "uav" else ugv_limits)(config)


def transformed_obs_dim(observation: str, group: str, config: ReconConfig) -> int:
    """Width of what a policy trained on ``observation`` sees for ``group`` in ``config``."""
    zeros = np.zeros((1, default_obs_dim(group, config)))
    return int(OBS_TRANSFORMS[observation](group, zeros, config).shape[-1])


__all__ = [
    "FINE_SCALE",
    "OBS_TRANSFORMS",
    "SLOT_WIDTH",
    "UAV_BODY_FIELDS",
    "UAVBodyFrameObservation",
    "default_obs_dim",
    "observation_limits",
    "transformed_obs_dim",
    "uav_body_dim",
    "uav_body_features",
    "uav_body_limits",
]
