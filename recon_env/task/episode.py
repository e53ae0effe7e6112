"""The episode rules of every entry point, written once, over B environments at a time.

:class:`Episodes` wraps a :class:`recon_env.task.team.BatchedTeam` (the physics, the hooks, the
actions and the rewards) with what an episode adds: the seeding of each environment, the
resets (all, some, or those whose episode ended: the auto-reset), the ends (``terminated``,
``truncated``, ``done``, per environment and per agent), the terminal observation, the global
state for centralized critics and the per-agent infos. The PettingZoo ParallelEnv and the
Gymnasium views are a batch of one of it, the SB3 VecEnv, the TorchRL env and the soak run a
batch of many; each only translates its API's arguments and results.

The rules:

- **Seeding**: environment b draws its initial states from ``numpy.random.default_rng(seed +
  b)`` at its first reset and continues that generator at its later resets
  (:func:`env_generators`); ``seed=None`` is fresh OS entropy, recorded as an integer
  (:func:`recon_env.task.seeding.resolve_seed`), drawn at :meth:`Episodes.set_seed` or, never
  set, at the first reset. A single environment's ``reset(seed=s)`` is ``set_seed(s)``
  followed by a reset (:meth:`Episodes.reset_single`), the same draw as
  ``simulate(seed=s)``.
- **Ends**: ``truncated`` once ``episode_steps`` steps are done, ``terminated`` on a
  collision with ``terminate_on_collision``; ``truncated`` is False where ``terminated``,
  ``done = terminated | truncated``. Per agent (:meth:`Episodes.agent_ends`): an agent whose
  vehicle failed (``ugv_failure``) or was lost (``uav_lost``) terminates at that step; the
  others run on.
- **Acting agents** (``mask_inactive=True``, the multi-agent APIs): an agent acts until its
  vehicle fails; the actions of an agent that is not acting are ignored (replaced by 0, any
  value accepted once the shape and dtype are checked) and its reward is 0.
- **Auto-reset** (:meth:`Episodes.reset_done`, or ``step(auto_reset=True)``): the
  environments whose episode ended are reset with their own generators; the observations of
  the last step of their episode are kept in ``terminal_observations``.
- **Global state**: :func:`global_state`, in the Box :func:`state_space`.
- **Infos**: the dicts of :mod:`recon_env.task.infos` (:data:`recon_env.task.infos.INFO_KEYS`).
- **By agent name** (:class:`AgentEpisode`, the PettingZoo ParallelEnv): one environment
  whose actions and results are ``{agent: value}`` dicts of the agents still running;
  actions are checked by name (unknown names, missing agents, dtypes, shapes) before
  anything changes, and an agent leaves ``agents`` at the step its vehicle fails.

An RLlib or other batched runner steps ``Episodes(BatchedTeam(config, B, ...), seed=s,
mask_inactive=True)``: :meth:`Episodes.reset`, then per step :meth:`Episodes.step` with
``{group: (B, n, dim)}`` actions and ``auto_reset=True``; the result holds everything a
transition needs (:class:`EpisodeStep`; the agents' own ends:
``agent_ends(step.terminated, step.truncated, step.alive)``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from recon_env.sim.config import ReconConfig
from recon_env.sim.core import EnvIds, InitialStates, ReconCore, check_env_ids
from recon_env.task.infos import agent_infos, agent_infos_by_name, group_infos
from recon_env.task.observations import bounds
from recon_env.task.seeding import resolve_seed
from recon_env.task.team import ACTION_DIM, REAL_KINDS, BatchedTeam, UnknownAgentError, check_real


# ---------------------------------------------------------------------- seeding
def env_generators(seed: int, n: int) -> list[np.random.Generator]:
    """The generators of ``n`` environments from one base seed: ``default_rng(seed + b)``."""
    return [np.random.default_rng(seed + b) for b in range(n)]


def reset_options(options: Any, what: str) -> dict[str, Any]:
    """The ``options`` of a single-environment ``reset`` as a dict: None (no options) or a
    mapping; ``initial_state``, if given, a mapping of arrays (checked by the core). Anything
    else raises ``TypeError`` naming ``options``; unknown keys are ignored with a warning
    (Gymnasium's convention: ignored, but not silently)."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise TypeError(
            f"{what}: options must be None or a dict such as {{'initial_state': {{...}}}}, "
            f"got {type(options).__name__} {_short(options)}"
        )
    state = options.get("initial_state")
    if state is not None and not isinstance(state, Mapping):
        raise TypeError(
            f"{what}: options['initial_state'] must be a dict of arrays (ugv_pos, ugv_vel, "
            f"uav_pos, uav_heading), got {type(state).__name__} {_short(state)}"
        )
    unknown = [k for k in options if k != "initial_state"]
    if unknown:
        gymnasium.logger.warn(
            f"{what}: options: ignoring unknown keys {', '.join(sorted(map(repr, unknown)))}"
        )
    return dict(options)


def _short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters (an error message names, not dumps)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


# ---------------------------------------------------------------------- global state
def state_space(config: ReconConfig) -> spaces.Box:
    """Box of the global state (float32, the finite bounds of
    :func:`recon_env.task.observations.bounds`)."""
    N, M, b = config.n_ugv, config.n_uav, bounds(config)
    high = np.concatenate(
        [
            np.full(2 * N, b.pos),  # ugv_pos [m]
            np.full(2 * N, b.vel),  # ugv_vel [m/s]
            np.full(2 * N, b.pos),  # ugv_cen [m]
            np.full(2 * M, b.pos),  # uav_pos [m]
            np.ones(2 * M),  # uav cos, sin
            np.full(2, b.pos),  # c_hat [m]
            np.ones(1),  # k / K
        ]
    )
    low = -high
    low[-1] = 0.0
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


def state_dim(config: ReconConfig) -> int:
    """Length of the global state: 6 N + 4 M + 3."""
    return 6 * config.n_ugv + 4 * config.n_uav + 3


def state_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 of the global state (:func:`state_space`)."""
    box = state_space(config)
    return box.low, box.high


def global_state(
    core: ReconCore,
    config: ReconConfig,
    limits: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """(B, 6 N + 4 M + 3) float32: per environment the UGV positions, velocities and centroid
    estimates (N x 2 each), the UAV positions (M x 2), cos/sin headings (M x 2), c_hat (2)
    and k / episode_steps, clipped into ``limits`` (default :func:`state_limits`)."""
    if not core._ready:
        raise RuntimeError("reset the core before reading the global state")
    B = core.B
    th = core.uav_heading
    s = np.concatenate(
        [
            core.ugv_pos.reshape(B, -1),
            core.ugv_vel.reshape(B, -1),
            core.ugv_cen.reshape(B, -1),
            core.uav_pos.reshape(B, -1),
            np.stack((np.cos(th), np.sin(th)), axis=-1).reshape(B, -1),
            core.chat.reshape(B, -1),
            (np.asarray(core.k, dtype=np.float64) / config.episode_steps)[:, None],
        ],
        axis=1,
    )
    low, high = state_limits(config) if limits is None else limits
    return np.clip(s, low, high).astype(np.float32)


# ---------------------------------------------------------------------- one step
class EpisodeStep:
    """What one :meth:`Episodes.step` returns, per environment (B,) and per group (B, n).

    observations: {group: (B, n, D)} the API observations after the step (after the
    auto-reset, the first ones of the new episodes of ``reset_ids``). rewards: {group: (B, n)
    float64}, 0 for agents that were not acting with ``mask_inactive``. terminated,
    truncated, done: (B,) bool (``truncated`` False where ``terminated``). reset_ids: the
    environments reset by the auto-reset (None without it or when none ended);
    terminal_observations: their observations of the last step, every environment's rows
    ({group: (B, n, D)}, None when none was reset). infos: what ``infos=`` asked for,
    built before the auto-reset (None otherwise). alive: {group: (B, n) bool} the agents
    whose vehicle runs after the step, before any auto-reset (None without failures: every
    agent), for :meth:`Episodes.agent_ends`.
    """

    __slots__ = (
        "alive",
        "done",
        "infos",
        "observations",
        "reset_ids",
        "rewards",
        "terminal_observations",
        "terminated",
        "truncated",
    )

    def __init__(
        self,
        observations: dict[str, np.ndarray],
        rewards: dict[str, np.ndarray],
        terminated: np.ndarray,
        truncated: np.ndarray,
        done: np.ndarray,
    ) -> None:
        self.observations, self.rewards = observations, rewards
        self.terminated, self.truncated, self.done = terminated, truncated, done
        self.reset_ids: np.ndarray | None = None
        self.terminal_observations: dict[str, np.ndarray] | None = None
        self.infos: Any = None
        self.alive: dict[str, np.ndarray] | None = None


class Episodes:
    """B episodes of a :class:`BatchedTeam` under the rules of the module doc.

    team: the batched team (its learners, hooks and task options).
    seed: the base seed (environment b: ``seed + b``); None: fresh entropy, drawn at the
        first reset unless :meth:`set_seed` comes first.
    rngs: instead of ``seed``, one generator per environment (the soak run's own seeding).
    mask_inactive: the actions of agents that are not acting (failed, lost) are ignored and
        their rewards are 0 (the PettingZoo ParallelEnv, the TorchRL env); otherwise the
        actions go to the team as given.
    """

    def __init__(
        self,
        team: BatchedTeam,
        *,
        seed: int | None = None,
        rngs: Sequence[np.random.Generator] | None = None,
        mask_inactive: bool = False,
    ) -> None:
        if not isinstance(team, BatchedTeam):
            raise TypeError(f"Episodes: team must be a BatchedTeam, got {type(team).__name__}")
        self.team, self.B, self.config = team, team.B, team.config
        self.learners = team.learners
        self.mask_inactive = bool(mask_inactive)
        cfg, conditions = team.config, team.conditions
        #: whether agents can stop acting within an episode (failures, losses)
        self.faults = cfg.ugv_failure is not None or cfg.uav_lost is not None
        if conditions is not None:  # failures drawn per episode
            dist = conditions.distribution
            self.faults = dist.p_ugv_failure > 0 or dist.p_uav_lost > 0
        self.state_limits = state_limits(cfg)
        self.seed: int | None = None
        self.rngs: list[np.random.Generator] | None = None
        if rngs is not None:
            self.set_rngs(rngs)
        elif seed is not None:
            self.set_seed(seed)
        #: {group: (B, n) bool} the agents acting now (with ``faults``; else every agent)
        self.acting: dict[str, np.ndarray] = {}
        self._collisions = team.terminate_on_collision

    # ------------------------------------------------------------------ seeding
    def set_seed(self, seed: int | None) -> int:
        """New generators ``default_rng(seed + b)`` for the next resets; returns the seed
        (``None``: fresh entropy, :func:`resolve_seed`)."""
        self.seed = resolve_seed(seed)
        self.rngs = env_generators(self.seed, self.B)
        return self.seed

    def set_rngs(self, rngs: Sequence[np.random.Generator]) -> None:
        """One generator per environment for the next resets, instead of a base seed (a
        caller with its own seeding: the soak run, RLlib's runners); ``seed`` becomes None."""
        rngs = list(rngs)
        if len(rngs) != self.B:
            raise ValueError(f"Episodes: rngs: {self.B} generators, got {len(rngs)}")
        for b, rng in enumerate(rngs):
            if not isinstance(rng, np.random.Generator):
                raise TypeError(
                    f"Episodes: rngs[{b}]: a numpy.random.Generator, got {type(rng).__name__}"
                )
        self.seed, self.rngs = None, rngs

    # ------------------------------------------------------------------ resets
    @property
    def started(self) -> bool:
        """A reset has run (the state, the observations and the world exist)."""
        return self.team.core._ready

    def reset(self, env_ids: EnvIds = None, initial_states: InitialStates = None) -> None:
        """Reset every environment (None) or those of ``env_ids`` (distinct ids or a boolean
        mask, :func:`recon_env.sim.core.check_env_ids`), each with its own generator; the first
        reset resets every environment."""
        ids = check_env_ids(env_ids, self.B)
        if self.rngs is None:
            self.set_seed(None)
        rngs, team = self.rngs, self.team
        assert rngs is not None
        if ids is None or not self.started:
            team.reset(rngs, initial_states)
        elif len(ids):
            team.reset([rngs[b] for b in ids], initial_states, env_ids=ids)
        if self.faults:
            self.acting = self.alive()

    def reset_single(self, seed: int | None, options: Mapping[str, Any]) -> None:
        """The reset of a single-environment API (``reset(seed=..., options=...)``, B = 1):
        with ``seed`` a new generator ``default_rng(seed)``, else the running one;
        ``options`` as :func:`reset_options` returns them (``initial_state`` as
        :func:`recon_env.simulate` takes it)."""
        if seed is not None:
            self.set_seed(seed)
        state = options.get("initial_state")
        self.reset(None, None if state is None else [state])

    def reset_done(self, step: EpisodeStep) -> None:
        """The auto-reset: reset the environments whose episode ended at ``step``; sets its
        ``reset_ids``, ``terminal_observations`` (the observations of the last step) and
        ``observations`` (the new episodes' first ones in those rows)."""
        if not step.done.any():
            return
        ids = np.flatnonzero(step.done)
        step.terminal_observations = step.observations
        self.reset(ids)
        step.reset_ids = ids
        step.observations = self.team.api_observations()

    # ------------------------------------------------------------------ steps
    def step(
        self,
        actions: Mapping[str, Any],
        *,
        checked: bool = False,
        auto_reset: bool = False,
        infos: str | None = None,
        info_extra: Mapping[str, Sequence[Any]] | None = None,
        timings: dict[str, float] | None = None,
    ) -> EpisodeStep:
        """One step of every environment from ``{group: (B, n, dim)}`` raw actions of the
        learner groups (checked before anything changes, :meth:`BatchedTeam.check_actions`,
        unless ``checked``: the caller checked the groups, dtypes and shapes).

        ``infos``: a group whose per-slot info dicts (:func:`recon_env.task.infos.agent_infos`,
        with ``info_extra``) go to the result, built before the auto-reset. ``timings``: a
        dict to which the seconds spent are added, ``"simulate"`` (the checks and the team's
        step: physics, radio, autopilots, fused outputs) and ``"hooks"`` (observation and
        reward hooks outside the fused pass, clipping, casting, the ends)."""
        team = self.team
        t0 = time.perf_counter() if timings is not None else 0.0
        if not self.started:
            raise RuntimeError("call reset() before step()")
        if not checked:
            actions = team.check_actions(actions)
        acting = self._advance(actions)
        t1 = time.perf_counter() if timings is not None else 0.0
        out = EpisodeStep(team.api_observations(), self._rewards(acting), *self.ends())
        if self.faults:
            out.alive = self.acting  # replaced, never written, by the next step or reset
        if timings is not None:
            t2 = time.perf_counter()
            timings["simulate"] = timings.get("simulate", 0.0) + (t1 - t0)
            timings["hooks"] = timings.get("hooks", 0.0) + (t2 - t1)
        if infos is not None:
            out.infos = self.slot_infos(infos, info_extra)
        if auto_reset:
            self.reset_done(out)
        return out

    def step_single(self, actions: Mapping[str, np.ndarray]) -> tuple[dict, bool, bool]:
        """:meth:`step` of a one-environment batch from checked actions (B = 1, the
        single-environment APIs, every step), without the batch's arrays: returns the rewards
        {group: (1, n)}, terminated and truncated as Python bools (the rules of :meth:`ends`);
        the observations are the team's :meth:`BatchedTeam.api_observations`."""
        team = self.team
        rewards = self._rewards(self._advance(actions))
        terminated = self._collisions and bool(team.terminated()[0])
        return rewards, terminated, not terminated and team.truncated_at(0)

    def _advance(self, actions: Mapping[str, np.ndarray]) -> dict[str, np.ndarray] | None:
        """The team's step from checked actions under the acting rule; returns the agents
        that were acting in it with ``mask_inactive`` (None: every agent counts)."""
        team = self.team
        if not (self.faults and self.mask_inactive):
            team.step_checked(actions)
            if self.faults:
                self.acting = self.alive()
            return None
        acting = self.acting  # an agent that is not acting: its action (anything) is ignored
        team.step_checked(
            {g: np.where(acting[g][..., None], actions[g], 0.0) for g in self.learners}
        )
        self.acting = self.alive()
        return acting

    def _rewards(self, acting: dict[str, np.ndarray] | None) -> dict[str, np.ndarray]:
        """The step's rewards, 0 for the agents that were not ``acting`` in it."""
        rewards = self.team.rewards()
        if acting is None:
            return rewards
        return {g: np.where(acting[g], r, 0.0) for g, r in rewards.items()}

    def ends(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(terminated, truncated, done) of every environment now, (B,) bool each:
        terminated on a collision (``terminate_on_collision``), truncated at
        ``episode_steps`` unless terminated, done if either."""
        truncated = self.team.truncated()
        if not self._collisions:
            return np.zeros(self.B, dtype=bool), truncated, truncated
        terminated = self.team.terminated()
        truncated &= ~terminated
        return terminated, truncated, terminated | truncated

    def alive(self) -> dict[str, np.ndarray]:
        """{learner group: (B, n) bool} the agents whose vehicle runs (a copy)."""
        core = self.team.core
        alive = {"ugv": core.ugv_alive, "uav": core.uav_alive}
        return {g: np.array(alive[g], dtype=bool) for g in self.learners}

    def mask(self) -> dict[str, np.ndarray]:
        """{learner group: (B, n) bool} the agents acting now (new arrays)."""
        if self.faults:
            return {g: a.copy() for g, a in self.acting.items()}
        names = self.team.names
        return {g: np.ones((self.B, len(names[g])), dtype=bool) for g in self.learners}

    def agent_ends(
        self,
        terminated: np.ndarray,
        truncated: np.ndarray,
        alive: Mapping[str, np.ndarray] | None = None,
    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """{learner group: ((B, n) terminated, (B, n) truncated)} of each agent from the
        environments' ends: an agent whose vehicle is down terminates, the others end with
        their environment. ``alive``: the agents running (default: now; after an auto-reset
        pass the step's :attr:`EpisodeStep.alive`)."""
        out = {}
        for g, up in (self.alive() if alive is None else alive).items():
            term = terminated[:, None] | ~up
            out[g] = term, truncated[:, None] & ~term
        return out

    # ------------------------------------------------------------------ state, infos
    def state(self) -> np.ndarray:
        """(B, 6 N + 4 M + 3) float32: the global state now (:func:`global_state`)."""
        return global_state(self.team.core, self.config, self.state_limits)

    def slot_infos(
        self, group: str, extra: Mapping[str, Sequence[Any]] | None = None
    ) -> list[dict[str, Any]]:
        """One info dict per agent of ``group`` in every environment, slot ``b * n + i``
        (:func:`recon_env.task.infos.agent_infos`)."""
        team = self.team
        return agent_infos(team, group, team.metrics((group,)), extra)

    def infos_by_name(self) -> dict[str, dict[str, Any]]:
        """{agent name: info dict} of every learner of a one-environment batch
        (:func:`recon_env.task.infos.agent_infos_by_name`)."""
        team = self.team
        return agent_infos_by_name(team, self.learners, team.metrics(self.learners))

    def group_infos(self, group: str) -> list[dict[str, Any]]:
        """Per environment one info dict of ``group`` as one joint agent
        (:func:`recon_env.task.infos.group_infos`)."""
        team = self.team
        return group_infos(team, group, team.metrics((group,)))


class AgentEpisode:
    """One environment's episodes by agent name (the PettingZoo ParallelEnv's rules):
    :class:`Episodes` of a one-environment team with ``mask_inactive``, whose actions and
    results are ``{agent name: value}`` dicts of the live agents.

    ``possible_agents``: the learners' agents (:attr:`BatchedTeam.names` order); ``agents``:
    those still running in the episode (none before :meth:`reset` and after its end), a new
    list whenever it changes. Every dict a step returns is new, and so are the arrays in it
    (the observations are rows of the step's arrays, which no later step writes).
    """

    def __init__(self, team: BatchedTeam) -> None:
        if team.B != 1:
            raise ValueError(f"AgentEpisode: a team of one environment, not {team.B}")
        self.episodes = episodes = Episodes(team, mask_inactive=True)
        self.team, self.learners, self.faults = team, team.learners, episodes.faults
        names = team.names
        self.possible_agents = [a for g in self.learners for a in names[g]]
        self._possible = frozenset(self.possible_agents)
        self._group = {a: g for g, group in names.items() for a in group}
        # per learner group: its agents and the shape of their actions stacked
        self._gather = tuple((g, names[g], (len(names[g]), ACTION_DIM[g])) for g in self.learners)
        self._no_ends = dict.fromkeys(self.possible_agents, False)  # copied while none ends
        self.done = True  # no episode running: step() raises until reset()
        self._set_agents([])

    def unknown(self, agent: object) -> UnknownAgentError:
        """The error for a name that is not one of ``possible_agents``."""
        group = self._group.get(agent) if isinstance(agent, str) else None
        note = f" (its group {group!r} is not a learner here)" if group else ""
        return UnknownAgentError(agent, self.possible_agents, note)

    def _set_agents(self, agents: list[str]) -> None:
        self.agents, self._live = agents, frozenset(agents)
        self._all_live = len(agents) == len(self.possible_agents)

    def reset(self, seed: int | None, options: Mapping[str, Any]) -> tuple[dict, dict]:
        """:meth:`Episodes.reset_single`; returns the observations and infos by name."""
        self.episodes.reset_single(seed, options)
        self._set_agents(list(self.possible_agents))
        self.done = False
        return self._by_name(self.team.api_observations(), False), self.infos()

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, ...]:
        """One step from ``{agent: action}``, checked before anything changes
        (:meth:`actions`); returns PettingZoo's (observations, rewards, terminations,
        truncations, infos) of the agents live before it; then updates ``agents``."""
        if self.done:
            raise RuntimeError("the episode is over (or not started): call reset()")
        grouped = self.actions(actions)
        rewards, collided, truncated = self.episodes.step_single(grouped)
        if not self.agents:  # learners=(): the reference team alone
            out: tuple[dict, ...] = ({}, {}, {}, {}, {})
        elif self.faults:  # a failed UGV or a lost UAV terminates; the others run on
            ends = self.episodes.agent_ends(np.array([collided]), np.array([truncated]))
            terms = self._by_name({g: t for g, (t, _) in ends.items()}, True)
            truncs = self._by_name({g: t for g, (_, t) in ends.items()}, True)
            out = self._results(rewards, terms, truncs)
        elif self._all_live and not (collided or truncated):
            out = self._results(rewards, self._no_ends.copy(), self._no_ends.copy())
        else:
            out = self._results(
                rewards, dict.fromkeys(self.agents, collided), dict.fromkeys(self.agents, truncated)
            )
        if collided or truncated:
            self.done = True
            self._set_agents([])
        elif self.faults:
            self._set_agents([a for a in self.agents if not out[2][a]])
        return out

    def _results(self, rewards: dict, terms: dict, truncs: dict) -> tuple[dict, ...]:
        obs = self._by_name(self.team.api_observations(), False)
        return obs, self._by_name(rewards, True), terms, truncs, self.infos()

    def actions(self, actions: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """``{group: (1, n, dim)}`` arrays of a real dtype from ``{agent: action}``, the
        names, dtypes and shapes checked (the team checks that they are finite); any error
        names the agent. Agents that are not live (terminated earlier in the episode) may
        be given any action of the right shape and dtype, or none: it is ignored."""
        if type(actions) is not dict and not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        if self._all_live and actions.keys() == self._live:
            out = {}
            for g, names, shape in self._gather:  # every agent acts: one array per group
                try:
                    group = np.array(list(map(actions.__getitem__, names)))
                except (TypeError, ValueError):
                    break
                if group.dtype.kind not in REAL_KINDS or group.shape != shape:
                    break  # the checked path below names the agent
                out[g] = group[None]
            else:
                return out
        return self._checked_actions(actions)

    def _checked_actions(self, actions: Mapping[str, Any]) -> dict[str, np.ndarray]:
        for a in actions:
            if a not in self._possible:
                raise self.unknown(a)
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing action for agent {missing[0]!r} (missing: {missing})")
        out = {}
        for g, names, shape in self._gather:
            group = np.zeros((1, *shape))  # terminated agents: no action, or ignored
            for i, a in enumerate(names):
                if a not in self._live:  # terminated in this episode: no action, or ignored
                    continue
                try:
                    act = np.asarray(actions[a])
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"action of agent {a!r} is not numeric: {exc}") from None
                check_real(act, f"action of agent {a!r}")
                if act.shape != shape[1:]:
                    raise ValueError(
                        f"action of agent {a!r} has shape {act.shape}, expected {shape[1:]}"
                    )
                group[0, i] = act
            out[g] = group
        return out

    def _by_name(self, per_group: Mapping[str, np.ndarray], scalars: bool) -> dict[str, Any]:
        """{agent: value} of the live agents from {group: (1, n, ...) array}: each agent's
        row (a view), or with ``scalars`` a Python scalar; the groups' rows are the agents'
        in ``possible_agents`` order by construction (:attr:`BatchedTeam.names`)."""
        values: list[Any] = []
        for g in self.learners:
            values.extend(per_group[g].tolist()[0] if scalars else per_group[g][0])
        out = dict(zip(self.possible_agents, values, strict=True))
        return out if self._all_live else {a: out[a] for a in self.agents}

    def infos(self) -> dict[str, dict[str, Any]]:
        """{agent: info dict} of the live agents (:func:`agent_infos_by_name`)."""
        if not self.agents:
            return {}
        out = self.episodes.infos_by_name()
        return out if self._all_live else {a: out[a] for a in self.agents}


__all__ = [
    "AgentEpisode",
    "EpisodeStep",
    "Episodes",
    "env_generators",
    "global_state",
    "reset_options",
    "state_dim",
    "state_limits",
    "state_space",
]
