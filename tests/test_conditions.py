"""Randomized conditions per episode: validated, a pure function of the
seed, batch-invariant; per environment inside one batch, each environment of a mixed batch
equal to its seed alone in its drawn configuration."""

from __future__ import annotations

import dataclasses
import hashlib

import numba
import numpy as np
import pytest

from recon_env.eval.rollout import run_policies
from recon_env.sim import threads
from recon_env.sim.conditions import (
    CONDITION_FIELDS,
    ConditionDistribution,
    EnvConditions,
    as_distribution,
    env_episode_seed,
    episode_seed,
)
from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore
from recon_env.task.team import BatchedTeam

BASE = ReconConfig.paper(episode_steps=40)
FIELDS = ("actuation_latency", "packet_loss", "burst_p_enter", "burst_p_exit", "burst_loss",
          "jammed_ugv", "ugv_failure", "forget_after", "uav_lost", "graph")  # fmt: skip


def _key(cfg):
    return tuple(getattr(cfg, f) for f in FIELDS)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"latency": (0, 65)}, "latency"),
        ({"latency": ()}, "latency"),
        ({"latency": (1.5,)}, "latency"),
        ({"packet_loss": (0.6, 0.2)}, "packet_loss"),
        ({"packet_loss": (0.0, 1.5)}, "packet_loss"),
        ({"p_burst": 1.5}, "p_burst"),
        ({"p_jammed": True}, "p_jammed"),
        ({"burst_p_exit": (0.0, 0.1)}, "burst_p_exit"),
        ({"forget_after": (0, 10)}, "forget_after"),
        ({"graphs": ("matrix",)}, "graphs"),
        ({"graphs": ()}, "graphs"),
        ({"graph_weights": (1.0,)}, "graph_weights"),
        ({"graph_weights": (0.0, 0.0, 0.0)}, "graph_weights"),
    ],
)
def test_invalid_distributions_are_refused(kwargs, field):
    with pytest.raises(ValueError, match=rf"^ConditionDistribution\.{field}: "):
        ConditionDistribution(**kwargs)


@pytest.mark.parametrize(
    "weights",
    [
        (True, True, True),  # booleans are not weights
        (1.0, np.bool_(True), 1.0),
        (1.0, float("nan"), 1.0),
        (1.0, float("inf"), 1.0),
        (1.0, -0.5, 1.0),
        ("1", "1", "1"),  # numeric strings
        "111",  # a string is not a sequence of weights
        ((1.0, 2.0), 1.0, 1.0),  # nested
        ([1.0], [1.0], [1.0]),
        (None, 1.0, 1.0),
        1.0,  # a scalar
        (0, 0.0, np.float64(0.0)),
        (1.0, 1.0),  # one per graph
    ],
)
def test_graph_weights_are_validated(weights):
    with pytest.raises(ValueError, match=r"^ConditionDistribution\.graph_weights: "):
        ConditionDistribution(graph_weights=weights)
    with pytest.raises(ValueError, match=r"^ConditionDistribution\.graph_weights: "):
        as_distribution({"graph_weights": weights})


@pytest.mark.parametrize("scale", [1e308, 1.7e308, 1e-300, 5e-324, 1.0])
def test_graph_weights_of_any_scale_draw_the_same_graphs(scale):
    """Relative weights: huge ones (whose sum overflows) and tiny ones draw as (1, 1, 1) and
    (2, 1, 1) do, seed for seed."""
    for ref_w, w in (((1, 1, 1), (scale,) * 3), ((2, 1, 1), (scale, scale / 2, scale / 2))):
        if w[1] == 0.0:  # 5e-324 / 2 underflows to 0: not the same weights
            continue
        ref, dist = (
            ConditionDistribution(graph_weights=ref_w),
            ConditionDistribution(graph_weights=w),
        )
        graphs = [dist.draw(episode_seed(0, 0, e), BASE).graph for e in range(300)]
        assert graphs == [ref.draw(episode_seed(0, 0, e), BASE).graph for e in range(300)]
        assert set(graphs) == {"complete", "ring", "knearest"}
    # integer and numpy weights are accepted and stored as floats
    d = ConditionDistribution(graph_weights=[np.int64(3), 1, np.float32(1.0)])
    assert d.graph_weights == (3.0, 1.0, 1.0)


def test_frozen_and_from_dict():
    dist = ConditionDistribution()
    with pytest.raises(dataclasses.FrozenInstanceError):
        dist.p_burst = 0.5
    assert as_distribution({"latency": [2, 3]}).latency == (2, 3)
    assert as_distribution(None) is None
    with pytest.raises(ValueError, match="ConditionDistribution"):
        as_distribution({"nope": 1})


def test_draw_is_a_pure_function_of_the_seed():
    dist = ConditionDistribution()
    a = dist.draw(episode_seed(3, 1, 7), BASE)
    b = dist.draw(episode_seed(3, 1, 7), BASE)
    assert a == b
    assert dist.draw(11, BASE) == dist.draw(np.random.SeedSequence(11), BASE)
    keys = {_key(dist.draw(episode_seed(3, 1, e), BASE)) for e in range(20)}
    assert len(keys) == 20  # the episodes differ
    # fixed-order uniforms: a field's draw does not depend on the other fields' settings
    other = ConditionDistribution(p_jammed=1.0, p_uav_lost=0.0, p_burst=0.0)
    for e in range(20):
        s = episode_seed(5, 0, e)
        x, y = dist.draw(s, BASE), other.draw(s, BASE)
        assert (x.actuation_latency, x.packet_loss, x.graph) == (
            y.actuation_latency, y.packet_loss, y.graph)  # fmt: skip


@pytest.mark.slow
def test_draws_cover_the_distribution():
    dist = ConditionDistribution(graph_weights=(2.0, 1.0, 1.0))
    cfgs = [dist.draw(episode_seed(0, 0, e), BASE) for e in range(800)]
    assert {c.actuation_latency for c in cfgs} == set(range(6))
    graphs = [c.graph for c in cfgs]
    assert 0.42 < graphs.count("complete") / 800 < 0.58  # weight 1/2
    loss = np.array([c.packet_loss for c in cfgs])
    assert loss.min() >= 0.0 and loss.max() <= 0.5 and 0.2 < loss.mean() < 0.3
    bursts = [c for c in cfgs if c.burst_p_enter > 0]
    assert 0.19 < len(bursts) / 800 < 0.31  # p_burst = 0.25 (about 4.5 sigma)
    assert all(0.05 <= c.burst_p_exit <= 0.2 and 0.5 <= c.burst_loss <= 0.95 for c in bursts)
    failed = [c for c in cfgs if c.ugv_failure is not None]
    assert 0.10 < len(failed) / 800 < 0.20
    assert {c.ugv_failure for c in failed} == set(range(BASE.n_ugv))
    forget = [c.forget_after for c in failed if c.forget_after is not None]
    assert 0.3 < len(forget) / len(failed) < 0.7 and min(forget) >= 20 and max(forget) <= 100
    assert all(c.forget_after is None for c in cfgs if c.ugv_failure is None)
    lost = [c.uav_lost for c in cfgs if c.uav_lost is not None]
    assert 0.05 < len(lost) / 800 < 0.15 and set(lost) <= set(range(BASE.n_uav))
    # a degenerate distribution gives exactly its values
    fixed = ConditionDistribution(latency=(2,), packet_loss=(0.3, 0.3), p_burst=0.0,
                                  p_jammed=0.0, p_ugv_failure=0.0, p_uav_lost=0.0,
                                  graphs=("ring",))  # fmt: skip
    assert fixed.draw(0, BASE) == BASE.replace(actuation_latency=2, packet_loss=0.3, graph="ring")


def _faulty_draw() -> ReconConfig:
    dist = ConditionDistribution(latency=(3,), p_burst=1.0, p_ugv_failure=1.0, p_uav_lost=1.0)
    return dist.draw(episode_seed(1, 0, 0), BASE)


def test_trajectory_reproducible_and_batch_invariant():
    cfg = _faulty_draw()
    assert cfg.has_faults and cfg.actuation_latency == 3
    seeds = [4, 5, 6]
    batched, _ = run_policies(cfg, seeds=seeds)
    again, _ = run_policies(_faulty_draw(), seeds=seeds)
    for b, s in enumerate(seeds):
        (alone,), _ = run_policies(cfg, seeds=[s])
        for name in ("ugv_pos", "uav_pos", "uav_omega", "ugv_alive", "uav_alive"):
            np.testing.assert_array_equal(getattr(batched[b], name), getattr(alone, name))
            np.testing.assert_array_equal(getattr(batched[b], name), getattr(again[b], name))


# ---------------------------------------------------------------------- per environment
MIXED = ConditionDistribution(latency=(0, 1, 3, 5), p_burst=0.5, p_jammed=0.3, p_ugv_failure=0.5,
                              p_forget=0.5, forget_after=(5, 20), p_uav_lost=0.5,
                              graphs=("complete",))  # fmt: skip
BASE30 = ReconConfig.paper(episode_steps=30)


def test_split_draws_and_the_fields_that_vary_per_environment():
    dist = ConditionDistribution()
    for e in range(30):
        s = episode_seed(2, 0, e)
        over = dist.overrides(s, BASE)
        assert set(over) - {"graph"} <= set(CONDITION_FIELDS)
        cond, graph = dist.draw_conditions(s, BASE), dist.draw_graph(s, BASE)
        assert cond.graph == BASE.graph and _key(cond)[:-1] == _key(dist.draw(s, BASE))[:-1]
        assert graph == BASE.replace(graph=graph.graph, knn_k=graph.knn_k)
        assert dist.draw(s, BASE) == dist.draw_conditions(s, graph)
    a, b = env_episode_seed(1, (0, 2), 3, 4), env_episode_seed(1, (0, 2), 3, 4)
    assert a.entropy == b.entropy and a.spawn_key == b.spawn_key == (0x434F4E44, 0, 2, 3, 4)
    assert env_episode_seed(1, 5, 0, 0).spawn_key == (0x434F4E44, 5, 0, 0)
    for bad in ({"seed": -1}, {"seed": 1.5}, {"batch": ()}, {"batch": (1, -2)}, {"batch": "x"}):
        with pytest.raises(ValueError, match=r"^EnvConditions\."):
            EnvConditions(MIXED, **bad)


def _record(team, b, obs=None, rewards=None):
    """Environment b's state tables, delays, API observation and reward (``obs`` and
    ``rewards``: the batch's, computed once per step by the caller of many records)."""
    core, L = team.core, team.env_configs[b].actuation_latency
    arrays = [getattr(core, n)[b] for n in ReconCore.STATE if n != "uav_pending"]
    arrays += [core.uav_pending[b, :, :L], team.world.uav_latency[b]]
    obs = team.api_observations()["uav"] if obs is None else obs
    rewards = team.rewards()["uav"] if rewards is None else rewards
    return [np.array(a) for a in [*arrays, obs[b], rewards[b]]]


def _actions(b, e, t):
    return np.random.default_rng([b, e, t]).uniform(-1.2, 1.2, (BASE30.n_uav, 1))


def _mixed_run(conds, B, steps):
    """Steps of a mixed batch (UAV learners on the delay-aware observation, UGVs on autopilot)
    with partial resets: every environment at its episode end, the odd ones also at step 12.
    Returns the per-environment records, per episode, and the team."""
    team = BatchedTeam(BASE30, B, learners=("uav",), conditions=conds,
                       observation_fn="uav_body_delay")  # fmt: skip
    rngs = [np.random.default_rng(100 + b) for b in range(B)]
    team.reset(rngs)
    obs, rew = team.api_observations()["uav"], team.rewards()["uav"]
    hist = [[[_record(team, b, obs, rew)]] for b in range(B)]
    local = np.zeros(B, dtype=int)
    for step in range(steps):
        ep = team.episodes - 1
        team.step({"uav": np.stack([_actions(b, ep[b], local[b]) for b in range(B)])})
        local += 1
        obs, rew = team.api_observations()["uav"], team.rewards()["uav"]
        for b in range(B):
            hist[b][-1].append(_record(team, b, obs, rew))
        done = team.truncated() | ((step == 12) & (np.arange(B) % 2 == 1))
        ids = np.flatnonzero(done)
        if len(ids):
            team.reset([rngs[b] for b in ids], env_ids=ids)
            local[ids] = 0
            obs, rew = team.api_observations()["uav"], team.rewards()["uav"]
            for b in ids:
                hist[b].append([_record(team, b, obs, rew)])
    return hist, team


@pytest.mark.slow
def test_mixed_batch_equals_single_runs_bit_for_bit():
    conds = EnvConditions(MIXED, seed=7, batch=(0, 1))
    B = 6
    hist, team = _mixed_run(conds, B, 75)
    assert team.episodes.tolist() == [3, 4] * 3
    drawn = [conds.draw(b, e, BASE30) for b in range(B) for e in range(len(hist[b]))]
    assert len({c.actuation_latency for c in drawn}) >= 3  # the batch is mixed
    assert any(c.ugv_failure is not None for c in drawn) and any(c.uav_lost for c in drawn)
    assert any(c.forget_after for c in drawn) and any(c.burst_p_enter > 0 for c in drawn)
    assert len({c.packet_loss for c in drawn}) == len(drawn)
    for b in range(B):
        rng = np.random.default_rng(100 + b)  # the same generator, continued over episodes
        for e, episode in enumerate(hist[b]):
            one = BatchedTeam(conds.draw(b, e, BASE30), 1, learners=("uav",),
                              observation_fn="uav_body_delay")  # fmt: skip
            one.reset([rng])
            alone = [_record(one, 0)]
            for t in range(len(episode) - 1):
                one.step({"uav": _actions(b, e, t)[None]})
                alone.append(_record(one, 0))
            for t, (x, y) in enumerate(zip(episode, alone, strict=True)):
                for i, (u, v) in enumerate(zip(x, y, strict=True)):
                    assert np.array_equal(u, v), (b, e, t, i)


def _digest(conds, B, steps=40):
    hist, team = _mixed_run(conds, B, steps)
    h = hashlib.sha256()
    for env in hist:
        for episode in env:
            for rec in episode:
                for a in rec:
                    h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest(), [tuple(_key(c)) for c in team.env_configs]


@pytest.mark.slow
def test_env_conditions_reproducible_and_thread_invariant():
    B = threads.PARALLEL_MIN_BATCH + 8  # the parallel builds run at this size
    conds = EnvConditions(MIXED, seed=3)
    out = {}
    try:
        threads.set_policy("fixed")
        for n in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
            threads.set_num_threads(n)
            out[n] = _digest(conds, B)
    finally:
        threads.set_policy("adaptive")
        threads.set_num_threads(None)
    assert len({v[0] for v in out.values()}) == 1  # every thread count: the same bits
    again = _digest(EnvConditions(MIXED, seed=3), 4, 20)
    assert again == _digest(conds, 4, 20)  # same seed, same draws and trajectories
    other = _digest(EnvConditions(MIXED, seed=3, batch=1), 4, 20)
    assert other[1] != again[1]  # another batch key draws other conditions


def test_per_environment_conditions_are_validated():
    core = ReconCore(BASE30, 2)
    rngs = [np.random.default_rng(b) for b in range(2)]
    with pytest.raises(ValueError, match="per_env_conditions"):
        core.reset(rngs, configs=[BASE30, BASE30])
    with pytest.raises(ValueError, match="per_env_conditions"):
        ReconCore(BASE30, 2, max_latency=3)
    with pytest.raises(ValueError, match="max_latency"):
        ReconCore(BASE30.replace(actuation_latency=4), 2, per_env_conditions=True, max_latency=3)
    core = ReconCore(BASE30, 2, per_env_conditions=True, max_latency=2)
    for bad, match in ((BASE30.replace(graph="ring"), r"configs\[1\]\.graph"),
                       (BASE30.replace(actuation_latency=3), r"configs\[1\]\.actuation_latency"),
                       (BASE30.replace(V=40.0), r"configs\[1\]\.V")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            core.reset(rngs, configs=[BASE30, bad])
    with pytest.raises(ValueError, match="configs"):
        core.reset(rngs, configs=[BASE30])
    team = BatchedTeam(BASE30, 2, conditions=EnvConditions(MIXED))
    with pytest.raises(ValueError, match="generators"):
        team.reset(rngs[:1])
    assert team.episodes.tolist() == [0, 0]  # nothing drawn or counted
    with pytest.raises(ValueError, match="conditions: latency 6"):
        BatchedTeam(BASE30, 2, learners=("uav",), observation_fn="uav_delay",
                    conditions=EnvConditions(ConditionDistribution(latency=(0, 6))))  # fmt: skip
    with pytest.raises(TypeError, match="EnvConditions"):
        BatchedTeam(BASE30, 2, conditions=MIXED)


@pytest.mark.slow
def test_marl_trainer_draws_the_conditions_per_environment(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    from training.marl import MarlConfig, Trainer, train

    tiny = {"n_envs": 2, "rollout_steps": 10, "total_frames": 40, "minibatch_size": 20,
            "n_epochs": 1, "env_overrides": {"episode_steps": 4},
            "eval_overrides": {"episode_steps": 6}, "eval_seeds": [1000],
            "tensorboard": False, "observation": "uav_body_delay",
            "conditions": {"latency": [0, 2, 5], "graphs": ["complete", "ring"]}}  # fmt: skip
    tc = MarlConfig.from_dict(tiny)
    assert MarlConfig.from_dict(tc.to_dict()) == tc
    tr = Trainer(tc)
    cfg0, conds = tc.batch_config(0, 0), tc.env_conditions(0, 0)
    assert tr.env.config == cfg0 and conds == EnvConditions(tc.conditions, tc.seed, (0, 0))
    assert tr.env.team.env_configs == [conds.draw(b, 0, cfg0) for b in range(2)]
    tr.collect()  # 10 steps of 4-step episodes: two boundaries, two graph draws
    assert tr.round == 2 and tr.env.config == tc.batch_config(0, 2)
    assert tr.env.team.episodes.tolist() == [1, 1]
    drawn = {conds.draw(b, e, cfg0).actuation_latency for b in range(2) for e in range(15)}
    assert drawn == {0, 2, 5}
    one = MarlConfig.from_dict({**tiny, "conditions": {"latency": [0, 2, 5],
                                                      "graphs": ["ring"]}})  # fmt: skip
    tr1 = Trainer(one)
    tr1.collect()  # one graph: never rebuilt, every reset draws the next episode
    assert tr1.round == 0 and tr1.env.team.episodes.tolist() == [3, 3]
    cfg1 = one.batch_config(0)
    assert cfg1.graph == "ring" and tr1.env.team.env_configs == [
        one.env_conditions(0).draw(b, 2, cfg1) for b in range(2)
    ]
    MarlConfig.from_dict({**tiny, "conditions": {"graphs": ["ring"]},
                          "terminate_on_collision": True})  # fmt: skip
    with pytest.raises(ValueError, match=r"MarlConfig\.conditions"):
        MarlConfig.from_dict({**tiny, "conditions": {"latency": [9]}, "groups": ["ugv"]})
    with pytest.raises(ValueError, match=r"MarlConfig\.conditions.*several graphs"):
        MarlConfig.from_dict({**tiny, "terminate_on_collision": True})
    with pytest.raises(ValueError, match=r"MarlConfig\.conditions.*latency"):
        MarlConfig.from_dict({**tiny, "conditions": {"latency": [99]}})
    # a whole run: trains, saves a delay-aware policy, evaluates it from the delay rows
    run = train(tc, tmp_path / "run")
    assert run is not None
