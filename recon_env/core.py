"""The simulator core: MODEL.md M1-M3, M8, M9 and the UGV and UAV plants, batched.

Every array has a leading environment axis of length B; the single environment is B = 1 and
there is no second implementation. Shapes are written in comments with B environments,
N UGVs, M UAVs; ``(B, N, N, 2)`` tables are indexed ``[env, receiver i, subject j, axis]``.

The state held by :class:`ReconCore` is always the state *after* the TDMA broadcast of the
current step k (MODEL.md section 4, item 1): :meth:`ReconCore.reset` ends with the broadcast of
k = 0 and :meth:`ReconCore.advance` (item 3) ends with the broadcast of k + 1. Between the two,
agents observe through :meth:`ReconCore.ugv_view` and :meth:`ReconCore.uav_view` (item 2).

Choices where MODEL.md is silent (documented here and in the issue notes):

- Initial draws per environment, in this order: UGV positions (redrawn as a whole while some
  pair is closer than ``ugv_min_separation`` or, for ``graph="knearest"``, while the k-nearest
  graph is disconnected), UGV velocities, UAV positions, the UAV heading vectors.
- With ``actuation_latency=1`` the rate applied over [0, 1] is 0 (straight flight): nothing was
  chosen before k = 0.
- UAV headings are kept wrapped to [-pi, pi).
- The UAVs share one table (all of them hear every UGV broadcast, M9), so c_hat is (B, 2).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from recon_env import graph as _graph
from recon_env.config import ReconConfig

_MAX_REDRAWS = 100_000


class UGVView:
    """What every UGV holds on board at step k (after the broadcast), batched.

    pos, vel, cen: (B, N, 2) the true current r_i(k) [m], u_i(k) [m/s], c_i(k) [m].
    adjacency: (B, N, N) bool, the neighbour sets N_i in force: A_ij, less the entries
        forgotten under ``forget_after`` (F5).
    age: (B, N, N) int, tau_ij(k) = k - sigma_ij in steps (M2).
    pos_hat, cen_hat: (B, N, N, 2) compensated table entries r^_ij, c^_ij (M3) [m].
    vel_tilde: (B, N, N, 2) table velocities u~_ij [m/s].
    The diagonal [i, i] holds agent i's own entry as selected by ``own_state``: its last
    broadcast (compensated like any entry) or, with ``own_state="current"``, its true state.

    The table-derived arrays are computed on first access (the hot path needs only
    ``cen_hat``, for M8) from the tables of step k: read them during step k.
    """

    def __init__(self, core: ReconCore, age: np.ndarray) -> None:
        self._core, self.age = core, age
        self.pos, self.vel, self.cen = core.ugv_pos, core.ugv_vel, core.ugv_cen
        self.adjacency = core.nbr_mask
        self._cache: dict[str, np.ndarray] = {}

    def _table(self, name: str, table: np.ndarray, own: np.ndarray, hat: bool) -> np.ndarray:
        if name not in self._cache:
            cfg = self._core.config
            if hat and cfg.delay_compensation:
                out = compensate(table, self._core.tab_vel, self.age, cfg.T)
            else:
                out = table.copy()
            if cfg.own_state == "current":
                i = np.arange(out.shape[1])
                out[:, i, i] = own
            self._cache[name] = out
        return self._cache[name]

    @property
    def pos_hat(self) -> np.ndarray:
        return self._table("pos_hat", self._core.tab_pos, self.pos, True)

    @property
    def vel_tilde(self) -> np.ndarray:
        return self._table("vel_tilde", self._core.tab_vel, self.vel, False)

    @property
    def cen_hat(self) -> np.ndarray:
        return self._table("cen_hat", self._core.tab_cen, self.cen, True)


@dataclass(frozen=True)
class UAVView:
    """What every UAV holds on board at step k, batched (inputs of M10-M16).

    pos, prev_pos: (B, M, 2) p(k), p(k-1) [m]; heading: (B, M) theta(k) [rad].
    chat, prev_chat: (B, 2) c_hat(k), c_hat(k-1) of M9 [m]. At k = 0 the k-1 values equal
    the k = 0 values (M10).
    """

    pos: np.ndarray
    prev_pos: np.ndarray
    heading: np.ndarray
    chat: np.ndarray
    prev_chat: np.ndarray


def compensate(value: np.ndarray, vel: np.ndarray, age: np.ndarray, T: float) -> np.ndarray:
    """M3 constant-velocity extrapolation of a table entry: value + tau T u~.

    value, vel: (..., 2) [m], [m/s]; age: (...) tau in steps; T: sampling period [s].
    """
    return value + (age * T)[..., None] * vel


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_STREAM = np.uint64(0xD1B54A32D192ED03)


def counter_uniform(key: np.ndarray, k: np.ndarray, stream: int) -> np.ndarray:
    """Uniform [0, 1) numbers that are a pure function of (key, k, stream), batched.

    key: (B,) uint64 per-environment keys; k: (B,) steps. splitmix64 of the combined counter,
    so a draw never depends on the batch an environment runs in, nor on how often a step
    is evaluated (the fault models of docs/faults.md use it).
    """
    with np.errstate(over="ignore"):
        x = key ^ (k.astype(np.uint64) * _GOLDEN) ^ (np.uint64(stream + 1) * _STREAM)
        x = x + _GOLDEN
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        x = x ^ (x >> np.uint64(31))
    return (x >> np.uint64(11)).astype(np.float64) * 2.0**-53


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi); angles already inside are returned unchanged (bit for bit)."""
    inside = (theta >= -np.pi) & (theta < np.pi)
    return np.where(inside, theta, np.mod(theta + np.pi, 2.0 * np.pi) - np.pi)


def uav_plant(
    pos: np.ndarray, heading: np.ndarray, omega: np.ndarray, V: float, T: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretization of the unicycle for a rate held constant over one step (M, [9]).

    pos (..., 2) [m], heading (...) [rad], omega (...) [rad/s] -> p(k+1), theta(k+1).
    p(k+1) = p + V T sinc(phi) (cos(theta + phi), sin(theta + phi)), phi = omega T / 2,
    with numpy's normalized sinc (stable and exactly 1 at phi = 0).
    """
    phi = 0.5 * T * omega
    step = V * T * np.sinc(phi / np.pi)
    mid = heading + phi
    new_pos = pos + step[..., None] * np.stack((np.cos(mid), np.sin(mid)), axis=-1)
    return new_pos, wrap_angle(heading + T * omega)


def sample_initial_state(config: ReconConfig, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Draw one environment's initial condition (MODEL.md section 5).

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


class ReconCore:
    """Batched state and dynamics of B independent environments of one configuration.

    Parameters
    ----------
    config: the model (MODEL.md).
    batch_size: number B of environments stepped together.
    """

    def __init__(self, config: ReconConfig, batch_size: int = 1) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.config = config
        self.B = int(batch_size)
        self.N, self.M = config.n_ugv, config.n_uav
        self._order = config.order()  # (N,)
        self._eye = np.eye(self.N, dtype=bool)
        self._uav_other = ~np.eye(self.M, dtype=bool)  # (M, M) j != m
        self._barange = np.arange(self.B)
        self._ready = False

    # ------------------------------------------------------------------ reset
    # Arrays of the state, each with the environment as its leading axis.
    STATE = (
        "k", "ugv_pos", "ugv_vel", "ugv_cen", "adjacency", "degree", "_hears", "_weights",
        "tab_pos", "tab_vel", "tab_cen", "tab_stamp", "uav_tab_vel", "uav_tab_cen",
        "uav_tab_stamp", "uav_pos", "uav_heading", "uav_prev_pos", "uav_prev_chat",
        "uav_pending", "nbr_mask", "ugv_alive", "uav_alive", "ugv_fail_at", "uav_lost_at",
        "channel_bad", "fault_key",
    )  # fmt: skip

    def reset(
        self,
        rngs: Sequence[np.random.Generator],
        initial_states: Sequence[Mapping[str, object] | None] | None = None,
        env_ids: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """Draw (or take) the initial state of environments and broadcast their k = 0.

        rngs: one ``numpy.random.Generator`` per environment reset.
        initial_states: optional per-environment dicts replacing the random draw.
        env_ids: the environments to reset (default: all B). The others keep their state
            (their broadcast of the current step is repeated, which changes nothing).
        """
        cfg, N, M = self.config, self.N, self.M
        ids = np.arange(self.B) if env_ids is None else np.asarray(env_ids, dtype=np.int64)
        n = len(ids)
        if env_ids is not None and not self._ready and n != self.B:
            raise RuntimeError("ReconCore: the first reset must reset every environment")
        if len(rngs) != n:
            raise ValueError(f"reset needs {n} generators, got {len(rngs)}")
        given = initial_states if initial_states is not None else [None] * n
        if len(given) != n:
            raise ValueError(f"reset needs {n} initial states, got {len(given)}")
        draws = [
            sample_initial_state(cfg, rng) if s is None else validate_initial_state(cfg, s)
            for rng, s in zip(rngs, given, strict=True)
        ]
        stack = lambda key: np.stack([d[key] for d in draws])  # noqa: E731
        new: dict[str, np.ndarray] = {}
        new["k"] = np.zeros(n, dtype=np.int64)
        new["ugv_pos"] = stack("ugv_pos")  # (n, N, 2)
        new["ugv_vel"] = stack("ugv_vel")  # (n, N, 2)
        new["ugv_cen"] = new["ugv_pos"].copy()  # c_i(0) = r_i(0) (M8)
        if cfg.graph == "knearest":
            new["adjacency"] = stack("adjacency")  # (n, N, N)
        else:
            new["adjacency"] = np.broadcast_to(cfg.static_adjacency(), (n, N, N)).copy()
        new["degree"] = new["adjacency"].sum(axis=-1)  # (n, N) n_i
        # Receivers of a broadcast by s: the neighbours of s and s itself (M1).
        new["_hears"] = new["adjacency"] | self._eye  # (n, N, N) [i, s]
        new["_weights"] = new["_hears"] / (1.0 + new["degree"])[..., None]  # (I+D)^-1 (I+A)
        # Tables: every entry holds the true initial state with stamp 0.
        for tab, key in (("tab_pos", "ugv_pos"), ("tab_vel", "ugv_vel"), ("tab_cen", "ugv_cen")):
            new[tab] = np.broadcast_to(new[key][:, None], (n, N, N, 2)).copy()
        new["tab_stamp"] = np.zeros((n, N, N), dtype=np.int64)
        new["uav_tab_vel"] = new["ugv_vel"].copy()  # (n, N, 2)
        new["uav_tab_cen"] = new["ugv_cen"].copy()  # (n, N, 2)
        new["uav_tab_stamp"] = np.zeros((n, N), dtype=np.int64)
        new["uav_pos"] = stack("uav_pos").reshape(n, M, 2)  # (n, M, 2)
        new["uav_heading"] = wrap_angle(stack("uav_heading").reshape(n, M))  # (n, M)
        new["uav_prev_pos"] = new["uav_pos"].copy()
        new["uav_prev_chat"] = np.zeros((n, 2))  # replaced by c_hat(0) at k = 0
        new["uav_pending"] = np.zeros((n, M))  # rate chosen at k-1 (actuation_latency = 1)
        new["nbr_mask"] = new["adjacency"].copy()  # effective neighbours (F5 forgets)
        new.update(self._fault_state(rngs, n))
        if env_ids is None:
            for name in self.STATE:
                setattr(self, name, new[name])
        else:
            for name in self.STATE:
                arr = getattr(self, name).copy()  # never write into arrays handed out
                arr[ids] = new[name]
                setattr(self, name, arr)
        self._ready = True
        self._broadcast()

    # ------------------------------------------------------------------ M1-M3, M9
    def _broadcast(self) -> None:
        """TDMA step of the current k (M1), then the compensated views (M2, M3, M9)."""
        cfg, b = self.config, self._barange
        s = self._order[self.k % self.N]  # (B,) broadcaster s(k)
        hears = self._hears[b, :, s]  # (B, N) receivers of s
        faults = cfg.has_faults
        if faults:
            delivered = ~self._faults_at_broadcast(s)  # (B,) a lost packet updates no table
            hears = hears & delivered[:, None]
        for tab, src in ((self.tab_pos, self.ugv_pos), (self.tab_vel, self.ugv_vel)):
            col = tab[b, :, s]  # (B, N, 2) entries about s, per receiver
            tab[b, :, s] = np.where(hears[..., None], src[b, s][:, None, :], col)
        col = self.tab_cen[b, :, s]
        self.tab_cen[b, :, s] = np.where(hears[..., None], self.ugv_cen[b, s][:, None, :], col)
        self.tab_stamp[b, :, s] = np.where(hears, self.k[:, None], self.tab_stamp[b, :, s])
        if faults:
            d2 = delivered[:, None]
            self.uav_tab_vel[b, s] = np.where(d2, self.ugv_vel[b, s], self.uav_tab_vel[b, s])
            self.uav_tab_cen[b, s] = np.where(d2, self.ugv_cen[b, s], self.uav_tab_cen[b, s])
            self.uav_tab_stamp[b, s] = np.where(delivered, self.k, self.uav_tab_stamp[b, s])
        else:
            self.uav_tab_vel[b, s] = self.ugv_vel[b, s]
            self.uav_tab_cen[b, s] = self.ugv_cen[b, s]
            self.uav_tab_stamp[b, s] = self.k

        # M2 ages and M3 compensation, receiver tables.
        age = self.k[:, None, None] - self.tab_stamp  # (B, N, N)
        if cfg.forget_after is not None:  # F5: stale entries leave the neighbour set
            self.nbr_mask = self.adjacency & (age <= cfg.forget_after)
            eff = self.nbr_mask | self._eye
            self._weights = eff / eff.sum(axis=-1, keepdims=True)  # (I+D)^-1 (I+A), effective
        self._ugv_view = UGVView(self, age)
        # M9: UAV centroid estimate from the shared UAV table.
        uav_age = self.k[:, None] - self.uav_tab_stamp  # (B, N)
        c_hat_j = self.uav_tab_cen
        if cfg.delay_compensation:
            c_hat_j = compensate(c_hat_j, self.uav_tab_vel, uav_age, cfg.T)
        if cfg.forget_after is None:
            chat = c_hat_j.mean(axis=1)  # (B, 2)
        else:  # F5: mean over the fresh entries (all of them if none is fresh)
            fresh = uav_age <= cfg.forget_after
            fresh = np.where(fresh.any(axis=1, keepdims=True), fresh, True)[..., None]
            chat = (c_hat_j * fresh).sum(axis=1) / fresh.sum(axis=1)
        self.uav_age = uav_age
        self.chat = chat
        first = (self.k == 0)[:, None]
        prev_chat = np.where(first, chat, self.uav_prev_chat)
        self._uav_view = UAVView(
            pos=self.uav_pos,
            prev_pos=self.uav_prev_pos,
            heading=self.uav_heading,
            chat=chat,
            prev_chat=prev_chat,
        )

    def _fault_state(self, rngs: Sequence[np.random.Generator], n: int) -> dict:
        """Per-environment fault draws (docs/faults.md), after the initial-state draws.

        Nothing is drawn when every fault is off, so the fault-free model is untouched.
        """
        cfg, never = self.config, np.iinfo(np.int64).max
        out = {
            "ugv_alive": np.ones((n, self.N), dtype=bool),
            "uav_alive": np.ones((n, self.M), dtype=bool),
            "ugv_fail_at": np.full(n, never, dtype=np.int64),
            "uav_lost_at": np.full(n, never, dtype=np.int64),
            "channel_bad": np.zeros(n, dtype=bool),
            "fault_key": np.zeros(n, dtype=np.uint64),
        }
        if not cfg.has_faults:
            return out
        high = max(cfg.episode_steps, 2)
        for e, rng in enumerate(rngs):
            out["fault_key"][e] = rng.integers(0, 2**63, dtype=np.int64)
            if cfg.ugv_failure is not None:
                step = cfg.ugv_failure_step
                out["ugv_fail_at"][e] = rng.integers(1, high) if step is None else step
            if cfg.uav_lost is not None:
                step = cfg.uav_lost_step
                out["uav_lost_at"][e] = rng.integers(1, high) if step is None else step
        return out

    def _faults_at_broadcast(self, s: np.ndarray) -> np.ndarray:
        """Alive flags at step k (F4, F6) and which broadcasts are lost (F1-F4): (B,) bool."""
        cfg, b = self.config, self._barange
        if cfg.ugv_failure is not None:
            self.ugv_alive = self.ugv_alive.copy()
            self.ugv_alive[:, cfg.ugv_failure] = self.k < self.ugv_fail_at
        if cfg.uav_lost is not None:
            self.uav_alive = self.uav_alive.copy()
            self.uav_alive[:, cfg.uav_lost] = self.k < self.uav_lost_at
        p_loss = np.where(self.channel_bad, cfg.burst_loss, cfg.packet_loss)
        lost = counter_uniform(self.fault_key, self.k, 0) < p_loss
        if cfg.jammed_ugv is not None:
            lost |= s == cfg.jammed_ugv
        return lost | ~self.ugv_alive[b, s]  # a failed UGV broadcasts nothing

    def ugv_view(self) -> UGVView:
        """The UGVs' on-board data at the current step (read-only by convention)."""
        self._check_ready()
        return self._ugv_view

    def uav_view(self) -> UAVView:
        """The UAVs' on-board data at the current step (read-only by convention)."""
        self._check_ready()
        return self._uav_view

    def _check_ready(self) -> None:
        if not self._ready:
            raise RuntimeError("ReconCore: call reset() before stepping or observing")

    # ------------------------------------------------------------------ plants, M8
    def advance(self, alpha: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance every environment from k to k+1 (MODEL.md section 4, item 3).

        alpha: (B, N, 2) UGV accelerations [m/s^2]; omega: (B, M) UAV turn rates [rad/s].
        Both are clipped by the plants. Returns the applied (alpha, omega): omega is the rate
        flown over [k, k+1], which with ``actuation_latency=1`` is the one chosen at k-1.
        All right-hand sides use step-k values.
        """
        self._check_ready()
        cfg, view = self.config, self._ugv_view
        alpha = np.clip(alpha, -cfg.alpha_max, cfg.alpha_max)
        omega = np.clip(omega, -cfg.omega_max, cfg.omega_max)
        if cfg.actuation_latency:
            applied, self.uav_pending = self.uav_pending, omega
        else:
            applied = omega
        # M8: c_i(k+1) = (c^_ii + sum_{j in N_i} c^_ij) / (1 + n_i) + T u_i(k)
        cen_next = np.einsum("bij,bijc->bic", self._weights, view.cen_hat) + cfg.T * self.ugv_vel
        # UGV plant [1, 2]
        pos_next = self.ugv_pos + cfg.T * self.ugv_vel
        vel_next = self.ugv_vel + cfg.T * alpha
        # UAV plant [9] and the k-1 memory of M10
        uav_next, heading_next = uav_plant(self.uav_pos, self.uav_heading, applied, cfg.V, cfg.T)
        if cfg.has_faults:
            # F4: a failed UGV stands still; F6: a lost UAV is frozen where it was lost
            alive = self.ugv_alive[..., None]
            pos_next = np.where(alive, pos_next, self.ugv_pos)
            vel_next = np.where(alive, vel_next, 0.0)
            cen_next = np.where(alive, cen_next, self.ugv_cen)
            flying = self.uav_alive
            uav_next = np.where(flying[..., None], uav_next, self.uav_pos)
            heading_next = np.where(flying, heading_next, self.uav_heading)
            # F2: the Gilbert-Elliott channel moves to its state of step k+1
            u = counter_uniform(self.fault_key, self.k + 1, 1)
            self.channel_bad = np.where(
                self.channel_bad, u >= cfg.burst_p_exit, u < cfg.burst_p_enter
            )
        self.ugv_pos, self.ugv_vel, self.ugv_cen = pos_next, vel_next, cen_next
        self.uav_prev_pos = self.uav_pos
        self.uav_prev_chat = self.chat
        self.uav_pos, self.uav_heading = uav_next, heading_next
        self.k = self.k + 1
        self._broadcast()
        return alpha, applied
