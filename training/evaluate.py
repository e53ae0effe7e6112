"""Evaluation of a policy, learned or analytic, on held-out seeds, batched.

:func:`evaluate_policy_on_seeds` flies one group with a policy through
:class:`recon_env.task.team.BatchedTeam` (B = number of seeds, the other group on autopilot),
records every episode into a :class:`recon_env.eval.rollout.Rollout` with the loop of
:func:`recon_env.eval.rollout.run_policies` (the one :func:`recon_env.simulate_batch` uses), and
returns :func:`recon_env.eval.metrics.summarize` of each (near misses included:
``uav_near_miss_count``).
Environment b starts from ``numpy.random.default_rng(seeds[b])``, the same initial state as
``simulate(seed=seeds[b])``, so a learned policy and the analytic controller are compared on
the same episodes. ``policy_or_model="analytic"`` (or None) runs the analytic controller
itself (:func:`recon_env.simulate_batch`).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from recon_env.eval import metrics
from recon_env.eval.rollout import Rollout, run_policies, simulate_batch
from recon_env.sim.config import ReconConfig
from recon_env.task.team import ACTION_DIM

#: The metrics of :func:`recon_env.eval.metrics.summarize` that matter for each group.
GROUP_METRICS = {
    "uav": (
        "uav_on_orbit_fraction",
        "uav_radius_error_mean",
        "uav_radius_error_final",
        "uav_min_separation",
        "uav_near_miss_count",
        "uav_avoidance_fraction",
        "uav_mean_abs_omega",
    ),
    "ugv": (
        "ugv_velocity_spread_peak",
        "ugv_velocity_spread_final",
        "ugv_convergence_step",
        "ugv_min_distance",
        "ugv_final_min_distance",
        "ugv_linked_distance_error_final",
    ),
}


def rollouts_on_seeds(
    policy_or_model: Any,
    group: str,
    seeds: Sequence[int],
    config: ReconConfig | None = None,
    *,
    steps: int | None = None,
    deterministic: bool = True,
) -> list[Rollout]:
    """The episodes of ``policy_or_model`` flying ``group`` from each seed (B = len(seeds)).

    policy_or_model: anything with SB3's ``predict(obs, deterministic=...)`` taking the
        (B * n, D) float32 observations (clipped into the group's Box, as in
        :class:`recon_env.envs.sb3.ReconVecEnv`) and returning (B * n, dim) actions, normalized
        to [-1, 1] unless the object has ``normalize_actions = False`` (then physical
        units); or ``"analytic"`` / None for the analytic controller of both groups.
    """
    cfg = ReconConfig.paper() if config is None else config
    if policy_or_model is None or (
        isinstance(policy_or_model, str) and policy_or_model == "analytic"
    ):
        return simulate_batch(cfg, seeds=seeds, steps=steps)
    if group not in ACTION_DIM:
        raise ValueError(f"group: unknown group {group!r}")
    if not deterministic:
        raise ValueError("rollouts_on_seeds: only deterministic evaluation is supported")
    return run_policies(cfg, seeds=seeds, policies={group: policy_or_model}, steps=steps)[0]


def evaluate_policy_on_seeds(*args: Any, **kwargs: Any) -> list[dict[str, Any]]:
    """:func:`recon_env.eval.metrics.summarize` of each episode of :func:`rollouts_on_seeds` (one
    dict per seed), which takes the arguments (``policy_or_model, group, seeds, config=None,
    *, steps=None, deterministic=True``)."""
    return [metrics.summarize(r) for r in rollouts_on_seeds(*args, **kwargs)]


def aggregate(results: Sequence[dict[str, Any]], group: str | None = None) -> dict[str, Any]:
    """Mean over seeds of each numeric metric (``min`` for the minimum separations/distances,
    ``sum`` for near misses), keyed like the per-seed dicts."""
    keys = GROUP_METRICS[group] if group else [k for k in results[0] if k not in ("seed",)]
    out: dict[str, Any] = {}
    for key in keys:
        vals = [r[key] for r in results if r.get(key) is not None]
        if not vals:
            out[key] = None
        elif key in ("uav_min_separation", "ugv_min_distance", "ugv_final_min_distance"):
            out[key] = float(np.min(vals))
        elif key == "uav_near_miss_count":
            out[key] = int(np.sum(vals))
        else:
            out[key] = float(np.mean(vals))
    return out


TABLE_COLUMNS = {
    "uav": (
        ("uav_on_orbit_fraction", "on-orbit fraction", "{:.3f}"),
        ("uav_radius_error_mean", "mean radius err [m]", "{:.3f}"),
        ("uav_min_separation", "min UAV sep [m]", "{:.3f}"),
        ("uav_near_miss_count", "near misses (<0.1 m)", "{:d}"),
    ),
    "ugv": (
        ("ugv_convergence_step", "convergence step", "{:d}"),
        ("ugv_velocity_spread_final", "final spread [m/s]", "{:.3f}"),
        ("ugv_min_distance", "min UGV dist [m]", "{:.3f}"),
        ("ugv_linked_distance_error_final", "final dist err [m]", "{:.3f}"),
    ),
}


def format_table(
    learned: Sequence[dict[str, Any]], analytic: Sequence[dict[str, Any]], group: str
) -> str:
    """Markdown table, one row per seed and a summary row (mean; min for separations and
    distances; sum for near misses), each metric as ``learned / analytic``."""
    cols = TABLE_COLUMNS[group]
    head = "| seed | " + " | ".join(f"{title} (learned / analytic)" for _, title, _ in cols) + " |"
    lines = [head, "|---" * (len(cols) + 1) + "|"]

    def cell(fmt: str, a: Any, b: Any) -> str:
        f = lambda v: "-" if v is None else fmt.format(v)  # noqa: E731
        return f"{f(a)} / {f(b)}"

    for rl, ra in zip(learned, analytic, strict=True):
        cells = [cell(fmt, rl.get(k), ra.get(k)) for k, _, fmt in cols]
        lines.append(f"| {rl['seed']} | " + " | ".join(cells) + " |")
    al, aa = aggregate(learned, group), aggregate(analytic, group)
    summary = []
    for k, _, fmt in cols:
        f = "{:.1f}" if fmt == "{:d}" and k != "uav_near_miss_count" else fmt
        summary.append(cell(f, al.get(k), aa.get(k)))
    lines.append("| **all** | " + " | ".join(summary) + " |")
    return "\n".join(lines)


def parse_seed_list(text: str, what: str = "--seeds") -> list[int]:
    """``A-B`` (inclusive, A <= B) or ``a,b,c`` (a single number is that one seed) as a list of
    seeds in [0, :data:`training.sb3_config.MAX_SEED`], at most the benchmark's ``MAX_SEEDS``
    (the parser of ``recon-env benchmark --seeds``); ValueError naming ``what``."""
    from recon_env.eval.benchmark.command import parse_seeds
    from recon_env.eval.benchmark.run import MAX_SEEDS
    from training.sb3_config import MAX_SEED

    text = str(text).strip()
    try:
        seeds = parse_seeds(text + "," if text.isdigit() else text)
    except ValueError:
        raise ValueError(
            f"{what} {text!r}: A-B (A <= B) or a,b,c, at most {MAX_SEEDS} seeds"
        ) from None
    bad = [s for s in seeds if not 0 <= s <= MAX_SEED]
    if bad:
        raise ValueError(f"{what} {text!r}: seeds are in [0, {MAX_SEED}], got {bad[0]}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{what} {text!r}: a seed is repeated")
    return seeds


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m training.evaluate POLICY_DIR [--seeds 1000-1019]``: the comparison table."""
    import argparse

    from baselines.learned import LearnedPolicy
    from training.sb3_config import TrainConfig

    p = argparse.ArgumentParser(prog="python -m training.evaluate")
    p.add_argument("policy", help="run folder or policy folder (baselines/pretrained/uav-ppo)")
    p.add_argument("--seeds", default="1000-1019", help="A-B (inclusive) or a,b,c")
    p.add_argument("--steps", type=int, default=None)
    args = p.parse_args(argv)
    try:
        seeds = parse_seed_list(args.seeds)
        tc = TrainConfig.from_json(f"{args.policy}/config.json")
    except ValueError as exc:
        print(f"python -m training.evaluate: error: {exc}", file=sys.stderr)
        return 2
    cfg = tc.eval_config()
    policy = LearnedPolicy.load(args.policy, cfg, normalize_actions=True)
    learned = evaluate_policy_on_seeds(policy, tc.group, seeds, cfg, steps=args.steps)
    analytic = evaluate_policy_on_seeds("analytic", tc.group, seeds, cfg, steps=args.steps)
    print(format_table(learned, analytic, tc.group))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = [
    "GROUP_METRICS",
    "TABLE_COLUMNS",
    "aggregate",
    "evaluate_policy_on_seeds",
    "format_table",
    "main",
    "parse_seed_list",
    "rollouts_on_seeds",
]
