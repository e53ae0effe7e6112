"""Randomized conditions per episode (issue 13, item 1): validated, a pure function of the
seed, batch-invariant."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from recon_env.conditions import ConditionDistribution, as_distribution, episode_seed
from recon_env.config import ReconConfig
from recon_env.rollout import run_policies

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


def test_marl_trainer_redraws_the_conditions_per_episode(tmp_path):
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
    assert tr.env.config == tc.episode_config(0, 0)
    tr.collect()  # 10 steps of 4-step episodes: two boundaries
    assert tr.episode == 2 and tr.env.config == tc.episode_config(0, 2)
    drawn = {tc.episode_config(0, e).actuation_latency for e in range(30)}
    assert drawn == {0, 2, 5}
    with pytest.raises(ValueError, match=r"MarlConfig\.conditions"):
        MarlConfig.from_dict({**tiny, "conditions": {"latency": [9]}, "groups": ["ugv"]})
    with pytest.raises(ValueError, match=r"MarlConfig\.conditions"):
        MarlConfig.from_dict({**tiny, "terminate_on_collision": True})
    with pytest.raises(ValueError, match=r"MarlConfig\.conditions.*latency"):
        MarlConfig.from_dict({**tiny, "conditions": {"latency": [99]}})
    # a whole run: trains, saves a delay-aware policy, evaluates it from the delay rows
    run = train(tc, tmp_path / "run")
    assert run is not None
