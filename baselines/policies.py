"""The analytic controllers acting from the default on-board observation.

``ugv_action_from_obs`` and ``uav_action_from_obs`` take observations of any leading shape
``(..., D)`` laid out as in :mod:`recon_env.observations` and return physical actions. They are
the only route by which the reference controllers act: :func:`recon_env.simulate`, the
environments' autopilots and the SB3-style policy classes below all call them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.uav import uav_reference_rate
from baselines.ugv import ugv_reference_accel
from recon_env.config import ReconConfig
from recon_env.core import compensate
from recon_env.observations import uav_layout, ugv_layout


def ugv_inputs_from_obs(
    obs: np.ndarray, config: ReconConfig, layout: dict[str, slice] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(nbr_rel_pos, nbr_vel, nbr_mask, own_vel_tilde, vel_now) of M4-M7 from observations.

    nbr_rel_pos = r^_ij - r^_ii with the M3 compensation when ``delay_compensation`` is on.
    """
    lay = layout or ugv_layout(config)
    obs = np.asarray(obs, dtype=np.float64)
    lead = obs.shape[:-1]
    slot = lambda name, w: obs[..., lay[name]].reshape(*lead, config.n_ugv - 1, w)  # noqa: E731
    own_pos, own_vel = obs[..., lay["own_pos"]], obs[..., lay["own_vel"]]
    nbr_pos, nbr_vel = slot("nbr_pos", 2), slot("nbr_vel", 2)
    if config.delay_compensation:
        own_pos = compensate(own_pos, own_vel, obs[..., lay["own_age"]][..., 0], config.T)
        nbr_pos = compensate(nbr_pos, nbr_vel, obs[..., lay["nbr_age"]], config.T)
    mask = obs[..., lay["nbr_mask"]] > 0.5
    return nbr_pos - own_pos[..., None, :], nbr_vel, mask, own_vel, obs[..., lay["vel"]]


def ugv_action_from_obs(
    obs: np.ndarray, config: ReconConfig, layout: dict[str, slice] | None = None
) -> np.ndarray:
    """Reference UGV acceleration (M4-M7) [m/s^2], shape (..., 2), from (..., D) observations."""
    return ugv_reference_accel(
        *ugv_inputs_from_obs(obs, config, layout),
        T=config.T,
        a=config.a,
        r_d=config.r_d,
        kappa=config.kappa,
    )


def uav_action_from_obs(
    obs: np.ndarray, config: ReconConfig, layout: dict[str, slice] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Reference UAV turn rate (M10-M16) [rad/s] and the avoidance flag (M14), shape (...)."""
    lay = layout or uav_layout(config)
    obs = np.asarray(obs, dtype=np.float64)
    lead = obs.shape[:-1]
    g = lambda name: obs[..., lay[name]]  # noqa: E731
    heading = g("heading")
    return uav_reference_rate(
        g("delta"),
        g("delta_prev"),
        g("dc"),
        heading[..., 0],
        heading[..., 1],
        g("radius")[..., 0],
        g("other_pos").reshape(*lead, max(config.n_uav - 1, 0), 2),
        g("other_vel").reshape(*lead, max(config.n_uav - 1, 0), 2),
        g("other_mask") > 0.5,
        config,
    )


class _ReferencePolicy:
    """Common part of the reference policies: SB3-style ``predict`` over observations."""

    group: str = ""

    def __init__(self, config: ReconConfig, *, normalize_actions: bool = False) -> None:
        self.config = config
        self.normalize_actions = bool(normalize_actions)

    @classmethod
    def from_env(cls, env: Any) -> _ReferencePolicy:
        """Build the policy for an environment of this package (ParallelEnv, AEC or VecEnv)."""
        base = getattr(env, "unwrapped", env)
        config = getattr(base, "config", None)
        if not isinstance(config, ReconConfig):
            raise TypeError(f"{cls.__name__}.from_env: {type(env).__name__} has no ReconConfig")
        return cls(config, normalize_actions=getattr(base, "normalize_actions", False))

    @property
    def action_scale(self) -> float:
        raise NotImplementedError

    def _act(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.predict(obs)[0]

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Actions for one observation (D,) or a batch (..., D).

        Returns (actions, None), the SB3 convention; the policy is stateless and deterministic.
        Actions are float32 like the action spaces, or float64 for float64 observations (so a
        float64 rollout reproduces :func:`recon_env.simulate` exactly).
        """
        obs = np.asarray(observation)
        dtype = np.float64 if obs.dtype == np.float64 else np.float32
        act = self._act(obs.astype(np.float64))
        if self.normalize_actions:
            act = np.clip(act / self.action_scale, -1.0, 1.0)
        return act.astype(dtype), None


class UGVReferencePolicy(_ReferencePolicy):
    """The paper's UGV controller (M4-M7) as a policy: observation (..., D) -> (..., 2)."""

    group = "ugv"

    def __init__(self, config: ReconConfig, *, normalize_actions: bool = False) -> None:
        super().__init__(config, normalize_actions=normalize_actions)
        self.layout = ugv_layout(config)

    @property
    def action_scale(self) -> float:
        return self.config.alpha_max

    def _act(self, obs: np.ndarray) -> np.ndarray:
        return np.clip(
            ugv_action_from_obs(obs, self.config, self.layout),
            -self.config.alpha_max,
            self.config.alpha_max,
        )


class UAVReferencePolicy(_ReferencePolicy):
    """The paper's UAV controller (M10-M16) as a policy: observation (..., D) -> (..., 1)."""

    group = "uav"

    def __init__(self, config: ReconConfig, *, normalize_actions: bool = False) -> None:
        super().__init__(config, normalize_actions=normalize_actions)
        self.layout = uav_layout(config)

    @property
    def action_scale(self) -> float:
        return self.config.omega_max

    def _act(self, obs: np.ndarray) -> np.ndarray:
        omega, _ = uav_action_from_obs(obs, self.config, self.layout)
        return omega[..., None]
