"""Robustness: property-based tests over random valid configurations and action sequences,
invalid configurations, edge cases, and a reduced soak run."""

import dataclasses
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from recon_env import ReconConfig, ReconParallelEnv, simulate
from recon_env.eval.soak import soak
from recon_env.task.team import BatchedTeam


@st.composite
def configs(draw):
    n = draw(st.integers(2, 8))
    m = draw(st.integers(0, 4))
    d = tuple(sorted(draw(st.lists(st.floats(0.2, 1.5), min_size=m, max_size=m))))
    graph = draw(st.sampled_from(["complete", "ring", "knearest"]))
    kw = {
        "n_ugv": n,
        "d": d,
        "graph": graph,
        "knn_k": draw(st.integers(1, n - 1)),
        "delay_compensation": draw(st.booleans()),
        "own_state": draw(st.sampled_from(["broadcast", "current"])),
        "actuation_latency": draw(st.integers(0, 1)),
        "avoidance_trigger": draw(st.sampled_from(["cpa", "distance"])),
        "a": draw(st.floats(0.0, 400.0)),
        "kappa": draw(st.floats(-1.0, 2.0)),
        "episode_steps": draw(st.integers(1, 25)),
        "packet_loss": draw(st.sampled_from([0.0, 0.3, 1.0])),
        "ugv_failure": draw(st.none() | st.integers(0, n - 1)),
        "uav_lost": draw(st.none() | st.integers(0, m - 1)) if m else None,
        "forget_after": draw(st.none() | st.integers(1, 10)),
    }
    if d:
        kw["omega_max"] = 300.0 * max(1.0, 0.2432 / min(d)) * 1.01
    return ReconConfig.paper(**kw)


@pytest.mark.slow
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cfg=configs(), seed=st.integers(0, 2**31), scale=st.sampled_from([0.0, 1.0, 1e6]))
def test_random_configs_and_actions_never_produce_nan(cfg, seed, scale):
    env = ReconParallelEnv(cfg, normalize_actions=scale <= 1.0)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    while True:
        for a, o in obs.items():
            assert np.all(np.isfinite(o)), a
            assert env.observation_space(a).contains(o), a
        state = env.state()
        assert np.all(np.isfinite(state)) and env.state_space.contains(state)
        if not env.agents:
            break
        actions = {
            a: (rng.uniform(-1, 1, env.action_space(a).shape) * scale).astype(np.float32)
            for a in env.agents
        }
        obs, rewards, _, _, _ = env.step(actions)
        assert all(np.isfinite(r) for r in rewards.values())


NUMERIC_FIELDS = ["T", "a", "r_d", "V", "R_c", "q", "omega_max", "tau_h", "d_safe", "alpha_max"]


@settings(max_examples=60, deadline=None)
@given(
    field=st.sampled_from(NUMERIC_FIELDS),
    value=st.sampled_from([float("nan"), float("inf"), -float("inf"), -1.0, "x", None]),
)
def test_invalid_values_are_rejected_with_the_field_named(field, value):
    with pytest.raises(ValueError, match=rf"ReconConfig\.{field}\b"):
        ReconConfig.paper(**{field: value})


def finite_rollout(r):
    for name in ("ugv_pos", "ugv_vel", "ugv_centroid_est", "uav_pos", "uav_heading", "uav_omega"):
        assert np.all(np.isfinite(getattr(r, name))), name


def test_uav_exactly_on_the_centroid_and_zero_velocities():
    pos = np.random.default_rng(0).uniform(-1.7, 1.7, (7, 2))
    state = {
        "ugv_pos": pos,
        "ugv_vel": np.zeros((7, 2)),
        "uav_pos": np.broadcast_to(pos.mean(axis=0), (4, 2)).copy(),  # all four on c_hat
        "uav_heading": np.zeros(4),
    }
    r = simulate(seed=0, steps=400, initial_state=state)
    finite_rollout(r)
    # coincident UAVs are no CPA threat (t* = 0 is not in (0, tau_h)); under the literal
    # distance trigger they are, and the zero-length mu adds nothing to S_m (no NaN)
    assert not r.uav_avoiding[0].any()
    lit = simulate(ReconConfig.paper(avoidance_trigger="distance"), seed=0, steps=50,
                   initial_state=state)  # fmt: skip
    finite_rollout(lit)
    assert lit.uav_avoiding[0].all()
    np.testing.assert_array_equal(lit.uav_omega[0], -300.0)  # S_m = 0 -> sgn = -1


@pytest.mark.parametrize(
    "overrides",
    [{"n_ugv": 2, "d": ()}, {"n_ugv": 2, "d": (0.5,)}, {"d": ()}, {"d": (0.4,)}],
)
def test_small_teams(overrides):
    cfg = ReconConfig.paper(**overrides)
    finite_rollout(simulate(cfg, seed=1, steps=300))
    env = ReconParallelEnv(cfg, episode_steps=1)
    env.reset(seed=0)
    out = env.step({a: env.action_space(a).sample() for a in env.agents})
    assert env.agents == [] and all(out[3].values())  # episode length 1: truncated at once


def test_reduced_soak_run():
    res = soak(ReconConfig.paper(episode_steps=60, packet_loss=0.3, ugv_failure=2, uav_lost=0),
               envs=32, steps=150)  # fmt: skip
    assert res.env_steps == 32 * 150 and res.resets >= 32 * 2
    assert res.nonfinite == 0


# The limits of ReconConfig: huge-but-finite values of every numeric field. Each is either
# refused with a ValueError naming a field, or runs with finite observations and rewards.
REAL_FIELDS = [
    "T", "a", "r_d", "kappa", "alpha_max", "V", "R_c", "q", "omega_max", "tau_h", "d_safe",
    "ugv_min_separation", "packet_loss", "burst_p_enter", "burst_p_exit", "burst_loss",
]  # fmt: skip
RANGE_FIELDS = ["ugv_pos_range", "ugv_vel_range", "uav_pos_range", "uav_heading_range"]
INT_FIELDS = [
    "n_ugv", "knn_k", "episode_steps", "forget_after", "ugv_failure_step", "uav_lost_step",
    "jammed_ugv", "ugv_failure", "uav_lost", "actuation_latency", "n_uav",
]  # fmt: skip
huge_real = st.floats(1e3, 1.7e308) | st.floats(-1.7e308, -1e3)
huge_int = st.integers(10**3, 2**200) | st.integers(-(2**200), -(10**3)) | st.integers(2, 64)


@st.composite
def huge_overrides(draw):
    kw = {}
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["real", "range", "int", "d"]))
        if kind == "real":
            kw[draw(st.sampled_from(REAL_FIELDS))] = draw(huge_real)
        elif kind == "range":
            lo, hi = sorted((draw(huge_real), draw(huge_real)))
            kw[draw(st.sampled_from(RANGE_FIELDS))] = (lo, hi)
        elif kind == "d":
            kw["d"] = tuple(draw(st.lists(st.floats(1e3, 1.7e308), min_size=1, max_size=3)))
        else:
            name = draw(st.sampled_from(INT_FIELDS))
            kw[name] = draw(huge_int)
            if name == "ugv_failure_step":
                kw["ugv_failure"] = 0
            if name == "uav_lost_step":
                kw["uav_lost"] = 0
    kw["allow_unstable"] = draw(st.booleans())
    return kw


FIELD_NAMES = {f.name for f in dataclasses.fields(ReconConfig)}


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(overrides=huge_overrides())
@pytest.mark.slow
def test_huge_values_are_refused_by_name_or_run_finite(overrides):
    try:
        cfg = ReconConfig.paper(**overrides)
    except ValueError as err:
        match = re.match(r"ReconConfig\.(\w+): ", str(err))
        assert match and match.group(1) in FIELD_NAMES, str(err)
        return
    env = ReconParallelEnv(cfg)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        assert all(np.all(np.isfinite(o)) for o in obs.values())
        if not env.agents:
            break
        actions = {a: env.action_space(a).high for a in env.agents}  # the largest actions
        obs, rewards, _, _, _ = env.step(actions)
        assert all(np.isfinite(r) for r in rewards.values())
    team = BatchedTeam(cfg, 2)
    team.reset([np.random.default_rng(0), np.random.default_rng(1)])
    for _ in range(3):
        for group, arr in team.api_observations().items():
            assert np.all(np.isfinite(arr)), group
        for group, arr in team.rewards().items():
            assert np.all(np.isfinite(arr)), group
        if team.core.k[0] >= cfg.episode_steps:
            break
        team.step({g: -team.reference_actions(g) * 1e6 for g in team.learners})
