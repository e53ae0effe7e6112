"""Team sizes per batch against padding every environment to the largest team.

``python benchmarks/size_padding.py [--json OUT]``: the closed loop (UAVs fed zero actions,
UGVs on autopilot, the size-invariant ``"set"`` observation computed each step) of B = 64
environments at each team size of the training range (N in 4, 7, 10, 13, 16; M in 2, 5, 8;
:meth:`recon_env.sim.config.ReconConfig.for_team`), best of two repetitions of 150 steps after 10
warm-up steps. Drawing the sizes per batch costs the mean over the sizes; padding every
environment to (16, 8) costs at least the (16, 8) step everywhere (phantom agents still take
their slots), so ``padded_over_per_batch`` is a lower bound of what padding would cost
(recon_env/sim/conditions.py).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from recon_env.sim.config import ReconConfig
from recon_env.task.team import BatchedTeam

B, STEPS, WARMUP = 64, 150, 10
SIZES = [(n, m) for n in (4, 7, 10, 13, 16) for m in (2, 5, 8)]


def step_time(n: int, m: int) -> float:
    """Seconds per step of the closed loop at (n, m) (module doc)."""
    cfg = ReconConfig.for_team(n, m, episode_steps=10_000)
    team = BatchedTeam(cfg, B, learners=("uav",), observation_fn="set")
    team.reset([np.random.default_rng(i) for i in range(B)])
    actions = {"uav": np.zeros((B, m, 1))}
    for _ in range(WARMUP):
        team.step(actions)
        team.api_observations()
    t = time.perf_counter()
    for _ in range(STEPS):
        team.step(actions)
        team.api_observations()
    return (time.perf_counter() - t) / STEPS


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", type=Path, help="also write the result here")
    args = p.parse_args()
    times: dict[tuple[int, int], float] = {}
    for _ in range(2):
        for size in SIZES:
            times[size] = min(times.get(size, float("inf")), step_time(*size))
    mean = float(np.mean([times[s] for s in SIZES]))
    out = {
        "B": B,
        "step_ms": {f"{n},{m}": round(t * 1e3, 4) for (n, m), t in times.items()},
        "per_batch_mean_ms": round(mean * 1e3, 4),
        "padded_ms": round(times[(16, 8)] * 1e3, 4),
        "padded_over_per_batch": round(times[(16, 8)] / mean, 3),
    }
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
