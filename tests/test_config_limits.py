"""Configurations that cannot be drawn, overflow, take loose booleans, exceed the memory limit
or have an unstable loop are refused at construction, naming the field."""

import json
import math
import time

import numpy as np
import pytest

from recon_env import ReconConfig, simulate
from recon_env.sim import consensus
from recon_env.sim import graph as G
from recon_env.sim.config import FLOAT_LIMIT, MAX_EXPECTED_DRAWS, STATE_LIMIT
from recon_env.sim.core import ReconCore, sample_initial_state
from recon_env.sim.feasibility import knearest_connect_probability, separation_draw_probability
from recon_env.sim.memory import estimate_memory
from recon_env.task.observations import bounds


def refused(field, **overrides):
    """The ValueError of ReconConfig.paper(**overrides), checked to name ``field``; fast."""
    start = time.perf_counter()
    with pytest.raises(ValueError, match=rf"^ReconConfig\.{field}: ") as info:
        ReconConfig.paper(**overrides)
    assert time.perf_counter() - start < 2.0, overrides
    return str(info.value)


# ---------------------------------------------------------------------- item 3: draws
@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"n_ugv": 100}, "ugv_min_separation"),
        ({"n_ugv": 60}, "ugv_min_separation"),
        ({"graph": "knearest", "knn_k": 1, "n_ugv": 30}, "knn_k"),
    ],
)
def test_undrawable_initial_conditions_are_refused_fast(overrides, field):
    msg = refused(field, **overrides)
    assert "redraws" in msg and str(MAX_EXPECTED_DRAWS) in msg


def test_separation_estimate_errs_low_against_measured_draws():
    rng = np.random.default_rng(7)
    for n in (7, 20):
        pos = rng.uniform(-1.7, 1.7, (3000, n, 2))
        dist = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) + np.eye(n) * 9.0
        measured = np.mean(dist.min(axis=(1, 2)) >= 0.2)
        estimate = separation_draw_probability(n, 0.2, 3.4)
        # a lower estimate (so never an optimistic acceptance), within a factor 2 here
        assert 0.5 * measured <= estimate <= measured * 1.05 + 0.01, (n, estimate, measured)


def test_knearest_estimate_matches_its_definition():
    p = knearest_connect_probability(8, 1)
    rng = np.random.default_rng(3)
    pos = rng.uniform(0.0, 1.0, (4000, 8, 2))
    measured = np.mean(G.is_connected(G.knearest(pos, 1)))
    assert abs(p - measured) < 0.02
    assert knearest_connect_probability(3, 1) == 1.0  # three points: always a path


def test_accepted_configurations_draw_as_the_whole_set_redraw():
    """The sampler is unchanged: the paper preset draws the same as the whole-set redraw."""
    for cfg in (ReconConfig.paper(), ReconConfig.paper(n_ugv=20)):
        for seed in range(3):
            state = sample_initial_state(cfg, np.random.default_rng(seed))
            rng = np.random.default_rng(seed)
            while True:
                pos = rng.uniform(*cfg.ugv_pos_range, size=(cfg.n_ugv, 2))
                dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
                if (dist + np.eye(cfg.n_ugv) * 9.0).min() >= cfg.ugv_min_separation:
                    break
            np.testing.assert_array_equal(state["ugv_pos"], pos)
            np.testing.assert_array_equal(state["ugv_vel"], rng.uniform(-1, 1, (cfg.n_ugv, 2)))


# ---------------------------------------------------------------------- items 5 and 7
@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"a": 1e200, "alpha_max": 1e300}, "a"),
        ({"T": 1e300}, "T"),
        ({"T": 1e30}, "T"),
        ({"T": 1e-12}, "T"),
        ({"alpha_max": 1e39}, "alpha_max"),
        ({"omega_max": 1e39}, "omega_max"),
        ({"alpha_max": 1e15, "T": 1e6, "episode_steps": 10**10}, "alpha_max"),
        (
            {
                "V": 1e15,
                "omega_max": 1e15,
                "d": (10.0,),
                "T": 1e3,
                "alpha_max": 0.1,
                "episode_steps": 10**12,
            },
            "V",
        ),
        ({"ugv_min_separation": 1e300}, "ugv_min_separation"),
        ({"ugv_pos_range": (-1e200, 1e200)}, "ugv_pos_range"),
        ({"forget_after": 10**23}, "forget_after"),
        ({"ugv_failure": 0, "ugv_failure_step": 10**30}, "ugv_failure_step"),
        ({"uav_lost": 0, "uav_lost_step": 2**63}, "uav_lost_step"),
        ({"episode_steps": 10**30, "ugv_failure": 0}, "episode_steps"),
        ({"n_ugv": 10**30}, "n_ugv"),
        ({"jammed_ugv": 2**64}, "jammed_ugv"),
        ({"graph": "matrix", "n_ugv": 3, "adjacency": ((0, 1), (1, 0, 1), (1, 1, 0))}, "adjacency"),
        ({"graph": "matrix", "n_ugv": 2, "adjacency": (("0", "1"), ("1", "0"))}, "adjacency"),
        ({"d": tuple(np.linspace(1, 2, 10_001))}, "d"),
    ],
)
def test_overflowing_values_are_refused_naming_the_field(overrides, field):
    refused(field, **overrides)


def test_bounds_are_finite_in_float32_up_to_the_limits():
    cfg = ReconConfig.paper(alpha_max=FLOAT_LIMIT, T=1e-9, episode_steps=10**6, a=0.0)
    b = bounds(cfg)
    for value in (b.pos, b.vel, b.age):
        assert math.isfinite(value) and value <= STATE_LIMIT
        assert np.isfinite(np.float32(value)) and np.isfinite(np.float32(value) ** 2)


def test_largest_ints_fit_the_fault_draws():
    cfg = ReconConfig.paper(episode_steps=10**12, ugv_failure=0, forget_after=10**12, a=0.0)
    core = ReconCore(cfg, 2)
    core.reset([np.random.default_rng(i) for i in range(2)])
    assert np.all((core.ugv_fail_at >= 1) & (core.ugv_fail_at < 10**12))


# ---------------------------------------------------------------------- item 6: booleans
BOOL_FIELDS = ("allow_disconnected", "delay_compensation", "allow_unstable")


@pytest.mark.parametrize("field", BOOL_FIELDS)
@pytest.mark.parametrize("value", ["no", "false", "True", float("nan"), object(), 1, 0, None])
def test_boolean_fields_accept_only_booleans(field, value):
    refused(field, **{field: value})


@pytest.mark.parametrize("field", BOOL_FIELDS)
def test_numpy_booleans_are_booleans(field):
    cfg = ReconConfig.paper(**{field: np.bool_(False)})
    assert getattr(cfg, field) is False


def test_booleans_through_a_training_config_json(tmp_path):
    from training.sb3_config import TrainConfig

    path = tmp_path / "config.json"
    data = TrainConfig().to_dict()
    data["env_overrides"] = {"delay_compensation": "false"}
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"ReconConfig\.delay_compensation: must be a bool"):
        TrainConfig.from_json(path)
    data["env_overrides"] = {"delay_compensation": False}
    path.write_text(json.dumps(data))
    assert TrainConfig.from_json(path).env_config().delay_compensation is False


# ---------------------------------------------------------------------- item 9: memory
def test_memory_estimate_matches_the_allocated_tables():
    for cfg in (
        ReconConfig.paper(),
        ReconConfig.paper(graph="ring", n_ugv=9),
        ReconConfig.paper(graph="knearest", knn_k=2, packet_loss=0.1),
    ):
        core = ReconCore(cfg, 16)
        core.reset([np.random.default_rng(i) for i in range(16)])
        names = core.STATE + (core.GRAPH if cfg.graph == "knearest" else ())
        held = sum(getattr(core, name).nbytes for name in names)
        assert held <= estimate_memory(cfg, 16) <= 1.1 * held + 4096, cfg.graph


def test_large_batch_fails_before_drawing(monkeypatch):
    monkeypatch.delenv("RECON_ENV_MEMORY_LIMIT", raising=False)
    cfg = ReconConfig.paper(n_ugv=1000, ugv_min_separation=0.0, ugv_pos_range=(-20.0, 20.0))
    start = time.perf_counter()
    with pytest.raises(MemoryError, match=r"B = 2000 .* N = 1000 .* S = 999 .*GiB"):
        ReconCore(cfg, 2000)
    assert time.perf_counter() - start < 1.0


def test_memory_limit_override(monkeypatch):
    monkeypatch.setenv("RECON_ENV_MEMORY_LIMIT", "100000")
    with pytest.raises(MemoryError, match="RECON_ENV_MEMORY_LIMIT"):
        ReconCore(ReconConfig.paper(), 64)
    ReconCore(ReconConfig.paper(), 1)
    monkeypatch.setenv("RECON_ENV_MEMORY_LIMIT", "0")  # disabled
    ReconCore(ReconConfig.paper(), 64)
    monkeypatch.setenv("RECON_ENV_MEMORY_LIMIT", "lots")
    with pytest.raises(ValueError, match="RECON_ENV_MEMORY_LIMIT"):
        ReconCore(ReconConfig.paper(), 1)


def test_huge_complete_graph_is_validated_without_an_n_by_n_matrix():
    import tracemalloc

    tracemalloc.start()
    cfg = ReconConfig(n_ugv=20000, d=(), ugv_min_separation=0.0, ugv_pos_range=(-300.0, 300.0))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert cfg.n_ugv == 20000 and peak < 50 * 2**20  # an (N, N) bool would be 381 MiB


# ---------------------------------------------------------------------- item 10: stability
@pytest.mark.parametrize("T", [0.05, 0.01])
def test_unstable_step_sizes_are_refused(T):
    msg = refused("T", T=T)
    assert "unstable" in msg and "allow_unstable" in msg
    assert ReconConfig.paper(T=T, allow_unstable=True).T == T


def test_stable_configurations_are_accepted():
    from recon_env.eval.benchmark import SCENARIOS

    for scenario in SCENARIOS.values():
        scenario.make()
    for overrides in (
        {"T": 5e-3},
        {"delay_compensation": False},  # a rigid drift of the whole flock, not a relative mode
        {"graph": "ring", "n_ugv": 8, "a": 400.0, "kappa": -1.0, "delay_compensation": False},
        {"own_state": "current", "n_ugv": 20, "ugv_pos_range": (-2.9, 2.9), "d": ()},
    ):
        ReconConfig.paper(**overrides)


def relative_spread(rollout):
    pos = rollout.ugv_pos
    return np.linalg.norm(pos - pos.mean(axis=1, keepdims=True), axis=-1).max(axis=1)


def test_refused_loop_diverges_and_accepted_loop_contracts_in_simulation():
    unstable = relative_spread(simulate(ReconConfig.paper(T=0.05, allow_unstable=True),
                                        seed=0, steps=400))  # fmt: skip
    assert unstable[-1] > 100 * unstable[0]
    stable = relative_spread(simulate(ReconConfig.paper(T=5e-3), seed=0, steps=400))
    assert stable.max() <= stable[0] * 1.01 and np.all(np.isfinite(stable))


@pytest.mark.parametrize(("T", "compensation"), [(1e-3, True), (0.03, True), (1e-3, False)])
def test_linearized_cycle_map_is_the_simulator_on_a_line(T, compensation):
    """Two UGVs on the x axis, moving along it: the pair force is exactly the spring of the
    linearization, so one TDMA cycle of the simulator is the map (to rounding)."""
    cfg = ReconConfig.paper(n_ugv=2, d=(), T=T, a=200.0, delay_compensation=compensation,
                            alpha_max=1e9, allow_unstable=True)  # fmt: skip
    state = {
        "ugv_pos": np.array([[0.0, 0.0], [1.2, 0.0]]),
        "ugv_vel": np.array([[0.3, 0.0], [-0.2, 0.0]]),
        "uav_pos": np.zeros((0, 2)),
        "uav_heading": np.zeros(0),
    }
    r = simulate(cfg, steps=12, initial_state=state)
    x, y = r.ugv_pos[:, :, 0], T * r.ugv_vel[:, :, 0]
    assert np.all(r.ugv_pos[:, :, 1] == 0.0)
    m = consensus.linearized_cycle_map(G.complete(2), gain=2 * 200.0 * T**2, kappa=1.0,
                                       delay_compensation=compensation)  # fmt: skip
    for k0 in (4, 6, 8):  # UGV 0 broadcasts at even steps; UGV 1 last broadcast at k0 - 1
        # every value is shifted by r_d along the axis of UGV 1 so that the spring rest
        # length drops out (the map is in displacements from the lattice)
        shift = np.array([0.0, 1.0])
        xs = x - shift
        state0 = np.concatenate((xs[k0], y[k0], [xs[k0 - 2, 0], xs[k0 - 1, 1]],
                                 [y[k0 - 2, 0], y[k0 - 1, 1]]))  # fmt: skip
        pred = m @ state0
        np.testing.assert_allclose(pred[:2], xs[k0 + 2], rtol=0, atol=1e-12)
        np.testing.assert_allclose(pred[2:4], y[k0 + 2], rtol=0, atol=1e-12)


def test_relative_radius_leaves_out_rigid_motions_only():
    n = 7
    full = consensus.linearized_cycle_map(G.complete(n), gain=4e-4, delay_compensation=False)
    assert np.abs(np.linalg.eigvals(full)).max() > 1.01  # the common velocity grows
    assert consensus.relative_spectral_radius(full, n) < 1.0
    bad = consensus.linearized_cycle_map(G.complete(n), gain=0.04)
    assert consensus.relative_spectral_radius(bad, n) > 2.0


def test_configuration_module_holds_parameters_and_calls_validation_once():
    """The configuration module imports the validation (its one caller, __post_init__) and the
    fixed-graph builders, never the analyses (stability, connectivity, drawability) itself:
    every import counted, also those inside functions and under TYPE_CHECKING."""
    import ast
    import inspect

    import recon_env.sim.config as config_module

    tree = ast.parse(inspect.getsource(config_module))
    own = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("recon_env"):
            own |= (  # `from recon_env.sim import graph` names the module graph
                {node.module}
                if node.module not in ("recon_env", "recon_env.sim")
                else {f"{node.module}.{a.name}" for a in node.names}
            )
        elif isinstance(node, ast.Import):
            own |= {a.name for a in node.names if a.name.startswith("recon_env")}
    leaves = {name.rsplit(".", 1)[-1] for name in own}
    assert leaves <= {"validate", "graph"}, sorted(own)
    calls = [
        n for n in ast.walk(tree) if isinstance(n, ast.Attribute) and n.attr == "checked_fields"
    ]
    assert len(calls) == 1  # ReconConfig.__post_init__, the one place
    with pytest.raises(ValueError, match=r"^ReconConfig\.T: "):
        ReconConfig.paper(T=float("nan"))  # still refused at construction, naming the field
