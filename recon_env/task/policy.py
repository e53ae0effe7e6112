"""The policy convention of the package: ``predict(observation) -> (actions, None)``.

The reference controllers (:mod:`recon_env.task.controllers`), the trained networks
(:class:`recon_env.policies.policy_file.MLPPolicy`) and RLlib modules
(:class:`recon_env.envs.rllib.RLlibModulePolicy`) are all :class:`Policy`: SB3's ``predict``
signature over one observation (D,) or a batch (..., D), stateless and deterministic, and
``policy(obs)`` for the actions alone. A subclass writes :meth:`Policy._actions`, or a
wrapper :meth:`Policy._predict` (the safety shield :class:`recon_env.policies.shield.UAVShield`).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def action_scale(config: Any, group: str) -> float:
    """The physical action that 1 in [-1, 1] stands for: ``alpha_max`` [m/s^2] for the UGVs,
    ``omega_max`` [rad/s] for the UAVs."""
    return config.alpha_max if group == "ugv" else config.omega_max


def action_dtype(obs: np.ndarray) -> type[np.floating]:
    """float64 actions for float64 observations (a float64 rollout reproduces
    :func:`recon_env.simulate` exactly), float32 (the action spaces' dtype) otherwise."""
    return np.float64 if obs.dtype == np.float64 else np.float32


class Policy:
    """SB3-style ``predict`` over observations (..., D); ``normalize_actions``: actions in
    [-1, 1] (True) or physical units (False)."""

    normalize_actions: bool = False

    def _actions(self, obs: np.ndarray) -> np.ndarray:
        """Actions (..., A) for the observations (..., D) as an array."""
        raise NotImplementedError

    def _predict(self, obs: np.ndarray, *sb3: Any) -> tuple[np.ndarray, Any]:
        """(actions, state) for the observations ``obs``; ``sb3`` is (state, episode_start,
        deterministic), unused here (a wrapper such as :class:`recon_env.policies.shield.UAVShield`
        hands them to the policy it wraps)."""
        return self._actions(obs), None

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Actions for one observation (D,) or a batch (..., D).

        Returns (actions, None), the SB3 convention; ``state``, ``episode_start`` and
        ``deterministic`` are accepted for it and unused (the policy is stateless and
        deterministic; a wrapper returns the wrapped policy's state).
        """
        return self._predict(np.asarray(observation), state, episode_start, deterministic)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.predict(obs)[0]
