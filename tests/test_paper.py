"""The paper preset end to end (docs/model.md; the paper's Figs. 2-6), and determinism."""

import dataclasses

import numpy as np
import pytest

from recon_env import ReconConfig, simulate, simulate_batch
from recon_env.eval import metrics as mt

SEEDS = list(range(10))


@pytest.fixture(scope="module")
def paper_runs():
    return simulate_batch(ReconConfig.paper(), seeds=SEEDS)


@pytest.fixture(scope="module")
def paper_summaries(paper_runs):
    return [mt.summarize(r) for r in paper_runs]


@pytest.mark.slow
def test_rollout_shapes(paper_runs):
    r = paper_runs[0]
    K, N, M = 3000, 7, 4
    assert r.ugv_pos.shape == r.ugv_vel.shape == r.ugv_centroid_est.shape == (K + 1, N, 2)
    assert r.uav_pos.shape == (K + 1, M, 2) and r.uav_heading.shape == (K + 1, M)
    assert r.uav_omega.shape == r.uav_avoiding.shape == (K, M)
    assert r.uav_centroid_est.shape == (K, M, 2) and r.uav_avoiding.dtype == bool
    assert r.seed == 0 and r.config == ReconConfig.paper()


def test_velocity_consensus_fig5(paper_summaries, paper_runs):
    steps = [s["ugv_convergence_step"] for s in paper_summaries]
    assert 1000 <= np.median(steps) <= 2500, steps
    for r in paper_runs:
        spread = mt.velocity_spread(r.ugv_vel)
        # the spread falls by more than an order of magnitude from its peak
        assert spread[-1] < 0.05 * spread.max()


def test_cohesion_and_separation_fig6(paper_summaries, paper_runs):
    assert min(s["ugv_min_distance"] for s in paper_summaries) > 0.05
    for r in paper_runs:
        d = mt.pair_distances(r.ugv_pos)
        # steady formation: the distances stop changing over the last 200 steps
        assert np.abs(d[-1] - d[-200]).max() < 0.05


def test_uavs_orbit_the_centroid_estimate(paper_summaries):
    assert np.mean([s["uav_on_orbit_fraction"] for s in paper_summaries]) > 0.9
    assert all(s["uav_centroid_error_final"] < 0.6 for s in paper_summaries)
    # the paper's Fig. 4 reports near collisions, but no UAV pair coincides
    assert min(s["uav_min_separation"] for s in paper_summaries) > 0.0


@pytest.mark.slow
def test_centroid_error_grows_without_delay_compensation(paper_runs):
    cfg = ReconConfig.paper(delay_compensation=False)
    runs = simulate_batch(cfg, seeds=SEEDS[:5])
    for off, on in zip(runs, paper_runs, strict=False):
        e = mt.uav_centroid_error(off)
        e_on = mt.uav_centroid_error(on)
        assert e[-1] > e[1500] > e[500]
        assert e[-1] > 2 * e_on[-1]
        # with compensation the bias is fixed after the first cycle
        assert abs(e_on[-1] - e_on[100]) < 0.05


def rollout_arrays(r):
    return {
        f.name: getattr(r, f.name)
        for f in dataclasses.fields(r)
        if isinstance(getattr(r, f.name), np.ndarray)
    }


def test_same_seed_same_trajectory_bit_for_bit(paper_runs):
    again = simulate(seed=3)
    for name, arr in rollout_arrays(again).items():
        np.testing.assert_array_equal(arr, getattr(paper_runs[3], name), err_msg=name)
    other = simulate(seed=4)
    assert not np.array_equal(other.ugv_pos[0], again.ugv_pos[0])
    assert not np.array_equal(other.uav_pos[-1], again.uav_pos[-1])


def test_batch_does_not_change_a_seed_result():
    cfg = ReconConfig.paper(graph="knearest", knn_k=3)
    batch = simulate_batch(cfg, seeds=[11, 12, 13], steps=400)
    single = simulate(cfg, seed=12, steps=400)
    for name, arr in rollout_arrays(single).items():
        np.testing.assert_array_equal(arr, getattr(batch[1], name), err_msg=name)


def test_no_global_rng_is_used():
    np.random.seed(0)  # noqa: NPY002 - the global RNG must not matter
    a = simulate(seed=5, steps=50)
    np.random.seed(1)  # noqa: NPY002 - the global RNG must not matter
    b = simulate(seed=5, steps=50)
    np.testing.assert_array_equal(a.uav_pos, b.uav_pos)
    unseeded = simulate(steps=5)
    assert isinstance(unseeded.seed, int)
    np.testing.assert_array_equal(simulate(seed=unseeded.seed, steps=5).ugv_pos, unseeded.ugv_pos)


def test_initial_state_replaces_the_draw():
    state = {
        "ugv_pos": np.arange(14.0).reshape(7, 2) * 0.3,
        "ugv_vel": np.zeros((7, 2)),
        "uav_pos": np.ones((4, 2)),
        "uav_heading": np.array([0.0, 1.0, 2.0, 3.0]),
    }
    r = simulate(steps=3, seed=0, initial_state=state)
    np.testing.assert_array_equal(r.ugv_pos[0], state["ugv_pos"])
    np.testing.assert_array_equal(r.uav_heading[0], state["uav_heading"])
    np.testing.assert_array_equal(r.ugv_centroid_est[0], state["ugv_pos"])
    with pytest.raises(ValueError, match="ugv_vel"):
        simulate(steps=3, initial_state={**state, "ugv_vel": np.zeros((6, 2))})
    with pytest.raises(ValueError, match="NaN"):
        simulate(steps=3, initial_state={**state, "uav_pos": np.full((4, 2), np.nan)})
    with pytest.raises(ValueError, match="unknown"):
        simulate(steps=3, initial_state={**state, "wind": 1.0})


@pytest.mark.parametrize(
    "overrides",
    [
        {"own_state": "current"},
        {"actuation_latency": 1},
        {"avoidance_trigger": "distance"},
        {"graph": "ring"},
        {"n_ugv": 2, "d": ()},
        {"d": (0.5,)},
        {"episode_steps": 1},
    ],
)
def test_options_run_without_nan(overrides):
    steps = None if "episode_steps" in overrides else 600
    r = simulate(ReconConfig.paper(**overrides), seed=0, steps=steps)
    for name, arr in rollout_arrays(r).items():
        if arr.dtype.kind == "f":
            assert np.all(np.isfinite(arr)), name


def test_partial_reset_matches_independent_environments():
    from recon_env import ReconCore

    cfg = ReconConfig.paper()
    batch = ReconCore(cfg, 3)
    batch.reset([np.random.default_rng(s) for s in (0, 1, 2)])
    singles = [ReconCore(cfg, 1) for _ in range(3)]
    for s, core in enumerate(singles):
        core.reset([np.random.default_rng(s)])
    rng = np.random.default_rng(0)

    def step_all(n):
        for _ in range(n):
            alpha, omega = rng.normal(0, 100, (3, 7, 2)), rng.normal(0, 100, (3, 4))
            batch.advance(alpha, omega)
            for b, core in enumerate(singles):
                core.advance(alpha[b : b + 1], omega[b : b + 1])

    step_all(25)
    batch.reset([np.random.default_rng(9)], env_ids=[1])
    singles[1].reset([np.random.default_rng(9)])
    step_all(25)
    assert list(batch.k) == [50, 25, 50]
    for b, core in enumerate(singles):
        for name in ReconCore.STATE:
            np.testing.assert_array_equal(getattr(batch, name)[b], getattr(core, name)[0], name)
