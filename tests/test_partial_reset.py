"""Partial resets: which environments an ``env_ids`` argument names, at every entry point.

``ReconCore.reset``, ``BatchedTeam.reset`` and ``ReconTorchRLEnv.reset_arrays`` read a boolean
array as a mask over the environments and an integer array as distinct ids in 0..B-1; anything
else is refused with a ``ValueError`` naming ``env_ids`` before any state changes.
"""

from __future__ import annotations

import numpy as np
import pytest

from recon_env.sim.conditions import ConditionDistribution, EnvConditions
from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore, check_env_ids
from recon_env.task.team import BatchedTeam

B = 3
CFG = ReconConfig.paper(episode_steps=20)

BAD_IDS = [
    ([-1], "out of range"),  # no wrapping to the last environment
    ([0, -3], "out of range"),
    ([B], "out of range"),
    ([10**12], "out of range"),
    ([0, 0], "more than once"),
    ([2, 1, 2], "more than once"),
    ([0.0], "integers"),
    ([1.5], "integers"),
    (["0"], "integers"),
    ([None], "integers"),
    ([1 + 0j], "integers"),
    ([True, False], "one entry per environment"),  # a mask of the wrong length
    ([True] * (B + 1), "one entry per environment"),
    ([[0, 1]], "shape"),
    (1, "shape"),  # a bare id, not a sequence
    ([[0], [1, 2]], "not a sequence"),  # ragged
]


def _rngs(n: int, base: int = 100) -> list[np.random.Generator]:
    return [np.random.default_rng(base + i) for i in range(n)]


def test_check_env_ids_reads_masks_and_ids():
    np.testing.assert_array_equal(check_env_ids([True, False, True], B), [0, 2])
    np.testing.assert_array_equal(check_env_ids(np.array([False, True, False]), B), [1])
    np.testing.assert_array_equal(check_env_ids([2, 0], B), [2, 0])  # order kept (generators)
    np.testing.assert_array_equal(check_env_ids(np.array([1], np.uint8), B), [1])
    assert check_env_ids([], B).size == 0
    assert check_env_ids([False] * B, B).size == 0
    assert check_env_ids(None, B) is None
    assert check_env_ids([0, 1], B).dtype == np.int64


@pytest.mark.parametrize(("ids", "match"), BAD_IDS)
def test_check_env_ids_refuses(ids, match):
    with pytest.raises(ValueError, match=rf"env_ids.*{match}"):
        check_env_ids(ids, B)


def _advanced_core() -> ReconCore:
    core = ReconCore(CFG, B)
    core.reset(_rngs(B, 0))
    for _ in range(3):
        core.advance(np.zeros((B, CFG.n_ugv, 2)), np.full((B, CFG.n_uav), 0.1))
    return core


def _snapshot(core: ReconCore) -> dict[str, np.ndarray]:
    return {name: np.array(getattr(core, name)) for name in ReconCore.STATE}


def _assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray], env=slice(None)) -> None:
    for name in a:
        np.testing.assert_array_equal(a[name][env], b[name][env], err_msg=name)


def test_core_mask_resets_the_masked_environments():
    by_mask, by_ids = _advanced_core(), _advanced_core()
    before = _snapshot(by_mask)
    by_mask.reset(_rngs(2), env_ids=[True, False, True])
    by_ids.reset(_rngs(2), env_ids=[0, 2])
    assert by_mask.k.tolist() == [0, 3, 0]  # not the ids 1, 0, 1
    _assert_same(_snapshot(by_mask), _snapshot(by_ids))
    _assert_same(_snapshot(by_mask), before, env=1)
    # a mask as a numpy array, and an all-False mask that resets nothing
    by_mask.reset(_rngs(1, 7), env_ids=np.array([False, True, False]))
    assert by_mask.k.tolist() == [0, 0, 0]
    after = _snapshot(by_mask)
    by_mask.reset([], env_ids=np.zeros(B, dtype=bool))
    _assert_same(_snapshot(by_mask), after)


@pytest.mark.parametrize(("ids", "match"), BAD_IDS)
def test_core_refuses_bad_ids_and_keeps_its_state(ids, match):
    core = _advanced_core()
    before = _snapshot(core)
    with pytest.raises(ValueError, match=rf"env_ids.*{match}"):
        core.reset(_rngs(1), env_ids=ids)
    _assert_same(_snapshot(core), before)


def _team(conditions: EnvConditions | None = None) -> BatchedTeam:
    team = BatchedTeam(CFG, B, learners=("uav",), conditions=conditions)
    team.reset(_rngs(B, 0))
    for _ in range(3):
        team.step({"uav": np.full((B, CFG.n_uav, 1), 0.2)})
    return team


def test_team_mask_resets_the_masked_environments():
    by_mask, by_ids = _team(), _team()
    by_mask.reset(_rngs(2), env_ids=[True, False, True])
    by_ids.reset(_rngs(2), env_ids=np.array([0, 2]))
    assert by_mask.core.k.tolist() == [0, 3, 0]
    _assert_same(_snapshot(by_mask.core), _snapshot(by_ids.core))
    np.testing.assert_array_equal(
        by_mask.api_observations()["uav"], by_ids.api_observations()["uav"]
    )
    assert not by_mask._omega[[0, 2]].any() and by_mask._omega[1].any()


@pytest.mark.parametrize(("ids", "match"), BAD_IDS[:8])
def test_team_refuses_bad_ids_before_drawing_conditions(ids, match):
    dist = ConditionDistribution(latency=(0, 1))
    team = _team(EnvConditions(dist, seed=0))
    before, episodes = _snapshot(team.core), team.episodes.copy()
    obs = team.api_observations()["uav"].copy()
    with pytest.raises(ValueError, match=rf"env_ids.*{match}"):
        team.reset(_rngs(len(ids)), env_ids=ids)
    _assert_same(_snapshot(team.core), before)
    np.testing.assert_array_equal(team.episodes, episodes)  # no episode drawn or counted
    np.testing.assert_array_equal(team.api_observations()["uav"], obs)


def test_team_mask_with_conditions_counts_the_masked_episodes():
    dist = ConditionDistribution(latency=(0, 1))
    team = _team(EnvConditions(dist, seed=0))
    team.reset(_rngs(2), env_ids=[False, True, True])
    assert team.episodes.tolist() == [1, 2, 2]
    assert team.core.k.tolist() == [3, 0, 0]


torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")


def _torchrl_env():
    from recon_env.envs.torchrl import ReconTorchRLEnv

    env = ReconTorchRLEnv(n_envs=B, learners=("uav",), config=CFG, seed=4)
    env.reset_arrays()
    for _ in range(3):
        env.step_arrays({"uav": np.full((B, CFG.n_uav, 1), 0.3)})
    return env


def test_torchrl_reset_arrays_mask_and_ids():
    by_mask, by_ids = _torchrl_env(), _torchrl_env()
    obs_mask = by_mask.reset_arrays([True, False, True])
    obs_ids = by_ids.reset_arrays([0, 2])
    assert by_mask.team.core.k.tolist() == [0, 3, 0]
    np.testing.assert_array_equal(obs_mask["uav"], obs_ids["uav"])
    np.testing.assert_array_equal(by_mask.state_array(), by_ids.state_array())
    # torch tensors are read the same way
    by_mask.reset_arrays(torch.tensor([False, True, False]))
    assert by_mask.team.core.k.tolist() == [0, 0, 0]


@pytest.mark.parametrize(("ids", "match"), BAD_IDS)
def test_torchrl_reset_arrays_refuses_bad_ids(ids, match):
    env = _torchrl_env()
    state, k = env.state_array(), env.team.core.k.copy()
    with pytest.raises(ValueError, match=rf"env_ids.*{match}"):
        env.reset_arrays(ids)
    np.testing.assert_array_equal(env.state_array(), state)
    np.testing.assert_array_equal(env.team.core.k, k)
