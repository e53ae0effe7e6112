"""Actuation latency L >= 2 and the delay-aware observations.

The command chosen at step k is flown over [k+L, k+L+1]; over the first L steps the applied
rate is 0 (straight flight); the commands in flight are ``World.uav_pending`` (B, M, L),
oldest first.
"""

from __future__ import annotations

import numpy as np
import pytest

from recon_env.policies.policy_file import load_policy, save_policy
from recon_env.sim.config import ReconConfig
from recon_env.sim.core import uav_plant
from recon_env.task.body_frame import (
    DELAY_WIDTH,
    DELAY_WINDOW,
    UAVBodyDelayObservation,
    UAVDelayObservation,
    input_obs_dim,
    uav_body_dim,
    uav_body_features,
    uav_body_limits,
)
from recon_env.task.observations import uav_limits
from recon_env.task.team import BatchedTeam

STEPS = 12


def _team(L: int, B: int = 1, **kw) -> BatchedTeam:
    cfg = ReconConfig.paper(actuation_latency=L, episode_steps=STEPS)
    return BatchedTeam(cfg, B, learners=("uav",), **kw)


def _chosen(cfg: ReconConfig, B: int, seed: int = 3) -> np.ndarray:
    """(STEPS, B, M) rates chosen at each step [rad/s], some beyond omega_max (clipped)."""
    w = cfg.omega_max
    return np.random.default_rng(seed).uniform(-1.5 * w, 1.5 * w, (STEPS, B, cfg.n_uav))


def _drive(team: BatchedTeam, chosen: np.ndarray) -> list[dict[str, np.ndarray]]:
    out = []
    for c in chosen:
        team.step({"uav": c[..., None]})
        w = team.world
        out.append(
            {
                "omega": w.uav_omega.copy(),
                "pending": w.uav_pending.copy(),
                "pos": w.uav_pos.copy(),
                "heading": w.uav_heading.copy(),
            }
        )
    return out


@pytest.mark.parametrize("L", [2, 3, 5])
def test_command_applied_at_k_is_the_one_chosen_at_k_minus_L(L):
    team = _team(L)
    team.reset([np.random.default_rng(0)])
    cfg = team.config
    assert team.world.uav_pending.shape == (1, cfg.n_uav, L)
    assert not team.world.uav_pending.any()  # nothing chosen before k = 0
    assert not team.world.uav_pending.flags.writeable
    chosen = _chosen(cfg, 1)
    clipped = np.clip(chosen, -cfg.omega_max, cfg.omega_max)
    rec = _drive(team, chosen)
    for k in range(STEPS):
        # the rate flown over [k, k+1]: 0 before anything was chosen, else chosen at k - L
        expect = np.zeros((1, cfg.n_uav)) if k < L else clipped[k - L]
        np.testing.assert_array_equal(rec[k]["omega"], expect)
        # in flight after step k: chosen at k+1-L..k, oldest first (zeros before k = 0)
        for j in range(L):
            src = k + 1 - L + j
            want = clipped[src] if src >= 0 else np.zeros((1, cfg.n_uav))
            np.testing.assert_array_equal(rec[k]["pending"][..., j], want)


@pytest.mark.parametrize("L", [2, 3, 5])
@pytest.mark.slow
def test_trajectory_is_the_plant_driven_by_the_shifted_sequence(L):
    team = _team(L)
    team.reset([np.random.default_rng(1)])
    cfg = team.config
    p, th = team.world.uav_pos.copy(), team.world.uav_heading.copy()
    p0, th0 = p.copy(), th.copy()
    chosen = _chosen(cfg, 1, seed=4)
    clipped = np.clip(chosen, -cfg.omega_max, cfg.omega_max)
    rec = _drive(team, chosen)
    for k in range(STEPS):
        applied = clipped[k - L] if k >= L else np.zeros_like(clipped[0])
        p, th = uav_plant(p, th, applied, cfg.V, cfg.T)
        np.testing.assert_array_equal(rec[k]["pos"], p)
        np.testing.assert_allclose(np.cos(rec[k]["heading"]), np.cos(th), rtol=0, atol=1e-12)
    # hand-computed: straight flight at V for the first L steps
    step = cfg.V * cfg.T
    straight = p0 + L * step * np.stack((np.cos(th0), np.sin(th0)), axis=-1)
    np.testing.assert_allclose(rec[L - 1]["pos"], straight, rtol=0, atol=1e-12)
    # then the first command turns the heading by w T over one step
    turned = th0 + clipped[0] * cfg.T
    np.testing.assert_allclose(np.cos(rec[L]["heading"]), np.cos(turned), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.sin(rec[L]["heading"]), np.sin(turned), rtol=0, atol=1e-12)


@pytest.mark.parametrize("L", [0, 1, 2, 5])
def test_batched_equals_single(L):
    seeds = [5, 6, 7]
    cfg = ReconConfig.paper(actuation_latency=L, episode_steps=STEPS)
    chosen = _chosen(cfg, len(seeds), seed=9)
    team = _team(L, len(seeds))
    team.reset([np.random.default_rng(s) for s in seeds])
    batched = _drive(team, chosen)
    for b, s in enumerate(seeds):
        one = _team(L)
        one.reset([np.random.default_rng(s)])
        single = _drive(one, chosen[:, b : b + 1])
        for k in range(STEPS):
            for key in ("omega", "pending", "pos", "heading"):
                np.testing.assert_array_equal(batched[k][key][b : b + 1], single[k][key])


def test_partial_reset_clears_the_commands_in_flight():
    team = _team(3, 2)
    team.reset([np.random.default_rng(0), np.random.default_rng(1)])
    _drive(team, _chosen(team.config, 2))
    assert team.world.uav_pending.any(axis=(1, 2)).all()
    core = team.core
    core.reset([np.random.default_rng(2)], env_ids=[1])
    assert core.uav_pending[1].shape == (team.config.n_uav, 3)
    assert not core.uav_pending[1].any() and core.uav_pending[0].any()


def test_latency_zero_keeps_no_commands():
    team = _team(0)
    team.reset([np.random.default_rng(0)])
    assert team.world.uav_pending.shape == (1, 4, 0)
    chosen = _chosen(team.config, 1)
    rec = _drive(team, chosen[:2])
    cfg = team.config
    np.testing.assert_array_equal(
        rec[0]["omega"], np.clip(chosen[0], -cfg.omega_max, cfg.omega_max)
    )


@pytest.mark.parametrize("value", [-1, 65, 2.0])
def test_latency_out_of_range_is_refused(value):
    with pytest.raises(ValueError, match=r"ReconConfig\.actuation_latency"):
        ReconConfig.paper(actuation_latency=value)


# ---------------------------------------------------------------- delay-aware observations
@pytest.mark.parametrize("L", [0, 2, 5])
def test_delay_observations_show_the_commands_in_flight(L):
    team = _team(L, observation_fn="uav_delay")
    team.reset([np.random.default_rng(0)])
    cfg = team.config
    chosen = _chosen(cfg, 1) * 0.5  # inside the bounds: no clipping
    D = uav_limits(cfg)[0].size
    for c in chosen[:6]:
        team.step({"uav": c[..., None]})
        world = team.world
        row = team.observations()["uav"]
        assert row.shape == (1, cfg.n_uav, D + DELAY_WIDTH)
        np.testing.assert_array_equal(row[..., :D], world.uav_obs)
        np.testing.assert_array_equal(row[..., D : D + L], world.uav_pending / cfg.omega_max)
        assert not row[..., D + L : D + DELAY_WINDOW].any()
        assert (row[..., -1] == L / DELAY_WINDOW).all()
        body = UAVBodyDelayObservation()(world)["uav"]
        assert body.shape[-1] == uav_body_dim(cfg) + DELAY_WIDTH
        feats = np.clip(uav_body_features(world.uav_obs, cfg), *uav_body_limits(cfg))
        np.testing.assert_array_equal(body[..., : uav_body_dim(cfg)], feats)
        np.testing.assert_array_equal(body[..., uav_body_dim(cfg) :], row[..., D:])
    spaces = UAVDelayObservation().spaces(cfg)
    assert spaces["uav"].shape == (D + DELAY_WIDTH,)


def test_delay_observations_refuse_a_latency_beyond_their_window():
    cfg = ReconConfig.paper(actuation_latency=DELAY_WINDOW + 1)
    with pytest.raises(ValueError, match="actuation_latency 6"):
        UAVBodyDelayObservation().spaces(cfg)


def test_policy_file_acts_from_the_delay_rows(tmp_path):
    cfg = ReconConfig.paper(actuation_latency=2, episode_steps=STEPS)
    obs_dim = uav_body_dim(cfg) + DELAY_WIDTH
    rng = np.random.default_rng(0)
    layers = [(rng.normal(0, 0.3, (8, obs_dim)), rng.normal(0, 0.1, 8))]
    layers.append((rng.normal(0, 0.3, (1, 8)), rng.normal(0, 0.1, 1)))
    save_policy(tmp_path / "p", group="uav", layers=layers, activation="tanh", output="tanh",
                observation="uav_body_delay", config=cfg)  # fmt: skip
    policy = load_policy(tmp_path / "p")
    assert policy.input_observation == "uav_delay"
    assert policy.input_dim == input_obs_dim("uav_body_delay", "uav", cfg)
    # one width for every latency of the window
    assert policy.for_config(cfg.replace(actuation_latency=5)).input_dim == policy.input_dim
    team = _team(2, observation_fn="uav_delay")
    team.reset([np.random.default_rng(0)])
    for c in _chosen(cfg, 1)[:4] * 0.3:
        team.step({"uav": c[..., None]})
    rows = team.observations()["uav"][0]
    body = UAVBodyDelayObservation()(team.world)["uav"][0]
    x = np.tanh(body @ layers[0][0].T + layers[0][1])
    expect = np.tanh(x @ layers[1][0].T + layers[1][1]) * cfg.omega_max
    # the network sees float32 features
    np.testing.assert_allclose(policy.predict(rows)[0], expect, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_benchmark_runs_a_delay_aware_policy_from_the_delay_rows(tmp_path):
    from recon_env.eval.benchmark import resolve_policy, run_benchmark
    from recon_env.eval.rollout import run_policies

    cfg = ReconConfig.paper(actuation_latency=2, episode_steps=30)
    obs_dim = uav_body_dim(cfg) + DELAY_WIDTH
    rng = np.random.default_rng(1)
    layers = [(rng.normal(0, 0.3, (8, obs_dim)), np.zeros(8)), (rng.normal(0, 0.3, (1, 8)), [0.0])]
    save_policy(tmp_path / "d", group="uav", layers=layers, activation="tanh", output="tanh",
                observation="uav_body_delay", config=cfg)  # fmt: skip
    spec = str(tmp_path / "d")
    assert resolve_policy(spec).observation_fn(cfg, "uav") == "uav_delay"
    assert resolve_policy(spec + "+shield").observation_fn(cfg, "uav") == "uav_delay"
    res = run_benchmark({"d": spec, "ds": spec + "+shield"}, group="uav", seeds=[0, 1],
                        progress=False, overrides={"episode_steps": 30},
                        scenarios=("paper", "latency-2", "latency-5"), plots=False)  # fmt: skip
    assert len(res.episodes) == 12
    # the benchmark's episodes are run_policies' under the "uav_delay" hook
    from recon_env.eval.metrics import summarize

    policy = load_policy(tmp_path / "d", cfg, normalize_actions=True)  # as the envs apply it
    rollouts, _ = run_policies(cfg, seeds=[0, 1], policies={"uav": policy},
                               observation_fn="uav_delay")  # fmt: skip
    bench = [r for r in res.episodes if r["policy"] == "d" and r["scenario"] == "latency-2"]
    for row, ro in zip(bench, rollouts, strict=True):
        assert row["uav_radius_error_mean"] == summarize(ro)["uav_radius_error_mean"]
