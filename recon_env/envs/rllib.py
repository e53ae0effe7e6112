"""Ray RLlib adapter: the batched team as RLlib's vectorized multi-agent env with an env
runner of its own (:class:`ReconVectorEnv`, :class:`ReconEnvRunner`: what
``training.rllib_train`` trains on, docs/ray.md), the ParallelEnv as an RLlib
``MultiAgentEnv`` (:class:`ReconMultiAgentEnv`, for RLlib's stock runners), and RLlib modules
as policies with the reference policies' ``predict`` interface.

RLlib ships ``ParallelPettingZooEnv``; this thin wrapper is used instead because that one
keeps ``agents`` at its initial list (a failed UGV or lost UAV of docs/faults.md would stay
listed), calls ``render`` with an argument our API does not take, and hides the per-agent
spaces behind one Dict. Requires the optional extra ``rllib`` (``pip install
'recon-env[rllib]'``).
"""

from __future__ import annotations

import json
import os
import time
from typing import Any

import numpy as np

try:
    from ray.rllib.env.multi_agent_env import MultiAgentEnv
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
    from ray.rllib.env.vector.vector_multi_agent_env import VectorMultiAgentEnv
    from ray.rllib.utils.metrics import (
        NUM_AGENT_STEPS_SAMPLED,
        NUM_AGENT_STEPS_SAMPLED_LIFETIME,
        NUM_ENV_STEPS_SAMPLED,
        NUM_ENV_STEPS_SAMPLED_LIFETIME,
        NUM_EPISODES,
        NUM_EPISODES_LIFETIME,
        NUM_MODULE_STEPS_SAMPLED,
        NUM_MODULE_STEPS_SAMPLED_LIFETIME,
    )
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "recon_env.envs.rllib needs Ray RLlib: pip install 'recon-env[rllib]' "
        "(ray[rllib] is pinned in constraints.txt)"
    ) from exc

from recon_env.envs.environment import ReconParallelEnv
from recon_env.task.policy import Policy
from recon_env.task.team import ACTION_DIM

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


# ====================================================================== the batched runner
# RLlib on the batched core: a VectorMultiAgentEnv over one BatchedTeam of B environments and
# an EnvRunner that steps it with arrays (one forward pass per group and step for all B x n
# agents), handing the learner one SingleAgentEpisode per agent and episode chunk. The
# per-agent dicts of RLlib's MultiAgentEnvRunner (a MultiAgentEpisode step per environment)
# cost more than the simulation itself (docs/ray.md); here nothing per agent runs per step.

#: env_config keys of the batched runner (besides ReconParallelEnv's, which it does not take)
BATCHED_KEYS = (
    "config",  # a ReconConfig (default: the paper preset)
    "learners",  # groups acting through the policies, default both
    "options",  # a TaskOptions (observation and reward hooks); normalize_actions stays True
    "seed",  # base seed: environment b of runner w draws from default_rng([seed, w, b])
    "residual",  # {group: {"reference": "analytic", "scale": s, "mode": "add" | "gain"}}
    "obs_norm",  # {group: {"mean", "var", "clip", "epsilon"}}: fixed, as policy files hold it
    "reward_scale",  # {group: float > 0}: rewards are divided by it for the learner
    "ledger",  # None or a folder: every batch handed out is recorded there (a JSON line)
    "num_threads",  # None or the simulator's kernel threads in each runner (recon_env.sim.threads)
)


def batched_env_config(env_config: Any) -> dict[str, Any]:
    """The checked env_config of :class:`ReconVectorEnv` (keys :data:`BATCHED_KEYS`);
    ``ValueError``/``TypeError`` naming the key otherwise."""
    import math

    from recon_env.sim.config import ReconConfig
    from recon_env.task.team import TaskOptions, check_learners

    cfg = dict(env_config or {})
    unknown = sorted(set(cfg) - set(BATCHED_KEYS))
    if unknown:
        raise TypeError(
            f"ReconVectorEnv env_config: unknown key(s) {', '.join(map(repr, unknown))}; "
            f"valid: {', '.join(BATCHED_KEYS)}"
        )
    config = cfg.get("config") or ReconConfig.paper()
    if not isinstance(config, ReconConfig):
        raise TypeError(f"env_config['config']: a ReconConfig, got {type(config).__name__}")
    learners = check_learners(cfg.get("learners") or ("ugv", "uav"))
    options = cfg.get("options") or TaskOptions()
    if not isinstance(options, TaskOptions):
        raise TypeError(f"env_config['options']: a TaskOptions, got {type(options).__name__}")
    if not options.normalize_actions or options.observation_dtype != np.float32:
        raise ValueError(
            "env_config['options']: normalize_actions must be True and observation_dtype "
            "float32 (the RLlib action spaces are [-1, 1])"
        )
    seed = cfg.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"env_config['seed']: an int >= 0, got {seed!r}")
    residual = dict(cfg.get("residual") or {})
    for g, res in residual.items():
        if g not in learners:
            raise ValueError(f"env_config['residual']: {g!r} is not a learner ({learners})")
        scale = res.get("scale") if isinstance(res, dict) else None
        if (
            not isinstance(res, dict)
            or res.get("reference") != "analytic"
            or res.get("mode", "add") not in ("add", "gain")
            or isinstance(scale, bool)
            or not isinstance(scale, int | float)
            or not (math.isfinite(scale) and scale > 0)
        ):
            raise ValueError(
                f"env_config['residual'][{g!r}]: {{'reference': 'analytic', 'scale': s > 0, "
                f"'mode': 'add' | 'gain'}}, got {res!r}"
            )
    norm = dict(cfg.get("obs_norm") or {})
    for g, st in norm.items():
        if g not in learners or not isinstance(st, dict) or not {"mean", "var"} <= set(st):
            raise ValueError(
                f"env_config['obs_norm'][{g!r}]: a learner's {{'mean', 'var'}}, got {st!r}"
            )
        for key in ("mean", "var"):
            arr = np.asarray(st[key], dtype=np.float64)
            if not np.all(np.isfinite(arr)) or (key == "var" and np.any(arr < 0)):
                raise ValueError(f"env_config['obs_norm'][{g!r}][{key!r}]: finite (var >= 0)")
    scales = dict(cfg.get("reward_scale") or {})
    for g, s in scales.items():
        if (
            g not in learners
            or isinstance(s, bool)
            or not isinstance(s, int | float)
            or not (math.isfinite(s) and s > 0)
        ):
            raise ValueError(f"env_config['reward_scale'][{g!r}]: a finite number > 0, got {s!r}")
    ledger = cfg.get("ledger")
    if ledger is not None and (
        not isinstance(ledger, str | os.PathLike) or not os.path.isdir(ledger)
    ):
        raise ValueError(f"env_config['ledger']: None or an existing folder, got {ledger!r}")
    threads = cfg.get("num_threads")
    if threads is not None and (
        isinstance(threads, bool) or not isinstance(threads, int | np.integer) or threads < 1
    ):
        raise ValueError(f"env_config['num_threads']: None or an int >= 1, got {threads!r}")
    return {
        "num_threads": None if threads is None else int(threads),
        "config": config,
        "learners": learners,
        "options": options,
        "seed": int(seed),
        "residual": residual,
        "obs_norm": norm,
        "reward_scale": scales,
        "ledger": None if ledger is None else os.fspath(ledger),
    }


class ReconVectorEnv(VectorMultiAgentEnv):
    """B environments of one :class:`recon_env.task.team.BatchedTeam` as RLlib's
    ``VectorMultiAgentEnv``: per-agent spaces (``single_observation_spaces``), and arrays
    per group through :meth:`reset_arrays` / :meth:`step_arrays` (what
    :class:`ReconEnvRunner` drives); :meth:`reset` / :meth:`step` give the per-environment
    dicts of RLlib's vector API (same-step auto-reset: the final observation of an ended
    environment is in its infos under ``"final_observation"``).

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
        from gymnasium import spaces

        from recon_env.task.episode import Episodes
        from recon_env.task.team import BatchedTeam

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
                from recon_env.policies.policy_file import reference_action, residual_action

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


class ReconEnvRunner(MultiAgentEnvRunner):
    """An RLlib env runner on :class:`ReconVectorEnv`: ``num_envs_per_env_runner``
    environments of one batched team, stepped with arrays.

    Use it with ``config.env_runners(env_runner_cls=ReconEnvRunner)`` and
    ``config.environment(env_config=...)`` holding :data:`BATCHED_KEYS` (the env name is not
    used). Each :meth:`sample` runs ``rollout_fragment_length`` steps of every environment,
    one forward pass per group and step for all its agents (the group's module of the
    MultiRLModule, RLlib's exploration distribution), and returns one
    ``SingleAgentEpisode`` per agent and episode chunk (``agent_id``, ``module_id`` = its
    group), with the action log-probabilities and distribution inputs the PPO loss reads.
    The env-to-module and module-to-env connector pipelines are not run (observations are
    normalized by the env, actions clipped there). Metrics: RLlib's sampled env, agent and
    module steps, and per ended episode its length and returns (of the raw rewards, before
    ``reward_scale``), summed over agents and per module.

    With ``num_threads`` in env_config the runner sets the simulator's kernel threads
    (:func:`recon_env.sim.threads.set_num_threads`, which also sets ``RECON_ENV_NUM_THREADS``)
    before it builds its environments, wherever Ray starts it.

    Every batch gets an id, ``<runner uid>:<batch number>``, the prefix of its episodes'
    ids (:func:`batch_id_of`); with ``ledger`` set in env_config each runner appends a line
    per batch to ``ledger/runner-<uid>.jsonl`` before handing it out.
    """

    def make_env(self) -> None:
        import uuid

        from recon_env.sim import threads

        if self.env is not None:
            self.env.close()
        n_threads = batched_env_config(self.config.env_config)["num_threads"]
        if n_threads is not None:  # this runner's kernel threads (and its subprocesses')
            threads.set_num_threads(min(n_threads, threads.numba.config.NUMBA_NUM_THREADS))
        self.env = ReconVectorEnv(
            self.config.env_config,
            num_envs=self.config.num_envs_per_env_runner,
            worker_index=self.worker_index or 0,
        )
        self.num_envs = self.env.num_envs
        self._needs_initial_reset = True
        self._uid = f"w{self.worker_index or 0}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self._batches = 0

    def assert_healthy(self) -> None:
        assert self.env is not None and self.module is not None

    def sample(
        self,
        *,
        num_timesteps: int | None = None,
        num_episodes: int | None = None,
        explore: bool | None = None,
        random_actions: bool = False,
        force_reset: bool = False,
    ) -> list[Any]:
        import torch

        if num_episodes is not None:
            raise NotImplementedError(
                "ReconEnvRunner samples fixed-length chunks of all its environments "
                "(num_timesteps or rollout_fragment_length), not whole episodes"
            )
        env = self.env
        B = env.num_envs
        T = (
            -(-int(num_timesteps) // B)
            if num_timesteps is not None
            else self.config.get_rollout_fragment_length(self.worker_index or 0)
        )
        explore = self.config.explore if explore is None else explore
        if force_reset or self._needs_initial_reset:
            self._reset_episodes()
        groups = env.learners
        n = {g: len(env.names[g]) for g in groups}
        obs_buf = {
            g: np.empty((T + 1, B, n[g], env.group_observation_spaces[g].shape[0]), np.float32)
            for g in groups
        }
        act_buf = {g: np.empty((T, B, n[g], ACTION_DIM[g]), np.float32) for g in groups}
        logp_buf = {g: np.empty((T, B, n[g]), np.float32) for g in groups}
        dist_buf = {g: np.empty((T, B, n[g], 2 * ACTION_DIM[g]), np.float32) for g in groups}
        rew_buf = {g: np.empty((T, B, n[g]), np.float32) for g in groups}
        ends: list[tuple[int, int, bool, dict[str, np.ndarray]]] = []
        # with faults: the agents acting in each step and those still up after it
        faults = env.episodes.faults
        acting_buf = {g: np.empty((T, B, n[g]), bool) for g in groups} if faults else None
        alive_buf = {g: np.empty((T, B, n[g]), bool) for g in groups} if faults else None
        obs = env._obs
        t_start = self._episode_t.copy()
        for t in range(T):
            actions = {}
            with torch.no_grad():
                for g in groups:
                    x = obs[g]
                    obs_buf[g][t] = x
                    module = self.module[g]
                    batch = {"obs": torch.from_numpy(x.reshape(B * n[g], -1))}
                    if explore:
                        out = module.forward_exploration(batch)
                        inputs = out["action_dist_inputs"]
                        dist = module.get_exploration_action_dist_cls().from_logits(inputs)
                        if random_actions:
                            a = torch.empty_like(inputs[:, : ACTION_DIM[g]]).uniform_(-1, 1)
                        else:
                            a = dist.sample()
                        lp = dist.logp(a)
                    else:
                        out = module.forward_inference(batch)
                        inputs = out["action_dist_inputs"]
                        a = inputs[:, : ACTION_DIM[g]]  # the Gaussian's mean
                        lp = torch.zeros(a.shape[0])
                    a_np = a.numpy().reshape(B, n[g], ACTION_DIM[g])
                    act_buf[g][t] = a_np
                    logp_buf[g][t] = lp.numpy().reshape(B, n[g])
                    dist_buf[g][t] = inputs.numpy().reshape(B, n[g], -1)
                    actions[g] = a_np
            res = env.step_arrays(actions)
            done = res["terminated"] | res["truncated"]
            for g in groups:
                rew_buf[g][t] = res["reward"][g]
                self._returns[g] += res["raw_reward"][g]
                if faults:
                    acting_buf[g][t] = res["acting"][g]
                    alive_buf[g][t] = res["alive"][g]
            self._episode_t += 1
            for b in np.flatnonzero(done).tolist():
                final = {g: res["final_obs"][g][b].copy() for g in groups}
                ends.append((t, b, bool(res["terminated"][b]), final))
                self._log_ended_episode(b)
            obs = res["obs"]
        for g in groups:
            obs_buf[g][T] = obs[g]
        episodes = self._episodes(
            T,
            B,
            obs_buf,
            act_buf,
            logp_buf,
            dist_buf,
            rew_buf,
            ends,
            t_start,
            acting_buf,
            alive_buf,
        )
        self._count(T, B, n, acting_buf)
        return episodes

    # ------------------------------------------------------------------ helpers
    def _reset_episodes(self) -> None:
        env = self.env
        env.reset_arrays()
        B = env.num_envs
        self._returns = {g: np.zeros((B, len(env.names[g]))) for g in env.learners}
        self._episode_t = np.zeros(B, dtype=np.int64)
        self._episode_start = [time.perf_counter()] * B
        self._needs_initial_reset = False

    def _episodes(
        self, T, B, obs_buf, act_buf, logp_buf, dist_buf, rew_buf, ends, t_start, acting, alive
    ):
        """One SingleAgentEpisode per agent and episode chunk. An agent's chunk ends with its
        environment's episode or, with faults (``acting``/``alive``: {group: (T, B, n)}), at
        the step its vehicle went down (terminated); it restarts with the next episode."""
        from ray.rllib.core.columns import Columns
        from ray.rllib.env.single_agent_episode import SingleAgentEpisode

        env, batch = self.env, f"{self._uid}:{self._batches}"
        env_end: dict[tuple[int, int], tuple[bool, dict[str, np.ndarray]]] = {}
        done = np.zeros((T, B), dtype=bool)
        for t, b, term, final in ends:
            env_end[(t, b)] = term, final
            done[t, b] = True
        every = np.ones(T, dtype=bool)
        out = []
        for g in env.learners:
            space_o, space_a = env.group_observation_spaces[g], env.group_action_spaces[g]
            for b in range(B):
                for i, aid in enumerate(env.names[g]):
                    act = every if acting is None else acting[g][:, b, i]
                    up = every if alive is None else alive[g][:, b, i]
                    stop = act & (done[:, b] | ~up)  # the agent's chunk ends at these steps
                    first = act & np.concatenate(([True], stop[:-1] | ~act[:-1]))
                    stops = np.flatnonzero(stop).tolist()
                    for k, start in enumerate(np.flatnonzero(first).tolist()):
                        while stops and stops[0] < start:
                            stops.pop(0)
                        ended = bool(stops)
                        end = stops[0] + 1 if ended else T
                        term = False
                        if ended:
                            t = end - 1
                            env_term, final = env_end.get((t, b), (False, None))
                            term = env_term or not up[t]
                            last = (final[g][i] if final is not None else obs_buf[g][end, b, i])[
                                None
                            ]
                        else:
                            last = obs_buf[g][T, b, i][None]
                        sl = slice(start, end)
                        out.append(
                            SingleAgentEpisode(
                                id_=f"{batch}:{b}:{k}:{aid}",
                                observations=np.concatenate([obs_buf[g][sl, b, i], last]),
                                observation_space=space_o,
                                infos=[{} for _ in range(end - start + 1)],
                                actions=act_buf[g][sl, b, i],
                                action_space=space_a,
                                rewards=rew_buf[g][sl, b, i],
                                extra_model_outputs={
                                    Columns.ACTION_LOGP: logp_buf[g][sl, b, i],
                                    Columns.ACTION_DIST_INPUTS: dist_buf[g][sl, b, i],
                                },
                                terminated=ended and term,
                                truncated=ended and not term,
                                t_started=int(t_start[b]) if start == 0 else 0,
                                len_lookback_buffer=0,
                                agent_id=aid,
                                module_id=g,
                            )
                        )
        return out

    def _log_ended_episode(self, b: int) -> None:
        env = self.env
        agents = {
            a: float(self._returns[g][b, i])
            for g in env.learners
            for i, a in enumerate(env.names[g])
        }
        modules = {g: float(self._returns[g][b].sum()) for g in env.learners}
        length = int(self._episode_t[b])
        now = time.perf_counter()
        self._log_episode_metrics(
            length,
            sum(modules.values()),
            now - self._episode_start[b],
            agents,
            modules,
            dict.fromkeys(agents, length),
        )
        self.metrics.log_value(NUM_EPISODES, 1, reduce="sum")
        self.metrics.log_value(NUM_EPISODES_LIFETIME, 1, reduce="lifetime_sum")
        for g in env.learners:
            self._returns[g][b] = 0.0
        self._episode_t[b] = 0
        self._episode_start[b] = now

    def _count(self, T: int, B: int, n: dict[str, int], acting: Any = None) -> None:
        """RLlib's sampled-step metrics (agent steps: the steps each agent acted in,
        ``acting`` {group: (T, B, n)} with faults), this batch's id and the ledger line."""
        m, steps = self.metrics, T * B
        m.log_value(NUM_ENV_STEPS_SAMPLED, steps, reduce="sum")
        m.log_value(
            NUM_ENV_STEPS_SAMPLED_LIFETIME, steps, reduce="lifetime_sum", with_throughput=True
        )
        self.num_env_steps_sampled_lifetime += steps
        for g in n:
            per_agent = [steps] * n[g] if acting is None else acting[g].sum(axis=(0, 1)).tolist()
            for aid, k in zip(self.env.names[g], per_agent, strict=True):
                m.log_value((NUM_AGENT_STEPS_SAMPLED, aid), k, reduce="sum")
                m.log_value((NUM_AGENT_STEPS_SAMPLED_LIFETIME, aid), k, reduce="lifetime_sum")
            m.log_value((NUM_MODULE_STEPS_SAMPLED, g), sum(per_agent), reduce="sum")
            m.log_value(
                (NUM_MODULE_STEPS_SAMPLED_LIFETIME, g), sum(per_agent), reduce="lifetime_sum"
            )
        ledger = self.env.spec_["ledger"]
        if ledger:
            line = {"batch": f"{self._uid}:{self._batches}", "pid": os.getpid(), "env_steps": steps}
            path = os.path.join(str(ledger), f"runner-{self._uid}.jsonl")
            with open(path, "a") as f:
                f.write(json.dumps(line) + "\n")
        self._batches += 1

    def get_metrics(self) -> dict[str, Any]:
        return self.metrics.reduce()


def batch_id_of(episode: Any) -> str:
    """The id of the batch an episode of :class:`ReconEnvRunner` came in:
    ``<runner uid>:<batch number>``."""
    return ":".join(str(episode.id_).split(":")[:2])
