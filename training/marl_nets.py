"""The networks of :mod:`training.marl`, stacked over the seeds of a batch of runs.

A batch of K independent runs (``MarlConfig.seeds``; one run is K = 1, the same code) keeps
every parameter with a leading seed axis: an MLP layer is a ``(K, in, out)`` weight and a
``(K, 1, out)`` bias applied with one ``torch.baddbmm`` for all seeds, so K seeds cost one
kernel per layer instead of K. Nothing mixes the seeds: every operation is per seed (batched
matrix products, reductions over a seed's own samples), so seed k's arithmetic is the one of
its own run, bit for bit (``tests/test_marl.py`` checks it against separate runs).

Here: the policy (a Gaussian with an MLP mean, or with ``MarlConfig.network = "deepsets"`` the
stacked DeepSets of :mod:`training.set_nets` on the set rows, and a state-independent log std)
and the critic (V(o_i) for IPPO, V(s, o_i) for MAPPO) of one group (:func:`make_networks`, the
one place that builds them), the PPO loss (:func:`ppo_loss`), a stacked Adam
(:class:`StackedAdam`), GAE (:func:`gae`, a compiled reverse scan), the running normalization
statistics and one group's learner (:class:`GroupLearner`).
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numba
import numpy as np

from training.marl_config import MarlConfig

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


# ---------------------------------------------------------------------- networks
def _stacked_mlp_class() -> Any:
    import torch
    import torch.nn as nn

    class StackedMLP(nn.Module):
        """K independent MLPs (one per seed): ``(K, N, in) -> (K, N, out)``.

        ``weights[i]``: ``(K, in, out)``, ``biases[i]``: ``(K, 1, out)``; ``activation``
        between the layers, after the last too with ``last_activation``. A layer of one
        output is a product and a sum over its inputs (torch's batched product of one column
        takes another kernel for one matrix than for several, so seed k's value would depend
        on K)."""

        def __init__(
            self, sizes: list[int], activation: str, K: int, last_activation: bool = False
        ) -> None:
            super().__init__()
            self.sizes, self.K, self.last_activation = list(sizes), K, last_activation
            self.act = {"tanh": torch.tanh, "relu": torch.relu}[activation]
            self.weights = nn.ParameterList(
                [nn.Parameter(torch.zeros(K, a, b)) for a, b in itertools.pairwise(sizes)]
            )
            self.biases = nn.ParameterList([nn.Parameter(torch.zeros(K, 1, b)) for b in sizes[1:]])

        def init_seed(self, k: int, last_gain: float, generator: Any) -> None:
            """Seed k's orthogonal initialization (cleanrl's: sqrt(2) hidden, ``last_gain``
            output, zero biases) from its own generator."""
            n = len(self.weights)
            with torch.no_grad():
                for i, w in enumerate(self.weights):
                    out_in = torch.empty(w.shape[2], w.shape[1])  # nn.Linear's layout
                    gain = math.sqrt(2) if i < n - 1 else last_gain
                    nn.init.orthogonal_(out_in, gain, generator=generator)
                    w[k].copy_(out_in.T)
                    self.biases[i][k].zero_()

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            n = len(self.weights)
            for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
                if w.shape[2] == 1:  # a matrix-vector product: the same arithmetic for any K
                    x = (x * w.transpose(1, 2)).sum(-1, keepdim=True) + b
                else:
                    x = torch.baddbmm(b, x, w)
                if i < n - 1 or self.last_activation:
                    x = self.act(x)
            return x

        def layers(self, k: int) -> list[tuple[np.ndarray, np.ndarray]]:
            """Seed k's layers as (weight (out, in), bias (out,)) numpy arrays."""
            return [
                (w[k].detach().T.numpy().copy(), b[k, 0].detach().numpy().copy())
                for w, b in zip(self.weights, self.biases, strict=True)
            ]

    return StackedMLP


def _policy_net_class() -> Any:
    import torch
    import torch.nn as nn

    class GaussianPolicyNet(nn.Module):
        """obs ``(K, N, D)`` -> (mean ``(K, N, A)``, std ``(K, 1, A)``): an MLP mean and a
        state-independent log std per seed."""

        def __init__(self, net: Any, act_dim: int, log_std_init: float, K: int) -> None:
            super().__init__()
            self.net = net
            self.log_std = nn.Parameter(torch.full((K, 1, act_dim), float(log_std_init)))

        def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            return self.net(obs), self.log_std.exp()

    return GaussianPolicyNet


def _critic_net_class() -> Any:
    import torch
    import torch.nn as nn

    class CriticNet(nn.Module):
        """V(o_i) (IPPO) or V(s, o_i) (MAPPO, the global state beside the agent's
        observation): ``(K, N, D_in) -> (K, N, 1)`` of the prepared input
        (:meth:`training.marl.Trainer.batch`'s ``critic`` columns)."""

        def __init__(self, net: Any, central: bool) -> None:
            super().__init__()
            self.net, self.central = net, central

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.net(x)

    return CriticNet


def make_networks(
    tc: MarlConfig,
    obs_dim: int,
    act_dim: int,
    state_dim: int,
    generators: list[Any],
    set_net: Any = None,
) -> tuple[Any, Any]:
    """One group's (policy, critic) for ``len(generators)`` seeds, seed k initialized from
    ``generators[k]`` (the policy first, then the critic). The policy body is an MLP, or with
    ``set_net`` (:func:`training.set_nets.set_network`, ``MarlConfig.network = "deepsets"``)
    the stacked DeepSets of :mod:`training.set_nets`; the critic is an MLP either way (V(o_i)
    of the set rows for IPPO)."""
    K = len(generators)
    mlp = _stacked_mlp_class()
    central = tc.algo == "mappo"
    body = (
        mlp([obs_dim, *tc.hidden, act_dim], tc.activation, K)
        if set_net is None
        else set_net.policy(mlp, act_dim, K)
    )
    policy = _policy_net_class()(body, act_dim, tc.log_std_init, K)
    critic_in = obs_dim + (state_dim if central else 0)
    critic = _critic_net_class()(mlp([critic_in, *tc.hidden, 1], tc.activation, K), central)
    for k, gen in enumerate(generators):
        policy.net.init_seed(k, 0.01, gen)
        critic.net.init_seed(k, 1.0, gen)
    return policy, critic


def deepsets_net(
    group: str,
    slots: int,
    phi: tuple[int, ...],
    rho: tuple[int, ...],
    out_dim: int,
    activation: str,
    last_gain: float,
    frame: str = "world",
    generators: list[Any] | None = None,
) -> Any:
    """A stacked DeepSets (:func:`training.set_nets.stacked_deepsets`) with the stacked MLPs
    of this module, one seed per generator (default: one seed from torch's global generator),
    initialized as :func:`make_networks` initializes a policy body (output gain
    ``last_gain``)."""
    from training.set_nets import stacked_deepsets

    gens = [None] if generators is None else list(generators)
    net = stacked_deepsets(_stacked_mlp_class(), group, slots, phi, rho, out_dim, activation,
                           len(gens), frame)  # fmt: skip
    for k, gen in enumerate(gens):
        net.init_seed(k, last_gain, gen)
    return net


# ---------------------------------------------------------------------- optimizer
class StackedAdam:
    """Adam (torch.optim.Adam's single-tensor arithmetic, ``eps`` outside the square root)
    over parameters with a leading seed axis, with per-seed gradient-norm clipping: every
    operation is elementwise or a per-seed reduction, so each seed steps as alone."""

    def __init__(self, params: list[Any], lr: float, eps: float = 1e-5) -> None:
        import torch

        self.params = list(params)
        self.lr, self.eps, self.betas = float(lr), float(eps), (0.9, 0.999)
        self.step_count = 0
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]

    def step(self, grads: list[Any], max_grad_norm: float) -> Any:
        """One step from ``grads`` (clipped per seed to ``max_grad_norm`` when > 0); returns
        the (K,) gradient norms before clipping."""
        import torch

        K = grads[0].shape[0]
        sq = torch.stack([g.reshape(K, -1).square().sum(1) for g in grads], 1).sum(1)
        norm = sq.sqrt()
        if max_grad_norm > 0:
            coef = (max_grad_norm / (norm + 1e-6)).clamp(max=1.0)
            grads = [g * coef.view(K, *([1] * (g.dim() - 1))) for g in grads]
        self.step_count += 1
        b1, b2 = self.betas
        bc1, bc2 = 1.0 - b1**self.step_count, 1.0 - b2**self.step_count
        torch._foreach_lerp_(self.exp_avg, grads, 1.0 - b1)
        torch._foreach_mul_(self.exp_avg_sq, b2)
        torch._foreach_addcmul_(self.exp_avg_sq, grads, grads, value=1.0 - b2)
        denom = torch._foreach_sqrt(self.exp_avg_sq)
        torch._foreach_div_(denom, math.sqrt(bc2))
        torch._foreach_add_(denom, self.eps)
        with torch.no_grad():
            torch._foreach_addcdiv_(self.params, self.exp_avg, denom, value=-self.lr / bc1)
        return norm

    def state_dict(self, k: int) -> dict[str, Any]:
        """Seed k's state."""
        return {
            "step": self.step_count,
            "exp_avg": [m[k].clone() for m in self.exp_avg],
            "exp_avg_sq": [v[k].clone() for v in self.exp_avg_sq],
        }

    def load_state_dict(self, k: int, d: dict[str, Any]) -> None:
        if len(d["exp_avg"]) != len(self.exp_avg) or len(d["exp_avg_sq"]) != len(self.exp_avg):
            raise ValueError("the optimizer state has another number of parameters")
        self.step_count = int(d["step"])
        for mine, theirs in zip(
            self.exp_avg + self.exp_avg_sq, list(d["exp_avg"]) + list(d["exp_avg_sq"]), strict=True
        ):
            mine[k].copy_(theirs)


# ---------------------------------------------------------------------- advantages
@numba.njit(cache=True)
def _gae_kernel(reward, value, next_value, done, term, gamma, lam, adv):  # pragma: no cover
    K, T, M = reward.shape
    for k in range(K):
        for m in range(M):
            last = 0.0
            for t in range(T - 1, -1, -1):
                nv = 0.0 if term[k, t, m] else next_value[k, t, m]
                delta = reward[k, t, m] + gamma * nv - value[k, t, m]
                last = delta + (0.0 if done[k, t, m] else gamma * lam * last)
                adv[k, t, m] = last


def gae(
    reward: np.ndarray,
    value: np.ndarray,
    next_value: np.ndarray,
    done: np.ndarray,
    term: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """Generalized advantage estimates ``(K, T, M)`` float32 of ``(K, T, M)`` rewards, values
    and next values, ``done`` (the episode or the agent ended after the step: no advantage
    flows back across it) and ``term`` (ended for good: no bootstrap from the next value; a
    time limit bootstraps). One compiled reverse scan over T."""
    adv = np.empty(reward.shape, np.float32)
    _gae_kernel(
        np.ascontiguousarray(reward, np.float32),
        np.ascontiguousarray(value, np.float32),
        np.ascontiguousarray(next_value, np.float32),
        np.ascontiguousarray(done, np.bool_),
        np.ascontiguousarray(term, np.bool_),
        np.float32(gamma),
        np.float32(lam),
        adv,
    )
    return adv


# ---------------------------------------------------------------------- the loss
def ppo_loss(
    tc: MarlConfig,
    policy: Any,
    critic: Any,
    actor_in: Any,
    critic_in: Any,
    action: Any,
    old_logp: Any,
    advantage: Any,
    value_target: Any,
    weight: Any,
) -> tuple[Any, dict[str, Any]]:
    """The clipped PPO objective, the value loss (squared error times ``vf_coef``) and the
    entropy bonus, per seed over a minibatch ``(K, mb, ...)``; ``weight`` (K, mb) is 1 for an
    acting agent's sample and 0 for a failed agent's (left out of every mean). Advantages are
    normalized per seed over the minibatch's acting samples. Returns the sum over the seeds of
    their losses (each seed's gradient is its own) and the per-seed terms ``(K,)``."""
    import torch

    n = weight.sum(1).clamp(min=1.0)
    mean_adv = (advantage * weight).sum(1, keepdim=True) / n[:, None]
    dev = (advantage - mean_adv) * weight
    std_adv = (dev.square().sum(1) / (n - 1.0).clamp(min=1.0)).sqrt().clamp(min=1e-6)
    adv = dev / std_adv[:, None]
    loc, std = policy(actor_in)
    log_std = policy.log_std
    z = (action - loc) / std
    logp = (-0.5 * z.square() - log_std - LOG_SQRT_2PI).sum(-1)
    ratio = torch.exp(logp - old_logp)
    eps = tc.clip_epsilon
    surrogate = torch.minimum(ratio * adv, ratio.clamp(1.0 - eps, 1.0 + eps) * adv)
    loss_objective = -(surrogate * weight).sum(1) / n
    value = critic(critic_in)[..., 0]
    loss_critic = tc.vf_coef * ((value - value_target).square() * weight).sum(1) / n
    entropy = (0.5 + LOG_SQRT_2PI + log_std).sum((1, 2))
    terms = {
        "loss_objective": loss_objective,
        "loss_critic": loss_critic,
        "clip_fraction": (((ratio - 1.0).abs() > eps).float() * weight).sum(1) / n,
    }
    total = loss_objective + loss_critic
    if tc.ent_coef > 0:
        terms["loss_entropy"] = -tc.ent_coef * entropy
        total = total + terms["loss_entropy"]
    return total.sum(), {k: v.detach() for k, v in terms.items()}


# ---------------------------------------------------------------------- normalization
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


# ---------------------------------------------------------------------- one group
class GroupLearner:
    """One group's actor, critic and optimizer for K seeds, and per seed its normalization
    statistics (observation mean/variance, the running std of the discounted return)."""

    def __init__(
        self,
        group: str,
        tc: MarlConfig,
        obs_dim: int,
        act_dim: int,
        state_dim: int,
        generators: list[Any],
    ) -> None:
        self.group = group
        self.tc, self.obs_dim, self.act_dim, self.state_dim = tc, obs_dim, act_dim, state_dim
        self.K = len(generators)
        from training.set_nets import set_network

        #: the set rows' layout of ``MarlConfig.network = "deepsets"``, None for the MLP
        self.set_net = set_network(tc, group, obs_dim, RunningMeanStd)
        self.policy_net, self.critic_net = make_networks(
            tc, obs_dim, act_dim, state_dim, generators, self.set_net
        )
        self.params = list(self.policy_net.parameters()) + list(self.critic_net.parameters())
        self.optim = StackedAdam(self.params, tc.learning_rate)
        self.obs_rms = [  # a set policy's tied across the slots (training.set_nets)
            RunningMeanStd((obs_dim,)) if self.set_net is None else self.set_net.running_stats()
            for _ in range(self.K)
        ]
        self.ret_rms = [RunningMeanStd(()) for _ in range(self.K)]
        self.ret: np.ndarray | None = None  # (K, B, n) discounted returns for the reward scale
        self._norm: tuple[np.ndarray, np.ndarray] | None = None

    # -------------------------------------------------------------- normalization
    def update_obs_stats(self, raw: np.ndarray) -> None:
        """Seed k's statistics from ``raw[k]`` (its own rows, ``(K, ...)``)."""
        for k, rms in enumerate(self.obs_rms):
            rms.update(raw[k])
        self._norm = None

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """``(K, ..., D)`` observations, seed k's by its own statistics, clipped, float32."""
        if not self.tc.normalize_obs:
            return obs
        if self._norm is None:
            mean = np.stack([r.mean for r in self.obs_rms])
            scale = np.sqrt(np.stack([r.var for r in self.obs_rms]) + 1e-8)
            self._norm = (mean, scale)
        mean, scale = self._norm
        shape = (self.K,) + (1,) * (obs.ndim - 2) + (self.obs_dim,)
        x = (obs - mean.reshape(shape)) / scale.reshape(shape)
        return np.clip(x, -self.tc.clip_obs, self.tc.clip_obs).astype(np.float32)

    def obs_norm(self, k: int) -> dict[str, Any] | None:
        if not self.tc.normalize_obs:
            return None
        return {
            "mean": self.obs_rms[k].mean.tolist(),
            "var": self.obs_rms[k].var.tolist(),
            "clip": float(self.tc.clip_obs),
            "epsilon": 1e-8,
        }

    def scale_rewards(self, rewards: np.ndarray, dones: np.ndarray) -> np.ndarray:
        """``(K, T, B, n)`` rewards / seed k's running std of the discounted return
        (VecNormalize's)."""
        if not self.tc.normalize_reward:
            return rewards
        T = rewards.shape[1]
        if self.ret is None or self.ret.shape != (rewards.shape[0], *rewards.shape[2:]):
            self.ret = np.zeros((rewards.shape[0], *rewards.shape[2:]))  # a new team: all ended
        rets = np.empty_like(rewards)
        for t in range(T):
            self.ret = self.ret * self.tc.gamma + rewards[:, t]
            rets[:, t] = self.ret
            self.ret[dones[:, t]] = 0.0
        out = np.empty_like(rewards)
        for k, rms in enumerate(self.ret_rms):
            rms.update(rets[k])
            out[k] = np.clip(rewards[k] / np.sqrt(rms.var + 1e-8), -10.0, 10.0)
        return out

    # -------------------------------------------------------------- export
    def layers(self, k: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
        """Seed k's policy layers (weight (out, in), bias), the policy file's."""
        return self.policy_net.net.layers(k)

    def export(self, k: int = 0) -> dict[str, Any]:
        """Seed k's policy network as the keywords of
        :func:`recon_env.policies.policy_file.save_policy` (``layers``; a set policy's
        ``phi`` and ``network`` too)."""
        if self.set_net is None:
            return {"layers": self.layers(k)}
        return self.policy_net.net.export(k)

    def std(self) -> np.ndarray:
        """(K,) mean action std per seed."""
        return self.policy_net.log_std.detach().exp().mean((1, 2)).numpy()

    def state_dict(self, k: int = 0) -> dict[str, Any]:
        """Seed k's part."""
        return {
            "params": [p[k].detach().clone() for p in self.params],
            "optim": self.optim.state_dict(k),
            "obs_rms": self.obs_rms[k].state_dict(),
            "ret_rms": self.ret_rms[k].state_dict(),
            "ret": None if self.ret is None else self.ret[k].tolist(),
        }

    def load_state_dict(self, d: dict[str, Any], k: int = 0) -> None:
        import torch

        params = d["params"]
        if len(params) != len(self.params) or any(
            tuple(a.shape) != tuple(b.shape[1:]) for a, b in zip(params, self.params, strict=True)
        ):
            raise ValueError("the networks have other shapes (hidden, obs_dim)")
        with torch.no_grad():
            for mine, theirs in zip(self.params, params, strict=True):
                mine[k].copy_(theirs)
        self.optim.load_state_dict(k, d["optim"])
        self.obs_rms[k].load_state_dict(d["obs_rms"])
        self.ret_rms[k].load_state_dict(d["ret_rms"])
        self._norm = None
        if d.get("ret") is not None:
            ret = np.asarray(d["ret"], dtype=np.float64)
            if self.ret is None:
                self.ret = np.zeros((self.K, *ret.shape))
            self.ret[k] = ret
