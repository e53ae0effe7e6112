"""The UAV body-frame observation (registered observation hook ``"uav_body"``) and the
observation transforms a learned policy can be trained on (:data:`OBS_TRANSFORMS`).

``"uav_body"`` (:class:`UAVBodyFrameObservation`): the same on-board data as the default UAV
observation, turned into the UAV's body frame (axes: heading h and its left normal eta), a
fixed parameter-free transform. The orbit-tracking problem is invariant under rotations of the
world; in the body frame the policy does not have to learn that invariance. Per UAV,
:data:`UAV_BODY_FIELDS`:

- ``radius_error``: ||delta|| - d [m]; ``radius_error_fine``: tanh((||delta|| - d) / 0.1);
- ``radius``: d [m];
- ``bearing``: (u . h, u . eta) with u = -delta / ||delta||, the direction to c_hat (2);
- ``radial_rate``: (||delta|| - ||delta_prev||) / (V T), the radius change per step over the
  largest possible one;
- ``dc``: the c_hat increment in body axes / (V T) (2);
- per other UAV slot: relative position in body axes [m] (2), relative velocity
  (u_j - u_m) in body axes / V (2), its distance [m], and the sensed mask (R_c).

UGV observations are passed through unchanged. Importing :mod:`recon_env` registers the hook.

Delay-aware observations (``actuation_latency`` L >= 1, where a command chosen now is flown L
steps later): :func:`pending_features`, a fixed window of :data:`DELAY_WINDOW` = 5 slots, slot
j the command flown j steps from now, ``World.uav_pending[..., j]`` / omega_max in [-1, 1]
(chosen at k-L+j: oldest first), 0 for j >= L (all zeros for L = 0), then ``latency`` = L / 5,
so one policy of one width acts under every latency 0..5 (a configuration with L > 5 is
refused by these hooks). Appended to the UAV row by two registered hooks:

- ``"uav_delay"`` (:class:`UAVDelayObservation`): the default UAV observation (D) followed by
  the 6 delay values, width D + 6 (the default layout is a prefix, so anything reading
  default fields, the shield included, works on it);
- ``"uav_body_delay"`` (:class:`UAVBodyDelayObservation`): the body-frame features followed
  by the 6 delay values, width :func:`uav_body_dim` + 6.

A transform from the default observation alone cannot see the pending commands, so a policy
file trained on ``"uav_body_delay"`` acts from the ``"uav_delay"`` observation
(:data:`INPUT_OBSERVATIONS`; :func:`input_obs_dim` is its width): ``OBS_TRANSFORMS
["uav_body_delay"]`` turns that (..., D + 6) row into the hook's features, and whoever runs
the policy builds the environment with ``observation_fn=input_observation(...)``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from recon_env.sim import kernels as kn
from recon_env.sim.config import ReconConfig
from recon_env.task.hooks import OBSERVATIONS, Compiled, _Compilable, register_observation
from recon_env.task.observations import bounds, uav_limits, ugv_limits

# declared once with the kernels that write them (recon_env.sim.kernels.params.UAV_BODY)
UAV_BODY_FIELDS = tuple(f.name for f in kn.UAV_BODY.own_fields)
SLOT_WIDTH = kn.UAV_BODY.slot_width  # rel_pos (2), rel_vel (2), distance, mask
FINE_SCALE = 0.1  # m


def uav_body_dim(config: ReconConfig) -> int:
    return kn.UAV_BODY.dim(max(config.n_uav - 1, 0))


def uav_body_features(obs: np.ndarray, config: ReconConfig) -> np.ndarray:
    """(..., D_default) default UAV observations -> (..., :func:`uav_body_dim`) features: a
    thin wrapper over the compiled rows (:func:`recon_env.sim.kernels.uav_body_row`) that the
    fused pass of a step runs too, so the two cannot differ."""
    obs = np.asarray(obs, dtype=np.float64)
    lead, D, J = obs.shape[:-1], obs.shape[-1], max(config.n_uav - 1, 0)
    if kn.uav_offsets(J)[3] != D:
        raise ValueError(f"uav_body_features: observations of width {D}, not the default's")
    rows = np.ascontiguousarray(obs).reshape(-1, D)
    out = np.empty((rows.shape[0], uav_body_dim(config)))
    kn.uav_body_kernel(out, rows, J, config.V, config.V * config.T)
    return out.reshape(*lead, out.shape[-1])


def uav_body_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """Finite (low, high) of the body-frame features."""
    b = bounds(config)
    dmax = max(config.d, default=1.0)
    own_hi = np.array([b.pos, 1.0, dmax, 1.0, 1.0, 2.0, b.pos, b.pos])
    own_lo = np.array([-b.pos, -1.0, 0.0, -1.0, -1.0, -2.0, -b.pos, -b.pos])
    R = config.R_c
    slot_hi = np.array([R, R, 2.0, 2.0, R, 1.0])
    slot_lo = np.array([-R, -R, -2.0, -2.0, 0.0, 0.0])
    J = max(config.n_uav - 1, 0)
    return (
        np.concatenate((own_lo, np.tile(slot_lo, J))),
        np.concatenate((own_hi, np.tile(slot_hi, J))),
    )


class _UAVRowObservation(_Compilable):
    """Base of the observation hooks that change the UAV row only: UGVs see the default
    observation, UAVs :meth:`uav_row`, in the Box of :meth:`limits` (float64 spaces, as the
    hooks return them)."""

    def limits(self, config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of the UAV row."""
        raise NotImplementedError

    def uav_row(self, world: Any) -> np.ndarray:
        """The UAV rows (B, M, width) of ``world``."""
        raise NotImplementedError

    def spaces(self, config: ReconConfig) -> dict[str, spaces.Box]:
        ulo, uhi = ugv_limits(config)
        alo, ahi = self.limits(config)
        return {
            "ugv": spaces.Box(ulo, uhi, dtype=np.float64),
            "uav": spaces.Box(alo, ahi, dtype=np.float64),
        }

    def __call__(self, world: Any) -> dict[str, np.ndarray]:
        return {"ugv": world.ugv_obs, "uav": self.uav_row(world)}


class UAVBodyFrameObservation(_UAVRowObservation):
    """Observation hook: UAVs see :func:`uav_body_features`, UGVs the default observation."""

    def compiled(self) -> dict[str, Compiled] | None:
        return {"ugv": Compiled("default"), "uav": Compiled("uav_body")}

    def limits(self, config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
        return uav_body_limits(config)

    def uav_row(self, world: Any) -> np.ndarray:
        feats = uav_body_features(world.uav_obs, world.config)
        return np.clip(feats, *_clip_limits(world.config, False))


def _body_transform(group: str, obs: np.ndarray, config: ReconConfig) -> np.ndarray:
    """What a policy trained on "uav_body" sees, from the default observation."""
    if group != "uav":
        return np.asarray(obs, dtype=np.float64)
    return np.clip(uav_body_features(obs, config), *_clip_limits(config, False))


register_observation("uav_body", UAVBodyFrameObservation, transform=_body_transform)


DELAY_WINDOW = 5  # steps of commands in flight the delay-aware observations show
DELAY_WIDTH = DELAY_WINDOW + 1  # the window, then latency / DELAY_WINDOW


def check_delay_window(config: ReconConfig, what: str = "the delay-aware observation") -> None:
    """ValueError when ``config.actuation_latency`` exceeds :data:`DELAY_WINDOW`."""
    if config.actuation_latency > DELAY_WINDOW:
        raise ValueError(
            f"{what}: actuation_latency {config.actuation_latency} is above the "
            f"{DELAY_WINDOW} steps of commands in flight it shows"
        )


def pending_features(
    pending: np.ndarray, config: ReconConfig, latency: np.ndarray | None = None
) -> np.ndarray:
    """(..., M, W) commands in flight [rad/s] (``World.uav_pending``) -> (..., M,
    :data:`DELAY_WIDTH`): slot j the one flown j steps from now / omega_max (0 for j >= L),
    then L / DELAY_WINDOW. latency: (...) the latency L of each environment
    (``World.uav_latency``; columns L..W-1 of ``pending`` hold 0); None: L = W."""
    check_delay_window(config)
    pending = np.asarray(pending, dtype=np.float64)
    W = pending.shape[-1]
    if W > DELAY_WINDOW:
        raise ValueError(
            f"the delay-aware observation: {W} commands in flight (the largest latency) are "
            f"above the {DELAY_WINDOW} it shows"
        )
    out = np.zeros((*pending.shape[:-1], DELAY_WIDTH))
    out[..., :W] = pending / config.omega_max
    if latency is None:
        out[..., DELAY_WINDOW] = W / DELAY_WINDOW
    else:
        out[..., DELAY_WINDOW] = np.asarray(latency)[..., None] / DELAY_WINDOW
    return out


def _pending_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    check_delay_window(config)
    lo, hi = np.full(DELAY_WIDTH, -1.0), np.full(DELAY_WIDTH, 1.0)
    lo[DELAY_WINDOW] = 0.0
    return lo, hi


def uav_delay_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the ``"uav_delay"`` UAV row: the default limits, then +-1 per command."""
    (lo, hi), (plo, phi) = uav_limits(config), _pending_limits(config)
    return np.concatenate((lo, plo)), np.concatenate((hi, phi))


def uav_body_delay_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the ``"uav_body_delay"`` UAV row."""
    (lo, hi), (plo, phi) = uav_body_limits(config), _pending_limits(config)
    return np.concatenate((lo, plo)), np.concatenate((hi, phi))


def uav_body_delay_features(obs: np.ndarray, config: ReconConfig) -> np.ndarray:
    """(..., D + DELAY_WIDTH) ``"uav_delay"`` rows -> (..., :func:`uav_body_dim` +
    DELAY_WIDTH), clipped into :func:`uav_body_delay_limits`."""
    obs = np.asarray(obs, dtype=np.float64)
    D = default_obs_dim("uav", config)
    feats = np.clip(uav_body_features(obs[..., :D], config), *_clip_limits(config, False))
    return np.clip(np.concatenate((feats, obs[..., D:]), axis=-1), *_clip_limits(config, True))


@functools.lru_cache(maxsize=32)
def _clip_limits(config: ReconConfig, delay: bool) -> tuple[np.ndarray, np.ndarray]:
    """:func:`uav_body_limits` (``delay``: :func:`uav_body_delay_limits`) of ``config``
    (frozen, so hashable), computed once per configuration and read-only: the clip of every
    step's features reads them (building them took longer than the features)."""
    lo, hi = (uav_body_delay_limits if delay else uav_body_limits)(config)
    lo.setflags(write=False)
    hi.setflags(write=False)
    return lo, hi


def _delay_row(world: Any) -> np.ndarray:
    """The ``"uav_delay"`` UAV rows: the default observation, then :func:`pending_features`."""
    pending = pending_features(world.uav_pending, world.config, world.uav_latency)
    return np.concatenate((world.uav_obs, pending), axis=-1)


class UAVDelayObservation(_UAVRowObservation):
    """Observation hook: UAVs see the default observation followed by
    :func:`pending_features` (the commands in flight), UGVs the default observation."""

    def limits(self, config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
        return uav_delay_limits(config)

    def uav_row(self, world: Any) -> np.ndarray:
        return _delay_row(world)


class UAVBodyDelayObservation(_UAVRowObservation):
    """Observation hook: UAVs see :func:`uav_body_features` followed by
    :func:`pending_features` (the commands in flight), UGVs the default observation."""

    def limits(self, config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
        return uav_body_delay_limits(config)

    def uav_row(self, world: Any) -> np.ndarray:
        return uav_body_delay_features(_delay_row(world), world.config)


def _body_delay_transform(group: str, obs: np.ndarray, config: ReconConfig) -> np.ndarray:
    """What a policy trained on "uav_body_delay" sees, from the "uav_delay" rows."""
    if group != "uav":
        return np.asarray(obs, dtype=np.float64)
    return uav_body_delay_features(obs, config)


register_observation("uav_delay", UAVDelayObservation)
register_observation(
    "uav_body_delay", UAVBodyDelayObservation, transform=_body_delay_transform, input="uav_delay"
)


class _RegistryView(Mapping):
    """A read-only view of :data:`recon_env.task.hooks.OBSERVATIONS`: name -> ``value(entry)`` for
    the entries ``keep(entry)`` selects (read at each access, so a hook registered later is
    in it)."""

    def __init__(self, keep: Callable[[Any], bool], value: Callable[[Any], Any]) -> None:
        self._keep, self._value = keep, value

    def __getitem__(self, name: str) -> Any:
        entry = OBSERVATIONS.get(name) if isinstance(name, str) else None
        if entry is None or not self._keep(entry):
            raise KeyError(name)
        return self._value(entry)

    def __iter__(self) -> Iterator[str]:
        return iter([n for n, e in OBSERVATIONS.items() if self._keep(e)])

    def __len__(self) -> int:
        return sum(1 for e in OBSERVATIONS.values() if self._keep(e))


#: Observation transforms a learned policy can be trained on: name -> f(group, obs, config),
#: from the observation of the group named by :data:`INPUT_OBSERVATIONS` (the default
#: on-board observation (..., D) unless named there) to what the policy sees; a view of the
#: registry (recon_env.task.hooks.OBSERVATIONS, the entries registered with a transform).
OBS_TRANSFORMS: Mapping[str, Callable[[str, np.ndarray, ReconConfig], np.ndarray]] = _RegistryView(
    lambda e: e.transform is not None, lambda e: e.transform
)

#: The observation hook a transform of :data:`OBS_TRANSFORMS` acts from, where it is not the
#: default one: "uav_body_delay" needs the commands in flight, which the default observation
#: does not hold, so it takes the ``"uav_delay"`` rows (default + pending) of the UAVs (a
#: view of the registry too).
INPUT_OBSERVATIONS: Mapping[str, str] = _RegistryView(
    lambda e: e.transform is not None and e.input != "default", lambda e: e.input
)


def input_observation(observation: str) -> str:
    """The observation hook whose rows a policy trained on ``observation`` takes
    (``"default"`` or a name of :data:`INPUT_OBSERVATIONS`)."""
    return INPUT_OBSERVATIONS.get(observation, "default")


@functools.lru_cache(maxsize=64)
def default_obs_dim(group: str, config: ReconConfig) -> int:
    """Width of the default on-board observation of ``group`` ("uav" | "ugv"), once per
    configuration (the features of every step ask)."""
    limits = uav_limits if group == "uav" else ugv_limits
    return int(limits(config)[0].size)


def input_obs_dim(observation: str, group: str, config: ReconConfig) -> int:
    """Width of the rows a policy trained on ``observation`` takes for ``group``: the default
    width, plus :data:`DELAY_WIDTH` for a UAV transform reading ``"uav_delay"``."""
    extra = DELAY_WIDTH if group == "uav" and observation in INPUT_OBSERVATIONS else 0
    return default_obs_dim(group, config) + extra


def observation_limits(
    observation: str, group: str, config: ReconConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The Box (low, high) of what a policy trained on ``observation`` sees for ``group``: the
    hook's space, into which the VecEnv clipped the observations it trained on."""
    if observation == "uav_body" and group == "uav":
        return uav_body_limits(config)
    if observation == "uav_body_delay" and group == "uav":
        return uav_body_delay_limits(config)
    return (uav_limits if group == "uav" else ugv_limits)(config)


def transformed_obs_dim(observation: str, group: str, config: ReconConfig) -> int:
    """Width of what a policy trained on ``observation`` sees for ``group`` in ``config``."""
    zeros = np.zeros((1, input_obs_dim(observation, group, config)))
    return int(OBS_TRANSFORMS[observation](group, zeros, config).shape[-1])


__all__ = [
    "DELAY_WIDTH",
    "DELAY_WINDOW",
    "FINE_SCALE",
    "INPUT_OBSERVATIONS",
    "OBS_TRANSFORMS",
    "SLOT_WIDTH",
    "UAV_BODY_FIELDS",
    "UAVBodyDelayObservation",
    "UAVBodyFrameObservation",
    "UAVDelayObservation",
    "check_delay_window",
    "default_obs_dim",
    "input_obs_dim",
    "input_observation",
    "observation_limits",
    "pending_features",
    "transformed_obs_dim",
    "uav_body_delay_features",
    "uav_body_delay_limits",
    "uav_body_dim",
    "uav_body_features",
    "uav_body_limits",
    "uav_delay_limits",
]
