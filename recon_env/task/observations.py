"""On-board observations: what each vehicle holds, as batched arrays with named layouts.

The default observation of an agent is exactly its on-board data (docs/model.md: the radio,
ground and aerial vehicles), translated so that the agent sits at the origin (axes stay
world-aligned, so no rotation adds rounding). Arrays are built for all environments and agents
at once, in float64, by the compiled kernels of :mod:`recon_env.sim.kernels` (``ugv_row``,
``uav_row``); the environments cast them to their observation dtype. The reference policies
(:mod:`recon_env.task.controllers`) act from these arrays alone, and :func:`recon_env.simulate` runs
them on exactly these arrays, so a policy sees nothing the analytic controller does not.

UGV i (S neighbour slots: slot q holds the q-th neighbour of i in the graph A, neighbours in
increasing index order; S is the largest degree of the graph, so N - 1 slots holding the other
UGVs in index order on the complete graph, 2 on a ring, and N - 1 for ``graph="knearest"``,
whose degrees depend on the draw; see :func:`recon_env.sim.config.ugv_slots`):

=============  =========  ======================================================  =======
name           shape      meaning                                                 unit
=============  =========  ======================================================  =======
``vel``        (2,)       u_i(k), own current velocity                            m/s
``cen``        (2,)       c_i(k) - r_i(k), own centroid estimate (M8)             m
``own_pos``    (2,)       r~_ii - r_i(k), own table entry (0 if own_state=current) m
``own_vel``    (2,)       u~_ii, own table entry (u_i(k) if own_state=current)    m/s
``own_age``    (1,)       tau_ii, age of the own entry (M2)                       steps
``nbr_pos``    (S, 2)     r~_ij - r_i(k), delayed neighbour position              m
``nbr_vel``    (S, 2)     u~_ij, delayed neighbour velocity                       m/s
``nbr_cen``    (S, 2)     c~_ij - r_i(k), delayed neighbour centroid estimate     m
``nbr_age``    (S,)       tau_ij (M2)                                             steps
``nbr_mask``   (S,)       1 if the slot's j is a neighbour in force (j in N_i)    -
=============  =========  ======================================================  =======

Table entries are the raw received values (~); the compensation of M3 is the receiver's
processing (:func:`recon_env.sim.core.compensate`). Empty slots (beyond the degree of i, or a
neighbour forgotten under ``forget_after``) are all zero.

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

Slots of UAVs beyond R_c are all zero. The APIs clip every value into the declared finite
bounds (:func:`bounds`), which hold for any action sequence of a valid configuration started
from its initial-condition ranges, so the clip only acts on user-given initial states far
outside them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recon_env.sim import kernels as kn
from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore, ugv_slots

# The layouts are declared once (recon_env.sim.kernels.params.UGV_OBS / UAV_OBS, which the row
# writers read too); these are their (name, width per slot, "own" | "slot") triples.
UGV_FIELDS: tuple[tuple[str, int, str], ...] = tuple(
    (f.name, f.width, f.kind) for f in kn.UGV_OBS.fields
)
UAV_FIELDS: tuple[tuple[str, int, str], ...] = tuple(
    (f.name, f.width, f.kind) for f in kn.UAV_OBS.fields
)


def ugv_layout(config: ReconConfig) -> dict[str, slice]:
    """Name -> slice of the default UGV observation (length 9 + 8 S, S = ugv_slots)."""
    return kn.UGV_OBS.slices(ugv_slots(config))


def uav_layout(config: ReconConfig) -> dict[str, slice]:
    """Name -> slice of the default UAV observation (length 9 + 5 (M - 1))."""
    return kn.UAV_OBS.slices(max(config.n_uav - 1, 0))


@dataclass(frozen=True)
class Bounds:
    """Finite bounds of every observed quantity: |position| <= pos [m], |velocity| <= vel
    [m/s], age <= age [steps]."""

    pos: float
    vel: float
    age: float


def bounds(config: ReconConfig) -> Bounds:
    """Worst-case bounds over an episode for any admissible actions
    (:meth:`ReconConfig.state_bounds`, which the configuration keeps below 1e30, so the
    bounds are finite in float32).

    |u| <= max|u(0)| + alpha_max T K per axis; a position moves at most K T max(|u|, V) from
    its initial range, and a difference of two positions is at most twice that.
    """
    pos, vel, age = config.state_bounds()
    return Bounds(pos=pos, vel=vel, age=age)


def _limits(
    layout: kn.Layout, slots: int, b: Bounds, config: ReconConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of a row of ``layout``, each field by the kind of bound it declares."""
    kinds = {
        "pos": (-b.pos, b.pos),
        "vel": (-b.vel, b.vel),
        "age": (0.0, b.age),
        "mask": (0.0, 1.0),
        "unit": (-1.0, 1.0),
        "radius": (0.0, max(config.d, default=1.0)),
        "speed": (-config.V, config.V),
    }
    lo, hi = [], []
    for f in layout.fields:
        size = f.width * (slots if f.kind == "slot" else 1)
        low, high = kinds[f.bound]
        lo.append(np.full(size, low))
        hi.append(np.full(size, high))
    return np.concatenate(lo), np.concatenate(hi)


def ugv_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the default UGV observation, float64 arrays."""
    return _limits(kn.UGV_OBS, ugv_slots(config), bounds(config), config)


def uav_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the default UAV observation, float64 arrays."""
    return _limits(kn.UAV_OBS, max(config.n_uav - 1, 0), bounds(config), config)


class OnBoardObserver:
    """Builds the default observations of every agent of a :class:`ReconCore`, batched.

    The arrays are the raw on-board values; the APIs clip them into the declared bounds
    (which they only leave for initial states far outside the configured ranges).
    """

    def __init__(self, config: ReconConfig) -> None:
        self.config = config
        self.ugv_layout, self.uav_layout = ugv_layout(config), uav_layout(config)
        self.ugv_low, self.ugv_high = ugv_limits(config)
        self.uav_low, self.uav_high = uav_limits(config)
        self.ugv_dim, self.uav_dim = self.ugv_low.size, self.uav_low.size

    def ugv(self, core: ReconCore) -> np.ndarray:
        """(B, N, 9 + 8 S) float64 default UGV observations."""
        obs = np.empty((core.B, core.N, self.ugv_dim))
        kn.ugv_obs_kernel(core.B, obs, *core.kernel_args("ugv_obs"))
        return obs

    def uav(self, core: ReconCore) -> np.ndarray:
        """(B, M, 9 + 5 (M-1)) float64 default UAV observations."""
        obs = np.empty((core.B, core.M, self.uav_dim))
        kn.uav_obs_kernel(
            core.B, obs, *core.kernel_args("uav"), kn.scratch_rows(core.B, 2 * core.M)
        )
        return obs
