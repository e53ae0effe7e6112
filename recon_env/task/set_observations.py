"""Size-invariant observations: each agent's own features plus a padded, masked set of its K
nearest neighbours (registered observation hook ``"set"``, :class:`SetObservation`).

The default observation (:mod:`recon_env.task.observations`) has one slot per possible neighbour,
so its width grows with N and M and a policy trained on one team cannot act for another. Here
every agent sees the same number of values for any N, M and graph:

- **UGV i**: its own on-board data, then the K_ugv nearest of its graph neighbours in force
  (j in N_i), nearest first by the distance of the delayed table entry ``||r~_ij - r_i||``
  (ties: the lower index first), padded with zero slots when i has fewer than K_ugv.
- **UAV m**: its own orbit data, then the K_uav nearest of the other UAVs it senses (within
  R_c, the ``other_mask`` of the default observation), nearest first, padded likewise.

Flat layout of one row (``own | slots | mask``; :meth:`SetObservation.layout`):

=========  ==========  ===================================================================
part       width       content
=========  ==========  ===================================================================
own        A           the agent's own features (:data:`UGV_OWN`, :data:`UAV_OWN`)
slots      K F         slot q (q = 0..K-1, nearest first) holds F features
                       (:data:`UGV_SLOT`, :data:`UAV_SLOT`) at ``A + q F .. A + (q+1) F``
mask       K           1.0 where slot q holds a neighbour, 0.0 for padding
=========  ==========  ===================================================================

UGV (A = 9, F = 7): own ``vel`` (2) u_i [m/s], ``cen`` (2) c_i - r_i [m], ``own_pos`` (2),
``own_vel`` (2) the own table entry (as the default observation), ``own_age`` (1) tau_ii T
[s]; per slot ``pos`` (2) r~_ij - r_i [m], ``vel`` (2) u~_ij [m/s], ``cen`` (2) c~_ij - r_i [m],
``age`` (1) tau_ij T [s]. Ages are in seconds (steps times T), not steps, so their scale
does not grow with the TDMA cycle N.

UAV (A = 9, F = 4): own ``delta`` (2), ``delta_prev`` (2), ``heading`` (2), ``dc`` (2),
``radius`` (1) as the default observation; per slot ``pos`` (2) p_j - p_m [m], ``vel`` (2)
u_j [m/s].

Residual rows (``uav_frame="body_ref"``, hook ``"set_body_ref"``, A = 15, F = 5): the body-frame
rows with, after the 8 own body features, ``ref`` the analytic law's turn rate / omega_max
(:func:`uav_reference_rate`: M10-M16 with the CPA trigger, from the same default
observation), ``pending`` (5) the commands in flight / omega_max and ``latency`` L / 5
(:func:`recon_env.task.body_frame.pending_features`; latencies above 5 steps are refused).
A residual UAV set policy (``"residual"`` in its file,
:class:`recon_env.policies.policy_file.SetPolicy`) flies ``clip(ref + s y, -1, 1)`` with
``ref`` read back from its own rows (:func:`set_reference`), so the reference needs no default
observation of the team's width, and with y = 0 it is the analytic law at every team size.

Padded slots are all zero and a consumer must read the mask: the set policies of
:mod:`training.set_nets` (and :func:`recon_env.sim.kernels.mlp.set_forward`) ignore a padded
slot whatever it holds. The values are the default observation's, regrouped and sorted, so
the hook sees nothing the analytic controllers do not; a UGV with more than K_ugv neighbours
(the complete graph with N > K_ugv + 1) sees its K_ugv nearest only. All of it is numpy on the
(B, n, ...) arrays of the batch: no per-agent Python loop. The TorchRL env
(:mod:`recon_env.envs.torchrl`) also gives the slots as ``(group, "neighbours")`` [B, n, K, F] and
``(group, "neighbour_mask")`` [B, n, K] bool (:meth:`SetObservation.tensor_entries`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from gymnasium import spaces

from recon_env.sim.config import ReconConfig, uav_radii, ugv_slots
from recon_env.task.body_frame import (
    DELAY_WIDTH,
    DELAY_WINDOW,
    UAV_BODY_FIELDS,
    check_delay_window,
    pending_features,
    uav_body_features,
    uav_body_limits,
)
from recon_env.task.controllers import uav_action_from_obs
from recon_env.task.hooks import LazyGroups, World, register_observation
from recon_env.task.observations import bounds, uav_layout, uav_limits, ugv_layout, ugv_limits

#: the own and per-slot features of each group, (name, width)
UGV_OWN = (("vel", 2), ("cen", 2), ("own_pos", 2), ("own_vel", 2), ("own_age", 1))
UGV_SLOT = (("pos", 2), ("vel", 2), ("cen", 2), ("age", 1))
UAV_OWN = (("delta", 2), ("delta_prev", 2), ("heading", 2), ("dc", 2), ("radius", 1))
UAV_SLOT = (("pos", 2), ("vel", 2))
#: the UAV rows in the UAV's body frame (``uav_frame="body"``, hook ``"set_body"``): the own
#: features of :data:`recon_env.task.body_frame.UAV_BODY_FIELDS` and per slot the other UAV's
#: position and velocity relative to this one in body axes (velocity / V) and its distance
UAV_BODY_OWN = tuple((name, 1) for name in UAV_BODY_FIELDS)
UAV_BODY_SLOT = (("pos", 2), ("vel", 2), ("dist", 1))
#: the body-frame UAV rows of a residual policy (``uav_frame="body_ref"``, hook
#: ``"set_body_ref"``): the body-frame own features, then ``ref`` the analytic law's turn rate
#: / omega_max (:func:`uav_reference_rate`, what the residual corrects), ``pending`` the
#: commands in flight / omega_max (5) and ``latency`` L / 5
#: (:func:`recon_env.task.body_frame.pending_features`); the slots as ``"set_body"``'s
UAV_BODY_REF_OWN = (*UAV_BODY_OWN, ("ref", 1), ("pending", DELAY_WINDOW), ("latency", 1))
OWN = {"ugv": UGV_OWN, "uav": UAV_OWN, "uav_body": UAV_BODY_OWN, "uav_body_ref": UAV_BODY_REF_OWN}
SLOT = {"ugv": UGV_SLOT, "uav": UAV_SLOT, "uav_body": UAV_BODY_SLOT,
        "uav_body_ref": UAV_BODY_SLOT}  # fmt: skip
FRAMES = ("world", "body", "body_ref")
#: the registered hook of each frame of the UAV rows, and the frame of each hook
HOOKS = {"world": "set", "body": "set_body", "body_ref": "set_body_ref"}
FRAME_OF = {hook: frame for frame, hook in HOOKS.items()}
#: the frames whose UAV rows carry the analytic reference (a residual set policy acts on them)
REFERENCE_FRAMES = ("body_ref",)
#: the default neighbour counts of the registered hook
DEFAULT_SLOTS = {"ugv": 8, "uav": 6}
MAX_SLOTS = 1024


def _width(fields: tuple[tuple[str, int], ...]) -> int:
    return sum(w for _, w in fields)


def _row_key(group: str, frame: str) -> str:
    if frame not in FRAMES:
        raise ValueError(f"set observation frame: one of {FRAMES}, got {frame!r}")
    return group if group == "ugv" or frame == "world" else f"uav_{frame}"


def set_dims(group: str, slots: int, frame: str = "world") -> tuple[int, int, int]:
    """(A, F, K): the own width, the per-slot width and the slot count of ``group``'s rows
    (UAV rows in ``frame``, one of :data:`FRAMES`); a row has A + K F + K values."""
    key = _row_key(group, frame)
    return _width(OWN[key]), _width(SLOT[key]), slots


def uav_reference_rate(obs: np.ndarray, config: ReconConfig) -> np.ndarray:
    """The analytic UAV law's turn rate (...) [rad/s] from default UAV observations (..., D),
    under the M16 CPA trigger whatever ``config.avoidance_trigger`` says: the reference a
    residual UAV policy corrects (:func:`recon_env.policies.policy_file.reference_action`)."""
    if config.avoidance_trigger != "cpa":
        config = config.replace(avoidance_trigger="cpa")
    return uav_action_from_obs(np.asarray(obs, dtype=np.float64), config)[0]


def set_reference(group: str, rows: np.ndarray, frame: str, slots: int) -> np.ndarray:
    """The reference action (..., 1) in units of the action bound that set rows (..., A + K F
    + K) of a frame in :data:`REFERENCE_FRAMES` carry (their ``ref`` column); ValueError for a
    group or frame without one, or rows of another width."""
    if group != "uav" or frame not in REFERENCE_FRAMES:
        raise ValueError(
            f"set rows of the {group} group in frame {frame!r} carry no reference action "
            f"(the UAV rows of {REFERENCE_FRAMES} do)"
        )
    own, _, _ = split_rows(rows, *set_dims(group, slots, frame))
    i = _width(UAV_BODY_OWN)
    return own[..., i : i + 1]


def split_rows(
    rows: np.ndarray, own_dim: int, slot_dim: int, slots: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Views (own (..., A), neighbours (..., K, F), mask (..., K)) of flat rows (..., A + K F
    + K); ValueError when the last axis has another width."""
    rows = np.asarray(rows)
    width = own_dim + slots * slot_dim + slots
    if rows.ndim == 0 or rows.shape[-1] != width:
        raise ValueError(
            f"set observation rows need {width} values in their last axis (own {own_dim} + "
            f"{slots} slots x {slot_dim} + mask {slots}), got shape {rows.shape}"
        )
    lead = rows.shape[:-1]
    own = rows[..., :own_dim]
    nbr = rows[..., own_dim : own_dim + slots * slot_dim].reshape(*lead, slots, slot_dim)
    return own, nbr, rows[..., own_dim + slots * slot_dim :]


def _check_slots(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"SetObservation.{name}: must be an int in 1..{MAX_SLOTS}, got {value!r}")
    if not 1 <= int(value) <= MAX_SLOTS:
        raise ValueError(f"SetObservation.{name}: must be in 1..{MAX_SLOTS}, got {value!r}")
    return int(value)


def nearest_slots(pos: np.ndarray, valid: np.ndarray, slots: int) -> tuple[np.ndarray, np.ndarray]:
    """The indices (..., K) of the ``slots`` nearest valid entries of ``pos`` (..., S, 2)
    (nearest first, ties by lower index; stable) and their mask (..., K) bool; when fewer
    than K are valid (or S < K) the remaining indices are 0 with mask False."""
    S = pos.shape[-2]
    dist = np.where(valid, np.hypot(pos[..., 0], pos[..., 1]), np.inf)
    take = min(slots, S)
    order = np.argsort(dist, axis=-1, kind="stable")[..., :take]
    mask = np.take_along_axis(valid, order, axis=-1)
    if take < slots:
        pad = [(0, 0)] * (order.ndim - 1) + [(0, slots - take)]
        order, mask = np.pad(order, pad), np.pad(mask, pad)
    return np.where(mask, order, 0), mask


def _gather(
    own: np.ndarray, feats: list[np.ndarray], order: np.ndarray, mask: np.ndarray
) -> np.ndarray:
    """Rows (B, n, A + K F + K) float64: ``own`` (B, n, A), the slot features ``feats``
    (each (B, n, S, w)) gathered at ``order`` (B, n, K), zero where ``mask`` is False."""
    B, n, K = order.shape
    parts = []
    for f in feats:
        if f.shape[-2] == 0:
            parts.append(np.zeros((B, n, K, f.shape[-1])))
        else:
            parts.append(np.take_along_axis(f, order[..., None], axis=-2))
    slots = np.where(mask[..., None], np.concatenate(parts, axis=-1), 0.0)
    flat = slots.reshape(B, n, K * slots.shape[-1])
    return np.concatenate((own, flat, mask.astype(np.float64)), axis=-1)


def ugv_set_rows(obs: np.ndarray, config: ReconConfig, slots: int) -> np.ndarray:
    """The UGV set rows (B, N, 9 + 8 K) from default UGV observations (B, N, 9 + 8 S)."""
    lay, S = ugv_layout(config), ugv_slots(config)
    B, N = obs.shape[:2]
    part = lambda name, w: obs[..., lay[name]].reshape(B, N, S, w)  # noqa: E731
    pos = part("nbr_pos", 2)
    order, mask = nearest_slots(pos, part("nbr_mask", 1)[..., 0] > 0.5, slots)
    own = np.concatenate(
        [obs[..., lay[name]] for name, _ in UGV_OWN[:-1]] + [obs[..., lay["own_age"]] * config.T],
        axis=-1,
    )
    feats = [pos, part("nbr_vel", 2), part("nbr_cen", 2), part("nbr_age", 1) * config.T]
    return _gather(own, feats, order, mask)


def uav_set_rows(obs: np.ndarray, config: ReconConfig, slots: int) -> np.ndarray:
    """The UAV set rows (B, M, 9 + 5 K) from default UAV observations (B, M, 9 + 5 (M-1))."""
    lay, S = uav_layout(config), max(config.n_uav - 1, 0)
    B, M = obs.shape[:2]
    part = lambda name, w: obs[..., lay[name]].reshape(B, M, S, w)  # noqa: E731
    pos = part("other_pos", 2)
    order, mask = nearest_slots(pos, part("other_mask", 1)[..., 0] > 0.5, slots)
    own = np.concatenate([obs[..., lay[name]] for name, _ in UAV_OWN], axis=-1)
    return _gather(own, [pos, part("other_vel", 2)], order, mask)


def uav_body_set_rows(obs: np.ndarray, config: ReconConfig, slots: int) -> np.ndarray:
    """The body-frame UAV set rows (B, M, 8 + 6 K) from default UAV observations: the
    body-frame features of :func:`recon_env.task.body_frame.uav_body_features` (the compiled rows
    the ``"uav_body"`` hook computes), their other-UAV slots sorted nearest first."""
    B, M = obs.shape[:2]
    S = max(config.n_uav - 1, 0)
    feats = uav_body_features(obs, config)
    A = len(UAV_BODY_FIELDS)
    sl = feats[..., A:].reshape(B, M, S, 6)  # pos (2), vel (2), distance, mask
    order, mask = nearest_slots(sl[..., 0:2], sl[..., 5] > 0.5, slots)
    return _gather(feats[..., :A], [sl[..., 0:2], sl[..., 2:4], sl[..., 4:5]], order, mask)


def uav_body_ref_set_rows(
    obs: np.ndarray, pending: np.ndarray, config: ReconConfig, slots: int
) -> np.ndarray:
    """The UAV rows of frame ``"body_ref"`` (B, M, 15 + 6 K): those of
    :func:`uav_body_set_rows`, with the analytic turn rate / omega_max and ``pending`` (B, M,
    6), the :func:`recon_env.task.body_frame.pending_features` of the commands in flight,
    after the own features."""
    rows = uav_body_set_rows(obs, config, slots)
    A = len(UAV_BODY_FIELDS)
    ref = uav_reference_rate(obs, config)[..., None] / config.omega_max
    return np.concatenate((rows[..., :A], ref, pending, rows[..., A:]), axis=-1)


class SetObservation:
    """The size-invariant observation (module doc): ``ugv_slots`` K_ugv graph neighbours per
    UGV and ``uav_slots`` K_uav sensed UAVs per UAV (ints in 1..1024; defaults 8 and 6,
    :data:`DEFAULT_SLOTS`); ``uav_frame``: ``"world"`` (the default layout's axes) or
    ``"body"`` (the UAV rows in the UAV's body frame, :data:`UAV_BODY_OWN`,
    :data:`UAV_BODY_SLOT`) or ``"body_ref"`` (those with the analytic reference and the
    commands in flight, :data:`UAV_BODY_REF_OWN`; actuation latency at most 5 steps).
    Registered as ``observation_fn="set"`` and, with the body frames, ``"set_body"`` and
    ``"set_body_ref"`` (:data:`HOOKS`)."""

    def __init__(
        self,
        ugv_slots: int = DEFAULT_SLOTS["ugv"],
        uav_slots: int = DEFAULT_SLOTS["uav"],
        uav_frame: str = "world",
    ) -> None:
        self.slots = {
            "ugv": _check_slots("ugv_slots", ugv_slots),
            "uav": _check_slots("uav_slots", uav_slots),
        }
        if not isinstance(uav_frame, str) or uav_frame not in FRAMES:
            raise ValueError(f"SetObservation.uav_frame: one of {FRAMES}, got {uav_frame!r}")
        self.uav_frame = uav_frame

    @property
    def name(self) -> str:
        """The registered name of this frame's hook (:data:`HOOKS`)."""
        return HOOKS[self.uav_frame]

    def _key(self, group: str) -> str:
        return _row_key(group, self.uav_frame)

    def dims(self, group: str) -> tuple[int, int, int]:
        """(A, F, K) of ``group`` (:func:`set_dims`)."""
        return set_dims(group, self.slots[group], self.uav_frame)

    def layout(self, group: str, config: ReconConfig | None = None) -> dict[str, slice]:
        """Name -> slice of a flat row: ``own``, ``slots``, ``mask``, each own feature by
        name, and ``slot_<q>`` for each slot q (its F values)."""
        A, F, K = self.dims(group)
        out, start = {}, 0
        for name, w in OWN[self._key(group)]:
            out[name] = slice(start, start + w)
            start += w
        out["own"] = slice(0, A)
        out["slots"] = slice(A, A + K * F)
        for q in range(K):
            out[f"slot_{q}"] = slice(A + q * F, A + (q + 1) * F)
        out["mask"] = slice(A + K * F, A + K * F + K)
        return out

    def split(self, group: str, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(own, neighbours (..., K, F), mask (..., K)) views of flat rows."""
        return split_rows(rows, *self.dims(group))

    def spaces(self, config: ReconConfig) -> dict[str, spaces.Box]:
        b = bounds(config)
        lows = {"ugv": ugv_limits(config), "uav": uav_limits(config)}
        lays = {"ugv": ugv_layout(config), "uav": uav_layout(config)}
        slot_bounds = {
            "ugv": [(-b.pos, b.pos)] * 2 + [(-b.vel, b.vel)] * 2 + [(-b.pos, b.pos)] * 2
            + [(0.0, b.age * config.T)],
            "uav": [(-b.pos, b.pos)] * 2 + [(-config.V, config.V)] * 2,
        }  # fmt: skip
        out = {}
        for g in ("ugv", "uav"):
            K = self.slots[g]
            low, high = lows[g]
            own = np.concatenate([np.arange(lays[g][name].start, lays[g][name].stop)
                                  for name, _ in OWN[g]])  # fmt: skip
            olo, ohi = low[own].copy(), high[own].copy()
            if g == "ugv":
                olo[-1], ohi[-1] = 0.0, b.age * config.T  # own age in seconds
            slo = np.tile([lo for lo, _ in slot_bounds[g]], K)
            shi = np.tile([hi for _, hi in slot_bounds[g]], K)
            lo_all = np.concatenate((olo, slo, np.zeros(K)))
            hi_all = np.concatenate((ohi, shi, np.ones(K)))
            out[g] = spaces.Box(low=lo_all, high=hi_all, dtype=np.float64)
        if self.uav_frame != "world":
            out["uav"] = self._body_space(config)
        return out

    def _body_space(self, config: ReconConfig) -> spaces.Box:
        A = len(UAV_BODY_FIELDS)
        K = self.slots["uav"]
        low, high = uav_body_limits(config)
        # the slot bounds of a team with other UAVs (M = 1 has no slot to take them from)
        ref = config if config.n_uav >= 2 else config.replace(d=uav_radii(2))
        slo, shi = (a[A : A + 5] for a in uav_body_limits(ref))
        olo, ohi = low[:A], high[:A]
        if self.uav_frame == "body_ref":  # the reference, the commands in flight, L / 5
            check_delay_window(config, f"observation_fn={self.name!r}")
            extra_lo = np.concatenate(([-1.0], np.full(DELAY_WINDOW, -1.0), [0.0]))
            olo = np.concatenate((olo, extra_lo))
            ohi = np.concatenate((ohi, np.ones(DELAY_WIDTH + 1)))
        return spaces.Box(
            low=np.concatenate((olo, np.tile(slo, K), np.zeros(K))),
            high=np.concatenate((ohi, np.tile(shi, K), np.ones(K))),
            dtype=np.float64,
        )

    def _uav_rows(self, world: World) -> np.ndarray:
        cfg, K = world.config, self.slots["uav"]
        if self.uav_frame == "world":
            return uav_set_rows(world.uav_obs, cfg, K)
        if self.uav_frame == "body":
            return uav_body_set_rows(world.uav_obs, cfg, K)
        pending = pending_features(world.uav_pending, cfg, world.uav_latency)
        return uav_body_ref_set_rows(world.uav_obs, pending, cfg, K)

    def __call__(self, world: World) -> Mapping[str, np.ndarray]:
        cfg = world.config
        return LazyGroups(
            {
                "ugv": lambda: ugv_set_rows(world.ugv_obs, cfg, self.slots["ugv"]),
                "uav": lambda: self._uav_rows(world),
            }
        )

    def tensor_entries(self, group: str, rows: np.ndarray) -> dict[str, np.ndarray]:
        """The masked-set view of API rows (B, n, A + K F + K) for the TorchRL env:
        ``neighbours`` (B, n, K, F) (a copy, same dtype) and ``neighbour_mask`` (B, n, K)
        bool."""
        _, nbr, mask = self.split(group, rows)
        return {"neighbours": np.ascontiguousarray(nbr), "neighbour_mask": mask > 0.5}

    def tensor_spaces(
        self, group: str, config: ReconConfig
    ) -> list[tuple[str, tuple[object, object]]]:
        """The specs of :meth:`tensor_entries` per agent, as ``(key, (low, high))``:
        ``neighbours`` with (K, F) float bounds, ``neighbour_mask`` as ``((K,), None)``, a
        bool entry of that shape."""
        box = self.spaces(config)[group]
        _, F, K = self.dims(group)
        sl = self.layout(group)["slots"]
        return [
            ("neighbours", (box.low[sl].reshape(K, F), box.high[sl].reshape(K, F))),
            ("neighbour_mask", ((K,), None)),
        ]

    def __repr__(self) -> str:
        return (
            f"SetObservation(ugv_slots={self.slots['ugv']}, uav_slots={self.slots['uav']}, "
            f"uav_frame={self.uav_frame!r})"
        )


class SetBodyObservation(SetObservation):
    """:class:`SetObservation` with the UAV rows in the body frame (``"set_body"``)."""

    def __init__(
        self, ugv_slots: int = DEFAULT_SLOTS["ugv"], uav_slots: int = DEFAULT_SLOTS["uav"]
    ) -> None:
        super().__init__(ugv_slots, uav_slots, uav_frame="body")


register_observation("set", SetObservation)


class SetBodyRefObservation(SetObservation):
    """:class:`SetObservation` with the UAV rows of frame ``"body_ref"``
    (``"set_body_ref"``)."""

    def __init__(
        self, ugv_slots: int = DEFAULT_SLOTS["ugv"], uav_slots: int = DEFAULT_SLOTS["uav"]
    ) -> None:
        super().__init__(ugv_slots, uav_slots, uav_frame="body_ref")


register_observation("set_body", SetBodyObservation)
register_observation("set_body_ref", SetBodyRefObservation)

__all__ = [
    "DEFAULT_SLOTS",
    "FRAMES",
    "FRAME_OF",
    "HOOKS",
    "MAX_SLOTS",
    "OWN",
    "REFERENCE_FRAMES",
    "SLOT",
    "SetBodyObservation",
    "SetBodyRefObservation",
    "SetObservation",
    "nearest_slots",
    "set_dims",
    "set_reference",
    "split_rows",
    "uav_body_ref_set_rows",
    "uav_body_set_rows",
    "uav_reference_rate",
    "uav_set_rows",
    "ugv_set_rows",
]
