"""Benchmark policies: resolving the specs, the built-in actors and SB3 model files.

A spec resolves to a :class:`ResolvedPolicy` (files are loaded then, so a bad file fails
before any episode); ``actor(config, group, seeds, obs_dims)`` builds its per-batch actor, a
function from the (B * n, D) float32 API observations of the group (clipped into its Box, as
:func:`recon_env.rollout.run_policies` gives them) to (B * n, dim) physical actions, or None
for ``analytic``: the group then flies its reference controller (the autopilot itself, so the
analytic rows reproduce :func:`recon_env.simulate` exactly).
"""

from __future__ import annotations

import importlib
import inspect
import json
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.benchmark.errors import BenchmarkError
from recon_env.body_frame import OBS_TRANSFORMS
from recon_env.config import ReconConfig
from recon_env.hooks import GROUPS
from recon_env.rollout import policy_actions
from recon_env.team import ACTION_DIM

BUILTIN_POLICIES = ("analytic", "zero", "random")
# Spawn key of the ``random`` policy's streams: SeedSequence(seed, spawn_key=(key, group)).
RANDOM_POLICY_STREAM = 0x52414E44  # "RAND"
SB3_ALGORITHMS = ("PPO", "SAC", "TD3", "A2C", "DDPG")


def _scale(config: ReconConfig, group: str) -> float:
    return config.alpha_max if group == "ugv" else config.omega_max


#: A per-batch actor: (B*n, D) float32 API observations -> (B*n, dim) physical actions.
Actor = Callable[[np.ndarray], np.ndarray]


@dataclass
class ResolvedPolicy:
    """A resolved policy spec; ``actor(config, group, seeds, obs_dims)`` builds a fresh
    per-batch actor (None: the group flies its reference controller)."""

    name: str
    spec: str
    kind: str  # builtin, sb3, callable, object, composite
    payload: Any = None
    parts: list[ResolvedPolicy] = field(default_factory=list)

    # ---------------------------------------------------------------- building
    def fits(self, config: ReconConfig, group: str, obs_dims: Mapping[str, int]) -> str | None:
        """None if this policy can act for ``group``, else the reason why not."""
        if self.kind == "builtin":
            return None
        if self.kind == "sb3":
            return _sb3_mismatch(self.payload, config, group, obs_dims)
        if self.kind == "composite":
            reasons = [p.fits(config, group, obs_dims) for p in self.parts]
            if any(r is None for r in reasons):
                return None
            return "; ".join(f"{p.spec}: {r}" for p, r in zip(self.parts, reasons, strict=True))
        obj = self._instance(config, group)
        g = getattr(obj, "group", None)
        if isinstance(g, str) and g in GROUPS and g != group:
            return f"it is a {g} policy (its .group is {g!r}), not a {group} policy"
        return None

    def _instance(self, config: ReconConfig, group: str) -> Any:
        if self.kind == "object":
            obj = self.payload
        else:  # callable factory
            factory = self.payload
            try:
                params = inspect.signature(factory).parameters
            except (TypeError, ValueError):
                params = {}
            kwargs = {k: v for k, v in (("config", config), ("group", group)) if k in params}
            try:
                obj = factory(**kwargs)
            except Exception as exc:
                raise BenchmarkError(
                    f"policy {self.spec!r}: calling {getattr(factory, '__name__', factory)}"
                    f"({', '.join(kwargs)}) failed: {type(exc).__name__}: {exc}"
                ) from exc
        if isinstance(obj, Mapping):
            if group not in obj:
                raise BenchmarkError(
                    f"policy {self.spec!r}: its dict has no entry for group {group!r} "
                    f"(keys: {sorted(obj)})"
                )
            obj = obj[group]
        if not callable(getattr(obj, "predict", None)):
            raise BenchmarkError(
                f"policy {self.spec!r}: {type(obj).__name__} has no predict(observations) method"
            )
        return obj

    def actor(
        self, config: ReconConfig, group: str, seeds: Sequence[int], obs_dims: Mapping[str, int]
    ) -> Actor | None:
        """The actor of ``group`` for a batch of ``seeds``; None for ``analytic`` (the group
        flies its reference controller); for an ``A+B`` spec, that of the first part that
        fits."""
        if self.kind == "composite":
            for p in self.parts:
                if p.fits(config, group, obs_dims) is None:
                    return p.actor(config, group, seeds, obs_dims)
            raise BenchmarkError(f"policy {self.spec!r}: no part acts for group {group!r}")
        if self.kind == "builtin":
            return _builtin_actor(self.payload, config, group, seeds)
        if self.kind == "sb3":
            return _sb3_actor(self.payload, config, group)
        obj = self._instance(config, group)
        scale = _scale(config, group) if getattr(obj, "normalize_actions", False) else 1.0

        def act(obs: np.ndarray) -> np.ndarray:
            out = obj.predict(obs)
            if isinstance(out, tuple):
                out = out[0]
            return np.asarray(out, dtype=np.float64) * scale

        return act


def _builtin_actor(
    name: str, config: ReconConfig, group: str, seeds: Sequence[int]
) -> Actor | None:
    dim, scale = ACTION_DIM[group], _scale(config, group)
    if name == "analytic":  # the reference controller, flown by the environment's autopilot
        return None
    if name == "zero":
        return lambda obs: np.zeros((obs.shape[0], dim))
    # random: uniform in the action box, one generator per (seed, group), common numbers.
    gi = GROUPS.index(group)
    rngs = [
        np.random.default_rng(np.random.SeedSequence(s, spawn_key=(RANDOM_POLICY_STREAM, gi)))
        for s in seeds
    ]
    n = config.n_ugv if group == "ugv" else config.n_uav

    def act(obs: np.ndarray) -> np.ndarray:
        draws = [rng.uniform(-1.0, 1.0, size=(n, dim)) for rng in rngs]
        return scale * np.concatenate(draws, axis=0)

    return act


# ---------------------------------------------------------------- stable-baselines3
def _sb3_algorithm_hint(path: Path) -> str | None:
    """The algorithm named by the keys of an SB3 zip's ``data`` JSON (no unpickling)."""
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (zipfile.BadZipFile, KeyError, ValueError, OSError):
        return None
    if not isinstance(data, dict):
        return None
    if "clip_range" in data:
        return "PPO"
    if "target_entropy" in data:
        return "SAC"
    if "policy_delay" in data:
        ddpg = data.get("policy_delay") == 1 and data.get("target_noise_clip") == 0.0
        return "DDPG" if ddpg else "TD3"
    if "gae_lambda" in data:
        return "A2C"
    return None


def _training_config(path: Path) -> dict[str, Any] | None:
    """The ``config.json`` that ``training.train`` saves beside a model, if there is one."""
    cfg_path = path.with_name("config.json")
    if not cfg_path.is_file():
        return None
    try:
        data = json.loads(cfg_path.read_text(encoding="utf-8"))
    except (ValueError, OSError):
        return None
    if isinstance(data, dict) and "algo" in data and "group" in data:
        return data
    return None


def load_sb3(path: str | Path) -> dict[str, Any]:
    """Load an SB3 model file, with the ``vecnormalize.pkl`` and training ``config.json``
    beside it when present.

    Unpickles the files: load only files you trust. Raises :class:`BenchmarkError` when the
    file is missing, not an SB3 zip, or no algorithm of :data:`SB3_ALGORITHMS` loads it.
    Returns ``{"model", "algorithm", "vecnormalize", "train_config", "path"}``.
    """
    path = Path(path)
    if not path.is_file():
        raise BenchmarkError(f"policy file {str(path)!r} does not exist")
    if not zipfile.is_zipfile(path):
        raise BenchmarkError(f"policy file {str(path)!r} is not a zip file (an SB3 model)")
    try:
        import stable_baselines3 as sb3
    except ImportError:
        raise BenchmarkError(
            f"policy file {str(path)!r}: stable-baselines3 is not installed "
            "(pip install 'recon-env[train]')"
        ) from None
    train = _training_config(path)
    hint = _sb3_algorithm_hint(path)
    if train is not None and str(train["algo"]).upper() in SB3_ALGORITHMS:
        hint = str(train["algo"]).upper()
    order = ([hint] if hint else []) + [a for a in SB3_ALGORITHMS if a != hint]
    errors = []
    model = algorithm = None
    for name in order:
        try:
            model = getattr(sb3, name).load(str(path), device="cpu")
            algorithm = name
            break
        except Exception as exc:  # any loader failure: try the next algorithm
            errors.append(f"{name}: {type(exc).__name__}: {str(exc)[:200]}")
    if model is None:
        raise BenchmarkError(
            f"policy file {str(path)!r}: no stable-baselines3 algorithm of {SB3_ALGORITHMS} "
            "could load it:\n  " + "\n  ".join(errors)
        )
    vecnorm = None
    vn_path = path.with_name("vecnormalize.pkl")
    if vn_path.is_file():
        import pickle

        try:
            with vn_path.open("rb") as fh:
                vecnorm = pickle.load(fh)  # trusted: beside a file the user named
        except Exception as exc:
            raise BenchmarkError(
                f"{str(vn_path)!r} (beside policy {str(path)!r}) could not be loaded: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        if not callable(getattr(vecnorm, "normalize_obs", None)):
            raise BenchmarkError(f"{str(vn_path)!r} is not a VecNormalize object")
    return {
        "model": model,
        "algorithm": algorithm,
        "vecnormalize": vecnorm,
        "train_config": train,
        "path": path,
    }


def _sb3_transform(payload: dict, group: str, config: ReconConfig) -> Callable | None:
    """The observation transform named by the training config (None: the default
    observation). Raises :class:`BenchmarkError` for a name this package does not know."""
    train = payload["train_config"]
    name = "default" if train is None else str(train.get("observation", "default"))
    if name == "default":
        return None
    if name not in OBS_TRANSFORMS:
        raise BenchmarkError(
            f"policy {str(payload['path'])!r} was trained on observation {name!r}, which is "
            f"not one of {sorted(OBS_TRANSFORMS)}"
        )
    fn = OBS_TRANSFORMS[name]
    return lambda obs: fn(group, obs, config)


def _sb3_mismatch(
    payload: dict, config: ReconConfig, group: str, obs_dims: Mapping[str, int]
) -> str | None:
    """None if the model can act for ``group`` of ``config``, else the reason."""
    model, train = payload["model"], payload["train_config"]
    if train is not None and train.get("group") in GROUPS and train["group"] != group:
        return (
            f"its config.json says it was trained for the {train['group']} group "
            f"(use --group {train['group']})"
        )
    obs_shape = getattr(model.observation_space, "shape", None)
    act_shape = getattr(model.action_space, "shape", None)
    transform = _sb3_transform(payload, group, config)

    def seen(g: str) -> tuple[int, ...]:  # the observation shape the model gets for group g
        if g != group or transform is None:
            return (obs_dims[g],)
        return (int(np.asarray(transform(np.zeros((1, obs_dims[g])))).shape[-1]),)

    want = (seen(group), (ACTION_DIM[group],))
    if (obs_shape, act_shape) == want:
        vn = payload["vecnormalize"]
        vn_shape = getattr(getattr(vn, "observation_space", None), "shape", None)
        if vn is not None and vn_shape is not None and vn_shape != obs_shape:
            return f"its vecnormalize.pkl has observations of shape {vn_shape}, not {obs_shape}"
        return None
    other = [
        g
        for g in GROUPS
        if g != group and (obs_shape, act_shape) == ((obs_dims[g],), (ACTION_DIM[g],))
    ]
    hint = f"; it matches the {other[0]} group (use --group {other[0]})" if other else ""
    return (
        f"its observation space {obs_shape} / action space {act_shape} do not match group "
        f"{group!r} (observations {want[0]}, actions {want[1]}) with N = {config.n_ugv} UGVs, "
        f"M = {config.n_uav} UAVs{hint}"
    )


def _sb3_actor(payload: dict, config: ReconConfig, group: str) -> Actor:
    model, vecnorm = payload["model"], payload["vecnormalize"]
    obs_space, act_space = model.observation_space, model.action_space
    transform = _sb3_transform(payload, group, config)
    low, high = np.asarray(act_space.low, np.float64), np.asarray(act_space.high, np.float64)
    normalized = bool(np.allclose(low, -1.0) and np.allclose(high, 1.0))
    scale = _scale(config, group) if normalized else 1.0
    dtype = obs_space.dtype if obs_space.dtype is not None else np.float32

    def act(obs: np.ndarray) -> np.ndarray:
        o = obs if transform is None else np.asarray(transform(obs), dtype=np.float64)
        o = np.clip(o, obs_space.low, obs_space.high).astype(dtype)
        if vecnorm is not None:
            o = vecnorm.normalize_obs(o)
        a, _ = model.predict(o, deterministic=True)
        return np.asarray(a, dtype=np.float64) * scale

    return act


# ---------------------------------------------------------------- resolving specs
def resolve_policy(spec: Any, name: str | None = None) -> ResolvedPolicy:
    """A policy spec (see the module doc) or an object with ``predict`` -> resolved policy.

    Files are loaded here (so a bad file fails before any episode).
    """
    if not isinstance(spec, str):
        if not callable(getattr(spec, "predict", None)):
            raise BenchmarkError(
                f"policy {spec!r} is neither a spec string nor an object with predict()"
            )
        return ResolvedPolicy(
            name or getattr(spec, "name", type(spec).__name__), repr(spec), "object", spec
        )
    text = spec.strip()
    if not text:
        raise BenchmarkError("empty policy spec")
    head, eq, rest = text.partition("=")
    if eq and head and all(ch.isalnum() or ch in "_-." for ch in head) and name is None:
        return resolve_policy(rest, name=head)
    if "+" in text:
        parts = [resolve_policy(p) for p in text.split("+")]
        return ResolvedPolicy(
            name or "+".join(p.name for p in parts), text, "composite", parts=parts
        )
    if text in BUILTIN_POLICIES:
        return ResolvedPolicy(name or text, text, "builtin", text)
    if text.endswith(".zip") or Path(text).suffix == ".zip":
        payload = load_sb3(text)
        return ResolvedPolicy(name or Path(text).stem, text, "sb3", payload)
    if ":" in text:
        module_name, _, attr = text.partition(":")
        try:
            obj: Any = importlib.import_module(module_name)
        except ImportError as exc:
            raise BenchmarkError(f"policy {text!r}: cannot import {module_name!r}: {exc}") from exc
        for part in attr.split("."):
            if not hasattr(obj, part):
                raise BenchmarkError(f"policy {text!r}: {module_name!r} has no attribute {attr!r}")
            obj = getattr(obj, part)
        if callable(getattr(obj, "predict", None)) and not inspect.isclass(obj):
            return ResolvedPolicy(name or attr, text, "object", obj)
        if not callable(obj):
            raise BenchmarkError(f"policy {text!r}: {attr!r} is not callable")
        return ResolvedPolicy(name or attr.rsplit(".", 1)[-1], text, "callable", obj)
    if Path(text).exists():
        raise BenchmarkError(f"policy file {text!r}: only SB3 .zip model files are supported")
    raise BenchmarkError(
        f"unknown policy {text!r}: use one of {BUILTIN_POLICIES}, a PATH.zip SB3 model file, "
        "or module:callable"
    )


class ActorPolicy:
    """An :data:`Actor` with the policy interface of :func:`recon_env.rollout.run_policies`
    (``predict(obs, deterministic=True) -> (actions, None)``, physical units)."""

    normalize_actions = False

    def __init__(self, actor: Actor) -> None:
        self.actor = actor

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return self.actor(obs), None


def probe_observations(config: ReconConfig) -> dict[str, np.ndarray]:
    """The (1, n, D) float32 API observations of both groups at k = 0 of seed 0 (what the
    policies act from; see :func:`recon_env.rollout.run_policies`)."""
    from recon_env.team import BatchedTeam

    team = BatchedTeam(config, 1, learners=GROUPS, observation_dtype=np.float32)
    team.reset([np.random.default_rng(0)])
    return team.api_observations()


def check_policies(
    policies: Sequence[ResolvedPolicy], configs: Mapping[str, ReconConfig], group: str
) -> None:
    """Every policy must act for every tested group of every scenario: shapes and one probe
    call on the scenario's first observation (seed 0). Raises :class:`BenchmarkError`."""
    groups = GROUPS if group == "both" else (group,)
    for scen, cfg in configs.items():
        obs = probe_observations(cfg)
        obs_dims = {g: obs[g].shape[-1] for g in GROUPS}
        for g in groups:
            n, dim, obs_dim = obs[g].shape[1], ACTION_DIM[g], obs_dims[g]
            if n == 0:
                continue
            for pol in policies:
                reason = pol.fits(cfg, g, obs_dims)
                if reason is not None:
                    raise BenchmarkError(
                        f"policy {pol.name!r} ({pol.spec}) cannot act for the {g} group of "
                        f"scenario {scen!r}: {reason}"
                    )
                if pol.kind == "builtin":
                    continue
                try:
                    actor = pol.actor(cfg, g, [0], obs_dims)
                    if actor is None:  # the reference controller
                        continue
                    act = policy_actions(actor(obs[g].reshape(n, obs_dim)), n, dim, g)
                except BenchmarkError:
                    raise
                except Exception as exc:
                    raise BenchmarkError(
                        f"policy {pol.name!r} ({pol.spec}) failed on a {g} observation of "
                        f"scenario {scen!r} (shape ({n}, {obs_dim})): {type(exc).__name__}: {exc}"
                    ) from exc
                if not np.isfinite(act).all():
                    raise BenchmarkError(
                        f"policy {pol.name!r} ({pol.spec}) returned non-finite {g} actions"
                    )
