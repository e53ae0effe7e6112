"""On-board observations: what each vehicle holds, as batched arrays with named layouts.

The default observation of an agent is exactly its on-board data (MODEL.md sections 1-3),
translated so that the agent sits at the origin (axes stay world-aligned, so no rotation adds
rounding). Arrays are built for all environments and agents at once, in float64; the
environments cast them to their observation dtype. The reference policies
(:mod:`baselines.policies`) act from these arrays alone, and :func:`recon_env.simulate`
runs them on exactly these arrays, so a policy sees nothing the analytic controller does not.

UGV i (``N - 1`` neighbour slots, the other UGVs in index order):

=============  =========  ======================================================  =======
name           shape      meaning                                                 unit
=============  =========  ======================================================  =======
``vel``        (2,)       u_i(k), own current velocity                            m/s
``cen``        (2,)       c_i(k) - r_i(k), own centroid estimate (M8)             m
``own_pos``    (2,)       r~_ii - r_i(k), own table entry (0 if own_state=current) m
``own_vel``    (2,)       u~_ii, own table entry (u_i(k) if own_state=current)    m/s
``own_age``    (1,)       tau_ii, age of the own entry (M2)                       steps
``nbr_pos``    (N-1, 2)   r~_ij - r_i(k), delayed neighbour position              m
``nbr_vel``    (N-1, 2)   u~_ij, delayed neighbour velocity                       m/s
``nbr_cen``    (N-1, 2)   c~_ij - r_i(k), delayed neighbour centroid estimate     m
``nbr_age``    (N-1,)     tau_ij (M2)                                             steps
``nbr_mask``   (N-1,)     1 if j is a neighbour in force (j in N_i), else 0       -
=============  =========  ======================================================  =======

Table entries are the raw received values (~); the compensation of M3 is the receiver's
processing (:func:`recon_env.core.compensate`). Slots of non-neighbours are all zero.

UAV m (``M - 1`` slots, the other UAVs in index order):

===============  =========  ==================================================  =====
name             shape      meaning                                             unit
===============  =========  ==================================================  =====
``delta``        (2,)       p_m(k) - c_hat(k) (M10)                              m
``delta_prev``   (2,)       p_m(k-1) - c_hat(k-1) (M10; k = 0: the k = 0 value)  m
``heading``      (2,)       cos theta_m, sin theta_m                            -
``dc``           (2,)       c_hat(k) - c_hat(k-1) (M10)                          m
``radius``       (1,)       d_m, desired orbit radius                           m
``other_pos``    (M-1, 2)   p_j - p_m (mu_mj of M13)                             m
``other_vel``    (M-1, 2)   u_j = V (cos theta_j, sin theta_j)                  m/s
``other_mask``   (M-1,)     1 if ||p_j - p_m|| <= R_c (sensed), else 0          -
===============  =========  ==================================================  =====

Slots of UAVs beyond R_c are all zero. Every value is clipped into the declared finite bounds
(:func:`bounds`), which hold for any action sequence of a valid configuration started from its
initial-condition ranges, so the clip only acts on user-given initial states far outside them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recon_env.config import ReconConfig
from recon_env.core import ReconCore

UGV_FIELDS: tuple[tuple[str, int, str], ...] = (
    # name, width per slot, kind ("own" or "slot")
    ("vel", 2, "own"),
    ("cen", 2, "own"),
    ("own_pos", 2, "own"),
    ("own_vel", 2, "own"),
    ("own_age", 1, "own"),
    ("nbr_pos", 2, "slot"),
    ("nbr_vel", 2, "slot"),
    ("nbr_cen", 2, "slot"),
    ("nbr_age", 1, "slot"),
    ("nbr_mask", 1, "slot"),
)
UAV_FIELDS: tuple[tuple[str, int, str], ...] = (
    ("delta", 2, "own"),
    ("delta_prev", 2, "own"),
    ("heading", 2, "own"),
    ("dc", 2, "own"),
    ("radius", 1, "own"),
    ("other_pos", 2, "slot"),
    ("other_vel", 2, "slot"),
    ("other_mask", 1, "slot"),
)


def _layout(fields: tuple[tuple[str, int, str], ...], slots: int) -> dict[str, slice]:
    out, start = {}, 0
    for name, width, kind in fields:
        size = width * (slots if kind == "slot" else 1)
        out[name] = slice(start, start + size)
        start += size
    return out


def ugv_layout(config: ReconConfig) -> dict[str, slice]:
    """Name -> slice of the default UGV observation (length 9 + 8 (N - 1))."""
    return _layout(UGV_FIELDS, config.n_ugv - 1)


def uav_layout(config: ReconConfig) -> dict[str, slice]:
    """Name -> slice of the default UAV observation (length 9 + 5 (M - 1))."""
    return _layout(UAV_FIELDS, max(config.n_uav - 1, 0))


@dataclass(frozen=True)
class Bounds:
    """Finite bounds of every observed quantity: |position| <= pos [m], |velocity| <= vel
    [m/s], age <= age [steps]."""

    pos: float
    vel: float
    age: float


def bounds(config: ReconConfig) -> Bounds:
    """Worst-case bounds over an episode for any admissible actions.

    |u| <= max|u(0)| + alpha_max T K per axis; a position moves at most K T max(|u|, V) from
    its initial range, and a difference of two positions is at most twice that.
    """
    K, T = config.episode_steps, config.T
    vel = max(abs(x) for x in config.ugv_vel_range) + config.alpha_max * T * K
    extent = max(abs(x) for x in (*config.ugv_pos_range, *config.uav_pos_range))
    pos = 2.0 * (extent + K * T * max(vel, config.V) * np.sqrt(2.0))
    return Bounds(pos=float(pos), vel=float(vel), age=float(K))


def _limits(
    fields: tuple[tuple[str, int, str], ...], slots: int, b: Bounds, config: ReconConfig
) -> tuple[np.ndarray, np.ndarray]:
    kinds = {
        "vel": (-b.vel, b.vel),
        "own_vel": (-b.vel, b.vel),
        "nbr_vel": (-b.vel, b.vel),
        "own_age": (0.0, b.age),
        "nbr_age": (0.0, b.age),
        "nbr_mask": (0.0, 1.0),
        "other_mask": (0.0, 1.0),
        "heading": (-1.0, 1.0),
        "radius": (0.0, max(config.d, default=1.0)),
        "other_vel": (-config.V, config.V),
    }
    lo, hi = [], []
    for name, width, kind in fields:
        size = width * (slots if kind == "slot" else 1)
        low, high = kinds.get(name, (-b.pos, b.pos))
        lo.append(np.full(size, low))
        hi.append(np.full(size, high))
    return np.concatenate(lo), np.concatenate(hi)


def ugv_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the default UGV observation, float64 arrays."""
    return _limits(UGV_FIELDS, config.n_ugv - 1, bounds(config), config)


def uav_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the default UAV observation, float64 arrays."""
    return _limits(UAV_FIELDS, max(config.n_uav - 1, 0), bounds(config), config)


def other_slots(n: int) -> np.ndarray:
    """(n, n-1) index of the other agents of each agent, in index order."""
    full = np.broadcast_to(np.arange(n), (n, n))
    return full[~np.eye(n, dtype=bool)].reshape(n, n - 1) if n > 1 else np.zeros((n, 0), int)


class OnBoardObserver:
    """Builds the default observations of every agent of a :class:`ReconCore`, batched."""

    def __init__(self, config: ReconConfig) -> None:
        self.config = config
        N, M = config.n_ugv, config.n_uav
        self.ugv_others = other_slots(N)  # (N, N-1)
        self.uav_others = other_slots(M)  # (M, M-1)
        self._rows_ugv = np.arange(N)[:, None]
        self.ugv_low, self.ugv_high = ugv_limits(config)
        self.uav_low, self.uav_high = uav_limits(config)
        self.ugv_dim, self.uav_dim = self.ugv_low.size, self.uav_low.size

    def ugv(self, core: ReconCore) -> np.ndarray:
        """(B, N, 9 + 8 (N-1)) float64 default UGV observations."""
        cfg, B, N = self.config, core.B, core.N
        i, others = np.arange(N), self.ugv_others
        rows = self._rows_ugv
        pos = core.ugv_pos  # (B, N, 2)
        age = core.k[:, None, None] - core.tab_stamp  # (B, N, N)
        if cfg.own_state == "current":
            own_pos = np.zeros((B, N, 2))
            own_vel = core.ugv_vel
            own_age = np.zeros((B, N, 1))
        else:
            own_pos = core.tab_pos[:, i, i] - pos
            own_vel = core.tab_vel[:, i, i]
            own_age = age[:, i, i][..., None].astype(np.float64)
        mask = core.nbr_mask[:, rows, others]  # (B, N, N-1) neighbours in force
        m2 = mask[..., None]
        nbr_pos = np.where(m2, core.tab_pos[:, rows, others] - pos[:, :, None, :], 0.0)
        nbr_vel = np.where(m2, core.tab_vel[:, rows, others], 0.0)
        nbr_cen = np.where(m2, core.tab_cen[:, rows, others] - pos[:, :, None, :], 0.0)
        nbr_age = np.where(mask, age[:, rows, others], 0).astype(np.float64)
        obs = np.concatenate(
            (
                core.ugv_vel,
                core.ugv_cen - pos,
                own_pos,
                own_vel,
                own_age,
                nbr_pos.reshape(B, N, 2 * (N - 1)),
                nbr_vel.reshape(B, N, 2 * (N - 1)),
                nbr_cen.reshape(B, N, 2 * (N - 1)),
                nbr_age,
                mask.astype(np.float64),
            ),
            axis=-1,
        )
        return np.clip(obs, self.ugv_low, self.ugv_high)

    def uav(self, core: ReconCore) -> np.ndarray:
        """(B, M, 9 + 5 (M-1)) float64 default UAV observations."""
        cfg, B, M = self.config, core.B, core.M
        view = core.uav_view()
        chat = view.chat[:, None, :]
        prev_chat = view.prev_chat[:, None, :]
        cos_th, sin_th = np.cos(view.heading), np.sin(view.heading)  # (B, M)
        heading = np.stack((cos_th, sin_th), axis=-1)
        others = self.uav_others
        slots = others.shape[1]
        mu = view.pos[:, others, :] - view.pos[:, :, None, :]  # (B, M, M-1, 2) p_j - p_m
        sensed = np.einsum("...c,...c->...", mu, mu) <= cfg.R_c**2  # (B, M, M-1)
        sensed &= core.uav_alive[:, others]  # a lost UAV is not sensed (F6)
        s2 = sensed[..., None]
        other_vel = np.where(s2, cfg.V * heading[:, others, :], 0.0)
        obs = np.concatenate(
            (
                view.pos - chat,
                view.prev_pos - prev_chat,
                heading,
                np.broadcast_to(chat - prev_chat, (B, M, 2)),
                np.broadcast_to(np.asarray(cfg.d), (B, M))[..., None],
                np.where(s2, mu, 0.0).reshape(B, M, 2 * slots),
                other_vel.reshape(B, M, 2 * slots),
                sensed.astype(np.float64),
            ),
            axis=-1,
        )
        return np.clip(obs, self.uav_low, self.uav_high)
