"""Configuration of the reconnaissance team: every parameter and option of docs/model.md.

`ReconConfig` is a frozen dataclass; its defaults are the paper preset (docs/model.md), so
``ReconConfig()`` and ``ReconConfig.paper()`` are the same configuration. Invalid values are
rejected at construction with a :class:`ValueError` that names the field and the reason (the
checks: :mod:`recon_env.sim.validate`; the analyses of drawable initial conditions and of loop
stability behind the last of them: :mod:`recon_env.sim.feasibility`).
Derived overrides go through :func:`dataclasses.replace` or :meth:`ReconConfig.replace` (which
also rejects unknown field names).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from recon_env.sim import graph as _graph
from recon_env.sim import validate as _validate

# The limits and options of the fields live in recon_env.sim.validate (the one place a
# configuration is checked) and are named here too, where readers of the configuration look
# for them; the analyses behind the last checks (drawable initial conditions, connectivity,
# loop stability) are recon_env.sim.feasibility's alone.
from recon_env.sim.validate import (
    AVOIDANCE_TRIGGERS,
    FLOAT_LIMIT,
    GRAPHS,
    MAX_ACTUATION_LATENCY,
    MAX_EXPECTED_DRAWS,
    MAX_STEPS,
    MAX_UAV,
    MAX_UGV,
    PAPER_D,
    PAPER_D_SPACING,
    PAPER_N_UGV,
    PAPER_UGV_POS_RANGE,
    STATE_LIMIT,
    T_MIN,
    UGV_DRAW_FLOOR,
    uav_radii,
    ugv_pos_range_for,
)

__all__ = [
    "AVOIDANCE_TRIGGERS",
    "FLOAT_LIMIT",
    "GRAPHS",
    "MAX_ACTUATION_LATENCY",
    "MAX_EXPECTED_DRAWS",
    "MAX_STEPS",
    "MAX_UAV",
    "MAX_UGV",
    "PAPER_D",
    "PAPER_D_SPACING",
    "PAPER_N_UGV",
    "PAPER_UGV_POS_RANGE",
    "STATE_LIMIT",
    "T_MIN",
    "UGV_DRAW_FLOOR",
    "ReconConfig",
    "uav_radii",
    "ugv_pos_range_for",
    "ugv_slots",
]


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
        see ``recon_env.sim.core``).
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
    n_uav: number M of UAVs; must equal ``len(d)`` (given for clarity and validation). Given
        with the paper's four radii left as they are, ``d`` becomes :func:`uav_radii`
        ``(n_uav)`` (the paper's spacing continued: docs/model.md, size-aware defaults).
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
        ``"uav_body_delay"`` observation hook does (recon_env.task.body_frame).
    avoidance_trigger: ``"cpa"`` (M16) or ``"distance"`` (every UAV within R_c triggers).

    Episode and initial conditions (docs/model.md, the paper preset)
    ---------------------------------------------------
    episode_steps: steps K of an episode (>= 1); states k = 0..K.
    ugv_pos_range: each coordinate of r_i(0) uniform in this interval [m]; None: the
        size-aware square :func:`ugv_pos_range_for` ``(n_ugv, ugv_min_separation)`` (the
        paper's for N <= 7, widened with N so that the separation stays drawable; the
        configuration stores the resulting pair). :meth:`for_team` uses it.
    ugv_vel_range: each coordinate of u_i(0) uniform in this interval [m/s].
    ugv_min_separation: UGV positions are redrawn while some pair is closer than this [m]
        (0 disables the redraw). A configuration whose redraw cannot succeed quickly is
        refused at construction (recon_env.sim.validate): the probability that one whole-set draw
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

    Limits (values beyond them are refused, naming the field)
    ---------------------------------------------------------
    Every real field and range end: finite, |x| <= 1e15. T >= 1e-9 s. Integers: int or
    numpy int (not bool), n_ugv <= 1e6, len(d) <= 1e4, episode_steps, forget_after and the
    fault steps <= 1e12. The worst-case bounds of ``recon_env.task.observations.bounds`` (from
    alpha_max T K and K T max(|u|, V)) must stay <= 1e30, so that observations are finite
    in float32 and no product of the simulator overflows float64. Booleans: bool or numpy
    bool only (a string such as ``"false"`` is refused, not read as True).

    Version history
    ---------------
    v0: first release (docs/model.md M1-M16, fault models F1-F6).
    v0, later: stricter validation (limits, booleans, drawable initial conditions, loop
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
    # None at construction means len(d); after __post_init__ always an int.
    n_uav: int = None  # type: ignore[assignment]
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
    ugv_pos_range: tuple[float, float] = PAPER_UGV_POS_RANGE  # None: ugv_pos_range_for(N)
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

    @classmethod
    def for_team(cls, n_ugv: int = PAPER_N_UGV, n_uav: int = 4, **overrides: Any) -> ReconConfig:
        """The paper preset for a team of ``n_ugv`` UGVs and ``n_uav`` UAVs with the
        size-aware defaults (docs/model.md): ``d = uav_radii(n_uav)`` and ``ugv_pos_range =
        ugv_pos_range_for(n_ugv, ugv_min_separation)``, unless ``overrides`` give them. The
        paper's team (7, 4) is the paper preset exactly."""
        overrides.setdefault("d", uav_radii(n_uav))
        overrides.setdefault("ugv_pos_range", None)
        return cls.paper(n_ugv=n_ugv, n_uav=n_uav, **overrides)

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
        """Checks and normalizes every field (:func:`recon_env.sim.validate.checked_fields`, the
        one place a configuration is validated); raises ``ValueError("ReconConfig.<field>:
        <reason>")``."""
        raw = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for name, value in _validate.checked_fields(raw).items():
            object.__setattr__(self, name, value)

    def state_bounds(self) -> tuple[float, float, float]:
        """Worst-case (position [m], velocity [m/s], age [steps]) bounds over an episode for
        any admissible actions (used by ``recon_env.task.observations.bounds``).

        |u| <= max|u(0)| + alpha_max T K per axis; a position moves at most K T max(|u|, V)
        from its initial range, and a difference of two positions is at most twice that.
        """
        return _validate.state_bounds(
            episode_steps=self.episode_steps,
            T=self.T,
            alpha_max=self.alpha_max,
            V=self.V,
            ugv_pos_range=self.ugv_pos_range,
            ugv_vel_range=self.ugv_vel_range,
            uav_pos_range=self.uav_pos_range,
        )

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
