"""What the benchmark reports: the metric specs, the columns of an episode row and the
per-episode metrics (:func:`recon_env.eval.metrics.summarize` plus one time mean)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from recon_env.eval import metrics
from recon_env.eval.benchmark.stats import Stat, mean_ci
from recon_env.eval.rollout import Rollout


@dataclass(frozen=True)
class MetricSpec:
    """One reported metric: ``direction`` "higher"/"lower" is better, or None (descriptive)."""

    label: str
    direction: str | None
    group: str  # "ugv", "uav" or "all": which benchmark group's table shows it
    fmt: str = ".3f"
    unit: str = ""
    interval: bool = True  # show the confidence interval (not for per-batch wall times)


METRICS: dict[str, MetricSpec] = {
    "ugv_convergence_step": MetricSpec("UGV convergence step", "lower", "ugv", ".0f", "step"),
    "ugv_velocity_spread_final": MetricSpec(
        "UGV final velocity spread", "lower", "ugv", ".4f", "m/s"
    ),
    "ugv_min_distance": MetricSpec("UGV min distance", "higher", "ugv", ".3f", "m"),
    "ugv_final_min_distance": MetricSpec("UGV final min distance", None, "ugv", ".3f", "m"),
    "ugv_linked_distance_error_final": MetricSpec(
        "UGV final mean abs(dist - r_d), linked pairs", "lower", "ugv", ".4f", "m"
    ),
    "ugv_centroid_error_final": MetricSpec(
        "UGV centroid-estimate error (M8, final)", "lower", "ugv", ".4f", "m"
    ),
    "uav_centroid_error_median": MetricSpec(
        "UAV centroid-estimate error (M9, median)", "lower", "ugv", ".4f", "m"
    ),
    "uav_radius_error_mean": MetricSpec("UAV mean radius error", "lower", "uav", ".4f", "m"),
    "uav_radius_error_final": MetricSpec("UAV final radius error", "lower", "uav", ".4f", "m"),
    "uav_on_orbit_fraction": MetricSpec("UAV on-orbit fraction", "higher", "uav", ".3f"),
    "uav_min_separation": MetricSpec("UAV min separation", "higher", "uav", ".3f", "m"),
    "uav_near_miss_count": MetricSpec("UAV near misses (< 0.1 m)", "lower", "uav", ".2f"),
    "uav_avoidance_fraction": MetricSpec("UAV avoidance-active fraction", None, "uav", ".3f"),
    "uav_mean_abs_omega": MetricSpec("UAV mean abs(omega)", None, "uav", ".1f", "rad/s"),
    "return_ugv": MetricSpec("UGV return (mean over agents)", "higher", "ugv", ".4g"),
    "return_uav": MetricSpec("UAV return (mean over agents)", "higher", "uav", ".4g"),
    "wall_time_s": MetricSpec("wall time per episode", "lower", "all", ".3f", "s", False),
}
EPISODE_COLUMNS = (
    "policy",
    "run",  # the member of the policy's set (0..K-1; 0 for a single policy)
    "training_seed",  # the member's training seed, where its policy.json records it
    "scenario",
    "seed",
    "group",
    "steps",
    *METRICS,
    "ugv_velocity_spread_peak",
    "ugv_linked_distance_error_mean",
    "uav_centroid_error_final",
    "batch_size",
    "batch_wall_time_s",
)
# Metrics that do not depend on the policy's behaviour in a repeatable way (left out of the
# determinism comparison).
TIMING_COLUMNS = ("wall_time_s", "batch_wall_time_s")


def table_metrics(group: str) -> list[str]:
    """The metrics shown in the tables and box plots of a benchmark of ``group``."""
    groups = {"ugv": ("ugv", "all"), "uav": ("uav", "all"), "both": ("ugv", "uav", "all")}[group]
    return [name for name, spec in METRICS.items() if spec.group in groups]


def episode_metrics(rollout: Rollout) -> dict[str, Any]:
    """The benchmark's scalar metrics of one episode (:func:`recon_env.eval.metrics.summarize`
    plus the time-mean linked-pair distance error), JSON-ready."""
    m = metrics.summarize(rollout)
    lde = metrics.linked_pair_distance_error(rollout)
    m["ugv_linked_distance_error_mean"] = float(lde.mean()) if np.isfinite(lde).all() else None
    return m


def summarize_rows(rows: Sequence[dict[str, Any]]) -> dict[str, Stat]:
    """Mean and confidence interval of every metric over episode rows."""
    return {metric: mean_ci(r[metric] for r in rows) for metric in METRICS}
