"""The kernel data model: layouts, packed parameters and state tables declared once
(recon_env.sim.kernels.params), the kernels' tables handed over by name, the hooks' compiled
forms, the one registry of observation names, and trajectories: bit for bit across builds and
batches in one process, to a tolerance of the recorded ones on any CPU."""

import dataclasses
import hashlib
import math
from operator import attrgetter

import numba
import numpy as np
import pytest

from recon_env import ReconConfig, ReconCore
from recon_env.sim import kernels as kn
from recon_env.sim import threads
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


@pytest.mark.slow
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
#: case -> (the team for a batch of B, B, steps)
CASES = {
    "closed_loop": (lambda B: BatchedTeam(ReconConfig.paper(), B, learners=()), 3, 30),
    "faults_both": (lambda B: BatchedTeam(ReconConfig.paper(**FAULTS), B), 3, 30),
    "latency_body_shaped": (lambda B: BatchedTeam(ReconConfig.paper(actuation_latency=2), B,
        learners=("uav",), observation_fn="uav_body", reward_fn="uav_shaped"), 2, 30),
    "knearest_ugv": (lambda B: BatchedTeam(ReconConfig.paper(graph="knearest", knn_k=2), B,
        learners=("ugv",)), 3, 30),
    "conditions": (lambda B: BatchedTeam(ReconConfig.paper(episode_steps=30), B,
        learners=("uav",), observation_fn="uav_body_delay",
        conditions=EnvConditions(MIXED, seed=3)), 4, 40),
    "b300": (lambda B: BatchedTeam(ReconConfig.paper(**FAULTS), B, learners=()), 300, 12),
}  # fmt: skip
#: What the runs below ended with: per case, a weighted sum of every float table of the core
#: at the end, the sum over the run of each group's rewards (:func:`_summary`), and the integer
#: and boolean tables exactly (sha256). Recorded from runs whose every step still had the
#: sha256 (every table, observation and reward) recorded with the tree before the kernel data
#: model (the positional kernels): the declarations changed no bit of any trajectory.
RECORDED = {
    "closed_loop": {
        "floats": {
            "chat": 0.29896105503761056, "d": 2.4853305826247194, "env_prm": 5695.733215977249,
            "prev_chat": 0.5568784146864909, "prm": 12638.078738495327,
            "slot_cen": 13.467631357778206, "slot_pos": -12.250931746150608,
            "slot_vel": 52.38056970331134, "uav_heading": -4.714713043556453, "uav_pending": 0.0,
            "uav_pos": -21.32410717545683, "uav_prev_chat": 0.19112781447652752,
            "uav_prev_pos": -18.872397708859854, "uav_tab_cen": 1.1904860425781416,
            "uav_tab_vel": 8.323399910381477, "ugv_cen": 1.7304310427336684,
            "ugv_init": 1.395453996665834, "ugv_pos": 3.831812769755657,
            "ugv_vel": 8.460382307616504,
        },
        "rewards": {},
        "discrete": "d1ca402b61a9a776913ac6791c2529d7a85386b3144abeaf872ca80b062b3abe",
    },
    "faults_both": {
        "floats": {
            "chat": -0.14749841725631166, "d": 2.4853305826247194, "env_prm": 5695.204737990221,
            "prev_chat": 0.30985320611872624, "prm": 12638.023319128668,
            "slot_cen": -4.723137967307694, "slot_pos": -13.08700281119132,
            "slot_vel": 35.98118644895979, "uav_heading": -4.294175563834562, "uav_pending": 0.0,
            "uav_pos": -21.847858046862868, "uav_prev_chat": 0.10675596927735831,
            "uav_prev_pos": -17.630641095608038, "uav_tab_cen": -0.6144025714300936,
            "uav_tab_vel": 4.500432904811422, "ugv_cen": -0.8188121142058836,
            "ugv_init": 1.395453996665834, "ugv_pos": 3.8228233885486484,
            "ugv_vel": 3.8192160761134084,
        },
        "rewards": {"ugv": -1329.5808983666136, "uav": -890.1205466421104},
        "discrete": "a72c223cc52dafa70972cfa78c80db63f0e347bce2365f767366b3673dce6792",
    },
    "latency_body_shaped": {
        "floats": {
            "chat": 0.8289236420319339, "d": 2.4853305826247194, "env_prm": 5695.733215977249,
            "prev_chat": 1.334854883198115, "prm": 12638.078738495327,
            "slot_cen": 46.79606637994397, "slot_pos": 21.6943261460297,
            "slot_vel": 47.1603953888268, "uav_heading": -3.5959449302848125,
            "uav_pending": -225.83823189208866, "uav_pos": -11.774554483155452,
            "uav_prev_chat": 1.0345046813790497, "uav_prev_pos": -9.173710951585253,
            "uav_tab_cen": 6.849043098950593, "uav_tab_vel": 8.002988295495095,
            "ugv_cen": 6.872166477837018, "ugv_init": 6.92784808773483,
            "ugv_pos": 6.224658068637593, "ugv_vel": 6.524954936421524,
        },
        "rewards": {"uav": -596.9136685242139},
        "discrete": "078bb26efd075ebe5d821ea6ccb01f0ea7407777a3d34bb01e88c50246e95d5f",
    },
    "knearest_ugv": {
        "floats": {
            "chat": 1.0201062245764918, "d": 2.4853305826247194, "env_prm": 5695.733215977249,
            "prev_chat": 1.4332733830048745, "prm": 12638.078738495327,
            "slot_cen": 31.133967129572852, "slot_pos": 27.630234236873594,
            "slot_vel": 15.74276002355958, "uav_heading": 1.450037835321049, "uav_pending": 0.0,
            "uav_pos": -23.850281377752186, "uav_prev_chat": 1.226756315463109,
            "uav_prev_pos": -18.10288306433924, "uav_tab_cen": 8.853518041214171,
            "uav_tab_vel": 4.5498415679331385, "ugv_cen": 7.7426033383962185,
            "ugv_init": 17.12875120080965, "ugv_pos": 10.907795272008673,
            "ugv_vel": 3.633296342185652,
        },
        "rewards": {"ugv": -511.1473529098655},
        "discrete": "c5e1e91b03df26fd95fb6d21d46fb1879b31ef6a78828a5b2cca08ccb650eaba",
    },
    "conditions": {
        "floats": {
            "chat": -1.160566759807863, "d": 2.4853305826247194, "env_prm": 33407.42076779463,
            "prev_chat": -1.068346816357361, "prm": 12638.078738495327,
            "slot_cen": -52.6073192519931, "slot_pos": -43.90281890836435,
            "slot_vel": 41.940043649676, "uav_heading": -5.84658602438133,
            "uav_pending": 446.50224863480275, "uav_pos": -23.938718211632988,
            "uav_prev_chat": -0.9078175832582168, "uav_prev_pos": -26.270547614392232,
            "uav_tab_cen": -9.563898461303816, "uav_tab_vel": 6.8081683138351075,
            "ugv_cen": -8.927622555461983, "ugv_init": -5.7333188674358295,
            "ugv_pos": -0.25631835547944315, "ugv_vel": 4.5492881614849185,
        },
        "rewards": {"uav": -1625.1443119934297},
        "discrete": "72367bb0b28abb1318a9749459aeac760ca649dd0c1ceb1745a375b45f3bd2ba",
    },
    "b300": {
        "floats": {
            "chat": 10.522704605892894, "d": 2.4853305826247194, "env_prm": 5695.204737990221,
            "prev_chat": 7.120802242356179, "prm": 12638.023319128668,
            "slot_cen": 120.34145646321014, "slot_pos": 436.18285005292654,
            "slot_vel": -86.84103628951051, "uav_heading": 139.284962521752, "uav_pending": 0.0,
            "uav_pos": -2700.1044992560173, "uav_prev_chat": 10.068488927207747,
            "uav_prev_pos": -2732.827928698418, "uav_tab_cen": 6.535567099753276,
            "uav_tab_vel": 20.353683558659526, "ugv_cen": 34.23095345246018,
            "ugv_init": 152.20042305221097, "ugv_pos": 92.30010072537101,
            "ugv_vel": -26.028632469249168,
        },
        "rewards": {},
        "discrete": "8c91e42d4ab08e57ff15d164493696efd1d35494d5e4c3789c87dac3cb734a4b",
    },
}  # fmt: skip
#: How far a recorded float may move, relative to max(1, |value|). The kernels call glibc's libm
#: (sin, cos, exp, atan2), whose FMA/AVX2 variants differ from the generic ones by an ulp on
#: about 0.08 % of inputs (GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA on the 2-core EPYC), and
#: another glibc or CPU may round others. Measured: under that setting, with
#: NPY_DISABLE_CPU_FEATURES (numpy's AVX2 and AVX-512 targets) and with numba compiling for a
#: generic x86-64 (NUMBA_CPU_NAME=generic, a fresh cache), every case gave the same bits as
#: the default; a 1-ulp change of every position, velocity and heading after the reset moved
#: the end state by 2.0e-12 at most (b300's headings) and the reward sums by 4.6e-13, and
#: changed no integer or boolean table. 1e-9 is 500 times that amplification; a change of the
#: equations moves the sums by far more.
TOLERANCE = 1e-9


def _run(team, steps, envs, own_noise=False):
    """Reset ``team`` with the generators of ``envs`` and step it ``steps`` times with the
    reference actions, perturbed every 5th step: by one generator over the batch (the recorded
    runs), or with ``own_noise`` by each environment's own (so that an environment gets the
    same actions in a batch and alone). Yields after each step."""
    team.reset([np.random.default_rng(b) for b in envs])
    rng = np.random.default_rng(123)
    rngs = [np.random.default_rng(1000 + b) for b in envs]
    for k in range(steps):
        actions = {g: team.reference_actions(g) for g in team.learners}
        if k % 5 == 0 and own_noise:
            actions = {
                g: a + np.stack([r.normal(0, 0.1, a.shape[1:]) for r in rngs])
                for g, a in actions.items()
            }  # fmt: skip
        elif k % 5 == 0:
            actions = {g: a + rng.normal(0, 0.1, a.shape) for g, a in actions.items()}
        team.step(actions)
        yield k


def _tables(team):
    return {n: v for n, v in sorted(vars(team.core).items()) if isinstance(v, np.ndarray)}


def _digest(case, B=None):
    """sha256 of every table of the core, the API observations and the rewards after every
    step of ``case`` (for two runs compared in one process, bit for bit)."""
    make, b0, steps = CASES[case]
    team = make(B or b0)
    h = hashlib.sha256()
    for _ in _run(team, steps, range(team.B)):
        for name, v in _tables(team).items():
            h.update(name.encode())
            h.update(np.ascontiguousarray(v).tobytes())
        if team.learners:
            for out in (team.api_observations(), team.rewards()):
                for g in sorted(out):
                    h.update(np.ascontiguousarray(out[g]).tobytes())
    return h.hexdigest()


def _summary(case):
    """What :data:`RECORDED` holds for ``case``: a weighted sum of each float table at the end
    (weights drawn once per table; the products rounded once and summed exactly by math.fsum,
    so no CPU's summation order enters), the reward sums per group, the other tables' sha256."""
    make, B, steps = CASES[case]
    team = make(B)
    rewards = dict.fromkeys(team.learners, 0.0)
    for _ in _run(team, steps, range(B)):
        for g, r in team.rewards().items():
            rewards[g] = math.fsum([rewards[g], *np.ravel(r)])
    floats, h = {}, hashlib.sha256()
    for i, (name, v) in enumerate(_tables(team).items()):
        if v.dtype.kind == "f":
            w = np.random.default_rng(i).uniform(0.5, 1.5, v.size)
            floats[name] = math.fsum(np.ravel(v) * w)
        else:
            h.update(name.encode())
            h.update(np.ascontiguousarray(v).tobytes())
    return {"floats": floats, "rewards": rewards, "discrete": h.hexdigest()}


@pytest.mark.parametrize("case", CASES)
def test_trajectories_end_where_the_recorded_ones_did(case):
    """Closed loop, every fault, latency with the body frame and the shaped reward, a
    per-environment graph, per-environment conditions, and a batch on the parallel build: the
    end state and the rewards are the recorded ones to :data:`TOLERANCE` (a NaN fails), the
    discrete tables exactly."""
    now, rec = _summary(case), RECORDED[case]
    assert now["discrete"] == rec["discrete"]
    for part in ("floats", "rewards"):
        assert now[part].keys() == rec[part].keys()
        for name, value in now[part].items():
            want = rec[part][name]
            assert abs(value - want) <= TOLERANCE * max(1.0, abs(want)), (part, name, value, want)


def test_the_parallel_build_gives_the_serial_bits():
    """The batch of 300 with every fault on one thread (the serial builds) and on two (the
    parallel builds), compared bit for bit in this process."""
    out = {}
    try:
        threads.set_policy("fixed")
        for n in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
            threads.set_num_threads(n)
            out[n] = _digest("b300")
    finally:
        threads.set_policy("adaptive")
        threads.set_num_threads(None)
    assert len(set(out.values())) == 1, out


def _kernels():
    """Every :class:`Kernel` of the package's kernel modules, by name."""
    import importlib
    import pkgutil

    found = {}
    for info in pkgutil.iter_modules(kn.__path__):
        module = importlib.import_module(f"{kn.__name__}.{info.name}")
        found |= {
            f"{info.name}.{n}": v for n, v in vars(module).items() if isinstance(v, kn.Kernel)
        }
    return found


def test_both_builds_of_a_kernel_count_references_alike():
    """A kernel that allocates nothing is compiled without reference counting in its parallel
    build too: there each count is an atomic on a meminfo both threads share, which made the
    parallel advance_kernel slower than its serial build on two threads (222 us against 112 us
    a call at B = 256 with the counts, 64 us without)."""
    kernels = _kernels()
    assert {"step.advance_kernel", "step.broadcast_kernel", "outputs.team_outputs_kernel"} <= set(
        kernels
    )
    for name, kernel in kernels.items():
        want = None if kernel.allocates else False
        assert kernel.serial.targetoptions.get("_nrt") is want, name
        assert kernel.parallel.targetoptions.get("_nrt") is want, name
        assert kernel.parallel.targetoptions.get("parallel") is True, name
    # the rows and scratch of the chunked kernels are handed in (kernels.scratch_rows): only
    # a prange reduction allocates
    assert {n for n, k in kernels.items() if k.allocates} == {"maps.count_nonfinite"}


@pytest.mark.parametrize("shrink", ["rows", "floats"])
def test_a_kernel_refuses_a_scratch_smaller_than_it_needs(shrink):
    """The kernels that take their scratch from the caller run without bounds checks: a
    scratch with fewer rows than their chunks or fewer floats than a row needs is refused
    before anything is written (serial and parallel builds alike)."""
    core = ReconCore(ReconConfig.paper(), 40)
    core.reset([np.random.default_rng(b) for b in range(40)])
    args = core.kernel_args("uav")
    good = kn.scratch_rows(40, kn.uav_scratch_width(core.M))
    small = good[:-1] if shrink == "rows" else good[:, :-1]
    for build in (kn.uav_reference_kernel.serial, kn.uav_reference_kernel.parallel):
        omega = np.full((40, core.M), 7.0)
        with pytest.raises(ValueError, match="scratch: fewer rows or floats"):
            build(omega, np.zeros((40, core.M), bool), *args, np.ascontiguousarray(small))
        assert (omega == 7.0).all()
        build(omega, np.zeros((40, core.M), bool), *args, good)
        assert np.isfinite(omega).all() and not (omega == 7.0).all()


def _rows(case, envs):
    """Per step: the per-environment tables of the core, the API observations, the rewards."""
    make, _, steps = CASES[case]
    team = make(len(envs))
    out = []
    for _ in _run(team, steps, envs, own_noise=True):
        per_env = {n: v.copy() for n, v in _tables(team).items() if v.shape[:1] == (team.B,)}
        per_env.pop("_barange")  # the index of each environment in its batch
        if team.learners:
            per_env |= {f"obs/{g}": o.copy() for g, o in team.api_observations().items()}
            per_env |= {f"reward/{g}": r.copy() for g, r in team.rewards().items()}
        out.append(per_env)
    return out


@pytest.mark.parametrize("case", ["closed_loop", "faults_both", "latency_body_shaped",
                                  "knearest_ugv"])  # fmt: skip
def test_each_environment_of_a_batch_gets_the_bits_of_its_batch_of_one(case):
    """Every per-environment table, API observation and reward of environment b, after every
    step, is what a batch of one reset with b's generator gives, bit for bit (the conditions
    case draws each environment's configuration by its index: tests/test_conditions.py
    compares those with their batch of one)."""
    B = CASES[case][1]
    batch = _rows(case, list(range(B)))
    for b in range(B):
        for k, (many, one) in enumerate(zip(batch, _rows(case, [b]), strict=True)):
            for name, v in many.items():
                assert np.array_equal(v[b], one[name][0]), (b, k, name)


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
