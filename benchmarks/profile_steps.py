"""Where a step's time goes: the profiles behind the optimizations.

Run as ``python benchmarks/profile_steps.py [--envs 4096] [--steps 30]``. Prints, per step:

1. the batched closed loop (``BatchedTeam(cfg, B, learners=())``): the time in each compiled
   kernel and the rest (Python and numpy glue);
2. the PettingZoo ``ReconParallelEnv`` (B = 1, all 11 agents learners, zero actions): the time
   of each phase of ``step`` (actions, the team's step, rewards, observations, infos);
3. the SB3 VecEnv (``make_vec_env("uav", n_envs=B)``): the team's step, rewards, observations
   and the list of per-slot info dicts SB3's API requires;
4. the shipped SB3 recipe's VecEnv (``training/configs/uav_ppo_paper.json``: observation
   ``"uav_body"``, reward ``"uav_shaped"`` with its weights) against the plain VecEnv and the
   same two hooks through the generic hook path (subclasses, so not fused), at ``--recipe-envs``
   environments (16 as the recipe, by default).

The phases are timed separately, each after a fresh team step. With the built-in hooks the
observations, reward terms and rewards are computed in the team step's one compiled pass
(:meth:`recon_env.task.team.BatchedTeam._fused_outputs`); the later phases only hand them out.
Timings are medians of ``--repeats`` runs of ``time.perf_counter``; compare numbers from one
run only.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _median_us(fn: Callable[[], Any], steps: int, repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        out.append((time.perf_counter() - t0) / steps * 1e6)
    return statistics.median(out)


def profile_batched(envs: int, steps: int) -> dict[str, float]:
    """us per step in each kernel of the closed loop, and in the rest."""
    from recon_env import ReconConfig
    from recon_env.sim import kernels as kn
    from recon_env.task.team import BatchedTeam

    team = BatchedTeam(ReconConfig.paper(episode_steps=10**9), envs, learners=())
    team.reset([np.random.default_rng(b) for b in range(envs)])
    spent: dict[str, float] = {}
    # kernel(batch, *args), kernel.call(batch, args), and the entry points the core keeps
    # between resets (kernel.entry(batch, args); serial batches)
    original, original_entry = kn.Kernel.call, kn.Kernel.entry

    def timed(self: Any, batch: int, args: tuple) -> Any:
        t0 = time.perf_counter()
        out = original(self, batch, args)
        spent[self.__name__] = spent.get(self.__name__, 0.0) + time.perf_counter() - t0
        return out

    def timed_entry(self: Any, batch: int, args: tuple) -> Callable[..., Any]:
        entry, name = original_entry(self, batch, args), self.__name__

        def run(*a: Any) -> Any:
            t0 = time.perf_counter()
            out = entry(*a)
            spent[name] = spent.get(name, 0.0) + time.perf_counter() - t0
            return out

        return run

    for _ in range(3):
        team.step({})
    kn.Kernel.call = timed  # type: ignore[method-assign]
    kn.Kernel.entry = timed_entry  # type: ignore[method-assign]
    team.core._entries.clear()  # resolved again, through timed_entry
    try:
        t0 = time.perf_counter()
        for _ in range(steps):
            team.step({})
        total = time.perf_counter() - t0
    finally:
        kn.Kernel.call = original  # type: ignore[method-assign]
        kn.Kernel.entry = original_entry  # type: ignore[method-assign]
        team.core._entries.clear()
    out = {name: 1e6 * t / steps for name, t in sorted(spent.items(), key=lambda kv: -kv[1])}
    out["rest (Python, numpy)"] = 1e6 * (total - sum(spent.values())) / steps
    out["total"] = 1e6 * total / steps
    return out


def profile_parallel_env(steps: int, repeats: int) -> dict[str, float]:
    """us per ReconParallelEnv.step, by phase."""
    import recon_env

    env = recon_env.ReconParallelEnv(episode_steps=10**9)
    env.reset(seed=0)
    acts = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.possible_agents}
    team, episode = env._team, env._episode
    grouped = episode.actions(acts)

    def fresh() -> None:
        team.step_checked(grouped)  # as env.step hands them (checked in episode.actions)

    for _ in range(50):
        env.step(acts)
    base = _median_us(fresh, steps, repeats)
    phases = {
        "actions (dict -> arrays)": _median_us(lambda: episode.actions(acts), steps, repeats),
        "team step (advance kernel; fused pass: autopilot, observations, rewards; World)": base,
    }
    sequence = [
        (
            "rewards (hand-out as dict)",
            lambda: episode._by_name(env._episodes._rewards(None), True),
        ),
        (
            "observations (hand-out as dict)",
            lambda: episode._by_name(team.api_observations(), False),
        ),
        ("infos (metrics, 11 dicts)", episode.infos),
    ]
    previous = base
    for n, (name, _) in enumerate(sequence):
        fns = [fn for _, fn in sequence[: n + 1]]

        def run(fns: list = fns) -> None:
            fresh()
            for fn in fns:
                fn()

        t = _median_us(run, steps, repeats)
        phases[name], previous = t - previous, t
    phases["total env.step"] = _median_us(lambda: env.step(acts), steps, repeats)
    phases["other (terminations, truncations, dicts)"] = phases["total env.step"] - sum(
        v for k, v in phases.items() if k != "total env.step"
    )
    return phases


def profile_vec_env(envs: int, steps: int, repeats: int) -> dict[str, float]:
    """us per VecEnv step, by phase, and the batched closed loop at the same B."""
    from recon_env import ReconConfig
    from recon_env.envs.sb3 import make_vec_env
    from recon_env.task.team import BatchedTeam

    cfg = ReconConfig.paper(episode_steps=10**9)
    vec = make_vec_env("uav", n_envs=envs, config=cfg)
    vec.reset()
    zeros = np.zeros((vec.num_envs, 1), np.float32)
    team = vec.team
    acts = {"uav": zeros.reshape(envs, -1, 1)}
    core_team = BatchedTeam(cfg, envs, learners=())
    core_team.reset([np.random.default_rng(b) for b in range(envs)])
    for _ in range(3):
        vec.step(zeros)
        core_team.step({})
    step = _median_us(lambda: team.step(acts), steps, repeats)
    with_out = _median_us(lambda: (team.step(acts), team.rewards(), vec._obs()), steps, repeats)
    infos = _median_us(vec._infos, steps, repeats)
    total = _median_us(lambda: vec.step(zeros), steps, repeats)
    core = _median_us(lambda: core_team.step({}), steps, repeats)
    return {
        "team step (advance; fused pass: UGV autopilot, UAV flags, observations, rewards)": step,
        "rewards and observations (hand-out)": with_out - step,
        "infos (one dict per slot)": infos,
        "total VecEnv step": total,
        "batched closed loop, same B": core,
        "VecEnv / closed loop": total / core,
    }


def profile_recipe(envs: int, steps: int, repeats: int) -> dict[str, float]:
    """us per VecEnv step of the shipped SB3 recipe's environment: fused, hook path, plain."""
    from recon_env import ReconConfig
    from recon_env.envs.sb3 import make_vec_env
    from recon_env.task.body_frame import UAVBodyFrameObservation
    from recon_env.task.hooks import ShapedUAVReward, TeamReward

    class HookBody(UAVBodyFrameObservation):  # not the exact class: the generic hook path
        pass

    class HookShaped(ShapedUAVReward):
        pass

    weights = json.loads((ROOT / "training/configs/uav_ppo_paper.json").read_text())
    weights = weights["reward_weights"]
    cfg = ReconConfig.paper(episode_steps=10**9)
    vecs = {
        "recipe, fused (uav_body + uav_shaped)": make_vec_env(
            "uav", n_envs=envs, config=cfg, observation_fn="uav_body",
            reward_fn=TeamReward(uav=ShapedUAVReward(**weights)),
        ),
        "recipe through the hook path": make_vec_env(
            "uav", n_envs=envs, config=cfg, observation_fn=HookBody(),
            reward_fn=TeamReward(uav=HookShaped(**weights)),
        ),
        "plain VecEnv (default hooks)": make_vec_env("uav", n_envs=envs, config=cfg),
    }  # fmt: skip
    zeros = None
    for vec in vecs.values():
        vec.reset()
        zeros = np.zeros((vec.num_envs, 1), np.float32)
        for _ in range(3):
            vec.step(zeros)
    out = {}
    for _ in range(2):  # interleaved: the second round is kept
        for name, vec in vecs.items():
            out[name] = _median_us(lambda vec=vec: vec.step(zeros), steps, repeats)
    plain = out["plain VecEnv (default hooks)"]
    out["recipe fused / plain"] = out["recipe, fused (uav_body + uav_shaped)"] / plain
    out["recipe hook path / plain"] = out["recipe through the hook path"] / plain
    return out


def _print(title: str, rows: dict[str, float]) -> None:
    print(f"\n{title}\n")
    print("| part | us per step |\n|---|---|")
    for name, value in rows.items():
        print(f"| {name} | {value:,.3g} |" if "/" in name else f"| {name} | {value:,.1f} |")


def main(argv: Sequence[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=4096, help="B of the batched runs")
    parser.add_argument("--steps", type=int, default=30, help="steps per timed run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--recipe-envs", type=int, default=16, help="B of the recipe's VecEnv")
    parser.add_argument("--only", choices=("batched", "parallel_env", "vec_env", "recipe"))
    args = parser.parse_args(argv)
    if args.envs < 1 or args.steps < 1 or args.repeats < 1:
        raise SystemExit("--envs, --steps and --repeats must be >= 1")
    runs = {
        "batched": (
            lambda: profile_batched(args.envs, args.steps),
            f"Batched closed loop, B = {args.envs}: time per step by kernel",
        ),
        "parallel_env": (
            lambda: profile_parallel_env(max(args.steps, 1000), args.repeats),
            "ReconParallelEnv (B = 1, 11 learners): time per step by phase",
        ),
        "vec_env": (
            lambda: profile_vec_env(args.envs, args.steps, args.repeats),
            f"SB3 VecEnv (uav, n_envs = {args.envs}): time per step by phase",
        ),
        "recipe": (
            lambda: profile_recipe(args.recipe_envs, max(args.steps, 200), args.repeats),
            f"The SB3 recipe's VecEnv (n_envs = {args.recipe_envs}): time per step",
        ),
    }
    out = {}
    for name, (run, title) in runs.items():
        if args.only in (None, name):
            out[name] = run()
            _print(title, out[name])
    return out


if __name__ == "__main__":
    main()
