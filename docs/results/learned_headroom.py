"""Headroom of the UGV controller: hand-made changes of the paper's controller (M3-M7) on the
held-out seeds 1000-1019 of the paper preset (what a residual policy can gain; not learned).

    python docs/results/learned_headroom.py --gain 1.5 3 --consensus 5 20

``--gain g``: the reference action times g. ``--consensus k``: the reference plus
k (mean neighbour velocity - own velocity) [1/s]. Prints the median convergence step and the
worst seed's minimum UGV distance of each, and the analytic controller's (g = 1).
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np

from recon_env.eval.metrics import summarize
from recon_env.eval.rollout import run_policies
from recon_env.policies.policy_file import reference_action
from recon_env.sim.config import ReconConfig
from recon_env.task.observations import ugv_layout

SEEDS = list(range(1000, 1020))


class Modified:
    normalize_actions = False

    def __init__(self, cfg: ReconConfig, gain: float = 1.0, consensus: float = 0.0) -> None:
        self.cfg, self.gain, self.k, self.lay = cfg, gain, consensus, ugv_layout(cfg)

    def predict(self, obs, deterministic=True):
        obs = np.asarray(obs, np.float64)
        ref = reference_action("ugv", obs, self.cfg) * self.gain
        if self.k:
            lay = self.lay
            nv = obs[:, lay["nbr_vel"]].reshape(obs.shape[0], -1, 2)
            m = obs[:, lay["nbr_mask"]] > 0.5
            mean = (nv * m[..., None]).sum(1) / np.maximum(m.sum(1), 1)[:, None]
            ref = ref + self.k * (mean - obs[:, lay["vel"]]) * m.any(1)[:, None]
        return ref, None


def score(cfg: ReconConfig, policy: Modified) -> tuple[float, float]:
    rollouts, _ = run_policies(cfg, seeds=SEEDS, policies={"ugv": policy})
    s = [summarize(r) for r in rollouts]
    conv = statistics.median(x["ugv_convergence_step"] for x in s)
    return conv, min(x["ugv_min_distance"] for x in s)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--gain", type=float, nargs="*", default=[])
    p.add_argument("--consensus", type=float, nargs="*", default=[])
    args = p.parse_args()
    cfg = ReconConfig.paper()
    rows = [("analytic", Modified(cfg))]
    rows += [(f"gain {g}", Modified(cfg, gain=g)) for g in args.gain]
    rows += [(f"consensus {k}", Modified(cfg, consensus=k)) for k in args.consensus]
    for name, pol in rows:
        conv, dmin = score(cfg, pol)
        print(f"{name}: median convergence step {conv}, worst seed's min distance {dmin:.4f} m")


if __name__ == "__main__":
    main()
