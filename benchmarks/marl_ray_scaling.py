"""``training.marl_ray`` scaled over Ray nodes: frames and time to on-orbit against the number of
collectors, the collection and iteration rates, and the parallel efficiency.

    python benchmarks/marl_ray_scaling.py [--nodes 1 2 4] [--seeds 0 1 2] \\
        [--config training/configs/uav_mappo_fast.json] [--set FIELD=VALUE ...] [--json FILE]

For every seed and every count c (seed-major, so an interrupted benchmark has every count of
its first seeds), a local multi-node Ray cluster (``ray.cluster_utils.Cluster``: c nodes of one
CPU each, separate raylet processes on this machine) runs ``training.marl_ray`` in its
``split`` mode with c collectors (one CPU each, so one per node; the learner is this process,
outside the cluster's CPUs) on the configuration (by default the fast UAV run, stopping at
on-orbit >= 0.95 on its 20 held-out evaluation seeds). Per run:

- ``frames_to_target`` and ``time_to_target_s`` (training wall time at the first evaluation
  at the target, evaluations excluded, as ``training.marl``'s ``train_info``; None: not
  reached within ``total_frames``);
- ``agent_steps_per_s``: whole iterations (the collectors stepping, the weights and noise
  sent, the batches joined, GAE and the PPO epochs in the learner);
  ``collect_agent_steps_per_s``: the collection alone (the learner's wait for the
  collectors, ``collectors.jsonl``'s ``collect_s``); ``update_share``: the learner's GAE and
  PPO time over the training wall time;
- ``policy_sha256``: the learned policy's weights file, the same for every c of a seed when the
  split mode is what ``training.marl`` alone learns (``same_policy_as_1`` in the summary);
- the load average before and after the run.

Per count: the median and range over the seeds of each, and the parallel efficiency
``time_to_target(1) / (c time_to_target(c))`` (of the medians) with the throughput ratio
``agent_steps_per_s(c) / agent_steps_per_s(1)``. The JSON is written after every run
(``complete`` false until the last). On a machine with fewer free cores than nodes + 1 (the
learner) the efficiency measures that contention, not Ray.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
for _p in (str(ROOT), str(ROOT / "benchmarks")):
    if _p not in sys.path:
        sys.path.insert(0, _p)

DEFAULT_CONFIG = "training/configs/uav_mappo_fast.json"


def run_once(tc: Any, nodes: int, out: Path) -> dict[str, Any]:
    """One ``training.marl_ray`` run on a fresh cluster of ``nodes`` one-CPU nodes."""
    import ray
    from ray.cluster_utils import Cluster

    from training import marl_ray

    where: set[str] = set()

    def on_iteration(actors: list[Any], row: dict[str, Any]) -> None:
        if row["iteration"] == 0:
            where.update(ray.get([a.node.remote() for a in actors]))

    load_before = [round(x, 2) for x in os.getloadavg()]
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        for _ in range(nodes - 1):
            cluster.add_node(num_cpus=1)
        ray.init(address=cluster.address, log_to_driver=False, runtime_env=marl_ray.runtime_env(tc))
        try:
            info = marl_ray.train(tc, out, nodes, on_iteration=on_iteration)
        finally:
            ray.shutdown()
    finally:
        cluster.shutdown()
    per_frame = tc.agent_steps_per_frame()
    lines = (out / "collectors.jsonl").read_text().splitlines()
    collect_s = sum(json.loads(x)["collect_s"] for x in lines)
    split = info["time_split_s"]
    update_s = split["advantage"] + split["update"]
    wall = info["wall_time_s"]
    reached = info["time_to_target_s"] is not None
    last = info["evaluations"][-1] if info["evaluations"] else {"learned": {}}
    digest = hashlib.sha256()  # the policies' weights and observation statistics
    for g in tc.groups:
        digest.update((out / f"policy_{g}" / "weights.safetensors").read_bytes())
        meta = json.loads((out / f"policy_{g}" / "policy.json").read_text())
        digest.update(json.dumps(meta.get("obs_norm"), sort_keys=True).encode())
    return {
        "collectors": nodes,
        "nodes": nodes,
        "seed": tc.seed,
        "distinct_nodes_used": len(where),
        "reached": reached,
        "frames_to_target": info["frames"] if reached else None,
        "time_to_target_s": info["time_to_target_s"],
        "frames": info["frames"],
        "iterations": len(lines),
        "wall_time_s": wall,
        "eval_time_s": info["eval_time_s"],
        "agent_steps_per_s": info["agent_steps_per_s"],
        "collect_s": round(collect_s, 3),
        "collect_agent_steps_per_s": round(info["frames"] * per_frame / max(collect_s, 1e-9), 1),
        "update_s": round(update_s, 3),
        "update_share": round(update_s / max(wall, 1e-9), 3),
        "on_orbit": last["learned"].get("uav_on_orbit_fraction"),
        "policy_sha256": digest.hexdigest(),
        "load_average_before": load_before,
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
    }


def _spread(values: list[Any]) -> dict[str, Any]:
    vals = [v for v in values if v is not None]
    if not vals:
        return {"median": None, "min": None, "max": None}
    return {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}


def summarize(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per collector count: the median and range of the runs' figures, the parallel efficiency
    ``ttt(1) / (c ttt(c))`` of the median times to target, the throughput ratio and whether
    every seed's policy is the one learned with one collector (None: nothing to compare)."""
    counts = sorted({r["collectors"] for r in runs})
    keys = (
        "frames_to_target",
        "time_to_target_s",
        "agent_steps_per_s",
        "collect_agent_steps_per_s",
        "update_share",
    )
    rows = []
    for c in counts:
        mine = [r for r in runs if r["collectors"] == c]
        row: dict[str, Any] = {
            "collectors": c,
            "seeds": [r["seed"] for r in mine],
            "reached": sum(bool(r["reached"]) for r in mine),
        }
        row.update({k: _spread([r[k] for r in mine]) for k in keys})
        rows.append(row)
    base = next((r for r in rows if r["collectors"] == 1), None)
    one = {r["seed"]: r["policy_sha256"] for r in runs if r["collectors"] == 1}
    for row in rows:
        c = row["collectors"]
        t1 = base["time_to_target_s"]["median"] if base else None
        tc = row["time_to_target_s"]["median"]
        row["efficiency"] = round(t1 / (c * tc), 3) if t1 and tc else None
        r1 = base["agent_steps_per_s"]["median"] if base else None
        rc = row["agent_steps_per_s"]["median"]
        row["throughput_ratio"] = round(rc / r1, 3) if r1 and rc else None
        pairs = [
            (one[r["seed"]], r["policy_sha256"])
            for r in runs
            if r["collectors"] == c and r["seed"] in one
        ]
        row["same_policy_as_1"] = all(a == b for a, b in pairs) if pairs else None
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    from _measure import machine_info

    from training.marl_config import MarlConfig
    from training.sb3_config import apply_set, read_json

    rest = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--nodes", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--config", default=str(ROOT / DEFAULT_CONFIG))
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    p.add_argument("--json", help="write the result here (after every run)")
    p.add_argument("--runs-dir", help="keep the run folders here (default: a temporary folder)")
    args = p.parse_args(rest)
    try:
        bad = [n for n in args.nodes if n < 1] + [s for s in args.seeds if s < 0]
        if bad:
            raise ValueError(f"--nodes must be >= 1 and --seeds >= 0, got {bad[0]}")
        if len(set(args.nodes)) != len(args.nodes) or len(set(args.seeds)) != len(args.seeds):
            raise ValueError("--nodes and --seeds: each value once")
        fields = read_json(args.config, "--config")
        apply_set(fields, args.set)
        base = MarlConfig.from_dict(fields)
        if base.seeds != 1 or base.conditions is not None:
            raise ValueError("--config: one run (seeds = 1) without conditions")
        for n in args.nodes:
            from training.marl_ray import env_slices

            env_slices(base.n_envs, n)
        if args.json is not None and not Path(args.json).parent.is_dir():
            raise ValueError(f"--json {args.json}: its folder does not exist")
        if args.runs_dir is not None and Path(args.runs_dir).exists():
            raise ValueError(f"--runs-dir {args.runs_dir}: exists already")
    except (ValueError, TypeError, OSError) as exc:
        print(f"marl_ray_scaling: {exc}", file=sys.stderr)
        return 2
    result: dict[str, Any] = {
        "command": " ".join(["python", "benchmarks/marl_ray_scaling.py", *rest]),
        "config": os.path.relpath(args.config, ROOT),
        "set": list(args.set),
        "target_on_orbit": base.stop_at_on_orbit,
        "eval_seeds": len(base.eval_seeds),
        "total_frames": base.total_frames,
        "frames_per_iteration": base.n_envs * base.rollout_steps,
        "nodes": list(args.nodes),
        "seeds": list(args.seeds),
        "machine": machine_info(),
        "learner": "the driver process, outside the cluster's CPUs",
        "runs": [],
        "summary": [],
        "complete": False,
    }

    def write() -> None:
        result["summary"] = summarize(result["runs"])
        result["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
        if args.json:
            tmp = Path(args.json + ".tmp")
            tmp.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n")
            tmp.replace(args.json)

    with tempfile.TemporaryDirectory(prefix="marl_ray_scaling_") as tmp:
        runs = Path(args.runs_dir) if args.runs_dir else Path(tmp)
        for seed in args.seeds:
            for n in args.nodes:
                tc = base.replace(seed=seed)
                run = run_once(tc, n, runs / f"c{n}_seed{seed}")
                result["runs"].append(run)
                print(json.dumps(run), flush=True)
                write()
    result["complete"] = True
    write()
    print(json.dumps(result["summary"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
