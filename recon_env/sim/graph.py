"""UGV communication graphs (docs/model.md, the radio): adjacency builders and connectivity.

All adjacency matrices are bool, symmetric, with a zero diagonal. Builders that depend on
positions are batched over a leading environment axis.
"""

from __future__ import annotations

import numpy as np


def complete(n: int) -> np.ndarray:
    """Complete graph on n vertices, (n, n) bool."""
    return ~np.eye(n, dtype=bool)


def ring(n: int) -> np.ndarray:
    """Cycle graph i ~ i +- 1 (mod n), (n, n) bool. For n = 2 this is the single edge."""
    idx = np.arange(n)
    adj = np.zeros((n, n), dtype=bool)
    adj[idx, (idx + 1) % n] = True
    adj[(idx + 1) % n, idx] = True
    np.fill_diagonal(adj, False)
    return adj


def knearest(pos: np.ndarray, k: int) -> np.ndarray:
    """Symmetrized k-nearest-neighbour graph of positions ``pos`` (B, N, 2) -> (B, N, N) bool.

    i ~ j iff j is among the k nearest of i or i among the k nearest of j (ties broken by
    index, via a stable sort), so every vertex has degree >= k.
    """
    diff = pos[:, :, None, :] - pos[:, None, :, :]  # (B, N, N, 2)
    dist = np.einsum("bijc,bijc->bij", diff, diff)  # squared distances (B, N, N)
    n = pos.shape[1]
    dist[:, np.arange(n), np.arange(n)] = np.inf
    nearest = np.argsort(dist, axis=-1, kind="stable")[:, :, :k]  # (B, N, k)
    adj = np.zeros(dist.shape, dtype=bool)
    np.put_along_axis(adj, nearest, True, axis=-1)
    return adj | np.swapaxes(adj, -1, -2)


def is_connected(adj: np.ndarray) -> bool | np.ndarray:
    """Connectivity of (N, N) or (B, N, N) adjacency; returns bool or (B,) bool.

    Boolean reachability by repeated squaring of (I + A): log2(N) matrix products.
    """
    a = np.asarray(adj, dtype=bool)
    single = a.ndim == 2
    if single:
        a = a[None]
    n = a.shape[-1]
    reach = (a | np.eye(n, dtype=bool)).astype(np.float64)
    steps = 1
    while steps < n:
        reach = np.minimum(reach @ reach, 1.0)
        steps *= 2
    out = np.all(reach[:, 0, :] > 0, axis=-1)
    return bool(out[0]) if single else out
