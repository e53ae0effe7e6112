"""``training.marl`` with its collection spread over Ray actors, the update in the learner.

    python -m training.marl_ray --config training/configs/uav_mappo_fast.json \\
        --collectors 4 --out runs/uav_mappo_ray
    python -m training.marl_ray --ray-address auto --collectors 32 --config ... --out ...
    python -m training.marl_ray --mode replicate --collectors 4 --config ... --out ...

Each collector is a Ray actor (one CPU) holding a :class:`training.marl.Trainer` of its own;
the learner is this process (another ``Trainer``, whose environments are not stepped). Per
iteration the learner sends the policies' weights and observation statistics, every collector
runs ``Trainer.collect`` (``rollout_steps`` steps), and the learner joins the batches along
the environment axis and runs ``Trainer.batch`` (GAE) and ``Trainer.update`` (PPO epochs) per
group: the functions of ``training.marl``. Two modes:

- ``split`` (the default): the configuration's batch of ``n_envs`` environments is split
  across the collectors, collector i stepping environments ``[i n / c, (i + 1) n / c)`` of it,
  each seeded as ``training.marl`` alone seeds environment b (``seed * 100003 + b``, the
  ``first_env`` of ``Trainer``), with the slice of the action noise the learner draws from the
  run's generator (``Trainer.action_noise``). One iteration is the ``n_envs x rollout_steps``
  frames of ``training.marl``, the learner merges the observation statistics of the joined
  batch as ``Trainer.collect`` does and its update sees the same batch in the same order, so
  a run with any number of collectors equals ``python -m training.marl`` with the same
  configuration bit for bit: parameters, ``progress.csv`` (but its wall times),
  evaluations, stop at ``stop_at_on_orbit`` (``tests/test_ray_scaling.py``). The learner is a
  ``Trainer`` whose ``collect`` asks the collectors, run by ``training.marl.train``: ``--out``
  receives what ``training.marl`` writes (``config.json``, ``progress.csv``,
  ``evaluations.csv``, ``checkpoints/last.pt``, ``policy_{group}``, ``evaluation.json``,
  ``train_info.json``; its ``time_split_s`` environment, hooks and rollout-inference times
  are those of the collectors summed) and ``collectors.jsonl`` (per iteration the batch ids,
  the learner's wait for the collectors, ``collect_s``, and each collector's own time).
  Collectors are a speed knob here: they change the wall time, never what is learned.
- ``replicate``: every collector steps a whole batch of its own (``seed_offset = i``:
  ``n_envs`` environments, seeds ``seed * 100003 + i * n_envs + b``), so an iteration is
  ``collectors x n_envs x rollout_steps`` frames and more collectors mean a larger batch per
  update (another learning curve); the learner updates its observation statistics with the
  batches in collector order; collector i draws its action noise from a generator of its
  own (seeded from ``(seed, i)``). ``--out`` receives ``config.json``, ``progress.jsonl``
  (frames, wall time, the PPO statistics per group, the batch ids), ``policy_{group}`` and
  ``evaluation.json``.

A collector that dies (its process killed, its node lost) is restarted by Ray
(``max_restarts=-1``) and its batch asked again: every iteration trains on one batch of every
collector, counted (the ``batches`` ids: collector, process, number). A restarted collector
builds its environments anew from their seeds (new episodes), so from then on a ``split`` run
no longer equals ``training.marl`` alone; it goes on reproducibly from the restart.

Ray: with ``--ray-address`` (or a Ray instance already initialized by the caller) the
collectors need as many CPUs in that cluster (more are refused with one line, status 2:
they would wait forever); without, a local instance with one CPU per collector is started
(at least the machine's CPU count; collectors beyond the cores share them).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from training.marl import Trainer

ROOT = Path(__file__).resolve().parent.parent
MODES = ("split", "replicate")


class CapacityError(ValueError):
    """The Ray cluster has fewer CPUs than the collectors ask for (they would wait forever)."""


def env_slices(n_envs: int, collectors: int) -> list[tuple[int, int]]:
    """Collector i's environments ``[i n / c, (i + 1) n / c)`` of the batch (``split``)."""
    if collectors < 1 or collectors > n_envs:
        raise ValueError(
            f"--collectors: split mode gives each collector a slice of the n_envs = {n_envs} "
            f"environments, so 1 <= collectors <= {n_envs}, got {collectors}"
        )
    return [(i * n_envs // collectors, (i + 1) * n_envs // collectors) for i in range(collectors)]


def runtime_env(tc: Any, local: bool = True) -> dict[str, Any]:
    """The workers' environment: the simulator's kernel threads and, on this machine
    (``local``), this checkout importable (a cluster's nodes have recon-env installed)."""
    env = {"RECON_ENV_NUM_THREADS": str(tc.numba_threads or 1)}
    if local:
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p
        )
    return {"env_vars": env}


class Collector:
    """A collector's state: a ``training.marl.Trainer`` for batch ``index`` (``replicate``,
    ``envs`` None) or for the environments ``envs = (lo, hi)`` of the batch (``split``)."""

    def __init__(
        self, config: dict[str, Any], index: int, envs: tuple[int, int] | None = None
    ) -> None:
        from training.marl_config import MarlConfig

        self.index = index
        if envs is None:
            import torch

            self.trainer = Trainer(MarlConfig.from_dict(config), seed_offset=index)
            tc = self.trainer.tc  # its own action noise: a generator of (seed, index)
            seed = int(np.random.SeedSequence((tc.seed, index)).generate_state(1)[0])
            self.trainer.generators = [torch.Generator().manual_seed(seed)]
        else:
            lo, hi = envs
            tc = MarlConfig.from_dict({**config, "n_envs": hi - lo})
            self.trainer = Trainer(tc, first_env=lo)
        self.batches = 0

    def collect(
        self, weights: dict[str, Any], noise: dict[str, np.ndarray] | None = None
    ) -> dict[str, Any]:
        """``rollout_steps`` steps with the learner's ``weights`` ({group: (policy state,
        obs statistics)}) and, if given, its action ``noise`` ({group: (1, T, n_envs n, A)});
        returns ``Trainer.collect``'s arrays, the batch id and this call's times."""
        import torch

        tr = self.trainer
        for g, (policy, rms) in weights.items():
            lr = tr.learners[g]
            lr.policy_net.load_state_dict({k: torch.as_tensor(v) for k, v in policy.items()})
            lr.obs_rms[0].load_state_dict(rms)  # one run per collector (seeds = 1)
            lr._norm = None  # normalize with the statistics just loaded
        before = {**tr.env_timings, "inference": tr.timings["inference"]}
        t0 = time.perf_counter()
        data = tr.collect(
            None if noise is None else {g: torch.from_numpy(a) for g, a in noise.items()}
        )
        after = {**tr.env_timings, "inference": tr.timings["inference"]}
        data["timings"] = {k: v - before.get(k, 0.0) for k, v in after.items()}
        data["timings"]["collect"] = time.perf_counter() - t0
        data["batch"] = f"{self.index}:{os.getpid()}:{self.batches}"
        self.batches += 1
        return data

    def pid(self) -> int:
        return os.getpid()

    def node(self) -> str:
        import ray

        return ray.get_runtime_context().get_node_id()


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
    sizes = [p["terminated"].shape[2] for p in parts]  # the mean over every environment
    means = [np.asarray(p["mean_reward"]) * b for p, b in zip(parts, sizes, strict=True)]
    out["mean_reward"] = sum(means) / sum(sizes)
    return out


def weights_of(trainer: Any) -> dict[str, Any]:
    return {
        g: (
            {k: v.detach().numpy().copy() for k, v in lr.policy_net.state_dict().items()},
            lr.obs_rms[0].state_dict(),
        )
        for g, lr in trainer.learners.items()
    }


def gather(actors: list[Any], args: Callable[[int], tuple[Any, ...]]) -> list[dict[str, Any]]:
    """One batch of every collector (``actors[i].collect(*args(i))``), in collector order; a
    collector whose process died (restarted by Ray) is asked again."""
    import ray
    from ray.exceptions import RayActorError

    parts: list[dict[str, Any] | None] = [None] * len(actors)
    pending = {i: actors[i].collect.remote(*args(i)) for i in range(len(actors))}
    while pending:
        for i, ref in list(pending.items()):
            try:
                parts[i] = ray.get(ref)
                del pending[i]
            except RayActorError:  # restarted by Ray: ask for its batch again
                time.sleep(1.0)
                pending[i] = actors[i].collect.remote(*args(i))
    return parts  # type: ignore[return-value]


class RayLearner(Trainer):
    """The learner of the ``split`` mode: a ``training.marl.Trainer`` whose :meth:`collect`
    draws the iteration's action noise from the run's generator (as ``Trainer.collect``
    does), has every collector step its slice of the batch with its slice of the noise, and
    returns the joined batch (the observation statistics and frames updated as
    ``Trainer.collect`` updates them). ``training.marl.train`` runs it."""

    def __init__(
        self,
        tc: Any,
        actors: list[Any],
        slices: list[tuple[int, int]],
        out: Path,
        on_iteration: Callable[[list[Any], dict[str, Any]], None] | None = None,
    ) -> None:
        super().__init__(tc)
        self.actors, self.slices, self.out = actors, slices, out
        self.on_iteration = on_iteration

    def collect(self, noise: dict[str, Any] | None = None) -> dict[str, Any]:
        import ray

        tc = self.tc
        noise = self.action_noise() if noise is None else noise
        weights = ray.put(weights_of(self))
        cuts = {  # collector i's agents: those of its environments, b n .. (b + 1) n
            i: {
                g: np.ascontiguousarray(noise[g][:, :, lo * n : hi * n].numpy())
                for g, n in ((g, self.n_agents[g]) for g in self.learners)
            }
            for i, (lo, hi) in enumerate(self.slices)
        }
        t0 = time.perf_counter()
        parts = gather(self.actors, lambda i: (weights, cuts[i]))
        wait = time.perf_counter() - t0
        data = join(parts)
        for g, lr in self.learners.items():  # the statistics of the whole batch, at once
            if tc.normalize_obs:
                lr.update_obs_stats(data["groups"][g]["raw_obs"])
        self.frames += tc.rollout_steps * tc.n_envs
        for p in parts:  # the collectors' time split, summed
            for k, v in p["timings"].items():
                if k == "inference":
                    self.timings["inference"] += v
                elif k != "collect":
                    self.env_timings[k] = self.env_timings.get(k, 0.0) + v
        row = {
            "iteration": self.iteration,
            "frames": self.frames,
            "batches": [p["batch"] for p in parts],
            "collect_s": round(wait, 4),
            "collector_s": [round(p["timings"]["collect"], 4) for p in parts],
        }
        with (self.out / "collectors.jsonl").open("a") as log:
            log.write(json.dumps(row) + "\n")
        if self.on_iteration is not None:
            self.on_iteration(self.actors, row)
        return data


def train(
    tc: Any,
    out: Path,
    collectors: int,
    address: str | None = None,
    on_iteration: Callable[[list[Any], dict[str, Any]], None] | None = None,
    mode: str = "split",
    command: str | None = None,
) -> dict[str, Any]:
    """Train ``tc`` with ``collectors`` Ray actors collecting (``mode``: see the module doc);
    returns ``train_info`` (``split``) or the final record (``replicate``). Uses the Ray
    instance already initialized, else starts one (``address``: a cluster's)."""
    import ray

    if mode not in MODES:
        raise ValueError(f"--mode: one of {', '.join(MODES)}, got {mode!r}")
    slices = env_slices(tc.n_envs, collectors) if mode == "split" else None
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False, runtime_env=runtime_env(tc, False))
        else:
            ray.init(
                address="local",  # a new instance, not another job's cluster on this machine
                # one CPU per collector even where the machine has fewer cores (they share)
                num_cpus=max(os.cpu_count() or 1, collectors),
                include_dashboard=False,
                log_to_driver=False,
                runtime_env=runtime_env(tc),
            )
    try:
        cpus = ray.cluster_resources().get("CPU", 0)
        if collectors > cpus:
            raise CapacityError(
                f"--collectors {collectors}: the Ray cluster has {cpus:g} CPUs (one per "
                f"collector); the actors would wait for CPUs forever"
            )
        remote = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=0)(Collector)
        if slices is not None:
            actors = [remote.remote(tc.to_dict(), i, s) for i, s in enumerate(slices)]
            ray.get([a.pid.remote() for a in actors])  # built (as prepare() builds a Trainer)
            learner = RayLearner(tc, actors, slices, Path(out), on_iteration)
            from training.marl import train as marl_train

            return marl_train(tc, out, command=command, prepared=learner)
        return _replicate(tc, Path(out), remote, collectors, on_iteration)
    finally:
        if started:
            ray.shutdown()


def _replicate(
    tc: Any, out: Path, remote: Any, collectors: int, on_iteration: Any
) -> dict[str, Any]:
    """The ``replicate`` mode's loop (module doc)."""
    import ray

    from training.marl import evaluate, load_policies, mean_metrics

    out.mkdir(parents=True, exist_ok=True)
    learner = Trainer(tc)  # the update (its own environment is not stepped)
    actors = [remote.remote(tc.to_dict(), i) for i in range(collectors)]
    (out / "config.json").write_text(tc.to_text())
    t0 = time.perf_counter()
    record: dict[str, Any] = {}
    with (out / "progress.jsonl").open("a") as log:
        while learner.frames < tc.total_frames:
            weights = ray.put(weights_of(learner))
            parts = gather(actors, lambda i, w=weights: (w,))
            data = join(parts)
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
                batches=[p["batch"] for p in parts],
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


def main(argv: Sequence[str] | None = None) -> int:
    from training.marl import check_out
    from training.marl_config import MarlConfig
    from training.sb3_config import apply_set, read_json

    rest = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", required=True, help="a training.marl JSON")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    p.add_argument("--collectors", type=int, default=2)
    p.add_argument("--mode", default="split", help="split (default) or replicate")
    p.add_argument("--ray-address", default=None)
    p.add_argument("--out", required=True)
    args = p.parse_args(rest)
    try:
        if args.collectors < 1:
            raise ValueError(f"--collectors: an integer >= 1, got {args.collectors}")
        if args.mode not in MODES:
            raise ValueError(f"--mode: one of {', '.join(MODES)}, got {args.mode!r}")
        if not args.out.strip():
            raise ValueError(f"--out {args.out!r}: the run folder to write")
        fields = read_json(args.config, "--config")
        apply_set(fields, args.set)
        tc = MarlConfig.from_dict(fields)
        if tc.conditions is not None:
            raise ValueError("--config: conditions (per-episode draws) are not supported here")
        if tc.seeds != 1:
            raise ValueError(f"--config: seeds must be 1 here (one run, its batches collected "
                             f"by the actors), got {tc.seeds}")  # fmt: skip
        if args.mode == "split":
            env_slices(tc.n_envs, args.collectors)
        out = Path(args.out)
        check_out(out, None)
        if (out / "progress.jsonl").exists():
            raise ValueError(f"--out {args.out}: holds a run already (progress.jsonl)")
    except (ValueError, TypeError, OSError) as exc:
        print(f"training.marl_ray: {exc}", file=sys.stderr)
        return 2
    command = " ".join(["python", "-m", "training.marl_ray", *rest])
    try:
        train(tc, out, args.collectors, args.ray_address, mode=args.mode, command=command)
    except CapacityError as exc:
        print(f"training.marl_ray: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
