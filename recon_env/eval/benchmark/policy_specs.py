"""Benchmark policies: resolving the specs, the built-in actors and learned policy files.

Learned policies are policy folders (``policy.json`` + ``weights.safetensors``,
:mod:`recon_env.policies.policy_file`; a ``training.train`` run folder is one), named shipped
policies (``NAME``: ``baselines/pretrained/NAME``; ``pretrained``: ``uav-ppo``), all read
without running code; a stable-baselines3 ``.zip`` holds pickles and is read only with
``trust_pickle=True`` (``--trust-pickle``), through :func:`recon_env.policies.sb3_run.load_sb3`.
Names and paths follow :func:`recon_env.policies.policy_file.policy_location`: a shipped ``NAME``
that is also a policy folder in the current directory is refused, naming both (``./NAME`` is the
folder, ``pretrained:NAME`` the shipped policy); ``path:P`` is the path ``P`` taken literally,
the escape for paths holding ``+`` or ``=`` (``path:runs/lr=3e-4``, ``path:run+1+shield``),
and a spec holding ``+`` or ``=`` that is also an existing path is refused, naming both
readings. The built-in names (``analytic``, ``zero``, ``random``) are keywords, never paths.
A learned policy is labelled by its folder's name (also when named by its ``policy.json``).

``SPEC+shield`` (``shield`` once, last: ``A+B+shield``) runs the UAV actor of the rest under a
fresh :class:`recon_env.policies.shield.UAVShield` for every batch
(:class:`recon_env.policies.shield.ShieldedPolicy`; ``analytic+shield`` is ``analytic``: the
reference controller switches to the same law, M14); ``A+B`` flies each group with the first part
that can act for it.

Resolving is parsing: a spec becomes a :class:`ResolvedPolicy`, a label around a
:class:`recon_env.task.policy.Policy` that answers for itself what acting needs (the group it
acts for, the observation hook its rows come from, :meth:`~recon_env.task.policy.Policy.mismatch`
and the per-batch :meth:`~recon_env.task.policy.Policy.actor`, physical actions or None for the
group's reference controller, the autopilot itself, so the analytic rows reproduce
:func:`recon_env.simulate` exactly). A learned policy answers from its file
(:class:`recon_env.policies.policy_file.MLPPolicy`: a policy trained on ``"uav_body_delay"`` acts
from the ``"uav_delay"`` rows); the built-in words and an object that is not a
:class:`~recon_env.task.policy.Policy` (``module:callable``, a factory or a dict per group) are
answered here. Files are loaded while resolving, so a bad file fails before any episode;
:func:`resolve` (:func:`resolve_policy`) is the one entry point.
"""

from __future__ import annotations

import importlib
import inspect
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.eval.benchmark.errors import BenchmarkError
from recon_env.policies.policy_file import (
    NAME_PATTERN,
    PATH_PREFIX,
    POLICY_JSON,
    PRETRAINED,
    SHIPPED_PREFIX,
    MLPPolicy,
    is_policy_folder,
    load_policy,
    policy_location,
    pretrained_folder,  # noqa: F401  (re-exported: recon_env.eval.benchmark.pretrained_folder)
    unknown_name_hint,
)
from recon_env.policies.shield import ShieldedPolicy
from recon_env.sim.config import ReconConfig
from recon_env.task.hooks import GROUPS
from recon_env.task.policy import Actor, Policy, action_scale, policy_actions, predict_actor
from recon_env.task.team import ACTION_DIM

BUILTIN_POLICIES = ("analytic", "zero", "random")
# Spawn key of the ``random`` policy's streams: SeedSequence(seed, spawn_key=(key, group)).
RANDOM_POLICY_STREAM = 0x52414E44  # "RAND"
#: the part of a spec SPEC+shield: the UAV actor wrapped in recon_env.policies.shield
SHIELD = "shield"


@dataclass
class ResolvedPolicy:
    """A resolved policy spec: its ``name`` (the results' label), the ``spec`` text, its
    ``kind`` (builtin, learned, callable, object, composite, shielded) and the ``policy`` it
    stands for, which answers for itself (:class:`recon_env.task.policy.Policy`: the group it acts
    for, its observation hook, its per-batch actor); ``parts``: the resolved parts of an
    ``A+B`` or ``SPEC+shield`` spec."""

    name: str
    spec: str
    kind: str
    policy: Policy
    parts: list[ResolvedPolicy] = field(default_factory=list)

    @property
    def payload(self) -> Any:
        """The policy object (for a learned policy, its :class:`MLPPolicy`)."""
        return self.policy

    def fits(self, config: ReconConfig, group: str) -> str | None:
        """None if this policy can act for ``group``, else the reason why not."""
        own = self.policy.group
        if own not in (None, "", *GROUPS):
            return f"its .group is {own!r}, not one of {GROUPS} (or None: either group)"
        reason = self.policy.mismatch(config, group)
        if reason is not None and own in GROUPS and own != group:
            reason = f"{reason}; it matches the {own} group (use --group {own})"
        return None if reason is None else str(reason)

    def acting(self, config: ReconConfig, group: str) -> Policy:
        """The policy that acts for ``group`` (an ``A+B`` spec's first part that fits)."""
        acting = self.policy.acting(config, group)
        if not isinstance(acting, Policy):
            raise BenchmarkError(
                f"policy {self.spec!r}: acting() gave {type(acting).__name__}, not a Policy"
            )
        return acting

    def observation_fn(self, config: ReconConfig, group: str) -> str:
        """The observation hook the episodes of ``group`` run with (the acting policy's)."""
        hook = self.acting(config, group).observation_fn
        if not isinstance(hook, str):
            raise BenchmarkError(
                f"policy {self.spec!r}: its observation_fn is {type(hook).__name__}, not the "
                "name of a registered observation hook"
            )
        return hook

    def actor(self, config: ReconConfig, group: str, seeds: Sequence[int]) -> Actor | None:
        """A fresh actor of ``group`` for a batch of ``seeds`` (None: the group flies its
        reference controller); its observation width, units and group are the policy's."""
        return self.acting(config, group).actor(config, group, seeds)


# ---------------------------------------------------------------- the spec's own policies
class BuiltinPolicy(Policy):
    """``analytic`` (the group flies its reference controller, the environment's autopilot,
    so the rows reproduce :func:`recon_env.simulate` exactly), ``zero`` or ``random`` (uniform
    in the action box, one generator per (seed, group): common random numbers)."""

    def __init__(self, name: str) -> None:
        self.name = name

    def actor(self, config: ReconConfig, group: str, seeds: Sequence[int]) -> Actor | None:
        dim, scale = ACTION_DIM[group], action_scale(config, group)
        if self.name == "analytic":
            return None
        if self.name == "zero":
            return lambda obs: np.zeros((obs.shape[0], dim))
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


class FirstFitPolicy(Policy):
    """``A+B``: for each group, the first part that can act for it."""

    def __init__(self, spec: str, parts: Sequence[ResolvedPolicy]) -> None:
        self.spec, self.parts = spec, list(parts)

    def mismatch(self, config: Any, group: str, observation_fn: Any = None) -> str | None:
        reasons = [p.fits(config, group) for p in self.parts]
        if any(r is None for r in reasons):
            return None
        return "; ".join(f"{p.spec}: {r}" for p, r in zip(self.parts, reasons, strict=True))

    def acting(self, config: Any, group: str) -> Policy:
        for p in self.parts:
            if p.fits(config, group) is None:
                return p.policy.acting(config, group)
        return self

    def actor(self, config: ReconConfig, group: str, seeds: Sequence[int]) -> Actor | None:
        raise BenchmarkError(f"policy {self.spec!r}: no part acts for group {group!r}")


class ForeignPolicy(Policy):
    """An object with ``predict`` that is not a :class:`recon_env.task.policy.Policy` (or a
    factory of one, called with the ``config`` and ``group`` it takes for every batch, or a
    dict group -> object): it acts from the default observation, in physical units unless it
    has ``normalize_actions = True``, and its ``.group`` (if any) says which group it flies."""

    def __init__(self, spec: str, payload: Any, *, factory: bool) -> None:
        self.spec, self.payload, self.factory = spec, payload, factory

    def _instance(self, config: ReconConfig, group: str) -> Any:
        obj = self.payload
        if self.factory:
            try:
                params = inspect.signature(obj).parameters
            except (TypeError, ValueError):
                params = {}
            kwargs = {k: v for k, v in (("config", config), ("group", group)) if k in params}
            try:
                obj = obj(**kwargs)
            except Exception as exc:
                raise BenchmarkError(
                    f"policy {self.spec!r}: calling {getattr(self.payload, '__name__', obj)}"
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

    def mismatch(self, config: Any, group: str, observation_fn: Any = None) -> str | None:
        g = getattr(self._instance(config, group), "group", None)
        if isinstance(g, str) and g in GROUPS and g != group:
            return f"it is a {g} policy (its .group is {g!r}), not a {group} policy"
        return None

    def actor(self, config: ReconConfig, group: str, seeds: Sequence[int]) -> Actor | None:
        obj = self._instance(config, group)
        normalized = getattr(obj, "normalize_actions", False)
        return predict_actor(obj, action_scale(config, group) if normalized else 1.0)


# ---------------------------------------------------------------- learned policies
def load_learned(path: str | Path, *, trust_pickle: bool = False) -> MLPPolicy:
    """A policy folder (no code runs), or an SB3 ``.zip`` / run folder without
    ``policy.json`` (only with ``trust_pickle``). Raises :class:`BenchmarkError`."""
    from recon_env.policies.sb3_run import load_sb3

    try:
        if is_policy_folder(path):
            return load_policy(path)
        return load_sb3(path, trust_pickle=trust_pickle)
    except ValueError as exc:
        hint = " (--trust-pickle)" if "trust_pickle" in str(exc) else ""
        raise BenchmarkError(f"policy {str(path)!r}: {exc}{hint}") from exc


# ---------------------------------------------------------------- resolving specs
_DOTTED = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")
_SPEC_NAME = re.compile(r"[A-Za-z0-9_.-]+")  # NAME of NAME=SPEC


def _label(path: str | Path) -> str:
    """A learned policy's default name: its folder's name (also for ``.../policy.json``), or
    the stem of a ``.zip``."""
    p = Path(path)
    if p.suffix == ".zip":
        return p.stem
    folder = p.parent if p.name == POLICY_JSON else p
    return os.path.basename(os.path.normpath(os.path.abspath(folder)))


def _refuse_existing(text: str, reading: str) -> None:
    """A spec with ``+`` or ``=`` that is also an existing path is ambiguous."""
    if Path(text).exists():
        raise BenchmarkError(
            f"policy {text!r} is ambiguous: the path {Path(text).absolute()} and {reading}; "
            f"write {PATH_PREFIX}{text} for the path"
        )


def _unknown(text: str, why: str = "unknown policy") -> BenchmarkError:
    return BenchmarkError(
        f"{why} {text!r}: use one of {BUILTIN_POLICIES}, a shipped policy ({PRETRAINED!r} or "
        f"NAME: {unknown_name_hint(text)}), a policy folder (policy.json; {PATH_PREFIX}P for a "
        "path holding + or =), a PATH.zip SB3 model file (with --trust-pickle), or "
        "module:callable"
    )


def _resolve_path(text: str, path: Path, name: str | None, trust_pickle: bool) -> ResolvedPolicy:
    """The learned policy at ``path`` (a policy folder, an SB3 .zip, an older run folder)."""
    if (
        is_policy_folder(path)
        or path.suffix == ".zip"
        or (path.is_dir() and (path / "model.zip").is_file())
    ):
        payload = load_learned(path, trust_pickle=trust_pickle)
        return ResolvedPolicy(name or _label(path), text, "learned", payload)
    if path.exists():
        raise BenchmarkError(
            f"policy file {text!r}: neither a policy folder (policy.json) nor an SB3 .zip"
        )
    raise BenchmarkError(f"policy {text!r}: {path} does not exist")


def _resolve_import(text: str, name: str | None) -> ResolvedPolicy:
    """``module:callable`` (an absolute dotted module name and a dotted attribute)."""
    module_name, _, attr = text.partition(":")
    if not _DOTTED.fullmatch(module_name) or not _DOTTED.fullmatch(attr):
        raise BenchmarkError(
            f"policy {text!r}: module:callable needs an absolute dotted module name and an "
            f"attribute name (got module {module_name!r}, attribute {attr!r})"
        )
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise BenchmarkError(f"policy {text!r}: cannot import {module_name!r}: {exc}") from exc
    except Exception as exc:  # the module's own code failed
        raise BenchmarkError(
            f"policy {text!r}: importing {module_name!r} failed: {type(exc).__name__}: {exc}"
        ) from exc
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise BenchmarkError(f"policy {text!r}: {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if callable(getattr(obj, "predict", None)) and not inspect.isclass(obj):
        return ResolvedPolicy(name or attr, text, "object", _answering(text, obj))
    if not callable(obj):
        raise BenchmarkError(f"policy {text!r}: {attr!r} is not callable")
    policy = ForeignPolicy(text, obj, factory=True)
    return ResolvedPolicy(name or attr.rsplit(".", 1)[-1], text, "callable", policy)


def _answering(spec: str, obj: Any) -> Policy:
    """An object with ``predict`` as a policy that answers for itself (a
    :class:`recon_env.task.policy.Policy` is one)."""
    return obj if isinstance(obj, Policy) else ForeignPolicy(spec, obj, factory=False)


def resolve_policy(
    spec: Any, name: str | None = None, *, trust_pickle: bool = False
) -> ResolvedPolicy:
    """A policy spec (see the module doc) or an object with ``predict`` -> resolved policy.

    Files are loaded here (so a bad file fails before any episode). trust_pickle: allow SB3
    ``.zip`` archives (and a ``vecnormalize.pkl`` beside them), which hold pickles.
    """
    if isinstance(spec, MLPPolicy):  # a loaded policy: what it needs is its own knowledge
        return ResolvedPolicy(name or spec.name, repr(spec), "learned", spec)
    if not isinstance(spec, str):
        if not callable(getattr(spec, "predict", None)):
            raise BenchmarkError(
                f"policy {spec!r} is neither a spec string nor an object with predict()"
            )
        label = name or getattr(spec, "name", type(spec).__name__)
        return ResolvedPolicy(label, repr(spec), "object", _answering(repr(spec), spec))
    text = spec.strip()
    if not text:
        raise BenchmarkError("empty policy spec")
    head, eq, rest = text.partition("=")
    if eq and name is None and _SPEC_NAME.fullmatch(head):
        _refuse_existing(text, f"the spec NAME=SPEC (the policy {rest!r} named {head!r})")
        if not rest.strip():
            raise BenchmarkError(f"policy {text!r}: NAME=SPEC needs a SPEC")
        return resolve_policy(rest, name=head, trust_pickle=trust_pickle)
    pieces = [p.strip() for p in text.split("+")]
    if len(pieces) > 1 and pieces[-1] == SHIELD:  # SPEC+shield: shield comes last, once
        inner_text = text[: text.rindex("+")].strip()
        if not inner_text.startswith(PATH_PREFIX) and SHIELD in pieces[:-1]:
            raise BenchmarkError(f"policy {text!r}: {SHIELD!r} comes once, last (SPEC+shield)")
        if not inner_text:
            raise BenchmarkError(f"policy {text!r}: {SHIELD!r} wraps a policy (SPEC+shield)")
        _refuse_existing(text, f"{inner_text!r} with the shield")
        inner = resolve_policy(inner_text, trust_pickle=trust_pickle)
        label = name or f"{inner.name}+{SHIELD}"
        return ResolvedPolicy(label, text, "shielded", ShieldedPolicy(inner.policy), [inner])
    if text.startswith(PATH_PREFIX):
        try:
            path = policy_location(text)
        except ValueError as exc:
            raise BenchmarkError(f"policy {text!r}: {exc}") from None
        return _resolve_path(text, path, name, trust_pickle)
    if pieces == [SHIELD]:
        raise BenchmarkError(f"policy {text!r}: {SHIELD!r} wraps a policy (SPEC+shield)")
    if SHIELD in pieces:
        raise BenchmarkError(
            f"policy {text!r}: {SHIELD!r} comes once, last (SPEC+shield: "
            f"{'+'.join(p for p in pieces if p != SHIELD)}+{SHIELD})"
        )
    if len(pieces) > 1:
        _refuse_existing(text, f"the parts {pieces}")
        parts = [resolve_policy(p, trust_pickle=trust_pickle) for p in pieces]
        label = name or "+".join(p.name for p in parts)
        return ResolvedPolicy(label, text, "composite", FirstFitPolicy(text, parts), parts)
    if text in BUILTIN_POLICIES:
        return ResolvedPolicy(name or text, text, "builtin", BuiltinPolicy(text))
    if text.startswith(SHIPPED_PREFIX) or NAME_PATTERN.fullmatch(text):
        try:
            path = policy_location(text)
        except ValueError as exc:
            if "ambiguous" in str(exc) or text.startswith(SHIPPED_PREFIX):
                raise BenchmarkError(f"policy {exc}") from None
            raise _unknown(text) from None
        # labelled by the name written (an alias too: "pretrained"), a local folder's name
        return _resolve_path(text, path, name or text.removeprefix(SHIPPED_PREFIX), trust_pickle)
    path = Path(text)
    if path.exists() or path.suffix == ".zip" or os.sep in text:
        return _resolve_path(text, path, name, trust_pickle)
    if ":" in text:
        return _resolve_import(text, name)
    raise _unknown(text)


#: The entry point: a spec (or an object with ``predict``) -> :class:`ResolvedPolicy`.
resolve = resolve_policy


def resolve_policies(
    policies: str | Sequence[Any] | Mapping[str, Any], *, trust_pickle: bool = False
) -> list[ResolvedPolicy]:
    """Every policy of a benchmark: a comma-separated string of specs, a sequence of specs or
    objects, or a dict name -> spec/object; at least one, no name twice (BenchmarkError)."""
    if isinstance(policies, str):
        policies = [p for p in policies.split(",") if p.strip()]
    if isinstance(policies, Mapping):
        items = [resolve(v, name=k, trust_pickle=trust_pickle) for k, v in policies.items()]
    else:
        items = [resolve(p, trust_pickle=trust_pickle) for p in policies]
    if not items:
        raise BenchmarkError("no policies given")
    names = [p.name for p in items]
    if len(set(names)) != len(names):
        raise BenchmarkError(f"repeated policy name in {names}; name them with NAME=SPEC")
    return items


class ActorPolicy:
    """An :data:`Actor` with the policy interface of :func:`recon_env.eval.rollout.run_policies`
    (``predict(obs, deterministic=True) -> (actions, None)``, physical units)."""

    normalize_actions = False

    def __init__(self, actor: Actor) -> None:
        self.actor = actor

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return self.actor(obs), None


def episode_observation(policy: ResolvedPolicy, config: ReconConfig, groups: Sequence[str]) -> str:
    """The one observation hook the episodes of ``policy`` for ``groups`` run with (see
    :meth:`ResolvedPolicy.observation_fn`; the ``"uav_delay"`` hook gives the UGVs their
    default observation). Raises :class:`BenchmarkError` if the groups need different ones."""
    hooks = {policy.observation_fn(config, g) for g in groups} - {"default"}
    if len(hooks) > 1:
        raise BenchmarkError(f"policy {policy.spec!r}: its groups act from {sorted(hooks)}")
    return hooks.pop() if hooks else "default"


def probe_observations(
    config: ReconConfig, observation_fn: str = "default"
) -> dict[str, np.ndarray]:
    """The (1, n, D) float32 API observations of both groups at k = 0 of seed 0 under the
    observation hook ``observation_fn`` (what the policies act from; see
    :func:`recon_env.eval.rollout.run_policies`)."""
    from recon_env.task.team import BatchedTeam

    team = BatchedTeam(
        config, 1, learners=GROUPS, observation_dtype=np.float32, observation_fn=observation_fn
    )
    team.reset([np.random.default_rng(0)])
    return team.api_observations()


def check_policies(
    policies: Sequence[ResolvedPolicy], configs: Mapping[str, ReconConfig], group: str
) -> None:
    """Every policy must act for every tested group of every scenario: shapes and one probe
    call on the scenario's first observation (seed 0). Raises :class:`BenchmarkError`."""
    groups = GROUPS if group == "both" else (group,)
    for scen, cfg in configs.items():
        probes = {"default": probe_observations(cfg)}
        for g in groups:
            for pol in policies:
                if (cfg.n_ugv if g == "ugv" else cfg.n_uav) == 0:
                    continue
                cannot = f"policy {pol.name!r} ({pol.spec}) cannot act for the {g} group of "
                reason = pol.fits(cfg, g)  # before any observation is built for it
                if reason is not None:
                    raise BenchmarkError(f"{cannot}scenario {scen!r}: {reason}")
                if pol.kind == "builtin":
                    continue
                hook = episode_observation(pol, cfg, groups)
                if hook not in probes:
                    try:
                        probes[hook] = probe_observations(cfg, hook)
                    except (TypeError, ValueError) as exc:
                        raise BenchmarkError(f"{cannot}scenario {scen!r}: {exc}") from None
                obs = probes[hook]
                n, dim, obs_dim = obs[g].shape[1], ACTION_DIM[g], obs[g].shape[-1]
                try:
                    actor = pol.actor(cfg, g, [0])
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
