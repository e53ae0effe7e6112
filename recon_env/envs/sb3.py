"""A stable-baselines3 VecEnv over the batched task layer
(:class:`recon_env.task.team.BatchedTeam`).

Every agent of the learning group in every simulated environment is one VecEnv slot, and all
slots share one policy: with ``n_envs`` environments of M UAVs, ``num_envs = n_envs * M`` and
slot ``b * M + m`` is UAV m of environment b. The other group flies on its reference controller
inside the team (autopilot). All environments step together in one batched core: no
subprocesses.

Episode ends follow SB3's conventions: when environment b is truncated (``episode_steps``
reached) or terminated (a collision, with ``terminate_on_collision=True``), every slot of b
reports ``done``, ``infos[i]["terminal_observation"]`` (the last observation of the episode)
and ``infos[i]["TimeLimit.truncated"] = truncated and not terminated`` (so SB3 bootstraps
from the value of the terminal observation at time limits), and environment b alone is reset;
the observation returned for its slots is the first one of the new episode.

Seeding: environment b draws its initial states from ``numpy.random.default_rng(seed + b)``
at its first reset and continues with that same generator at its later resets, so
``make_vec_env(seed=s)`` reproduces a run exactly. :meth:`ReconVecEnv.seed` (which SB3 calls
with the model's seed) replaces the generators the same way, for the next :meth:`reset`.

Example::

    from stable_baselines3 import PPO
    from recon_env.envs.sb3 import make_vec_env

    venv = make_vec_env("uav", n_envs=8, seed=0)  # 32 slots on the paper preset
    model = PPO("MlpPolicy", venv, seed=0).learn(10_000)
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import repeat
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from recon_env.sim.config import ReconConfig
from recon_env.task.episode import Episodes
from recon_env.task.hooks import GROUPS
from recon_env.task.infos import INFO_KEYS
from recon_env.task.team import (
    ACTION_DIM,
    BatchedTeam,
    TaskOptions,
    check_real,
    split_task_keywords,
)

_NO_INFO: dict[str, Any] = {}  # copied for each slot's info, never handed out itself


class ReconVecEnv(VecEnv):
    """SB3 VecEnv: the agents of ``group`` in ``n_envs`` environments, one slot each.

    Parameters
    ----------
    group: the learning group, ``"uav"`` or ``"ugv"``.
    n_envs: number of simulated environments B.
    config: the model (default: the paper preset).
    reward_fn: a hook or registered name (:mod:`recon_env.task.hooks`), as the task option.
    seed: environment b is seeded with ``numpy.random.default_rng(seed + b)``.
    options: a :class:`recon_env.task.team.TaskOptions` (default ``TaskOptions()``: normalized
        actions, float32 observations).
    render_mode: None or ``"rgb_array"`` (:meth:`get_images` draws each environment).
    info_metrics: fill every slot's info with its agent's metrics at every step (below).
        Off by default: building one dict per slot per step costs about a quarter of a step
        at thousands of slots, and SB3 needs only the episode-end keys.
    ``**fields``: :class:`TaskOptions` fields (``observation_fn``, ``normalize_actions``,
        ``terminate_on_collision``, the collision radii, ``observation_dtype``) over
        ``options`` and :class:`ReconConfig` fields (``episode_steps=200``, ...) over
        ``config``; other names raise ``TypeError`` listing the valid ones.

    Actions: one row per slot, an array of shape exactly ``(num_envs, dim)`` (what SB3's
    algorithms pass for a ``Box((dim,))``) of real numbers, in ``Box(-1, 1, (dim,), float32)``
    scaled to +-omega_max (UAV) or +-alpha_max (UGV) (``normalize_actions=False``: the
    physical box). Another shape or dtype, or NaN/inf (named by slot, agent and environment),
    raises ``ValueError`` and nothing steps. Observations are the hook's Box cast to
    ``observation_dtype`` (values clipped into it). With ``info_metrics=True``, ``infos[i]``
    holds ``step``, ``env_index``, ``agent``, ``action_clipped`` and the agent's metrics
    (:data:`recon_env.task.infos.INFO_KEYS`; UAV: ``radius_error`` [m], ``avoiding``,
    ``min_separation`` [m], ``omega`` [rad/s]; UGV: ``ages`` [steps], ``min_distance`` [m],
    ``velocity_error`` [m/s]); otherwise an info is empty but at an episode end.
    """

    def __init__(
        self,
        group: str = "uav",
        n_envs: int = 8,
        config: ReconConfig | None = None,
        reward_fn: Any = None,
        seed: int = 0,
        *,
        options: TaskOptions | None = None,
        render_mode: str | None = None,
        info_metrics: bool = False,
        **fields: Any,
    ) -> None:
        if group not in GROUPS:
            raise ValueError(f"group: unknown group {group!r}; choose from {GROUPS}")
        self.info_metrics = bool(info_metrics)
        if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
            raise ValueError(f"n_envs must be an int >= 1, got {n_envs!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: None or 'rgb_array', got {render_mode!r}")
        if reward_fn is not None:
            fields["reward_fn"] = reward_fn
        own = ("group", "n_envs", "config", "seed", "options", "render_mode", "info_metrics")
        self.config, self.options = split_task_keywords("ReconVecEnv", config, fields, options, own)
        self.team = BatchedTeam(self.config, int(n_envs), learners=(group,), options=self.options)
        self.group = group
        self.n_envs = int(n_envs)
        self.n_agents = len(self.team.names[group])
        if self.n_agents == 0:
            raise ValueError(f"group {group!r} has no agents in this configuration")
        self.normalize_actions = self.team.normalize_actions
        self.render_mode = render_mode
        self.dim = ACTION_DIM[group]
        obs_space = self.team.observation_space(group)
        act_space = self.team.action_space(group)
        self.episodes = Episodes(self.team, seed=self._check_seed(seed))
        self._actions: np.ndarray | None = None
        self._started = False
        self._renderers: list[Any] | None = None
        self._slot_names = [a for _ in range(self.n_envs) for a in self.team.names[group]]
        self._slot_env = np.repeat(np.arange(self.n_envs), self.n_agents)
        super().__init__(self.n_envs * self.n_agents, obs_space, act_space)

    # ------------------------------------------------------------------ seeding
    @staticmethod
    def _check_seed(seed: Any) -> int:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {seed!r}")
        return int(seed)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Re-seed: at the next :meth:`reset`, environment b starts from
        ``default_rng(seed + b)``. Returns the seed of each slot's environment."""
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % (2**32))
        base = self.episodes.set_seed(self._check_seed(seed))
        return [base + int(b) for b in self._slot_env]

    # ------------------------------------------------------------------ episode
    def reset(self) -> np.ndarray:
        """Reset every environment (continuing each one's generator) and return (num_envs, D)."""
        self.episodes.reset()
        self._started = True
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = self._infos()
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        """Check the actions, (num_envs, dim) real and finite; nothing changes on an error."""
        arr = np.asarray(actions)
        check_real(arr, "ReconVecEnv: the actions")
        expected = (self.num_envs, self.dim)
        if arr.shape != expected:
            raise ValueError(
                f"ReconVecEnv: actions must have shape (num_envs, dim) = {expected} (row "
                f"b * {self.n_agents} + i: {self.group}_i of environment b), got {arr.shape}"
            )
        finite = np.isfinite(arr)
        if not finite.all():
            slot = int(np.flatnonzero(~finite.all(axis=1))[0])
            raise ValueError(
                f"ReconVecEnv: action of slot {slot} (agent {self._slot_names[slot]!r} of "
                f"environment {int(self._slot_env[slot])}) is not finite: {arr[slot]}"
            )
        self._actions = arr.reshape(self.n_envs, self.n_agents, self.dim)

    def step_wait(self) -> VecEnvStepReturn:
        if not self._started:
            raise RuntimeError("ReconVecEnv: call reset() before step()")
        if self._actions is None:
            raise RuntimeError("ReconVecEnv: step_wait() without step_async()")
        acts, self._actions = self._actions, None
        info_group = self.group if self.info_metrics else None
        # checked in step_async: the dtype is real and the shape (B, n, dim); the team
        # checks nothing twice but the finite values, before anything changes
        step = self.episodes.step(
            {self.group: acts}, checked=True, infos=info_group, info_extra=self._extra()
        )
        rewards = step.rewards[self.group].reshape(-1).astype(np.float32)
        infos = step.infos if self.info_metrics else self._empty_infos()
        dones = np.repeat(step.done, self.n_agents)
        if step.done.any():
            obs = self._obs(step.observations)
            time_limit = np.repeat(step.truncated, self.n_agents)
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(time_limit[i])
            self.episodes.reset_done(step)
        return self._obs(step.observations), rewards, dones, infos

    def _obs(self, observations: dict[str, np.ndarray] | None = None) -> np.ndarray:
        obs = self.team.api_observations() if observations is None else observations
        return obs[self.group].reshape(self.num_envs, -1)

    def _extra(self) -> dict[str, list[Any]] | None:
        if not self.info_metrics:
            return None
        return {"env_index": self._slot_env.tolist(), "agent": self._slot_names}

    def _empty_infos(self) -> list[dict[str, Any]]:
        """One new empty dict per slot (copies of one empty dict: twice as fast as a
        comprehension of ``{}`` at thousands of slots)."""
        return list(map(dict.copy, repeat(_NO_INFO, self.num_envs)))

    def _infos(self) -> list[dict[str, Any]]:
        if not self.info_metrics:
            return self._empty_infos()
        return self.episodes.slot_infos(self.group, self._extra())

    def policy_fit(self) -> dict:
        """What a policy fitted to this env needs (``MLPPolicy.for_env``): the batched team,
        how to name this env in a message, the learners' agent names and the joint width."""
        return {"team": self.team, "what": "the SB3 VecEnv", "agents": {}, "joint": None}

    def close(self) -> None:
        if self._renderers is not None:
            for r in self._renderers:
                if r is not None:
                    r.close()
            self._renderers = None

    # ------------------------------------------------------------------ attributes
    # All slots share one object (this VecEnv): attributes are read from and written to it,
    # and a method is called once, its result repeated for every requested slot.
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        idx = list(self._get_indices(indices))
        if len(idx) != self.num_envs:
            raise ValueError("ReconVecEnv: attributes are shared by all slots; set them on all")
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        idx = list(self._get_indices(indices))
        result = getattr(self, method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    # ------------------------------------------------------------------ rendering
    def get_images(self) -> Sequence[np.ndarray | None]:
        """One frame per slot: slot i shows its environment (drawn once per environment)."""
        if self.render_mode != "rgb_array":
            return [None] * self.num_envs
        if not self._started:
            raise RuntimeError("ReconVecEnv: call reset() before rendering")
        from types import SimpleNamespace

        from recon_env.eval.render import Renderer

        if self._renderers is None:
            self._renderers = [Renderer(self.config) for _ in range(self.n_envs)]
        frames = []
        core, avoiding = self.team.core, self.team.world.uav_avoiding
        for b, renderer in enumerate(self._renderers):
            names = ("k", "ugv_pos", "ugv_cen", "adjacency", "uav_pos", "uav_heading", "chat")
            one = SimpleNamespace(**{name: getattr(core, name)[b : b + 1] for name in names})
            frames.append(renderer.draw(one, avoiding[b]))
        return [frames[b] for b in self._slot_env]


def make_vec_env(
    group: str = "uav",
    n_envs: int = 8,
    config: ReconConfig | None = None,
    reward_fn: Any = None,
    seed: int = 0,
    **kwargs: Any,
) -> ReconVecEnv:
    """A :class:`ReconVecEnv` of ``n_envs`` environments in which every agent of ``group`` is
    one slot (``num_envs = n_envs * n_agents``); ``kwargs`` go to :class:`ReconVecEnv`:
    ``options``, ``render_mode``, ``info_metrics``, :class:`recon_env.task.team.TaskOptions` fields
    and :class:`ReconConfig` fields (``make_vec_env("uav", episode_steps=200)``)."""
    return ReconVecEnv(group, n_envs, config, reward_fn, seed, **kwargs)


__all__ = ["INFO_KEYS", "ReconVecEnv", "make_vec_env"]
