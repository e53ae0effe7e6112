"""The steps of TorchRL's multi-agent PPO tutorial, on the recon env, with a tiny budget.

TorchRL's tutorial (``tutorials/sphinx-tutorials/multiagent_ppo.py``, written for ``VmasEnv``)
builds a collector, ``MultiAgentMLP`` policy and critic on the group keys, ``ClipPPOLoss`` with
GAE and a replay buffer. These tests follow the same steps on ``ReconTorchRLEnv`` in the VMAS
layout (one group ``"agents"``, ``env.action_key``, an int ``env.n_agents``) and in the
default layout (the groups ``"ugv"`` and ``"uav"``, one policy and one loss each), and check
what each step hands to the next: keys, shapes, finite losses, parameters that move.
"""

from __future__ import annotations

import warnings

import pytest

# every test trains (a PPO loop): the fast lane does not even import the module
pytestmark = pytest.mark.slow

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from tensordict.nn import TensorDictModule, TensorDictSequential  # noqa: E402
from tensordict.nn.distributions import NormalParamExtractor  # noqa: E402
from torchrl.data.replay_buffers import ReplayBuffer  # noqa: E402
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement  # noqa: E402
from torchrl.data.replay_buffers.storages import LazyTensorStorage  # noqa: E402
from torchrl.envs import RewardSum, TransformedEnv  # noqa: E402
from torchrl.envs.utils import MarlGroupMapType, check_env_specs  # noqa: E402
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal  # noqa: E402
from torchrl.objectives import ClipPPOLoss, ValueEstimators  # noqa: E402

from recon_env.envs.torchrl import ReconTorchRLEnv  # noqa: E402

N_ENVS, EPISODE, FRAMES, ITERS, MINIBATCH = 4, 6, 40, 2, 20


def _collector(env, policy):
    with warnings.catch_warnings():  # the tutorial's SyncDataCollector, deprecated in 0.11
        warnings.simplefilter("ignore", DeprecationWarning)
        from torchrl.collectors import SyncDataCollector

        return SyncDataCollector(
            env, policy, frames_per_batch=FRAMES, total_frames=FRAMES * ITERS, device="cpu"
        )


def _actor_critic(env, group: str):
    """A shared-parameter policy (TanhNormal over the action box) and a centralised critic
    for ``group``, as the tutorial builds them."""
    obs_dim = env.observation_spec[group, "observation"].shape[-1]
    act_spec = env.full_action_spec[group, "action"]
    n = len(env.group_map[group])
    net = torch.nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=2 * act_spec.shape[-1],
            n_agents=n,
            centralised=False,
            share_params=True,
            depth=1,
            num_cells=16,
            activation_class=torch.nn.Tanh,
        ),
        NormalParamExtractor(),
    )
    module = TensorDictModule(
        net, in_keys=[(group, "observation")], out_keys=[(group, "loc"), (group, "scale")]
    )
    box = env.full_action_spec_unbatched[group, "action"].space
    policy = ProbabilisticActor(
        module=module,
        spec=env.full_action_spec_unbatched[group, "action"],
        in_keys=[(group, "loc"), (group, "scale")],
        out_keys=[(group, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": box.low, "high": box.high},
        return_log_prob=True,
    )
    critic_net = MultiAgentMLP(
        n_agent_inputs=obs_dim,
        n_agent_outputs=1,
        n_agents=n,
        centralised=True,
        share_params=True,
        depth=1,
        num_cells=16,
        activation_class=torch.nn.Tanh,
    )
    critic = TensorDictModule(
        critic_net, in_keys=[(group, "observation")], out_keys=[(group, "state_value")]
    )
    return policy, critic


def _ppo(policy, critic, group: str):
    loss = ClipPPOLoss(
        actor_network=policy,
        critic_network=critic,
        clip_epsilon=0.2,
        entropy_coeff=1e-4,
        normalize_advantage=False,
    )
    loss.set_keys(
        reward=(group, "reward"),
        action=(group, "action"),
        value=(group, "state_value"),
        advantage=(group, "advantage"),  # per group: two groups' estimates never collide
        value_target=(group, "value_target"),
        done=(group, "done"),
        terminated=(group, "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.9)
    return loss


def _train(env, groups: list[str]) -> dict[str, dict]:
    torch.manual_seed(0)
    env = TransformedEnv(
        env,
        RewardSum(
            in_keys=[(g, "reward") for g in groups],
            out_keys=[(g, "episode_reward") for g in groups],
        ),
    )
    check_env_specs(env)
    parts = {g: _actor_critic(env, g) for g in groups}
    policy = parts[groups[0]][0] if len(groups) == 1 else TensorDictSequential(
        *(parts[g][0] for g in groups)
    )  # fmt: skip
    losses = {g: _ppo(*parts[g], g) for g in groups}
    params = torch.nn.ModuleList(losses.values())
    before = [p.detach().clone() for p in params.parameters()]
    optim = torch.optim.Adam(params.parameters(), 3e-3)
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(FRAMES),
        sampler=SamplerWithoutReplacement(),
        batch_size=MINIBATCH,
    )
    seen = {"iterations": 0, "losses": [], "episode_reward": []}
    for batch in _collector(env, policy):
        T = FRAMES // N_ENVS
        assert batch.batch_size == (N_ENVS, T)
        for g in groups:
            n = len(env.group_map[g])
            assert batch["next", g, "reward"].shape == (N_ENVS, T, n, 1)
            assert batch[g, "action"].shape[:3] == (N_ENVS, T, n)
            assert (batch[g, "action"].abs() <= 1).all()
            assert torch.isfinite(batch[g, "action_log_prob"]).all()
            with torch.no_grad():
                losses[g].value_estimator(
                    batch,
                    params=losses[g].critic_network_params,
                    target_params=losses[g].target_critic_network_params,
                )
            assert batch[g, "advantage"].shape == (N_ENVS, T, n, 1)
            assert torch.isfinite(batch[g, "value_target"]).all()
            done = batch["next", g, "done"]
            assert done.any()  # EPISODE < T: every environment ended an episode
            seen["episode_reward"].append(batch["next", g, "episode_reward"][done].mean())
        buffer.extend(batch.reshape(-1))
        for _ in range(FRAMES // MINIBATCH):
            sub = buffer.sample()
            total = 0.0
            for g in groups:
                out = losses[g](sub)
                total = total + out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
            assert torch.isfinite(total)
            seen["losses"].append(float(total.detach()))
            total.backward()
            torch.nn.utils.clip_grad_norm_(params.parameters(), 1.0)
            optim.step()
            optim.zero_grad()
        seen["iterations"] += 1
    seen["moved"] = [
        not torch.equal(a, p) for a, p in zip(before, params.parameters(), strict=True)
    ]
    return seen


def test_tutorial_steps_in_the_vmas_layout():
    env = ReconTorchRLEnv(
        n_envs=N_ENVS,
        learners="uav",
        group_map=MarlGroupMapType.ALL_IN_ONE_GROUP,
        episode_steps=EPISODE,
        seed=0,
    )
    # what the tutorial reads off a VmasEnv
    assert env.action_key == ("agents", "action") and env.reward_key == ("agents", "reward")
    assert env.n_agents == 4
    assert env.full_action_spec[env.action_key].shape == (N_ENVS, env.n_agents, 1)
    seen = _train(env, ["agents"])
    assert seen["iterations"] == ITERS
    assert len(seen["losses"]) == ITERS * FRAMES // MINIBATCH
    assert all(torch.isfinite(r) for r in seen["episode_reward"])
    assert all(seen["moved"])  # every parameter of the policy and the critic was updated


def test_tutorial_steps_with_both_groups_learning():
    env = ReconTorchRLEnv(n_envs=N_ENVS, episode_steps=EPISODE, seed=1)
    assert sorted(env.group_map) == ["uav", "ugv"] and env.n_agents == 11
    seen = _train(env, ["ugv", "uav"])
    assert seen["iterations"] == ITERS
    assert all(seen["moved"])
