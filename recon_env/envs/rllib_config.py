"""The env_config of RLlib's batched route (:data:`BATCHED_KEYS`, :func:`batched_env_config`):
read by :class:`recon_env.envs.rllib.ReconVectorEnv` (the team, the observation and reward
transforms) and by :class:`recon_env.envs.rllib_runner.ReconEnvRunner` (its kernel threads and
its ledger), checked once here. Needs no Ray.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from recon_env.sim.config import ReconConfig
from recon_env.task.team import TaskOptions, check_learners

#: env_config keys of the batched runner (besides ReconParallelEnv's, which it does not take)
BATCHED_KEYS = (
    "config",  # a ReconConfig (default: the paper preset)
    "learners",  # groups acting through the policies, default both
    "options",  # a TaskOptions (observation and reward hooks); normalize_actions stays True
    "seed",  # base seed: environment b of runner w draws from default_rng([seed, w, b])
    "residual",  # {group: {"reference": "analytic", "scale": s, "mode": "add" | "gain"}}
    "obs_norm",  # {group: {"mean", "var", "clip", "epsilon"}}: fixed, as policy files hold it
    "reward_scale",  # {group: float > 0}: rewards are divided by it for the learner
    "ledger",  # None or a folder: every batch handed out is recorded there (a JSON line)
    "num_threads",  # None or the simulator's kernel threads in each runner (recon_env.sim.threads)
)


def _positive(x: Any) -> bool:
    """True for a finite real number > 0 (not a bool)."""
    return not isinstance(x, bool) and isinstance(x, int | float) and math.isfinite(x) and x > 0


def _int_at_least(x: Any, low: int) -> bool:
    """True for an int >= ``low`` (not a bool)."""
    return not isinstance(x, bool) and isinstance(x, int | np.integer) and x >= low


def batched_env_config(env_config: Any) -> dict[str, Any]:
    """The checked env_config of :class:`ReconVectorEnv` (keys :data:`BATCHED_KEYS`);
    ``ValueError``/``TypeError`` naming the key otherwise."""
    cfg = dict(env_config or {})
    unknown = sorted(set(cfg) - set(BATCHED_KEYS))
    if unknown:
        raise TypeError(
            f"ReconVectorEnv env_config: unknown key(s) {', '.join(map(repr, unknown))}; "
            f"valid: {', '.join(BATCHED_KEYS)}"
        )
    config, options = cfg.get("config") or ReconConfig.paper(), cfg.get("options") or TaskOptions()
    for key, value, cls in (("config", config, ReconConfig), ("options", options, TaskOptions)):
        if not isinstance(value, cls):
            raise TypeError(f"env_config[{key!r}]: a {cls.__name__}, got {type(value).__name__}")
    learners = check_learners(cfg.get("learners") or ("ugv", "uav"))
    if not options.normalize_actions or options.observation_dtype != np.float32:
        raise ValueError(
            "env_config['options']: normalize_actions must be True and observation_dtype "
            "float32 (the RLlib action spaces are [-1, 1])"
        )
    seed, threads, ledger = cfg.get("seed", 0), cfg.get("num_threads"), cfg.get("ledger")
    if not _int_at_least(seed, 0):
        raise ValueError(f"env_config['seed']: an int >= 0, got {seed!r}")
    residual = dict(cfg.get("residual") or {})
    for g, res in residual.items():
        if g not in learners:
            raise ValueError(f"env_config['residual']: {g!r} is not a learner ({learners})")
        if (
            not isinstance(res, dict)
            or res.get("reference") != "analytic"
            or res.get("mode", "add") not in ("add", "gain")
            or not _positive(res.get("scale"))
        ):
            raise ValueError(
                f"env_config['residual'][{g!r}]: {{'reference': 'analytic', 'scale': s > 0, "
                f"'mode': 'add' | 'gain'}}, got {res!r}"
            )
    norm = dict(cfg.get("obs_norm") or {})
    for g, st in norm.items():
        if g not in learners or not isinstance(st, dict) or not {"mean", "var"} <= set(st):
            raise ValueError(
                f"env_config['obs_norm'][{g!r}]: a learner's {{'mean', 'var'}}, got {st!r}"
            )
        for key in ("mean", "var"):
            arr = np.asarray(st[key], dtype=np.float64)
            if not np.all(np.isfinite(arr)) or (key == "var" and np.any(arr < 0)):
                raise ValueError(f"env_config['obs_norm'][{g!r}][{key!r}]: finite (var >= 0)")
    scales = dict(cfg.get("reward_scale") or {})
    for g, s in scales.items():
        if g not in learners or not _positive(s):
            raise ValueError(f"env_config['reward_scale'][{g!r}]: a finite number > 0, got {s!r}")
    if ledger is not None and (
        not isinstance(ledger, str | os.PathLike) or not os.path.isdir(ledger)
    ):
        raise ValueError(f"env_config['ledger']: None or an existing folder, got {ledger!r}")
    if threads is not None and not _int_at_least(threads, 1):
        raise ValueError(f"env_config['num_threads']: None or an int >= 1, got {threads!r}")
    return {
        "num_threads": None if threads is None else int(threads),
        "config": config,
        "learners": learners,
        "options": options,
        "seed": int(seed),
        "residual": residual,
        "obs_norm": norm,
        "reward_scale": scales,
        "ledger": None if ledger is None else os.fspath(ledger),
    }


__all__ = ["BATCHED_KEYS", "batched_env_config"]
