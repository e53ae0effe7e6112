"""UGV side of docs/model.md: TDMA tables (M1-M3), the reference controller (M4-M7) and the
centroid estimator (M8), on hand-computed cases and against per-agent loop oracles."""

import numpy as np
import pytest

from baselines.ugv import ugv_pair_forces, ugv_reference_accel
from recon_env import ReconConfig, ReconCore, simulate
from recon_env.task.controllers import ugv_action_from_obs, ugv_inputs_from_obs
from recon_env.task.observations import OnBoardObserver


def reference_accel(core: ReconCore, cfg: ReconConfig) -> np.ndarray:
    """The reference action through the on-board observation, the only route it acts by."""
    return ugv_action_from_obs(OnBoardObserver(cfg).ugv(core), cfg)


def pair_forces(core: ReconCore, cfg: ReconConfig) -> np.ndarray:
    """f_ij (B, N, N, 2), indexed by the other UGV j, from the on-board observations."""
    rel, vel, mask, own_vel, _ = ugv_inputs_from_obs(OnBoardObserver(cfg).ugv(core), cfg)
    f = ugv_pair_forces(rel, vel, mask, own_vel, T=cfg.T, a=cfg.a, r_d=cfg.r_d, kappa=cfg.kappa)
    full = np.zeros((core.B, core.N, core.N, 2))
    nbr = np.broadcast_to(core.nbr, (core.B, core.N, core.S))  # slot q of i holds nbr[i, q]
    bb, ii, qq = np.nonzero(nbr >= 0)
    full[bb, ii, nbr[bb, ii, qq]] = f[bb, ii, qq]
    return full


def make_core(cfg: ReconConfig, seed: int = 0, batch: int = 1) -> ReconCore:
    core = ReconCore(cfg, batch)
    core.reset([np.random.default_rng(seed + b) for b in range(batch)])
    return core


def zero_actions(core: ReconCore) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((core.B, core.N, 2)), np.zeros((core.B, core.M))


# ---------------------------------------------------------------- M1, M2: schedule and ages
@pytest.mark.parametrize("order", ["ascending", (2, 0, 3, 1)])
@pytest.mark.parametrize("graph", ["complete", "ring"])
def test_tdma_sender_stamps_and_ages(order, graph):
    cfg = ReconConfig.paper(n_ugv=4, graph=graph, tdma_order=order)
    seq = cfg.order()
    adj = cfg.static_adjacency()
    core = make_core(cfg)
    last = dict.fromkeys(range(4), 0)  # initial stamps are 0
    for k in range(14):
        s = seq[k % 4]  # M1: s(k) = order[k mod N]
        last[s] = k
        view = core.ugv_view()
        for i in range(4):
            for j in range(4):
                hears = adj[i, j] or i == j
                expect_stamp = last[j] if hears else 0
                assert core.tab_stamp[0, i, j] == expect_stamp
                assert view.age[0, i, j] == k - expect_stamp  # M2
                if hears:
                    assert 0 <= view.age[0, i, j] <= 3  # tau in {0..N-1}
        # the broadcast carries the sender's state at step k, to neighbours and itself
        for i in np.nonzero(adj[:, s] | (np.arange(4) == s))[0]:
            np.testing.assert_array_equal(core.tab_pos[0, i, s], core.ugv_pos[0, s])
            np.testing.assert_array_equal(core.tab_vel[0, i, s], core.ugv_vel[0, s])
            np.testing.assert_array_equal(core.tab_cen[0, i, s], core.ugv_cen[0, s])
        # UAVs hear every broadcast
        assert core.uav_tab_stamp[0, s] == k
        core.advance(*zero_actions(core))
    if order == "ascending" and graph == "complete":
        # steady state: age of j at step k is (k - j) mod N
        np.testing.assert_array_equal(core.ugv_view().age[0, 0], (14 - np.arange(4)) % 4)


def test_tables_are_per_receiver_on_a_sparse_graph():
    cfg = ReconConfig.paper(n_ugv=5, graph="ring")
    core = make_core(cfg)
    init = core.ugv_pos.copy()
    for _ in range(3):
        core.advance(np.ones((1, 5, 2)), np.zeros((1, 4)))
    # at k = 2, UGV 2 broadcast; 1, 2, 3 heard it, 0 and 4 still hold its initial entry
    np.testing.assert_array_equal(core.tab_pos[0, 0, 2], init[0, 2])
    np.testing.assert_array_equal(core.tab_pos[0, 4, 2], init[0, 2])
    assert not np.array_equal(core.tab_pos[0, 1, 2], init[0, 2])
    np.testing.assert_array_equal(core.tab_pos[0, 1, 2], core.tab_pos[0, 3, 2])


# ---------------------------------------------------------------- M3: compensation
def test_delay_compensation_is_exact_for_constant_velocities():
    cfg = ReconConfig.paper()
    core = make_core(cfg)
    for _ in range(20):
        view = core.ugv_view()
        # r^_ij = r~_ij + tau_ij T u~_ij equals r_j(k) when nobody accelerates
        np.testing.assert_allclose(
            view.pos_hat[0], np.broadcast_to(core.ugv_pos[0], (7, 7, 2)), rtol=0, atol=1e-12
        )
        expected = core.tab_cen + (view.age * cfg.T)[..., None] * core.tab_vel
        np.testing.assert_array_equal(view.cen_hat, expected)
        core.advance(*zero_actions(core))
    off = make_core(cfg.replace(delay_compensation=False))
    for _ in range(5):
        off.advance(*zero_actions(off))
    np.testing.assert_array_equal(off.ugv_view().pos_hat, off.tab_pos)
    np.testing.assert_array_equal(off.ugv_view().cen_hat, off.tab_cen)


def test_own_state_option_selects_the_diagonal():
    cfg = ReconConfig.paper(own_state="current")
    core = make_core(cfg)
    for _ in range(3):
        core.advance(np.full((1, 7, 2), 5.0), np.zeros((1, 4)))
    view, i = core.ugv_view(), np.arange(7)
    np.testing.assert_array_equal(view.pos_hat[0, i, i], core.ugv_pos[0])
    np.testing.assert_array_equal(view.vel_tilde[0, i, i], core.ugv_vel[0])
    np.testing.assert_array_equal(view.cen_hat[0, i, i], core.ugv_cen[0])
    bc = make_core(ReconConfig.paper())
    for _ in range(3):
        bc.advance(np.full((1, 7, 2), 5.0), np.zeros((1, 4)))
    v2 = bc.ugv_view()
    # broadcast: UGV 5 last broadcast at k = -2 -> the initial entry, compensated by age 3
    np.testing.assert_array_equal(v2.vel_tilde[0, 5, 5], bc.tab_vel[0, 5, 5])
    assert not np.array_equal(v2.vel_tilde[0, 5, 5], bc.ugv_vel[0, 5])


# ---------------------------------------------------------------- M4-M7
def test_controller_hand_computed_pair():
    # own entry at 0, neighbour at (2, 0); u~_ii = (1, 0), u~_ij = (0, 1), u_i(k) = (.5, .5)
    alpha = ugv_reference_accel(
        np.array([[2.0, 0.0]]),
        np.array([[0.0, 1.0]]),
        np.array([True]),
        np.array([1.0, 0.0]),
        np.array([0.5, 0.5]),
        T=0.1,
        a=1.0,
        r_d=1.0,
        kappa=1.0,
    )
    # u_bar = (.5, .5); e = (-1, 0), e.v = -1, bracket = 2 - 1 - 0.1 = 0.9
    # f_ij = 2 * 0.9 * (-1, 0); f_i = -0.1 * f_ij = (0.18, 0); alpha = f_i / T
    np.testing.assert_allclose(alpha, [1.8, 0.0], rtol=1e-12)


def loop_oracle(view, cfg, i):
    """Per-agent transcription of M4-M7 (the test oracle; the hot path has no loops)."""
    nbrs = [j for j in range(view.pos.shape[1]) if view.adjacency[0, i, j]]
    r_ii, u_ii = view.pos_hat[0, i, i], view.vel_tilde[0, i, i]
    u_bar = (u_ii + sum(view.vel_tilde[0, i, j] for j in nbrs)) / (1 + len(nbrs))
    f = np.zeros(2)
    for j in nbrs:
        qv = r_ii - view.pos_hat[0, i, j]
        rho = np.linalg.norm(qv)
        if rho == 0:
            continue
        e = qv / rho
        v = u_ii - view.vel_tilde[0, i, j]
        f += 2 * cfg.a * (rho - cfg.r_d + cfg.kappa * cfg.T * e @ v) * e
    return (u_bar - cfg.T * f - view.vel[0, i]) / cfg.T


@pytest.mark.parametrize("graph", ["ring", "knearest", "complete"])
@pytest.mark.parametrize("own_state", ["broadcast", "current"])
def test_controller_matches_per_agent_oracle(graph, own_state):
    cfg = ReconConfig.paper(n_ugv=6, graph=graph, knn_k=2, own_state=own_state, kappa=0.7)
    core = make_core(cfg, seed=3)
    rng = np.random.default_rng(1)
    for _ in range(9):
        core.advance(rng.normal(0, 50, (1, 6, 2)), np.zeros((1, 4)))
    view = core.ugv_view()
    alpha = reference_accel(core, cfg)
    for i in range(6):
        np.testing.assert_allclose(alpha[0, i], loop_oracle(view, cfg, i), rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("graph", ["complete", "ring"])
def test_pair_forces_antisymmetric_under_broadcast(graph):
    cfg = ReconConfig.paper(graph=graph)
    core = make_core(cfg, seed=2)
    rng = np.random.default_rng(0)
    for k in range(30):
        view = core.ugv_view()
        f = pair_forces(core, cfg)
        linked = view.adjacency[0]
        if graph == "complete" or k >= cfg.n_ugv:
            # both ends use the same broadcast entries (equal up to rounding of the
            # egocentric observation, which is relative to each UGV's current position)
            np.testing.assert_allclose(
                f[0][linked], -np.swapaxes(f[0], 0, 1)[linked], rtol=1e-9, atol=1e-9
            )
        core.advance(rng.normal(0, 100, (1, 7, 2)), np.zeros((1, 4)))
    # with own_state="current" the ends use different data and antisymmetry is lost
    cur = make_core(cfg.replace(own_state="current"), seed=2)
    for _ in range(5):
        cur.advance(rng.normal(0, 100, (1, 7, 2)), np.zeros((1, 4)))
    fc = pair_forces(cur, cur.config)[0]
    assert not np.allclose(fc + np.swapaxes(fc, 0, 1), 0.0)


def test_reference_velocity_update_is_u_bar_plus_f():
    cfg = ReconConfig.paper()
    core = make_core(cfg, seed=4)
    for _ in range(4):
        core.advance(*zero_actions(core))
    view = core.ugv_view()
    alpha = reference_accel(core, cfg)
    f = -cfg.T * pair_forces(core, cfg).sum(axis=2)
    u_bar = view.vel_tilde.mean(axis=2)  # complete graph: (u~_ii + sum_j u~_ij) / N
    core.advance(alpha, np.zeros((1, 4)))
    np.testing.assert_allclose(core.ugv_vel, u_bar + f, rtol=1e-9, atol=1e-12)  # M7


def test_coincident_ugvs_produce_no_nan():
    cfg = ReconConfig.paper()
    state = {
        "ugv_pos": np.zeros((7, 2)),
        "ugv_vel": np.zeros((7, 2)),
        "uav_pos": np.zeros((4, 2)),
        "uav_heading": np.zeros(4),
    }
    r = simulate(cfg, steps=50, seed=0, initial_state=state)
    for name in ("ugv_pos", "ugv_vel", "ugv_centroid_est", "uav_pos", "uav_heading", "uav_omega"):
        assert np.all(np.isfinite(getattr(r, name))), name
    # coincident pairs exert no force and equal velocities stay aligned: nobody moves
    np.testing.assert_array_equal(r.ugv_pos[-1], 0.0)


def test_plant_clips_acceleration_per_axis():
    cfg = ReconConfig.paper(alpha_max=10.0)
    core = make_core(cfg)
    u0 = core.ugv_vel.copy()
    applied, _ = core.advance(np.array([[[1e6, -3.0]] * 7]), np.zeros((1, 4)))
    np.testing.assert_array_equal(applied[0, :, 0], 10.0)
    np.testing.assert_array_equal(applied[0, :, 1], -3.0)
    np.testing.assert_allclose(core.ugv_vel, u0 + cfg.T * applied, rtol=0, atol=1e-15)


# ---------------------------------------------------------------- M8
@pytest.mark.parametrize("compensation", [True, False])
def test_centroid_estimator_against_oracle(compensation):
    cfg = ReconConfig.paper(n_ugv=5, graph="ring", delay_compensation=compensation)
    core = make_core(cfg, seed=5)
    np.testing.assert_array_equal(core.ugv_cen, core.ugv_pos)  # c_i(0) = r_i(0)
    rng = np.random.default_rng(2)
    for _ in range(12):
        view = core.ugv_view()
        expect = np.empty((5, 2))
        for i in range(5):
            members = [i] + [j for j in range(5) if view.adjacency[0, i, j]]
            expect[i] = sum(view.cen_hat[0, i, j] for j in members) / len(members)
            expect[i] += cfg.T * core.ugv_vel[0, i]
        core.advance(rng.normal(0, 30, (1, 5, 2)), np.zeros((1, 4)))
        np.testing.assert_allclose(core.ugv_cen[0], expect, rtol=1e-12, atol=1e-14)


def test_redraw_keeps_ugvs_apart_and_in_range():
    cfg = ReconConfig.paper(ugv_min_separation=0.5)
    core = make_core(cfg, batch=16)
    diff = core.ugv_pos[:, :, None] - core.ugv_pos[:, None]
    dist = np.linalg.norm(diff, axis=-1) + np.eye(7) * 1e9
    assert dist.min() >= 0.5
    assert np.all(np.abs(core.ugv_pos) <= 1.7) and np.all(np.abs(core.ugv_vel) <= 1.0)
    assert np.all((core.uav_pos >= -4.89) & (core.uav_pos <= 2.89))


@pytest.mark.slow
def test_knearest_graph_is_connected_and_symmetric():
    cfg = ReconConfig.paper(n_ugv=12, graph="knearest", knn_k=1)
    core = make_core(cfg, batch=8)
    from recon_env.sim.graph import is_connected

    assert np.all(is_connected(core.adjacency))
    np.testing.assert_array_equal(core.adjacency, np.swapaxes(core.adjacency, 1, 2))
    assert np.all(core.adjacency.sum(-1) >= 1)
