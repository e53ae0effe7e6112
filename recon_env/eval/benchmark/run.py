"""Running a benchmark: every policy on every scenario for every seed, locally or on Ray.

The episodes of one (policy, scenario) run together in one batch of B = number of seeds
through :func:`recon_env.eval.rollout.run_policies`, the package's one episode loop, those of a
set's members acting from the same rows in one batch of K x B (:func:`member_batches`; see the
package doc, :mod:`recon_env.eval.benchmark`, for fairness and the observation convention).
"""

from __future__ import annotations

import contextlib
import glob
import math
import os
import re
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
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
from recon_env.eval.benchmark.stats import (
    DEFAULT_REPS,
    SeedStat,
    Stat,
    across_seeds,
    require_rliable,
)
from recon_env.eval.overrides import CONFIG_ERRORS, config_error_text
from recon_env.eval.rollout import Rollout
from recon_env.policies.policy_file import PATH_PREFIX
from recon_env.sim.config import ReconConfig
from recon_env.task.hooks import GROUPS
from recon_env.task.policy import Actor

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


#: The most environments one batch of a set's members holds (K members x B seeds); a larger
#: set runs in several batches. Each environment's rollout is kept until its metrics are read.
MAX_BATCH_ENVS = 256


class _MemberSlices:
    """One actor per member of a set, each on its own rows of a batch of the K members' B
    environments, member k's environments ``k B .. (k+1) B - 1`` (the rows are
    environment-major, so member k's are the k-th of K equal blocks). Each member's actor is
    called on exactly the rows it would get in a batch of its own, so its actions have the
    same bits."""

    def __init__(self, actors: Sequence[Any]) -> None:
        self.actors = list(actors)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        K = len(self.actors)
        rows = obs.shape[0] // K
        parts = [
            np.asarray(a(obs[k * rows : (k + 1) * rows])).reshape(rows, -1)
            for k, a in enumerate(self.actors)
        ]
        return np.concatenate(parts, axis=0)


class _Episodes(NamedTuple):
    """One member's episodes of a batch: its rollouts, its returns per group ((B,) summed over
    steps, mean over agents; NaN for a group the reward does not pay or that has no agents),
    the batch's wall time [s] and how many environments the batch held."""

    rollouts: list[Rollout]
    returns: dict[str, np.ndarray]
    batch_wall_s: float
    batch_size: int


class BatchMember(NamedTuple):
    """A member of a set in :func:`member_batches`: its index in the set and its fresh actor
    per group (None: the group flies its reference controller), built once for its batch."""

    index: int
    actors: dict[str, Actor | None]


def member_batches(
    members: Sequence[ResolvedPolicy], config: ReconConfig, group: str, seeds: Sequence[int]
) -> list[list[BatchMember]]:
    """The members of a set (in order) that run together: consecutive members acting from the
    same observation hook and flying the same groups, at most :data:`MAX_BATCH_ENVS`
    environments a batch (and at least one member), each with the actors its batch runs."""
    groups = GROUPS if group == "both" else (group,)
    per = max(1, MAX_BATCH_ENVS // max(1, len(seeds)))
    batches: list[list[BatchMember]] = []
    last = None
    for i, m in enumerate(members):
        actors = {g: m.actor(config, g, seeds) for g in groups}
        key = episode_observation(m, config, groups), tuple(a is not None for a in actors.values())
        if batches and key == last and len(batches[-1]) < per:
            batches[-1].append(BatchMember(i, actors))
        else:
            batches.append([BatchMember(i, actors)])
        last = key
    return batches


def _run_episodes(
    members: Sequence[ResolvedPolicy],
    config: ReconConfig,
    group: str,
    seeds: Sequence[int],
    *,
    reward_fn: Any,
    on_step: Callable[[int], None] | None = None,
    actors: Sequence[Mapping[str, Actor | None]] | None = None,
) -> list[_Episodes]:
    """The episodes of ``seeds`` for the K ``members`` (one policy, or members of one set that
    :func:`member_batches` put together) and one scenario, in one batch of K x B environments
    of :func:`recon_env.eval.rollout.run_policies` (member k's episodes are environments
    ``k B .. (k+1) B - 1``, seeded as in a batch of their own, so each equals its own run bit
    for bit: an environment's result does not depend on its batch). ``actors``: each member's
    actors per group (:class:`BatchMember`), else built here. One entry per member."""
    t0 = time.perf_counter()
    groups = GROUPS if group == "both" else (group,)
    hooks = {episode_observation(m, config, groups) for m in members}
    if len(hooks) != 1:  # member_batches never groups them so
        raise BenchmarkError(f"members acting from {sorted(hooks)} cannot share a batch")
    K, B = len(members), len(seeds)
    policies = {}
    if actors is None:
        actors = [{g: m.actor(config, g, seeds) for g in groups} for m in members]
    for g in groups:
        mine = [a[g] for a in actors]
        if all(a is None for a in mine):  # the group flies its reference controller
            continue
        if any(a is None for a in mine):
            raise BenchmarkError(f"members flying {g} differently cannot share a batch")
        policies[g] = ActorPolicy(mine[0] if K == 1 else _MemberSlices(mine))
    rollouts, returns = rollout.run_policies(
        config, seeds=list(seeds) * K, policies=policies, reward_fn=reward_fn,
        progress=on_step or False, observation_fn=hooks.pop(),
    )  # fmt: skip
    wall = time.perf_counter() - t0
    out = []
    for k in range(K):
        means = {}
        for g in GROUPS:
            r = returns.get(g)
            r = r[k * B : (k + 1) * B] if r is not None else None
            means[g] = r.mean(axis=1) if r is not None and r.shape[1] else np.full(B, np.nan)
        out.append(_Episodes(rollouts[k * B : (k + 1) * B], means, wall, K * B))
    return out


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


# ---------------------------------------------------------------- sets of policies
#: Separates the members of a set of policies (``NAME=A|B|C``).
SET_SEPARATOR = "|"
#: A set of the policy folders matching a pattern (``NAME=glob:PATTERN``, ``+shield`` after).
GLOB_PREFIX = "glob:"
#: The most members one set holds.
MAX_SET = 1000
_SET_NAME = re.compile(r"[A-Za-z0-9_.-]+")  # NAME of NAME=..., as resolve_policy's NAME=SPEC


@dataclass
class PolicySet:
    """The policies benchmarked under one name: the K training seeds of one recipe (a set,
    ``NAME=A|B|C`` or ``NAME=glob:PATTERN``), or one policy (K = 1). ``runs`` describes each
    member (its spec, label, training seed and frames where its policy file records them)."""

    name: str
    spec: str
    members: list[ResolvedPolicy]

    @property
    def runs(self) -> list[dict[str, Any]]:
        return [_run_info(m) for m in self.members]


def _run_info(member: ResolvedPolicy) -> dict[str, Any]:
    """A member's spec and label, and the training seed and frames its policy.json records."""
    info: dict[str, Any] = {"spec": member.spec, "label": member.name}
    inner = member
    while inner.kind == "shielded":
        inner = inner.parts[0]
    training = {}
    if inner.kind == "learned":
        meta = getattr(inner.payload, "metadata", None) or {}
        training = meta.get("training") if isinstance(meta.get("training"), dict) else {}
    for key in ("seed", "frames"):
        v = training.get(key)
        info[f"training_{key}"] = v if isinstance(v, int) and not isinstance(v, bool) else None
    return info


def _natural(text: str) -> list[Any]:
    """Sort key: digit runs compared as numbers (``s2`` before ``s10``)."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text)]


def _glob_members(text: str, name: str) -> list[str]:
    """The member specs of ``glob:PATTERN[+shield]``: the policy folders matching PATTERN,
    in natural order, each with the ``+shield`` suffix if given."""
    from recon_env.eval.benchmark.policy_specs import SHIELD
    from recon_env.policies.policy_file import is_policy_folder

    pattern = text.removeprefix(GLOB_PREFIX).strip()
    suffix = ""
    if pattern.endswith(f"+{SHIELD}"):
        pattern, suffix = pattern[: -len(SHIELD) - 1].rstrip(), f"+{SHIELD}"
    if not pattern:
        raise BenchmarkError(f"policy set {name!r}: {GLOB_PREFIX} needs a pattern")
    matches = sorted(glob.glob(pattern), key=_natural)
    if not matches:
        raise BenchmarkError(f"policy set {name!r}: {GLOB_PREFIX}{pattern} matches nothing")
    bad = [m for m in matches if not is_policy_folder(m)]
    if bad:
        raise BenchmarkError(
            f"policy set {name!r}: {GLOB_PREFIX}{pattern} matches {bad[0]!r}, not a policy "
            f"folder (policy.json); narrow the pattern ({len(bad)} of {len(matches)} are not)"
        )
    # path: keeps every match literal (a folder named like a shipped policy, or holding + or =)
    return [f"path:{m}{suffix}" for m in matches]


def _set_members(name: str, value: Any) -> list[Any] | None:
    """The member specs of a set entry, or None if ``value`` names one policy."""
    if isinstance(value, list | tuple):
        return list(value)
    if not isinstance(value, str):
        return None
    text = value.strip()
    if text.startswith(GLOB_PREFIX):
        return _glob_members(text, name)
    if SET_SEPARATOR in text:
        return [p.strip() for p in text.split(SET_SEPARATOR)]
    return None


def _split_named(entry: str) -> tuple[str | None, str]:
    """``NAME=REST`` -> (NAME, REST) where NAME is a set name; else (None, entry)."""
    head, eq, rest = entry.strip().partition("=")
    if eq and _SET_NAME.fullmatch(head):
        return head, rest
    return None, entry


def resolve_policy_sets(policies: Any, *, trust_pickle: bool = False) -> list[PolicySet]:
    """Policy entries -> :class:`PolicySet` s (raises :class:`BenchmarkError`).

    ``policies``: a comma-separated string, a sequence of specs or objects, or a mapping
    name -> spec, object, or list of specs (a set). A set is ``NAME=A|B|C`` (each member a
    policy spec, ``+shield`` included) or ``NAME=glob:PATTERN`` (the policy folders
    matching the pattern, in natural order; ``NAME=glob:PATTERN+shield`` shields each); it
    needs its NAME, at least one member, no empty member, no repeated member or training
    seed, at most :data:`MAX_SET` members. A path holding ``|`` is matched with ``glob:``
    (``[|]``)."""
    if isinstance(policies, str):
        policies = [p for p in policies.split(",") if p.strip()]
    if isinstance(policies, Mapping):
        entries = [(str(k), v) for k, v in policies.items()]
    else:
        entries = []
        for p in policies:
            if isinstance(p, str):
                name, rest = _split_named(p)
                head, eq, tail = p.strip().partition("=")
                literal = head.startswith(PATH_PREFIX)  # path:P takes P as it is
                if name is None and eq and not literal and tail.strip().startswith(GLOB_PREFIX):
                    raise BenchmarkError(
                        f"policy set name {head!r}: letters, digits, '_', '.' and '-' "
                        "(NAME=glob:PATTERN)"
                    )
                members = _set_members(name or "", rest)
                if members is not None and name is None:
                    raise BenchmarkError(
                        f"policy set {p.strip()!r} needs a name: NAME={p.strip()} (the name "
                        "of the recipe whose training seeds it holds)"
                    )
                entries.append((name, rest) if members is not None else (None, p))
            else:
                entries.append((None, p))
    out = []
    for name, value in entries:
        members = _set_members(name or "", value)
        if members is None:
            r = resolve_policy(value, name=name, trust_pickle=trust_pickle)
            out.append(PolicySet(r.name, r.spec, [r]))
            continue
        if name is None or not _SET_NAME.fullmatch(name):
            raise BenchmarkError(
                f"policy set name {name!r}: letters, digits, '_', '.' and '-' (NAME=A|B)"
            )
        shown = value if isinstance(value, str) else SET_SEPARATOR.join(map(str, members))
        if not members or any(isinstance(m, str) and not m.strip() for m in members):
            raise BenchmarkError(
                f"policy set {name!r} ({shown!r}): an empty member; write NAME=A|B|C"
            )
        if len(members) > MAX_SET:
            raise BenchmarkError(
                f"policy set {name!r}: {len(members)} members, more than {MAX_SET}"
            )
        resolved = []
        for i, m in enumerate(members):
            if not isinstance(m, str):
                raise BenchmarkError(
                    f"policy set {name!r}: member {i} is a {type(m).__name__}, not a spec"
                )
            if SET_SEPARATOR in m or m.strip().startswith(GLOB_PREFIX):
                raise BenchmarkError(f"policy set {name!r}: member {m!r} is itself a set")
            resolved.append(resolve_policy(m, trust_pickle=trust_pickle))
        _check_independent(name, resolved)
        out.append(PolicySet(name, str(shown), resolved))
    return out


def _check_independent(name: str, members: Sequence[ResolvedPolicy]) -> None:
    """The members of a set are distinct runs: no member twice (same spec, or the same folder
    under two spellings), no training seed twice."""
    seen: dict[str, str] = {}
    seeds: dict[int, str] = {}
    for m in members:
        key = m.spec.strip()
        with contextlib.suppress(OSError, ValueError):
            from recon_env.policies.policy_file import policy_location

            inner = key.removesuffix("+shield")
            path = policy_location(inner)
            if path.exists():
                key = os.path.realpath(path) + ("+shield" if inner != key else "")
        if key in seen:
            raise BenchmarkError(
                f"policy set {name!r}: {m.spec!r} and {seen[key]!r} are the same policy "
                "(a set holds independent training runs)"
            )
        seen[key] = m.spec
        seed = _run_info(m)["training_seed"]
        if seed is not None:
            if seed in seeds:
                raise BenchmarkError(
                    f"policy set {name!r}: {m.spec!r} and {seeds[seed]!r} were both trained "
                    f"with seed {seed} (a set holds independent training runs)"
                )
            seeds[seed] = m.spec


class _Plan(NamedTuple):
    """What :func:`_prepare` resolved and checked before any episode runs."""

    scenarios: list[str]
    seeds: list[int]
    configs: dict[str, ReconConfig]
    reward: Any
    reward_name: str
    policies: list[PolicySet]
    baseline: str | None
    stats: bool
    reps: int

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
        """The benchmark's result (with the statistics across training seeds when planned),
        written to ``out`` unless None."""
        result = BenchmarkResult(
            group=group,
            policies=[p.name for p in self.policies],
            policy_specs=[p.spec for p in self.policies],
            policy_runs={p.name: p.runs for p in self.policies},
            baseline=self.baseline,
            seed_stats=seed_statistics(
                episodes, self.policies, self.scenarios, group, self.baseline, self.reps
            )
            if self.stats
            else None,
            reps=self.reps if self.stats else None,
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
    baseline: str | None = "analytic",
    stats: bool | None = None,
    reps: int = DEFAULT_REPS,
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

    sets = resolve_policy_sets(policies, trust_pickle=trust_pickle)
    if not sets:
        raise BenchmarkError("no policies given")
    names = [p.name for p in sets]
    if len(set(names)) != len(names):
        raise BenchmarkError(f"repeated policy name in {names}; name them with NAME=SPEC")
    check_policies([m for p in sets for m in p.members], configs, group)
    if isinstance(reps, bool) or not isinstance(reps, int | np.integer) or reps < 1:
        raise BenchmarkError(f"reps: bootstrap replications, an int >= 1, got {reps!r}")
    if stats is None:  # on for a set of training seeds, off for single policies
        stats = any(len(p.members) > 1 for p in sets)
    if baseline is not None and baseline not in names:
        if stats and baseline != "analytic":
            raise BenchmarkError(f"baseline {baseline!r} is not among the policies {names}")
        baseline = None  # the default: the analytic controller, where it is benchmarked
    if stats:
        require_rliable()  # before any episode
    return _Plan(
        scen_names, seed_list, configs, reward, str(reward_name), sets, baseline, bool(stats),
        int(reps),
    )  # fmt: skip


def seed_statistics(
    episodes: Sequence[Mapping[str, Any]],
    sets: Sequence[PolicySet],
    scenarios: Sequence[str],
    group: str,
    baseline: str | None,
    reps: int = DEFAULT_REPS,
) -> dict[str, dict[str, dict[str, SeedStat | None]]]:
    """``[scenario][policy][metric]`` -> :class:`~recon_env.eval.benchmark.stats.SeedStat` of the
    table metrics (IQM, probability of improvement over ``baseline``, both with rliable's
    intervals; see :func:`~recon_env.eval.benchmark.stats.across_seeds`), None where an episode of
    the policy or the baseline lacks the metric. The baseline's own entries carry no
    probability of improvement."""
    from recon_env.eval.benchmark.metric_specs import METRICS, table_metrics

    out: dict[str, dict[str, dict[str, SeedStat | None]]] = {}
    for scen in scenarios:
        out[scen] = {}
        mats = {p.name: _episode_matrix(episodes, scen, p) for p in sets}
        for p in sets:
            out[scen][p.name] = {}
            for metric in table_metrics(group):
                spec = METRICS[metric]
                if not spec.interval:  # wall times
                    continue
                x = mats[p.name].get(metric)
                base = mats[baseline].get(metric) if baseline else None
                if x is None or (baseline and base is None and spec.direction):
                    out[scen][p.name][metric] = None
                    continue
                compare = spec.direction if p.name != baseline else None
                out[scen][p.name][metric] = across_seeds(x, base, compare, reps=reps)
    return out


def _episode_matrix(
    episodes: Sequence[Mapping[str, Any]], scenario: str, pset: PolicySet
) -> dict[str, np.ndarray | None]:
    """``{metric: (K, n)}`` of a set's episodes on ``scenario`` (row k: run k, columns the
    environment seeds in order); None for a metric missing in any episode."""
    from recon_env.eval.benchmark.metric_specs import METRICS

    rows = [e for e in episodes if e["scenario"] == scenario and e["policy"] == pset.name]
    K = len(pset.members)
    by_run: dict[int, list[Mapping[str, Any]]] = {k: [] for k in range(K)}
    for r in rows:
        by_run[int(r["run"])].append(r)
    for v in by_run.values():
        v.sort(key=lambda r: r["seed"])
    out: dict[str, np.ndarray | None] = {}
    for metric in METRICS:
        vals = [[r[metric] for r in by_run[k]] for k in range(K)]
        if any(v is None for row in vals for v in row) or not vals[0]:
            out[metric] = None
            continue
        x = np.asarray(vals, dtype=np.float64)
        out[metric] = x if np.isfinite(x).all() else None
    return out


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
        plots=False, trust_pickle=trust_pickle, stats=False,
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
    baseline: str | None = "analytic",
    stats: bool | None = None,
    reps: int = DEFAULT_REPS,
) -> BenchmarkResult:
    """The benchmark with each seed a Ray task; the same episodes as the local run (every
    episode depends on its seed alone), merged in the local order."""
    try:
        import ray  # noqa: F401  (present: the tasks below need it)
    except ImportError:
        raise BenchmarkError("--ray needs Ray: pip install 'recon-env[rllib]'") from None
    plan = _prepare(
        policies, group, seeds, scenarios, reward_fn, overrides, trust_pickle, baseline, stats,
        reps,
    )  # fmt: skip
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
            rows.sort(key=lambda r: (r["run"], seed_list.index(r["seed"])))  # the local order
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
    baseline: str | None = "analytic",
    stats: bool | None = None,
    reps: int = DEFAULT_REPS,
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
    baseline: the policy the probability of improvement is over (default ``"analytic"``,
        where it is among the policies).
    stats: the statistics across training seeds (rliable: IQM, probability of improvement,
        performance profiles); None: on when a policy is a set of K > 1 (``NAME=A|B``,
        ``NAME=glob:PATTERN``, or a list in the mapping). reps: bootstrap replications.
    """
    if use_ray:
        return _run_benchmark_ray(
            policies, group, seeds, scenarios, out, reward_fn, progress,
            overrides=overrides, plots=plots, command=command, address=ray_address,
            trust_pickle=trust_pickle, baseline=baseline, stats=stats, reps=reps,
        )  # fmt: skip
    plan = _prepare(
        policies, group, seeds, scenarios, reward_fn, overrides, trust_pickle, baseline, stats,
        reps,
    )  # fmt: skip
    created = prepare_out(out)  # the results can be written: checked before any episode
    try:
        return _local_episodes(plan, group, out, progress, plots=plots, command=command)
    except BaseException:
        remove_created(created)
        raise


def _episode_rows(
    name: str,
    run: int,
    pol: ResolvedPolicy,
    scen: str,
    seed_list: Sequence[int],
    group: str,
    eps: _Episodes,
) -> list[dict[str, Any]]:
    """The result rows (:data:`EPISODE_COLUMNS`) of one member's episodes of a scenario;
    ``wall_time_s`` is the batch's wall time over its environments."""
    training_seed = _run_info(pol)["training_seed"]
    rows = []
    for b, ro in enumerate(eps.rollouts):
        m = episode_metrics(ro)
        row = {
            "policy": name,
            "run": run,
            "training_seed": training_seed,
            "scenario": scen,
            "seed": seed_list[b],
            "group": group,
            "steps": ro.steps,
        }
        row.update({k: m.get(k) for k in EPISODE_COLUMNS if k in m})
        for g in GROUPS:
            v = float(eps.returns[g][b])
            row[f"return_{g}"] = v if math.isfinite(v) else None
        row["wall_time_s"] = eps.batch_wall_s / eps.batch_size
        row["batch_size"] = eps.batch_size
        row["batch_wall_time_s"] = eps.batch_wall_s
        rows.append({k: row.get(k) for k in EPISODE_COLUMNS})
    return rows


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
    scen_names, seed_list, configs, reward, resolved = (
        plan.scenarios,
        plan.seeds,
        plan.configs,
        plan.reward,
        plan.policies,
    )

    # ------------------------------------------------------------ episodes
    total = sum(len(p.members) for p in resolved) * len(scen_names) * len(seed_list)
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
        for pset in resolved:
            rows = []
            for batch in member_batches(pset.members, cfg, group, seed_list):
                pols = [pset.members[m.index] for m in batch]
                on_step = None
                if bar is not None:
                    bar.set_postfix_str(f"{pols[0].name} on {scen}")
                    every = max(1, K // 100)
                    n_env = B * len(pols)

                    def on_step(
                        k: int, _every: int = every, _K: int = K, _done: int = done,
                        _n: int = n_env,
                    ) -> None:  # fmt: skip
                        if k % _every == 0 or k == _K:
                            bar.update(_done + _n * k / _K - bar.n)

                ran = _run_episodes(
                    pols, cfg, group, seed_list, reward_fn=reward, on_step=on_step,
                    actors=[m.actors for m in batch],
                )  # fmt: skip
                done += B * len(pols)
                for run, pol, eps in zip((m.index for m in batch), pols, ran, strict=True):
                    rows += _episode_rows(pset.name, run, pol, scen, seed_list, group, eps)
                    if run == 0:  # the time series of the set's first run
                        first = eps.rollouts[0]
                        timeseries[scen][pset.name] = {
                            "uav_radius_error": (
                                np.abs(metrics.uav_radius_error(first)).mean(axis=1)
                                if first.uav_pos.shape[1]
                                else np.full(first.steps, np.nan)
                            ),
                            "ugv_velocity_spread": metrics.velocity_spread(first.ugv_vel),
                        }
                del ran
            episodes += rows
            summary[scen][pset.name] = summarize_rows(rows)
    if bar is not None:
        bar.n = total
        bar.refresh()
        bar.close()

    return plan.finish(group, episodes, summary, timeseries, command=command, out=out, plots=plots)
