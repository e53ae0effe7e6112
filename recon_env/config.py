"""Configuration of the reconnaissance team: every parameter and option of docs/model.md.

`ReconConfig` is a frozen dataclass; its defaults are the paper preset (docs/model.md), so
``ReconConfig()`` and ``ReconConfig.paper()`` are the same configuration. Invalid values are
rejected at construction with a :class:`ValueError` that names the field and the reason.
Derived overrides go through :func:`dataclasses.replace` or :meth:`ReconConfig.replace` (which
also rejects unknown field names).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from recon_env import consensus as _consensus
from recon_env import graph as _graph
from recon_env.consensus import OWN_STATES

GRAPHS = ("complete", "ring", "knearest", "matrix")
AVOIDANCE_TRIGGERS = ("cpa", "distance")

PAPER_D = (0.2432, 0.4865, 0.7297, 0.9730)

# Sane limits (documented in the ReconConfig docstring). Inside them every quantity the
# simulator computes stays finite in float64 and every observation finite in float32.
FLOAT_LIMIT = 1e15  # |x| of every real field and range end [SI units]
T_MIN = 1e-9  # smallest sampling period [s] (the M10 finite differences divide by T^2)
STATE_LIMIT = 1e30  # largest position / velocity bound over an episode (observations.bounds)
MAX_STEPS = 10**12  # episode_steps and every step-valued field
MAX_UGV = 10**6
MAX_ACTUATION_LATENCY = 64  # steps (the core keeps a (B, M, L) buffer of commands in flight)
MAX_UAV = 10**4
MAX_EXPECTED_DRAWS = 10_000  # whole-set redraws of the UGV positions accepted on average
STABILITY_MAX_N = 64  # the loop-stability check is made for N <= this (its cost grows as N^4)
STABILITY_TOL = 1e-6  # growth per TDMA cycle tolerated in the relative modes


def _fail(name: str, reason: str) -> None:
    raise ValueError(f"ReconConfig.{name}: {reason}")


def _finite(name: str, value: Any) -> float:
    if isinstance(value, bool | np.bool_):
        _fail(name, f"must be a real number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        _fail(name, f"must be a real number, got {value!r}")
    if not math.isfinite(v):
        _fail(name, f"must be finite, got {value!r}")
    if abs(v) > FLOAT_LIMIT:
        _fail(name, f"|{v:.6g}| exceeds the limit {FLOAT_LIMIT:.0e} of a real field")
    return v


def _bool(name: str, value: Any) -> bool:
    """Only bool and numpy bool: strings such as "false", numbers or NaN are refused."""
    if not isinstance(value, bool | np.bool_):
        _fail(name, f"must be a bool (True or False), got {value!r}")
    return bool(value)


def _positive(name: str, value: Any) -> float:
    v = _finite(name, value)
    if v <= 0.0:
        _fail(name, f"must be > 0, got {value!r}")
    return v


def _int(name: str, value: Any, limit: int = MAX_STEPS) -> int:
    """An int (Python or numpy, not bool) with |value| <= limit (so it fits int64)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        _fail(name, f"must be an int, got {value!r}")
    v = int(value)
    if abs(v) > limit:
        _fail(name, f"{v} exceeds the limit {limit:.0e}")
    return v


def _pair_close_probability(sep: float, side: float) -> float:
    """P(||x - y|| < sep) for x, y uniform in a square of side ``side`` (exact for
    sep <= side; 1 above, a conservative value)."""
    t = sep / side
    if t >= 1.0:
        return 1.0
    return math.pi * t**2 - 8.0 / 3.0 * t**3 + 0.5 * t**4


def separation_draw_probability(n: int, sep: float, side: float) -> float:
    """Estimated probability that one draw of n uniform positions in a square of side
    ``side`` keeps every pair at least ``sep`` apart: prod_{k<n} (1 - k p), p the probability
    that one pair is closer (UGV k must avoid the k before it; overlaps of their exclusion
    disks are ignored, which errs on the low side)."""
    if sep <= 0.0:
        return 1.0
    p = _pair_close_probability(sep, side)
    log_p = 0.0
    for k in range(1, n):
        if k * p >= 1.0:
            return 0.0
        log_p += math.log1p(-k * p)
    return math.exp(log_p)


@functools.lru_cache(maxsize=256)
def knearest_connect_probability(n: int, k: int) -> float | None:
    """Estimated probability that the symmetrized k-nearest graph of n uniform positions in a
    square is connected (scale-free, so one value per (n, k)): the fraction of a fixed-seed
    pilot of min(10^4, 2e6 / n^2) draws; None when that pilot would be below 16 draws (n > 353;
    not estimated). Costs about 10-50 ms once per (n, k)."""
    pilot = min(10_000, 2_000_000 // (n * n))
    if pilot < 16:
        return None
    rng = np.random.default_rng([0x6B6E6E, n, k])
    done = 0
    hits = 0
    while done < pilot:
        size = min(pilot - done, 1000)
        pos = rng.uniform(0.0, 1.0, size=(size, n, 2))
        hits += int(np.count_nonzero(_graph.is_connected(_graph.knearest(pos, k))))
        done += size
    return hits / pilot


@functools.lru_cache(maxsize=256)
def _relative_radius(
    graph: str,
    adjacency: tuple | None,
    order: tuple,
    own_state: str,
    compensation: bool,
    gain: float,
    kappa: float,
) -> float:
    """Relative spectral radius of the loop (cached: configurations are built often)."""
    n = len(order)
    if graph == "matrix":
        adj = np.array(adjacency, dtype=bool)
    else:  # knearest: its densest case, the complete graph
        adj = _graph.ring(n) if graph == "ring" else _graph.complete(n)
    cycle = _consensus.linearized_cycle_map(
        adj, order, own_state, delay_compensation=compensation, gain=gain, kappa=kappa
    )
    # Fast path: with no eigenvalue above the tolerance there is nothing to classify.
    radius = float(np.abs(np.linalg.eigvals(cycle)).max())
    if radius <= 1.0 + STABILITY_TOL:
        return radius
    return _consensus.relative_spectral_radius(cycle, n)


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
    """All parameters of the UGV/UAV team (docs/model.md). SI units throughout.

    Team and communication (docs/model.md, the radio)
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
        or ``"current"`` (agent i uses r_i(k), u_i(k), c_i(k)); docs/model.md, ground vehicles.

    UGVs (docs/model.md, ground vehicles)
    -------------------------
    T: sampling period [s].
    a: potential gain of V_ij = a (||r_ij|| - r_d)^2 [1/s^2] (>= 0; 0 disables the forces).
    r_d: desired inter-UGV distance [m].
    kappa: weight of the predicted-distance term in M5 [dimensionless].
    alpha_max: per-axis UGV acceleration bound applied by the plant [m/s^2].
    allow_unstable: accept a configuration whose UGV reference loop is linearly unstable
        (bool, default False). The check (docs/stability.md): the TDMA cycle map of M1-M7
        with every pair potential linearized as an isotropic spring of stiffness 2a (its
        largest curvature), per axis, in y = T u units, depends on g = 2 a T^2 [-], kappa,
        the graph (``knearest``: the complete graph, its densest case), tdma_order,
        own_state and delay_compensation; a configuration is refused, naming ``T``, when a
        mode that moves the UGVs relative to each other has modulus > 1 + 1e-6 per cycle,
        for kappa as configured and for kappa = 0 (the undamped cross-link direction).
        Rigid motions of the whole flock are not counted. Checked for N <= 64 (the cost
        grows as N^4; above, nothing is checked) and a > 0. Examples, paper preset: T = 1e-3
        s gives 0.981, T = 5e-3 s 0.617, T = 0.01 s 2.27 (refused), T = 0.05 s 2300.

    UAVs (docs/model.md, aerial vehicles)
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
    actuation_latency: L steps between choosing omega and applying it, 0..64. The rate
        chosen at step k is flown over [k+L, k+L+1]; over the first L steps (k < L, before
        anything was chosen) the applied rate is 0, straight flight. The L commands still in
        flight (chosen at k-L..k-1, oldest first) are part of the state
        (``World.uav_pending`` (B, M, L)); the default observation does not show them, the
        ``"uav_body_delay"`` observation hook does (recon_env.body_frame).
    avoidance_trigger: ``"cpa"`` (M16) or ``"distance"`` (every UAV within R_c triggers).

    Episode and initial conditions (docs/model.md, the paper preset)
    ---------------------------------------------------
    episode_steps: steps K of an episode (>= 1); states k = 0..K.
    ugv_pos_range: each coordinate of r_i(0) uniform in this interval [m].
    ugv_vel_range: each coordinate of u_i(0) uniform in this interval [m/s].
    ugv_min_separation: UGV positions are redrawn while some pair is closer than this [m]
        (0 disables the redraw). A configuration whose redraw cannot succeed quickly is
        refused at construction (issue 15, item 3): the probability that one whole-set draw
        succeeds is estimated as prod_{k<N} (1 - k p), p the exact probability that two
        uniform points of the square are closer than the separation, times (for
        ``graph="knearest"`` without ``allow_disconnected``) the connection probability of
        the k-nearest graph measured once per (N, knn_k) by a fixed-seed pilot of
        min(10^4, 2e6 / N^2) uniform draws (not estimated for N > 353); when more than 10^4
        redraws are expected, ``ugv_min_separation`` (or ``knn_k`` when the graph dominates)
        is named with the numbers. The sampler itself is unchanged, so accepted
        configurations draw exactly what they drew before (the paper preset: probability
        0.81 per draw). Examples: N = 100 or 60 in the paper's square, or ``knn_k=1`` with
        N = 30, are refused; N = 39 is accepted (estimate 7.6e3 redraws), N = 40 refused.
    uav_pos_range: each coordinate of p_m(0) uniform in this interval [m].
    uav_heading_range: theta_m(0) = atan2 of a vector with coordinates uniform in this
        interval [m] (the paper's construction; only its direction matters).

    Faults (docs/faults.md; all off by default, so the model is docs/model.md exactly)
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

    Limits (issue 15, items 5 and 7; values beyond them are refused, naming the field)
    -------------------------------------------------------------------------------
    Every real field and range end: finite, |x| <= 1e15. T >= 1e-9 s. Integers: int or
    numpy int (not bool), n_ugv <= 1e6, len(d) <= 1e4, episode_steps, forget_after and the
    fault steps <= 1e12. The worst-case bounds of ``recon_env.observations.bounds`` (from
    alpha_max T K and K T max(|u|, V)) must stay <= 1e30, so that observations are finite
    in float32 and no product of the simulator overflows float64. Booleans: bool or numpy
    bool only (a string such as ``"false"`` is refused, not read as True).

    Version history
    ---------------
    v0: first release (docs/model.md M1-M16, fault models F1-F6).
    v0 (issue 15): stricter validation (limits, booleans, drawable initial conditions, loop
    stability with ``allow_unstable``); every configuration accepted draws and steps as
    before.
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
    allow_unstable: bool = False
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
        """The paper preset of docs/model.md, the paper preset, with optional keyword overrides."""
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
        n = _int("n_ugv", self.n_ugv, MAX_UGV)
        if n < 2:
            _fail("n_ugv", f"needs at least 2 UGVs, got {n}")
        set_(self, "n_ugv", n)
        if self.graph not in GRAPHS:
            _fail("graph", f"unknown graph {self.graph!r}; choose one of {GRAPHS}")
        set_(self, "knn_k", _int("knn_k", self.knn_k, MAX_UGV))
        if self.graph == "knearest" and not 1 <= self.knn_k <= n - 1:
            _fail("knn_k", f"must be in 1..N-1 = 1..{n - 1}, got {self.knn_k}")
        if self.graph == "matrix":
            if self.adjacency is None:
                _fail("adjacency", 'graph="matrix" needs an adjacency matrix')
            try:
                adj = np.asarray(self.adjacency)
            except (TypeError, ValueError):  # ragged rows
                _fail("adjacency", f"must be an N x N = {n} x {n} matrix of 0/1 (ragged rows?)")
            if adj.shape != (n, n):
                _fail("adjacency", f"must be N x N = {n} x {n}, got shape {adj.shape}")
            if adj.dtype.kind not in "biuf":
                _fail("adjacency", f"entries must be 0 or 1, got dtype {adj.dtype}")
            if not np.all((adj == 0) | (adj == 1)):
                _fail("adjacency", "entries must be 0 or 1")
            if np.any(np.diag(adj) != 0):
                _fail("adjacency", "must have a zero diagonal (no self loops)")
            if not np.array_equal(adj, adj.T):
                _fail("adjacency", "must be symmetric (the radio links are undirected)")
            set_(self, "adjacency", tuple(tuple(int(x) for x in row) for row in adj))
        elif self.adjacency is not None:
            _fail("adjacency", f'is only used with graph="matrix", not graph={self.graph!r}')
        set_(self, "allow_disconnected", _bool("allow_disconnected", self.allow_disconnected))
        set_(self, "allow_unstable", _bool("allow_unstable", self.allow_unstable))
        # complete and ring graphs (N >= 2) are connected: no (N, N) matrix is built for them.
        if (
            self.graph == "matrix"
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
                order = tuple(_int("tdma_order", x, MAX_UGV) for x in self.tdma_order)
            except TypeError:
                _fail(
                    "tdma_order", f'must be "ascending" or a permutation, got {self.tdma_order!r}'
                )
            if sorted(order) != list(range(n)):
                _fail("tdma_order", f"must be a permutation of 0..{n - 1}, got {order}")
            set_(self, "tdma_order", order)
        set_(self, "delay_compensation", _bool("delay_compensation", self.delay_compensation))
        if self.own_state not in OWN_STATES:
            _fail("own_state", f"unknown option {self.own_state!r}; choose one of {OWN_STATES}")
        # --- UGVs
        set_(self, "T", _positive("T", self.T))
        if self.T < T_MIN:
            _fail("T", f"{self.T:.6g} s is below the smallest sampling period {T_MIN:.0e} s")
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
        if len(d) > MAX_UAV:
            _fail("d", f"{len(d)} UAVs exceed the limit {MAX_UAV}")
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
        if not 0 <= _int("actuation_latency", self.actuation_latency) <= MAX_ACTUATION_LATENCY:
            _fail(
                "actuation_latency",
                f"must be 0..{MAX_ACTUATION_LATENCY} steps, got {self.actuation_latency!r}",
            )
        set_(self, "actuation_latency", int(self.actuation_latency))
        if self.avoidance_trigger not in AVOIDANCE_TRIGGERS:
            _fail(
                "avoidance_trigger",
                f"unknown option {self.avoidance_trigger!r}; choose one of {AVOIDANCE_TRIGGERS}",
            )
        # --- episode and initial conditions
        if _int("episode_steps", self.episode_steps, MAX_STEPS) < 1:
            _fail("episode_steps", f"must be >= 1, got {self.episode_steps}")
        set_(self, "episode_steps", int(self.episode_steps))
        for name in ("ugv_pos_range", "ugv_vel_range", "uav_pos_range", "uav_heading_range"):
            set_(self, name, _range(name, getattr(self, name)))
        sep = _finite("ugv_min_separation", self.ugv_min_separation)
        if sep < 0:
            _fail("ugv_min_separation", f"must be >= 0, got {sep}")
        set_(self, "ugv_min_separation", sep)
        self._check_draws()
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
                if not 0 <= _int(name, value, MAX_UGV) < count:
                    _fail(name, f"must be an index in 0..{count - 1}, got {value}")
                set_(self, name, int(value))
        for name, owner in (("ugv_failure_step", "ugv_failure"), ("uav_lost_step", "uav_lost")):
            value = getattr(self, name)
            if value is not None:
                if getattr(self, owner) is None:
                    _fail(name, f"is set but {owner} is None")
                if _int(name, value, MAX_STEPS) < 0:
                    _fail(name, f"must be >= 0, got {value}")
                set_(self, name, int(value))
        if self.forget_after is not None:
            if _int("forget_after", self.forget_after, MAX_STEPS) < 1:
                _fail("forget_after", f"must be >= 1 step or None, got {self.forget_after}")
            set_(self, "forget_after", int(self.forget_after))
        self._check_bounds()
        if not self.allow_unstable:
            self._check_stability()

    def _check_draws(self) -> None:
        """Item 3 of issue 15: refuse initial conditions whose whole-set redraw (recon_env.core
        .sample_initial_state) needs more than MAX_EXPECTED_DRAWS draws on average."""
        n, sep = self.n_ugv, self.ugv_min_separation
        lo, hi = self.ugv_pos_range
        side = hi - lo
        # A redraw that can never succeed would loop forever: require the square to hold N
        # disks of diameter `sep` with a wide margin (packing density below 0.3).
        if sep > 0 and n * math.pi * (sep / 2) ** 2 > 0.3 * (side + sep) ** 2:
            _fail(
                "ugv_min_separation",
                f"{sep} m is too large to place {n} UGVs in ugv_pos_range {self.ugv_pos_range}",
            )
        p_sep = separation_draw_probability(n, sep, side)
        p_conn = 1.0
        if self.graph == "knearest" and not self.allow_disconnected:
            p_conn = knearest_connect_probability(n, self.knn_k)
            p_conn = 1.0 if p_conn is None else p_conn
        p = p_sep * p_conn
        if p * MAX_EXPECTED_DRAWS < 1.0:
            field = "knn_k" if p_conn < p_sep else "ugv_min_separation"
            draws = f"{1.0 / p:.3g}" if p > 0 else "infinitely many"
            _fail(
                field,
                f"the initial UGV positions cannot be drawn quickly: one draw of {n} UGVs "
                f"in ugv_pos_range {self.ugv_pos_range} succeeds with estimated probability "
                f"{p:.3g} (minimum separation {sep} m: {p_sep:.3g}; connected k-nearest "
                f"graph: {p_conn:.3g}), "
                f"so about {draws} whole-set redraws are needed (limit {MAX_EXPECTED_DRAWS}); "
                "widen ugv_pos_range, or lower ugv_min_separation or n_ugv"
                + (", or raise knn_k" if self.graph == "knearest" else ""),
            )

    def _check_bounds(self) -> None:
        """Item 5 of issue 15: the worst-case state bounds must stay far inside float32."""
        pos, vel, _ = self.state_bounds()
        K, T = self.episode_steps, self.T
        if not vel <= STATE_LIMIT:
            _fail(
                "alpha_max",
                f"the velocity bound max|u(0)| + alpha_max T K = {vel:.3g} m/s (alpha_max = "
                f"{self.alpha_max:.3g}, T = {T:.3g}, episode_steps = {K}) exceeds "
                f"{STATE_LIMIT:.0e}",
            )
        if not pos <= STATE_LIMIT:
            field = "V" if vel < self.V else "episode_steps"
            _fail(
                field,
                f"the position bound 2 (extent + K T max(|u|, V) sqrt 2) = {pos:.3g} m (V = "
                f"{self.V:.3g}, velocity bound {vel:.3g}, T = {T:.3g}, episode_steps = {K}) "
                f"exceeds {STATE_LIMIT:.0e}",
            )

    def _check_stability(self) -> None:
        """Item 10 of issue 15: refuse a linearly unstable reference loop (docs/stability.md)."""
        n = self.n_ugv
        if n > STABILITY_MAX_N or self.a == 0.0:
            return
        gain = 2.0 * self.a * self.T**2
        order = tuple(range(n)) if isinstance(self.tdma_order, str) else self.tdma_order
        key = (self.graph, self.adjacency, order, self.own_state, self.delay_compensation)
        for kappa in (self.kappa, 0.0):  # along the links, and across them (no damping)
            radius = _relative_radius(*key, gain, kappa)
            if radius > 1.0 + STABILITY_TOL:
                _fail(
                    "T",
                    f"the UGV reference loop is unstable: the linearized TDMA cycle map "
                    f"(docs/stability.md) has a relative mode of modulus {radius:.4g} > 1 per "
                    f"cycle for the gain 2 a T^2 = {gain:.4g} (a = {self.a:.6g}, T = "
                    f"{self.T:.6g}, kappa = {kappa:.3g}, graph = {self.graph!r}, N = {n}); "
                    "lower T or a, or set allow_unstable=True",
                )

    def state_bounds(self) -> tuple[float, float, float]:
        """Worst-case (position [m], velocity [m/s], age [steps]) bounds over an episode for
        any admissible actions (used by ``recon_env.observations.bounds``).

        |u| <= max|u(0)| + alpha_max T K per axis; a position moves at most K T max(|u|, V)
        from its initial range, and a difference of two positions is at most twice that.
        """
        K, T = self.episode_steps, self.T
        vel = max(abs(x) for x in self.ugv_vel_range) + self.alpha_max * T * K
        extent = max(abs(x) for x in (*self.ugv_pos_range, *self.uav_pos_range))
        pos = 2.0 * (extent + K * T * max(vel, self.V) * math.sqrt(2.0))
        return float(pos), float(vel), float(K)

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


def ugv_slots(config: ReconConfig) -> int:
    """S, the neighbour slots per UGV: the largest degree of a graph fixed by the
    configuration, N - 1 for ``graph="knearest"`` (whose degrees depend on the draw)."""
    if config.graph in ("knearest", "complete"):
        return config.n_ugv - 1
    if config.graph == "ring":
        return min(2, config.n_ugv - 1)  # N = 2: the single edge
    return int(config.static_adjacency().sum(axis=1).max(initial=0))
