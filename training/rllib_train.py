"""Multi-agent PPO on Ray RLlib: one policy per group (``ugv``, ``uav``), learned together.

    python -m training.rllib_train --iterations 20 --out runs/rllib_both
    python -m training.rllib_train --address auto ...      # an existing Ray cluster
    RAY_ADDRESS=ray://head:10001 python -m training.rllib_train ...
    python -m training.rllib_train --resume runs/rllib_both/checkpoints/final --iterations 40

Agents are mapped to policies by name (``ugv_3`` -> ``ugv``); each group's agents share one
RLModule. The environment is :class:`recon_env.envs.rllib.ReconMultiAgentEnv` (the PettingZoo
ParallelEnv with [-1, 1] actions) registered with Ray's registry. Without ``--address`` (and
without ``RAY_ADDRESS``) a local Ray instance starts on this machine.

Written to ``--out``: ``config.json``, ``versions.json``, ``progress.jsonl`` (one line per
iteration: sampled steps, per-group episode returns, wall time, and every ``--eval-every``
iterations the ``recon_env.eval.metrics`` of the learned policies on held-out seeds, beside the
analytic controllers' on the same seeds), and checkpoints in ``checkpoints/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.policies.versions import versions as _versions

EVAL_KEYS = (
    "ugv_convergence_step",
    "ugv_velocity_spread_final",
    "ugv_min_distance",
    "uav_radius_error_mean",
    "uav_on_orbit_fraction",
    "uav_min_separation",
)


@dataclass(frozen=True)
class RLlibTrainConfig:
    """Settings of a multi-agent PPO run (all groups learn; one policy per group)."""

    iterations: int = 20
    episode_steps: int = 3000  # ReconConfig.episode_steps of the training episodes
    num_env_runners: int = 1  # Ray actors sampling episodes (0: sample in the driver)
    envs_per_runner: int = 1
    train_batch_size: int = 4000  # env steps per iteration and learner
    minibatch_size: int = 500
    num_epochs: int = 5
    lr: float = 3e-4
    gamma: float = 0.99
    hidden: tuple[int, ...] = (64, 64)
    seed: int = 0
    checkpoint_every: int = 10
    eval_every: int = 5  # 0: no evaluation
    eval_seeds: tuple[int, ...] = (1000, 1001, 1002)
    eval_steps: int | None = None  # default: episode_steps
    num_cpus: int | None = None  # local Ray only
    address: str | None = None  # Ray cluster ("auto", "ray://..."); default RAY_ADDRESS
    out: str = "runs/rllib"
    resume: str | None = None

    def __post_init__(self) -> None:
        positive = ("iterations", "episode_steps", "envs_per_runner", "train_batch_size")
        for name in (*positive, "minibatch_size", "num_epochs"):
            if getattr(self, name) < 1:
                raise ValueError(f"RLlibTrainConfig.{name}: must be >= 1")
        if self.num_env_runners < 0:
            raise ValueError("RLlibTrainConfig.num_env_runners: must be >= 0")
        if self.minibatch_size > self.train_batch_size:
            raise ValueError("RLlibTrainConfig.minibatch_size: must be <= train_batch_size")
        if not (self.lr > 0 and 0 < self.gamma <= 1):
            raise ValueError("RLlibTrainConfig: lr must be > 0 and gamma in (0, 1]")


def build_algo_config(cfg: RLlibTrainConfig) -> Any:
    """The RLlib ``PPOConfig`` of a run."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from recon_env.envs.rllib import policy_mapping_fn, register

    name = register()
    module = RLModuleSpec(model_config={"fcnet_hiddens": list(cfg.hidden)})
    return (
        PPOConfig()
        .environment(name, env_config={"episode_steps": cfg.episode_steps})
        .env_runners(
            num_env_runners=cfg.num_env_runners,
            num_envs_per_env_runner=cfg.envs_per_runner,
        )
        .multi_agent(policies={"ugv", "uav"}, policy_mapping_fn=policy_mapping_fn)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={"ugv": module, "uav": module}))
        .training(
            train_batch_size_per_learner=cfg.train_batch_size,
            minibatch_size=cfg.minibatch_size,
            num_epochs=cfg.num_epochs,
            lr=cfg.lr,
            gamma=cfg.gamma,
        )
        .debugging(seed=cfg.seed)
    )


def evaluate(algo: Any, cfg: RLlibTrainConfig) -> dict[str, Any]:
    """``recon_env.eval.metrics`` of the learned policies (both groups) and of the analytic
    controllers on the held-out seeds (means over seeds)."""
    from recon_env import ReconConfig
    from recon_env.envs.rllib import RLlibModulePolicy
    from recon_env.eval.metrics import summarize
    from recon_env.eval.rollout import run_policies

    rc = ReconConfig.paper(episode_steps=cfg.eval_steps or cfg.episode_steps)
    learned = {g: RLlibModulePolicy(algo.get_module(g)) for g in ("ugv", "uav")}
    out = {}
    for name, policies in (("learned", learned), ("analytic", {})):
        runs, _ = run_policies(rc, seeds=list(cfg.eval_seeds), policies=policies)
        rows = [summarize(r) for r in runs]
        out[name] = {
            k: float(np.mean([r[k] for r in rows if r[k] is not None]))
            for k in EVAL_KEYS
            if any(r[k] is not None for r in rows)
        }
    return out


def versions() -> dict[str, str]:
    """:func:`recon_env.policies.versions.versions` of what an RLlib run depends on."""
    return _versions("torch", "ray")


def _returns(result: dict[str, Any]) -> dict[str, float]:
    means = result.get("env_runners", {}).get("module_episode_returns_mean", {}) or {}
    return {g: float(v) for g, v in means.items()}


def _trained_steps(result: dict[str, Any]) -> dict[str, int]:
    learners = result.get("learners", {})
    return {
        g: int(learners[g].get("num_module_steps_trained_lifetime", 0))
        for g in ("ugv", "uav")
        if g in learners
    }


def train(cfg: RLlibTrainConfig) -> dict[str, Any]:
    """Run (or resume) a training; returns the last iteration's record."""
    import ray
    from ray.rllib.algorithms.algorithm import Algorithm

    out = Path(cfg.out)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    address = cfg.address or os.environ.get("RAY_ADDRESS")
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=cfg.num_cpus, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        from recon_env.envs.rllib import register

        register()
        if cfg.resume:
            algo = Algorithm.from_checkpoint(str(Path(cfg.resume).resolve()))
        else:
            algo = build_algo_config(cfg).build_algo()
        (out / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2) + "\n")
        (out / "versions.json").write_text(json.dumps(versions(), indent=2) + "\n")
        record: dict[str, Any] = {}
        t0 = time.perf_counter()
        with (out / "progress.jsonl").open("a") as log:
            while algo.iteration < cfg.iterations:
                result = algo.train()
                it = algo.iteration
                record = {
                    "iteration": it,
                    "env_steps": int(result.get("num_env_steps_sampled_lifetime", 0)),
                    "episode_return_mean": _returns(result),
                    "module_steps_trained": _trained_steps(result),
                    "wall_s": round(time.perf_counter() - t0, 2),
                }
                if cfg.eval_every and (it % cfg.eval_every == 0 or it == cfg.iterations):
                    record["eval"] = evaluate(algo, cfg)
                if cfg.checkpoint_every and it % cfg.checkpoint_every == 0:
                    algo.save_to_path(str((out / "checkpoints" / f"iter_{it:05d}").resolve()))
                log.write(json.dumps(record) + "\n")
                log.flush()
                print(json.dumps(record))
        record["checkpoint"] = str((out / "checkpoints" / "final").resolve())
        algo.save_to_path(record["checkpoint"])
        algo.stop()
        return record
    finally:
        if started:
            ray.shutdown()


def parse_args(argv: Sequence[str] | None = None) -> RLlibTrainConfig:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    defaults = RLlibTrainConfig()
    for f in dataclasses.fields(RLlibTrainConfig):
        flag = "--" + f.name.replace("_", "-")
        value = getattr(defaults, f.name)
        if isinstance(value, tuple):
            p.add_argument(flag, type=int, nargs="+", default=list(value))
        elif f.name in ("eval_steps", "num_cpus"):
            p.add_argument(flag, type=int, default=value)
        elif f.name in ("address", "resume"):
            p.add_argument(flag, type=str, default=value)
        else:
            p.add_argument(flag, type=type(value), default=value)
    args = vars(p.parse_args(argv))
    for key in ("hidden", "eval_seeds"):
        args[key] = tuple(args[key])
    return RLlibTrainConfig(**args)


def main(argv: Sequence[str] | None = None) -> int:
    train(parse_args(argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
