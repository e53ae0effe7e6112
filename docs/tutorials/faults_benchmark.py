"""Faults on one episode, then the benchmark over fault scenarios (tiny budget)."""

import json
from pathlib import Path

from recon_env import ReconConfig, simulate
from recon_env.eval import metrics
from recon_env.eval.benchmark import SCENARIOS, run_benchmark

# One episode with 30 % packet loss and a UGV that fails at step 300, against the fault-free one.
base = ReconConfig.paper(episode_steps=600)
faulty = base.replace(packet_loss=0.3, ugv_failure=2, ugv_failure_step=300)
for name, cfg in (("fault-free", base), ("loss 30 % + UGV 2 fails", faulty)):
    m = metrics.summarize(simulate(cfg, seed=0))
    print(
        f"{name:24s} UAV centroid error (median) {m['uav_centroid_error_median']:.3f} m, "
        f"final UGV velocity spread {m['ugv_velocity_spread_final']:.3f} m/s"
    )

# The benchmark: the same seeds for every policy, each (policy, scenario) batched.
names = ("paper", "loss-30", "ugv-failure")
print("scenarios:", {n: SCENARIOS[n].description for n in names})
run_benchmark(
    "analytic,zero",
    group="uav",
    seeds=[1000, 1001],
    scenarios=names,
    out="bench",
    overrides={"episode_steps": 300},
    progress=False,
)
print("wrote", sorted(p.name for p in Path("bench").iterdir()))
summary = json.loads((Path("bench") / "results.json").read_text())["summary"]
for scenario in names:
    cells = []
    for policy in ("analytic", "zero"):
        stat = summary[scenario][policy]["uav_radius_error_mean"]
        cells.append(f"{policy} {stat['mean']:.2f} ± {stat['ci95_half_width']:.2f} m")
    print(f"{scenario:12s} UAV mean radius error: " + ", ".join(cells))
