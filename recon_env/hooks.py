"""Observation and reward hooks: the read-only world view and the built-in functions.

A hook sees a :class:`World`, a read-only snapshot of every environment of a batch (B = 1 for
the ParallelEnv) after a step, and returns per-group arrays:

- an **observation hook** is an object with ``spaces(config) -> {"ugv": Box, "uav": Box}``
  (it declares its spaces) and ``__call__(world) -> {"ugv": (B, N, D_ugv), "uav": (B, M,
  D_uav)}``; optionally ``layout(group, config) -> dict[str, slice]``;
- a **reward hook** is a callable ``reward(world) -> {"ugv": (B, N), "uav": (B, M)}``
  (a group it leaves out is paid 0).

Hooks may be given as objects or by registered name (:data:`OBSERVATIONS`, :data:`REWARDS`,
extended with :func:`register_observation` and :func:`register_reward`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

from recon_env.config import ReconConfig
from recon_env.core import UGVView
from recon_env.observations import uav_layout, uav_limits, ugv_layout, ugv_limits

GROUPS = ("ugv", "uav")


def read_only(a: np.ndarray) -> np.ndarray:
    """A non-writeable view of an array (no copy)."""
    v = np.asarray(a).view()
    v.flags.writeable = False
    return v


@dataclass(frozen=True)
class World:
    """Read-only snapshot of B environments after a step (SI units; arrays not writeable).

    config: the model. k: (B,) current step.
    ugv_pos, ugv_vel, ugv_cen: (B, N, 2) true r_i(k) [m], u_i(k) [m/s], estimates c_i(k) [m].
    adjacency: (B, N, N) bool UGV graph.
    uav_pos: (B, M, 2) [m]; uav_heading: (B, M) [rad]; uav_chat: (B, 2) c_hat(k) of M9 [m].
    ugv_alpha: (B, N, 2) acceleration applied over the last step [m/s^2] (0 after reset).
    uav_omega: (B, M) turn rate applied over the last step [rad/s] (0 after reset).
    uav_avoiding: (B, M) bool, A_m of M13 non-empty now (whoever flies the UAV).
    ugv_obs, uav_obs: (B, N, D), (B, M, D) the default on-board observations, float64
        (layouts: :func:`recon_env.observations.ugv_layout`, ``uav_layout``).
    ugv_tables: the UGVs' TDMA tables (:class:`recon_env.core.UGVView`), valid during the
        step the World belongs to (read them in the hook, do not keep them).
    """

    config: ReconConfig
    k: np.ndarray
    ugv_pos: np.ndarray
    ugv_vel: np.ndarray
    ugv_cen: np.ndarray
    adjacency: np.ndarray
    uav_pos: np.ndarray
    uav_heading: np.ndarray
    uav_chat: np.ndarray
    ugv_alpha: np.ndarray
    uav_omega: np.ndarray
    uav_avoiding: np.ndarray
    ugv_obs: np.ndarray
    uav_obs: np.ndarray
    ugv_tables: UGVView = field(repr=False)

    def _memo(self, name: str, compute: Callable[[], np.ndarray]) -> np.ndarray:
        """Compute a derived array once per World (rewards, infos and episode ends of a
        step all ask for the same ones); returned read-only."""
        cache = self.__dict__.setdefault("_derived", {})  # frozen: bypass __setattr__
        if name not in cache:
            cache[name] = read_only(compute())
        return cache[name]

    def uav_radius_error(self) -> np.ndarray:
        """(B, M) ||p_m - c_hat|| - d_m [m]."""

        def compute() -> np.ndarray:
            rel = self.uav_pos - self.uav_chat[:, None, :]
            return np.sqrt(np.einsum("...c,...c->...", rel, rel)) - np.asarray(self.config.d)

        return self._memo("uav_radius_error", compute)

    def uav_separation(self) -> np.ndarray:
        """(B, M) distance of each UAV to its nearest other UAV [m] (inf if M < 2)."""
        return self._memo("uav_separation", lambda: _nearest(self.uav_pos))

    def ugv_separation(self) -> np.ndarray:
        """(B, N) distance of each UGV to its nearest other UGV [m]."""
        return self._memo("ugv_separation", lambda: _nearest(self.ugv_pos))


def _nearest(pos: np.ndarray) -> np.ndarray:
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    dist = np.sqrt(np.einsum("...c,...c->...", diff, diff))
    n = pos.shape[1]
    dist[:, np.arange(n), np.arange(n)] = np.inf
    return dist.min(axis=-1) if n > 1 else np.full(pos.shape[:2], np.inf)


# ---------------------------------------------------------------------- observation hooks
@runtime_checkable
class ObservationFn(Protocol):
    def spaces(self, config: ReconConfig) -> dict[str, spaces.Box]: ...

    def __call__(self, world: World) -> dict[str, np.ndarray]: ...


class OnBoardObservation:
    """The default observation: each agent's on-board data (:mod:`recon_env.observations`)."""

    def spaces(self, config: ReconConfig) -> dict[str, spaces.Box]:
        out = {}
        for group, limits in (("ugv", ugv_limits), ("uav", uav_limits)):
            low, high = limits(config)
            out[group] = spaces.Box(low=low, high=high, dtype=np.float64)
        return out

    def layout(self, group: str, config: ReconConfig) -> dict[str, slice]:
        return ugv_layout(config) if group == "ugv" else uav_layout(config)

    def __call__(self, world: World) -> dict[str, np.ndarray]:
        return {"ugv": world.ugv_obs, "uav": world.uav_obs}


# ---------------------------------------------------------------------- reward hooks
@dataclass(frozen=True)
class UAVOrbitReward:
    """UAV reward per step: -(w_radius |radius error| [1/m] + w_near_miss 1[sep < near_miss_radius]
    + w_collision 1[sep < collision_radius] + w_effort |omega| / omega_max).

    The radius error is about c_hat (the centre the UAV can know); sep is the distance to the
    nearest other UAV. ``shared=True`` pays every UAV the mean over UAVs.
    """

    w_radius: float = 1.0
    w_near_miss: float = 1.0
    w_collision: float = 10.0
    w_effort: float = 0.01
    near_miss_radius: float = 0.1
    collision_radius: float = 0.02
    shared: bool = False

    def __call__(self, world: World) -> dict[str, np.ndarray]:
        err = np.abs(world.uav_radius_error())
        sep = world.uav_separation()
        effort = np.abs(world.uav_omega) / world.config.omega_max
        r = -(
            self.w_radius * err
            + self.w_near_miss * (sep < self.near_miss_radius)
            + self.w_collision * (sep < self.collision_radius)
            + self.w_effort * effort
        )
        if self.shared and r.shape[1]:
            r = np.broadcast_to(r.mean(axis=1, keepdims=True), r.shape)
        return {"uav": r}


@dataclass(frozen=True)
class UGVFlockReward:
    """UGV reward per step: -(w_velocity ||u_i - mean_{j in N_i} u_j|| [s/m]
    + w_distance mean_{j in N_i} | ||r_i - r_j|| - r_d | [1/m] + w_collision 1[min_j
    ||r_i - r_j|| < collision_radius]), on true states. ``shared=True`` pays the team mean.
    """

    w_velocity: float = 1.0
    w_distance: float = 1.0
    w_collision: float = 10.0
    collision_radius: float = 0.05
    shared: bool = False

    def __call__(self, world: World) -> dict[str, np.ndarray]:
        adj = world.adjacency.astype(np.float64)  # (B, N, N)
        deg = np.maximum(adj.sum(axis=-1), 1.0)  # (B, N); an isolated UGV has no error terms
        nbr_mean = np.einsum("bij,bjc->bic", adj, world.ugv_vel) / deg[..., None]
        dv = world.ugv_vel - nbr_mean
        vel_err = np.sqrt(np.einsum("...c,...c->...", dv, dv))
        diff = world.ugv_pos[:, :, None, :] - world.ugv_pos[:, None, :, :]
        dist = np.sqrt(np.einsum("...c,...c->...", diff, diff))
        dist_err = (adj * np.abs(dist - world.config.r_d)).sum(axis=-1) / deg
        r = -(
            self.w_velocity * vel_err
            + self.w_distance * dist_err
            + self.w_collision * (world.ugv_separation() < self.collision_radius)
        )
        if self.shared:
            r = np.broadcast_to(r.mean(axis=1, keepdims=True), r.shape)
        return {"ugv": r}


@dataclass(frozen=True)
class TeamReward:
    """Both groups' rewards: ``uav`` for the UAVs and ``ugv`` for the UGVs (the default)."""

    uav: Callable[[World], dict[str, np.ndarray]] = field(default_factory=UAVOrbitReward)
    ugv: Callable[[World], dict[str, np.ndarray]] = field(default_factory=UGVFlockReward)

    def __call__(self, world: World) -> dict[str, np.ndarray]:
        return {**self.ugv(world), **self.uav(world)}


OBSERVATIONS: dict[str, Callable[[], Any]] = {"default": OnBoardObservation}
REWARDS: dict[str, Callable[[], Any]] = {
    "default": TeamReward,
    "uav_orbit": UAVOrbitReward,
    "ugv_flock": UGVFlockReward,
}


def register_observation(name: str, factory: Callable[[], Any]) -> None:
    """Make ``observation_fn=name`` build ``factory()``."""
    OBSERVATIONS[name] = factory


def register_reward(name: str, factory: Callable[[], Any]) -> None:
    """Make ``reward_fn=name`` build ``factory()``."""
    REWARDS[name] = factory


def resolve_observation_fn(obj: Any) -> Any:
    if obj is None:
        return OnBoardObservation()
    if isinstance(obj, str):
        if obj not in OBSERVATIONS:
            raise ValueError(f"observation_fn: unknown name {obj!r}; known: {sorted(OBSERVATIONS)}")
        return OBSERVATIONS[obj]()
    if not (callable(obj) and callable(getattr(obj, "spaces", None))):
        raise TypeError(
            "observation_fn must be a registered name or an object with spaces(config) and "
            f"__call__(world); got {type(obj).__name__}"
        )
    return obj


def resolve_reward_fn(obj: Any) -> Any:
    if obj is None:
        return TeamReward()
    if isinstance(obj, str):
        if obj not in REWARDS:
            raise ValueError(f"reward_fn: unknown name {obj!r}; known: {sorted(REWARDS)}")
        return REWARDS[obj]()
    if not callable(obj):
        raise TypeError(f"reward_fn must be a registered name or a callable, got {obj!r}")
    return obj
