"""ReconConfig: the paper preset, overrides, and rejection of every invalid value."""

import dataclasses

import numpy as np
import pytest

from recon_env import ReconConfig


def test_paper_preset_is_model_section_5():
    cfg = ReconConfig.paper()
    assert cfg == ReconConfig()
    assert (cfg.n_ugv, cfg.n_uav, cfg.graph) == (7, 4, "complete")
    assert cfg.d == (0.2432, 0.4865, 0.7297, 0.9730)
    assert (cfg.V, cfg.R_c, cfg.r_d, cfg.episode_steps) == (50.0, 1.7513, 1.0, 3000)
    assert (cfg.T, cfg.a, cfg.q, cfg.omega_max) == (1e-3, 200.0, 20.0, 300.0)
    assert (cfg.tau_h, cfg.d_safe, cfg.alpha_max) == (0.01, 0.1, 1e4)
    assert (cfg.kappa, cfg.own_state, cfg.delay_compensation) == (1.0, "broadcast", True)
    assert (cfg.actuation_latency, cfg.avoidance_trigger) == (0, "cpa")
    assert cfg.ugv_pos_range == (-1.7, 1.7) and cfg.ugv_vel_range == (-1.0, 1.0)
    assert cfg.uav_pos_range == (-4.89, 2.89) and cfg.ugv_min_separation == 0.2
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.T = 0.1  # type: ignore[misc]


def test_overrides_and_replace():
    cfg = ReconConfig.paper(a=100.0, graph="ring")
    assert cfg.a == 100.0 and cfg.graph == "ring"
    again = dataclasses.replace(cfg, a=50.0)
    assert again.a == 50.0 and again.graph == "ring"
    assert cfg.replace(T=2e-3).T == 2e-3
    with pytest.raises(TypeError, match="bogus"):
        ReconConfig.paper(bogus=1)
    with pytest.raises(TypeError):
        ReconConfig(bogus=1)  # type: ignore[call-arg]
    # dataclasses.replace re-validates
    with pytest.raises(ValueError, match=r"ReconConfig\.T"):
        dataclasses.replace(cfg, T=0.0)


def test_every_field_is_documented_with_units():
    doc = ReconConfig.__doc__ or ""
    for f in dataclasses.fields(ReconConfig):
        assert f"{f.name}:" in doc, f.name


RING4_BROKEN = ((0, 1, 0, 0), (1, 0, 0, 0), (0, 0, 0, 1), (0, 0, 1, 0))
ASYM = ((0, 1, 1), (0, 0, 1), (1, 1, 0))
SELF_LOOP = ((1, 1, 1), (1, 0, 1), (1, 1, 0))


@pytest.mark.parametrize(
    ("overrides", "field", "reason"),
    [
        ({"T": 0.0}, "T", "> 0"),
        ({"T": -1e-3}, "T", "> 0"),
        ({"T": float("nan")}, "T", "finite"),
        ({"n_ugv": 1}, "n_ugv", "at least 2"),
        ({"n_ugv": 2.5}, "n_ugv", "int"),
        ({"d": (0.3, 0.6), "n_uav": 3}, "d", "len"),
        ({"d": (0.3, -0.6)}, "d", "> 0"),
        ({"graph": "star"}, "graph", "unknown graph"),
        ({"graph": "matrix"}, "adjacency", "needs an adjacency"),
        ({"graph": "matrix", "n_ugv": 4, "adjacency": RING4_BROKEN}, "adjacency", "connected"),
        ({"graph": "matrix", "n_ugv": 3, "adjacency": ASYM}, "adjacency", "symmetric"),
        ({"graph": "matrix", "n_ugv": 3, "adjacency": SELF_LOOP}, "adjacency", "diagonal"),
        ({"graph": "matrix", "n_ugv": 3, "adjacency": RING4_BROKEN}, "adjacency", "shape"),
        ({"adjacency": ASYM}, "adjacency", "only used"),
        ({"graph": "knearest", "knn_k": 7}, "knn_k", "1..N-1"),
        ({"omega_max": 100.0}, "omega_max", "infeasible"),
        ({"own_state": "latest"}, "own_state", "unknown option"),
        ({"avoidance_trigger": "radar"}, "avoidance_trigger", "unknown option"),
        ({"tdma_order": "random"}, "tdma_order", "unknown order"),
        ({"tdma_order": (0, 1, 2, 3, 4, 5, 5)}, "tdma_order", "permutation"),
        ({"actuation_latency": -1}, "actuation_latency", "0..64"),
        ({"actuation_latency": 65}, "actuation_latency", "0..64"),
        ({"episode_steps": 0}, "episode_steps", ">= 1"),
        ({"a": -1.0}, "a", ">= 0"),
        *(
            ({name: value}, name, "> 0")
            for name, value in {
                "V": 0.0,
                "R_c": -1.0,
                "q": 0.0,
                "alpha_max": 0.0,
                "tau_h": 0.0,
                "d_safe": -0.1,
                "r_d": 0.0,
            }.items()
        ),
        ({"kappa": float("inf")}, "kappa", "finite"),
        ({"ugv_pos_range": (1.0, -1.0)}, "ugv_pos_range", "low < high"),
        ({"uav_pos_range": (0.0,)}, "uav_pos_range", "pair"),
        ({"ugv_min_separation": 5.0}, "ugv_min_separation", "too large"),
        ({"d": (0.3, 0.6), "n_uav": 2.5}, "n_uav", "int"),
        ({"d": (0.3,), "n_uav": True}, "n_uav", "int"),
        ({"d": "0.3"}, "d", "sequence"),
        ({"d": (0.3, "x")}, "d", "real number"),
        ({"tdma_order": (0.5, 1, 2, 3, 4, 5, 6)}, "tdma_order", "int"),
        ({"actuation_latency": 1.0}, "actuation_latency", "int"),
        ({"knn_k": "3"}, "knn_k", "int"),
        ({"packet_loss": 1.5}, "packet_loss", "probability"),
        ({"burst_p_enter": -0.1}, "burst_p_enter", "probability"),
        ({"burst_p_exit": 0.0}, "burst_p_exit", "never leaves"),
        ({"burst_loss": 2.0}, "burst_loss", "probability"),
        ({"jammed_ugv": 7}, "jammed_ugv", "index"),
        ({"ugv_failure": -1}, "ugv_failure", "index"),
        ({"uav_lost": 4}, "uav_lost", "index"),
        ({"ugv_failure_step": 10}, "ugv_failure_step", "ugv_failure is None"),
        ({"uav_lost": 1, "uav_lost_step": -2}, "uav_lost_step", ">= 0"),
        ({"forget_after": 0}, "forget_after", ">= 1"),
    ],
)
def test_invalid_configuration_names_field(overrides, field, reason):
    with pytest.raises(ValueError, match=rf"ReconConfig\.{field}\b.*{reason}"):
        ReconConfig.paper(**overrides)


def test_disconnected_graph_allowed_on_request():
    cfg = ReconConfig.paper(
        graph="matrix", n_ugv=4, adjacency=RING4_BROKEN, allow_disconnected=True
    )
    assert not cfg.static_adjacency()[0, 2]


def test_adjacency_matrix_normalized_and_hashable():
    adj = np.array([[0, 1, 1], [1, 0, 0], [1, 0, 0]])
    cfg = ReconConfig.paper(graph="matrix", n_ugv=3, adjacency=adj)
    assert cfg.adjacency == ((0, 1, 1), (1, 0, 0), (1, 0, 0))
    hash(cfg)
    np.testing.assert_array_equal(cfg.static_adjacency(), adj.astype(bool))


def test_no_uavs_and_order_permutation():
    cfg = ReconConfig.paper(d=(), tdma_order=(6, 5, 4, 3, 2, 1, 0))
    assert cfg.n_uav == 0
    np.testing.assert_array_equal(cfg.order(), [6, 5, 4, 3, 2, 1, 0])
