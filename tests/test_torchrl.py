"""The native batched TorchRL environment (recon_env.torchrl.ReconTorchRLEnv)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from baselines.policies import UAVReferencePolicy, UGVReferencePolicy  # noqa: E402
from recon_env.config import ReconConfig  # noqa: E402
from recon_env.environment import ReconParallelEnv  # noqa: E402
from recon_env.torchrl import ReconTorchRLEnv  # noqa: E402

SHORT = {"episode_steps": 40}


def _random_actions(env: ReconTorchRLEnv, rng: np.random.Generator) -> TensorDict:
    td = TensorDict({}, batch_size=env.batch_size)
    for g in env.learners:
        shape = env.full_action_spec[g, "action"].shape
        td[g, "action"] = torch.from_numpy(rng.uniform(-1.2, 1.2, shape).astype(np.float32))
    return td


@pytest.mark.parametrize("learners", [("uav",), ("ugv",), ("ugv", "uav")])
def test_check_env_specs(learners):
    env = ReconTorchRLEnv(n_envs=3, learners=learners, seed=0, **SHORT)
    check_env_specs(env)
    td = env.reset()
    for g in learners:
        n = len(env.group_map[g])
        assert td[g, "observation"].shape[:2] == (3, n)
        assert td[g, "observation"].dtype == torch.float32
        assert env.full_action_spec[g, "action"].shape == (3, n, 1 if g == "uav" else 2)
    assert td["state"].shape == (3, 6 * 7 + 4 * 4 + 3)


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_envs"):
        ReconTorchRLEnv(n_envs=0)
    with pytest.raises(TypeError, match=r"unknown keyword.*no_such_field"):
        ReconTorchRLEnv(n_envs=1, no_such_field=1)
    with pytest.raises(ValueError, match="normalize_actions"):
        ReconTorchRLEnv(n_envs=1, normalize_actions=False)
    with pytest.raises(ValueError, match="learners"):
        ReconTorchRLEnv(n_envs=1, learners=("tank",))
    env = ReconTorchRLEnv(n_envs=2, learners=("uav",), seed=0, **SHORT)
    env.reset()
    td = _random_actions(env, np.random.default_rng(0))
    td["uav", "action"][1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match=r"uav_2.*environment 1"):
        env.step(td)


def test_batched_equals_single():
    B, seed, steps = 3, 11, 12
    batched = ReconTorchRLEnv(n_envs=B, seed=seed, **SHORT)
    singles = [ReconTorchRLEnv(n_envs=1, seed=seed + b, **SHORT) for b in range(B)]
    tb = batched.reset()
    ts = [e.reset() for e in singles]
    rng = np.random.default_rng(3)
    for _ in range(steps):
        for b in range(B):
            torch.testing.assert_close(tb[b], ts[b][0], rtol=0, atol=0)
        act = _random_actions(batched, rng)
        tb = batched.step(act)["next"]
        ts = [e.step(act[b : b + 1])["next"] for b, e in enumerate(singles)]
    for b in range(B):
        torch.testing.assert_close(tb[b], ts[b][0], rtol=0, atol=0)


def test_reference_rollout_equals_parallel_env():
    """The reference controllers through the TorchRL env and through ReconParallelEnv."""
    B, seed, steps = 2, 21, SHORT["episode_steps"]  # to the end of the episode
    cfg = ReconConfig.paper(**SHORT)
    env = ReconTorchRLEnv(n_envs=B, config=cfg, seed=seed)
    pols = {
        "ugv": UGVReferencePolicy(cfg, normalize_actions=True),
        "uav": UAVReferencePolicy(cfg, normalize_actions=True),
    }
    pz = [ReconParallelEnv(cfg, normalize_actions=True) for _ in range(B)]
    pz_obs = [p.reset(seed=seed + b)[0] for b, p in enumerate(pz)]
    td = env.reset()
    for _ in range(steps):
        for b, p in enumerate(pz):
            for g in ("ugv", "uav"):
                mine = td[g, "observation"][b].numpy()
                theirs = np.stack([pz_obs[b][a] for a in p._names[g]])
                np.testing.assert_allclose(mine, theirs, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(td["state"][b].numpy(), p.state(), rtol=1e-6, atol=1e-6)
        act = TensorDict({}, batch_size=[B])
        for g, pol in pols.items():
            obs = td[g, "observation"].numpy()
            act[g, "action"] = torch.from_numpy(pol.predict(obs)[0])
        nxt = env.step(act.clone())["next"]
        for b, p in enumerate(pz):
            actions = {
                a: act[g, "action"][b, i].numpy()
                for g in ("ugv", "uav")
                for i, a in enumerate(p._names[g])
            }
            pz_obs[b], rew, term, trunc, _ = p.step(actions)
            for g in ("ugv", "uav"):
                theirs = np.array([rew[a] for a in p._names[g]], dtype=np.float32)
                np.testing.assert_allclose(nxt[g, "reward"][b, :, 0].numpy(), theirs, rtol=1e-6)
                dones = np.array([term[a] or trunc[a] for a in p._names[g]])
                np.testing.assert_array_equal(nxt[g, "done"][b, :, 0].numpy(), dones)
        td = nxt
    assert td["done"].all() and all(not p.agents for p in pz)


def test_partial_reset_and_auto_reset():
    cfg = ReconConfig.paper(episode_steps=6)
    env = ReconTorchRLEnv(n_envs=2, config=cfg, learners=("uav",), seed=5)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(3):
        td = env.step(_random_actions(env, rng))["next"]
    kept = td[1].clone()
    # TorchRL's contract (as its collectors do): the input carries the current data and the
    # "_reset" flags; the environments not reset keep theirs
    inp = td.clone()
    inp["_reset"] = torch.tensor([[True], [False]])
    reset = env.reset(inp)
    # env 0: the second episode of its generator, as ReconParallelEnv.reset() after reset(seed)
    pz = ReconParallelEnv(cfg, learners=("uav",))
    pz.reset(seed=5)
    obs, _ = pz.reset()
    np.testing.assert_array_equal(
        reset["uav", "observation"][0].numpy(), np.stack([obs[a] for a in pz.agents])
    )
    np.testing.assert_array_equal(reset["state"][0].numpy(), pz.state())
    assert env.team.core.k.tolist() == [0, 3]
    torch.testing.assert_close(reset[1]["uav", "observation"], kept["uav", "observation"])
    torch.testing.assert_close(reset[1]["state"], kept["state"])
    # a group's _reset alone (as collectors send it) resets the environments of its agents
    flags = torch.zeros(2, 4, 1, dtype=torch.bool)
    flags[1, 2] = True
    inp = reset.clone()
    inp["uav", "_reset"] = flags
    env.reset(inp)
    assert env.team.core.k.tolist() == [0, 0]
    # TorchRL's rollout without breaking: environments restart after episode_steps
    roll = env.rollout(14, break_when_any_done=False)
    done = roll["next", "done"][..., 0]
    assert done[:, 5].all() and done[:, 11].all() and done.sum() == 4
    state_k = roll["state"][..., -1]  # k / episode_steps
    assert torch.all(state_k[:, 6] == 0) and torch.all(state_k[:, 12] == 0)


def test_seeding_is_deterministic():
    a = ReconTorchRLEnv(n_envs=2, learners=("uav",), seed=0, **SHORT)
    b = ReconTorchRLEnv(n_envs=2, learners=("uav",), seed=99, **SHORT)
    b.set_seed(0)
    torch.testing.assert_close(a.reset(), b.reset())
    other = ReconTorchRLEnv(2, ("uav",), seed=1, **SHORT).reset()
    assert not torch.equal(a.reset()["state"], other["state"])


def test_failed_agents_masked_and_actions_ignored():
    cfg = ReconConfig.paper(
        episode_steps=30, ugv_failure=2, ugv_failure_step=4, uav_lost=1, uav_lost_step=6
    )
    runs = []
    for filler in (1.0, -1.0, float("nan")):
        env = ReconTorchRLEnv(n_envs=2, config=cfg, seed=3)
        td = env.reset()
        rng = np.random.default_rng(1)
        trace = []
        for _ in range(12):
            act = _random_actions(env, rng)
            for g in env.learners:  # whatever a masked agent sends is ignored
                mask = td[g, "mask"]
                act[g, "action"][~mask] = filler
            out = env.step(act)["next"]
            for g in env.learners:
                r = out[g, "reward"][..., 0]
                assert torch.all(r[~td[g, "mask"]] == 0)
            trace.append(out)
            td = out
        runs.append(torch.stack(trace, dim=1))
    first = runs[0]
    for other in runs[1:]:
        torch.testing.assert_close(first, other)
    ugv_mask, uav_mask = first["ugv", "mask"], first["uav", "mask"]
    # failure at step 4 (observed after 4 steps: index 3), loss at step 6
    assert ugv_mask[:, :3, 2].all() and not ugv_mask[:, 3:, 2].any()
    assert uav_mask[:, :5, 1].all() and not uav_mask[:, 5:, 1].any()
    assert ugv_mask[..., [0, 1, 3, 4, 5, 6]].all() and uav_mask[..., [0, 2, 3]].all()
    assert not first["done"].any()  # a failure does not end the episode
    for g in ("ugv", "uav"):
        assert torch.isfinite(first[g, "observation"]).all()


def test_global_state_is_the_parallel_env_state():
    from recon_env.state import global_state, state_dim

    cfg = ReconConfig.paper(**SHORT)
    pz = ReconParallelEnv(cfg)
    pz.reset(seed=4)
    for _ in range(3):
        pz.step({a: pz.action_space(a).sample() * 0 for a in pz.agents})
    s = global_state(pz.core, cfg)
    assert s.shape == (1, state_dim(cfg)) and s.dtype == np.float32
    np.testing.assert_array_equal(s[0], pz.state())
    assert pz.state_space.contains(s[0])
