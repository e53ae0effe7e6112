"""The policy convention of the package: ``predict(observation) -> (actions, None)``.

The reference controllers (:mod:`recon_env.task.controllers`), the trained networks
(:class:`recon_env.policies.policy_file.MLPPolicy`) and RLlib modules
(:class:`recon_env.envs.rllib.RLlibModulePolicy`) are all :class:`Policy`: SB3's ``predict``
signature over one observation (D,) or a batch (..., D), stateless and deterministic, and
``policy(obs)`` for the actions alone. A subclass writes :meth:`Policy._actions`, or a
wrapper :meth:`Policy._predict` (the safety shield :class:`recon_env.policies.shield.UAVShield`).

A policy also answers for itself what acting in an environment needs (what
``recon-env benchmark`` and the evaluations ask it, instead of asking the policy file and the
observation transforms): the group it acts for (:attr:`Policy.group`), the observation hook
whose rows it acts from (:attr:`Policy.observation_fn`), whether it can act for a group of a
configuration (:meth:`Policy.mismatch`), and, for one batch of episodes, the function from the
(rows, D) API observations to physical actions (:meth:`Policy.actor`). The defaults are those
of a policy acting from the default observation in the units of its ``normalize_actions``;
:class:`recon_env.policies.policy_file.MLPPolicy` answers from its file.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

#: A per-batch actor: (rows, D) API observations -> (rows, dim) physical actions.
Actor = Callable[[np.ndarray], np.ndarray]


def action_scale(config: Any, group: str) -> float:
    """The physical action that 1 in [-1, 1] stands for: ``alpha_max`` [m/s^2] for the UGVs,
    ``omega_max`` [rad/s] for the UAVs."""
    return config.alpha_max if group == "ugv" else config.omega_max


def action_dtype(obs: np.ndarray) -> type[np.floating]:
    """float64 actions for float64 observations (a float64 rollout reproduces
    :func:`recon_env.simulate` exactly), float32 (the action spaces' dtype) otherwise."""
    return np.float64 if obs.dtype == np.float64 else np.float32


def policy_actions(actions: Any, rows: int, dim: int, group: str) -> np.ndarray:
    """(rows, dim) float64 actions from a policy's output for ``rows`` observations.

    Accepted: shape (rows, dim), or of that size (rows,), (rows * dim,) or (rows, 1, dim)
    (rows in C order). Anything else raises ``ValueError`` naming ``group``.
    """
    act = np.asarray(actions, dtype=np.float64)
    if act.shape == (rows, dim):
        return act
    if act.size == rows * dim and act.shape in ((rows,), (rows * dim,), (rows, 1, dim)):
        return act.reshape(rows, dim)
    raise ValueError(
        f"the {group} policy returned actions of shape {act.shape} for {rows} observations; "
        f"expected ({rows}, {dim})"
    )


def predict_actor(obj: Any, scale: float = 1.0) -> Actor:
    """The actor of an object with ``predict(obs)`` (SB3's ``(actions, state)`` or the
    actions alone): its actions, float64, times ``scale`` (the bound for actions in [-1, 1])."""

    def act(obs: np.ndarray) -> np.ndarray:
        out = obj.predict(obs)
        return np.asarray(out[0] if isinstance(out, tuple) else out, dtype=np.float64) * scale

    return act


class Policy:
    """SB3-style ``predict`` over observations (..., D); ``normalize_actions``: actions in
    [-1, 1] (True) or physical units (False)."""

    normalize_actions: bool = False
    #: the group it acts for ("ugv", "uav"; None or "": either)
    group: str | None = None
    #: the observation hook whose rows it acts from (a registered name)
    observation_fn: str = "default"

    # ------------------------------------------------------------------ what it needs
    def mismatch(self, config: Any, group: str, observation_fn: Any = None) -> str | None:
        """None if this policy can act for ``group`` of ``config``, else the reason why not
        (the default: a policy with a :attr:`group` acts for that group only)."""
        own = self.group
        if isinstance(own, str) and own and own != group:
            return f"it is a {own} policy (its .group is {own!r}), not a {group} policy"
        return None

    def acting(self, config: Any, group: str) -> Policy:
        """The policy that acts for ``group`` of ``config``: itself (a policy made of parts,
        one per group, answers with the part that acts)."""
        return self

    def actor(self, config: Any, group: str, seeds: Sequence[int]) -> Actor | None:
        """A fresh actor for one batch of episodes (one per seed of ``seeds``): the function
        from the (rows, D) API observations of ``group`` to physical actions (rad/s, m/s^2),
        float64. None: the group flies its reference controller (the environment's
        autopilot)."""
        return predict_actor(self, action_scale(config, group) if self.normalize_actions else 1.0)

    # ------------------------------------------------------------------ acting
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
