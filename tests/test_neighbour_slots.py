"""The neighbour tables of a graph (kernels.neighbour_slots) against the definition."""

from __future__ import annotations

import numpy as np
import pytest

from recon_env.sim import kernels as kn


def _by_definition(adj, S):
    """nbr, rev, deg one entry at a time, as the kernels read them."""
    G, N = adj.shape[0], adj.shape[1]
    nbr = np.full((G, N, S), -1, dtype=np.int64)
    rev = np.full((G, N, S), -1, dtype=np.int64)
    deg = np.zeros((G, N), dtype=np.int64)
    for g in range(G):
        for i in range(N):
            for j in range(N):
                if adj[g, i, j] and j != i:
                    if deg[g, i] >= S:
                        raise ValueError("a UGV has more neighbours than table slots")
                    nbr[g, i, deg[g, i]] = j
                    deg[g, i] += 1
        for i in range(N):
            for q in range(deg[g, i]):
                j = nbr[g, i, q]
                for r in range(deg[g, j]):
                    if nbr[g, j, r] == i:
                        rev[g, i, q] = r
    return nbr, rev, deg


@pytest.mark.parametrize("symmetric", [True, False])
def test_tables_match_the_definition_on_random_graphs(symmetric):
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(200):
        G, N = int(rng.integers(1, 4)), int(rng.integers(1, 9))
        adj = rng.random((G, N, N)) < rng.random()
        if symmetric:
            adj |= adj.transpose(0, 2, 1)
        S = int(rng.integers(1, N + 3))  # fewer slots than neighbours, as many, more
        try:
            want = _by_definition(adj, S)
        except ValueError:
            with pytest.raises(ValueError, match="more neighbours than table slots"):
                kn.neighbour_slots(adj, S)
            continue
        got = kn.neighbour_slots(adj, S)
        for w, o in zip(want, got, strict=True):
            assert o.dtype == np.int64 and o.shape == w.shape
            np.testing.assert_array_equal(o, w)
        checked += 1
    assert checked > 50


def test_ring_of_four_and_self_loops_ignored():
    adj = np.zeros((1, 4, 4), dtype=bool)
    for i in range(4):
        adj[0, i, (i + 1) % 4] = adj[0, (i + 1) % 4, i] = True
        adj[0, i, i] = True  # a self loop is not a neighbour
    nbr, rev, deg = kn.neighbour_slots(adj, 3)
    np.testing.assert_array_equal(deg[0], [2, 2, 2, 2])
    np.testing.assert_array_equal(nbr[0, 0], [1, 3, -1])
    np.testing.assert_array_equal(nbr[0, 3], [0, 2, -1])
    assert nbr[0, 3, rev[0, 0, 1]] == 0  # the slot of 0 in the table of 3
    np.testing.assert_array_equal(rev[0, :, 2], [-1, -1, -1, -1])


def test_a_one_sided_edge_has_no_reverse_slot_and_numbers_count_as_edges():
    adj = np.zeros((1, 3, 3))
    adj[0, 0, 2] = 0.5  # 0 lists 2, 2 does not list 0
    adj[0, 1, 2] = adj[0, 2, 1] = np.nan  # nonzero: an edge
    nbr, rev, deg = kn.neighbour_slots(adj, 2)
    np.testing.assert_array_equal(deg[0], [1, 1, 1])
    assert nbr[0, 0, 0] == 2 and rev[0, 0, 0] == -1
    assert nbr[0, 1, 0] == 2 and rev[0, 1, 0] == 0


@pytest.mark.parametrize("shape", [(3, 3), (1, 3, 4), (2, 2, 2, 2), ()])
def test_a_table_of_the_wrong_shape_is_refused_by_name(shape):
    with pytest.raises(ValueError, match=r"adj must be \(G, N, N\)"):
        kn.neighbour_slots(np.zeros(shape, dtype=bool), 2)


def test_empty_graph_and_no_slots():
    nbr, rev, deg = kn.neighbour_slots(np.zeros((2, 3, 3), dtype=bool), 0)
    assert nbr.shape == rev.shape == (2, 3, 0) and deg.tolist() == [[0, 0, 0]] * 2
    with pytest.raises(ValueError, match="more neighbours"):
        kn.neighbour_slots(np.ones((1, 2, 2), dtype=bool), 0)
