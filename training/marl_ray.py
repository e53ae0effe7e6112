"""``training.marl`` with its collection spread over Ray actors, the update in the learner.

    python -m training.marl_ray --config training/configs/uav_mappo_fast.json \\
        --collectors 4 --out runs/uav_mappo_ray
    python -m training.marl_ray --ray-address auto --collectors 32 --config ... --out ...

Each collector is a Ray actor (one CPU) holding a :class:`training.marl.Trainer` of its own,
the batch ``seed_offset = i`` of the configuration (``n_envs`` environments, seeds
``seed * 100003 + i * n_envs + b``); per iteration the learner (this process, another
``Trainer``) sends the policies' weights and observation statistics, every collector runs
``Trainer.collect`` (``rollout_steps`` steps), and the learner joins the batches along the
environment axis, updates its observation statistics with them in collector order, and runs
``Trainer.batch`` (GAE) and ``Trainer.update`` (PPO epochs) per group: the functions of
``training.marl``, one iteration of ``collectors x n_envs x rollout_steps`` frames.

A collector that dies (its process killed, its node lost) is restarted by Ray
(``max_restarts=-1``) and its batch asked again: every iteration trains on one batch of every
collector, counted (``batches`` in each ``progress.jsonl`` line). Written to ``--out``:
``config.json``, ``progress.jsonl`` (frames, wall time, the PPO statistics per group),
``policy_{group}`` (policy files) and ``evaluation.json`` (the learned policies and the
analytic controllers on the held-out seeds).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


class Collector:
    """A collector's state: a ``training.marl.Trainer`` for batch ``index``."""

    def __init__(self, config: dict[str, Any], index: int) -> None:
        from training.marl import Trainer
        from training.marl_config import MarlConfig

        self.index = index
        self.trainer = Trainer(MarlConfig.from_dict(config), seed_offset=index)
        self.batches = 0

    def collect(self, weights: dict[str, Any]) -> dict[str, Any]:
        """``rollout_steps`` steps with the learner's ``weights`` ({group: (policy state,
        obs statistics)}); returns ``Trainer.collect``'s arrays, the batch id and the pid."""
        import torch

        for g, (policy, rms) in weights.items():
            lr = self.trainer.learners[g]
            lr.policy_net.load_state_dict({k: torch.as_tensor(v) for k, v in policy.items()})
            lr.obs_rms[0].load_state_dict(rms)  # one run per collector (seeds = 1)
        data = self.trainer.collect()
        data["batch"] = f"{self.index}:{os.getpid()}:{self.batches}"
        self.batches += 1
        return data

    def pid(self) -> int:
        return os.getpid()


def join(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The collectors' ``Trainer.collect`` arrays as one batch: (K, T, B, ...) arrays (K = 1)
    joined along B in collector order."""
    out: dict[str, Any] = {"groups": {}}
    for key in ("state", "next_state", "terminated", "truncated"):
        out[key] = np.concatenate([p[key] for p in parts], axis=2)
    for g in parts[0]["groups"]:
        out["groups"][g] = {
            k: np.concatenate([p["groups"][g][k] for p in parts], axis=2)
            for k in parts[0]["groups"][g]
        }
    out["mean_reward"] = float(np.mean([p["mean_reward"] for p in parts]))
    return out


def weights_of(trainer: Any) -> dict[str, Any]:
    return {
        g: (
            {k: v.detach().numpy().copy() for k, v in lr.policy_net.state_dict().items()},
            lr.obs_rms[0].state_dict(),
        )
        for g, lr in trainer.learners.items()
    }


def train(
    tc: Any,
    out: Path,
    collectors: int,
    address: str | None = None,
    on_iteration: Any = None,
) -> dict[str, Any]:
    """Train ``tc`` with ``collectors`` Ray actors collecting; returns the final record."""
    import ray
    from ray.exceptions import RayActorError

    from training.marl import Trainer, evaluate, load_policies, mean_metrics

    out.mkdir(parents=True, exist_ok=True)
    started = not ray.is_initialized()
    if started:
        path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
        env = {"RECON_ENV_NUM_THREADS": str(tc.numba_threads or 1)}
        if address:
            ray.init(address=address, log_to_driver=False, runtime_env={"env_vars": env})
        else:
            ray.init(
                address="local",  # a new instance, not another job's cluster on this machine
                include_dashboard=False,
                log_to_driver=False,
                runtime_env={"env_vars": {**env, "PYTHONPATH": path}},
            )
    try:
        learner = Trainer(tc)  # the update (its own environment is not stepped)
        remote = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=0)(Collector)
        actors = [remote.remote(tc.to_dict(), i) for i in range(collectors)]
        (out / "config.json").write_text(tc.to_text())
        t0 = time.perf_counter()
        record: dict[str, Any] = {}
        with (out / "progress.jsonl").open("a") as log:
            while learner.frames < tc.total_frames:
                weights = ray.put(weights_of(learner))
                parts: list[dict[str, Any] | None] = [None] * collectors
                pending = {i: actors[i].collect.remote(weights) for i in range(collectors)}
                while pending:
                    for i, ref in list(pending.items()):
                        try:
                            parts[i] = ray.get(ref)
                            del pending[i]
                        except RayActorError:  # restarted by Ray: ask for its batch again
                            time.sleep(1.0)
                            pending[i] = actors[i].collect.remote(weights)
                data = join(parts)  # type: ignore[arg-type]
                row: dict[str, Any] = {"iteration": learner.iteration}
                for g, lr in learner.learners.items():
                    if tc.normalize_obs:
                        for p in parts:
                            lr.update_obs_stats(p["groups"][g]["raw_obs"])
                    stats = learner.update(g, learner.batch(g, data))
                    # the update's statistics per run, (K,) with K = 1
                    row.update({f"{g}/{k}": float(np.ravel(v)[0]) for k, v in stats.items()})
                learner.frames += data["terminated"].size
                learner.iteration += 1
                row.update(
                    frames=learner.frames,
                    wall_s=round(time.perf_counter() - t0, 3),
                    batches=[p["batch"] for p in parts],  # type: ignore[index]
                )
                log.write(json.dumps(row) + "\n")
                log.flush()
                record = row
                if on_iteration is not None:
                    on_iteration(actors, row)
        paths = learner.save_policies(out, {"frames": learner.frames})
        record["learned"] = mean_metrics(evaluate(load_policies(paths, tc), tc), tc.groups)
        record["analytic"] = mean_metrics(evaluate({}, tc), tc.groups)
        (out / "evaluation.json").write_text(json.dumps(record, indent=2) + "\n")
        return record
    finally:
        if started:
            ray.shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    from training.marl_config import MarlConfig
    from training.sb3_config import apply_set, read_json

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", required=True, help="a training.marl JSON")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    p.add_argument("--collectors", type=int, default=2)
    p.add_argument("--ray-address", default=None)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    try:
        if args.collectors < 1:
            raise ValueError(f"--collectors: an integer >= 1, got {args.collectors}")
        fields = read_json(args.config, "--config")
        apply_set(fields, args.set)
        tc = MarlConfig.from_dict(fields)
        if tc.conditions is not None:
            raise ValueError("--config: conditions (per-episode draws) are not supported here")
        if tc.seeds != 1:
            raise ValueError(f"--config: seeds must be 1 here (one run, its batches collected "
                             f"by the actors), got {tc.seeds}")  # fmt: skip
        if (Path(args.out) / "progress.jsonl").exists():
            raise ValueError(f"--out {args.out}: holds a run already (progress.jsonl)")
    except (ValueError, TypeError, OSError) as exc:
        print(f"training.marl_ray: {exc}", file=sys.stderr)
        return 2
    train(tc, Path(args.out), args.collectors, args.ray_address)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
