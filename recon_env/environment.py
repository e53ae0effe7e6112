"""The PettingZoo environments: :class:`ReconParallelEnv` and its AEC form :func:`env`."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from baselines.policies import uav_action_from_obs, ugv_action_from_obs
from recon_env.config import ReconConfig
from recon_env.core import ReconCore
from recon_env.hooks import (
    GROUPS,
    World,
    read_only,
    resolve_observation_fn,
    resolve_reward_fn,
)
from recon_env.observations import OnBoardObserver, bounds, uav_layout, ugv_layout
from recon_env.rollout import resolve_seed

ENV_ID = "recon_env/Recon-v0"


class ReconParallelEnv(ParallelEnv):
    """UGV flock and UAV orbiters over a TDMA radio (MODEL.md), as a PettingZoo ParallelEnv.

    ## Description
    N ground vehicles (UGVs) reach velocity consensus and keep their distances with potential
    forces, using only TDMA-delayed tables of their neighbours' states; M aerial vehicles
    (UAVs) fly at constant speed V and must circle the UGVs' centroid, as they estimate it
    from the same broadcasts, at radii d_m, without colliding. One step is T seconds (1 ms on
    the paper preset); the order of a step is MODEL.md section 4: broadcast, observe and act,
    advance.

    ## Agents
    ``ugv_0 .. ugv_{N-1}`` and ``uav_0 .. uav_{M-1}`` of the groups named in ``learners``.
    A group that is not a learner is flown inside the environment by its reference controller
    (the paper's analytic controller, acting from the same on-board observation), exactly as in
    :func:`recon_env.simulate`. With ``learners=()`` there are no agents and ``step({})``
    replays the reference team.

    ## Action space
    - UGV: ``Box(-alpha_max, alpha_max, (2,), float32)``, acceleration (x, y) in m/s^2.
    - UAV: ``Box(-omega_max, omega_max, (1,), float32)``, turn rate in rad/s.
    With ``normalize_actions=True`` both are ``Box(-1, 1)`` scaled to those bounds. Finite
    actions outside the box are clipped (``infos[agent]["action_clipped"]``); NaN or inf, a
    wrong shape, a missing or an unknown agent raise ``ValueError`` naming the agent, and the
    state is left unchanged.

    ## Observation space
    By default each agent's on-board data, egocentric (translated to the agent, world axes),
    float32, with finite bounds; the layout is in :mod:`recon_env.observations` and by name in
    :meth:`observation_layout`. UGV (9 + 8 (N-1) values): own velocity [m/s], own centroid
    estimate [m], own table entry [m, m/s, steps], and per other UGV its delayed table entry:
    position [m], velocity [m/s], centroid estimate [m], age [steps], neighbour mask. UAV
    (9 + 5 (M-1)): p - c_hat now and one step ago [m], heading cos/sin, the c_hat increment
    [m], its orbit radius [m], and per other UAV its relative position [m], velocity [m/s] and
    a mask (1 within R_c; slots beyond R_c are zero). ``observation_fn`` replaces it.

    ## Rewards
    ``reward_fn`` (default ``"default"``: :class:`recon_env.hooks.TeamReward`, i.e.
    ``uav_orbit`` for UAVs and ``ugv_flock`` for UGVs); see :mod:`recon_env.hooks`.

    ## Episode end
    Truncation for every agent after ``episode_steps`` steps (3000 on the paper preset).
    With ``terminate_on_collision=True`` every agent terminates when two UGVs come closer than
    ``ugv_collision_radius`` or two UAVs closer than ``uav_collision_radius``.

    ## Arguments
    config: a :class:`ReconConfig` (default: the paper preset); ``**overrides`` are applied
        to it (unknown names raise ``TypeError``).
    learners: groups acting through the API, any of ``("ugv", "uav")``.
    observation_fn, reward_fn: hooks or registered names (:mod:`recon_env.hooks`).
    render_mode: None, ``"rgb_array"`` or ``"human"``.
    normalize_actions: expose [-1, 1] action boxes.
    terminate_on_collision, ugv_collision_radius [m], uav_collision_radius [m]: see above.
    observation_dtype: ``numpy.float32`` (default) or ``numpy.float64``.
    max_cycles: alias of ``episode_steps`` (what ``pettingzoo.make`` passes).

    ## Info
    UGV: ``action_clipped``, ``ages`` (of its table entries about the other UGVs, steps),
    ``min_distance`` [m], ``velocity_error`` [m/s] (to the team mean). UAV:
    ``action_clipped``, ``radius_error`` [m], ``avoiding`` (A_m of M13 non-empty),
    ``min_separation`` [m], ``omega`` applied [rad/s]. Every agent: ``step``.

    ## Version history
    v0: first release.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "recon_env/Recon-v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 25,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        config: ReconConfig | None = None,
        *,
        learners: Iterable[str] = GROUPS,
        observation_fn: Any = None,
        reward_fn: Any = None,
        render_mode: str | None = None,
        normalize_actions: bool = False,
        terminate_on_collision: bool = False,
        ugv_collision_radius: float = 0.05,
        uav_collision_radius: float = 0.02,
        observation_dtype: Any = np.float32,
        max_cycles: int | None = None,
        **overrides: Any,
    ) -> None:
        cfg = ReconConfig.paper() if config is None else config
        if not isinstance(cfg, ReconConfig):
            raise TypeError(f"config must be a ReconConfig, got {type(cfg).__name__}")
        if max_cycles is not None:
            overrides["episode_steps"] = max_cycles
        self.config = cfg.replace(**overrides) if overrides else cfg
        learners = tuple(learners) if not isinstance(learners, str) else (learners,)
        for g in learners:
            if g not in GROUPS:
                raise ValueError(f"learners: unknown group {g!r}; choose from {GROUPS}")
        if len(set(learners)) != len(learners):
            raise ValueError(f"learners: repeated group in {learners}")
        self.learners = tuple(g for g in GROUPS if g in learners)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: {render_mode!r} is not one of {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self.normalize_actions = bool(normalize_actions)
        self.terminate_on_collision = bool(terminate_on_collision)
        for name, value in (
            ("ugv_collision_radius", ugv_collision_radius),
            ("uav_collision_radius", uav_collision_radius),
        ):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value!r}")
        self.ugv_collision_radius = float(ugv_collision_radius)
        self.uav_collision_radius = float(uav_collision_radius)
        self.observation_dtype = np.dtype(observation_dtype)
        if self.observation_dtype not in (np.float32, np.float64):
            raise ValueError(f"observation_dtype: float32 or float64, got {observation_dtype!r}")
        self.observation_fn = resolve_observation_fn(observation_fn)
        self.reward_fn = resolve_reward_fn(reward_fn)

        cfg, N, M = self.config, self.config.n_ugv, self.config.n_uav
        self._names = {"ugv": [f"ugv_{i}" for i in range(N)], "uav": [f"uav_{m}" for m in range(M)]}
        self.possible_agents = [a for g in self.learners for a in self._names[g]]
        self._agent_index = {a: (g, i) for g in GROUPS for i, a in enumerate(self._names[g])}
        self._scale = {"ugv": cfg.alpha_max, "uav": cfg.omega_max}
        self._act_shape = {"ugv": (2,), "uav": (1,)}
        obs_spaces = self.observation_fn.spaces(cfg)
        self._group_obs_space = {
            g: spaces.Box(
                low=obs_spaces[g].low.astype(self.observation_dtype),
                high=obs_spaces[g].high.astype(self.observation_dtype),
                dtype=self.observation_dtype,
            )
            for g in self.learners
        }
        self._obs_spaces: dict[str, spaces.Box] = {}
        self._act_spaces: dict[str, spaces.Box] = {}
        for a in self.possible_agents:
            g = self._agent_index[a][0]
            box = self._group_obs_space[g]
            self._obs_spaces[a] = spaces.Box(box.low, box.high, dtype=self.observation_dtype)
            bound = 1.0 if self.normalize_actions else self._scale[g]
            self._act_spaces[a] = spaces.Box(-bound, bound, self._act_shape[g], np.float32)
        b = bounds(cfg)
        state_high = np.concatenate(
            [
                np.full(6 * N, b.pos),  # ugv_pos, ugv_cen (and vel below)
                np.full(2 * M, b.pos),  # uav_pos
                np.ones(2 * M),  # uav cos, sin
                np.full(2, b.pos),  # c_hat
                np.ones(1),  # k / K
            ]
        )
        state_high[2 * N : 4 * N] = b.vel
        state_low = -state_high
        state_low[-1] = 0.0
        self.state_space = spaces.Box(
            state_low.astype(np.float32), state_high.astype(np.float32), dtype=np.float32
        )

        self._core = ReconCore(cfg, 1)
        self._observer = OnBoardObserver(cfg)
        self._layouts = {"ugv": ugv_layout(cfg), "uav": uav_layout(cfg)}
        self._rng: np.random.Generator | None = None
        self._renderer: Any = None
        self.agents: list[str] = []
        self._done = True

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_spaces[agent]

    def observation_layout(self, agent: str) -> dict[str, slice]:
        """Name -> slice of the agent's observation vector."""
        group = self._group_of(agent)
        layout = getattr(self.observation_fn, "layout", None)
        if layout is None:
            raise NotImplementedError(
                f"observation_fn {type(self.observation_fn).__name__} declares no layout"
            )
        return layout(group, self.config)

    def _group_of(self, agent: str) -> str:
        if agent not in self._agent_index:
            raise ValueError(f"unknown agent {agent!r}")
        return self._agent_index[agent][0]

    @property
    def k(self) -> int:
        """Current step k."""
        return int(self._core.k[0]) if self._core._ready else 0

    @property
    def core(self) -> ReconCore:
        """The simulator core (B = 1) holding the state; read it, do not write it."""
        return self._core

    # ------------------------------------------------------------------ episode
    def reset(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Start an episode. ``options={"initial_state": {...}}`` as in :func:`simulate`.

        With ``seed`` the initial draw is ``numpy.random.default_rng(seed)``'s, the same as
        ``simulate(seed=seed)``; without it the environment's own generator continues.
        """
        options = dict(options or {})
        unknown = set(options) - {"initial_state"}
        if unknown:  # Gymnasium convention: other options are ignored, but not silently
            gymnasium.logger.warn(f"reset options: ignoring unknown keys {sorted(unknown)}")
        if seed is not None:
            self._rng = np.random.default_rng(resolve_seed(seed))
        elif self._rng is None:
            self._rng = np.random.default_rng(resolve_seed(None))
        state = options.get("initial_state")
        self._core.reset([self._rng], None if state is None else [state])
        B, N, M = 1, self.config.n_ugv, self.config.n_uav
        self._alpha = np.zeros((B, N, 2))
        self._omega = np.zeros((B, M))
        self._clipped = dict.fromkeys(self.possible_agents, False)
        self.agents = list(self.possible_agents)
        self._done = False
        self._observe()
        return self._agent_obs(), self._infos()

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if self._done:
            raise RuntimeError("the episode is over (or not started): call reset()")
        alpha, omega = self._actions(actions)  # validates everything before any change
        self._alpha, self._omega = self._core.advance(alpha, omega)
        self._observe()
        k = self.k
        rewards = self._rewards()
        collided = False
        if self.terminate_on_collision:
            collided = bool(
                (self._world.ugv_separation() < self.ugv_collision_radius).any()
                or (self._world.uav_separation() < self.uav_collision_radius).any()
            )
        truncated = k >= self.config.episode_steps
        obs, infos = self._agent_obs(), self._infos()
        terminations = dict.fromkeys(self.agents, collided)
        truncations = dict.fromkeys(self.agents, truncated and not collided)
        if collided or truncated:
            self._done = True
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    # ------------------------------------------------------------------ internals
    def _actions(self, actions: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        for a in actions:
            if a not in self._agent_index:
                raise ValueError(f"unknown agent {a!r} in actions")
            if a not in self.agents:
                raise ValueError(f"agent {a!r} is not acting in this environment")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing action for agent {missing[0]!r} (missing: {missing})")
        acts: dict[str, np.ndarray] = {}  # group -> (1, n, action dim), physical units
        if "ugv" not in self.learners:
            acts["ugv"] = self._ref_alpha
        if "uav" not in self.learners:
            acts["uav"] = self._ref_omega[..., None]
        clipped: dict[str, bool] = {}
        for g in self.learners:
            names = self._names[g]
            shape = self._act_shape[g]
            group = np.empty((len(names), *shape))
            for i, a in enumerate(names):
                try:
                    act = np.asarray(actions[a], dtype=np.float64)
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"action of agent {a!r} is not numeric: {exc}") from None
                if act.shape != shape:
                    raise ValueError(
                        f"action of agent {a!r} has shape {act.shape}, expected {shape}"
                    )
                group[i] = act
            finite = np.isfinite(group).all(axis=-1)
            if not finite.all():
                bad = names[int(np.argmin(finite))]
                raise ValueError(f"action of agent {bad!r} is not finite: {actions[bad]!r}")
            bound = 1.0 if self.normalize_actions else self._scale[g]
            over = (np.abs(group) > bound).any(axis=-1)
            clipped.update(zip(names, over.tolist(), strict=True))
            group = np.clip(group, -bound, bound)
            if self.normalize_actions:
                group = group * self._scale[g]
            acts[g] = group[None]
        self._clipped = clipped
        return acts["ugv"], acts["uav"][..., 0]

    def _observe(self) -> None:
        """Default observations, the autopilots' next actions and the world view."""
        core, cfg = self._core, self.config
        ugv_obs = self._observer.ugv(core)
        uav_obs = self._observer.uav(core)
        self._ref_omega, avoiding = uav_action_from_obs(uav_obs, cfg, self._layouts["uav"])
        if "ugv" not in self.learners:
            self._ref_alpha = ugv_action_from_obs(ugv_obs, cfg, self._layouts["ugv"])
        ro = read_only
        self._world = World(
            config=cfg,
            k=ro(core.k),
            ugv_pos=ro(core.ugv_pos),
            ugv_vel=ro(core.ugv_vel),
            ugv_cen=ro(core.ugv_cen),
            adjacency=ro(core.adjacency),
            uav_pos=ro(core.uav_pos),
            uav_heading=ro(core.uav_heading),
            uav_chat=ro(core.chat),
            ugv_alpha=ro(self._alpha),
            uav_omega=ro(self._omega),
            uav_avoiding=ro(avoiding),
            ugv_obs=ro(ugv_obs),
            uav_obs=ro(uav_obs),
            ugv_tables=core.ugv_view(),
        )

    def _agent_obs(self) -> dict[str, np.ndarray]:
        if not self.agents:
            return {}
        out = self.observation_fn(self._world)
        result = {}
        for g in self.learners:
            box = self._group_obs_space[g]
            arr = np.nan_to_num(np.asarray(out[g][0], dtype=np.float64), nan=0.0)
            arr = np.clip(arr, box.low, box.high).astype(self.observation_dtype)
            result.update(zip(self._names[g], arr, strict=True))
        return result

    def _rewards(self) -> dict[str, float]:
        if not self.agents:
            return {}
        r = self.reward_fn(self._world)
        out = {}
        for a in self.agents:
            g, i = self._agent_index[a]
            arr = r.get(g)
            value = 0.0 if arr is None else float(np.asarray(arr)[0, i])
            if not np.isfinite(value):
                raise FloatingPointError(f"reward_fn returned {value} for agent {a!r}")
            out[a] = value
        return out

    def _infos(self) -> dict[str, dict]:
        if not self.agents:
            return {}
        w, k = self._world, self.k
        ugv_sep = w.ugv_separation()[0]
        dev = w.ugv_vel[0] - w.ugv_vel[0].mean(axis=0)
        vel_err = np.sqrt(np.einsum("ic,ic->i", dev, dev))
        ages = w.ugv_obs[0][:, self._layouts["ugv"]["nbr_age"]].astype(np.int64)
        rad = w.uav_radius_error()[0]
        uav_sep = w.uav_separation()[0]
        infos = {}
        for a in self.agents:
            g, i = self._agent_index[a]
            if g == "ugv":
                infos[a] = {
                    "step": k,
                    "action_clipped": self._clipped.get(a, False),
                    "ages": ages[i],
                    "min_distance": float(ugv_sep[i]),
                    "velocity_error": float(vel_err[i]),
                }
            else:
                infos[a] = {
                    "step": k,
                    "action_clipped": self._clipped.get(a, False),
                    "radius_error": float(rad[i]),
                    "avoiding": bool(w.uav_avoiding[0, i]),
                    "min_separation": float(uav_sep[i]),
                    "omega": float(w.uav_omega[0, i]),
                }
        return infos

    # ------------------------------------------------------------------ global state
    def state(self) -> np.ndarray:
        """Global state for centralized critics, float32 in ``state_space``: UGV positions,
        velocities, centroid estimates (N x 2 each), UAV positions (M x 2), UAV cos/sin
        headings (M x 2), c_hat (2), k / episode_steps."""
        if not self._core._ready:
            raise RuntimeError("call reset() before state()")
        c = self._core
        th = c.uav_heading[0]
        s = np.concatenate(
            [
                c.ugv_pos[0].ravel(),
                c.ugv_vel[0].ravel(),
                c.ugv_cen[0].ravel(),
                c.uav_pos[0].ravel(),
                np.stack((np.cos(th), np.sin(th)), axis=-1).ravel(),
                c.chat[0],
                [self.k / self.config.episode_steps],
            ]
        )
        return np.clip(s, self.state_space.low, self.state_space.high).astype(np.float32)

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; returning None")
            return None
        if not self._core._ready:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from recon_env.render import Renderer

            self._renderer = Renderer(self.config, human=self.render_mode == "human")
        frame = self._renderer.draw(self._core, self._world.uav_avoiding[0])
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_renderer"] = None  # figures are not part of the simulation
        return state


def parallel_env(**kwargs: Any) -> ReconParallelEnv:
    """``ReconParallelEnv(**kwargs)`` (PettingZoo's module-level constructor)."""
    return ReconParallelEnv(**kwargs)


def env(**kwargs: Any):
    """The AEC form: PettingZoo's parallel-to-AEC conversion with its order enforcing."""
    return parallel_to_aec(ReconParallelEnv(**kwargs))
