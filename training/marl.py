"""Multi-agent PPO (IPPO and MAPPO) for the UAV and UGV groups on the native batched TorchRL env.

    python -m training.marl --algo mappo --groups uav \
        --config training/configs/uav_mappo_fast.json --out runs/uav_mappo \
        [--resume runs/uav_mappo/checkpoints/last.pt] [--set field=value ...]
    python -m training.marl ship RUN --group ugv --name NAME [--command "..."]

(the second copies a run's policy to ``baselines/pretrained/NAME/`` with its evaluation, see
:func:`ship`.)

One file in the spirit of cleanrl and TorchRL's multi-agent PPO tutorial. Precedence:
:class:`MarlConfig` defaults < ``--config`` JSON < the flags. ``--out`` receives
``config.json``, ``versions.json``, ``progress.csv`` (one row per iteration), ``tb/``
(TensorBoard), ``evaluations.csv`` (every evaluation, learned and analytic),
``checkpoints/last.pt`` (resume with ``--resume``), ``policy_{group}/`` (each group's actor in
the project's policy format, :func:`recon_env.policy_file.save_policy`: it loads with
``load_policy`` as a ``predict(obs)`` policy, e.g. ``recon-env benchmark --policies
PATH/policy_uav``), ``evaluation.json`` and ``train_info.json``.

The algorithm
-------------
- **Collection**: :class:`recon_env.torchrl.ReconTorchRLEnv` with ``n_envs`` environments;
  each step every agent of every learning group acts (``n_envs x n`` agent-steps per step).
  The groups not learning fly on their reference controllers (autopilot). The loop keeps its
  own preallocated buffers and calls the env's numpy step (``step_arrays``), so no
  TensorDict is built per step; the policy runs under ``torch.inference_mode``.
- **Policy** per group, shared by its agents (parameter sharing): MLP -> mean of a Gaussian
  with a state-independent log std (SB3's and cleanrl's), a TorchRL ``ProbabilisticActor``
  with ``IndependentNormal``; the environment clips actions into [-1, 1], the saved
  deterministic policy is ``clip(mean)`` (``output="clip"``).
- **Critic**: IPPO: V(o_i) on the agent's own observation. MAPPO: centralized,
  V(s, o_i) on the global ``state`` of the env (:func:`recon_env.state.global_state`)
  concatenated with the agent's observation (the agent-specific global state of Yu et al.,
  "The surprising effectiveness of PPO in cooperative multi-agent games"), shared in the
  group.
- **Advantages**: TorchRL's ``GAE`` (values computed once per batch); time limits bootstrap
  from the value of the last observation (``truncated``), collisions and failed agents
  (``mask``) do not.
- **Update**: TorchRL's ``ClipPPOLoss`` (clipped objective, value loss, entropy bonus,
  advantages normalized per minibatch), Adam, gradient-norm clipping; ``n_epochs`` passes
  over one flat batch of ``n_envs x rollout_steps x n`` samples per group in minibatches of
  ``minibatch_size``. Samples of failed agents are dropped.
- **Residual policies** (``residual``: ``true`` for every learning group, or a list of
  groups): the network's action ``y`` (the Gaussian sample, clipped into [-1, 1]) is a
  correction around the group's reference controller computed from the same observation the
  policy sees (:func:`recon_env.policy_file.reference_action`); the environment receives
  ``clip(a_ref / bound + s * y, -1, 1)`` with ``s = residual_scale[group]`` (a fraction of the
  action bound; :data:`RESIDUAL_SCALE` by default), or with ``residual_mode="gain"``
  ``clip(a_ref / bound * (1 + s * y), -1, 1)`` (a gain around the reference; give the scale,
  e.g. 1.0: the defaults are for ``add``). PPO's ratio is over ``y`` (the reference is
  part of the environment). The saved policy records ``"residual": {"reference": "analytic",
  "scale": s, "mode": m}`` in ``policy.json``, and :func:`recon_env.policy_file.load_policy` (so
  ``recon-env benchmark``) adds the reference action the same way. The UGV action bound is
  alpha_max = 1e4 m/s^2 while the reference flies a few m/s^2 (spikes to ~4e3 near
  collisions): from scratch, a unit-std Gaussian explores at 1e4 m/s^2; the residual explores
  at ``s`` x 1e4. A residual UAV policy needs the ``default`` observation.
- **Normalization** (like SB3's VecNormalize): running observation mean/variance (stored in
  the policy file as ``obs_norm``) and rewards scaled by the running std of the discounted
  return.

Evaluation: every ``eval_every`` frames, at a target and at the end, the saved policies fly
their groups on the held-out ``eval_seeds`` of the evaluation preset through
:func:`recon_env.rollout.run_policies` (the other group on autopilot), scored with
:func:`recon_env.metrics.summarize`, beside the analytic controllers on the
same seeds. ``wall_time_s`` is the training time (collection + update), evaluations and
checkpoints excluded (their time is ``eval_time_s``). With ``stop_at_on_orbit`` the run stops
at the first evaluation whose mean UAV on-orbit fraction reaches it (``time_to_target_s``).

Resume: ``--resume DIR/checkpoints/last.pt`` restores the networks, optimizers, normalization
statistics, counters and random generators, and continues to ``total_frames``; the
environments start new episodes at the resume (their generators are re-seeded from the seed
and the iteration), so a resumed run is reproducible but not identical to an uninterrupted one.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import platform
import shutil
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.config import ReconConfig
from recon_env.hooks import GROUPS
from recon_env.policy_file import reference_action, residual_action

ALGOS = ("ippo", "mappo")
OBSERVATIONS = ("default", "uav_body", "uav_body_delay")  # the hooks a run may train on
EVAL_SEEDS = tuple(range(1000, 1020))
#: fields a resumed run may change (the budget, evaluation and logging)
RESUMABLE = frozenset(
    {"total_frames", "eval_every", "checkpoint_every", "stop_at_on_orbit", "tensorboard"}
)
#: default ``residual_scale`` per group (fraction of the action bound): 10 m/s^2 for the UGVs
#: (alpha_max 1e4), 0.25 omega_max for the UAVs
RESIDUAL_SCALE = {"ugv": 1e-3, "uav": 0.25}


# ---------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class MarlConfig:
    """Everything a run depends on (saved as ``config.json``).

    Run: algo (``ippo`` | ``mappo``), groups (learning groups; the others on autopilot),
    total_frames (environment steps summed over the ``n_envs`` environments; agent-steps are
    frames x agents), n_envs, rollout_steps (steps per iteration), seed, torch_threads,
    numba_threads (threads of the simulator's kernels, :func:`recon_env.threads.set_num_threads`;
    None = the project's default; 1 by default, see :func:`set_threads`).
    Environment: env_overrides (ReconConfig fields of the training preset, e.g. shorter
    ``episode_steps``), observation (hook: ``default`` | ``uav_body`` | ``uav_body_delay``, the
    delay-aware one of :mod:`recon_env.body_frame`), reward (``default`` = the team reward, or
    ``uav_shaped`` = :class:`training.rewards.ShapedUAVReward` with reward_weights),
    terminate_on_collision, conditions (None, or the fields of a
    :class:`recon_env.conditions.ConditionDistribution`: the batch's conditions are redrawn
    at every episode, from ``episode_seed(seed, seed_offset, episode)``, over the
    ``env_overrides`` preset; the whole batch shares one draw, see recon_env/conditions.py),
    ugv_reward_weights (:class:`recon_env.hooks.UGVFlockReward` fields of the UGV reward, e.g. a
    larger ``collision_radius``), residual (False, True = every learning group, or a list of
    groups: a correction around the reference controller, see the module doc),
    residual_scale ({group: fraction of the action bound}; :data:`RESIDUAL_SCALE` for the
    groups not given), residual_mode (``add`` | ``gain``).
    PPO: learning_rate, anneal_lr, gamma, gae_lambda, n_epochs, minibatch_size (samples),
    clip_epsilon, ent_coef, vf_coef, max_grad_norm, hidden (MLP widths), activation,
    log_std_init, normalize_obs, normalize_reward, clip_obs.
    Evaluation and logging: eval_every (frames, 0 = only at the end), eval_seeds (held-out),
    eval_overrides (ReconConfig fields of the evaluation preset: the paper preset by
    default), eval_steps (None = the preset's episode), stop_at_on_orbit (None, or stop at the
    first evaluation with that mean UAV on-orbit fraction), checkpoint_every (frames, 0 = at
    the end only), tensorboard.
    """

    algo: str = "mappo"
    groups: tuple[str, ...] = ("uav",)
    total_frames: int = 2_000_000
    n_envs: int = 64
    rollout_steps: int = 64
    seed: int = 0
    torch_threads: int = 1
    numba_threads: int | None = 1
    # environment
    env_overrides: dict[str, Any] = field(default_factory=dict)
    observation: str = "default"
    reward: str = "default"
    reward_weights: dict[str, float] = field(default_factory=dict)
    ugv_reward_weights: dict[str, Any] = field(default_factory=dict)
    terminate_on_collision: bool = False
    conditions: dict[str, Any] | None = None
    residual: Any = False
    residual_scale: dict[str, float] = field(default_factory=dict)
    residual_mode: str = "add"
    # PPO
    learning_rate: float = 3e-4
    anneal_lr: bool = False
    gamma: float = 0.99
    gae_lambda: float = 0.95
    n_epochs: int = 5
    minibatch_size: int = 4096
    clip_epsilon: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    log_std_init: float = 0.0
    normalize_obs: bool = True
    normalize_reward: bool = True
    clip_obs: float = 10.0
    # evaluation and logging
    eval_every: int = 0
    eval_seeds: tuple[int, ...] = EVAL_SEEDS
    eval_overrides: dict[str, Any] = field(default_factory=dict)
    eval_steps: int | None = None
    stop_at_on_orbit: float | None = None
    checkpoint_every: int = 0
    tensorboard: bool = True

    def __post_init__(self) -> None:
        def fail(name: str, reason: str) -> None:
            raise ValueError(f"MarlConfig.{name}: {reason}")

        if self.algo not in ALGOS:
            fail("algo", f"one of {ALGOS}, got {self.algo!r}")
        groups = (self.groups,) if isinstance(self.groups, str) else tuple(self.groups)
        if not groups or any(g not in GROUPS for g in groups) or len(set(groups)) != len(groups):
            fail("groups", f"one or both of {GROUPS}, without repeats, got {self.groups!r}")
        object.__setattr__(self, "groups", tuple(g for g in GROUPS if g in groups))
        for name in ("total_frames", "n_envs", "rollout_steps", "torch_threads", "n_epochs"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                fail(name, f"must be an int >= 1, got {v!r}")
        nt = self.numba_threads
        if nt is not None and (isinstance(nt, bool) or not isinstance(nt, int) or nt < 1):
            fail("numba_threads", f"None or an int >= 1, got {nt!r}")
        for name in ("minibatch_size",):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                fail(name, f"must be an int >= 1, got {v!r}")
        for name in ("seed", "eval_every", "checkpoint_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                fail(name, f"must be an int >= 0, got {v!r}")
        for name, lo, hi in (
            ("gamma", 0.0, 1.0),
            ("gae_lambda", 0.0, 1.0),
            ("clip_epsilon", 0.0, 1.0),
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and lo < v <= hi):
                fail(name, f"must be in ({lo}, {hi}], got {v!r}")
        for name in ("learning_rate", "clip_obs"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                fail(name, f"must be a finite number > 0, got {v!r}")
        for name in ("ent_coef", "vf_coef", "max_grad_norm"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                fail(name, f"must be a finite number >= 0, got {v!r}")
        if not math.isfinite(self.log_std_init):
            fail("log_std_init", f"must be finite, got {self.log_std_init!r}")
        if self.activation not in ("tanh", "relu"):
            fail("activation", f"tanh or relu, got {self.activation!r}")
        if self.observation not in OBSERVATIONS:
            fail("observation", f"one of {OBSERVATIONS}, got {self.observation!r}")
        if self.reward not in ("default", "uav_shaped"):
            fail("reward", f"'default' or 'uav_shaped', got {self.reward!r}")
        if self.reward == "uav_shaped" and "uav" not in self.groups:
            fail("reward", "'uav_shaped' shapes the UAV reward: the UAVs must learn")
        if self.stop_at_on_orbit is not None and not (0.0 < self.stop_at_on_orbit <= 1.0):
            fail("stop_at_on_orbit", f"None or in (0, 1], got {self.stop_at_on_orbit!r}")
        if self.stop_at_on_orbit is not None and "uav" not in self.groups:
            fail("stop_at_on_orbit", "needs the UAVs among the learning groups")
        if self.eval_steps is not None and (
            isinstance(self.eval_steps, bool)
            or not isinstance(self.eval_steps, int)
            or self.eval_steps < 1
        ):
            fail("eval_steps", f"None or an int >= 1, got {self.eval_steps!r}")
        hidden = tuple(self.hidden) if isinstance(self.hidden, list | tuple) else (self.hidden,)
        if not hidden or any(
            isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hidden
        ):
            fail("hidden", f"a list of layer widths >= 1, got {self.hidden!r}")
        object.__setattr__(self, "hidden", hidden)
        seeds = tuple(self.eval_seeds) if isinstance(self.eval_seeds, list | tuple) else ()
        if not seeds or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
            fail("eval_seeds", f"a non-empty list of seeds >= 0, got {self.eval_seeds!r}")
        object.__setattr__(self, "eval_seeds", seeds)
        res = self.residual
        if isinstance(res, bool):
            res = groups if res else ()
        elif isinstance(res, str):
            res = (res,)
        if not isinstance(res, list | tuple) or any(g not in self.groups for g in res):
            fail("residual", f"a bool or a list of learning groups, got {self.residual!r}")
        object.__setattr__(self, "residual", tuple(g for g in GROUPS if g in res))
        if self.residual_mode not in ("add", "gain"):
            fail("residual_mode", f"'add' or 'gain', got {self.residual_mode!r}")
        if "uav" in self.residual and self.observation != "default":
            fail("residual", "a residual UAV policy needs observation 'default'")
        for name in (
            "env_overrides",
            "eval_overrides",
            "reward_weights",
            "ugv_reward_weights",
            "residual_scale",
        ):
            v = getattr(self, name)
            if not isinstance(v, dict):
                fail(name, f"must be a JSON object, got {type(v).__name__}")
            object.__setattr__(self, name, dict(v))
        if self.conditions is not None:
            from recon_env.conditions import as_distribution

            if not isinstance(self.conditions, dict):
                fail("conditions", f"None or a JSON object, got {type(self.conditions).__name__}")
            try:
                dist = as_distribution(self.conditions)
            except ValueError as exc:
                fail("conditions", str(exc))
            if self.terminate_on_collision:
                fail("conditions", "needs terminate_on_collision=False (a batch is redrawn "
                     "when all its episodes end together)")  # fmt: skip
            if "ugv" in self.groups and len(set(dist.graphs)) > 1:
                fail("conditions", "the UGV observation's width depends on the graph: a UGV "
                     "learner trains on one graph (graphs=[...] with one name)")  # fmt: skip
            object.__setattr__(self, "conditions", dict(self.conditions))
        for g, v in self.residual_scale.items():
            if g not in GROUPS or not (isinstance(v, int | float) and 0 < v <= 2):
                fail("residual_scale", f"{{group: a number in (0, 2]}}, got {g!r}: {v!r}")
        try:
            self.env_config()
            self.eval_config()
            self.reward_fn()
        except (TypeError, ValueError) as exc:
            raise ValueError(f"MarlConfig: {exc}") from exc

    # ------------------------------------------------------------------ derived
    def env_config(self) -> ReconConfig:
        """The ReconConfig trained on (the paper preset with ``env_overrides``)."""
        return ReconConfig.paper(**_config_fields(self.env_overrides))

    def episode_config(self, seed_offset: int, episode: int) -> ReconConfig:
        """The ReconConfig of episode ``episode`` of the batch ``seed_offset``:
        :meth:`env_config`, with the conditions drawn when ``conditions`` is set."""
        from recon_env.conditions import as_distribution, episode_seed

        dist = as_distribution(self.conditions)
        if dist is None:
            return self.env_config()
        return dist.draw(episode_seed(self.seed, seed_offset, episode), self.env_config())

    def eval_config(self) -> ReconConfig:
        """The ReconConfig evaluated on (the paper preset with ``eval_overrides``)."""
        return ReconConfig.paper(**_config_fields(self.eval_overrides))

    def reward_fn(self) -> Any:
        """The reward hook: the team reward, with the shaped UAV term for ``uav_shaped``."""
        from recon_env.hooks import TeamReward, UAVOrbitReward, UGVFlockReward
        from training.rewards import ShapedUAVReward

        parts: dict[str, Any] = {}
        if self.reward == "uav_shaped":
            parts["uav"] = ShapedUAVReward(**self.reward_weights)
        elif self.reward_weights:
            parts["uav"] = UAVOrbitReward(**self.reward_weights)
        if self.ugv_reward_weights:
            parts["ugv"] = UGVFlockReward(**self.ugv_reward_weights)
        return TeamReward(**parts)

    def residual_of(self, group: str) -> float | None:
        """The residual scale of ``group`` (None: not a residual policy)."""
        if group not in self.residual:
            return None
        return float(self.residual_scale.get(group, RESIDUAL_SCALE[group]))

    def agent_steps_per_frame(self) -> int:
        cfg = self.env_config()
        return sum(cfg.n_uav if g == "uav" else cfg.n_ugv for g in self.groups)

    def run_name(self) -> str:
        return f"{'_'.join(self.groups)}_{self.algo}_seed{self.seed}"

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for key in ("groups", "hidden", "eval_seeds", "residual"):
            d[key] = list(d[key])
        return d

    def to_json(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MarlConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names - {"_comment"})
        if unknown:
            raise ValueError(f"MarlConfig: unknown fields {unknown}")
        return cls(**{k: v for k, v in d.items() if k in names})

    @classmethod
    def from_json(cls, path: str | Path) -> MarlConfig:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def replace(self, **changes: Any) -> MarlConfig:
        return dataclasses.replace(self, **changes)


def _config_fields(overrides: dict[str, Any]) -> dict[str, Any]:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}


def set_threads(tc: MarlConfig) -> None:
    """torch's intra-op threads and the simulator's kernel threads, chosen deliberately.

    The networks are small (64x64): one torch thread does a forward and backward pass of a
    4096-sample minibatch in a few ms; more threads mostly add synchronization. The simulator's
    threads are :func:`recon_env.threads.set_num_threads` (``numba_threads``; 1 by default:
    serial kernels, numba's pool never starts; on this 2-core shared machine 64 environments
    stepped in 6 ms with one thread against 93 ms with the parallel kernels under a load of 10,
    before issue 14's adaptive dispatch). Collection and update alternate, so they never compete
    for cores. torch's count is set last: numba's OpenMP layer shares it (measured: a numba
    thread change left torch on 2 threads, and a 64x64 pass took 25 ms instead of 5).
    """
    import torch

    from recon_env import threads

    if tc.numba_threads is not None:
        threads.set_num_threads(min(tc.numba_threads, threads.numba.config.NUMBA_NUM_THREADS))
    torch.set_num_threads(tc.torch_threads)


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
        self.policy_net = _policy_net_class()(
            _init(mlp([obs_dim, *tc.hidden, act_dim], tc.activation), 0.01),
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
        self.loss.set_keys(
            action=(g, "action"),
            sample_log_prob=(g, "action_log_prob"),
            value=(g, "state_value"),
            advantage=(g, "advantage"),
            value_target=(g, "value_target"),
            reward=(g, "reward"),
            done=(g, "done"),
            terminated=(g, "terminated"),
        )
        self.gae = GAE(gamma=tc.gamma, lmbda=tc.gae_lambda, value_network=None)
        self.gae.set_keys(
            value=(g, "state_value"),
            advantage=(g, "advantage"),
            value_target=(g, "value_target"),
            reward=(g, "reward"),
            done=(g, "done"),
            terminated=(g, "terminated"),
        )
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=tc.learning_rate, eps=1e-5)
        self.obs_rms = RunningMeanStd((obs_dim,))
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
        if self.ret is None:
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


# ---------------------------------------------------------------------- the trainer
class Trainer:
    """Collection, advantages and PPO updates for the learning groups (see the module doc)."""

    def __init__(self, tc: MarlConfig, seed_offset: int = 0) -> None:
        import torch

        from recon_env.torchrl import ReconTorchRLEnv

        set_threads(tc)
        torch.manual_seed(tc.seed)
        self.tc = tc
        self.res = {  # the policy files' "residual" entries
            g: {"reference": "analytic", "scale": tc.residual_of(g), "mode": tc.residual_mode}
            for g in tc.residual
        }
        self._seed_offset, self.episode = seed_offset, 0

        def make_env(episode: int) -> ReconTorchRLEnv:
            seed = tc.seed * 100_003 + seed_offset * tc.n_envs
            if tc.conditions is not None:  # a new batch per episode: seeds from its draw
                seed = int(np.random.SeedSequence(seed, spawn_key=(episode,)).generate_state(1)[0])
            return ReconTorchRLEnv(
                n_envs=tc.n_envs,
                learners=tc.groups,
                config=tc.episode_config(seed_offset, episode),
                seed=seed,
                observation_fn=tc.observation,
                reward_fn=tc.reward_fn(),
                terminate_on_collision=tc.terminate_on_collision,
            )

        self._make_env = make_env
        self.env = make_env(0)
        self.env.timings = {}
        spec = self.env.full_observation_spec
        state_dim = spec["state"].shape[-1]
        self.learners = {
            g: GroupLearner(
                g,
                tc,
                spec[g, "observation"].shape[-1],
                self.env.full_action_spec[g, "action"].shape[-1],
                state_dim,
            )
            for g in tc.groups
        }
        self.frames = 0
        self.iteration = 0
        self.timings = {"inference": 0.0, "advantage": 0.0, "update": 0.0}
        self._obs = self.env.reset_arrays()
        self._state = self.env.state_array()
        self._mask = {g: np.ones((tc.n_envs, self.env.n_agents[g]), dtype=bool) for g in tc.groups}

    def _redraw(self, old: Any) -> Any:
        """The environment of the next episode's conditions (same spaces, same timings)."""
        env = self._make_env(self.episode)
        for g in self.tc.groups:
            a, b = (
                old.full_observation_spec[g, "observation"],
                env.full_observation_spec[g, "observation"],
            )
            if a.shape != b.shape:
                raise ValueError(
                    f"MarlConfig.conditions: the {g} observation changed width "
                    f"({a.shape[-1]} -> {b.shape[-1]}) with the drawn conditions"
                )
        env.timings = old.timings
        return env

    # -------------------------------------------------------------- collection
    def collect(self) -> dict[str, Any]:
        """``rollout_steps`` steps of every environment; returns the raw arrays per group."""
        import torch

        tc, env, T, B = self.tc, self.env, self.tc.rollout_steps, self.tc.n_envs
        buf: dict[str, dict[str, np.ndarray]] = {}
        for g, lr in self.learners.items():
            n = env.n_agents[g]
            buf[g] = {
                "obs": np.empty((T, B, n, lr.obs_dim), np.float32),
                "next_obs": np.empty((T, B, n, lr.obs_dim), np.float32),
                "raw_obs": np.empty((T, B, n, lr.obs_dim), np.float32),
                "action": np.empty((T, B, n, lr.act_dim), np.float32),
                "reward": np.empty((T, B, n)),
                "mask": np.empty((T, B, n), bool),
                "next_mask": np.empty((T, B, n), bool),
            }
        state = np.empty((T, B, self._state.shape[-1]), np.float32)
        next_state = np.empty_like(state)
        terminated = np.empty((T, B), bool)
        truncated = np.empty((T, B), bool)
        norm_obs = {g: lr.normalize(self._obs[g]) for g, lr in self.learners.items()}
        ret_sum, ret_n = 0.0, 0
        for t in range(T):
            cfg = env.config  # this episode's (conditions redraw it)
            bound = {"uav": cfg.omega_max, "ugv": cfg.alpha_max}
            t0 = time.perf_counter()
            actions = {}
            with torch.inference_mode():
                for g, lr in self.learners.items():
                    loc, scale = lr.policy_net(torch.from_numpy(norm_obs[g]))
                    a = (loc + scale * torch.randn_like(loc)).numpy()
                    s = tc.residual_of(g)
                    if s is None:
                        actions[g] = a
                    else:  # the correction around the reference controller (module doc)
                        ref = reference_action(g, self._obs[g], cfg) / bound[g]
                        actions[g] = residual_action(ref, np.clip(a, -1.0, 1.0), self.res[g])
                    buf[g]["obs"][t] = norm_obs[g]
                    buf[g]["raw_obs"][t] = self._obs[g]
                    buf[g]["action"][t] = a
                    buf[g]["mask"][t] = self._mask[g]
            self.timings["inference"] += time.perf_counter() - t0
            out = env.step_arrays(actions)
            state[t] = self._state
            next_state[t] = env.state_array()
            terminated[t], truncated[t] = out["terminated"], out["truncated"]
            done = out["terminated"] | out["truncated"]
            t1 = time.perf_counter()
            for g, lr in self.learners.items():
                buf[g]["reward"][t] = out["reward"][g]
                buf[g]["next_mask"][t] = out["mask"][g]
                buf[g]["next_obs"][t] = lr.normalize(out["observation"][g])
            self.timings["inference"] += time.perf_counter() - t1
            if tc.conditions is not None and done.all():  # the next draw of the conditions
                self.episode += 1
                env = self.env = self._redraw(env)
                self._obs = env.reset_arrays()
                self._state = env.state_array()
                self._mask = env.mask_arrays()
            elif done.any():
                ids = np.flatnonzero(done)
                self._obs = env.reset_arrays(ids)
                self._state = env.state_array()
                self._mask = env.mask_arrays()
            else:
                self._obs, self._state, self._mask = out["observation"], next_state[t], out["mask"]
            t2 = time.perf_counter()
            norm_obs = {g: lr.normalize(self._obs[g]) for g, lr in self.learners.items()}
            self.timings["inference"] += time.perf_counter() - t2
            ret_sum += sum(float(out["reward"][g].mean()) for g in self.learners)
            ret_n += 1
        for g, lr in self.learners.items():  # statistics for the next rollout (VecNormalize's)
            if tc.normalize_obs:
                lr.obs_rms.update(buf[g]["raw_obs"])
        self.frames += T * B
        return {
            "groups": buf,
            "state": state,
            "next_state": next_state,
            "terminated": terminated,
            "truncated": truncated,
            "mean_reward": ret_sum / max(ret_n, 1),
        }

    # -------------------------------------------------------------- advantages and update
    def batch(self, g: str, data: dict[str, Any]) -> Any:
        """One group's data as a TensorDict [B, T] with GAE's advantages, flattened to the
        samples of acting agents: [S] with S <= B T n."""
        import torch
        from tensordict import TensorDict

        lr, b = self.learners[g], data["groups"][g]
        T, B, n = b["reward"].shape
        term, done = data["terminated"], data["terminated"] | data["truncated"]
        rewards = lr.scale_rewards(b["reward"], np.broadcast_to(done[..., None], (T, B, n)))
        # a failed agent's last transition ends its episode: no bootstrap past it
        agent_term = term[..., None] | (b["mask"] & ~b["next_mask"])
        agent_done = done[..., None] | agent_term

        def bt(x: np.ndarray) -> torch.Tensor:  # (T, B, ...) -> (B, T, ...)
            return torch.from_numpy(np.ascontiguousarray(np.swapaxes(x, 0, 1)))

        obs, next_obs = bt(b["obs"]), bt(b["next_obs"])
        state, next_state = bt(data["state"]), bt(data["next_state"])
        with torch.no_grad():
            value = lr.critic_net(obs, state)
            next_value = lr.critic_net(next_obs, next_state)
            loc, scale = lr.policy_net(obs)
            action = bt(b["action"])
            logp = torch.distributions.Normal(loc, scale).log_prob(action).sum(-1)
        td = TensorDict(
            {
                g: {
                    "observation": obs,
                    "action": action,
                    "action_log_prob": logp,
                    "state_value": value,
                    "mask": bt(b["mask"]),
                },
                "state": state,
                "next": {
                    g: {
                        "reward": bt(rewards.astype(np.float32)[..., None]),
                        "done": bt(agent_done[..., None]),
                        "terminated": bt(agent_term[..., None]),
                        "state_value": next_value,
                    },
                },
            },
            batch_size=[B, T],
        )
        with torch.no_grad():
            lr.gae(td)
        S = B * T * n
        keys = ("observation", "action", "action_log_prob", "advantage", "value_target")
        gtd = td[g]
        flat_td = TensorDict(
            {g: {k: gtd[k].reshape(S, *gtd[k].shape[3:]) for k in keys}}, batch_size=[S]
        )
        if lr.critic_net.central:
            flat_td["state"] = state.unsqueeze(2).expand(B, T, n, state.shape[-1]).reshape(S, -1)
        mask = td[g, "mask"].reshape(-1)
        return flat_td if bool(mask.all()) else flat_td[mask]

    def update(self, g: str, flat: Any, generator: Any = None) -> dict[str, float]:
        """``n_epochs`` passes of ClipPPOLoss over ``flat`` in minibatches; returns the means."""
        import torch

        lr, tc = self.learners[g], self.tc
        S = flat.batch_size[0]
        mb = min(tc.minibatch_size, S)
        stats = {
            "loss_objective": 0.0,
            "loss_critic": 0.0,
            "loss_entropy": 0.0,
            "clip_fraction": 0.0,
        }
        count = 0
        for _ in range(tc.n_epochs):
            perm = torch.randperm(S, generator=generator)
            for start in range(0, S - mb + 1, mb):
                sub = flat[perm[start : start + mb]]
                out = lr.loss(sub)
                loss = out["loss_objective"] + out["loss_critic"]
                if "loss_entropy" in out:
                    loss = loss + out["loss_entropy"]
                lr.optim.zero_grad(set_to_none=True)
                loss.backward()
                if tc.max_grad_norm > 0:
                    torch.nn.utils.clip_grad_norm_(lr.loss.parameters(), tc.max_grad_norm)
                lr.optim.step()
                for key in stats:
                    if key in out:
                        stats[key] += float(out[key].detach())
                count += 1
        return {k: v / max(count, 1) for k, v in stats.items()}

    def iterate(self) -> dict[str, Any]:
        """One iteration: collect, advantages, update every group; returns the log row."""
        tc = self.tc
        if tc.anneal_lr:
            frac = max(1.0 - self.frames / tc.total_frames, 0.05)
            for lr in self.learners.values():
                for pg in lr.optim.param_groups:
                    pg["lr"] = frac * tc.learning_rate
        data = self.collect()
        row: dict[str, Any] = {"iteration": self.iteration, "frames": self.frames}
        for g in self.learners:
            t0 = time.perf_counter()
            flat = self.batch(g, data)
            t1 = time.perf_counter()
            stats = self.update(g, flat)
            t2 = time.perf_counter()
            self.timings["advantage"] += t1 - t0
            self.timings["update"] += t2 - t1
            row.update({f"{g}/{k}": v for k, v in stats.items()})
            row[f"{g}/reward_mean"] = float(data["groups"][g]["reward"].mean())
            row[f"{g}/std"] = float(self.learners[g].policy_net.log_std.detach().exp().mean())
        self.iteration += 1
        return row

    # -------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, Any]:
        import torch

        return {
            "frames": self.frames,
            "iteration": self.iteration,
            "learners": {g: lr.state_dict() for g, lr in self.learners.items()},
            "torch_rng": torch.get_rng_state(),
            "config": self.tc.to_dict(),
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        import torch

        self.frames, self.iteration = int(d["frames"]), int(d["iteration"])
        for g, lr in self.learners.items():
            lr.load_state_dict(d["learners"][g])
        torch.set_rng_state(d["torch_rng"])

    # -------------------------------------------------------------- policies
    def save_policies(self, out: Path, training: dict[str, Any] | None = None) -> dict[str, Path]:
        """Each group's actor in the policy format (``out/policy_{group}``)."""
        from recon_env.policy_file import save_policy

        paths = {}
        for g, lr in self.learners.items():
            paths[g] = save_policy(
                out / f"policy_{g}",
                group=g,
                layers=lr.layers(),
                activation=self.tc.activation,
                output="clip",
                observation=self.tc.observation if g == "uav" else "default",
                obs_norm=lr.obs_norm(),
                config=self.tc.env_config(),
                algorithm=f"{self.tc.algo} (training.marl, TorchRL ClipPPOLoss)",
                training=dict(training or {}),
                residual=self.res.get(g),
            )
        return paths


# ---------------------------------------------------------------------- evaluation
def mean_metrics(results: list[dict[str, Any]], groups: tuple[str, ...]) -> dict[str, Any]:
    """Mean over seeds of the groups' :data:`training.evaluate.GROUP_METRICS` (None if no
    seed has a finite value)."""
    from training.evaluate import GROUP_METRICS

    out: dict[str, Any] = {}
    for g in groups:
        for key in GROUP_METRICS[g]:
            vals = [r[key] for r in results if r.get(key) is not None]
            vals = [float(v) for v in vals if math.isfinite(float(v))]
            out[key] = float(np.mean(vals)) if vals else None
    return out


def evaluate(
    policies: dict[str, Any], tc: MarlConfig, seeds: tuple[int, ...] | None = None
) -> list[dict[str, Any]]:
    """Per seed :func:`recon_env.metrics.summarize` of the policies flying their groups on
    the evaluation preset (``{}``: the analytic controllers)."""
    from recon_env.metrics import summarize
    from recon_env.rollout import run_policies

    seeds = tc.eval_seeds if seeds is None else seeds
    # a delay-aware policy file acts from the "uav_delay" rows (recon_env.body_frame)
    hooks = {getattr(p, "input_observation", "default") for p in policies.values()}
    hook = next(iter(hooks - {"default"}), None)
    rollouts, _ = run_policies(
        tc.eval_config(), seeds=list(seeds), policies=policies, steps=tc.eval_steps,
        observation_fn=hook,
    )  # fmt: skip
    return [{"seed": s, **summarize(r)} for s, r in zip(seeds, rollouts, strict=True)]


def load_policies(paths: dict[str, Path], tc: MarlConfig) -> dict[str, Any]:
    from recon_env.policy_file import load_policy

    return {g: load_policy(p, tc.eval_config(), normalize_actions=True) for g, p in paths.items()}


# ---------------------------------------------------------------------- the run
def versions() -> dict[str, str]:
    import tensordict
    import torch
    import torchrl

    import recon_env

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "tensordict": tensordict.__version__,
        "recon_env": recon_env.__version__,
        "platform": platform.platform(),
    }


class _Logger:
    """CSV (``progress.csv``, ``evaluations.csv``) and TensorBoard (``tb/``)."""

    def __init__(self, out: Path, tensorboard: bool) -> None:
        self.out = out
        self.tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out / "tb"))

    def row(self, name: str, row: dict[str, Any], step: int, prefix: str = "") -> None:
        path = self.out / name
        exists = path.exists()
        with open(path, "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(row), extrasaction="ignore")
            if not exists:
                w.writeheader()
            w.writerow(row)
        if self.tb is not None:
            for k, v in row.items():
                if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
                    self.tb.add_scalar(f"{prefix}{k}", v, step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def train(
    tc: MarlConfig, out: str | Path, resume: str | Path | None = None, command: str | None = None
) -> dict[str, Any]:
    """Run (or continue) a training; returns ``train_info`` (also saved as JSON)."""
    import torch

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_dir = out / "checkpoints"
    start_state = None
    if resume is not None:
        start_state = torch.load(str(resume), map_location="cpu", weights_only=True)
        theirs, ours = dict(start_state.get("config") or {}), tc.to_dict()
        fields = (set(theirs) | set(ours)) - RESUMABLE
        changed = sorted(k for k in fields if theirs.get(k) != ours.get(k))
        if changed:
            raise ValueError(
                f"--resume {resume}: the checkpoint was written with another configuration "
                f"(fields {changed} differ; only {sorted(RESUMABLE)} may change)"
            )
    offset = 0 if start_state is None else int(start_state["iteration"])
    trainer = Trainer(tc, seed_offset=offset)
    if start_state is not None:
        trainer.load_state_dict(start_state)
    start_frames = trainer.frames
    tc.to_json(out / "config.json")
    (out / "versions.json").write_text(json.dumps(versions(), indent=2) + "\n")
    log = _Logger(out, tc.tensorboard)
    per_frame = tc.agent_steps_per_frame()
    analytic: list[dict[str, Any]] | None = None
    history: list[dict[str, Any]] = []
    wall, eval_time, time_to_target = 0.0, 0.0, None
    last_eval, last_ckpt = trainer.frames, trainer.frames
    training_info: dict[str, Any] = {"command": command or "", "seed": tc.seed}

    def run_eval() -> dict[str, Any]:
        nonlocal analytic
        training_info.update(frames=trainer.frames, wall_time_s=round(wall, 3))
        paths = trainer.save_policies(out, training_info)
        learned = evaluate(load_policies(paths, tc), tc)
        if analytic is None:
            analytic = evaluate({}, tc)
        for name, res in (("learned", learned), ("analytic", analytic)):
            for r in res:
                log.row("evaluations.csv", {"frames": trainer.frames, "controller": name, **r}, 0)
        entry = {
            "frames": trainer.frames,
            "wall_time_s": round(wall, 3),
            "learned": mean_metrics(learned, tc.groups),
            "analytic": mean_metrics(analytic, tc.groups),
        }
        if log.tb is not None:
            for name in ("learned", "analytic"):
                for k, v in entry[name].items():
                    if v is not None:
                        log.tb.add_scalar(f"eval_{name}/{k}", v, trainer.frames)
        history.append(entry)
        return entry

    def checkpoint() -> None:
        ckpt_dir.mkdir(exist_ok=True)
        tmp = ckpt_dir / "last.pt.tmp"
        torch.save(trainer.state_dict(), str(tmp))
        tmp.replace(ckpt_dir / "last.pt")

    reached = False
    while trainer.frames < tc.total_frames and not reached:
        t0 = time.perf_counter()
        row = trainer.iterate()
        wall += time.perf_counter() - t0
        row["wall_time_s"] = round(wall, 3)
        row["agent_steps_per_s"] = round((trainer.frames - start_frames) * per_frame / wall, 1)
        log.row("progress.csv", row, trainer.frames, prefix="train/")
        t1 = time.perf_counter()
        if tc.eval_every and trainer.frames - last_eval >= tc.eval_every:
            entry = run_eval()
            last_eval = trainer.frames
            orbit = entry["learned"].get("uav_on_orbit_fraction")
            target = tc.stop_at_on_orbit
            if target is not None and orbit is not None and orbit >= target:
                reached, time_to_target = True, wall
        if tc.checkpoint_every and trainer.frames - last_ckpt >= tc.checkpoint_every:
            checkpoint()
            last_ckpt = trainer.frames
        eval_time += time.perf_counter() - t1
    t1 = time.perf_counter()
    checkpoint()
    final = history[-1] if history and history[-1]["frames"] == trainer.frames else run_eval()
    eval_time += time.perf_counter() - t1
    evaluation = {
        "seeds": list(tc.eval_seeds),
        "frames": trainer.frames,
        "learned": final["learned"],
        "analytic": final["analytic"],
    }
    (out / "evaluation.json").write_text(json.dumps(evaluation, indent=2) + "\n")
    env_t = trainer.env.timings
    info = {
        "run_name": tc.run_name(),
        "algo": tc.algo,
        "groups": list(tc.groups),
        "frames": trainer.frames,
        "agent_steps": trainer.frames * per_frame,
        "start_frames": start_frames,
        "resumed_from": None if resume is None else str(resume),
        "wall_time_s": round(wall, 3),
        "agent_steps_per_s": round(
            (trainer.frames - start_frames) * per_frame / max(wall, 1e-9), 1
        ),
        "eval_time_s": round(eval_time, 3),
        "time_to_target_s": None if time_to_target is None else round(time_to_target, 3),
        "time_split_s": {
            "environment": round(env_t.get("simulate", 0.0), 3),
            "hooks": round(env_t.get("hooks", 0.0), 3),
            "rollout_inference": round(trainer.timings["inference"], 3),
            "advantage": round(trainer.timings["advantage"], 3),
            "update": round(trainer.timings["update"], 3),
        },
        "torch_threads": tc.torch_threads,
        "numba_threads": tc.numba_threads,
        "command": command or "",
        "evaluations": history,
    }
    (out / "train_info.json").write_text(json.dumps(info, indent=2) + "\n")
    log.close()
    return info


def random_batch(trainer: Trainer, g: str) -> Any:
    """A flat update batch of group ``g`` of an iteration's size (``n_envs x rollout_steps x
    n`` samples) filled with random data (the update ceiling of
    ``benchmarks/training_throughput.py`` trains on it)."""
    import torch
    from tensordict import TensorDict

    tc, lr = trainer.tc, trainer.learners[g]
    S = tc.n_envs * tc.rollout_steps * trainer.env.n_agents[g]
    flat = TensorDict(batch_size=[S])
    flat[g] = TensorDict(
        {
            "observation": torch.randn(S, lr.obs_dim),
            "action": torch.randn(S, lr.act_dim),
            "action_log_prob": torch.randn(S) - 1.0,
            "advantage": torch.randn(S, 1),
            "value_target": torch.randn(S, 1),
        },
        batch_size=[S],
    )
    if tc.algo == "mappo":
        flat["state"] = torch.randn(S, trainer.env.full_observation_spec["state"].shape[-1])
    return flat


# ---------------------------------------------------------------------- shipping
PRETRAINED = Path(__file__).resolve().parents[1] / "baselines" / "pretrained"
#: the columns of evaluation.md per group
SHIP_COLUMNS = {
    "ugv": ("ugv_convergence_step", "ugv_min_distance", "ugv_velocity_spread_final"),
    "uav": (
        "uav_on_orbit_fraction",
        "uav_radius_error_mean",
        "uav_min_separation",
        "uav_near_miss_count",
    ),
}


def _num(v: str) -> Any:
    if v in ("", "None"):
        return None
    x = float(v)
    return int(x) if x.is_integer() and abs(x) < 2**53 else x


def _final_rows(run: Path, group: str) -> tuple[int, dict[str, list[dict[str, Any]]]]:
    """(frames, {controller: per-seed rows}) of the last evaluation in ``evaluations.csv``."""
    from training.evaluate import GROUP_METRICS

    with open(run / "evaluations.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    frames = max(int(r["frames"]) for r in rows)
    keys = ("seed", *GROUP_METRICS[group])
    out: dict[str, list[dict[str, Any]]] = {"learned": [], "analytic": []}
    for r in rows:
        if int(r["frames"]) == frames:
            out[r["controller"]].append({k: _num(r[k]) for k in keys if k in r})
    return frames, out


def _seed_summary(rows: list[dict[str, Any]], key: str) -> dict[str, Any]:
    vals = [float(r[key]) for r in rows if r.get(key) is not None and math.isfinite(r[key])]
    if not vals:
        return {"mean": None, "median": None, "min": None, "max": None}
    return {
        "mean": statistics.fmean(vals),
        "median": statistics.median(vals),
        "min": min(vals),
        "max": max(vals),
    }


def ship(
    run: str | Path,
    group: str,
    name: str,
    root: Path = PRETRAINED,
    command: str | None = None,
) -> Path:
    """Ship the run's ``policy_<group>`` as ``baselines/pretrained/<name>/``: the policy folder,
    ``evaluation.json`` (the run's final evaluation per seed, learned and analytic, from
    ``evaluations.csv``, with the means, the command, the seed and the wall time),
    ``evaluation.md``, ``versions.json`` and ``config.json``; the folder is then a policy by
    name (``recon-env benchmark --policies analytic,<name>``). ``command``: the repository command
    that reproduces the run, recorded as ``training.command`` when the run itself was started
    from an equivalent configuration file elsewhere (the one it ran stays as
    ``training.run_command``)."""
    from training.evaluate import GROUP_METRICS

    run = Path(run)
    dest = root / name
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("policy.json", "weights.safetensors"):
        shutil.copy(run / f"policy_{group}" / f, dest / f)
    meta = json.loads((dest / "policy.json").read_text())
    if command:
        meta["training"]["run_command"] = meta["training"].get("command")
        meta["training"]["command"] = command
        from recon_env.policy_file import POLICY_JSON, read_policy_json

        (dest / POLICY_JSON).write_text(json.dumps(meta, indent=2, allow_nan=False) + "\n")
        read_policy_json(dest)  # still a valid policy file
    info = json.loads((run / "train_info.json").read_text())
    frames, rows = _final_rows(run, group)
    run_config = json.loads((run / "config.json").read_text())
    training = meta.get("training", {})
    evaluation = {
        "name": name,
        "group": group,
        "command": training.get("command") or info.get("command"),
        "seed": training.get("seed"),
        "frames": frames,
        "wall_time_s": info["wall_time_s"],
        "agent_steps_per_s": info.get("agent_steps_per_s"),
        "residual": meta.get("residual"),
        "preset": "paper",
        "eval_overrides": run_config.get("eval_overrides") or {},
        "seeds": [r["seed"] for r in rows["learned"]],
        "summary": {c: {k: _seed_summary(rows[c], k) for k in GROUP_METRICS[group]} for c in rows},
        "learned": rows["learned"],
        "analytic": rows["analytic"],
    }
    (dest / "evaluation.json").write_text(json.dumps(evaluation, indent=2) + "\n")
    cols = SHIP_COLUMNS[group]
    by_seed = {r["seed"]: r for r in rows["analytic"]}
    lines = [
        f"# {name}: learned / analytic on the held-out seeds of the paper preset"
        f" {evaluation['eval_overrides'] or ''}\n",
        f"Command: `{evaluation['command']}` (seed {evaluation['seed']}, {frames} frames, "
        f"{evaluation['wall_time_s']} s of training).\n",
        "| seed | " + " | ".join(f"{c} (learned / analytic)" for c in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]

    def f(v: Any) -> str:
        return "n/a" if v is None else (f"{v:.0f}" if isinstance(v, int) else f"{v:.4g}")

    for r in rows["learned"]:
        a = by_seed.get(r["seed"], {})
        lines.append(
            f"| {r['seed']} | " + " | ".join(f"{f(r.get(c))} / {f(a.get(c))}" for c in cols) + " |"
        )
    for stat in ("mean", "median", "min"):
        s = evaluation["summary"]
        lines.append(
            f"| **{stat}** | "
            + " | ".join(f"{f(s['learned'][c][stat])} / {f(s['analytic'][c][stat])}" for c in cols)
            + " |"
        )
    (dest / "evaluation.md").write_text("\n".join(lines) + "\n")
    shutil.copy(run / "versions.json", dest / "versions.json")
    shutil.copy(run / "config.json", dest / "config.json")
    return dest


def ship_main(argv: list[str] | None = None) -> int:
    """``python -m training.marl ship RUN --group G --name NAME [--command ...]``."""
    p = argparse.ArgumentParser(prog="python -m training.marl ship", description=ship.__doc__)
    p.add_argument("run")
    p.add_argument("--group", required=True, choices=("uav", "ugv"))
    p.add_argument("--name", required=True)
    p.add_argument("--command", help="the repository command that reproduces the run")
    args = p.parse_args(argv)
    print(ship(args.run, args.group, args.name, command=args.command))
    return 0


# ---------------------------------------------------------------------- command line
def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m training.marl", description=__doc__.split("\n")[0])
    p.add_argument("--algo", choices=ALGOS)
    p.add_argument("--groups", help="uav, ugv or uav,ugv: the learning groups")
    p.add_argument("--config", help="MarlConfig JSON (training/configs/*mappo*.json)")
    p.add_argument("--out", help="run folder (default runs/{groups}_{algo}_seed{seed})")
    p.add_argument("--seed", type=int)
    p.add_argument("--total-frames", type=int)
    p.add_argument("--resume", help="checkpoint to continue from (DIR/checkpoints/last.pt)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    return p.parse_args(argv)


def resolve_config(args: argparse.Namespace) -> MarlConfig:
    base: dict[str, Any] = {}
    if args.config:
        base = json.loads(Path(args.config).read_text())
    elif args.resume:
        run_cfg = Path(args.resume).resolve().parent.parent / "config.json"
        if run_cfg.exists():
            base = json.loads(run_cfg.read_text())
    if args.groups:
        base["groups"] = [g.strip() for g in args.groups.split(",") if g.strip()]
    for key, value in (
        ("algo", args.algo),
        ("seed", args.seed),
        ("total_frames", args.total_frames),
    ):
        if value is not None:
            base[key] = value
    for item in args.set:
        if "=" not in item:
            raise SystemExit(f"--set needs FIELD=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        base[key.strip()] = _parse_value(value)
    return MarlConfig.from_dict(base)


def main(argv: list[str] | None = None) -> int:
    rest = sys.argv[1:] if argv is None else list(argv)
    if rest[:1] == ["ship"]:  # python -m training.marl ship RUN --group G --name NAME
        return ship_main(rest[1:])
    args = parse_args(argv)
    try:
        tc = resolve_config(args)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    out = Path(args.out) if args.out else Path("runs") / tc.run_name()
    command = " ".join(["python", "-m", "training.marl", *(sys.argv[1:] if argv is None else argv)])
    info = train(tc, out, args.resume, command=command)
    ev = json.loads((out / "evaluation.json").read_text())
    print(
        f"{info['run_name']}: {info['agent_steps']} agent-steps in {info['wall_time_s']} s "
        f"({info['agent_steps_per_s']} /s); policies in {out}/policy_*"
    )
    for key, value in ev["learned"].items():
        print(f"  {key}: learned {value} / analytic {ev['analytic'][key]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = [
    "MarlConfig",
    "Trainer",
    "evaluate",
    "mean_metrics",
    "random_batch",
    "set_threads",
    "ship",
    "train",
]
