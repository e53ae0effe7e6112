"""The PettingZoo environments: API conformance, determinism, actions, observations, hooks."""

import copy
import dataclasses
import pickle
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pettingzoo
import pytest
from gymnasium import spaces
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    state_test,
)

import recon_env
import recon_env.envs.environment as env_module
from baselines import UAVReferencePolicy, UGVReferencePolicy
from recon_env import ReconConfig, ReconParallelEnv, TaskOptions, UnknownAgentError, simulate
from recon_env.task.hooks import UAVOrbitReward, World
from recon_env.task.infos import INFO_KEYS
from recon_env.task.team import BatchedTeam

SHORT = {"episode_steps": 60}
GRID = [
    {"learners": ("ugv", "uav")},
    {"learners": ("uav",), "graph": "ring"},
    {"learners": ("ugv",), "delay_compensation": False, "normalize_actions": True},
    {"learners": ("ugv", "uav"), "own_state": "current", "normalize_actions": True},
    {"learners": ("ugv", "uav"), "graph": "knearest", "knn_k": 2},
    {"packet_loss": 0.3, "ugv_failure": 1, "ugv_failure_step": 20, "uav_lost": 2},
]


def make(**kw):
    return ReconParallelEnv(**{**SHORT, **kw})


@pytest.mark.parametrize("kw", GRID)
def test_pettingzoo_parallel_api(kw):
    parallel_api_test(make(**kw), num_cycles=80)


@pytest.mark.parametrize("kw", GRID[:3])
def test_pettingzoo_aec_api(kw):
    api_test(recon_env.env(**SHORT, **kw), num_cycles=80)


@pytest.mark.parametrize("kw", GRID[:3])
def test_pettingzoo_seed_test(kw):
    parallel_seed_test(lambda: make(**kw), num_cycles=50)


def test_pettingzoo_max_cycles_and_state():
    max_cycles_test(env_module)
    state_test(recon_env.env(**SHORT), make())


@pytest.mark.slow
def test_pettingzoo_render(monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    render_test(lambda render_mode=None: recon_env.env(render_mode=render_mode, **SHORT))
    e = make(render_mode="rgb_array")
    e.reset(seed=0)
    frame = e.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # something was drawn
    e.close()


def test_registered_with_pettingzoo():
    """metadata["name"] in PettingZoo's style (no slash: a file name, not a folder), the
    registered id in metadata["id"], in both forms of both versions."""
    for env_id, name in (("recon_env/Recon-v1", "recon_v1"), ("recon_env/Recon-v0", "recon_v0")):
        par = pettingzoo.make("parallel", env_id, episode_steps=5)
        assert isinstance(par, ReconParallelEnv)
        assert (par.metadata["name"], par.metadata["id"]) == (name, env_id)
        aec = pettingzoo.make("aec", env_id, max_cycles=5)
        aec.reset(seed=0)
        assert aec.unwrapped.config.episode_steps == 5
        assert (aec.unwrapped.metadata["name"], aec.unwrapped.metadata["id"]) == (name, env_id)
        assert "/" not in name and name == Path(name).name and name.isidentifier()
    assert ReconParallelEnv.metadata["id"] == recon_env.ENV_ID == "recon_env/Recon-v1"
    assert ReconParallelEnv.metadata["name"] == env_module.ENV_NAMES[recon_env.ENV_ID]
    assert recon_env.ENV_ID_V0 == "recon_env/Recon-v0"
    # the v0 constructor does not change the class's metadata (one dict per instance)
    env_module.parallel_env_v0()
    assert ReconParallelEnv.metadata["name"] == "recon_v1"


# ---------------------------------------------------------------------- versions (v1, v0)
@pytest.mark.slow
def test_v1_normalizes_actions_and_v0_keeps_physical_boxes():
    """v1 (ReconParallelEnv itself, parallel_env(), env()) defaults to [-1, 1] boxes, the
    default of the Gymnasium views and the VecEnv; v0 keeps its physical boxes."""
    cfg = ReconConfig.paper()
    v1 = [
        ReconParallelEnv(),
        recon_env.parallel_env(),
        recon_env.env().unwrapped,
        pettingzoo.make("parallel", "recon_env/Recon-v1"),
    ]
    v0 = [
        env_module.parallel_env_v0(),
        env_module.env_v0().unwrapped,
        pettingzoo.make("parallel", "recon_env/Recon-v0"),
    ]
    for e in v1:
        assert e.normalize_actions
        assert e.action_space("ugv_0") == spaces.Box(-1, 1, (2,), np.float32)
        assert e.action_space("uav_0") == spaces.Box(-1, 1, (1,), np.float32)
    for e in v0:
        assert not e.normalize_actions and e.metadata["id"] == "recon_env/Recon-v0"
        box = spaces.Box(-cfg.alpha_max, cfg.alpha_max, (2,), np.float32)
        assert e.action_space("ugv_0") == box
        assert e.action_space("uav_0").high[0] == np.float32(cfg.omega_max) == 300.0
    # either default can be asked for explicitly, in either version
    assert not ReconParallelEnv(normalize_actions=False).normalize_actions
    assert env_module.parallel_env_v0(normalize_actions=True).normalize_actions
    assert env_module.parallel_env_v0(options=TaskOptions()).normalize_actions


@pytest.mark.slow
def test_v0_and_v1_fly_the_same_team():
    """The same physical actions through v0's boxes and scaled through v1's give the same
    trajectory; the reference policies read the box from the env (from_env)."""
    runs, kw = [], {"episode_steps": 200, "observation_dtype": np.float64}
    for e in (make(**kw), env_module.parallel_env_v0(**kw)):
        drive = reference_driver(e)
        obs = e.reset(seed=3)[0]
        while e.agents:
            obs = e.step(drive(obs))[0]
        runs.append((e.core.ugv_pos[0].copy(), e.core.uav_pos[0].copy()))
    np.testing.assert_allclose(runs[0][0], runs[1][0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(runs[0][1], runs[1][1], rtol=0, atol=1e-9)


@pytest.mark.parametrize("env_id", ["recon_env/Recon-v1", "recon_env/Recon-v0"])
def test_pettingzoo_api_of_each_registered_version(env_id):
    parallel_api_test(pettingzoo.make("parallel", env_id, **SHORT), num_cycles=80)
    api_test(pettingzoo.make("aec", env_id, **SHORT), num_cycles=80)


# ---------------------------------------------------------------------- options, keywords
def test_task_options_validated_at_construction():
    opts = TaskOptions()
    assert opts.normalize_actions and opts.observation_dtype == np.float32
    assert not opts.terminate_on_collision
    with pytest.raises(TypeError, match="bogus") as err:
        TaskOptions(bogus=1)
    for name in ("observation_fn", "reward_fn", "normalize_actions", "observation_dtype"):
        assert name in str(err.value)  # the valid keywords are listed
    with pytest.raises(TypeError, match="colision_radius"):
        opts.replace(ugv_colision_radius=1.0)
    bad = [
        ({"normalize_actions": "no"}, "normalize_actions"),
        ({"terminate_on_collision": np.nan}, "terminate_on_collision"),
        ({"ugv_collision_radius": -1.0}, "ugv_collision_radius"),
        ({"uav_collision_radius": np.inf}, "uav_collision_radius"),
        ({"uav_collision_radius": "0.1"}, "uav_collision_radius"),
        ({"ugv_collision_radius": True}, "ugv_collision_radius"),
        ({"ugv_collision_radius": 10**400}, "ugv_collision_radius"),
        ({"observation_dtype": np.int32}, "observation_dtype"),
        ({"observation_dtype": "bogus"}, "observation_dtype"),
        ({"reward_fn": "bogus"}, "reward_fn"),
        ({"observation_fn": "bogus"}, "observation_fn"),
    ]
    for kw, field in bad:
        with pytest.raises(ValueError, match=field):
            TaskOptions(**kw)
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.normalize_actions = False
    changed = opts.replace(observation_dtype="float64", ugv_collision_radius=1)
    assert changed.observation_dtype == np.float64 and changed.ugv_collision_radius == 1.0
    assert isinstance(changed.ugv_collision_radius, float)
    assert pickle.loads(pickle.dumps(changed)) == changed
    # BatchedTeam takes the object, or its fields as keywords, not both
    with pytest.raises(TypeError, match="not both"):
        BatchedTeam(ReconConfig.paper(), options=opts, normalize_actions=False)


def test_configuration_keywords_everywhere():
    """Every entry point takes task options and ReconConfig fields as keywords, and names an
    unknown keyword with the valid ones."""
    opts = TaskOptions(normalize_actions=False, observation_dtype=np.float64)
    e = ReconParallelEnv(options=opts, episode_steps=7, uav_collision_radius=0.5)
    assert e.config.episode_steps == 7 and e.options.uav_collision_radius == 0.5
    assert not e.normalize_actions and e.observation_space("uav_0").dtype == np.float64
    assert opts.uav_collision_radius == 0.02  # the caller's object is left as it was
    assert e._team.options is e.options
    for build in (
        lambda: ReconParallelEnv(bogus=3),
        lambda: recon_env.parallel_env(bogus=3),
        lambda: pettingzoo.make("parallel", "recon_env/Recon-v0", bogus=3),
        lambda: gymnasium.make("recon_env/UAVOrbit-v0", bogus=3),
    ):
        with pytest.raises(TypeError, match="bogus") as err:
            build()
        for listed in ("normalize_actions", "reward_fn", "episode_steps", "n_ugv"):
            assert listed in str(err.value)
    with pytest.raises(TypeError, match="options must be a TaskOptions"):
        ReconParallelEnv(options={"normalize_actions": True})
    with pytest.raises(ValueError, match="normalize_actions"):
        ReconParallelEnv(normalize_actions="yes")


def test_one_options_object_for_every_entry_point():
    """The same TaskOptions gives the same spaces in the ParallelEnv and the Gymnasium view."""
    for opts in (TaskOptions(), TaskOptions(normalize_actions=False, observation_dtype="float64")):
        par = ReconParallelEnv(options=opts, learners=("uav",))
        gym = gymnasium.make("recon_env/UAVOrbit-v0", options=opts).unwrapped
        assert gym.action_space == par.action_space("uav_0")
        assert gym.observation_space == par.observation_space("uav_0")
        assert gym.normalize_actions == par.normalize_actions == opts.normalize_actions


def test_infos_are_the_same_in_every_entry_point():
    """Same seed, same UAV actions: the ParallelEnv, the Gymnasium views and the VecEnv
    report the same per-agent infos, from one table (recon_env.task.infos.INFO_KEYS)."""
    from recon_env.envs.sb3 import make_vec_env

    zero, orbit_twin = make(learners=("uav",)), make(learners=("uav",))
    orbit = gymnasium.make("recon_env/UAVOrbit-v0", agent_index=2, **SHORT).unwrapped
    team = gymnasium.make("recon_env/UAVTeam-v0", **SHORT).unwrapped
    venv = make_vec_env("uav", n_envs=1, seed=6, info_metrics=True, **SHORT)
    venv.reset()
    p, t, v = zero.reset(seed=6)[1], team.reset(seed=6)[1], venv.reset_infos
    q, o = orbit_twin.reset(seed=6)[1], orbit.reset(seed=6)[1]
    omega_max = zero.config.omega_max
    for k in range(8):
        if k:
            p = zero.step({a: np.zeros(1) for a in zero.agents})[4]
            t = team.step(np.zeros(4, np.float32))[4]
            v = venv.step(np.zeros((4, 1), np.float32))[3]
            # the Gymnasium view flies the other UAVs on their reference controller
            ref = np.clip(orbit_twin._team.reference_actions("uav")[0] / omega_max, -1, 1)
            q = orbit_twin.step({f"uav_{m}": ref[m] if m != 2 else np.zeros(1) for m in range(4)})
            q, o = q[4], orbit.step(np.zeros(1, np.float32))[4]
        assert set(p["uav_2"]) == {"step", "action_clipped", *INFO_KEYS["uav"].values()}
        assert p["uav_0"]["step"] == k and o == q["uav_2"]
        for m in range(4):
            assert v[m] == {**p[f"uav_{m}"], "env_index": 0, "agent": f"uav_{m}"}
            for key, value in p[f"uav_{m}"].items():
                assert (t[key] if key == "step" else t[key][m]) == value
    ugv = make(learners=("ugv",))
    flock = gymnasium.make("recon_env/UGVFlock-v0", agent_index=4, **SHORT).unwrapped
    pi, fi = ugv.reset(seed=1)[1], flock.reset(seed=1)[1]
    assert set(pi["ugv_4"]) == set(fi) == {"step", "action_clipped", *INFO_KEYS["ugv"].values()}
    for key in fi:
        np.testing.assert_array_equal(fi[key], pi["ugv_4"][key])


# ---------------------------------------------------------------------- agent names
def test_unknown_agents_raise_a_named_error():
    e = make(learners=("uav",))
    e.reset(seed=0)
    calls = [
        lambda: e.observation_space("uav_9"),
        lambda: e.action_space("uav_9"),
        lambda: e.observation_layout("uav_9"),
        lambda: e.step({**{f"uav_{m}": np.zeros(1) for m in range(4)}, "uav_9": np.zeros(1)}),
        lambda: e.observation_space("ugv_0"),  # a real UGV, but not a learner here
        lambda: e.observation_space(3),
    ]
    before = pickle.dumps(e.core.__dict__)
    for call in calls:
        with pytest.raises(UnknownAgentError) as err:
            call()
        assert isinstance(err.value, KeyError) and isinstance(err.value, ValueError)
        assert "uav_0..uav_3" in str(err.value)  # the valid agents
        assert not str(err.value).startswith("'")  # KeyError's quoting is not applied
    assert pickle.dumps(e.core.__dict__) == before
    with pytest.raises(KeyError, match="'uav_9'"):
        e.observation_space("uav_9")
    with pytest.raises(ValueError, match="not a learner"):
        e.action_space("ugv_0")
    assert recon_env.UnknownAgentError is UnknownAgentError
    with pytest.raises(UnknownAgentError, match="none"):
        make(learners=()).observation_space("uav_0")


def test_actions_of_terminated_agents_are_ignored():
    """PettingZoo's aec_to_parallel convention: after ugv_2 fails, an action for it (any
    value) is accepted and ignored; unknown names are still errors."""
    kw = {"ugv_failure": 2, "ugv_failure_step": 5, "episode_steps": 30}
    runs = []
    for send_failed in (False, True, "nan"):
        e = make(**kw)
        e.reset(seed=4)
        rng = np.random.default_rng(0)
        out = []
        while e.agents:
            acts = {a: rng.uniform(-1, 1, e.action_space(a).shape) for a in e.possible_agents}
            if send_failed == "nan" and "ugv_2" not in e.agents:
                acts["ugv_2"] = np.full(2, np.nan)  # any value: it is not looked at
            live = acts if send_failed else {a: acts[a] for a in e.agents}
            out.append(e.step(live))
            if e.k >= 5:
                assert "ugv_2" not in e.agents
        runs.append(out)
        if send_failed == "nan":
            e.reset(seed=4)
            for _ in range(6):
                e.step({a: np.zeros(e.action_space(a).shape) for a in e.possible_agents})
            before = pickle.dumps(e.core.__dict__)
            with pytest.raises(UnknownAgentError, match="ugv_7"):
                e.step({**{a: np.zeros(e.action_space(a).shape) for a in e.agents}, "ugv_7": 0})
            assert pickle.dumps(e.core.__dict__) == before
    assert len(runs[0]) == 30
    assert_same(runs[0], runs[1])
    assert_same(runs[0], runs[2])


# ---------------------------------------------------------------------- action dtypes
def test_actions_must_be_real_numbers():
    """Complex numbers, numeric strings, datetime64 and objects are not actions: ValueError
    naming the agent, no warning, the state unchanged; ints and bools (0/1) are fine."""
    e = make()
    e.reset(seed=0)
    good = {a: np.zeros(e.action_space(a).shape, np.float32) for a in e.agents}
    before = pickle.dumps(e.core.__dict__)
    cases = [
        ("ugv_3", np.array([1.0 + 2.0j, 0.0])),
        ("uav_1", np.array([0.5 + 0j])),
        ("ugv_0", ["1.5", "0.0"]),
        ("uav_2", np.array(["1.5"])),
        ("uav_0", np.array(["2026-01-01"], dtype="datetime64[D]")),
        ("ugv_6", np.array([np.timedelta64(1, "s"), np.timedelta64(2, "s")])),
        ("ugv_1", np.array([0.1, 0.2], dtype=object)),
        ("uav_3", [None]),
        ("ugv_4", [b"1", b"0"]),
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. numpy's ComplexWarning would be a failure
        for agent, action in cases:
            with pytest.raises(ValueError, match=agent):
                e.step({**good, agent: action})
            assert pickle.dumps(e.core.__dict__) == before
    ints = {**good, "ugv_0": np.array([1, -1]), "uav_0": [0], "ugv_1": np.array([0, 1], np.uint8)}
    ints.update({"ugv_5": np.array([True, False]), "uav_3": [True]})
    floats = {**good, "ugv_0": np.array([1.0, -1.0]), "uav_0": [0.0], "ugv_1": np.array([0.0, 1])}
    floats.update({"ugv_5": np.array([1.0, 0.0]), "uav_3": [1.0]})
    twin = copy.deepcopy(e)
    assert_same(e.step(ints), twin.step(floats))
    every_bool = {a: np.ones(e.action_space(a).shape, bool) for a in e.agents}  # the fast path
    every_one = {a: np.ones(e.action_space(a).shape) for a in e.agents}
    assert_same(e.step(every_bool), twin.step(every_one))


def test_agents_and_learners():
    assert make().possible_agents == [f"ugv_{i}" for i in range(7)] + [f"uav_{m}" for m in range(4)]
    assert make(learners=("uav",)).possible_agents == [f"uav_{m}" for m in range(4)]
    replay = make(learners=())
    obs, _ = replay.reset(seed=0)
    assert obs == {} and replay.agents == []
    for _ in range(60):
        replay.step({})
    with pytest.raises(RuntimeError, match="reset"):
        replay.step({})
    with pytest.raises(ValueError, match="learners"):
        make(learners=("ugv", "boat"))
    with pytest.raises(TypeError, match="bogus"):
        make(bogus=3)
    with pytest.raises(ValueError, match=r"ReconConfig\.T"):
        make(T=-1.0)


def rollout(e, policy_for, seed, steps=None):
    """Observations, rewards, terminations, truncations, infos of a whole episode."""
    out = [e.reset(seed=seed)]
    obs = out[0][0]
    while e.agents and (steps is None or len(out) <= steps):
        actions = {a: policy_for(a, obs[a]) for a in e.agents}
        step = e.step(actions)
        obs = step[0]
        out.append(step)
    return out


def assert_same(x, y, path="root"):
    if isinstance(x, dict):
        assert x.keys() == y.keys(), path
        for key in x:
            assert_same(x[key], y[key], f"{path}.{key}")
    elif isinstance(x, tuple | list):
        assert len(x) == len(y), path
        for i, (a, b) in enumerate(zip(x, y, strict=True)):
            assert_same(a, b, f"{path}[{i}]")
    elif isinstance(x, np.ndarray):
        np.testing.assert_array_equal(x, y, err_msg=path)
    else:
        assert x == y, path


def test_full_episode_determinism():
    rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
    e1, e2 = make(episode_steps=300), make(episode_steps=300)
    spaces = {a: e1.action_space(a) for a in e1.possible_agents}
    ep1 = rollout(e1, lambda a, o: rng_a.uniform(-1, 1, spaces[a].shape) * spaces[a].high, 3)
    ep2 = rollout(e2, lambda a, o: rng_b.uniform(-1, 1, spaces[a].shape) * spaces[a].high, 3)
    assert len(ep1) == 301
    assert_same(ep1, ep2)
    # a different seed gives a different episode
    ep3 = rollout(make(episode_steps=5), lambda a, o: np.zeros(spaces[a].shape), 4)
    assert not np.array_equal(ep3[0][0]["ugv_0"], ep1[0][0]["ugv_0"])


def reference_driver(e):
    """All agents on their reference policies, one batched predict per group."""
    pol = {"ugv": UGVReferencePolicy.from_env(e), "uav": UAVReferencePolicy.from_env(e)}

    def act(obs):
        out = {}
        for g, p in pol.items():
            names = [a for a in e.agents if a.startswith(g)]
            if names:
                out.update(zip(names, p.predict(np.stack([obs[a] for a in names]))[0], strict=True))
        return out

    return act


@pytest.mark.parametrize(
    "overrides",
    [{}, {"graph": "ring", "own_state": "current"}, {"delay_compensation": False}],
)
@pytest.mark.slow
def test_reference_policies_reproduce_simulate(overrides):
    cfg = ReconConfig.paper(episode_steps=1500, **overrides)
    e = ReconParallelEnv(cfg, observation_dtype=np.float64, normalize_actions=True)
    pos = []
    drive = reference_driver(e)
    obs = e.reset(seed=2)[0]
    while e.agents:
        obs = e.step(drive(obs))[0]
        pos.append((e.core.ugv_pos[0].copy(), e.core.uav_pos[0].copy()))
    ref = simulate(cfg, seed=2)
    ugv = np.array([p[0] for p in pos])
    uav = np.array([p[1] for p in pos])
    np.testing.assert_allclose(ugv, ref.ugv_pos[1:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(uav, ref.uav_pos[1:], rtol=0, atol=1e-9)


def test_autopilot_group_is_the_reference_controller():
    cfg = ReconConfig.paper(episode_steps=400)
    e = ReconParallelEnv(cfg, learners=("uav",), observation_dtype=np.float64)
    drive = reference_driver(e)
    obs = e.reset(seed=5)[0]
    while e.agents:
        obs = e.step(drive(obs))[0]
    ref = simulate(cfg, seed=5)
    np.testing.assert_array_equal(e.core.ugv_pos[0], ref.ugv_pos[-1])
    np.testing.assert_allclose(e.core.uav_pos[0], ref.uav_pos[-1], rtol=0, atol=1e-9)


@pytest.mark.slow
def test_float32_reference_rollout_stays_close():
    e = make(episode_steps=3000)
    drive = reference_driver(e)
    obs = e.reset(seed=0)[0]
    infos = {}
    while e.agents:
        obs, _, _, _, infos = e.step(drive(obs))
        for a, o in obs.items():
            assert e.observation_space(a).contains(o), a
    assert all(abs(infos[f"uav_{m}"]["radius_error"]) < 0.05 for m in range(4))


def test_observations_in_space_and_layout():
    e = make(episode_steps=200)
    rng = np.random.default_rng(0)
    obs = e.reset(seed=1)[0]
    while e.agents:
        for a, o in obs.items():
            assert o.dtype == np.float32 and np.all(np.isfinite(o))
            assert e.observation_space(a).contains(o), a
        acts = {a: e.action_space(a).sample() * rng.uniform() for a in e.agents}
        obs = e.step(acts)[0]
    lay = e.observation_layout("ugv_3")
    assert lay["nbr_mask"].stop - lay["nbr_mask"].start == 6
    assert sum(s.stop - s.start for s in lay.values()) == e.observation_space("ugv_3").shape[0]
    ulay = e.observation_layout("uav_0")
    assert sum(s.stop - s.start for s in ulay.values()) == e.observation_space("uav_0").shape[0]


def test_observation_content_is_on_board_data():
    cfg = ReconConfig.paper(graph="ring", delay_compensation=False)
    e = ReconParallelEnv(cfg, observation_dtype=np.float64)
    obs = e.reset(seed=0)[0]
    for _ in range(9):
        obs = e.step({a: np.zeros(e.action_space(a).shape) for a in e.agents})[0]
    core, lay = e.core, e.observation_layout("ugv_0")
    o = obs["ugv_0"]
    # UGV 0 on a ring of 7 has 2 slots: its neighbours 1 and 6, in index order
    assert lay["nbr_mask"].stop - lay["nbr_mask"].start == 2
    np.testing.assert_array_equal(o[lay["nbr_mask"]], [1, 1])
    tab_pos, tab_stamp = core.tab_pos, core.tab_stamp
    for q, j in enumerate((1, 6)):
        np.testing.assert_allclose(
            o[lay["nbr_pos"]].reshape(2, 2)[q], tab_pos[0, 0, j] - core.ugv_pos[0, 0]
        )
        assert o[lay["nbr_age"]][q] == core.k[0] - tab_stamp[0, 0, j]
    ulay = e.observation_layout("uav_1")
    u = obs["uav_1"]
    np.testing.assert_allclose(u[ulay["delta"]], core.uav_pos[0, 1] - core.chat[0])
    assert u[ulay["radius"]][0] == cfg.d[1]


def test_bad_actions_raise_and_leave_state_unchanged():
    e = make()
    e.reset(seed=0)
    good = {a: np.zeros(e.action_space(a).shape, np.float32) for a in e.agents}
    before = pickle.dumps(e.core.__dict__)
    cases = [
        ({**good, "ugv_2": np.array([np.nan, 0.0])}, "ugv_2"),
        ({**good, "uav_1": np.array([np.inf])}, "uav_1"),
        ({**good, "ugv_0": np.zeros(3)}, "ugv_0"),
        ({**good, "uav_0": np.zeros((1, 1))}, "uav_0"),
        ({k: v for k, v in good.items() if k != "uav_3"}, "uav_3"),
        ({**good, "uav_9": np.zeros(1)}, "uav_9"),
        ({**good, "ugv_1": "fast"}, "ugv_1"),
    ]
    for actions, agent in cases:
        with pytest.raises(ValueError, match=agent):
            e.step(actions)
        assert pickle.dumps(e.core.__dict__) == before
    ugv_only = make(learners=("uav",))
    ugv_only.reset(seed=0)
    with pytest.raises(ValueError, match="ugv_0"):
        ugv_only.step({"ugv_0": np.zeros(2), **{f"uav_{m}": np.zeros(1) for m in range(4)}})


def test_out_of_bounds_actions_are_clipped_and_flagged():
    e = make(normalize_actions=True)
    e.reset(seed=0)
    acts = {a: np.zeros(e.action_space(a).shape, np.float32) for a in e.agents}
    acts["uav_2"] = np.array([3.0], np.float32)
    acts["ugv_4"] = np.array([0.5, -2.0], np.float32)
    _, _, _, _, infos = e.step(acts)
    assert infos["uav_2"]["action_clipped"] and infos["ugv_4"]["action_clipped"]
    assert not infos["uav_0"]["action_clipped"]
    assert infos["uav_2"]["omega"] == e.config.omega_max  # 1.0 * omega_max
    np.testing.assert_allclose(e.world.ugv_alpha[0, 4], [0.5e4, -1e4])


@pytest.mark.slow
def test_pickle_and_deepcopy_continue_identically():
    e = make(episode_steps=120)
    rng = np.random.default_rng(0)
    e.reset(seed=9)
    for _ in range(40):
        e.step({a: e.action_space(a).sample() * 0.1 for a in e.agents})
    clones = [copy.deepcopy(e), pickle.loads(pickle.dumps(e))]
    actions = [
        {a: rng.uniform(-1, 1, e.action_space(a).shape) * e.action_space(a).high for a in e.agents}
        for _ in range(80)
    ]
    runs = []
    for env in [e, *clones]:
        runs.append([env.step(acts) for acts in actions])
    assert_same(runs[0], runs[1])
    assert_same(runs[0], runs[2])
    assert e.agents == []


def test_truncation_and_collision_termination():
    e = make(episode_steps=10)
    e.reset(seed=0)
    for _ in range(10):
        _, _, term, trunc, _ = e.step({a: np.zeros(e.action_space(a).shape) for a in e.agents})
    assert all(trunc.values()) and not any(term.values()) and e.agents == []
    state = {
        "ugv_pos": np.array([[0.0, 0.0], [0.03, 0.0], [1.0, 0.0], [0, 1], [1, 1], [2, 0], [0, 2]]),
        "ugv_vel": np.zeros((7, 2)),
        "uav_pos": np.array([[5.0, 5.0], [-5, 5], [5, -5], [-5, -5]]),
        "uav_heading": np.zeros(4),
    }
    c = make(terminate_on_collision=True)
    c.reset(seed=0, options={"initial_state": state})
    _, _, term, trunc, _ = c.step({a: np.zeros(c.action_space(a).shape) for a in c.agents})
    assert all(term.values()) and not any(trunc.values()) and c.agents == []


@pytest.mark.slow
def test_hooks_custom_observation_and_reward():
    from gymnasium import spaces

    class Positions:
        def spaces(self, config):
            return {
                "ugv": spaces.Box(-1e3, 1e3, (2,), np.float64),
                "uav": spaces.Box(-1e3, 1e3, (2,), np.float64),
            }

        def __call__(self, world: World):
            with pytest.raises(ValueError):
                world.ugv_pos[0, 0, 0] = 1.0  # the view is read-only
            return {"ugv": world.ugv_pos, "uav": world.uav_pos}

    def pay_k(world: World):
        return {"uav": np.broadcast_to(world.k[:, None] * 1.0, world.uav_heading.shape)}

    e = make(observation_fn=Positions(), reward_fn=pay_k)
    obs, _ = e.reset(seed=0)
    assert obs["uav_0"].shape == (2,) and e.observation_space("ugv_0").shape == (2,)
    np.testing.assert_allclose(obs["uav_0"], e.core.uav_pos[0, 0], rtol=1e-6)
    _, rew, _, _, _ = e.step({a: np.zeros(e.action_space(a).shape) for a in e.agents})
    assert rew["uav_0"] == 1.0 and rew["ugv_0"] == 0.0
    with pytest.raises(NotImplementedError):
        e.observation_layout("ugv_0")
    with pytest.raises(ValueError, match="unknown name"):
        make(reward_fn="bogus")
    shared = make(reward_fn=UAVOrbitReward(shared=True, w_radius=2.0), learners=("uav",))
    shared.reset(seed=0)
    _, rew, _, _, _ = shared.step({a: np.zeros(1) for a in shared.agents})
    assert len(set(rew.values())) == 1 and rew["uav_0"] < 0


@pytest.mark.slow
def test_builtin_rewards_prefer_the_reference_controller():
    """The analytic controllers earn more than doing nothing under the built-in rewards."""
    totals = {}
    for name in ("reference", "zero"):
        e = make(episode_steps=1500, reward_fn="default")
        drive = reference_driver(e) if name == "reference" else None
        obs = e.reset(seed=4)[0]
        total = dict.fromkeys(e.possible_agents, 0.0)
        while e.agents:
            zero = {a: np.zeros(e.action_space(a).shape) for a in e.agents}
            acts = drive(obs) if drive else zero
            obs, rew, _, _, _ = e.step(acts)
            for a, r in rew.items():
                total[a] += r
        totals[name] = total
    for group in ("ugv", "uav"):
        ref = sum(v for a, v in totals["reference"].items() if a.startswith(group))
        zero = sum(v for a, v in totals["zero"].items() if a.startswith(group))
        assert ref > zero, group


# ---------------------------------------------------------------------- reset options
@pytest.mark.parametrize("options", ["garbage", "", 0, 1.5, ["initial_state"], ("a", "b"), b"x"])
def test_reset_options_of_the_wrong_type_name_options(options):
    """Not None and not a dict: a TypeError naming ``options`` in every single-environment
    entry point, before anything changes."""
    par = make()
    par.reset(seed=0)
    before = par.core.ugv_pos.copy()
    gym = gymnasium.make("recon_env/UAVOrbit-v0", **SHORT).unwrapped
    for env, what in ((par, "ReconParallelEnv.reset"), (gym, "ReconSingleAgentEnv.reset")):
        with pytest.raises(TypeError, match=rf"^{what}: options must be None or a dict"):
            env.reset(seed=1, options=options)
    np.testing.assert_array_equal(par.core.ugv_pos, before)
    par.step({a: par.action_space(a).sample() * 0 for a in par.agents})  # still running


@pytest.mark.parametrize("state", ["garbage", 3, [[0.0, 0.0]]])
def test_reset_initial_state_of_the_wrong_type_names_it(state):
    for env in (make(), gymnasium.make("recon_env/UAVOrbit-v0", **SHORT).unwrapped):
        with pytest.raises(TypeError, match=r"options\['initial_state'\] must be a dict"):
            env.reset(seed=0, options={"initial_state": state})


def test_reset_options_unknown_keys_warn_and_none_or_empty_are_accepted():
    for env in (make(), gymnasium.make("recon_env/UAVOrbit-v0", **SHORT).unwrapped):
        a = env.reset(seed=3, options=None)[0]
        b = env.reset(seed=3, options={})[0]
        with pytest.warns(UserWarning, match=r"options: ignoring unknown keys 'bogus', 7"):
            c = env.reset(seed=3, options={"bogus": 1, 7: 2})[0]  # mixed key types sort
        for x in (b, c):
            if isinstance(a, dict):
                assert all(np.array_equal(a[k], x[k]) for k in a)
            else:
                np.testing.assert_array_equal(a, x)


# ---------------------------------------------------------------------- unknown keywords
@pytest.mark.parametrize("keyword", ["frameskip", "render_fps", "agent_idx"])
def test_unknown_keywords_raise_in_pythons_wording(keyword):
    """Wrappers (TorchRL's GymEnv) read Python's own wording of an unknown keyword."""
    for build, entry in (
        (lambda: gymnasium.make("recon_env/UAVOrbit-v0", **{keyword: 4}), "ReconSingleAgentEnv"),
        (lambda: ReconParallelEnv(**{keyword: 4}), "ReconParallelEnv"),
    ):
        with pytest.raises(TypeError) as err:
            build()
        msg = str(err.value)
        assert msg.startswith(f"{entry}() got an unexpected keyword argument '{keyword}'")
        assert "episode_steps" in msg  # and the valid ones are listed


def _zero_actions(env):
    return {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}


@pytest.mark.parametrize("kw", [{}, {"learners": ("uav",)}, GRID[-1]])
def test_arrays_handed_out_are_never_written_by_later_steps(kw):
    """The step's outputs are recycled only where nothing refers to them: what a caller
    keeps (returned observations, state arrays of the core, a World, a view) stays as it
    was, whatever the later steps, and the run is the same as one keeping nothing."""
    env, ref = ReconParallelEnv(**kw, **SHORT), ReconParallelEnv(**kw, **SHORT)
    env.reset(seed=3)
    ref.reset(seed=3)
    kept = []
    for k in range(12):
        obs = env.step(_zero_actions(env))[0]
        ref_obs = ref.step(_zero_actions(ref))[0]
        core, world = env.core, env.world
        held = {
            "obs": obs,
            "ugv_pos": core.ugv_pos,
            "uav_view": core.uav_pos[0],  # a view: its base is referred to
            "chat": core.chat,
            "world_alpha": world.ugv_alpha,
            "avoiding": world.uav_avoiding,
        }
        if k % 3 == 0:
            kept.append((held, copy.deepcopy(held)))
        for a in obs:  # the same bits as a run whose caller keeps nothing
            np.testing.assert_array_equal(obs[a], ref_obs[a])
    for held, snapshot in kept:
        for name, value in held.items():
            if name == "obs":
                for a in value:
                    np.testing.assert_array_equal(value[a], snapshot[name][a], err_msg=a)
            else:
                np.testing.assert_array_equal(value, snapshot[name], err_msg=name)


def test_a_steady_loop_recycles_the_step_arrays():
    """With nothing kept, the core's and the fused pass's outputs of step k are the arrays
    of step k - 2 (no allocation in a steady loop); a kept one is replaced by a new one."""
    env = ReconParallelEnv(**SHORT)
    env.reset(seed=0)
    acts = _zero_actions(env)
    ids = []
    for _ in range(6):
        env.step(acts)
        ids.append((id(env.core.ugv_pos), id(env._team._out.ugv_obs)))
    assert ids[2] == ids[0] and ids[3] == ids[1] and ids[4] == ids[2]
    assert ids[0] != ids[1]
    held = env.core.ugv_pos, env._team._out.ugv_obs  # kept: never reused
    env.step(acts)
    env.step(acts)
    assert env.core.ugv_pos is not held[0] and env._team._out.ugv_obs is not held[1]


def test_array_pool_pickles_empty_and_never_hands_out_a_referenced_array():
    from recon_env.sim.core import ArrayPool

    plan = (((3, 2), np.dtype(np.float64)), ((3,), np.dtype(np.bool_)))
    pool = ArrayPool()
    first = pool.take(plan)
    pool.take(plan)
    again = pool.take(plan)  # `first` is still referred to: new arrays
    assert all(a is not b for a, b in zip(first, again, strict=True))
    assert [(a.shape, a.dtype) for a in again] == list(plan)
    view = again[0][1:]  # a view keeps its base from being recycled
    free_id = id(again[1])  # alive in the pool: the id stays its own
    del again
    pool.take(plan)  # the second take's arrays, free: recycled
    third = pool.take(plan)  # the third's: one kept by the view, one free
    assert third[0] is not view.base and id(third[1]) == free_id
    clone = pickle.loads(pickle.dumps(pool))
    assert clone._spare == () and clone._last == ()
    assert copy.deepcopy(pool)._last == ()
