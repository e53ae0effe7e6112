"""Analysis of a configuration before it runs: can its initial conditions be drawn, and is its
UGV reference loop linearly stable (docs/stability.md)?

Each function takes the configuration's values as arguments and returns a number;
:mod:`recon_env.sim.validate` decides from these numbers whether a :class:`recon_env.ReconConfig`
is accepted and names the field in its error.

- :func:`separation_draw_probability`: the probability that one whole-set draw of the UGV
  positions keeps every pair ``ugv_min_separation`` apart (exact pair probability, product
  over the UGVs).
- :func:`knearest_connect_probability`: the probability that the symmetrized k-nearest graph
  of uniform positions is connected (a fixed-seed Monte-Carlo pilot, once per (N, k)).
- :func:`loop_relative_radius`: the relative spectral radius of the linearized TDMA cycle map
  of M1-M7 (:func:`recon_env.sim.consensus.linearized_cycle_map`), rigid motions left out.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from recon_env.sim import consensus as _consensus
from recon_env.sim import graph as _graph

STABILITY_MAX_N = 64  # the loop-stability check is made for N <= this (its cost grows as N^4)
STABILITY_TOL = 1e-6  # growth per TDMA cycle tolerated in the relative modes


def _pair_close_probability(sep: float, side: float) -> float:
    """P(||x - y|| < sep) for x, y uniform in a square of side ``side`` (exact for
    sep <= side; 1 above, a conservative value)."""
    t = sep / side
    if t >= 1.0:
        return 1.0
    return math.pi * t**2 - 8.0 / 3.0 * t**3 + 0.5 * t**4


def separation_draw_probability(n: int, sep: float, side: float) -> float:
    """Estimated probability that one draw of n uniform positions in a square of side
    ``side`` keeps every pair at least ``sep`` apart: prod_{k<n} (1 - k p), p the probability
    that one pair is closer (UGV k must avoid the k before it; overlaps of their exclusion
    disks are ignored, which errs on the low side)."""
    if sep <= 0.0:
        return 1.0
    p = _pair_close_probability(sep, side)
    log_p = 0.0
    for k in range(1, n):
        if k * p >= 1.0:
            return 0.0
        log_p += math.log1p(-k * p)
    return math.exp(log_p)


@functools.lru_cache(maxsize=256)
def knearest_connect_probability(n: int, k: int) -> float | None:
    """Estimated probability that the symmetrized k-nearest graph of n uniform positions in a
    square is connected (scale-free, so one value per (n, k)): the fraction of a fixed-seed
    pilot of min(10^4, 2e6 / n^2) draws; None when that pilot would be below 16 draws (n > 353;
    not estimated). Costs about 10-50 ms once per (n, k)."""
    pilot = min(10_000, 2_000_000 // (n * n))
    if pilot < 16:
        return None
    rng = np.random.default_rng([0x6B6E6E, n, k])
    done = 0
    hits = 0
    while done < pilot:
        size = min(pilot - done, 1000)
        pos = rng.uniform(0.0, 1.0, size=(size, n, 2))
        hits += int(np.count_nonzero(_graph.is_connected(_graph.knearest(pos, k))))
        done += size
    return hits / pilot


@functools.lru_cache(maxsize=256)
def loop_relative_radius(
    graph: str,
    adjacency: tuple[tuple[int, ...], ...] | None,
    order: tuple[int, ...],
    own_state: str,
    compensation: bool,
    gain: float,
    kappa: float,
) -> float:
    """Relative spectral radius of the linearized TDMA cycle map of the UGV reference loop
    (docs/stability.md) for the gain g = 2 a T^2 and ``kappa``: the largest modulus of a mode
    that moves the UGVs relative to each other (``graph="knearest"``: its densest case, the
    complete graph). Cached: configurations are built often."""
    n = len(order)
    if graph == "matrix":
        adj = np.array(adjacency, dtype=bool)
    else:  # knearest: its densest case, the complete graph
        adj = _graph.ring(n) if graph == "ring" else _graph.complete(n)
    cycle = _consensus.linearized_cycle_map(
        adj, order, own_state, delay_compensation=compensation, gain=gain, kappa=kappa
    )
    # Fast path: with no eigenvalue above the tolerance there is nothing to classify.
    radius = float(np.abs(np.linalg.eigvals(cycle)).max())
    if radius <= 1.0 + STABILITY_TOL:
        return radius
    return _consensus.relative_spectral_radius(cycle, n)
