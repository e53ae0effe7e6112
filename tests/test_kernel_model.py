"""The kernel data model: layouts, packed parameters and state tables declared once
(recon_env.sim.kernels.params), the kernels' tables handed over by name, the hooks' compiled
forms, the one registry of observation names, and trajectories bit for bit as recorded."""

import dataclasses
import hashlib
from operator import attrgetter

import numpy as np
import pytest

from recon_env import ReconConfig, ReconCore
from recon_env.sim import kernels as kn
from recon_env.sim.conditions import ConditionDistribution, EnvConditions
from recon_env.sim.core import kernel_params, ugv_slots
from recon_env.task.body_frame import INPUT_OBSERVATIONS, OBS_TRANSFORMS, UAVBodyFrameObservation
from recon_env.task.hooks import (
    OBSERVATIONS,
    Compiled,
    OnBoardObservation,
    ShapedUAVReward,
    TeamReward,
    UAVOrbitReward,
    UGVFlockReward,
    compiled_form,
    observation_names,
    register_observation,
)
from recon_env.task.observations import uav_layout, uav_limits, ugv_layout, ugv_limits
from recon_env.task.team import BatchedTeam


# ---------------------------------------------------------------------- packed parameters
def test_packed_parameters_are_the_configuration_fields_by_name():
    cfg = ReconConfig.paper(packet_loss=0.25, jammed_ugv=3, forget_after=9, uav_lost=1,
                            avoidance_trigger="distance", own_state="current")  # fmt: skip
    fields = {f.name for f in dataclasses.fields(ReconConfig)}
    for p in kn.FLOAT_PARAMS:
        assert p.name in fields, p.name  # named as the configuration field it packs
    prm, ip = kernel_params(cfg)
    assert prm.shape == (kn.N_FLOAT_PARAMS,) and ip.dtype == np.int64
    for name in kn.P._fields:
        assert prm[getattr(kn.P, name)] == getattr(cfg, name)
    assert ip[kn.I.jammed_ugv] == 3 and ip[kn.I.uav_lost] == 1 and ip[kn.I.ugv_failure] == -1
    assert ip[kn.I.forget] == 1 and ip[kn.I.forget_after] == 9 and ip[kn.I.cpa] == 0
    assert ip[kn.I.own_current] == 1 and ip[kn.I.has_faults] == 1
    assert len(set(kn.P)) == len(kn.P) == kn.N_FLOAT_PARAMS  # distinct indices 0..n-1
    assert sorted(kn.I) == list(range(kn.N_INT_PARAMS))


# ---------------------------------------------------------------------- observation rows
@pytest.mark.parametrize("graph", ["complete", "ring"])
def test_row_offsets_slices_and_bounds_come_from_one_declaration(graph):
    cfg = ReconConfig.paper(graph=graph)
    S, J = ugv_slots(cfg), cfg.n_uav - 1
    o_pos, o_vel, o_cen, o_age, o_mask, D = kn.ugv_offsets(S)
    lay = ugv_layout(cfg)
    assert (lay["nbr_pos"].start, lay["nbr_vel"].start, lay["nbr_cen"].start) == (
        o_pos, o_vel, o_cen)  # fmt: skip
    assert (lay["nbr_age"].start, lay["nbr_mask"].start, D) == (o_age, o_mask, kn.UGV_OBS.dim(S))
    assert lay["cen"] == slice(kn.UGV_OWN.cen, kn.UGV_OWN.cen + 2)
    assert ugv_limits(cfg)[0].size == D
    a_pos, a_vel, a_mask, AD = kn.uav_offsets(J)
    lay = uav_layout(cfg)
    assert (lay["other_pos"].start, lay["other_vel"].start, lay["other_mask"].start) == (
        a_pos, a_vel, a_mask)  # fmt: skip
    assert AD == kn.UAV_OBS.dim(J) == uav_limits(cfg)[0].size
    lo, hi = uav_limits(cfg)
    assert (lo[lay["heading"]] == -1).all() and (hi[lay["other_vel"]] == cfg.V).all()
    assert kn.UAV_BODY.dim(J) == kn.UAV_BODY_OWN + kn.UAV_BODY_SLOT * J


def test_a_layout_refuses_bad_declarations():
    f = kn.ObsField
    with pytest.raises(ValueError, match="before the slot fields"):
        kn.Layout("X", (f("a", 1, "slot", "m", ""), f("b", 1, "own", "m", "")))
    with pytest.raises(ValueError, match="used twice"):
        kn.Layout("X", (f("a", 1, "own", "m", ""), f("a", 2, "own", "m", "")))
    with pytest.raises(ValueError, match="kinds"):
        kn.Layout("X", (f("a", 1, "own", "m", ""), f("b", 1, "slots", "m", "")))


# ---------------------------------------------------------------------- state tables
def test_the_core_hands_each_kernel_its_tables_by_name():
    core = ReconCore(ReconConfig.paper(), 2)
    core.reset([np.random.default_rng(b) for b in range(2)])
    for t in kn.TABLES:  # every declared table is an array of the core, of its dtype
        assert np.asarray(getattr(core, t.name)).dtype == np.dtype(t.dtype), t.name
    for name, kernel in ReconCore.KERNELS.items():
        assert ReconCore.KERNEL_ARGS[name] == kn.state_block(kernel)
        assert set(ReconCore.KERNEL_ARGS[name]) <= kn.TABLE_NAMES
    # the advance kernel takes the fault draws under the core's names
    assert {"ugv_fail_at", "uav_lost_at"} <= set(ReconCore.KERNEL_ARGS["advance"])

    @kn.Kernel
    def probe(out, ugv_vel, k, ugv_pos):  # any order: the tables come by name
        out[0], out[1], out[2] = ugv_pos[1, 0, 0], ugv_vel[1, 0, 0], k[1]

    out = np.zeros(3)
    probe(2, out, *attrgetter(*kn.state_block(probe))(core))
    assert out.tolist() == [core.ugv_pos[1, 0, 0], core.ugv_vel[1, 0, 0], core.k[1]]


def _split_by_fail_at(k, fail_at, ugv_fail_at, out):  # the old name at the boundary
    out[0] = k[0]


def _split_by_pos(k, pos, ugv_fail_at, out):  # a table under a kernel-local name
    out[0] = k[0]


def _split_by_typo(k, ugv_pos_, ugv_fail_at, out):  # a misspelt table
    out[0] = k[0]


@pytest.mark.parametrize(
    ("fn", "stray"),
    [(_split_by_fail_at, "fail_at"), (_split_by_pos, "pos"), (_split_by_typo, "ugv_pos_")],
)
def test_a_kernel_whose_tables_are_split_by_another_name_is_refused(fn, stray):
    """A misnamed (or swapped-in) parameter inside the block of tables cannot be bound."""
    kernel = kn.Kernel(fn)
    with pytest.raises(TypeError, match=rf"{fn.__name__}: .*{stray!r}"):
        kn.state_block(kernel)


def test_a_table_named_twice_is_refused():
    class Fake:
        __name__ = "twice"
        params = ("k", "ugv_pos", "k")

    with pytest.raises(TypeError, match="twice"):
        kn.state_block(Fake())


# ---------------------------------------------------------------------- compiled forms
class _Sub(OnBoardObservation):
    """A subclass: may compute anything, so not compiled."""


class _SubDeclared(OnBoardObservation):
    def compiled(self):
        return {"ugv": Compiled("default"), "uav": Compiled("default")}


class _BadForm(OnBoardObservation):
    def compiled(self):
        return {"uav": Compiled("no_such_kernel")}


def test_hooks_declare_their_compiled_form():
    assert set(compiled_form(OnBoardObservation(), "observation")) == {"ugv", "uav"}
    assert compiled_form(UAVBodyFrameObservation(), "observation")["uav"].kernel == "uav_body"
    assert compiled_form(_Sub(), "observation") == {}
    assert compiled_form(object(), "observation") == {}  # no compiled(): the generic path
    form = compiled_form(TeamReward(uav=ShapedUAVReward(w_rate=0.5)), "reward")
    assert form["uav"].kernel == "uav_shaped" and form["ugv"].kernel == "ugv_flock"
    assert form["uav"].weights[kn.SHAPED_W.w_rate] == 0.5
    assert compiled_form(UAVOrbitReward(shared=True), "reward")["uav"].finish is not None
    assert compiled_form(TeamReward(ugv=lambda w: {}), "reward") == {}  # one part generic
    with pytest.raises(ValueError, match=r"_BadForm\.compiled.*no_such_kernel"):
        compiled_form(_BadForm(), "observation")
    with pytest.raises(ValueError, match="UGVFlockReward"):
        compiled_form(UGVFlockReward(), "observation")  # a reward kernel is no observation


def test_the_team_fuses_what_the_hooks_declare_and_nothing_else():
    cfg = ReconConfig.paper()
    fused = BatchedTeam(cfg, 1, observation_fn=_SubDeclared())
    plain = BatchedTeam(cfg, 1, observation_fn=_Sub())
    assert fused._fused_obs and not plain._fused_obs
    for team in (fused, plain):
        team.reset([np.random.default_rng(0)])
        team.step({g: team.reference_actions(g) for g in team.learners})
    for g in ("ugv", "uav"):
        np.testing.assert_array_equal(
            fused.api_observations()[g], plain.api_observations()[g]
        )  # fmt: skip


# ---------------------------------------------------------------------- the registry
@pytest.mark.parametrize("name", ["", "..", "a+b", "x=1", "Upper", "9lives", "a/b", "a" * 65,
                                  " default", 3, None])  # fmt: skip
def test_register_observation_refuses_bad_names(name):
    before = dict(OBSERVATIONS)
    with pytest.raises(ValueError, match="register_observation"):
        register_observation(name, OnBoardObservation)
    assert before == OBSERVATIONS


def test_register_observation_refuses_a_taken_name_and_bad_arguments():
    before = dict(OBSERVATIONS)
    with pytest.raises(ValueError, match="already registered"):
        register_observation("uav_body", OnBoardObservation)
    with pytest.raises(ValueError, match="factory is not callable"):
        register_observation("fresh_name", "OnBoardObservation")
    with pytest.raises(ValueError, match="transform is not callable"):
        register_observation("fresh_name", OnBoardObservation, transform="identity")
    with pytest.raises(ValueError, match="input 'nowhere'"):
        register_observation("fresh_name", OnBoardObservation, transform=print, input="nowhere")
    register_observation("uav_body", UAVBodyFrameObservation, transform=OBS_TRANSFORMS["uav_body"])
    assert before == OBSERVATIONS  # the same registration again changes nothing


def test_one_registry_feeds_every_consumer():
    """A hook registered with a transform is known to the environments, the policy files,
    the trainers and BenchMARL at once; without one, to the environments only."""
    from recon_env.policies.policy_file import FORMAT, VERSION, _check_header

    def header_error(observation):
        meta = {"format": FORMAT, "version": VERSION, "group": "uav", "observation": observation}
        with pytest.raises(ValueError) as err:
            _check_header("policy.json", meta)  # (no activation given: refused after it)
        return str(err.value)

    def transform(group, obs, config):
        return np.asarray(obs, dtype=np.float64) * 2.0

    try:
        register_observation("test_twice", OnBoardObservation, transform=transform)
        register_observation("test_plain", OnBoardObservation)
        assert "test_twice" in observation_names(policy=True)
        assert "test_twice" in observation_names(policy=True, input="default")
        assert "test_plain" in observation_names() and "test_plain" not in OBS_TRANSFORMS
        assert OBS_TRANSFORMS["test_twice"] is transform and "test_twice" not in INPUT_OBSERVATIONS
        assert INPUT_OBSERVATIONS["uav_body_delay"] == "uav_delay"
        BatchedTeam(ReconConfig.paper(), 1, observation_fn="test_plain")
        assert '"activation"' in header_error("test_twice")  # the observation passed
        assert '"observation"' in header_error("test_plain")
        from training.marl_config import MarlConfig

        assert MarlConfig(observation="test_twice").observation == "test_twice"
        with pytest.raises(ValueError, match="observation"):
            MarlConfig(observation="test_plain")  # no transform: no policy is trained on it
        benchmarl = pytest.importorskip("recon_env.envs.benchmarl")
        assert benchmarl.ReconTaskConfig(observation="test_twice").observation == "test_twice"
        with pytest.raises(ValueError, match="observation"):
            benchmarl.ReconTaskConfig(observation="uav_body_delay")  # acts from another hook
    finally:
        OBSERVATIONS.pop("test_twice", None)
        OBSERVATIONS.pop("test_plain", None)
    assert "test_twice" not in OBS_TRANSFORMS  # a view: nothing kept elsewhere
    assert observation_names(policy=True) == ("default", "uav_body", "uav_body_delay")
    assert observation_names(policy=True, input="default") == ("default", "uav_body")


# ---------------------------------------------------------------------- bit for bit
FAULTS = {
    "packet_loss": 0.2, "burst_loss": 0.9, "burst_p_enter": 0.1, "burst_p_exit": 0.3,
    "jammed_ugv": 1, "ugv_failure": 2, "ugv_failure_step": 7, "uav_lost": 0,
    "uav_lost_step": 9, "forget_after": 6,
}  # fmt: skip
MIXED = ConditionDistribution(latency=(0, 1, 3, 5), p_burst=0.5, p_jammed=0.3,
                              p_ugv_failure=0.5, p_forget=0.5, forget_after=(5, 20),
                              p_uav_lost=0.5, graphs=("complete",))  # fmt: skip
CASES = {
    "closed_loop": lambda: (BatchedTeam(ReconConfig.paper(), 3, learners=()), 30),
    "faults_both": lambda: (BatchedTeam(ReconConfig.paper(**FAULTS), 3), 30),
    "latency_body_shaped": lambda: (BatchedTeam(ReconConfig.paper(actuation_latency=2), 2,
        learners=("uav",), observation_fn="uav_body", reward_fn="uav_shaped"), 30),
    "knearest_ugv": lambda: (BatchedTeam(ReconConfig.paper(graph="knearest", knn_k=2), 3,
        learners=("ugv",)), 30),
    "conditions": lambda: (BatchedTeam(ReconConfig.paper(episode_steps=30), 4,
        learners=("uav",), observation_fn="uav_body_delay",
        conditions=EnvConditions(MIXED, seed=3)), 40),
    "b300": lambda: (BatchedTeam(ReconConfig.paper(**FAULTS), 300, learners=()), 12),
}  # fmt: skip
# sha256 of the runs below, recorded with the tree before the kernel data model (the
# positional kernels): the declarations changed no bit of any trajectory.
RECORDED = {
    "closed_loop": "b0609a8eb12d1ebaf082436d02dd63db4c2320bf3f57d7a7dce360e5b0a431ea",
    "faults_both": "08cdd4324c216ea4c1c50289fb2eb28ede4dbd4b20c7f3724383d70c8d5dc0c2",
    "latency_body_shaped": "b2aa80ad4718854856b6b48fb32a70f8ad4febd11c297dbeaf9b62e797fa64bd",
    "knearest_ugv": "bb26aabaa912c1c127da3f1b933b50efce478ae5c9b9fda2920bf036a0bba39c",
    "conditions": "948fa1e430ed7868e40105056c3c5ca336f6fcb69843802a59a6fbdcfeac6f81",
    "b300": "14e475119c525136c6fadb59d7ab0a82f793cfd11f5a7f1c455ede7b0bd214e0",
}


def _digest(team, steps, seed=123):
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    for k in range(steps):
        actions = {g: team.reference_actions(g) for g in team.learners}
        if k % 5 == 0:
            actions = {g: a + rng.normal(0, 0.1, a.shape) for g, a in actions.items()}
        team.step(actions)
        for name in sorted(vars(team.core)):
            v = getattr(team.core, name)
            if isinstance(v, np.ndarray):
                h.update(name.encode())
                h.update(np.ascontiguousarray(v).tobytes())
        if team.learners:
            for out in (team.api_observations(), team.rewards()):
                for g in sorted(out):
                    h.update(np.ascontiguousarray(out[g]).tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("case", CASES)
def test_trajectories_are_bit_for_bit_the_recorded_ones(case):
    """Closed loop, every fault, latency with the body frame and the shaped reward, a
    per-environment graph, per-environment conditions, and a batch on the parallel build."""
    team, steps = CASES[case]()
    team.reset([np.random.default_rng(b) for b in range(team.B)])
    assert _digest(team, steps) == RECORDED[case]


# ---------------------------------------------------------------------- named structures
def test_structures_are_declared_once_under_the_core_names():
    for decl in kn.STRUCTURES:
        cls = getattr(kn, decl.name)
        assert cls._fields == decl.fields, decl.name  # the class is the declaration
        for field in decl.fields:  # a table under the core's name, or a declared input
            assert field in kn.TABLE_NAMES or field in decl.inputs, (decl.name, field)
    assert len(kn.STRUCTURE_NAMES) == len(kn.STRUCTURES)
    # the step-(k+1) state has the structure of step k's, field for field
    assert kn.StepNext._fields[:2] == ("ugv", "uav")


@pytest.mark.parametrize(
    "helper",
    ["step_env", "broadcast_env", "tdma_write", "ugv_centroid_next", "uav_centroid", "ugv_row",
     "ugv_accel_state", "uav_row", "uav_rate_state", "uav_sense", "ugv_terms1"],
)  # fmt: skip
def test_inner_helpers_take_a_few_structures_not_dozens_of_arrays(helper):
    import inspect

    params = inspect.signature(getattr(kn, helper).py_func).parameters
    assert len(params) <= 9, (helper, list(params))


def _swapped(k, ugv_pos, ugv_vel, ugv_cen):
    return kn.UGVState(k, ugv_vel, ugv_pos, ugv_cen)  # vel and pos swapped


def _by_keyword(k, ugv_pos, ugv_vel, ugv_cen):
    return kn.UGVState(k=k, ugv_pos=ugv_pos, ugv_vel=ugv_vel, ugv_cen=ugv_cen)


def _short(k, ugv_pos, ugv_vel):
    return kn.UGVState(k, ugv_pos, ugv_vel)


def _expression(k, ugv_pos, ugv_vel, ugv_cen):
    return kn.UGVState(k, ugv_pos[:1], ugv_vel, ugv_cen)


def _other_name(k, pos, ugv_vel, ugv_cen):
    return kn.UGVState(k, pos, ugv_vel, ugv_cen)


@pytest.mark.parametrize(
    ("fn", "match"),
    [(_swapped, r"UGVState\.ugv_pos is given 'ugv_vel'"), (_by_keyword, "positionally"),
     (_short, "positionally"), (_expression, r"ugv_pos is given 'ugv_pos\[:1\]'"),
     (_other_name, "ugv_pos is given 'pos'")],
)  # fmt: skip
def test_a_structure_built_from_a_swapped_or_misnamed_array_is_refused(fn, match):
    with pytest.raises(TypeError, match=f"kernel {fn.__name__}: .*{match}"):
        kn.check_structures(fn)


def _next_state(k_n, ugv_pos_n, ugv_vel_n, ugv_cen_n, uav_pos, uav_heading, uav_pending,
                channel_bad_n, alpha_n, omega_n):  # fmt: skip
    return kn.StepNext(
        kn.UGVState(k_n, ugv_pos_n, ugv_vel_n, ugv_cen_n),
        kn.UAVPlant(uav_pos, uav_heading, uav_pending), channel_bad_n, alpha_n, omega_n,
    )  # fmt: skip


def test_step_k_plus_1_arrays_and_nested_structures_are_accepted_and_still_checked():
    assert kn.check_structures(_next_state) is _next_state
    assert kn.check_structures(kn.advance_kernel) is kn.advance_kernel  # a Kernel: its source

    def nested_swap(ugv, uav_pos, uav_heading, uav_pending, channel_bad, alpha, omega):
        return kn.StepNext(ugv, kn.UAVPlant(uav_heading, uav_pos, uav_pending), channel_bad,
                           alpha, omega)  # fmt: skip

    with pytest.raises(TypeError, match=r"UAVPlant\.uav_pos is given 'uav_heading'"):
        kn.check_structures(nested_swap)


def _state_and_outputs(core, kernel, outputs):
    """Copies of the core's tables for ``kernel`` (it writes into some), and NaN-filled
    outputs: a write that does not happen shows."""
    state = tuple(np.copy(getattr(core, n)) for n in ReconCore.KERNEL_ARGS[kernel])
    return state, tuple(np.full_like(o, np.nan) if o.dtype.kind == "f" else o for o in outputs)


@pytest.mark.parametrize("steps", [0, 7])
def test_parallel_builds_write_through_the_structures_as_the_serial_ones(steps):
    """numba drops a write through a structure's array inside a prange body unless told
    that the structure aliases its arrays: both builds must fill every output and table."""
    cfg = ReconConfig.paper(packet_loss=0.2, forget_after=4, ugv_failure=1, ugv_failure_step=3,
                            uav_lost=0, uav_lost_step=5, jammed_ugv=2)  # fmt: skip
    B = 3
    core = ReconCore(cfg, B)
    core.reset([np.random.default_rng(b) for b in range(B)])
    rng = np.random.default_rng(5)
    for _ in range(steps):
        core.advance(rng.normal(0, 1, (B, core.N, 2)), rng.normal(0, 0.3, (B, core.M)))
    alpha, omega = rng.normal(0, 1, (B, core.N, 2)), rng.normal(0, 0.3, (B, core.M))
    N, M, W = core.N, core.M, core.latency_width
    outs = (np.zeros(B, np.int64), *(np.zeros((B, N, 2)) for _ in range(4)),
            np.zeros((B, M, 2)), np.zeros((B, M)), np.zeros((B, M, W)), np.zeros((B, M)),
            np.zeros(B, bool), np.zeros((B, 2)), np.zeros((B, 2)))  # fmt: skip
    runs = []
    for build in (kn.advance_kernel.serial, kn.advance_kernel.parallel):
        state, out = _state_and_outputs(core, "advance", outs)
        build(*state, alpha, omega, *out)
        runs.append(state + out)
    for name, a, b in zip(ReconCore.KERNEL_ARGS["advance"] + ("out",) * 12, *runs, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert not any(np.isnan(o).any() for o in runs[1][-12:] if o.dtype.kind == "f")
    envs = np.arange(B, dtype=np.int64)
    runs = []
    for build in (kn.broadcast_kernel.serial, kn.broadcast_kernel.parallel):
        state, out = _state_and_outputs(core, "broadcast", (np.zeros((B, 2)), np.zeros((B, 2))))
        build(envs, *state, *out)
        runs.append(state + out)
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.isnan(runs[1][-1]).any()
