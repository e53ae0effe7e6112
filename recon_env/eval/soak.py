"""Soak run: many batched environment steps with random actions and faults, checking that no
NaN or inf ever appears in the state, the observations or the rewards.

``python benchmarks/soak.py --envs 1000 --steps 1000`` runs 10^6 environment steps; the test
suite runs a reduced form through :func:`soak`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore
from recon_env.task.episode import Episodes
from recon_env.task.team import BatchedTeam


@dataclass(frozen=True)
class SoakResult:
    env_steps: int
    resets: int
    wall_s: float
    max_abs_obs: float
    nonfinite: int


def _check(name: str, arr: np.ndarray) -> int:
    bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
    if bad:
        raise FloatingPointError(f"soak: {bad} non-finite values in {name}")
    return bad


def soak(
    config: ReconConfig | None = None, *, envs: int = 64, steps: int = 200, seed: int = 0
) -> SoakResult:
    """Step ``envs`` environments ``steps`` times with uniform random actions over the full
    action boxes (both groups learners, so nothing is smoothed by the reference controllers),
    resetting the environments whose episodes end. Raises ``FloatingPointError`` on any
    non-finite value."""
    cfg = config or ReconConfig.paper(
        packet_loss=0.2, burst_p_enter=0.01, burst_p_exit=0.2, ugv_failure=0, uav_lost=1
    )
    team = BatchedTeam(cfg, envs, normalize_actions=True)
    episodes = Episodes(team, rngs=[np.random.default_rng([seed, b]) for b in range(envs)])
    episodes.reset()
    act_rng = np.random.default_rng([seed, 2**31])
    t0, resets, max_obs = time.perf_counter(), 0, 0.0
    for _ in range(steps):
        step = episodes.step(
            {
                "ugv": act_rng.uniform(-1, 1, (envs, cfg.n_ugv, 2)),
                "uav": act_rng.uniform(-1, 1, (envs, cfg.n_uav, 1)),
            }
        )
        core = team.core
        for name in ReconCore.STATE:
            arr = getattr(core, name)
            if np.issubdtype(np.asarray(arr).dtype, np.floating):
                _check(name, arr)
        for g, obs in team.observations().items():
            _check(f"{g} observations", obs)
            max_obs = max(max_obs, float(np.abs(obs).max(initial=0.0)))
        for g, r in step.rewards.items():
            _check(f"{g} rewards", r)
        episodes.reset_done(step)  # the environments whose episode ended
        if step.reset_ids is not None:
            resets += len(step.reset_ids)
    return SoakResult(envs * steps, resets, time.perf_counter() - t0, max_obs, 0)


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--envs", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--episode-steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    cfg = ReconConfig.paper(
        episode_steps=args.episode_steps,
        packet_loss=0.2,
        burst_p_enter=0.01,
        burst_p_exit=0.2,
        ugv_failure=0,
        uav_lost=1,
    )
    res = soak(cfg, envs=args.envs, steps=args.steps, seed=args.seed)
    print(
        f"soak: {res.env_steps:,} env steps ({args.envs} envs x {args.steps}), "
        f"{res.resets} resets, no NaN/inf, max |obs| {res.max_abs_obs:.3g}, "
        f"{res.wall_s:.1f} s ({res.env_steps / res.wall_s:,.0f} env steps/s)"
    )
    return 0
