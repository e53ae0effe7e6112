"""Randomized conditions per episode for training (issue 13, item 1): a distribution over the
actuation latency, packet loss, Gilbert-Elliott bursts, jamming, UGV failure (with or without
forgetting), UAV loss and the UGV graph, drawn from a seed like every other draw.

:class:`ConditionDistribution` is frozen and validated at construction;
``dist.draw(seed, base_config)`` is a pure function of the seed (an int or a
``numpy.random.SeedSequence``) and returns ``base_config`` with the drawn fields replaced.
Sixteen uniforms are drawn in a fixed order whatever the distribution's settings
(:data:`DRAWS`), so a field's draw never depends on the other fields' probabilities.
:func:`episode_seed` is the seed of the conditions of episode e of batch b of a training run
seeded s: ``SeedSequence(s, spawn_key=(CONDITIONS_STREAM, b, e))``.

Limitation: the conditions are drawn **per batch**: the B environments of one
:class:`recon_env.team.BatchedTeam` share one configuration (the kernels take one packed
configuration per batch), and a batch is rebuilt with the next draw at an episode boundary
(``training.marl``'s ``conditions``). What varies inside a batch is what already did: the
initial states, the fault keys, the failure and loss steps. Environment b of a batch is the
same as its seed alone in the drawn configuration, bit for bit (tested). Per-environment
conditions inside one batch would need per-environment packed parameters in the kernels
(``prm``/``ip`` with a leading axis G = 1 or B, like the graph arrays).

A policy trained across latencies needs an observation of one width for all of them: the
delay-aware observations of :mod:`recon_env.body_frame` (a fixed window of 5 commands in
flight). The UGV observation's width depends on the graph (its neighbour slots), so a UGV
learner trains on one graph (``graphs=("complete",)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from recon_env.config import GRAPHS, MAX_ACTUATION_LATENCY, ReconConfig

CONDITIONS_STREAM = 0x434F4E44  # "COND": spawn key of the conditions' streams
#: The uniforms of one draw, in order (one each, drawn whatever the settings).
DRAWS = (
    "latency", "packet_loss", "burst", "burst_loss", "burst_p_enter", "burst_p_exit",
    "jammed", "jammed_ugv", "ugv_failure", "ugv_failure_index", "forget", "forget_after",
    "uav_lost", "uav_lost_index", "graph", "spare",
)  # fmt: skip


def _fail(name: str, reason: str) -> None:
    raise ValueError(f"ConditionDistribution.{name}: {reason}")


def _probability(name: str, p: Any) -> float:
    if isinstance(p, bool) or not isinstance(p, int | float | np.integer | np.floating):
        _fail(name, f"must be a probability in [0, 1], got {p!r}")
    v = float(p)
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        _fail(name, f"must be a probability in [0, 1], got {p!r}")
    return v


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
    graphs: the UGV graphs (``complete``, ``ring``, ``knearest``), drawn with
        ``graph_weights`` (None: uniformly).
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
            w = tuple(float(x) for x in self.graph_weights)
            if len(w) != len(graphs):
                _fail("graph_weights", f"needs {len(graphs)} weights (one per graph), got {w}")
            if not all(math.isfinite(x) and x >= 0 for x in w) or sum(w) <= 0:
                _fail("graph_weights", f"must be finite, >= 0 and not all 0, got {w}")
            set_(self, "graph_weights", w)

    # ------------------------------------------------------------------ drawing
    def overrides(self, seed: int | np.random.SeedSequence, config: ReconConfig) -> dict:
        """The :class:`ReconConfig` fields drawn from ``seed`` for ``config`` (its N and M
        bound the drawn indices)."""
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        u = dict(zip(DRAWS, np.random.default_rng(ss).random(len(DRAWS)), strict=True))
        N, M = config.n_ugv, config.n_uav
        pick = lambda x, n: min(int(x * n), n - 1)  # noqa: E731 - uniform index from U[0, 1)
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
        w = self.graph_weights or (1.0,) * len(self.graphs)
        cum = np.cumsum(w) / sum(w)
        out["graph"] = self.graphs[min(int(np.searchsorted(cum, u["graph"], side="right")),
                                       len(self.graphs) - 1)]  # fmt: skip
        if out["graph"] == "knearest" and N < 2:
            out["graph"] = config.graph
        return out

    def draw(self, seed: int | np.random.SeedSequence, config: ReconConfig) -> ReconConfig:
        """``config`` with the conditions drawn from ``seed`` (a pure function of the seed)."""
        over = self.overrides(seed, config)
        if over["graph"] == "knearest":
            over["knn_k"] = min(config.knn_k, config.n_ugv - 1)
        return config.replace(**over)


def episode_seed(seed: int, batch: int = 0, episode: int = 0) -> np.random.SeedSequence:
    """The seed of the conditions of episode ``episode`` of batch ``batch`` of a run seeded
    ``seed``: ``SeedSequence(seed, spawn_key=(CONDITIONS_STREAM, batch, episode))``."""
    return np.random.SeedSequence(
        int(seed), spawn_key=(CONDITIONS_STREAM, int(batch), int(episode))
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
    "DRAWS",
    "ConditionDistribution",
    "as_distribution",
    "episode_seed",
]
