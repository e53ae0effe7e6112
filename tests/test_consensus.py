"""Consensus analysis of the TDMA-delayed velocity alignment (docs/model.md M7), and its agreement
with the simulator at a = 0 (no potential forces, u_i(k+1) = u_bar_i)."""

from __future__ import annotations

import numpy as np
import pytest

from recon_env import ReconConfig, simulate
from recon_env.sim import consensus as cs
from recon_env.sim import graph as gr


# ---------------------------------------------------------------------- graphs
def path(n: int) -> np.ndarray:
    adj = np.zeros((n, n), dtype=int)
    i = np.arange(n - 1)
    adj[i, i + 1] = adj[i + 1, i] = 1
    return adj


def random_connected(n: int, p: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    while True:
        upper = np.triu(rng.random((n, n)) < p, k=1)
        adj = upper | upper.T
        if gr.is_connected(adj):
            return adj


GRAPHS = {
    "complete5": gr.complete(5),
    "ring6": gr.ring(6),
    "random6": random_connected(6, 0.4, seed=12345),
    "path4": path(4),
}
OWN = ("broadcast", "current")


# ---------------------------------------------------------------------- 1. worked example
def test_worked_example_n3_complete():
    """docs/model.md M7 worked check: N = 3, complete graph, ascending order, broadcast."""
    adj = gr.complete(3)
    m = cs.cycle_matrix(adj)
    assert m.shape == (9, 9)
    zero_cols = np.flatnonzero(~np.any(m != 0.0, axis=0))
    assert zero_cols.size == 3**2 - 3
    kept = cs.kept_indices(adj)
    assert kept.tolist() == [[0, 0], [1, 2], [2, 1]]  # flat 0, 5, 7
    assert (kept[:, 0] * 3 + kept[:, 1]).tolist() == [0, 5, 7]
    mbar = cs.reduced_cycle_matrix(adj)
    expected = np.array([[16, 7, 4], [12, 12, 3], [9, 9, 9]]) / 27.0
    np.testing.assert_allclose(mbar, expected, rtol=0, atol=1e-12)
    w = cs.consensus_weights(adj)
    np.testing.assert_allclose(w, [1 / 2, 1 / 3, 1 / 6], rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        np.linalg.matrix_power(mbar, 60), np.outer(np.ones(3), w), rtol=0, atol=1e-12
    )
    # int adjacency, explicit order and the string "ascending" give the same matrix
    adj_int = adj.astype(int)
    for order in (None, "ascending", np.arange(3), (0, 1, 2)):
        np.testing.assert_array_equal(cs.reduced_cycle_matrix(adj_int, order), mbar)


def test_tdma_ages():
    np.testing.assert_array_equal(cs.tdma_ages(3, None, 0), [0, 2, 1])
    np.testing.assert_array_equal(cs.tdma_ages(3, None, 2), [2, 1, 0])
    order = np.array([2, 0, 3, 1])
    for t in range(4):
        ages = cs.tdma_ages(4, order, t)
        assert ages[order[t]] == 0
        assert ages[order[(t - 1) % 4]] == 1
        assert sorted(ages.tolist()) == [0, 1, 2, 3]


def test_step_matrix_structure():
    adj = gr.ring(4)
    ages = np.array([0, 3, 2, 1])
    w = cs.weight_matrix(adj)
    for own in OWN:
        h = cs.step_matrix(adj, ages, own)
        assert h.shape == (16, 16)
        np.testing.assert_allclose(h.sum(axis=1), 1.0, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(h[4:, :12], np.eye(12))
        np.testing.assert_array_equal(h[4:, 12:], 0.0)
        first = h[:4].reshape(4, 4, 4)  # [i, d, j]
        for d in range(4):
            for i in range(4):
                for j in range(4):
                    if own == "current" and i == j:
                        want = w[i, i] * (d == 0)
                    else:
                        want = w[i, j] * (ages[j] == d)
                    assert first[i, d, j] == want


# ---------------------------------------------------------------------- 2. properties
@pytest.mark.parametrize("own", OWN)
@pytest.mark.parametrize("name", sorted(GRAPHS))
def test_reduced_matrix_properties(name, own):
    adj = GRAPHS[name]
    n = adj.shape[0]
    for order in (None, np.random.default_rng(7).permutation(n)):
        mbar = cs.reduced_cycle_matrix(adj, order, own)
        kept = cs.kept_indices(adj, order, own)
        assert mbar.shape == (kept.shape[0],) * 2
        assert np.all(mbar >= 0.0)
        np.testing.assert_allclose(mbar.sum(axis=1), 1.0, rtol=0, atol=1e-12)
        # every agent's current velocity is either kept or computed from kept entries
        assert kept.shape[0] == (n if own == "broadcast" else 2 * n - 1)
        w = cs.consensus_weights(adj, order, own)
        assert np.all(w > 0.0)
        assert abs(w.sum() - 1.0) < 1e-12
        np.testing.assert_allclose(w @ mbar, w, rtol=0, atol=1e-12)
        rate = cs.convergence_rate(adj, order, own)
        assert 0.0 <= rate < 1.0
        cycles = int(np.ceil(np.log(1e-13) / np.log(max(rate, 1e-3)))) + 5
        np.testing.assert_allclose(
            np.linalg.matrix_power(mbar, cycles), np.outer(np.ones(len(w)), w), atol=1e-10
        )


def test_disconnected_graph_rejected_or_no_consensus():
    """Choice: rejected by default, as in ReconConfig; with allow_disconnected=True the rate is 1
    (no consensus), and consensus_weights always rejects (no unique limit row)."""
    adj = np.zeros((4, 4), dtype=int)
    adj[0, 1] = adj[1, 0] = adj[2, 3] = adj[3, 2] = 1
    with pytest.raises(ValueError, match="adjacency"):
        cs.reduced_cycle_matrix(adj)
    with pytest.raises(ValueError, match="adjacency"):
        cs.convergence_rate(adj)
    with pytest.raises(ValueError, match="adjacency"):
        cs.consensus_weights(adj)
    for own in OWN:
        mbar = cs.reduced_cycle_matrix(adj, own_state=own, allow_disconnected=True)
        np.testing.assert_allclose(mbar.sum(axis=1), 1.0, atol=1e-12)
        rate = cs.convergence_rate(adj, own_state=own, allow_disconnected=True)
        assert rate == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize(
    ("call", "arg"),
    [
        (lambda: cs.cycle_matrix(np.ones((3, 2))), "adjacency"),
        (lambda: cs.cycle_matrix([[0, 2], [2, 0]]), "adjacency"),
        (lambda: cs.cycle_matrix([[1, 1], [1, 0]]), "adjacency"),
        (lambda: cs.cycle_matrix([[0, 1, 1], [0, 0, 1], [1, 1, 0]]), "adjacency"),
        (lambda: cs.cycle_matrix(gr.complete(3), order=(0, 0, 1)), "order"),
        (lambda: cs.cycle_matrix(gr.complete(3), order=(0, 1)), "order"),
        (lambda: cs.cycle_matrix(gr.complete(3), order="descending"), "order"),
        (lambda: cs.cycle_matrix(gr.complete(3), own_state="mine"), "own_state"),
        (lambda: cs.step_matrix(gr.complete(3), [0, 1, 3]), "ages"),
        (lambda: cs.step_matrix(gr.complete(3), [0, 1]), "ages"),
        (lambda: cs.tdma_ages(0), "n"),
        (lambda: cs.tdma_ages(3, [2, 1, 1]), "order"),
    ],
)
def test_validation(call, arg):
    with pytest.raises(ValueError, match=arg):
        call()


# ---------------------------------------------------------------------- 3. simulator
def _config(n, graph, order, own, **kw):
    if graph == "matrix":
        kw["adjacency"] = tuple(tuple(int(x) for x in row) for row in GRAPHS["path4"])
    return ReconConfig.paper(
        a=0.0,
        n_ugv=n,
        graph=graph,
        tdma_order=order,
        own_state=own,
        d=(),
        n_uav=0,
        **kw,
    )


def _kept(vel: np.ndarray, kept: np.ndarray, k: int) -> np.ndarray:
    """Kept entries u_j(k - d) for (d, j) in kept: (K, 2), both axes."""
    return vel[k - kept[:, 0], kept[:, 1]]


SIM_CASES = [
    (3, "complete", "ascending"),
    (7, "complete", "ascending"),
    (6, "ring", "ascending"),
    (5, "complete", (3, 0, 4, 1, 2)),
    (6, "ring", (2, 5, 0, 3, 1, 4)),
    (4, "matrix", (1, 3, 0, 2)),
]


@pytest.mark.parametrize("own", OWN)
@pytest.mark.parametrize(("n", "graph", "order"), SIM_CASES)
def test_one_cycle_matches_simulator(n, graph, order, own):
    """x(k0 + N) = M_bar x(k0) on the simulated velocities, both axes (a = 0)."""
    cfg = _config(n, graph, order, own, delay_compensation=(n % 2 == 1))
    k0 = 2 * n  # >= N and order[0] broadcasts at k0
    r = simulate(cfg, steps=k0 + 2 * n, seed=0)
    order_arg = None if order == "ascending" else order
    mbar = cs.reduced_cycle_matrix(r.adjacency, order_arg, own)
    kept = cs.kept_indices(r.adjacency, order_arg, own)
    for start in (k0, k0 + n):
        x0 = _kept(r.ugv_vel, kept, start)
        x1 = _kept(r.ugv_vel, kept, start + n)
        scale = np.abs(x0).max()
        np.testing.assert_allclose(mbar @ x0, x1, rtol=1e-12, atol=1e-12 * scale)


def test_simulator_check_is_discriminating():
    """The one-cycle check fails with the wrong own_state or the wrong TDMA order.

    (On the complete graph with own_state="broadcast" all UGVs hold the same table, so all
    velocities are equal from k = 1 on and the order cannot be told apart: use a ring.)
    """
    n, order = 6, (2, 5, 0, 3, 1, 4)
    r = simulate(_config(n, "ring", order, "broadcast"), steps=4 * n, seed=0)
    k0 = 2 * n
    for wrong in ((order, "current"), (None, "broadcast")):
        mbar = cs.reduced_cycle_matrix(r.adjacency, *wrong)
        kept = cs.kept_indices(r.adjacency, *wrong)
        x0, x1 = _kept(r.ugv_vel, kept, k0), _kept(r.ugv_vel, kept, k0 + n)
        assert np.abs(mbar @ x0 - x1).max() > 1e-6


@pytest.mark.parametrize("n", [2, 3, 5, 7])
def test_complete_broadcast_closed_form(n):
    """Complete graph, own_state="broadcast": every UGV computes the same u_bar, so the cycle
    reduces to v(k+1) = mean_d v(k - d), whose invariant gives w_d = 2 (N - d) / (N (N + 1))
    for the kept entries, which are (d, order[-d]) in increasing d; the order is irrelevant."""
    adj = gr.complete(n)
    want = 2.0 * (n - np.arange(n)) / (n * (n + 1))
    for order in (None, np.random.default_rng(n).permutation(n)):
        kept = cs.kept_indices(adj, order)
        perm = np.arange(n) if order is None else order
        np.testing.assert_array_equal(kept[:, 0], np.arange(n))
        np.testing.assert_array_equal(kept[:, 1], perm[-np.arange(n) % n])
        np.testing.assert_allclose(cs.consensus_weights(adj, order), want, rtol=0, atol=1e-12)
    r = simulate(_config(n, "complete", "ascending", "broadcast"), steps=3, seed=0)
    np.testing.assert_allclose(r.ugv_vel[1:], r.ugv_vel[1:, :1].repeat(n, axis=1), atol=1e-15)


# ---------------------------------------------------------------------- 4. consensus value
@pytest.mark.parametrize("own", OWN)
@pytest.mark.parametrize(("n", "graph", "order"), SIM_CASES)
def test_simulator_converges_to_predicted_consensus(n, graph, order, own):
    cfg = _config(n, graph, order, own)
    order_arg = None if order == "ascending" else order
    adj = cfg.static_adjacency()
    rate = cs.convergence_rate(adj, order_arg, own)
    cycles = int(np.ceil(np.log(1e-14) / np.log(rate))) + 5
    k0 = 2 * n
    r = simulate(cfg, steps=k0 + cycles * n, seed=0)
    kept = cs.kept_indices(adj, order_arg, own)
    w = cs.consensus_weights(adj, order_arg, own)
    x0 = _kept(r.ugv_vel, kept, k0)  # (K, 2)
    target = w @ x0  # (2,)
    np.testing.assert_allclose(r.ugv_vel[-1], np.broadcast_to(target, (n, 2)), rtol=0, atol=1e-9)
    # the consensus value is in general not the plain average of the initial velocities
    if (n, graph, order, own) == (3, "complete", "ascending", "broadcast"):
        assert np.abs(target - r.ugv_vel[k0].mean(axis=0)).max() > 1e-3
