"""One policy for any team size: the masked-set observation, team sizes drawn as a
condition, the size-aware defaults and the permutation-invariant set policies."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recon_env.sim.config import ReconConfig
from recon_env.task.hooks import resolve_observation_fn
from recon_env.task.observations import uav_layout, ugv_layout
from recon_env.task.set_observations import (
    DEFAULT_SLOTS,
    SetObservation,
    nearest_slots,
    split_rows,
)
from recon_env.task.team import BatchedTeam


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

    from recon_env.envs.torchrl import ReconTorchRLEnv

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
from recon_env.sim.conditions import (  # noqa: E402
    DRAWS,
    ConditionDistribution,
    EnvConditions,
    episode_seed,
)
from recon_env.sim.config import (  # noqa: E402
    PAPER_D,
    UGV_DRAW_FLOOR,
    uav_radii,
    ugv_pos_range_for,
)
from recon_env.sim.feasibility import separation_draw_probability  # noqa: E402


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
@pytest.mark.slow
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
    from recon_env.sim.conditions import as_distribution

    dist = as_distribution({"n_ugv": [4, 16], "n_uav": [2, 8]})
    assert dist.n_ugv == (4, 16) and dist.n_uav == (2, 8) and dist.draws_sizes
    assert not ConditionDistribution().draws_sizes


@pytest.mark.slow
def test_drawn_team_that_is_not_valid_names_the_draw():
    dist = ConditionDistribution(n_ugv=(60, 60), graphs=("complete",))
    with pytest.raises(ValueError, match=r"the drawn team \(N = 60.*ReconConfig\.T"):
        dist.draw_graph(0, ReconConfig.paper())  # the complete graph is unstable at N = 60


# ---------------------------------------------------------------------- set policies
torch = pytest.importorskip("torch")

from recon_env.policies.policy_file import (  # noqa: E402
    POLICY_JSON,
    WEIGHTS,
    SetPolicy,
    load_policy,
    read_policy_json,
    save_policy,
)
from recon_env.sim.kernels.mlp import masked_mean_pool  # noqa: E402
from training.marl_nets import RunningMeanStd, deepsets_net  # noqa: E402
from training.set_nets import TiedRunningMeanStd  # noqa: E402

U32 = 2.0**-24  # float32 unit roundoff


def _net(group="ugv", slots=8, seed=0, activation="tanh"):
    torch.manual_seed(seed)
    net = deepsets_net(group, slots, (32, 24), (48, 40), 2 if group == "ugv" else 1,
                       activation, 1.0)  # fmt: skip
    with torch.no_grad():  # biases away from 0, so that they matter
        for b in [*net.phi.biases, *net.rho.biases]:
            b.uniform_(-0.5, 0.5)
    return net


def _rows(group, slots, n, seed=0, p=0.6):
    from recon_env.task.set_observations import set_dims

    A, F, K = set_dims(group, slots)
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, A + K * F + K)).astype(np.float32)
    mask = rng.random((n, K)) < p
    mask[0] = False  # no neighbour at all
    mask[1] = True  # every slot
    x[:, A + K * F :] = mask
    return x, (A, F, K)


def _policy(net, group="ugv", obs_norm=None, tmp=None):
    fields = dict(group=group, activation="tanh", output="clip", observation="set",
                  config=ReconConfig.paper(), obs_norm=obs_norm, **net.export())  # fmt: skip
    if tmp is None:
        return SetPolicy.from_fields(fields, normalize_actions=True)
    return load_policy(save_policy(tmp, **fields), normalize_actions=True)


@pytest.mark.parametrize("group,slots", [("ugv", 8), ("uav", 6), ("ugv", 3)])
def test_set_forward_is_exactly_invariant_under_slot_permutations(group, slots):
    net = _net(group, slots)
    pol = _policy(net, group)
    x, (A, F, K) = _rows(group, slots, 64)
    base = pol.forward(x)
    with torch.no_grad():
        tbase = net(torch.from_numpy(x)).numpy()
    rng = np.random.default_rng(5)
    for _ in range(5):
        perm = rng.permutation(K)
        y = x.copy()
        y[:, A : A + K * F] = x[:, A : A + K * F].reshape(-1, K, F)[:, perm].reshape(-1, K * F)
        y[:, A + K * F :] = x[:, A + K * F :][:, perm]
        assert pol.forward(y).tobytes() == base.tobytes()
        with torch.no_grad():
            assert net(torch.from_numpy(y)).numpy().tobytes() == tbase.tobytes()
    assert not np.array_equal(base[0], base[1])  # the set matters (not a constant network)


def test_padded_slots_change_nothing():
    net = _net()
    pol = _policy(net)
    x, (A, F, K) = _rows("ugv", 8, 64)
    base = pol.forward(x)
    with torch.no_grad():
        tbase = net(torch.from_numpy(x)).numpy()
    slots = x[:, A : A + K * F].reshape(-1, K, F)
    pad = x[:, A + K * F :] < 0.5
    for fill in (1e6, -3.0, np.nan, np.inf):
        y = x.copy()
        s = y[:, A : A + K * F].reshape(-1, K, F)
        s[pad] = fill
        assert pol.forward(y).tobytes() == base.tobytes()
        with torch.no_grad():
            assert net(torch.from_numpy(y)).numpy().tobytes() == tbase.tobytes()
    y = x.copy()  # a held slot does change the action
    y[:, A : A + K * F].reshape(-1, K, F)[~pad] = slots[~pad] + 0.5
    assert not np.array_equal(pol.forward(y)[1], base[1])


def test_masked_mean_pool_values():
    h = np.array([[[1.0, 10.0], [2.0, 20.0], [4.0, np.nan]]])
    out = np.empty((1, 2))
    masked_mean_pool(h, np.array([[1.0, 1.0, 0.0]]), out)
    assert out.tolist() == [[1.5, 15.0]]
    masked_mean_pool(h, np.zeros((1, 3)), out)
    assert out.tolist() == [[0.0, 0.0]]


def _forward_bound(pol, x):
    """A first-order bound on |numpy forward - torch float32 forward| per output: each dense
    layer of fan-in n adds (n + 2) u (|W| |h| + |b|) (float32 sums in any order, one rounding of
    the output and of the activation) and passes on the error before it times ||W||_inf
    (tanh and the clip are 1-Lipschitz); the pooled mean adds (K + 1) u max |phi|."""
    A, F, K = pol.dims
    rows = x.astype(np.float64)

    def run(h, layers, err, last_act):
        for i, (w, b) in enumerate(layers):
            w, b = w.astype(np.float64), b.astype(np.float64)
            mag = np.abs(h) @ np.abs(w).T + np.abs(b)
            new = (w.shape[1] + 2) * U32 * mag.max(axis=-1, keepdims=True)
            err = err * np.abs(w).sum(axis=1).max() + new
            h = h @ w.T + b
            if i < len(layers) - 1 or last_act:
                h = np.tanh(h)
        return h, err

    slots = rows[:, A : A + K * F].reshape(-1, F)
    h, e = run(slots, pol.phi, np.zeros((slots.shape[0], 1)), True)
    h, e = h.reshape(-1, K, h.shape[-1]), e.reshape(-1, K, 1)
    e_pool = e.max(axis=1) + (K + 1) * U32 * np.abs(h).max(axis=(1, 2))[:, None]
    mask = rows[:, A + K * F :] > 0.5
    pooled = (h * mask[..., None]).sum(1) / np.maximum(mask.sum(1), 1)[:, None]
    z = np.concatenate((rows[:, :A], pooled), axis=1)
    _, e_out = run(z, pol.layers, e_pool, False)
    return e_out


@pytest.mark.parametrize("group,slots", [("ugv", 8), ("uav", 6)])
def test_numpy_forward_equals_torch_within_the_derived_bound(group, slots):
    net = _net(group, slots, seed=3)
    pol = _policy(net, group)
    x, _ = _rows(group, slots, 256, seed=1)
    with torch.no_grad():
        t = net(torch.from_numpy(x)).clamp(-1.0, 1.0).numpy().astype(np.float64)
    y = pol.forward(x).astype(np.float64)
    bound = _forward_bound(pol, x)
    assert (np.abs(y - t) <= bound).all(), (np.abs(y - t).max(), bound.min())
    assert bound.max() < 0.02  # a bound that means something for actions in [-1, 1]


def test_export_round_trips(tmp_path):
    net = _net()
    stats = TiedRunningMeanStd(9, 7, 8, RunningMeanStd)
    x, _ = _rows("ugv", 8, 200, seed=4)
    stats.update(x)
    norm = {"mean": stats.mean, "var": stats.var, "clip": 10.0, "epsilon": 1e-8}
    pol = _policy(net, obs_norm=norm, tmp=tmp_path / "p")
    mem = _policy(net, obs_norm=norm)
    assert isinstance(pol, SetPolicy)
    ex = net.export()
    for (w, b), (w2, b2) in zip(ex["phi"] + ex["layers"], pol.phi + pol.layers, strict=True):
        assert w.tobytes() == w2.tobytes() and b.tobytes() == b2.tobytes()
    assert pol.predict(x)[0].tobytes() == mem.predict(x)[0].tobytes()
    again = pol.save(tmp_path / "q")
    for name in (POLICY_JSON, WEIGHTS):
        assert (again / name).read_bytes() == (tmp_path / "p" / name).read_bytes()
    meta = read_policy_json(tmp_path / "p")
    want = {"kind": "deepsets", "pool": "mean", "frame": "world", "own_dim": 9, "slot_dim": 7,
            "slots": 8, "phi": [32, 24]}  # fmt: skip
    assert meta["network"] == want
    assert meta["hidden"] == [48, 40] and meta["obs_dim"] == 73


def test_tied_statistics_ignore_padding_and_slot_order():
    x, (A, F, K) = _rows("ugv", 8, 300, seed=2)
    a = TiedRunningMeanStd(A, F, K, RunningMeanStd)
    a.update(x)
    slots = a.mean[A : A + K * F].reshape(K, F)
    assert (slots == slots[0]).all() and (a.mean[A + K * F :] == 0).all()
    assert (a.var[A + K * F :] == 1).all()
    held = x[:, A + K * F :] > 0.5
    want = x[:, A : A + K * F].reshape(-1, K, F)[held].astype(np.float64).mean(0)
    np.testing.assert_allclose(slots[0], want, rtol=1e-6, atol=1e-6)
    b = TiedRunningMeanStd(A, F, K, RunningMeanStd)
    b.load_state_dict(a.state_dict())
    assert b.mean.tobytes() == a.mean.tobytes() and b.var.tobytes() == a.var.tobytes()


@pytest.mark.slow
def test_set_policy_acts_unchanged_at_any_size():
    pol = _policy(_net())
    acts = {}
    for n, m, graph in ((7, 4, "complete"), (32, 12, "ring"), (64, 16, "ring")):
        cfg = ReconConfig.for_team(n, m, graph=graph)
        fitted = pol.for_config(cfg)
        team = BatchedTeam(cfg, 2, learners=("ugv",), observation_fn="set",
                           normalize_actions=True)  # fmt: skip
        team.reset([np.random.default_rng(i) for i in range(2)])
        a = fitted.predict(team.api_observations()["ugv"])[0]
        assert a.shape == (2, n, 2) and np.isfinite(a).all()
        team.step({"ugv": a})
        acts[n] = a
        assert fitted.mismatch(cfg, "ugv", team.observation_fn) is None
    assert "set observation" in pol.mismatch(ReconConfig.paper(), "ugv", "default")
    assert "uav policy" in _policy(_net("uav", 6), "uav").mismatch(ReconConfig.paper(), "ugv")


def _bad_meta(tmp_path, change):
    import json

    folder = save_policy(tmp_path / "p", group="ugv", activation="tanh", output="clip",
                         observation="set", **_net().export())  # fmt: skip
    meta = json.loads((folder / POLICY_JSON).read_text())
    change(meta)
    (folder / POLICY_JSON).write_text(json.dumps(meta))
    return folder


@pytest.mark.parametrize(
    "change,match",
    [(lambda m: m["network"].update(kind="gnn"), "network.kind"),
     (lambda m: m["network"].update(pool="max"), "network.pool"),
     (lambda m: m["network"].update(slots="8"), "network.slots"),
     (lambda m: m["network"].update(slots=True), "network.slots"),
     (lambda m: m["network"].update(slots=10**6), "network.slots"),
     (lambda m: m["network"].update(own_dim=8), "own_dim/slot_dim"),
     (lambda m: m["network"].update(slot_dim=7.0), "own_dim/slot_dim"),
     (lambda m: m["network"].update(phi=[]), "network.phi"),
     (lambda m: m["network"].update(phi=[32, "24"]), "network.phi"),
     (lambda m: m["network"].update(extra=1), '"network" must be'),
     (lambda m: m.update(network=None), "network"),
     (lambda m: m.update(observation="default"), '"observation": "set"'),
     (lambda m: m.update(obs_dim=72), '"obs_dim" is 72'),
     (lambda m: m.pop("network"), 'needs a "network" entry'),
     (lambda m: m["network"].update(phi=[32, 25]), "phi layer widths|tensors|inputs"),
     (lambda m: m.update(obs_norm={"mean": [0.0] * 9 + [1.0] + [0.0] * 63, "var": [1.0] * 73,
                                   "clip": 10.0, "epsilon": 1e-8}), "same for every slot"),
     (lambda m: m.update(obs_norm={"mean": [0.0] * 72 + [0.5], "var": [1.0] * 73,
                                   "clip": 10.0, "epsilon": 1e-8}), "mask columns")],
)  # fmt: skip
def test_bad_set_policy_files_are_refused_naming_the_file(tmp_path, change, match):
    folder = _bad_meta(tmp_path, change)
    with pytest.raises(ValueError, match=match) as info:
        load_policy(folder)
    assert str(folder) in str(info.value)


def test_set_policy_file_weights_must_match(tmp_path):
    from safetensors.numpy import load_file, save_file

    folder = save_policy(tmp_path / "p", group="ugv", activation="tanh", output="clip",
                         observation="set", **_net().export())  # fmt: skip
    tensors = load_file(str(folder / WEIGHTS))
    del tensors["phi.1.bias"]
    save_file(tensors, str(folder / WEIGHTS))
    with pytest.raises(ValueError, match=r"missing \['phi\.1\.bias'\]"):
        load_policy(folder)
    with pytest.raises(ValueError, match='needs a "network" entry'):
        save_policy(tmp_path / "q", group="ugv", activation="tanh", output="clip",
                    observation="set", layers=_net().export()["layers"])  # fmt: skip
    assert not (tmp_path / "q").exists()


def test_set_policy_files_load_without_pickle(tmp_path, hostile_pickle):
    folder = save_policy(tmp_path / "p", group="uav", activation="tanh", output="clip",
                         observation="set", **_net("uav", 6).export())  # fmt: skip
    marker = tmp_path / "ran"
    (folder / WEIGHTS).write_bytes(hostile_pickle(marker))
    with pytest.raises(ValueError, match="cannot read the weights"):
        load_policy(folder)
    assert not marker.exists()


# ---------------------------------------------------------------------- BenchMARL
@pytest.mark.slow
@pytest.mark.parametrize("task_name", ["UAV_ANY", "UGV_ANY"])
def test_benchmarl_deepsets_trains_through_the_masked_set(tmp_path, task_name):
    pytest.importorskip("benchmarl")
    from benchmarl.algorithms import IppoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import DeepsetsConfig

    from recon_env.envs.benchmarl import ReconTask

    task = getattr(ReconTask, task_name)
    t = task.get_from_yaml()
    t.config.update(episode_steps=8)
    t = task.get_task(t.config)
    cfg = ExperimentConfig.get_from_yaml()
    tiny = {
        "max_n_frames": 16, "on_policy_collected_frames_per_batch": 8,
        "on_policy_n_envs_per_worker": 2, "on_policy_n_minibatch_iters": 1,
        "on_policy_minibatch_size": 8, "evaluation": False, "render": False, "loggers": ["csv"],
        "create_json": False, "save_folder": str(tmp_path), "checkpoint_at_end": False,
    }  # fmt: skip
    for name, value in tiny.items():
        setattr(cfg, name, value)
    exp = Experiment(
        task=t,
        algorithm_config=IppoConfig.get_from_yaml(),
        model_config=DeepsetsConfig.get_from_yaml(),
        critic_model_config=DeepsetsConfig.get_from_yaml(),
        seed=0,
        config=cfg,
    )
    group = "uav" if task_name == "UAV_ANY" else "ugv"
    spec = t.observation_spec(exp.test_env)
    K = DEFAULT_SLOTS[group]
    assert spec[group, "neighbours"].shape[-2:] == (K, 4 if group == "uav" else 7)
    policy = exp.policy
    before = [p.detach().clone() for p in exp.algorithm.get_parameters(group)["loss_objective"]]
    exp.run()
    after = list(exp.algorithm.get_parameters(group)["loss_objective"])
    assert exp.total_frames >= 16
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))  # it learned
    assert policy is exp.policy


# ---------------------------------------------------------------------- training.marl
def _marl(**changes):
    from training.marl_config import MarlConfig

    base = {
        "algo": "ippo", "groups": ["uav"], "n_envs": 2, "rollout_steps": 8, "total_frames": 64,
        "env_overrides": {"episode_steps": 8}, "observation": "set", "network": "deepsets",
        "set_phi": [8], "hidden": [8], "minibatch_size": 16, "eval_steps": 8,
        "eval_seeds": [1000], "tensorboard": False,
        "conditions": {"n_ugv": [4, 16], "n_uav": [2, 8], "latency": [0],
                       "packet_loss": [0.0, 0.0], "p_burst": 0.0, "p_jammed": 0.0,
                       "p_ugv_failure": 0.0, "p_uav_lost": 0.0},
    }  # fmt: skip
    return MarlConfig.from_dict({**base, **changes})


@pytest.mark.parametrize(
    "changes,field",
    [({"network": "gnn"}, "network"), ({"network": "deepsets", "observation": "default",
                                        "conditions": None}, "network"),
     ({"network": "mlp"}, "network"), ({"algo": "mappo"}, "conditions"),
     ({"env_overrides": {"episode_steps": 12}}, "conditions"),
     ({"terminate_on_collision": True}, "conditions"), ({"residual": True}, "residual"),
     ({"set_phi": [0]}, "set_phi"), ({"set_phi": ["8"]}, "set_phi"),
     ({"conditions": {"n_ugv": [1, 4]}}, "conditions"), ({"seeds": 2}, "seeds"),
     ({"seeds": 5, "set_phi": [4]}, "seeds")],
)  # fmt: skip
def test_marl_config_refuses_bad_set_network_settings(changes, field):
    with pytest.raises(ValueError, match=rf"MarlConfig\.{field}"):
        _marl(**changes)


@pytest.mark.slow
def test_marl_trains_one_set_policy_across_team_sizes(tmp_path):
    from training.marl import Trainer

    tc = _marl()
    tr = Trainer(tc)
    sizes = set()
    for _ in range(4):  # every rollout ends the batch's episodes: a new team each time
        sizes.add((len(tr.env.group_map["uav"]), tr.env.config.n_ugv))
        tr.iterate()
    assert len(sizes) >= 2 and tr.learners["uav"].obs_dim == 39
    paths = tr.save_policies(tmp_path)
    pol = load_policy(paths["uav"], normalize_actions=True)
    assert isinstance(pol, SetPolicy)
    lr = tr.learners["uav"]
    x, _ = _rows("uav", 6, 32, seed=9)
    feats = pol.features(x)
    np.testing.assert_array_equal(feats, lr.normalize(np.clip(x, pol._lo, pol._hi)))
    with torch.no_grad():
        loc, _ = lr.policy_net(torch.from_numpy(feats)[None])
    np.testing.assert_allclose(pol.forward(feats), loc[0].clamp(-1, 1).numpy(), atol=1e-5)
    ex = lr.export(0)  # the file holds the trainer's seed-0 DeepSets, bit for bit
    for (w, b), (w2, b2) in zip(ex["phi"] + ex["layers"], pol.phi + pol.layers, strict=True):
        assert w.tobytes() == w2.tobytes() and b.tobytes() == b2.tobytes()
    assert read_policy_json(paths["uav"])["observation"] == "set"


def test_marl_set_policies_of_a_batch_of_seeds_export_each_seed(tmp_path):
    """K = 2 seeds of DeepSets on both groups (a fixed team): seed k's file holds seed k's
    phi and rho and its own tied statistics, and every group's file reads the set rows."""
    from recon_env.task.set_observations import set_dims
    from training.marl import Trainer

    tc = _marl(conditions=None, seeds=2, groups=["uav", "ugv"])
    tr = Trainer(tc)
    tr.iterate()
    files = [tr.save_policies(tmp_path / f"k{k}", k=k) for k in range(2)]
    for g, lr in tr.learners.items():
        A, F, S = set_dims(g, DEFAULT_SLOTS[g])
        pols = [load_policy(f[g], normalize_actions=True) for f in files]
        for k, pol in enumerate(pols):
            assert (
                isinstance(pol, SetPolicy) and read_policy_json(files[k][g])["observation"] == "set"
            )
            ex = lr.export(k)
            for (w, b), (w2, b2) in zip(
                ex["phi"] + ex["layers"], pol.phi + pol.layers, strict=True
            ):
                assert w.tobytes() == w2.tobytes() and b.tobytes() == b2.tobytes()
            rms = lr.obs_rms[k]  # tied: every slot the same statistics, the mask left as it is
            slot_mean = rms.mean[A : A + S * F].reshape(S, F)
            assert (slot_mean == slot_mean[0]).all() and not (slot_mean == 0).all()
            assert (rms.mean[A + S * F :] == 0).all() and (rms.var[A + S * F :] == 1).all()
            np.testing.assert_array_equal(
                pol.features(np.zeros((1, A + S * F + S)))[0, :A],
                lr.normalize(np.zeros((2, 1, A + S * F + S)))[k, 0, :A],
            )
        assert pols[0].phi[0][0].tobytes() != pols[1].phi[0][0].tobytes()  # the seeds differ
        assert lr.obs_rms[0].mean.tolist() != lr.obs_rms[1].mean.tolist()


# ---------------------------------------------------------------------- the size table
@pytest.fixture
def set_policy_folder(tmp_path):
    return save_policy(tmp_path / "uav_set", group="uav", activation="tanh", output="clip",
                       observation="set", **_net("uav", 6).export())  # fmt: skip


@pytest.mark.parametrize(
    "args,match",
    [(["--uav-sizes", "0"], "--uav-sizes"), (["--uav-sizes", "a,b"], "--uav-sizes"),
     (["--uav-sizes", "10,300"], "--uav-sizes"), (["--ugv-sizes", "1"], "--ugv-sizes"),
     (["--scenarios", "paper,../etc"], "--scenarios"), (["--seeds", "5-1"], "--seeds"),
     (["--steps", "0"], "--steps"), (["--uav", "baselines-missing/none"], "does not exist"),
     (["--uav", "pretrained:uav-ppo"], "not a uav set policy"), (["--uav", None], "give --uav")],
)  # fmt: skip
def test_size_table_cli_refuses_bad_arguments(tmp_path, capsys, set_policy_folder, args, match):
    from training.eval_any_size import main

    argv = ["--uav", str(set_policy_folder), "--out", str(tmp_path / "out")]
    if args[0] == "--uav":
        argv = argv[2:] + ([] if args[1] is None else args)
    else:
        argv += args
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_size_table_cli_refuses_a_file_as_out(tmp_path, capsys, set_policy_folder):
    from training.eval_any_size import main

    (tmp_path / "f").write_text("keep")
    assert main(["--uav", str(set_policy_folder), "--out", str(tmp_path / "f")]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert (tmp_path / "f").read_text() == "keep"


def test_size_table_writes_json_and_markdown(tmp_path, set_policy_folder):
    import json

    from training.eval_any_size import main

    out = tmp_path / "out"
    argv = ["--uav", str(set_policy_folder), "--out", str(out), "--steps", "20", "--seeds",
            "1000,1001", "--scenarios", "paper,latency-2", "--uav-sizes", "10"]  # fmt: skip
    assert main(argv) == 0
    result = json.loads((out / "any_size.json").read_text())
    rows = result["rows"]
    assert [(r["scenario"], r["n_ugv"], r["n_uav"]) for r in rows] == [
        ("paper", 7, 10), ("latency-2", 7, 10)]  # fmt: skip
    for r in rows:
        assert set(r["learned"]) == set(r["analytic"]) and r["meets"] in (True, False)
    table = (out / "any_size.md").read_text()
    assert "| latency-2 | 7 | 10 |" in table and "on-orbit" in table
    assert (out / "any_size.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = tmp_path / "again"  # --from: the same table and a figure, nothing run
    assert main(["--from", str(out / "any_size.json"), "--out", str(again)]) == 0
    assert (again / "any_size.md").read_text() == table
    assert json.loads((again / "any_size.json").read_text()) == result
    assert (again / "any_size.png").stat().st_size > 1000


def _table_file(tmp_path, change):
    import json

    cell = {"uav_on_orbit_fraction": 0.9, "uav_radius_error_mean": 0.1, "uav_min_separation": 0.2}
    row = {"group": "uav", "scenario": "paper", "n_ugv": 7, "n_uav": 10, "graph": "complete",
           "learned": dict(cell), "analytic": dict(cell), "meets": False}  # fmt: skip
    result = {"rows": [row]}
    text = change(result)
    f = tmp_path / "t.json"
    f.write_text(text if isinstance(text, str) else json.dumps(result))
    return f


@pytest.mark.parametrize(
    "change,match",
    [(lambda r: "{not json", "not a readable JSON"), (lambda r: r.update(rows=[]), "'rows'"),
     (lambda r: r["rows"][0].pop("meets"), "'rows'"),
     (lambda r: r["rows"][0].update(group="ufo"), "'rows'"),
     (lambda r: r["rows"][0].update(learned=[1]), "'rows'"),
     (lambda r: '{"rows": [{"group": "uav", "scenario": "paper", "n_ugv": 7, "n_uav": 10, '
                '"learned": {"uav_min_separation": NaN}, "analytic": {}, "meets": false}]}',
      "learned uav_min_separation of paper M=10 N=7 is nan"),
     (lambda r: r["rows"][0]["analytic"].update(uav_on_orbit_fraction="0.9"), "not a finite"),
     (lambda r: r["rows"][0]["analytic"].update(uav_on_orbit_fraction=True), "not a finite"),
     (lambda r: "[1, 2]", "'rows'")],
)  # fmt: skip
def test_size_table_from_refuses_bad_tables(tmp_path, capsys, change, match):
    from training.eval_any_size import main

    f = _table_file(tmp_path, change)
    assert main(["--from", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and str(f) in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_size_table_from_refuses_a_missing_file_and_a_file_as_out(tmp_path, capsys):
    from training.eval_any_size import main

    assert main(["--from", str(tmp_path / "none.json"), "--out", str(tmp_path / "o")]) == 2
    assert "not a readable JSON" in capsys.readouterr().err
    good = _table_file(tmp_path, lambda r: None)
    (tmp_path / "f").write_text("keep")
    assert main(["--from", str(good), "--out", str(tmp_path / "f")]) == 2
    assert "not a folder" in capsys.readouterr().err and (tmp_path / "f").read_text() == "keep"
    assert main(["--from", str(good), "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "any_size.png").exists() and not (tmp_path / "none.json").exists()


@pytest.mark.slow
def test_size_table_cells_keep_the_scenario_and_scale_the_team():
    from training.eval_any_size import team_config

    cfg = team_config("uav", 12, "latency-2", "ring", None)
    assert (cfg.n_ugv, cfg.n_uav, cfg.actuation_latency, cfg.episode_steps) == (7, 12, 2, 3000)
    assert cfg.d == uav_radii(12)
    cfg = team_config("ugv", 48, "jammed", "ring", 100)
    assert (cfg.n_ugv, cfg.jammed_ugv, cfg.graph, cfg.episode_steps) == (48, 2, "ring", 100)
    assert cfg.ugv_pos_range == ugv_pos_range_for(48)
    assert team_config("ugv", 32, "ugv-failure", "ring", None).ugv_failure == 3


def test_body_frame_set_rows_are_the_body_features_sorted():
    from recon_env.task.body_frame import uav_body_features
    from recon_env.task.set_observations import SetBodyObservation

    cfg = ReconConfig.paper(d=(0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7))
    team = BatchedTeam(cfg, 2, learners=("uav",), observation_fn="set_body")
    team.reset([np.random.default_rng(100), np.random.default_rng(101)])
    for _ in range(200):
        team.step({"uav": np.zeros((2, 9, 1))})
    rows = team.observations()["uav"]
    hook = SetBodyObservation()
    assert rows.shape == (2, 9, 8 + 6 * 6) and hook.name == "set_body"
    assert all(hook.spaces(cfg)["uav"].contains(r) for r in rows.reshape(-1, rows.shape[-1]))
    body = uav_body_features(np.asarray(team.world.uav_obs), cfg)
    own, nbr, _ = hook.split("uav", rows)
    np.testing.assert_array_equal(own, body[..., :8])
    sl = body[..., 8:].reshape(2, 9, 8, 6)
    seen = 0
    for b in range(2):
        for m in range(9):
            valid = sl[b, m, :, 5] > 0.5
            dist = np.where(valid, np.hypot(*sl[b, m, :, :2].T), np.inf)
            want = [q for q in np.argsort(dist, kind="stable") if valid[q]][:6]
            seen += len(want)
            np.testing.assert_array_equal(nbr[b, m, : len(want), :4], sl[b, m, want, :4])
            np.testing.assert_array_equal(nbr[b, m, : len(want), 4], sl[b, m, want, 4])
            np.testing.assert_array_equal(nbr[b, m, len(want) :], 0.0)
    assert seen > 0
    one = ReconConfig.paper(d=(0.5,))  # M = 1: no other UAV, the space is still complete
    assert SetBodyObservation().spaces(one)["uav"].shape == (44,)
    with pytest.raises(ValueError, match=r"SetObservation\.uav_frame"):
        SetObservation(uav_frame="polar")


def test_body_frame_set_policy_round_trips(tmp_path):
    torch.manual_seed(1)
    net = deepsets_net("uav", 6, (16,), (16,), 1, "tanh", 1.0, "body")
    folder = save_policy(tmp_path / "p", group="uav", activation="tanh", output="clip",
                         observation="set_body", **net.export())  # fmt: skip
    pol = load_policy(folder, normalize_actions=True)
    assert pol.observation_fn == "set_body" and pol.dims == (8, 5, 6)
    x, _ = _rows("uav", 6, 16)
    x = np.concatenate((x[:, :8], np.zeros((16, 6)), x[:, 9:]), axis=1)[:, : 8 + 36]
    x[:, 8 + 30 :] = np.random.default_rng(0).random((16, 6)) < 0.5
    x = x.astype(np.float32)
    with torch.no_grad():
        t = net(torch.from_numpy(x)).clamp(-1, 1).numpy()
    np.testing.assert_allclose(pol.forward(x), t, atol=1e-5)
    assert "set observation" in pol.mismatch(ReconConfig.paper(), "uav", "set")
    assert pol.mismatch(ReconConfig.paper(), "uav", "set_body") is None


# ---------------------------------------------------------------------- the residual rows
def _ref_team(cfg: ReconConfig, B: int = 2, steps: int = 150, latency: int | None = None):
    from recon_env.sim.conditions import ConditionDistribution, EnvConditions

    cond = None
    if latency is not None:
        dist = ConditionDistribution(latency=(latency,), packet_loss=(0.0, 0.0), p_burst=0.0,
                                     p_jammed=0.0, p_ugv_failure=0.0, p_uav_lost=0.0)  # fmt: skip
        cond = EnvConditions(dist, 0, (0, 0))
    team = BatchedTeam(cfg, B, learners=("uav",), observation_fn="set_body_ref",
                       conditions=cond)  # fmt: skip
    team.reset([np.random.default_rng(300 + b) for b in range(B)])
    rng = np.random.default_rng(5)
    for _ in range(steps):  # random turn rates: commands in flight that differ per UAV
        team.step({"uav": rng.uniform(-1, 1, (B, cfg.n_uav, 1)) * cfg.omega_max})
    return team


@pytest.mark.parametrize("m,latency", [(4, None), (9, 2), (12, 3)])
def test_reference_rows_carry_the_analytic_rate_and_the_commands_in_flight(m, latency):
    """The "set_body_ref" UAV rows: the "set_body" rows of the same world, with the analytic
    turn rate / omega_max (CPA trigger) and the commands in flight after the own features."""
    from recon_env.task.body_frame import pending_features
    from recon_env.task.set_observations import (
        SetBodyRefObservation,
        set_reference,
        uav_body_set_rows,
        uav_reference_rate,
    )

    cfg = ReconConfig.for_team(7, m)
    team = _ref_team(cfg, latency=latency)
    world = team.world
    rows = np.asarray(team.observations()["uav"])
    hook = SetBodyRefObservation()
    A, F, K = hook.dims("uav")
    assert (A, F, K) == (15, 5, 6) and rows.shape == (2, m, 15 + 6 * 6)
    assert hook.name == "set_body_ref" and resolve_observation_fn("set_body_ref").uav_frame == (
        "body_ref"
    )
    assert all(hook.spaces(cfg)["uav"].contains(r) for r in rows.reshape(-1, rows.shape[-1]))
    body = uav_body_set_rows(np.asarray(world.uav_obs), cfg, K)
    lay = hook.layout("uav")
    np.testing.assert_array_equal(rows[..., :8], body[..., :8])
    np.testing.assert_array_equal(rows[..., 15:], body[..., 8:])  # slots and mask unchanged
    ref = uav_reference_rate(np.asarray(world.uav_obs), cfg) / cfg.omega_max
    np.testing.assert_array_equal(rows[..., lay["ref"]][..., 0], ref)
    np.testing.assert_array_equal(set_reference("uav", rows, "body_ref", K)[..., 0], ref)
    assert np.abs(ref).max() > 0
    pend = pending_features(world.uav_pending, cfg, world.uav_latency)
    np.testing.assert_array_equal(rows[..., lay["pending"]], pend[..., :5])
    np.testing.assert_array_equal(rows[..., lay["latency"]][..., 0], (latency or 0) / 5)
    if latency:  # the commands in flight are the ones sent, per UAV
        assert (np.abs(rows[..., lay["pending"]][..., :latency]) > 0).all()
        assert (rows[..., lay["pending"]][..., latency:] == 0).all()


def test_reference_rate_ignores_the_configured_trigger():
    """The reference flies the CPA trigger (M16) whatever the configuration's trigger."""
    from recon_env.task.controllers import uav_action_from_obs
    from recon_env.task.set_observations import uav_reference_rate

    cfg = ReconConfig.for_team(7, 9)
    obs = np.asarray(_ref_team(cfg).world.uav_obs)
    want = uav_action_from_obs(obs, cfg.replace(avoidance_trigger="cpa"))[0]
    dist = cfg.replace(avoidance_trigger="distance")
    np.testing.assert_array_equal(uav_reference_rate(obs, dist), want)
    np.testing.assert_array_equal(uav_reference_rate(obs, cfg), want)


@pytest.mark.parametrize(
    "group,frame,width,match",
    [("ugv", "body_ref", 51, "ugv group"), ("uav", "body", 44, "frame 'body'"),
     ("uav", "world", 39, "frame 'world'"), ("uav", "body_ref", 50, "51 values"),
     ("uav", "polar", 51, "frame")],
)  # fmt: skip
def test_set_reference_refuses_rows_without_one(group, frame, width, match):
    from recon_env.task.set_observations import set_reference

    with pytest.raises(ValueError, match=match):
        set_reference(group, np.zeros((2, width)), frame, 6)


def test_reference_rows_refuse_latencies_beyond_the_window():
    from recon_env.task.set_observations import SetBodyRefObservation

    with pytest.raises(ValueError, match=r"set_body_ref.*actuation_latency 6"):
        SetBodyRefObservation().spaces(ReconConfig.paper(actuation_latency=6))
    assert SetBodyRefObservation().spaces(ReconConfig.paper(actuation_latency=5))["uav"].shape == (
        51,
    )


def _residual_policy(tmp_path, zero: bool, scale: float = 0.25, **kw):
    torch.manual_seed(2)
    net = deepsets_net("uav", 6, (16,), (16,), 1, "tanh", 1.0, "body_ref")
    if zero:  # the correction is 0: the policy flies the reference
        with torch.no_grad():
            net.rho.weights[-1].zero_()
            net.rho.biases[-1].zero_()
    fields = dict(group="uav", activation="tanh", output="clip", observation="set_body_ref",
                  residual={"reference": "analytic", "scale": scale, "mode": "add"},
                  **net.export())  # fmt: skip
    fields.update(kw)
    return load_policy(save_policy(tmp_path / "p", **fields), normalize_actions=True), net


@pytest.mark.parametrize("m", [3, 10, 16])
def test_residual_set_policy_adds_its_bounded_correction_to_the_reference(tmp_path, m):
    """A residual set policy acts clip(ref + s y) at any team size, ref the analytic rate of
    its rows; with y = 0 it flies the analytic law."""
    from recon_env.task.set_observations import set_reference

    cfg = ReconConfig.for_team(7, m)
    rows = np.asarray(_ref_team(cfg, steps=60).observations()["uav"])
    ref = set_reference("uav", rows, "body_ref", 6)
    zero, _ = _residual_policy(tmp_path / "z", zero=True)
    fitted = zero.for_config(cfg)
    assert fitted.observation_fn == "set_body_ref"
    assert fitted.mismatch(cfg, "uav", "set_body_ref") is None
    assert "set_body" in zero.mismatch(cfg, "uav", "set_body")
    np.testing.assert_array_equal(fitted.predict(rows)[0], np.clip(ref, -1, 1))
    pol, net = _residual_policy(tmp_path / "r", zero=False)
    fitted = pol.for_config(cfg)
    y = fitted.forward(fitted.features(rows)).astype(np.float64)
    assert np.abs(y).max() > 0.01
    np.testing.assert_array_equal(fitted.predict(rows)[0], np.clip(ref + 0.25 * y, -1, 1))
    with torch.no_grad():
        x = torch.from_numpy(rows.reshape(1, -1, rows.shape[-1]).astype(np.float32))
        t = net(x).clamp(-1, 1).numpy().reshape(y.shape)
    np.testing.assert_allclose(y, t, atol=1e-5)


@pytest.mark.parametrize("kw", [{"observation": "set_body"}, {"group": "ugv"}])
def test_residual_set_policies_need_rows_that_carry_the_reference(tmp_path, kw):
    torch.manual_seed(2)
    frame = "body" if kw.get("observation") == "set_body" else "body_ref"
    group = kw.get("group", "uav")
    net = deepsets_net(group, 6 if group == "uav" else 8, (8,), (8,), 1 if group == "uav" else 2,
                       "tanh", 1.0, frame)  # fmt: skip
    fields = dict(group=group, activation="tanh", output="clip",
                  observation={"body": "set_body", "body_ref": "set_body_ref"}[frame],
                  residual={"reference": "analytic", "scale": 0.25}, **net.export())  # fmt: skip
    with pytest.raises(ValueError, match="residual set policy"):
        SetPolicy.from_fields(fields, normalize_actions=True)
    with pytest.raises(ValueError, match="residual set policy") as info:
        load_policy(save_policy(tmp_path / "p", **fields))
    assert str(tmp_path / "p") in str(info.value)


@pytest.mark.parametrize(
    "changes,ok",
    [({"observation": "set_body_ref", "residual": True}, True),
     ({"observation": "set_body_ref", "residual": ["uav"]}, True),
     ({"observation": "set_body", "residual": True}, False),
     ({"observation": "set", "residual": ["uav"]}, False),
     ({"observation": "set_body_ref", "residual": True, "groups": ["uav", "ugv"]}, False),
     ({"observation": "set_body_ref", "residual": ["ugv"], "groups": ["uav", "ugv"]}, False)],
)  # fmt: skip
def test_marl_residual_set_policy_only_on_the_reference_rows(changes, ok):
    if ok:
        assert _marl(**changes).residual == ("uav",)
    else:
        with pytest.raises(ValueError, match=r"MarlConfig\.residual.*set_body_ref"):
            _marl(**changes)


@pytest.mark.slow
def test_marl_trains_a_residual_set_policy_across_team_sizes(tmp_path):
    """The trainer flies clip(ref + s y) from the rows' reference, and the file it writes acts
    the same: the saved policy's actions are the reference plus its bounded correction."""
    from recon_env.task.set_observations import set_reference
    from training.marl import Trainer

    tc = _marl(observation="set_body_ref", residual=True, residual_scale={"uav": 0.1},
               conditions={"n_ugv": [4, 8], "n_uav": [2, 8], "latency": [0, 2],
                           "p_uav_lost": 0.0})  # fmt: skip
    tr = Trainer(tc)
    sizes = set()
    for _ in range(3):
        sizes.add(len(tr.env.group_map["uav"]))
        tr.iterate()
    assert len(sizes) >= 2 and tr.learners["uav"].obs_dim == 51
    path = tr.save_policies(tmp_path)["uav"]
    meta = read_policy_json(path)
    assert meta["observation"] == "set_body_ref" and meta["residual"]["scale"] == 0.1
    pol = load_policy(path, normalize_actions=True)
    rows = np.asarray(_ref_team(ReconConfig.for_team(7, 14), steps=40).observations()["uav"])
    y = pol.forward(pol.features(rows)).astype(np.float64)
    ref = set_reference("uav", rows, "body_ref", 6)
    np.testing.assert_array_equal(pol.predict(rows)[0], np.clip(ref + 0.1 * y, -1, 1))


def test_size_figure_draws_both_groups_and_missing_values(tmp_path):
    """The figure takes UAV and UGV rows together, and a metric that is null (a team that
    never converged) leaves a gap instead of failing."""
    from matplotlib.image import imread

    from training.eval_any_size import figure

    rows = []
    for m in (4, 10, 16):
        cell = {"uav_on_orbit_fraction": 1.0 - m / 100, "uav_radius_error_mean": 0.1,
                "uav_min_separation": None if m == 10 else 0.05}  # fmt: skip
        rows.append({"group": "uav", "scenario": "paper", "n_ugv": 7, "n_uav": m,
                     "learned": cell, "analytic": cell, "meets": True})  # fmt: skip
    for n in (24, 32):
        cell = {"ugv_convergence_step": None if n == 32 else 900, "ugv_min_distance": 0.3}
        rows.append({"group": "ugv", "scenario": "jammed", "n_ugv": n, "n_uav": 4,
                     "learned": cell, "analytic": cell, "meets": False})  # fmt: skip
    path = figure(rows, tmp_path / "deep" / "f.png")
    img = imread(path)
    assert img.shape[0] > img.shape[1] / 3 and img.shape[2] in (3, 4)
    uav_only = imread(figure(rows[:3], tmp_path / "u.png"))
    assert uav_only.shape[0] < img.shape[0]  # one row of panels
