"""Learned policies with the interface of the reference policies, and the UAV body-frame
observation they may be trained on.

:class:`LearnedPolicy` wraps a stable-baselines3 model and its observation-normalization
statistics (``VecNormalize``) so that it acts, like :class:`baselines.UAVReferencePolicy`, from
the *default* on-board observation: ``predict(obs, state=None, episode_start=None,
deterministic=True) -> (actions, None)``, actions in physical units (or in [-1, 1] with
``normalize_actions=True``). :class:`PretrainedUAVPolicy` loads the policy shipped in
``baselines/pretrained/``.

The body-frame UAV observation (``"uav_body"``) and :data:`OBS_TRANSFORMS` live in
:mod:`recon_env.body_frame` (registered when :mod:`recon_env` is imported) and are re-exported
here.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.body_frame import (  # re-exported: the transform lives in recon_env
    FINE_SCALE,
    OBS_TRANSFORMS,
    SLOT_WIDTH,
    UAV_BODY_FIELDS,
    UAVBodyFrameObservation,
    uav_body_dim,
    uav_body_features,
    uav_body_limits,
)
from recon_env.config import ReconConfig

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"


class LearnedPolicy:
    """An SB3 model acting from the default on-board observation of its group.

    model: a stable-baselines3 algorithm (or anything with its ``predict``) trained on
        normalized actions. obs_rms: the ``VecNormalize`` observation statistics (an object
        with ``mean`` and ``var``) or None; clip_obs, epsilon: VecNormalize's.
    observation: the transform the model was trained on (:data:`OBS_TRANSFORMS`).
    """

    def __init__(
        self,
        model: Any,
        group: str,
        config: ReconConfig,
        *,
        obs_rms: Any = None,
        clip_obs: float = 10.0,
        epsilon: float = 1e-8,
        observation: str = "default",
        normalize_actions: bool = False,
    ) -> None:
        if observation not in OBS_TRANSFORMS:
            raise ValueError(f"observation: unknown transform {observation!r}")
        self.model, self.group, self.config = model, group, config
        self.obs_rms, self.clip_obs, self.epsilon = obs_rms, float(clip_obs), float(epsilon)
        self.observation = observation
        self.normalize_actions = bool(normalize_actions)
        self.action_scale = config.omega_max if group == "uav" else config.alpha_max

    def transform(self, observation: np.ndarray) -> np.ndarray:
        """Default observation (..., D) -> what the model sees (float32)."""
        x = OBS_TRANSFORMS[self.observation](self.group, observation, self.config)
        if self.obs_rms is not None:
            x = (x - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
            x = np.clip(x, -self.clip_obs, self.clip_obs)
        return x.astype(np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.predict(obs)[0]

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Actions for one observation (D,) or a batch (..., D); returns (actions, None)."""
        obs = np.asarray(observation)
        dtype = np.float64 if obs.dtype == np.float64 else np.float32
        x = self.transform(obs)
        lead = x.shape[:-1]
        act, _ = self.model.predict(x.reshape(-1, x.shape[-1]), deterministic=deterministic)
        act = np.clip(np.asarray(act, dtype=np.float64), -1.0, 1.0)
        act = act.reshape(*lead, -1)
        if not self.normalize_actions:
            act = act * self.action_scale
        return act.astype(dtype), None

    @classmethod
    def load(
        cls, path: str | Path, config: ReconConfig | None = None, *, normalize_actions: bool = False
    ) -> LearnedPolicy:
        """Load a policy saved by ``training.train``: a run folder (or a model ``.zip`` with
        ``vecnormalize.pkl`` and ``config.json`` beside it).

        **Safety:** SB3 model files and ``vecnormalize.pkl`` are unpickled, which can run code;
        only the files named here are read, so load only files you trust. A missing,
        corrupted or mismatched file (observation or action shape other than this group's
        in ``config``) raises ``ValueError`` before the policy is used.
        """
        from training.config import TrainConfig, load_model

        path = Path(path)
        folder = path if path.is_dir() else path.parent
        zip_path = folder / "model.zip" if path.is_dir() else path
        for needed in (zip_path, folder / "config.json"):
            if not needed.is_file():
                raise ValueError(f"LearnedPolicy.load: {needed} does not exist")
        tc = TrainConfig.from_json(folder / "config.json")
        try:
            model = load_model(tc.algo, zip_path)
        except Exception as exc:  # a corrupted or foreign file: say which, run nothing
            raise ValueError(f"LearnedPolicy.load: cannot load {zip_path}: {exc}") from exc
        vn = folder / "vecnormalize.pkl"
        obs_rms, clip_obs, eps = None, 10.0, 1e-8
        if vn.exists():
            with open(vn, "rb") as fh:
                stats = pickle.load(fh)
            if getattr(stats, "norm_obs", False):
                obs_rms, clip_obs, eps = stats.obs_rms, stats.clip_obs, stats.epsilon
        policy = cls(
            model,
            tc.group,
            tc.env_config() if config is None else config,
            obs_rms=obs_rms,
            clip_obs=clip_obs,
            epsilon=eps,
            observation=tc.observation,
            normalize_actions=normalize_actions,
        )
        policy.check_spaces(str(zip_path))
        return policy

    def check_spaces(self, name: str = "the model") -> None:
        """Raise ``ValueError`` unless the model's spaces fit this group and configuration."""
        from recon_env.observations import uav_limits, ugv_limits

        limits = uav_limits if self.group == "uav" else ugv_limits
        dim = limits(self.config)[0].size
        raw = OBS_TRANSFORMS[self.observation](self.group, np.zeros((1, dim)), self.config)
        seen = raw.shape[-1]
        stats = None if self.obs_rms is None else np.shape(self.obs_rms.mean)
        if stats is not None and stats != (seen,):
            raise ValueError(
                f"{name}: its normalization statistics have shape {stats}, but the "
                f"{self.group} observation of this configuration gives ({seen},)"
            )
        obs_space = getattr(self.model, "observation_space", None)
        if obs_space is not None and tuple(obs_space.shape) != (seen,):
            raise ValueError(
                f"{name}: the model observes shape {tuple(obs_space.shape)}, but the "
                f"{self.group} observation of this configuration gives ({seen},)"
            )
        act_space = getattr(self.model, "action_space", None)
        expected = (1,) if self.group == "uav" else (2,)
        if act_space is not None and tuple(act_space.shape) != expected:
            raise ValueError(
                f"{name}: the model acts with shape {tuple(act_space.shape)}, but a "
                f"{self.group} acts with {expected}"
            )


class PretrainedUAVPolicy(LearnedPolicy):
    """The pretrained UAV policy of ``baselines/pretrained/`` (see its README section)."""

    @classmethod
    def load(
        cls,
        path: str | Path = PRETRAINED_DIR,
        config: ReconConfig | None = None,
        *,
        normalize_actions: bool = False,
    ) -> PretrainedUAVPolicy:
        return super().load(path, config, normalize_actions=normalize_actions)  # type: ignore[return-value]

    @staticmethod
    def info(path: str | Path = PRETRAINED_DIR) -> dict[str, Any]:
        """The shipped evaluation and the command that produced the policy."""
        return json.loads((Path(path) / "evaluation.json").read_text())


__all__ = [
    "FINE_SCALE",
    "OBS_TRANSFORMS",
    "PRETRAINED_DIR",
    "SLOT_WIDTH",
    "UAV_BODY_FIELDS",
    "LearnedPolicy",
    "PretrainedUAVPolicy",
    "UAVBodyFrameObservation",
    "uav_body_dim",
    "uav_body_features",
    "uav_body_limits",
]
