"""A loaded policy knows how to act: shipped names, its observation hook and action units, and
``for_env`` fitting it to every entry point (or refusing with a clear message)."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import recon_env
from recon_env.eval.benchmark import resolve_policy
from recon_env.eval.benchmark.run import _run_episodes
from recon_env.eval.benchmark.scenarios import SCENARIOS
from recon_env.policies.policy_file import load_policy, shipped_policies

K, SEED = 120, 1000


def _parallel_omega(policy, seed=SEED, **kwargs):
    """Applied UAV rates (K, M) and the number of clipped actions, in the PettingZoo env."""
    env = recon_env.parallel_env(
        learners=("uav",), observation_fn=policy.observation_fn, episode_steps=K, **kwargs
    )
    fitted = policy.for_env(env)
    obs, _ = env.reset(seed=seed)
    omega, clipped = [], 0
    while env.agents:
        obs, _, _, _, infos = env.step(fitted.act(obs))
        omega.append([infos[a]["omega"] for a in env.possible_agents])
        clipped += sum(bool(infos[a]["action_clipped"]) for a in infos)
    return np.array(omega), clipped, fitted


@pytest.mark.slow
@pytest.mark.parametrize("name", ["uav-robust", "uav-latency1"])
def test_a_policy_by_name_acts_identically_in_every_entry_point(name):
    """The same rates, to 1e-6 rad/s (in fact bit for bit), through the ParallelEnv
    (Recon-v1, normalized actions), the Gymnasium team view, the SB3 VecEnv and the benchmark;
    the hook comes from the policy (``uav_delay`` for a delay-aware one, else the default)."""
    from recon_env.envs.sb3 import ReconVecEnv

    policy = load_policy(name)
    assert policy.name == name and policy.units == "physical"
    want_hook = "uav_delay" if policy.observation == "uav_body_delay" else "default"
    assert policy.observation_fn == want_hook
    par, clipped, fitted = _parallel_omega(policy)
    assert fitted.units == "normalized" and clipped == 0 and par.shape == (K, 4)

    genv = gymnasium.make(
        "recon_env/UAVTeam-v0", observation_fn=policy.observation_fn, episode_steps=K
    )
    g = policy.for_env(genv)
    obs, _ = genv.reset(seed=SEED)
    gym, done = [], False
    while not done:
        obs, _, term, trunc, info = genv.step(g.predict(obs)[0])
        gym.append(np.asarray(info["omega"]))
        done = term or trunc
    np.testing.assert_allclose(np.array(gym), par, rtol=0, atol=1e-6)

    venv = ReconVecEnv(
        "uav", n_envs=1, seed=SEED, observation_fn=policy.observation_fn, episode_steps=K,
        info_metrics=True,
    )  # fmt: skip
    v = policy.for_env(venv)
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    assert policy.for_env(VecMonitor(venv)).units == "normalized"
    with pytest.raises(ValueError, match="VecNormalize changes the observations"):
        policy.for_env(VecNormalize(venv))
    obs, vec = venv.reset(), []
    for _ in range(K):
        obs, _, _, infos = venv.step(v.predict(obs)[0])
        vec.append([i["omega"] for i in infos])
    np.testing.assert_allclose(np.array(vec), par, rtol=0, atol=1e-6)

    cfg = SCENARIOS["paper"].config(episode_steps=K)
    rollouts = _run_episodes([resolve_policy(name)], cfg, "uav", [SEED], reward_fn=None)[0].rollouts
    np.testing.assert_allclose(rollouts[0].uav_omega, par, rtol=0, atol=1e-6)


@pytest.mark.slow
def test_physical_units_are_fitted_to_recon_v1_and_v0():
    """Fed to Recon-v1 unfitted, the physical policy's actions are clipped nearly always; the
    fitted policy is never clipped, in v1 (normalized) nor in v0 (physical), and its first
    actions agree between the two (float32 rounding of the physical value aside)."""
    policy = load_policy("uav-robust")
    env = recon_env.parallel_env(learners=("uav",), observation_fn="uav_delay", episode_steps=K)
    obs, _ = env.reset(seed=SEED)
    clipped = 0
    with pytest.warns(UserWarning, match=r"uav-robust: acting in physical units .*for_env") as w:
        while env.agents:  # the mistake for_env prevents: physical actions in a [-1, 1] box
            obs, _, _, _, infos = env.step(policy.act(obs))
            clipped += sum(bool(infos[a]["action_clipped"]) for a in infos)
    assert clipped > K * 4 // 2  # ... and it is not silent: one warning, not one per step
    assert sum("acting in physical units" in str(x.message) for x in w) == 1
    _, v1_clipped, fitted = _parallel_omega(policy)
    v0 = recon_env.envs.environment.parallel_env_v0(
        learners=("uav",), observation_fn="uav_delay", episode_steps=K
    )
    physical = policy.for_env(v0)
    assert (v1_clipped, physical.units, fitted.units) == (0, "physical", "normalized")
    obs, _ = v0.reset(seed=SEED)
    a0, a1 = physical.act(obs), fitted.act(obs)
    for agent in a0:
        np.testing.assert_allclose(a0[agent], a1[agent] * policy.config.omega_max, rtol=1e-6)
    clipped = 0
    while v0.agents:
        obs, _, _, _, infos = v0.step(physical.act(obs))
        clipped += sum(bool(infos[a]["action_clipped"]) for a in infos)
    assert clipped == 0


def test_for_env_refuses_with_what_to_change():
    uav = load_policy("uav-robust")
    ugv = load_policy("ugv-flock")
    plain = recon_env.parallel_env(learners=("uav",))
    with pytest.raises(ValueError, match=r"uav-robust: .*observation_fn='uav_delay'"):
        uav.for_env(plain)
    with pytest.raises(ValueError, match=r"ugv policy .*learners are \('uav',\)"):
        ugv.for_env(plain)
    # the UAV-row hooks pass the default UGV rows through: a UGV policy acts there
    both = recon_env.parallel_env(observation_fn="uav_delay")
    assert ugv.for_env(both).agents == tuple(f"ugv_{i}" for i in range(7))
    with pytest.raises(ValueError, match=r"observes 57 values.*N = 5 UGVs"):
        ugv.for_env(recon_env.parallel_env(learners=("ugv",), n_ugv=5))
    with pytest.raises(ValueError, match=r"observes 32 values.*M = 3 UAVs"):
        uav.for_env(recon_env.parallel_env(observation_fn="uav_delay", n_uav=3, d=(0.8, 1.0, 1.2)))
    with pytest.raises(ValueError, match=r"learners are \('ugv',\)"):
        uav.for_env(gymnasium.make("recon_env/UGVFlock-v0"))
    view = gymnasium.make("recon_env/UAVOrbit-v0", observation_fn="uav_delay")
    scaled = gymnasium.wrappers.TransformObservation(view, lambda o: 2 * o, view.observation_space)
    with pytest.raises(ValueError, match="TransformObservation changes the observations"):
        uav.for_env(scaled)
    with pytest.raises(ValueError, match="RescaleAction changes"):
        uav.for_env(gymnasium.wrappers.RescaleAction(view, -2.0, 2.0))
    for other in (object(), "Recon-v1", None):
        with pytest.raises(ValueError, match="not a recon-env environment"):
            uav.for_env(other)


def test_fitted_policies_act_on_each_layout():
    """Single-agent view: (D,) -> (1,); team view: the joint row; AEC form: per agent; the
    VecEnv: (slots, D); a dict answers only for the policy's own agents."""
    uav = load_policy("uav-robust")
    single = gymnasium.make("recon_env/UAVOrbit-v0", agent_index=2, observation_fn="uav_delay")
    obs, _ = single.reset(seed=3)
    act = uav.for_env(single).predict(obs)[0]
    assert act.shape == (1,) and act.dtype == np.float32 and abs(act[0]) <= 1
    team = gymnasium.make("recon_env/UAVTeam-v0", observation_fn="uav_delay")
    fitted = uav.for_env(team)
    obs, _ = team.reset(seed=3)
    joint = fitted.predict(obs)[0]
    assert joint.shape == team.action_space.shape == (4,)
    rows = uav.for_config(uav.config, normalize_actions=True).predict(obs.reshape(4, -1))[0]
    np.testing.assert_array_equal(joint, rows.reshape(4))
    with pytest.raises(ValueError, match="joint row of 4 uav observations"):
        fitted.predict(obs[:-1])
    aec = recon_env.env(observation_fn="uav_delay")
    aec.reset(seed=3)
    a_fit = uav.for_env(aec)
    assert a_fit.units == "normalized" and a_fit.agents == ("uav_0", "uav_1", "uav_2", "uav_3")
    par = recon_env.parallel_env(observation_fn="uav_delay")
    obs, _ = par.reset(seed=3)
    acts = uav.for_env(par).act(obs)
    assert sorted(acts) == ["uav_0", "uav_1", "uav_2", "uav_3"]
    assert uav.for_env(par).act({"ugv_0": obs["ugv_0"]}) == {}
    from recon_env.task.team import BatchedTeam

    team = BatchedTeam(uav.config, 2, learners=("uav",), observation_fn="uav_delay")
    assert uav.for_env(team).units == "physical"  # a BatchedTeam's raw default


def test_for_env_fits_the_torchrl_env():
    pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    from recon_env.envs.torchrl import ReconTorchRLEnv

    uav = load_policy("uav-robust")
    env = ReconTorchRLEnv(n_envs=2, learners=("uav",), observation_fn="uav_delay", seed=5)
    fitted = uav.for_env(env)
    td = env.reset()
    obs = td["uav", "observation"].numpy()
    act = fitted.predict(obs)[0]
    assert fitted.units == "normalized" and act.shape == (2, 4, 1)
    np.testing.assert_array_equal(
        act, uav.for_config(env.config, normalize_actions=True).predict(obs)[0]
    )
    with pytest.raises(ValueError, match="observation_fn='uav_delay'"):
        uav.for_env(ReconTorchRLEnv(n_envs=1, learners=("uav",)))


def test_shipped_names_and_misspelt_ones():
    names = shipped_policies()
    assert {"pretrained", "uav-robust", "ugv-flock"} <= set(names) and names == sorted(names)
    for typo, guess in (("uav-robst", "uav-robust"), ("ugv_flock", "ugv-flock")):
        with pytest.raises(ValueError, match=f"did you mean '{guess}'") as err:
            load_policy(typo)
        assert all(n in str(err.value) for n in names)
    with pytest.raises(ValueError, match="shipped policies: pretrained, ") as err:
        load_policy("zzzzzz")
    assert "did you mean" not in str(err.value)


def test_the_documented_example_runs():
    """The docs/marl.md example of acting with a shipped policy."""
    import re
    from pathlib import Path

    page = Path(__file__).resolve().parents[1] / "docs" / "marl.md"
    blocks = [
        b
        for b in re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
        if "for_env" in b
    ]
    assert blocks
    for code in blocks:
        scope: dict = {}
        exec(compile(code, str(page), "exec"), scope)
        assert scope["policy"].units == "normalized"
        assert not any(i["action_clipped"] for i in scope["infos"].values())


def test_a_loaded_policy_object_is_run_by_the_benchmark_as_its_spec():
    """``run_benchmark({"x": load_policy(...)})`` flies the policy as the spec does: its hook
    (``uav_delay``) and its actions scaled as the environments scale them, whatever units
    the object was loaded with."""
    from recon_env.eval.benchmark import run_benchmark

    kw = {"seeds": [0], "overrides": {"episode_steps": 40}, "plots": False, "progress": False}
    by_spec = run_benchmark({"x": "uav-robust"}, **kw).episodes
    for units in (False, True):
        obj = load_policy("uav-robust", normalize_actions=units)
        assert resolve_policy(obj).kind == "learned"
        got = run_benchmark({"x": obj}, **kw).episodes[0]
        same = {k: v for k, v in got.items() if "wall" not in k}
        assert same == {k: v for k, v in by_spec[0].items() if "wall" not in k}


@pytest.mark.parametrize("chosen", [False, True])
def test_chosen_units_act_without_the_units_warning(chosen, recwarn):
    """Units chosen at loading (either way), or by for_env, never warn; for_config keeps the
    choice (or its absence)."""
    policy = load_policy("uav-robust", normalize_actions=chosen)
    env = recon_env.parallel_env(learners=("uav",), observation_fn="uav_delay", episode_steps=5)
    obs, _ = env.reset(seed=SEED)
    policy.act(obs)
    policy.for_config(policy.config).act(obs)
    load_policy("uav-robust").for_env(env).act(obs)
    assert not [x for x in recwarn if "no action units were chosen" in str(x.message)]
    unchosen = load_policy("uav-robust").for_config(policy.config)
    with pytest.warns(UserWarning, match="no action units were chosen"):
        unchosen.act(obs)


# ---------------------------------------------------------------------- a policy answers
class _Answering(recon_env.task.policy.Policy):
    """A policy that answers for itself, as a user would write one: it flies the UAVs at a
    fixed normalized rate, from the rows of the hook it names."""

    normalize_actions = True

    def __init__(self, group="uav", observation_fn="default", rate=0.25):
        self.group, self.observation_fn, self.rate = group, observation_fn, rate

    def _actions(self, obs):
        return np.full((*obs.shape[:-1], 1), self.rate)


def _bench(policies, **kw):
    from recon_env.eval.benchmark import run_benchmark

    args = {"seeds": [0], "overrides": {"episode_steps": 30}, "plots": False, "progress": False}
    return run_benchmark(policies, **{**args, **kw})


def test_the_benchmark_asks_the_policy_for_its_hook_group_and_units():
    """What the episodes are built with comes from the policy object: the hook it names (the
    ``uav_delay`` rows are wider: the actor sees them), its units (normalized, scaled by the
    bound like the environments do) and its group."""
    from recon_env.eval.benchmark.policy_specs import probe_observations

    cfg = SCENARIOS["paper"].config(episode_steps=30)
    seen = {}

    class Recording(_Answering):
        def _actions(self, obs):
            seen[self.observation_fn] = obs.shape[-1]
            return super()._actions(obs)

    widths = {h: probe_observations(cfg, h)["uav"].shape[-1] for h in ("default", "uav_delay")}
    assert widths["uav_delay"] > widths["default"]
    for hook in ("default", "uav_delay"):
        pol = resolve_policy(Recording(observation_fn=hook))
        assert pol.kind == "object" and pol.observation_fn(cfg, "uav") == hook
        rollouts = _run_episodes([pol], cfg, "uav", [0], reward_fn=None)[0].rollouts
        assert seen[hook] == widths[hook]
        np.testing.assert_array_equal(rollouts[0].uav_omega[0], 0.25 * cfg.omega_max)
    with pytest.raises(recon_env.eval.benchmark.BenchmarkError, match="not a uav policy"):
        _bench({"x": _Answering(group="ugv")}, group="uav")


def test_a_policy_whose_actor_is_none_flies_the_reference_controller():
    class Reference(_Answering):
        def actor(self, config, group, seeds):
            return None

    a = _bench({"x": Reference()}).episodes[0]
    b = _bench({"x": "analytic"}).episodes[0]
    assert {k: v for k, v in a.items() if "wall" not in k and k != "policy"} == {
        k: v for k, v in b.items() if "wall" not in k and k != "policy"
    }


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"group": 5}, r"its \.group is 5, not one of"),
        ({"group": "team"}, r"its \.group is 'team'"),
        ({"observation_fn": "no_such_hook"}, "no_such_hook"),
        ({"observation_fn": ""}, "observation"),
        ({"observation_fn": ["default"]}, "observation_fn is list, not the name"),
        ({"observation_fn": None}, "observation_fn is NoneType"),
        ({"rate": float("nan")}, "non-finite uav actions"),
        ({"rate": float("inf")}, "non-finite uav actions"),
    ],
    ids=lambda v: repr(v)[:30],
)
def test_a_policy_answering_badly_is_refused_before_any_episode(monkeypatch, change, message):
    """A wrong answer (a group that is not one, an unknown or non-string hook, non-finite
    actions) is a BenchmarkError naming it, raised before any episode runs."""
    import recon_env.eval.rollout as rollout

    def no_episodes(*a, **k):
        raise AssertionError("an episode ran")

    monkeypatch.setattr(rollout, "run_policies", no_episodes)
    pol = _Answering()
    for key, value in change.items():
        setattr(pol, key, value)
    with pytest.raises(recon_env.eval.benchmark.BenchmarkError, match=message):
        _bench({"x": pol})


def test_a_policy_whose_actor_misbehaves_is_named():
    class WrongShape(_Answering):
        def actor(self, config, group, seeds):
            return lambda obs: np.zeros((obs.shape[0] + 1, 1))

    class Raises(_Answering):
        def actor(self, config, group, seeds):
            def act(obs):
                raise RuntimeError("boom")

            return act

    class NotAPolicy(_Answering):
        def acting(self, config, group):
            return object()

    with pytest.raises(recon_env.eval.benchmark.BenchmarkError, match=r"'x'.*shape \(5, 1\)"):
        _bench({"x": WrongShape()})
    with pytest.raises(recon_env.eval.benchmark.BenchmarkError, match="RuntimeError: boom"):
        _bench({"x": Raises()})
    with pytest.raises(recon_env.eval.benchmark.BenchmarkError, match="acting\\(\\) gave object"):
        _bench({"x": NotAPolicy()})


def test_shielded_policy_answers_with_the_wrapped_policy():
    """SPEC+shield keeps the wrapped policy's hook and group, and a policy object under the
    shield is shielded (its actions replaced where a collision is imminent)."""
    from recon_env.policies.shield import ShieldedPolicy

    cfg = SCENARIOS["paper"].config(episode_steps=30)
    inner = load_policy("uav-robust")
    wrapped = ShieldedPolicy(inner)
    assert (wrapped.group, wrapped.observation_fn) == ("uav", "uav_delay")
    assert wrapped.mismatch(cfg, "ugv") == inner.mismatch(cfg, "ugv") is not None
    assert wrapped.acting(cfg, "uav").inner is inner
    assert ShieldedPolicy(_Answering()).actor(cfg, "ugv", [0]) is not None  # UGVs: unchanged
    resolved = resolve_policy("uav-robust+shield")
    assert resolved.observation_fn(cfg, "uav") == "uav_delay"
    assert isinstance(resolved.policy, ShieldedPolicy)


@pytest.mark.parametrize(
    ("policies", "message"),
    [
        ("", "no policies given"),
        (" , ,", "no policies given"),
        ([], "no policies given"),
        ({}, "no policies given"),
        ("analytic,analytic", "repeated policy name"),
        ({"a": "analytic", "b": "nope-not-shipped"}, "nope-not-shipped"),
        (["analytic", 3], "neither a spec string nor an object with predict"),
    ],
    ids=lambda v: repr(v)[:30],
)
def test_resolve_policies_refuses_bad_sets(policies, message):
    from recon_env.eval.benchmark import BenchmarkError
    from recon_env.eval.benchmark.policy_specs import resolve_policies

    with pytest.raises(BenchmarkError, match=message):
        resolve_policies(policies)


def test_resolve_policies_names_and_order():
    from recon_env.eval.benchmark.policy_specs import resolve, resolve_policies

    got = resolve_policies("analytic, zero,uav-robust+shield")
    assert [p.name for p in got] == ["analytic", "zero", "uav-robust+shield"]
    assert [p.kind for p in got] == ["builtin", "builtin", "shielded"]
    named = resolve_policies({"ref": "analytic", "mine": _Answering()})
    assert [(p.name, p.kind) for p in named] == [("ref", "builtin"), ("mine", "object")]
    assert resolve("uav-robust").policy.group == "uav"
