"""The policy convention of the package: ``predict(observation) -> (actions, None)``.

The reference controllers (:mod:`recon_env.controllers`), the trained networks
(:class:`recon_env.policy_file.MLPPolicy`) and RLlib modules
(:class:`recon_env.rllib.RLlibModulePolicy`) are all :class:`Policy`: SB3's ``predict``
signature over one observation (D,) or a batch (..., D), stateless and deterministic, and
``policy(obs)`` for the actions alone. A subclass writes :meth:`Policy._actions`.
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

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Actions for one observation (D,) or a batch (..., D).

        Returns (actions, None), the SB3 convention; ``state``, ``episode_start`` and
        ``deterministic`` are accepted for it and unused (the policy is stateless and
        deterministic).
        """
        return self._actions(np.asarray(observation)), None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.predict(obs)[0]
