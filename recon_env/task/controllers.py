"""The reference controllers acting from the default on-board observation, and the autopilot.

``ugv_action_from_obs`` and ``uav_action_from_obs`` take observations of any leading shape
``(..., D)`` laid out as in :mod:`recon_env.task.observations` and return physical actions; the
environments' autopilots (:class:`CoreAutopilot`, used by :class:`recon_env.task.team.BatchedTeam`
and :func:`recon_env.simulate`) run the same compiled row builders and controllers without
materializing the observations, and the SB3-style policy classes below call the former. A
reference controller never sees more than an agent's on-board observation.

This module is part of ``recon_env`` (the task layer flies its autopilots with it);
:mod:`baselines.policies` re-exports it for the public ``baselines`` API.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from recon_env.sim import kernels as kn
from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore, compensate, kernel_params, ugv_slots
from recon_env.task.observations import uav_layout, ugv_layout
from recon_env.task.policy import Policy, action_dtype, action_scale


def ugv_inputs_from_obs(
    obs: np.ndarray, config: ReconConfig, layout: dict[str, slice] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(nbr_rel_pos, nbr_vel, nbr_mask, own_vel_tilde, vel_now) of M4-M7 from observations,
    the arguments of ``baselines.ugv.ugv_reference_accel`` (for inspection and tests).

    nbr_rel_pos = r^_ij - r^_ii with the M3 compensation when ``delay_compensation`` is on.
    """
    lay = layout or ugv_layout(config)
    obs = np.asarray(obs, dtype=np.float64)
    lead, S = obs.shape[:-1], ugv_slots(config)
    slot = lambda name, w: obs[..., lay[name]].reshape(*lead, S, w)  # noqa: E731
    own_pos, own_vel = obs[..., lay["own_pos"]], obs[..., lay["own_vel"]]
    nbr_pos, nbr_vel = slot("nbr_pos", 2), slot("nbr_vel", 2)
    if config.delay_compensation:
        own_pos = compensate(own_pos, own_vel, obs[..., lay["own_age"]][..., 0], config.T)
        nbr_pos = compensate(nbr_pos, nbr_vel, obs[..., lay["nbr_age"]], config.T)
    mask = obs[..., lay["nbr_mask"]] > 0.5
    return nbr_pos - own_pos[..., None, :], nbr_vel, mask, own_vel, obs[..., lay["vel"]]


def _rows(obs: np.ndarray, dim: int, group: str) -> np.ndarray:
    obs = np.asarray(obs, dtype=np.float64)
    if obs.ndim < 1 or obs.shape[-1] != dim:
        raise ValueError(f"{group} observations must have shape (..., {dim}), got {obs.shape}")
    return np.ascontiguousarray(obs.reshape(-1, dim))


def ugv_action_from_obs(
    obs: np.ndarray, config: ReconConfig, layout: dict[str, slice] | None = None
) -> np.ndarray:
    """Reference UGV acceleration (M3-M7) [m/s^2], shape (..., 2), from (..., D) default
    observations (``layout`` is accepted for compatibility; the default layout is assumed)."""
    S = ugv_slots(config)
    rows = _rows(obs, kn.ugv_offsets(S)[5], "UGV")
    prm, ip = kernel_params(config)
    out = np.empty((rows.shape[0], 2))
    comp = bool(ip[kn.I.delay_compensation])
    scratch = kn.scratch_rows(rows.shape[0], kn.sensed_width(S))
    kn.ugv_accel_obs_kernel(rows.shape[0], out, rows, S, prm, comp, scratch)
    return out.reshape(*np.shape(obs)[:-1], 2)


def uav_action_from_obs(
    obs: np.ndarray, config: ReconConfig, layout: dict[str, slice] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Reference UAV turn rate (M10-M16) [rad/s] and the avoidance flag (M14), shape (...),
    from (..., D) default observations (the default layout is assumed)."""
    J = max(config.n_uav - 1, 0)
    rows = _rows(obs, kn.uav_offsets(J)[3], "UAV")
    prm, ip = kernel_params(config)
    omega, active = np.empty(rows.shape[0]), np.empty(rows.shape[0], dtype=bool)
    scratch = kn.scratch_rows(rows.shape[0], kn.sensed_width(J))
    kn.uav_rate_obs_kernel(rows.shape[0], omega, active, rows, J, prm, bool(ip[kn.I.cpa]), scratch)
    lead = np.shape(obs)[:-1]
    return omega.reshape(lead), active.reshape(lead)


class CoreAutopilot:
    """The reference controllers flying a :class:`recon_env.sim.core.ReconCore` directly.

    The kernels read each agent's on-board data straight from the core's tables with the same
    arithmetic, in the same order, as building its default observation and acting from it
    (:func:`ugv_action_from_obs` / :func:`uav_action_from_obs`), and call the same compiled
    equations; so the actions are bit for bit those of the policies acting from the float64
    observations (tested), without materializing the observations.
    """

    def __init__(self, config: ReconConfig) -> None:
        self.config = config

    def ugv(self, core: ReconCore) -> np.ndarray:
        """(B, N, 2) reference accelerations [m/s^2] (M3-M7)."""
        out = np.empty((core.B, core.N, 2))
        kn.ugv_reference_kernel(core.B, out, *core.kernel_args("ugv_reference"))
        return out

    def uav(self, core: ReconCore) -> tuple[np.ndarray, np.ndarray]:
        """(B, M) reference rates [rad/s] (M10-M16) and (B, M) bool A_m non-empty."""
        omega, active = np.empty((core.B, core.M)), np.empty((core.B, core.M), dtype=bool)
        scratch = kn.scratch_rows(core.B, kn.uav_scratch_width(core.M))
        kn.uav_reference_kernel(core.B, omega, active, *core.kernel_args("uav"), scratch)
        return omega, active


class _ReferencePolicy(Policy):
    """Common part of the reference policies: SB3-style ``predict`` over observations."""

    group: str = ""

    def __init__(self, config: ReconConfig, *, normalize_actions: bool = False) -> None:
        self.config = config
        self.normalize_actions = bool(normalize_actions)
        self.layout = {"ugv": ugv_layout, "uav": uav_layout}[self.group](config)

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
        return action_scale(self.config, self.group)

    def _act(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _actions(self, obs: np.ndarray) -> np.ndarray:
        """Physical actions of :meth:`_act`, in [-1, 1] with ``normalize_actions``; float32
        like the action spaces, or float64 for float64 observations."""
        act = self._act(obs.astype(np.float64))
        if self.normalize_actions:
            act = np.clip(act / self.action_scale, -1.0, 1.0)
        return act.astype(action_dtype(obs))


class UGVReferencePolicy(_ReferencePolicy):
    """The paper's UGV controller (M4-M7) as a policy: observation (..., D) -> (..., 2)."""

    group = "ugv"

    def _act(self, obs: np.ndarray) -> np.ndarray:
        return np.clip(
            ugv_action_from_obs(obs, self.config, self.layout),
            -self.config.alpha_max,
            self.config.alpha_max,
        )


class UAVReferencePolicy(_ReferencePolicy):
    """The paper's UAV controller (M10-M16) as a policy: observation (..., D) -> (..., 1)."""

    group = "uav"

    def _act(self, obs: np.ndarray) -> np.ndarray:
        omega, _ = uav_action_from_obs(obs, self.config, self.layout)
        return omega[..., None]
