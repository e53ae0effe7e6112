"""Fault models F1-F6 of docs/faults.md: packet loss, burst loss, jamming, failures."""

import dataclasses

import numpy as np
import pytest
from scipy import stats

from recon_env import ReconConfig, ReconCore, ReconParallelEnv, simulate, simulate_batch
from recon_env.eval import metrics as mt
from recon_env.sim.core import counter_uniform
from recon_env.task.observations import OnBoardObserver


def arrays(r):
    return {
        f.name: getattr(r, f.name)
        for f in dataclasses.fields(r)
        if isinstance(getattr(r, f.name), np.ndarray)
    }


@pytest.mark.parametrize(
    "inert",
    [
        {"packet_loss": 0.0, "forget_after": 10**6},
        {"burst_p_enter": 0.2, "burst_p_exit": 0.3, "burst_loss": 0.0},
        {"ugv_failure": 2, "ugv_failure_step": 10**6},
    ],
)
def test_inert_faults_are_bit_identical_to_the_fault_free_model(inert):
    base = simulate(seed=3, steps=800)
    cfg = ReconConfig.paper(**inert)
    assert cfg.has_faults  # the fault code path runs, and changes nothing
    faulty = simulate(cfg, seed=3, steps=800)
    for name, arr in arrays(base).items():
        np.testing.assert_array_equal(arr, getattr(faulty, name), err_msg=name)


@pytest.mark.slow
def test_counter_uniform_is_uniform_and_pure():
    keys = np.random.default_rng(0).integers(0, 2**63, 64, dtype=np.int64).astype(np.uint64)
    ks = np.arange(2000)
    u = np.stack([counter_uniform(keys, np.full(64, k), 0) for k in ks])  # (2000, 64)
    assert stats.kstest(u.ravel(), "uniform").pvalue > 1e-3
    np.testing.assert_array_equal(u[5], counter_uniform(keys, np.full(64, 5), 0))
    other = counter_uniform(keys, np.full(64, 5), 1)
    assert not np.any(other == u[5])  # streams are independent draws


def test_packet_loss_rate_and_ages_beyond_cycle():
    cfg = ReconConfig.paper(packet_loss=0.3)
    core = ReconCore(cfg, 16)
    core.reset([np.random.default_rng(s) for s in range(16)])
    delivered, max_age = 0, 0
    K = 700
    for _ in range(K):
        before = core.uav_tab_stamp.copy()
        core.advance(np.zeros((16, 7, 2)), np.zeros((16, 4)))
        delivered += int((core.uav_tab_stamp != before).sum())
        max_age = max(max_age, int(core.ugv_view().age.max()))
    rate = 1 - delivered / (16 * K)
    assert abs(rate - 0.3) < 0.02, rate  # binomial sd ~ 0.006
    assert max_age > cfg.n_ugv - 1


def test_reference_team_reaches_consensus_at_30_percent_loss():
    runs = simulate_batch(ReconConfig.paper(packet_loss=0.3), seeds=list(range(6)))
    steps = []
    for r in runs:
        spread = mt.velocity_spread(r.ugv_vel)
        assert spread[-1] < 0.05 * spread.max()
        steps.append(mt.convergence_step(spread))
    assert np.median(steps) < 2500, steps


def test_gilbert_elliott_channel_statistics():
    p_enter, p_exit = 0.02, 0.2
    cfg = ReconConfig.paper(burst_p_enter=p_enter, burst_p_exit=p_exit, burst_loss=1.0)
    core = ReconCore(cfg, 64)
    core.reset([np.random.default_rng(s) for s in range(64)])
    bad = []
    for _ in range(1500):
        core.advance(np.zeros((64, 7, 2)), np.zeros((64, 4)))
        bad.append(core.channel_bad.copy())
    bad = np.array(bad)  # (K, B)
    expected = p_enter / (p_enter + p_exit)  # stationary share of bad steps
    assert abs(bad.mean() - expected) < 0.02, bad.mean()
    # mean sojourn in the bad state is 1 / p_exit
    runs = []
    for col in bad.T:
        edges = np.diff(np.concatenate(([0], col.astype(int), [0])))
        runs.extend(np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0])
    assert abs(np.mean(runs) - 1 / p_exit) < 0.6, np.mean(runs)


def test_faulty_batches_equal_single_runs():
    cfg = ReconConfig.paper(packet_loss=0.2, ugv_failure=1, uav_lost=3, burst_p_enter=0.01)
    batch = simulate_batch(cfg, seeds=[4, 5, 6], steps=500)
    single = simulate(cfg, seed=5, steps=500)
    for name, arr in arrays(single).items():
        np.testing.assert_array_equal(arr, getattr(batch[1], name), err_msg=name)


def test_failed_ugv_stops_and_falls_silent():
    cfg = ReconConfig.paper(ugv_failure=4, ugv_failure_step=300)
    r = simulate(cfg, seed=0, steps=900)
    assert r.ugv_alive[299, 4] and not r.ugv_alive[300, 4] and r.ugv_alive[-1].sum() == 6
    np.testing.assert_array_equal(r.ugv_pos[301:, 4], np.broadcast_to(r.ugv_pos[301, 4], (600, 2)))
    np.testing.assert_array_equal(r.ugv_vel[301:, 4], 0.0)
    # the others still converge among themselves
    spread = mt.velocity_spread(r.ugv_vel, r.ugv_alive)
    assert spread[-1] < 0.2 * spread.max()
    core = ReconCore(cfg, 1)
    core.reset([np.random.default_rng(0)])
    for _ in range(600):
        core.advance(np.zeros((1, 7, 2)), np.zeros((1, 4)))
    assert core.tab_stamp[0, :, 4].max() < 300  # no broadcast of UGV 4 after its failure
    assert core.uav_tab_stamp[0, 4] < 300


def test_forgetting_drops_stale_neighbours():
    cfg = ReconConfig.paper(ugv_failure=0, ugv_failure_step=50, forget_after=20)
    core = ReconCore(cfg, 1)
    core.reset([np.random.default_rng(1)])
    for _ in range(120):
        core.advance(np.zeros((1, 7, 2)), np.zeros((1, 4)))
    assert not core.nbr_mask[0, 1:, 0].any()  # everyone forgot UGV 0
    assert core.nbr_mask[0, 1:, 1:].sum() == 6 * 5  # and kept the others
    assert not core.in_force[0, 1:, 0].any() and core.in_force[0, 1:, 1:].all()  # slot form
    obs = OnBoardObserver(cfg).ugv(core)
    lay = ReconParallelEnv(cfg).observation_layout("ugv_3")
    assert obs[0, 3, lay["nbr_mask"]][0] == 0.0  # slot of UGV 0 is empty


def test_jammed_slot_never_arrives():
    cfg = ReconConfig.paper(jammed_ugv=5)
    core = ReconCore(cfg, 1)
    core.reset([np.random.default_rng(0)])
    for _ in range(200):
        core.advance(np.zeros((1, 7, 2)), np.zeros((1, 4)))
    assert core.tab_stamp[0, :, 5].max() == 0 and core.uav_tab_stamp[0, 5] == 0
    assert core.tab_stamp[0, :, 4].max() > 0


def test_lost_uav_is_frozen_and_not_sensed():
    cfg = ReconConfig.paper(uav_lost=2, uav_lost_step=100)
    r = simulate(cfg, seed=2, steps=300)
    np.testing.assert_array_equal(r.uav_pos[101:, 2], np.broadcast_to(r.uav_pos[101, 2], (200, 2)))
    assert not r.uav_alive[-1, 2] and r.uav_alive[-1].sum() == 3
    core = ReconCore(cfg, 1)
    state = {
        "ugv_pos": np.random.default_rng(0).uniform(-1.7, 1.7, (7, 2)),
        "ugv_vel": np.zeros((7, 2)),
        "uav_pos": np.array([[0.0, 0.0], [0.5, 0.0], [0.3, 0.1], [3.0, 3.0]]),
        "uav_heading": np.zeros(4),
    }
    core.reset([np.random.default_rng(0)], [state])
    for _ in range(100):
        core.advance(np.zeros((1, 7, 2)), np.zeros((1, 4)))
    obs = OnBoardObserver(cfg).uav(core)
    lay = ReconParallelEnv(cfg).observation_layout("uav_0")
    mask = obs[0, :, lay["other_mask"]]  # (M, M-1)
    # UAV 2 is slot 1 of UAV 0's others (1, 2, 3) and slot 1 of UAV 1's (0, 2, 3)
    assert mask[0, 1] == 0.0 and mask[1, 1] == 0.0


def test_failed_agents_terminate_in_the_parallel_env():
    e = ReconParallelEnv(
        ugv_failure=2, ugv_failure_step=10, uav_lost=0, uav_lost_step=20, episode_steps=40
    )
    e.reset(seed=0)
    ended = {}
    while e.agents:
        _, rewards, term, trunc, _ = e.step(
            {a: np.zeros(e.action_space(a).shape) for a in e.agents}
        )
        for a, t in term.items():
            if t:
                ended[a] = e.k
        assert set(rewards) == set(term) == set(trunc)
    assert ended == {"ugv_2": 10, "uav_0": 20}
    assert e.k == 40 and all(trunc.values()) and len(trunc) == 9


@pytest.mark.slow
def test_fault_scenarios_run_in_the_benchmark():
    from recon_env.eval.benchmark import FAULT_SCENARIOS, SCENARIOS, run_benchmark

    assert {"loss-10", "loss-30", "loss-50", "burst", "ugv-failure"} <= set(FAULT_SCENARIOS)
    assert all(SCENARIOS[s].config().has_faults for s in FAULT_SCENARIOS)
    res = run_benchmark(
        "analytic", group="both", seeds=[0, 1], scenarios=FAULT_SCENARIOS,
        overrides={"episode_steps": 80}, progress=False,
    )  # fmt: skip
    assert len(res.episodes) == 2 * len(FAULT_SCENARIOS)
    assert all(np.isfinite(row["uav_radius_error_mean"]) for row in res.episodes)
