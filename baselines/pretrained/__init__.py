"""The pretrained UAV policy (PPO, small MLP) shipped with recon-env.

Files: ``model.zip`` (stable-baselines3 PPO), ``vecnormalize.pkl`` (its observation
statistics), ``config.json`` (the :class:`training.config.TrainConfig` it was trained with),
``versions.json``, ``evaluation.json`` / ``evaluation.md`` (20 held-out seeds of the paper
preset against the analytic controller). Produced by the command in README.md ("Training").

    from baselines.pretrained import load
    policy = load()  # PretrainedUAVPolicy: predict(obs) -> (omega [rad/s], None)

Needs the ``train`` extra (torch, stable-baselines3).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

PATH = Path(__file__).resolve().parent


def load(config: Any = None, *, normalize_actions: bool = False) -> Any:
    """:class:`baselines.learned.PretrainedUAVPolicy` from this folder."""
    from baselines.learned import PretrainedUAVPolicy

    return PretrainedUAVPolicy.load(PATH, config, normalize_actions=normalize_actions)


__all__ = ["PATH", "load"]
