"""The PettingZoo environments: :class:`ReconParallelEnv` and its AEC form :func:`env`."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore
from recon_env.task.episode import AgentEpisode, reset_options, state_space
from recon_env.task.hooks import GROUPS, World
from recon_env.task.team import BatchedTeam, TaskOptions, split_task_keywords

ENV_ID = "recon_env/Recon-v1"  # the newest version: parallel_env() and env() build it
ENV_ID_V0 = "recon_env/Recon-v0"  # physical action boxes by default (see the version history)
#: ``metadata["name"]`` of each registered id: PettingZoo's style (``pistonball_v6``), no
#: slash, so that a script saving under the name writes one file, not a folder.
ENV_NAMES = {ENV_ID: "recon_v1", ENV_ID_V0: "recon_v0"}
TRAIL = 30  # steps of UAV path kept for rendering


class ReconParallelEnv(ParallelEnv):
    """UGV flock and UAV orbiters over a TDMA radio (docs/model.md), as a PettingZoo ParallelEnv.

    ## Description
    N ground vehicles (UGVs) reach velocity consensus and keep their distances with potential
    forces, using only TDMA-delayed tables of their neighbours' states; M aerial vehicles
    (UAVs) fly at constant speed V and must circle the UGVs' centroid, as they estimate it
    from the same broadcasts, at radii d_m, without colliding. One step is T seconds (1 ms on
    the paper preset); the order of a step is docs/model.md, one step: broadcast, observe and act,
    advance.

    ## Agents
    ``ugv_0 .. ugv_{N-1}`` and ``uav_0 .. uav_{M-1}`` of the groups named in ``learners``.
    A group that is not a learner is flown inside the environment by its reference controller
    (the paper's analytic controller, acting from the same on-board observation), exactly as in
    :func:`recon_env.simulate`. With ``learners=()`` there are no agents and ``step({})``
    replays the reference team.

    ## Action space
    - UGV: ``Box(-1, 1, (2,), float32)``, acceleration (x, y) scaled to +-alpha_max [m/s^2].
    - UAV: ``Box(-1, 1, (1,), float32)``, turn rate scaled to +-omega_max [rad/s].
    With ``normalize_actions=False`` (the default of ``recon_env/Recon-v0``) the boxes are
    physical: ``Box(-alpha_max, alpha_max, (2,))`` in m/s^2 and ``Box(-omega_max, omega_max,
    (1,))`` in rad/s. Finite actions outside the box are clipped
    (``infos[agent]["action_clipped"]``). An action must be real numbers: a float, integer or
    bool dtype (bool as 0 or 1, as Gymnasium's ``Box.contains`` takes it); NaN or inf,
    another dtype (complex numbers, strings, dates, objects), a wrong shape or a missing
    agent raise ``ValueError`` naming the agent, and the state is left unchanged.
    A name that is not one of ``possible_agents`` raises :class:`recon_env.UnknownAgentError`
    (a ``KeyError`` and a ``ValueError``). Actions for agents that terminated earlier in the
    episode (a failed UGV, a lost UAV) are accepted and ignored, as PettingZoo's
    ``aec_to_parallel`` sends them.

    ## Observation space
    By default each agent's on-board data, egocentric (translated to the agent, world axes),
    float32, with finite bounds; the layout is in :mod:`recon_env.task.observations` and by name in
    :meth:`observation_layout`. UGV (9 + 8 S values): own velocity [m/s], own centroid
    estimate [m], own table entry [m, m/s, steps], and S neighbour slots (the UGV's neighbours
    in increasing index; S = N - 1 on the complete graph and for ``graph="knearest"``, the
    largest degree otherwise, e.g. 2 on a ring), each with the delayed table entry: position
    [m], velocity [m/s], centroid estimate [m], age [steps], neighbour mask. UAV
    (9 + 5 (M-1)): p - c_hat now and one step ago [m], heading cos/sin, the c_hat increment
    [m], its orbit radius [m], and per other UAV its relative position [m], velocity [m/s] and
    a mask (1 within R_c; slots beyond R_c are zero). ``observation_fn`` replaces it.

    ## Rewards
    ``reward_fn`` (default ``"default"``: :class:`recon_env.task.hooks.TeamReward`, i.e.
    ``uav_orbit`` for UAVs and ``ugv_flock`` for UGVs); see :mod:`recon_env.task.hooks`.

    ## Episode end
    Truncation for every agent after ``episode_steps`` steps (3000 on the paper preset).
    A UGV that fails (``ugv_failure``) or a UAV that is lost (``uav_lost``) terminates at
    that step and leaves ``agents``; the others keep running (docs/faults.md).
    With ``terminate_on_collision=True`` every agent terminates when two UGVs come closer than
    ``ugv_collision_radius`` or two UAVs closer than ``uav_collision_radius``.

    ## Arguments
    config: a :class:`ReconConfig` (default: the paper preset).
    learners: groups acting through the API, any of ``("ugv", "uav")``.
    options: a :class:`recon_env.task.team.TaskOptions` (default ``TaskOptions()``).
    render_mode: None, ``"rgb_array"`` (:meth:`render` returns the frame) or ``"human"``
        (a matplotlib window, drawn by :meth:`step` itself; a warning when there is no
        display to show it on). Only what changes is redrawn (:mod:`recon_env.eval.render`).
    render_every: with ``"human"``, draw every ``render_every``-th step (and the last of the
        episode); the default 1 draws every step. An int >= 1.
    max_cycles: alias of ``episode_steps`` (what ``pettingzoo.make`` passes).
    ``**fields``: :class:`TaskOptions` fields (``observation_fn``, ``reward_fn``: hooks or
        registered names of :mod:`recon_env.task.hooks`; ``normalize_actions`` (default True);
        ``terminate_on_collision``, ``ugv_collision_radius`` [m], ``uav_collision_radius``
        [m]: see above; ``observation_dtype``: ``numpy.float32`` (default) or
        ``numpy.float64``), applied over ``options``, and :class:`ReconConfig` fields,
        applied over ``config``. Any other name raises ``TypeError`` listing the valid ones.

    ## Info
    :data:`recon_env.task.infos.INFO_KEYS`, built by :func:`recon_env.task.infos.agent_infos` as in
    the Gymnasium views and the SB3 VecEnv. UGV: ``action_clipped``, ``ages`` (of its
    neighbour-slot table entries, steps), ``min_distance`` [m], ``velocity_error`` [m/s] (to
    the team mean). UAV: ``action_clipped``, ``radius_error`` [m], ``avoiding`` (A_m of M13
    non-empty), ``min_separation`` [m], ``omega`` applied [rad/s]. Every agent: ``step``.

    ## Version history
    v1 (``recon_env/Recon-v1``; ``parallel_env()``, ``env()`` and ``ReconParallelEnv(...)``
    itself): ``normalize_actions`` defaults to True, i.e. [-1, 1] action boxes, the default of
    the Gymnasium views and the SB3 VecEnv. Everything else is v0's.
    v0 (``recon_env/Recon-v0``, still registered; ``parallel_env_v0()``, ``env_v0()``):
    physical action boxes by default (+-alpha_max m/s^2, +-omega_max rad/s; ``1e4`` and
    ``300`` on the paper preset). Before the first tagged release, the UGV
    observation on graphs other than the complete one changed from N - 1 slots (every other
    UGV, zero for non-neighbours) to S neighbour slots; on the complete graph (the paper
    preset) it is unchanged.
    Metadata (both versions, the dynamics unchanged): ``metadata["name"]`` is PettingZoo's
    style without a slash, ``"recon_v1"`` (``"recon_v0"``), so that a script saving under
    the name writes a file, not a folder; it was the registered id ``"recon_env/Recon-v1"``
    (``"recon_env/Recon-v0"``), which ``metadata["id"]`` keeps (:data:`ENV_NAMES`).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": ENV_NAMES[ENV_ID],
        "id": ENV_ID,  # the registered id, which metadata["name"] was (see the version history)
        "render_modes": ["human", "rgb_array"],
        "render_fps": 25,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        config: ReconConfig | None = None,
        *,
        learners: Iterable[str] = GROUPS,
        options: TaskOptions | None = None,
        render_mode: str | None = None,
        render_every: int = 1,
        max_cycles: int | None = None,
        **fields: Any,
    ) -> None:
        if max_cycles is not None:
            fields["episode_steps"] = max_cycles
        own = ("config", "learners", "options", "render_mode", "render_every", "max_cycles")
        self.config, self.options = split_task_keywords(
            "ReconParallelEnv", config, fields, options, own
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: {render_mode!r} is not one of {self.metadata['render_modes']}"
            )
        if (
            isinstance(render_every, bool)
            or not isinstance(render_every, int | np.integer)
            or render_every < 1
        ):
            raise ValueError(f"render_every: must be an int >= 1 (steps), got {render_every!r}")
        self.render_mode, self.render_every = render_mode, int(render_every)
        self._team = team = BatchedTeam(self.config, 1, learners=learners, options=self.options)
        self._episode = AgentEpisode(team)
        self._episodes = self._episode.episodes
        self.learners, self.normalize_actions = team.learners, team.normalize_actions
        self.observation_dtype = team.observation_dtype
        self.observation_fn, self.reward_fn = team.observation_fn, team.reward_fn
        self.possible_agents = self._episode.possible_agents
        self.agents: list[str] = []
        # one Box object per agent (each samples from its own generator)
        groups = {a: g for g in self.learners for a in team.names[g]}
        self._obs_spaces = {a: team.observation_space(g) for a, g in groups.items()}
        self._act_spaces = {a: team.action_space(g) for a, g in groups.items()}
        self.state_space = state_space(self.config)
        self._renderer: Any = None

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        """The agent's observation Box; an unknown name raises :class:`UnknownAgentError`."""
        return self._space(self._obs_spaces, agent)

    def action_space(self, agent: str) -> spaces.Box:
        """The agent's action Box; an unknown name raises :class:`UnknownAgentError`."""
        return self._space(self._act_spaces, agent)

    def _space(self, boxes: dict[str, spaces.Box], agent: str) -> spaces.Box:
        try:
            return boxes[agent]
        except (KeyError, TypeError):
            raise self._episode.unknown(agent) from None

    def observation_layout(self, agent: str) -> dict[str, slice]:
        """Name -> slice of the agent's observation vector."""
        self._space(self._obs_spaces, agent)
        layout = getattr(self.observation_fn, "layout", None)
        if layout is None:
            raise NotImplementedError(
                f"observation_fn {type(self.observation_fn).__name__} declares no layout"
            )
        return layout("ugv" if agent in self._team.names["ugv"] else "uav", self.config)

    @property
    def k(self) -> int:
        """Current step k."""
        return int(self.core.k[0]) if self.core._ready else 0

    @property
    def core(self) -> ReconCore:
        """The simulator core (B = 1) holding the state; read it, do not write it."""
        return self._team.core

    @property
    def world(self) -> World:
        """The read-only world view of the current step (what the hooks see)."""
        return self._team.world

    # ------------------------------------------------------------------ episode
    def reset(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Start an episode. ``options={"initial_state": {...}}`` as in :func:`simulate`.

        With ``seed`` the initial draw is ``numpy.random.default_rng(seed)``'s, the same as
        ``simulate(seed=seed)``; without it the environment's own generator continues.
        """
        out = self._episode.reset(seed, reset_options(options, "ReconParallelEnv.reset"))
        self._trail = deque([self.core.uav_pos[0].copy()], maxlen=TRAIL)
        self.agents = self._episode.agents
        return out

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        # validates everything before any change (:meth:`AgentEpisode.actions`, the team)
        out = self._episode.step(actions)
        self.agents = self._episode.agents
        if self.render_mode is not None:
            self._trail.append(self.core.uav_pos[0].copy())
            if self.render_mode == "human" and (
                self._episode.done or self.k % self.render_every == 0
            ):
                self.render()
        return out

    # ------------------------------------------------------------------ global state
    def state(self) -> np.ndarray:
        """Global state for centralized critics, float32 in ``state_space``: UGV positions,
        velocities, centroid estimates (N x 2 each), UAV positions (M x 2), UAV cos/sin
        headings (M x 2), c_hat (2), k / episode_steps."""
        if not self.core._ready:
            raise RuntimeError("call reset() before state()")
        return self._episodes.state()[0]

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; returning None")
            return None
        if not self.core._ready:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from recon_env.eval.render import Renderer

            self._renderer = Renderer(self.config, human=self.render_mode == "human")
        return self._renderer.draw(
            self.core,
            self._team.world.uav_avoiding[0],
            list(self._trail),
            frame=self.render_mode == "rgb_array",
        )

    def policy_fit(self) -> dict:
        """What a policy fitted to this env needs (``MLPPolicy.for_env``): the batched team,
        how to name this env in a message, the learners' agent names and the joint width."""
        team = self._team
        agents = {g: [a for a in self.possible_agents if a in team.names[g]] for g in self.learners}
        return {"team": team, "what": "the PettingZoo env", "agents": agents, "joint": None}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_renderer"] = None  # figures are not part of the simulation
        return state


def parallel_env(**kwargs: Any) -> ReconParallelEnv:
    """``recon_env/Recon-v1``: ``ReconParallelEnv(**kwargs)`` (PettingZoo's module-level
    constructor; the newest version)."""
    return ReconParallelEnv(**kwargs)


def env(**kwargs: Any):
    """The AEC form of ``recon_env/Recon-v1``: PettingZoo's parallel-to-AEC conversion with
    its order enforcing."""
    return parallel_to_aec(ReconParallelEnv(**kwargs))


def parallel_env_v0(**kwargs: Any) -> ReconParallelEnv:
    """``recon_env/Recon-v0``: v1 with physical action boxes by default
    (``normalize_actions=False`` unless given, or unless an ``options`` object decides)."""
    if "options" not in kwargs:
        kwargs.setdefault("normalize_actions", False)
    par = ReconParallelEnv(**kwargs)
    par.metadata = {**par.metadata, "name": ENV_NAMES[ENV_ID_V0], "id": ENV_ID_V0}
    return par


def env_v0(**kwargs: Any):
    """The AEC form of ``recon_env/Recon-v0``."""
    return parallel_to_aec(parallel_env_v0(**kwargs))
