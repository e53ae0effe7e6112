"""Training throughput on one task, all trainers in one run.

    python benchmarks/training_throughput.py [--quick] [--json FILE] [--time-to-orbit]
    python benchmarks/training_throughput.py --seeds K [--iterations N] [--quick] [--json FILE]

Task: the UAV group of the paper preset (M = 4 UAVs, UGVs on autopilot), 1000-step training
episodes, the SB3 recipe's body-frame observation and shaped reward
(``training/configs/uav_mappo_fast.json``). Network: MLP 64x64 (tanh) actor and critic. The
same sizes wherever they apply: ``n_envs`` environments x ``rollout_steps`` steps per
iteration, ``n_epochs`` epochs over minibatches of ``minibatch_size`` agent-samples.

Measured, in agent-steps per second (one agent acting once; an environment step of M UAVs
is M agent-steps), collection plus update, after one warm-up iteration:

- ``update_ceiling_agent_steps_per_s``: the new trainer's update alone (its networks, its
  TorchRL ClipPPOLoss and epochs on random data of an iteration's size, no environment),
  timed interleaved with the trainer's own iterations (so load changes hit both alike);
- ``marl_agent_steps_per_s``: ``training.marl`` (MAPPO) end to end;
- ``sb3_agent_steps_per_s``: stable-baselines3 PPO on :class:`recon_env.envs.sb3.ReconVecEnv`
  with VecNormalize, as ``training.train`` runs it;
- ``benchmarl_agent_steps_per_s``: BenchMARL's MAPPO experiment on ``recon/uav_orbit``
  (:mod:`recon_env.envs.benchmarl`, the native batched env);
- ``benchmarl_pettingzoo_agent_steps_per_s``: the same experiment with the task's
  ``backend=pettingzoo``: TorchRL's ``PettingZooWrapper`` over one ``ReconParallelEnv`` per
  environment, stacked by BenchMARL in a ``SerialEnv`` (the generic route a user without
  the native env takes);
- ``rllib_agent_steps_per_s``: RLlib PPO on the same task through the batched env runner
  (:class:`recon_env.envs.rllib_runner.ReconEnvRunner`, ``training.rllib_train.throughput``), not in
  ``--quick``.

- ``jaxmarl_agent_steps_per_s``: an IPPO on JaxMARL's MPE ``simple_spread`` (jax CPU,
  :func:`measure_jaxmarl`, written after JaxMARL's ``ippo_ff_mpe.py``, one jit-compiled
  update; its compile time apart in ``jaxmarl_match``), with the peer's sizes
  (:data:`JAX_MATCH`: 16 environments x 128 steps, 4 epochs, 4 minibatches, 64x64 tanh
  actor and critic), and in the same run ``marl_ippo_agent_steps_per_s``: ``training.marl
  --algo ippo`` on the UAV group with the same sizes; ``marl_over_jaxmarl`` their ratio.
  Needs the ``bench`` extra (jax[cpu], jaxmarl, optax); skipped with the reason otherwise,
  and in ``--quick`` (its XLA compile takes longer than the rest).

``null`` where not run (and ``skipped`` says why). ``split_s`` gives for every trainer where its
wall time went: ``environment`` (the team's step: physics, radio, autopilots, the fused
outputs), ``hooks`` (observation and reward hooks outside the fused pass, clipping and
casting), ``rollout_inference`` (the rest of collection: policy forward passes, sampling,
buffers), ``update`` (advantages and the gradient steps). ``--time-to-orbit`` also trains the
fast UAV run from scratch (``training/configs/uav_mappo_fast.json``) and reports its training
wall time to an on-orbit fraction >= 0.95 on the 20 held-out seeds (``time_to_on_orbit_s``),
and the shipped SB3 recipe's (``training/configs/uav_ppo_paper.json``) to the same result in
the same run (``sb3_recipe_s``: evaluated every 262,144 timesteps, evaluations not timed).
``--quick`` (tiny sizes, a test runs it) finishes in well under a minute.

``--seeds K`` measures only ``training.marl --seeds K`` against one seed (:func:`measure_seeds`):
the same frames per seed, one iteration of one seed then one of K seeds, ``--iterations``
times (so load changes hit both alike), after a warm-up iteration of each. Reported per
seed count: the wall and CPU time (user + system, all threads) per iteration and the
trainer's split (``environment``, ``rollout_inference``, ``advantage``, ``update``, seconds
per iteration); ``wall_ratio`` and ``cpu_ratio`` (K seeds over one), the load averages, and
the roofline of the K seeds (:func:`roofline`): the dense-layer FLOPs of an iteration, the
FLOP/s torch reaches on this CPU in plain products of the layers' shapes and the tanh rate,
and the time those alone take for K seeds.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
for _path in (ROOT, ROOT / "benchmarks"):  # training/, recon_env; _measure beside this script
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

FAST_CONFIG = ROOT / "training" / "configs" / "uav_mappo_fast.json"
SB3_RECIPE = ROOT / "training" / "configs" / "uav_ppo_paper.json"
KEYS = (
    "update_ceiling_agent_steps_per_s",
    "sb3_agent_steps_per_s",
    "marl_agent_steps_per_s",
    "benchmarl_agent_steps_per_s",
    "rllib_agent_steps_per_s",
    "benchmarl_pettingzoo_agent_steps_per_s",
    "jaxmarl_agent_steps_per_s",
    "marl_ippo_agent_steps_per_s",
)


def base_config(quick: bool) -> Any:
    from training.marl import MarlConfig

    d = json.loads(FAST_CONFIG.read_text())
    d.update(tensorboard=False, eval_every=0, stop_at_on_orbit=None)
    if quick:
        d.update(n_envs=8, rollout_steps=8, minibatch_size=128, n_epochs=2)
    return MarlConfig.from_dict(d)


def instrument_team(team: Any, timings: dict[str, float]) -> None:
    """Accumulate the team's step (``environment``) and its hooks' outputs (``hooks``).

    The step is timed as its two parts, ``check_actions`` and ``step_checked`` (``step`` is
    the one after the other; the ParallelEnv checks its own dicts and calls ``step_checked``)."""
    for name, key in (
        ("check_actions", "environment"),
        ("step_checked", "environment"),
        ("reset", "environment"),
        ("api_observations", "hooks"),
        ("rewards", "hooks"),
    ):
        orig = getattr(team, name)

        def wrapped(*args: Any, _orig: Any = orig, _key: str = key, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return _orig(*args, **kwargs)
            finally:
                timings[_key] = timings.get(_key, 0.0) + time.perf_counter() - t0

        setattr(team, name, wrapped)


def _split(total: float, env: float, hooks: float, update: float) -> dict[str, float]:
    """Seconds per part, to the microsecond (a --quick run's parts are a few ms or less)."""
    return {
        "environment": round(env, 6),
        "hooks": round(hooks, 6),
        "rollout_inference": round(max(total - env - hooks - update, 0.0), 6),
        "update": round(update, 6),
        "total": round(total, 6),
    }


# ---------------------------------------------------------------------- trainers
def measure_marl(tc: Any, iterations: int) -> dict[str, dict[str, Any]]:
    """``training.marl`` end to end and its update ceiling, interleaved (one real iteration,
    then the same update on random data of the same size, and so on) so that a change of the
    machine's load during the run affects both alike."""
    from training.marl import Trainer, random_batch

    tr = Trainer(tc)
    tr.iterate()  # warm-up
    batches = {g: random_batch(tr, g) for g in tr.learners}
    for g, flat in batches.items():
        tr.update(g, flat)
    tr.env_timings.clear()
    for k in tr.timings:
        tr.timings[k] = 0.0
    wall, ceiling_wall, frames = 0.0, 0.0, 0
    for _ in range(iterations):
        f0, t0 = tr.frames, time.perf_counter()
        tr.iterate()
        wall += time.perf_counter() - t0
        frames += tr.frames - f0
        t1 = time.perf_counter()
        for g, flat in batches.items():
            tr.update(g, flat)
        ceiling_wall += time.perf_counter() - t1
    agent_steps = frames * tc.agent_steps_per_frame()
    samples = sum(int(b["packed"].shape[0] * b["packed"].shape[1]) for b in batches.values())
    samples *= iterations
    env_t = tr.env_timings
    update = tr.timings["advantage"] + tr.timings["update"]
    return {
        "marl": {
            "agent_steps_per_s": round(agent_steps / wall, 1),
            "agent_steps": agent_steps,
            "split_s": _split(wall, env_t.get("simulate", 0.0), env_t.get("hooks", 0.0), update),
        },
        "update_ceiling": {"agent_steps_per_s": round(samples / ceiling_wall, 1)},
    }


def _cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _layer_shapes(tr: Any) -> list[tuple[str, list[tuple[int, int]]]]:
    """Per learning group of trainer ``tr``: its actor's and critic's (in, out) layer shapes."""
    out = []
    for g, lr in tr.learners.items():
        for net in (lr.policy_net.net, lr.critic_net.net):
            sizes = getattr(net, "sizes", None)
            if sizes is None:  # a set policy: its rho (phi runs per slot; not in the roofline)
                sizes = net.rho.sizes
            out.append((g, list(itertools.pairwise(sizes))))
    return out


def roofline(tr: Any, K: int, reps: int = 20) -> dict[str, Any]:
    """The dense-layer arithmetic of one iteration of K seeds of trainer ``tr``'s sizes and
    the time it takes at the rates torch reaches on this CPU (one thread, as the trainer's
    default): per sample and network, a forward pass is 2 in out FLOPs per layer; the update
    does ``n_epochs`` forward and backward passes (the backward: the weight gradients of
    every layer and the input gradients of all but the first, 2x the forward but the first
    layer's input product) over the samples, the batch a critic pass over every sample (one
    per next sample, about, at resets and the rollout's last step) and the rollout an actor
    pass; every hidden unit of a forward pass is one tanh (the backward's derivatives, the
    environment, the loss and the optimizer left out: the floor is a lower bound).
    ``matmul_gflops``: the best of ``torch.baddbmm`` of K matrices of (minibatch, in) x (in,
    out) over the layers' shapes; ``tanh_per_s``: ``torch.tanh`` of (K, minibatch, 64); both
    per second of this process's CPU time (a loaded machine's wall time would count the
    other processes' turns), so the floor is CPU seconds, as ``cpu_s_per_iteration``."""
    import torch

    tc = tr.tc
    mb = tc.minibatch_size
    flops = {"update": 0.0, "batch": 0.0, "rollout": 0.0}
    tanh = 0.0
    samples = tc.n_envs * tc.rollout_steps
    shapes = _layer_shapes(tr)
    for i, (g, layers) in enumerate(shapes):
        S = samples * tr.n_agents[g]
        fwd = sum(2.0 * a * b for a, b in layers)
        bwd = fwd + sum(2.0 * a * b for a, b in layers[1:])
        hidden = sum(b for _, b in layers[:-1])
        actor = i % 2 == 0
        flops["update"] += K * tc.n_epochs * S * (fwd + bwd)
        flops["batch" if not actor else "rollout"] += K * S * fwd
        tanh += K * S * hidden * (tc.n_epochs + 1)
    best = 0.0
    for _, layers in shapes:
        for a, b in layers:
            x, w, bias = torch.randn(K, mb, a), torch.randn(K, a, b), torch.randn(K, 1, b)
            torch.baddbmm(bias, x, w)
            t0 = _cpu_s()
            for _ in range(reps):
                torch.baddbmm(bias, x, w)
            best = max(best, reps * 2.0 * K * mb * a * b / max(_cpu_s() - t0, 1e-6))
    h = torch.randn(K, mb, 64)
    torch.tanh(h)
    t0 = _cpu_s()
    for _ in range(reps):
        torch.tanh(h)
    tanh_rate = reps * h.numel() / max(_cpu_s() - t0, 1e-6)
    total = sum(flops.values())
    return {
        "gflop_per_iteration": {k: round(v / 1e9, 3) for k, v in flops.items()},
        "tanh_per_iteration": int(tanh),
        "matmul_gflops": round(best / 1e9, 2),
        "tanh_per_s": round(tanh_rate, 1),
        "floor_s_per_iteration": round(total / best + tanh / tanh_rate, 4),
    }


def measure_seeds(tc: Any, K: int, iterations: int) -> dict[str, Any]:
    """``training.marl`` with K seeds in one batch against one seed (``tc.seeds = 1``), the
    same frames per seed, interleaved iteration by iteration (module doc)."""
    import torch

    from training.marl import Trainer

    if isinstance(K, bool) or not isinstance(K, int) or K < 2:
        raise ValueError(f"--seeds {K!r}: the seeds of the batch, an int >= 2")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"--iterations {iterations!r}: an int >= 1")
    trainers = {1: Trainer(tc.replace(seeds=1)), K: Trainer(tc.replace(seeds=K))}
    totals = {k: [0.0, 0.0] for k in trainers}
    loads = [os.getloadavg()[0]]

    def one(k: int) -> tuple[float, float]:
        tr = trainers[k]
        torch.set_num_threads(tr.tc.torch_threads)
        c0, t0 = _cpu_s(), time.perf_counter()
        tr.iterate()
        return time.perf_counter() - t0, _cpu_s() - c0

    for k, tr in trainers.items():  # warm-up, then the counters from zero
        one(k)
        tr.env_timings.clear()
        tr.timings.update(dict.fromkeys(tr.timings, 0.0))
    for _ in range(iterations):
        for k in trainers:
            wall, cpu = one(k)
            totals[k][0] += wall
            totals[k][1] += cpu
        loads.append(os.getloadavg()[0])
    out: dict[str, Any] = {"seeds": K, "iterations": iterations}
    for k, tr in trainers.items():
        split = {"environment": tr.env_timings.get("simulate", 0.0)}
        split.update(tr.timings)
        out[f"seeds_{k}"] = {
            "wall_s_per_iteration": round(totals[k][0] / iterations, 4),
            "cpu_s_per_iteration": round(totals[k][1] / iterations, 4),
            "split_s_per_iteration": {n: round(v / iterations, 4) for n, v in split.items()},
        }
    out["wall_ratio"] = round(totals[K][0] / totals[1][0], 3)
    out["cpu_ratio"] = round(totals[K][1] / totals[1][1], 3)
    out["load_average_min_max"] = [min(loads), max(loads)]
    out["roofline"] = roofline(trainers[K], K)
    floor = out["roofline"]["floor_s_per_iteration"]
    out["roofline"]["floor_over_one_seed_cpu"] = round(floor / (totals[1][1] / iterations), 3)
    return out


def measure_sb3(tc: Any, iterations: int) -> dict[str, Any]:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from recon_env.envs.sb3 import make_vec_env
    from training.marl import set_threads

    set_threads(tc)  # the same threads for every trainer
    venv = make_vec_env(
        "uav",
        tc.n_envs,
        tc.env_config(),
        tc.reward_fn(),
        tc.seed,
        observation_fn=tc.observation,
    )
    timings: dict[str, float] = {}
    instrument_team(venv.team, timings)
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=tc.gamma)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=tc.rollout_steps,
        batch_size=tc.minibatch_size,
        n_epochs=tc.n_epochs,
        learning_rate=tc.learning_rate,
        gamma=tc.gamma,
        gae_lambda=tc.gae_lambda,
        clip_range=tc.clip_epsilon,
        policy_kwargs={"net_arch": list(tc.hidden), "activation_fn": torch.nn.Tanh},
        device="cpu",
        seed=tc.seed,
        verbose=0,
    )
    per_iter = tc.rollout_steps * venv.num_envs
    update = {"s": 0.0}
    orig_train = model.train

    def timed_train() -> None:
        t0 = time.perf_counter()
        orig_train()
        update["s"] += time.perf_counter() - t0

    model.train = timed_train
    model.learn(per_iter)  # warm-up
    timings.clear()
    update["s"] = 0.0
    t0 = time.perf_counter()
    model.learn(per_iter * iterations, reset_num_timesteps=False)
    wall = time.perf_counter() - t0
    agent_steps = per_iter * iterations
    return {
        "agent_steps_per_s": round(agent_steps / wall, 1),
        "agent_steps": agent_steps,
        "split_s": _split(
            wall, timings.get("environment", 0.0), timings.get("hooks", 0.0), update["s"]
        ),
    }


def _teams(env: Any) -> list[Any]:
    """The BatchedTeams under a (possibly serial, wrapped) TorchRL env."""
    while hasattr(env, "base_env"):
        env = env.base_env
    if hasattr(env, "team"):  # recon_env.envs.torchrl.ReconTorchRLEnv
        return [env.team]
    if hasattr(env, "_envs"):  # SerialEnv of PettingZooWrapper(ReconParallelEnv)
        return [t for e in env._envs for t in _teams(e)]
    inner = getattr(env, "_env", None)
    return [inner._team] if hasattr(inner, "_team") else []


def measure_benchmarl(
    tc: Any, iterations: int, folder: Path, backend: str = "native"
) -> dict[str, Any]:
    import torch
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    from recon_env.envs.benchmarl import ReconTask
    from training.marl import set_threads

    set_threads(tc)
    folder.mkdir(parents=True, exist_ok=True)
    task = ReconTask.UAV_ORBIT.get_from_yaml()
    cfg = dict(task.config)
    cfg.update(
        episode_steps=tc.env_config().episode_steps,
        observation=tc.observation,
        reward=tc.reward,
        reward_weights=dict(tc.reward_weights),
        backend=backend,
    )
    task = ReconTask.UAV_ORBIT.get_task(cfg)
    M = tc.env_config().n_uav
    frames = tc.n_envs * tc.rollout_steps  # BenchMARL counts environment steps
    ec = ExperimentConfig.get_from_yaml()
    ec.on_policy_collected_frames_per_batch = frames
    ec.on_policy_n_envs_per_worker = tc.n_envs
    # minibatches of minibatch_size agent-samples = minibatch_size / M environment steps
    ec.on_policy_minibatch_size = max(tc.minibatch_size // M, 1)
    ec.on_policy_n_minibatch_iters = tc.n_epochs * max(frames // ec.on_policy_minibatch_size, 1)
    ec.max_n_frames = frames * (iterations + 1)
    ec.lr, ec.gamma = tc.learning_rate, tc.gamma
    ec.evaluation, ec.render, ec.loggers, ec.create_json = False, False, [], False
    ec.checkpoint_at_end, ec.save_folder = False, str(folder)
    model = MlpConfig.get_from_yaml()
    model.num_cells, model.activation_class = list(tc.hidden), torch.nn.Tanh
    algo = MappoConfig.get_from_yaml()
    exp = Experiment(
        task=task,
        algorithm_config=algo,
        model_config=model,
        critic_model_config=model,
        seed=tc.seed,
        config=ec,
    )
    timings: dict[str, float] = {}
    env = exp.collector.env
    serial = getattr(env, "base_env", None)
    if hasattr(serial, "_start_workers") and serial.is_closed:
        serial.start()  # a SerialEnv builds its environments lazily
    for team in _teams(env):
        instrument_team(team, timings)
    marks: list[tuple[float, dict[str, float], float]] = []
    update = {"s": 0.0}
    orig_loop, orig_process = exp._optimizer_loop, exp.algorithm.process_batch

    def timed(fn: Any) -> Any:
        def inner(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                update["s"] += time.perf_counter() - t0
                marks.append((time.perf_counter(), dict(timings), update["s"]))

        return inner

    exp._optimizer_loop = timed(orig_loop)
    exp.algorithm.process_batch = timed(orig_process)
    t0 = time.perf_counter()
    exp.run()
    wall_all = time.perf_counter() - t0
    # drop the first iteration (warm-up): its update ends at the first mark of iteration 1
    per_iter_marks = max(len(marks) // (iterations + 1), 1)
    t_w, env_w, up_w = marks[per_iter_marks - 1]
    wall = t0 + wall_all - t_w
    env = timings.get("environment", 0.0) - env_w.get("environment", 0.0)
    hooks = timings.get("hooks", 0.0) - env_w.get("hooks", 0.0)
    agent_steps = frames * iterations * M
    return {
        "agent_steps_per_s": round(agent_steps / wall, 1),
        "agent_steps": agent_steps,
        "split_s": _split(wall, env, hooks, update["s"] - up_w),
    }


# ---------------------------------------------------------------------- RLlib
def measure_rllib(tc: Any, iterations: int) -> dict[str, Any]:
    """RLlib PPO on the batched runner (:func:`training.rllib_train.throughput`): the same
    task, sizes and PPO settings, the runner in this process."""
    from training.rllib_train import throughput

    r = throughput(tc, iterations, instrument_team)
    return {
        "agent_steps_per_s": r["agent_steps_per_s"],
        "agent_steps": r["agent_steps"],
        "split_s": _split(r["total"], r["environment"], r["hooks"], r["update"]),
    }


def sb3_time_to_orbit(
    seeds: list[int], target: float, every: int = 262_144, budget: int = 4_000_000
) -> dict[str, Any]:
    """The shipped SB3 recipe (``training/configs/uav_ppo_paper.json``, as ``training.train``
    builds it) trained in chunks of ``every`` timesteps; after each chunk the policy flies the
    held-out ``seeds`` (3000-step paper episodes, outside the timed training) until the mean
    on-orbit fraction reaches ``target``. Returns the training wall time to that point."""
    from training.evaluate import aggregate, evaluate_policy_on_seeds
    from training.export import learned_policy
    from training.sb3_config import TrainConfig
    from training.train import build_model, make_env

    tc = TrainConfig.from_json(SB3_RECIPE).replace(eval_freq=0, tensorboard=False)
    import torch

    torch.set_num_threads(tc.torch_threads)
    venv = make_env(tc)
    model = build_model(tc, venv, None)
    trained, steps, history = 0.0, 0, []
    while steps < budget:
        t0 = time.perf_counter()
        model.learn(every, reset_num_timesteps=steps == 0, progress_bar=False)
        trained += time.perf_counter() - t0
        steps = int(model.num_timesteps)
        res = evaluate_policy_on_seeds(
            learned_policy(model, tc, venv), "uav", seeds, tc.eval_config()
        )
        on_orbit = aggregate(res, "uav")["uav_on_orbit_fraction"]
        history.append({"timesteps": steps, "train_s": round(trained, 1), "on_orbit": on_orbit})
        if on_orbit >= target:
            break
    venv.close()
    reached = history[-1]["on_orbit"] >= target
    return {"s": round(trained, 1) if reached else None, "timesteps": steps, "history": history}


def time_to_orbit(folder: Path) -> dict[str, Any]:
    from training.marl import MarlConfig, train

    tc = MarlConfig.from_json(FAST_CONFIG)
    info = train(tc, folder)
    sb3 = sb3_time_to_orbit(list(tc.eval_seeds), float(tc.stop_at_on_orbit or 0.95))
    return {
        "marl_s": info["time_to_target_s"],
        "marl_frames": info["frames"],
        "marl_final_on_orbit": info["evaluations"][-1]["learned"]["uav_on_orbit_fraction"],
        "sb3_recipe_s": sb3["s"],
        "sb3_recipe_timesteps": sb3["timesteps"],
        "sb3_recipe_history": sb3["history"],
        "seeds": len(tc.eval_seeds),
    }


# ---------------------------------------------------------------------- JaxMARL's IPPO
#: the peer's settings, matched by ``training.marl --algo ippo`` in the same run
JAX_MATCH = {"n_envs": 16, "rollout_steps": 128, "n_epochs": 4, "n_minibatches": 4}


def jaxmarl_skip_reason() -> str | None:
    """Why the JaxMARL column is not measured (None: jax, jaxmarl and optax import)."""
    import importlib.util

    missing = [m for m in ("jax", "jaxmarl", "optax") if importlib.util.find_spec(m) is None]
    if missing:
        return (
            f"not installed: {', '.join(missing)} (pip install -e '.[bench]' adds jax[cpu], "
            "jaxmarl and optax)"
        )
    return None


def measure_jaxmarl(
    n_envs: int, rollout_steps: int, n_epochs: int, n_minibatches: int, hidden: list[int],
    updates: int, seed: int = 0,
) -> dict[str, Any]:  # fmt: skip
    """IPPO on JaxMARL's MPE ``simple_spread`` (3 agents, discrete actions), written after
    JaxMARL's ``baselines/IPPO/ippo_ff_mpe.py``: one policy and one critic MLP (``hidden``,
    tanh, orthogonal initialization) shared by the agents, ``n_envs`` environments x
    ``rollout_steps`` steps per update, GAE (gamma 0.99, lambda 0.95), ``n_epochs`` epochs of
    ``n_minibatches`` minibatches, clipped objective (0.2), value loss 0.5, entropy 0.01, Adam
    (2.5e-4, eps 1e-5) after gradient-norm clipping to 0.5. Collection and update are one
    ``jax.jit``-compiled function (``lax.scan`` over the steps, ``vmap`` over the
    environments); its compilation is timed apart (``compile_s``), then ``updates`` updates
    are timed."""
    import jax
    import jax.numpy as jnp
    import jaxmarl
    import optax

    env = jaxmarl.make("MPE_simple_spread_v3")
    agents = env.agents
    A = len(agents)
    obs_dim = env.observation_space(agents[0]).shape[0]
    n_act = env.action_space(agents[0]).n
    batch = n_envs * A  # one row per agent of each environment
    gamma, lam, clip, vf, ent = 0.99, 0.95, 0.2, 0.5, 0.01

    def init_mlp(key: Any, sizes: list[int], last_gain: float) -> list[Any]:
        layers = []
        for i, (a, b) in enumerate(itertools.pairwise(sizes)):
            key, sub = jax.random.split(key)
            gain = float(np.sqrt(2)) if i < len(sizes) - 2 else last_gain
            w = jax.nn.initializers.orthogonal(gain)(sub, (a, b), jnp.float32)
            layers.append((w, jnp.zeros(b, jnp.float32)))
        return layers

    def mlp(layers: list[Any], x: Any) -> Any:
        for i, (w, b) in enumerate(layers):
            x = x @ w + b
            if i < len(layers) - 1:
                x = jnp.tanh(x)
        return x

    def forward(params: Any, obs: Any) -> tuple[Any, Any]:
        return mlp(params["actor"], obs), mlp(params["critic"], obs)[..., 0]

    opt = optax.chain(optax.clip_by_global_norm(0.5), optax.adam(2.5e-4, eps=1e-5))
    k_actor, k_critic, k_env, k_run = jax.random.split(jax.random.PRNGKey(seed), 4)
    params = {
        "actor": init_mlp(k_actor, [obs_dim, *hidden, n_act], 0.01),
        "critic": init_mlp(k_critic, [obs_dim, *hidden, 1], 1.0),
    }
    obs, env_state = jax.vmap(env.reset)(jax.random.split(k_env, n_envs))

    def rows(d: Any) -> Any:  # {agent: (n_envs, ...)} -> (A n_envs, ...)
        return jnp.concatenate([d[a] for a in agents])

    def env_step(carry: Any, _: Any) -> tuple[Any, Any]:
        params, env_state, obs, key = carry
        key, k_act, k_step = jax.random.split(key, 3)
        x = rows(obs)
        logits, value = forward(params, x)
        action = jax.random.categorical(k_act, logits)
        logp = jax.nn.log_softmax(logits)[jnp.arange(batch), action]
        acts = {a: action[i * n_envs : (i + 1) * n_envs] for i, a in enumerate(agents)}
        obs2, env_state, reward, done, _ = jax.vmap(env.step)(
            jax.random.split(k_step, n_envs), env_state, acts
        )
        step = (x, action, logp, value, rows(reward), rows(done))
        return (params, env_state, obs2, key), step

    def loss_fn(params: Any, mb: Any) -> Any:
        x, action, old_logp, old_value, adv, target = mb
        logits, value = forward(params, x)
        logp_all = jax.nn.log_softmax(logits)
        logp = logp_all[jnp.arange(x.shape[0]), action]
        v_clip = old_value + jnp.clip(value - old_value, -clip, clip)
        v_loss = 0.5 * jnp.maximum((value - target) ** 2, (v_clip - target) ** 2).mean()
        ratio = jnp.exp(logp - old_logp)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip, 1 + clip) * adv).mean()
        entropy = -(jnp.exp(logp_all) * logp_all).sum(-1).mean()
        return pg + vf * v_loss - ent * entropy

    def update(carry: Any, _: Any) -> tuple[Any, Any]:
        params, opt_state, env_state, obs, key = carry
        (params, env_state, obs, key), traj = jax.lax.scan(
            env_step, (params, env_state, obs, key), None, rollout_steps
        )
        x, action, logp, value, reward, done = traj
        _, last_value = forward(params, rows(obs))

        def gae_step(carry: Any, t: Any) -> tuple[Any, Any]:
            adv, next_value = carry
            r, v, d = t
            delta = r + gamma * next_value * (1 - d) - v
            adv = delta + gamma * lam * (1 - d) * adv
            return (adv, v), adv

        _, adv = jax.lax.scan(
            gae_step, (jnp.zeros_like(last_value), last_value), (reward, value, done),
            reverse=True,
        )  # fmt: skip
        data = (x, action, logp, value, adv, adv + value)
        flat = jax.tree.map(lambda a: a.reshape(rollout_steps * batch, *a.shape[2:]), data)

        def epoch(carry: Any, _: Any) -> tuple[Any, Any]:
            params, opt_state, key = carry
            key, sub = jax.random.split(key)
            perm = jax.random.permutation(sub, rollout_steps * batch)
            mbs = jax.tree.map(lambda a: a[perm].reshape(n_minibatches, -1, *a.shape[1:]), flat)

            def minibatch(carry: Any, mb: Any) -> tuple[Any, Any]:
                params, opt_state = carry
                loss, grads = jax.value_and_grad(loss_fn)(params, mb)
                step, opt_state = opt.update(grads, opt_state)
                return (optax.apply_updates(params, step), opt_state), loss

            (params, opt_state), losses = jax.lax.scan(minibatch, (params, opt_state), mbs)
            return (params, opt_state, key), losses

        (params, opt_state, key), losses = jax.lax.scan(
            epoch, (params, opt_state, key), None, n_epochs
        )
        return (params, opt_state, env_state, obs, key), losses.mean()

    @jax.jit
    def run(carry: Any) -> tuple[Any, Any]:
        return update(carry, None)

    carry = (params, opt.init(params), env_state, obs, k_run)
    t0 = time.perf_counter()
    carry, loss = run(carry)  # compiles, then runs one update (the warm-up)
    jax.block_until_ready(loss)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(updates):
        carry, loss = run(carry)
    jax.block_until_ready(loss)
    wall = time.perf_counter() - t0
    agent_steps = updates * rollout_steps * batch
    if not np.isfinite(float(loss)):
        raise RuntimeError("JaxMARL IPPO: the loss is not finite")
    return {
        "agent_steps_per_s": round(agent_steps / wall, 1),
        "agent_steps": agent_steps,
        "compile_s": round(compile_s, 2),
        "wall_s": round(wall, 3),
        "versions": {m: __import__(m).__version__ for m in ("jax", "jaxlib", "jaxmarl", "optax")},
        "task": "MPE simple_spread_v3, 3 agents, discrete actions",
    }


def measure_match(quick: bool) -> dict[str, Any]:
    """``training.marl --algo ippo`` on the UAV group against the JaxMARL IPPO column with the
    same sizes (:data:`JAX_MATCH`, 64x64 tanh, minibatches of a quarter of the iteration),
    one after the other in this run (the JaxMARL one skipped with its reason when absent)."""
    m = dict(JAX_MATCH)
    if quick:
        m.update(n_envs=4, rollout_steps=16, n_epochs=2)
    updates = 1 if quick else 40
    tc = base_config(False)
    per_iter = m["n_envs"] * m["rollout_steps"] * tc.agent_steps_per_frame()
    tc = tc.replace(
        algo="ippo",
        n_envs=m["n_envs"],
        rollout_steps=m["rollout_steps"],
        n_epochs=m["n_epochs"],
        minibatch_size=per_iter // m["n_minibatches"],
    )
    out: dict[str, Any] = {"settings": {**m, "hidden": list(tc.hidden)}}
    marl = measure_marl(tc, 1 if quick else 10)["marl"]
    out["marl_ippo"] = marl
    reason = "not in --quick (XLA compile); run without --quick" if quick else None
    reason = reason or jaxmarl_skip_reason()
    if reason is None:
        jx = measure_jaxmarl(
            m["n_envs"], m["rollout_steps"], m["n_epochs"], m["n_minibatches"],
            list(tc.hidden), updates,
        )  # fmt: skip
        out["jaxmarl"] = jx
        out["marl_over_jaxmarl"] = round(marl["agent_steps_per_s"] / jx["agent_steps_per_s"], 3)
    else:
        out["jaxmarl"] = None
        out["skipped"] = reason
    return out


# ---------------------------------------------------------------------- main
def rllib_skip_reason(quick: bool, no_rllib: bool) -> str | None:
    """Why RLlib is not measured (None: it is)."""
    if no_rllib:
        return "skipped with --no-rllib"
    if quick:
        return "not in --quick (Ray start-up); run without --quick"
    return None


def run(
    quick: bool, with_rllib: bool, with_orbit: bool, rllib_skipped: str | None = None
) -> dict[str, Any]:
    from _measure import machine_info

    tc = base_config(quick)
    iterations = 1 if quick else 5
    result: dict[str, Any] = dict.fromkeys(KEYS)
    result.update(
        {
            "quick": quick,
            "task": "uav group, paper preset, M = 4, UGVs on autopilot",
            "settings": {
                "n_envs": tc.n_envs,
                "rollout_steps": tc.rollout_steps,
                "n_epochs": tc.n_epochs,
                "minibatch_size": tc.minibatch_size,
                "hidden": list(tc.hidden),
                "observation": tc.observation,
                "reward": tc.reward,
                "torch_threads": tc.torch_threads,
                "numba_threads": tc.numba_threads,
                "iterations_timed": iterations,
            },
            "split_s": {},
            "skipped": {},
            "time_to_on_orbit_s": None,
            "load_average_before": list(os.getloadavg()),
            "machine": machine_info(),
        }
    )
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        runs = {
            "marl": lambda: measure_marl(tc, iterations),
            "sb3": lambda: measure_sb3(tc, iterations),
            "benchmarl": lambda: measure_benchmarl(tc, iterations, tmp_path / "benchmarl"),
            "benchmarl_pettingzoo": lambda: measure_benchmarl(
                tc, iterations, tmp_path / "benchmarl_pz", backend="pettingzoo"
            ),
        }
        if with_rllib:
            runs["rllib"] = lambda: measure_rllib(tc, iterations)
        else:
            # the caller's reason, else: --quick leaves it out, or it was asked to
            result["skipped"]["rllib"] = rllib_skipped or rllib_skip_reason(quick, not quick)
        for name, fn in runs.items():
            try:
                out = fn()
            except ImportError as exc:  # an extra that is not installed
                result["skipped"][name] = f"not installed: {exc}"
                continue
            for key, res in out.items() if name == "marl" else [(name, out)]:
                result[f"{key}_agent_steps_per_s"] = res["agent_steps_per_s"]
                if "split_s" in res:
                    result["split_s"][key] = res["split_s"]
                if "note" in res:
                    result["skipped"][f"{key}_note"] = res["note"]
        match = measure_match(quick)
        result["jaxmarl_match"] = match
        if match["jaxmarl"] is None:
            result["skipped"]["jaxmarl"] = match["skipped"]
        else:
            result["jaxmarl_agent_steps_per_s"] = match["jaxmarl"]["agent_steps_per_s"]
        result["marl_ippo_agent_steps_per_s"] = match["marl_ippo"]["agent_steps_per_s"]
        result["split_s"]["marl_ippo"] = match["marl_ippo"]["split_s"]
        result["marl_over_jaxmarl"] = match.get("marl_over_jaxmarl")
        if with_orbit:
            result["time_to_on_orbit_s"] = time_to_orbit(tmp_path / "orbit")
    ceiling, marl = result["update_ceiling_agent_steps_per_s"], result["marl_agent_steps_per_s"]
    result["marl_over_ceiling"] = round(marl / ceiling, 3) if ceiling and marl else None
    result["wall_s"] = round(time.perf_counter() - t_start, 1)
    result["load_average_after"] = list(os.getloadavg())
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes (< 60 s)")
    p.add_argument("--json", help="write the result here")
    p.add_argument("--no-rllib", action="store_true", help="skip RLlib (Ray)")
    p.add_argument(
        "--time-to-orbit", action="store_true", help="also train the fast UAV run to on-orbit"
    )
    p.add_argument("--seeds", type=int, help="only K seeds in one batch against one seed")
    p.add_argument("--iterations", type=int, default=3, help="with --seeds: timed iterations")
    args = p.parse_args(argv)
    if args.seeds is not None:
        try:
            result = measure_seeds(base_config(args.quick), args.seeds, args.iterations)
        except ValueError as exc:
            print(f"training_throughput.py: error: {exc}", file=sys.stderr)
            return 2
        text = json.dumps(result, indent=2)
        print(text)
        if args.json:
            Path(args.json).write_text(text + "\n")
        return 0
    skipped = rllib_skip_reason(args.quick, args.no_rllib)
    result = run(
        args.quick, with_rllib=skipped is None, with_orbit=args.time_to_orbit, rllib_skipped=skipped
    )
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
