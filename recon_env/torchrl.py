"""A native batched TorchRL environment over the task layer (:class:`recon_env.team.BatchedTeam`).

:class:`ReconTorchRLEnv` is a :class:`torchrl.envs.EnvBase` with ``batch_size=[n_envs]``, laid
out like TorchRL's ``VmasEnv``: one nested entry per learner group, every tensor of a group
shaped ``[n_envs, n_agents, ...]``. With N UGVs and M UAVs:

==========================================  ============================  ==================
key                                         shape                         dtype
==========================================  ============================  ==================
``("uav", "observation")``                  ``[n_envs, M, D_uav]``        float32
``("uav", "action")``                       ``[n_envs, M, 1]`` in [-1, 1]  float32
``("uav", "reward")``                       ``[n_envs, M, 1]``            float32
``("uav", "mask")``                         ``[n_envs, M]``               bool
``("uav", "done" | "terminated" | ...)``    ``[n_envs, M, 1]``            bool
``("ugv", ...)``                            ``[n_envs, N, ...]``, action 2
``"state"``                                 ``[n_envs, 6 N + 4 M + 3]``   float32
``"done"``, ``"terminated"``, ``"truncated"``  ``[n_envs, 1]``             bool
==========================================  ============================  ==================

- **Observations** are :meth:`BatchedTeam.api_observations` (the observation hook's, made
  finite, clipped into its Box, float32), shared with numpy through ``torch.from_numpy``.
- **Actions** are normalized to [-1, 1] (scaled to +-omega_max, +-alpha_max inside the team);
  finite actions outside are clipped, NaN or inf raise ``ValueError`` naming the agent.
- **state** is :meth:`ReconParallelEnv.state` for every environment
  (:func:`recon_env.state.global_state`), for centralized critics.
- **mask** is True for an agent that is still acting: False from the step at which a UGV
  fails (``ugv_failure``) or a UAV is lost (``uav_lost``, docs/faults.md). The actions of a
  masked agent are ignored (anything, NaN included, is accepted and replaced by 0, as the
  ParallelEnv does for an agent that left), its reward is 0, and its episode goes on with the
  others: a failure does not end the episode (a TorchRL ``done`` would reset it). Trainers
  drop masked samples (``training.marl`` does).
- **done**: ``truncated`` after ``episode_steps`` steps, ``terminated`` on a collision with
  ``terminate_on_collision=True``; the group entries repeat the environment's for each agent
  (``done = terminated | truncated``; ``truncated`` is False where ``terminated``).
- **Partial resets**: ``reset(td)`` with a ``"_reset"`` entry (``[n_envs, 1]``, or a group's
  ``[n_envs, n, 1]``, any agent of an environment resetting it) resets those environments
  only, as TorchRL's collectors and ``rollout(break_when_any_done=False)`` do.
- **Seeding**: environment b draws its initial states from ``numpy.random.default_rng(seed +
  b)`` at its first reset and continues that generator at its later resets, so the first
  episode of environment b is ``ReconParallelEnv.reset(seed=seed + b)``'s (the same mapping as
  :class:`recon_env.sb3.ReconVecEnv`). ``set_seed(s)`` replaces the generators for the next
  reset; ``seed=None`` draws fresh entropy (kept in :attr:`seed`).

Example::

    from recon_env.torchrl import ReconTorchRLEnv
    env = ReconTorchRLEnv(n_envs=64, learners=("uav",), seed=0)  # UGVs on autopilot
    td = env.rollout(100)  # random actions, [64, 100]
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from recon_env.conditions import EnvConditions
from recon_env.config import ReconConfig
from recon_env.hooks import GROUPS
from recon_env.rollout import resolve_seed
from recon_env.state import global_state, state_limits
from recon_env.team import ACTION_DIM, BatchedTeam, TaskOptions, split_task_keywords


def _bool_spec(*shape: int) -> Categorical:
    return Categorical(n=2, shape=torch.Size(shape), dtype=torch.bool)


class ReconTorchRLEnv(EnvBase):
    """The recon team as a batched TorchRL environment (see the module doc for the layout).

    Parameters
    ----------
    n_envs: number of environments stepped together (the batch size).
    learners: groups acting through the ``action`` entries, any of ``("ugv", "uav")``; the
        others fly on their reference controllers inside the team.
    config: a :class:`ReconConfig` (default: the paper preset).
    seed: base seed (environment b uses ``seed + b``); None draws one.
    options: a :class:`recon_env.team.TaskOptions` (default ``TaskOptions()``), as for the
        PettingZoo env, the Gymnasium views and the SB3 VecEnv; its ``normalize_actions``
        must stay True and its ``observation_dtype`` float32 (what the specs declare).
    ``**fields``: :class:`TaskOptions` fields (``observation_fn``, ``reward_fn``,
        ``terminate_on_collision``, ``ugv_collision_radius``, ``uav_collision_radius``),
        applied over ``options``, and :class:`ReconConfig` fields, applied over ``config``;
        any other name raises ``TypeError`` listing the valid ones.
    conditions: None, or a :class:`recon_env.conditions.EnvConditions`: each environment's
        conditions (latency, faults) drawn at each of its resets (:class:`BatchedTeam`).
    device: where the tensors are put (the simulation runs on the CPU).
    """

    _batch_locked = True

    def __init__(
        self,
        n_envs: int = 1,
        learners: Iterable[str] | str = GROUPS,
        config: ReconConfig | None = None,
        seed: int | None = None,
        *,
        options: TaskOptions | None = None,
        conditions: EnvConditions | None = None,
        device: Any = "cpu",
        **fields: Any,
    ) -> None:
        if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
            raise ValueError(f"n_envs must be an int >= 1, got {n_envs!r}")
        own = ("n_envs", "learners", "config", "seed", "options", "conditions", "device")
        self.config, self.options = split_task_keywords(
            "ReconTorchRLEnv", config, fields, options, own
        )
        for name, value in (("normalize_actions", True), ("observation_dtype", np.float32)):
            if getattr(self.options, name) != value:
                raise ValueError(
                    f"ReconTorchRLEnv: {name} must be {value!r} (the action specs are [-1, 1] "
                    f"and the observation specs float32), got {getattr(self.options, name)!r}"
                )
        self.n_envs = int(n_envs)
        super().__init__(device=device, batch_size=torch.Size([self.n_envs]))
        self.team = BatchedTeam(
            self.config, self.n_envs, learners=learners, options=self.options, conditions=conditions
        )
        self.learners = self.team.learners
        empty = [g for g in self.learners if not self.team.names[g]]
        if empty:
            raise ValueError(f"learner group(s) {empty} have no agents in this configuration")
        #: group -> agent names (TorchRL's ``group_map`` convention)
        self.group_map = {g: list(self.team.names[g]) for g in self.learners}
        self.n_agents = {g: len(names) for g, names in self.group_map.items()}
        self._state_limits = state_limits(self.config)
        self._faults = self.config.ugv_failure is not None or self.config.uav_lost is not None
        if conditions is not None:  # failures drawn per episode
            dist = conditions.distribution
            self._faults = dist.p_ugv_failure > 0 or dist.p_uav_lost > 0
        self._make_specs()
        self.seed = resolve_seed(seed)
        self._rngs = self._make_rngs(self.seed)
        self._acting: dict[str, np.ndarray] = {}
        self._last: dict[str, Any] = {}
        #: None, or a dict accumulating step_arrays' time split (seconds)
        self.timings: dict[str, float] | None = None

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        B = self.n_envs
        boxes = self.team.observation_fn.spaces(self.config)
        obs: dict[str, Any] = {}
        act: dict[str, Any] = {}
        rew: dict[str, Any] = {}
        keys = ("done", "terminated", "truncated")
        done: dict[str, Any] = {key: _bool_spec(B, 1) for key in keys}
        for g in self.learners:
            n, box = self.n_agents[g], boxes[g]
            low = torch.as_tensor(np.asarray(box.low, dtype=np.float32))
            high = torch.as_tensor(np.asarray(box.high, dtype=np.float32))
            obs[g] = Composite(
                observation=Bounded(
                    low.expand(B, n, -1), high.expand(B, n, -1), dtype=torch.float32
                ),
                mask=_bool_spec(B, n),
                shape=(B, n),
            )
            act[g] = Composite(
                action=Bounded(-1.0, 1.0, shape=(B, n, ACTION_DIM[g]), dtype=torch.float32),
                shape=(B, n),
            )
            rew[g] = Composite(reward=Unbounded(shape=(B, n, 1), dtype=torch.float32), shape=(B, n))
            done[g] = Composite(
                {key: _bool_spec(B, n, 1) for key in keys},
                shape=(B, n),
            )
        s_low, s_high = (torch.as_tensor(a) for a in self._state_limits)
        obs["state"] = Bounded(s_low.expand(B, -1), s_high.expand(B, -1), dtype=torch.float32)
        self.full_observation_spec = Composite(obs, shape=(B,))
        self.full_action_spec = Composite(act, shape=(B,))
        self.full_reward_spec = Composite(rew, shape=(B,))
        self.full_done_spec = Composite(done, shape=(B,))

    # ------------------------------------------------------------------ seeding
    def _make_rngs(self, base: int) -> list[np.random.Generator]:
        return [np.random.default_rng(base + b) for b in range(self.n_envs)]

    def _set_seed(self, seed: int | None) -> None:
        self.seed = resolve_seed(seed)
        self._rngs = self._make_rngs(self.seed)

    # ------------------------------------------------------------------ episode
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        self.reset_arrays(self._reset_ids(tensordict))
        B = self.n_envs
        zeros = torch.zeros(B, 1, dtype=torch.bool)
        return self._output(zeros, zeros, zeros, rewards=None)

    def _reset_ids(self, tensordict: TensorDictBase | None) -> np.ndarray | None:
        """The environments to reset (None: all) from the ``_reset`` entries."""
        if tensordict is None:
            return None
        flags = None
        for key in ("_reset", *((g, "_reset") for g in self.learners)):
            value = tensordict.get(key, None)
            if value is None:
                continue
            v = value.reshape(self.n_envs, -1).any(-1)
            flags = v if flags is None else flags | v
        if flags is None:
            return None
        return np.flatnonzero(flags.cpu().numpy())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = {g: tensordict.get((g, "action")).detach().cpu().numpy() for g in self.learners}
        self.step_arrays(actions)
        term = torch.from_numpy(self._last["terminated"][:, None])
        trunc = torch.from_numpy(self._last["truncated"][:, None])
        return self._output(term | trunc, term, trunc, self._last["reward"])

    def step_arrays(self, actions: dict[str, np.ndarray]) -> dict[str, Any]:
        """One step from numpy actions {group: (n_envs, n, dim)} in [-1, 1], without
        TensorDicts (what :meth:`step` does underneath; trainers that keep their own buffers
        call it directly). Returns ``{"observation": {group: (n_envs, n, D) float32},
        "reward": {group: (n_envs, n) float64}, "mask": {group: (n_envs, n) bool},
        "terminated", "truncated": (n_envs,) bool}`` (the arrays of this step; ``truncated``
        is False where ``terminated``). The state is :meth:`state_array`. With
        :attr:`timings` a dict, adds the seconds spent in ``"simulate"`` (the team's step:
        physics, radio, autopilots, fused outputs) and ``"hooks"`` (observation and reward
        hooks outside the fused pass, clipping, casting)."""
        team, timings = self.team, self.timings
        t0 = time.perf_counter() if timings is not None else 0.0
        if self._faults:  # a failed agent's action (anything) is ignored
            actions = {
                g: np.where(self._acting[g][..., None], actions[g], 0.0) for g in self.learners
            }
        team.step(actions)
        t1 = time.perf_counter() if timings is not None else 0.0
        rewards = team.rewards()
        obs = team.api_observations()
        if self._faults:  # no reward for an agent that was not acting in this step
            rewards = {g: np.where(self._acting[g], r, 0.0) for g, r in rewards.items()}
            self._acting = self._alive()
        truncated, terminated = team.truncated(), team.terminated()
        self._last = {
            "observation": obs,
            "reward": rewards,
            "mask": self.mask_arrays(),
            "terminated": terminated,
            "truncated": truncated & ~terminated,
        }
        if timings is not None:
            t2 = time.perf_counter()
            timings["simulate"] = timings.get("simulate", 0.0) + (t1 - t0)
            timings["hooks"] = timings.get("hooks", 0.0) + (t2 - t1)
        return self._last

    def reset_arrays(self, env_ids: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Reset all environments (None) or those in ``env_ids``; returns the observations
        {group: (n_envs, n, D) float32} of every environment (:meth:`reset` underneath)."""
        if env_ids is None or self.team.world is None:
            self.team.reset(self._rngs)
        elif len(env_ids):
            ids = np.asarray(env_ids, dtype=np.int64)
            self.team.reset([self._rngs[b] for b in ids], env_ids=ids)
        self._acting = self._alive()
        return self.team.api_observations()

    def state_array(self) -> np.ndarray:
        """(n_envs, 6 N + 4 M + 3) float32: the global state now (:func:`global_state`)."""
        return global_state(self.team.core, self.config, self._state_limits)

    def mask_arrays(self) -> dict[str, np.ndarray]:
        """{group: (n_envs, n) bool}: the agents acting now (False once failed or lost)."""
        if self._faults:
            return {g: a.copy() for g, a in self._acting.items()}
        return {g: np.ones((self.n_envs, self.n_agents[g]), dtype=bool) for g in self.learners}

    def _alive(self) -> dict[str, np.ndarray]:
        core = self.team.core
        alive = {"ugv": core.ugv_alive, "uav": core.uav_alive}
        return {g: np.array(alive[g], dtype=bool) for g in self.learners}

    def _output(
        self,
        done: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor,
        rewards: dict[str, np.ndarray] | None,
    ) -> TensorDictBase:
        B = self.n_envs
        obs = self.team.api_observations()
        mask = self.mask_arrays()
        out: dict[str, Any] = {
            "state": torch.from_numpy(self.state_array()),
            "done": done,
            "terminated": terminated,
            "truncated": truncated,
        }
        for g in self.learners:
            n = self.n_agents[g]
            entry: dict[str, Any] = {
                "observation": torch.from_numpy(obs[g]),
                "mask": torch.from_numpy(mask[g]),
                "done": done.unsqueeze(1).expand(B, n, 1).clone(),
                "terminated": terminated.unsqueeze(1).expand(B, n, 1).clone(),
                "truncated": truncated.unsqueeze(1).expand(B, n, 1).clone(),
            }
            if rewards is not None:
                entry["reward"] = torch.from_numpy(rewards[g].astype(np.float32)).unsqueeze(-1)
            out[g] = TensorDict(entry, batch_size=(B, n))
        td = TensorDict(out, batch_size=(B,))
        return td if self.device == torch.device("cpu") else td.to(self.device)


__all__ = ["ReconTorchRLEnv"]
