"""Consensus analysis of the TDMA-delayed velocity alignment (docs/model.md M1, M2, M4, M7).

With no potential forces (a = 0) the reference controller of M7 makes every UGV velocity the
weighted average of the (delayed) table velocities, u_i(k+1) = u_bar_i (M4). Stacking the last
N velocities in the augmented state (per axis; the 2-D dynamics are these matrices
Kronecker I_2)

    U(k) = [u(k); u(k-1); ...; u(k-N+1)],   shape (N*N,),   index d*N + j  <->  u_j(k - d),

gives U(k+1) = H(k) U(k) (M7). The first block row of H(k) is [W P_0(k), ..., W P_{N-1}(k)]
with W = (I + D)^-1 (I + A) and P_d(k) = diag(1[tau_j(k) = d]); the lower block rows shift U
down one block. Over one TDMA cycle the product M = H(last) ... H(first) is periodic; its zero
columns (data never read) are removed to give the reduced matrix M_bar, whose powers converge
to 1 w, with w the left Perron eigenvector (the consensus weights, not the plain average).

Ages are the steady-state TDMA ages: at the step where ``order[t]`` broadcasts, the UGV that
broadcast ``d`` steps before has age ``d`` (M1, M2). In the simulator this holds from step
N - 1 on (the initial tables hold the k = 0 state with stamp 0). Only neighbours' entries are
weighted by W, and a neighbour hears every broadcast of j, so the age of j's data is the same
for every receiver that uses it: one age per subject j.

Disconnected graphs: the consensus value is not unique (the eigenvalue 1 of M_bar has the
multiplicity of the number of components). As in :class:`recon_env.ReconConfig`, they are
rejected with a :class:`ValueError` unless ``allow_disconnected=True`` is passed;
:func:`convergence_rate` then returns 1 (no consensus), and :func:`consensus_weights` always
rejects them because no single limit row exists.
"""

from __future__ import annotations

import math

import numpy as np

from recon_env.sim import graph as _graph

OWN_STATES = ("broadcast", "current")  # the own_state options (also ReconConfig)

__all__ = [
    "OWN_STATES",
    "consensus_weights",
    "convergence_rate",
    "cycle_matrix",
    "kept_indices",
    "linearized_cycle_map",
    "reduced_cycle_matrix",
    "relative_spectral_radius",
    "step_matrix",
    "tdma_ages",
    "weight_matrix",
]


# ---------------------------------------------------------------------- validation
def _check_adjacency(adjacency: object, allow_disconnected: bool) -> np.ndarray:
    """Validate a 0/1 adjacency (bool or int) -> (N, N) bool."""
    adj = np.asarray(adjacency)
    if adj.ndim != 2 or adj.shape[0] != adj.shape[1]:
        raise ValueError(f"adjacency: must be a square (N, N) matrix, got shape {adj.shape}")
    n = adj.shape[0]
    if n < 1:
        raise ValueError("adjacency: needs at least one UGV")
    if adj.dtype != bool:
        if not (np.issubdtype(adj.dtype, np.integer) or np.issubdtype(adj.dtype, np.floating)):
            raise ValueError(f"adjacency: must be a bool or 0/1 numeric array, got {adj.dtype}")
        if not np.all((adj == 0) | (adj == 1)):
            raise ValueError("adjacency: entries must be 0 or 1")
        adj = adj == 1
    if np.any(np.diag(adj)):
        raise ValueError("adjacency: must have a zero diagonal (no self loops)")
    if not np.array_equal(adj, adj.T):
        raise ValueError("adjacency: must be symmetric (the radio links are undirected)")
    if not allow_disconnected and not _graph.is_connected(adj):
        raise ValueError(
            "adjacency: the UGV graph is not connected, so velocity consensus is impossible "
            "(pass allow_disconnected=True to analyse it anyway)"
        )
    return adj


def _check_order(order: object, n: int) -> np.ndarray:
    """Validate a TDMA order (None / "ascending" / permutation of 0..n-1) -> (N,) int64."""
    if order is None or (isinstance(order, str) and order == "ascending"):
        return np.arange(n, dtype=np.int64)
    if isinstance(order, str):
        raise ValueError(f'order: unknown order {order!r}; use None, "ascending" or a permutation')
    arr = np.asarray(order)
    if arr.shape != (n,) or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"order: must be an integer array of shape ({n},), got {order!r}")
    if not np.array_equal(np.sort(arr), np.arange(n)):
        raise ValueError(f"order: must be a permutation of 0..{n - 1}, got {arr.tolist()}")
    return arr.astype(np.int64)


def _check_own_state(own_state: object) -> str:
    if own_state not in OWN_STATES:
        raise ValueError(f"own_state: unknown option {own_state!r}; choose one of {OWN_STATES}")
    return str(own_state)


def _check_n(n: object) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n: must be a positive int, got {n!r}")
    return int(n)


# ---------------------------------------------------------------------- building blocks
def weight_matrix(adjacency: object, *, allow_disconnected: bool = False) -> np.ndarray:
    """W = (I + D)^-1 (I + A) of M4/M7, (N, N) float64, row-stochastic.

    adjacency: (N, N) bool or 0/1 int, symmetric, zero diagonal.
    """
    adj = _check_adjacency(adjacency, allow_disconnected)
    hears = adj | np.eye(adj.shape[0], dtype=bool)
    return hears / hears.sum(axis=1, keepdims=True)


def tdma_ages(n: int, order: object = None, step_in_cycle: int = 0) -> np.ndarray:
    """Steady-state ages tau_j (steps) of every UGV's data (M1, M2), shape (N,) int64.

    At the step where ``order[step_in_cycle]`` broadcasts, that UGV has age 0, the previous
    broadcaster ``order[step_in_cycle - 1]`` age 1, ..., i.e.
    ``tau[order[(step_in_cycle - d) % N]] = d``. ``order``: None / "ascending" (= arange(N)) or a
    permutation (N,). ``step_in_cycle`` is taken modulo N.
    """
    n = _check_n(n)
    perm = _check_order(order, n)
    if isinstance(step_in_cycle, bool) or not isinstance(step_in_cycle, int | np.integer):
        raise ValueError(f"step_in_cycle: must be an int, got {step_in_cycle!r}")
    d = np.arange(n)
    ages = np.empty(n, dtype=np.int64)
    ages[perm[(int(step_in_cycle) - d) % n]] = d
    return ages


def step_matrix(
    adjacency: object,
    ages: object,
    own_state: str = "broadcast",
    *,
    allow_disconnected: bool = False,
) -> np.ndarray:
    """One-step matrix H(k) of M7 (per axis), shape (N*N, N*N), with U(k+1) = H(k) U(k).

    U(k) = [u(k); u(k-1); ...; u(k-N+1)], entry d*N + j = u_j(k - d).
    adjacency: (N, N) bool or 0/1 int. ages: (N,) ints tau_j(k) in 0..N-1 (M2).
    First block row, block d: W P_d with P_d = diag(1[tau_j = d]) (``own_state="broadcast"``,
    agent i uses its own last broadcast entry), or diag(W) 1[d = 0] + offdiag(W) P_d
    (``own_state="current"``: agent i uses u_i(k) for itself). Lower block rows: identity
    blocks shifting U down one block.
    """
    own_state = _check_own_state(own_state)
    w = weight_matrix(adjacency, allow_disconnected=allow_disconnected)
    n = w.shape[0]
    tau = np.asarray(ages)
    if tau.shape != (n,) or not np.issubdtype(tau.dtype, np.integer):
        raise ValueError(f"ages: must be an integer array of shape ({n},), got {ages!r}")
    if np.any((tau < 0) | (tau >= n)):
        raise ValueError(f"ages: must lie in 0..{n - 1}, got {tau.tolist()}")
    own = np.diag(np.diag(w)) if own_state == "current" else np.zeros_like(w)
    others = w - own
    h = np.zeros((n * n, n * n))
    for d in range(n):
        block = others * (tau == d)[None, :]  # W P_d: column j kept iff tau_j = d
        if d == 0:
            block = block + own
        h[:n, d * n : (d + 1) * n] = block
    h[n:, : n * (n - 1)] = np.eye(n * (n - 1))
    return h


def cycle_matrix(
    adjacency: object,
    order: object = None,
    own_state: str = "broadcast",
    *,
    allow_disconnected: bool = False,
) -> np.ndarray:
    """Cycle matrix M = H(N-1) ... H(0) of M7, shape (N*N, N*N), U(k0 + N) = M U(k0).

    H(t) is :func:`step_matrix` with the steady-state ages :func:`tdma_ages` at the step where
    ``order[t]`` broadcasts; the cycle starts at a step k0 where ``order[0]`` broadcasts.
    adjacency: (N, N) bool or 0/1 int; order: None / "ascending" or a permutation (N,).
    """
    adj = _check_adjacency(adjacency, allow_disconnected)
    n = adj.shape[0]
    perm = _check_order(order, n)
    m = np.eye(n * n)
    for t in range(n):
        h = step_matrix(adj, tdma_ages(n, perm, t), own_state, allow_disconnected=True)
        m = h @ m
    return m


def _nonzero_columns(m: np.ndarray) -> np.ndarray:
    # Every entry of M is a sum of products of nonnegative weights, so there is no
    # cancellation: a column is exactly zero iff it is structurally zero.
    return np.flatnonzero(np.any(m != 0.0, axis=0))


def kept_indices(
    adjacency: object,
    order: object = None,
    own_state: str = "broadcast",
    *,
    allow_disconnected: bool = False,
) -> np.ndarray:
    """The nonzero columns nz of M as (block d, agent j) pairs, shape (K, 2) int64.

    Row i is (d, j): entry i of the reduced state is u_j(k0 - d) (flat index d*N + j of U),
    in increasing flat index. Arguments as in :func:`cycle_matrix`.
    """
    m = cycle_matrix(adjacency, order, own_state, allow_disconnected=allow_disconnected)
    n = math.isqrt(m.shape[0])
    nz = _nonzero_columns(m)
    return np.stack((nz // n, nz % n), axis=1).astype(np.int64)


def reduced_cycle_matrix(
    adjacency: object,
    order: object = None,
    own_state: str = "broadcast",
    *,
    allow_disconnected: bool = False,
) -> np.ndarray:
    """Reduced cycle matrix M_bar = M[nz][:, nz] of M7, shape (K, K), row-stochastic.

    nz: the nonzero columns of M in increasing order (see :func:`kept_indices`). With x(k0) the
    kept entries of U(k0), x(k0 + N) = M_bar x(k0). Arguments as in :func:`cycle_matrix`.
    """
    m = cycle_matrix(adjacency, order, own_state, allow_disconnected=allow_disconnected)
    nz = _nonzero_columns(m)
    return m[np.ix_(nz, nz)]


# ---------------------------------------------------------------------- spectral results
def convergence_rate(
    adjacency: object,
    order: object = None,
    own_state: str = "broadcast",
    *,
    allow_disconnected: bool = False,
) -> float:
    """Second-largest eigenvalue modulus of M_bar (M7): the per-cycle contraction factor.

    < 1 for a connected graph; 1 (up to rounding) for a disconnected one, which needs
    ``allow_disconnected=True``. 0 when M_bar is 1 x 1. Arguments as in :func:`cycle_matrix`.
    """
    mbar = reduced_cycle_matrix(adjacency, order, own_state, allow_disconnected=allow_disconnected)
    moduli = np.sort(np.abs(np.linalg.eigvals(mbar)))[::-1]
    return float(moduli[1]) if moduli.size > 1 else 0.0


def consensus_weights(
    adjacency: object, order: object = None, own_state: str = "broadcast"
) -> np.ndarray:
    """Consensus weights w of M7, shape (K,): M_bar^k -> 1 w, w M_bar = w, sum(w) = 1.

    The left Perron eigenvector of M_bar; the consensus velocity reached from the kept
    entries x(k0) (see :func:`kept_indices`) is w . x(k0). Disconnected graphs are rejected
    (no unique limit). Arguments as in :func:`cycle_matrix`.
    """
    mbar = reduced_cycle_matrix(adjacency, order, own_state)
    k = mbar.shape[0]
    # w (M_bar - I) = 0 and w 1 = 1: consistent, with a unique solution for a connected graph.
    lhs = np.vstack((mbar.T - np.eye(k), np.ones((1, k))))
    rhs = np.zeros(k + 1)
    rhs[-1] = 1.0
    w, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    return w


# ---------------------------------------------------------------------- closed-loop stability
def linearized_cycle_map(
    adjacency: object,
    order: object = None,
    own_state: str = "broadcast",
    *,
    delay_compensation: bool = True,
    gain: float,
    kappa: float = 1.0,
) -> np.ndarray:
    """One TDMA cycle of the linearized closed loop of M1-M7 (per axis), shape (4N, 4N).

    The reference controller u_i(k+1) = u_bar_i + f_i with every pair potential replaced by
    its worst-case linearization, an isotropic spring of stiffness 2a (the Hessian of
    a (||r|| - r_d)^2 has eigenvalues 2a along the link and 2a (1 - r_d/||r||) < 2a across it),
    so the axes decouple (docs/stability.md). State per axis, with y = T u:

        X(k) = [r(k), y(k), r~(k), y~(k)],   each block (N,): true states, then the table
        entry every receiver holds about j (one stamp per subject, see the module docstring).

    One step where s = ``order[t]`` broadcasts: r~_s, y~_s <- r_s, y_s (M1); with the ages
    tau of :func:`tdma_ages`, r^_j = r~_j + tau_j y~_j (M3, if ``delay_compensation``),
    y_i(k+1) = sum_j W_ij y~_j - gain sum_{j in N_i} [(r^_i - r^_j) + kappa (y~_i - y~_j)]
    and r_i(k+1) = r_i + y_i, the own entries (index i) per ``own_state``. ``gain`` is
    g = 2 a T^2 (dimensionless). Returns the product over t = 0..N-1 (cycle starting where
    ``order[0]`` broadcasts).
    """
    own_state = _check_own_state(own_state)
    adj = _check_adjacency(adjacency, allow_disconnected=True)
    n = adj.shape[0]
    perm = _check_order(order, n)
    g, kap = float(gain), float(kappa)
    w = weight_matrix(adj, allow_disconnected=True)
    w_own, w_off = np.diag(w).copy(), w * ~np.eye(n, dtype=bool)
    a_mat = adj.astype(np.float64)
    deg = a_mat.sum(axis=1)
    x = np.eye(4 * n)  # rows: r, y, r~, y~ as linear forms of the cycle's initial state
    for t in range(n):
        s = perm[t]
        x[2 * n + s] = x[s]  # M1: the broadcaster's table entry is its current state
        x[3 * n + s] = x[n + s]
        r, y, rt, yt = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        tau = tdma_ages(n, perm, t).astype(np.float64)
        rhat = rt + tau[:, None] * yt if delay_compensation else rt
        r_own, y_own = (r, y) if own_state == "current" else (rhat, yt)
        ybar = w_own[:, None] * y_own + w_off @ yt
        force = deg[:, None] * (r_own + kap * y_own) - a_mat @ (rhat + kap * yt)
        x = np.vstack((r + y, ybar - g * force, rt, yt))
    return x


def relative_spectral_radius(cycle_map: np.ndarray, n: int) -> float:
    """Largest eigenvalue modulus of a :func:`linearized_cycle_map` over the modes that move
    the UGVs relative to each other.

    Rigid motions of the whole flock (eigenvectors whose r_j and whose y_j are equal to within
    1e-3 of the largest entry: a common translation or velocity) are left out; they
    include the neutral pair at 1 and, with ``delay_compensation=False``, the slow growth of
    the common velocity caused by the uncompensated lag (docs/stability.md).
    """
    vals, vecs = np.linalg.eig(cycle_map)
    worst = 0.0
    for lam, vec in zip(vals, vecs.T, strict=True):
        size = np.abs(vec).max()
        r, y = vec[:n], vec[n : 2 * n]
        spread = max(np.ptp(r.real) + np.ptp(r.imag), np.ptp(y.real) + np.ptp(y.imag))
        if spread > 1e-3 * size:
            worst = max(worst, float(abs(lam)))
    return worst
