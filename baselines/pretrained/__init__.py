"""The pretrained UAV policy (PPO, MLP 64x64, body-frame observation) shipped with recon-env.

Files: ``policy.json`` + ``weights.safetensors`` (the policy, :mod:`recon_env.policy_file`:
architecture, observation statistics, the configuration it was trained on, and the command,
seed, wall time, timesteps and versions of its training), ``config.json`` (the
``training.config.TrainConfig`` it was trained with), ``versions.json``,
``evaluation.json`` / ``evaluation.md`` (20 held-out seeds of the paper preset against the
analytic controller). Produced by the command in README.md ("Training"), then converted with
``python -m training.export``.

    from baselines.pretrained import load
    policy = load()  # PretrainedUAVPolicy: predict(obs) -> (omega [rad/s], None)

Loading reads JSON and safetensors only: it needs numpy and safetensors, no torch, and runs
no code from the files.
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
