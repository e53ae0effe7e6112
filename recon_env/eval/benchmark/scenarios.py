"""The scenario registry: named configuration variants of the paper preset.

``SCENARIOS[name].config(**overrides)`` builds the scenario's
:class:`~recon_env.sim.config.ReconConfig`; :func:`register_scenario` adds one. The fault scenarios
of docs/faults.md are listed in :data:`FAULT_SCENARIOS`.

The held-out grid (:data:`HELDOUT_GRID`, data in :data:`HELDOUT_AXES`): actuation latency 1-5
combined with one fault each (packet loss, Gilbert-Elliott bursts, a jammed slot, a UGV
failure, with parameters none of the other scenarios uses) on each of the three UGV graphs,
60 scenarios flagged ``held_out``: no training configuration, no evaluation during training
and no choice of the shipped seed reads them (the robust recipes' randomized training
conditions, :class:`recon_env.sim.conditions.ConditionDistribution`, span similar ranges; these
exact conditions are never drawn by name). ``--scenarios heldout`` runs them all
(:data:`SUITES`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from recon_env.eval.benchmark.errors import BenchmarkError
from recon_env.sim.config import ReconConfig


@dataclass(frozen=True)
class Scenario:
    """A named configuration variant: ``make(**overrides)`` builds its ReconConfig."""

    name: str
    description: str
    make: Callable[..., ReconConfig]
    held_out: bool = False  # in the held-out grid: never used in training or selection

    def config(self, **overrides: Any) -> ReconConfig:
        return self.make(**overrides)


SCENARIOS: dict[str, Scenario] = {}
#: Named lists of scenarios that ``--scenarios`` expands (filled below).
SUITES: dict[str, tuple[str, ...]] = {}


def register_scenario(
    name: str,
    description: str,
    overrides: Mapping[str, Any] | Callable[..., ReconConfig],
    *,
    held_out: bool = False,
) -> Scenario:
    """Add a scenario: ``overrides`` of the paper preset, or a factory ``(**overrides) ->
    ReconConfig``. Returns it; a name already registered is replaced (a suite's name,
    :data:`SUITES`, is refused). ``held_out``: never used in training or selection."""
    if name in SUITES:
        raise BenchmarkError(f"scenario name {name!r} is a suite's ({sorted(SUITES)})")
    if callable(overrides):
        make = overrides
    else:
        fixed = dict(overrides)

        def make(**extra: Any) -> ReconConfig:
            return ReconConfig.paper(**{**fixed, **extra})

    SCENARIOS[name] = Scenario(name, description, make, held_out)
    return SCENARIOS[name]


def _large_overrides() -> dict[str, Any]:
    d = tuple(float(x) for x in np.round(np.linspace(0.25, 1.6, 8), 4))
    V = ReconConfig().V
    # omega_max >= V / min(d) (the smallest orbit must be feasible), with the paper's margin.
    omega_max = max(ReconConfig().omega_max, 1.46 * V / min(d))
    return {"n_ugv": 20, "d": d, "omega_max": omega_max}


# The Gilbert-Elliott parameters of the "burst" scenario (F2).
_BURST = {"packet_loss": 0.05, "burst_p_enter": 0.01, "burst_p_exit": 0.1, "burst_loss": 0.9}

for _name, _description, _overrides in (
    ("paper", "the paper preset (docs/model.md)", {}),
    ("ring", "ring UGV graph (i ~ i+-1)", {"graph": "ring"}),
    (
        "knearest",
        "3-nearest-neighbour UGV graph, built at reset",
        {"graph": "knearest", "knn_k": 3},
    ),
    ("no-compensation", "M3 delay compensation off", {"delay_compensation": False}),
    ("current-own-state", 'own_state="current"', {"own_state": "current"}),
    ("latency", "actuation latency of one step", {"actuation_latency": 1}),
    ("latency-2", "actuation latency of two steps", {"actuation_latency": 2}),
    ("latency-5", "actuation latency of five steps", {"actuation_latency": 5}),
    ("distance-trigger", "literal distance avoidance trigger", {"avoidance_trigger": "distance"}),
    ("large", "N = 20 UGVs, M = 8 UAVs, d = 0.25..1.6 m", _large_overrides()),
    # fault scenarios (docs/faults.md)
    ("loss-10", "10 % packet loss (F1)", {"packet_loss": 0.1}),
    ("loss-30", "30 % packet loss (F1)", {"packet_loss": 0.3}),
    ("loss-50", "50 % packet loss (F1)", {"packet_loss": 0.5}),
    (
        "burst",
        "Gilbert-Elliott bursts: 5 % loss good, 90 % bad, enter 0.01, exit 0.1 (F2)",
        _BURST,
    ),
    ("jammed", "the slot of UGV 2 jammed (F3)", {"jammed_ugv": 2}),
    ("ugv-failure", "UGV 3 fails at a random step (F4)", {"ugv_failure": 3}),
    (
        "ugv-failure-forget",
        "UGV 3 fails at a random step, entries forgotten after 50 steps (F4, F5)",
        {"ugv_failure": 3, "forget_after": 50},
    ),
    ("uav-lost", "UAV 1 is lost at a random step (F6)", {"uav_lost": 1}),
    # combinations: latency with the faults
    (
        "latency-2-loss-30-ring",
        "actuation latency of two steps, 30 % packet loss (F1), ring UGV graph",
        {"actuation_latency": 2, "packet_loss": 0.3, "graph": "ring"},
    ),
    (
        "latency-5-burst",
        "actuation latency of five steps, the Gilbert-Elliott bursts of 'burst' (F2)",
        {"actuation_latency": 5, **_BURST},
    ),
):
    register_scenario(_name, _description, _overrides)

#: The fault scenarios of docs/faults.md.
FAULT_SCENARIOS = (
    "loss-10", "loss-30", "loss-50", "burst", "jammed", "ugv-failure", "ugv-failure-forget",
    "uav-lost",
)  # fmt: skip
#: The actuation-latency scenarios (ReconConfig.actuation_latency), alone and with faults.
LATENCY_SCENARIOS = ("latency", "latency-2", "latency-5", "latency-2-loss-30-ring",
                     "latency-5-burst")  # fmt: skip


# ---------------------------------------------------------------- the held-out grid
#: The axes of the held-out grid, as data: latencies, faults (name -> (description, overrides
#: of the paper preset)) and UGV graphs (name -> overrides).
HELDOUT_AXES: dict[str, Any] = {
    "latency": (1, 2, 3, 4, 5),
    "faults": {
        "loss20": ("20 % packet loss (F1)", {"packet_loss": 0.2}),
        "bursts": (
            "Gilbert-Elliott bursts: 2 % loss good, 80 % bad, enter 0.02, exit 0.15 (F2)",
            {
                "packet_loss": 0.02,
                "burst_p_enter": 0.02,
                "burst_p_exit": 0.15,
                "burst_loss": 0.8,
            },
        ),
        "jam4": ("the slot of UGV 4 jammed (F3)", {"jammed_ugv": 4}),
        "fail1": ("UGV 1 fails at a random step (F4)", {"ugv_failure": 1}),
    },
    "graphs": {
        "complete": {"graph": "complete"},
        "ring": {"graph": "ring"},
        "knearest": {"graph": "knearest", "knn_k": 3},
    },
}


def _heldout_grid() -> tuple[str, ...]:
    names = []
    for lat in HELDOUT_AXES["latency"]:
        for fault, (text, fault_overrides) in HELDOUT_AXES["faults"].items():
            for graph, graph_overrides in HELDOUT_AXES["graphs"].items():
                name = f"heldout-lat{lat}-{fault}-{graph}"
                register_scenario(
                    name,
                    f"held out: actuation latency of {lat} steps, {text}, {graph} UGV graph",
                    {"actuation_latency": lat, **fault_overrides, **graph_overrides},
                    held_out=True,
                )
                names.append(name)
    return tuple(names)


#: The held-out grid's scenario names (latency x fault x graph: 5 x 4 x 3).
HELDOUT_GRID = _heldout_grid()
SUITES["heldout"] = HELDOUT_GRID
#: The registry's scenarios outside the held-out grid.
SUITES["standard"] = tuple(n for n, s in SCENARIOS.items() if not s.held_out)


def resolve_scenarios(names: str | Sequence[str]) -> list[str]:
    """Scenario names checked against :data:`SCENARIOS`, a suite's name (:data:`SUITES`)
    standing for its scenarios (raises :class:`BenchmarkError`)."""
    names = [names] if isinstance(names, str) else list(names)
    names = [m for n in names for m in (SUITES.get(n, (n,)) if isinstance(n, str) else (n,))]
    if not names:
        raise BenchmarkError("no scenarios given")
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise BenchmarkError(f"unknown scenario(s) {unknown}; known: {sorted(SCENARIOS)}")
    if len(set(names)) != len(names):
        raise BenchmarkError(f"repeated scenario in {names}")
    return names
