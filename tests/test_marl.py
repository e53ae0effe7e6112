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
    flat = tr.batch("ugv", data)
    B, T, N = tc.n_envs, tc.rollout_steps, 7
    # UGV 1 acts in steps 0 and 1 (its mask turns False once it has failed at step 2)
    assert flat.batch_size[0] == B * T * N - B * (T - 2)
    assert torch.isfinite(flat["ugv", "advantage"]).all()
    tr.update("ugv", flat)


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
