"""The training script (tiny budgets), the evaluation helper and the pretrained UAV policy."""

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from baselines import UAVReferencePolicy
from baselines.learned import LearnedPolicy, PretrainedUAVPolicy, uav_body_features
from recon_env import ReconConfig, metrics, simulate_batch
from recon_env.observations import OnBoardObserver
from training import train as train_mod
from training.config import TrainConfig
from training.evaluate import (
    aggregate,
    evaluate_policy_on_seeds,
    format_table,
)

ROOT = Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "baselines" / "pretrained"

TINY = {
    "n_envs": 1,
    "total_timesteps": 1536,
    "n_steps": 64,
    "batch_size": 64,
    "n_epochs": 2,
    "learning_starts": 256,
    "sac_batch_size": 64,
    "eval_freq": 768,
    "eval_steps": 40,
    "eval_seeds": (1000, 1001),
    "checkpoint_freq": 768,
    "progress_bar": False,
    "net_arch": (16, 16),
}


@pytest.mark.parametrize("algo", ["ppo", "sac"])
@pytest.mark.parametrize("group", ["uav", "ugv"])
def test_tiny_training_saves_loads_predicts(tmp_path, group, algo):
    tc = TrainConfig(group=group, algo=algo, seed=3, **TINY)
    info = train_mod.train(tc, tmp_path)
    assert info["timesteps"] >= tc.total_timesteps
    for name in ("model.zip", "config.json", "versions.json", "train_info.json"):
        assert (tmp_path / name).exists(), name
    assert (tmp_path / "vecnormalize.pkl").exists()
    assert list((tmp_path / "checkpoints").glob("model_*_steps.zip"))
    assert list((tmp_path / "tb").rglob("events.out.tfevents*"))
    assert TrainConfig.from_json(tmp_path / "config.json") == tc
    versions = json.loads((tmp_path / "versions.json").read_text())
    assert {"python", "numpy", "torch", "stable_baselines3", "gymnasium", "pettingzoo"} <= set(
        versions
    )
    rows = [json.loads(x) for x in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    assert {r["controller"] for r in rows} == {"learned", "analytic"}
    assert {r["seed"] for r in rows} == {1000, 1001}
    assert (tmp_path / "evaluations.csv").read_text().startswith("timesteps,controller,seed")
    policy = LearnedPolicy.load(tmp_path)
    cfg = ReconConfig.paper()
    core_obs = getattr(OnBoardObserver(cfg), group)
    sim = simulate_batch(cfg, seeds=[0], steps=0)  # noqa: F841  (builds nothing heavier)
    from recon_env.core import ReconCore

    core = ReconCore(cfg, 2)
    core.reset([np.random.default_rng(s) for s in (0, 1)])
    obs = core_obs(core).astype(np.float32)  # (2, n, D)
    act, state = policy.predict(obs, deterministic=True)
    dim = 1 if group == "uav" else 2
    assert state is None and act.shape == (*obs.shape[:2], dim) and act.dtype == np.float32
    bound = cfg.omega_max if group == "uav" else cfg.alpha_max
    assert np.all(np.abs(act) <= bound)
    act1, _ = policy.predict(obs[0, 0])
    np.testing.assert_allclose(act1, act[0, 0], rtol=1e-5)


def test_resume_continues_the_step_counter(tmp_path):
    tc = TrainConfig(group="uav", algo="ppo", seed=0, **{**TINY, "eval_freq": 0})
    train_mod.train(tc, tmp_path)
    ckpt = tmp_path / "checkpoints" / "model_768_steps.zip"
    assert ckpt.exists()
    info = train_mod.train(tc.replace(total_timesteps=2560), tmp_path, resume=ckpt)
    assert info["start_timesteps"] == 768
    assert info["timesteps"] >= 2560
    assert info["timesteps"] - 768 < 2560  # continued, not restarted
    assert (tmp_path / "checkpoints" / "model_2304_steps.zip").exists()


def test_cli_main_and_config_files(tmp_path):
    for path in sorted((ROOT / "training" / "configs").glob("*.json")):
        tc = TrainConfig.from_json(path)
        assert path.stem.startswith(f"{tc.group}_{tc.algo}")
    rc = train_mod.main(
        [
            "--config",
            str(ROOT / "training" / "configs" / "ugv_ppo_paper.json"),
            "--total-timesteps",
            "700",
            "--n-envs",
            "1",
            "--seed",
            "5",
            "--out",
            str(tmp_path / "run"),
            "--no-progress-bar",
            "--set",
            "n_steps=50",
            "--set",
            "batch_size=70",
            "--set",
            "eval_freq=0",
            "--set",
            "checkpoint_freq=0",
        ]
    )
    assert rc == 0
    saved = TrainConfig.from_json(tmp_path / "run" / "config.json")
    assert (saved.group, saved.seed, saved.n_steps, saved.total_timesteps) == ("ugv", 5, 50, 700)
    assert saved.run_name() == "ugv_ppo_seed5"
    with pytest.raises(ValueError, match="unknown fields"):
        TrainConfig.from_dict({"learning_rat": 1.0})
    with pytest.raises(ValueError, match="algo"):
        TrainConfig(algo="dqn")


def test_evaluation_matches_metrics_and_reference_policy():
    cfg = ReconConfig.paper(episode_steps=200)
    seeds = [1000, 1001]
    analytic = evaluate_policy_on_seeds("analytic", "uav", seeds, cfg)
    assert analytic[0] == metrics.summarize(simulate_batch(cfg, seeds=[1000])[0])
    assert isinstance(analytic[0]["uav_near_miss_count"], int)
    # the reference policy flown through the team: the same episodes up to float32 rounding
    ref = evaluate_policy_on_seeds(
        UAVReferencePolicy(cfg, normalize_actions=True), "uav", seeds, cfg
    )
    for a, b in zip(analytic, ref, strict=True):
        assert a["ugv_min_distance"] == b["ugv_min_distance"]  # UGVs do not see the UAVs
        assert b["uav_radius_error_final"] == pytest.approx(a["uav_radius_error_final"], abs=0.02)
    agg = aggregate(ref, "uav")
    assert agg["uav_min_separation"] == min(r["uav_min_separation"] for r in ref)
    table = format_table(ref, analytic, "uav")
    assert table.count("\n") == 2 + len(seeds)
    run = simulate_batch(cfg, seeds=[1016])[0]
    misses = metrics.summarize(run)["uav_near_miss_count"]
    assert misses == 0 or metrics.uav_separation(run.uav_pos).min() < 0.1


def test_body_features_are_rotation_invariant():
    cfg = ReconConfig.paper()
    core_cls = __import__("recon_env.core", fromlist=["ReconCore"]).ReconCore
    core = core_cls(cfg, 1)
    core.reset([np.random.default_rng(0)])
    obs = OnBoardObserver(cfg).uav(core)
    f = uav_body_features(obs, cfg)
    # rotate every world vector of the observation by the same angle
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[c, -s], [s, c]])
    from recon_env.observations import uav_layout

    lay = uav_layout(cfg)
    r = obs.copy()
    for name in ("delta", "delta_prev", "heading", "dc", "other_pos", "other_vel"):
        v = r[..., lay[name]].reshape(*r.shape[:-1], -1, 2)
        r[..., lay[name]] = (v @ rot.T).reshape(*r.shape[:-1], -1)
    np.testing.assert_allclose(uav_body_features(r, cfg), f, atol=1e-9)


# ---------------------------------------------------------------------- pretrained policy
@pytest.mark.skipif(not (PRETRAINED / "model.zip").exists(), reason="no pretrained policy")
def test_pretrained_policy_loads_and_reproduces_its_evaluation():
    report = json.loads((PRETRAINED / "evaluation.json").read_text())
    policy = PretrainedUAVPolicy.load()
    assert policy.group == "uav"
    cfg = ReconConfig.paper()
    obs = np.zeros((3, 4, OnBoardObserver(cfg).uav_dim), np.float32)
    act, state = policy.predict(obs)
    assert act.shape == (3, 4, 1) and state is None
    assert np.all(np.abs(act) <= cfg.omega_max)
    seeds = report["seeds"][:3]
    runs = evaluate_policy_on_seeds(PretrainedUAVPolicy.load(normalize_actions=True), "uav", seeds)
    learned = report["learned"]
    lo = {k: min(r[k] for r in learned) for k in ("uav_on_orbit_fraction", "uav_min_separation")}
    hi = {k: max(r[k] for r in learned) for k in ("uav_radius_error_mean",)}
    by_seed = {r["seed"]: r for r in learned}
    for r in runs:
        assert r["uav_on_orbit_fraction"] >= lo["uav_on_orbit_fraction"] - 1e-9
        assert r["uav_min_separation"] >= lo["uav_min_separation"] - 1e-9
        assert r["uav_radius_error_mean"] <= hi["uav_radius_error_mean"] + 1e-9
        ref = by_seed[r["seed"]]
        assert r["uav_on_orbit_fraction"] == pytest.approx(ref["uav_on_orbit_fraction"], abs=0.02)
        assert r["uav_radius_error_mean"] == pytest.approx(ref["uav_radius_error_mean"], abs=0.01)


def test_policy_loader_fails_clearly_on_bad_files(tmp_path):
    import shutil

    from baselines.learned import PRETRAINED_DIR, PretrainedUAVPolicy
    from recon_env import ReconConfig

    with pytest.raises(ValueError, match="does not exist"):
        PretrainedUAVPolicy.load(tmp_path / "nothing.zip")
    shutil.copy(PRETRAINED_DIR / "config.json", tmp_path)
    (tmp_path / "model.zip").write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="cannot load"):
        PretrainedUAVPolicy.load(tmp_path)
    five = ReconConfig.paper(d=(0.3, 0.5, 0.7, 0.9, 1.1))  # 5 UAVs: another observation size
    with pytest.raises(ValueError, match=r"shape \(26,\).*\(32,\)"):
        PretrainedUAVPolicy.load(config=five)
