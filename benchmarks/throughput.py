"""Throughput of recon-env against an MPE2 baseline, and how its cost grows with the team.

Run as ``python benchmarks/throughput.py [--quick] [--json PATH]``. Everything is measured in
this one process: each figure after warm-up steps, as the median over repeats of
``time.perf_counter`` around a fixed number of steps (chosen per measurement so that one repeat
takes about ``--repeat-seconds``). Peak memory is that of ``tracemalloc`` (Python and numpy
allocations) while the environment is built, reset and stepped once, reported per environment
for the batched runs; the process's peak RSS is reported at the end.

Measurements (all with fixed valid actions, or the reference controllers):

- ``mpe2_steps_per_s``: MPE2 ``simple_spread_v3``, N = 11 agents, parallel API, continuous
  actions (all zeros), 3000-step episodes, reset when the agents run out. Skipped with a note
  if ``mpe2`` is not installed (the ``bench`` extra); the ratios are then n/a.
- ``parallel_env_steps_per_s``: ``recon_env.ReconParallelEnv()`` (paper preset, default
  observations and rewards, all 11 agents learners) with all-zero actions, reset when the
  agents run out.
- ``batched_env_steps_per_s_{B}``: ``BatchedTeam(cfg, B, learners=())`` and ``team.step({})``,
  the closed loop of core, on-board observations and both reference controllers, on the paper
  preset (with ``episode_steps`` raised so that no environment ends while it is timed; the
  episode length does not change the work of a step). Env steps/s = B * steps / time.
- ``vec_env_steps_per_s_{B}``: ``recon_env.envs.sb3.make_vec_env("uav", n_envs=B)`` (same config)
  stepped with zero actions of shape (num_envs, 1); env steps/s = B * steps / time (each
  environment is 4 slots). Its cost per env step is compared with the batched core's at the
  same B. ``vec_env_steps_per_s`` is the figure at the largest B.
- Scaling: N UGVs and no UAVs (``d=()``), on the complete graph and on a degree-6 circulant
  graph (i ~ j iff (i - j) mod N in {1, 2, 3, N-3, N-2, N-1}; for N = 7 that is the complete
  graph), positions drawn in a square whose side grows with sqrt(N) (the paper's density) and
  ``ugv_min_separation=0`` (a whole-set redraw never succeeds for hundreds of UGVs).
  Combinations whose tables would need more than ``--memory-limit-gib`` (estimated as
  B * N * (S + 1) * 56 bytes * 3, S the degree, from the measured peaks) are marked
  "skipped (memory)".
- Team size (``team_scaling``): N = 7, 16, 32, 64 UGVs and M = round(4N/7) UAVs (orbit radii
  the paper's four, then on at their spacing), on the complete and the k-nearest graph (k = 3),
  the ParallelEnv (B = 1, all agents learners) and the batched closed loop (B = 256, 4096),
  with ``recon_env.sim.memory.estimate_memory``, the traced peak and the RSS growth over building
  and one step (the C heap trimmed first); ``team_scaling_fit`` is the log-log slope of env
  steps/s against N per graph and API (0: flat; -1: a constant cost per agent).

``python benchmarks/make_tables.py PATH.json`` writes the tables of README.md and
docs/performance.md from the JSON of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

# The sibling modules of this script (its own folder is on sys.path when it runs as a script,
# not when it is loaded from its path).
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _contention import (
    CONTENTION_BATCHES,
    CONTENTION_ROUNDS,
    CONTENTION_SECONDS,
    CONTENTION_WARMUP_SECONDS,
    format_contention,
    run_contention,
    worker_main,
)
from _measure import (
    AGENTS,
    FULL,
    MIB,
    QUICK,
    Settings,
    _fmt,
    build_batched,
    build_mpe2,
    build_parallel,
    build_vec,
    machine_info,
    measure,
    peak_rss_mib,
    timed_config,
    warm_up,
)
from _scaling import format_scaling, format_team_scaling, run_scaling, run_team_scaling

TARGETS = {
    "parallel_env_vs_mpe2": ("ParallelEnv >= 50x MPE2 env steps/s", 50.0, ">="),
    "batched_env_steps_per_s_4096": ("batched core, B = 4096: >= 1e6 env steps/s", 1e6, ">="),
    "vec_env_cost_vs_batched": ("SB3 VecEnv cost per env step <= 1.5x batched core", 1.5, "<="),
    "scaling_n200_deg6_vs_n7": (
        "cost per UGV-step, N = 200 degree-6 <= 2x N = 7 (every B measured)",
        2.0,
        "<=",
    ),
}


# ---------------------------------------------------------------------- the benchmark
def _row(name: str, batch: int, m: dict[str, float], agents: int = AGENTS) -> dict[str, Any]:
    """A throughput row from a measurement whose call advances ``batch`` environments."""
    s_env = m["s_per_call"] / batch
    return {
        "name": name,
        "n_envs": batch,
        "env_steps_per_s": 1.0 / s_env,
        "agent_steps_per_s": agents / s_env,
        "us_per_env_step": 1e6 * s_env,
        "peak_mib": m["peak_bytes"] / MIB,
        "mib_per_env": m["peak_bytes"] / MIB / batch,
        "steps_per_repeat": m["steps_per_repeat"],
        "repeats": m["repeats"],
        "spread_env_steps_per_s": [batch / m["s_per_call_max"], batch / m["s_per_call_min"]],
    }


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def run_throughput(s: Settings, results: dict[str, Any], log: Callable[[str], None]) -> None:
    rows: list[dict[str, Any]] = []
    notes: list[str] = results["notes"]
    # MPE2
    try:
        import mpe2

        results["mpe2_version"] = getattr(mpe2, "__version__", None)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = measure(build_mpe2, s)
        row = _row("MPE2 simple_spread_v3 (N=11, parallel, continuous)", 1, m)
        rows.append(row)
        results["mpe2_steps_per_s"] = row["env_steps_per_s"]
        log(f"  mpe2: {row['env_steps_per_s']:.4g} env steps/s")
    except ImportError as exc:
        results["mpe2_steps_per_s"] = None
        results["mpe2_version"] = None
        notes.append(
            f"MPE2 is not importable ({exc}); its baseline is skipped and the ratios are n/a "
            "(install it with: pip install -c constraints.txt -e '.[bench]')"
        )
        log("  mpe2: not installed, skipped")
    mpe2_rate = results["mpe2_steps_per_s"]
    # ParallelEnv
    m = measure(build_parallel, s)
    row = _row("ReconParallelEnv (paper, 11 learners, zero actions)", 1, m)
    rows.append(row)
    results["parallel_env_steps_per_s"] = row["env_steps_per_s"]
    results["parallel_env_vs_mpe2"] = _ratio(row["env_steps_per_s"], mpe2_rate)
    log(f"  parallel env: {row['env_steps_per_s']:.4g} env steps/s")
    # Batched core (closed loop) and the SB3 VecEnv at the same B
    cfg = timed_config()
    batched: dict[int, dict[str, Any]] = {}
    for batch in s.batch_sizes:
        m = measure(lambda b=batch: build_batched(cfg, b), s)
        row = _row(f"BatchedTeam, reference controllers, B={batch}", batch, m)
        rows.append(row)
        batched[batch] = row
        results[f"batched_env_steps_per_s_{batch}"] = row["env_steps_per_s"]
        log(f"  batched B={batch}: {row['env_steps_per_s']:.4g} env steps/s")
    try:
        import stable_baselines3  # noqa: F401

        have_sb3 = True
    except ImportError as exc:
        have_sb3 = False
        notes.append(f"stable-baselines3 is not importable ({exc}); the VecEnv rows are skipped")
    vec_ratios: dict[str, float | None] = {}
    for batch in s.batch_sizes if have_sb3 else ():
        m = measure(lambda b=batch: build_vec(cfg, b), s)
        row = _row(f"SB3 VecEnv (uav, n_envs={batch}, {4 * batch} slots)", batch, m)
        row["cost_vs_batched"] = row["us_per_env_step"] / batched[batch]["us_per_env_step"]
        rows.append(row)
        results[f"vec_env_steps_per_s_{batch}"] = row["env_steps_per_s"]
        results[f"vec_env_slot_steps_per_s_{batch}"] = 4 * row["env_steps_per_s"]
        vec_ratios[str(batch)] = row["cost_vs_batched"]
        log(f"  vec env B={batch}: {row['env_steps_per_s']:.4g} env steps/s")
    top = max(s.batch_sizes)
    results["vec_env_n_envs"] = top
    results["vec_env_steps_per_s"] = results.get(f"vec_env_steps_per_s_{top}") if have_sb3 else None
    results["vec_env_cost_vs_batched"] = vec_ratios
    for batch in (1, 256, 4096):
        results.setdefault(f"batched_env_steps_per_s_{batch}", None)
    for row in rows:
        row["vs_mpe2"] = _ratio(row["env_steps_per_s"], mpe2_rate)
    results["throughput"] = rows


def evaluate_targets(results: dict[str, Any]) -> dict[str, Any]:
    top = str(results["vec_env_n_envs"])
    scaling = results["scaling_deg6_cost_per_ugv_step_vs_n7"].get("200")
    values = {
        "parallel_env_vs_mpe2": results["parallel_env_vs_mpe2"],
        "batched_env_steps_per_s_4096": results["batched_env_steps_per_s_4096"],
        "vec_env_cost_vs_batched": results["vec_env_cost_vs_batched"].get(top),
        "scaling_n200_deg6_vs_n7": max(scaling.values()) if scaling else None,
    }
    out = {}
    for key, (text, threshold, op) in TARGETS.items():
        v = values[key]
        met = None if v is None else (v >= threshold if op == ">=" else v <= threshold)
        out[key] = {"target": text, "value": v, "threshold": threshold, "op": op, "met": met}
    out["vec_env_cost_vs_batched"]["n_envs"] = int(top)
    return out


# ---------------------------------------------------------------------- printing
def format_throughput_table(results: dict[str, Any]) -> list[str]:
    """The lines of the throughput table (one row per measurement)."""
    lines = [
        "| measurement | envs | env steps/s | agent steps/s | us per env step | vs MPE2 "
        "| cost vs core | peak MiB | MiB per env |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["throughput"]:
        lines.append(
            f"| {r['name']} | {r['n_envs']} | {_fmt(r['env_steps_per_s'])} "
            f"| {_fmt(r['agent_steps_per_s'])} | {_fmt(r['us_per_env_step'])} "
            f"| {_fmt(r['vs_mpe2'], '.2f')} | {_fmt(r.get('cost_vs_batched'), '.2f')} "
            f"| {_fmt(r['peak_mib'])} | {_fmt(r['mib_per_env'], '.3g')} |"
        )
    return lines


def format_targets_table(results: dict[str, Any]) -> list[str]:
    """The lines of the targets table (target, measured, met)."""
    lines = ["| target | measured | met |", "|---|---|---|"]
    for t in results["targets"].values():
        met = {True: "yes", False: "**no**", None: "n/a"}[t["met"]]
        lines.append(f"| {t['target']} | {_fmt(t['value'])} | {met} |")
    return lines


def format_report(results: dict[str, Any]) -> str:
    mach = results["machine"]
    lines = [
        f"Machine: {mach['cpu_model']} ({mach['cpu_count']} CPUs), Python {mach['python']}, "
        f"numpy {mach['numpy']}; mode: {results['mode']}; "
        f"{results['settings']['repeats']} repeats (median)",
        "",
    ]
    lines += format_throughput_table(results)
    lines.append("")
    lines += format_targets_table(results)
    lines.append("")
    lines += format_scaling(results)
    lines += format_team_scaling(results)
    for note in results["notes"]:
        lines.append(f"Note: {note}")
    lines.append(f"Peak RSS of the process: {_fmt(results['peak_rss_mib'], '.0f')} MiB")
    return "\n".join(lines)


# ---------------------------------------------------------------------- entry point
def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _write_json(results: dict[str, Any], path: str | None) -> dict[str, Any]:
    """Write ``results`` as JSON to ``path`` (None: nothing); returns them."""
    if path:
        with open(path, "w") as f:
            json.dump(results, f, indent=2, allow_nan=False)
            f.write("\n")
    return results


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a few seconds: tiny counts, B <= 256")
    p.add_argument("--json", metavar="PATH", help="write all results as JSON to PATH")
    p.add_argument("--repeats", type=int, help="repeats per measurement (median reported)")
    p.add_argument("--repeat-seconds", type=float, help="target wall time of one repeat [s]")
    p.add_argument(
        "--memory-limit-gib", type=float, help="skip scaling cells above this estimate [GiB]"
    )
    p.add_argument("--no-scaling", action="store_true", help="skip the scaling table")
    p.add_argument("--no-team", action="store_true", help="skip the team-size table")
    p.add_argument(
        "--contention",
        action="store_true",
        help="only the contention table (B = 256, 4096: alone, two processes at once, SB3 PPO)",
    )
    p.add_argument(
        "--contention-seconds", type=float, default=CONTENTION_SECONDS, help="timed s per cell"
    )
    p.add_argument(
        "--no-fixed", action="store_true", help="contention: skip the 'before' (fixed) cells"
    )
    p.add_argument(
        "--contention-batches",
        type=lambda v: tuple(int(x) for x in v.split(",")),
        default=CONTENTION_BATCHES,
        help="contention: batch sizes, comma-separated (default 256,4096)",
    )
    p.add_argument("--no-ppo", action="store_true", help="contention: skip the SB3 PPO cells")
    p.add_argument(
        "--contention-rounds",
        type=int,
        default=CONTENTION_ROUNDS,
        help="contention: rounds of every cell, interleaved (medians reported; default 3)",
    )
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--worker"]:
        worker_main(argv[1:])
        return {}
    args = parse_args(argv)
    if args.contention:
        return contention_main(args)
    s = QUICK if args.quick else FULL
    overrides = {
        "repeats": args.repeats,
        "repeat_seconds": args.repeat_seconds,
        "memory_limit_gib": args.memory_limit_gib,
    }
    s = Settings(**{**asdict(s), **{k: v for k, v in overrides.items() if v is not None}})
    if s.repeats < 1 or s.repeat_seconds <= 0 or s.memory_limit_gib <= 0:
        raise SystemExit("--repeats must be >= 1, --repeat-seconds and --memory-limit-gib > 0")
    s = Settings(**{**asdict(s), "min_repeats": min(s.min_repeats, s.repeats)})
    t0 = time.perf_counter()
    results: dict[str, Any] = {
        "mode": "quick" if args.quick else "full",
        "settings": asdict(s),
        "machine": machine_info(),
        "notes": [],
    }

    log("warm-up (loading the compiled kernels)")
    warm_up()
    log("throughput:")
    run_throughput(s, results, log)
    if args.no_scaling:
        results["scaling"], results["scaling_deg6_cost_per_ugv_step_vs_n7"] = [], {}
    else:
        log("scaling:")
        run_scaling(s, results, log)
    if args.no_team:
        results["team_scaling"], results["team_scaling_fit"] = [], {}
    else:
        log("team size:")
        run_team_scaling(s, results, log)
    results["targets"] = evaluate_targets(results)
    results["peak_rss_mib"] = peak_rss_mib()
    results["wall_s"] = time.perf_counter() - t0
    print(format_report(results))
    print(f"Total wall time: {results['wall_s']:.1f} s")
    return _write_json(results, args.json)


def contention_main(args: argparse.Namespace) -> dict[str, Any]:
    if args.contention_rounds < 1 or args.contention_seconds <= 0:
        raise SystemExit("--contention-rounds must be >= 1 and --contention-seconds > 0")
    t0 = time.perf_counter()
    results: dict[str, Any] = {"mode": "contention", "machine": machine_info()}
    results["load_before"] = list(os.getloadavg())
    log("contention (each cell in fresh processes):")
    results["contention"] = run_contention(
        args.contention_seconds,
        CONTENTION_WARMUP_SECONDS,
        log,
        fixed=not args.no_fixed,
        batches=args.contention_batches,
        ppo=not args.no_ppo,
        rounds=args.contention_rounds,
    )
    results["load_after"] = list(os.getloadavg())
    results["wall_s"] = time.perf_counter() - t0
    mach = results["machine"]
    print(f"Machine: {mach['cpu_model']} ({mach['cpu_count']} CPUs), Python {mach['python']}")
    loads = [", ".join(f"{x:.2f}" for x in results[k]) for k in ("load_before", "load_after")]
    print("Load average (1, 5, 15 min) before / after: " + " / ".join(loads))
    print()
    print(format_contention(results["contention"]))
    print(f"Total wall time: {results['wall_s']:.1f} s")
    return _write_json(results, args.json)


if __name__ == "__main__":
    main()
