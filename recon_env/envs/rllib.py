"""Ray RLlib adapter: the batched team as RLlib's vectorized multi-agent env
(:class:`ReconVectorEnv`, which :class:`recon_env.envs.rllib_runner.ReconEnvRunner` steps
with arrays: what ``training.rllib_train`` trains on, docs/ray.md), the ParallelEnv as an
RLlib ``MultiAgentEnv`` (:class:`ReconMultiAgentEnv`, for RLlib's stock runners), and RLlib
modules as policies with the reference policies' ``predict`` interface.

RLlib ships ``ParallelPettingZooEnv``; this thin wrapper is used instead because that one
keeps ``agents`` at its initial list (a failed UGV or lost UAV of docs/faults.md would stay
listed), calls ``render`` with an argument our API does not take, and hides the per-agent
spaces behind one Dict. Requires the optional extra ``rllib`` (``pip install
'recon-env[rllib]'``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

try:
    from ray.rllib.env.multi_agent_env import MultiAgentEnv
    from ray.rllib.env.vector.vector_multi_agent_env import VectorMultiAgentEnv
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "recon_env.envs.rllib needs Ray RLlib: pip install 'recon-env[rllib]' "
        "(ray[rllib] is pinned in constraints.txt)"
    ) from exc

from recon_env.envs.environment import ReconParallelEnv
from recon_env.envs.rllib_config import batched_env_config
from recon_env.policies.policy_file import reference_action, residual_action
from recon_env.task.episode import Episodes
from recon_env.task.policy import Policy
from recon_env.task.team import ACTION_DIM, BatchedTeam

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


# ====================================================================== the batched env
# A VectorMultiAgentEnv over one BatchedTeam of B environments, stepped with arrays by
# recon_env.envs.rllib_runner.ReconEnvRunner, or through RLlib's per-environment dict API.


class ReconVectorEnv(VectorMultiAgentEnv):
    """B environments of one :class:`recon_env.task.team.BatchedTeam` as RLlib's
    ``VectorMultiAgentEnv``: per-agent spaces (``single_observation_spaces``), and arrays
    per group through :meth:`reset_arrays` / :meth:`step_arrays` (what
    :class:`recon_env.envs.rllib_runner.ReconEnvRunner` drives); :meth:`reset` / :meth:`step`
    give the per-environment dicts of RLlib's vector API (same-step auto-reset: the final
    observation of an ended environment is in its infos under ``"final_observation"``).

    The episode rules are the task layer's (:class:`recon_env.task.episode.Episodes`, with
    ``mask_inactive``): seeding, auto-reset, ``terminated``/``truncated``, the terminal
    observations and the agents' own ends. With ``ugv_failure`` / ``uav_lost`` an agent whose
    vehicle went down ends its episode (terminated) at that step and acts again with its
    environment's next episode; the dict API then lists only the agents acting (and, at the
    step it ends, the agent that left), and asks no action of the others.

    Observations are normalized with the fixed ``obs_norm`` statistics (clipped to
    +-clip), as a policy file with ``obs_norm`` normalizes them; actions are the network's
    outputs clipped to [-1, 1], made residual around the analytic controller for the groups
    in ``residual`` (:func:`recon_env.policies.policy_file.residual_action`, the policy files'
    rule).
    """

    def __init__(self, env_config: Any = None, num_envs: int = 1, worker_index: int = 0):
        super().__init__()
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"ReconVectorEnv: num_envs must be an int >= 1, got {num_envs!r}")
        self.spec_ = batched_env_config(env_config)
        self.config = self.spec_["config"]
        self.learners = self.spec_["learners"]
        self.num_envs = num_envs
        self.worker_index = int(worker_index or 0)
        self.episodes = Episodes(
            BatchedTeam(
                self.config, num_envs, learners=self.learners, options=self.spec_["options"]
            ),
            mask_inactive=True,
        )
        self.team = self.episodes.team
        self.names = {g: self.team.names[g] for g in self.learners}
        self.possible_agents = [a for g in self.learners for a in self.names[g]]
        self._norm = {}
        for g, st in self.spec_["obs_norm"].items():
            eps, clip = float(st.get("epsilon", 1e-8)), float(st.get("clip", 10.0))
            mean = np.asarray(st["mean"], dtype=np.float32)
            inv = (1.0 / np.sqrt(np.asarray(st["var"], dtype=np.float64) + eps)).astype(np.float32)
            self._norm[g] = (mean, inv, clip)
        boxes = {}
        for g in self.learners:
            box = self.team.observation_space(g)
            if g in self._norm:
                clip = self._norm[g][2]
                box = spaces.Box(-clip, clip, box.shape, np.float32)
            boxes[g] = box
        self.group_observation_spaces = boxes
        self.group_action_spaces = {g: self.team.action_space(g) for g in self.learners}
        self.single_observation_spaces = {a: boxes[g] for g in self.learners for a in self.names[g]}
        self.single_action_spaces = {
            a: self.group_action_spaces[g] for g in self.learners for a in self.names[g]
        }
        self.single_observation_space = spaces.Dict(self.single_observation_spaces)
        self.single_action_space = spaces.Dict(self.single_action_spaces)
        self.observation_space = self.single_observation_space
        self.action_space = self.single_action_space
        self._bound = {"ugv": self.config.alpha_max, "uav": self.config.omega_max}
        self._obs: dict[str, np.ndarray] = {}

    # ---------------------------------------------------------------- the task layer's episodes
    def reset_arrays(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Reset every environment; environment b of runner w draws from
        ``default_rng([seed, w, b])`` (``seed`` default: env_config's). Returns the
        normalized observations {group: (B, n, D) float32}."""
        seed = self.spec_["seed"] if seed is None else int(seed)
        w = self.worker_index
        self.episodes.set_rngs([np.random.default_rng([seed, w, b]) for b in range(self.num_envs)])
        self.episodes.reset()
        self._raw = self.team.api_observations()
        self._obs = self._normalize(self._raw)
        return self._obs

    def step_arrays(self, actions: dict[str, np.ndarray]) -> dict[str, Any]:
        """One step of all B environments from the networks' outputs {group: (B, n, dim)}
        (clipped to [-1, 1], residual where configured; NaN or inf raise ``ValueError``
        naming the agent before anything changes). Environments whose episode ended
        (truncated at ``episode_steps`` or terminated on a collision) are reset in the same
        step. Returns a dict: ``obs`` {group: (B, n, D)} after the resets, ``reward``
        {group: (B, n) float32, divided by reward_scale}, ``raw_reward`` {group: (B, n)
        float64}, ``terminated`` and ``truncated`` (B,) bool, ``final_obs`` {group: (B, n, D)}
        before the resets (the observations the ended episodes end on), ``acting`` {group:
        (B, n) bool} the agents whose transition this step is, ``alive`` {group: (B, n) bool}
        those whose vehicle runs after it, before the resets (both None without
        ``ugv_failure`` / ``uav_lost``: every agent). An agent whose vehicle failed or was lost ends
        its episode (terminated) at that step; its later actions are ignored and its rewards are
        0 until its environment is reset (the task layer's acting agents)."""
        team = self.team
        if not self._obs:
            raise RuntimeError("ReconVectorEnv: call reset() before step()")
        checked = team.check_actions(actions)
        env_actions = {}
        for g in self.learners:
            a = checked[g]
            for where in np.argwhere(~np.isfinite(a).all(axis=-1))[:1]:
                raise ValueError(
                    f"ReconVectorEnv: non-finite action {a[tuple(where)].tolist()} for agent "
                    f"{self.names[g][where[1]]!r} of environment {where[0]}"
                )
            a = np.clip(a, -1.0, 1.0)
            res = self.spec_["residual"].get(g)
            if res is not None:
                ref = reference_action(g, self._raw[g], self.config) / self._bound[g]
                a = residual_action(ref, a, res)
            env_actions[g] = a
        acting = self.episodes.acting if self.episodes.faults else None  # replaced, not written
        step = self.episodes.step(env_actions, checked=True, auto_reset=True)
        scale = self.spec_["reward_scale"]
        raw = step.observations
        obs = self._normalize(raw)
        final = step.terminal_observations
        self._raw, self._obs = raw, obs
        return {
            "obs": obs,
            "reward": {
                g: (r / scale.get(g, 1.0)).astype(np.float32) for g, r in step.rewards.items()
            },
            "raw_reward": step.rewards,
            "terminated": step.terminated,
            "truncated": step.truncated,
            "final_obs": obs if final is None else self._normalize(final),
            "acting": acting,
            "alive": step.alive,
        }

    # ---------------------------------------------------------------- helpers
    def _normalize(self, raw: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = {}
        for g in self.learners:
            if g in self._norm:
                mean, inv, clip = self._norm[g]
                out[g] = np.clip((raw[g] - mean) * inv, -clip, clip).astype(np.float32)
            else:
                out[g] = raw[g]
        return out

    # ---------------------------------------------------------------- RLlib's vector API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs = self.reset_arrays(seed)
        return self._dicts(obs, self._acting()), [{} for _ in range(self.num_envs)]

    def step(self, actions: list[dict[str, np.ndarray]]):
        if len(actions) != self.num_envs:
            raise ValueError(
                f"ReconVectorEnv.step: {len(actions)} action dicts for {self.num_envs}"
            )
        acting = self._acting()
        arrays = {}
        for g in self.learners:
            zero = np.zeros(ACTION_DIM[g], np.float32)
            rows = []
            for b, d in enumerate(actions):
                row = []
                for i, a in enumerate(self.names[g]):
                    if a in d:
                        row.append(np.asarray(d[a], np.float32))
                    elif acting is None or acting[g][b, i]:
                        raise ValueError(f"ReconVectorEnv.step: no action for agent {a!r}")
                    else:  # an agent that is not acting: no action needed (ignored)
                        row.append(zero)
                rows.append(np.stack(row))
            arrays[g] = np.stack(rows)
        out = self.step_arrays(arrays)
        ends = self.episodes.agent_ends(out["terminated"], out["truncated"], out["alive"])
        now = self._acting()
        if now is not None:  # an agent that just ended gets its last observation, as RLlib's
            done = (out["terminated"] | out["truncated"])[:, None]
            now = {g: np.where(done, now[g], acting[g]) for g in now}
        obs = self._dicts(out["obs"], now)
        rewards = self._dicts(out["reward"], acting)
        term = self._dicts({g: e[0] for g, e in ends.items()}, acting)
        trunc = self._dicts({g: e[1] for g, e in ends.items()}, acting)
        final = self._dicts(out["final_obs"], acting)
        terms, truncs, infos = [], [], []
        for b in range(self.num_envs):
            t, u = bool(out["terminated"][b]), bool(out["truncated"][b])
            terms.append({**{a: bool(v) for a, v in term[b].items()}, "__all__": t})
            truncs.append({**{a: bool(v) for a, v in trunc[b].items()}, "__all__": u})
            infos.append({"final_observation": final[b]} if t or u else {})
        return obs, rewards, terms, truncs, infos

    def _acting(self) -> dict[str, np.ndarray] | None:
        """{group: (B, n) bool} the agents acting now (None without faults: every agent)."""
        return self.episodes.mask() if self.episodes.faults else None

    def _dicts(
        self, arrays: dict[str, np.ndarray], acting: dict[str, np.ndarray] | None = None
    ) -> list[dict[str, Any]]:
        """Per environment {agent: its row} of the agents in ``acting`` (None: every one)."""
        return [
            {
                a: arrays[g][b, i]
                for g in self.learners
                for i, a in enumerate(self.names[g])
                if acting is None or acting[g][b, i]
            }
            for b in range(self.num_envs)
        ]
