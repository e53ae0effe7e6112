"""A safety layer for any UAV policy: the paper's avoidance law takes over near a collision.

:class:`UAVShield` wraps a policy that acts from the default on-board UAV observation (a
reference policy, a learned policy loaded with :func:`recon_env.policies.policy_file.load_policy`,
an SB3 model wrapped by :class:`baselines.learned.LearnedPolicy`, a TorchRL actor exported to the
policy format, or any callable ``obs -> actions``), or from the ``"uav_delay"`` rows (the
default observation followed by the commands in flight, :mod:`recon_env.task.body_frame`; the
shield reads their default prefix). In ``recon-env benchmark`` a spec ``SPEC+shield`` wraps
the UAV part of SPEC (:mod:`recon_env.eval.benchmark.policy_specs`); ``baselines.shield`` re-exports
this module. At every step and for every UAV it
evaluates the threat set A_m of docs/model.md M13 with the trigger of M16 (closest point of
approach within ``tau_h`` seconds closer than ``d_safe``, among the UAVs sensed within
``R_c``) from the observation alone:

- A_m non-empty: the UAV flies the gyroscopic avoidance rate omega_ca = omega_max sgn(S_m)
  of M13 (the wrapped policy's action is discarded);
- A_m empty: the wrapped policy's action, unchanged (bit for bit).

Hysteresis (a dwell, default :data:`DWELL` steps): once a UAV's avoidance engages it stays
engaged for ``dwell`` steps after the last step whose threat set is non-empty, flying the
avoidance rate of that step, then hands control back. Without it the trigger chatters on a
residual policy that steers back into the threat as soon as it is released (on and off every
step at +-omega_max, closer passes than without the shield): one avoidance turn moves the CPA
out of the horizon, so a release margin on ``d_safe`` alone does not hold it. The hold is kept
per observation row (a batch (B*M, D) of :func:`recon_env.eval.rollout.run_policies` is
environment-major, one row per (environment, UAV)) and is cleared where ``predict``'s
``episode_start`` is true (one flag per row or per environment), by :meth:`UAVShield.reset`,
and when the batch shape changes; a shield reused for a new episode of the same shape needs
``reset()`` or ``episode_start`` (``recon-env benchmark`` builds a fresh shield for every
batch). ``dwell=0`` is the stateless shield: it hands control back at the first step at which
the threat set is empty again, exactly like the M14 switch of the analytic controller.
Its trigger may be made more conservative than the configuration's (``d_safe``, ``tau_h``
and ``R_c`` keywords), e.g. to keep a margin under actuation latency, where a command takes
effect ``actuation_latency`` steps after it is chosen.

Shapes: observations (..., D) with D the default UAV observation width
(:func:`recon_env.task.observations.uav_layout`), or (..., D +
:data:`recon_env.task.body_frame.DELAY_WIDTH`) ``"uav_delay"`` rows; actions (..., 1), in [-1, 1]
when the wrapped policy has ``normalize_actions = True``, else in rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from recon_env.sim import kernels as kn
from recon_env.sim.config import ReconConfig
from recon_env.sim.core import broadcast_rows
from recon_env.task.body_frame import DELAY_WIDTH
from recon_env.task.observations import uav_layout
from recon_env.task.policy import Actor, Policy, policy_actions

DWELL = 3  # the default dwell of UAVShield [steps] (measured: docs/marl.md)
#: The longest dwell [steps]: 10**9 steps are 11.6 days at the paper's T = 1 ms, longer than
#: any episode; the hold counters are int64, and a larger dwell is refused at construction.
MAX_DWELL = 10**9


def avoidance(
    mu: np.ndarray,
    vel_other: np.ndarray,
    other_mask: np.ndarray,
    cos_th: np.ndarray,
    sin_th: np.ndarray,
    *,
    V: float,
    R_c: float,
    omega_max: float,
    tau_h: float,
    d_safe: float,
    trigger: str = "cpa",
) -> tuple[np.ndarray, np.ndarray]:
    """M13 gyroscopic avoidance: (omega_ca, active) with active = A_m non-empty.

    mu: (..., J, 2) p_j - p_m [m]; vel_other: (..., J, 2) u_j [m/s]; other_mask: (..., J)
    bool, the slots that hold another UAV. A coincident pair (mu = 0) counts in A_m but adds
    nothing to S_m. sgn(0) = -1. (``baselines.uav.avoidance`` is this function.)
    """
    mask = np.asarray(other_mask, dtype=np.float64)
    lead, (m, v, k, c, s) = broadcast_rows(
        mu, vel_other, mask, cos_th, sin_th, trailing=(2, 2, 1, 0, 0)
    )
    omega, active = np.empty(c.shape[0]), np.empty(c.shape[0], dtype=bool)
    kn.avoidance_map(
        omega.size, omega, active, m, v, k, c, s, V, R_c, omega_max, tau_h, d_safe,
        trigger == "cpa",
    )  # fmt: skip
    return omega.reshape(lead), active.reshape(lead)


class UAVShield(Policy):
    """``policy`` with the M13/M16 avoidance law switched in while a collision is imminent.

    Parameters
    ----------
    policy: an object with SB3's ``predict(obs, state=None, episode_start=None,
        deterministic=True) -> (actions, state)``, or a callable ``obs -> actions``; it acts
        from the default UAV observation (..., D).
    config: the model; default ``policy.config``.
    d_safe, tau_h, R_c: the shield's trigger (M16 miss distance [m], horizon [s], sensing
        radius [m]); default the configuration's. ``R_c`` above the configuration's has no
        effect: the observation holds only the UAVs sensed within it.
    trigger: ``"cpa"`` (M16, the default whatever the configuration's
        ``avoidance_trigger``) or ``"distance"`` (every sensed UAV within R_c). The shield
        guards against imminent collisions, so it does not follow the literal distance trigger
        of the ``distance-trigger`` scenario: on the paper's orbits (never more than
        d_3 + d_4 = 1.70 m < R_c apart) that trigger is always active and would take the wrapped
        policy's control away for good.
    dwell: the hysteresis [steps] (>= 0, default :data:`DWELL`): an engaged UAV stays engaged
        for ``dwell`` steps after the last step whose threat set is non-empty; 0 is the
        stateless shield.

    Attributes: ``normalize_actions`` (the wrapped policy's), ``group = "uav"``,
    ``last_active`` (the (...) bool engaged flags of the last :meth:`predict`: the threat flags
    of the stateless shield).
    """

    group = "uav"

    def __init__(
        self,
        policy: Any,
        config: ReconConfig | None = None,
        *,
        d_safe: float | None = None,
        tau_h: float | None = None,
        R_c: float | None = None,
        trigger: str | None = None,
        dwell: int = DWELL,
    ) -> None:
        if not (callable(getattr(policy, "predict", None)) or callable(policy)):
            raise TypeError(
                f"UAVShield: policy must have predict(obs) or be callable, got {policy!r}"
            )
        cfg = config if config is not None else getattr(policy, "config", None)
        if not isinstance(cfg, ReconConfig):
            raise TypeError(
                "UAVShield: give config= (the wrapped policy has no ReconConfig .config)"
            )
        group = getattr(policy, "group", None)
        if group not in (None, "", "uav"):  # a policy that names no group may act for UAVs
            raise ValueError(f"UAVShield: the wrapped policy acts for {group!r}, not 'uav'")
        self.policy, self.config = policy, cfg
        self.d_safe = cfg.d_safe if d_safe is None else _positive("d_safe", d_safe)
        self.tau_h = cfg.tau_h if tau_h is None else _positive("tau_h", tau_h)
        self.R_c = cfg.R_c if R_c is None else _positive("R_c", R_c)
        self.trigger = "cpa" if trigger is None else trigger
        if not isinstance(self.trigger, str) or self.trigger not in ("cpa", "distance"):
            raise ValueError(f"UAVShield.trigger: 'cpa' or 'distance', got {self.trigger!r}")
        if (
            isinstance(dwell, bool)
            or not isinstance(dwell, (int, np.integer))
            or not 0 <= dwell <= MAX_DWELL
        ):
            raise ValueError(
                f"UAVShield.dwell: an integer in 0..{MAX_DWELL} (steps), got {dwell!r}"
            )
        self.dwell = int(dwell)
        self.normalize_actions = bool(getattr(policy, "normalize_actions", False))
        self.layout = uav_layout(cfg)
        self.obs_dim = self.layout["other_mask"].stop
        self.last_active: np.ndarray | None = None
        # the dwell state, per observation row: (steps left, avoidance rate held)
        self._held: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        """Forget the hysteresis state (every UAV disengaged), e.g. before a new episode."""
        self._held = None

    def threats(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(omega_ca [rad/s], active) of M13 for observations (..., D): the avoidance rate
        and whether the threat set A_m is non-empty, under the shield's trigger."""
        obs = np.asarray(observation, dtype=np.float64)
        if obs.ndim == 0 or obs.shape[-1] not in (self.obs_dim, self.obs_dim + DELAY_WIDTH):
            raise ValueError(
                f"UAVShield: UAV observations must have shape (..., {self.obs_dim}) (default) "
                f"or (..., {self.obs_dim + DELAY_WIDTH}) (uav_delay), got {obs.shape}"
            )
        lay, lead = self.layout, obs.shape[:-1]
        J = max(self.config.n_uav - 1, 0)
        mu = obs[..., lay["other_pos"]].reshape(*lead, J, 2)
        vel = obs[..., lay["other_vel"]].reshape(*lead, J, 2)
        mask = obs[..., lay["other_mask"]] > 0.5
        heading = obs[..., lay["heading"]]
        cfg = self.config
        return avoidance(
            mu, vel, mask, heading[..., 0], heading[..., 1], V=cfg.V, R_c=self.R_c,
            omega_max=cfg.omega_max, tau_h=self.tau_h, d_safe=self.d_safe, trigger=self.trigger,
        )  # fmt: skip

    def _predict(self, obs: np.ndarray, *sb3: Any) -> tuple[np.ndarray, Any]:
        """The wrapped policy's actions, replaced by omega_ca where a collision is imminent:
        (actions (..., 1), the wrapped policy's state); ``sb3`` (state, episode_start,
        deterministic) goes to the wrapped policy's ``predict``."""
        if callable(getattr(self.policy, "predict", None)):
            act, state = self.policy.predict(obs, *sb3)
        else:
            act, state = self.policy(obs), sb3[0]
        act = np.asarray(act)
        want = (*obs.shape[:-1], 1)
        if act.shape != want:
            raise ValueError(
                f"UAVShield: the wrapped policy {_policy_name(self.policy)} returned actions of "
                f"shape {act.shape} for observations of shape {obs.shape}; expected {want}"
            )
        if act.dtype.kind not in "biuf":  # complex, strings, objects: not actions
            raise ValueError(
                f"UAVShield: the wrapped policy {_policy_name(self.policy)} returned "
                f"{act.dtype} actions; real numbers needed"
            )
        dtype = act.dtype if np.issubdtype(act.dtype, np.floating) else np.float32
        act = act.astype(dtype)
        omega_ca, active = self.threats(obs)
        if self.dwell > 0:
            omega_ca, active = self._hold(omega_ca, active, sb3[1] if len(sb3) > 1 else None)
        if self.normalize_actions:
            omega_ca = omega_ca / self.config.omega_max
        self.last_active = active
        out = np.where(active[..., None], omega_ca[..., None].astype(dtype), act)
        return out, state

    def _hold(
        self, omega_ca: np.ndarray, active: np.ndarray, episode_start: Any
    ) -> tuple[np.ndarray, np.ndarray]:
        """The dwell: (omega, engaged). A row whose threat set is non-empty engages for
        ``dwell`` more steps; while held it keeps the avoidance rate of its last threat step."""
        count, last = self._held if self._held is not None else (None, None)
        if count is None or count.shape != active.shape:
            count, last = np.zeros(active.shape, dtype=np.int64), np.zeros(active.shape)
        if episode_start is not None:
            count = np.where(_row_flags(episode_start, count.shape), 0, count)
        held = ~active & (count > 0)
        omega = np.where(held, last, omega_ca)
        self._held = (
            np.where(active, self.dwell, np.maximum(count - 1, 0)),
            np.where(active, omega_ca, last),
        )
        return omega, active | held


class ShieldedPolicy(Policy):
    """``inner`` with its UAV actor run under a fresh :class:`UAVShield` for every batch of
    episodes (``recon-env benchmark``'s ``SPEC+shield``, in the configuration's units and
    trigger): the group it acts for, its observation hook and whether it can act are the
    wrapped policy's; the reference controller (an actor of None) is its own shield (M14) and
    a UGV actor is unchanged."""

    def __init__(self, inner: Policy) -> None:
        self.inner = inner

    @property  # type: ignore[override]
    def group(self) -> str | None:
        return self.inner.group

    @property  # type: ignore[override]
    def observation_fn(self) -> str:
        return self.inner.observation_fn

    def mismatch(self, config: Any, group: str, observation_fn: Any = None) -> str | None:
        return self.inner.mismatch(config, group, observation_fn)

    def acting(self, config: Any, group: str) -> Policy:
        return ShieldedPolicy(self.inner.acting(config, group))

    def actor(self, config: Any, group: str, seeds: Sequence[int]) -> Actor | None:
        inner = self.inner.actor(config, group, seeds)
        if inner is None or group != "uav":
            return inner

        def rows(obs: np.ndarray) -> np.ndarray:  # (rows, 1), whatever shape the actor gives
            return policy_actions(inner(obs), obs.shape[0], 1, "uav")

        shield = UAVShield(rows, config)  # physical units, like the actor it wraps
        return lambda obs: shield.predict(obs)[0]


def shielded(policy: Any, config: ReconConfig | None = None, **trigger: Any) -> UAVShield:
    """``UAVShield(policy, config, **trigger)`` (a factory for benchmark specs)."""
    return UAVShield(policy, config, **trigger)


def _row_flags(episode_start: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``episode_start`` as one flag per observation row: a scalar, one per row, or one per
    environment of an environment-major batch (B,) of rows (B * M,)."""
    start = np.asarray(episode_start, dtype=bool).reshape(-1)
    rows = int(np.prod(shape))
    if start.size == 1 or start.size == rows:
        return np.broadcast_to(start, (rows,)).reshape(shape)
    if len(shape) == 1 and start.size and rows % start.size == 0:
        return np.repeat(start, rows // start.size)
    raise ValueError(
        f"UAVShield: episode_start has {start.size} flags, not 1, one per observation row "
        f"({rows}) or one per environment of the rows"
    )


def _positive(name: str, value: Any) -> float:
    """A finite real number > 0 (no booleans, no strings)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.number):
        raise ValueError(f"UAVShield.{name}: a number (finite, > 0), got {value!r}")
    if isinstance(value, complex | np.complexfloating):
        raise ValueError(f"UAVShield.{name}: a real number (finite, > 0), got {value!r}")
    try:
        v = float(value)
    except OverflowError:  # an int beyond float64
        v = math.inf
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"UAVShield.{name}: must be finite and > 0, got {value!r}")
    return v


def _policy_name(policy: Any) -> str:
    """How an error names a wrapped policy."""
    name = getattr(policy, "name", None)
    return repr(name) if isinstance(name, str) else type(policy).__name__


ShieldFactory = Callable[..., UAVShield]

__all__ = ["DWELL", "MAX_DWELL", "ShieldedPolicy", "UAVShield", "avoidance", "shielded"]
