"""The per-step path of the task layer: what a step checks once, the World built on first
access, the metrics of the fused pass, and the kernels' compiled entry points (each typed
once per reset), against the generic paths bit for bit."""

import copy
import pickle

import numpy as np
import pytest

from recon_env import ReconConfig, ReconParallelEnv
from recon_env.sim import kernels as kn
from recon_env.sim.kernels.compile import compiled_entry
from recon_env.task.hooks import OnBoardObservation, TeamReward
from recon_env.task.team import BatchedTeam

CFG = ReconConfig.paper(episode_steps=10**6)


class _GenericObs(OnBoardObservation):  # not the exact class: the generic hook path
    pass


class _GenericReward(TeamReward):
    pass


def _actions(team: BatchedTeam, rng: np.random.Generator, scale: float = 1.5) -> dict:
    """Random raw actions of every learner group, some outside the box (clipped)."""
    return {
        g: rng.uniform(-scale, scale, (team.B, len(team.names[g]), 2 if g == "ugv" else 1))
        for g in team.learners
    }


def _team(learners=("ugv", "uav"), batch=1, **kw) -> BatchedTeam:
    team = BatchedTeam(CFG, batch, learners=learners, normalize_actions=True, **kw)
    team.reset([np.random.default_rng(7 + b) for b in range(batch)])
    return team


@pytest.mark.parametrize("learners", [("ugv", "uav"), ("uav",)])
def test_team_step_checks_each_group_once(learners, monkeypatch):
    """The dtype and shape of each learner group are checked once per step (check_actions),
    not again in prepare; prepare alone still checks them."""
    team = _team(learners)
    calls = []
    original = BatchedTeam.group_actions

    def counted(self, group, actions):
        calls.append(group)
        return original(self, group, actions)

    monkeypatch.setattr(BatchedTeam, "group_actions", counted)
    team.step(_actions(team, np.random.default_rng(0)))
    assert calls == list(learners)
    calls.clear()
    team.prepare(learners[0], _actions(team, np.random.default_rng(1))[learners[0]])
    assert calls == [learners[0]]


@pytest.mark.parametrize(
    ("group", "bad", "match"),
    [
        ("ugv", np.zeros((1, 7, 2), complex), "ugv actions has dtype complex"),
        ("uav", np.zeros((1, 4)), r"uav actions have shape \(1, 4\)"),
        ("uav", np.zeros((4, 1)), r"uav actions have shape \(4, 1\)"),  # no broadcast
        ("ugv", np.array([["1", "2"]] * 7)[None], "ugv actions has dtype <U1"),
    ],
)
def test_team_step_still_refuses_bad_groups_and_leaves_state(group, bad, match):
    team = _team()
    before = pickle.dumps(team.core.__dict__)
    actions = {**_actions(team, np.random.default_rng(0)), group: bad}
    with pytest.raises(ValueError, match=match):
        team.step(actions)
    assert pickle.dumps(team.core.__dict__) == before


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_step_checked_refuses_non_finite_naming_the_agent(value):
    """step_checked skips the dtype and shape checks (done by the caller), not the finite
    check: the agent (and the environment when B > 1) is named, the state unchanged."""
    for batch, where in ((1, ""), (3, " in environment 2")):
        team = _team(batch=batch)
        before = pickle.dumps(team.core.__dict__)
        actions = _actions(team, np.random.default_rng(0))
        actions["ugv"][-1, 5, 1] = value
        with pytest.raises(ValueError, match=f"agent 'ugv_5'{where} is not finite"):
            team.step_checked(actions)
        assert pickle.dumps(team.core.__dict__) == before


def _layouts(a: np.ndarray) -> dict[str, np.ndarray]:
    """The same float64 values (B, n, dim) in the dtypes and layouts prepare reads as they
    are, and in those it converts first."""
    f32 = a.astype(np.float32)
    swapped = f32.astype(f32.dtype.newbyteorder())
    strided = np.empty((*f32.shape[:2], 2 * f32.shape[2]), np.float32)[..., ::2]
    strided[...] = f32
    readonly = f32.copy()
    readonly.setflags(write=False)
    unaligned = np.frombuffer(b"\0" + f32.tobytes(), np.float32, offset=1).reshape(f32.shape)
    return {
        "float32": f32, "float64": f32.astype(np.float64), "float16": f32.astype(np.float16),
        "int64": np.rint(f32).astype(np.int64), "big-endian": swapped, "strided": strided,
        "read-only": readonly, "unaligned": unaligned, "fortran": np.asfortranarray(f32),
    }  # fmt: skip


def test_prepare_reads_every_dtype_and_layout_as_its_float64_conversion():
    """prepare reads writable, aligned, C-contiguous float32 and float64 arrays without a
    copy and converts anything else first: the clipped, scaled actions and the clip flags
    are the bits of the float64 conversion either way, and a non-finite entry is named."""
    team = _team(batch=3)
    for group in team.learners:
        raw = _actions(team, np.random.default_rng(5), scale=2.0)[group]
        for name, arr in _layouts(raw).items():
            want = team.prepare(group, np.array(arr, dtype=np.float64))
            got = team.prepare(group, arr)
            assert got[0].dtype == np.float64 and got[0].shape == raw.shape, name
            np.testing.assert_array_equal(got[0], want[0], err_msg=name)
            np.testing.assert_array_equal(got[1], want[1], err_msg=name)
            assert got[1].any() and not got[1].all(), name  # some clipped, some not
        bad = raw.astype(np.float32)
        bad[2, 1, 0] = np.nan
        agent = team.names[group][1]
        with pytest.raises(ValueError, match=f"agent '{agent}' in environment 2 is not finite"):
            team.prepare(group, bad)


def test_world_is_built_on_access_from_its_own_step():
    team = _team()
    rng = np.random.default_rng(3)
    team.step(_actions(team, rng))
    first = team.world
    assert team.world is first  # one World per step
    k1 = int(first.k[0])
    np.testing.assert_array_equal(first.ugv_pos, team.core.ugv_pos)
    assert not first.ugv_pos.flags.writeable and not first.uav_avoiding.flags.writeable
    team.step(_actions(team, rng))
    team.step(_actions(team, rng))  # a step whose World nobody looks at
    second = team.world
    assert second is not first and int(second.k[0]) == k1 + 2
    assert int(first.k[0]) == k1  # the old World keeps its step's arrays
    with pytest.raises(RuntimeError, match="only available during the step"):
        first.ugv_obs  # noqa: B018 - the property raises
    np.testing.assert_array_equal(second.uav_pos, team.core.uav_pos)
    unset = BatchedTeam(CFG, 1)
    assert unset.world is None
    with pytest.raises(RuntimeError, match="reset"):
        unset.step({})


@pytest.mark.parametrize("learners", [("ugv", "uav"), ("uav",), ("ugv",)])
def test_fused_metrics_equal_the_generic_hook_path_bit_for_bit(learners):
    """metrics() read from the fused pass (no World built) equal those of a team whose
    hooks are subclasses (the World's kernels), and the World's own, for 30 steps."""
    fused = _team(learners)
    generic = _team(learners, observation_fn=_GenericObs(), reward_fn=_GenericReward())
    assert fused._out is not None and generic._out is None  # fused pass; World kernels
    rng = np.random.default_rng(5)
    for _ in range(30):
        actions = _actions(fused, rng)
        fused.step(actions)
        generic.step(copy.deepcopy(actions))
        a, b = fused.metrics(learners), generic.metrics(learners)
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
            assert not a[key].flags.writeable, key
        w = fused.world
        if "uav" in learners:
            np.testing.assert_array_equal(a["uav_min_separation"], w.uav_separation())
            np.testing.assert_array_equal(a["uav_avoiding"], w.uav_avoiding)
        if "ugv" in learners:
            np.testing.assert_array_equal(a["ugv_velocity_error"], w.ugv_velocity_error())
            np.testing.assert_array_equal(a["ugv_ages"], w.ugv_ages())
        for g in learners:
            np.testing.assert_array_equal(fused.rewards()[g], generic.rewards()[g])
            np.testing.assert_array_equal(
                fused.api_observations()[g], generic.api_observations()[g]
            )


def _trajectory(state: dict, steps: int = 40) -> list:
    env = ReconParallelEnv(config=CFG)
    env.reset(seed=0, options={"initial_state": state})
    rng = np.random.default_rng(11)
    out = []
    for _ in range(steps):
        acts = {a: rng.uniform(-1, 1, env.action_space(a).shape) for a in env.agents}
        obs, rew, _, _, infos = env.step(acts)
        plain = {a: {k: np.asarray(v).tolist() for k, v in i.items()} for a, i in infos.items()}
        out.append((env.state().tobytes(), [o.tobytes() for o in obs.values()], rew, plain))
    return out


def test_entry_points_follow_argument_types_that_change_after_a_reset():
    """The kernels' entry points are typed at the first call after a reset: an initial state
    of read-only or strided arrays (other numba types at that call than at the next ones)
    gives the trajectory of plain arrays, bit for bit; so does a second reset."""
    rng = np.random.default_rng(2)
    plain = {
        "ugv_pos": rng.uniform(-1, 1, (7, 2)),
        "ugv_vel": np.zeros((7, 2)),
        "uav_pos": np.array([[5.0, 5.0], [-5, 5], [5, -5], [-5, -5]]),
        "uav_heading": np.zeros(4),
    }
    frozen = {k: v.copy() for k, v in plain.items()}
    for v in frozen.values():
        v.setflags(write=False)
    strided = {k: np.repeat(v, 2, axis=0)[::2] for k, v in plain.items()}
    assert not strided["ugv_pos"].flags.c_contiguous
    reference = _trajectory(plain)
    assert _trajectory(frozen) == reference
    assert _trajectory(strided) == reference
    env = ReconParallelEnv(config=CFG)  # reset twice: the second episode is typed again
    env.reset(seed=0, options={"initial_state": frozen})
    env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
    assert {"advance", "outputs"} <= set(env.core._entries)
    env.reset(seed=0, options={"initial_state": plain})
    assert "advance" not in env.core._entries  # typed at the next step


def test_pickled_env_drops_the_entry_points_and_continues_identically():
    env = ReconParallelEnv(config=CFG)
    env.reset(seed=4)
    zeros = {a: np.zeros(env.action_space(a).shape) for a in env.agents}
    env.step(zeros)
    clone = pickle.loads(pickle.dumps(env))
    assert not clone.core._entries
    for _ in range(5):
        a, b = env.step(zeros), clone.step(zeros)
        assert [x.tobytes() for x in a[0].values()] == [x.tobytes() for x in b[0].values()]
        assert a[1:4] == b[1:4]
        assert [np.asarray(v).tolist() for i in a[4].values() for v in i.values()] == [
            np.asarray(v).tolist() for i in b[4].values() for v in i.values()
        ]


def test_kernel_entry_serial_below_the_parallel_threshold():
    """Kernel.entry: the serial build's compiled entry point below PARALLEL_MIN_BATCH (same
    result as the dispatching call), the dispatching call above; compiled_entry of a plain
    function (numba disabled) is the function."""
    x = np.array([1.0, np.nan, np.inf, 2.0])
    entry = kn.count_nonfinite.entry(1, (x,))
    assert entry is not None and entry(x) == kn.count_nonfinite(1, x) == 2
    big = kn.count_nonfinite.entry(kn.PARALLEL_MIN_BATCH, (x,))
    assert big(x) == 2

    def plain(a):
        return a + 1

    assert compiled_entry(plain, 1) is plain
