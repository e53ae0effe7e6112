"""Ray RLlib: the ParallelEnv wrapper, the batched vector env and env runner, multi-agent PPO
with a policy per group (checkpoint, resume, exported policies), and its CLI. Skipped with a
reason when the ``rllib`` extra is not installed."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="the rllib extra (ray[rllib]) is not installed")
pytest.importorskip("ray.rllib", reason="the rllib extra (ray[rllib]) is not installed")
pytestmark = pytest.mark.ray  # Ray instances: one at a time (tests/conftest.py)

from recon_env import ReconConfig  # noqa: E402
from recon_env.envs.rllib import (  # noqa: E402
    ReconMultiAgentEnv,
    ReconVectorEnv,
    RLlibModulePolicy,
    policy_mapping_fn,
)
from recon_env.envs.rllib_config import batched_env_config  # noqa: E402
from recon_env.task.team import BatchedTeam, TaskOptions  # noqa: E402
from training.rllib_train import (  # noqa: E402
    RLlibTrainConfig,
    analytic_statistics,
    env_config,
    main,
    train,
)

ROOT = Path(__file__).resolve().parent.parent
SMALL = ReconConfig.paper(episode_steps=5)


# ---------------------------------------------------------------------- the ParallelEnv wrapper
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


# ---------------------------------------------------------------------- the batched vector env
def _zeros(env):
    return {
        g: np.zeros((env.num_envs, len(env.names[g]), 2 if g == "ugv" else 1)) for g in env.learners
    }


def test_vector_env_spaces_shapes_auto_reset_and_seeding():
    env = ReconVectorEnv({"config": SMALL, "seed": 3}, num_envs=3, worker_index=1)
    assert env.possible_agents[:2] == ["ugv_0", "ugv_1"] and len(env.possible_agents) == 11
    assert set(env.single_observation_space.spaces) == set(env.possible_agents)
    assert env.single_action_spaces["ugv_0"].shape == (2,)
    assert env.single_action_spaces["uav_3"].high[0] == 1.0
    obs = env.reset_arrays()
    assert obs["ugv"].shape[:2] == (3, 7) and obs["uav"].shape[:2] == (3, 4)
    assert obs["uav"].dtype == np.float32
    first = {g: o.copy() for g, o in obs.items()}
    for k in range(5):
        out = env.step_arrays(_zeros(env))
        ended = k == 4
        assert out["truncated"].tolist() == [ended] * 3 and not out["terminated"].any()
    # the episode ended at episode_steps: the envs were reset in the same step, the final
    # observations are the last ones before the reset
    assert env.team.core.k.tolist() == [0, 0, 0]
    assert not np.array_equal(out["final_obs"]["ugv"], out["obs"]["ugv"])
    # environment b of runner w draws from default_rng([seed, w, b]): the same for a twin,
    # other initial states for another runner or another environment
    twin = ReconVectorEnv({"config": SMALL, "seed": 3}, num_envs=3, worker_index=1)
    other = ReconVectorEnv({"config": SMALL, "seed": 3}, num_envs=3, worker_index=2)
    assert np.array_equal(twin.reset_arrays()["ugv"], first["ugv"])
    assert not np.array_equal(other.reset_arrays()["ugv"], first["ugv"])
    assert not np.array_equal(first["ugv"][0], first["ugv"][1])
    # the second episode continues each environment's generator (not its first draw again)
    assert not np.array_equal(out["obs"]["ugv"], first["ugv"])


def test_vector_env_bad_actions_name_the_agent_and_change_nothing():
    env = ReconVectorEnv({"config": SMALL}, num_envs=2)
    env.reset_arrays()
    before = env.team.core.ugv_pos.copy()
    acts = _zeros(env)
    acts["uav"][1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="'uav_2' of environment 1"):
        env.step_arrays(acts)
    acts["uav"][1, 2, 0] = -np.inf
    with pytest.raises(ValueError, match="uav_2"):
        env.step_arrays(acts)
    with pytest.raises(ValueError, match="ugv"):
        env.step_arrays({**_zeros(env), "ugv": np.zeros((2, 7, 3))})
    with pytest.raises(ValueError, match="missing actions"):
        env.step_arrays({"uav": _zeros(env)["uav"]})
    assert np.array_equal(env.team.core.ugv_pos, before) and env.team.core.k.tolist() == [0, 0]
    # finite actions outside [-1, 1] are clipped (as every entry point does)
    big = {g: a + 50.0 for g, a in _zeros(env).items()}
    one = {g: a + 1.0 for g, a in _zeros(env).items()}
    twin = ReconVectorEnv({"config": SMALL}, num_envs=2)
    twin.reset_arrays()
    assert np.array_equal(env.step_arrays(big)["obs"]["ugv"], twin.step_arrays(one)["obs"]["ugv"])
    with pytest.raises(RuntimeError, match="reset"):
        ReconVectorEnv({"config": SMALL}).step_arrays(_zeros(env))


def test_vector_env_dict_api_matches_the_arrays():
    a = ReconVectorEnv({"config": SMALL, "seed": 1}, num_envs=2)
    b = ReconVectorEnv({"config": SMALL, "seed": 1}, num_envs=2)
    obs_list, infos = a.reset()
    arrays = b.reset_arrays()
    assert len(obs_list) == 2 and infos == [{}, {}]
    assert np.array_equal(obs_list[1]["uav_3"], arrays["uav"][1, 3])
    rng = np.random.default_rng(0)
    for k in range(5):
        acts = {g: rng.uniform(-1, 1, x.shape).astype(np.float32) for g, x in _zeros(a).items()}
        dicts = [
            {n: acts[g][e, i] for g in a.learners for i, n in enumerate(a.names[g])}
            for e in range(2)
        ]
        obs, rew, term, trunc, info = a.step(dicts)
        out = b.step_arrays(acts)
        assert np.array_equal(obs[0]["ugv_6"], out["obs"]["ugv"][0, 6])
        assert rew[1]["uav_0"] == out["reward"]["uav"][1, 0]
        assert trunc[0]["__all__"] is (k == 4) and term[0]["__all__"] is False
    assert np.array_equal(info[0]["final_observation"]["ugv_0"], out["final_obs"]["ugv"][0, 0])
    with pytest.raises(ValueError, match="no action for agent 'uav_3'"):
        a.step([{k: v for k, v in d.items() if k != "uav_3"} for d in dicts])
    with pytest.raises(ValueError, match="1 action dicts for 2"):
        a.step(dicts[:1])


def test_residual_with_zero_output_flies_the_analytic_controllers():
    """A residual group whose network outputs 0 flies its reference controller: the UGVs in
    gain mode, the UAVs in add mode: the closed loop of the analytic team, to the float32
    rounding of the observations the reference reads (as for a residual policy file)."""
    res = {
        "ugv": {"reference": "analytic", "scale": 1.0, "mode": "gain"},
        "uav": {"reference": "analytic", "scale": 0.25, "mode": "add"},
    }
    cfg = ReconConfig.paper(episode_steps=50)
    env = ReconVectorEnv({"config": cfg, "residual": res, "seed": 2}, num_envs=2)
    env.reset_arrays()
    closed = BatchedTeam(cfg.replace(avoidance_trigger="cpa"), 2, learners=())
    closed.reset([np.random.default_rng([2, 0, b]) for b in range(2)])
    for _ in range(20):
        env.step_arrays(_zeros(env))
        closed.step({})
    assert np.allclose(env.team.core.ugv_vel, closed.core.ugv_vel, rtol=1e-5, atol=1e-6)
    assert np.allclose(env.team.core.uav_pos, closed.core.uav_pos, rtol=1e-5, atol=1e-6)
    assert not np.allclose(env.team.core.ugv_vel[0], env.team.core.ugv_vel[1])


@pytest.mark.parametrize(
    ("changes", "error", "match"),
    [
        ({"bogus": 1}, TypeError, "unknown key.*'bogus'"),
        ({"config": {"episode_steps": 5}}, TypeError, "ReconConfig"),
        ({"learners": ("ufo",)}, ValueError, "ufo"),
        ({"options": TaskOptions(normalize_actions=False)}, ValueError, "normalize_actions"),
        ({"seed": -1}, ValueError, "seed"),
        ({"seed": True}, ValueError, "seed"),
        ({"seed": "3"}, ValueError, "seed"),
        ({"residual": {"ugv": {"reference": "analytic", "scale": "1"}}}, ValueError, "scale"),
        ({"residual": {"ugv": {"reference": "analytic", "scale": math.nan}}}, ValueError, "ugv"),
        ({"residual": {"ugv": {"reference": "analytic", "scale": True}}}, ValueError, "ugv"),
        ({"residual": {"ugv": {"reference": "learned", "scale": 1.0}}}, ValueError, "ugv"),
        (
            {"residual": {"uav": {"reference": "analytic", "scale": 1.0, "mode": "x"}}},
            ValueError,
            "uav",
        ),
        (
            {"learners": ("uav",), "residual": {"ugv": {"reference": "analytic", "scale": 1}}},
            ValueError,
            "not a learner",
        ),
        ({"obs_norm": {"uav": {"mean": [0.0]}}}, ValueError, "obs_norm"),
        ({"obs_norm": {"uav": {"mean": [0.0], "var": [-1.0]}}}, ValueError, "var"),
        ({"obs_norm": {"uav": {"mean": [math.inf], "var": [1.0]}}}, ValueError, "mean"),
        ({"reward_scale": {"uav": 0}}, ValueError, "reward_scale"),
        ({"reward_scale": {"uav": math.inf}}, ValueError, "reward_scale"),
        ({"reward_scale": {"uav": "2"}}, ValueError, "reward_scale"),
        ({"num_threads": 0}, ValueError, "num_threads"),
        ({"ledger": "/no/such/folder"}, ValueError, "ledger"),
        ({"ledger": ""}, ValueError, "ledger"),
        ({"ledger": 3}, ValueError, "ledger"),
        ({"num_threads": "2"}, ValueError, "num_threads"),
        ({"num_threads": True}, ValueError, "num_threads"),
    ],
)
def test_batched_env_config_refuses_bad_values_naming_them(changes, error, match):
    with pytest.raises(error, match=match):
        batched_env_config({"config": SMALL, **changes})


def test_batched_env_config_takes_numpy_ints_and_extreme_scales_and_returns_plain_values():
    spec = batched_env_config(
        {
            "config": SMALL,
            "seed": np.int64(7),
            "num_threads": np.int32(2),
            "reward_scale": {"uav": 1e308},
            "residual": {"ugv": {"reference": "analytic", "scale": 1}},
        }
    )
    assert type(spec["seed"]) is int and type(spec["num_threads"]) is int
    assert (spec["seed"], spec["num_threads"], spec["reward_scale"]) == (7, 2, {"uav": 1e308})
    assert spec["learners"] == ("ugv", "uav") and spec["ledger"] is None
    for bad in ({"uav": -1e-300}, {"uav": np.nan}, {"uav": None}):
        with pytest.raises(ValueError, match=r"reward_scale.*'uav'"):
            batched_env_config({"config": SMALL, "reward_scale": bad})


def test_batched_env_config_is_checked_without_importing_ray():
    code = (
        "import sys\n"
        "from recon_env.envs.rllib_config import batched_env_config\n"
        "batched_env_config({'seed': 3})\n"
        "assert not [m for m in sys.modules if m == 'ray' or m.startswith('ray.')]\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]


def test_vector_env_refuses_bad_sizes():
    for n in (0, -1, True, 2.0, "4"):
        with pytest.raises(ValueError, match="num_envs"):
            ReconVectorEnv({"config": SMALL}, num_envs=n)


@pytest.mark.slow
def test_runner_ends_the_episode_of_an_agent_that_leaves_and_restarts_it_with_the_next():
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.rllib.utils.metrics import NUM_AGENT_STEPS_SAMPLED

    from recon_env.envs.rllib_runner import ReconEnvRunner

    # ugv_1 fails after 2 steps, uav_0 is lost after 4, episodes of 6 steps; 2 chunks of 9
    cfg = ReconConfig.paper(
        episode_steps=6, ugv_failure=1, ugv_failure_step=2, uav_lost=0, uav_lost_step=4
    )
    specs = {g: RLModuleSpec(model_config={"fcnet_hiddens": [8]}) for g in ("ugv", "uav")}
    config = (
        PPOConfig()
        .environment("recon_batched", env_config={"config": cfg, "seed": 1})
        .env_runners(
            env_runner_cls=ReconEnvRunner,
            num_env_runners=0,
            num_envs_per_env_runner=2,
            rollout_fragment_length=9,
        )
        .multi_agent(policies={"ugv", "uav"}, policy_mapping_fn=policy_mapping_fn)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs=specs))
    )
    runner = ReconEnvRunner(config=config)
    chunks = [runner.sample(), runner.sample()]
    metrics = runner.get_metrics()
    # (t_started, length, terminated, truncated) of each agent's chunks per environment
    shape = {}
    for c, episodes in enumerate(chunks):
        for e in episodes:
            b = int(e.id_.split(":")[2])
            shape.setdefault((c, b, e.agent_id), []).append(
                (e.t_started, len(e), e.is_terminated, e.is_truncated)
            )
            assert len(e.observations) == len(e) + 1 and np.isfinite(e.get_rewards()).all()
    for b in (0, 1):
        # steps 0-5: the first episode; 6-8 and 9-11: the second; 12-17: the third
        assert shape[(0, b, "ugv_0")] == [(0, 6, False, True), (0, 3, False, False)]
        assert shape[(1, b, "ugv_0")] == [(3, 3, False, True), (0, 6, False, True)]
        assert shape[(0, b, "ugv_1")] == [(0, 2, True, False), (0, 2, True, False)]
        assert shape[(1, b, "ugv_1")] == [(0, 2, True, False)]  # no chunk while it is down
        assert shape[(0, b, "uav_0")] == [(0, 4, True, False), (0, 3, False, False)]
        assert shape[(1, b, "uav_0")] == [(3, 1, True, False), (0, 4, True, False)]
    # the sampled agent steps count the steps each agent acted in (2 chunks x 2 envs)
    steps = {a: v.peek() for a, v in metrics[NUM_AGENT_STEPS_SAMPLED].items()}
    assert (steps["ugv_0"], steps["ugv_1"], steps["uav_0"]) == (36, 2 * 6, 2 * 12)


# ---------------------------------------------------------------------- the training task
def _tiny_task(tmp_path, **extra):
    """A tiny team task: both groups (UGVs residual), 4 envs x 8 steps."""
    fields = json.loads((ROOT / "training/configs/ugv_uav_mappo_team.json").read_text())
    fields.update(
        n_envs=4,
        rollout_steps=8,
        minibatch_size=64,
        n_epochs=1,
        total_frames=64,
        env_overrides={"episode_steps": 12},
        eval_seeds=[1000],
        eval_steps=20,
    )
    fields.update(extra)
    path = tmp_path / "task.json"
    path.write_text(json.dumps(fields))
    return str(path)


def test_statistics_are_deterministic_and_finite(tmp_path):
    cfg = RLlibTrainConfig(config=_tiny_task(tmp_path))
    tc = cfg.task()
    a, b = analytic_statistics(tc, 6), analytic_statistics(tc, 6)
    assert a == b and set(a["obs_norm"]) == {"ugv", "uav"}
    for g in ("ugv", "uav"):
        assert np.all(np.isfinite(a["obs_norm"][g]["var"])) and a["reward_scale"][g] > 0
    spec = batched_env_config(env_config(tc, a))
    assert spec["residual"]["ugv"]["mode"] == "gain" and "uav" not in spec["residual"]
    env = ReconVectorEnv(env_config(tc, a), num_envs=2)
    assert env.single_observation_spaces["ugv_0"].high[0] == 10.0  # normalized and clipped
    assert np.abs(env.reset_arrays()["uav"]).max() <= 10.0


def test_workers_get_the_tasks_kernel_threads(tmp_path):
    from training.rllib_train import worker_env_vars

    assert worker_env_vars(RLlibTrainConfig(config=_tiny_task(tmp_path)).task()) == {
        "RECON_ENV_NUM_THREADS": "1"
    }
    none = RLlibTrainConfig(config=_tiny_task(tmp_path, numba_threads=None)).task()
    assert worker_env_vars(none) == {}


def test_residual_uav_needs_the_default_observation(tmp_path):
    cfg = RLlibTrainConfig(config=_tiny_task(tmp_path, residual=["ugv", "uav"]))
    with pytest.raises(ValueError, match="default observation"):
        env_config(cfg.task())


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--config", "nowhere.json"], "no such file"),
        (["--set", "n_envs"], "FIELD=VALUE"),
        (["--set", "n_envs=0"], "n_envs"),
        (["--set", "bogus=1"], "bogus"),
        (["--num-env-runners", "-1"], "num_env_runners"),
        (["--total-frames", "0"], "total_frames"),
        (["--stop-at-on-orbit", "nan"], "stop_at_on_orbit"),
        (["--stop-at-on-orbit", "1.5"], "stop_at_on_orbit"),
        (["--out", ""], "out"),
        (["--resume", "nowhere"], "no checkpoint"),
    ],
)
def test_cli_refuses_bad_arguments_with_one_line(argv, match, tmp_path, capsys):
    assert main([*argv] if "--out" in argv else [*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err
    assert not (tmp_path / "o").exists()  # nothing written


def test_cli_refuses_to_overwrite_a_run(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "progress.jsonl").write_text("{}\n")
    assert main(["--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert (out / "progress.jsonl").read_text() == "{}\n"


# ---------------------------------------------------------------------- training
@pytest.fixture(scope="module")
def local_ray():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.mark.slow
def test_tiny_run_trains_both_groups_exports_and_resumes(local_ray, tmp_path):
    """The documented command in small: both modules train on their agents' chunks, every
    sampled batch is trained once (the ledger), the policies load as policy files, and a
    resumed run goes on from the checkpoint's frame counter."""
    from recon_env.policies.policy_file import load_policy

    task = _tiny_task(tmp_path)
    out = tmp_path / "run"
    cfg = RLlibTrainConfig(config=task, out=str(out), stats_steps=5, ledger=True)
    first = train(cfg)
    assert first["iteration"] == 2 and first["frames"] == 64 and first["agent_steps"] == 64 * 11
    assert set(first["final"]) == {"learned", "analytic"}
    assert "uav_on_orbit_fraction" in first["final"]["learned"]
    # one batch per iteration, each trained once
    sampled = [
        json.loads(x)["batch"]
        for f in sorted((out / "ledger").glob("runner-*.jsonl"))
        for x in f.read_text().splitlines()
    ]
    trained = [
        b
        for x in (out / "ledger/learner.jsonl").read_text().splitlines()
        for b in json.loads(x)["batches"]
    ]
    assert len(sampled) == 2 and sorted(sampled) == sorted(trained)
    pol = load_policy(out / "policy_ugv", normalize_actions=True)
    assert pol.metadata["residual"]["mode"] == "gain" and pol.metadata["obs_norm"] is not None
    resumed = train(
        RLlibTrainConfig(config=task, out=str(out), resume=str(out), total_frames=96, stats_steps=5)
    )
    assert resumed["iteration"] == 3 and resumed["frames"] == 96
    lines = [json.loads(x) for x in (out / "progress.jsonl").read_text().splitlines()]
    assert [x["iteration"] for x in lines] == [1, 2, 3]
    assert [x["frames"] for x in lines] == [32, 64, 96]


@pytest.mark.slow
def test_module_policy_acts_through_the_reference_interface(local_ray, tmp_path):
    from ray.rllib.algorithms.algorithm import Algorithm

    out = tmp_path / "run"
    train(
        RLlibTrainConfig(config=_tiny_task(tmp_path, total_frames=32), out=str(out), stats_steps=5)
    )
    algo = Algorithm.from_checkpoint(str(out / "checkpoints" / "last"))
    pol = RLlibModulePolicy(algo.get_module("uav"))
    act, _ = pol.predict(
        np.zeros((3, algo.get_module("uav").observation_space.shape[0]), np.float32)
    )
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


@pytest.mark.slow
def test_cli_runs_in_a_subprocess_help():
    out = subprocess.run(
        [sys.executable, "-m", "training.rllib_train", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert out.returncode == 0 and "--num-env-runners" in out.stdout


# ---------------------------------------------------------------------- faults
def _ledgers(out):
    sampled = {}
    for f in sorted((out / "ledger").glob("runner-*.jsonl")):
        for x in f.read_text().splitlines():
            row = json.loads(x)
            sampled[row["batch"]] = row
    trained = [
        (b, steps)
        for x in (out / "ledger/learner.jsonl").read_text().splitlines()
        for b, steps in json.loads(x)["batches"].items()
    ]
    return sampled, trained


@pytest.mark.slow
def test_killed_env_runner_is_restarted_and_no_batch_is_lost_or_duplicated(local_ray, tmp_path):
    """An env runner killed (SIGKILL of its process) after the first iteration: the run goes
    on with the other runner, Ray restarts the killed one (a new process that samples for the
    last iteration; three iterations: both runners, the kill's, the restarted one's), and
    every batch a runner handed out was trained on exactly once (counted by the runners' and
    the learner's ledgers)."""
    import os
    import signal
    import time

    killed, healthy, threads = [], [], []

    def on_iteration(algo, record):
        group = algo.env_runner_group
        if record["iteration"] == 2:  # Ray restarts the actor; wait for it (slow under load)
            deadline = time.monotonic() + 300
            while group.num_healthy_remote_workers() < 2 and time.monotonic() < deadline:
                algo.restore_env_runners(group)  # what each iteration's start does
                time.sleep(1.0)
        pids = group.foreach_env_runner(lambda w: os.getpid(), local_env_runner=False)
        healthy.append((record["iteration"], group.num_healthy_remote_workers(), sorted(pids)))
        threads.extend(
            group.foreach_env_runner(
                lambda w: os.environ.get("RECON_ENV_NUM_THREADS"), local_env_runner=False
            )
        )
        if record["iteration"] == 1:
            killed.append(pids[0])
            os.kill(pids[0], signal.SIGKILL)

    out = tmp_path / "run"
    task = _tiny_task(tmp_path, total_frames=3 * 64)  # 2 runners x 4 envs x 8 steps a round
    cfg = RLlibTrainConfig(
        config=task,
        out=str(out),
        num_env_runners=2,
        stats_steps=5,
        ledger=True,
        checkpoint_every=0,
    )
    record = train(cfg, on_iteration)
    assert killed and record["frames"] >= 3 * 64
    _, n_healthy, pids = healthy[-1]
    assert n_healthy == 2 and killed[0] not in pids  # restarted: a new process
    assert set(threads) == {"1"}  # the task's numba_threads in every runner, restarted too
    sampled, trained = _ledgers(out)
    ids = [b for b, _ in trained]
    assert len(ids) == len(set(ids))  # nothing trained twice
    assert set(ids) == set(sampled)  # nothing handed out and not trained
    assert {row["pid"] for row in sampled.values()} >= {killed[0], *pids}
    new = set(pids) - {p for _, _, before in healthy[:1] for p in before}
    assert any(row["pid"] in new for row in sampled.values())  # the restarted one sampled
    assert sum(steps for _, steps in trained) == record["frames"]
    assert all(sampled[b]["env_steps"] == steps for b, steps in trained)


@pytest.mark.parametrize(
    ("folders", "found"),
    [
        ({"last": True, "last.tmp": True, "last.old": True}, "last"),  # after the renames
        ({"last.tmp": True, "last.old": True}, "last.tmp"),  # killed between the renames
        ({"last.tmp": False, "last.old": True}, "last.old"),  # a first rename, tmp unfinished
        ({"last.tmp": False}, None),  # no complete checkpoint
    ],
)
def test_the_last_checkpoint_survives_a_kill_at_any_point_of_its_replacement(
    tmp_path, folders, found
):
    """checkpoint() writes last.tmp (its trainer state last), renames last to last.old and
    last.tmp to last: a run killed between the two renames resumes from the complete one."""
    from training.rllib_train import last_checkpoint

    for name, complete in folders.items():
        (tmp_path / "checkpoints" / name).mkdir(parents=True)
        if complete:
            (tmp_path / "checkpoints" / name / "trainer_state.json").write_text(json.dumps(name))
    last = last_checkpoint(tmp_path)
    assert last == tmp_path / "checkpoints" / "last"
    if found is None:
        assert not last.exists()
    else:
        assert json.loads((last / "trainer_state.json").read_text()) == found


@pytest.mark.slow
def test_killed_learner_resumes_from_its_checkpoint_with_the_frame_counter(tmp_path):
    """The driver (learner) killed mid-run: ``--resume`` goes on from the last checkpoint;
    the iterations and frames of progress.jsonl go on from there, each iteration once."""
    import os
    import signal
    import time

    out = tmp_path / "run"
    task = _tiny_task(tmp_path, total_frames=10**6)
    cmd = [sys.executable, "-m", "training.rllib_train", "--config", task, "--out", str(out)]
    cmd += ["--stats-steps", "5", "--num-cpus", "1"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    progress = out / "progress.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        if progress.exists() and len(progress.read_text().splitlines()) >= 2:
            break
        assert proc.poll() is None, "the run ended before it was killed"
        time.sleep(0.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    state = json.loads((out / "checkpoints/last/trainer_state.json").read_text())
    done = [json.loads(x) for x in progress.read_text().splitlines()]
    assert state["iteration"] >= 2 and state["frames"] == 32 * state["iteration"]
    target = 32 * (state["iteration"] + 2)
    cmd += ["--resume", str(out), "--total-frames", str(target)]
    assert subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, timeout=600).returncode == 0
    lines = [json.loads(x) for x in progress.read_text().splitlines()]
    after = lines[len(done) :]
    assert [x["iteration"] for x in after] == [state["iteration"] + 1, state["iteration"] + 2]
    assert [x["frames"] for x in after] == [32 * x["iteration"] for x in after]
    assert all(x["frames"] == 32 * x["iteration"] for x in lines)
    its = [x["iteration"] for x in lines]
    assert its == sorted(set(its))  # no iteration counted twice


# ---------------------------------------------------------------------- training.marl on Ray
@pytest.mark.slow
def test_marl_collected_by_ray_actors_survives_a_killed_collector(local_ray, tmp_path):
    """training.marl_ray: two collector actors, one killed (SIGKILL) after the first
    iteration; Ray restarts it, its batch is asked again, and every iteration trains on one
    batch of each collector (ids distinct), the frames counted once."""
    import os
    import signal

    from training.marl_config import MarlConfig
    from training.marl_ray import train as marl_ray_train

    fields = json.loads((ROOT / "training/configs/uav_mappo_fast.json").read_text())
    fields.update(
        n_envs=4,
        rollout_steps=8,
        minibatch_size=32,
        n_epochs=1,
        total_frames=3 * 64,  # the kill's iteration and two after it (the same new process)
        env_overrides={"episode_steps": 12},
        eval_seeds=[1000],
        eval_steps=20,
        eval_every=0,
        stop_at_on_orbit=None,
        tensorboard=False,
    )
    tc = MarlConfig.from_dict(fields)
    killed = []

    def on_iteration(actors, row):
        if row["iteration"] == 0:
            pid = ray.get(actors[1].pid.remote())
            killed.append(pid)
            os.kill(pid, signal.SIGKILL)

    record = marl_ray_train(
        tc, tmp_path / "run", collectors=2, on_iteration=on_iteration, mode="replicate"
    )
    lines = [json.loads(x) for x in (tmp_path / "run/progress.jsonl").read_text().splitlines()]
    assert [x["frames"] for x in lines] == [64, 128, 192]
    ids = [b for x in lines for b in x["batches"]]
    assert len(ids) == 6 and len(set(ids)) == 6
    assert all([b.split(":")[0] for b in x["batches"]] == ["0", "1"] for x in lines)
    later = {b.split(":")[1] for x in lines[1:] for b in x["batches"] if b.startswith("1:")}
    assert str(killed[0]) not in later and len(later) == 1  # a new process, after the kill
    assert "uav_on_orbit_fraction" in record["learned"]


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--collectors", "0"], "--collectors"),
        (["--collectors", "-2"], "--collectors"),
        (["--set", "n_envs=0"], "n_envs"),
        (["--set", "bogus=1"], "bogus"),
        (["--set", "seeds=2"], "seeds"),
    ],
)
def test_marl_ray_cli_refuses_bad_arguments_with_one_line(argv, match, tmp_path, capsys):
    from training.marl_ray import main as marl_ray_main

    config = str(ROOT / "training/configs/uav_mappo_fast.json")
    out = tmp_path / "o"
    assert marl_ray_main(["--config", config, "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err and not out.exists()
    assert marl_ray_main(["--config", str(tmp_path / "none.json"), "--out", str(out)]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.slow
def test_throughput_column_measures_the_batched_runner(local_ray):
    """benchmarks/training_throughput.py's RLlib column: the same task and sizes as
    training.marl's (--quick's: 8 envs x 8 steps x 4 UAVs), the team's step instrumented."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "training_throughput", ROOT / "benchmarks/training_throughput.py"
    )
    tt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tt)
    res = tt.measure_rllib(tt.base_config(True), 1)
    assert res["agent_steps"] == 8 * 8 * 4 and res["agent_steps_per_s"] > 0
    split = res["split_s"]
    assert split["environment"] > 0 and split["update"] > 0
    assert split["total"] >= split["environment"] + split["update"]
