"""The networks of :mod:`training.marl`: the policy and critic MLPs, the running
normalization statistics and one group's learner (actor, critic, TorchRL's ClipPPOLoss and
GAE, Adam)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from training.marl_config import MarlConfig


# ---------------------------------------------------------------------- networks
def mlp(sizes: list[int], activation: str) -> Any:
    """Linear layers with ``activation`` between them (none after the last)."""
    import torch.nn as nn

    act = {"tanh": nn.Tanh, "relu": nn.ReLU}[activation]
    layers: list[Any] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(act())
    return nn.Sequential(*layers)


def _init(net: Any, last_gain: float) -> Any:
    """Orthogonal initialization (cleanrl's): sqrt(2) hidden, ``last_gain`` output."""
    import torch.nn as nn

    linears = [m for m in net if isinstance(m, nn.Linear)]
    for i, m in enumerate(linears):
        nn.init.orthogonal_(m.weight, math.sqrt(2) if i < len(linears) - 1 else last_gain)
        nn.init.zeros_(m.bias)
    return net


def _policy_net_class() -> Any:
    import torch
    import torch.nn as nn

    class GaussianPolicyNet(nn.Module):
        """obs -> (mean, std): an MLP mean and a state-independent log std."""

        def __init__(self, net: nn.Sequential, act_dim: int, log_std_init: float) -> None:
            super().__init__()
            self.net = net
            self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

        def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            loc = self.net(obs)
            return loc, self.log_std.exp().expand_as(loc)

    return GaussianPolicyNet


def _critic_net_class() -> Any:
    import torch
    import torch.nn as nn

    class CriticNet(nn.Module):
        """V(o_i) (IPPO) or V(s, o_i) (MAPPO: the global state broadcast to the agents)."""

        def __init__(self, net: nn.Sequential, central: bool) -> None:
            super().__init__()
            self.net, self.central = net, central

        def forward(self, obs: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
            if not self.central:
                return self.net(obs)
            if state.dim() == obs.dim() - 1:  # (..., Ds) beside (..., n, D)
                state = state.unsqueeze(-2).expand(*obs.shape[:-1], state.shape[-1])
            return self.net(torch.cat((state, obs), dim=-1))

    return CriticNet


class RunningMeanStd:
    """Running mean and variance over a stream of batches (Chan et al.; SB3's)."""

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        self.mean = np.zeros(shape)
        self.var = np.ones(shape)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).reshape(-1, *self.mean.shape)
        b_mean, b_var, n = x.mean(axis=0), x.var(axis=0), x.shape[0]
        delta, tot = b_mean - self.mean, self.count + n
        m2 = self.var * self.count + b_var * n + delta**2 * self.count * n / tot
        self.mean, self.var, self.count = self.mean + delta * n / tot, m2 / tot, tot

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "count": self.count}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.mean = np.asarray(d["mean"], dtype=np.float64).reshape(self.mean.shape)
        self.var = np.asarray(d["var"], dtype=np.float64).reshape(self.var.shape)
        self.count = float(d["count"])


class GroupLearner:
    """One group's actor, critic, TorchRL loss and optimizer, and its normalization stats."""

    def __init__(self, group: str, tc: MarlConfig, obs_dim: int, act_dim: int, state_dim: int):
        import torch
        from tensordict.nn import TensorDictModule
        from torchrl.modules import IndependentNormal, ProbabilisticActor
        from torchrl.objectives import ClipPPOLoss
        from torchrl.objectives.value import GAE

        g = self.group = group
        self.tc, self.obs_dim, self.act_dim = tc, obs_dim, act_dim
        central = tc.algo == "mappo"
        from training.set_nets import set_network  # the set networks (tc.network)

        self.set_net = set_network(tc, g, obs_dim, RunningMeanStd)
        self.policy_net = _policy_net_class()(
            _init(mlp([obs_dim, *tc.hidden, act_dim], tc.activation), 0.01)
            if self.set_net is None
            else self.set_net.policy(act_dim),
            act_dim,
            tc.log_std_init,
        )
        critic_in = obs_dim + (state_dim if central else 0)
        self.critic_net = _critic_net_class()(
            _init(mlp([critic_in, *tc.hidden, 1], tc.activation), 1.0), central
        )
        self.actor = ProbabilisticActor(
            TensorDictModule(
                self.policy_net, in_keys=[(g, "observation")], out_keys=[(g, "loc"), (g, "scale")]
            ),
            in_keys={"loc": (g, "loc"), "scale": (g, "scale")},
            out_keys=[(g, "action")],
            distribution_class=IndependentNormal,
            return_log_prob=True,
            log_prob_key=(g, "action_log_prob"),
        )
        critic_keys = [(g, "observation"), "state"] if central else [(g, "observation")]
        self.critic = TensorDictModule(
            self.critic_net, in_keys=critic_keys, out_keys=[(g, "state_value")]
        )
        self.loss = ClipPPOLoss(
            actor_network=self.actor,
            critic_network=self.critic,
            clip_epsilon=tc.clip_epsilon,
            entropy_bonus=tc.ent_coef > 0,
            entropy_coeff=tc.ent_coef if tc.ent_coef > 0 else None,
            critic_coeff=tc.vf_coef,
            loss_critic_type="l2",
            normalize_advantage=True,
        )
        # the keys the loss and the advantage estimator share, in the group's sub-TensorDict
        shared = {k: (g, k) for k in ("advantage", "value_target", "reward", "done", "terminated")}
        shared["value"] = (g, "state_value")
        self.loss.set_keys(action=(g, "action"), sample_log_prob=(g, "action_log_prob"), **shared)
        self.gae = GAE(gamma=tc.gamma, lmbda=tc.gae_lambda, value_network=None)
        self.gae.set_keys(**shared)
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=tc.learning_rate, eps=1e-5)
        self.obs_rms = (
            RunningMeanStd((obs_dim,)) if self.set_net is None else self.set_net.running_stats()
        )
        self.ret_rms = RunningMeanStd(())
        self.ret = None  # (B, n) discounted returns for the reward scale

    # -------------------------------------------------------------- normalization
    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if not self.tc.normalize_obs:
            return obs
        x = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + 1e-8)
        return np.clip(x, -self.tc.clip_obs, self.tc.clip_obs).astype(np.float32)

    def obs_norm(self) -> dict[str, Any] | None:
        if not self.tc.normalize_obs:
            return None
        return {
            "mean": self.obs_rms.mean.tolist(),
            "var": self.obs_rms.var.tolist(),
            "clip": float(self.tc.clip_obs),
            "epsilon": 1e-8,
        }

    def scale_rewards(self, rewards: np.ndarray, dones: np.ndarray) -> np.ndarray:
        """(T, B, n) rewards / running std of the discounted return (VecNormalize's)."""
        if not self.tc.normalize_reward:
            return rewards
        T = rewards.shape[0]
        if self.ret is None or self.ret.shape != rewards.shape[1:]:  # a new team: all ended
            self.ret = np.zeros(rewards.shape[1:])
        rets = np.empty_like(rewards)
        for t in range(T):
            self.ret = self.ret * self.tc.gamma + rewards[t]
            rets[t] = self.ret
            self.ret[dones[t]] = 0.0
        self.ret_rms.update(rets)
        return np.clip(rewards / np.sqrt(self.ret_rms.var + 1e-8), -10.0, 10.0)

    # -------------------------------------------------------------- export
    def layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        import torch.nn as nn

        return [
            (m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy())
            for m in self.policy_net.net
            if isinstance(m, nn.Linear)
        ]

    def state_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy_net.state_dict(),
            "critic": self.critic_net.state_dict(),
            "optim": self.optim.state_dict(),
            "obs_rms": self.obs_rms.state_dict(),
            "ret_rms": self.ret_rms.state_dict(),
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.policy_net.load_state_dict(d["policy"])
        self.critic_net.load_state_dict(d["critic"])
        self.optim.load_state_dict(d["optim"])
        self.obs_rms.load_state_dict(d["obs_rms"])
        self.ret_rms.load_state_dict(d["ret_rms"])
