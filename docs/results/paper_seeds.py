"""The paper preset over seeds 0-9 (the reference controllers): one row per seed, as Markdown."""

import numpy as np

from recon_env import ReconConfig, simulate_batch
from recon_env.eval import metrics

COLUMNS = {
    "ugv_velocity_spread_peak": ("spread peak [m/s]", ".3f"),
    "ugv_convergence_step": ("convergence step", ".0f"),
    "ugv_min_distance": ("min UGV distance [m]", ".3f"),
    "uav_centroid_error_median": ("UAV centroid error [m]", ".3f"),
    "uav_on_orbit_fraction": ("on-orbit fraction", ".3f"),
    "uav_min_separation": ("min UAV separation [m]", ".3f"),
}
seeds = range(10)
rows = [metrics.summarize(r) for r in simulate_batch(ReconConfig.paper(), seeds=seeds)]
print("| seed | " + " | ".join(label for label, _ in COLUMNS.values()) + " |")
print("|---|" + "---|" * len(COLUMNS))
for seed, m in zip(seeds, rows, strict=True):
    print(f"| {seed} | " + " | ".join(format(m[k], f) for k, (_, f) in COLUMNS.items()) + " |")
med = [format(float(np.median([m[k] for m in rows])), f) for k, (_, f) in COLUMNS.items()]
print("| median | " + " | ".join(med) + " |")
