"""BenchMARL tasks of recon_env.envs.benchmarl: registration, configs, a tiny experiment each."""

from __future__ import annotations

import sys

import pytest

pytest.importorskip("benchmarl")

from benchmarl.algorithms import IppoConfig, MappoConfig, MasacConfig
from benchmarl.environments import task_config_registry
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models import MlpConfig

from recon_env.envs.benchmarl import CONF_DIR, ReconTask, ReconTaskConfig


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
    assert learners == {"UAV_ORBIT": ("uav",), "UGV_FLOCK": ("ugv",), "TEAM": ("ugv", "uav"),
                        "UAV_ANY": ("uav",), "UGV_ANY": ("ugv",)}  # fmt: skip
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
@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_hydra_entry_point(tmp_path, monkeypatch):
    """The documented command: python -m recon_env.envs.benchmarl algorithm=... task=recon/..."""
    import runpy

    monkeypatch.chdir(tmp_path)
    argv = [
        "recon_env.envs.benchmarl",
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
    runpy.run_module("recon_env.envs.benchmarl", run_name="__main__")  # raises on any failure
    runs = list(tmp_path.glob("ippo_uav_orbit_mlp__*"))
    assert len(runs) == 1 and any(runs[0].rglob("*.csv"))


# ---------------------------------------------------------------- the documented command

from test_readme import BENCHMARL_TINY as TINY_OVERRIDES  # noqa: E402


def run_entry_point(monkeypatch, tmp_path, args):
    import runpy

    monkeypatch.chdir(tmp_path)
    argv = ["recon_env.envs.benchmarl", *args, f"hydra.run.dir={tmp_path}/hydra"]
    monkeypatch.setattr(sys, "argv", argv)
    runpy.run_module("recon_env.envs.benchmarl", run_name="__main__")


@pytest.mark.slow
def test_documented_command_logs_domain_metrics(tmp_path, monkeypatch):
    """The README's command as written (no logger or wandb override), a tiny budget added:
    it runs without the 'without type checks' warning, and every evaluation writes the domain
    metrics through BenchMARL's CSV logger."""
    import re
    import warnings
    from pathlib import Path

    import numpy as np

    from recon_env.envs.benchmarl.evaluation import METRICS

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    line = next(ln for ln in readme.splitlines() if "-m recon_env.envs.benchmarl " in ln)
    args = re.sub(r"#.*", "", line).split()[3:]
    assert args == ["algorithm=mappo", "task=recon/uav_orbit"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run_entry_point(monkeypatch, tmp_path, [*args, *TINY_OVERRIDES])
    assert not [w for w in caught if "without type checks" in str(w.message)]
    (run,) = [p for p in (tmp_path / "hydra").glob("mappo_uav_orbit_mlp__*/*") if p.is_dir()]
    scalars = run / "scalars"
    for name in METRICS:
        rows = np.loadtxt(scalars / f"eval_recon_{name}.csv", delimiter=",", ndmin=2)
        assert rows.shape == (2, 2), name  # evaluations at iterations 0 and 1
        assert np.isfinite(rows).all(), name
    on_orbit = np.loadtxt(scalars / "eval_recon_uav_on_orbit_fraction.csv", delimiter=",")
    assert ((on_orbit[:, 1] >= 0) & (on_orbit[:, 1] <= 1)).all()
    assert not list(run.glob("videos/*"))  # render is off by default
    assert not list(tmp_path.rglob("wandb"))


@pytest.mark.slow
def test_evaluation_video_through_render(tmp_path, monkeypatch):
    """experiment.render=true: has_render is True and the video is the env's frames."""
    import torch

    run_entry_point(
        monkeypatch,
        tmp_path,
        ["algorithm=ippo", "task=recon/uav_orbit", *TINY_OVERRIDES, "experiment.render=true"],
    )
    videos = sorted(tmp_path.rglob("videos/eval_video_*"))
    assert len(videos) == 2
    if videos[0].suffix == ".pt":
        vid = torch.load(videos[0])
        assert vid.dtype == torch.uint8 and vid.shape[:3] == (1, 19, 3)  # the episode less one
        assert vid.shape[-2:] == (240, 240)
        assert vid.float().std() > 0 and not torch.equal(vid[0, 0], vid[0, -1])


@pytest.mark.slow
def test_help_lists_recon_tasks():
    import subprocess

    out = subprocess.run(
        [sys.executable, "-m", "recon_env.envs.benchmarl", "--help"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stdout + out.stderr
    for name in ("recon/uav_orbit", "recon/ugv_flock", "recon/team", "mappo", "max_n_frames"):
        assert name in out.stdout
    assert "qmix" not in out.stdout  # discrete-action algorithms are not offered


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["algorithm=mappo", "task=recon/nope"], "unknown task 'recon/nope'"),
        (["algorithm=mappo", "task="], "unknown task ''"),
        (["algorithm=mappo", "task=../recon/uav_orbit"], "unknown task"),
        (["algorithm=mappo", "task=/recon/uav_orbit"], "unknown task"),
        (["algorithm=mappo", "task=recon/uav_orbit+x"], "unknown task"),
        (["algorithm=mappo"], "task=NAME is required"),
        (["task=recon/team"], "algorithm=NAME is required"),
        (["algorithm=qmix", "task=recon/team"], "'qmix' is not a BenchMARL algorithm for"),
        (["algorithm=MAPPO", "task=recon/team"], "'MAPPO'"),
    ],
)
def test_bad_arguments_one_line_exit_2(capsys, args, match):
    from recon_env.envs.benchmarl.__main__ import main

    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err
    assert err.startswith("python -m recon_env.envs.benchmarl: ") and "Traceback" not in err


def test_task_config_dataclass_found_like_benchmarl_tasks():
    from benchmarl.environments import _get_task_config_class
    from benchmarl.environments.common import _type_check_task_config

    for task in ReconTask:
        assert _get_task_config_class("recon", task.name.lower()) is ReconTaskConfig
    checked = _type_check_task_config("recon", "uav_orbit", {"learners": ["uav"]})
    assert checked["learners"] == ("uav",)
    with pytest.raises(TypeError, match="episode_step"):
        _type_check_task_config("recon", "uav_orbit", {"episode_step": 3})
    with pytest.raises(ValueError, match="learners"):
        _type_check_task_config("recon", "uav_orbit", {"learners": "true"})


def test_experiment_config_defaults():
    from recon_env.envs.benchmarl import SHORT_BUDGET, experiment_config

    cfg = experiment_config()
    assert cfg.loggers == ["csv"] and cfg.max_n_frames == SHORT_BUDGET and not cfg.render
    assert cfg.evaluation_interval % cfg.on_policy_collected_frames_per_batch == 0
    assert experiment_config(max_n_frames=3_000_000).max_n_frames == 3_000_000
    with pytest.raises(ValueError, match="max_frames"):
        experiment_config(max_frames=10)


# ---------------------------------------------------------------- metrics and frames


def orbit_states(config, steps, radius_offset=0.0, uav_gap=None):
    """Global states of UGVs at rest at the origin and UAVs on their orbit about c_hat = 0
    (radius d_m + radius_offset); ``uav_gap``: UAV 1 placed that far from UAV 0 instead."""
    import numpy as np

    N, M = config.n_ugv, config.n_uav
    K1 = steps + 1
    ugv_pos = np.stack([np.arange(N, dtype=float), np.zeros(N)], -1)
    phases = np.linspace(0, 2 * np.pi, M, endpoint=False)
    rows = []
    for k in range(K1):
        ang = phases + 0.01 * k
        r = np.asarray(config.d) + radius_offset
        uav = np.stack([r * np.cos(ang), r * np.sin(ang)], -1)
        if uav_gap is not None:
            uav[1] = uav[0] + [uav_gap, 0.0]
        vel = np.zeros((N, 2))
        vel[0, 0] = 1.0 if k < steps // 2 else 0.0  # one UGV moves for the first half
        rows.append(
            np.concatenate(
                [
                    ugv_pos.ravel(),
                    vel.ravel(),
                    ugv_pos.ravel(),
                    uav.ravel(),
                    np.zeros(2 * M),
                    np.zeros(2),
                    [k / steps],
                ]
            )
        )
    return np.array(rows)


def test_episode_metrics_hand_cases():
    import numpy as np

    from recon_env.envs.benchmarl.evaluation import METRICS, episode_metrics
    from recon_env.sim.config import ReconConfig

    cfg = ReconConfig.paper()
    m = episode_metrics(orbit_states(cfg, 40), cfg)
    assert set(m) == set(METRICS)
    assert m["uav_on_orbit_fraction"] == 1.0
    assert m["uav_radius_error_mean"] == pytest.approx(0.0, abs=1e-9)
    assert m["ugv_convergence_step"] == 19 and m["ugv_converged"] == 1.0
    assert m["ugv_min_distance"] == pytest.approx(1.0)
    off = episode_metrics(orbit_states(cfg, 40, radius_offset=0.2), cfg)
    assert off["uav_on_orbit_fraction"] == 0.0
    assert off["uav_radius_error_mean"] == pytest.approx(0.2)
    close = episode_metrics(orbit_states(cfg, 40, uav_gap=0.05), cfg)
    assert close["uav_near_miss_count"] == 1.0
    assert close["uav_min_separation"] == pytest.approx(0.05)
    # a UAV lost for the whole episode leaves the near miss out
    alive = np.ones((41, cfg.n_uav), dtype=bool)
    alive[:, 1] = False
    assert (
        episode_metrics(orbit_states(cfg, 40, uav_gap=0.05), cfg, uav_alive=alive)[
            "uav_near_miss_count"
        ]
        == 0.0
    )
    still = orbit_states(cfg, 40)
    still[:, 2 * cfg.n_ugv : 4 * cfg.n_ugv] = 0.0
    still[-1, 2 * cfg.n_ugv] = 1.0  # moves at the very end: not converged
    assert episode_metrics(still, cfg)["ugv_converged"] == 0.0
    with pytest.raises(ValueError, match="width"):
        episode_metrics(orbit_states(cfg, 5)[:, :-1], cfg)
    with pytest.raises(ValueError, match="shape"):
        episode_metrics(orbit_states(cfg, 5)[0], cfg)


def test_render_frame_draws_env_zero():
    import numpy as np
    import torch

    from recon_env.envs.benchmarl.evaluation import VIDEO_SIZE_PX, render_frame
    from recon_env.envs.torchrl import ReconTorchRLEnv

    env = ReconTorchRLEnv(n_envs=2, learners=("uav",), seed=0, episode_steps=10)
    with pytest.raises(RuntimeError, match="reset"):
        render_frame(env)
    td = env.reset()
    first = render_frame(env)
    td["uav", "action"] = torch.ones(2, len(env.group_map["uav"]), 1)
    for _ in range(5):
        td = env.step(td)["next"].update({("uav", "action"): td["uav", "action"]})
    later = render_frame(env)
    assert first.shape == later.shape == (VIDEO_SIZE_PX, VIDEO_SIZE_PX, 3)
    assert first.dtype == np.uint8 and not np.array_equal(first, later)
    with pytest.raises(TypeError, match="ReconTorchRLEnv"):
        render_frame(object())
