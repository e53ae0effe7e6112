"""The native batched TorchRL environment (recon_env.envs.torchrl.ReconTorchRLEnv)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from baselines.policies import UAVReferencePolicy, UGVReferencePolicy  # noqa: E402
from recon_env.envs.environment import ReconParallelEnv  # noqa: E402
from recon_env.envs.torchrl import ReconTorchRLEnv  # noqa: E402
from recon_env.sim.config import ReconConfig  # noqa: E402
from recon_env.task.team import agent_names  # noqa: E402

SHORT = {"episode_steps": 40}


def _random_actions(env: ReconTorchRLEnv, rng: np.random.Generator) -> TensorDict:
    td = TensorDict({}, batch_size=env.batch_size)
    for g in env.learners:
        shape = env.full_action_spec[g, "action"].shape
        td[g, "action"] = torch.from_numpy(rng.uniform(-1.2, 1.2, shape).astype(np.float32))
    return td


@pytest.mark.parametrize("learners", [("uav",), ("ugv",), ("ugv", "uav")])
def test_check_env_specs(learners):
    env = ReconTorchRLEnv(n_envs=3, learners=learners, seed=0, **SHORT)
    check_env_specs(env)
    td = env.reset()
    for g in learners:
        n = len(env.group_map[g])
        assert td[g, "observation"].shape[:2] == (3, n)
        assert td[g, "observation"].dtype == torch.float32
        assert env.full_action_spec[g, "action"].shape == (3, n, 1 if g == "uav" else 2)
    assert td["state"].shape == (3, 6 * 7 + 4 * 4 + 3)


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_envs"):
        ReconTorchRLEnv(n_envs=0)
    with pytest.raises(TypeError, match=r"unknown keyword.*no_such_field"):
        ReconTorchRLEnv(n_envs=1, no_such_field=1)
    with pytest.raises(ValueError, match="normalize_actions"):
        ReconTorchRLEnv(n_envs=1, normalize_actions=False)
    with pytest.raises(ValueError, match="learners"):
        ReconTorchRLEnv(n_envs=1, learners=("tank",))
    env = ReconTorchRLEnv(n_envs=2, learners=("uav",), seed=0, **SHORT)
    env.reset()
    td = _random_actions(env, np.random.default_rng(0))
    td["uav", "action"][1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match=r"uav_2.*environment 1"):
        env.step(td)


def test_batched_equals_single():
    B, seed, steps = 3, 11, 12
    batched = ReconTorchRLEnv(n_envs=B, seed=seed, **SHORT)
    singles = [ReconTorchRLEnv(n_envs=1, seed=seed + b, **SHORT) for b in range(B)]
    tb = batched.reset()
    ts = [e.reset() for e in singles]
    rng = np.random.default_rng(3)
    for _ in range(steps):
        for b in range(B):
            torch.testing.assert_close(tb[b], ts[b][0], rtol=0, atol=0)
        act = _random_actions(batched, rng)
        tb = batched.step(act)["next"]
        ts = [e.step(act[b : b + 1])["next"] for b, e in enumerate(singles)]
    for b in range(B):
        torch.testing.assert_close(tb[b], ts[b][0], rtol=0, atol=0)


@pytest.mark.slow
def test_reference_rollout_equals_parallel_env():
    """The reference controllers through the TorchRL env and through ReconParallelEnv."""
    B, seed, steps = 2, 21, SHORT["episode_steps"]  # to the end of the episode
    cfg = ReconConfig.paper(**SHORT)
    env = ReconTorchRLEnv(n_envs=B, config=cfg, seed=seed)
    pols = {
        "ugv": UGVReferencePolicy(cfg, normalize_actions=True),
        "uav": UAVReferencePolicy(cfg, normalize_actions=True),
    }
    pz = [ReconParallelEnv(cfg, normalize_actions=True) for _ in range(B)]
    names = agent_names(cfg)  # the agents of each group, in index order
    pz_obs = [p.reset(seed=seed + b)[0] for b, p in enumerate(pz)]
    td = env.reset()
    for _ in range(steps):
        for b, p in enumerate(pz):
            for g in ("ugv", "uav"):
                mine = td[g, "observation"][b].numpy()
                theirs = np.stack([pz_obs[b][a] for a in names[g]])
                np.testing.assert_allclose(mine, theirs, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(td["state"][b].numpy(), p.state(), rtol=1e-6, atol=1e-6)
        act = TensorDict({}, batch_size=[B])
        for g, pol in pols.items():
            obs = td[g, "observation"].numpy()
            act[g, "action"] = torch.from_numpy(pol.predict(obs)[0])
        nxt = env.step(act.clone())["next"]
        for b, p in enumerate(pz):
            actions = {
                a: act[g, "action"][b, i].numpy()
                for g in ("ugv", "uav")
                for i, a in enumerate(names[g])
            }
            pz_obs[b], rew, term, trunc, _ = p.step(actions)
            for g in ("ugv", "uav"):
                theirs = np.array([rew[a] for a in names[g]], dtype=np.float32)
                np.testing.assert_allclose(nxt[g, "reward"][b, :, 0].numpy(), theirs, rtol=1e-6)
                dones = np.array([term[a] or trunc[a] for a in names[g]])
                np.testing.assert_array_equal(nxt[g, "done"][b, :, 0].numpy(), dones)
        td = nxt
    assert td["done"].all() and all(not p.agents for p in pz)


def test_partial_reset_and_auto_reset():
    cfg = ReconConfig.paper(episode_steps=6)
    env = ReconTorchRLEnv(n_envs=2, config=cfg, learners=("uav",), seed=5)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(3):
        td = env.step(_random_actions(env, rng))["next"]
    kept = td[1].clone()
    # TorchRL's contract (as its collectors do): the input carries the current data and the
    # "_reset" flags; the environments not reset keep theirs
    inp = td.clone()
    inp["_reset"] = torch.tensor([[True], [False]])
    reset = env.reset(inp)
    # env 0: the second episode of its generator, as ReconParallelEnv.reset() after reset(seed)
    pz = ReconParallelEnv(cfg, learners=("uav",))
    pz.reset(seed=5)
    obs, _ = pz.reset()
    np.testing.assert_array_equal(
        reset["uav", "observation"][0].numpy(), np.stack([obs[a] for a in pz.agents])
    )
    np.testing.assert_array_equal(reset["state"][0].numpy(), pz.state())
    assert env.team.core.k.tolist() == [0, 3]
    torch.testing.assert_close(reset[1]["uav", "observation"], kept["uav", "observation"])
    torch.testing.assert_close(reset[1]["state"], kept["state"])
    # a group's _reset alone (as collectors send it) resets the environments of its agents
    flags = torch.zeros(2, 4, 1, dtype=torch.bool)
    flags[1, 2] = True
    inp = reset.clone()
    inp["uav", "_reset"] = flags
    env.reset(inp)
    assert env.team.core.k.tolist() == [0, 0]
    # TorchRL's rollout without breaking: environments restart after episode_steps
    roll = env.rollout(14, break_when_any_done=False)
    done = roll["next", "done"][..., 0]
    assert done[:, 5].all() and done[:, 11].all() and done.sum() == 4
    state_k = roll["state"][..., -1]  # k / episode_steps
    assert torch.all(state_k[:, 6] == 0) and torch.all(state_k[:, 12] == 0)


def test_seeding_is_deterministic():
    a = ReconTorchRLEnv(n_envs=2, learners=("uav",), seed=0, **SHORT)
    b = ReconTorchRLEnv(n_envs=2, learners=("uav",), seed=99, **SHORT)
    b.set_seed(0)
    torch.testing.assert_close(a.reset(), b.reset())
    other = ReconTorchRLEnv(2, ("uav",), seed=1, **SHORT).reset()
    assert not torch.equal(a.reset()["state"], other["state"])


def test_failed_agents_masked_and_actions_ignored():
    cfg = ReconConfig.paper(
        episode_steps=30, ugv_failure=2, ugv_failure_step=4, uav_lost=1, uav_lost_step=6
    )
    runs = []
    for filler in (1.0, -1.0, float("nan")):
        env = ReconTorchRLEnv(n_envs=2, config=cfg, seed=3)
        td = env.reset()
        rng = np.random.default_rng(1)
        trace = []
        for _ in range(12):
            act = _random_actions(env, rng)
            for g in env.learners:  # whatever a masked agent sends is ignored
                mask = td[g, "mask"]
                act[g, "action"][~mask] = filler
            out = env.step(act)["next"]
            for g in env.learners:
                r = out[g, "reward"][..., 0]
                assert torch.all(r[~td[g, "mask"]] == 0)
            trace.append(out)
            td = out
        runs.append(torch.stack(trace, dim=1))
    first = runs[0]
    for other in runs[1:]:
        torch.testing.assert_close(first, other)
    ugv_mask, uav_mask = first["ugv", "mask"], first["uav", "mask"]
    # failure at step 4 (observed after 4 steps: index 3), loss at step 6
    assert ugv_mask[:, :3, 2].all() and not ugv_mask[:, 3:, 2].any()
    assert uav_mask[:, :5, 1].all() and not uav_mask[:, 5:, 1].any()
    assert ugv_mask[..., [0, 1, 3, 4, 5, 6]].all() and uav_mask[..., [0, 2, 3]].all()
    assert not first["done"].any()  # a failure does not end the episode
    for g in ("ugv", "uav"):
        assert torch.isfinite(first[g, "observation"]).all()


def test_global_state_is_the_parallel_env_state():
    from recon_env.task.state import global_state, state_dim

    cfg = ReconConfig.paper(**SHORT)
    pz = ReconParallelEnv(cfg)
    pz.reset(seed=4)
    for _ in range(3):
        pz.step({a: pz.action_space(a).sample() * 0 for a in pz.agents})
    s = global_state(pz.core, cfg)
    assert s.shape == (1, state_dim(cfg)) and s.dtype == np.float32
    np.testing.assert_array_equal(s[0], pz.state())
    assert pz.state_space.contains(s[0])


# ---------------------------------------------------------------- bad actions, refused steps
FAULTY = {
    "uav_lost": {"episode_steps": 30, "uav_lost": 1, "uav_lost_step": 2},
    "conditions": {"episode_steps": 30},
}


def _env_with_failures(kind: str, B: int = 3, learners=("uav",)) -> ReconTorchRLEnv:
    from recon_env.sim.conditions import ConditionDistribution, EnvConditions

    conditions = None
    if kind == "conditions":  # UAV losses drawn per episode
        conditions = EnvConditions(ConditionDistribution(latency=(0,), p_uav_lost=1.0), seed=1)
    cfg = ReconConfig.paper(**FAULTY[kind])
    return ReconTorchRLEnv(n_envs=B, learners=learners, config=cfg, seed=2, conditions=conditions)


def _bad_arrays(B: int, M: int) -> list[tuple[object, str]]:
    return [
        (np.zeros(()), "shape"),  # one scalar for every agent of every environment
        (np.zeros((M, 1)), "shape"),
        (np.zeros((1, M, 1)), "shape"),
        (np.zeros((B, M)), "shape"),
        (np.zeros((B, M, 1)) + 0.5j, "complex"),
        (np.full((B, M, 1), "0.5"), "dtype <U3"),
        ([[["0.5"]] * M] * B, "dtype <U3"),
        (np.full((B, M, 1), None, dtype=object), "dtype object"),
        (np.zeros((B, M, 1), dtype="datetime64[ns]"), "datetime64"),
    ]


def _assert_refused_step_changes_nothing(env, twin, step) -> None:
    """``step`` raised on ``env``: env and its untouched twin still step identically."""
    np.testing.assert_array_equal(env.state_array(), twin.state_array())
    np.testing.assert_array_equal(env.team.core.k, twin.team.core.k)
    good = {"uav": np.full((env.n_envs, 4, 1), 0.25, dtype=np.float32)}
    a, b = env.step_arrays(good), twin.step_arrays(good)
    for key in ("terminated", "truncated"):
        np.testing.assert_array_equal(a[key], b[key])
    for key in ("observation", "reward", "mask"):
        np.testing.assert_array_equal(a[key]["uav"], b[key]["uav"])
    np.testing.assert_array_equal(env.state_array(), twin.state_array())


@pytest.mark.parametrize("kind", list(FAULTY))
def test_step_arrays_refuses_bad_actions_with_failures_possible(kind):
    env, twin = _env_with_failures(kind), _env_with_failures(kind)
    env.reset_arrays(), twin.reset_arrays()
    for _ in range(3):  # past the loss: some agent is masked
        for e in (env, twin):
            e.step_arrays({"uav": np.zeros((3, 4, 1))})
    assert not env.mask_arrays()["uav"].all()
    for bad, match in _bad_arrays(3, 4):
        with pytest.raises(ValueError, match=rf"uav actions.*{match}"):
            env.step_arrays({"uav": bad})
        _assert_refused_step_changes_nothing(env, twin, None)


@pytest.mark.parametrize("kind", list(FAULTY))
def test_step_refuses_broadcast_and_complex_tensors(kind):
    env, twin = _env_with_failures(kind), _env_with_failures(kind)
    env.reset(), twin.reset()
    cases = [
        (torch.zeros(3, 1, 1), "shape"),
        (torch.zeros(3, 4, 2), "shape"),
        (torch.zeros(3, 4, 1, dtype=torch.complex64) + 0.5j, "complex64"),
        (torch.zeros(3, 4, 1, dtype=torch.complex128), "complex128"),
    ]
    for bad, match in cases:
        td = TensorDict({}, batch_size=[3])
        td["uav", "action"] = bad
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no ComplexWarning: refused, not cast
            with pytest.raises(ValueError, match=rf"group 'uav'.*{match}"):
                env.step(td)
        _assert_refused_step_changes_nothing(env, twin, None)


def test_non_finite_action_of_an_acting_agent_refused_state_unchanged():
    env, twin = _env_with_failures("uav_lost", B=2), _env_with_failures("uav_lost", B=2)
    env.reset(), twin.reset()
    td = _random_actions(env, np.random.default_rng(0))
    td["uav", "action"][0, 3, 0] = float("inf")
    with pytest.raises(ValueError, match=r"uav_3.*environment 0"):
        env.step(td)
    _assert_refused_step_changes_nothing(env, twin, None)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_half_precision_actions_are_cast_exactly(dtype):
    a = ReconTorchRLEnv(n_envs=2, learners=("uav",), seed=0, **SHORT)
    b = ReconTorchRLEnv(n_envs=2, learners=("uav",), seed=0, **SHORT)
    a.reset(), b.reset()
    rng = np.random.default_rng(1)
    for _ in range(3):
        act = _random_actions(a, rng)
        half = act.apply(lambda t: t.to(dtype))
        exact = half.apply(lambda t: t.to(torch.float32))
        torch.testing.assert_close(a.step(half)["next"], b.step(exact)["next"], rtol=0, atol=0)


def test_step_before_reset_is_a_clear_error():
    for learners in (("uav",), ("ugv", "uav")):
        env = ReconTorchRLEnv(n_envs=2, learners=learners, seed=0, **SHORT)
        with pytest.raises(RuntimeError, match=r"call reset\(\) before step"):
            env.step(_random_actions(env, np.random.default_rng(0)))
        with pytest.raises(RuntimeError, match=r"call reset\(\) before step"):
            env.step_arrays({"uav": np.zeros((2, 4, 1))})
        env.reset()  # and the env works afterwards
        env.step(_random_actions(env, np.random.default_rng(0)))
    env = _env_with_failures("uav_lost")
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step"):
        env.step_arrays({"uav": np.zeros((3, 4, 1))})


def test_team_step_checks_dtypes_shapes_and_reset():
    from recon_env.task.team import BatchedTeam

    team = BatchedTeam(ReconConfig.paper(**SHORT), 2, learners=("uav",))
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step"):
        team.step({"uav": np.zeros((2, 4, 1))})
    team.reset([np.random.default_rng(0), np.random.default_rng(1)])
    k = team.core.k.copy()
    for bad, match in _bad_arrays(2, 4):
        with pytest.raises(ValueError, match=rf"uav actions.*{match}"):
            team.step({"uav": bad})
    with pytest.raises(ValueError, match="missing actions"):
        team.step({})
    with pytest.raises(TypeError, match="dict group"):
        team.step(np.zeros((2, 4, 1)))
    np.testing.assert_array_equal(team.core.k, k)
    team.step({"uav": np.zeros((2, 4, 1), dtype=np.int8)})  # integers and bools are real
    team.step({"uav": np.zeros((2, 4, 1), dtype=bool)})


# ---------------------------------------------------------------- group maps
def test_all_in_one_group_is_the_vmas_layout():
    from torchrl.envs.utils import MarlGroupMapType

    env = ReconTorchRLEnv(
        n_envs=2, learners="uav", group_map=MarlGroupMapType.ALL_IN_ONE_GROUP, seed=0, **SHORT
    )
    check_env_specs(env)
    assert env.group_map == {"agents": [f"uav_{m}" for m in range(4)]}
    assert env.n_agents == 4 and isinstance(env.n_agents, int)
    assert env.action_key == ("agents", "action") and env.reward_key == ("agents", "reward")
    assert env.full_action_spec["agents", "action"].shape == (2, 4, 1)
    ref = ReconTorchRLEnv(n_envs=2, learners="uav", seed=0, **SHORT)
    env.set_seed(0)  # check_env_specs drew episodes: restart the generators
    a, b = env.reset(), ref.reset()
    rng = np.random.default_rng(0)
    for _ in range(4):
        act = _random_actions(ref, rng)
        torch.testing.assert_close(a["agents"], b["uav"], rtol=0, atol=0)
        torch.testing.assert_close(a["state"], b["state"], rtol=0, atol=0)
        mine = TensorDict({"agents": act["uav"].clone()}, batch_size=[2])
        a, b = env.step(mine)["next"], ref.step(act)["next"]
    torch.testing.assert_close(a["agents"], b["uav"], rtol=0, atol=0)


def test_default_groups_are_the_types_and_n_agents_counts_all():
    env = ReconTorchRLEnv(n_envs=1, seed=0, **SHORT)
    assert env.group_map == {"ugv": [f"ugv_{i}" for i in range(7)], "uav": env.team.names["uav"]}
    assert env.n_agents == 11
    with pytest.raises(KeyError):  # several action keys: TorchRL's single-key shortcut refuses
        _ = env.action_key


@pytest.mark.slow
def test_one_group_per_agent_and_a_reordered_dict_act_on_the_right_agents():
    from torchrl.envs.utils import MarlGroupMapType

    per_agent = ReconTorchRLEnv(
        n_envs=2, group_map=MarlGroupMapType.ONE_GROUP_PER_AGENT, seed=3, **SHORT
    )
    split = ReconTorchRLEnv(
        n_envs=2,
        group_map={"lead": ["uav_3", "uav_0"], "rest": ["uav_2", "uav_1"]},
        seed=3,
        **SHORT,
    )
    assert split.learners == ("uav",) and split.n_agents == 4  # inferred from the dict
    assert len(per_agent.group_map) == 11 and per_agent.n_agents == 11
    check_env_specs(per_agent)
    check_env_specs(split)
    per_agent.set_seed(3), split.set_seed(3)
    ref = ReconTorchRLEnv(n_envs=2, seed=3, **SHORT)
    ref_uav = ReconTorchRLEnv(n_envs=2, learners="uav", seed=3, **SHORT)
    tr, tp, ts, tu = ref.reset(), per_agent.reset(), split.reset(), ref_uav.reset()
    rng = np.random.default_rng(5)
    order = {"lead": [3, 0], "rest": [2, 1]}
    for _ in range(4):
        for g in ("ugv", "uav"):
            for i, a in enumerate(ref.group_map[g]):
                torch.testing.assert_close(tp[a, "observation"][:, 0], tr[g, "observation"][:, i])
        for grp, idx in order.items():
            torch.testing.assert_close(ts[grp, "observation"], tu["uav", "observation"][:, idx])
        act = _random_actions(ref, rng)
        mine = TensorDict({}, batch_size=[2])
        for g in ("ugv", "uav"):
            for i, a in enumerate(ref.group_map[g]):
                mine[a, "action"] = act[g, "action"][:, i : i + 1]
        theirs = TensorDict({g: act["uav"][:, idx] for g, idx in order.items()}, batch_size=[2])
        tr, tp = ref.step(act)["next"], per_agent.step(mine)["next"]
        uav_only = TensorDict({"uav": act["uav"]}, batch_size=[2])
        tu, ts = ref_uav.step(uav_only)["next"], split.step(theirs)["next"]
        for g in ("ugv", "uav"):
            for i, a in enumerate(ref.group_map[g]):
                torch.testing.assert_close(tp[a, "reward"][:, 0], tr[g, "reward"][:, i])
        for grp, idx in order.items():
            torch.testing.assert_close(ts[grp, "reward"], tu["uav", "reward"][:, idx])
        torch.testing.assert_close(tp["state"], tr["state"], rtol=0, atol=0)
        torch.testing.assert_close(ts["state"], tu["state"], rtol=0, atol=0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"group_map": "agents"}, "group_map must be None"),
        ({"group_map": ["uav_0"]}, "group_map must be None"),
        ({"group_map": {"a": ["uav_0", "ugv_0"]}}, "mixes ugv and uav"),
        ({"group_map": {"a": ["uav_9"]}}, r"unknown agent 'uav_9' in group_map\['a'\]"),
        ({"group_map": {"a": ["../x"]}}, "unknown agent"),
        ({"group_map": {"a": "uav_0"}}, "a list of agent names"),
        ({"group_map": {"a": [0, 1]}}, "a list of agent names"),
        ({"group_map": {"a": ["uav_0", "uav_1"]}}, "uav_2 wasn't found in any group"),
        ({"group_map": {"a": ["uav_0", "uav_1", "uav_2", "uav_3", "uav_0"]}}, "more than once"),
        ({"group_map": {"a": [], "b": ["uav_0"]}}, "is empty"),
        ({"group_map": {"state": ["uav_0"]}}, "group name 'state'"),
        ({"group_map": {"": ["uav_0"]}}, "group name ''"),
        ({"group_map": {("a", "b"): ["uav_0"]}}, "group name"),
        ({"group_map": {}}, "No agents"),
        (
            {"learners": "ugv", "group_map": {"a": [f"uav_{m}" for m in range(4)]}},
            r"wasn't present.*learners=\('ugv',\)",
        ),
    ],
)
def test_bad_group_maps_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ReconTorchRLEnv(n_envs=1, **SHORT, **kwargs)


def test_all_in_one_group_of_two_types_is_refused():
    from torchrl.envs.utils import MarlGroupMapType

    with pytest.raises(ValueError, match=r"ALL_IN_ONE_GROUP.*learners=\('uav',\)"):
        ReconTorchRLEnv(n_envs=1, group_map=MarlGroupMapType.ALL_IN_ONE_GROUP, **SHORT)


# ---------------------------------------------------------------------- the layout module
def _split_env() -> ReconTorchRLEnv:
    return ReconTorchRLEnv(
        n_envs=3,
        group_map={"lead": ["uav_3", "uav_0"], "rest": ["uav_2", "uav_1"]},
        seed=0,
        **SHORT,
    )


def test_layout_reads_the_reset_entries_of_the_root_and_of_each_group():
    layout = _split_env().layout
    assert layout.reset_ids(None) is None
    assert layout.reset_ids(TensorDict({}, batch_size=[3])) is None  # no _reset: all
    root = TensorDict({"_reset": torch.tensor([[False], [True], [False]])}, batch_size=[3])
    assert layout.reset_ids(root).tolist() == [1]
    flags = torch.zeros(3, 2, 1, dtype=torch.bool)
    flags[2, 1] = True  # one agent of environment 2 resets its environment
    group = TensorDict({"lead": TensorDict({"_reset": flags}, batch_size=[3, 2])}, [3])
    assert layout.reset_ids(group).tolist() == [2]
    both = root.clone()
    both["lead"] = TensorDict({"_reset": flags}, batch_size=[3, 2])
    assert layout.reset_ids(both).tolist() == [1, 2]
    none = TensorDict({"_reset": torch.zeros(3, 1, dtype=torch.bool)}, batch_size=[3])
    assert layout.reset_ids(none).tolist() == []


def test_layout_scatters_reordered_groups_into_the_rows_of_their_type():
    layout = _split_env().layout
    lead = torch.arange(3 * 2, dtype=torch.float32).reshape(3, 2, 1) / 10
    rest = -lead
    td = TensorDict({"lead": {"action": lead}, "rest": {"action": rest}}, batch_size=[3])
    uav = layout.actions(td, "the env")["uav"]
    assert uav.shape == (3, 4, 1)
    assert np.array_equal(uav[:, [3, 0]], lead.numpy()) and np.array_equal(
        uav[:, [2, 1]], rest.numpy()
    )


@pytest.mark.parametrize(
    "entry, match",
    [
        (None, r"the env: no \('rest', 'action'\) entry"),
        (TensorDict({"x": torch.zeros(3, 2, 1)}, batch_size=[3, 2]), "must be a tensor, got"),
        (torch.zeros(3, 2, 1, dtype=torch.complex64), "group 'rest'"),
        (torch.zeros(3, 1, 1), r"group 'rest' have shape \(3, 1, 1\), expected \(3, 2, 1\)"),
    ],
)
def test_layout_refuses_a_bad_action_entry_naming_the_group(entry, match):
    layout = _split_env().layout
    td = TensorDict({"lead": {"action": torch.zeros(3, 2, 1)}}, batch_size=[3])
    if entry is not None:
        td["rest", "action"] = entry
    with pytest.raises(ValueError, match=match):
        layout.actions(td, "the env")
