"""The policy file format: a learned policy that loads without running code.

A policy folder holds two files:

- ``policy.json``: ``{"format": "recon-env-policy", "version": 1, "group": "uav" | "ugv",
  "observation": the observation hook it was trained on ("default", "uav_body" or
  "uav_body_delay", which acts from the "uav_delay" rows: recon_env.task.body_frame), "obs_dim",
  "act_dim", "hidden": [64, 64], "activation": "tanh" | "relu", "output": "clip" | "tanh" (how
  the network's output becomes an action in [-1, 1]), "obs_norm": null or {"mean": [...],
  "var": [...], "clip": 10.0, "epsilon": 1e-8}, "config": {the ReconConfig fields it was
  trained on}, "algorithm": str, "training": {free-form: command, seed, wall_time_s,
  timesteps, versions}, "reference_laws": {"ugv": "ugv-1", "uav": "uav-1"}}``, and optionally
  ``"residual": null or {"reference": "analytic", "scale": s, "mode": "add" | "gain"}``
  (below);
- ``weights.safetensors``: tensors ``hidden.0.weight``, ``hidden.0.bias``, ...,
  ``out.weight``, ``out.bias``, weights of shape (out, in) like ``torch.nn.Linear``.

:func:`load_policy` reads them with ``json`` and ``safetensors.numpy`` only (no pickle, no
torch) and returns an :class:`MLPPolicy`, which acts, like the reference policies, from the
*default* on-board observation of its group: observation transform (:data:`OBS_TRANSFORMS`),
normalization, the MLP in numpy, the output map, and the action scaling (physical units:
+-omega_max rad/s for UAVs, +-alpha_max m/s^2 for UGVs, or [-1, 1] with
``normalize_actions=True``). A missing, corrupted, truncated or mismatched file raises
``ValueError`` naming the file, at load; a ``policy.json`` larger than
:data:`MAX_POLICY_JSON_BYTES` (1 MiB: a policy description is a few kilobytes) is refused
before it is read.

Names: ``load_policy("uav-robust")`` loads the shipped policy ``baselines/pretrained/uav-robust``
(:func:`policy_location`; ``"pretrained"`` is another name of ``"uav-ppo"``, the nominal PPO UAV
policy, :data:`ALIASES`; :func:`shipped_policies` lists them). A bare name that is both a
shipped policy and a policy folder in the current directory is refused, naming both: write
``./NAME`` or ``path:NAME`` for the folder, ``pretrained:NAME`` for the shipped policy.
``path:P`` takes ``P`` literally (``+``, ``=``, ``:`` included), and a :class:`pathlib.Path` is
always a path.

Acting in an environment: a loaded policy knows its group, the observation hook its rows come
from (:attr:`MLPPolicy.observation_fn`: ``"uav_delay"`` for a policy trained on
``"uav_body_delay"``) and its action units (:attr:`MLPPolicy.units`: physical by default);
:meth:`MLPPolicy.for_env` fits it to a PettingZoo env, a Gymnasium view, the SB3 VecEnv or the
TorchRL env (their configuration, observation hook, action units and, for the team views, the
joint layout), or raises ``ValueError`` saying what to change.

Residual policies (``"residual": {"reference": "analytic", "scale": s, "mode": m}``, written
by ``training.marl`` with ``residual``): the network outputs a correction around the group's
reference controller. The loader rule: with ``y`` the network's output in [-1, 1] (after the
output map) and ``r = a_ref / bound`` the reference controller's action computed from the same
default observation (:func:`recon_env.task.controllers.ugv_action_from_obs` clipped to
+-alpha_max, or :func:`recon_env.task.controllers.uav_action_from_obs`) in units of the action
bound (the UAV reference under the closest-point-of-approach trigger M16 whatever the
configuration's ``avoidance_trigger``, the trigger the policies train around: the literal
distance trigger never releases on the paper's orbits, as :mod:`recon_env.policies.shield` notes;
and from the default prefix of the ``"uav_delay"`` rows a delay-aware residual policy acts from),
the action is ``clip(r + s * y, -1, 1)`` for ``"mode": "add"`` (the default when
``mode`` is absent) and ``clip(r * (1 + s * y), -1, 1)`` for ``"gain"`` (a per-component gain
around the reference), times the bound in physical units. Without the key (or with null) the
action is ``y``, as before. A reader that predates the key would ignore it and fly the bare
correction: this reader is the one to use.

Reference law versions (``"reference_laws"``): every writer (:func:`save_policy`) records the
version of each group's analytic law (:data:`recon_env.policies.versions.REFERENCE_LAWS`: M3-M7 for
the UGVs, M10-M14 and M16 for the UAVs) that the code had when the policy was trained. A residual
policy acts around its group's law, so loading one whose recorded version is not this code's
raises ``ValueError`` naming both versions (the law changed since it was trained: retrain it,
or pass ``allow_law_change=True`` to :func:`load_policy` to fly it anyway, with a warning
naming both). A file without the key (written before versions were recorded) is read as the
first versions (:data:`recon_env.policies.versions.FIRST_LAW_VERSIONS`, the laws of that time), with
a warning for a residual policy; saving it again records them. A policy without ``"residual"``
does not act around a law: the versions are a record of its training environment (the other
group flew its law), not checked.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib.util
import json
import math
import os
import re
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.policies.versions import FIRST_LAW_VERSIONS, LAW_VERSION_PATTERN, reference_laws
from recon_env.sim.config import ReconConfig
from recon_env.task.body_frame import (
    OBS_TRANSFORMS,
    default_obs_dim,
    input_obs_dim,
    input_observation,
    observation_limits,
    transformed_obs_dim,
)
from recon_env.task.policy import Policy, action_dtype, action_scale, predict_actor
from recon_env.task.set_observations import HOOKS, REFERENCE_FRAMES, set_reference

FORMAT = "recon-env-policy"
VERSION = 1
POLICY_JSON = "policy.json"
WEIGHTS = "weights.safetensors"
ACT_DIM = {"uav": 1, "ugv": 2}
ACTIVATIONS = ("tanh", "relu")
OUTPUTS = ("clip", "tanh")
RESIDUAL_REFERENCES = ("analytic",)
RESIDUAL_MODES = ("add", "gain")
#: The largest ``policy.json`` read [bytes]: a policy description is a few kilobytes (the
#: observation statistics of a few dozen inputs and the configuration); anything larger is
#: refused before it is read.
MAX_POLICY_JSON_BYTES = 1 << 20
PRETRAINED = "pretrained"  # the folder of the shipped policies: baselines/pretrained/NAME
#: the shipped policy that ``"pretrained"`` names (the nominal PPO UAV policy)
DEFAULT_POLICY = "uav-ppo"
#: other names of shipped policies: ``"pretrained"`` (the benchmark's first spelling of the
#: shipped UAV policy, in the committed results) is ``"uav-ppo"``
ALIASES = {PRETRAINED: DEFAULT_POLICY}
#: What a shipped policy's name looks like (a folder name, never a path).
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")
PATH_PREFIX = "path:"  # path:P: P is a path, taken literally
SHIPPED_PREFIX = "pretrained:"  # pretrained:NAME: the shipped policy NAME, never a path


# ---------------------------------------------------------------------- configuration <-> JSON
def config_to_json(config: ReconConfig) -> dict[str, Any]:
    """Every field of ``config`` as JSON-safe values (tuples become lists)."""

    def plain(v: Any) -> Any:
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        if isinstance(v, np.generic):
            return v.item()
        return v

    return {f.name: plain(getattr(config, f.name)) for f in dataclasses.fields(config) if f.init}


def config_from_json(fields: Mapping[str, Any]) -> ReconConfig:
    """The inverse of :func:`config_to_json` (lists become tuples); raises ``TypeError`` or
    ``ValueError`` naming the field for unknown fields or bad values."""

    def tup(v: Any) -> Any:
        return tuple(tup(x) for x in v) if isinstance(v, list) else v

    if not isinstance(fields, Mapping):
        raise TypeError(f"a configuration is a JSON object, got {type(fields).__name__}")
    return ReconConfig.paper(**{str(k): tup(v) for k, v in fields.items()})


# ---------------------------------------------------------------------- the policy


def _built_from(meta: Mapping[str, Any], cfg: Any, normalize_actions: Any, name: Any) -> dict:
    """The constructor keywords every policy read from a file shares (its checked header)."""
    return {
        "group": meta["group"],
        "config": cfg,
        "activation": meta["activation"],
        "output": meta["output"],
        "observation": meta["observation"],
        "obs_norm": meta["obs_norm"],
        "normalize_actions": normalize_actions,
        "metadata": meta,
        "name": name,
    }


class MLPPolicy(Policy):
    """A feed-forward policy acting from the default on-board observation of its group.

    ``predict(obs, state=None, episode_start=None, deterministic=True) -> (actions, None)``
    for one observation (D,) or any batch (..., D); float64 observations give float64 actions,
    anything else float32. Attributes: group, config, normalize_actions, obs_dim (what the
    network sees, after the observation transform), act_dim, observation, activation, output,
    obs_norm, metadata (the ``policy.json`` contents), layers ([(W, b), ...]).
    """

    def __init__(
        self,
        layers: Sequence[tuple[np.ndarray, np.ndarray]],
        *,
        group: str,
        config: ReconConfig,
        activation: str,
        output: str,
        observation: str = "default",
        obs_norm: Mapping[str, Any] | None = None,
        normalize_actions: bool | None = None,
        metadata: Mapping[str, Any] | None = None,
        name: str = "policy",
        residual: Mapping[str, Any] | None = None,
    ) -> None:
        self.name = name
        self.residual = None if residual is None else dict(residual)
        self.layers = [(np.asarray(w), np.asarray(b)) for w, b in layers]
        self.group, self.config = group, config
        self.activation, self.output, self.observation = activation, output, observation
        self.normalize_actions = bool(normalize_actions)
        #: whether the action units were chosen (normalize_actions given, or for_env); a
        #: policy whose units nobody chose acts in physical units and warns once
        self.units_chosen = normalize_actions is not None
        self._units_warned = False
        self.obs_dim = int(self.layers[0][0].shape[1])
        self.act_dim = int(self.layers[-1][0].shape[0])
        self.metadata = dict(metadata or {})
        self.obs_norm = None if obs_norm is None else dict(obs_norm)
        if self.obs_norm is not None:
            self._mean = np.asarray(self.obs_norm["mean"], dtype=np.float64)
            self._scale = np.sqrt(
                np.asarray(self.obs_norm["var"], dtype=np.float64) + float(self.obs_norm["epsilon"])
            )
            self._clip = float(self.obs_norm["clip"])
        self.input_dim = input_obs_dim(observation, group, config)
        # the observation hook whose rows predict() takes ("default" unless the transform
        # needs more, e.g. "uav_delay" for "uav_body_delay": recon_env.task.body_frame)
        self.input_observation = input_observation(observation) if group == "uav" else "default"
        self._lo, self._hi = observation_limits(observation, group, config)
        self.action_scale = action_scale(config, group)
        #: set by :meth:`for_env`: the number of agents of a joint row (a team view), and the
        #: agent names :meth:`act` answers for (a PettingZoo env)
        self.joint: int | None = None
        self.agents: tuple[str, ...] | None = None

    # ------------------------------------------------------------------ what it needs
    @property
    def observation_fn(self) -> str:
        """The observation hook whose rows this policy acts from (``"default"``, or
        ``"uav_delay"`` for a policy trained on ``"uav_body_delay"``): build an environment
        for it with ``observation_fn=policy.observation_fn``."""
        return self.input_observation

    @property
    def law_versions(self) -> dict[str, str]:
        """The reference law versions recorded in the policy file (the first versions for a
        file that records none: module doc)."""
        return dict(self.metadata.get("reference_laws") or FIRST_LAW_VERSIONS)

    @property
    def units(self) -> str:
        """``"normalized"`` (actions in [-1, 1]) or ``"physical"`` (rad/s, m/s^2)."""
        return "normalized" if self.normalize_actions else "physical"

    def mismatch(self, config: ReconConfig, group: str, observation_fn: Any = None) -> str | None:
        """None if this policy can act for ``group`` of ``config`` (from the rows of the
        observation hook ``observation_fn``, a hook object or registered name; None: the hook
        it needs, :attr:`observation_fn`), else the reason why not."""
        if group != self.group:
            return f"it is a {self.group} policy, not a {group} policy"
        own = {"observation": self.observation, "group": self.group, "obs_dim": self.obs_dim}
        try:
            _check_obs_dim(self.name, own, _as_config(config), "this configuration")
        except ValueError as exc:
            text = str(exc).removeprefix(f"{self.name}: ")
            return f"{text} (N = {config.n_ugv} UGVs, M = {config.n_uav} UAVs)"
        if observation_fn is not None and not _gives_rows(
            observation_fn, self.input_observation, group
        ):
            have = observation_fn if isinstance(observation_fn, str) else _hook_name(observation_fn)
            return (
                f"it acts from the {self.input_observation!r} {group} observation, the "
                f"environment gives {have!r}: build it with "
                f"observation_fn={self.input_observation!r}"
            )
        return None

    def actor(self, config: ReconConfig, group: str, seeds: Sequence[int]) -> Any:
        """The per-batch actor of :meth:`recon_env.task.policy.Policy.actor`: physical actions
        computed as every environment applies this policy's actions (the float32 action in
        [-1, 1], scaled by the bound in float64: the same bits as the PettingZoo env, the
        Gymnasium views, the VecEnv and training's evaluation), in ``config``."""
        acting = self.for_config(config, normalize_actions=True)
        return predict_actor(acting, action_scale(config, self.group))

    def for_env(self, env: Any) -> MLPPolicy:
        """This policy fitted to ``env``: its configuration, action units
        (``normalize_actions``) and, for a Gymnasium team view, its joint rows (M observations
        concatenated in, M actions out). ``env``: a PettingZoo env (``parallel_env``,
        ``Recon-v0``/``v1``, the AEC form), a Gymnasium view (through ``gymnasium.make``'s
        wrappers; wrappers that change observations or actions are refused), the SB3
        :class:`recon_env.envs.sb3.ReconVecEnv` (also under ``VecMonitor``) or the TorchRL env.

        Raises ``ValueError`` saying what to change when the policy cannot act there: its
        group is not a learner, the environment's observation hook is not the one it acts
        from (:attr:`observation_fn`), or the observation width differs. For a PettingZoo env
        :meth:`act` maps the observation dict to the actions of the policy's agents."""
        fit = _env_fit(env)
        where = f"{self.name}: cannot act in {fit['what']}"
        if self.group not in fit["groups"]:
            raise ValueError(
                f"{where}: it is a {self.group} policy and the environment's learners are "
                f"{tuple(fit['groups'])} (build it with learners including {self.group!r})"
            )
        reason = self.mismatch(fit["config"], self.group, fit["observation_fn"])
        if reason is not None:
            raise ValueError(f"{where}: {reason}")
        fitted = self.for_config(fit["config"], normalize_actions=fit["normalize_actions"])
        fitted.joint = fit["joint"]
        names = fit["agents"].get(self.group)
        fitted.agents = None if names is None else tuple(names)
        return fitted

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_folder(
        cls,
        path: str | Path,
        config: ReconConfig | None = None,
        *,
        normalize_actions: bool | None = None,
        allow_law_change: bool = False,
    ) -> MLPPolicy:
        """:func:`load_policy` (an instance of ``cls``)."""
        from safetensors.numpy import load_file

        p = Path(path)
        folder = p.parent if p.name == POLICY_JSON and not p.is_dir() else p
        meta = read_policy_json(folder)
        file = folder / POLICY_JSON
        try:
            own = config_from_json(meta["config"])
        except (TypeError, ValueError) as exc:
            raise ValueError(f'{file}: "config": {exc}') from exc
        cfg = own if config is None else _as_config(config)
        whose = "its configuration" if config is None else "this configuration"
        _check_obs_dim(file, meta, cfg, whose)
        wfile = folder / WEIGHTS
        if not wfile.is_file():
            _fail(wfile, "does not exist")
        try:
            tensors = load_file(str(wfile))
        except Exception as exc:  # SafetensorError, OSError, ...: a truncated or foreign file
            raise ValueError(f"{wfile}: cannot read the weights: {exc}") from exc
        names = _tensor_names(meta)
        expected = {n for pair in names for n in pair}
        if set(tensors) != expected:
            missing, extra = sorted(expected - set(tensors)), sorted(set(tensors) - expected)
            _fail(wfile, f"tensors do not match {file} (missing {missing}, unexpected {extra})")
        if meta.get("network") is not None:  # a set policy (the set-layer part below)
            layers = _check_set_layers(wfile, meta, [(tensors[w], tensors[b]) for w, b in names])
            return SetPolicy._build(meta, layers, cfg, normalize_actions, str(folder))
        layers = _check_layers(wfile, [(tensors[w], tensors[b]) for w, b in names], meta["obs_dim"])
        widths = [int(w.shape[0]) for w, _ in layers]
        if widths != [*meta["hidden"], meta["act_dim"]]:
            _fail(wfile, f"layer widths {widths} differ from hidden + act_dim in {file}")
        _check_law(file, meta, allow_law_change)
        return cls._build(meta, layers, cfg, normalize_actions, str(folder))

    @classmethod
    def from_fields(
        cls,
        fields: Mapping[str, Any],
        config: ReconConfig | None = None,
        *,
        normalize_actions: bool | None = None,
        name: str = "policy",
        allow_law_change: bool = False,
    ) -> MLPPolicy:
        """A policy from :func:`save_policy`'s arguments, in memory, with the same checks
        (fields without a configuration take ``config``; the reference law versions, the
        module doc)."""
        if config is not None and fields.get("config") is None:
            fields = {**fields, "config": _as_config(config)}
        meta, layers, own = _describe(name, **fields)
        cfg = own if config is None else _as_config(config)
        if config is not None:
            _check_obs_dim(name, meta, cfg, "this configuration")
        _check_law(name, meta, allow_law_change)
        kind = SetPolicy if meta.get("network") is not None else cls
        return kind._build(meta, layers, cfg, normalize_actions, name)

    @classmethod
    def _build(cls, meta, layers, cfg, normalize_actions, name) -> MLPPolicy:
        kw = _built_from(meta, cfg, normalize_actions, name)
        return cls(layers, residual=meta.get("residual"), **kw)

    def _network(self) -> dict[str, Any]:
        """The keywords that describe the network (of the constructor and :func:`save_policy`)."""
        names = ("layers", "group", "activation", "output", "observation", "obs_norm", "residual")
        return {name: getattr(self, name) for name in names}

    def for_config(
        self, config: ReconConfig, *, normalize_actions: bool | None = None
    ) -> MLPPolicy:
        """The same network acting in ``config`` (its observation must have the width the
        policy was trained on; ValueError names the policy otherwise)."""
        own = {"observation": self.observation, "group": self.group, "obs_dim": self.obs_dim}
        _check_obs_dim(self.name, own, _as_config(config), "this configuration")
        return type(self)(
            **self._network(),
            config=config,
            normalize_actions=(
                (self.normalize_actions if self.units_chosen else None)
                if normalize_actions is None
                else normalize_actions
            ),
            metadata=self.metadata,
            name=self.name,
        )

    def save(self, path: str | Path) -> Path:
        """Write this policy as a policy folder (:func:`save_policy`)."""
        m = self.metadata
        return save_policy(
            path,
            **self._network(),
            config=config_from_json(m["config"]) if "config" in m else self.config,
            algorithm=m.get("algorithm", ""),
            training=m.get("training"),
            reference_laws=self.law_versions,
        )

    # ------------------------------------------------------------------ acting
    def features(self, observation: np.ndarray) -> np.ndarray:
        """Input observation (..., D) (the default one, or that of :attr:`input_observation`)
        -> what the network sees (..., obs_dim), float32."""
        obs = np.asarray(observation)
        if obs.ndim == 0 or obs.shape[-1] != self.input_dim:
            raise ValueError(
                f"{self.name}: expects the {self.input_observation} {self.group} observation of "
                f"width "
                f"{self.input_dim} in its last axis, got shape {obs.shape}"
            )
        x = OBS_TRANSFORMS[self.observation](self.group, obs, self.config)
        x = np.clip(x, self._lo, self._hi)  # the Box the VecEnv clipped into in training
        if self.obs_norm is not None:
            x = np.clip((x - self._mean) / self._scale, -self._clip, self._clip)
        return x.astype(np.float32)

    def forward(self, x: np.ndarray) -> np.ndarray:
        """The network on features (..., obs_dim) -> actions in [-1, 1] (..., act_dim): the
        same bits on every CPU and for every batch shape (a fixed order of arithmetic instead of
        a BLAS kernel and numpy's SIMD tanh chosen per CPU: :mod:`recon_env.sim.kernels.mlp`)."""
        from recon_env.sim.kernels.mlp import mlp_forward

        return mlp_forward(x, self.layers, self.activation, self.output)

    def _actions(self, obs: np.ndarray) -> np.ndarray:
        if self.joint is not None:  # a team view's joint row: n observations, n actions
            n = self.joint
            if obs.ndim == 0 or obs.shape[-1] != n * self.input_dim:
                raise ValueError(
                    f"{self.name}: expects the joint row of {n} {self.group} observations of "
                    f"width {self.input_dim} ({n * self.input_dim} values) in its last axis, "
                    f"got shape {obs.shape}"
                )
            rows = obs.reshape(*obs.shape[:-1], n, self.input_dim)
            return self._row_actions(rows).reshape(*obs.shape[:-1], n * self.act_dim)
        return self._row_actions(obs)

    def _row_actions(self, obs: np.ndarray) -> np.ndarray:
        act = self.forward(self.features(obs)).astype(np.float64)
        if self.residual is not None:
            act = residual_action(self._reference(obs), act, self.residual)
        if not self.normalize_actions:
            if not self.units_chosen and not self._units_warned:
                self._units_warned = True
                warnings.warn(
                    f"{self.name}: acting in physical units (rad/s, m/s^2) because no action "
                    "units were chosen; an environment with actions in [-1, 1] (Recon-v1, the "
                    "Gymnasium views, the VecEnv, TorchRL) clips them: fit the policy with "
                    "policy.for_env(env), or load it with normalize_actions=True/False",
                    UserWarning,
                    stacklevel=4,
                )
            act = act * self.action_scale
        return act.astype(action_dtype(obs))

    def _reference(self, obs: np.ndarray) -> np.ndarray:
        """The reference action of a residual policy in units of the action bound."""
        return reference_action(self.group, obs, self.config) / self.action_scale

    def act(self, observations: Any) -> Any:
        """Actions for a PettingZoo observation dict (a dict of the actions of this policy's
        agents among its keys: those of its group, or the agents :meth:`for_env` found), or
        for an array (``predict(observations)[0]``)."""
        if not isinstance(observations, Mapping):
            return self.predict(observations)[0]
        mine = [
            a
            for a in observations
            if (a in self.agents if self.agents is not None else a.startswith(f"{self.group}_"))
        ]
        if not mine:
            return {}
        acts = self.predict(np.stack([np.asarray(observations[a]) for a in mine]))[0]
        return dict(zip(mine, acts, strict=True))

    def __repr__(self) -> str:
        hidden = [int(w.shape[0]) for w, _ in self.layers[:-1]]
        return (
            f"{type(self).__name__}({self.name!r}, group={self.group!r}, "
            f"observation={self.observation!r}, obs_dim={self.obs_dim}, hidden={hidden}, "
            f"act_dim={self.act_dim}, units={self.units!r})"
        )


# ---------------------------------------------------------------------- set policies
#: the observation hook a set policy acts from (recon_env.task.set_observations) and its layer kinds
SET_OBSERVATION = "set"
#: the set observations by the frame of their UAV rows (the network's "frame")
SET_OBSERVATIONS = dict(HOOKS)
SET_KINDS = ("deepsets",)
SET_POOLS = ("mean",)


class SetPolicy(MLPPolicy):
    """A permutation-invariant policy acting from the size-invariant ``"set"`` observation
    (:mod:`recon_env.task.set_observations`), so one file acts for any N, M and graph.

    ``policy.json`` carries ``"observation": "set"`` and ``"network": {"kind": "deepsets",
    "pool": "mean", "own_dim": A, "slot_dim": F, "slots": K, "phi": [widths]}``; the weights
    file holds ``phi.<i>.weight``/``.bias`` (each slot's F features through these layers,
    every one followed by ``activation``) besides the MLP's ``hidden.<i>`` and ``out`` (rho,
    on the own features and the masked mean of phi over the slots). ``obs_norm``, when
    present, must be tied: the same statistics for every slot, and the mask columns left as
    they are (mean 0, var 1), so that the normalization keeps the invariance. The forward is
    :func:`recon_env.sim.kernels.mlp.set_forward` (the same bits on every CPU, exactly invariant
    under permutations of the slots; padded slots change nothing). Attributes as
    :class:`MLPPolicy`, plus ``phi`` ([(W, b), ...]) and ``network`` (the description).
    """

    def __init__(
        self,
        layers: Sequence[tuple[np.ndarray, np.ndarray]],
        *,
        phi: Sequence[tuple[np.ndarray, np.ndarray]],
        network: Mapping[str, Any],
        **fields: Any,
    ) -> None:
        from recon_env.task.set_observations import SetObservation

        frame = network.get("frame") if isinstance(network, Mapping) else None
        if fields.get("residual") is not None and (
            fields.get("group") != "uav" or frame not in REFERENCE_FRAMES
        ):
            raise ValueError(
                f"{fields.get('name', 'policy')}: a residual set policy is a UAV policy on the "
                f"frames {REFERENCE_FRAMES} (their rows carry the reference), got group "
                f"{fields.get('group')!r} and frame {frame!r}"
            )
        super().__init__(layers, **fields)
        self.phi = [(np.asarray(w), np.asarray(b)) for w, b in phi]
        self.network = dict(network)
        net = self.network
        self.dims = (int(net["own_dim"]), int(net["slot_dim"]), int(net["slots"]))
        self.obs_dim = self.input_dim = _set_width(net)
        self.input_observation = SET_OBSERVATIONS[net["frame"]]
        other = "uav" if self.group == "ugv" else "ugv"
        self._hook = SetObservation(
            **{f"{self.group}_slots": self.dims[2], f"{other}_slots": _default_slots(other)},
            uav_frame=net["frame"],
        )
        box = self._hook.spaces(self.config)[self.group]
        self._lo, self._hi = box.low, box.high

    @classmethod
    def _build(cls, meta, layers, cfg, normalize_actions, name) -> SetPolicy:
        n_phi = len(meta["network"]["phi"])
        kw = _built_from(meta, cfg, normalize_actions, name)
        return cls(layers[n_phi:], phi=layers[:n_phi], network=meta["network"],
                   residual=meta.get("residual"), **kw)  # fmt: skip

    @property
    def observation_fn(self) -> Any:
        """The hook this policy acts from: ``"set"`` (or a
        :class:`recon_env.task.set_observations.SetObservation` with its slot count, when that is
        not the default)."""
        K = self.dims[2]
        return self.input_observation if _default_slots(self.group) == K else self._hook

    def _network(self) -> dict[str, Any]:
        out = super()._network()
        out.update(phi=self.phi, network=self.network)
        return out

    def mismatch(self, config: ReconConfig, group: str, observation_fn: Any = None) -> str | None:
        """None if this policy can act for ``group`` (any configuration: the width does not
        depend on it) from the rows of ``observation_fn``, else the reason why not."""
        from recon_env.task.hooks import resolve_observation_fn
        from recon_env.task.set_observations import SetObservation

        if group != self.group:
            return f"it is a {self.group} policy, not a {group} policy"
        _as_config(config)
        if observation_fn is None:
            return None
        hook = (
            resolve_observation_fn(observation_fn)
            if isinstance(observation_fn, str)
            else (observation_fn)
        )
        K = self.dims[2]
        frame = self.network["frame"]
        if (
            not isinstance(hook, SetObservation)
            or hook.slots[group] != K
            or (group == "uav" and hook.uav_frame != frame)
        ):
            have = observation_fn if isinstance(observation_fn, str) else _hook_name(hook)
            return (
                f"it acts from the set observation with {K} {group} slots, the environment "
                f"gives {have!r}: build it with observation_fn=SetObservation({group}_slots={K})"
                + (' (or "set")' if _default_slots(group) == K else "")
            )
        return None

    def for_config(
        self, config: ReconConfig, *, normalize_actions: bool | None = None
    ) -> SetPolicy:
        """The same network acting in ``config`` (any team size)."""
        return type(self)(
            **self._network(),
            config=_as_config(config),
            normalize_actions=(
                (self.normalize_actions if self.units_chosen else None)
                if normalize_actions is None
                else normalize_actions
            ),
            metadata=self.metadata,
            name=self.name,
        )

    def features(self, observation: np.ndarray) -> np.ndarray:
        """Set rows (..., A + K F + K) -> what the network sees: clipped into the hook's Box
        (as the environments clip) and normalized, float32."""
        obs = np.asarray(observation)
        if obs.ndim == 0 or obs.shape[-1] != self.input_dim:
            raise ValueError(
                f"{self.name}: expects the set {self.group} observation of width "
                f"{self.input_dim} in its last axis, got shape {obs.shape}"
            )
        x = np.clip(np.asarray(obs, dtype=np.float64), self._lo, self._hi)
        if self.obs_norm is not None:
            x = np.clip((x - self._mean) / self._scale, -self._clip, self._clip)
        return x.astype(np.float32)

    def _reference(self, obs: np.ndarray) -> np.ndarray:
        """The reference of a residual set policy: the ``ref`` column of its rows."""
        return set_reference(self.group, obs, self.network["frame"], self.dims[2])

    def forward(self, x: np.ndarray) -> np.ndarray:
        """The set network on features (..., obs_dim) -> actions in [-1, 1] (..., act_dim)
        (:func:`recon_env.sim.kernels.mlp.set_forward`)."""
        from recon_env.sim.kernels.mlp import set_forward

        return set_forward(x, *self.dims, self.phi, self.layers, self.activation, self.output)

    def __repr__(self) -> str:
        return (
            f"SetPolicy({self.name!r}, group={self.group!r}, slots={self.dims[2]}, "
            f"phi={[int(w.shape[0]) for w, _ in self.phi]}, "
            f"rho={[int(w.shape[0]) for w, _ in self.layers[:-1]]}, units={self.units!r})"
        )


def _default_slots(group: str) -> int:
    from recon_env.task.set_observations import DEFAULT_SLOTS

    return DEFAULT_SLOTS[group]


def _set_width(net: Mapping[str, Any]) -> int:
    return int(net["own_dim"]) + int(net["slots"]) * (int(net["slot_dim"]) + 1)


def _tensor_names(meta: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The weight file's tensor names, in the order of the layers: a set policy's phi
    layers first, then the MLP's (:func:`_layer_names`)."""
    net = meta.get("network")
    phi = (
        []
        if net is None
        else [(f"phi.{i}.weight", f"phi.{i}.bias") for i in range(len(net["phi"]))]
    )
    return phi + _layer_names(len(meta["hidden"]))


def _network_json(network: Mapping[str, Any], phi: Sequence[tuple[np.ndarray, np.ndarray]]) -> dict:
    """The ``"network"`` entry of a set policy from its description and phi's layers."""
    if not isinstance(network, Mapping):
        raise ValueError(f"network must be a mapping, got {type(network).__name__}")
    keys = ("kind", "pool", "frame", "own_dim", "slot_dim", "slots")
    return {**{k: network.get(k) for k in keys}, "phi": [int(w.shape[0]) for w, _ in phi]}


def _check_network(where: Any, meta: Mapping[str, Any]) -> None:
    """A set policy's ``"network"`` entry and its agreement with the rest of policy.json."""
    from recon_env.task.set_observations import MAX_SLOTS, set_dims

    net, group = meta.get("network"), meta["group"]
    keys = {"kind", "pool", "frame", "own_dim", "slot_dim", "slots", "phi"}
    if not isinstance(net, Mapping) or set(net) != keys:
        _fail(where, f'"network" must be {{{", ".join(sorted(keys))}}}')
    if net["frame"] not in SET_OBSERVATIONS:
        _fail(where, f'"network.frame" must be one of {sorted(SET_OBSERVATIONS)}, got '
              f"{net['frame']!r}")  # fmt: skip
    want = SET_OBSERVATIONS[net["frame"]]
    if meta.get("observation") != want:
        _fail(where, f'a "network" of frame {net["frame"]!r} needs "observation": "{want}"')
    if net["kind"] not in SET_KINDS:
        _fail(where, f'"network.kind" must be one of {SET_KINDS}, got {net["kind"]!r}')
    if net["pool"] not in SET_POOLS:
        _fail(where, f'"network.pool" must be one of {SET_POOLS}, got {net["pool"]!r}')
    K = _int(where, "network.slots", net["slots"])
    if K > MAX_SLOTS:
        _fail(where, f'"network.slots" must be at most {MAX_SLOTS}, got {K}')
    A, F, _ = set_dims(group, K, net["frame"])
    if (
        net["own_dim"] != A
        or net["slot_dim"] != F
        or type(net["own_dim"]) is not int
        or (type(net["slot_dim"]) is not int)
    ):
        _fail(where, f'"network" own_dim/slot_dim must be {A}/{F} for the {group} set rows, '
              f"got {net['own_dim']!r}/{net['slot_dim']!r}")  # fmt: skip
    if not isinstance(net["phi"], list) or not net["phi"]:
        _fail(where, '"network.phi" must be a non-empty list of layer widths')
    for h in net["phi"]:
        _int(where, "network.phi", h)
    width = _set_width(net)
    if meta["obs_dim"] != width:
        _fail(where, f'"obs_dim" is {meta["obs_dim"]}, the set rows have {width} values')
    norm = meta.get("obs_norm")
    if norm is not None:  # tied statistics keep the invariance
        for key, neutral in (("mean", 0.0), ("var", 1.0)):
            v = np.asarray(norm[key], dtype=np.float64)
            slots = v[A : A + K * F].reshape(K, F)
            if not (slots == slots[:1]).all():
                _fail(where, f'"obs_norm.{key}" must be the same for every slot (tied)')
            if not (v[A + K * F :] == neutral).all():
                _fail(where, f'"obs_norm.{key}" of the mask columns must be {neutral}')


def _check_set_layers(
    where: Any, meta: Mapping[str, Any], layers: Sequence[tuple[Any, Any]]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """A set policy's layers (phi's, then rho's) against its ``"network"`` entry."""
    net = meta["network"]
    n_phi = len(net["phi"])
    phi = _check_layers(where, layers[:n_phi], net["slot_dim"])
    rho = _check_layers(where, layers[n_phi:], net["own_dim"] + net["phi"][-1])
    if [int(w.shape[0]) for w, _ in phi] != net["phi"]:
        _fail(where, f"phi layer widths differ from network.phi {net['phi']}")
    if [int(w.shape[0]) for w, _ in rho] != [*meta["hidden"], meta["act_dim"]]:
        _fail(where, "rho layer widths differ from hidden + act_dim")
    return [*phi, *rho]


# ---------------------------------------------------------------------- fitting to environments
def _hook_name(hook: Any) -> str:
    """The registered name of an observation hook object (else its class name)."""
    from recon_env.task.hooks import OBSERVATIONS

    for name, entry in OBSERVATIONS.items():
        if isinstance(entry.factory, type) and type(hook) is entry.factory:
            return name
    return "default" if type(hook).__name__ == "OnBoardObservation" else type(hook).__name__


def _gives_rows(hook: Any, needed: str, group: str) -> bool:
    """Whether the observation hook ``hook`` (object or name) gives ``group`` the rows of the
    registered hook ``needed`` (the UAV-row hooks pass the default UGV rows through)."""
    from recon_env.task.body_frame import _UAVRowObservation
    from recon_env.task.hooks import resolve_observation_fn

    obj = resolve_observation_fn(hook) if isinstance(hook, str) or hook is None else hook
    want = resolve_observation_fn(needed)
    if type(obj) is type(want):
        return True
    return group == "ugv" and needed == "default" and isinstance(obj, _UAVRowObservation)


#: SB3 VecEnv wrappers that change neither observations nor actions
_VEC_WRAPPERS_KEPT = ("VecMonitor", "VecCheckNan")


def _env_fit(env: Any) -> dict[str, Any]:
    """What :meth:`MLPPolicy.for_env` needs of ``env``: config, learner groups, observation
    hook, action units, joint width (team views), agent names; ValueError otherwise. Every
    entry point answers through its ``policy_fit()``; the wrappers that change nothing are
    looked through."""
    from recon_env.task.team import BatchedTeam

    outer = env
    import gymnasium

    while isinstance(env, gymnasium.Wrapper):  # gymnasium.make's wrappers, and the user's
        changed = env.observation_space != env.env.observation_space or (
            env.action_space != env.env.action_space
        )
        if isinstance(env, gymnasium.ObservationWrapper | gymnasium.ActionWrapper) or changed:
            raise ValueError(
                f"for_env: the wrapper {type(env).__name__} changes the observations or actions "
                "the policy sees; fit the policy to the environment inside it, and give it "
                "that environment's observations"
            )
        env = env.env
    while hasattr(env, "venv"):  # SB3's VecEnvWrapper: only those that change nothing
        if type(env).__name__ not in _VEC_WRAPPERS_KEPT:
            raise ValueError(
                f"for_env: the wrapper {type(env).__name__} changes the observations or actions "
                "the policy sees (or may); fit the policy to the VecEnv inside it, and give it "
                "that VecEnv's observations"
            )
        env = env.venv
    if not callable(getattr(env, "policy_fit", None)) and callable(
        getattr(getattr(env, "unwrapped", None), "policy_fit", None)
    ):
        env = env.unwrapped  # PettingZoo's AEC form and its order-enforcing wrapper
    if isinstance(env, BatchedTeam):
        fit = {"team": env, "what": "the BatchedTeam", "agents": {}, "joint": None}
    elif callable(getattr(env, "policy_fit", None)):
        fit = env.policy_fit()
    else:
        raise ValueError(
            f"for_env: {type(outer).__name__} is not a recon-env environment (a PettingZoo env, "
            "a Gymnasium view, the SB3 VecEnv or the TorchRL env); use "
            "for_config(config, normalize_actions=...) and the observation hook "
            "policy.observation_fn"
        )
    team = fit["team"]
    base: dict[str, Any] = {"joint": fit["joint"], "agents": fit["agents"]}
    base.update(
        what=fit["what"],
        config=team.config,
        groups=tuple(team.learners),
        observation_fn=team.observation_fn,
        normalize_actions=bool(team.normalize_actions),
    )
    return base


def residual_action(ref: np.ndarray, y: np.ndarray, residual: Mapping[str, Any]) -> np.ndarray:
    """The loader rule (module doc): reference ``ref`` and correction ``y`` in units of the
    action bound -> the action in [-1, 1]."""
    s = float(residual["scale"])
    if residual.get("mode", "add") == "gain":
        return np.clip(ref * (1.0 + s * y), -1.0, 1.0)
    return np.clip(ref + s * y, -1.0, 1.0)


def reference_action(group: str, obs: np.ndarray, config: ReconConfig) -> np.ndarray:
    """The reference controller's physical action (..., act_dim) from default observations
    (..., D), or rows that start with them (``"uav_delay"``'s): what a residual policy adds
    its correction to (UGV accelerations clipped to +-alpha_max, as the reference policy flies
    them)."""
    from recon_env.task.controllers import ugv_action_from_obs
    from recon_env.task.set_observations import uav_reference_rate

    obs = np.asarray(obs, dtype=np.float64)
    if group == "ugv":
        a = ugv_action_from_obs(obs, config)
        return np.clip(a, -config.alpha_max, config.alpha_max)
    D = default_obs_dim("uav", config)  # "uav_delay" rows hold the default layout first
    return uav_reference_rate(obs[..., :D], config)[..., None]  # the CPA trigger (module doc)


# ---------------------------------------------------------------------- checks
def _as_config(config: Any) -> ReconConfig:
    if not isinstance(config, ReconConfig):
        raise TypeError(f"config must be a ReconConfig, got {type(config).__name__}")
    return config


def _fail(where: Any, reason: str) -> None:
    raise ValueError(f"{where}: {reason}")


def _int(where: Any, name: str, v: Any, low: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        _fail(where, f'"{name}" must be an integer >= {low}, got {v!r}')
    return v


def _check_header(where: Any, meta: Mapping[str, Any]) -> None:
    """Everything in policy.json that does not need the weights or a configuration."""
    if meta.get("format") != FORMAT:
        _fail(where, f'not a recon-env policy file ("format" is {meta.get("format")!r})')
    version = meta.get("version")
    if type(version) is not int or version != VERSION:  # not true, not 1.0
        _fail(where, f'unsupported "version" {meta.get("version")!r} (this reader: {VERSION})')
    group = meta.get("group")
    if group not in ACT_DIM:
        _fail(where, f'"group" must be one of {sorted(ACT_DIM)}, got {group!r}')
    if meta.get("observation") in SET_OBSERVATIONS.values() and "network" not in meta:
        _fail(where, f'"observation": {meta["observation"]!r} needs a "network" entry (a set '
              "policy: its phi layers and network description)")  # fmt: skip
    if meta.get("observation") not in OBS_TRANSFORMS and "network" not in meta:
        _fail(
            where,
            f'"observation" must be one of {sorted(OBS_TRANSFORMS)}, '
            f"got {meta.get('observation')!r}",
        )
    if meta.get("activation") not in ACTIVATIONS:
        _fail(where, f'"activation" must be one of {ACTIVATIONS}, got {meta.get("activation")!r}')
    if meta.get("output") not in OUTPUTS:
        _fail(where, f'"output" must be one of {OUTPUTS}, got {meta.get("output")!r}')
    obs_dim = _int(where, "obs_dim", meta.get("obs_dim"))
    act_dim = _int(where, "act_dim", meta.get("act_dim"))
    if act_dim != ACT_DIM[group]:
        _fail(where, f'"act_dim" is {act_dim}, but a {group} acts with {ACT_DIM[group]}')
    hidden = meta.get("hidden")
    if not isinstance(hidden, list):
        _fail(where, f'"hidden" must be a list of layer widths, got {hidden!r}')
    for h in hidden:
        _int(where, "hidden", h)
    norm = meta.get("obs_norm")
    if norm is not None:
        if not isinstance(norm, Mapping) or set(norm) != {"mean", "var", "clip", "epsilon"}:
            _fail(where, '"obs_norm" must be null or {"mean", "var", "clip", "epsilon"}')
        for key in ("mean", "var"):
            v = norm[key]
            ok = isinstance(v, list) and all(
                isinstance(x, int | float) and not isinstance(x, bool) for x in v
            )
            arr = np.asarray(v, dtype=np.float64) if ok else None
            if arr is None or arr.shape != (obs_dim,) or not np.isfinite(arr).all():
                _fail(where, f'"obs_norm.{key}" must be {obs_dim} finite numbers')
            if key == "var" and (arr < 0).any():
                _fail(where, '"obs_norm.var" must be >= 0')
        for key in ("clip", "epsilon"):
            v = norm[key]
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not math.isfinite(v)
                or v <= 0
            ):
                _fail(where, f'"obs_norm.{key}" must be a finite number > 0, got {v!r}')
    if not isinstance(meta.get("config"), Mapping):
        _fail(where, '"config" must be an object of ReconConfig fields')
    if not isinstance(meta.get("algorithm", ""), str):
        _fail(where, '"algorithm" must be a string')
    if not isinstance(meta.get("training", {}), Mapping):
        _fail(where, '"training" must be an object')
    if "reference_laws" in meta:  # absent: an older file (module doc); null is refused
        if meta["reference_laws"] is None:
            _fail(where, '"reference_laws" must be an object, got null')
        reference_laws_of(where, meta["reference_laws"])
    if "network" in meta:
        _check_network(where, meta)
    res = meta.get("residual")
    if res is not None:
        scale = res.get("scale") if isinstance(res, Mapping) else None
        if (
            not isinstance(res, Mapping)
            or not {"reference", "scale"} <= set(res) <= {"reference", "scale", "mode"}
            or res["reference"] not in RESIDUAL_REFERENCES
            or res.get("mode", "add") not in RESIDUAL_MODES
            or isinstance(scale, bool)
            or not isinstance(scale, int | float)
            or not math.isfinite(scale)
            or scale <= 0
        ):
            _fail(
                where,
                f'"residual" must be null or {{"reference": one of {RESIDUAL_REFERENCES}, '
                f'"scale": a finite number > 0, "mode": one of {RESIDUAL_MODES}}}, got {res!r}',
            )


def reference_laws_of(where: Any, laws: Any) -> dict[str, str]:
    """The checked ``"reference_laws"`` entry: ``{"ugv": version, "uav": version}``, each a
    short ASCII name (:data:`recon_env.policies.versions.LAW_VERSION_PATTERN`); None gives this
    code's versions."""
    if laws is None:
        return reference_laws()
    want = sorted(FIRST_LAW_VERSIONS)
    if not isinstance(laws, Mapping) or set(laws) != set(want):
        if isinstance(laws, Mapping):
            keys = [repr(k)[:40] for k in list(laws)[:5]]
            got = f"the keys [{', '.join(keys)}{', ...' if len(laws) > 5 else ''}]"
        else:
            got = type(laws).__name__
        _fail(where, f'"reference_laws" must be an object with the keys {want}, got {got}')
    for group in want:
        v = laws[group]
        if not isinstance(v, str) or not LAW_VERSION_PATTERN.fullmatch(v):
            shown = repr(v) if len(repr(v)) <= 80 else repr(v)[:77] + "..."
            _fail(
                where,
                f'"reference_laws.{group}" must be a version name (letters, digits, ".", "_", '
                f'"-"; at most 64 characters), got {shown}',
            )
    return {g: laws[g] for g in reference_laws()}  # the writer's order: a re-save is the same


def _check_law(where: Any, meta: Mapping[str, Any], allow_law_change: bool) -> None:
    """A residual policy flies around its group's reference law: refuse (or, with
    ``allow_law_change``, warn) when the version it records is not this code's."""
    if meta.get("residual") is None:
        return
    group = meta["group"]
    current = reference_laws()[group]
    recorded = meta.get("reference_laws")
    own = (recorded or FIRST_LAW_VERSIONS)[group]
    assumed = "" if recorded else " (assumed: the file records no reference law versions)"
    if own == current:
        if not recorded:
            warnings.warn(
                f"{where}: records no reference law versions; read as those of the first "
                f"record ({group}: {own!r}, this code's); save the policy again to record them",
                UserWarning,
                stacklevel=4,
            )
        return
    text = (
        f"{where}: a residual policy trained around the {group} reference law version "
        f"{own!r}{assumed}, and this code's law is version {current!r}"
    )
    if not allow_law_change:
        raise ValueError(
            f"{text}: it would act differently from how it was trained; retrain it, or load "
            "it with allow_law_change=True to fly it anyway"
        )
    warnings.warn(f"{text}; flying it anyway (allow_law_change=True)", UserWarning, stacklevel=4)


def _check_layers(
    where: Any, layers: Sequence[tuple[Any, Any]], obs_dim: int | None = None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Consistent (W (out, in), b (out,)) pairs of finite floats."""
    if len(layers) < 1:
        _fail(where, "a policy needs at least the output layer")
    out: list[tuple[np.ndarray, np.ndarray]] = []
    width = obs_dim
    for i, pair in enumerate(layers):
        label = "out" if i == len(layers) - 1 else f"hidden.{i}"
        if len(pair) != 2:
            _fail(where, f"layer {label}: needs (weight, bias)")
        w, b = np.asarray(pair[0]), np.asarray(pair[1])
        for t, kind in ((w, "weight"), (b, "bias")):
            if t.dtype.kind != "f":
                _fail(where, f"{label}.{kind}: floating-point values needed, got {t.dtype}")
            if not np.isfinite(t).all():
                _fail(where, f"{label}.{kind}: non-finite values")
        if w.ndim != 2 or w.shape[0] < 1 or w.shape[1] < 1:
            _fail(where, f"{label}.weight: shape (out, in) needed, got {w.shape}")
        if width is not None and w.shape[1] != width:
            _fail(where, f"{label}.weight has {w.shape[1]} inputs, expected {width}")
        if b.shape != (w.shape[0],):
            _fail(where, f"{label}.bias has shape {b.shape}, expected ({w.shape[0]},)")
        width = int(w.shape[0])
        out.append((w, b))
    return out


def _layer_names(n_hidden: int) -> list[tuple[str, str]]:
    return [(f"hidden.{i}.weight", f"hidden.{i}.bias") for i in range(n_hidden)] + [
        ("out.weight", "out.bias")
    ]


def _check_obs_dim(where: Any, meta: Mapping[str, Any], config: ReconConfig, whose: str) -> None:
    if meta.get("network") is not None:
        return  # a set policy's width is that of its network at every size (_check_network)
    try:
        seen = transformed_obs_dim(meta["observation"], meta["group"], config)
    except Exception as exc:  # a transform that cannot run on this configuration
        raise ValueError(f"{where}: observation {meta['observation']!r}: {exc}") from exc
    if seen != meta["obs_dim"]:
        _fail(
            where,
            f"the policy observes {meta['obs_dim']} values, but the {meta['group']} "
            f"observation {meta['observation']!r} of {whose} gives {seen}",
        )


# ---------------------------------------------------------------------- save / load
def _describe(
    where: Any,
    *,
    group: str,
    layers: Sequence[tuple[np.ndarray, np.ndarray]],
    activation: str,
    output: str,
    observation: str = "default",
    obs_norm: Mapping[str, Any] | None = None,
    config: ReconConfig | Mapping[str, Any] | None = None,
    algorithm: str = "",
    training: Mapping[str, Any] | None = None,
    residual: Mapping[str, Any] | None = None,
    reference_laws: Mapping[str, Any] | None = None,
    phi: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
    network: Mapping[str, Any] | None = None,
) -> tuple[dict[str, Any], list[tuple[np.ndarray, np.ndarray]], ReconConfig]:
    """(policy.json contents, checked layers, configuration) of a policy; ValueError names
    ``where``.

    layers: the hidden layers then the output layer, each (W (out, in), b (out,)); their
    dtype is kept (float32 for torch-trained networks). obs_norm: None or {"mean", "var",
    "clip", "epsilon"} (VecNormalize's statistics). config: the ReconConfig trained on (None:
    the paper preset). residual: None, or {"reference": "analytic", "scale": s, "mode": "add"
    | "gain"} for a network trained as a correction around the reference controller (the
    module doc's loader rule). reference_laws: the law versions it was trained under (None:
    this code's, :func:`recon_env.policies.versions.reference_laws`; a re-saved policy keeps its
    own).
    """
    if (phi is None) != (network is None):
        _fail(where, "a set policy needs both phi (its slot layers) and network")
    checked = _check_layers(where, layers)
    if isinstance(config, ReconConfig):
        cfg = config
    else:
        try:
            cfg = config_from_json(config or {})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: config: {exc}") from exc
    norm = None
    if obs_norm is not None:
        try:
            norm = {
                "mean": [float(x) for x in np.asarray(obs_norm["mean"], np.float64).ravel()],
                "var": [float(x) for x in np.asarray(obs_norm["var"], np.float64).ravel()],
                "clip": float(obs_norm.get("clip", 10.0)),
                "epsilon": float(obs_norm.get("epsilon", 1e-8)),
            }
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: obs_norm: {exc}") from exc
    try:
        json.dumps(dict(training or {}), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: training is not JSON-safe: {exc}") from exc
    meta: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "group": group,
        "observation": observation,
        "obs_dim": int(checked[0][0].shape[1]),
        "act_dim": int(checked[-1][0].shape[0]),
        "hidden": [int(w.shape[0]) for w, _ in checked[:-1]],
        "activation": activation,
        "output": output,
        "obs_norm": norm,
        "config": config_to_json(cfg),
        "algorithm": str(algorithm),
        "training": dict(training or {}),
        "reference_laws": reference_laws_of(where, reference_laws),
    }
    if residual is not None:  # only residual policies carry the key
        meta["residual"] = dict(residual)
    if network is not None:  # a set policy: phi's layers first, then rho's (the MLP's)
        checked_phi = _check_layers(where, phi)
        meta["network"] = _network_json(network, checked_phi)
        meta["obs_dim"] = _set_width(meta["network"])
        _check_header(where, meta)
        return meta, _check_set_layers(where, meta, [*checked_phi, *checked]), cfg
    _check_header(where, meta)
    _check_obs_dim(where, meta, cfg, "its configuration")
    return meta, checked, cfg


def save_policy(path: str | Path, **fields: Any) -> Path:
    """Write a policy folder (``policy.json`` + ``weights.safetensors``) at ``path``.

    fields: the keywords of the policy (``group``, ``layers``, ``activation``, ``output``;
    ``observation="default"``, ``obs_norm=None``, ``config=None``, ``algorithm=""``,
    ``training=None``, ``residual=None``, ``reference_laws=None``: this code's law versions),
    as :meth:`MLPPolicy.from_fields` takes them
    (:func:`_describe`).
    Everything is checked before anything is written, and the files are replaced atomically.
    Returns the folder.
    """
    from safetensors.numpy import save

    path = Path(path)
    meta, checked, _ = _describe(f"save_policy({path})", **fields)
    tensors: dict[str, np.ndarray] = {}
    for (wn, bn), (w, b) in zip(_tensor_names(meta), checked, strict=True):
        tensors[wn], tensors[bn] = np.ascontiguousarray(w), np.ascontiguousarray(b)
    text = json.dumps(meta, indent=2, allow_nan=False) + "\n"
    path.mkdir(parents=True, exist_ok=True)
    tmp_w, tmp_j = path / f".{WEIGHTS}.tmp", path / f".{POLICY_JSON}.tmp"
    try:
        tmp_w.write_bytes(save(tensors, metadata={"format": FORMAT}))
        tmp_j.write_text(text)
        os.replace(tmp_w, path / WEIGHTS)
        os.replace(tmp_j, path / POLICY_JSON)
    finally:
        for tmp in (tmp_w, tmp_j):
            tmp.unlink(missing_ok=True)
    return path


def is_policy_folder(path: str | Path) -> bool:
    """True when ``path`` is a folder holding ``policy.json`` (or that file itself)."""
    p = Path(path)
    return (p.is_dir() and (p / POLICY_JSON).is_file()) or (p.name == POLICY_JSON and p.is_file())


def read_policy_json(path: str | Path) -> dict[str, Any]:
    """The checked contents of a policy folder's ``policy.json`` (no weights read); a file
    above :data:`MAX_POLICY_JSON_BYTES` is refused before it is read."""
    p = Path(path)
    file = p if p.name == POLICY_JSON and not p.is_dir() else p / POLICY_JSON
    if not file.is_file():
        what = "is not a policy folder" if p.exists() else "does not exist"
        _fail(p, f"{what} (a policy folder holds {POLICY_JSON} and {WEIGHTS})")
    try:
        with open(file, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            data = b"" if size > MAX_POLICY_JSON_BYTES else fh.read(MAX_POLICY_JSON_BYTES + 1)
    except OSError as exc:
        raise ValueError(f"{file}: cannot read the policy description: {exc}") from exc
    if size > MAX_POLICY_JSON_BYTES or len(data) > MAX_POLICY_JSON_BYTES:
        _fail(
            file,
            f"{max(size, len(data))} bytes; a policy description is at most "
            f"{MAX_POLICY_JSON_BYTES} bytes (MAX_POLICY_JSON_BYTES)",
        )
    try:
        meta = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{file}: cannot read the policy description: {exc}") from exc
    except RecursionError:
        _fail(file, "cannot read the policy description: nested too deeply")
    if not isinstance(meta, dict):
        _fail(file, f"must hold a JSON object, got {type(meta).__name__}")
    _check_header(file, meta)
    return meta


def pretrained_root() -> Path | None:
    """``baselines/pretrained``, found without importing ``baselines``; None without it."""
    spec = importlib.util.find_spec("baselines")  # a top-level name: located, not imported
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations))) / PRETRAINED


def pretrained_folder(name: str) -> Path | None:
    """The shipped policy folder called ``name``: ``baselines/pretrained/NAME`` (an alias of
    :data:`ALIASES` first replaced: ``"pretrained"`` is ``baselines/pretrained/uav-ppo``); None
    if there is none or ``name`` is not a name (:data:`NAME_PATTERN`: no path)."""
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        return None
    root = pretrained_root()
    if root is None:
        return None
    folder = root / ALIASES.get(name, name)
    return folder if is_policy_folder(folder) else None


def shipped_policies() -> list[str]:
    """The names of the shipped policies (the policy folders in ``baselines/pretrained/``, and
    each alias of :data:`ALIASES` whose policy is there), sorted."""
    root = pretrained_root()
    if root is None or not root.is_dir():
        return []
    names = [p.name for p in root.iterdir() if pretrained_folder(p.name) is not None]
    return sorted(names + [a for a, name in ALIASES.items() if name in names])


def unknown_name_hint(name: str) -> str:
    """``"shipped: a, b, c"`` and a ``did you mean`` for a misspelt shipped name."""
    names = shipped_policies()
    close = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
    guess = f"; did you mean {close[0]!r}?" if close else ""
    return f"shipped policies: {', '.join(names) or 'none'}{guess}"


def policy_location(spec: str | os.PathLike[str]) -> Path:
    """The policy folder (or ``policy.json``, or SB3 archive) a name or path stands for.

    A :class:`pathlib.Path` (any ``os.PathLike``) is a path. A string ``path:P`` is the path
    ``P`` taken literally; ``pretrained:NAME`` the shipped policy ``NAME``; a bare name
    (:data:`NAME_PATTERN`) the shipped policy of that name, unless a policy folder of that
    name is in the current directory too: then ``ValueError`` names both. Anything else is a
    path. A bare name that is neither raises ``ValueError`` listing the shipped policies.
    """
    if isinstance(spec, os.PathLike):
        return Path(spec)
    if not isinstance(spec, str):
        raise TypeError(f"a policy is a name or a path, got {type(spec).__name__}")
    if not spec.strip():
        raise ValueError("empty policy name or path")
    if spec.startswith(PATH_PREFIX):
        rest = spec[len(PATH_PREFIX) :]
        if not rest:
            raise ValueError(f"{spec!r}: {PATH_PREFIX}P needs a path P")
        return Path(rest)
    if spec.startswith(SHIPPED_PREFIX):
        name = spec[len(SHIPPED_PREFIX) :]
        folder = pretrained_folder(name)
        if folder is None:
            raise ValueError(f"{spec!r}: no shipped policy {name!r} ({unknown_name_hint(name)})")
        return folder
    if not NAME_PATTERN.fullmatch(spec):
        return Path(spec)
    shipped, local = pretrained_folder(spec), Path(spec)
    here = is_policy_folder(local) or (local.is_dir() and (local / "model.zip").is_file())
    if shipped is not None and here:
        raise ValueError(
            f"{spec!r} is ambiguous: the policy folder {local.absolute()} and the shipped "
            f"policy {shipped}; write ./{spec} (or {PATH_PREFIX}{spec}) for the folder, "
            f"{SHIPPED_PREFIX}{spec} for the shipped policy"
        )
    if shipped is not None:
        return shipped
    if local.exists():
        return local
    raise ValueError(
        f"{spec!r}: no such policy: neither a shipped policy nor a path ({unknown_name_hint(spec)})"
    )


def load_policy(
    path: str | os.PathLike[str],
    config: ReconConfig | None = None,
    *,
    normalize_actions: bool | None = None,
    allow_law_change: bool = False,
) -> MLPPolicy:
    """Load a policy folder (or its ``policy.json``), or a shipped policy by name, as an
    :class:`MLPPolicy`.

    path: a shipped name (``"uav-robust"``: ``baselines/pretrained/uav-robust``), a folder,
    or ``path:P`` / ``pretrained:NAME`` (:func:`policy_location`). config: the configuration
    to act in (None: the one in the file); its observation must give the width the policy was
    trained on. normalize_actions: actions in [-1, 1] (True) or physical units (False);
    left None, the policy acts in physical units and warns once that no units were chosen.
    :meth:`MLPPolicy.for_env` sets them (and checks the rest) for an environment.
    allow_law_change: load a residual policy trained around another version of its group's
    reference law (module doc) with a warning naming both, instead of refusing.
    Reads JSON and safetensors only.
    """
    folder = policy_location(path)
    policy = MLPPolicy.from_folder(
        folder, config, normalize_actions=normalize_actions, allow_law_change=allow_law_change
    )
    if isinstance(path, str) and policy.name == str(folder):  # named by what the user wrote
        policy.name = path
    return policy


__all__ = [
    "ALIASES",
    "DEFAULT_POLICY",
    "FORMAT",
    "MAX_POLICY_JSON_BYTES",
    "NAME_PATTERN",
    "PATH_PREFIX",
    "POLICY_JSON",
    "PRETRAINED",
    "SET_OBSERVATION",
    "SHIPPED_PREFIX",
    "VERSION",
    "WEIGHTS",
    "MLPPolicy",
    "SetPolicy",
    "config_from_json",
    "config_to_json",
    "is_policy_folder",
    "load_policy",
    "policy_location",
    "pretrained_folder",
    "pretrained_root",
    "read_policy_json",
    "reference_action",
    "reference_laws_of",
    "residual_action",
    "save_policy",
    "shipped_policies",
    "unknown_name_hint",
]
