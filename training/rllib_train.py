"""Multi-agent PPO on Ray RLlib over the batched core: one policy per group, learned together.

    python -m training.rllib_train --out runs/rllib_team
    python -m training.rllib_train --config training/configs/ugv_uav_mappo_team.json \\
        --num-env-runners 2 --out runs/rllib_team2
    python -m training.rllib_train --address auto --num-env-runners 32 --out runs/big
    python -m training.rllib_train --resume runs/rllib_team --out runs/rllib_team

The task is a ``training.marl`` configuration (``--config``, default the team run
``training/configs/ugv_uav_mappo_team.json``; ``--set FIELD=VALUE`` as for ``training.marl``):
its groups, environment overrides, observation and reward hooks, residual groups, PPO settings
(learning rate, gamma, GAE lambda, epochs, minibatch size, clip, value and entropy
coefficients, gradient clipping, network sizes, activation) and evaluation seeds. Each Ray env
runner (:class:`recon_env.envs.rllib_runner.ReconEnvRunner`) steps ``n_envs`` environments of one
batched team for ``rollout_steps`` steps per iteration; an iteration trains on ``max(1,
num_env_runners) x n_envs x rollout_steps`` environment steps (frames). With
``--num-env-runners 0`` the driver samples itself.

Observations are normalized with fixed statistics and rewards divided by a fixed scale, both
measured once before training on a rollout of the analytic controllers (``stats_steps`` steps
of ``n_envs`` environments, seed ``seed``; saved in ``stats.json``): every runner and the
exported policy files use the same numbers.

Written to ``--out``: ``config.json`` (this script's settings), ``task.json`` (the
``training.marl`` configuration), ``stats.json``, ``versions.json``, ``progress.jsonl`` (per
iteration: frames, agent-steps, wall time, per-group mean episode return, and at evaluations
the metrics of the learned policies and of the analytic controllers on the held-out seeds),
``policy_ugv`` / ``policy_uav`` (the learned actors as policy files, loadable by
``recon_env.policies.policy_file.load_policy``), ``checkpoints/last`` (RLlib's checkpoint with
``trainer_state.json``: iteration, frames, wall time) and ``ledger/`` (with ``--ledger``: one
line per batch sampled by each runner, ``runner-*.jsonl``, and per batch trained by the
learner, ``learner.jsonl``). ``--resume OUT`` continues from ``OUT/checkpoints/last``: the
iteration and frame counters go on.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.policies.versions import versions as _versions

ROOT = Path(__file__).resolve().parent.parent
TEAM_CONFIG = ROOT / "training" / "configs" / "ugv_uav_mappo_team.json"


@dataclass(frozen=True)
class RLlibTrainConfig:
    """Settings of an RLlib run besides its task (``config``: a ``training.marl`` JSON)."""

    config: str = str(TEAM_CONFIG)
    set: tuple[str, ...] = ()  # FIELD=VALUE overrides of the task configuration
    total_frames: int | None = None  # default: the task's total_frames
    num_env_runners: int = 0  # Ray actors sampling (0: the driver samples)
    envs_per_runner: int | None = None  # default: the task's n_envs
    stats_steps: int = 200  # steps of the analytic rollout measuring the normalization
    eval_every: int = 0  # evaluate every this many iterations (0: at the end only)
    stop_at_on_orbit: float | None = None  # default: the task's stop_at_on_orbit
    checkpoint_every: int = 1  # iterations between checkpoints
    ledger: bool = False  # record every sampled and trained batch (out/ledger)
    num_cpus: int | None = None  # local Ray only
    address: str | None = None  # Ray cluster ("auto", "ray://..."); default RAY_ADDRESS
    out: str = "runs/rllib"
    resume: str | None = None  # a previous --out to continue

    def __post_init__(self) -> None:
        def fail(name: str, why: str) -> None:
            raise ValueError(f"RLlibTrainConfig.{name}: {why}")

        for name in ("total_frames", "envs_per_runner"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                fail(name, f"an integer >= 1, got {v!r}")
        for name, low in (
            ("num_env_runners", 0),
            ("stats_steps", 1),
            ("eval_every", 0),
            ("checkpoint_every", 0),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                fail(name, f"an integer >= {low}, got {v!r}")
        v = self.stop_at_on_orbit
        if v is not None and not (isinstance(v, float | int) and 0 < v <= 1):
            fail("stop_at_on_orbit", f"a number in (0, 1], got {v!r}")
        if self.num_cpus is not None and (not isinstance(self.num_cpus, int) or self.num_cpus < 1):
            fail("num_cpus", f"an integer >= 1, got {self.num_cpus!r}")
        if not isinstance(self.out, str) or not self.out.strip():
            fail("out", "a non-empty path")

    def task(self) -> Any:
        """The ``training.marl`` configuration of the run (``config`` with ``set``)."""
        from training.marl_config import MarlConfig
        from training.sb3_config import apply_set, read_json

        fields = read_json(self.config, "--config")
        apply_set(fields, list(self.set))
        return MarlConfig.from_dict(fields)


# ---------------------------------------------------------------------- the task
def env_config(tc: Any, stats: dict[str, Any] | None = None, ledger: str | None = None) -> dict:
    """The env_config of :class:`recon_env.envs.rllib.ReconVectorEnv` for a ``training.marl``
    configuration (its environment, hooks and residual groups), with the normalization
    ``stats`` (:func:`analytic_statistics`)."""
    from recon_env.task.team import TaskOptions

    if tc.conditions is not None:
        raise ValueError("the RLlib runner does not take MarlConfig.conditions (per-episode draws)")
    if "uav" in tc.residual and tc.observation != "default":
        raise ValueError(
            "the RLlib runner's residual UAV policy acts from the default observation; "
            f"got observation={tc.observation!r}"
        )
    res = {
        g: {"reference": "analytic", "scale": tc.residual_of(g), "mode": tc.residual_mode}
        for g in tc.residual
    }
    stats = stats or {}
    return {
        "config": tc.env_config(),
        "learners": tuple(tc.groups),
        "options": TaskOptions(
            observation_fn=tc.observation,
            reward_fn=tc.reward_fn(),
            terminate_on_collision=tc.terminate_on_collision,
        ),
        "seed": int(tc.seed),
        "residual": res,
        "obs_norm": stats.get("obs_norm", {}),
        "reward_scale": stats.get("reward_scale", {}),
        "ledger": ledger,
        "num_threads": tc.numba_threads,
    }


def analytic_statistics(tc: Any, steps: int) -> dict[str, Any]:
    """Observation mean and variance and the reward scale (the standard deviation of the
    discounted return, as VecNormalize divides by) per group, over ``steps`` steps of
    ``n_envs`` environments flown by the analytic controllers (residual groups: the
    network's output 0; others: the reference action in units of the bound). Deterministic
    in ``tc.seed``."""
    from recon_env.envs.rllib import ReconVectorEnv

    cfg = env_config(tc)
    env = ReconVectorEnv(cfg, num_envs=tc.n_envs, worker_index=10**6)
    obs = env.reset_arrays()
    bound = {"ugv": env.config.alpha_max, "uav": env.config.omega_max}
    sums = {g: [] for g in env.learners}
    ret = {g: np.zeros(obs[g].shape[:2]) for g in env.learners}
    rets = {g: [] for g in env.learners}
    for _ in range(steps):
        for g in env.learners:
            sums[g].append(obs[g].reshape(-1, obs[g].shape[-1]).astype(np.float64))
        actions = {
            g: np.zeros_like(env.team.reference_actions(g))
            if g in cfg["residual"]
            else np.clip(env.team.reference_actions(g) / bound[g], -1, 1)
            for g in env.learners
        }
        out = env.step_arrays(actions)
        done = out["terminated"] | out["truncated"]
        for g in env.learners:
            ret[g] = ret[g] * tc.gamma + out["raw_reward"][g]
            rets[g].append(ret[g].ravel().copy())
            ret[g][done] = 0.0
        obs = out["obs"]
    stats: dict[str, Any] = {"obs_norm": {}, "reward_scale": {}, "steps": steps}
    for g in env.learners:
        x = np.concatenate(sums[g])
        stats["obs_norm"][g] = {
            "mean": x.mean(0).tolist(),
            "var": x.var(0).tolist(),
            "clip": 10.0,
            "epsilon": 1e-8,
        }
        std = float(np.concatenate(rets[g]).std()) if tc.normalize_reward else 1.0
        stats["reward_scale"][g] = std if math.isfinite(std) and std > 1e-8 else 1.0
    if not tc.normalize_obs:
        stats["obs_norm"] = {}
    return stats


def build_algo_config(cfg: RLlibTrainConfig, tc: Any, env_cfg: dict[str, Any]) -> Any:
    """The RLlib ``PPOConfig`` of a run: :class:`recon_env.envs.rllib_runner.ReconEnvRunner`, one
    module per group (separate actor and critic MLPs, a state-independent log std starting
    at ``log_std_init`` 0), the task's PPO settings; failed env runners are restarted."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from recon_env.envs.rllib import policy_mapping_fn
    from recon_env.envs.rllib_runner import ReconEnvRunner

    if tc.log_std_init != 0.0:
        raise ValueError("the RLlib run starts the log std at 0 (MarlConfig.log_std_init = 0)")
    B = cfg.envs_per_runner or tc.n_envs
    batch = max(1, cfg.num_env_runners) * B * tc.rollout_steps
    model = {
        "fcnet_hiddens": list(tc.hidden),
        "fcnet_activation": tc.activation,
        "vf_share_layers": False,
        "free_log_std": True,
    }
    specs = {g: RLModuleSpec(model_config=model) for g in tc.groups}
    return (
        PPOConfig()
        .environment("recon_batched", env_config=env_cfg, disable_env_checking=True)
        .env_runners(
            env_runner_cls=ReconEnvRunner,
            num_env_runners=cfg.num_env_runners,
            num_envs_per_env_runner=B,
            rollout_fragment_length=tc.rollout_steps,
            num_cpus_per_env_runner=1,
            sample_timeout_s=600.0,
        )
        .multi_agent(policies=set(tc.groups), policy_mapping_fn=policy_mapping_fn)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs=specs))
        .training(
            train_batch_size_per_learner=batch,
            minibatch_size=min(tc.minibatch_size, batch),
            num_epochs=tc.n_epochs,
            lr=tc.learning_rate,
            gamma=tc.gamma,
            lambda_=tc.gae_lambda,
            clip_param=tc.clip_epsilon,
            vf_loss_coeff=tc.vf_coef,
            entropy_coeff=tc.ent_coef,
            grad_clip=tc.max_grad_norm,
            grad_clip_by="global_norm",
            use_kl_loss=False,
            vf_clip_param=1e6,
        )
        .fault_tolerance(
            restart_failed_env_runners=True,
            max_num_env_runner_restarts=100,
            env_runner_restore_timeout_s=120.0,
        )
        .debugging(seed=tc.seed)
    )


# ---------------------------------------------------------------------- policies
def actor_layers(module: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (W, b) of the actor's Linear layers of an RLlib PPO module: its actor encoder,
    then the policy head (the mean; the log std is a free parameter)."""
    import torch

    encoder = module.encoder
    actor = getattr(encoder, "actor_encoder", None) or encoder.encoder
    return [
        (m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy())
        for part in (actor, module.pi)
        for m in part.modules()
        if isinstance(m, torch.nn.Linear)
    ]


def save_policies(
    algo: Any, tc: Any, stats: dict[str, Any], out: Path, training: dict[str, Any]
) -> dict[str, Path]:
    """Each group's learned actor as a policy file (``out/policy_{group}``), with the run's
    observation normalization and residual rule."""
    from recon_env.policies.policy_file import save_policy

    env_cfg = env_config(tc, stats)
    paths = {}
    for g in tc.groups:
        paths[g] = save_policy(
            out / f"policy_{g}",
            group=g,
            layers=actor_layers(algo.get_module(g)),
            activation=tc.activation,
            output="clip",
            observation=tc.observation if g == "uav" else "default",
            obs_norm=stats["obs_norm"].get(g),
            config=tc.env_config(),
            algorithm=(
                "PPO (Ray RLlib, training.rllib_train, recon_env.envs.rllib_runner.ReconEnvRunner)"
            ),
            training=training,
            residual=env_cfg["residual"].get(g),
        )
    return paths


# ---------------------------------------------------------------------- the run
def versions() -> dict[str, str]:
    """:func:`recon_env.policies.versions.versions` of what an RLlib run depends on."""
    return _versions("torch", "ray")


def _returns(result: dict[str, Any]) -> dict[str, float]:
    """Per group the mean return of the episodes that ended lately (RLlib's window; None
    while none has ended: RLlib reports NaN then)."""
    means = result.get("env_runners", {}).get("module_episode_returns_mean", {}) or {}
    return {g: (float(v) if math.isfinite(float(v)) else None) for g, v in means.items()}


class BatchLedger:
    """Counts what the learner trains on: wraps ``learner_group.update`` and records, per
    call, the ids and env steps of the batches in it
    (:func:`recon_env.envs.rllib_runner.batch_id_of`); with a folder, appends them to
    ``learner.jsonl`` there."""

    def __init__(self, algo: Any, folder: Path | None) -> None:
        from recon_env.envs.rllib_runner import batch_id_of

        self.frames = 0
        self.batches: list[str] = []
        self.folder = folder
        group = algo.learner_group
        orig = group.update

        def update(*args: Any, episodes: Any = None, **kwargs: Any) -> Any:
            steps: dict[str, int] = {}
            for e in episodes or []:
                key = batch_id_of(e)
                if e.agent_id == _first_agent(e, tc_groups):
                    steps[key] = steps.get(key, 0) + len(e)
            result = orig(*args, episodes=episodes, **kwargs)
            self.batches.extend(steps)
            self.frames += sum(steps.values())
            if self.folder is not None:
                with (self.folder / "learner.jsonl").open("a") as f:
                    f.write(json.dumps({"batches": steps}) + "\n")
            return result

        tc_groups = list(algo.config.policies)
        group.update = update


def _first_agent(episode: Any, groups: Sequence[str]) -> str:
    """The agent whose chunks count the environment steps of a batch: ``<group>_0`` of the
    first learning group (every agent acts at every step)."""
    first = "ugv" if "ugv" in groups else "uav"
    return f"{first}_0"


def worker_env_vars(tc: Any) -> dict[str, str]:
    """The environment variables of the Ray workers of a run: ``RECON_ENV_NUM_THREADS`` =
    the task's ``numba_threads`` (when set), the simulator's kernel threads per worker."""
    from recon_env.sim.threads import ENV_NUM_THREADS

    return {} if tc.numba_threads is None else {ENV_NUM_THREADS: str(tc.numba_threads)}


#: what a checkpoint folder holds last, once it is complete
_STATE_FILE = "trainer_state.json"


def last_checkpoint(run: str | Path) -> Path:
    """``run/checkpoints/last``, the run's newest complete checkpoint. A checkpoint is
    written as ``last.tmp`` (its trainer state last), then ``last`` becomes ``last.old`` and
    ``last.tmp`` becomes ``last`` (two renames), then ``last.old`` goes. A run killed between
    the renames has no ``last``: the complete ``last.tmp`` (or else ``last.old``) is renamed
    to ``last`` here, so a resume never loses the checkpoint."""
    folder = Path(run) / "checkpoints"
    last = folder / "last"
    if not last.exists():
        for name in ("last.tmp", "last.old"):
            if (folder / name / _STATE_FILE).is_file():
                (folder / name).rename(last)
                break
    return last


def check_out(cfg: RLlibTrainConfig) -> None:
    """ValueError unless ``out`` is fresh (no progress) or ``resume`` is that same run."""
    out = Path(cfg.out)
    if cfg.resume is None and (out / "progress.jsonl").exists():
        raise ValueError(f"--out {out}: holds a run already (progress.jsonl); use --resume {out}")
    if cfg.resume is not None:
        ckpt = last_checkpoint(cfg.resume) / _STATE_FILE
        if not ckpt.is_file():
            raise ValueError(f"--resume {cfg.resume}: no checkpoint ({ckpt} is missing)")


def train(
    cfg: RLlibTrainConfig,
    on_iteration: Callable[[Any, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) a training; returns the last iteration's record (with ``final``:
    the evaluation at the end, and ``policies``). ``on_iteration(algo, record)`` is called
    after each iteration (the tests kill runners there)."""
    import ray
    import torch

    from training.marl import evaluate, load_policies, mean_metrics
    from training.marl_config import set_threads

    tc = cfg.task()
    check_out(cfg)
    out = Path(cfg.out)
    total = cfg.total_frames or tc.total_frames
    target = tc.stop_at_on_orbit if cfg.stop_at_on_orbit is None else cfg.stop_at_on_orbit
    set_threads(tc)
    torch.manual_seed(tc.seed)
    if cfg.resume:
        stats = json.loads((Path(cfg.resume) / "stats.json").read_text())
    else:
        stats = analytic_statistics(tc, cfg.stats_steps)
    out.mkdir(parents=True, exist_ok=True)
    ledger = out / "ledger" if cfg.ledger else None
    if ledger is not None:
        ledger.mkdir(exist_ok=True)
    env_cfg = env_config(tc, stats, None if ledger is None else str(ledger.resolve()))
    address = cfg.address or os.environ.get("RAY_ADDRESS")
    started = False
    if not ray.is_initialized():
        # every worker runs the simulator's kernels on the task's numba_threads (Ray's
        # OMP_NUM_THREADS, the actor's CPUs, sets torch's): recon_env.sim.threads
        env_vars = worker_env_vars(tc)
        if address:  # the cluster's workers have recon-env installed (docs/ray.md)
            ray.init(address=address, log_to_driver=False, runtime_env={"env_vars": env_vars})
        else:  # local workers import this checkout (recon_env, training) as the driver does
            path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
            ray.init(
                address="local",  # a new instance, not another job's cluster on this machine
                num_cpus=cfg.num_cpus,
                include_dashboard=False,
                log_to_driver=False,
                runtime_env={"env_vars": {**env_vars, "PYTHONPATH": path}},
            )
        started = True
    try:
        state = {"iteration": 0, "frames": 0, "wall_s": 0.0}
        algo = build_algo_config(cfg, tc, env_cfg).build_algo()
        if cfg.resume:
            last = last_checkpoint(Path(cfg.resume).resolve())
            algo.restore_from_path(str(last))
            state = json.loads((last / _STATE_FILE).read_text())
        (out / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2) + "\n")
        (out / "task.json").write_text(tc.to_text())
        (out / "stats.json").write_text(json.dumps(stats) + "\n")
        (out / "versions.json").write_text(json.dumps(versions(), indent=2) + "\n")
        counter = BatchLedger(algo, ledger)
        counter.frames = state["frames"]
        per_frame = tc.agent_steps_per_frame()
        analytic: dict[str, Any] | None = None
        wall0 = state["wall_s"]
        record: dict[str, Any] = {}

        def run_eval() -> dict[str, Any]:
            nonlocal analytic
            training = {"frames": counter.frames, "wall_time_s": record.get("wall_s")}
            paths = save_policies(algo, tc, stats, out, training)
            learned = mean_metrics(evaluate(load_policies(paths, tc), tc), tc.groups)
            if analytic is None:
                analytic = mean_metrics(evaluate({}, tc), tc.groups)
            return {"learned": learned, "analytic": analytic}

        def checkpoint() -> None:  # complete before it replaces the last (last_checkpoint)
            import shutil

            folder = (out / "checkpoints").resolve()
            tmp, final, old = folder / "last.tmp", folder / "last", folder / "last.old"
            for stale in (tmp, old):
                if stale.exists():
                    shutil.rmtree(stale)
            algo.save_to_path(str(tmp))
            (tmp / _STATE_FILE).write_text(json.dumps(state) + "\n")
            if final.exists():
                final.rename(old)
            tmp.rename(final)
            if old.exists():
                shutil.rmtree(old)

        t0 = time.perf_counter()
        reached = False
        with (out / "progress.jsonl").open("a") as log:
            while counter.frames < total and not reached:
                result = algo.train()
                state["iteration"] += 1
                state["frames"] = counter.frames
                state["wall_s"] = round(wall0 + time.perf_counter() - t0, 3)
                record = {
                    "iteration": state["iteration"],
                    "frames": counter.frames,
                    "agent_steps": counter.frames * per_frame,
                    "episode_return_mean": _returns(result),
                    "wall_s": state["wall_s"],
                }
                if cfg.eval_every and state["iteration"] % cfg.eval_every == 0:
                    t_eval = time.perf_counter()
                    record["eval"] = run_eval()
                    t0 += time.perf_counter() - t_eval  # evaluations are not training time
                    orbit = record["eval"]["learned"].get("uav_on_orbit_fraction")
                    reached = target is not None and orbit is not None and orbit >= target
                if cfg.checkpoint_every and state["iteration"] % cfg.checkpoint_every == 0:
                    checkpoint()
                log.write(json.dumps(record) + "\n")
                log.flush()
                print(json.dumps(record), flush=True)
                if on_iteration is not None:
                    on_iteration(algo, record)
        checkpoint()
        record["final"] = record.get("eval") or run_eval()
        record["policies"] = {g: str(out / f"policy_{g}") for g in tc.groups}
        (out / "evaluation.json").write_text(
            json.dumps({"seeds": list(tc.eval_seeds), **record}, indent=2) + "\n"
        )
        algo.stop()
        return record
    finally:
        if started:
            ray.shutdown()


def parse_args(argv: Sequence[str] | None = None) -> RLlibTrainConfig:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    defaults = RLlibTrainConfig()
    p.add_argument("--config", default=defaults.config, help="a training.marl JSON")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    for f in dataclasses.fields(RLlibTrainConfig):
        if f.name in ("config", "set"):
            continue
        flag = "--" + f.name.replace("_", "-")
        value = getattr(defaults, f.name)
        if isinstance(value, bool):
            p.add_argument(flag, action="store_true")
        elif f.name == "stop_at_on_orbit":
            p.add_argument(flag, type=float, default=value)
        elif f.name in ("total_frames", "envs_per_runner", "num_cpus") or isinstance(value, int):
            p.add_argument(flag, type=int, default=value)
        else:
            p.add_argument(flag, type=str, default=value)
    args = vars(p.parse_args(argv))
    args["set"] = tuple(args["set"])
    return RLlibTrainConfig(**args)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        cfg = parse_args(argv)
        cfg.task()  # a bad task configuration fails here, before Ray starts
        check_out(cfg)
    except (ValueError, TypeError, OSError) as exc:
        print(f"training.rllib_train: {exc}", file=sys.stderr)
        return 2
    train(cfg)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


# ---------------------------------------------------------------------- throughput
def throughput(
    tc: Any, iterations: int, instrument: Callable[[Any, dict[str, float]], None] | None = None
) -> dict[str, Any]:
    """RLlib PPO on the batched runner, end to end, on the task ``tc`` (a ``training.marl``
    configuration: its groups, sizes and PPO settings): one warm-up iteration, then
    ``iterations`` timed. The runner samples in the driver (``num_env_runners=0``), as
    ``training.marl`` runs in one process. ``instrument(team, timings)`` may wrap the team's
    methods to accumulate the environment's share (``benchmarks/training_throughput.py``'s).
    Returns agent-steps/s, the agent-steps timed and the seconds of the update (the
    learner's ``update`` call: GAE, batching, the epochs), the environment and the hooks
    (what ``instrument`` accumulated) and the total."""
    import ray

    from training.marl_config import set_threads

    set_threads(tc)
    started = not ray.is_initialized()
    if started:
        ray.init(address="local", num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        cfg = RLlibTrainConfig(num_env_runners=0)
        stats = analytic_statistics(tc, 20)
        algo = build_algo_config(cfg, tc, env_config(tc, stats)).build_algo()
        timings: dict[str, float] = {}
        if instrument is not None:
            instrument(algo.env_runner.env.team, timings)
        update = {"s": 0.0}
        orig = algo.learner_group.update

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return orig(*args, **kwargs)
            finally:
                update["s"] += time.perf_counter() - t0

        algo.learner_group.update = timed
        algo.train()  # warm-up
        timings.clear()
        update["s"] = 0.0
        t0 = time.perf_counter()
        for _ in range(iterations):
            algo.train()
        wall = time.perf_counter() - t0
        algo.stop()
    finally:
        if started:
            ray.shutdown()
    agent_steps = iterations * tc.n_envs * tc.rollout_steps * tc.agent_steps_per_frame()
    return {
        "agent_steps_per_s": round(agent_steps / wall, 1),
        "agent_steps": agent_steps,
        "environment": timings.get("environment", 0.0),
        "hooks": timings.get("hooks", 0.0),
        "update": update["s"],
        "total": wall,
    }
