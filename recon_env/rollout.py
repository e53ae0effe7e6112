"""Closed loop: both groups on their reference controllers through the batched core."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from recon_env.config import ReconConfig
from recon_env.core import ReconCore
from recon_env.observations import OnBoardObserver, uav_layout, ugv_layout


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


def resolve_seed(seed: int | None) -> int:
    """An explicit seed, or fresh OS entropy turned into a recorded integer seed."""
    if seed is None:
        return int(np.random.SeedSequence().entropy)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative int or None, got {seed!r}")
    return int(seed)


def simulate_batch(
    config: ReconConfig | None = None,
    *,
    seeds: Sequence[int | None],
    steps: int | None = None,
    initial_states: Sequence[Mapping[str, object] | None] | None = None,
    progress: bool | Callable[[int], None] = False,
) -> list[Rollout]:
    """Run ``len(seeds)`` episodes together through one :class:`ReconCore` (B = len(seeds)).

    Environment b is seeded with ``numpy.random.default_rng(seeds[b])``, so the result for a
    seed does not depend on which batch it ran in.
    """
    from baselines.policies import uav_action_from_obs, ugv_action_from_obs

    cfg = config if config is not None else ReconConfig.paper()
    if not isinstance(cfg, ReconConfig):
        raise TypeError(f"config must be a ReconConfig, got {type(cfg).__name__}")
    K = cfg.episode_steps if steps is None else int(steps)
    if K < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    seeds = [resolve_seed(s) for s in seeds]
    B, N, M = len(seeds), cfg.n_ugv, cfg.n_uav
    if B < 1:
        raise ValueError("simulate_batch needs at least one seed")
    core = ReconCore(cfg, B)
    core.reset([np.random.default_rng(s) for s in seeds], initial_states)
    observer = OnBoardObserver(cfg)
    ugv_lay, uav_lay = ugv_layout(cfg), uav_layout(cfg)

    ugv_pos = np.empty((K + 1, B, N, 2))
    ugv_vel = np.empty((K + 1, B, N, 2))
    ugv_cen = np.empty((K + 1, B, N, 2))
    uav_pos = np.empty((K + 1, B, M, 2))
    uav_heading = np.empty((K + 1, B, M))
    uav_omega = np.empty((K, B, M))
    uav_avoiding = np.empty((K, B, M), dtype=bool)
    ugv_alive = np.empty((K + 1, B, N), dtype=bool)
    uav_alive = np.empty((K + 1, B, M), dtype=bool)
    uav_chat = np.empty((K, B, 2))

    bar = None
    if progress is True:
        from tqdm.auto import tqdm

        bar = tqdm(total=K, desc="simulate", unit="step", leave=False)
    for k in range(K + 1):
        ugv_pos[k], ugv_vel[k], ugv_cen[k] = core.ugv_pos, core.ugv_vel, core.ugv_cen
        ugv_alive[k], uav_alive[k] = core.ugv_alive, core.uav_alive
        uav_pos[k], uav_heading[k] = core.uav_pos, core.uav_heading
        if k == K:
            break
        # The reference controllers act from the on-board observations, as in the envs.
        alpha = ugv_action_from_obs(observer.ugv(core), cfg, ugv_lay)
        omega, avoiding = uav_action_from_obs(observer.uav(core), cfg, uav_lay)
        uav_chat[k] = core.chat
        uav_avoiding[k] = avoiding
        _, uav_omega[k] = core.advance(alpha, omega)
        if bar is not None:
            bar.update(1)
        elif callable(progress):
            progress(k + 1)
    if bar is not None:
        bar.close()

    out = []
    for b, seed in enumerate(seeds):
        out.append(
            Rollout(
                ugv_pos=ugv_pos[:, b].copy(),
                ugv_vel=ugv_vel[:, b].copy(),
                ugv_centroid_est=ugv_cen[:, b].copy(),
                uav_pos=uav_pos[:, b].copy(),
                uav_heading=uav_heading[:, b].copy(),
                uav_omega=uav_omega[:, b].copy(),
                uav_avoiding=uav_avoiding[:, b].copy(),
                uav_centroid_est=np.broadcast_to(uav_chat[:, b, None, :], (K, M, 2)).copy(),
                adjacency=core.adjacency[b].copy(),
                ugv_alive=ugv_alive[:, b].copy(),
                uav_alive=uav_alive[:, b].copy(),
                config=cfg,
                seed=seed,
            )
        )
    return out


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
