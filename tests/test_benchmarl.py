"""BenchMARL tasks of recon_env.benchmarl: registration, configs, and a tiny experiment each."""

from __future__ import annotations

import sys

import pytest

pytest.importorskip("benchmarl")

from benchmarl.algorithms import IppoConfig, MappoConfig, MasacConfig
from benchmarl.environments import task_config_registry
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models import MlpConfig

from recon_env.benchmarl import CONF_DIR, ReconTask, ReconTaskConfig


def tiny_experiment_config(tmp_path, on_policy: bool = True) -> ExperimentConfig:
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames = 8
    cfg.on_policy_collected_frames_per_batch = 4
    cfg.on_policy_n_envs_per_worker = 2
    cfg.on_policy_n_minibatch_iters = 1
    cfg.on_policy_minibatch_size = 4
    cfg.off_policy_collected_frames_per_batch = 4
    cfg.off_policy_n_envs_per_worker = 2
    cfg.off_policy_n_optimizer_steps = 1
    cfg.off_policy_train_batch_size = 4
    cfg.off_policy_memory_size = 64
    cfg.evaluation = True
    cfg.evaluation_interval = 4
    cfg.evaluation_episodes = 1
    cfg.render = False
    cfg.loggers = ["csv"]
    cfg.create_json = False
    cfg.save_folder = str(tmp_path)
    cfg.checkpoint_at_end = False
    return cfg


def tiny_experiment(folder, task, algo, **changes):
    """The task with ``changes`` to its yaml config and a tiny experiment of ``algo`` on it
    (MLP actor and critic, seed 0, :func:`tiny_experiment_config` saving to ``folder``)."""
    t = task.get_from_yaml()
    t.config.update(changes)
    t = task.get_task(t.config)
    exp = Experiment(
        task=t,
        algorithm_config=algo.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=tiny_experiment_config(folder),
    )
    return t, exp


def test_tasks_registered_like_benchmarl_tasks():
    for name in ("uav_orbit", "ugv_flock", "team"):
        assert task_config_registry[f"recon/{name}"] is ReconTask[name.upper()]
        assert (CONF_DIR / "task" / "recon" / f"{name}.yaml").is_file()
    learners = {t: ReconTask[t].get_from_yaml().task_config.learners for t in ReconTask.__members__}
    assert learners == {"UAV_ORBIT": ("uav",), "UGV_FLOCK": ("ugv",), "TEAM": ("ugv", "uav")}
    with pytest.raises(ValueError, match="unknown fields"):
        ReconTask.UAV_ORBIT.get_task({"learners": ["uav"], "episode_step": 3})
    with pytest.raises(ValueError, match="learners"):
        ReconTaskConfig(learners=("tank",))


@pytest.mark.parametrize(
    ("task", "algo"),
    [
        (ReconTask.UAV_ORBIT, MappoConfig),
        (ReconTask.UGV_FLOCK, IppoConfig),
        (ReconTask.TEAM, MappoConfig),
        (ReconTask.UAV_ORBIT, MasacConfig),
    ],
)
def test_tiny_experiment(tmp_path, task, algo):
    # episodes of 3 steps end inside the run: partial resets are exercised
    t, exp = tiny_experiment(tmp_path, task, algo, episode_steps=3)
    env = exp.test_env
    assert set(exp.group_map) == set(t.task_config.learners)
    if algo is MappoConfig:
        assert exp.state_spec is not None and "state" in exp.state_spec
    exp.run()
    assert exp.total_frames >= 8
    env.close()


@pytest.mark.parametrize("task", [ReconTask.UAV_ORBIT, ReconTask.TEAM])
def test_pettingzoo_backend_is_the_same_task(tmp_path, task):
    """backend=pettingzoo: TorchRL's PettingZooWrapper over ReconParallelEnv, one env per
    SerialEnv slot; the groups, spaces and state are the native env's."""
    specs = {}
    for backend in ("native", "pettingzoo"):
        (tmp_path / backend).mkdir()
        t, exp = tiny_experiment(
            tmp_path / backend, task, MappoConfig, episode_steps=3, backend=backend
        )
        specs[backend] = {
            g: (exp.observation_spec[g, "observation"].shape, exp.action_spec[g, "action"])
            for g in exp.group_map
        }
        specs[backend]["state"] = exp.state_spec["state"].shape
        exp.run()
        assert exp.total_frames >= 8
        exp.test_env.close()
    native, pz = specs["native"], specs["pettingzoo"]
    assert native.keys() == pz.keys()
    for g in t.task_config.learners:
        assert native[g][0] == pz[g][0]
        assert native[g][1].shape == pz[g][1].shape
        assert (native[g][1].space.low == pz[g][1].space.low).all()
        assert (native[g][1].space.high == pz[g][1].space.high).all()
    assert native["state"] == pz["state"]
    with pytest.raises(ValueError, match="backend"):
        ReconTaskConfig(backend="gym")


def test_hydra_entry_point(tmp_path, monkeypatch):
    """The documented command: python -m recon_env.benchmarl algorithm=... task=recon/..."""
    import runpy

    monkeypatch.chdir(tmp_path)
    argv = [
        "recon_env.benchmarl",
        "algorithm=ippo",
        "task=recon/uav_orbit",
        "task.episode_steps=3",
        "experiment.max_n_frames=4",
        "experiment.on_policy_collected_frames_per_batch=4",
        "experiment.on_policy_n_envs_per_worker=2",
        "experiment.on_policy_minibatch_size=4",
        "experiment.on_policy_n_minibatch_iters=1",
        "experiment.evaluation=false",
        "experiment.loggers=[csv]",
        "experiment.create_json=false",
        f"experiment.save_folder={tmp_path}",
        f"hydra.run.dir={tmp_path}/hydra",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    runpy.run_module("recon_env.benchmarl", run_name="__main__")  # raises on any failure
    runs = list(tmp_path.glob("ippo_uav_orbit_mlp__*"))
    assert len(runs) == 1 and any(runs[0].rglob("*.csv"))
