"""Multi-agent PPO (IPPO and MAPPO) for the UAV and UGV groups on the native batched TorchRL env.

    python -m training.marl --algo mappo --groups uav \
        --config training/configs/uav_mappo_fast.json --out runs/uav_mappo \
        [--seeds K] [--resume runs/uav_mappo/checkpoints/last.pt] [--set field=value ...]
    python -m training.marl ship RUN --group ugv --name NAME [--command "..."] [--root DIR]

(the second copies a run's policy to ``baselines/pretrained/NAME/`` with its evaluation, see
:func:`ship`.)

One file in the spirit of cleanrl (the networks, loss and optimizer in
:mod:`training.marl_nets`). Precedence:
:class:`MarlConfig` defaults < ``--config`` JSON < the flags. ``--out`` receives
``config.json``, ``versions.json``, ``progress.csv`` (one row per iteration), ``tb/``
(TensorBoard), ``evaluations.csv`` (every evaluation, learned and analytic),
``checkpoints/last.pt`` (resume with ``--resume``), ``policy_{group}/`` (each group's actor in
the project's policy format, :func:`recon_env.policies.policy_file.save_policy`: it loads with
``load_policy`` as a ``predict(obs)`` policy, e.g. ``recon-env benchmark --policies
PATH/policy_uav``), ``evaluation.json`` and ``train_info.json``. Every input (the
configuration, the checkpoint, the memory a run needs) is checked before ``--out`` is created;
a bad one is one line on stderr and exit status 2. ``--out`` must not hold a run already
(continue it with ``--resume``).

Seeds in one batch: ``--seeds K`` (``MarlConfig.seeds``) trains the K runs of seeds
``seed .. seed + K - 1`` in one process as one batch, into ``--out/seed{s}/`` (each a run
folder of its own, as the run alone writes it: ``training.marl ship OUT/seed3 ...``; resume
one with ``--seeds 1 --resume OUT/seed3/checkpoints/last.pt``). Every parameter has a leading
seed axis and each layer is one batched matrix product for all the runs; each run has its
own environments (environment b of run k seeded as run k alone seeds it; without
``conditions`` the K x ``n_envs`` environments step as one batch), optimizer state,
normalization statistics and torch generator (initialization, action noise, minibatch order),
so run k equals its run alone (``--seeds 1 --seed s``) bit for bit, parameters, logs and
evaluations (``tests/test_marl.py``). One run is the case K = 1 of the same code. A run that
reaches ``stop_at_on_orbit`` is finished then (its files written); the batch goes on for the
others.

The algorithm
-------------
- **Collection**: :class:`recon_env.envs.torchrl.ReconTorchRLEnv` with ``n_envs`` environments
  per run;
  each step every agent of every learning group acts (``n_envs x n`` agent-steps per step).
  The groups not learning fly on their reference controllers (autopilot). The loop keeps its
  own preallocated buffers and calls the env's numpy step (``step_arrays``), so no
  TensorDict is built per step; the policy runs under ``torch.inference_mode``, the action
  noise of an iteration is drawn at its start (:meth:`Trainer.collect`).
- **Policy** per group, shared by its agents (parameter sharing): MLP -> mean of a Gaussian
  with a state-independent log std (SB3's and cleanrl's), independent per action dimension;
  the environment clips actions into [-1, 1], the saved
  deterministic policy is ``clip(mean)`` (``output="clip"``).
- **Critic**: IPPO: V(o_i) on the agent's own observation. MAPPO: centralized,
  V(s, o_i) on the global ``state`` of the env (:func:`recon_env.task.state.global_state`)
  concatenated with the agent's observation (the agent-specific global state of Yu et al.,
  "The surprising effectiveness of PPO in cooperative multi-agent games"), shared in the
  group.
- **Advantages**: GAE (:func:`training.marl_nets.gae`, a compiled reverse scan; values
  computed once per batch, in chunks of :data:`BATCH_ROWS` rows per run; a sample's next
  value is its environment's next sample's value where that sample's input is bit for bit
  its next input, a critic pass over the others: the rollout's last step, resets); the old
  log-probabilities are those of the rollout's own normal draws (the policy that acted);
  time limits bootstrap from the value of the last observation
  (``truncated``), collisions and failed agents (``mask``) do not (:meth:`Trainer.batch`).
- **Update** (:meth:`Trainer.update`): the clipped objective, the squared-error value loss
  and the entropy bonus (:func:`training.marl_nets.ppo_loss`, advantages normalized per
  minibatch), Adam with gradient-norm clipping per run
  (:class:`training.marl_nets.StackedAdam`); ``n_epochs`` passes over one packed batch of
  ``n_envs x rollout_steps x n`` samples per group and run, in minibatches of
  ``minibatch_size`` (one gather per minibatch). Samples of failed agents weigh 0 (out of
  every mean and gradient).
- **Residual policies** (``residual``: ``true`` for every learning group, or a list of
  groups): the network's action ``y`` (the Gaussian sample, clipped into [-1, 1]) is a
  correction around the group's reference controller computed from the same observation the
  policy sees (:func:`recon_env.policies.policy_file.reference_action`); the environment receives
  ``clip(a_ref / bound + s * y, -1, 1)`` with ``s = residual_scale[group]`` (a fraction of the
  action bound; :data:`RESIDUAL_SCALE` by default), or with ``residual_mode="gain"``
  ``clip(a_ref / bound * (1 + s * y), -1, 1)`` (a gain around the reference; give the scale,
  e.g. 1.0: the defaults are for ``add``). PPO's ratio is over ``y`` (the reference is
  part of the environment). The saved policy records ``"residual": {"reference": "analytic",
  "scale": s, "mode": m}`` in ``policy.json``, and
  :func:`recon_env.policies.policy_file.load_policy` (so ``recon-env benchmark``) adds the reference
  action the same way. The UGV action bound is alpha_max = 1e4 m/s^2 while the reference flies a few
  m/s^2 (spikes to ~4e3 near collisions): from scratch, a unit-std Gaussian explores at 1e4 m/s^2;
  the residual explores at ``s`` x 1e4. A residual UAV policy needs the ``default`` observation.
- **Normalization** (like SB3's VecNormalize): running observation mean/variance (stored in
  the policy file as ``obs_norm``) and rewards scaled by the running std of the discounted
  return.

Evaluation: every ``eval_every`` frames, at a target and at the end, the saved policies fly
their groups on the held-out ``eval_seeds`` of the evaluation preset through
:func:`recon_env.eval.rollout.run_policies` (the other group on autopilot), scored with
:func:`recon_env.eval.metrics.summarize`, beside the analytic controllers on the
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
import json
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.policies.policy_file import reference_action, residual_action
from recon_env.policies.versions import versions as _versions
from recon_env.task.body_frame import OBS_TRANSFORMS, input_observation, transformed_obs_dim
from recon_env.task.set_observations import DEFAULT_SLOTS, FRAME_OF, set_reference
from training.marl_config import ALGOS, RESIDUAL_SCALE, RESUMABLE, MarlConfig, set_threads
from training.marl_nets import LOG_SQRT_2PI, GroupLearner, gae, ppo_loss
from training.marl_ship import ship, ship_main
from training.sb3_config import apply_set, run_fields

# ---------------------------------------------------------------------- the trainer
#: rows per run of one forward pass of :meth:`Trainer.batch` (values, next values): chunks
#: that stay in the cache, the same for any number of runs
BATCH_ROWS = 2048


class _Block:
    """Environments of consecutive runs of the batch stepped as one ``ReconTorchRLEnv``:
    runs ``k0 .. k0 + count - 1``, each with its ``n_envs`` environments (all the runs in one
    block without ``conditions``, one run per block with them: a run's graph draws and
    conditions are its own)."""

    def __init__(self, env: Any, k0: int, count: int, n_envs: int) -> None:
        self.env, self.k0, self.count, self.round = env, k0, count, 0
        self.rows = slice(k0 * n_envs, (k0 + count) * n_envs)  # its rows in the (K B) arrays
        self.obs: dict[str, np.ndarray] = {}
        self.state = np.empty(0)
        self.mask: dict[str, np.ndarray] = {}

    def reset(self, ids: Any = None) -> None:
        self.obs = self.env.reset_arrays(ids)
        self.state = self.env.state_array()
        self.mask = self.env.mask_arrays()


def _chunks(S: int) -> list[tuple[int, int]]:
    """The row spans ``[s0, s1)`` of :data:`BATCH_ROWS` (the last shorter) of ``S`` rows."""
    return [(s0, min(s0 + BATCH_ROWS, S)) for s0 in range(0, S, BATCH_ROWS)]


def _cat(parts: list[np.ndarray]) -> np.ndarray:
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


class Trainer:
    """Collection, advantages and PPO updates of the learning groups for the batch's K runs
    (``tc.seeds``; K = 1 is one run, see the module doc).

    Run k (seed ``tc.seed + k``) has its own environments (environment b of run k seeded as
    its run alone seeds it), parameters, optimizer state, normalization statistics and torch
    generator (network initialization, action noise, minibatch order), so it equals its run
    alone bit for bit. The arrays of a step are ``(K n_envs, ...)``, run-major; the rollout
    buffers ``(K, T, n_envs, ...)``; the networks see ``(K, N, ...)``."""

    def __init__(self, tc: MarlConfig, seed_offset: int = 0, first_env: int = 0) -> None:
        # first_env: environment b is seeded as environment first_env + b of the batch (a
        # slice of a larger batch: training.marl_ray's collectors)
        import torch

        from recon_env.envs.torchrl import ReconTorchRLEnv

        set_threads(tc)
        self.tc, self.K = tc, tc.seeds
        self.run_configs = [tc.seed_config(k) for k in range(self.K)]
        #: run k's torch generator (initialization, action noise, minibatch order)
        self.generators = [torch.Generator().manual_seed(s) for s in tc.run_seeds()]
        self.res = {  # the policy files' "residual" entries
            g: {"reference": "analytic", "scale": tc.residual_of(g), "mode": tc.residual_mode}
            for g in tc.residual
        }
        self._seed_offset = seed_offset
        self._redraws_graph = tc.redraws_graph()
        # A residual UAV policy on a transformed observation: the env gives the transform's
        # input rows (the default layout first, recon_env.task.body_frame), the reference reads
        # them and the policy sees OBS_TRANSFORMS[observation] of them, as its file acts.
        self._transform = "uav" in tc.residual and tc.observation not in ("default", *FRAME_OF)
        hook = input_observation(tc.observation) if self._transform else tc.observation
        B = tc.n_envs

        def env_seed(k: int, rnd: int) -> int:
            seed = self.run_configs[k].seed * 100_003 + seed_offset * B + first_env
            if tc.conditions is not None:  # a new batch per graph draw: seeds from its round
                seed = int(np.random.SeedSequence(seed, spawn_key=(rnd,)).generate_state(1)[0])
            return seed

        def make_env(k0: int, count: int, rnd: int) -> ReconTorchRLEnv:
            rc = self.run_configs[k0]
            env = ReconTorchRLEnv(
                n_envs=count * B,
                learners=tc.groups,
                config=rc.batch_config(seed_offset, rnd),
                seed=env_seed(k0, rnd),
                observation_fn=hook,
                reward_fn=tc.reward_fn(),
                terminate_on_collision=tc.terminate_on_collision,
                conditions=rc.env_conditions(seed_offset, rnd),
            )
            if count > 1:  # environment b of run k: seeded as run k alone seeds it
                env.episodes.rngs = [
                    np.random.default_rng(env_seed(k, rnd) + b)
                    for k in range(k0, k0 + count)
                    for b in range(B)
                ]
            env.timings = self.env_timings
            return env

        self._make_env = make_env
        #: the environments' time split (``ReconTorchRLEnv.timings``), all blocks together
        self.env_timings: dict[str, float] = {}
        per_run = tc.conditions is not None
        spans = [(k, 1) for k in range(self.K)] if per_run else [(0, self.K)]
        self.blocks = [_Block(make_env(k0, n, 0), k0, n, B) for k0, n in spans]
        env = self.env
        spec = env.full_observation_spec
        state_dim = spec["state"].shape[-1]
        obs_dim = {g: spec[g, "observation"].shape[-1] for g in tc.groups}
        if self._transform:
            obs_dim["uav"] = transformed_obs_dim(tc.observation, "uav", env.config)
        self.n_agents = {g: len(env.group_map[g]) for g in tc.groups}
        self.learners = {
            g: GroupLearner(
                g,
                tc,
                obs_dim[g],
                env.full_action_spec[g, "action"].shape[-1],
                state_dim,
                self.generators,
            )
            for g in tc.groups
        }
        self.frames = 0
        self.iteration = 0
        self.timings = {"inference": 0.0, "advantage": 0.0, "update": 0.0}
        for blk in self.blocks:
            blk.obs = blk.env.reset_arrays()
            blk.state = blk.env.state_array()
            blk.mask = {g: np.ones((blk.env.n_envs, self.n_agents[g]), bool) for g in tc.groups}
        self._gather()

    @property
    def env(self) -> Any:
        """The (first block's) environment."""
        return self.blocks[0].env

    @property
    def round(self) -> int:
        """The first block's graph draw (+1 at each rebuild with several graphs)."""
        return self.blocks[0].round

    def _gather(self) -> None:
        """The blocks' current arrays as the batch's ``(K n_envs, ...)`` ones."""
        bl = self.blocks
        self._obs = {g: _cat([b.obs[g] for b in bl]) for g in self.tc.groups}
        self._state = _cat([b.state for b in bl])
        self._mask = {g: _cat([b.mask[g] for b in bl]) for g in self.tc.groups}

    def features(self, g: str, obs: np.ndarray) -> np.ndarray:
        """What group ``g``'s policy sees of the env's rows ``(K n_envs, n, D)`` (the
        transform of a residual UAV policy, each block's with its own config, else the rows
        themselves)."""
        if g != "uav" or not self._transform:
            return obs
        f = OBS_TRANSFORMS[self.tc.observation]
        return _cat([f(g, obs[b.rows], b.env.config).astype(np.float32) for b in self.blocks])

    def rollout_bytes(self) -> int:
        """About the bytes of an iteration's arrays: the rollout buffers of :meth:`collect`
        and, about as much again, their tensors in :meth:`batch` (with MAPPO the global state
        repeated per agent), for the K runs."""
        T, B = self.tc.rollout_steps, self.tc.n_envs * self.K
        state_dim = self._state.shape[-1]
        total = 2 * T * B * state_dim * 4
        for g, lr in self.learners.items():
            n = self.n_agents[g]
            per_sample = 3 * lr.obs_dim * 4 + lr.act_dim * 4 + 8 + 2
            total += 2 * T * B * n * per_sample
            if lr.critic_net.central:
                total += 2 * T * B * n * state_dim * 4
        return int(total)

    def _redraw(self, blk: _Block) -> Any:
        """The block's environment of its next graph draw (same spaces, same timings)."""
        old = blk.env
        env = self._make_env(blk.k0, blk.count, blk.round)
        for g in self.tc.groups:
            a, b = (
                old.full_observation_spec[g, "observation"],
                env.full_observation_spec[g, "observation"],
            )
            if a.shape[-1] != b.shape[-1]:  # the width (a size draw changes the agents)
                raise ValueError(
                    f"MarlConfig.conditions: the {g} observation changed width "
                    f"({a.shape[-1]} -> {b.shape[-1]}) with the drawn graph"
                )
        return env

    # -------------------------------------------------------------- collection
    def action_noise(self) -> dict[str, Any]:
        """The iteration's action noise per group, ``(K, T, n_envs n, A)``, each run's from its
        own generator (what :meth:`collect` draws at its start)."""
        import torch

        T, B = self.tc.rollout_steps, self.tc.n_envs
        return {
            g: torch.stack(
                [torch.randn((T, B * self.n_agents[g], lr.act_dim), generator=gen)
                 for gen in self.generators]
            )
            for g, lr in self.learners.items()
        }  # fmt: skip

    def collect(self, noise: dict[str, Any] | None = None) -> dict[str, Any]:
        """``rollout_steps`` steps of every environment of every run; returns the raw arrays
        per group, ``(K, T, n_envs, ...)`` (``obs``, ``next_obs``, ``raw_obs``, ``action``,
        ``logp``: each action's log-probability under the policy that drew it, ``reward``,
        ``mask``, ``next_mask``). ``noise``: the action noise to use (as :meth:`action_noise`
        gives it), else drawn from the runs' generators."""
        import torch

        tc, K, T, B = self.tc, self.K, self.tc.rollout_steps, self.tc.n_envs
        # the team of this rollout (a size draw changes it between rollouts, never within)
        self.n_agents = {g: self._obs[g].shape[1] for g in tc.groups}
        noise = self.action_noise() if noise is None else noise
        buf: dict[str, dict[str, np.ndarray]] = {}
        for g, lr in self.learners.items():
            n, D, A = self.n_agents[g], lr.obs_dim, lr.act_dim
            buf[g] = {
                "obs": np.empty((K, T, B, n, D), np.float32),
                "next_obs": np.empty((K, T, B, n, D), np.float32),
                "raw_obs": np.empty((K, T, B, n, D), np.float32),
                "action": np.empty((K, T, B, n, A), np.float32),
                "reward": np.empty((K, T, B, n)),
                "mask": np.empty((K, T, B, n), bool),
                "next_mask": np.empty((K, T, B, n), bool),
            }
            # the log-probability of each action under the policy that drew it: the Gaussian
            # at its mean, of the standard normal draw z (the log std is the same all the rollout)
            with torch.inference_mode():
                logp = -0.5 * noise[g].square() - lr.policy_net.log_std[:, None] - LOG_SQRT_2PI
                buf[g]["logp"] = logp.sum(-1).numpy().reshape(K, T, B, n)
        Ds = self._state.shape[-1]
        state = np.empty((K, T, B, Ds), np.float32)
        next_state = np.empty_like(state)
        terminated = np.empty((K, T, B), bool)
        truncated = np.empty((K, T, B), bool)
        shape = {g: (K, B, self.n_agents[g], -1) for g in self.learners}
        feat = {g: self.features(g, self._obs[g]).reshape(shape[g]) for g in self.learners}
        norm_obs = {g: lr.normalize(feat[g]) for g, lr in self.learners.items()}
        ret_sum, ret_n = np.zeros(K), 0
        for t in range(T):
            t0 = time.perf_counter()
            actions = {}
            with torch.inference_mode():
                for g, lr in self.learners.items():
                    n = self.n_agents[g]
                    x = torch.from_numpy(norm_obs[g]).view(K, B * n, -1)
                    loc, std = lr.policy_net(x)
                    a = (loc + std * noise[g][:, t]).numpy().reshape(K, B, n, -1)
                    buf[g]["obs"][:, t] = norm_obs[g]
                    buf[g]["raw_obs"][:, t] = feat[g]
                    buf[g]["action"][:, t] = a
                    buf[g]["mask"][:, t] = self._mask[g].reshape(K, B, n)
                    actions[g] = a.reshape(K * B, n, -1)
            self.timings["inference"] += time.perf_counter() - t0
            outs = []
            for blk in self.blocks:
                cfg = blk.env.config  # this block's batch (a new graph draw rebuilds it)
                acts = {}
                for g, a in actions.items():
                    s = tc.residual_of(g)
                    if s is None:
                        acts[g] = a[blk.rows]
                    else:  # the correction around the reference controller (module doc)
                        bound = cfg.omega_max if g == "uav" else cfg.alpha_max
                        if tc.observation in FRAME_OF:  # set rows carry their reference
                            frame = FRAME_OF[tc.observation]
                            ref = set_reference(g, blk.obs[g], frame, DEFAULT_SLOTS[g])
                        else:
                            ref = reference_action(g, blk.obs[g], cfg) / bound
                        acts[g] = residual_action(ref, np.clip(a[blk.rows], -1.0, 1.0), self.res[g])
                out = blk.env.step_arrays(acts)
                outs.append((out, blk.env.state_array()))
            state[:, t] = self._state.reshape(K, B, Ds)
            next_state[:, t] = _cat([ns for _, ns in outs]).reshape(K, B, Ds)
            term = _cat([o["terminated"] for o, _ in outs])
            trunc = _cat([o["truncated"] for o, _ in outs])
            terminated[:, t], truncated[:, t] = term.reshape(K, B), trunc.reshape(K, B)
            t1 = time.perf_counter()
            nxt_feat: dict[str, np.ndarray] = {}
            for g, lr in self.learners.items():
                n = self.n_agents[g]
                rew = _cat([o["reward"][g] for o, _ in outs]).reshape(K, B, n)
                buf[g]["reward"][:, t] = rew
                buf[g]["next_mask"][:, t] = _cat([o["mask"][g] for o, _ in outs]).reshape(K, B, n)
                nxt = self.features(g, _cat([o["observation"][g] for o, _ in outs]))
                nxt_feat[g] = nxt.reshape(shape[g])
                buf[g]["next_obs"][:, t] = lr.normalize(nxt_feat[g])
                ret_sum += [float(rew[k].mean()) for k in range(K)]
            self.timings["inference"] += time.perf_counter() - t1
            reset = False
            for blk, (out, ns) in zip(self.blocks, outs, strict=True):
                done = out["terminated"] | out["truncated"]
                reset = reset or bool(done.any())
                if self._redraws_graph and done.all():  # the next draw of the block's graph
                    blk.round += 1
                    blk.env = self._redraw(blk)
                    blk.reset()
                elif done.any():
                    blk.reset(np.flatnonzero(done))
                else:
                    blk.obs, blk.state, blk.mask = out["observation"], ns, out["mask"]
            self._gather()
            t2 = time.perf_counter()
            if reset:  # the reset environments' first observations (a redrawn team's, too)
                feat = {
                    g: self.features(g, self._obs[g]).reshape(K, B, self._obs[g].shape[1], -1)
                    for g in self.learners
                }
                norm_obs = {g: lr.normalize(feat[g]) for g, lr in self.learners.items()}
            else:  # the step's next observations, as normalized for the buffer
                feat = {g: nxt_feat[g] for g in self.learners}
                norm_obs = {g: buf[g]["next_obs"][:, t] for g in self.learners}
            self.timings["inference"] += time.perf_counter() - t2
            ret_n += 1
        for g, lr in self.learners.items():  # statistics for the next rollout (VecNormalize's)
            if tc.normalize_obs:
                lr.update_obs_stats(buf[g]["raw_obs"])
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
    def batch(self, g: str, data: dict[str, Any]) -> dict[str, Any]:
        """One group's update batch: per run the ``S = T n_envs n`` samples with GAE's
        advantages, packed in one ``(K, S, F)`` tensor (``"packed"``; the column spans in
        ``"cols"``: ``critic`` (the critic's input: MAPPO's global state, then the
        observation), ``actor`` (the observation), ``action``, ``logp``, ``advantage``,
        ``value_target``, ``weight`` (1 for an acting agent's sample, 0 for a failed
        agent's: left out of the update))."""
        import torch

        lr, b = self.learners[g], data["groups"][g]
        K, T, B, n = b["reward"].shape
        S, D, A = T * B * n, lr.obs_dim, lr.act_dim
        term, done = data["terminated"], data["terminated"] | data["truncated"]
        rewards = lr.scale_rewards(b["reward"], np.broadcast_to(done[..., None], (K, T, B, n)))
        # a failed agent's last transition ends its episode: no bootstrap past it
        agent_term = term[..., None] | (b["mask"] & ~b["next_mask"])
        agent_done = done[..., None] | agent_term
        central = lr.critic_net.central
        Ds = data["state"].shape[-1] if central else 0
        Dc = Ds + D  # the critic's input: MAPPO's global state, then the observation
        packed = torch.empty(K, S, Dc + A + 4)
        value = torch.empty(K, S)
        obs = torch.from_numpy(b["obs"]).view(K, S, D)
        next_obs = torch.from_numpy(b["next_obs"]).view(K, S, D)
        packed[..., Ds:Dc] = obs
        packed[..., Dc : Dc + A] = torch.from_numpy(b["action"]).view(K, S, A)
        state = torch.from_numpy(data["state"]).view(K, T * B, -1)
        next_state = torch.from_numpy(data["next_state"]).view(K, T * B, -1)
        with torch.no_grad():
            if central:  # sample s = (t B + b) n + i reads the global state of row s // n
                packed[..., :Ds].view(K, T * B, n, Ds).copy_(state[:, :, None])
            for s0, s1 in _chunks(S):  # the same chunks of rows per run for any K
                value[:, s0:s1] = lr.critic_net(packed[:, s0:s1, :Dc])[..., 0]
            # a sample's next value is the value of its environment's next sample where that
            # sample's input is its next input (no reset in between: the same bits), else a
            # pass over its next input (the rollout's last step, resets, redrawn teams)
            same = np.zeros((K, T, B, n), bool)
            same[:, :-1] = (b["obs"][:, 1:] == b["next_obs"][:, :-1]).all(-1)
            if central:
                st, nst = data["state"], data["next_state"]
                same[:, :-1] &= (st[:, 1:] == nst[:, :-1]).all(-1)[..., None]
            next_value = torch.empty(K, T, B * n)
            next_value[:, :-1] = value.view(K, T, B * n)[:, 1:]
            next_value = next_value.view(K, S)
            need = [np.flatnonzero(~row) for row in same.reshape(K, S)]
            R = max(len(r) for r in need)
            idx = torch.zeros(K, R, dtype=torch.long)  # padded with sample 0 (unused)
            for k, r in enumerate(need):
                idx[k, : len(r)] = torch.from_numpy(r)
            next_in = torch.empty(K, R, Dc)
            if central:
                next_in[..., :Ds] = torch.gather(
                    next_state, 1, (idx // n)[..., None].expand(K, R, Ds)
                )
            next_in[..., Ds:] = torch.gather(next_obs, 1, idx[..., None].expand(K, R, D))
            nv = torch.empty(K, R)
            for s0, s1 in _chunks(R):
                nv[:, s0:s1] = lr.critic_net(next_in[:, s0:s1])[..., 0]
            for k, r in enumerate(need):
                next_value[k, torch.from_numpy(r)] = nv[k, : len(r)]
        packed[..., Dc + A] = torch.from_numpy(b["logp"]).view(K, S)
        M = B * n
        adv = gae(
            rewards.reshape(K, T, M),
            value.view(K, T, M).numpy(),
            next_value.view(K, T, M).numpy(),
            agent_done.reshape(K, T, M),
            agent_term.reshape(K, T, M),
            self.tc.gamma,
            self.tc.gae_lambda,
        )
        adv_t = torch.from_numpy(adv).view(K, S)
        packed[..., Dc + A + 1] = adv_t
        packed[..., Dc + A + 2] = adv_t + value
        packed[..., Dc + A + 3] = torch.from_numpy(b["mask"].reshape(K, S))
        cols = {"critic": (0, Dc), "actor": (Ds, Dc), "action": (Dc, Dc + A)}
        for i, key in enumerate(("logp", "advantage", "value_target", "weight")):
            cols[key] = (Dc + A + i, Dc + A + i + 1)
        return {"packed": packed, "cols": cols}

    def update(self, g: str, batch: dict[str, Any]) -> dict[str, np.ndarray]:
        """``n_epochs`` passes over each run's samples in minibatches of ``minibatch_size``
        (each run's order from its generator), all runs' minibatches in one pass; returns the
        per-run means ``(K,)`` of the loss terms."""
        import torch

        lr, tc = self.learners[g], self.tc
        packed, cols = batch["packed"], batch["cols"]
        K, S, _ = packed.shape
        mb = min(tc.minibatch_size, S)
        # one gather per minibatch for all the runs, into one buffer reused by every minibatch
        # (each minibatch's graph is freed by its autograd.grad before the next gather)
        flat = packed.reshape(K * S, packed.shape[-1])
        offsets = (torch.arange(K) * S)[:, None]
        m = torch.empty(K, mb, packed.shape[-1])
        keys = ("loss_objective", "loss_critic", "loss_entropy", "clip_fraction")
        stats = {k: torch.zeros(K) for k in keys}
        count = 0

        def col(m: Any, key: str) -> Any:
            a, b = cols[key]
            return m[..., a:b] if key in ("critic", "actor", "action") else m[..., a]

        for _ in range(tc.n_epochs):
            perm = torch.stack([torch.randperm(S, generator=gen) for gen in self.generators])
            perm += offsets
            for start in range(0, S - mb + 1, mb):
                torch.index_select(
                    flat, 0, perm[:, start : start + mb].reshape(-1), out=m.view(K * mb, -1)
                )
                loss, terms = ppo_loss(
                    tc,
                    lr.policy_net,
                    lr.critic_net,
                    col(m, "actor"),
                    col(m, "critic"),
                    col(m, "action"),
                    col(m, "logp"),
                    col(m, "advantage"),
                    col(m, "value_target"),
                    col(m, "weight"),
                )
                grads = torch.autograd.grad(loss, lr.params)
                lr.optim.step(grads, tc.max_grad_norm)
                for key, v in terms.items():
                    stats[key] += v
                count += 1
        return {k: (v / max(count, 1)).numpy() for k, v in stats.items()}

    def iterate(self) -> list[dict[str, Any]]:
        """One iteration: collect, advantages, update every group; returns the log row of
        each run."""
        tc = self.tc
        if tc.anneal_lr:
            frac = max(1.0 - self.frames / tc.total_frames, 0.05)
            for lr in self.learners.values():
                lr.optim.lr = frac * tc.learning_rate
        data = self.collect()
        rows: list[dict[str, Any]] = [
            {"iteration": self.iteration, "frames": self.frames} for _ in range(self.K)
        ]
        for g, lr in self.learners.items():
            t0 = time.perf_counter()
            batch = self.batch(g, data)
            t1 = time.perf_counter()
            stats = self.update(g, batch)
            t2 = time.perf_counter()
            self.timings["advantage"] += t1 - t0
            self.timings["update"] += t2 - t1
            reward, std = data["groups"][g]["reward"], lr.std()
            for k, row in enumerate(rows):
                row.update({f"{g}/{key}": float(v[k]) for key, v in stats.items()})
                row[f"{g}/reward_mean"] = float(reward[k].mean())
                row[f"{g}/std"] = float(std[k])
        self.iteration += 1
        return rows

    # -------------------------------------------------------------- checkpoints
    def state_dict(self, k: int = 0) -> dict[str, Any]:
        """Run k's checkpoint (that of its run alone)."""
        return {
            "frames": self.frames,
            "iteration": self.iteration,
            "learners": {g: lr.state_dict(k) for g, lr in self.learners.items()},
            "torch_rng": self.generators[k].get_state(),
            "config": self.run_configs[k].to_dict(),
        }

    def load_state_dict(self, d: dict[str, Any], k: int = 0) -> None:
        self.frames, self.iteration = int(d["frames"]), int(d["iteration"])
        for g, lr in self.learners.items():
            lr.load_state_dict(d["learners"][g], k)
        self.generators[k].set_state(d["torch_rng"])

    # -------------------------------------------------------------- policies
    def save_policies(
        self, out: Path, training: dict[str, Any] | None = None, k: int = 0
    ) -> dict[str, Path]:
        """Run k's actor of each group in the policy format (``out/policy_{group}``)."""
        from recon_env.policies.policy_file import save_policy

        paths = {}
        for g, lr in self.learners.items():
            paths[g] = save_policy(
                out / f"policy_{g}",
                group=g,
                **lr.export(k),
                activation=self.tc.activation,
                output="clip",
                observation=self.tc.observation if g == "uav" or lr.set_net else "default",
                obs_norm=lr.obs_norm(k),
                config=self.tc.env_config(),
                algorithm=f"{self.tc.algo} (training.marl, clipped PPO)",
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
    """Per seed :func:`recon_env.eval.metrics.summarize` of the policies flying their groups on
    the evaluation preset (``{}``: the analytic controllers)."""
    from recon_env.eval.metrics import summarize
    from recon_env.eval.rollout import run_policies

    seeds = tc.eval_seeds if seeds is None else seeds
    # a delay-aware policy file acts from the "uav_delay" rows (recon_env.task.body_frame)
    hooks = {getattr(p, "input_observation", "default") for p in policies.values()}
    hook = next(iter(hooks - {"default"}), None)
    rollouts, _ = run_policies(
        tc.eval_config(), seeds=list(seeds), policies=policies, steps=tc.eval_steps,
        observation_fn=hook,
    )  # fmt: skip
    return [{"seed": s, **summarize(r)} for s, r in zip(seeds, rollouts, strict=True)]


def load_policies(paths: dict[str, Path], tc: MarlConfig) -> dict[str, Any]:
    from recon_env.policies.policy_file import load_policy

    return {g: load_policy(p, tc.eval_config(), normalize_actions=True) for g, p in paths.items()}


# ---------------------------------------------------------------------- the run
def versions() -> dict[str, str]:
    """:func:`recon_env.policies.versions.versions` with the trainer's own dependencies."""
    return _versions("torch", "torchrl", "tensordict")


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


def load_checkpoint(resume: str | Path, tc: MarlConfig) -> dict[str, Any]:
    """The checkpoint ``resume`` (``RUN/checkpoints/last.pt``), checked: a file that
    ``torch.load(..., weights_only=True)`` reads (nothing in it is unpickled as code), with the
    trainer's entries, written with ``tc``'s configuration but for the :data:`RESUMABLE`
    fields. ValueError naming ``--resume`` and the reason."""
    import torch

    p = Path(resume)
    where = f"--resume {str(p)!r}"
    if p.is_dir() and (p / "checkpoints" / "last.pt").is_file():
        raise ValueError(f"{where}: a run folder; resume from its {p / 'checkpoints' / 'last.pt'}")
    if not p.is_file():
        what = "not a file" if p.exists() else "no such file"
        raise ValueError(f"{where}: {what} (a checkpoint is RUN/checkpoints/last.pt)")
    try:
        with warnings.catch_warnings():  # torch's warnings about a foreign file's pickle
            warnings.simplefilter("ignore")
            state = torch.load(str(p), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises UnpicklingError, RuntimeError, EOFError, ... here
        raise ValueError(
            f"{where}: not a training.marl checkpoint (torch.load(weights_only=True) failed: "
            f"{type(exc).__name__})"
        ) from None
    keys = ("frames", "iteration", "learners", "torch_rng", "config")
    if not isinstance(state, dict) or any(k not in state for k in keys):
        raise ValueError(f"{where}: not a training.marl checkpoint (no {', '.join(keys)})")
    theirs, ours = state["config"], tc.to_dict()
    if not isinstance(theirs, dict):
        raise ValueError(f"{where}: not a training.marl checkpoint (its config is not a dict)")
    fields = (set(theirs) | set(ours)) - RESUMABLE
    changed = sorted(k for k in fields if theirs.get(k) != ours.get(k))
    if changed:
        raise ValueError(
            f"{where}: the checkpoint was written with another configuration "
            f"(fields {changed} differ; only {sorted(RESUMABLE)} may change)"
        )
    for k in ("frames", "iteration"):
        v = state[k]
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{where}: its {k} must be an int >= 0, got {v!r}")
    if not isinstance(state["learners"], dict) or set(state["learners"]) != set(tc.groups):
        raise ValueError(f"{where}: not a checkpoint of the groups {list(tc.groups)}")
    return state


def prepare(tc: MarlConfig, resume: str | Path | None = None) -> Trainer:
    """The trainer of a run, with every input checked before anything is written: the
    checkpoint of ``resume`` (:func:`load_checkpoint`, restored into the trainer), the
    environments (their state tables are checked against the memory available,
    :func:`recon_env.sim.memory.check_memory`) and an iteration's arrays
    (:meth:`Trainer.rollout_bytes`). ValueError or MemoryError, naming the field."""
    from recon_env.sim.memory import check_memory, require_memory

    if resume is not None and tc.seeds != 1:
        raise ValueError(
            f"--resume {str(resume)!r}: continues one run; with seeds = {tc.seeds} resume each "
            f"run from its own folder (RUN/seed{{s}}/checkpoints/last.pt) with --seeds 1"
        )
    state = None if resume is None else load_checkpoint(resume, tc)
    offset = 0 if state is None else int(state["iteration"])
    # Refused before the environments and networks of the run are built: the state tables of
    # the first block (all the runs' environments, or one run's with conditions), then an
    # iteration's arrays, which grow as n_envs x seeds: those of one environment of run 0.
    batch = tc.n_envs * (1 if tc.conditions is not None else tc.seeds)
    check_memory(tc.seed_config(0).batch_config(offset, 0), batch)
    one = Trainer(tc.seed_config(0).replace(n_envs=1), seed_offset=offset)
    need = one.rollout_bytes() * tc.n_envs * tc.seeds
    del one
    require_memory(
        need,
        f"MarlConfig: an iteration of n_envs = {tc.n_envs} x rollout_steps = "
        f"{tc.rollout_steps} x seeds = {tc.seeds} needs about {need / 2**30:.3g} GiB",
        "fewer environments, steps or seeds",
    )
    trainer = Trainer(tc, seed_offset=offset)
    if state is not None:
        try:
            trainer.load_state_dict(state)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"--resume {str(resume)!r}: cannot be restored: {exc}") from None
    return trainer


class _Run:
    """The outputs of run k of a batch in its folder (those of its run alone): logs,
    evaluations, checkpoints, policies, ``evaluation.json`` and ``train_info.json``."""

    def __init__(
        self, trainer: Trainer, k: int, out: Path, command: str | None, shared: dict[str, Any]
    ) -> None:
        self.trainer, self.k, self.out = trainer, k, out
        self.tc = trainer.run_configs[k]
        self.shared = shared  # the analytic evaluation, the same for every run
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(self.tc.to_text())
        (out / "versions.json").write_text(json.dumps(versions(), indent=2) + "\n")
        self.log = _Logger(out, self.tc.tensorboard)
        self.start_frames = trainer.frames
        self.last_eval, self.last_ckpt = trainer.frames, trainer.frames
        self.history: list[dict[str, Any]] = []
        self.wall, self.eval_time, self.time_to_target = 0.0, 0.0, None
        self.reached = False
        self.info: dict[str, Any] | None = None
        self.training_info: dict[str, Any] = {"command": command or "", "seed": self.tc.seed}
        self.per_frame = self.tc.agent_steps_per_frame()

    @property
    def active(self) -> bool:
        return self.info is None

    def run_eval(self) -> dict[str, Any]:
        tc, tr, log = self.tc, self.trainer, self.log
        self.training_info.update(frames=tr.frames, wall_time_s=round(self.wall, 3))
        paths = tr.save_policies(self.out, self.training_info, self.k)
        learned = evaluate(load_policies(paths, tc), tc)
        if "analytic" not in self.shared:
            self.shared["analytic"] = evaluate({}, tc)
        analytic = self.shared["analytic"]
        for name, res in (("learned", learned), ("analytic", analytic)):
            for r in res:
                log.row("evaluations.csv", {"frames": tr.frames, "controller": name, **r}, 0)
        entry = {
            "frames": tr.frames,
            "wall_time_s": round(self.wall, 3),
            "learned": mean_metrics(learned, tc.groups),
            "analytic": mean_metrics(analytic, tc.groups),
        }
        if log.tb is not None:
            for name in ("learned", "analytic"):
                for key, v in entry[name].items():
                    if v is not None:
                        log.tb.add_scalar(f"eval_{name}/{key}", v, tr.frames)
        self.history.append(entry)
        return entry

    def checkpoint(self) -> None:
        import torch

        ckpt_dir = self.out / "checkpoints"
        ckpt_dir.mkdir(exist_ok=True)
        tmp = ckpt_dir / "last.pt.tmp"
        torch.save(self.trainer.state_dict(self.k), str(tmp))
        tmp.replace(ckpt_dir / "last.pt")

    def after_iteration(self, row: dict[str, Any], wall: float) -> None:
        """Log the iteration's row; evaluate, checkpoint and stop as the run alone would."""
        tc, tr = self.tc, self.trainer
        self.wall = wall
        row["wall_time_s"] = round(wall, 3)
        row["agent_steps_per_s"] = round((tr.frames - self.start_frames) * self.per_frame / wall, 1)
        self.log.row("progress.csv", row, tr.frames, prefix="train/")
        t1 = time.perf_counter()
        if tc.eval_every and tr.frames - self.last_eval >= tc.eval_every:
            entry = self.run_eval()
            self.last_eval = tr.frames
            orbit = entry["learned"].get("uav_on_orbit_fraction")
            target = tc.stop_at_on_orbit
            if target is not None and orbit is not None and orbit >= target:
                self.reached, self.time_to_target = True, wall
        if tc.checkpoint_every and tr.frames - self.last_ckpt >= tc.checkpoint_every:
            self.checkpoint()
            self.last_ckpt = tr.frames
        self.eval_time += time.perf_counter() - t1
        if self.reached or tr.frames >= tc.total_frames:
            self.finish()

    def finish(self) -> None:
        tc, tr, out = self.tc, self.trainer, self.out
        t1 = time.perf_counter()
        self.checkpoint()
        last = self.history[-1] if self.history else None
        final = last if last is not None and last["frames"] == tr.frames else self.run_eval()
        self.eval_time += time.perf_counter() - t1
        evaluation = {
            "seeds": list(tc.eval_seeds),
            "frames": tr.frames,
            "learned": final["learned"],
            "analytic": final["analytic"],
        }
        (out / "evaluation.json").write_text(json.dumps(evaluation, indent=2) + "\n")
        env_t = tr.env_timings
        wall = self.wall
        info = {
            "run_name": tc.run_name(),
            "algo": tc.algo,
            "groups": list(tc.groups),
            "frames": tr.frames,
            "agent_steps": tr.frames * self.per_frame,
            "start_frames": self.start_frames,
            "resumed_from": self.shared.get("resume"),
            "wall_time_s": round(wall, 3),
            "agent_steps_per_s": round(
                (tr.frames - self.start_frames) * self.per_frame / max(wall, 1e-9), 1
            ),
            "eval_time_s": round(self.eval_time, 3),
            "time_to_target_s": None
            if self.time_to_target is None
            else round(self.time_to_target, 3),
            "time_split_s": {
                "environment": round(env_t.get("simulate", 0.0), 3),
                "hooks": round(env_t.get("hooks", 0.0), 3),
                "rollout_inference": round(tr.timings["inference"], 3),
                "advantage": round(tr.timings["advantage"], 3),
                "update": round(tr.timings["update"], 3),
            },
            "batch_runs": tr.K,
            "torch_threads": tc.torch_threads,
            "numba_threads": tc.numba_threads,
            "command": self.training_info["command"],
            "evaluations": self.history,
        }
        (out / "train_info.json").write_text(json.dumps(info, indent=2) + "\n")
        self.log.close()
        self.info = info


def run_folders(tc: MarlConfig, out: str | Path) -> list[Path]:
    """The run folders of the batch: ``out`` for one run, ``out/seed{s}`` for each seed of
    several (each a run folder of its own: ``training.marl ship out/seed{s}``)."""
    out = Path(out)
    return [out] if tc.seeds == 1 else [out / f"seed{s}" for s in tc.run_seeds()]


def train(
    tc: MarlConfig,
    out: str | Path,
    resume: str | Path | None = None,
    command: str | None = None,
    prepared: Trainer | None = None,
) -> dict[str, Any]:
    """Run (or continue) a training; returns ``train_info`` (also saved as JSON in the run
    folder). With ``tc.seeds = K > 1`` the K runs train as one batch into
    :func:`run_folders` and the result is ``{"runs": [each run's train_info], "wall_time_s":
    the batch's training time}``. Nothing is written before the inputs are checked
    (:func:`prepare`; ``prepared``: its trainer, made beforehand)."""
    trainer = prepare(tc, resume) if prepared is None else prepared
    shared: dict[str, Any] = {"resume": None if resume is None else str(resume)}
    runs = [
        _Run(trainer, k, folder, command, shared) for k, folder in enumerate(run_folders(tc, out))
    ]
    wall = 0.0
    while any(r.active for r in runs):
        t0 = time.perf_counter()
        rows = trainer.iterate()
        wall += time.perf_counter() - t0
        for r in runs:
            if r.active:
                r.after_iteration(rows[r.k], wall)
    infos = [r.info for r in runs]
    if tc.seeds == 1:
        return infos[0]
    return {"runs": infos, "wall_time_s": round(wall, 3)}


def random_batch(trainer: Trainer, g: str) -> dict[str, Any]:
    """An update batch of group ``g`` of an iteration's size (``n_envs x rollout_steps x n``
    samples per run) filled with random data, in :meth:`Trainer.batch`'s layout (the update
    ceiling of ``benchmarks/training_throughput.py`` trains on it)."""
    import torch

    tc, lr = trainer.tc, trainer.learners[g]
    S = tc.n_envs * tc.rollout_steps * trainer.n_agents[g]
    Dc = lr.obs_dim + (lr.state_dim if lr.critic_net.central else 0)
    A, D = lr.act_dim, lr.obs_dim
    K = trainer.K
    packed = torch.cat(
        [
            torch.randn(K, S, Dc + A),
            torch.randn(K, S, 1) - 1.0,  # log-probabilities
            torch.randn(K, S, 2),  # advantages, value targets
            torch.ones(K, S, 1),  # weights
        ],
        -1,
    )
    cols = {"critic": (0, Dc), "actor": (Dc - D, Dc), "action": (Dc, Dc + A)}
    for i, key in enumerate(("logp", "advantage", "value_target", "weight")):
        cols[key] = (Dc + A + i, Dc + A + i + 1)
    return {"packed": packed, "cols": cols}


# ---------------------------------------------------------------------- command line
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m training.marl", description=__doc__.split("\n")[0])
    p.add_argument("--algo", choices=ALGOS)
    p.add_argument("--groups", help="uav, ugv or uav,ugv: the learning groups")
    p.add_argument("--config", help="MarlConfig JSON (training/configs/*mappo*.json)")
    p.add_argument("--out", help="run folder (default runs/{groups}_{algo}_seed{seed})")
    p.add_argument("--seed", type=int)
    p.add_argument(
        "--seeds",
        type=int,
        help="K runs (seeds seed .. seed+K-1) in one process as one batch, into OUT/seed{s}",
    )
    p.add_argument("--total-frames", type=int)
    p.add_argument("--resume", help="checkpoint to continue from (DIR/checkpoints/last.pt)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    return p.parse_args(argv)


def resolve_config(args: argparse.Namespace) -> MarlConfig:
    base = run_fields(args.config, args.resume)
    if args.groups:
        base["groups"] = [g.strip() for g in args.groups.split(",") if g.strip()]
    for key, value in (
        ("algo", args.algo),
        ("seed", args.seed),
        ("seeds", args.seeds),
        ("total_frames", args.total_frames),
    ):
        if value is not None:
            base[key] = value
    apply_set(base, args.set)
    return MarlConfig.from_dict(base)


def check_out(out: Path, resume: str | Path | None) -> None:
    """``--out`` can receive a run: a folder (or nothing yet) that does not already hold a run,
    unless the run continues (``--resume``; the rows are appended to its CSV files)."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r}: exists and is not a folder")
    if resume is None and (out / "config.json").exists():
        raise ValueError(
            f"--out {str(out)!r}: already holds a run (config.json); choose another folder, or "
            f"continue it with --resume {out / 'checkpoints' / 'last.pt'}"
        )


def figure(value: Any) -> str:
    """A printed figure: a float to 4 significant digits (in full from 10^4 on: 12346, not
    1.235e+04), an int as it is, n/a for None."""
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.0f}" if 1e4 <= abs(value) < 1e15 else f"{value:.4g}"
    return str(value)


def main(argv: list[str] | None = None) -> int:
    rest = sys.argv[1:] if argv is None else list(argv)
    if rest[:1] == ["ship"]:  # python -m training.marl ship RUN --group G --name NAME
        return ship_main(rest[1:])
    args = parse_args(argv)
    try:  # every input checked before the run folder is made
        tc = resolve_config(args)
        if args.out is not None and not args.out.strip():
            raise ValueError(f"--out {args.out!r}: the run folder to write")
        out = Path("runs") / tc.run_name() if args.out is None else Path(args.out)
        for folder in run_folders(tc, out):
            check_out(folder, args.resume)
        trainer = prepare(tc, args.resume)
    except (ValueError, MemoryError) as exc:
        print(f"python -m training.marl: error: {exc}", file=sys.stderr)
        return 2
    command = " ".join(["python", "-m", "training.marl", *rest])
    result = train(tc, out, args.resume, command=command, prepared=trainer)
    infos = [result] if tc.seeds == 1 else result["runs"]
    for info, folder in zip(infos, run_folders(tc, out), strict=True):
        ev = json.loads((folder / "evaluation.json").read_text())
        print(
            f"{info['run_name']}: {info['agent_steps']} agent-steps in "
            f"{figure(info['wall_time_s'])} s ({figure(info['agent_steps_per_s'])} /s); "
            f"policies in {folder}/policy_*"
        )
        for key, value in ev["learned"].items():
            print(f"  {key}: learned {figure(value)} / analytic {figure(ev['analytic'][key])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = [
    "RESIDUAL_SCALE",
    "GroupLearner",
    "MarlConfig",
    "Trainer",
    "evaluate",
    "load_checkpoint",
    "mean_metrics",
    "prepare",
    "random_batch",
    "run_folders",
    "set_threads",
    "ship",
    "train",
]
