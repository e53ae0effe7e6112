"""Real client code on the environments, as their users write it.

- SuperSuit -> stable-baselines3: ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1``
  over the PettingZoo ParallelEnv, then SB3's PPO (the PettingZoo documentation's recipe).
- The steps of CleanRL's ``ppo_continuous_action.py`` on ``recon_env/UAVOrbit-v0``, in this
  project's own words: a Gymnasium vector env of wrapped environments (FlattenObservation,
  RecordEpisodeStatistics, ClipAction, NormalizeObservation, clipped observations,
  NormalizeReward, clipped rewards) and a few clipped-PPO updates of a Gaussian MLP policy.

(PettingZoo's own test suite and SB3's ``check_env`` run in tests/test_env.py and
tests/test_sb3.py; BenchMARL's experiment in tests/test_benchmarl.py.)
"""

from __future__ import annotations

import numpy as np
import pytest

import recon_env

SHORT = {"episode_steps": 40}


def test_supersuit_vector_env_is_the_parallel_env():
    """SuperSuit's vector view of the ParallelEnv: one slot per UAV, the observations of
    ``ReconParallelEnv.reset(seed)`` in agent order, the team's rewards after a step."""
    ss = pytest.importorskip("supersuit", reason="the dev extra installs SuperSuit")
    env = recon_env.parallel_env(learners=("uav",), **SHORT)
    agents = list(env.possible_agents)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    assert vec.num_envs == len(agents)
    obs, _ = vec.reset(seed=3)
    ref = recon_env.parallel_env(learners=("uav",), **SHORT)
    ref_obs, _ = ref.reset(seed=3)
    np.testing.assert_array_equal(obs, np.stack([ref_obs[a] for a in agents]))
    actions = np.full((len(agents), 1), 0.5, dtype=np.float32)
    obs, rew, term, trunc, _ = vec.step(actions)
    ref_obs, ref_rew, *_ = ref.step({a: actions[i] for i, a in enumerate(agents)})
    np.testing.assert_array_equal(obs, np.stack([ref_obs[a] for a in agents]))
    np.testing.assert_allclose(rew, [ref_rew[a] for a in agents])
    assert not term.any() and not trunc.any()


@pytest.mark.slow
def test_supersuit_to_sb3_ppo_trains():
    ss = pytest.importorskip("supersuit", reason="the dev extra installs SuperSuit")
    from stable_baselines3 import PPO

    env = recon_env.parallel_env(learners=("uav",), **SHORT)
    n_agents = len(env.possible_agents)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="stable_baselines3")
    assert venv.num_envs == 2 * n_agents
    from stable_baselines3.common.utils import set_random_seed

    set_random_seed(0)  # not PPO(seed=): SuperSuit's ConcatVecEnv has no seed() for SB3 to call
    model = PPO("MlpPolicy", venv, n_steps=40, batch_size=80, n_epochs=1, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=2 * 40 * 2 * n_agents)  # two rollouts of full episodes
    assert model.num_timesteps >= 2 * 40 * 2 * n_agents
    assert any(
        not np.array_equal(a.numpy(), b.detach().numpy())
        for a, b in zip(before, model.policy.parameters(), strict=True)
    )
    obs = venv.reset()
    act, _ = model.predict(obs, deterministic=True)
    assert act.shape == (2 * n_agents, 1) and np.isfinite(act).all()
    venv.close()


# ------------------------------------------------------------- CleanRL's steps, our own code


def make_wrapped(env_id: str, gamma: float, **kwargs):
    """One environment with the wrappers CleanRL's continuous-action PPO puts around it."""
    import gymnasium as gym

    def thunk():
        env = gym.make(env_id, **kwargs)
        env = gym.wrappers.FlattenObservation(env)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env = gym.wrappers.ClipAction(env)
        env = gym.wrappers.NormalizeObservation(env)
        env = gym.wrappers.TransformObservation(
            env, lambda o: np.clip(o, -10, 10), env.observation_space
        )
        env = gym.wrappers.NormalizeReward(env, gamma=gamma)
        return gym.wrappers.TransformReward(env, lambda r: float(np.clip(r, -10, 10)))

    return thunk


@pytest.mark.slow
def test_cleanrl_style_ppo_on_uav_orbit():
    """A Gymnasium SyncVectorEnv of two wrapped ``recon_env/UAVOrbit-v0`` (reached by the
    ``module:id`` form, no import needed), rollouts of 64 steps, GAE, four clipped-PPO updates:
    the episode statistics come back at every episode end, the losses stay finite, the
    normalization statistics move and the policy changes."""
    import gymnasium as gym
    import torch
    from torch import nn

    torch.manual_seed(0)
    gamma, lam, steps, n_envs = 0.99, 0.95, 64, 2
    envs = gym.vector.SyncVectorEnv(
        [make_wrapped("recon_env:recon_env/UAVOrbit-v0", gamma, **SHORT) for _ in range(n_envs)]
    )
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    act_dim = int(np.prod(envs.single_action_space.shape))

    def mlp(out: int, std: float) -> nn.Sequential:
        net = nn.Sequential(
            nn.Linear(obs_dim, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, out)
        )
        for layer in net[::2]:
            nn.init.orthogonal_(layer.weight, np.sqrt(2))
            nn.init.zeros_(layer.bias)
        nn.init.orthogonal_(net[-1].weight, std)
        return net

    actor, critic = mlp(act_dim, 0.01), mlp(1, 1.0)
    log_std = nn.Parameter(torch.zeros(1, act_dim))
    params = [*actor.parameters(), *critic.parameters(), log_std]
    opt = torch.optim.Adam(params, lr=3e-4, eps=1e-5)
    start = [p.detach().clone() for p in params]

    def dist(o: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(actor(o), log_std.expand(len(o), -1).exp())

    obs, _ = envs.reset(seed=0)
    obs = torch.as_tensor(obs, dtype=torch.float32)
    done = torch.zeros(n_envs)
    episodes: list[tuple[float, int]] = []
    for _update in range(4):
        buf = {k: [] for k in ("obs", "act", "logp", "rew", "done", "value")}
        for _ in range(steps):
            with torch.no_grad():
                d = dist(obs)
                act = d.sample()
                buf["logp"].append(d.log_prob(act).sum(-1))
                buf["value"].append(critic(obs).squeeze(-1))
            buf["obs"].append(obs)
            buf["act"].append(act)
            buf["done"].append(done)
            nxt, rew, term, trunc, info = envs.step(act.numpy())
            assert np.isfinite(nxt).all() and np.isfinite(rew).all()
            assert (np.abs(nxt) <= 10).all() and (np.abs(rew) <= 10).all()
            if "episode" in info:
                for i in np.flatnonzero(info["_episode"]):
                    episodes.append((float(info["episode"]["r"][i]), int(info["episode"]["l"][i])))
            buf["rew"].append(torch.as_tensor(rew, dtype=torch.float32))
            obs = torch.as_tensor(nxt, dtype=torch.float32)
            done = torch.as_tensor(np.logical_or(term, trunc), dtype=torch.float32)
        b = {k: torch.stack(v) for k, v in buf.items()}
        with torch.no_grad():
            last = critic(obs).squeeze(-1)
            adv = torch.zeros_like(b["rew"])
            gae = torch.zeros(n_envs)
            for t in reversed(range(steps)):
                next_v, next_nonterm = (
                    (last, 1.0 - done)
                    if t == steps - 1
                    else (b["value"][t + 1], 1 - b["done"][t + 1])
                )
                delta = b["rew"][t] + gamma * next_v * next_nonterm - b["value"][t]
                gae = delta + gamma * lam * next_nonterm * gae
                adv[t] = gae
            ret = adv + b["value"]
        flat = {k: v.reshape(steps * n_envs, *v.shape[2:]) for k, v in b.items()}
        a_flat, r_flat = adv.reshape(-1), ret.reshape(-1)
        for idx in torch.randperm(steps * n_envs).split(32):
            d = dist(flat["obs"][idx])
            ratio = (d.log_prob(flat["act"][idx]).sum(-1) - flat["logp"][idx]).exp()
            a = (a_flat[idx] - a_flat[idx].mean()) / (a_flat[idx].std() + 1e-8)
            pg = torch.max(-a * ratio, -a * ratio.clamp(0.8, 1.2)).mean()
            v_loss = 0.5 * ((critic(flat["obs"][idx]).squeeze(-1) - r_flat[idx]) ** 2).mean()
            loss = pg + 0.5 * v_loss
            assert torch.isfinite(loss)
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(params, 0.5)
            opt.step()
    # 4 x 64 steps of 40-step episodes in each of 2 environments: 6 whole episodes each
    assert len(episodes) == 2 * (4 * steps // 41), episodes
    assert all(length == SHORT["episode_steps"] and np.isfinite(r) for r, length in episodes)
    norm = envs.envs[0].get_wrapper_attr("obs_rms")
    assert norm.count > 4 * steps and np.isfinite(norm.mean).all() and norm.var.max() > 0
    assert any(not torch.equal(a, b) for a, b in zip(start, params, strict=True))
    envs.close()
