"""One policy for any team size: the masked-set observation, team sizes drawn as a
condition, the size-aware defaults and the permutation-invariant set policies."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recon_env.config import ReconConfig
from recon_env.hooks import resolve_observation_fn
from recon_env.observations import uav_layout, ugv_layout
from recon_env.set_observations import (
    DEFAULT_SLOTS,
    SetObservation,
    nearest_slots,
    split_rows,
)
from recon_env.team import BatchedTeam


def _team(cfg: ReconConfig, B: int = 3, steps: int = 0, **kw) -> BatchedTeam:
    team = BatchedTeam(cfg, B, learners=("ugv", "uav"), observation_fn="set", **kw)
    team.reset([np.random.default_rng(100 + b) for b in range(B)])
    zero = {"ugv": np.zeros((B, cfg.n_ugv, 2)), "uav": np.zeros((B, cfg.n_uav, 1))}
    for _ in range(steps):
        team.step(zero)
    return team


def _default_rows(team: BatchedTeam) -> dict[str, np.ndarray]:
    return {"ugv": np.asarray(team.world.ugv_obs), "uav": np.asarray(team.world.uav_obs)}


# ---------------------------------------------------------------------- the observation
@pytest.mark.parametrize(
    "n,m,graph", [(2, 0, "complete"), (4, 2, "ring"), (7, 4, "complete"), (12, 6, "knearest"),
                  (20, 8, "ring")]
)  # fmt: skip
def test_width_does_not_depend_on_team_or_graph(n, m, graph):
    cfg = ReconConfig.paper(n_ugv=n, d=tuple(0.3 + 0.2 * i for i in range(m)), graph=graph,
                            omega_max=300.0, ugv_pos_range=(-4.0, 4.0))  # fmt: skip
    hook = SetObservation()
    boxes = hook.spaces(cfg)
    assert boxes["ugv"].shape == (9 + 8 * DEFAULT_SLOTS["ugv"],)
    assert boxes["uav"].shape == (9 + 5 * DEFAULT_SLOTS["uav"],)
    obs = _team(cfg).api_observations()
    assert obs["ugv"].shape == (3, n, 73) and obs["uav"].shape == (3, m, 39)
    for g in ("ugv", "uav"):
        flat = obs[g].reshape(-1, obs[g].shape[-1]).astype(np.float64)
        assert all(boxes[g].contains(row) for row in flat)


@pytest.mark.parametrize("graph", ["complete", "ring", "knearest"])
def test_ugv_slots_are_the_nearest_neighbours_in_force(graph):
    cfg = ReconConfig.paper(n_ugv=12, graph=graph, ugv_pos_range=(-3.0, 3.0))
    team = _team(cfg, steps=30)
    rows = team.observations()["ugv"]
    default = _default_rows(team)["ugv"]
    lay, S = ugv_layout(cfg), (cfg.n_ugv - 1 if graph != "ring" else 2)
    own, nbr, mask = SetObservation().split("ugv", rows)
    K = DEFAULT_SLOTS["ugv"]
    for b in range(rows.shape[0]):
        for i in range(cfg.n_ugv):
            d = default[b, i]
            pos = d[lay["nbr_pos"]].reshape(S, 2)
            vel = d[lay["nbr_vel"]].reshape(S, 2)
            valid = d[lay["nbr_mask"]] > 0.5
            dist = np.where(valid, np.hypot(*pos.T), np.inf)
            want = [q for q in np.argsort(dist, kind="stable") if valid[q]][:K]
            assert mask[b, i].sum() == len(want) == min(valid.sum(), K)
            np.testing.assert_array_equal(mask[b, i, : len(want)], 1.0)
            np.testing.assert_array_equal(nbr[b, i, : len(want), 0:2], pos[want])
            np.testing.assert_array_equal(nbr[b, i, : len(want), 2:4], vel[want])
            ages = d[lay["nbr_age"]][want] * cfg.T
            np.testing.assert_array_equal(nbr[b, i, : len(want), 6], ages)
            np.testing.assert_array_equal(nbr[b, i, len(want) :], 0.0)  # padding is zero
            assert (np.diff(np.hypot(*nbr[b, i, : len(want), :2].T)) >= 0).all()
            np.testing.assert_array_equal(own[b, i, :8], d[:8])
            assert own[b, i, 8] == d[lay["own_age"]][0] * cfg.T


def test_uav_slots_are_the_sensed_uavs_nearest_first():
    cfg = ReconConfig.paper(d=(0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7))
    team = _team(cfg, steps=200)
    rows = team.observations()["uav"]
    default = _default_rows(team)["uav"]
    lay, S, K = uav_layout(cfg), cfg.n_uav - 1, DEFAULT_SLOTS["uav"]
    own, nbr, mask = SetObservation().split("uav", rows)
    seen = 0
    for b in range(rows.shape[0]):
        for m in range(cfg.n_uav):
            d = default[b, m]
            pos = d[lay["other_pos"]].reshape(S, 2)
            valid = d[lay["other_mask"]] > 0.5
            want = [q for q in np.argsort(np.where(valid, np.hypot(*pos.T), np.inf),
                                          kind="stable") if valid[q]][:K]  # fmt: skip
            seen += len(want)
            assert mask[b, m].sum() == len(want)
            np.testing.assert_array_equal(nbr[b, m, : len(want), :2], pos[want])
            np.testing.assert_array_equal(nbr[b, m, len(want) :], 0.0)
            np.testing.assert_array_equal(own[b, m], d[:9])
    assert seen > 0  # the case is not vacuous: some UAVs sense others


def test_nearest_slots_pads_and_breaks_ties_by_index():
    pos = np.array([[[1.0, 0.0], [0.0, 1.0], [0.5, 0.0], [9.0, 9.0]]])
    valid = np.array([[True, True, True, False]])
    order, mask = nearest_slots(pos, valid, 6)
    assert order.tolist() == [[2, 0, 1, 0, 0, 0]]  # 0 and 1 tie: the lower index first
    assert mask.tolist() == [[True, True, True, False, False, False]]
    order, mask = nearest_slots(pos, valid, 2)
    assert order.tolist() == [[2, 0]] and mask.all()


def test_set_rows_are_deterministic():
    cfg = ReconConfig.paper(n_ugv=9, graph="knearest", ugv_pos_range=(-2.5, 2.5))
    a, b = (_team(cfg, steps=20).observations() for _ in range(2))
    for g in ("ugv", "uav"):
        assert a[g].tobytes() == b[g].tobytes()


@pytest.mark.parametrize("bad", [0, -1, True, "8", 1.5, math.nan, 10**9, None, [4]])
def test_bad_slot_counts_are_refused_naming_the_field(bad):
    with pytest.raises(ValueError, match=r"SetObservation\.ugv_slots"):
        SetObservation(ugv_slots=bad)
    with pytest.raises(ValueError, match=r"SetObservation\.uav_slots"):
        SetObservation(uav_slots=bad)


def test_registered_name_and_layout():
    hook = resolve_observation_fn("set")
    assert isinstance(hook, SetObservation)
    lay = hook.layout("ugv")
    assert lay["own"] == slice(0, 9) and lay["slots"] == slice(9, 9 + 8 * 7)
    assert lay["slot_1"] == slice(16, 23) and lay["mask"] == slice(65, 73)
    with pytest.raises(ValueError, match="73 values"):
        split_rows(np.zeros((2, 72)), 9, 7, 8)


def test_torchrl_masked_tensors():
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    from recon_env.torchrl import ReconTorchRLEnv

    env = ReconTorchRLEnv(n_envs=2, learners=("ugv", "uav"), seed=0, observation_fn="set")
    spec = env.full_observation_spec
    assert spec["ugv", "neighbours"].shape == (2, 7, 8, 7)
    assert spec["uav", "neighbour_mask"].shape == (2, 4, 6)
    check_env_specs(env)
    td = env.reset()
    _, nbr, mask = SetObservation().split("ugv", td["ugv", "observation"].numpy())
    np.testing.assert_array_equal(td["ugv", "neighbours"].numpy(), nbr)
    np.testing.assert_array_equal(td["ugv", "neighbour_mask"].numpy(), mask > 0.5)
    # the default observation keeps its spec (no extra entries)
    plain = ReconTorchRLEnv(n_envs=2, learners=("uav",), seed=0)
    assert "neighbours" not in plain.full_observation_spec["uav"].keys(True)


# ---------------------------------------------------------------------- sizes and defaults
from recon_env.conditions import (  # noqa: E402
    DRAWS,
    ConditionDistribution,
    EnvConditions,
    episode_seed,
)
from recon_env.config import (  # noqa: E402
    PAPER_D,
    UGV_DRAW_FLOOR,
    separation_draw_probability,
    uav_radii,
    ugv_pos_range_for,
)


def test_uav_radii_continue_the_paper_spacing():
    assert uav_radii(4) == PAPER_D
    assert uav_radii(0) == () and uav_radii(1) == PAPER_D[:1] and uav_radii(3) == PAPER_D[:3]
    d = uav_radii(16)
    assert len(d) == 16 and d[:4] == PAPER_D
    np.testing.assert_allclose(np.diff(d), 0.97297 / 4, atol=1.1e-4)
    cfg = ReconConfig.paper(n_uav=12)  # only M given: the size-aware radii
    assert cfg.d == uav_radii(12) and cfg.n_uav == 12
    assert ReconConfig.paper(n_uav=4).d == PAPER_D
    with pytest.raises(ValueError, match="len\\(d\\) = 2 must equal n_uav = 5"):
        ReconConfig.paper(d=(0.3, 0.5), n_uav=5)  # radii given: still checked


@pytest.mark.parametrize("n", [8, 16, 24, 40, 64, 121, 400])
def test_size_aware_square_keeps_the_separation_drawable(n):
    lo, hi = ugv_pos_range_for(n)
    side = hi - lo
    assert lo == -hi
    assert side >= 3.4 * math.sqrt(n / 7) - 1e-6  # never denser than the paper's team
    assert separation_draw_probability(n, 0.2, side) >= UGV_DRAW_FLOOR
    smaller = (side - 1e-6 * side) if side > 3.4 * math.sqrt(n / 7) + 1e-3 else None
    if smaller is not None:  # the smallest such square (up to the bisection's tolerance)
        assert separation_draw_probability(n, 0.2, smaller) < UGV_DRAW_FLOOR * 1.001
    cfg = ReconConfig.for_team(n, 4, graph="ring")  # 40 UGVs do not fit the paper's square
    assert cfg.ugv_pos_range == (lo, hi)


def test_size_aware_defaults_keep_the_paper_and_accepted_configurations():
    assert ReconConfig.for_team() == ReconConfig.paper()
    assert ugv_pos_range_for(7) == (-1.7, 1.7) and ugv_pos_range_for(3) == (-1.7, 1.7)
    assert ReconConfig.paper(n_ugv=12).ugv_pos_range == (-1.7, 1.7)  # given: unchanged
    assert ReconConfig.paper(n_ugv=12, ugv_pos_range=None).ugv_pos_range == ugv_pos_range_for(12)
    with pytest.raises(ValueError, match="ugv_min_separation"):
        ReconConfig.paper(n_ugv=40)  # the paper's square still refuses 40 UGVs
    assert ReconConfig.paper(n_ugv=40, ugv_pos_range=None).n_ugv == 40


@pytest.mark.parametrize(
    "kw,field",
    [({"n_ugv": 1}, "n_ugv"), ({"n_ugv": 0}, "n_ugv"), ({"n_ugv": 10**7}, "n_ugv"),
     ({"n_ugv": "40"}, "n_ugv"), ({"n_ugv": True}, "n_ugv"), ({"n_ugv": math.nan}, "n_ugv"),
     ({"n_ugv": 40, "min_separation": math.nan}, "ugv_min_separation"),
     ({"n_ugv": 40, "min_separation": "0.2"}, "ugv_min_separation"),
     ({"n_ugv": 40, "base": (1.0, 1.0)}, "ugv_pos_range"),
     ({"n_ugv": 40, "base": "ab"}, "ugv_pos_range")],
)  # fmt: skip
def test_size_aware_square_refuses_bad_arguments(kw, field):
    with pytest.raises(ValueError, match=rf"ReconConfig\.{field}"):
        ugv_pos_range_for(**kw)


@pytest.mark.parametrize("bad", [-1, 10**5, "8", True, math.nan, 2.5])
def test_uav_radii_refuses_bad_counts(bad):
    with pytest.raises(ValueError, match=r"ReconConfig\.n_uav"):
        uav_radii(bad)


def test_config_with_size_aware_square_refuses_bad_n():
    for bad in (1, 0, "12"):
        with pytest.raises(ValueError, match=r"ReconConfig\.n_ugv"):
            ReconConfig.paper(n_ugv=bad, ugv_pos_range=None)


def test_sizes_are_drawn_per_batch_with_the_graph():
    dist = ConditionDistribution(n_ugv=(4, 16), n_uav=(2, 8), graphs=("complete", "ring"))
    base = ReconConfig.paper(episode_steps=50)
    seen = set()
    for r in range(40):
        cfg = dist.draw_graph(episode_seed(3, 0, r), base)
        assert 4 <= cfg.n_ugv <= 16 and 2 <= cfg.n_uav <= 8
        assert cfg.d == uav_radii(cfg.n_uav)
        assert cfg.ugv_pos_range == ugv_pos_range_for(cfg.n_ugv)  # the paper's up to N = 7
        seen.add((cfg.n_ugv, cfg.n_uav))
        again = dist.draw_graph(episode_seed(3, 0, r), base)
        assert again == cfg  # a pure function of the seed
        # the per-environment draw keeps the batch's team; its fault indices fit it
        env = EnvConditions(
            ConditionDistribution(n_ugv=(4, 16), p_ugv_failure=1.0, p_jammed=1.0), 3, (0, r)
        )
        for e in range(3):
            ce = env.draw(e, 0, cfg)
            assert ce.n_ugv == cfg.n_ugv and 0 <= ce.ugv_failure < cfg.n_ugv
            assert 0 <= ce.jammed_ugv < cfg.n_ugv
    assert len(seen) > 10


def test_size_draw_leaves_the_other_draws_unchanged():
    assert DRAWS[-2:] == ("n_ugv", "n_uav") and len(DRAWS) == 18
    ss = np.random.SeedSequence(11)
    np.testing.assert_array_equal(
        np.random.default_rng(ss).random(18)[:16], np.random.default_rng(ss).random(16)
    )
    base = ReconConfig.paper()
    plain = ConditionDistribution()
    sized = ConditionDistribution(n_ugv=(7, 7), n_uav=(4, 4))
    for s in range(20):
        assert plain.draw(s, base) == sized.draw(s, base)  # the same team: the same draw


def test_team_batches_run_at_drawn_sizes():
    dist = ConditionDistribution(n_ugv=(4, 16), n_uav=(2, 8), graphs=("complete", "ring"))
    widths = set()
    for r in range(3):
        cfg = dist.draw_graph(episode_seed(0, 0, r), ReconConfig.paper(episode_steps=20))
        team = _team(cfg, B=2, steps=2)
        obs = team.api_observations()
        widths.add((obs["ugv"].shape[-1], obs["uav"].shape[-1]))
        assert obs["ugv"].shape[1] == cfg.n_ugv
    assert widths == {(73, 39)}


@pytest.mark.parametrize(
    "kw",
    [{"n_ugv": (1, 4)}, {"n_ugv": (0, 4)}, {"n_ugv": (4, 10**7)}, {"n_ugv": (8, 4)},
     {"n_ugv": ("4", 8)}, {"n_ugv": (4.0, 8)}, {"n_ugv": (True, 8)}, {"n_ugv": 8},
     {"n_ugv": (math.nan, 8)}, {"n_uav": (-1, 3)}, {"n_uav": (0, 10**5)}, {"n_uav": "2-8"},
     {"n_ugv": (4, 8, 12)}],
)  # fmt: skip
def test_size_ranges_are_checked(kw):
    (name,) = kw
    with pytest.raises(ValueError, match=rf"ConditionDistribution\.{name}"):
        ConditionDistribution(**kw)


def test_size_ranges_from_json_dicts():
    from recon_env.conditions import as_distribution

    dist = as_distribution({"n_ugv": [4, 16], "n_uav": [2, 8]})
    assert dist.n_ugv == (4, 16) and dist.n_uav == (2, 8) and dist.draws_sizes
    assert not ConditionDistribution().draws_sizes


def test_drawn_team_that_is_not_valid_names_the_draw():
    dist = ConditionDistribution(n_ugv=(60, 60), graphs=("complete",))
    with pytest.raises(ValueError, match=r"the drawn team \(N = 60.*ReconConfig\.T"):
        dist.draw_graph(0, ReconConfig.paper())  # the complete graph is unstable at N = 60
