"""Ray RLlib adapter: the ParallelEnv as an RLlib ``MultiAgentEnv``, and RLlib modules as
policies with the reference policies' ``predict`` interface.

RLlib ships ``ParallelPettingZooEnv``; this thin wrapper is used instead because that one
keeps ``agents`` at its initial list (a failed UGV or lost UAV of docs/faults.md would stay
listed), calls ``render`` with an argument our API does not take, and hides the per-agent
spaces behind one Dict. Requires the optional extra ``rllib`` (``pip install
'recon-env[rllib]'``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    from ray.rllib.env.multi_agent_env import MultiAgentEnv
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "recon_env.envs.rllib needs Ray RLlib: pip install 'recon-env[rllib]' "
        "(ray[rllib] is pinned in constraints.txt)"
    ) from exc

from recon_env.envs.environment import ReconParallelEnv
from recon_env.task.policy import Policy

RLLIB_ENV_NAME = "recon_env_multiagent"


def group_of(agent_id: str) -> str:
    """Policy id of an agent: its group, ``"ugv"`` or ``"uav"`` (docs/model.md)."""
    return agent_id.split("_", 1)[0]


def policy_mapping_fn(agent_id: str, episode: Any = None, **kwargs: Any) -> str:
    """RLlib policy mapping: one policy per group."""
    return group_of(agent_id)


class ReconMultiAgentEnv(MultiAgentEnv):
    """:class:`recon_env.ReconParallelEnv` as an RLlib ``MultiAgentEnv``.

    ``env_config`` holds the keyword arguments of ReconParallelEnv, as for every entry point:
    ``config``, ``learners``, ``options``, ``render_mode``, :class:`recon_env.task.team.TaskOptions`
    fields and :class:`recon_env.ReconConfig` fields (unknown names raise ``TypeError``
    listing the valid ones). Actions are normalized to [-1, 1] unless it says
    ``normalize_actions=False`` (``recon_env/Recon-v1``'s default).
    """

    def __init__(self, env_config: dict | None = None) -> None:
        self.par_env = ReconParallelEnv(**dict(env_config or {}))
        self.possible_agents = list(self.par_env.possible_agents)
        self.agents = list(self.possible_agents)
        self.observation_spaces = {
            a: self.par_env.observation_space(a) for a in self.possible_agents
        }
        self.action_spaces = {a: self.par_env.action_space(a) for a in self.possible_agents}
        super().__init__()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, infos = self.par_env.reset(seed=seed, options=options)
        self.agents = list(self.par_env.agents)
        return obs, infos

    def step(self, action_dict: dict[str, np.ndarray]):
        obs, rewards, terms, truncs, infos = self.par_env.step(action_dict)
        self.agents = list(self.par_env.agents)
        terms = dict(terms)
        truncs = dict(truncs)
        over = not self.par_env.agents
        terms["__all__"] = over and any(terms.values()) and not any(truncs.values())
        truncs["__all__"] = over and not terms["__all__"]
        return obs, rewards, terms, truncs, infos

    def render(self) -> np.ndarray | None:
        return self.par_env.render()

    def close(self) -> None:
        self.par_env.close()


def register(name: str = RLLIB_ENV_NAME) -> str:
    """Register the environment with Ray's registry under ``name``; returns the name."""
    from ray.tune.registry import register_env

    register_env(name, lambda env_config: ReconMultiAgentEnv(env_config))
    return name


class RLlibModulePolicy(Policy):
    """A trained RLlib module as a policy: ``predict(obs) -> (actions, None)``, deterministic
    (the mean of the diagonal Gaussian), actions in [-1, 1] like ``normalize_actions=True``."""

    normalize_actions = True

    def __init__(self, module: Any) -> None:
        self.module = module

    def _actions(self, observation: np.ndarray) -> np.ndarray:
        import torch

        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = torch.from_numpy(obs[None] if single else obs.reshape(-1, obs.shape[-1]))
        with torch.no_grad():
            out = self.module.forward_inference({"obs": batch})
        dist = out["action_dist_inputs"].numpy()
        mean = dist[..., : dist.shape[-1] // 2]  # TorchDiagGaussian: [mean, log_std]
        act = np.clip(mean, -1.0, 1.0).astype(np.float32)
        return act[0] if single else act.reshape(*obs.shape[:-1], -1)
