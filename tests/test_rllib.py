"""Ray RLlib: multi-agent PPO with a policy per group, checkpoint and resume, and the
Ray-backed benchmark. Skipped with a reason when the ``rllib`` extra is not installed."""

import json

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="the rllib extra (ray[rllib]) is not installed")
pytest.importorskip("ray.rllib", reason="the rllib extra (ray[rllib]) is not installed")

from recon_env.envs.rllib import ReconMultiAgentEnv, RLlibModulePolicy, policy_mapping_fn  # noqa: E402
from training.rllib_train import RLlibTrainConfig, train  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_multi_agent_env_wrapper():
    env = ReconMultiAgentEnv({"episode_steps": 5, "ugv_failure": 1, "ugv_failure_step": 2})
    obs, _ = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents) and len(env.possible_agents) == 11
    assert env.observation_spaces["ugv_0"].shape != env.observation_spaces["uav_0"].shape
    assert {policy_mapping_fn(a) for a in env.possible_agents} == {"ugv", "uav"}
    done = False
    while not done:
        acts = {a: env.action_spaces[a].sample() for a in env.agents}
        obs, _, term, trunc, _ = env.step(acts)
        done = term["__all__"] or trunc["__all__"]
    assert "ugv_1" not in env.agents and trunc["__all__"] and not term["__all__"]


def test_env_config_takes_the_keywords_of_every_entry_point():
    """env_config holds ReconParallelEnv's keywords: task options and ReconConfig fields;
    actions are normalized by default (Recon-v1's default), unknown names are a TypeError."""
    from recon_env import TaskOptions

    env = ReconMultiAgentEnv({"episode_steps": 5, "learners": ("uav",)})
    assert env.par_env.config.episode_steps == 5 and env.possible_agents == [
        "uav_0",
        "uav_1",
        "uav_2",
        "uav_3",
    ]
    assert env.action_spaces["uav_0"].high[0] == 1.0
    physical = ReconMultiAgentEnv({"options": TaskOptions(normalize_actions=False)})
    assert physical.action_spaces["ugv_0"].high[0] == physical.par_env.config.alpha_max
    with pytest.raises(TypeError, match="episode_step'") as err:
        ReconMultiAgentEnv({"episode_step": 5})
    assert "episode_steps" in str(err.value) and "normalize_actions" in str(err.value)


@pytest.mark.slow
def test_tiny_run_trains_both_policies_checkpoints_and_resumes(local_ray, tmp_path):
    cfg = RLlibTrainConfig(
        iterations=1,
        episode_steps=40,
        train_batch_size=160,
        minibatch_size=80,
        num_epochs=1,
        num_env_runners=1,
        eval_every=1,
        eval_seeds=(1000,),
        eval_steps=30,
        out=str(tmp_path / "run"),
    )
    first = train(cfg)
    assert first["iteration"] == 1
    # both policies got experience from their own agents (7 UGVs, 4 UAVs per env step)
    trained = first["module_steps_trained"]
    assert trained["ugv"] > 0 and trained["uav"] > 0
    assert set(first["episode_return_mean"]) == {"ugv", "uav"}
    assert set(first["eval"]) == {"learned", "analytic"}
    assert (tmp_path / "run" / "versions.json").exists()
    resumed = train(
        RLlibTrainConfig(**{**cfg.__dict__, "iterations": 2, "resume": first["checkpoint"]})
    )
    assert resumed["iteration"] == 2 and resumed["env_steps"] > first["env_steps"]
    lines = (tmp_path / "run" / "progress.jsonl").read_text().splitlines()
    assert [json.loads(x)["iteration"] for x in lines] == [1, 2]
    # the restored modules act as policies through the reference-policy interface
    from ray.rllib.algorithms.algorithm import Algorithm

    algo = Algorithm.from_checkpoint(resumed["checkpoint"])
    pol = RLlibModulePolicy(algo.get_module("uav"))
    act, _ = pol.predict(np.zeros((3, 24), np.float32))
    assert act.shape == (3, 1) and np.all(np.abs(act) <= 1)
    algo.stop()


@pytest.mark.slow
def test_ray_benchmark_equals_local(local_ray):
    from recon_env.eval.benchmark import run_benchmark

    kw = {"group": "uav", "seeds": [0, 1], "scenarios": ["paper", "ring"], "progress": False}
    kw["overrides"] = {"episode_steps": 120}
    local = run_benchmark("analytic,random", **kw)
    remote = run_benchmark("analytic,random", **kw, use_ray=True)
    drop = {"wall_time_s", "batch_size", "batch_wall_time_s"}
    strip = [{k: v for k, v in row.items() if k not in drop} for row in local.episodes]
    assert strip == [{k: v for k, v in row.items() if k not in drop} for row in remote.episodes]
