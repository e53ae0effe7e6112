"""Observation and reward hooks: the read-only world view and the built-in functions.

A hook sees a :class:`World`, a read-only snapshot of every environment of a batch (B = 1 for
the ParallelEnv) after a step, and returns per-group arrays:

- an **observation hook** is an object with ``spaces(config) -> {"ugv": Box, "uav": Box}``
  (it declares its spaces) and ``__call__(world) -> {"ugv": (B, N, D_ugv), "uav": (B, M,
  D_uav)}``; optionally ``layout(group, config) -> dict[str, slice]``;
- a **reward hook** is a callable ``reward(world) -> {"ugv": (B, N), "uav": (B, M)}``
  (a group it leaves out is paid 0).

Hooks may be given as objects or by registered name (:data:`OBSERVATIONS`, :data:`REWARDS`,
extended with :func:`register_observation` and :func:`register_reward`). :data:`OBSERVATIONS`
is the one registry of observation names: the hook factory, and for a hook a policy can be
trained on, the transform a policy file applies (:class:`ObservationEntry`); every consumer
(the environments, the policy files, the trainers, BenchMARL) reads it
(:func:`observation_names`).

**The compiled form of a hook.** A hook whose computation the fused pass of a step does
(:data:`recon_env.sim.kernels.team_outputs_kernel`) says so: ``hook.compiled()`` returns
{group: :class:`Compiled`} (the kernel's name of what it computes for that group, and the
packed weights of a reward), or None. The built-in hooks declare theirs; a subclass, which may
compute anything, is not compiled unless it declares its own ``compiled`` (:class:`_Compilable`).
The task layer reads :func:`compiled_form` and never the hook's class.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, NamedTuple, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

from recon_env.sim import kernels as kn
from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore, UGVView
from recon_env.task.observations import (
    OnBoardObserver,
    uav_layout,
    uav_limits,
    ugv_layout,
    ugv_limits,
)

GROUPS = ("ugv", "uav")


def read_only(a: np.ndarray) -> np.ndarray:
    """A non-writeable view of an array (no copy)."""
    v = (a if type(a) is np.ndarray else np.asarray(a)).view()
    v.setflags(write=False)
    return v


class LazyGroups(Mapping):
    """A read-only group -> array mapping whose values are computed on first access (the
    built-in hooks return one, so an environment whose learners are one group never computes
    the other group's observations or rewards)."""

    def __init__(self, factories: Mapping[str, Callable[[], Any]]) -> None:
        self._factories, self._values = dict(factories), {}

    def __getitem__(self, group: str) -> Any:
        if group not in self._values:
            self._values[group] = self._factories[group]()
        return self._values[group]

    def __iter__(self) -> Iterator[str]:
        return iter(self._factories)

    def __len__(self) -> int:
        return len(self._factories)

    def __repr__(self) -> str:
        return f"LazyGroups({sorted(self._factories)})"


class StepSource:
    """What a :class:`World` builds on demand from the core of its step: the default
    observations and the dense tables. Valid only during that step (the core's tables move
    on with the next step); asking later raises ``RuntimeError``."""

    def __init__(self, core: ReconCore, observer: OnBoardObserver) -> None:
        self._core, self._observer, self._k = core, observer, core.k
        self._pending = core.uav_pending  # (B, M, W) of this step (the core replaces it)
        self._latency = core.env_ip  # (G, N_INT_PARAMS) of this step (a reset replaces it)

    def _check(self, what: str) -> ReconCore:
        if self._core.k is not self._k:
            raise RuntimeError(
                f"World.{what} is only available during the step the World belongs to "
                "(read it in the hook; copy it to keep it)"
            )
        return self._core

    def ugv_obs(self) -> np.ndarray:
        return self._observer.ugv(self._check("ugv_obs"))

    def uav_obs(self) -> np.ndarray:
        return self._observer.uav(self._check("uav_obs"))

    def ugv_tables(self) -> UGVView:
        return self._check("ugv_tables").ugv_view()

    def uav_pending(self) -> np.ndarray:
        return self._pending

    def uav_latency(self) -> np.ndarray:
        lat = self._latency[:, kn.I.actuation_latency]
        return np.broadcast_to(lat, (self._pending.shape[0],))


@dataclass(frozen=True)
class World:
    """Read-only snapshot of B environments after a step (SI units; arrays not writeable).

    config: the model. k: (B,) current step.
    ugv_pos, ugv_vel, ugv_cen: (B, N, 2) true r_i(k) [m], u_i(k) [m/s], estimates c_i(k) [m].
    adjacency: (B, N, N) bool UGV graph.
    ugv_neighbours: (nbr, deg), the graph in slot form: nbr (G, N, S) the neighbours of each
        UGV in increasing index (-1 after the last), deg (G, N) their number; G = 1 for a graph
        fixed by the configuration, B for ``graph="knearest"``.
    uav_pos: (B, M, 2) [m]; uav_heading: (B, M) [rad]; uav_chat: (B, 2) c_hat(k) of M9 [m].
    ugv_alpha: (B, N, 2) acceleration applied over the last step [m/s^2] (0 after reset).
    uav_omega: (B, M) turn rate applied over the last step [rad/s] (0 after reset).
    uav_avoiding: (B, M) bool, A_m of M13 non-empty now (whoever flies the UAV).
    uav_pending: (B, M, W) the turn rates chosen but not yet flown [rad/s]: those chosen at
        k-L..k-1, oldest first, in the first L columns (the next one flown first; 0 for the
        steps before k = 0), L = the environment's ``actuation_latency`` (``uav_latency``);
        W = L (zero-width for L = 0) unless the conditions vary per environment
        (:class:`recon_env.task.team.BatchedTeam`'s ``conditions``), where W is the largest
        latency and the columns L..W-1 hold 0. Clipped to omega_max.
    uav_latency: (B,) int, each environment's ``actuation_latency`` [steps].

    Built on first access during the step (read them in the hook; they raise afterwards):
    ugv_obs, uav_obs: (B, N, D), (B, M, D) the default on-board observations, float64
    (layouts: :func:`recon_env.task.observations.ugv_layout`, ``uav_layout``);
    ugv_tables: the UGVs' dense TDMA tables (:class:`recon_env.sim.core.UGVView`).
    """

    config: ReconConfig
    k: np.ndarray
    ugv_pos: np.ndarray
    ugv_vel: np.ndarray
    ugv_cen: np.ndarray
    adjacency: np.ndarray
    ugv_neighbours: tuple[np.ndarray, np.ndarray]
    uav_pos: np.ndarray
    uav_heading: np.ndarray
    uav_chat: np.ndarray
    ugv_alpha: np.ndarray
    uav_omega: np.ndarray
    uav_avoiding: np.ndarray
    source: StepSource = field(repr=False, compare=False)

    @classmethod
    def make(cls, derived: Mapping[str, Any] | None = None, **fields: Any) -> World:
        """Construct without the frozen dataclass's per-field ``__setattr__`` (the hot path
        builds one World per step); the fields must be exactly those of the class.

        derived: values already computed for this step, by the names the World memoizes them
        under (``ugv_terms``, ``uav_terms``: tuples of read-only (B, n) arrays as
        :meth:`_ugv_terms` / :meth:`_uav_terms` return; ``ugv_ages``: read-only (B, N, S)),
        so that the World hands them out instead of computing them again.
        """
        if fields.keys() != _WORLD_FIELDS:
            raise TypeError(
                f"World.make: fields {sorted(fields)}, expected {sorted(_WORLD_FIELDS)}"
            )
        world = object.__new__(cls)
        world.__dict__.update(fields)
        if derived:
            if not derived.keys() <= _DERIVED:
                raise TypeError(f"World.make: unknown derived values {sorted(derived)}")
            world.__dict__["_derived"] = dict(derived)
        return world

    def _memo(self, name: str, compute: Callable[[], Any]) -> Any:
        """Compute a derived value once per World (rewards, infos and episode ends of a
        step all ask for the same ones); arrays are returned read-only."""
        cache = self.__dict__.setdefault("_derived", {})  # frozen: bypass __setattr__
        if name not in cache:
            value = compute()
            cache[name] = read_only(value) if isinstance(value, np.ndarray) else value
        return cache[name]

    @property
    def ugv_obs(self) -> np.ndarray:
        return self._memo("ugv_obs", self.source.ugv_obs)

    @property
    def uav_obs(self) -> np.ndarray:
        return self._memo("uav_obs", self.source.uav_obs)

    @property
    def ugv_tables(self) -> UGVView:
        return self._memo("ugv_tables", self.source.ugv_tables)

    @property
    def uav_pending(self) -> np.ndarray:
        return self._memo("uav_pending", self.source.uav_pending)

    @property
    def uav_latency(self) -> np.ndarray:
        return self._memo("uav_latency", self.source.uav_latency)

    def _uav_terms(self) -> tuple[np.ndarray, np.ndarray]:
        def compute() -> tuple[np.ndarray, np.ndarray]:
            B, M = self.uav_pos.shape[:2]
            err, sep = np.empty((B, M)), np.empty((B, M))
            d = np.asarray(self.config.d, dtype=np.float64).reshape(M)
            kn.uav_terms_kernel(B, err, sep, self.uav_pos, self.uav_chat, d)
            return read_only(err), read_only(sep)

        return self._memo("uav_terms", compute)

    def _ugv_terms(self) -> tuple[np.ndarray, ...]:
        def compute() -> tuple[np.ndarray, ...]:
            B, N = self.ugv_pos.shape[:2]
            out = [np.empty((B, N)) for _ in range(4)]
            nbr, deg = self.ugv_neighbours
            kn.ugv_terms_kernel(B, *out, self.ugv_pos, self.ugv_vel, nbr, deg, self.config.r_d)
            return tuple(read_only(a) for a in out)

        return self._memo("ugv_terms", compute)

    def ugv_ages(self) -> np.ndarray:
        """(B, N, S) int, tau of each UGV's neighbour-slot table entries (0 for empty slots)."""

        def compute() -> np.ndarray:
            lay = ugv_layout(self.config)["nbr_age"]
            return self.ugv_obs[..., lay].astype(np.int64)

        return self._memo("ugv_ages", compute)

    def uav_radius_error(self) -> np.ndarray:
        """(B, M) ||p_m - c_hat|| - d_m [m]."""
        return self._uav_terms()[0]

    def uav_separation(self) -> np.ndarray:
        """(B, M) distance of each UAV to its nearest other UAV [m] (inf if M < 2)."""
        return self._uav_terms()[1]

    def ugv_separation(self) -> np.ndarray:
        """(B, N) distance of each UGV to its nearest other UGV [m]."""
        return self._ugv_terms()[2]

    def ugv_flock_errors(self) -> tuple[np.ndarray, np.ndarray]:
        """(B, N) ||u_i - mean_{j in N_i} u_j|| [m/s] and (B, N) mean_{j in N_i}
        | ||r_i - r_j|| - r_d | [m], over the graph A on true states (an isolated UGV: mean
        velocity 0, distance error 0)."""
        return self._ugv_terms()[:2]

    def ugv_velocity_error(self) -> np.ndarray:
        """(B, N) ||u_i - mean_j u_j|| over the whole team [m/s]."""
        return self._ugv_terms()[3]


_WORLD_FIELDS = {f.name for f in fields(World)}
_DERIVED = {"ugv_terms", "uav_terms", "ugv_ages", "ugv_obs", "uav_obs", "ugv_tables"}


# ---------------------------------------------------------------------- observation hooks
@runtime_checkable
class ObservationFn(Protocol):
    def spaces(self, config: ReconConfig) -> dict[str, spaces.Box]: ...

    def __call__(self, world: World) -> dict[str, np.ndarray]: ...


# ---------------------------------------------------------------------- compiled forms
class Compiled(NamedTuple):
    """What the fused pass computes for one group of a hook: ``kernel`` (one of
    :data:`recon_env.sim.kernels.params.COMPILED_OBSERVATIONS` / ``COMPILED_REWARDS`` for the
    group) and, for a reward, its packed ``weights`` and ``finish`` (applied to the kernel's
    (B, n) rewards, as the hook pays them: the group mean of a shared reward; None: as they
    are)."""

    kernel: str
    weights: np.ndarray | None = None
    finish: Callable[[np.ndarray], np.ndarray] | None = None


def _not_compiled(self: Any) -> None:
    return None


class _Compilable:
    """Base of the built-in hooks with a compiled form: a subclass that does not define
    ``compiled`` in its own body is not compiled (it may compute something else)."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "compiled" not in cls.__dict__:
            cls.compiled = _not_compiled  # type: ignore[method-assign]

    def compiled(self) -> dict[str, Compiled] | None:
        return None


def compiled_form(hook: Any, what: str) -> dict[str, Compiled]:
    """The compiled form ``hook.compiled()`` declares ({} for none, or for a hook without
    the method), checked: each group's kernel must be one the fused pass has for it
    (``what`` is "observation" or "reward"); ValueError naming the hook otherwise."""
    method = getattr(hook, "compiled", None)
    form = method() if callable(method) else None
    if form is None:
        return {}
    known = kn.COMPILED_OBSERVATIONS if what == "observation" else kn.COMPILED_REWARDS
    if not isinstance(form, Mapping):
        raise ValueError(
            f"{type(hook).__name__}.compiled(): a mapping group -> Compiled or None, got "
            f"{type(form).__name__}"
        )
    for group, c in form.items():
        if group not in known or not isinstance(c, Compiled) or c.kernel not in known[group]:
            raise ValueError(
                f"{type(hook).__name__}.compiled(): {group!r}: {c!r} is not a compiled "
                f"{what} of the fused pass (known: {known})"
            )
    return dict(form)


class OnBoardObservation(_Compilable):
    """The default observation: each agent's on-board data (:mod:`recon_env.task.observations`)."""

    def compiled(self) -> dict[str, Compiled] | None:
        return {"ugv": Compiled("default"), "uav": Compiled("default")}

    def spaces(self, config: ReconConfig) -> dict[str, spaces.Box]:
        out = {}
        for group, limits in (("ugv", ugv_limits), ("uav", uav_limits)):
            low, high = limits(config)
            out[group] = spaces.Box(low=low, high=high, dtype=np.float64)
        return out

    def layout(self, group: str, config: ReconConfig) -> dict[str, slice]:
        return ugv_layout(config) if group == "ugv" else uav_layout(config)

    def __call__(self, world: World) -> Mapping[str, np.ndarray]:
        return LazyGroups({"ugv": lambda: world.ugv_obs, "uav": lambda: world.uav_obs})


# ---------------------------------------------------------------------- reward hooks
class _PackedReward(_Compilable):
    """Base of the built-in reward hooks: the fields named by ``PARAMS`` are the weights the
    kernels take, in their order; ``shared`` (a field where a hook has one) pays the group
    mean; ``GROUP`` and ``KERNEL``: the group it pays and the fused pass's reward for it."""

    PARAMS: ClassVar[tuple[str, ...]] = ()
    GROUP: ClassVar[str] = ""
    KERNEL: ClassVar[str] = ""
    shared = False

    def compiled(self) -> dict[str, Compiled] | None:
        finish = self.finish if self.shared else None
        return {self.GROUP: Compiled(self.KERNEL, self.weights(), finish)}

    def weights(self) -> np.ndarray:
        """The weights packed for the kernels (the fields named by ``PARAMS``)."""
        return np.array([getattr(self, name) for name in self.PARAMS], dtype=np.float64)

    def finish(self, r: np.ndarray) -> np.ndarray:
        """The per-agent rewards (B, n) as paid: the group mean with ``shared``."""
        if self.shared and r.shape[1]:
            return np.broadcast_to(r.mean(axis=1, keepdims=True), r.shape)
        return r


@dataclass(frozen=True)
class UAVOrbitReward(_PackedReward):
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
    PARAMS: ClassVar[tuple[str, ...]] = kn.UAV_REWARD_PARAMS
    GROUP, KERNEL = "uav", "uav_orbit"

    def compiled(self) -> dict[str, Compiled] | None:
        return _PackedReward.compiled(self)

    def __call__(self, world: World) -> dict[str, np.ndarray]:
        err, sep = world.uav_radius_error(), world.uav_separation()
        r = np.empty(err.shape)
        kn.uav_orbit_reward_kernel(
            r.reshape(-1), err.reshape(-1), sep.reshape(-1),
            np.ascontiguousarray(world.uav_omega, dtype=np.float64).reshape(-1),
            self.weights(), world.config.omega_max,
        )  # fmt: skip
        return {"uav": self.finish(r)}


@dataclass(frozen=True)
class ShapedUAVReward(_PackedReward):
    """UAV reward per step with shaping terms (registered reward ``"uav_shaped"``, the one the
    shipped SB3 recipe trains on):

        -(w_radius min(|e|, radius_clip) + w_rate |de| / (V T)
          + w_near_miss 1[sep < near_miss_radius] + w_collision 1[sep < collision_radius]
          + w_proximity max(0, 1 - sep / proximity_radius)^2 + w_effort |omega| / omega_max)
        + w_on_orbit 1[|e| < on_orbit_tolerance]

    with e = ||p - c_hat|| - d [m] the radius error, de = ||delta(k)|| - ||delta(k-1)|| its
    change over the last step, sep the distance to the nearest other UAV [m]. With the
    defaults this is :class:`UAVOrbitReward`. Computed by
    :func:`recon_env.sim.kernels.uav_shaped_reward1`, in the fused pass of a step when the hook is
    exactly this class.
    """

    w_radius: float = 1.0
    radius_clip: float = float("inf")
    w_rate: float = 0.0
    w_on_orbit: float = 0.0
    w_near_miss: float = 1.0
    w_collision: float = 10.0
    w_effort: float = 0.01
    w_proximity: float = 0.0
    proximity_radius: float = 0.2
    near_miss_radius: float = 0.1
    collision_radius: float = 0.02
    on_orbit_tolerance: float = 0.05
    PARAMS: ClassVar[tuple[str, ...]] = kn.SHAPED_REWARD_PARAMS
    GROUP, KERNEL = "uav", "uav_shaped"

    def compiled(self) -> dict[str, Compiled] | None:
        return _PackedReward.compiled(self)

    def __call__(self, world: World) -> dict[str, np.ndarray]:
        cfg = world.config
        err, sep = world.uav_radius_error(), world.uav_separation()
        obs = np.ascontiguousarray(world.uav_obs, dtype=np.float64)
        r = np.empty(err.shape)
        kn.uav_shaped_reward_kernel(
            r.reshape(-1), err.reshape(-1), sep.reshape(-1), obs.reshape(-1, obs.shape[-1]),
            np.ascontiguousarray(world.uav_omega, dtype=np.float64).reshape(-1),
            self.weights(), cfg.omega_max, cfg.V * cfg.T,
        )  # fmt: skip
        return {"uav": r}


@dataclass(frozen=True)
class UGVFlockReward(_PackedReward):
    """UGV reward per step: -(w_velocity ||u_i - mean_{j in N_i} u_j|| [s/m]
    + w_distance mean_{j in N_i} | ||r_i - r_j|| - r_d | [1/m] + w_collision 1[min_j
    ||r_i - r_j|| < collision_radius]), on true states. ``shared=True`` pays the team mean.
    """

    w_velocity: float = 1.0
    w_distance: float = 1.0
    w_collision: float = 10.0
    collision_radius: float = 0.05
    shared: bool = False
    PARAMS: ClassVar[tuple[str, ...]] = kn.UGV_REWARD_PARAMS
    GROUP, KERNEL = "ugv", "ugv_flock"

    def compiled(self) -> dict[str, Compiled] | None:
        return _PackedReward.compiled(self)

    def __call__(self, world: World) -> dict[str, np.ndarray]:
        vel_err, dist_err = world.ugv_flock_errors()
        r = np.empty(vel_err.shape)
        kn.ugv_flock_reward_kernel(
            r.reshape(-1), vel_err.reshape(-1), dist_err.reshape(-1),
            world.ugv_separation().reshape(-1), self.weights(),
        )  # fmt: skip
        return {"ugv": self.finish(r)}


@dataclass(frozen=True)
class TeamReward(_Compilable):
    """Both groups' rewards: ``uav`` for the UAVs and ``ugv`` for the UGVs (the default)."""

    uav: Callable[[World], dict[str, np.ndarray]] = field(default_factory=UAVOrbitReward)
    ugv: Callable[[World], dict[str, np.ndarray]] = field(default_factory=UGVFlockReward)

    def __call__(self, world: World) -> Mapping[str, np.ndarray]:
        return LazyGroups(
            {"ugv": lambda: self.ugv(world)["ugv"], "uav": lambda: self.uav(world)["uav"]}
        )

    def compiled(self) -> dict[str, Compiled] | None:
        """Compiled when both parts are, each for its own group."""
        uav, ugv = compiled_form(self.uav, "reward"), compiled_form(self.ugv, "reward")
        if set(uav) != {"uav"} or set(ugv) != {"ugv"}:
            return None
        return {"uav": uav["uav"], "ugv": ugv["ugv"]}


# ---------------------------------------------------------------------- registries
_NAME = re.compile(r"[a-z][a-z0-9_]{0,63}")


def _identity_transform(group: str, obs: np.ndarray, config: ReconConfig) -> np.ndarray:
    return np.asarray(obs, dtype=np.float64)


@dataclass(frozen=True)
class ObservationEntry:
    """A registered observation: ``factory()`` builds the hook; ``transform(group, rows,
    config)``, where a policy can be trained on it, turns the rows of the hook ``input``
    (the default observation unless named) into what the policy sees (None: no policy file
    is trained on it)."""

    name: str
    factory: Callable[[], Any]
    transform: Callable[[str, np.ndarray, ReconConfig], np.ndarray] | None = None
    input: str = "default"


OBSERVATIONS: dict[str, ObservationEntry] = {
    "default": ObservationEntry("default", OnBoardObservation, _identity_transform)
}
REWARDS: dict[str, Callable[[], Any]] = {
    "default": TeamReward,
    "uav_orbit": UAVOrbitReward,
    "uav_shaped": ShapedUAVReward,
    "ugv_flock": UGVFlockReward,
}


def register_observation(
    name: str,
    factory: Callable[[], Any],
    *,
    transform: Callable[[str, np.ndarray, ReconConfig], np.ndarray] | None = None,
    input: str = "default",
) -> None:
    """Make ``observation_fn=name`` build ``factory()``; with ``transform`` a policy file can
    be trained on ``name`` (acting from the rows of the registered hook ``input``).
    ValueError for a name that is not lower-case letters, digits and ``_`` (starting with a
    letter, at most 64), a name already registered with another factory, a factory or
    transform that is not callable, or an ``input`` that is not registered."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(
            f"register_observation: name {name!r} must be lower-case letters, digits and '_', "
            "starting with a letter (at most 64 characters)"
        )
    if not callable(factory):
        raise ValueError(f"register_observation({name!r}): factory is not callable")
    if transform is not None and not callable(transform):
        raise ValueError(f"register_observation({name!r}): transform is not callable")
    if input not in OBSERVATIONS and input != name:
        raise ValueError(
            f"register_observation({name!r}): input {input!r} is not a registered observation"
        )
    old = OBSERVATIONS.get(name)
    if old is not None and old.factory is not factory:
        raise ValueError(
            f"register_observation: {name!r} is already registered (to {old.factory!r})"
        )
    OBSERVATIONS[name] = ObservationEntry(name, factory, transform, input)


def observation_names(
    *, policy: bool = False, input: str | None = None, masked_set: bool = False
) -> tuple[str, ...]:
    """The registered observation names, sorted; ``policy``: only those a policy can be
    trained on (with a transform); ``input``: only those acting from that hook's rows;
    ``masked_set``: only the size-invariant ones whose hook also gives a masked set of
    neighbours (its factory has ``tensor_spaces``, read by the TorchRL env)."""
    return tuple(
        sorted(
            name
            for name, e in OBSERVATIONS.items()
            if (not policy or e.transform is not None)
            and (input is None or e.input == input)
            and (not masked_set or hasattr(e.factory, "tensor_spaces"))
        )
    )


def register_reward(name: str, factory: Callable[[], Any]) -> None:
    """Make ``reward_fn=name`` build ``factory()``."""
    REWARDS[name] = factory


def _registered(what: str, registry: Mapping[str, Callable[[], Any]], name: str) -> Any:
    """``registry[name]()``; ValueError naming ``what`` and the known names when unknown."""
    if name not in registry:
        raise ValueError(f"{what}: unknown name {name!r}; known: {sorted(registry)}")
    return registry[name]()


def resolve_observation_fn(obj: Any) -> Any:
    if obj is None:
        return OnBoardObservation()
    if isinstance(obj, str):
        if obj not in OBSERVATIONS:
            raise ValueError(f"observation_fn: unknown name {obj!r}; known: {sorted(OBSERVATIONS)}")
        return OBSERVATIONS[obj].factory()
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
        return _registered("reward_fn", REWARDS, obj)
    if not callable(obj):
        raise TypeError(f"reward_fn must be a registered name or a callable, got {obj!r}")
    return obj
