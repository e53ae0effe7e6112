"""Closed-loop episodes recorded as :class:`Rollout` s: :func:`run_policies`, the package's one
episode loop (policies for some groups, the reference controllers for the others), and
:func:`simulate` / :func:`simulate_batch`, both groups on their reference controllers."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from recon_env.sim.config import ReconConfig
from recon_env.sim.core import InitialStates, ReconCore
from recon_env.task.policy import policy_actions  # the shapes of actions a policy may return
from recon_env.task.seeding import resolve_seed


@dataclass(frozen=True)
class Rollout:
    """One closed-loop episode, k = 0..K (SI units).

    ugv_pos, ugv_vel, ugv_centroid_est: (K+1, N, 2) r_i(k) [m], u_i(k) [m/s], c_i(k) [m].
    uav_pos: (K+1, M, 2) [m]; uav_heading: (K+1, M) [rad], wrapped to [-pi, pi).
    uav_omega: (K, M) the rate applied over [k, k+1] [rad/s].
    uav_avoiding: (K, M) bool, A_m non-empty at step k (M14).
    uav_centroid_est: (K, M, 2) each UAV's c_hat(k) of M9 [m].
    adjacency: (N, N) bool, the UGV graph used (it is drawn at reset for ``knearest``).
    ugv_alive, uav_alive: (K+1, N), (K+1, M) bool, False once a UGV has failed or a UAV is
        lost (docs/faults.md; always True without faults).
    config, seed: what produced it (seed is the integer the generator was built from).
    """

    ugv_pos: np.ndarray
    ugv_vel: np.ndarray
    ugv_centroid_est: np.ndarray
    uav_pos: np.ndarray
    uav_heading: np.ndarray
    uav_omega: np.ndarray
    uav_avoiding: np.ndarray
    uav_centroid_est: np.ndarray
    adjacency: np.ndarray
    ugv_alive: np.ndarray
    uav_alive: np.ndarray
    config: ReconConfig
    seed: int | None

    @property
    def steps(self) -> int:
        return self.uav_omega.shape[0]


class RolloutRecorder:
    """Records the states of a batch of B environments into :class:`Rollout` arrays.

    ``state(k, core)`` stores the state at k (k = 0..K), ``step(k, world)`` what happened at
    step k (k = 0..K-1): the centroid estimate, the avoidance flags and the applied rates.
    """

    def __init__(self, core: ReconCore, steps: int) -> None:
        K, B, N, M = steps, core.B, core.N, core.M
        self.K, self.core = K, core
        self.ugv_pos = np.empty((K + 1, B, N, 2))
        self.ugv_vel = np.empty((K + 1, B, N, 2))
        self.ugv_cen = np.empty((K + 1, B, N, 2))
        self.uav_pos = np.empty((K + 1, B, M, 2))
        self.uav_heading = np.empty((K + 1, B, M))
        self.ugv_alive = np.empty((K + 1, B, N), dtype=bool)
        self.uav_alive = np.empty((K + 1, B, M), dtype=bool)
        self.uav_omega = np.empty((K, B, M))
        self.uav_avoiding = np.empty((K, B, M), dtype=bool)
        self.uav_chat = np.empty((K, B, 2))

    def state(self, k: int) -> None:
        c = self.core
        self.ugv_pos[k], self.ugv_vel[k], self.ugv_cen[k] = c.ugv_pos, c.ugv_vel, c.ugv_cen
        self.uav_pos[k], self.uav_heading[k] = c.uav_pos, c.uav_heading
        self.ugv_alive[k], self.uav_alive[k] = c.ugv_alive, c.uav_alive

    def before_step(self, k: int, avoiding: np.ndarray) -> None:
        self.uav_chat[k] = self.core.chat
        self.uav_avoiding[k] = avoiding

    def after_step(self, k: int, omega: np.ndarray) -> None:
        self.uav_omega[k] = omega

    def rollouts(self, config: ReconConfig, seeds: Sequence[int]) -> list[Rollout]:
        K, M = self.K, self.core.M
        return [
            Rollout(
                ugv_pos=self.ugv_pos[:, b].copy(),
                ugv_vel=self.ugv_vel[:, b].copy(),
                ugv_centroid_est=self.ugv_cen[:, b].copy(),
                uav_pos=self.uav_pos[:, b].copy(),
                uav_heading=self.uav_heading[:, b].copy(),
                uav_omega=self.uav_omega[:, b].copy(),
                uav_avoiding=self.uav_avoiding[:, b].copy(),
                uav_centroid_est=np.broadcast_to(self.uav_chat[:, b, None, :], (K, M, 2)).copy(),
                adjacency=self.core.adjacency[b].copy(),
                ugv_alive=self.ugv_alive[:, b].copy(),
                uav_alive=self.uav_alive[:, b].copy(),
                config=config,
                seed=seed,
            )
            for b, seed in enumerate(seeds)
        ]


def run_policies(
    config: ReconConfig | None = None,
    *,
    seeds: Sequence[int | None],
    policies: Mapping[str, Any] | None = None,
    steps: int | None = None,
    initial_states: InitialStates = None,
    progress: bool | Callable[[int], None] = False,
    reward_fn: Any = None,
    observation_fn: Any = None,
) -> tuple[list[Rollout], dict[str, np.ndarray]]:
    """Episodes of ``len(seeds)`` environments stepped together (B = len(seeds)): the one
    episode loop of the package (simulate, the benchmark, the SB3 and RLlib evaluations).

    policies: group -> policy for the groups flown by a policy; the other groups fly on their
        reference controllers (the autopilots, from the float64 on-board observations). A
        policy has SB3's ``predict(obs, deterministic=True) -> (actions, state)``. It is
        called once per step with the (B * n, D) observations of its group as every API
        returns them (:meth:`recon_env.task.team.BatchedTeam.api_observations`: the default
        on-board observation clipped into the group's Box, float32), and returns (B * n, dim)
        actions (or a shape :func:`policy_actions` accepts) in [-1, 1], or in physical units
        [m/s^2, rad/s] if it has ``normalize_actions = False`` (both policies must agree).
        A group without agents is not asked.
    progress: True for a progress bar, or a callable called with k after step k (k = 1..K).
    reward_fn: when given, the episode return of every agent under it is accumulated, for
        the policies' groups (0 where the reward leaves a group out, as the APIs pay it) and
        for the groups on their reference controllers that the reward pays.
    observation_fn: the observation hook the policies act from (default: the default
        on-board observation), e.g. ``"uav_delay"`` for a policy that sees the commands in
        flight (:mod:`recon_env.task.body_frame`).
    Returns the rollouts and the returns {group: (B, n) summed over the K steps} (empty
    without ``reward_fn``).
    Environment b is seeded with ``numpy.random.default_rng(seeds[b])``, so the result for a
    seed does not depend on which batch it ran in.
    """
    from recon_env.task.team import ACTION_DIM, BatchedTeam

    cfg = config if config is not None else ReconConfig.paper()
    if not isinstance(cfg, ReconConfig):
        raise TypeError(f"config must be a ReconConfig, got {type(cfg).__name__}")
    K = cfg.episode_steps if steps is None else int(steps)
    if K < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    seeds = [resolve_seed(s) for s in seeds]
    if not seeds:
        raise ValueError("at least one seed is needed")
    policies = dict(policies or {})
    normalized = {g: bool(getattr(p, "normalize_actions", True)) for g, p in policies.items()}
    if len(set(normalized.values())) > 1:
        raise ValueError("the policies of both groups must agree on normalize_actions")
    team = BatchedTeam(
        cfg,
        len(seeds),
        learners=tuple(policies),
        reward_fn=reward_fn,
        observation_fn=observation_fn,
        normalize_actions=next(iter(normalized.values()), True),
        observation_dtype=np.float32,
    )
    team.reset([np.random.default_rng(s) for s in seeds], initial_states)
    B = team.B
    rec = RolloutRecorder(team.core, K)
    returns: dict[str, np.ndarray] = {}
    # groups flown by their reference controllers whose rewards the reward hook may pay
    others = [g for g in team.names if g not in team.learners]

    bar = None
    if progress is True:
        from tqdm.auto import tqdm

        bar = tqdm(total=K, desc="simulate", unit="step", leave=False)
    for k in range(K + 1):
        rec.state(k)
        if k == K:
            break
        rec.before_step(k, team.world.uav_avoiding)
        actions = {}
        if policies:
            obs = team.api_observations()  # float32, clipped into the group's Box
            for g, policy in policies.items():
                n, dim = len(team.names[g]), ACTION_DIM[g]
                if n == 0:
                    actions[g] = np.zeros((B, 0, dim))
                    continue
                act, _ = policy.predict(obs[g].reshape(B * n, -1), deterministic=True)
                actions[g] = policy_actions(act, B * n, dim, g).reshape(B, n, dim)
        team.step(actions)
        rec.after_step(k, team.world.uav_omega)
        if reward_fn is not None:
            paid = team.rewards()
            if others:
                paid.update(_reference_rewards(team, others))
            for g, r in paid.items():
                returns[g] = returns[g] + r if g in returns else np.array(r, dtype=np.float64)
        if bar is not None:
            bar.update(1)
        elif callable(progress):
            progress(k + 1)
    if bar is not None:
        bar.close()
    return rec.rollouts(cfg, seeds), returns


def _reference_rewards(team: Any, groups: Sequence[str]) -> dict[str, np.ndarray]:
    """The reward hook's (B, n) rewards of the ``groups`` it pays that fly on their reference
    controllers (the team's :meth:`~recon_env.task.team.BatchedTeam.rewards` covers its
    learners)."""
    out = team.reward_fn(team.world)
    paid = {}
    for g in groups:
        if g not in out:
            continue
        arr = np.asarray(out[g], dtype=np.float64)
        if arr.shape != (team.B, len(team.names[g])):
            raise ValueError(
                f"reward_fn returned shape {arr.shape} for {g}, not {(team.B, len(team.names[g]))}"
            )
        if not np.isfinite(arr).all():
            b, i = np.argwhere(~np.isfinite(arr))[0]
            raise FloatingPointError(
                f"reward_fn returned {arr[b, i]} for agent {team.names[g][i]!r}"
            )
        paid[g] = arr
    return paid


def simulate_batch(
    config: ReconConfig | None = None,
    *,
    seeds: Sequence[int | None],
    steps: int | None = None,
    initial_states: InitialStates = None,
    progress: bool | Callable[[int], None] = False,
) -> list[Rollout]:
    """Run ``len(seeds)`` reference-controller episodes together (B = len(seeds)).

    Both groups fly on the reference controllers, acting from the on-board observations as
    the environments' autopilots do (:func:`run_policies` with no policies).
    """
    if len(seeds) < 1:
        raise ValueError("simulate_batch needs at least one seed")
    return run_policies(
        config, seeds=seeds, steps=steps, initial_states=initial_states, progress=progress
    )[0]


def simulate(
    config: ReconConfig | None = None,
    *,
    steps: int | None = None,
    seed: int | None = None,
    initial_state: Mapping[str, object] | None = None,
    progress: bool | Callable[[int], None] = False,
) -> Rollout:
    """Run one closed-loop episode of both groups on their reference controllers.

    config: the model (default: the paper preset). steps: K (default ``config.episode_steps``).
    seed: seeds ``numpy.random.default_rng``; None draws fresh entropy (recorded in
    ``Rollout.seed``). initial_state: dict with ``ugv_pos`` (N, 2), ``ugv_vel`` (N, 2),
    ``uav_pos`` (M, 2), ``uav_heading`` (M,) replacing the random draw.
    """
    states = None if initial_state is None else [initial_state]
    return simulate_batch(
        config, seeds=[seed], steps=steps, initial_states=states, progress=progress
    )[0]
