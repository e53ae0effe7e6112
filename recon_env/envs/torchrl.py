"""A native batched TorchRL environment over the task layer
(:class:`recon_env.task.team.BatchedTeam`).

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
- **Groups**: by default one group per learning agent type (``"ugv"``, ``"uav"``, as above);
  ``group_map=`` takes TorchRL's :class:`~torchrl.envs.utils.MarlGroupMapType` values or a
  dict {group: [agent names]} (:func:`recon_env.envs.torchrl_layout.resolve_group_map`):
  ``ALL_IN_ONE_GROUP`` with one learning type is VmasEnv's layout (one group ``"agents"``,
  ``env.action_key``).
  :attr:`n_agents` counts the learning agents (an int, as VmasEnv's).
- **Actions** are normalized to [-1, 1] (scaled to +-omega_max, +-alpha_max inside the team);
  finite actions outside are clipped, NaN or inf raise ``ValueError`` naming the agent; a
  shape other than ``[n_envs, n, dim]`` (nothing is broadcast) or a dtype that is not real
  (complex) raise ``ValueError`` naming the group (float16 and bfloat16 are cast to float32),
  all before anything changes. A step before the first reset raises ``RuntimeError``.
- **state** is :meth:`ReconParallelEnv.state` for every environment
  (:func:`recon_env.task.episode.global_state`), for centralized critics.
- **mask** is True for an agent that is still acting: False from the step at which a UGV
  fails (``ugv_failure``) or a UAV is lost (``uav_lost``, docs/faults.md). The actions of a
  masked agent are ignored (any value, NaN included, is accepted and replaced by 0, as the
  ParallelEnv does for an agent that left; the array's shape and dtype are checked first),
  its reward is 0, and its episode goes on with the others: a failure does not end the
  episode (a TorchRL ``done`` would reset it). Trainers drop masked samples
  (``training.marl`` does).
- **done**: ``truncated`` after ``episode_steps`` steps, ``terminated`` on a collision with
  ``terminate_on_collision=True``; the group entries repeat the environment's for each agent
  (``done = terminated | truncated``; ``truncated`` is False where ``terminated``).
- **Partial resets**: ``reset(td)`` with a ``"_reset"`` entry (``[n_envs, 1]``, or a group's
  ``[n_envs, n, 1]``, any agent of an environment resetting it) resets those environments
  only, as TorchRL's collectors and ``rollout(break_when_any_done=False)`` do;
  :meth:`reset_arrays` takes ids or a boolean mask (:func:`recon_env.sim.core.check_env_ids`).
- **Seeding**: environment b draws its initial states from ``numpy.random.default_rng(seed +
  b)`` at its first reset and continues that generator at its later resets, so the first
  episode of environment b is ``ReconParallelEnv.reset(seed=seed + b)``'s (the same mapping as
  :class:`recon_env.envs.sb3.ReconVecEnv`). ``set_seed(s)`` replaces the generators for the next
  reset; ``seed=None`` draws fresh entropy (kept in :attr:`seed`).

Example::

    from recon_env.envs.torchrl import ReconTorchRLEnv
    env = ReconTorchRLEnv(n_envs=64, learners=("uav",), seed=0)  # UGVs on autopilot
    td = env.rollout(100)  # random actions, [64, 100]
    # VmasEnv's layout: one group "agents", env.action_key == ("agents", "action")
    from torchrl.envs.utils import MarlGroupMapType
    env = ReconTorchRLEnv(n_envs=64, learners="uav", group_map=MarlGroupMapType.ALL_IN_ONE_GROUP)
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import MarlGroupMapType

from recon_env.envs.torchrl_layout import GroupLayout, resolve_group_map
from recon_env.sim.conditions import EnvConditions
from recon_env.sim.config import ReconConfig
from recon_env.task.episode import Episodes
from recon_env.task.team import BatchedTeam, TaskOptions, split_task_keywords

_OWN = ("n_envs", "learners", "config", "seed", "group_map", "options", "conditions", "device")


class ReconTorchRLEnv(EnvBase):
    """The recon team as a batched TorchRL environment (see the module doc for the layout).

    Parameters
    ----------
    n_envs: number of environments stepped together (the batch size).
    learners: agent types acting through the ``action`` entries, any of ``("ugv", "uav")``;
        the others fly on their reference controllers inside the team. None: both, or with a
        dict ``group_map`` the types of the agents it names.
    group_map: how the learning agents are grouped in the tensordicts: None (a group per
        type), a :class:`~torchrl.envs.utils.MarlGroupMapType`, or a dict {group: [agent
        names]} (:func:`recon_env.envs.torchrl_layout.resolve_group_map`).
    config: a :class:`ReconConfig` (default: the paper preset).
    seed: base seed (environment b uses ``seed + b``); None draws one.
    options: a :class:`recon_env.task.team.TaskOptions` (default ``TaskOptions()``), as for the
        PettingZoo env, the Gymnasium views and the SB3 VecEnv; its ``normalize_actions``
        must stay True and its ``observation_dtype`` float32 (what the specs declare).
    ``**fields``: :class:`TaskOptions` fields (``observation_fn``, ``reward_fn``,
        ``terminate_on_collision``, ``ugv_collision_radius``, ``uav_collision_radius``),
        applied over ``options``, and :class:`ReconConfig` fields, applied over ``config``;
        any other name raises ``TypeError`` listing the valid ones.
    conditions: None, or a :class:`recon_env.sim.conditions.EnvConditions`: each environment's
        conditions (latency, faults) drawn at each of its resets (:class:`BatchedTeam`).
    device: where the tensors are put (the simulation runs on the CPU).
    """

    _batch_locked = True

    def __init__(
        self,
        n_envs: int = 1,
        learners: Iterable[str] | str | None = None,
        config: ReconConfig | None = None,
        seed: int | None = None,
        *,
        group_map: MarlGroupMapType | Mapping[str, Iterable[str]] | None = None,
        options: TaskOptions | None = None,
        conditions: EnvConditions | None = None,
        device: Any = "cpu",
        **fields: Any,
    ) -> None:
        if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
            raise ValueError(f"n_envs must be an int >= 1, got {n_envs!r}")
        self.config, self.options = split_task_keywords(
            "ReconTorchRLEnv", config, fields, options, _OWN
        )
        learners, group_map = resolve_group_map(group_map, learners, self.config)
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
        self.group_map = group_map
        #: the number of learning agents, all groups together (an int, as VmasEnv's); a
        #: group's agents: ``len(env.group_map[group])``
        self.n_agents = sum(len(members) for members in group_map.values())
        #: the groups' specs and tensors (:class:`recon_env.envs.torchrl_layout.GroupLayout`)
        self.layout = GroupLayout(self.team, group_map, self.n_envs)
        #: the episode rules (seeding, resets, ends, masks, the global state)
        self.episodes = Episodes(self.team, mask_inactive=True)
        specs = self.layout.specs(self.episodes.state_limits)
        self.full_observation_spec = specs["observation"]
        self.full_action_spec = specs["action"]
        self.full_reward_spec = specs["reward"]
        self.full_done_spec = specs["done"]
        self.seed = self.episodes.set_seed(seed)
        self._last: dict[str, Any] = {}
        #: None, or a dict accumulating step_arrays' time split (seconds)
        self.timings: dict[str, float] | None = None

    def policy_fit(self) -> dict:
        """What a policy fitted to this env needs (``MLPPolicy.for_env``): the batched team,
        how to name this env in a message, the learners' agent names and the joint width."""
        return {"team": self.team, "what": "the TorchRL env", "agents": {}, "joint": None}

    def _set_seed(self, seed: int | None) -> None:
        self.seed = self.episodes.set_seed(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        self.reset_arrays(self.layout.reset_ids(tensordict))
        zeros = torch.zeros(self.n_envs, 1, dtype=torch.bool)
        return self._output((zeros, zeros, zeros), rewards=None)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.step_arrays(self.layout.actions(tensordict, "ReconTorchRLEnv"))
        term = torch.from_numpy(self._last["terminated"][:, None])
        trunc = torch.from_numpy(self._last["truncated"][:, None])
        return self._output((term | trunc, term, trunc), self._last["reward"])

    def _output(self, ends: tuple, rewards: dict[str, np.ndarray] | None) -> TensorDictBase:
        td = self.layout.tensordict(self.state_array(), ends, rewards, self.mask_arrays())
        return td if self.device == torch.device("cpu") else td.to(self.device)

    def step_arrays(self, actions: dict[str, np.ndarray]) -> dict[str, Any]:
        """One step from numpy actions {group: (n_envs, n, dim)} in [-1, 1], without
        TensorDicts (what :meth:`step` does underneath; trainers that keep their own buffers
        call it directly). Returns ``{"observation": {group: (n_envs, n, D) float32},
        "reward": {group: (n_envs, n) float64}, "mask": {group: (n_envs, n) bool},
        "terminated", "truncated": (n_envs,) bool}`` (the arrays of this step; ``truncated``
        is False where ``terminated``). The state is :meth:`state_array`. With
        :attr:`timings` a dict, adds the seconds spent in ``"simulate"`` (the team's step:
        physics, radio, autopilots, fused outputs) and ``"hooks"`` (observation and reward
        hooks outside the fused pass, clipping, casting).

        The arrays are keyed by agent type (``"ugv"``, ``"uav"``) whatever the ``group_map``.
        Actions of another shape (nothing is broadcast), of a dtype that is not real
        (complex, strings) or non-finite (an acting agent's) raise ``ValueError`` naming the
        group or the agent, before anything changes; before :meth:`reset`, ``RuntimeError``.
        """
        if not self.episodes.started:
            raise RuntimeError("ReconTorchRLEnv: call reset() before step()")
        step = self.episodes.step(actions, timings=self.timings)
        self._last = {
            "observation": step.observations,
            "reward": step.rewards,
            "mask": self.mask_arrays(),
            "terminated": step.terminated,
            "truncated": step.truncated,
        }
        return self._last

    def reset_arrays(self, env_ids: Any = None) -> dict[str, np.ndarray]:
        """Reset all environments (None) or those in ``env_ids`` (distinct ids in
        0..n_envs-1, or a boolean mask of length n_envs: :func:`recon_env.sim.core.check_env_ids`,
        ``ValueError`` otherwise); returns the observations {agent type: (n_envs, n, D)
        float32} of every environment (:meth:`reset` underneath). The first reset resets
        every environment."""
        self.episodes.reset(env_ids)
        return self.team.api_observations()

    def state_array(self) -> np.ndarray:
        """(n_envs, 6 N + 4 M + 3) float32: the global state now
        (:func:`recon_env.task.episode.global_state`)."""
        return self.episodes.state()

    def mask_arrays(self) -> dict[str, np.ndarray]:
        """{group: (n_envs, n) bool}: the agents acting now (False once failed or lost)."""
        return self.episodes.mask()


__all__ = ["ReconTorchRLEnv", "resolve_group_map"]
