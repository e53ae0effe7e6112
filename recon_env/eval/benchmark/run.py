"""Running a benchmark: every policy on every scenario for every seed, locally or on Ray.

The episodes of one (policy, scenario) run together in one batch of B = number of seeds
through :func:`recon_env.eval.rollout.run_policies`, the package's one episode loop (see the
package doc, :mod:`recon_env.eval.benchmark`, for fairness and the observation convention).
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from recon_env.eval import metrics, rollout
from recon_env.eval.benchmark.errors import BenchmarkError
from recon_env.eval.benchmark.metric_specs import EPISODE_COLUMNS, episode_metrics, summarize_rows
from recon_env.eval.benchmark.policy_specs import (
    ActorPolicy,
    ResolvedPolicy,
    check_policies,
    episode_observation,
    resolve_policy,
)
from recon_env.eval.benchmark.report import BenchmarkResult
from recon_env.eval.benchmark.scenarios import SCENARIOS, resolve_scenarios
from recon_env.eval.benchmark.stats import Stat
from recon_env.eval.overrides import CONFIG_ERRORS, config_error_text
from recon_env.eval.rollout import Rollout
from recon_env.sim.config import ReconConfig
from recon_env.task.hooks import GROUPS

GROUP_CHOICES = ("ugv", "uav", "both")
#: The most seeds one benchmark runs (all seeds of a policy and scenario are one batch).
MAX_SEEDS = 100_000


def resolve_seeds(seeds: int | Sequence[int]) -> list[int]:
    """A count n (seeds 0..n-1) or a list of distinct non-negative seeds, at most
    :data:`MAX_SEEDS` (raises :class:`BenchmarkError`)."""
    if isinstance(seeds, int | np.integer) and not isinstance(seeds, bool):
        if seeds < 1:
            raise BenchmarkError(f"seeds: need at least one seed, got {seeds}")
        check_seed_count(int(seeds))
        return list(range(int(seeds)))
    out = []
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0:
            raise BenchmarkError(f"seeds: every seed must be a non-negative int, got {s!r}")
        out.append(int(s))
    if not out:
        raise BenchmarkError("seeds: need at least one seed")
    check_seed_count(len(out))
    if len(set(out)) != len(out):
        raise BenchmarkError(f"seeds: repeated seed in {out}")
    return out


def check_seed_count(n: int, what: str = "seeds") -> None:
    """Raise :class:`BenchmarkError` if ``n`` seeds are more than :data:`MAX_SEEDS`."""
    if n > MAX_SEEDS:
        raise BenchmarkError(
            f"{what}: {n} seeds; a benchmark runs at most {MAX_SEEDS} (all seeds of a policy "
            "and scenario are one batch of environments)"
        )


def _run_episodes(
    policy: ResolvedPolicy,
    config: ReconConfig,
    group: str,
    seeds: Sequence[int],
    *,
    reward_fn: Any,
    on_step: Callable[[int], None] | None = None,
) -> tuple[list[Rollout], dict[str, np.ndarray], float]:
    """The episodes of ``seeds`` for one policy and scenario, in one batch of
    :func:`recon_env.eval.rollout.run_policies`.

    Returns the rollouts, the returns per group ((B,) summed over steps, mean over agents;
    NaN for a group the reward does not pay or that has no agents) and the batch wall time [s].
    """
    t0 = time.perf_counter()
    groups = GROUPS if group == "both" else (group,)
    hook = episode_observation(policy, config, groups)  # "uav_delay" for delay-aware UAVs
    obs_dims = _obs_dims(config, hook)
    policies = {}
    for g in groups:
        actor = policy.actor(config, g, seeds, obs_dims)
        if actor is not None:  # None: the group flies its reference controller
            policies[g] = ActorPolicy(actor)
    rollouts, returns = rollout.run_policies(
        config, seeds=seeds, policies=policies, reward_fn=reward_fn, progress=on_step or False,
        observation_fn=hook,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    B = len(seeds)
    means = {}
    for g in GROUPS:
        r = returns.get(g)
        means[g] = r.mean(axis=1) if r is not None and r.shape[1] else np.full(B, np.nan)
    return rollouts, means, wall


def _obs_dims(config: ReconConfig, observation_fn: str = "default") -> dict[str, int]:
    """Observation width D per group under the observation hook ``observation_fn``."""
    from recon_env.task.hooks import resolve_observation_fn

    spaces = resolve_observation_fn(observation_fn).spaces(config)
    return {g: int(spaces[g].shape[-1]) for g in GROUPS}


def prepare_out(out: str | Path | None) -> list[Path]:
    """Make sure the results can be written to ``out`` before any episode runs: create it
    (and its missing parents) and write and remove a probe file in it. Returns the folders it
    created (for :func:`remove_created`); raises :class:`BenchmarkError` naming ``out``."""
    if out is None:
        return []
    if isinstance(out, str) and not out.strip():
        raise BenchmarkError("out: an empty path; name the results folder")
    path = Path(out)
    full = path.absolute()
    missing = [p for p in (full, *full.parents) if not p.exists()]  # deepest first
    try:
        if path.exists() and not path.is_dir():
            raise NotADirectoryError(f"{path} exists and is not a directory")
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        remove_created(missing)
        reason = exc.strerror or str(exc)
        raise BenchmarkError(
            f"out {str(out)!r}: cannot write the results there: {reason}"
        ) from None
    return missing


def remove_created(folders: Sequence[Path]) -> None:
    """Remove the folders :func:`prepare_out` created, where they are still empty."""
    for p in folders:  # deepest first
        with contextlib.suppress(OSError):
            p.rmdir()


class _Plan(NamedTuple):
    """What :func:`_prepare` resolved and checked before any episode runs."""

    scenarios: list[str]
    seeds: list[int]
    configs: dict[str, ReconConfig]
    reward: Any
    reward_name: str
    policies: list[ResolvedPolicy]

    def finish(
        self,
        group: str,
        episodes: list[dict[str, Any]],
        summary: dict[str, dict[str, dict[str, Stat]]],
        timeseries: dict[str, dict[str, dict[str, np.ndarray]]],
        *,
        command: str | None,
        out: str | Path | None,
        plots: bool,
    ) -> BenchmarkResult:
        """The benchmark's result, written to ``out`` unless None."""
        result = BenchmarkResult(
            group=group,
            policies=[p.name for p in self.policies],
            policy_specs=[p.spec for p in self.policies],
            scenarios=self.scenarios,
            seeds=self.seeds,
            configs=self.configs,
            reward=self.reward_name,
            episodes=episodes,
            summary=summary,
            timeseries=timeseries,
            command=command,
        )
        if out is not None:
            result.write(out, plots=plots)
        return result


def _prepare(
    policies: Any,
    group: str,
    seeds: int | Sequence[int],
    scenarios: str | Sequence[str],
    reward_fn: Any,
    overrides: Mapping[str, Any] | None,
    trust_pickle: bool = False,
) -> _Plan:
    """Resolve and check everything before any episode runs (errors: BenchmarkError)."""
    from recon_env.task.hooks import resolve_reward_fn

    if group not in GROUP_CHOICES:
        raise BenchmarkError(f"group must be one of {GROUP_CHOICES}, got {group!r}")
    scen_names = resolve_scenarios(scenarios)
    seed_list = resolve_seeds(seeds)
    configs = {}
    for s in scen_names:
        try:
            configs[s] = SCENARIOS[s].config(**dict(overrides or {}))
        except CONFIG_ERRORS as exc:
            text = config_error_text(exc, overrides or {})
            raise BenchmarkError(f"scenario {s!r}: {text}") from None
    try:
        reward = resolve_reward_fn(reward_fn)
    except (TypeError, ValueError) as exc:
        raise BenchmarkError(str(exc)) from None
    reward_name = (
        "default"
        if reward_fn is None
        else reward_fn
        if isinstance(reward_fn, str)
        else type(reward).__name__
    )

    if isinstance(policies, str):
        policies = [p for p in policies.split(",") if p.strip()]
    if isinstance(policies, Mapping):
        resolved = [
            resolve_policy(v, name=k, trust_pickle=trust_pickle) for k, v in policies.items()
        ]
    else:
        resolved = [resolve_policy(p, trust_pickle=trust_pickle) for p in policies]
    if not resolved:
        raise BenchmarkError("no policies given")
    names = [p.name for p in resolved]
    if len(set(names)) != len(names):
        raise BenchmarkError(f"repeated policy name in {names}; name them with NAME=SPEC")
    check_policies(resolved, configs, group)
    return _Plan(scen_names, seed_list, configs, reward, str(reward_name), resolved)


def _seed_task(
    policies: Any,
    group: str,
    seed: int,
    scenarios: Any,
    reward_fn: Any,
    overrides: Any,
    trust_pickle: bool = False,
) -> BenchmarkResult:
    """One seed of a Ray benchmark sweep (runs in a Ray worker)."""
    return run_benchmark(
        policies, group, [seed], scenarios, None, reward_fn, False, overrides=overrides,
        plots=False, trust_pickle=trust_pickle,
    )  # fmt: skip


def _run_benchmark_ray(
    policies: Any,
    group: str,
    seeds: int | Sequence[int],
    scenarios: str | Sequence[str],
    out: str | Path | None,
    reward_fn: Any,
    progress: bool,
    *,
    overrides: Mapping[str, Any] | None,
    plots: bool,
    command: str | None,
    address: str | None,
    trust_pickle: bool = False,
) -> BenchmarkResult:
    """The benchmark with each seed a Ray task; the same episodes as the local run (every
    episode depends on its seed alone), merged in the local order."""
    try:
        import ray  # noqa: F401  (present: the tasks below need it)
    except ImportError:
        raise BenchmarkError("--ray needs Ray: pip install 'recon-env[rllib]'") from None
    plan = _prepare(policies, group, seeds, scenarios, reward_fn, overrides, trust_pickle)
    created = prepare_out(out)
    try:
        return _ray_episodes(
            plan,
            policies,
            group,
            reward_fn,
            overrides,
            trust_pickle,
            out,
            progress=progress,
            plots=plots,
            command=command,
            address=address,
        )
    except BaseException:
        remove_created(created)
        raise


def _ray_episodes(
    plan: _Plan,
    policies: Any,
    group: str,
    reward_fn: Any,
    overrides: Mapping[str, Any] | None,
    trust_pickle: bool,
    out: str | Path | None,
    *,
    progress: bool,
    plots: bool,
    command: str | None,
    address: str | None,
) -> BenchmarkResult:
    """The Ray tasks of :func:`_run_benchmark_ray`, merged."""
    import ray

    scen_names, seed_list, names = plan.scenarios, plan.seeds, [p.name for p in plan.policies]
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    task = ray.remote(_seed_task)
    specs = policies if isinstance(policies, str | Mapping) else list(policies)
    refs = [
        task.remote(specs, group, s, scen_names, reward_fn, overrides, trust_pickle)
        for s in seed_list
    ]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(refs), unit="seed", desc="benchmark (ray)")
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        if bar is not None:
            bar.update(len(ready))
    if bar is not None:
        bar.close()
    parts = ray.get(refs)
    episodes: list[dict[str, Any]] = []
    summary: dict[str, dict[str, dict[str, Stat]]] = {}
    for scen in scen_names:
        summary[scen] = {}
        for pol in names:
            rows = [
                row
                for part in parts
                for row in part.episodes
                if row["scenario"] == scen and row["policy"] == pol
            ]
            episodes += rows
            summary[scen][pol] = summarize_rows(rows)
    return plan.finish(
        group, episodes, summary, parts[0].timeseries, command=command, out=out, plots=plots
    )


def run_benchmark(
    policies: Sequence[Any] | Mapping[str, Any] | str,
    group: str = "uav",
    seeds: int | Sequence[int] = 20,
    scenarios: str | Sequence[str] = ("paper",),
    out: str | Path | None = None,
    reward_fn: Any = None,
    progress: bool = True,
    *,
    overrides: Mapping[str, Any] | None = None,
    plots: bool = True,
    command: str | None = None,
    use_ray: bool = False,
    ray_address: str | None = None,
    trust_pickle: bool = False,
) -> BenchmarkResult:
    """Run every policy on every scenario for every seed; see the module doc.

    policies: specs (``"analytic"``, ``"zero"``, ``"random"``, ``"pretrained"``, a policy
        folder, ``"PATH.zip"``, ``"module:callable"``, ``"NAME=SPEC"``, ``"A+B"``), objects
        with ``predict``, a comma-separated string of specs, or a dict name -> spec/object.
    group: ``"uav"``, ``"ugv"`` or ``"both"``: the group(s) the policies fly.
    seeds: a count (seeds 0..n-1) or a list of seeds.
    scenarios: names in :data:`SCENARIOS`.
    out: directory for results.md/.csv/.json and the figures (None: nothing written).
    reward_fn: the reward whose episode return is reported (a registered name or hook;
        default :class:`recon_env.task.hooks.TeamReward`).
    overrides: ReconConfig fields applied on top of every scenario (e.g. ``episode_steps``).
    use_ray: run each seed as a Ray task (local Ray, or the cluster at ``ray_address`` /
        ``RAY_ADDRESS``); the results equal the local run's, wall times aside.
    trust_pickle: allow SB3 ``.zip`` archives (pickles, which can run code when loaded).
    """
    if use_ray:
        return _run_benchmark_ray(
            policies, group, seeds, scenarios, out, reward_fn, progress,
            overrides=overrides, plots=plots, command=command, address=ray_address,
            trust_pickle=trust_pickle,
        )  # fmt: skip
    plan = _prepare(policies, group, seeds, scenarios, reward_fn, overrides, trust_pickle)
    created = prepare_out(out)  # the results can be written: checked before any episode
    try:
        return _local_episodes(plan, group, out, progress, plots=plots, command=command)
    except BaseException:
        remove_created(created)
        raise


def _local_episodes(
    plan: _Plan,
    group: str,
    out: str | Path | None,
    progress: bool,
    *,
    plots: bool,
    command: str | None,
) -> BenchmarkResult:
    """The episodes of :func:`run_benchmark` in this process, and the result."""
    scen_names, seed_list, configs, reward, _, resolved = plan

    # ------------------------------------------------------------ episodes
    total = len(resolved) * len(scen_names) * len(seed_list)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=total,
            unit="episode",
            desc="benchmark",
            bar_format="{l_bar}{bar}| {n:.1f}/{total_fmt} episodes [{elapsed}<{remaining}]"
            "{postfix}",
        )
    episodes: list[dict[str, Any]] = []
    summary: dict[str, dict[str, dict[str, Stat]]] = {}
    timeseries: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    done = 0
    B = len(seed_list)
    for scen in scen_names:
        cfg = configs[scen]
        K = cfg.episode_steps
        summary[scen], timeseries[scen] = {}, {}
        for pol in resolved:
            on_step = None
            if bar is not None:
                bar.set_postfix_str(f"{pol.name} on {scen}")
                every = max(1, K // 100)

                def on_step(k: int, _every: int = every, _K: int = K, _done: int = done) -> None:
                    if k % _every == 0 or k == _K:
                        bar.update(_done + B * k / _K - bar.n)

            rollouts, returns, wall = _run_episodes(
                pol, cfg, group, seed_list, reward_fn=reward, on_step=on_step
            )
            done += B
            rows = []
            for b, ro in enumerate(rollouts):
                m = episode_metrics(ro)
                row = {
                    "policy": pol.name,
                    "scenario": scen,
                    "seed": seed_list[b],
                    "group": group,
                    "steps": ro.steps,
                }
                row.update({k: m.get(k) for k in EPISODE_COLUMNS if k in m})
                for g in GROUPS:
                    v = float(returns[g][b])
                    row[f"return_{g}"] = v if math.isfinite(v) else None
                row["wall_time_s"] = wall / B
                row["batch_size"] = B
                row["batch_wall_time_s"] = wall
                rows.append({k: row.get(k) for k in EPISODE_COLUMNS})
            episodes += rows
            summary[scen][pol.name] = summarize_rows(rows)
            first = rollouts[0]
            timeseries[scen][pol.name] = {
                "uav_radius_error": (
                    np.abs(metrics.uav_radius_error(first)).mean(axis=1)
                    if first.uav_pos.shape[1]
                    else np.full(first.steps, np.nan)
                ),
                "ugv_velocity_spread": metrics.velocity_spread(first.ugv_vel),
            }
            del rollouts
    if bar is not None:
        bar.n = total
        bar.refresh()
        bar.close()

    return plan.finish(group, episodes, summary, timeseries, command=command, out=out, plots=plots)
