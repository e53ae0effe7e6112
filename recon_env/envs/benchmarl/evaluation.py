"""What a BenchMARL evaluation of a recon task logs besides rewards, and its video frames.

- :class:`ReconMetrics` (a BenchMARL ``Callback``; ``python -m recon_env.envs.benchmarl`` adds it
  to every recon experiment) logs the domain metrics of each evaluation through the
  experiment's loggers, as ``eval/recon/<metric>`` (the CSV logger's file
  ``eval_recon_<metric>.csv``): the mean over the evaluation episodes of
  :func:`episode_metrics`.
- :func:`render_frame` is the tasks' ``render_callback``: environment 0 of the evaluation
  batch drawn by :class:`recon_env.eval.render.Renderer`, an (H, W, 3) uint8 frame per step (the
  video BenchMARL logs with ``experiment.render=true``).
"""

from __future__ import annotations

import functools
import subprocess
import sys
import warnings
import weakref
from typing import Any

import numpy as np
from benchmarl.experiment.callback import Callback
from tensordict import TensorDictBase

from recon_env.eval import metrics
from recon_env.sim.config import ReconConfig

#: The metrics of :func:`episode_metrics`, in the order they are logged.
METRICS = (
    "uav_on_orbit_fraction",
    "uav_radius_error_mean",
    "ugv_convergence_step",
    "ugv_converged",
    "ugv_min_distance",
    "uav_min_separation",
    "uav_near_miss_count",
)

#: Side of the evaluation video frames [px].
VIDEO_SIZE_PX = 240


def _state_slices(config: ReconConfig) -> dict[str, slice]:
    """Where each quantity sits in the global state (:func:`recon_env.task.state.global_state`)."""
    N, M = config.n_ugv, config.n_uav
    edges = {
        "ugv_pos": 2 * N,
        "ugv_vel": 2 * N,
        "ugv_cen": 2 * N,
        "uav_pos": 2 * M,
        "uav_heading": 2 * M,
        "chat": 2,
    }
    out, start = {}, 0
    for name, size in edges.items():
        out[name] = slice(start, start + size)
        start += size
    return out


def episode_metrics(
    states: np.ndarray,
    config: ReconConfig,
    ugv_alive: np.ndarray | None = None,
    uav_alive: np.ndarray | None = None,
) -> dict[str, float]:
    """The domain metrics of one episode from its global states (K+1, 6 N + 4 M + 3), k =
    0..K (the definitions of :mod:`recon_env.eval.metrics`, the radius error measured about the
    c_hat of the same state): UAV on-orbit fraction (last 1000 steps, |radius error| < 5 cm),
    mean |radius error| [m], UGV velocity-convergence step and whether the spread settled
    before the episode ended (``ugv_converged``: 1.0 or 0.0; the step is then K), smallest
    UGV distance and UAV separation [m], near misses (UAV pairs entering 0.1 m).
    ``ugv_alive`` / ``uav_alive`` (K+1, n) leave failed agents out (default: all flying).
    A metric without agents to measure (no UAVs, one UGV) is NaN."""
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 2 or states.shape[0] < 2:
        raise ValueError(f"episode_metrics: states (K+1 >= 2, D), got shape {states.shape}")
    sl = _state_slices(config)
    K1, N, M = states.shape[0], config.n_ugv, config.n_uav
    if states.shape[1] != sl["chat"].stop + 1:
        raise ValueError(
            f"episode_metrics: states of width {sl['chat'].stop + 1} for N={N}, M={M}, "
            f"got {states.shape[1]}"
        )
    ugv_pos = states[:, sl["ugv_pos"]].reshape(K1, N, 2)
    ugv_vel = states[:, sl["ugv_vel"]].reshape(K1, N, 2)
    uav_pos = states[:, sl["uav_pos"]].reshape(K1, M, 2)
    chat = states[:, sl["chat"]]
    nan = float("nan")
    out: dict[str, float] = dict.fromkeys(METRICS, nan)
    if N:
        spread = metrics.velocity_spread(ugv_vel, ugv_alive)
        step = metrics.convergence_step(spread)
        out["ugv_convergence_step"] = float(step)
        out["ugv_converged"] = float(step < K1 - 1)
    if N > 1:
        out["ugv_min_distance"] = float(metrics.pair_distances(ugv_pos).min())
    if M:
        rel = uav_pos - chat[:, None, :]
        rad = np.sqrt(np.einsum("...c,...c->...", rel, rel)) - np.asarray(config.d)
        flying = np.ones(rad.shape, dtype=bool) if uav_alive is None else uav_alive
        if flying.any():
            out["uav_on_orbit_fraction"] = metrics.on_orbit_fraction(rad, alive=flying)
            out["uav_radius_error_mean"] = float(np.abs(rad[flying]).mean())
    if M > 1:
        sep = metrics.uav_separation(uav_pos, uav_alive).min()
        out["uav_min_separation"] = float(sep) if np.isfinite(sep) else nan
        out["uav_near_miss_count"] = float(metrics.near_miss_count(uav_pos, alive=uav_alive))
    return out


def _trajectory(td: TensorDictBase, key: Any) -> np.ndarray | None:
    """(T+1, ...) of an entry over one evaluation episode: its value at reset, then after each
    step; None where the rollout does not carry it."""
    key = (key,) if isinstance(key, str) else tuple(key)
    first, after = td.get(key, None), td.get(("next", *key), None)
    if first is None or after is None:
        return None
    return np.concatenate([first[:1].cpu().numpy(), after.cpu().numpy()], axis=0)


def rollout_metrics(td: TensorDictBase, config: ReconConfig) -> dict[str, float]:
    """:func:`episode_metrics` of one BenchMARL evaluation rollout (a TensorDict [T] with the
    ``state`` entry, and the groups' ``mask`` where the environment gives them)."""
    states = _trajectory(td, "state")
    if states is None:
        raise ValueError("rollout_metrics: the rollout has no 'state' entry")
    alive = {g: _trajectory(td, (g, "mask")) for g in ("ugv", "uav")}
    return episode_metrics(states, config, alive["ugv"], alive["uav"])


@functools.cache
def torchvision_usable() -> bool:
    """Whether ``import torchvision`` works (tried in a subprocess: a torchvision built for
    another torch fails half-way through its import, which would leave this process's torch
    with stray registrations)."""
    cmd = [sys.executable, "-c", "import torchvision"]
    return subprocess.run(cmd, capture_output=True, check=False).returncode == 0


class ReconMetrics(Callback):
    """Logs the recon domain metrics of every evaluation (BenchMARL ``Callback``): for each
    name of :data:`METRICS` the mean over the evaluation episodes as ``eval/recon/<name>``
    at the experiment's iteration, through the experiment's loggers (CSV:
    ``<run>/scalars/eval_recon_<name>.csv``). Pass it to ``Experiment(callbacks=[...])``;
    ``python -m recon_env.envs.benchmarl`` does.

    With ``experiment.render`` on, BenchMARL's CSV logger writes the evaluation video as MP4
    through torchvision; where torchvision cannot be imported (a build for another torch),
    the video is saved as a ``.pt`` tensor (T, 3, H, W) instead, with a warning, rather than
    the experiment failing at its first evaluation."""

    def on_setup(self) -> None:
        exp = self.experiment
        if not exp.config.render or not exp.task.has_render(exp.test_env):
            return
        from torchrl.record.loggers.csv import CSVLogger

        csv = [lg for lg in exp.logger.loggers if isinstance(lg, CSVLogger)]
        if any(lg.experiment.video_format == "mp4" for lg in csv) and not torchvision_usable():
            warnings.warn(
                "ReconMetrics: torchvision cannot be imported, so the evaluation videos are "
                "saved as .pt tensors (torch.load) instead of .mp4",
                stacklevel=2,
            )
            for lg in csv:
                lg.video_format = lg.experiment.video_format = "pt"

    def on_evaluation_end(self, rollouts: list[TensorDictBase]) -> None:
        exp = self.experiment
        task_config = getattr(exp.task, "task_config", None)
        if task_config is None or not rollouts:  # not a recon task
            return
        config = task_config.recon_config()
        per_episode = [rollout_metrics(td, config) for td in rollouts]
        to_log = {}
        for name in METRICS:
            values = np.array([m[name] for m in per_episode], dtype=np.float64)
            values = values[np.isfinite(values)]
            if values.size:  # NaN (no agents to measure) is not logged
                to_log[f"eval/recon/{name}"] = float(values.mean())
        exp.logger.log(to_log, step=exp.n_iters_performed)


_RENDERERS: weakref.WeakKeyDictionary[Any, Any] = weakref.WeakKeyDictionary()


def render_frame(env: Any) -> np.ndarray:
    """Environment 0 of a :class:`recon_env.envs.torchrl.ReconTorchRLEnv` (or a TorchRL
    ``TransformedEnv`` over one) drawn now: (VIDEO_SIZE_PX, VIDEO_SIZE_PX, 3) uint8. The
    renderer is kept per environment; its UAV trail restarts with each episode."""
    from recon_env.envs.torchrl import ReconTorchRLEnv
    from recon_env.eval.render import Renderer

    base = getattr(env, "base_env", env)
    if not isinstance(base, ReconTorchRLEnv):
        raise TypeError(f"render_frame: a ReconTorchRLEnv, got {type(base).__name__}")
    team = base.team
    if team.world is None:
        raise RuntimeError("render_frame: reset the environment before rendering")
    renderer = _RENDERERS.get(base)
    if renderer is None:
        renderer = _RENDERERS[base] = Renderer(base.config, size_px=VIDEO_SIZE_PX)
    if int(team.core.k[0]) <= 1:
        renderer.trail.clear()
    return renderer.draw(team.core, np.asarray(team.world.uav_avoiding)[0])


__all__ = [
    "METRICS",
    "VIDEO_SIZE_PX",
    "ReconMetrics",
    "episode_metrics",
    "render_frame",
    "rollout_metrics",
]
