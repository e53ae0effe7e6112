"""The simulator core: the batched state of B environments and the order of a step.

:class:`ReconCore` holds the state (every array with a leading environment axis of length B;
the single environment is B = 1 and there is no second implementation), draws the initial
conditions (docs/model.md, the paper preset) and the fault draws (docs/faults.md), and runs a
step in the order of docs/model.md (one step). It holds no equation: M1-M3, M8, M9, the plants
and F1-F6 are the compiled functions of :mod:`recon_env.sim.kernels` (which holds which:
:data:`recon_env.sim.equation_table.EQUATIONS`); the numpy functions here (:func:`compensate`,
:func:`uav_plant`, :func:`wrap_angle`, :func:`counter_uniform`) are thin wrappers over the same
functions. Shapes are written in comments with B environments, N UGVs, M UAVs and S neighbour
slots per UGV.

The UGV tables are slot-based, so their size and the work of a step grow with N * S, not
N^2: ``slot_pos[b, i, 0]`` is UGV i's own entry, ``slot_pos[b, i, 1 + q]`` its entry about
its q-th neighbour ``nbr[g, i, q]`` (neighbours in increasing index order; g = 0 for a graph
fixed by the configuration, g = b for ``graph="knearest"``). The dense ``(B, N, N, 2)`` tables
indexed ``[env, receiver i, subject j, axis]`` of docs/model.md are available as ``tab_pos`` etc.,
built on access (an entry i never heard from j holds j's initial state, stamped 0).

The state held by :class:`ReconCore` is always the state *after* the TDMA broadcast of the
current step k (docs/model.md, one step, item 1): :meth:`ReconCore.reset` ends with the broadcast of
k = 0 and :meth:`ReconCore.advance` (item 3) ends with the broadcast of k + 1. Between the two,
agents observe through :meth:`ReconCore.ugv_view` and :meth:`ReconCore.uav_view` (item 2).

Choices where docs/model.md is silent (documented here and in the issue notes):

- Initial draws per environment, in this order: UGV positions (redrawn as a whole while some
  pair is closer than ``ugv_min_separation`` or, for ``graph="knearest"``, while the k-nearest
  graph is disconnected), UGV velocities, UAV positions, the UAV heading vectors.
- With ``actuation_latency=L`` the rate applied over [k, k+1] is the one chosen at k-L, and 0
  (straight flight) for k < L: nothing was chosen before k = 0. The commands in flight are the
  state ``uav_pending`` (B, M, L), oldest first (zero-width for L = 0).
- UAV headings are kept wrapped to [-pi, pi).
- The UAVs share one table (all of them hear every UGV broadcast, M9), so c_hat is (B, 2).
- Sums over neighbours (M4, M6, M8, M9) run in increasing neighbour index, own entry first.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from operator import attrgetter
from typing import Any, ClassVar, NamedTuple, TypeAlias

import numpy as np

from recon_env.sim import graph as _graph
from recon_env.sim import kernels as kn
from recon_env.sim.conditions import check_env_config
from recon_env.sim.config import MAX_ACTUATION_LATENCY, ReconConfig, ugv_slots
from recon_env.sim.memory import check_memory

_MAX_REDRAWS = 100_000


def kernel_params(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """The configuration packed for the kernels: (float parameters, integer flags), by the
    declarations :data:`recon_env.sim.kernels.params.FLOAT_PARAMS` / ``INT_PARAMS``."""
    return kn.pack_params(config)


def broadcast_rows(*arrays: np.ndarray, trailing: Sequence[int]) -> tuple[tuple[int, ...], list]:
    """Broadcast the leading axes of arrays with ``trailing[i]`` trailing axes each; returns
    the leading shape and C-contiguous float64 arrays of shape (P, *trailing axes)."""
    arrays = [np.asarray(a, dtype=np.float64) for a in arrays]
    lead = np.broadcast_shapes(
        *(a.shape[: a.ndim - t] for a, t in zip(arrays, trailing, strict=True))
    )
    out = []
    for a, t in zip(arrays, trailing, strict=True):
        tail = a.shape[a.ndim - t :]
        out.append(np.ascontiguousarray(np.broadcast_to(a, lead + tail).reshape(-1, *tail)))
    return lead, out


class UGVView:
    """What every UGV holds on board at step k (after the broadcast), batched and dense.

    pos, vel, cen: (B, N, 2) the true current r_i(k) [m], u_i(k) [m/s], c_i(k) [m].
    adjacency: (B, N, N) bool, the neighbour sets N_i in force: A_ij, less the entries
        forgotten under ``forget_after`` (F5).
    age: (B, N, N) int, tau_ij(k) = k - sigma_ij in steps (M2).
    pos_hat, cen_hat: (B, N, N, 2) compensated table entries r^_ij, c^_ij (M3) [m].
    vel_tilde: (B, N, N, 2) table velocities u~_ij [m/s].
    The diagonal [i, i] holds agent i's own entry as selected by ``own_state``: its last
    broadcast (compensated like any entry) or, with ``own_state="current"``, its true state.

    Everything but pos, vel, cen is computed on first access, O(N^2) per environment, from
    the tables of step k: read them during step k. The simulator itself never builds them.
    """

    def __init__(self, core: ReconCore) -> None:
        self._core = core
        self.pos, self.vel, self.cen = core.ugv_pos, core.ugv_vel, core.ugv_cen
        self._cache: dict[str, np.ndarray] = {}

    def _get(self, name: str) -> np.ndarray:
        if name not in self._cache:
            core, cfg = self._core, self._core.config
            if name == "age":
                out = core.k[:, None, None] - core.tab_stamp
            elif name == "adjacency":
                out = core.nbr_mask
            else:
                table = {"pos_hat": core.tab_pos, "vel_tilde": core.tab_vel}.get(name)
                table = core.tab_cen if table is None else table
                if name != "vel_tilde" and cfg.delay_compensation:
                    out = compensate(table, core.tab_vel, self.age, cfg.T)
                else:
                    out = table.copy()
                if cfg.own_state == "current":
                    own = {"pos_hat": self.pos, "vel_tilde": self.vel, "cen_hat": self.cen}
                    i = np.arange(out.shape[1])
                    out[:, i, i] = own[name]
            self._cache[name] = out
        return self._cache[name]

    age = property(lambda self: self._get("age"))
    adjacency = property(lambda self: self._get("adjacency"))
    pos_hat = property(lambda self: self._get("pos_hat"))
    vel_tilde = property(lambda self: self._get("vel_tilde"))
    cen_hat = property(lambda self: self._get("cen_hat"))


class UAVView:
    """What every UAV holds on board at step k, batched (inputs of M10-M16).

    pos, prev_pos: (B, M, 2) p(k), p(k-1) [m]; heading: (B, M) theta(k) [rad].
    chat, prev_chat: (B, 2) c_hat(k), c_hat(k-1) of M9 [m]. At k = 0 the k-1 values equal
    the k = 0 values (M10).
    """

    __slots__ = ("chat", "heading", "pos", "prev_chat", "prev_pos")

    def __init__(
        self,
        pos: np.ndarray,
        prev_pos: np.ndarray,
        heading: np.ndarray,
        chat: np.ndarray,
        prev_chat: np.ndarray,
    ) -> None:
        self.pos, self.prev_pos, self.heading = pos, prev_pos, heading
        self.chat, self.prev_chat = chat, prev_chat


def compensate(value: np.ndarray, vel: np.ndarray, age: np.ndarray, T: float) -> np.ndarray:
    """M3 constant-velocity extrapolation of a table entry: value + tau T u~.

    value, vel: (..., 2) [m], [m/s]; age: (...) tau in steps; T: sampling period [s].
    """
    age2 = np.asarray(age, dtype=np.float64)[..., None]
    lead, (x, u, a) = broadcast_rows(value, vel, age2, trailing=(0, 0, 0))
    out = np.empty(x.shape[0])
    kn.compensate_map(out.size, out, x, u, a, float(T))
    return out.reshape(lead)


def counter_uniform(key: np.ndarray, k: np.ndarray, stream: int) -> np.ndarray:
    """Uniform [0, 1) numbers that are a pure function of (key, k, stream), batched.

    key: (B,) uint64 per-environment keys; k: (B,) steps. splitmix64 of the combined counter,
    so a draw never depends on the batch an environment runs in, nor on how often a step
    is evaluated (the fault models of docs/faults.md use it).
    """
    key, k = np.broadcast_arrays(np.asarray(key, dtype=np.uint64), np.asarray(k, dtype=np.int64))
    out = np.empty(key.size)
    kn.uniform_map(out.size, out, key.ravel().copy(), k.ravel().copy(), int(stream))
    return out.reshape(key.shape)


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi); angles already inside are returned unchanged (bit for bit)."""
    th = np.asarray(theta, dtype=np.float64)
    out = np.empty(th.size)
    kn.wrap_map(out.size, out, np.ascontiguousarray(th).ravel())
    return out.reshape(th.shape)


def uav_plant(
    pos: np.ndarray, heading: np.ndarray, omega: np.ndarray, V: float, T: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretization of the unicycle for a rate held constant over one step (M, [9]).

    pos (..., 2) [m], heading (...) [rad], omega (...) [rad/s] -> p(k+1), theta(k+1).
    p(k+1) = p + V T sinc(phi) (cos(theta + phi), sin(theta + phi)), phi = omega T / 2.
    """
    lead, (p, th, w) = broadcast_rows(pos, heading, omega, trailing=(1, 0, 0))
    out_p, out_th = np.empty_like(p), np.empty(th.shape[0])
    kn.plant_map(out_th.size, out_p, out_th, p, th, w, float(V), float(T))
    return out_p.reshape(*lead, 2), out_th.reshape(lead)


def sample_initial_state(config: ReconConfig, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Draw one environment's initial condition (docs/model.md, the paper preset).

    Returns ``ugv_pos`` (N, 2), ``ugv_vel`` (N, 2), ``uav_pos`` (M, 2), ``uav_heading`` (M,)
    and, for ``graph="knearest"``, ``adjacency`` (N, N) bool.
    """
    n, m = config.n_ugv, config.n_uav
    lo, hi = config.ugv_pos_range
    for _ in range(_MAX_REDRAWS):
        pos = rng.uniform(lo, hi, size=(n, 2))
        if _min_pair_distance(pos) < config.ugv_min_separation:
            continue
        if config.graph == "knearest":
            adj = _graph.knearest(pos[None], config.knn_k)[0]
            if not config.allow_disconnected and not _graph.is_connected(adj):
                continue
        break
    else:  # pragma: no cover - excluded by the packing check of ReconConfig
        raise RuntimeError("could not draw UGV positions satisfying the configuration")
    state = {
        "ugv_pos": pos,
        "ugv_vel": rng.uniform(*config.ugv_vel_range, size=(n, 2)),
        "uav_pos": rng.uniform(*config.uav_pos_range, size=(m, 2)),
    }
    vec = rng.uniform(*config.uav_heading_range, size=(m, 2))
    state["uav_heading"] = np.arctan2(vec[:, 1], vec[:, 0])
    if config.graph == "knearest":
        state["adjacency"] = adj
    return state


def _min_pair_distance(pos: np.ndarray) -> float:
    diff = pos[:, None, :] - pos[None, :, :]
    dist = np.sqrt(np.einsum("ijc,ijc->ij", diff, diff))
    np.fill_diagonal(dist, np.inf)
    return float(dist.min())


def validate_initial_state(config: ReconConfig, state: Mapping[str, object]) -> dict:
    """Check a user-given initial state: keys, shapes, finiteness. Returns float64 copies."""
    n, m = config.n_ugv, config.n_uav
    shapes = {"ugv_pos": (n, 2), "ugv_vel": (n, 2), "uav_pos": (m, 2), "uav_heading": (m,)}
    unknown = set(state) - set(shapes) - {"adjacency"}
    if unknown:
        raise ValueError(f"initial_state: unknown keys {sorted(unknown)}; expected {list(shapes)}")
    out: dict[str, np.ndarray] = {}
    for key, shape in shapes.items():
        if key not in state:
            raise ValueError(f"initial_state: missing {key!r} of shape {shape}")
        arr = np.array(state[key], dtype=np.float64)
        if arr.shape != shape:
            raise ValueError(f"initial_state[{key!r}]: shape {arr.shape}, expected {shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"initial_state[{key!r}]: contains NaN or inf")
        out[key] = arr
    if config.graph == "knearest":
        adj = _graph.knearest(out["ugv_pos"][None], config.knn_k)[0]
        if not config.allow_disconnected and not _graph.is_connected(adj):
            raise ValueError(
                "initial_state: the k-nearest graph of these UGV positions is not connected "
                "(set allow_disconnected=True to accept it)"
            )
        out["adjacency"] = adj
    return out


def _as_input(a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``a`` broadcast to ``shape`` as a C-contiguous float64 array (itself if it is one)."""
    if (
        type(a) is np.ndarray
        and a.shape == shape
        and a.dtype == np.float64
        and a.flags.c_contiguous
    ):
        return a
    return np.ascontiguousarray(np.broadcast_to(a, shape), dtype=np.float64)


class FusedOutputs(NamedTuple):
    """The arrays :meth:`ReconCore.fused_outputs` fills (empty placeholders for what it is not
    asked to compute), in the order of :data:`recon_env.sim.kernels.team_outputs_kernel`."""

    ugv_ref: np.ndarray  # (B, N, 2) UGV autopilot accelerations [m/s^2]
    uav_ref: np.ndarray  # (B, M) UAV autopilot rates [rad/s]
    uav_active: np.ndarray  # (B, M) bool, A_m non-empty (M13)
    ugv_obs: np.ndarray  # (B, N, D) UGV observations, clipped into (ugv_low, ugv_high), cast
    ugv_low: np.ndarray  # (D,)
    ugv_high: np.ndarray  # (D,)
    ugv_ages: np.ndarray  # (B, N, S) int64 table ages [steps]
    uav_obs: np.ndarray  # (B, M, D) UAV observations, clipped, cast
    uav_low: np.ndarray  # (D,)
    uav_high: np.ndarray  # (D,)
    ugv_terms: np.ndarray  # (4, B, N) reward terms (recon_env.sim.kernels.ugv_terms1)
    uav_terms: np.ndarray  # (2, B, M) reward terms (recon_env.sim.kernels.uav_terms1)
    ugv_reward: np.ndarray  # (B, N) built-in UGV rewards
    ugv_w: np.ndarray  # UGV reward weights (recon_env.sim.kernels.UGV_REWARD_PARAMS)
    uav_reward: np.ndarray  # (B, M) built-in UAV rewards
    uav_w: np.ndarray  # UAV reward weights (recon_env.sim.kernels.UAV_REWARD_PARAMS)


#: The arguments of a reset (:meth:`ReconCore.reset`): one generator per environment reset,
#: optional per-environment initial-state dicts, the environments to reset (None: all).
Rngs: TypeAlias = Sequence[np.random.Generator]
InitialStates: TypeAlias = Sequence[Mapping[str, object] | None] | None
EnvIds: TypeAlias = Sequence[int] | np.ndarray | None


def check_env_ids(env_ids: EnvIds, n_envs: int, what: str = "env_ids") -> np.ndarray | None:
    """The environments a partial reset names, as an int64 array of distinct ids in 0..B-1
    (None stays None: every environment).

    ``env_ids`` is either a boolean mask of length B (True: reset; ``[True, False, True]`` is
    environments 0 and 2, never the ids 1, 0, 1) or a 1-D sequence of integer ids, in the
    order of the generators that go with them. ``ValueError`` naming ``what`` for anything
    else: negative ids (no wrapping from the end), ids >= B, repeated ids, non-integer values
    (floats, strings), a mask of another length, more than one dimension.
    """
    if env_ids is None:
        return None
    try:
        arr = np.asarray(env_ids)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: not a sequence of environment ids: {exc}") from None
    if arr.ndim != 1:
        raise ValueError(
            f"{what}: a 1-D sequence of environment ids or a boolean mask of length {n_envs}, "
            f"got an array of shape {arr.shape}"
        )
    if arr.dtype == np.bool_:
        if arr.shape[0] != n_envs:
            raise ValueError(
                f"{what}: a boolean mask must have one entry per environment ({n_envs}), "
                f"got {arr.shape[0]}"
            )
        return np.flatnonzero(arr)
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if arr.dtype.kind not in "iu":
        raise ValueError(
            f"{what}: environment ids must be integers (or a boolean mask), got dtype {arr.dtype}"
        )
    bad = (arr < 0) | (arr >= n_envs)
    if bad.any():
        raise ValueError(
            f"{what}: environment id {arr[bad][0]} is out of range 0..{n_envs - 1} "
            "(negative ids do not count from the end)"
        )
    ids = arr.astype(np.int64)
    if np.unique(ids).size != ids.size:
        seen, dup = set(), None
        for b in ids.tolist():
            if b in seen:
                dup = b
                break
            seen.add(b)
        raise ValueError(f"{what}: environment {dup} is named more than once")
    return ids


class ReconCore:
    """Batched state and dynamics of B independent environments of one configuration.

    Parameters
    ----------
    config: the model (docs/model.md).
    batch_size: number B of environments stepped together.
    per_env_conditions: :meth:`reset` takes each environment's configuration (``configs``:
        other latency and faults, :mod:`recon_env.sim.conditions`), packed into its row of
        ``env_prm`` / ``env_ip`` (G = B rows; else G = 1); environment b runs exactly as a
        batch of one with its configuration (tested).
    max_latency: the width W >= every latency of the commands in flight ``uav_pending``
        (B, M, W) (default ``config.actuation_latency``); latency L uses the first L columns.
    """

    # Arrays of the state, each with the environment as its leading axis (the graph arrays
    # nbr, rev, deg and the adjacency are per environment only for graph="knearest").
    STATE = (
        "k", "ugv_pos", "ugv_vel", "ugv_cen", "ugv_init", "slot_pos", "slot_vel", "slot_cen",
        "slot_stamp", "in_force", "uav_tab_vel", "uav_tab_cen", "uav_tab_stamp", "uav_pos",
        "uav_heading", "uav_prev_pos", "uav_prev_chat", "uav_pending", "chat", "prev_chat",
        "ugv_alive", "uav_alive", "ugv_fail_at", "uav_lost_at", "channel_bad", "fault_key",
    )  # fmt: skip
    GRAPH = ("nbr", "rev", "deg", "_adjacency")
    # The state each kernel takes: the block of its parameters named as the state tables of
    # recon_env.sim.kernels.params.TABLES (the names of this class's attributes), read off the
    # kernel's signature (recon_env.sim.kernels.state_block), so a kernel gets each table by name
    # whatever the order of its parameters. Built once per step and kernel (kernel_args) and
    # passed positionally: numba's dispatcher types a namedtuple of arrays about twice as
    # slowly as the same arrays given one by one (44 against 20 us for 28 arrays on a loaded
    # machine; the same through the compiled entry point, 14 against 15 us), and the batches
    # on the parallel build go through the dispatcher (recon_env.sim.threads.Dispatch).
    KERNELS: ClassVar[dict[str, kn.Kernel]] = {
        "broadcast": kn.broadcast_kernel,
        "advance": kn.advance_kernel,
        "outputs": kn.team_outputs_kernel,
        "ugv_obs": kn.ugv_obs_kernel,
        "ugv_reference": kn.ugv_reference_kernel,
        "uav": kn.uav_obs_kernel,  # the UAV observations and autopilot
    }
    KERNEL_ARGS: ClassVar[dict[str, tuple[str, ...]]] = {
        name: kn.state_block(kernel) for name, kernel in KERNELS.items()
    }
    # the configuration of each environment packed, (G, ...): G = B with per-environment
    # conditions, else the batch's (G = 1); only the step kernels read the conditions
    CONDITIONS = ("env_prm", "env_ip")

    def __init__(
        self,
        config: ReconConfig,
        batch_size: int = 1,
        *,
        per_env_conditions: bool = False,
        max_latency: int | None = None,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        width = config.actuation_latency if max_latency is None else max_latency
        if isinstance(width, bool) or not isinstance(width, int | np.integer):
            raise ValueError(f"max_latency must be an int, got {max_latency!r}")
        if not config.actuation_latency <= width <= MAX_ACTUATION_LATENCY:
            raise ValueError(
                f"max_latency must be in {config.actuation_latency}..{MAX_ACTUATION_LATENCY} "
                f"(at least the configuration's actuation_latency), got {max_latency!r}"
            )
        if width != config.actuation_latency and not per_env_conditions:
            raise ValueError("max_latency above actuation_latency needs per_env_conditions=True")
        sized = config if width == config.actuation_latency else config.replace(
            actuation_latency=int(width)
        )  # fmt: skip
        check_memory(sized, batch_size)  # before anything is allocated or drawn
        self.config = config
        self.B = int(batch_size)
        self.N, self.M = config.n_ugv, config.n_uav
        self.S = ugv_slots(config)
        self.order = np.ascontiguousarray(config.order(), dtype=np.int64)  # (N,) TDMA order
        self.prm, self.ip = kernel_params(config)  # the configuration packed for the kernels
        self.per_env_conditions, self.latency_width = bool(per_env_conditions), int(width)
        self.env_prm, self.env_ip = self.prm[None], self.ip[None]  # (G, ...) per environment
        if self.per_env_conditions:
            self.env_prm = np.repeat(self.env_prm, self.B, axis=0)
            self.env_ip = np.repeat(self.env_ip, self.B, axis=0)
        self.env_configs: list[ReconConfig] = [config] * self.B  # each one's, once reset
        self._condition_rows(self.env_configs)
        self.d = np.asarray(config.d, dtype=np.float64).reshape(self.M)  # (M,) radii [m]
        self._args = _ArgCache()
        self._entries = _ArgCache()  # Kernel.entry by kernel, until the next reset
        self._pool = ArrayPool()  # the outputs of advance(), recycled once unreferenced
        self._scratch = _ArgCache()  # a kernel's scratch rows by kernel, until the next reset
        self._per_env_graph = config.graph == "knearest"
        if not self._per_env_graph:
            adj = config.static_adjacency()
            self.nbr, self.rev, self.deg = kn.neighbour_slots(adj[None], self.S)  # (1, N, S)
            self._adjacency = adj[None]  # (1, N, N)
        self._barange = np.arange(self.B)
        self._advance_plan: tuple | None = None  # (shape, dtype) of advance()'s outputs
        self._ready = False

    def _condition_rows(self, configs: Sequence[ReconConfig]) -> None:
        """Whether some environment can lose a UGV or a UAV (the alive flags are then copied
        before each broadcast writes them)."""
        self._any_failure = any(c.ugv_failure is not None for c in configs)
        self._any_lost = any(c.uav_lost is not None for c in configs)

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        rngs: Rngs,
        initial_states: InitialStates = None,
        env_ids: EnvIds = None,
        configs: Sequence[ReconConfig] | None = None,
    ) -> None:
        """Draw (or take) the initial state of environments and broadcast their k = 0.

        rngs: one ``numpy.random.Generator`` per environment reset.
        initial_states: optional per-environment dicts replacing the random draw.
        env_ids: the environments to reset (default: all B): distinct ids or a boolean mask
            of length B (:func:`check_env_ids`). The others keep their state.
        configs: with ``per_env_conditions``, the configuration of each reset environment
            (the batch's with other conditions, :func:`recon_env.sim.conditions.check_env_config`;
            default: the batch's); its draws follow it, as in a batch of one.
        """
        cfg, N, M, S = self.config, self.N, self.M, self.S
        env_ids = check_env_ids(env_ids, self.B)
        ids = np.arange(self.B) if env_ids is None else env_ids
        n = len(ids)
        if env_ids is not None and not self._ready and n != self.B:
            raise RuntimeError("ReconCore: the first reset must reset every environment")
        if len(rngs) != n:
            raise ValueError(f"reset needs {n} generators, got {len(rngs)}")
        given = initial_states if initial_states is not None else [None] * n
        if len(given) != n:
            raise ValueError(f"reset needs {n} initial states, got {len(given)}")
        if configs is None:
            configs = [cfg] * n
        elif not self.per_env_conditions:
            raise ValueError("reset: configs needs a core built with per_env_conditions=True")
        elif len(configs) != n:
            raise ValueError(f"reset needs {n} configs, got {len(configs)}")
        else:
            for e, c in enumerate(configs):
                check_env_config(cfg, c, self.latency_width, f"configs[{e}]")
        if n == 0:  # no environment named (an empty mask): nothing changes
            return
        draws = [
            sample_initial_state(c, rng) if s is None else validate_initial_state(c, s)
            for rng, s, c in zip(rngs, given, configs, strict=True)
        ]
        stack = lambda key: np.stack([d[key] for d in draws])  # noqa: E731
        new: dict[str, np.ndarray] = {}
        if self._per_env_graph:
            new["_adjacency"] = stack("adjacency")  # (n, N, N)
            new["nbr"], new["rev"], new["deg"] = kn.neighbour_slots(new["_adjacency"], S)
            nbr, deg = new["nbr"], new["deg"]
        else:
            nbr = np.broadcast_to(self.nbr, (n, N, S))
            deg = np.broadcast_to(self.deg, (n, N))
        new["k"] = np.zeros(n, dtype=np.int64)
        new["ugv_pos"] = stack("ugv_pos")  # (n, N, 2)
        new["ugv_vel"] = stack("ugv_vel")  # (n, N, 2)
        new["ugv_cen"] = new["ugv_pos"].copy()  # c_i(0) = r_i(0) (M8)
        # (n, 3, N, 2): the initial pos, vel, cen, what an entry never heard again holds
        new["ugv_init"] = np.stack((new["ugv_pos"], new["ugv_vel"], new["ugv_cen"]), axis=1)
        # Tables: every entry holds the true initial state with stamp 0.
        b = np.arange(n)[:, None, None]
        valid = np.arange(S) < deg[..., None]  # (n, N, S) slots that hold a neighbour
        for tab, key in (("slot_pos", "ugv_pos"), ("slot_vel", "ugv_vel"), ("slot_cen", "ugv_cen")):
            src = new[key]
            table = np.zeros((n, N, S + 1, 2))
            table[:, :, 0] = src
            table[:, :, 1:] = np.where(valid[..., None], src[b, np.maximum(nbr, 0)], 0.0)
            new[tab] = table
        new["slot_stamp"] = np.zeros((n, N, S + 1), dtype=np.int64)
        new["in_force"] = valid.copy()  # effective neighbours (F5 forgets)
        new["uav_tab_vel"] = new["ugv_vel"].copy()  # (n, N, 2)
        new["uav_tab_cen"] = new["ugv_cen"].copy()  # (n, N, 2)
        new["uav_tab_stamp"] = np.zeros((n, N), dtype=np.int64)
        new["uav_pos"] = stack("uav_pos").reshape(n, M, 2)  # (n, M, 2)
        new["uav_heading"] = wrap_angle(stack("uav_heading").reshape(n, M))  # (n, M)
        new["uav_prev_pos"] = new["uav_pos"].copy()
        new["uav_prev_chat"] = np.zeros((n, 2))  # replaced by c_hat(0) at k = 0
        # (n, M, W) rates chosen at k-L..k-1, oldest first (L = actuation_latency <= W, the
        # width); 0 for k < L and in the columns L..W-1
        new["uav_pending"] = np.zeros((n, M, self.latency_width))
        new["chat"] = np.zeros((n, 2))  # set by the broadcast
        new["prev_chat"] = np.zeros((n, 2))
        new.update(self._fault_state(rngs, configs))
        names = self.STATE + (self.GRAPH if self._per_env_graph else ())
        if self.per_env_conditions:
            packed = [kernel_params(c) for c in configs]
            new["env_prm"] = np.stack([p for p, _ in packed])
            new["env_ip"] = np.stack([i for _, i in packed])
            names += self.CONDITIONS
            env_configs = list(configs) if env_ids is None else list(self.env_configs)
            if env_ids is not None:
                for e, c in zip(ids.tolist(), configs, strict=True):
                    env_configs[e] = c
            self.env_configs = env_configs
            self._condition_rows(env_configs)
        if env_ids is None:
            for name in names:
                setattr(self, name, np.ascontiguousarray(new[name]))
        else:
            for name in names:
                arr = getattr(self, name).copy()  # never write into arrays handed out
                arr[ids] = new[name]
                setattr(self, name, arr)
        self._ready = True
        self._args = _ArgCache()
        self._entries = _ArgCache()  # the kernels' argument types are typed again
        self._pool = ArrayPool()
        self._scratch = _ArgCache()
        self._broadcast(ids)

    # ------------------------------------------------------------ broadcast (M1, M2, M9)
    def _broadcast(self, envs: np.ndarray) -> None:
        """TDMA step of the current k (M1) in environments ``envs``, then M9."""
        self._copy_alive()
        if len(envs) == self.B:
            chat, prev_chat = np.empty((self.B, 2)), np.empty((self.B, 2))
        else:
            chat, prev_chat = self.chat.copy(), self.prev_chat.copy()
        kn.broadcast_kernel(
            len(envs), np.ascontiguousarray(envs, dtype=np.int64), *self.kernel_args("broadcast"),
            chat, prev_chat,
        )  # fmt: skip
        self._set_views(chat, prev_chat)

    def _copy_alive(self) -> None:
        """The broadcast updates the alive flags (F4, F6): never in arrays handed out."""
        if self._any_failure:
            self.ugv_alive = self.ugv_alive.copy()
            self._args = _ArgCache()
        if self._any_lost:
            self.uav_alive = self.uav_alive.copy()
            self._args = _ArgCache()

    def _set_views(self, chat: np.ndarray, prev_chat: np.ndarray) -> None:
        self.chat, self.prev_chat = chat, prev_chat
        self._args = _ArgCache()
        self._ugv_view: UGVView | None = None  # both built on first access
        self._uav_view: UAVView | None = None

    def _fault_state(self, rngs: Rngs, configs: Sequence[ReconConfig]) -> dict:
        """Per-environment fault draws (docs/faults.md), after the initial-state draws, each
        by its environment's configuration.

        Nothing is drawn in an environment whose faults are all off, so the fault-free model
        is untouched.
        """
        n, never = len(rngs), np.iinfo(np.int64).max
        out = {
            "ugv_alive": np.ones((n, self.N), dtype=bool),
            "uav_alive": np.ones((n, self.M), dtype=bool),
            "ugv_fail_at": np.full(n, never, dtype=np.int64),
            "uav_lost_at": np.full(n, never, dtype=np.int64),
            "channel_bad": np.zeros(n, dtype=bool),
            "fault_key": np.zeros(n, dtype=np.uint64),
        }
        high = max(self.config.episode_steps, 2)
        for e, (rng, cfg) in enumerate(zip(rngs, configs, strict=True)):
            if not cfg.has_faults:
                continue
            out["fault_key"][e] = rng.integers(0, 2**63, dtype=np.int64)
            if cfg.ugv_failure is not None:
                step = cfg.ugv_failure_step
                out["ugv_fail_at"][e] = rng.integers(1, high) if step is None else step
            if cfg.uav_lost is not None:
                step = cfg.uav_lost_step
                out["uav_lost_at"][e] = rng.integers(1, high) if step is None else step
        return out

    # ------------------------------------------------------------------ dense views
    def _dense(self, slots: np.ndarray, init: np.ndarray) -> np.ndarray:
        """(B, N, N, ...) table from (B, N, S + 1, ...) slots; unheard entries hold ``init``
        (B, N, ...) of the subject."""
        B, N = self.B, self.N
        out = np.broadcast_to(init[:, None], (B, N, *init.shape[1:])).copy()
        i = np.arange(N)
        out[:, i, i] = slots[:, :, 0]
        nbr = np.broadcast_to(self.nbr, (B, N, self.S))
        bb, ii, qq = np.nonzero(nbr >= 0)
        out[bb, ii, nbr[bb, ii, qq]] = slots[bb, ii, 1 + qq]
        return out

    @property
    def tab_pos(self) -> np.ndarray:
        """(B, N, N, 2) r~_ij [m], the dense form of ``slot_pos`` (a new array)."""
        return self._dense(self.slot_pos, self.ugv_init[:, 0])

    @property
    def tab_vel(self) -> np.ndarray:
        """(B, N, N, 2) u~_ij [m/s] (a new array)."""
        return self._dense(self.slot_vel, self.ugv_init[:, 1])

    @property
    def tab_cen(self) -> np.ndarray:
        """(B, N, N, 2) c~_ij [m] (a new array)."""
        return self._dense(self.slot_cen, self.ugv_init[:, 2])

    @property
    def tab_stamp(self) -> np.ndarray:
        """(B, N, N) sigma_ij, the step of the entry (M2) (a new array)."""
        return self._dense(self.slot_stamp, np.zeros((self.B, self.N), dtype=np.int64))

    @property
    def adjacency(self) -> np.ndarray:
        """(B, N, N) bool UGV graph A (read-only; shared by all environments for a graph
        fixed by the configuration)."""
        source, view = self.__dict__.get("_adjacency_view", (None, None))
        if source is not self._adjacency:
            view = np.broadcast_to(self._adjacency, (self.B, self.N, self.N))
            self._adjacency_view = (self._adjacency, view)
        return view

    @property
    def nbr_mask(self) -> np.ndarray:
        """(B, N, N) bool, the neighbour sets in force (A less the F5-forgotten entries)."""
        out = np.zeros((self.B, self.N, self.N), dtype=bool)
        nbr = np.broadcast_to(self.nbr, (self.B, self.N, self.S))
        bb, ii, qq = np.nonzero((nbr >= 0) & self.in_force)
        out[bb, ii, nbr[bb, ii, qq]] = True
        return out

    @property
    def degree(self) -> np.ndarray:
        """(B, N) n_i, the degree of each UGV in A."""
        return np.broadcast_to(self.deg, (self.B, self.N))

    def ugv_view(self) -> UGVView:
        """The UGVs' on-board data at the current step, dense (read-only by convention)."""
        self._check_ready()
        if self._ugv_view is None:
            self._ugv_view = UGVView(self)
        return self._ugv_view

    def uav_view(self) -> UAVView:
        """The UAVs' on-board data at the current step (read-only by convention)."""
        self._check_ready()
        if self._uav_view is None:
            self._uav_view = UAVView(
                self.uav_pos, self.uav_prev_pos, self.uav_heading, self.chat, self.prev_chat
            )
        return self._uav_view

    def _check_ready(self) -> None:
        if not self._ready:
            raise RuntimeError("ReconCore: call reset() before stepping or observing")

    # ------------------------------------------------------------ step (plants, M8)
    def advance(self, alpha: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance every environment from k to k+1 (docs/model.md, one step, item 3).

        alpha: (B, N, 2) UGV accelerations [m/s^2]; omega: (B, M) UAV turn rates [rad/s]
        (broadcast to these shapes). Both are clipped by the plants. Returns the applied
        (alpha, omega): omega is the rate flown over [k, k+1], which with
        ``actuation_latency=L`` is the one chosen at k-L (0 for k < L). All right-hand sides
        use step-k values. The new state replaces the arrays of step k, never writes them:
        its arrays are new, or those of step k - 1 that nothing refers to any more
        (:class:`ArrayPool`).
        """
        self._check_ready()
        B, N, M = self.B, self.N, self.M
        bn2, bm = (B, N, 2), (B, M)
        alpha, omega = _as_input(alpha, bn2), _as_input(omega, bm)
        plan = self._advance_plan
        if plan is None:
            f8, b2 = np.dtype(np.float64), (B, 2)
            plan = self._advance_plan = (
                ((B,), np.dtype(np.int64)), (bn2, f8), (bn2, f8), (bn2, f8), (bn2, f8),
                ((B, M, 2), f8), (bm, f8), ((B, M, self.latency_width), f8), (bm, f8),
                ((B,), np.dtype(np.bool_)), (b2, f8), (b2, f8),
            )  # fmt: skip
        outs = self._pool.take(plan)
        k_n, pos_n, vel_n, cen_n, alpha_n, uav_n, heading_n, pending_n = outs[:8]
        omega_n, channel_n, chat_n, prev_chat_n = outs[8:]
        self._copy_alive()
        # tuple concatenation: faster than unpacking into a display (0.25 against 0.5 us)
        args = _ARG_GETTERS["advance"](self) + (  # noqa: RUF005
            alpha, omega, k_n, pos_n, vel_n, cen_n, alpha_n, uav_n, heading_n, pending_n,
            omega_n, channel_n, chat_n, prev_chat_n,
        )  # fmt: skip
        self._entry("advance", kn.advance_kernel, args)(*args)
        self.ugv_pos, self.ugv_vel, self.ugv_cen = pos_n, vel_n, cen_n
        self.uav_prev_pos, self.uav_prev_chat = self.uav_pos, self.chat
        self.uav_pos, self.uav_heading, self.uav_pending = uav_n, heading_n, pending_n
        self.channel_bad, self.k = channel_n, k_n
        self._set_views(chat_n, prev_chat_n)
        return alpha_n, omega_n

    # ------------------------------------------------------------ kernels
    def kernel_args(self, kernel: str) -> tuple:
        """The current arrays a kernel takes (:data:`KERNEL_ARGS`), built once per step."""
        args = self._args.get(kernel)
        if args is None:
            self._check_ready()
            args = self._args[kernel] = _ARG_GETTERS[kernel](self)
        return args

    def fused_outputs(self, flags: np.ndarray, uav_omega: np.ndarray, out: FusedOutputs) -> None:
        """Fill ``out`` with the fused outputs of the current step
        (:data:`recon_env.sim.kernels.team_outputs_kernel`): flags (N_OUTPUT_FLAGS,) int64 say
        what (indexed by ``kn.O``); uav_omega (B, M) is the rate applied over the last step
        [rad/s]."""
        self._check_ready()  # the arguments are new each step: built here, not cached
        scratch = self._scratch.get("outputs")
        if scratch is None:  # the rows the pass builds, one per chunk of environments
            scratch = kn.outputs_scratch_array(self.B, self.S, self.M)
            self._scratch["outputs"] = scratch
        args = (*_ARG_GETTERS["outputs"](self), uav_omega, flags, *out, scratch)
        self._entry("outputs", kn.team_outputs_kernel, args)(*args)

    def _entry(self, name: str, kernel: kn.Kernel, args: tuple) -> Callable[..., Any]:
        """``kernel.entry`` for this step's arguments, typed at the first call after a reset
        and kept until the next (every step's arrays are allocated here with the same
        dtypes, dimensions and layouts)."""
        entry = self._entries.get(name)
        if entry is None:
            entry = self._entries[name] = kernel.entry(self.B, args)
        return entry


class _ArgCache(dict):
    """:meth:`ReconCore.kernel_args` of the current arrays. Not state: it pickles and copies
    as an empty cache."""

    def __reduce__(self) -> tuple:
        return (_ArgCache, ())


class ArrayPool:
    """New output arrays for a step, recycled: :meth:`take` returns, for each (shape, dtype)
    of a plan, an array of it whose contents are undefined (as ``numpy.empty``'s), taken
    from the arrays it returned two calls before where nothing else refers to one any more
    (``sys.getrefcount``: no attribute, view, World, returned dict or user variable holds
    it, so no one can see it written), else newly allocated. The caller writes every element
    (the kernels fill their outputs). Not state: it pickles and copies as an empty pool.

    This keeps the promise that an array handed out is never written later (the state's
    arrays are replaced at each step, never written in place) while a steady loop whose
    caller keeps nothing allocates nothing."""

    __slots__ = ("_last", "_spare")

    #: references of a free spare array as ``map(sys.getrefcount, spare)`` in :meth:`take`
    #: sees it: the spare tuple and the map's own (measured at import: :func:`_check_pool`)
    FREE = 2

    def __init__(self) -> None:
        self._last: tuple = ()  # what the last take returned (the caller's now)
        self._spare: tuple = ()  # what the take before returned: free unless referred to

    def take(self, plan: tuple[tuple[tuple[int, ...], np.dtype], ...]) -> list[np.ndarray]:
        """One array per (shape, dtype) of ``plan`` (the same plan at every call)."""
        spare = self._spare
        if len(spare) != len(plan):
            out = [np.empty(shape, dtype) for shape, dtype in plan]
        else:
            counts = list(map(sys.getrefcount, spare))  # one C loop over the arrays
            free, out = self.FREE, list(spare)
            if counts.count(free) != len(counts):  # some are referred to: new ones instead
                for i, n in enumerate(counts):
                    if n != free:
                        out[i] = np.empty(*plan[i])
        # the pool keeps its own tuple: a caller holding the list holds each array
        self._spare, self._last = self._last, tuple(out)
        return out

    def __reduce__(self) -> tuple:
        return (ArrayPool, ())


def _check_pool() -> None:
    """:class:`ArrayPool` recycles a free array and never one referred to elsewhere, with
    this interpreter's reference counts (the count of a free spare measured here); if not,
    it never recycles (always safe)."""
    plan = (((2,), np.dtype(np.float64)),)
    pool = ArrayPool()
    pool.take(plan)
    pool.take(plan)  # the first array is now the spare, held by the pool alone
    ArrayPool.FREE = next(map(sys.getrefcount, pool._spare))
    pool = ArrayPool()
    first = pool.take(plan)[0]
    second = id(pool.take(plan)[0])  # kept alive by the pool alone
    held = pool.take(plan)[0] is first  # `first` is referred to here: must not be reused
    reused = id(pool.take(plan)[0]) == second  # the second array was free: reused
    if held or not reused:  # pragma: no cover - another interpreter's reference counts
        ArrayPool.FREE = -1  # never recycle


_check_pool()

# one C-level getter per kernel, returning the tuple of its arrays
_ARG_GETTERS = {name: attrgetter(*names) for name, names in ReconCore.KERNEL_ARGS.items()}
if kn.state_block(kn.uav_reference_kernel) != ReconCore.KERNEL_ARGS["uav"]:  # pragma: no cover
    raise TypeError("uav_reference_kernel must take the tables of uav_obs_kernel")
