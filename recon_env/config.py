"""Configuration of the reconnaissance team: every parameter and option of MODEL.md.

`ReconConfig` is a frozen dataclass; its defaults are the paper preset of MODEL.md section 5,
so ``ReconConfig()`` and ``ReconConfig.paper()`` are the same configuration. Invalid values are
rejected at construction with a :class:`ValueError` that names the field and the reason.
Derived overrides go through :func:`dataclasses.replace` or :meth:`ReconConfig.replace`
(which also rejects unknown field names).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from recon_env import graph as _graph

GRAPHS = ("complete", "ring", "knearest", "matrix")
OWN_STATES = ("broadcast", "current")
AVOIDANCE_TRIGGERS = ("cpa", "distance")

PAPER_D = (0.2432, 0.4865, 0.7297, 0.9730)


def _fail(name: str, reason: str) -> None:
    raise ValueError(f"ReconConfig.{name}: {reason}")


def _finite(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        _fail(name, f"must be a real number, got {value!r}")
    if not math.isfinite(v):
        _fail(name, f"must be finite, got {value!r}")
    return v


def _positive(name: str, value: Any) -> float:
    v = _finite(name, value)
    if v <= 0.0:
        _fail(name, f"must be > 0, got {value!r}")
    return v


def _int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        _fail(name, f"must be an int, got {value!r}")
    return int(value)


def _range(name: str, value: Any) -> tuple[float, float]:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        _fail(name, f"must be a pair (low, high), got {value!r}")
    lo, hi = _finite(name, lo), _finite(name, hi)
    if not lo < hi:
        _fail(name, f"needs low < high, got ({lo}, {hi})")
    return (lo, hi)


@dataclass(frozen=True)
class ReconConfig:
    """All parameters of the UGV/UAV team (MODEL.md). SI units throughout.

    Team and communication (MODEL.md section 1)
    --------------------------------------------
    n_ugv: number N of UGVs (>= 2).
    graph: UGV communication graph: ``"complete"`` (default), ``"ring"`` (cycle i ~ i+-1),
        ``"knearest"`` (built at reset from the initial positions: i ~ j when j is among the
        ``knn_k`` nearest of i or i among those of j, i.e. symmetrized), or ``"matrix"`` (the
        user-given symmetric 0/1 ``adjacency``).
    knn_k: neighbours per UGV for ``graph="knearest"`` (1 <= knn_k <= N-1).
    adjacency: N x N symmetric 0/1 matrix with zero diagonal, required iff ``graph="matrix"``.
    allow_disconnected: accept a disconnected graph (consensus is then impossible). Default
        False: a disconnected graph is rejected (``knearest``: initial positions are redrawn,
        see ``recon_env.core``).
    tdma_order: ``"ascending"`` (s(k) = k mod N, M1) or a permutation of 0..N-1, in which case
        s(k) = tdma_order[k mod N].
    delay_compensation: M3 constant-velocity extrapolation of table entries by their age.
    own_state: ``"broadcast"`` (agent i uses its own last broadcast entry, keeps f_ij = -f_ji)
        or ``"current"`` (agent i uses r_i(k), u_i(k), c_i(k)); MODEL.md section 2.

    UGVs (MODEL.md section 2)
    -------------------------
    T: sampling period [s].
    a: potential gain of V_ij = a (||r_ij|| - r_d)^2 [1/s^2] (>= 0; 0 disables the forces).
    r_d: desired inter-UGV distance [m].
    kappa: weight of the predicted-distance term in M5 [dimensionless].
    alpha_max: per-axis UGV acceleration bound applied by the plant [m/s^2].

    UAVs (MODEL.md section 3)
    -------------------------
    d: orbit radius d_m of each UAV [m]; its length is the number M of UAVs (M >= 0).
    n_uav: number M of UAVs; must equal ``len(d)`` (given for clarity and validation).
    V: UAV airspeed [m/s].
    R_c: collision-avoidance sensing radius [m].
    q: tracking gain of M11 [1/s].
    omega_max: UAV turn-rate bound [rad/s]; must be >= V / min(d), else the orbit of the
        smallest radius is infeasible.
    tau_h: closest-point-of-approach horizon of M16 [s].
    d_safe: miss distance below which M16 calls a collision imminent [m].
    actuation_latency: 0 or 1 steps between choosing omega and applying it.
    avoidance_trigger: ``"cpa"`` (M16) or ``"distance"`` (every UAV within R_c triggers).

    Episode and initial conditions (MODEL.md section 5)
    ---------------------------------------------------
    episode_steps: steps K of an episode (>= 1); states k = 0..K.
    ugv_pos_range: each coordinate of r_i(0) uniform in this interval [m].
    ugv_vel_range: each coordinate of u_i(0) uniform in this interval [m/s].
    ugv_min_separation: UGV positions are redrawn while some pair is closer than this [m]
        (0 disables the redraw).
    uav_pos_range: each coordinate of p_m(0) uniform in this interval [m].
    uav_heading_range: theta_m(0) = atan2 of a vector with coordinates uniform in this
        interval [m] (the paper's construction; only its direction matters).

    Faults (docs/faults.md; all off by default, so the model is MODEL.md exactly)
    ----------------------------------------------------------------------------
    packet_loss: probability that a broadcast is lost [0, 1] (F1); a lost packet updates no
        table, not even the sender's own entry, so ages grow beyond N - 1.
    burst_p_enter: per-step probability that the Gilbert-Elliott channel goes from good to
        bad (F2); 0 keeps the channel good (Bernoulli loss at ``packet_loss``).
    burst_p_exit: per-step probability that the channel goes from bad back to good (F2).
    burst_loss: loss probability while the channel is bad [0, 1] (F2).
    jammed_ugv: index of a UGV whose TDMA slot is jammed: none of its broadcasts arrive (F3).
    ugv_failure: index of a UGV that fails (F4): from its failure step it stops moving
        (velocity 0) and broadcasting; the others keep its last entry.
    ugv_failure_step: step of that failure; None draws it uniformly in 1..K-1 at reset.
    forget_after: entries older than this many steps are dropped from the neighbour set
        (and from the UAVs' centroid mean) (F5); None keeps every entry forever.
    uav_lost: index of a UAV that is lost (F6): it stops and vanishes from the others' sensing.
    uav_lost_step: step of that loss; None draws it uniformly in 1..K-1 at reset.

    Version history
    ---------------
    v0: first release (MODEL.md M1-M16, fault models F1-F6).
    """

    # team and communication
    n_ugv: int = 7
    graph: str = "complete"
    knn_k: int = 3
    adjacency: tuple[tuple[int, ...], ...] | None = None
    allow_disconnected: bool = False
    tdma_order: str | tuple[int, ...] = "ascending"
    delay_compensation: bool = True
    own_state: str = "broadcast"
    # UGVs
    T: float = 1e-3
    a: float = 200.0
    r_d: float = 1.0
    kappa: float = 1.0
    alpha_max: float = 1e4
    # UAVs
    d: tuple[float, ...] = PAPER_D
    n_uav: int | None = None
    V: float = 50.0
    R_c: float = 1.7513
    q: float = 20.0
    omega_max: float = 300.0
    tau_h: float = 0.01
    d_safe: float = 0.1
    actuation_latency: int = 0
    avoidance_trigger: str = "cpa"
    # episode and initial conditions
    episode_steps: int = 3000
    ugv_pos_range: tuple[float, float] = (-1.7, 1.7)
    ugv_vel_range: tuple[float, float] = (-1.0, 1.0)
    ugv_min_separation: float = 0.2
    uav_pos_range: tuple[float, float] = (-4.89, 2.89)
    uav_heading_range: tuple[float, float] = (-4.89, 2.89)
    # faults (docs/faults.md)
    packet_loss: float = 0.0
    burst_p_enter: float = 0.0
    burst_p_exit: float = 1.0
    burst_loss: float = 1.0
    jammed_ugv: int | None = None
    ugv_failure: int | None = None
    ugv_failure_step: int | None = None
    forget_after: int | None = None
    uav_lost: int | None = None
    uav_lost_step: int | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def paper(cls, **overrides: Any) -> ReconConfig:
        """The paper preset of MODEL.md section 5, with optional keyword overrides."""
        return cls().replace(**overrides) if overrides else cls()

    def replace(self, **overrides: Any) -> ReconConfig:
        """`dataclasses.replace` that names unknown fields in its error.

        Changing ``d`` alone also sets ``n_uav = len(d)`` (plain `dataclasses.replace` keeps
        the old ``n_uav`` and so rejects a new number of radii).
        """
        names = {f.name for f in dataclasses.fields(self) if f.init}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise TypeError(
                f"ReconConfig: unknown field(s) {', '.join(unknown)}; valid fields: "
                + ", ".join(sorted(names))
            )
        if "d" in overrides and "n_uav" not in overrides:
            # The number of UAVs follows the radii unless it is given as well.
            d = overrides["d"]
            overrides["n_uav"] = len(d) if hasattr(d, "__len__") else 1
        return dataclasses.replace(self, **overrides)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        # --- team
        n = _int("n_ugv", self.n_ugv)
        if n < 2:
            _fail("n_ugv", f"needs at least 2 UGVs, got {n}")
        set_(self, "n_ugv", n)
        if self.graph not in GRAPHS:
            _fail("graph", f"unknown graph {self.graph!r}; choose one of {GRAPHS}")
        set_(self, "knn_k", _int("knn_k", self.knn_k))
        if self.graph == "knearest" and not 1 <= self.knn_k <= n - 1:
            _fail("knn_k", f"must be in 1..N-1 = 1..{n - 1}, got {self.knn_k}")
        if self.graph == "matrix":
            if self.adjacency is None:
                _fail("adjacency", 'graph="matrix" needs an adjacency matrix')
            adj = np.asarray(self.adjacency)
            if adj.shape != (n, n):
                _fail("adjacency", f"must be N x N = {n} x {n}, got shape {adj.shape}")
            if not np.all((adj == 0) | (adj == 1)):
                _fail("adjacency", "entries must be 0 or 1")
            if np.any(np.diag(adj) != 0):
                _fail("adjacency", "must have a zero diagonal (no self loops)")
            if not np.array_equal(adj, adj.T):
                _fail("adjacency", "must be symmetric (the radio links are undirected)")
            set_(self, "adjacency", tuple(tuple(int(x) for x in row) for row in adj))
        elif self.adjacency is not None:
            _fail("adjacency", f'is only used with graph="matrix", not graph={self.graph!r}')
        set_(self, "allow_disconnected", bool(self.allow_disconnected))
        static = self.graph in ("complete", "ring", "matrix")
        if (
            static
            and not self.allow_disconnected
            and not _graph.is_connected(self.static_adjacency())
        ):
            _fail(
                "adjacency" if self.graph == "matrix" else "graph",
                "the UGV graph is not connected, so velocity consensus is impossible "
                "(set allow_disconnected=True to accept it)",
            )
        if isinstance(self.tdma_order, str):
            if self.tdma_order != "ascending":
                _fail(
                    "tdma_order",
                    f'unknown order {self.tdma_order!r}; use "ascending" or a permutation',
                )
        else:
            try:
                order = tuple(_int("tdma_order", x) for x in self.tdma_order)
            except TypeError:
                _fail(
                    "tdma_order", f'must be "ascending" or a permutation, got {self.tdma_order!r}'
                )
            if sorted(order) != list(range(n)):
                _fail("tdma_order", f"must be a permutation of 0..{n - 1}, got {order}")
            set_(self, "tdma_order", order)
        set_(self, "delay_compensation", bool(self.delay_compensation))
        if self.own_state not in OWN_STATES:
            _fail("own_state", f"unknown option {self.own_state!r}; choose one of {OWN_STATES}")
        # --- UGVs
        set_(self, "T", _positive("T", self.T))
        a = _finite("a", self.a)
        if a < 0:
            _fail("a", f"must be >= 0, got {self.a!r}")
        set_(self, "a", a)
        set_(self, "r_d", _positive("r_d", self.r_d))
        set_(self, "kappa", _finite("kappa", self.kappa))
        set_(self, "alpha_max", _positive("alpha_max", self.alpha_max))
        # --- UAVs
        if isinstance(self.d, str):
            _fail("d", f"must be a sequence of radii in m, got {self.d!r}")
        try:
            d = tuple(_finite("d", x) for x in self.d)
        except TypeError:
            d = (_finite("d", self.d),)
        for x in d:
            if not (math.isfinite(x) and x > 0):
                _fail("d", f"every orbit radius must be finite and > 0, got {d}")
        set_(self, "d", d)
        if self.n_uav is None:
            set_(self, "n_uav", len(d))
        elif _int("n_uav", self.n_uav) != len(d):
            _fail("d", f"len(d) = {len(d)} must equal n_uav = {self.n_uav}")
        set_(self, "n_uav", int(self.n_uav))
        set_(self, "V", _positive("V", self.V))
        set_(self, "R_c", _positive("R_c", self.R_c))
        set_(self, "q", _positive("q", self.q))
        set_(self, "omega_max", _positive("omega_max", self.omega_max))
        if d and self.omega_max < self.V / min(d):
            _fail(
                "omega_max",
                f"{self.omega_max} rad/s is below V / min(d) = {self.V / min(d):.6g} rad/s, "
                "so the smallest orbit is infeasible",
            )
        set_(self, "tau_h", _positive("tau_h", self.tau_h))
        set_(self, "d_safe", _positive("d_safe", self.d_safe))
        if _int("actuation_latency", self.actuation_latency) not in (0, 1):
            _fail("actuation_latency", f"must be 0 or 1, got {self.actuation_latency!r}")
        set_(self, "actuation_latency", int(self.actuation_latency))
        if self.avoidance_trigger not in AVOIDANCE_TRIGGERS:
            _fail(
                "avoidance_trigger",
                f"unknown option {self.avoidance_trigger!r}; choose one of {AVOIDANCE_TRIGGERS}",
            )
        # --- episode and initial conditions
        if _int("episode_steps", self.episode_steps) < 1:
            _fail("episode_steps", f"must be >= 1, got {self.episode_steps}")
        set_(self, "episode_steps", int(self.episode_steps))
        for name in ("ugv_pos_range", "ugv_vel_range", "uav_pos_range", "uav_heading_range"):
            set_(self, name, _range(name, getattr(self, name)))
        sep = _finite("ugv_min_separation", self.ugv_min_separation)
        if sep < 0:
            _fail("ugv_min_separation", f"must be >= 0, got {sep}")
        lo, hi = self.ugv_pos_range
        # A redraw that can never succeed would loop forever: require the square to hold N
        # disks of diameter `sep` with a wide margin (packing density below 0.3).
        if sep > 0 and n * math.pi * (sep / 2) ** 2 > 0.3 * (hi - lo + sep) ** 2:
            _fail(
                "ugv_min_separation",
                f"{sep} m is too large to place {n} UGVs in ugv_pos_range {self.ugv_pos_range}",
            )
        set_(self, "ugv_min_separation", sep)
        # --- faults
        for name in ("packet_loss", "burst_p_enter", "burst_loss"):
            p = _finite(name, getattr(self, name))
            if not 0.0 <= p <= 1.0:
                _fail(name, f"is a probability in [0, 1], got {p}")
            set_(self, name, p)
        p = _finite("burst_p_exit", self.burst_p_exit)
        if not 0.0 < p <= 1.0:
            _fail(
                "burst_p_exit",
                f"is a probability in (0, 1] (0 never leaves the bad state), got {p}",
            )
        set_(self, "burst_p_exit", p)
        for name, count in (("jammed_ugv", n), ("ugv_failure", n), ("uav_lost", len(d))):
            value = getattr(self, name)
            if value is not None:
                if not 0 <= _int(name, value) < count:
                    _fail(name, f"must be an index in 0..{count - 1}, got {value}")
                set_(self, name, int(value))
        for name, owner in (("ugv_failure_step", "ugv_failure"), ("uav_lost_step", "uav_lost")):
            value = getattr(self, name)
            if value is not None:
                if getattr(self, owner) is None:
                    _fail(name, f"is set but {owner} is None")
                if _int(name, value) < 0:
                    _fail(name, f"must be >= 0, got {value}")
                set_(self, name, int(value))
        if self.forget_after is not None and _int("forget_after", self.forget_after) < 1:
            _fail("forget_after", f"must be >= 1 step or None, got {self.forget_after}")

    # ------------------------------------------------------------------ derived values
    @property
    def has_faults(self) -> bool:
        """True when any fault model of docs/faults.md is switched on."""
        return (
            self.packet_loss > 0
            or self.burst_p_enter > 0
            or self.jammed_ugv is not None
            or self.ugv_failure is not None
            or self.forget_after is not None
            or self.uav_lost is not None
        )

    @property
    def n_agents(self) -> int:
        return self.n_ugv + self.n_uav

    def order(self) -> np.ndarray:
        """TDMA schedule: ``order()[k % N]`` is the broadcaster s(k) (M1). Shape (N,)."""
        if isinstance(self.tdma_order, str):
            return np.arange(self.n_ugv)
        return np.asarray(self.tdma_order, dtype=np.int64)

    def static_adjacency(self) -> np.ndarray:
        """The adjacency matrix (N, N) bool of a graph fixed by the configuration.

        Raises for ``graph="knearest"``, whose graph depends on the initial positions.
        """
        n = self.n_ugv
        if self.graph == "complete":
            return _graph.complete(n)
        if self.graph == "ring":
            return _graph.ring(n)
        if self.graph == "matrix":
            return np.asarray(self.adjacency, dtype=bool)
        raise ValueError('graph="knearest" is built from the initial positions at reset')
