"""Metrics of a closed-loop episode (used by the tests, the CLI, the benchmark and the
training evaluation).

Every function takes a :class:`~recon_env.eval.rollout.Rollout` (or its arrays) and returns numpy
arrays or floats in SI units. Definitions:

- velocity spread s(k) = max_i ||u_i(k) - mean_j u_j(k)|| [m/s], k = 0..K;
  convergence step: the last k with s(k) > 3 % of max_k s(k) (0 if never above). When it is
  K, the spread is still above at the end: the team did not converge within the episode,
  ``ugv_converged`` of :func:`summarize` is False, and the step (K, a lower bound) is kept
  as a number so that means and tables over episodes still read it.
- inter-UGV distances ||r_i(k) - r_j(k)|| for every pair i < j [m].
- centroid-estimate error: ||c_hat(k) - mean_j r_j(k)|| for the UAVs' c_hat of M9 [m],
  k = 0..K-1; the UGVs' own estimates: max_i ||c_i(k) - mean_j r_j(k)|| [m], k = 0..K.
- UAV radius error: ||p_m(k) - c_hat(k)|| - d_m [m], k = 0..K-1, measured about the centroid
  estimate the UAV orbits (the true centroid differs from it by the estimator's bias).
- on-orbit fraction: share of (step, UAV) samples of the last ``window`` steps with
  |radius error| < ``tolerance`` (5 cm, 1000 steps by default).
- UAV separation: min over pairs of ||p_m(k) - p_j(k)|| [m] (inf with fewer than 2 UAVs).
- avoidance-active fraction: share of (step, UAV) samples in which A_m is non-empty (M14).
- near misses: events in which a UAV pair comes closer than ``radius`` (0.1 m by default); a
  pair that stays inside for several steps counts once, a pair inside at k = 0 counts once
  (``uav_near_miss_count`` of :func:`summarize`, the one name every entry point reports).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from recon_env.eval.rollout import Rollout

CONVERGENCE_FRACTION = 0.03
ORBIT_TOLERANCE = 0.05  # m
ORBIT_WINDOW = 1000  # steps
NEAR_MISS_RADIUS = 0.1  # m


def json_safe(value: Any) -> Any:
    """Tuples -> lists, numpy scalars -> Python numbers, non-finite floats -> None."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def velocity_spread(ugv_vel: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """(K+1, N, 2) -> (K+1,) max_i ||u_i - mean u|| [m/s] over the UGVs still working
    (``alive`` (K+1, N), default all; a failed UGV stands still and is left out)."""
    if alive is None:
        dev = ugv_vel - ugv_vel.mean(axis=-2, keepdims=True)
        return np.sqrt(np.einsum("...c,...c->...", dev, dev)).max(axis=-1)
    w = alive[..., None].astype(np.float64)
    mean = (ugv_vel * w).sum(axis=-2, keepdims=True) / np.maximum(w.sum(axis=-2, keepdims=True), 1)
    dev = ugv_vel - mean
    return np.where(alive, np.sqrt(np.einsum("...c,...c->...", dev, dev)), 0.0).max(axis=-1)


def convergence_step(spread: np.ndarray, fraction: float = CONVERGENCE_FRACTION) -> int:
    """Last step at which the spread is above ``fraction`` of its peak (0 if none)."""
    above = np.nonzero(spread > fraction * spread.max())[0]
    return int(above[-1]) if above.size else 0


def converged(spread: np.ndarray, fraction: float = CONVERGENCE_FRACTION) -> bool:
    """Whether the spread ends at or below ``fraction`` of its peak: False when
    :func:`convergence_step` is the last step (still above when the episode ends)."""
    return bool(spread[-1] <= fraction * spread.max())


def pair_distances(pos: np.ndarray) -> np.ndarray:
    """(K+1, N, 2) -> (K+1, N(N-1)/2) distances of the pairs i < j [m]."""
    n = pos.shape[-2]
    i, j = np.triu_indices(n, 1)
    diff = pos[..., i, :] - pos[..., j, :]
    return np.sqrt(np.einsum("...c,...c->...", diff, diff))


def linked_pair_distance_error(rollout: Rollout) -> np.ndarray:
    """(K+1,) mean over linked pairs of | ||r_i - r_j|| - r_d | [m]."""
    n = rollout.ugv_pos.shape[1]
    i, j = np.triu_indices(n, 1)
    linked = rollout.adjacency[i, j]
    dist = pair_distances(rollout.ugv_pos)[:, linked]
    return np.abs(dist - rollout.config.r_d).mean(axis=-1)


def uav_centroid_error(rollout: Rollout) -> np.ndarray:
    """(K,) ||c_hat(k) - true centroid(k)|| of the UAVs' estimate (M9) [m]; NaN if M = 0."""
    true_c = rollout.ugv_pos[:-1].mean(axis=1)  # (K, 2)
    if rollout.uav_centroid_est.shape[1] == 0:
        return np.full(rollout.steps, np.nan)
    diff = rollout.uav_centroid_est[:, 0] - true_c
    return np.sqrt(np.einsum("kc,kc->k", diff, diff))


def ugv_centroid_error(rollout: Rollout) -> np.ndarray:
    """(K+1,) max_i ||c_i(k) - true centroid(k)|| of the UGVs' estimates (M8) [m]."""
    diff = rollout.ugv_centroid_est - rollout.ugv_pos.mean(axis=1, keepdims=True)
    return np.sqrt(np.einsum("...c,...c->...", diff, diff)).max(axis=-1)


def uav_radius_error(rollout: Rollout) -> np.ndarray:
    """(K, M) ||p_m(k) - c_hat(k)|| - d_m [m]."""
    rel = rollout.uav_pos[:-1] - rollout.uav_centroid_est
    return np.sqrt(np.einsum("...c,...c->...", rel, rel)) - np.asarray(rollout.config.d)


def on_orbit_fraction(
    radius_error: np.ndarray,
    window: int = ORBIT_WINDOW,
    tolerance: float = ORBIT_TOLERANCE,
    alive: np.ndarray | None = None,
) -> float:
    """Share of the last ``window`` steps (all flying UAVs) with |radius error| < tolerance."""
    tail = radius_error[-window:]
    if alive is not None:
        tail = tail[alive[-window:]]
    return float((np.abs(tail) < tolerance).mean()) if tail.size else float("nan")


def uav_separation(uav_pos: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """(K+1, M, 2) -> (K+1,) smallest distance between two flying UAVs [m] (inf if fewer
    than 2); ``alive`` (K+1, M) leaves lost UAVs out."""
    m = uav_pos.shape[-2]
    if m < 2:
        return np.full(uav_pos.shape[0], np.inf)
    dist = pair_distances(uav_pos)
    if alive is not None:
        i, j = np.triu_indices(m, 1)
        dist = np.where(alive[..., i] & alive[..., j], dist, np.inf)
    return dist.min(axis=-1)


def near_miss_count(
    uav_pos: np.ndarray, radius: float = NEAR_MISS_RADIUS, alive: np.ndarray | None = None
) -> int:
    """(K+1, M, 2) -> number of near-miss events: entries of a UAV pair into distance < radius
    (``alive`` (K+1, M) leaves lost UAVs out)."""
    m = uav_pos.shape[-2]
    if m < 2 or uav_pos.shape[0] == 0:
        return 0
    close = pair_distances(uav_pos) < radius  # (K+1, pairs)
    if alive is not None:
        i, j = np.triu_indices(m, 1)
        close &= alive[..., i] & alive[..., j]
    onsets = close[1:] & ~close[:-1]
    return int(close[0].sum() + onsets.sum())


def summarize(rollout: Rollout) -> dict[str, Any]:
    """The scalar metrics of one episode, as plain Python numbers (JSON-ready)."""
    spread = velocity_spread(rollout.ugv_vel, rollout.ugv_alive)
    dist = pair_distances(rollout.ugv_pos)
    chat_err = uav_centroid_error(rollout)
    rad = uav_radius_error(rollout)
    flying = rollout.uav_alive[:-1]
    sep = uav_separation(rollout.uav_pos, rollout.uav_alive)
    has_uav = rollout.uav_pos.shape[1] > 0 and rollout.steps > 0

    def f(x: float) -> float | None:
        x = float(x)
        return x if np.isfinite(x) else None

    return {
        "seed": rollout.seed,
        "steps": rollout.steps,
        "ugv_velocity_spread_peak": f(spread.max()),
        "ugv_velocity_spread_final": f(spread[-1]),
        "ugv_convergence_step": convergence_step(spread),
        "ugv_converged": converged(spread),
        "ugv_min_distance": f(dist.min()),
        "ugv_final_min_distance": f(dist[-1].min()),
        "ugv_linked_distance_error_final": f(linked_pair_distance_error(rollout)[-1]),
        "ugv_centroid_error_final": f(ugv_centroid_error(rollout)[-1]),
        "uav_centroid_error_median": f(np.median(chat_err)) if has_uav else None,
        "uav_centroid_error_final": f(chat_err[-1]) if has_uav else None,
        "uav_radius_error_mean": f(np.abs(rad[flying]).mean()) if has_uav else None,
        "uav_radius_error_final": f(np.abs(rad[-1][flying[-1]]).mean()) if has_uav else None,
        "uav_on_orbit_fraction": f(on_orbit_fraction(rad, alive=flying)) if has_uav else None,
        "uav_min_separation": f(sep.min()),
        "uav_near_miss_count": near_miss_count(rollout.uav_pos, alive=rollout.uav_alive),
        "uav_avoidance_fraction": f(rollout.uav_avoiding.mean()) if has_uav else None,
        "uav_mean_abs_omega": f(np.abs(rollout.uav_omega).mean()) if has_uav else None,
    }
