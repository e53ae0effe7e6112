"""Multi-agent PPO (IPPO and MAPPO) for the UAV and UGV groups on the native batched TorchRL env.

    python -m training.marl --algo mappo --groups uav \
        --config training/configs/uav_mappo_fast.json --out runs/uav_mappo \
        [--resume runs/uav_mappo/checkpoints/last.pt] [--set field=value ...]
    python -m training.marl ship RUN --group ugv --name NAME [--command "..."] [--root DIR]

(the second copies a run's policy to ``baselines/pretrained/NAME/`` with its evaluation, see
:func:`ship`.)

One file in the spirit of cleanrl and TorchRL's multi-agent PPO tutorial. Precedence:
:class:`MarlConfig` defaults < ``--config`` JSON < the flags. ``--out`` receives
``config.json``, ``versions.json``, ``progress.csv`` (one row per iteration), ``tb/``
(TensorBoard), ``evaluations.csv`` (every evaluation, learned and analytic),
``checkpoints/last.pt`` (resume with ``--resume``), ``policy_{group}/`` (each group's actor in
the project's policy format, :func:`recon_env.policy_file.save_policy`: it loads with
``load_policy`` as a ``predict(obs)`` policy, e.g. ``recon-env benchmark --policies
PATH/policy_uav``), ``evaluation.json`` and ``train_info.json``. Every input (the
configuration, the checkpoint, the memory a run needs) is checked before ``--out`` is created;
a bad one is one line on stderr and exit status 2. ``--out`` must not hold a run already
(continue it with ``--resume``).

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
import json
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.body_frame import OBS_TRANSFORMS, input_observation, transformed_obs_dim
from recon_env.policy_file import reference_action, residual_action
from recon_env.versions import versions as _versions
from training.config import apply_set, run_fields
from training.marl_config import ALGOS, RESIDUAL_SCALE, RESUMABLE, MarlConfig, set_threads
from training.marl_nets import GroupLearner
from training.marl_ship import ship, ship_main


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
        #: the batch's graph draw (conditions with several graphs: +1 at each rebuild)
        self._seed_offset, self.round = seed_offset, 0
        self._redraws_graph = tc.redraws_graph()
        # A residual UAV policy on a transformed observation: the env gives the transform's
        # input rows (the default layout first, recon_env.body_frame), the reference reads
        # them and the policy sees OBS_TRANSFORMS[observation] of them, as its file acts.
        self._transform = "uav" in tc.residual and tc.observation != "default"
        hook = input_observation(tc.observation) if self._transform else tc.observation

        def make_env(rnd: int) -> ReconTorchRLEnv:
            seed = tc.seed * 100_003 + seed_offset * tc.n_envs
            if tc.conditions is not None:  # a new batch per graph draw: seeds from its round
                seed = int(np.random.SeedSequence(seed, spawn_key=(rnd,)).generate_state(1)[0])
            return ReconTorchRLEnv(
                n_envs=tc.n_envs,
                learners=tc.groups,
                config=tc.batch_config(seed_offset, rnd),
                seed=seed,
                observation_fn=hook,
                reward_fn=tc.reward_fn(),
                terminate_on_collision=tc.terminate_on_collision,
                conditions=tc.env_conditions(seed_offset, rnd),
            )

        self._make_env = make_env
        self.env = make_env(0)
        self.env.timings = {}
        spec = self.env.full_observation_spec
        state_dim = spec["state"].shape[-1]
        obs_dim = {g: spec[g, "observation"].shape[-1] for g in tc.groups}
        if self._transform:
            obs_dim["uav"] = transformed_obs_dim(tc.observation, "uav", self.env.config)
        self.learners = {
            g: GroupLearner(
                g,
                tc,
                obs_dim[g],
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
        self._mask = {
            g: np.ones((tc.n_envs, len(self.env.group_map[g])), dtype=bool) for g in tc.groups
        }

    def features(self, g: str, obs: np.ndarray) -> np.ndarray:
        """What group ``g``'s policy sees of the env's rows (the transform of a residual UAV
        policy, else the rows themselves)."""
        if g != "uav" or not self._transform:
            return obs
        return OBS_TRANSFORMS[self.tc.observation](g, obs, self.env.config).astype(np.float32)

    def rollout_bytes(self) -> int:
        """About the bytes of an iteration's arrays: the rollout buffers of :meth:`collect`
        and, about as much again, their tensors in :meth:`batch` (with MAPPO the global state
        repeated per agent)."""
        T, B = self.tc.rollout_steps, self.tc.n_envs
        state_dim = self._state.shape[-1]
        total = 2 * T * B * state_dim * 4
        for g, lr in self.learners.items():
            n = len(self.env.group_map[g])
            per_sample = 3 * lr.obs_dim * 4 + lr.act_dim * 4 + 8 + 2
            total += 2 * T * B * n * per_sample
            if lr.critic_net.central:
                total += T * B * n * state_dim * 4
        return int(total)

    def _redraw(self, old: Any) -> Any:
        """The environment of the next graph draw (same spaces, same timings)."""
        env = self._make_env(self.round)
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
        env.timings = old.timings
        return env

    # -------------------------------------------------------------- collection
    def collect(self) -> dict[str, Any]:
        """``rollout_steps`` steps of every environment; returns the raw arrays per group."""
        import torch

        tc, env, T, B = self.tc, self.env, self.tc.rollout_steps, self.tc.n_envs
        buf: dict[str, dict[str, np.ndarray]] = {}
        for g, lr in self.learners.items():
            n = len(env.group_map[g])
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
        feat = {g: self.features(g, self._obs[g]) for g in self.learners}
        norm_obs = {g: lr.normalize(feat[g]) for g, lr in self.learners.items()}
        ret_sum, ret_n = 0.0, 0
        for t in range(T):
            cfg = env.config  # this batch's (a new graph draw rebuilds it)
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
                    buf[g]["raw_obs"][t] = feat[g]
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
                buf[g]["next_obs"][t] = lr.normalize(self.features(g, out["observation"][g]))
            self.timings["inference"] += time.perf_counter() - t1
            if self._redraws_graph and done.all():  # the next draw of the batch's graph
                self.round += 1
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
            feat = {g: self.features(g, self._obs[g]) for g in self.learners}
            norm_obs = {g: lr.normalize(feat[g]) for g, lr in self.learners.items()}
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
            net = {"layers": lr.layers()} if lr.set_net is None else lr.policy_net.net.export()
            paths[g] = save_policy(
                out / f"policy_{g}",
                group=g,
                **net,
                activation=self.tc.activation,
                output="clip",
                observation=self.tc.observation if g == "uav" or lr.set_net else "default",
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
    """:func:`recon_env.versions.versions` with the trainer's own dependencies."""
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
    :func:`recon_env.memory.check_memory`) and an iteration's arrays
    (:meth:`Trainer.rollout_bytes`). ValueError or MemoryError, naming the field."""
    from recon_env.memory import require_memory

    state = None if resume is None else load_checkpoint(resume, tc)
    offset = 0 if state is None else int(state["iteration"])
    trainer = Trainer(tc, seed_offset=offset)
    need = trainer.rollout_bytes()
    require_memory(
        need,
        f"MarlConfig: an iteration of n_envs = {tc.n_envs} x rollout_steps = "
        f"{tc.rollout_steps} needs about {need / 2**30:.3g} GiB",
        "fewer environments or steps",
    )
    if state is not None:
        try:
            trainer.load_state_dict(state)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"--resume {str(resume)!r}: cannot be restored: {exc}") from None
    return trainer


def train(
    tc: MarlConfig,
    out: str | Path,
    resume: str | Path | None = None,
    command: str | None = None,
    prepared: Trainer | None = None,
) -> dict[str, Any]:
    """Run (or continue) a training; returns ``train_info`` (also saved as JSON). Nothing is
    written before the inputs are checked (:func:`prepare`; ``prepared``: its trainer, made
    beforehand)."""
    import torch

    out = Path(out)
    trainer = prepare(tc, resume) if prepared is None else prepared
    out.mkdir(parents=True, exist_ok=True)
    ckpt_dir = out / "checkpoints"
    start_frames = trainer.frames
    (out / "config.json").write_text(tc.to_text())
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
    S = tc.n_envs * tc.rollout_steps * len(trainer.env.group_map[g])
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


# ---------------------------------------------------------------------- command line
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
    base = run_fields(args.config, args.resume)
    if args.groups:
        base["groups"] = [g.strip() for g in args.groups.split(",") if g.strip()]
    for key, value in (
        ("algo", args.algo),
        ("seed", args.seed),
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
        check_out(out, args.resume)
        trainer = prepare(tc, args.resume)
    except (ValueError, MemoryError) as exc:
        print(f"python -m training.marl: error: {exc}", file=sys.stderr)
        return 2
    command = " ".join(["python", "-m", "training.marl", *rest])
    info = train(tc, out, args.resume, command=command, prepared=trainer)
    ev = json.loads((out / "evaluation.json").read_text())
    print(
        f"{info['run_name']}: {info['agent_steps']} agent-steps in "
        f"{figure(info['wall_time_s'])} s ({figure(info['agent_steps_per_s'])} /s); "
        f"policies in {out}/policy_*"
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
    "set_threads",
    "ship",
    "train",
]
