"""Single-agent Gymnasium views of the team, registered when :mod:`recon_env` is imported.

==========================  ============================================================
id                          what the agent controls
==========================  ============================================================
``recon_env/UAVOrbit-v0``   one UAV (``agent_index``, default 0); the other UAVs fly the
                            analytic controller and the UGVs their reference controller
``recon_env/UAVTeam-v0``    all M UAVs: one joint action Box(M,), the M observations
                            concatenated; the UGVs on autopilot
``recon_env/UGVFlock-v0``   one UGV (``agent_index``) among reference UGVs; UAVs on autopilot
``recon_env/UGVTeam-v0``    all N UGVs: joint action Box(2N,), concatenated observations
==========================  ============================================================

Each is a batch of one of :class:`recon_env.task.team.BatchedTeam` with the agent's group as the
learner. Actions are normalized to [-1, 1] (float32) by default, scaled to +-omega_max [rad/s]
or +-alpha_max [m/s^2] (``normalize_actions=False``: physical boxes); the autopilots of the
learner's own group fly their reference actions (:meth:`BatchedTeam.reference_actions`).
Observations are the group's default Box (or that of ``observation_fn``) cast to
``observation_dtype`` (float32 by default). The reward is ``reward_fn``'s (default: the team
reward of :mod:`recon_env.task.hooks`): the agent's own for a single agent, the group mean for a
team. Episodes are truncated after ``episode_steps`` and, with ``terminate_on_collision``,
terminated on a collision. ``reset(seed=s)`` draws the initial state from
``numpy.random.default_rng(s)`` (the same as :func:`recon_env.simulate` with ``seed=s``).

``gymnasium.make("recon_env/UAVOrbit-v0", agent_index=2, episode_steps=500)``: keyword
arguments are those of :class:`ReconSingleAgentEnv`, the :class:`recon_env.task.team.TaskOptions`
fields and any :class:`ReconConfig` field, as for every entry point; any other raises
``TypeError`` in Python's wording ("... got an unexpected keyword argument 'frameskip'"),
on which TorchRL's ``GymEnv("recon_env/UAVOrbit-v0")`` drops ``frameskip`` and skips frames
itself.

The ids exist once :mod:`recon_env` is imported (Gymnasium 1.x has no entry-point plugins):
``gymnasium.make("recon_env:recon_env/UAVOrbit-v0")`` imports it itself, and
``gymnasium.register_envs(recon_env)`` after ``import recon_env`` keeps the import visibly
used. Without either Gymnasium raises ``NamespaceNotFound: Namespace recon_env not found``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from recon_env.sim.config import ReconConfig
from recon_env.task.episode import Episodes, reset_options
from recon_env.task.hooks import GROUPS
from recon_env.task.infos import INFO_KEYS
from recon_env.task.team import (
    ACTION_DIM,
    BatchedTeam,
    TaskOptions,
    check_real,
    split_task_keywords,
)

__all__ = ["ENV_IDS", "INFO_KEYS", "ReconSingleAgentEnv", "register_gym_envs"]


class ReconSingleAgentEnv(gymnasium.Env):
    """One agent (``team=False``) or a whole group as one joint agent (``team=True``).

    Parameters
    ----------
    group: ``"uav"`` or ``"ugv"``.
    team: control every agent of the group with one joint action.
    agent_index: the controlled agent when ``team=False``.
    config: the model (default: the paper preset).
    options: a :class:`recon_env.task.team.TaskOptions` (default ``TaskOptions()``: normalized
        actions, float32 observations).
    render_mode: None or ``"rgb_array"``.
    ``**fields``: :class:`TaskOptions` fields (``observation_fn``, ``reward_fn``,
        ``normalize_actions``, ``terminate_on_collision``, the collision radii,
        ``observation_dtype``) over ``options`` and :class:`ReconConfig` fields over
        ``config``; other names raise ``TypeError`` listing the valid ones.

    ``info``: ``step``, the controlled agent's metrics (:data:`recon_env.task.infos.INFO_KEYS`:
    ``radius_error``, ``min_separation``, ``avoiding``, ``omega`` for a UAV; ``ages``,
    ``min_distance``, ``velocity_error`` for a UGV; arrays over the group for a team) and
    ``action_clipped``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        group: str = "uav",
        team: bool = False,
        agent_index: int = 0,
        config: ReconConfig | None = None,
        *,
        options: TaskOptions | None = None,
        render_mode: str | None = None,
        **fields: Any,
    ) -> None:
        if group not in GROUPS:
            raise ValueError(f"group: unknown group {group!r}; choose from {GROUPS}")
        own = ("group", "team", "agent_index", "config", "options", "render_mode")
        self.config, self.options = split_task_keywords(
            "ReconSingleAgentEnv", config, fields, options, own
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._team = BatchedTeam(self.config, 1, learners=(group,), options=self.options)
        self._episodes = Episodes(self._team)
        self.group, self.team = group, bool(team)
        self.normalize_actions = self._team.normalize_actions
        n = len(self._team.names[group])
        if n == 0:
            raise ValueError(f"group {group!r} has no agents in this configuration")
        if isinstance(agent_index, bool) or not isinstance(agent_index, int | np.integer):
            raise ValueError(f"agent_index must be an int, got {agent_index!r}")
        if not 0 <= agent_index < n:
            raise ValueError(f"agent_index: {agent_index} is not in 0..{n - 1}")
        self.agent_index = int(agent_index)
        self.n_agents, self.dim = n, ACTION_DIM[group]
        obs_box, act_box = self._team.observation_space(group), self._team.action_space(group)
        if self.team:  # the group's boxes, concatenated
            obs_box, act_box = (
                spaces.Box(np.tile(b.low, n), np.tile(b.high, n), dtype=b.dtype)
                for b in (obs_box, act_box)
            )
        self.observation_space, self.action_space = obs_box, act_box
        self._renderer: Any = None
        self._done = True

    @property
    def agent_names(self) -> list[str]:
        """The controlled agents."""
        names = self._team.names[self.group]
        return list(names) if self.team else [names[self.agent_index]]

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``options={"initial_state": {...}}`` as in :func:`simulate`."""
        options = reset_options(options, "ReconSingleAgentEnv.reset")
        super().reset(seed=seed)
        self._episodes.reset_single(seed, options)
        self._done = False
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("the episode is over (or not started): call reset()")
        act = np.asarray(action)
        check_real(act, "action")
        if act.shape != self.action_space.shape:
            raise ValueError(f"action has shape {act.shape}, expected {self.action_space.shape}")
        team = self._team
        if self.team:
            group_act = act.reshape(1, self.n_agents, self.dim)
        else:  # the group's autopilots fly their reference actions, inside the box
            ref = team.reference_actions(self.group)
            if team.normalize_actions:
                ref = ref / team.scale[self.group]
            bound = float(self.action_space.high[0])
            group_act = np.clip(ref, -bound, bound)
            group_act[0, self.agent_index] = act
        checked = team.check_actions({self.group: group_act})
        rewards, terminated, truncated = self._episodes.step_single(checked)
        r = rewards[self.group][0]
        reward = float(r.mean() if self.team else r[self.agent_index])
        self._done = terminated or truncated
        return self._obs(), reward, terminated, truncated, self._info()

    def _obs(self) -> np.ndarray:
        arr = self._team.api_observations()[self.group][0]  # float32, clipped into the Box
        return arr.reshape(-1) if self.team else arr[self.agent_index]

    def _info(self) -> dict[str, Any]:
        if self.team:  # arrays over the group (copies)
            return self._episodes.group_infos(self.group)[0]
        return self._episodes.slot_infos(self.group)[self.agent_index]

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; returning None")
            return None
        if self._team.world is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from recon_env.eval.render import Renderer

            self._renderer = Renderer(self.config)
        return self._renderer.draw(self._team.core, self._team.world.uav_avoiding[0])

    def policy_fit(self) -> dict:
        """What a policy fitted to this env needs (``MLPPolicy.for_env``): the batched team,
        how to name this env in a message, the learners' agent names and the joint width."""
        what = f"the Gymnasium {'team ' if self.team else ''}view"
        joint = self.n_agents if self.team else None
        return {"team": self._team, "what": what, "agents": {}, "joint": joint}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def uav_orbit_env(**kwargs: Any) -> ReconSingleAgentEnv:
    """``recon_env/UAVOrbit-v0``: one learning UAV among autopilots."""
    return ReconSingleAgentEnv("uav", False, **kwargs)


def uav_team_env(**kwargs: Any) -> ReconSingleAgentEnv:
    """``recon_env/UAVTeam-v0``: all UAVs as one joint action."""
    return ReconSingleAgentEnv("uav", True, **kwargs)


def ugv_flock_env(**kwargs: Any) -> ReconSingleAgentEnv:
    """``recon_env/UGVFlock-v0``: one learning UGV among autopilots."""
    return ReconSingleAgentEnv("ugv", False, **kwargs)


def ugv_team_env(**kwargs: Any) -> ReconSingleAgentEnv:
    """``recon_env/UGVTeam-v0``: all UGVs as one joint action."""
    return ReconSingleAgentEnv("ugv", True, **kwargs)


#: The registered ids and their entry points.
ENV_IDS = {
    "recon_env/UAVOrbit-v0": "recon_env.envs.gym_envs:uav_orbit_env",
    "recon_env/UAVTeam-v0": "recon_env.envs.gym_envs:uav_team_env",
    "recon_env/UGVFlock-v0": "recon_env.envs.gym_envs:ugv_flock_env",
    "recon_env/UGVTeam-v0": "recon_env.envs.gym_envs:ugv_team_env",
}


def register_gym_envs() -> None:
    """Register the four ids with Gymnasium (idempotent)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, disable_env_checker=False)
