"""Learned policies with the interface of the reference policies, and the UAV body-frame
observation they may be trained on.

:class:`LearnedPolicy` wraps a stable-baselines3 model and its observation-normalization
statistics (``VecNormalize``) so that it acts, like :class:`baselines.UAVReferencePolicy`, from
the *default* on-board observation: ``predict(obs, state=None, episode_start=None,
deterministic=True) -> (actions, None)``, actions in physical units (or in [-1, 1] with
``normalize_actions=True``). :class:`PretrainedUAVPolicy` loads the policy shipped in
``baselines/pretrained/``.

``"uav_body"`` (registered observation hook, :class:`UAVBodyFrameObservation`): the same
on-board data as the default UAV observation, turned into the UAV's body frame (axes: heading
h and its left normal eta), a fixed parameter-free transform. The orbit-tracking problem is
invariant under rotations of the world; in the body frame the policy does not have to learn
that invariance. Per UAV, :data:`UAV_BODY_FIELDS`:

- ``radius_error``: ||delta|| - d [m]; ``radius_error_fine``: tanh((||delta|| - d) / 0.1);
- ``radius``: d [m];
- ``bearing``: (u . h, u . eta) with u = -delta / ||delta||, the direction to c_hat (2);
- ``radial_rate``: (||delta|| - ||delta_prev||) / (V T), the radius change per step over the
  largest possible one;
- ``dc``: the c_hat increment in body axes / (V T) (2);
- per other UAV slot: relative position in body axes [m] (2), relative velocity
  (u_j - u_m) in body axes / V (2), its distance [m], and the sensed mask (R_c).

UGV observations are passed through unchanged.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from recon_env.config import ReconConfig
from recon_env.hooks import register_observation
from recon_env.observations import bounds, uav_layout, ugv_limits

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"
UAV_BODY_FIELDS = (
    "radius_error",
    "radius_error_fine",
    "radius",
    "bearing_h",
    "bearing_eta",
    "radial_rate",
    "dc_h",
    "dc_eta",
)
SLOT_WIDTH = 6  # other_pos (2), other_vel (2), distance, mask
FINE_SCALE = 0.1  # m


def uav_body_dim(config: ReconConfig) -> int:
    return len(UAV_BODY_FIELDS) + SLOT_WIDTH * max(config.n_uav - 1, 0)


def uav_body_features(obs: np.ndarray, config: ReconConfig) -> np.ndarray:
    """(..., D_default) default UAV observations -> (..., :func:`uav_body_dim`) features."""
    lay = uav_layout(config)
    obs = np.asarray(obs, dtype=np.float64)
    lead = obs.shape[:-1]
    J = max(config.n_uav - 1, 0)
    g = lambda name: obs[..., lay[name]]  # noqa: E731
    delta, delta_prev, heading, dc = g("delta"), g("delta_prev"), g("heading"), g("dc")
    d = g("radius")[..., 0]
    h = heading
    eta = np.stack((-h[..., 1], h[..., 0]), axis=-1)

    def body(v: np.ndarray) -> np.ndarray:  # (..., [J,] 2) world -> body axes
        hh = h if v.ndim == h.ndim else h[..., None, :]
        ee = eta if v.ndim == eta.ndim else eta[..., None, :]
        return np.stack(((v * hh).sum(-1), (v * ee).sum(-1)), axis=-1)

    rho = np.sqrt((delta * delta).sum(-1))
    rho_prev = np.sqrt((delta_prev * delta_prev).sum(-1))
    safe = np.where(rho > 0.0, rho, 1.0)
    u = np.where((rho > 0.0)[..., None], -delta / safe[..., None], 0.0)
    step = config.V * config.T
    err = rho - d
    own = np.concatenate(
        (
            err[..., None],
            np.tanh(err / FINE_SCALE)[..., None],
            d[..., None],
            body(u),
            ((rho - rho_prev) / step)[..., None],
            body(dc) / step,
        ),
        axis=-1,
    )
    mu = g("other_pos").reshape(*lead, J, 2)
    vel = g("other_vel").reshape(*lead, J, 2)
    mask = g("other_mask")[..., None]
    u_m = config.V * h[..., None, :]
    rel_vel = np.where(mask > 0.5, (vel - u_m) / config.V, 0.0)
    dist = np.sqrt((mu * mu).sum(-1, keepdims=True))
    slots = np.concatenate((body(mu), body(rel_vel), dist, mask), axis=-1)
    return np.concatenate((own, slots.reshape(*lead, J * SLOT_WIDTH)), axis=-1)


def uav_body_limits(config: ReconConfig) -> tuple[np.ndarray, np.ndarray]:
    """Finite (low, high) of the body-frame features."""
    b = bounds(config)
    dmax = max(config.d, default=1.0)
    own_hi = np.array([b.pos, 1.0, dmax, 1.0, 1.0, 2.0, b.pos, b.pos])
    own_lo = np.array([-b.pos, -1.0, 0.0, -1.0, -1.0, -2.0, -b.pos, -b.pos])
    R = config.R_c
    slot_hi = np.array([R, R, 2.0, 2.0, R, 1.0])
    slot_lo = np.array([-R, -R, -2.0, -2.0, 0.0, 0.0])
    J = max(config.n_uav - 1, 0)
    return (
        np.concatenate((own_lo, np.tile(slot_lo, J))),
        np.concatenate((own_hi, np.tile(slot_hi, J))),
    )


class UAVBodyFrameObservation:
    """Observation hook: UAVs see :func:`uav_body_features`, UGVs the default observation."""

    def spaces(self, config: ReconConfig) -> dict[str, spaces.Box]:
        ulo, uhi = ugv_limits(config)
        alo, ahi = uav_body_limits(config)
        return {
            "ugv": spaces.Box(ulo, uhi, dtype=np.float64),
            "uav": spaces.Box(alo, ahi, dtype=np.float64),
        }

    def __call__(self, world: Any) -> dict[str, np.ndarray]:
        feats = uav_body_features(world.uav_obs, world.config)
        lo, hi = uav_body_limits(world.config)
        return {"ugv": world.ugv_obs, "uav": np.clip(feats, lo, hi)}


register_observation("uav_body", UAVBodyFrameObservation)

#: Observation transforms a learned policy can be trained on: name -> (group, obs, config).
OBS_TRANSFORMS = {
    "default": lambda group, obs, config: np.asarray(obs, dtype=np.float64),
    "uav_body": lambda group, obs, config: (
        np.clip(uav_body_features(obs, config), *uav_body_limits(config))
        if group == "uav"
        else np.asarray(obs, dtype=np.float64)
    ),
}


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
