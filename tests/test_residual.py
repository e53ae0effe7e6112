"""Residual policies: training.marl's ``residual`` option and the policy file's loader rule
(the action is the reference controller's plus ``scale`` x the network's correction)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from recon_env import ReconConfig
from recon_env.eval.rollout import run_policies
from recon_env.policies.policy_file import load_policy, reference_action, save_policy
from recon_env.task.controllers import UGVReferencePolicy
from recon_env.task.team import BatchedTeam


def _ugv_obs(cfg, seed=3, steps=5):
    team = BatchedTeam(cfg, 2, learners=("ugv",), observation_dtype=np.float32)
    team.reset([np.random.default_rng(seed), np.random.default_rng(seed + 1)])
    for _ in range(steps):
        team.step({"ugv": team.reference_actions("ugv")})
    return team.api_observations()["ugv"]


def _layers(rng, dim, out, zero_out=False):
    w1 = rng.normal(0, 0.3, (8, dim)).astype(np.float32)
    w2 = rng.normal(0, 0.3, (out, 8)).astype(np.float32)
    b2 = np.zeros(out, np.float32)
    if zero_out:
        w2[:] = 0.0
    return [(w1, np.zeros(8, np.float32)), (w2, b2)]


def _save_ugv(folder, layers, cfg, residual=None):
    """A tanh/clip UGV policy of ``layers`` at ``folder`` (residual with ``residual``)."""
    return save_policy(
        folder,
        group="ugv",
        layers=layers,
        activation="tanh",
        output="clip",
        config=cfg,
        residual=residual,
    )


def test_zero_correction_flies_the_reference_controller(tmp_path):
    cfg = ReconConfig.paper()
    obs = _ugv_obs(cfg)
    dim = obs.shape[-1]
    layers = _layers(np.random.default_rng(0), dim, 2, zero_out=True)
    folder = _save_ugv(tmp_path / "p", layers, cfg, {"reference": "analytic", "scale": 1e-3})
    assert json.loads((folder / "policy.json").read_text())["residual"] == {
        "reference": "analytic",
        "scale": 1e-3,
    }
    pol = load_policy(folder)
    ref = UGVReferencePolicy(cfg).predict(obs)[0]
    np.testing.assert_allclose(pol.predict(obs)[0], ref, rtol=1e-6, atol=1e-6)
    unit = load_policy(folder, normalize_actions=True)
    np.testing.assert_allclose(unit.predict(obs)[0], ref / cfg.alpha_max, rtol=1e-6, atol=1e-9)
    # the same episode as the analytic controllers
    a, _ = run_policies(cfg, seeds=[7], policies={"ugv": unit}, steps=40)
    b, _ = run_policies(cfg, seeds=[7], steps=40)
    np.testing.assert_allclose(a[0].ugv_pos, b[0].ugv_pos, atol=1e-6)


def test_residual_rule_and_round_trip(tmp_path):
    cfg = ReconConfig.paper()
    obs = _ugv_obs(cfg)
    rng = np.random.default_rng(1)
    layers = _layers(rng, obs.shape[-1], 2)
    plain = _save_ugv(tmp_path / "plain", layers, cfg)
    res = _save_ugv(tmp_path / "res", layers, cfg, {"reference": "analytic", "scale": 0.5})
    assert "residual" not in json.loads((plain / "policy.json").read_text())
    y = load_policy(plain, normalize_actions=True).predict(obs)[0]
    got = load_policy(res, normalize_actions=True).predict(obs)[0]
    want = np.clip(reference_action("ugv", obs, cfg) / cfg.alpha_max + 0.5 * y, -1, 1)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    again = load_policy(res).save(tmp_path / "again")
    assert load_policy(again).residual == {"reference": "analytic", "scale": 0.5}
    assert load_policy(res).for_config(cfg).residual == {"reference": "analytic", "scale": 0.5}


@pytest.mark.parametrize(
    "bad",
    [
        {"reference": "analytic"},
        {"reference": "other", "scale": 1.0},
        {"reference": "analytic", "scale": 0},
        {"reference": "analytic", "scale": True},
        3,
    ],
)
def test_bad_residual_fields_are_refused(tmp_path, bad):
    cfg = ReconConfig.paper()
    dim = _ugv_obs(cfg).shape[-1]
    folder = _save_ugv(tmp_path / "p", _layers(np.random.default_rng(0), dim, 2), cfg)
    meta = json.loads((folder / "policy.json").read_text())
    meta["residual"] = bad
    (folder / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="residual"):
        load_policy(folder)


def test_marl_residual_option(tmp_path):
    pytest.importorskip("torchrl")
    from recon_env.sim import threads
    from training.marl import RESIDUAL_SCALE, MarlConfig, train

    with pytest.raises(ValueError, match="residual"):
        MarlConfig(groups=("ugv",), residual=["uav"])
    with pytest.raises(ValueError, match="residual_scale"):
        MarlConfig(groups=("ugv",), residual=True, residual_scale={"ugv": -1.0})
    tc = MarlConfig.from_dict({"groups": ["ugv", "uav"], "residual": True})
    assert tc.residual == ("ugv", "uav") and tc.residual_of("ugv") == RESIDUAL_SCALE["ugv"]
    assert MarlConfig.from_dict(tc.to_dict()) == tc
    assert MarlConfig(groups=("ugv",)).residual_of("ugv") is None
    tiny = MarlConfig.from_dict(
        {
            "groups": ["ugv"],
            "residual": True,
            "residual_scale": {"ugv": 2e-3},
            "ugv_reward_weights": {"collision_radius": 0.25},
            "n_envs": 4,
            "rollout_steps": 8,
            "total_frames": 32,
            "minibatch_size": 64,
            "n_epochs": 1,
            "env_overrides": {"episode_steps": 12},
            "eval_overrides": {"episode_steps": 30},
            "eval_seeds": [1000],
            "tensorboard": False,
        }
    )
    try:
        train(tiny, tmp_path / "run")
    finally:
        threads.set_num_threads(None)
    meta = json.loads((tmp_path / "run" / "policy_ugv" / "policy.json").read_text())
    assert meta["residual"] == {"reference": "analytic", "scale": 2e-3, "mode": "add"}
    from training.marl import ship

    shipped = ship(tmp_path / "run", "ugv", "tiny", root=tmp_path / "pretrained")
    report = json.loads((shipped / "evaluation.json").read_text())
    assert report["residual"] == meta["residual"] and report["seeds"] == [1000]
    assert load_policy(shipped).residual == meta["residual"]
    ev = json.loads((tmp_path / "run" / "evaluation.json").read_text())
    # a fresh correction (output gain 0.01, scale 2e-3) barely moves the reference flock
    for key in ("ugv_min_distance", "ugv_velocity_spread_final"):
        assert ev["learned"][key] == pytest.approx(ev["analytic"][key], rel=0.02, abs=1e-3)


def test_gain_mode(tmp_path):
    cfg = ReconConfig.paper()
    obs = _ugv_obs(cfg)
    layers = _layers(np.random.default_rng(2), obs.shape[-1], 2)
    plain = _save_ugv(tmp_path / "plain", layers, cfg)
    gain = _save_ugv(
        tmp_path / "gain", layers, cfg, {"reference": "analytic", "scale": 0.5, "mode": "gain"}
    )
    y = load_policy(plain, normalize_actions=True).predict(obs)[0]
    got = load_policy(gain, normalize_actions=True).predict(obs)[0]
    want = np.clip(reference_action("ugv", obs, cfg) / cfg.alpha_max * (1 + 0.5 * y), -1, 1)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
    meta = json.loads((gain / "policy.json").read_text())
    meta["residual"]["mode"] = "times"
    (gain / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="residual"):
        load_policy(gain)


def test_delay_aware_uav_residual(tmp_path):
    """A residual UAV policy on "uav_body_delay" acts from the "uav_delay" rows: the reference
    from their default prefix (under the CPA trigger whatever the configuration's), the network
    on their body-frame features; training.marl trains one the same way."""
    from recon_env.task.body_frame import DELAY_WIDTH, OBS_TRANSFORMS, uav_body_dim

    cfg = ReconConfig.paper(actuation_latency=2)
    rng = np.random.default_rng(4)
    res = {"reference": "analytic", "scale": 0.25, "mode": "add"}
    layers = _layers(rng, uav_body_dim(cfg) + DELAY_WIDTH, 1)
    folder = save_policy(tmp_path / "p", group="uav", layers=layers, activation="tanh",
                         output="clip", observation="uav_body_delay", config=cfg,
                         residual=res)  # fmt: skip
    team = BatchedTeam(cfg, 2, learners=("uav",), observation_fn="uav_delay",
                       observation_dtype=np.float32)  # fmt: skip
    team.reset([np.random.default_rng(5), np.random.default_rng(6)])
    for _ in range(4):
        team.step({"uav": team.reference_actions("uav")})
    rows = team.api_observations()["uav"].reshape(-1, team.api_observations()["uav"].shape[-1])
    D = rows.shape[-1] - DELAY_WIDTH
    for trigger in ("cpa", "distance"):
        c = cfg.replace(avoidance_trigger=trigger)
        got = load_policy(folder, c, normalize_actions=True).predict(rows)[0]
        x = OBS_TRANSFORMS["uav_body_delay"]("uav", rows, c).astype(np.float32)
        y = np.clip(np.tanh(x @ layers[0][0].T) @ layers[1][0].T, -1, 1)
        ref = reference_action("uav", rows[:, :D], cfg) / cfg.omega_max  # the CPA reference
        np.testing.assert_allclose(got, np.clip(ref + 0.25 * y, -1, 1), rtol=1e-5, atol=1e-6)
    pytest.importorskip("torchrl")
    from recon_env.sim import threads
    from training.marl import MarlConfig, Trainer

    tc = MarlConfig(groups=("uav",), residual=True, observation="uav_body_delay", n_envs=2,
                    rollout_steps=4, conditions={"latency": [2]}, tensorboard=False)  # fmt: skip
    try:
        trainer = Trainer(tc)
        data = trainer.collect()
    finally:
        threads.set_num_threads(None)
    assert data["groups"]["uav"]["obs"].shape[-1] == uav_body_dim(cfg) + DELAY_WIDTH
    raw = trainer._obs["uav"]
    assert raw.shape[-1] == D + DELAY_WIDTH  # the env gives the input rows
    np.testing.assert_array_equal(
        trainer.features("uav", raw),
        OBS_TRANSFORMS["uav_body_delay"]("uav", raw, trainer.env.config).astype(np.float32),
    )
