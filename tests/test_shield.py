"""The UAV safety shield: M13/M16 avoidance takes over while a collision is imminent and hands
control back to the wrapped policy ``dwell`` steps after the threat set is empty (at once for
the stateless shield, ``dwell=0``)."""

import numpy as np
import pytest

from baselines.policies import UAVReferencePolicy
from baselines.shield import UAVShield
from recon_env import ReconConfig
from recon_env.eval.rollout import run_policies
from recon_env.task.observations import uav_layout
from recon_env.task.team import BatchedTeam

CFG = ReconConfig.paper(episode_steps=40)


class Straight:
    """Flies straight (omega = 0), physical units."""

    group = "uav"
    normalize_actions = False

    def __init__(self, config):
        self.config = config
        self.calls = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        return np.zeros((*np.shape(obs)[:-1], 1), dtype=np.float32), state


def head_on_state(gap=0.6, offset=0.01):
    """UAVs 0 and 1 head on (1 slightly offset), UAVs 2 and 3 far away."""
    rng = np.random.default_rng(1)
    return {
        "ugv_pos": rng.uniform(-1.7, 1.7, (7, 2)),
        "ugv_vel": np.zeros((7, 2)),
        "uav_pos": np.array([[0.0, 0.0], [gap, offset], [4.0, 4.0], [-4.0, 4.0]]),
        "uav_heading": np.array([0.0, np.pi, 0.0, 1.0]),
    }


def observations(state, cfg=CFG):
    team = BatchedTeam(cfg, 1, learners=("uav",), observation_dtype=np.float32)
    team.reset([np.random.default_rng(0)], [state])
    return team.api_observations()["uav"][0]  # (M, D) float32, as the APIs return it


def test_no_threat_passes_the_wrapped_actions_bit_for_bit():
    ref = UAVReferencePolicy(CFG)
    shield = UAVShield(ref)
    rng = np.random.default_rng(0)
    obs = observations(head_on_state(gap=3.0))  # nobody within R_c of UAV 0..3's paths
    obs = np.repeat(obs[None], 5, axis=0) + rng.normal(0, 1e-3, (5, *obs.shape)).astype(np.float32)
    lay = uav_layout(CFG)
    obs[..., lay["other_mask"]] = 0.0  # nothing sensed: A_m is empty by construction
    got, _ = shield.predict(obs)
    np.testing.assert_array_equal(got, ref.predict(obs)[0])
    assert not shield.last_active.any()


@pytest.mark.parametrize("normalized", [False, True])
def test_imminent_collision_hands_control_to_the_avoidance_law(normalized):
    obs = observations(head_on_state())
    wrapped = Straight(CFG)
    wrapped.normalize_actions = normalized
    shield = UAVShield(wrapped)
    act, _ = shield.predict(obs)
    # head on: S_m = 0, sgn(0) = -1, both turn clockwise at full rate (the paper's example)
    full = -1.0 if normalized else -CFG.omega_max
    np.testing.assert_array_equal(shield.last_active, [True, True, False, False])
    np.testing.assert_array_equal(act[:2, 0], [full, full])
    np.testing.assert_array_equal(act[2:, 0], [0.0, 0.0])  # the others: wrapped policy
    # the same decision as the analytic controller's M14 switch on this observation
    ref_omega, ref_active = UAVShield(UAVReferencePolicy(CFG)).threats(obs)
    np.testing.assert_array_equal(ref_active, shield.last_active)
    np.testing.assert_array_equal(ref_omega[:2], [-CFG.omega_max] * 2)


def test_conservative_trigger_acts_earlier():
    obs = observations(head_on_state(gap=1.2, offset=0.15))  # miss 15 cm, 12 ms away
    assert not UAVShield(Straight(CFG)).threats(obs)[1].any()  # d_safe 0.1 m, tau_h 10 ms
    wide = UAVShield(Straight(CFG), d_safe=0.2, tau_h=0.02)
    assert wide.threats(obs)[1][:2].all()


def test_trigger_is_cpa_even_under_the_distance_trigger_configuration():
    """The shield guards against imminent collisions: under avoidance_trigger="distance" (the
    literal trigger, always active on the paper's orbits) it keeps the M16 test unless told."""
    cfg = ReconConfig.paper(episode_steps=40, avoidance_trigger="distance")
    state = head_on_state(gap=1.0, offset=0.5)  # within R_c, parallel courses: no CPA threat
    state["uav_heading"] = np.array([0.0, 0.0, 0.0, 1.0])
    obs = observations(state, cfg)
    assert not UAVShield(Straight(cfg)).threats(obs)[1].any()
    assert UAVShield(Straight(cfg), trigger="distance").threats(obs)[1][:2].all()


def test_closed_loop_avoids_then_hands_back():
    state = head_on_state(gap=1.5)  # 15 ms apart: not yet imminent at k = 0
    straight = Straight(CFG)
    rollouts, _ = run_policies(CFG, seeds=[0], policies={"uav": straight}, initial_states=[state])
    sep_free = np.linalg.norm(rollouts[0].uav_pos[:, 0] - rollouts[0].uav_pos[:, 1], axis=-1)

    flags = []

    class Recording(UAVShield):
        def predict(self, obs, *args, **kwargs):
            out = super().predict(obs, *args, **kwargs)
            flags.append(self.last_active.copy())
            return out

    shield = Recording(Straight(CFG))
    rollouts, _ = run_policies(CFG, seeds=[0], policies={"uav": shield}, initial_states=[state])
    sep = np.linalg.norm(rollouts[0].uav_pos[:, 0] - rollouts[0].uav_pos[:, 1], axis=-1)
    active = np.array(flags)[:, :2]  # (K, 2) UAVs 0 and 1
    assert sep_free.min() < 0.02  # straight flight passes within 2 cm
    assert sep.min() > 2.5 * sep_free.min() and sep.min() > 0.05
    onset = np.argmax(active.any(axis=1))
    release = onset + np.argmin(active[onset:].any(axis=1))
    assert 0 < onset < release < CFG.episode_steps  # takes over, then hands back
    # after the release the UAVs fly the wrapped policy again: omega = 0 is applied
    omega = rollouts[0].uav_omega[:, :2]
    assert np.all(omega[onset:release] == -CFG.omega_max)
    assert np.all(omega[release:][~active[release:]] == 0.0)


def test_bad_inputs():
    with pytest.raises(TypeError, match="config"):
        UAVShield(lambda obs: obs[..., :1])
    with pytest.raises(ValueError, match="d_safe"):
        UAVShield(Straight(CFG), d_safe=-1.0)
    with pytest.raises(ValueError, match="shape"):
        UAVShield(Straight(CFG)).predict(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="ugv"):
        ugv = Straight(CFG)
        ugv.group = "ugv"
        UAVShield(ugv)


# ---------------------------------------------------------------- hysteresis (dwell)
def threat_and_clear():
    """(threat, clear): UAV observations (M, D) with UAVs 0 and 1 head on, and with nothing
    sensed (A_m empty for every UAV by construction)."""
    threat = observations(head_on_state())
    clear = threat.copy()
    clear[..., uav_layout(CFG)["other_mask"]] = 0.0
    return threat, clear


def test_dwell_holds_the_avoidance_rate_then_hands_back():
    threat, clear = threat_and_clear()
    shield = UAVShield(Straight(CFG), dwell=3)
    omega_ca = shield.threats(threat)[0]
    seq = [threat, clear, clear, clear, clear, threat, clear]
    acts, flags = [], []
    for obs in seq:
        acts.append(shield.predict(obs)[0][:, 0])
        flags.append(shield.last_active.copy())
    acts, flags = np.array(acts), np.array(flags)
    # engaged at the trigger and for 3 steps after it cleared, with the rate of the trigger
    np.testing.assert_array_equal(flags[:, :2].all(axis=1), [1, 1, 1, 1, 0, 1, 1])
    assert not flags[:, 2:].any()
    np.testing.assert_array_equal(acts[:4, :2], np.broadcast_to(omega_ca[:2], (4, 2)))
    np.testing.assert_array_equal(acts[4], np.zeros(4))  # handed back: the wrapped policy
    np.testing.assert_array_equal(acts[:, 2:], 0.0)
    np.testing.assert_array_equal(acts[6, :2], omega_ca[:2])  # engaged again, held again


def test_dwell_resets_at_episode_start_and_on_reset():
    threat, clear = threat_and_clear()
    shield = UAVShield(Straight(CFG), dwell=3)
    shield.predict(threat)
    assert shield.predict(clear, None, np.ones(4, dtype=bool))[0].max() == 0.0
    assert not shield.last_active.any()
    shield.predict(threat)
    shield.reset()
    assert not shield.predict(clear)[0].any()
    # one flag per environment of an environment-major batch (2 envs x 4 UAVs): env 1 resets
    shield.predict(np.concatenate([threat, threat]))
    both = np.concatenate([clear, clear])
    act = shield.predict(both, None, np.array([False, True]))[0][:, 0]
    np.testing.assert_array_equal(act != 0.0, [1, 1, 0, 0, 0, 0, 0, 0])
    shield.predict(both)  # a new batch shape starts from a clear state
    assert not shield.predict(clear)[0].any()
    with pytest.raises(ValueError, match="episode_start"):
        shield.predict(clear, None, np.ones(3, dtype=bool))


def test_dwell_is_per_row():
    """Each (environment, UAV) row keeps its own hold: a batch of environments acts like the
    environments one at a time."""
    threat, clear = threat_and_clear()
    seqs = [[threat, clear, clear], [clear, threat, clear], [clear, clear, clear]]
    alone = []
    for seq in seqs:
        shield = UAVShield(Straight(CFG), dwell=1)
        alone.append([shield.predict(obs)[0] for obs in seq])
    shield = UAVShield(Straight(CFG), dwell=1)
    for k in range(3):
        batch = np.concatenate([seq[k] for seq in seqs])  # (3 * M, D), environment-major
        np.testing.assert_array_equal(
            shield.predict(batch)[0], np.concatenate([a[k] for a in alone])
        )


def test_stateless_shield_is_the_threat_switch():
    """dwell=0: each step is the M13 switch of that step's observation alone, whatever came
    before (the shield of before the hysteresis, bit for bit)."""
    threat, clear = threat_and_clear()
    rng = np.random.default_rng(3)
    seq = [threat, clear, threat + rng.normal(0, 1e-3, threat.shape).astype(np.float32), clear]
    ref = UAVReferencePolicy(CFG)
    shield = UAVShield(ref, dwell=0)
    for obs in seq + seq[::-1]:
        got = shield.predict(obs)[0]
        omega, active = shield.threats(obs)
        want = np.where(active[:, None], omega[:, None], ref.predict(obs)[0])
        np.testing.assert_array_equal(got, want.astype(got.dtype))
        np.testing.assert_array_equal(shield.last_active, active)
    with pytest.raises(ValueError, match="dwell"):
        UAVShield(ref, dwell=-1)
    with pytest.raises(ValueError, match="dwell"):
        UAVShield(ref, dwell=1.5)


# ---------------------------------------------------------------- recon-env benchmark
def test_baselines_shield_is_the_recon_env_shield():
    import baselines.shield
    import baselines.uav
    import recon_env.policies.shield

    assert baselines.shield.UAVShield is recon_env.policies.shield.UAVShield
    assert baselines.uav.avoidance is recon_env.policies.shield.avoidance


def _rows(result):
    drop = {"policy", "wall_time_s", "batch_wall_time_s"}
    return [{k: v for k, v in r.items() if k not in drop} for r in result.episodes]


@pytest.mark.slow
def test_shield_suffix_resolves_and_wraps_the_uav_part():
    from recon_env.eval.benchmark import BenchmarkError, resolve_policy, run_benchmark
    from recon_env.eval.benchmark.policy_specs import pretrained_folder, probe_observations
    from recon_env.policies.policy_file import load_policy

    for spec in ("analytic+shield", "pretrained+shield"):
        pol = resolve_policy(spec)
        assert pol.kind == "shielded" and pol.name == spec and pol.spec == spec
    for spec in ("shield+shield", "shield+pretrained", "+shield", "shield"):
        with pytest.raises(BenchmarkError, match=r"once, last|wraps a policy"):
            resolve_policy(spec)
    # analytic+shield: the reference controller, which switches to the same law itself (M14)
    assert resolve_policy("analytic+shield").actor(CFG, "uav", [0]) is None
    short = {"episode_steps": 60}
    res = run_benchmark("analytic,analytic+shield", group="uav", seeds=[0, 1], progress=False,
                        overrides=short, plots=False)  # fmt: skip
    rows = _rows(res)
    assert rows[:2] == rows[2:]
    # pretrained+shield: the learned UAV actor, wrapped in UAVShield (physical units)
    cfg = CFG.replace(**short)
    obs = probe_observations(cfg)["uav"][0]
    actor = resolve_policy("pretrained+shield").actor(cfg, "uav", [0])
    # (the benchmark scales the float32 [-1, 1] action in float64, as the environments do)
    learned = load_policy(pretrained_folder("pretrained"), cfg, normalize_actions=True)
    want = UAVShield(learned, cfg).predict(obs)[0].astype(np.float64) * cfg.omega_max
    np.testing.assert_array_equal(actor(obs), want)
    # and it runs in the benchmark, under latency too
    res = run_benchmark("pretrained,pretrained+shield", group="uav", seeds=[0], progress=False,
                        overrides=short, scenarios=("paper", "latency-2"), plots=False)  # fmt: skip
    assert len(res.episodes) == 4
    assert all(np.isfinite(r["steps"]) for r in res.episodes)


@pytest.mark.parametrize("dwell", [10**30, 10**9 + 1, 2**63, -1, 1.5, 3.0, True, "3", None])
def test_dwell_out_of_range_or_not_an_integer_is_refused(dwell):
    with pytest.raises(ValueError, match=r"UAVShield.dwell: an integer in 0..1000000000"):
        UAVShield(Straight(CFG), dwell=dwell)


def test_the_longest_dwell_holds_without_overflow():
    """dwell = MAX_DWELL (and an int64 one): engaged and held for the whole episode, no
    overflow of the hold counters."""
    from recon_env.policies.shield import MAX_DWELL

    for dwell in (MAX_DWELL, np.int64(MAX_DWELL)):
        shield = UAVShield(Straight(CFG), dwell=dwell)
        assert shield.dwell == MAX_DWELL
        rollouts, _ = run_policies(CFG, seeds=[0], policies={"uav": shield})
        assert np.isfinite(rollouts[0].uav_omega).all()
        count, _ = shield._held
        assert count.min() >= 0 and count.max() <= MAX_DWELL


@pytest.mark.parametrize("name", ["d_safe", "tau_h", "R_c"])
@pytest.mark.parametrize("value", [True, "0.5", float("nan"), float("inf"), 10**400, 0, -1e-3, 1j])
def test_trigger_values_must_be_finite_positive_numbers(name, value):
    with pytest.raises(ValueError, match=rf"UAVShield\.{name}"):
        UAVShield(Straight(CFG), **{name: value})


def test_trigger_names_must_be_strings():
    for trigger in (["cpa"], 1, "CPA"):
        with pytest.raises(ValueError, match=r"UAVShield\.trigger"):
            UAVShield(Straight(CFG), trigger=trigger)
    assert UAVShield(Straight(CFG), d_safe=np.float32(0.2), tau_h=1).tau_h == 1.0


class _Named:
    """A UAV policy returning the actions ``make(obs)`` (not the (..., 1) it should)."""

    name = "odd-policy"
    normalize_actions = False

    def __init__(self, make):
        self.make = make
        self.config = CFG

    def predict(self, obs, *args):
        return self.make(obs), None


@pytest.mark.parametrize(
    "make",
    [
        lambda obs: np.zeros(obs.shape[:-1]),  # (..., ) without the trailing 1
        lambda obs: np.zeros((*obs.shape[:-1], 2)),  # two components
        lambda obs: np.zeros((*obs.shape[:-1], 1))[:1],  # too few rows
        lambda obs: np.float64(0.0),  # a scalar
    ],
)
def test_a_wrapped_policy_of_the_wrong_action_shape_is_named(make):
    obs = np.zeros((4, UAVShield(Straight(CFG)).obs_dim))
    shield = UAVShield(_Named(make))
    with pytest.raises(ValueError, match=r"'odd-policy' returned actions of shape .* for") as err:
        shield.predict(obs)
    assert "(4, 1)" in str(err.value)
    callable_shield = UAVShield(make, CFG)
    with pytest.raises(ValueError, match="returned actions of shape"):
        callable_shield.predict(obs)


def test_a_wrapped_policy_of_complex_or_string_actions_is_refused():
    obs = np.zeros((3, UAVShield(Straight(CFG)).obs_dim))
    for bad in (np.zeros((3, 1), complex), np.full((3, 1), "0.1")):
        with pytest.raises(ValueError, match="real numbers needed"):
            UAVShield(_Named(lambda o, b=bad: b)).predict(obs)
    ints = UAVShield(_Named(lambda o: np.zeros((3, 1), np.int64))).predict(obs)[0]
    assert ints.dtype == np.float32 and ints.shape == (3, 1)
