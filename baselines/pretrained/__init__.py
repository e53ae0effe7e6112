"""The policies shipped with recon-env, one folder each: ``baselines/pretrained/NAME/``, loaded
by name (``recon_env.policies.policy_file.load_policy("NAME")``, ``recon-env benchmark --policies
NAME``).

:func:`load` gives the nominal one, ``uav-ppo/`` (also named ``pretrained``): the UAV policy
trained with PPO (MLP 64x64, body-frame observation). Its files: ``policy.json`` +
``weights.safetensors`` (the policy, :mod:`recon_env.policies.policy_file`: architecture,
observation statistics, the configuration it was trained on, and the command, seed, wall time,
timesteps and versions of its training), ``config.json`` (the ``training.sb3_config.TrainConfig`` it
was trained with), ``versions.json``, ``evaluation.json`` / ``evaluation.md`` (20 held-out seeds of
the paper preset against the analytic controller). Produced by the command in
docs/training.md, then converted with ``python -m training.export``.

    from baselines.pretrained import load
    policy = load()  # PretrainedUAVPolicy: predict(obs) -> (omega [rad/s], None)

Loading reads JSON and safetensors only: it needs numpy and safetensors, no torch, and runs
no code from the files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: the nominal PPO UAV policy's folder
PATH = Path(__file__).resolve().parent / "uav-ppo"


def load(config: Any = None, *, normalize_actions: bool = False) -> Any:
    """:class:`baselines.learned.PretrainedUAVPolicy` from :data:`PATH`."""
    from baselines.learned import PretrainedUAVPolicy

    return PretrainedUAVPolicy.load(PATH, config, normalize_actions=normalize_actions)


__all__ = ["PATH", "load"]
