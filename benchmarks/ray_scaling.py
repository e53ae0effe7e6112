"""RLlib on the batched core, scaled over Ray nodes: agent-steps/s against the number of
collectors (env runners), and the parallel efficiency.

    python benchmarks/ray_scaling.py [--nodes 1 2 4] [--rounds 3] [--json FILE]

For each count n a local multi-node Ray cluster (``ray.cluster_utils.Cluster``: n nodes of
one CPU each, separate raylet processes on this machine) runs ``training.rllib_train``'s
PPO with n env runners (:class:`recon_env.envs.rllib_runner.ReconEnvRunner`, one CPU each, so one
per node), each stepping ``--envs`` environments of the team task (both groups, the
``training/configs/ugv_uav_mappo_team.json`` task) for ``--steps`` steps per batch. Measured
after one warm-up iteration:

- ``collect_agent_steps_per_s``: the runners sampling in parallel (one batch each per round,
  RLlib's ``foreach_env_runner(sample)``), ``--rounds`` rounds;
- ``train_agent_steps_per_s``: whole PPO iterations (collection, the learner's update in the
  driver, the weight broadcast), ``--rounds`` iterations;
- ``collect_efficiency``: ``collect(n) / (n collect(1))``, and the same for ``train``.

The learner is one process whatever n: the update does not scale with the collectors (its
share is ``update_s``). The machine's load average is recorded before and after: on a
machine with fewer free cores than nodes the efficiency measures the contention, not Ray.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def measure(nodes: int, envs: int, steps: int, rounds: int) -> dict[str, Any]:
    """One cluster of ``nodes`` one-CPU nodes with as many env runners; see the module doc."""
    import ray
    from ray.cluster_utils import Cluster

    from training.marl_config import set_threads
    from training.rllib_train import (
        RLlibTrainConfig,
        analytic_statistics,
        build_algo_config,
        env_config,
    )

    cfg = RLlibTrainConfig(
        set=(f"n_envs={envs}", f"rollout_steps={steps}"),
        num_env_runners=nodes,
        envs_per_runner=envs,
    )
    tc = cfg.task()
    set_threads(tc)  # the learner's torch threads, as training.rllib_train sets them
    stats = analytic_statistics(tc, 20)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    for _ in range(nodes - 1):
        cluster.add_node(num_cpus=1)
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    ray.init(
        address=cluster.address, log_to_driver=False, runtime_env={"env_vars": {"PYTHONPATH": path}}
    )
    try:
        algo = build_algo_config(cfg, tc, env_config(tc, stats)).build_algo()
        group = algo.env_runner_group
        where = group.foreach_env_runner(
            lambda w: (os.getpid(), ray.get_runtime_context().get_node_id()),
            local_env_runner=False,
        )
        algo.train()  # warm-up: every runner has compiled and sampled once
        per_batch = envs * steps * tc.agent_steps_per_frame()
        t0 = time.perf_counter()
        for _ in range(rounds):
            group.foreach_env_runner(lambda w: len(w.sample()), local_env_runner=False)
        collect = time.perf_counter() - t0
        update = {"s": 0.0}
        orig = algo.learner_group.update

        def timed(*args: Any, **kwargs: Any) -> Any:
            t = time.perf_counter()
            try:
                return orig(*args, **kwargs)
            finally:
                update["s"] += time.perf_counter() - t

        algo.learner_group.update = timed
        t1 = time.perf_counter()
        for _ in range(rounds):
            algo.train()
        train = time.perf_counter() - t1
        algo.stop()
    finally:
        ray.shutdown()
        cluster.shutdown()
    total = per_batch * nodes * rounds
    return {
        "nodes": nodes,
        "env_runners": nodes,
        "distinct_nodes_used": len({node for _, node in where}),
        "agent_steps_per_round": per_batch * nodes,
        "collect_agent_steps_per_s": round(total / collect, 1),
        "train_agent_steps_per_s": round(total / train, 1),
        "update_s": round(update["s"], 3),
        "train_s": round(train, 3),
        "collect_s": round(collect, 3),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--nodes", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--envs", type=int, default=64, help="environments per runner")
    p.add_argument("--steps", type=int, default=64, help="steps per batch")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--json", help="write the result here")
    args = p.parse_args(argv)
    bad = [n for n in args.nodes if n < 1] + [
        x for x in (args.envs, args.steps, args.rounds) if x < 1
    ]
    if bad:
        print(
            f"ray_scaling: --nodes, --envs, --steps and --rounds must be >= 1, got {bad[0]}",
            file=sys.stderr,
        )
        return 2
    result: dict[str, Any] = {
        "task": "training/configs/ugv_uav_mappo_team.json (both groups, 11 agents)",
        "envs_per_runner": args.envs,
        "steps_per_batch": args.steps,
        "rounds": args.rounds,
        "cpu_count": os.cpu_count(),
        "load_average_before": list(os.getloadavg()),
        "rows": [],
    }
    for n in args.nodes:
        row = measure(n, args.envs, args.steps, args.rounds)
        result["rows"].append(row)
        print(json.dumps(row), flush=True)
    base = next((r for r in result["rows"] if r["nodes"] == 1), None)
    for r in result["rows"]:
        for key in ("collect", "train"):
            v = r[f"{key}_agent_steps_per_s"]
            b = base[f"{key}_agent_steps_per_s"] if base else None
            r[f"{key}_efficiency"] = round(v / (r["nodes"] * b), 3) if b else None
    result["load_average_after"] = list(os.getloadavg())
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
