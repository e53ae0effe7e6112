"""The batched RLlib env runner (:class:`ReconEnvRunner`): RLlib's ``MultiAgentEnvRunner``
stepping one :class:`recon_env.envs.rllib.ReconVectorEnv` (one ``BatchedTeam`` of B
environments) with arrays, what ``training.rllib_train`` trains on (docs/ray.md).

It runs one forward pass per group and step for all B x n agents and hands the learner one
``SingleAgentEpisode`` per agent and episode chunk. The per-agent dicts of RLlib's own
``MultiAgentEnvRunner`` (a ``MultiAgentEpisode`` step per environment) cost more than the
simulation itself (docs/ray.md); here nothing per agent runs per step. What it keeps of the
base class: the module, the weights and state syncing, the episode metrics
(``_log_episode_metrics``) and ``get_metrics``. Requires the optional extra ``rllib``.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any

import numpy as np
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
from ray.rllib.utils.metrics import (
    NUM_AGENT_STEPS_SAMPLED,
    NUM_AGENT_STEPS_SAMPLED_LIFETIME,
    NUM_ENV_STEPS_SAMPLED,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_EPISODES,
    NUM_EPISODES_LIFETIME,
    NUM_MODULE_STEPS_SAMPLED,
    NUM_MODULE_STEPS_SAMPLED_LIFETIME,
)

from recon_env.envs.rllib import ReconVectorEnv
from recon_env.envs.rllib_config import batched_env_config
from recon_env.task.team import ACTION_DIM


class ReconEnvRunner(MultiAgentEnvRunner):
    """An RLlib env runner on :class:`recon_env.envs.rllib.ReconVectorEnv`:
    ``num_envs_per_env_runner`` environments of one batched team, stepped with arrays.

    Use it with ``config.env_runners(env_runner_cls=ReconEnvRunner)`` and
    ``config.environment(env_config=...)`` holding
    :data:`recon_env.envs.rllib_config.BATCHED_KEYS` (the env name is not used). Each
    :meth:`sample` runs ``rollout_fragment_length`` steps of every environment,
    one forward pass per group and step for all its agents (the group's module of the
    MultiRLModule, RLlib's exploration distribution), and returns one
    ``SingleAgentEpisode`` per agent and episode chunk (``agent_id``, ``module_id`` = its
    group), with the action log-probabilities and distribution inputs the PPO loss reads.
    The env-to-module and module-to-env connector pipelines are not run (observations are
    normalized by the env, actions clipped there). Metrics: RLlib's sampled env, agent and
    module steps, and per ended episode its length and returns (of the raw rewards, before
    ``reward_scale``), summed over agents and per module.

    With ``num_threads`` in env_config the runner sets the simulator's kernel threads
    (:func:`recon_env.sim.threads.set_num_threads`, which also sets ``RECON_ENV_NUM_THREADS``)
    before it builds its environments, wherever Ray starts it.

    Every batch gets an id, ``<runner uid>:<batch number>``, the prefix of its episodes'
    ids (:func:`batch_id_of`); with ``ledger`` set in env_config each runner appends a line
    per batch to ``ledger/runner-<uid>.jsonl`` before handing it out.
    """

    def make_env(self) -> None:
        import uuid

        from recon_env.sim import threads

        if self.env is not None:
            self.env.close()
        n_threads = batched_env_config(self.config.env_config)["num_threads"]
        if n_threads is not None:  # this runner's kernel threads (and its subprocesses')
            threads.set_num_threads(min(n_threads, threads.numba.config.NUMBA_NUM_THREADS))
        self.env = ReconVectorEnv(
            self.config.env_config,
            num_envs=self.config.num_envs_per_env_runner,
            worker_index=self.worker_index or 0,
        )
        self.num_envs = self.env.num_envs
        self._needs_initial_reset = True
        self._uid = f"w{self.worker_index or 0}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self._batches = 0

    def sample(
        self,
        *,
        num_timesteps: int | None = None,
        num_episodes: int | None = None,
        explore: bool | None = None,
        random_actions: bool = False,
        force_reset: bool = False,
    ) -> list[Any]:
        if num_episodes is not None:
            raise NotImplementedError(
                "ReconEnvRunner samples fixed-length chunks of all its environments "
                "(num_timesteps or rollout_fragment_length), not whole episodes"
            )
        env = self.env
        B, groups = env.num_envs, env.learners
        T = (
            -(-int(num_timesteps) // B)
            if num_timesteps is not None
            else self.config.get_rollout_fragment_length(self.worker_index or 0)
        )
        explore = self.config.explore if explore is None else explore
        if force_reset or self._needs_initial_reset:
            self._reset_episodes()
        n = {g: len(env.names[g]) for g in groups}
        shapes = {  # key -> group -> the per-agent shape of a step's entry
            "obs": {g: env.group_observation_spaces[g].shape for g in groups},
            "act": {g: (ACTION_DIM[g],) for g in groups},
            "logp": dict.fromkeys(groups, ()),
            "dist": {g: (2 * ACTION_DIM[g],) for g in groups},
            "rew": dict.fromkeys(groups, ()),
        }
        if env.episodes.faults:  # the agents acting in each step and those still up after it
            shapes["acting"] = shapes["alive"] = dict.fromkeys(groups, ())
        buf = {
            key: {
                g: np.empty((T + (key == "obs"), B, n[g], *shape[g]),
                            bool if key in ("acting", "alive") else np.float32)
                for g in groups
            }
            for key, shape in shapes.items()
        }  # fmt: skip
        ends: list[tuple[int, int, bool, dict[str, np.ndarray]]] = []
        obs, t_start = env._obs, self._episode_t.copy()
        for t in range(T):
            actions = {}
            for g in groups:
                buf["obs"][g][t] = obs[g]
                a, lp, inputs = self._forward(g, obs[g], explore, random_actions)
                buf["act"][g][t], buf["logp"][g][t], buf["dist"][g][t] = a, lp, inputs
                actions[g] = a
            res = env.step_arrays(actions)
            for g in groups:
                buf["rew"][g][t] = res["reward"][g]
                self._returns[g] += res["raw_reward"][g]
                for key in ("acting", "alive") if "acting" in buf else ():
                    buf[key][g][t] = res[key][g]
            self._episode_t += 1
            for b in np.flatnonzero(res["terminated"] | res["truncated"]).tolist():
                final = {g: res["final_obs"][g][b].copy() for g in groups}
                ends.append((t, b, bool(res["terminated"][b]), final))
                self._log_ended_episode(b)
            obs = res["obs"]
        for g in groups:
            buf["obs"][g][T] = obs[g]
        episodes = self._episodes(buf, ends, t_start)
        self._count(T, B, n, buf.get("acting"))
        return episodes

    # ------------------------------------------------------------------ helpers
    def _forward(
        self, g: str, x: np.ndarray, explore: bool, random_actions: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Group ``g``'s actions (B, n, dim), their log-probabilities (B, n) and the
        distribution inputs (B, n, 2 dim) from its observations ``x`` (B, n, D): one forward
        pass of its module for all B x n agents (exploring: a sample of RLlib's exploration
        distribution, or uniform in [-1, 1] with ``random_actions``; else the Gaussian's
        mean, log-probability 0)."""
        import torch

        B, n, dim = x.shape[0], x.shape[1], ACTION_DIM[g]
        module = self.module[g]
        batch = {"obs": torch.from_numpy(x.reshape(B * n, -1))}
        with torch.no_grad():
            if explore:
                inputs = module.forward_exploration(batch)["action_dist_inputs"]
                dist = module.get_exploration_action_dist_cls().from_logits(inputs)
                if random_actions:
                    a = torch.empty_like(inputs[:, :dim]).uniform_(-1, 1)
                else:
                    a = dist.sample()
                lp = dist.logp(a)
            else:
                inputs = module.forward_inference(batch)["action_dist_inputs"]
                a = inputs[:, :dim]  # the Gaussian's mean
                lp = torch.zeros(a.shape[0])
        return (
            a.numpy().reshape(B, n, dim),
            lp.numpy().reshape(B, n),
            inputs.numpy().reshape(B, n, -1),
        )

    def _reset_episodes(self) -> None:
        env = self.env
        env.reset_arrays()
        B = env.num_envs
        self._returns = {g: np.zeros((B, len(env.names[g]))) for g in env.learners}
        self._episode_t = np.zeros(B, dtype=np.int64)
        self._episode_start = [time.perf_counter()] * B
        self._needs_initial_reset = False

    def _episodes(self, buf: dict, ends: list, t_start: np.ndarray) -> list[Any]:
        """One SingleAgentEpisode per agent and episode chunk of the buffers ``buf`` (key ->
        group -> (T, B, n, ...); ``obs`` has T + 1 steps). An agent's chunk ends with its
        environment's episode or, with faults (``buf["acting"]``, ``buf["alive"]``), at the
        step its vehicle went down (terminated); it restarts with the next episode."""
        from ray.rllib.core.columns import Columns
        from ray.rllib.env.single_agent_episode import SingleAgentEpisode

        env, batch = self.env, f"{self._uid}:{self._batches}"
        T, B = buf["rew"][env.learners[0]].shape[:2]
        env_end: dict[tuple[int, int], tuple[bool, dict[str, np.ndarray]]] = {}
        done = np.zeros((T, B), dtype=bool)
        for t, b, term, final in ends:
            env_end[(t, b)] = term, final
            done[t, b] = True
        every = np.ones(T, dtype=bool)
        out = []
        for g in env.learners:
            space_o, space_a = env.group_observation_spaces[g], env.group_action_spaces[g]
            obs, act, rew = buf["obs"][g], buf["act"][g], buf["rew"][g]
            for b in range(B):
                for i, aid in enumerate(env.names[g]):
                    acts = buf["acting"][g][:, b, i] if "acting" in buf else every
                    up = buf["alive"][g][:, b, i] if "alive" in buf else every
                    stop = acts & (done[:, b] | ~up)  # the agent's chunk ends at these steps
                    first = acts & np.concatenate(([True], stop[:-1] | ~acts[:-1]))
                    stops = np.flatnonzero(stop).tolist()
                    for k, start in enumerate(np.flatnonzero(first).tolist()):
                        while stops and stops[0] < start:
                            stops.pop(0)
                        ended = bool(stops)
                        end = stops[0] + 1 if ended else T
                        term, last = False, obs[end, b, i]
                        if ended:
                            env_term, final = env_end.get((end - 1, b), (False, None))
                            term = env_term or not up[end - 1]
                            last = final[g][i] if final is not None else last
                        sl = slice(start, end)
                        out.append(
                            SingleAgentEpisode(
                                id_=f"{batch}:{b}:{k}:{aid}",
                                observations=np.concatenate([obs[sl, b, i], last[None]]),
                                observation_space=space_o,
                                infos=[{} for _ in range(end - start + 1)],
                                actions=act[sl, b, i],
                                action_space=space_a,
                                rewards=rew[sl, b, i],
                                extra_model_outputs={
                                    Columns.ACTION_LOGP: buf["logp"][g][sl, b, i],
                                    Columns.ACTION_DIST_INPUTS: buf["dist"][g][sl, b, i],
                                },
                                terminated=ended and term,
                                truncated=ended and not term,
                                t_started=int(t_start[b]) if start == 0 else 0,
                                len_lookback_buffer=0,
                                agent_id=aid,
                                module_id=g,
                            )
                        )
        return out

    def _log_ended_episode(self, b: int) -> None:
        env = self.env
        agents = {
            a: float(self._returns[g][b, i])
            for g in env.learners
            for i, a in enumerate(env.names[g])
        }
        modules = {g: float(self._returns[g][b].sum()) for g in env.learners}
        length = int(self._episode_t[b])
        now = time.perf_counter()
        self._log_episode_metrics(
            length,
            sum(modules.values()),
            now - self._episode_start[b],
            agents,
            modules,
            dict.fromkeys(agents, length),
        )
        self.metrics.log_value(NUM_EPISODES, 1, reduce="sum")
        self.metrics.log_value(NUM_EPISODES_LIFETIME, 1, reduce="lifetime_sum")
        for g in env.learners:
            self._returns[g][b] = 0.0
        self._episode_t[b] = 0
        self._episode_start[b] = now

    def _count(self, T: int, B: int, n: dict[str, int], acting: Any = None) -> None:
        """RLlib's sampled-step metrics (agent steps: the steps each agent acted in,
        ``acting`` {group: (T, B, n)} with faults), this batch's id and the ledger line."""
        m, steps = self.metrics, T * B
        m.log_value(NUM_ENV_STEPS_SAMPLED, steps, reduce="sum")
        m.log_value(
            NUM_ENV_STEPS_SAMPLED_LIFETIME, steps, reduce="lifetime_sum", with_throughput=True
        )
        self.num_env_steps_sampled_lifetime += steps
        for g in n:
            per_agent = [steps] * n[g] if acting is None else acting[g].sum(axis=(0, 1)).tolist()
            for aid, k in zip(self.env.names[g], per_agent, strict=True):
                m.log_value((NUM_AGENT_STEPS_SAMPLED, aid), k, reduce="sum")
                m.log_value((NUM_AGENT_STEPS_SAMPLED_LIFETIME, aid), k, reduce="lifetime_sum")
            m.log_value((NUM_MODULE_STEPS_SAMPLED, g), sum(per_agent), reduce="sum")
            m.log_value(
                (NUM_MODULE_STEPS_SAMPLED_LIFETIME, g), sum(per_agent), reduce="lifetime_sum"
            )
        ledger = self.env.spec_["ledger"]
        if ledger:
            line = {"batch": f"{self._uid}:{self._batches}", "pid": os.getpid(), "env_steps": steps}
            path = os.path.join(str(ledger), f"runner-{self._uid}.jsonl")
            with open(path, "a") as f:
                f.write(json.dumps(line) + "\n")
        self._batches += 1


def batch_id_of(episode: Any) -> str:
    """The id of the batch an episode of :class:`ReconEnvRunner` came in:
    ``<runner uid>:<batch number>``."""
    return ":".join(str(episode.id_).split(":")[:2])


__all__ = ["ReconEnvRunner", "batch_id_of"]
