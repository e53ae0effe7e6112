"""The multi-agent PPO trainer (training.marl): tiny budgets, properties of the run folder."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from recon_env.eval.benchmark import run_benchmark  # noqa: E402
from recon_env.policies.policy_file import load_policy  # noqa: E402
from training.evaluate import GROUP_METRICS  # noqa: E402
from training.marl import MarlConfig, Trainer, main, train  # noqa: E402


@pytest.fixture(autouse=True)
def _default_threads():
    """The trainer sets the process's kernel threads (numba_threads); restore the default."""
    yield
    from recon_env.sim import threads

    threads.set_num_threads(None)


TINY = {
    "n_envs": 4,
    "rollout_steps": 8,
    "total_frames": 64,  # 2 iterations
    "minibatch_size": 64,
    "n_epochs": 2,
    "env_overrides": {"episode_steps": 12},
    "eval_overrides": {"episode_steps": 30},
    "eval_seeds": [1000, 1001],
    "tensorboard": False,
}


def test_config_validation():
    with pytest.raises(ValueError, match="unknown fields"):
        MarlConfig.from_dict({"learning_rat": 1e-3})
    with pytest.raises(ValueError, match="algo"):
        MarlConfig(algo="ppo")
    with pytest.raises(ValueError, match="groups"):
        MarlConfig(groups=("uav", "uav"))
    with pytest.raises(ValueError, match="gamma"):
        MarlConfig(gamma=1.5)
    with pytest.raises(ValueError, match="unknown field"):
        MarlConfig(env_overrides={"no_such_field": 1})
    with pytest.raises(ValueError, match="uav_shaped"):
        MarlConfig(groups=("ugv",), reward="uav_shaped")
    tc = MarlConfig.from_dict({"groups": ["ugv", "uav"], "hidden": [32]})
    assert tc.groups == ("ugv", "uav") and tc.hidden == (32,)
    assert MarlConfig.from_dict(tc.to_dict()) == tc


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ippo", "mappo"])
def test_tiny_run_saves_resumes_and_benchmarks(tmp_path, algo):
    out = tmp_path / algo
    tc = MarlConfig.from_dict({**TINY, "algo": algo, "groups": ["uav", "ugv"]})
    info = train(tc, out)
    assert info["frames"] == 64 and info["agent_steps"] == 64 * (4 + 7)
    assert info["wall_time_s"] > 0 and set(info["time_split_s"]) == {
        "environment",
        "hooks",
        "rollout_inference",
        "advantage",
        "update",
    }
    saved = json.loads((out / "train_info.json").read_text())
    assert saved["wall_time_s"] == info["wall_time_s"]
    ev = json.loads((out / "evaluation.json").read_text())
    assert ev["seeds"] == [1000, 1001]
    keys = set(GROUP_METRICS["uav"]) | set(GROUP_METRICS["ugv"])
    assert set(ev["learned"]) == keys and set(ev["analytic"]) == keys
    assert ev["analytic"]["uav_on_orbit_fraction"] is not None
    assert len((out / "progress.csv").read_text().splitlines()) == 3  # header + 2 iterations

    # resume: continues from the checkpoint's counters up to the new budget
    ckpt = out / "checkpoints" / "last.pt"
    with pytest.raises(ValueError, match=r"learning_rate"):
        train(tc.replace(learning_rate=1e-2), tmp_path / "other", resume=ckpt)
    bigger = tc.replace(total_frames=96)
    info2 = train(bigger, out, resume=ckpt)
    assert info2["start_frames"] == 64 and info2["frames"] == 96

    # the saved policies load as predict(obs) policies and run in the benchmark
    for g in ("uav", "ugv"):
        policy = load_policy(out / f"policy_{g}", normalize_actions=True)
        assert policy.group == g
        obs = np.zeros((3, policy.input_dim), dtype=np.float32)
        act, _ = policy.predict(obs)
        assert act.shape == (3, 1 if g == "uav" else 2) and np.all(np.abs(act) <= 1)
        res = run_benchmark(
            {"learned": load_policy(out / f"policy_{g}")},
            group=g,
            seeds=[0],
            overrides={"episode_steps": 20},
            plots=False,
            progress=False,
        )
        assert res is not None


def test_threads_are_what_the_config_says():
    from recon_env.sim import threads
    from training.marl import set_threads

    try:
        set_threads(MarlConfig(torch_threads=1, numba_threads=1))
        assert torch.get_num_threads() == 1 and threads.get_num_threads() == 1
    finally:
        threads.set_num_threads(None)


@pytest.mark.slow
def test_same_seed_same_run():
    tc = MarlConfig.from_dict({**TINY, "groups": ["uav"], "total_frames": 32})

    def weights() -> list[np.ndarray]:
        tr = Trainer(tc)
        tr.iterate()
        return [w for layer in tr.learners["uav"].layers() for w in layer]

    a, b = weights(), weights()
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    other = Trainer(tc.replace(seed=1))
    other.iterate()
    assert not np.array_equal(other.learners["uav"].layers()[0][0], a[0])


@pytest.mark.slow
def test_failed_agents_left_out_of_the_update():
    tc = MarlConfig.from_dict(
        {
            **TINY,
            "groups": ["ugv"],
            "algo": "ippo",
            "env_overrides": {"episode_steps": 50, "ugv_failure": 1, "ugv_failure_step": 2},
        }
    )
    tr = Trainer(tc)
    data = tr.collect()
    batch = tr.batch("ugv", data)
    packed, cols = batch["packed"], batch["cols"]
    B, T, N = tc.n_envs, tc.rollout_steps, 7
    assert packed.shape[:2] == (1, B * T * N)
    weight = packed[..., cols["weight"][0]]
    # UGV 1 acts in steps 0 and 1 (its mask turns False once it has failed at step 2)
    assert int(weight.sum()) == B * T * N - B * (T - 2)
    assert torch.isfinite(packed).all()
    before = [p.detach().clone() for p in tr.learners["ugv"].params]
    # a failed agent's samples carry no gradient: any advantage there changes nothing
    poisoned = packed.clone()
    a = cols["advantage"][0]
    poisoned[..., a] = torch.where(weight > 0, packed[..., a], torch.full_like(weight, 1e6))
    tr2 = Trainer(tc)
    tr2.collect()
    tr.update("ugv", batch)
    tr2.update("ugv", {"packed": poisoned, "cols": cols})
    after = tr.learners["ugv"].params
    assert any(not torch.equal(x, y) for x, y in zip(before, after, strict=True))
    assert all(torch.equal(x, y) for x, y in zip(after, tr2.learners["ugv"].params, strict=True))


def test_shipped_configs():
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    paths = sorted((root / "training" / "configs").glob("*ppo*.json"))
    paths = [p for p in paths if "mappo" in p.stem or "ippo" in p.stem]
    assert root / "training" / "configs" / "uav_mappo_fast.json" in paths
    for path in paths:
        tc = MarlConfig.from_json(path)
        assert path.stem.startswith(f"{'_'.join(tc.groups)}_{tc.algo}")
    fast = MarlConfig.from_json(root / "training" / "configs" / "uav_mappo_fast.json")
    assert fast.eval_seeds == tuple(range(1000, 1020)) and fast.eval_config().episode_steps == 3000


@pytest.mark.slow
def test_command_line(tmp_path, capsys):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({**TINY, "total_frames": 32}))
    out = tmp_path / "run"
    assert main(["--algo", "ippo", "--groups", "uav", "--config", str(cfg), "--out", str(out)]) == 0
    assert json.loads((out / "config.json").read_text())["algo"] == "ippo"
    assert "agent-steps" in capsys.readouterr().out
    assert main(["--groups", "tank", "--config", str(cfg), "--out", str(tmp_path / "r2")]) == 2
    assert "groups" in capsys.readouterr().err and not (tmp_path / "r2").exists()


@pytest.mark.slow
def test_training_throughput_quick(tmp_path):
    """benchmarks/training_throughput.py --quick: every trainer measured, the documented keys."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    out = tmp_path / "tt.json"
    subprocess.run(
        [
            sys.executable,
            str(root / "benchmarks" / "training_throughput.py"),
            "--quick",
            "--json",
            str(out),
        ],
        check=True,
        cwd=root,
        capture_output=True,
        timeout=600,
    )
    res = json.loads(out.read_text())
    for key in ("update_ceiling", "sb3", "marl", "benchmarl", "benchmarl_pettingzoo"):
        assert res[f"{key}_agent_steps_per_s"] > 0
    assert res["rllib_agent_steps_per_s"] is None and "rllib" in res["skipped"]
    for name in ("marl", "sb3", "benchmarl", "benchmarl_pettingzoo"):
        split = res["split_s"][name]
        assert set(split) == {"environment", "hooks", "rollout_inference", "update", "total"}
        assert split["update"] > 0 and split["environment"] > 0
    assert res["marl_over_ceiling"] > 0


# ---------------------------------------------------------------------- runs in one batch
TIMING_COLUMNS = {"wall_time_s", "agent_steps_per_s"}


def _progress(folder):
    import csv

    with open(folder / "progress.csv") as fh:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(fh)]


def _assert_same_run(batched, alone):
    """Every parameter, optimizer moment and generator state equal (torch.equal), the logged
    rows (but the timings) and the evaluations equal."""
    a = torch.load(batched / "checkpoints" / "last.pt", weights_only=True)
    b = torch.load(alone / "checkpoints" / "last.pt", weights_only=True)
    assert a["config"] == b["config"] and a["frames"] == b["frames"]
    assert torch.equal(a["torch_rng"], b["torch_rng"])
    for g in b["learners"]:
        la, lb = a["learners"][g], b["learners"][g]
        tensors = list(zip(la["params"], lb["params"], strict=True))
        for key in ("exp_avg", "exp_avg_sq"):
            tensors += list(zip(la["optim"][key], lb["optim"][key], strict=True))
        assert tensors and all(torch.equal(x, y) for x, y in tensors)
        assert la["obs_rms"] == lb["obs_rms"] and la["ret_rms"] == lb["ret_rms"]
    assert _progress(batched) == _progress(alone)
    for name in ("evaluation.json",):
        assert json.loads((batched / name).read_text()) == json.loads((alone / name).read_text())
    ea = (batched / "evaluations.csv").read_text()
    assert ea == (alone / "evaluations.csv").read_text()


@pytest.mark.parametrize(
    "changes",
    [
        {"algo": "mappo", "groups": ["uav", "ugv"]},  # one batch of K n_envs environments
        {  # one block of environments per run: each draws its own conditions
            "algo": "ippo",
            "groups": ["uav"],
            "observation": "uav_body_delay",
            "conditions": {"latency": [0, 2]},
            "minibatch_size": 40,
        },
        {  # the stacked DeepSets policies on the set rows, a MAPPO critic beside them
            "algo": "mappo",
            "groups": ["uav", "ugv"],
            "observation": "set",
            "network": "deepsets",
            "set_phi": [8, 6],
            "hidden": [16],
        },
    ],
    ids=["mappo-both-groups", "ippo-conditions", "mappo-deepsets"],
)
@pytest.mark.slow
def test_seeds_in_one_batch_equal_their_runs_alone_bit_for_bit(tmp_path, changes):
    tc = MarlConfig.from_dict({**TINY, **changes, "seed": 3, "seeds": 3})
    result = train(tc, tmp_path / "batch")
    assert [r["run_name"].rsplit("_", 1)[1] for r in result["runs"]] == [
        "seed3",
        "seed4",
        "seed5",
    ]
    for k, s in enumerate((3, 4, 5)):
        alone = tmp_path / f"alone{s}"
        info = train(tc.replace(seed=s, seeds=1), alone)
        batched = tmp_path / "batch" / f"seed{s}"
        assert json.loads((batched / "config.json").read_text())["seed"] == s
        assert json.loads((batched / "config.json").read_text())["seeds"] == 1
        _assert_same_run(batched, alone)
        assert result["runs"][k]["frames"] == info["frames"]
    # the runs differ from each other (independent seeds)
    assert _progress(tmp_path / "batch" / "seed3") != _progress(tmp_path / "batch" / "seed4")


@pytest.mark.slow
def test_a_run_of_the_batch_resumes_and_ships_alone(tmp_path):
    from training.marl_ship import ship

    tc = MarlConfig.from_dict({**TINY, "groups": ["uav"], "seeds": 2})
    train(tc, tmp_path / "batch")
    run = tmp_path / "batch" / "seed1"
    ckpt = run / "checkpoints" / "last.pt"
    with pytest.raises(ValueError, match=r"--resume.*seeds = 2"):
        train(tc.replace(total_frames=96), run, resume=ckpt)
    info = train(tc.replace(seed=1, seeds=1, total_frames=96), run, resume=ckpt)
    assert info["start_frames"] == 64 and info["frames"] == 96
    dest = ship(run, "uav", "batch-seed1", root=tmp_path / "shipped")
    assert json.loads((dest / "policy.json").read_text())["training"]["seed"] == 1


def test_seeds_field_is_checked():
    for bad in (0, -1, True, "2", 1.5, 10**9):
        with pytest.raises(ValueError, match=r"MarlConfig\.seeds"):
            MarlConfig.from_dict({"seeds": bad})
    from training.sb3_config import MAX_SEED

    with pytest.raises(ValueError, match=r"seed \+ seeds - 1"):
        MarlConfig.from_dict({"seed": MAX_SEED, "seeds": 2})
    tc = MarlConfig.from_dict({"seed": 7, "seeds": 3})
    assert tc.run_seeds() == [7, 8, 9] and tc.run_name() == "uav_mappo_seeds7-9"
    assert tc.seed_config(2) == MarlConfig.from_dict({"seed": 9})


def test_gae_scan_matches_the_recursion():
    from training.marl_nets import gae

    rng = np.random.default_rng(0)
    K, T, M = 2, 7, 3
    r, v, nv = (rng.normal(size=(K, T, M)).astype(np.float32) for _ in range(3))
    done = rng.random((K, T, M)) < 0.3
    term = done & (rng.random((K, T, M)) < 0.5)
    got = gae(r, v, nv, done, term, 0.9, 0.8)
    want = np.zeros((K, T, M))
    last = np.zeros((K, M))
    for t in reversed(range(T)):
        delta = r[:, t] + 0.9 * nv[:, t] * ~term[:, t] - v[:, t]
        last = delta + 0.9 * 0.8 * ~done[:, t] * last
        want[:, t] = last
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert got.dtype == np.float32 and got.shape == (K, T, M)


def _throughput():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "training_throughput.py"
    spec = importlib.util.spec_from_file_location("training_throughput", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_jaxmarl_column_says_why_it_is_skipped(monkeypatch):
    import importlib.util

    tt = _throughput()
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "jaxmarl" else real(name, *a)
    )
    reason = tt.jaxmarl_skip_reason()
    assert "jaxmarl" in reason and "[bench]" in reason


@pytest.mark.slow
def test_jaxmarl_ippo_column_runs():
    pytest.importorskip("jax")
    pytest.importorskip("jaxmarl")
    pytest.importorskip("optax")
    tt = _throughput()
    res = tt.measure_jaxmarl(2, 8, 1, 2, [8], updates=2)
    assert res["agent_steps"] == 2 * 8 * 2 * 3  # updates x steps x envs x agents
    assert res["agent_steps_per_s"] > 0 and res["compile_s"] > 0
    assert set(res["versions"]) == {"jax", "jaxlib", "jaxmarl", "optax"}


@pytest.mark.parametrize("seeds,k", [(2, 1), (3, 2)])
def test_a_batch_starts_each_run_from_its_run_alone_states(seeds, k):
    """One environment block of K runs: run k's environments draw their initial states from
    the generators of run k alone (the environment's own per-environment generators)."""
    from training.marl import Trainer

    tc = MarlConfig.from_dict({**TINY, "seed": 3, "seeds": seeds})
    batch, alone = Trainer(tc), Trainer(tc.replace(seed=3 + k, seeds=1))
    B = tc.n_envs
    assert len(batch.blocks) == 1  # no conditions: all the runs in one environment
    np.testing.assert_array_equal(batch._state[k * B : (k + 1) * B], alone._state)
    for g in tc.groups:
        np.testing.assert_array_equal(batch._obs[g][k * B : (k + 1) * B], alone._obs[g])
    assert not np.array_equal(batch._state[:B], alone._state)


@pytest.mark.parametrize("threads", [2, 3])
def test_seeds_in_one_batch_equal_their_runs_alone_for_any_thread_count(threads):
    """With torch_threads > 1, run k of a batch equals its run alone with the same
    torch_threads, bit for bit (parameters, optimizer moments, normalization statistics,
    logged rows), at sizes where torch's kernels split their work between the threads
    (minibatches of 2 x 512 x 64 activations). (A run's bits depend on its thread count,
    a field of its configuration: torch's kernels split a product differently.)"""
    sizes = {**TINY, "n_envs": 8, "rollout_steps": 16, "minibatch_size": 512, "n_epochs": 2}
    sizes["env_overrides"] = {"episode_steps": 20}  # resets inside the second rollout
    before = torch.get_num_threads()
    try:
        tc = MarlConfig.from_dict({**sizes, "seed": 5, "seeds": 2, "torch_threads": threads})
        batch = Trainer(tc)
        rows = [batch.iterate() for _ in range(2)]
        assert torch.get_num_threads() == threads
        for k in range(2):
            alone = Trainer(tc.replace(seed=5 + k, seeds=1))
            assert torch.get_num_threads() == threads
            alone_rows = [alone.iterate()[0] for _ in range(2)]
            assert [r[k] for r in rows] == alone_rows
            a, b = batch.state_dict(k), alone.state_dict(0)
            assert torch.equal(a["torch_rng"], b["torch_rng"])
            for g in tc.groups:
                la, lb = a["learners"][g], b["learners"][g]
                pairs = list(zip(la["params"], lb["params"], strict=True))
                for key in ("exp_avg", "exp_avg_sq"):
                    pairs += list(zip(la["optim"][key], lb["optim"][key], strict=True))
                assert pairs and all(torch.equal(x, y) for x, y in pairs)
                assert la["obs_rms"] == lb["obs_rms"] and la["ret_rms"] == lb["ret_rms"]
        assert rows[-1][0] != rows[-1][1]  # the runs are independent
    finally:
        torch.set_num_threads(before)


def test_training_throughput_seeds_mode(tmp_path):
    """benchmarks/training_throughput.py --seeds K: one seed and K seeds interleaved, their
    ratio and the roofline; bad counts are one line and exit status 2, nothing written."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    script = str(root / "benchmarks" / "training_throughput.py")
    out = tmp_path / "seeds.json"
    cmd = [sys.executable, script, "--quick", "--seeds", "2", "--iterations", "1"]
    subprocess.run([*cmd, "--json", str(out)], check=True, cwd=root, capture_output=True)
    res = json.loads(out.read_text())
    assert res["seeds"] == 2 and res["iterations"] == 1
    for k in (1, 2):
        per = res[f"seeds_{k}"]
        assert per["wall_s_per_iteration"] > 0 and per["cpu_s_per_iteration"] > 0
        assert set(per["split_s_per_iteration"]) == {
            "environment",
            "inference",
            "advantage",
            "update",
        }
    assert res["wall_ratio"] > 0 and res["cpu_ratio"] > 0
    roof = res["roofline"]
    assert roof["gflop_per_iteration"]["update"] > roof["gflop_per_iteration"]["batch"] > 0
    assert roof["matmul_gflops"] > 0 and roof["tanh_per_s"] > 0
    # a lower bound: the layers' arithmetic alone, below what the iteration took
    assert 0 < roof["floor_s_per_iteration"] < res["seeds_2"]["cpu_s_per_iteration"]
    for bad in (
        ["--seeds", "1"],
        ["--seeds", "0"],
        ["--seeds", "-3"],
        ["--seeds", "2", "--iterations", "0"],
    ):
        bad_out = tmp_path / "bad.json"
        r = subprocess.run(
            [sys.executable, script, "--quick", *bad, "--json", str(bad_out)],
            cwd=root,
            capture_output=True,
            text=True,
        )
        assert r.returncode == 2, bad
        assert r.stderr.count("\n") == 1 and "error: --" in r.stderr and not bad_out.exists()


def _check_batch_against_full_passes(tr, g, data):
    import copy

    from training.marl_nets import LOG_SQRT_2PI, gae

    lr, b, tc = tr.learners[g], data["groups"][g], tr.tc
    K, T, B, n = b["reward"].shape
    S = T * B * n
    before = copy.deepcopy((lr.ret, lr.ret_rms))  # the reward scale batch() starts from
    batch = tr.batch(g, data)
    packed, cols = batch["packed"], batch["cols"]

    def col(key):
        a, z = cols[key]
        return packed[..., a:z]

    def critic_in(o, key):
        if not lr.critic_net.central:
            return o
        s = torch.from_numpy(data[key]).view(K, T * B, 1, -1).expand(K, T * B, n, -1)
        return torch.cat((s.reshape(K, S, -1), o), -1)

    obs = torch.from_numpy(b["obs"]).view(K, S, -1)
    next_obs = torch.from_numpy(b["next_obs"]).view(K, S, -1)
    np.testing.assert_array_equal(col("actor").numpy(), obs.numpy())
    np.testing.assert_array_equal(col("critic").numpy(), critic_in(obs, "state").numpy())
    with torch.no_grad():
        loc, std = lr.policy_net(obs)
        z = (col("action") - loc) / std
        logp = (-0.5 * z.square() - lr.policy_net.log_std - LOG_SQRT_2PI).sum(-1)
        value = lr.critic_net(critic_in(obs, "state"))[..., 0]
        next_value = lr.critic_net(critic_in(next_obs, "next_state"))[..., 0]
    np.testing.assert_allclose(col("logp")[..., 0], logp, rtol=1e-5, atol=1e-5)
    lr.ret, lr.ret_rms = before
    done = data["terminated"] | data["truncated"]
    rewards = lr.scale_rewards(b["reward"], np.broadcast_to(done[..., None], (K, T, B, n)))
    term = data["terminated"][..., None] | (b["mask"] & ~b["next_mask"])
    M = B * n
    adv = gae(
        rewards.reshape(K, T, M),
        value.view(K, T, M).numpy(),
        next_value.view(K, T, M).numpy(),
        (done[..., None] | term).reshape(K, T, M),
        term.reshape(K, T, M),
        tc.gamma,
        tc.gae_lambda,
    ).reshape(K, S)
    np.testing.assert_allclose(col("advantage")[..., 0], adv, rtol=1e-4, atol=1e-5)
    target = col("value_target")[..., 0] - col("advantage")[..., 0]
    np.testing.assert_allclose(target, value, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("changes", [{"algo": "mappo"}, {"algo": "ippo", "groups": ["uav", "ugv"]}])
def test_batch_values_and_log_probabilities_are_those_of_full_passes(changes):
    """Trainer.batch's shortcuts against full passes over an iteration with resets: the old
    log-probabilities (from the rollout's normal draws) are the policy's of the stored
    actions, the next values (the next sample's value where its input is the next input)
    the critic's of every next input (through the advantages), and the value targets
    advantage + value."""
    tc = MarlConfig.from_dict({**TINY, **changes, "seed": 2, "seeds": 2})
    tr = Trainer(tc)
    tr.iterate()
    data = tr.collect()  # the second rollout: episodes of 12 steps end inside it
    assert (data["terminated"] | data["truncated"]).any()
    for g in tr.learners:
        _check_batch_against_full_passes(tr, g, data)
