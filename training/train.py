"""Train a UAV or UGV policy with stable-baselines3 on the batched VecEnv.

    python -m training.train --group uav --algo ppo --total-timesteps N --n-envs K --seed S \
        --out runs/NAME [--config training/configs/uav_ppo_paper.json] \
        [--resume runs/NAME/checkpoints/model_X_steps.zip] [--set field=value ...] \
        [--export baselines/pretrained/uav-ppo]

Precedence: :class:`training.sb3_config.TrainConfig` defaults < ``--config`` JSON < the flags.
``--out`` (default ``runs/{group}_{algo}_seed{seed}``) receives:

- ``policy.json`` + ``weights.safetensors``: the final policy
(:mod:`recon_env.policies.policy_file`;
  the run folder is a policy folder, loaded by ``recon_env.policies.policy_file.load_policy``, the
  benchmark and ``baselines.learned.LearnedPolicy.load`` without running code);
- ``model.zip`` (SB3's archive, for resuming training), ``vecnormalize.json`` (the
  observation/reward statistics), ``config.json`` and ``versions.json``, ``train_info.json``
  (wall time, timesteps);
- ``tb/``: TensorBoard logs (``tensorboard --logdir runs``), with ``eval_learned/*`` and
  ``eval_analytic/*``: the :func:`recon_env.eval.metrics.summarize` metrics of the learned policy
  and of the analytic controller on the same held-out seeds;
- ``evaluations.csv`` and ``evaluations.jsonl``: those evaluations per seed;
- ``checkpoints/model_{T}_steps.zip`` (+ ``model_vecnormalize_{T}_steps.json``).

``--resume CKPT`` continues a run from a checkpoint: the timestep counter goes on from the
checkpoint's (``reset_num_timesteps=False``) up to ``total_timesteps``, with the checkpoint's
normalization statistics (JSON; checkpoints of older runs have a ``.pkl``, read only with
``--trust-pickle``); the configuration is the run's ``config.json`` unless given.
``--export DIR`` writes the final policy folder, config and versions to DIR
(:func:`training.export.export_run`) and the 20-seed evaluation against the analytic
controller there (``evaluation.json``, ``evaluation.md``).
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

from recon_env.policies.sb3_run import (
    read_vecnormalize_json,
    read_vecnormalize_pickle,
    restore_vecnormalize,
    vecnormalize_to_json,
)
from training.evaluate import aggregate, evaluate_policy_on_seeds, format_table
from training.export import (
    EXPORT_SEEDS,
    evaluate_export,
    export_run,
    learned_policy,
    save_run_policy,
    sb3_versions,
)
from training.sb3_config import TrainConfig, algo_class, apply_set, load_model, run_fields


# ---------------------------------------------------------------------- environment
def make_env(tc: TrainConfig, seed: int | None = None) -> Any:
    """The training VecEnv: :class:`recon_env.envs.sb3.ReconVecEnv` (n_envs environments, one slot
    per agent of ``tc.group``) under ``VecMonitor`` and, if enabled, ``VecNormalize``."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from recon_env.envs.sb3 import make_vec_env

    venv = make_vec_env(
        tc.group,
        tc.n_envs,
        tc.env_config(),
        tc.reward_fn(),
        tc.seed if seed is None else seed,
        observation_fn=tc.observation,
        terminate_on_collision=tc.terminate_on_collision,
    )
    venv = VecMonitor(venv)
    if tc.normalize_obs or tc.normalize_reward:
        venv = VecNormalize(
            venv,
            norm_obs=tc.normalize_obs,
            norm_reward=tc.normalize_reward,
            clip_obs=tc.clip_obs,
            gamma=tc.gamma,
        )
    return venv


def build_model(tc: TrainConfig, venv: Any, tb_dir: str | None) -> Any:
    import torch

    act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[tc.activation]
    common = {
        "learning_rate": tc.learning_rate,
        "gamma": tc.gamma,
        "seed": tc.seed,
        "device": "cpu",
        "verbose": 0,
        "tensorboard_log": tb_dir,
        "policy_kwargs": {
            "net_arch": list(tc.net_arch),
            "activation_fn": act,
            "log_std_init": tc.log_std_init,
        },
    }
    return algo_class(tc.algo)("MlpPolicy", venv, **tc.algo_kwargs(), **common)


# ---------------------------------------------------------------------- evaluation callback
def make_eval_callback(tc: TrainConfig, out: Path) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class ComparisonEvalCallback(BaseCallback):
        """Every ``eval_freq`` timesteps (and at the end), run the learned policy and the
        analytic controller on ``eval_seeds`` and log :func:`metrics.summarize` of both."""

        def __init__(self) -> None:
            super().__init__()
            self.last = None
            self.analytic: list[dict] | None = None
            self.history: list[dict[str, Any]] = []

        def _init_callback(self) -> None:
            self.last = self.num_timesteps

        def _evaluate(self) -> None:
            cfg = tc.eval_config()
            seeds = list(tc.eval_seeds)
            if self.analytic is None:
                self.analytic = evaluate_policy_on_seeds(
                    "analytic", tc.group, seeds, cfg, steps=tc.eval_steps
                )
            policy = learned_policy(self.model, tc, self.model.get_env())
            learned = evaluate_policy_on_seeds(policy, tc.group, seeds, cfg, steps=tc.eval_steps)
            t = int(self.num_timesteps)
            for name, res in (("learned", learned), ("analytic", self.analytic)):
                agg = aggregate(res, tc.group)
                for key, value in agg.items():
                    if value is not None:
                        self.logger.record(f"eval_{name}/{key}", value)
                for r in res:
                    self._write({"timesteps": t, "controller": name, **r})
            self.history.append(
                {
                    "timesteps": t,
                    "learned": aggregate(learned, tc.group),
                    "analytic": aggregate(self.analytic, tc.group),
                }
            )
            self.logger.dump(t)
            self.last = t

        def _write(self, row: dict[str, Any]) -> None:
            with open(out / "evaluations.jsonl", "a") as fh:
                fh.write(json.dumps(row) + "\n")
            path = out / "evaluations.csv"
            new = not path.exists()
            with open(path, "a", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(row))
                if new:
                    w.writeheader()
                w.writerow(row)

        def _on_step(self) -> bool:
            if tc.eval_freq and self.num_timesteps - self.last >= tc.eval_freq:
                self._evaluate()
            return True

        def _on_training_end(self) -> None:
            if tc.eval_freq and self.last != self.num_timesteps:
                self._evaluate()

    return ComparisonEvalCallback()


# ---------------------------------------------------------------------- main
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m training.train", description=__doc__.split("\n")[0])
    p.add_argument("--config", help="TrainConfig JSON (training/configs/*.json)")
    p.add_argument("--group", choices=("uav", "ugv"))
    p.add_argument("--algo", choices=("ppo", "sac"))
    p.add_argument("--total-timesteps", type=int)
    p.add_argument("--n-envs", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--out", help="run folder (default runs/{group}_{algo}_seed{seed})")
    p.add_argument("--resume", help="checkpoint .zip to continue from")
    p.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="any TrainConfig field"
    )
    p.add_argument("--no-progress-bar", action="store_true")
    p.add_argument("--export", help="copy the final policy and its 20-seed evaluation here")
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="--resume from a checkpoint of an older run whose statistics are a .pkl (a pickle)",
    )
    return p.parse_args(argv)


def resolve_config(args: argparse.Namespace) -> TrainConfig:
    base = run_fields(args.config, args.resume)
    flags = {
        "group": args.group,
        "algo": args.algo,
        "total_timesteps": args.total_timesteps,
        "n_envs": args.n_envs,
        "seed": args.seed,
    }
    base.update({k: v for k, v in flags.items() if v is not None})
    apply_set(base, args.set)
    if args.no_progress_bar:
        base["progress_bar"] = False
    return TrainConfig.from_dict(base)


def checkpoint_stats(ckpt: Path) -> Path | None:
    """The VecNormalize statistics saved beside a checkpoint (or a run's ``model.zip``):
    ``.json``, else the ``.pkl`` of older runs."""
    m = re.match(r"(.*)_(\d+)_steps\.zip$", ckpt.name)
    stems = [f"{m.group(1)}_vecnormalize_{m.group(2)}_steps"] if m else []
    for ext in ("json", "pkl"):
        for stem in [*stems, "vecnormalize"]:
            cand = ckpt.with_name(f"{stem}.{ext}")
            if cand.exists():
                return cand
    return None


def make_checkpoint_callback(tc: TrainConfig, venv: Any, out: Path) -> Any:
    """SB3's CheckpointCallback, with the VecNormalize statistics beside each checkpoint as
    JSON (``model_vecnormalize_{T}_steps.json``) instead of a pickle."""
    from stable_baselines3.common.callbacks import CheckpointCallback

    class JsonCheckpointCallback(CheckpointCallback):
        def _on_step(self) -> bool:
            due = self.n_calls % self.save_freq == 0
            super()._on_step()
            vn = self.model.get_vec_normalize_env()
            if due and vn is not None:
                path = Path(self._checkpoint_path("vecnormalize_", extension="json"))
                path.write_text(json.dumps(vecnormalize_to_json(vn), allow_nan=False) + "\n")
            return True

    return JsonCheckpointCallback(
        save_freq=max(tc.checkpoint_freq // venv.num_envs, 1),
        save_path=str(out / "checkpoints"),
        name_prefix="model",
        save_vecnormalize=False,
    )


def train(
    tc: TrainConfig,
    out: str | Path,
    resume: str | Path | None = None,
    *,
    trust_pickle: bool = False,
) -> dict[str, Any]:
    """Run (or continue) a training; returns ``train_info`` (also saved as JSON).

    trust_pickle: resuming from a checkpoint of an older run, read its ``.pkl`` statistics.
    """
    import torch
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(tc.torch_threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tc.to_json(out / "config.json")
    (out / "versions.json").write_text(json.dumps(sb3_versions(), indent=2) + "\n")
    tb_dir = str(out / "tb") if tc.tensorboard else None
    venv = make_env(tc)
    start = 0
    if resume is not None:
        resume = Path(resume)
        stats = checkpoint_stats(resume)
        if isinstance(venv, VecNormalize) and stats is not None:
            if stats.suffix == ".json":
                restore_vecnormalize(venv, read_vecnormalize_json(stats))
            else:
                restore_vecnormalize(
                    venv, read_vecnormalize_pickle(stats, trust_pickle=trust_pickle)
                )
        model = load_model(tc.algo, resume, env=venv, tensorboard_log=tb_dir)
        start = int(model.num_timesteps)
    else:
        model = build_model(tc, venv, tb_dir)
    callbacks = [make_eval_callback(tc, out)]
    if tc.checkpoint_freq:
        callbacks.append(make_checkpoint_callback(tc, venv, out))
    remaining = max(tc.total_timesteps - start, 0)
    t0 = time.perf_counter()
    model.learn(
        total_timesteps=remaining,
        callback=CallbackList(callbacks),
        reset_num_timesteps=resume is None,
        progress_bar=tc.progress_bar,
        tb_log_name="run",
    )
    wall = time.perf_counter() - t0
    model.save(str(out / "model.zip"))
    info = {
        "run_name": tc.run_name(),
        "timesteps": int(model.num_timesteps),
        "resumed_from": None if resume is None else str(resume),
        "start_timesteps": start,
        "wall_time_s": round(wall, 1),
        "timesteps_per_s": round((model.num_timesteps - start) / max(wall, 1e-9), 1),
        "command": " ".join(["python", "-m", "training.train", *sys.argv[1:]]),
        "evaluations": callbacks[0].history,
    }
    save_run_policy(
        model,
        venv,
        tc,
        out,
        command=info["command"],
        wall_time_s=info["wall_time_s"],
        timesteps=info["timesteps"],
    )
    (out / "train_info.json").write_text(json.dumps(info, indent=2) + "\n")
    venv.close()
    return info


def export(run: Path, dest: Path, info: dict[str, Any], seeds=EXPORT_SEEDS) -> dict[str, Any]:
    """Write a run's policy folder to ``dest`` (:func:`training.export.export_run`) and
    evaluate it there against the analytic controller."""
    export_run(run, dest)
    result = evaluate_export(dest, info, seeds)
    (run / "export_evaluation.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        tc = resolve_config(args)
    except ValueError as exc:
        print(f"python -m training.train: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path("runs") / tc.run_name()
    info = train(tc, out, args.resume, trust_pickle=args.trust_pickle)
    print(
        f"{info['run_name']}: {info['timesteps']} timesteps in {info['wall_time_s']} s "
        f"({info['timesteps_per_s']} /s); policy saved to {out / 'policy.json'}"
    )
    if args.export:
        res = export(out, Path(args.export), info)
        print(format_table(res["learned"], res["analytic"], tc.group))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["export", "learned_policy", "make_env", "train"]
