"""Randomized conditions per episode for training: a distribution over the
actuation latency, packet loss, Gilbert-Elliott bursts, jamming, UGV failure (with or without
forgetting), UAV loss and the UGV graph, drawn from a seed like every other draw.

:class:`ConditionDistribution` is frozen and validated at construction;
``dist.draw(seed, base_config)`` is a pure function of the seed (an int or a
``numpy.random.SeedSequence``) and returns ``base_config`` with the drawn fields replaced
(``draw_conditions``: all but the graph; ``draw_graph``: the graph alone).
Eighteen uniforms are drawn in a fixed order whatever the distribution's settings
(:data:`DRAWS`), so a field's draw never depends on the other fields' probabilities (the
last two, the team sizes, were appended: the first sixteen, and so every draw of a
distribution without sizes, are what they were).

**Per environment and episode** (:class:`EnvConditions`, given to
:class:`recon_env.task.team.BatchedTeam` as ``conditions=``): at every reset of environment b of a
batch, auto-resets included, the conditions of its episode e (its e-th reset) are drawn from
:func:`env_episode_seed` ``(s, batch, b, e) = SeedSequence(s, spawn_key=(CONDITIONS_STREAM,
*batch, b, e))`` and written into its row of the per-environment packed configuration
(:attr:`recon_env.sim.core.ReconCore.env_prm` / ``env_ip``, read by the step kernels): the
latency, the loss, the bursts, the jamming, the failures and the UAV loss
(:data:`CONDITION_FIELDS`) vary inside one batch. Environment b is the same as
a batch of one in its drawn configuration with the same generator, bit for bit, and for
every thread count (tested). The commands in flight are sized by the largest latency of the
distribution (:attr:`EnvConditions.max_latency`; an environment of latency L uses the first L
columns, ``World.uav_latency`` gives L).

What cannot vary inside one batch varies across batches: the graph (its slot tables and the
observation widths are the batch's) and the shapes (n_ugv, n_uav). ``training.marl`` draws
the graph of a batch with :meth:`ConditionDistribution.draw_graph` from
:func:`episode_seed` ``(s, seed_offset, r) = SeedSequence(s, spawn_key=(CONDITIONS_STREAM,
seed_offset, r))`` and rebuilds the batch with the next draw r + 1 when all its episodes end
together (with one graph the batch is never rebuilt). :func:`episode_seed` with ``dist.draw``
is also the whole draw of one batch per episode (every environment sharing it).

**Team sizes** (``n_ugv``, ``n_uav`` ranges) are drawn per batch with the graph, by
:meth:`ConditionDistribution.draw_graph` (a batch with sizes to draw is rebuilt at each
round like one with several graphs). Not per environment with padding: the TDMA schedule
s(k) = k mod N, the slot tables (N, S) and the UAV centroid over N are the dynamics
themselves, so an environment padded to N_max with idle UGVs is not the smaller team (its
broadcasts would come every N_max steps instead of every N); padding would need the step
kernels to skip the phantom slots, and every environment would pay the N_max cost at least:
measured by ``benchmarks/size_padding.py`` (the closed loop with the set observation, B =
64, N in 4..16 and M in 2..8), a step of the largest team (16, 8) takes 1.28 times the mean
over the drawn sizes (4.61 ms against 3.60 ms on the 2-core development machine). The
size-invariant observation (:mod:`recon_env.task.set_observations`) gives one width for every
drawn team, so a policy trains across batches of different sizes.

A policy trained across latencies needs an observation of one width for all of them: the
delay-aware observations of :mod:`recon_env.task.body_frame` (a fixed window of 5 commands in
flight). The UGV observation's width depends on the graph (its neighbour slots), so a UGV
learner trains on one graph (``graphs=("complete",)``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from operator import attrgetter
from typing import Any

import numpy as np

from recon_env.sim.config import (
    GRAPHS,
    MAX_ACTUATION_LATENCY,
    MAX_UAV,
    MAX_UGV,
    ReconConfig,
    uav_radii,
    ugv_pos_range_for,
)

CONDITIONS_STREAM = 0x434F4E44  # "COND": spawn key of the conditions' streams
#: The fields of a configuration that may differ between the environments of one batch: the
#: actuation latency and the fault models of docs/faults.md, packed per environment
#: (:attr:`recon_env.sim.core.ReconCore.env_prm`, ``env_ip``) and read by the step kernels only.
CONDITION_FIELDS = (
    "actuation_latency", "packet_loss", "burst_p_enter", "burst_p_exit", "burst_loss",
    "jammed_ugv", "ugv_failure", "ugv_failure_step", "forget_after", "uav_lost", "uav_lost_step",
)  # fmt: skip
_MODEL_FIELDS = tuple(
    f.name for f in dataclasses.fields(ReconConfig) if f.init and f.name not in CONDITION_FIELDS
)
_model_key = attrgetter(*_MODEL_FIELDS)  # the fields shared by a batch, in one C call
#: The uniforms of one draw, in order (one each, drawn whatever the settings).
DRAWS = (
    "latency", "packet_loss", "burst", "burst_loss", "burst_p_enter", "burst_p_exit",
    "jammed", "jammed_ugv", "ugv_failure", "ugv_failure_index", "forget", "forget_after",
    "uav_lost", "uav_lost_index", "graph", "spare", "n_ugv", "n_uav",
)  # fmt: skip
#: the fields of a configuration that a size draw sets (:attr:`ConditionDistribution.n_ugv`,
#: ``n_uav``): per batch, like the graph
SIZE_FIELDS = ("n_ugv", "ugv_pos_range", "n_uav", "d")


def _fail(name: str, reason: str) -> None:
    raise ValueError(f"ConditionDistribution.{name}: {reason}")


def _probability(name: str, p: Any) -> float:
    if isinstance(p, bool) or not isinstance(p, int | float | np.integer | np.floating):
        _fail(name, f"must be a probability in [0, 1], got {p!r}")
    v = float(p)
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        _fail(name, f"must be a probability in [0, 1], got {p!r}")
    return v


def _weights(name: str, w: Any, n: int) -> tuple[float, ...]:
    """``n`` relative weights: real numbers (not booleans, not strings), finite, >= 0, not
    all 0; any scale (they are divided by their largest before use, :func:`_cdf`)."""
    if isinstance(w, str | bytes) or not isinstance(w, tuple | list | np.ndarray):
        _fail(name, f"must be a sequence of {n} numbers (one per graph), got {w!r}")
    w = tuple(w)
    if len(w) != n:
        _fail(name, f"needs {n} weights (one per graph), got {len(w)}: {w!r}")
    for x in w:
        if isinstance(x, bool | np.bool_) or not isinstance(
            x, int | float | np.integer | np.floating
        ):
            _fail(name, f"must hold numbers (not booleans, strings or sequences), got {x!r}")
    v = tuple(float(x) for x in w)
    if not all(math.isfinite(x) and x >= 0.0 for x in v):
        _fail(name, f"must be finite and >= 0, got {w!r}")
    if max(v) <= 0.0:
        _fail(name, f"must not be all 0, got {w!r}")
    return v


def _cdf(weights: tuple[float, ...]) -> np.ndarray:
    """Cumulative probabilities of relative ``weights`` (validated by :func:`_weights`),
    divided by their largest first so that no sum overflows (``(1e308,) * 3`` is uniform)."""
    w = np.asarray(weights, dtype=np.float64)
    w = w / w.max()
    return np.cumsum(w) / w.sum()


def _range(name: str, r: Any, lo: float, hi: float, integer: bool = False) -> tuple:
    try:
        a, b = r
    except (TypeError, ValueError):
        _fail(name, f"must be a (low, high) pair, got {r!r}")
    kind = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    if any(isinstance(x, bool) or not isinstance(x, kind) for x in (a, b)):
        _fail(name, f"must be a (low, high) pair of {'ints' if integer else 'numbers'}, got {r!r}")
    a, b = (int(a), int(b)) if integer else (float(a), float(b))
    if not (math.isfinite(a) and math.isfinite(b) and lo <= a <= b <= hi):
        _fail(name, f"must satisfy {lo} <= low <= high <= {hi}, got {r!r}")
    return (a, b)


@dataclass(frozen=True)
class ConditionDistribution:
    """Conditions drawn per episode (see the module doc). All draws are independent.

    latency: the ``actuation_latency`` values, drawn uniformly (0..64 steps each).
    packet_loss: (low, high) of the F1 loss probability, uniform.
    p_burst: probability of Gilbert-Elliott bursts (F2), with ``burst_loss``,
        ``burst_p_enter`` and ``burst_p_exit`` uniform in their (low, high) ranges
        (``burst_p_exit`` > 0); without bursts the channel stays good.
    p_jammed: probability that one UGV's slot is jammed (F3), the UGV uniform.
    p_ugv_failure: probability that one UGV fails (F4) at a step drawn at reset, the UGV
        uniform; p_forget: probability, given a failure, of ``forget_after`` (F5) uniform in
        the int range ``forget_after``.
    p_uav_lost: probability that one UAV is lost (F6) at a step drawn at reset, uniform.
    n_ugv, n_uav: None (the configuration's team), or an int range (low, high), inclusive,
        of the number of UGVs (2..1e6) and UAVs (0..1e4), drawn uniformly per batch with the
        graph (:meth:`sizes`, :meth:`draw_graph`): N with the size-aware initial square,
        M with the size-aware radii (docs/model.md); the drawn indices of the faults are
        bounded by the drawn team.
    graphs: the UGV graphs (``complete``, ``ring``, ``knearest``), drawn with
        ``graph_weights`` (None: uniformly): one relative weight per graph, real numbers
        (booleans and strings are refused), finite, >= 0 and not all 0, of any scale (they
        are divided by their largest, so ``(1e308,) * 3`` is uniform).
    """

    latency: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
    packet_loss: tuple[float, float] = (0.0, 0.5)
    p_burst: float = 0.25
    burst_loss: tuple[float, float] = (0.5, 0.95)
    burst_p_enter: tuple[float, float] = (0.005, 0.02)
    burst_p_exit: tuple[float, float] = (0.05, 0.2)
    p_jammed: float = 0.15
    p_ugv_failure: float = 0.15
    p_forget: float = 0.5
    forget_after: tuple[int, int] = (20, 100)
    p_uav_lost: float = 0.1
    graphs: tuple[str, ...] = ("complete", "ring", "knearest")
    graph_weights: tuple[float, ...] | None = None
    n_ugv: tuple[int, int] | None = None
    n_uav: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        lat = self.latency
        if isinstance(lat, int | np.integer) and not isinstance(lat, bool):
            lat = (lat,)
        try:
            lat = tuple(lat)
        except TypeError:
            _fail("latency", f"must be a sequence of steps, got {self.latency!r}")
        if not lat:
            _fail("latency", "must hold at least one value")
        for v in lat:
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                _fail("latency", f"must hold ints, got {v!r}")
            if not 0 <= v <= MAX_ACTUATION_LATENCY:
                _fail("latency", f"values must be 0..{MAX_ACTUATION_LATENCY} steps, got {v}")
        set_(self, "latency", tuple(int(v) for v in lat))
        set_(self, "packet_loss", _range("packet_loss", self.packet_loss, 0.0, 1.0))
        set_(self, "burst_loss", _range("burst_loss", self.burst_loss, 0.0, 1.0))
        set_(self, "burst_p_enter", _range("burst_p_enter", self.burst_p_enter, 0.0, 1.0))
        set_(self, "burst_p_exit", _range("burst_p_exit", self.burst_p_exit, 0.0, 1.0))
        if self.burst_p_exit[0] <= 0.0:
            _fail("burst_p_exit", "low must be > 0 (a bad channel that never leaves)")
        for name in ("p_burst", "p_jammed", "p_ugv_failure", "p_forget", "p_uav_lost"):
            set_(self, name, _probability(name, getattr(self, name)))
        set_(self, "forget_after", _range("forget_after", self.forget_after, 1, 10**12, True))
        graphs = (self.graphs,) if isinstance(self.graphs, str) else tuple(self.graphs)
        if not graphs:
            _fail("graphs", "must hold at least one graph")
        for g in graphs:
            if g not in GRAPHS or g == "matrix":
                _fail("graphs", f"unknown graph {g!r}; choose from complete, ring, knearest")
        set_(self, "graphs", graphs)
        if self.graph_weights is not None:
            set_(self, "graph_weights", _weights("graph_weights", self.graph_weights, len(graphs)))
        if self.n_ugv is not None:
            set_(self, "n_ugv", _range("n_ugv", self.n_ugv, 2, MAX_UGV, True))
        if self.n_uav is not None:
            set_(self, "n_uav", _range("n_uav", self.n_uav, 0, MAX_UAV, True))

    @property
    def draws_sizes(self) -> bool:
        """Whether the team sizes are drawn (``n_ugv`` or ``n_uav`` set)."""
        return self.n_ugv is not None or self.n_uav is not None

    def sizes(self, seed: int | np.random.SeedSequence, config: ReconConfig) -> dict:
        """The size fields (:data:`SIZE_FIELDS`) drawn from ``seed`` over ``config`` ({} when
        no size is drawn): N uniform in the int range ``n_ugv`` with the size-aware square
        :func:`recon_env.sim.config.ugv_pos_range_for` scaled from ``config``'s square and team
        (kept when N is not above ``config.n_ugv``), M uniform in ``n_uav`` with the radii
        :func:`recon_env.sim.config.uav_radii`."""
        if not self.draws_sizes:
            return {}
        u = self._uniforms(seed)
        out: dict[str, Any] = {}
        if self.n_ugv is not None:
            lo, hi = self.n_ugv
            n = lo + _pick(u["n_ugv"], hi - lo + 1)
            out["n_ugv"] = n
            out["ugv_pos_range"] = ugv_pos_range_for(
                n, config.ugv_min_separation, config.ugv_pos_range, config.n_ugv
            )
        if self.n_uav is not None:
            lo, hi = self.n_uav
            m = lo + _pick(u["n_uav"], hi - lo + 1)
            out["n_uav"], out["d"] = m, uav_radii(m)
        return out

    def _uniforms(self, seed: int | np.random.SeedSequence) -> dict[str, float]:
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        return dict(zip(DRAWS, np.random.default_rng(ss).random(len(DRAWS)), strict=True))

    # ------------------------------------------------------------------ drawing
    def overrides(self, seed: int | np.random.SeedSequence, config: ReconConfig) -> dict:
        """The :class:`ReconConfig` fields drawn from ``seed`` for ``config`` (its N and M
        bound the drawn indices)."""
        u = self._uniforms(seed)
        N, M = config.n_ugv, config.n_uav
        pick = _pick
        between = lambda x, r: r[0] + x * (r[1] - r[0])  # noqa: E731
        out: dict[str, Any] = {
            "actuation_latency": self.latency[pick(u["latency"], len(self.latency))],
            "packet_loss": between(u["packet_loss"], self.packet_loss),
            "burst_p_enter": 0.0, "burst_p_exit": 1.0, "burst_loss": 1.0,
            "jammed_ugv": None, "ugv_failure": None, "ugv_failure_step": None,
            "forget_after": None, "uav_lost": None, "uav_lost_step": None,
        }  # fmt: skip
        if u["burst"] < self.p_burst:
            out["burst_loss"] = between(u["burst_loss"], self.burst_loss)
            out["burst_p_enter"] = between(u["burst_p_enter"], self.burst_p_enter)
            out["burst_p_exit"] = between(u["burst_p_exit"], self.burst_p_exit)
        if N > 0 and u["jammed"] < self.p_jammed:
            out["jammed_ugv"] = pick(u["jammed_ugv"], N)
        if N > 0 and u["ugv_failure"] < self.p_ugv_failure:
            out["ugv_failure"] = pick(u["ugv_failure_index"], N)
            if u["forget"] < self.p_forget:
                lo, hi = self.forget_after
                out["forget_after"] = lo + pick(u["forget_after"], hi - lo + 1)
        if M > 0 and u["uav_lost"] < self.p_uav_lost:
            out["uav_lost"] = pick(u["uav_lost_index"], M)
        cum = _cdf(self.graph_weights or (1.0,) * len(self.graphs))
        out["graph"] = self.graphs[min(int(np.searchsorted(cum, u["graph"], side="right")),
                                       len(self.graphs) - 1)]  # fmt: skip
        if out["graph"] == "knearest" and N < 2:
            out["graph"] = config.graph
        return out

    def draw(self, seed: int | np.random.SeedSequence, config: ReconConfig) -> ReconConfig:
        """``config`` with the conditions drawn from ``seed`` (a pure function of the seed):
        the sizes first (:meth:`sizes`), then the rest over the drawn team."""
        config = self._sized(seed, config)
        return config.replace(**self._graph_fields(self.overrides(seed, config), config))

    def _sized(self, seed: int | np.random.SeedSequence, config: ReconConfig) -> ReconConfig:
        sizes = self.sizes(seed, config)
        if not sizes:
            return config
        try:
            return config.replace(**sizes)
        except ValueError as exc:
            raise ValueError(
                f"ConditionDistribution: the drawn team (N = {sizes.get('n_ugv', config.n_ugv)}"
                f", M = {sizes.get('n_uav', config.n_uav)}) is not a valid configuration: {exc}"
            ) from None

    def draw_conditions(
        self, seed: int | np.random.SeedSequence, config: ReconConfig
    ) -> ReconConfig:
        """``config`` with everything but the graph drawn from ``seed`` (the fields that may
        vary between the environments of a batch, :data:`CONDITION_FIELDS`):
        :meth:`draw`'s values, ``config``'s graph."""
        over = self.overrides(seed, config)
        del over["graph"]
        return config.replace(**over)

    def draw_graph(self, seed: int | np.random.SeedSequence, config: ReconConfig) -> ReconConfig:
        """``config`` with what one batch shares drawn from ``seed`` (:meth:`draw`'s): the
        team sizes when they are drawn (:meth:`sizes`) and the graph; the rest kept."""
        config = self._sized(seed, config)
        over = self.overrides(seed, config)
        return config.replace(**self._graph_fields({"graph": over["graph"]}, config))

    @staticmethod
    def _graph_fields(over: dict, config: ReconConfig) -> dict:
        if over["graph"] == "knearest":
            over["knn_k"] = min(config.knn_k, config.n_ugv - 1)
        return over


def _pick(x: float, n: int) -> int:
    """A uniform index in 0..n-1 from x in U[0, 1)."""
    return min(int(x * n), n - 1)


def episode_seed(seed: int, batch: int = 0, episode: int = 0) -> np.random.SeedSequence:
    """The seed of the conditions of episode ``episode`` of batch ``batch`` of a run seeded
    ``seed``: ``SeedSequence(seed, spawn_key=(CONDITIONS_STREAM, batch, episode))``."""
    return np.random.SeedSequence(
        int(seed), spawn_key=(CONDITIONS_STREAM, int(batch), int(episode))
    )


def env_episode_seed(
    seed: int, batch: int | tuple[int, ...], env: int, episode: int
) -> np.random.SeedSequence:
    """The seed of the conditions of episode ``episode`` of environment ``env`` of batch
    ``batch`` (an int or a tuple of ints) of a run seeded ``seed``:
    ``SeedSequence(seed, spawn_key=(CONDITIONS_STREAM, *batch, env, episode))``."""
    key = (batch,) if isinstance(batch, int | np.integer) else tuple(batch)
    return np.random.SeedSequence(
        int(seed), spawn_key=(CONDITIONS_STREAM, *map(int, key), int(env), int(episode))
    )


@dataclass(frozen=True)
class EnvConditions:
    """Conditions drawn per environment and episode inside one batch (see the module doc):
    :class:`recon_env.task.team.BatchedTeam` ``(config, B, conditions=EnvConditions(dist, seed,
    batch))`` draws episode e of environment b from ``env_episode_seed(seed, batch, b, e)``
    at each of its resets, over ``config`` (whose graph the batch keeps).

    distribution: a :class:`ConditionDistribution` (or a dict of its fields).
    seed: the run's seed (an int >= 0). batch: an int or a tuple of ints >= 0 naming the
        batch in the run (two batches of a run with the same key draw the same conditions).
    """

    distribution: ConditionDistribution
    seed: int = 0
    batch: int | tuple[int, ...] = 0

    def __post_init__(self) -> None:
        dist = as_distribution(self.distribution)
        if dist is None:
            raise TypeError("EnvConditions.distribution: a ConditionDistribution, got None")
        object.__setattr__(self, "distribution", dist)
        seed = self.seed
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"EnvConditions.seed: must be an int >= 0, got {seed!r}")
        object.__setattr__(self, "seed", int(seed))
        key = (self.batch,) if isinstance(self.batch, int | np.integer) else self.batch
        try:
            key = tuple(key)
        except TypeError:
            key = (None,)
        if not key or any(
            isinstance(x, bool) or not isinstance(x, int | np.integer) or x < 0 for x in key
        ):
            raise ValueError(
                f"EnvConditions.batch: an int or a tuple of ints >= 0, got {self.batch!r}"
            )
        object.__setattr__(self, "batch", int(key[0]) if len(key) == 1 else tuple(map(int, key)))

    @property
    def max_latency(self) -> int:
        """The largest actuation latency drawn (the width of the commands in flight)."""
        return max(self.distribution.latency)

    def seed_of(self, env: int, episode: int) -> np.random.SeedSequence:
        """:func:`env_episode_seed` of episode ``episode`` of environment ``env``."""
        return env_episode_seed(self.seed, self.batch, env, episode)

    def draw(self, env: int, episode: int, config: ReconConfig) -> ReconConfig:
        """The configuration of episode ``episode`` of environment ``env``: ``config`` with
        the conditions drawn (:meth:`ConditionDistribution.draw_conditions`)."""
        return self.distribution.draw_conditions(self.seed_of(env, episode), config)


def check_env_config(
    base: ReconConfig, cfg: ReconConfig, max_latency: int, what: str = "config"
) -> None:
    """ValueError unless ``cfg`` is ``base`` with other :data:`CONDITION_FIELDS` only (what
    may vary inside one batch) and a latency of at most ``max_latency``."""
    if not isinstance(cfg, ReconConfig):
        raise TypeError(f"{what} must be a ReconConfig, got {type(cfg).__name__}")
    if cfg is base or _model_key(cfg) == _model_key(base):
        if cfg.actuation_latency <= max_latency:
            return
        raise ValueError(
            f"{what}.actuation_latency: {cfg.actuation_latency} is above the batch's "
            f"max_latency {max_latency}"
        )
    for name in _MODEL_FIELDS:
        if getattr(cfg, name) != getattr(base, name):
            raise ValueError(
                f"{what}.{name}: {getattr(cfg, name)!r} differs from the batch's "
                f"{getattr(base, name)!r}; only {', '.join(CONDITION_FIELDS)} may vary between "
                "the environments of a batch"
            )


def as_distribution(value: Any) -> ConditionDistribution | None:
    """None, a :class:`ConditionDistribution`, or a dict of its fields (JSON configs)."""
    if value is None or isinstance(value, ConditionDistribution):
        return value
    if isinstance(value, dict):
        try:
            return ConditionDistribution(**value)
        except TypeError as exc:
            raise ValueError(f"ConditionDistribution: {exc}") from None
    raise TypeError(f"conditions must be None, a ConditionDistribution or a dict, got {value!r}")


__all__ = [
    "CONDITIONS_STREAM",
    "CONDITION_FIELDS",
    "DRAWS",
    "SIZE_FIELDS",
    "ConditionDistribution",
    "EnvConditions",
    "as_distribution",
    "check_env_config",
    "env_episode_seed",
    "episode_seed",
]
