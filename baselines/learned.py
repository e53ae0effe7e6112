"""Learned policies with the interface of the reference policies.

:class:`LearnedPolicy` is a :class:`recon_env.policies.policy_file.MLPPolicy`: it acts, like
:class:`baselines.UAVReferencePolicy`, from the *default* on-board observation:
``predict(obs, state=None, episode_start=None, deterministic=True) -> (actions, None)``,
actions in physical units (or in [-1, 1] with ``normalize_actions=True``).
:meth:`LearnedPolicy.load` reads a policy folder (``policy.json`` + ``weights.safetensors``;
every run of ``training.train`` is one) without running code; a stable-baselines3 archive
(``model.zip``) or an older run folder only with ``trust_pickle=True``.
:class:`PretrainedUAVPolicy` loads the nominal PPO UAV policy shipped in
``baselines/pretrained/uav-ppo/`` (the shipped policy ``"uav-ppo"``, also ``"pretrained"``).

The body-frame UAV observation (``"uav_body"``) and :data:`OBS_TRANSFORMS` live in
:mod:`recon_env.task.body_frame` (registered when :mod:`recon_env` is imported) and are re-exported
here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from recon_env.policies.policy_file import (
    DEFAULT_POLICY,
    MLPPolicy,
    is_policy_folder,
    policy_location,
)
from recon_env.policies.sb3_run import load_sb3
from recon_env.sim.config import ReconConfig
from recon_env.task.body_frame import (  # re-exported: the transform lives in recon_env
    FINE_SCALE,
    OBS_TRANSFORMS,
    SLOT_WIDTH,
    UAV_BODY_FIELDS,
    UAVBodyFrameObservation,
    uav_body_dim,
    uav_body_features,
    uav_body_limits,
)

#: the folder of the shipped policies, one folder each
PRETRAINED_ROOT = Path(__file__).resolve().parent / "pretrained"
#: the nominal PPO UAV policy's folder (:class:`PretrainedUAVPolicy`'s default)
PRETRAINED_DIR = PRETRAINED_ROOT / DEFAULT_POLICY


class LearnedPolicy(MLPPolicy):
    """A learned feed-forward policy (see :class:`recon_env.policies.policy_file.MLPPolicy`)."""

    @classmethod
    def load(
        cls,
        path: str | Path,
        config: ReconConfig | None = None,
        *,
        normalize_actions: bool | None = None,
        trust_pickle: bool = False,
        allow_law_change: bool = False,
    ) -> LearnedPolicy:
        """Load a policy folder (a ``training.train`` run folder is one, as is the output of
        ``python -m training.export``) or a shipped policy by name
        (:func:`recon_env.policies.policy_file.policy_location`).

        config: the configuration to act in (None: the one the policy was trained on); its
        observation must have the width the policy was trained on.
        A stable-baselines3 ``model.zip`` (or a run folder from before the policy file format)
        holds pickles: it is read only with ``trust_pickle=True`` (see
        :func:`recon_env.policies.sb3_run.load_sb3`). A missing, corrupted or mismatched file raises
        ``ValueError`` naming it, as does a residual policy trained around another version
        of its group's reference law unless ``allow_law_change`` (then it warns, naming both:
        :mod:`recon_env.policies.policy_file`).
        """
        p = policy_location(path)  # a shipped name, a path, path:P, pretrained:NAME
        if is_policy_folder(p):
            return cls.from_folder(  # type: ignore[return-value]
                p, config, normalize_actions=normalize_actions, allow_law_change=allow_law_change
            )
        if not p.exists():
            raise ValueError(f"{p}: does not exist")
        return load_sb3(  # type: ignore[return-value]
            p, config, normalize_actions=normalize_actions, trust_pickle=trust_pickle, cls=cls
        )


class PretrainedUAVPolicy(LearnedPolicy):
    """The nominal PPO UAV policy of ``baselines/pretrained/uav-ppo/`` (docs/training.md)."""

    @classmethod
    def load(  # type: ignore[override]
        cls,
        path: str | Path = PRETRAINED_DIR,
        config: ReconConfig | None = None,
        *,
        normalize_actions: bool | None = None,
    ) -> PretrainedUAVPolicy:
        """The shipped policy folder (JSON + safetensors; no pickle, no torch)."""
        return cls.from_folder(path, config, normalize_actions=normalize_actions)  # type: ignore[return-value]

    @staticmethod
    def info(path: str | Path = PRETRAINED_DIR) -> dict[str, Any]:
        """The shipped evaluation and the command that produced the policy."""
        return json.loads((Path(path) / "evaluation.json").read_text())


__all__ = [
    "FINE_SCALE",
    "OBS_TRANSFORMS",
    "PRETRAINED_DIR",
    "PRETRAINED_ROOT",
    "SLOT_WIDTH",
    "UAV_BODY_FIELDS",
    "LearnedPolicy",
    "PretrainedUAVPolicy",
    "UAVBodyFrameObservation",
    "uav_body_dim",
    "uav_body_features",
    "uav_body_limits",
]
