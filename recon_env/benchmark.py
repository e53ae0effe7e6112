"""Benchmark harness: policies against the analytic baseline, with tables and plots.

``run_benchmark(policies, group="uav", seeds=20, scenarios=("paper",), out=DIR)`` (and the
command ``recon-env benchmark``) runs every policy on every scenario for every seed and
reports per-episode metrics (:mod:`recon_env.metrics`), their means with 95 % Student-t
confidence intervals, box plots and time series.

Fairness
    Environment b of seed s is reset with ``numpy.random.default_rng(s)`` for every policy and
    scenario, so all policies start from the same initial conditions. The built-in ``random``
    policy draws its actions from its own generator per (seed, group), seeded from s alone
    (common random numbers: the same stream in every scenario and batch).

Batching
    All seeds of one (policy, scenario) run together in one :class:`recon_env.team.BatchedTeam`
    of B = number of seeds; a policy is called once per step on the stacked ``(B * n, D)``
    observations of its group. The group not under test flies its reference controller. The
    wall time of an episode is the batch's wall time divided by B.

Policies (``--policies`` entries, comma-separated; ``NAME=SPEC`` names one)
    ``analytic``  the reference controllers (:mod:`baselines.policies`);
    ``zero``      all-zero actions; ``random``: uniform in the action box;
    ``PATH.zip``  a stable-baselines3 model, loaded with its algorithm (read from the zip's
                  ``data`` entry; PPO, SAC, TD3, A2C, DDPG are tried in turn otherwise). A
                  ``vecnormalize.pkl`` beside it supplies the observation normalization.
                  An action box of [-1, 1] is taken as normalized (scaled to +-alpha_max or
                  +-omega_max), any other box as physical units;
    ``module:callable``  called with the keyword arguments among ``config`` and ``group`` that
                  it accepts; returns an object with ``predict(obs) -> actions`` (or
                  ``(actions, state)``), physical units unless the object has
                  ``normalize_actions = True``, or a dict ``{group: such object}``;
    ``A+B``       for ``group="both"``: the first part that fits each group acts for it.

    **Security**: SB3 model files and ``vecnormalize.pkl`` are unpickled when loaded, which can
    run arbitrary code. The benchmark loads only the files the user names (and the
    ``vecnormalize.pkl`` beside a named model); never benchmark files from untrusted sources.

Every policy is resolved, loaded and checked against every scenario (observation and action
shapes, one probe call on a real observation) before the first episode runs; a missing file,
an unknown name or a policy of the wrong group raises :class:`BenchmarkError` with the reason.
"""

from __future__ import annotations

import csv
import dataclasses
import importlib
import inspect
import io
import json
import math
import time
import zipfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recon_env import metrics
from recon_env.config import ReconConfig
from recon_env.metrics import json_safe
from recon_env.rollout import Rollout, RolloutRecorder

GROUP_CHOICES = ("ugv", "uav", "both")
_GROUPS = ("ugv", "uav")
_ACTION_DIM = {"ugv": 2, "uav": 1}
BUILTIN_POLICIES = ("analytic", "zero", "random")
# Spawn key of the ``random`` policy's streams: SeedSequence(seed, spawn_key=(key, group)).
RANDOM_POLICY_STREAM = 0x52414E44  # "RAND"
SB3_ALGORITHMS = ("PPO", "SAC", "TD3", "A2C", "DDPG")


class BenchmarkError(ValueError):
    """A benchmark that cannot run as asked (raised before any episode runs)."""


# ================================================================== scenarios
@dataclass(frozen=True)
class Scenario:
    """A named configuration variant: ``make(**overrides)`` builds its ReconConfig."""

    name: str
    description: str
    make: Callable[..., ReconConfig]

    def config(self, **overrides: Any) -> ReconConfig:
        return self.make(**overrides)


SCENARIOS: dict[str, Scenario] = {}


def register_scenario(
    name: str,
    description: str,
    overrides: Mapping[str, Any] | Callable[..., ReconConfig],
) -> Scenario:
    """Add a scenario: ``overrides`` of the paper preset, or a factory ``(**overrides) ->
    ReconConfig``. Returns it; a name already registered is replaced."""
    if callable(overrides):
        make = overrides
    else:
        fixed = dict(overrides)

        def make(**extra: Any) -> ReconConfig:
            return ReconConfig.paper(**{**fixed, **extra})

    SCENARIOS[name] = Scenario(name, description, make)
    return SCENARIOS[name]


def _large_overrides() -> dict[str, Any]:
    d = tuple(float(x) for x in np.round(np.linspace(0.25, 1.6, 8), 4))
    V = ReconConfig().V
    # omega_max >= V / min(d) (the smallest orbit must be feasible), with the paper's margin.
    omega_max = max(ReconConfig().omega_max, 1.46 * V / min(d))
    return {"n_ugv": 20, "d": d, "omega_max": omega_max}


for _name, _description, _overrides in (
    ("paper", "the paper preset (MODEL.md section 5)", {}),
    ("ring", "ring UGV graph (i ~ i+-1)", {"graph": "ring"}),
    (
        "knearest",
        "3-nearest-neighbour UGV graph, built at reset",
        {"graph": "knearest", "knn_k": 3},
    ),
    ("no-compensation", "M3 delay compensation off", {"delay_compensation": False}),
    ("current-own-state", 'own_state="current"', {"own_state": "current"}),
    ("latency", "actuation latency of one step", {"actuation_latency": 1}),
    ("distance-trigger", "literal distance avoidance trigger", {"avoidance_trigger": "distance"}),
    ("large", "N = 20 UGVs, M = 8 UAVs, d = 0.25..1.6 m", _large_overrides()),
    # fault scenarios (docs/faults.md)
    ("loss-10", "10 % packet loss (F1)", {"packet_loss": 0.1}),
    ("loss-30", "30 % packet loss (F1)", {"packet_loss": 0.3}),
    ("loss-50", "50 % packet loss (F1)", {"packet_loss": 0.5}),
    (
        "burst",
        "Gilbert-Elliott bursts: 5 % loss good, 90 % bad, enter 0.01, exit 0.1 (F2)",
        {"packet_loss": 0.05, "burst_p_enter": 0.01, "burst_p_exit": 0.1, "burst_loss": 0.9},
    ),
    ("jammed", "the slot of UGV 2 jammed (F3)", {"jammed_ugv": 2}),
    ("ugv-failure", "UGV 3 fails at a random step (F4)", {"ugv_failure": 3}),
    (
        "ugv-failure-forget",
        "UGV 3 fails at a random step, entries forgotten after 50 steps (F4, F5)",
        {"ugv_failure": 3, "forget_after": 50},
    ),
    ("uav-lost", "UAV 1 is lost at a random step (F6)", {"uav_lost": 1}),
):
    register_scenario(_name, _description, _overrides)

#: The fault scenarios of docs/faults.md.
FAULT_SCENARIOS = (
    "loss-10", "loss-30", "loss-50", "burst", "jammed", "ugv-failure", "ugv-failure-forget",
    "uav-lost",
)  # fmt: skip


# ================================================================== metrics
@dataclass(frozen=True)
class MetricSpec:
    """One reported metric: ``direction`` "higher"/"lower" is better, or None (descriptive)."""

    label: str
    direction: str | None
    group: str  # "ugv", "uav" or "all": which benchmark group's table shows it
    fmt: str = ".3f"
    unit: str = ""
    interval: bool = True  # show the confidence interval (not for per-batch wall times)


METRICS: dict[str, MetricSpec] = {
    "ugv_convergence_step": MetricSpec("UGV convergence step", "lower", "ugv", ".0f", "step"),
    "ugv_velocity_spread_final": MetricSpec(
        "UGV final velocity spread", "lower", "ugv", ".4f", "m/s"
    ),
    "ugv_min_distance": MetricSpec("UGV min distance", "higher", "ugv", ".3f", "m"),
    "ugv_final_min_distance": MetricSpec("UGV final min distance", None, "ugv", ".3f", "m"),
    "ugv_linked_distance_error_final": MetricSpec(
        "UGV final mean abs(dist - r_d), linked pairs", "lower", "ugv", ".4f", "m"
    ),
    "ugv_centroid_error_final": MetricSpec(
        "UGV centroid-estimate error (M8, final)", "lower", "ugv", ".4f", "m"
    ),
    "uav_centroid_error_median": MetricSpec(
        "UAV centroid-estimate error (M9, median)", "lower", "ugv", ".4f", "m"
    ),
    "uav_radius_error_mean": MetricSpec("UAV mean radius error", "lower", "uav", ".4f", "m"),
    "uav_radius_error_final": MetricSpec("UAV final radius error", "lower", "uav", ".4f", "m"),
    "uav_on_orbit_fraction": MetricSpec("UAV on-orbit fraction", "higher", "uav", ".3f"),
    "uav_min_separation": MetricSpec("UAV min separation", "higher", "uav", ".3f", "m"),
    "uav_near_miss_count": MetricSpec("UAV near misses (< 0.1 m)", "lower", "uav", ".2f"),
    "uav_avoidance_fraction": MetricSpec("UAV avoidance-active fraction", None, "uav", ".3f"),
    "uav_mean_abs_omega": MetricSpec("UAV mean abs(omega)", None, "uav", ".1f", "rad/s"),
    "return_ugv": MetricSpec("UGV return (mean over agents)", "higher", "ugv", ".4g"),
    "return_uav": MetricSpec("UAV return (mean over agents)", "higher", "uav", ".4g"),
    "wall_time_s": MetricSpec("wall time per episode", "lower", "all", ".3f", "s", False),
}
EPISODE_COLUMNS = (
    "policy",
    "scenario",
    "seed",
    "group",
    "steps",
    *METRICS,
    "ugv_velocity_spread_peak",
    "ugv_linked_distance_error_mean",
    "uav_centroid_error_final",
    "batch_size",
    "batch_wall_time_s",
)
# Metrics that do not depend on the policy's behaviour in a repeatable way (left out of the
# determinism comparison).
TIMING_COLUMNS = ("wall_time_s", "batch_wall_time_s")


def table_metrics(group: str) -> list[str]:
    """The metrics shown in the tables and box plots of a benchmark of ``group``."""
    groups = {"ugv": ("ugv", "all"), "uav": ("uav", "all"), "both": ("ugv", "uav", "all")}[group]
    return [name for name, spec in METRICS.items() if spec.group in groups]


def episode_metrics(rollout: Rollout) -> dict[str, Any]:
    """The benchmark's scalar metrics of one episode (:func:`recon_env.metrics.summarize`
    plus near misses and the time-mean linked-pair distance error), JSON-ready."""
    m = metrics.summarize(rollout)
    alive = getattr(rollout, "uav_alive", None)
    m["uav_near_miss_count"] = metrics.near_miss_count(rollout.uav_pos, alive=alive)
    lde = metrics.linked_pair_distance_error(rollout)
    m["ugv_linked_distance_error_mean"] = float(lde.mean()) if np.isfinite(lde).all() else None
    return m


# ================================================================== Student t
def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-16
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 10_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def regularized_beta(a: float, b: float, x: float) -> float:
    """I_x(a, b), the regularized incomplete beta function (a, b > 0, 0 <= x <= 1)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    front = math.exp(log_front)
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """CDF of Student's t distribution with ``df`` > 0 degrees of freedom."""
    if df <= 0:
        raise ValueError(f"df must be > 0, got {df}")
    if t == 0.0:
        return 0.5
    tail = 0.5 * regularized_beta(0.5 * df, 0.5, df / (df + t * t))
    return 1.0 - tail if t > 0 else tail


def t_ppf(p: float, df: float) -> float:
    """Quantile of Student's t distribution (inverse of :func:`t_cdf`), 0 < p < 1.

    Implemented without scipy (bisection on :func:`t_cdf`, relative accuracy ~1e-14).
    """
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if df <= 0:
        raise ValueError(f"df must be > 0, got {df}")
    if p == 0.5:
        return 0.0
    if p < 0.5:
        return -t_ppf(1.0 - p, df)
    if df == 1:  # Cauchy, exact
        return math.tan(math.pi * (p - 0.5))
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * hi:
            break
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Stat:
    """Mean and 95 % confidence interval of n values (Student t, n - 1 dof).

    half_width = t_{0.975, n-1} s / sqrt(n) with s the sample standard deviation (ddof 1);
    NaN for n < 2. Non-finite or missing values are left out (n counts the others).
    """

    mean: float
    std: float
    half_width: float
    n: int

    @property
    def low(self) -> float:
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        return self.mean + self.half_width


def mean_ci(values: Iterable[float | None], confidence: float = 0.95) -> Stat:
    """:class:`Stat` of the finite values in ``values``."""
    x = np.array([v for v in values if v is not None], dtype=np.float64)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return Stat(math.nan, math.nan, math.nan, 0)
    mean = float(x.mean())
    if n < 2:
        return Stat(mean, math.nan, math.nan, 1)
    std = float(x.std(ddof=1))
    t = t_ppf(0.5 + 0.5 * confidence, n - 1)
    return Stat(mean, std, t * std / math.sqrt(n), n)


# ================================================================== policies
def summarize_rows(rows: Sequence[dict[str, Any]]) -> dict[str, Stat]:
    """Mean and confidence interval of every metric over episode rows."""
    return {metric: mean_ci(r[metric] for r in rows) for metric in METRICS}


def _scale(config: ReconConfig, group: str) -> float:
    return config.alpha_max if group == "ugv" else config.omega_max


Actor = Callable[[np.ndarray], np.ndarray]  # (B*n, D) float64 -> (B*n, dim) physical


@dataclass
class _Policy:
    """A resolved policy spec; ``actor(config, group, seeds)`` builds a fresh per-batch actor,
    or returns None when this policy does not act for ``group`` (a part of an ``A+B`` spec)."""

    name: str
    spec: str
    kind: str  # builtin, sb3, callable, object, composite
    payload: Any = None
    parts: list[_Policy] = field(default_factory=list)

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
        if isinstance(g, str) and g in _GROUPS and g != group:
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
    ) -> Actor:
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


def _builtin_actor(name: str, config: ReconConfig, group: str, seeds: Sequence[int]) -> Actor:
    dim, scale = _ACTION_DIM[group], _scale(config, group)
    if name == "analytic":
        from baselines.policies import UAVReferencePolicy, UGVReferencePolicy

        ref = (UGVReferencePolicy if group == "ugv" else UAVReferencePolicy)(config)
        return lambda obs: ref.predict(obs)[0]
    if name == "zero":
        return lambda obs: np.zeros((obs.shape[0], dim))
    # random: uniform in the action box, one generator per (seed, group), common numbers.
    gi = _GROUPS.index(group)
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
    try:
        from baselines.learned import OBS_TRANSFORMS
    except ImportError as exc:
        raise BenchmarkError(
            f"policy {str(payload['path'])!r} was trained on observation {name!r}, but "
            f"baselines.learned cannot be imported: {exc}"
        ) from exc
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
    if train is not None and train.get("group") in _GROUPS and train["group"] != group:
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

    want = (seen(group), (_ACTION_DIM[group],))
    if (obs_shape, act_shape) == want:
        vn = payload["vecnormalize"]
        vn_shape = getattr(getattr(vn, "observation_space", None), "shape", None)
        if vn is not None and vn_shape is not None and vn_shape != obs_shape:
            return f"its vecnormalize.pkl has observations of shape {vn_shape}, not {obs_shape}"
        return None
    other = [
        g
        for g in _GROUPS
        if g != group and (obs_shape, act_shape) == ((obs_dims[g],), (_ACTION_DIM[g],))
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
def resolve_policy(spec: Any, name: str | None = None) -> _Policy:
    """A policy spec (see the module doc) or an object with ``predict`` -> resolved policy.

    Files are loaded here (so a bad file fails before any episode).
    """
    if not isinstance(spec, str):
        if not callable(getattr(spec, "predict", None)):
            raise BenchmarkError(
                f"policy {spec!r} is neither a spec string nor an object with predict()"
            )
        return _Policy(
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
        return _Policy(name or "+".join(p.name for p in parts), text, "composite", parts=parts)
    if text in BUILTIN_POLICIES:
        return _Policy(name or text, text, "builtin", text)
    if text.endswith(".zip") or Path(text).suffix == ".zip":
        payload = load_sb3(text)
        return _Policy(name or Path(text).stem, text, "sb3", payload)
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
            return _Policy(name or attr, text, "object", obj)
        if not callable(obj):
            raise BenchmarkError(f"policy {text!r}: {attr!r} is not callable")
        return _Policy(name or attr.rsplit(".", 1)[-1], text, "callable", obj)
    if Path(text).exists():
        raise BenchmarkError(f"policy file {text!r}: only SB3 .zip model files are supported")
    raise BenchmarkError(
        f"unknown policy {text!r}: use one of {BUILTIN_POLICIES}, a PATH.zip SB3 model file, "
        "or module:callable"
    )


def resolve_scenarios(names: str | Sequence[str]) -> list[str]:
    names = [names] if isinstance(names, str) else list(names)
    if not names:
        raise BenchmarkError("no scenarios given")
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise BenchmarkError(f"unknown scenario(s) {unknown}; known: {sorted(SCENARIOS)}")
    if len(set(names)) != len(names):
        raise BenchmarkError(f"repeated scenario in {names}")
    return names


def resolve_seeds(seeds: int | Sequence[int]) -> list[int]:
    if isinstance(seeds, int | np.integer) and not isinstance(seeds, bool):
        if seeds < 1:
            raise BenchmarkError(f"seeds: need at least one seed, got {seeds}")
        return list(range(int(seeds)))
    out = []
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0:
            raise BenchmarkError(f"seeds: every seed must be a non-negative int, got {s!r}")
        out.append(int(s))
    if not out:
        raise BenchmarkError("seeds: need at least one seed")
    if len(set(out)) != len(out):
        raise BenchmarkError(f"seeds: repeated seed in {out}")
    return out


# ================================================================== running
@dataclass
class BenchmarkResult:
    """Everything a benchmark produced.

    episodes: one dict per (scenario, policy, seed) with :data:`EPISODE_COLUMNS`.
    summary: ``summary[scenario][policy][metric]`` -> :class:`Stat`.
    timeseries: ``timeseries[scenario][policy]`` -> ``{"uav_radius_error": (K,) mean over UAVs
        of |radius error| [m], "ugv_velocity_spread": (K+1,) [m/s]}`` for ``seeds[0]``.
    files: paths written by :meth:`write`.
    """

    group: str
    policies: list[str]
    policy_specs: list[str]
    scenarios: list[str]
    seeds: list[int]
    configs: dict[str, ReconConfig]
    reward: str
    episodes: list[dict[str, Any]]
    summary: dict[str, dict[str, dict[str, Stat]]]
    timeseries: dict[str, dict[str, dict[str, np.ndarray]]]
    command: str | None = None
    files: list[Path] = field(default_factory=list)

    @property
    def metrics(self) -> list[str]:
        return table_metrics(self.group)

    def best(self, scenario: str, metric: str) -> set[str]:
        """Policies with the best mean of ``metric`` on ``scenario`` (ties all count)."""
        direction = METRICS[metric].direction
        if direction is None:
            return set()
        means = {
            p: self.summary[scenario][p][metric].mean
            for p in self.policies
            if math.isfinite(self.summary[scenario][p][metric].mean)
        }
        if len(means) < 2:
            return set()
        target = max(means.values()) if direction == "higher" else min(means.values())
        tol = 1e-12 * max(1.0, abs(target))
        return {p for p, v in means.items() if abs(v - target) <= tol}

    def markdown(self) -> str:
        """The results as Markdown: one table per scenario, rows metrics, columns policies."""
        lines = [
            f"Benchmark of the **{self.group}** group: mean ± 95 % confidence half-width "
            f"(Student t) over {len(self.seeds)} seeds ({_seed_text(self.seeds)}), "
            f"{self._steps_text()} steps per episode, reward {self.reward!r}. "
            "Best mean in **bold**; ↑ higher is better, ↓ lower is better, · descriptive.",
            "",
        ]
        if self.command:
            lines[0:0] = [f"Command: `{self.command}`", ""]
        for scen in self.scenarios:
            lines.append(f"### {scen}: {SCENARIOS[scen].description}")
            lines.append("")
            lines.append("| metric | | " + " | ".join(self.policies) + " |")
            lines.append("|---|---|" + "---|" * len(self.policies))
            for metric in self.metrics:
                spec = METRICS[metric]
                arrow = {"higher": "↑", "lower": "↓", None: "·"}[spec.direction]
                label = spec.label + (f" [{spec.unit}]" if spec.unit else "")
                best = self.best(scen, metric)
                cells = []
                for p in self.policies:
                    cell = _cell(
                        self.summary[scen][p][metric], spec.fmt, len(self.seeds), spec.interval
                    )
                    cells.append(f"**{cell}**" if p in best else cell)
                lines.append(f"| {label} | {arrow} | " + " | ".join(cells) + " |")
            lines.append("")
        return "\n".join(lines)

    def _steps_text(self) -> str:
        steps = sorted({c.episode_steps for c in self.configs.values()})
        return "/".join(str(s) for s in steps)

    # ---------------------------------------------------------------- files
    def to_json(self) -> dict[str, Any]:
        return json_safe(
            {
                "command": self.command,
                "group": self.group,
                "policies": dict(zip(self.policies, self.policy_specs, strict=True)),
                "scenarios": {
                    s: {
                        "description": SCENARIOS[s].description,
                        "config": dataclasses.asdict(self.configs[s]),
                    }
                    for s in self.scenarios
                },
                "seeds": self.seeds,
                "reward": self.reward,
                "metrics": {
                    k: {"label": v.label, "direction": v.direction, "unit": v.unit}
                    for k, v in METRICS.items()
                },
                "summary": {
                    s: {
                        p: {
                            m: {
                                "mean": st.mean,
                                "std": st.std,
                                "ci95_half_width": st.half_width,
                                "ci95_low": st.low,
                                "ci95_high": st.high,
                                "n": st.n,
                            }
                            for m, st in self.summary[s][p].items()
                        }
                        for p in self.policies
                    }
                    for s in self.scenarios
                },
                "episodes": self.episodes,
            }
        )

    def write(self, out: str | Path, *, plots: bool = True) -> list[Path]:
        """Write results.md, results.csv, results.json and (``plots``) the PNG figures."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        files = []
        md = out / "results.md"
        md.write_text("# Benchmark results\n\n" + self.markdown() + "\n", encoding="utf-8")
        files.append(md)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(EPISODE_COLUMNS), lineterminator="\n")
        writer.writeheader()
        for row in self.episodes:
            writer.writerow({k: "" if row.get(k) is None else row.get(k) for k in EPISODE_COLUMNS})
        (out / "results.csv").write_text(buf.getvalue(), encoding="utf-8")
        files.append(out / "results.csv")
        text = json.dumps(self.to_json(), indent=2, allow_nan=False)
        (out / "results.json").write_text(text + "\n", encoding="utf-8")
        files.append(out / "results.json")
        if plots:
            files += save_plots(self, out)
        self.files = files
        return files


def _seed_text(seeds: Sequence[int]) -> str:
    if list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))) and len(seeds) > 2:
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return "seeds " + ", ".join(str(s) for s in seeds)


def _cell(st: Stat, fmt: str, n_total: int, interval: bool = True) -> str:
    if st.n == 0:
        return "n/a"
    text = f"{st.mean:{fmt}}"
    if interval and math.isfinite(st.half_width):
        text += f" ± {st.half_width:{fmt}}"
    if st.n < n_total:
        text += f" (n={st.n})"
    return text


def _check_policies(policies: list[_Policy], configs: dict[str, ReconConfig], group: str) -> None:
    """Every policy must act for every tested group of every scenario: shapes and one probe
    call on the scenario's first observation (seed 0). Raises :class:`BenchmarkError`."""
    from recon_env.team import BatchedTeam

    groups = _GROUPS if group == "both" else (group,)
    for scen, cfg in configs.items():
        team = BatchedTeam(cfg, 1, learners=_GROUPS)
        team.reset([np.random.default_rng(0)])
        obs = _default_obs(team)
        obs_dims = {g: obs[g].shape[-1] for g in _GROUPS}
        for g in groups:
            n, dim, obs_dim = len(team.names[g]), _ACTION_DIM[g], obs_dims[g]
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
                    act = pol.actor(cfg, g, [0], obs_dims)(obs[g].reshape(n, obs_dim))
                    act = _shape_actions(act, n, dim)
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


def _default_obs(team: Any) -> dict[str, np.ndarray]:
    """The default on-board observations (B, n, D) float64 of both groups (writeable copies):
    what every policy acts from, as the reference controllers do."""
    w = team.world
    return {
        "ugv": np.array(w.ugv_obs, dtype=np.float64),
        "uav": np.array(w.uav_obs, dtype=np.float64),
    }


def _shape_actions(act: np.ndarray, rows: int, dim: int) -> np.ndarray:
    act = np.asarray(act, dtype=np.float64)
    if act.shape == (rows, dim):
        return act
    if act.size == rows * dim and act.shape in ((rows,), (rows * dim,), (rows, 1, dim)):
        return act.reshape(rows, dim)
    raise BenchmarkError(
        f"actions of shape {act.shape} for {rows} observations; expected ({rows}, {dim})"
    )


def _run_batch(
    policy: _Policy,
    config: ReconConfig,
    group: str,
    seeds: Sequence[int],
    *,
    reward_fn: Any,
    on_step: Callable[[int], None] | None = None,
) -> tuple[list[Rollout], dict[str, np.ndarray], float]:
    """Run the episodes of ``seeds`` for one policy and scenario in one batch.

    Returns the rollouts, the returns per group ((B,) summed over steps, mean over agents;
    NaN for a group the reward leaves out) and the batch wall time [s].
    """
    from recon_env.team import BatchedTeam

    groups = _GROUPS if group == "both" else (group,)
    t0 = time.perf_counter()
    B, K = len(seeds), config.episode_steps
    team = BatchedTeam(config, B, learners=groups, reward_fn=reward_fn)
    team.reset([np.random.default_rng(s) for s in seeds])
    spaces = team.observation_fn.spaces(config)
    obs_dims = {g: int(spaces[g].shape[-1]) for g in _GROUPS}
    actors = {g: policy.actor(config, g, seeds, obs_dims) for g in groups if team.names[g]}
    rec = RolloutRecorder(team.core, K)
    returns = {g: np.zeros(B) for g in _GROUPS}
    paid = dict.fromkeys(_GROUPS, False)

    for k in range(K + 1):
        rec.state(k)
        if k == K:
            break
        rec.before_step(k, team.world.uav_avoiding)
        obs = _default_obs(team)
        actions = {}
        for g in groups:
            n, dim = len(team.names[g]), _ACTION_DIM[g]
            if n == 0:
                actions[g] = np.zeros((B, 0, dim))
                continue
            flat = obs[g].reshape(B * n, obs_dims[g])
            act = _shape_actions(actors[g](flat), B * n, dim)
            actions[g] = act.reshape(B, n, dim)
        team.step(actions)
        rec.after_step(k, team.world.uav_omega)
        rewards = team.reward_fn(team.world)
        for g in _GROUPS:
            r = rewards.get(g)
            if r is not None and np.size(r):
                returns[g] += np.asarray(r, dtype=np.float64).reshape(B, -1).mean(axis=1)
                paid[g] = True
        if on_step is not None:
            on_step(k + 1)
    wall = time.perf_counter() - t0

    rollouts = rec.rollouts(config, [int(seed) for seed in seeds])
    out_returns = {g: (returns[g] if paid[g] else np.full(B, np.nan)) for g in _GROUPS}
    return rollouts, out_returns, wall


def _prepare(
    policies: Any,
    group: str,
    seeds: int | Sequence[int],
    scenarios: str | Sequence[str],
    reward_fn: Any,
    overrides: Mapping[str, Any] | None,
) -> tuple[list[str], list[int], dict[str, ReconConfig], Any, str, list[_Policy]]:
    """Resolve and check everything before any episode runs (errors: BenchmarkError)."""
    from recon_env.hooks import resolve_reward_fn

    if group not in GROUP_CHOICES:
        raise BenchmarkError(f"group must be one of {GROUP_CHOICES}, got {group!r}")
    scen_names = resolve_scenarios(scenarios)
    seed_list = resolve_seeds(seeds)
    configs = {}
    for s in scen_names:
        try:
            configs[s] = SCENARIOS[s].config(**dict(overrides or {}))
        except (TypeError, ValueError) as exc:
            raise BenchmarkError(f"scenario {s!r}: {exc}") from None
    try:
        reward = resolve_reward_fn(reward_fn)
    except (TypeError, ValueError) as exc:
        raise BenchmarkError(str(exc)) from None
    reward_name = (
        "default"
        if reward_fn is None
        else reward_fn
        if isinstance(reward_fn, str)
        else type(reward).__name__
    )

    if isinstance(policies, str):
        policies = [p for p in policies.split(",") if p.strip()]
    if isinstance(policies, Mapping):
        resolved = [resolve_policy(v, name=k) for k, v in policies.items()]
    else:
        resolved = [resolve_policy(p) for p in policies]
    if not resolved:
        raise BenchmarkError("no policies given")
    names = [p.name for p in resolved]
    if len(set(names)) != len(names):
        raise BenchmarkError(f"repeated policy name in {names}; name them with NAME=SPEC")
    _check_policies(resolved, configs, group)
    return scen_names, seed_list, configs, reward, str(reward_name), resolved


def _seed_task(
    policies: Any, group: str, seed: int, scenarios: Any, reward_fn: Any, overrides: Any
) -> BenchmarkResult:
    """One seed of a Ray benchmark sweep (runs in a Ray worker)."""
    return run_benchmark(
        policies, group, [seed], scenarios, None, reward_fn, False, overrides=overrides,
        plots=False,
    )  # fmt: skip


def _run_benchmark_ray(
    policies: Any,
    group: str,
    seeds: int | Sequence[int],
    scenarios: str | Sequence[str],
    out: str | Path | None,
    reward_fn: Any,
    progress: bool,
    *,
    overrides: Mapping[str, Any] | None,
    plots: bool,
    command: str | None,
    address: str | None,
) -> BenchmarkResult:
    """The benchmark with each seed a Ray task; the same episodes as the local run (every
    episode depends on its seed alone), merged in the local order."""
    try:
        import ray
    except ImportError:
        raise BenchmarkError("--ray needs Ray: pip install 'recon-env[rllib]'") from None
    scen_names, seed_list, configs, _, reward_name, resolved = _prepare(
        policies, group, seeds, scenarios, reward_fn, overrides
    )
    names = [p.name for p in resolved]
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    task = ray.remote(_seed_task)
    specs = policies if isinstance(policies, str | Mapping) else list(policies)
    refs = [task.remote(specs, group, s, scen_names, reward_fn, overrides) for s in seed_list]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(refs), unit="seed", desc="benchmark (ray)")
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        if bar is not None:
            bar.update(len(ready))
    if bar is not None:
        bar.close()
    parts = ray.get(refs)
    episodes: list[dict[str, Any]] = []
    summary: dict[str, dict[str, dict[str, Stat]]] = {}
    for scen in scen_names:
        summary[scen] = {}
        for pol in names:
            rows = [
                row
                for part in parts
                for row in part.episodes
                if row["scenario"] == scen and row["policy"] == pol
            ]
            episodes += rows
            summary[scen][pol] = summarize_rows(rows)
    result = BenchmarkResult(
        group=group,
        policies=names,
        policy_specs=[p.spec for p in resolved],
        scenarios=scen_names,
        seeds=seed_list,
        configs=configs,
        reward=reward_name,
        episodes=episodes,
        summary=summary,
        timeseries=parts[0].timeseries,
        command=command,
    )
    if out is not None:
        result.write(out, plots=plots)
    return result


def run_benchmark(
    policies: Sequence[Any] | Mapping[str, Any] | str,
    group: str = "uav",
    seeds: int | Sequence[int] = 20,
    scenarios: str | Sequence[str] = ("paper",),
    out: str | Path | None = None,
    reward_fn: Any = None,
    progress: bool = True,
    *,
    overrides: Mapping[str, Any] | None = None,
    plots: bool = True,
    command: str | None = None,
    use_ray: bool = False,
    ray_address: str | None = None,
) -> BenchmarkResult:
    """Run every policy on every scenario for every seed; see the module doc.

    policies: specs (``"analytic"``, ``"zero"``, ``"random"``, ``"PATH.zip"``,
        ``"module:callable"``, ``"NAME=SPEC"``, ``"A+B"``), objects with ``predict``, a
        comma-separated string of specs, or a dict name -> spec/object.
    group: ``"uav"``, ``"ugv"`` or ``"both"``: the group(s) the policies fly.
    seeds: a count (seeds 0..n-1) or a list of seeds.
    scenarios: names in :data:`SCENARIOS`.
    out: directory for results.md/.csv/.json and the figures (None: nothing written).
    reward_fn: the reward whose episode return is reported (a registered name or hook;
        default :class:`recon_env.hooks.TeamReward`).
    overrides: ReconConfig fields applied on top of every scenario (e.g. ``episode_steps``).
    use_ray: run each seed as a Ray task (local Ray, or the cluster at ``ray_address`` /
        ``RAY_ADDRESS``); the results equal the local run's, wall times aside.
    """
    if use_ray:
        return _run_benchmark_ray(
            policies, group, seeds, scenarios, out, reward_fn, progress,
            overrides=overrides, plots=plots, command=command, address=ray_address,
        )  # fmt: skip
    scen_names, seed_list, configs, reward, reward_name, resolved = _prepare(
        policies, group, seeds, scenarios, reward_fn, overrides
    )
    names = [p.name for p in resolved]

    # ------------------------------------------------------------ episodes
    total = len(resolved) * len(scen_names) * len(seed_list)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=total,
            unit="episode",
            desc="benchmark",
            bar_format="{l_bar}{bar}| {n:.1f}/{total_fmt} episodes [{elapsed}<{remaining}]"
            "{postfix}",
        )
    episodes: list[dict[str, Any]] = []
    summary: dict[str, dict[str, dict[str, Stat]]] = {}
    timeseries: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    done = 0
    B = len(seed_list)
    for scen in scen_names:
        cfg = configs[scen]
        K = cfg.episode_steps
        summary[scen], timeseries[scen] = {}, {}
        for pol in resolved:
            on_step = None
            if bar is not None:
                bar.set_postfix_str(f"{pol.name} on {scen}")
                every = max(1, K // 100)

                def on_step(k: int, _every: int = every, _K: int = K, _done: int = done) -> None:
                    if k % _every == 0 or k == _K:
                        bar.update(_done + B * k / _K - bar.n)

            rollouts, returns, wall = _run_batch(
                pol, cfg, group, seed_list, reward_fn=reward, on_step=on_step
            )
            done += B
            rows = []
            for b, ro in enumerate(rollouts):
                m = episode_metrics(ro)
                row = {
                    "policy": pol.name,
                    "scenario": scen,
                    "seed": seed_list[b],
                    "group": group,
                    "steps": ro.steps,
                }
                row.update({k: m.get(k) for k in EPISODE_COLUMNS if k in m})
                for g in _GROUPS:
                    v = float(returns[g][b])
                    row[f"return_{g}"] = v if math.isfinite(v) else None
                row["wall_time_s"] = wall / B
                row["batch_size"] = B
                row["batch_wall_time_s"] = wall
                rows.append({k: row.get(k) for k in EPISODE_COLUMNS})
            episodes += rows
            summary[scen][pol.name] = summarize_rows(rows)
            first = rollouts[0]
            timeseries[scen][pol.name] = {
                "uav_radius_error": (
                    np.abs(metrics.uav_radius_error(first)).mean(axis=1)
                    if first.uav_pos.shape[1]
                    else np.full(first.steps, np.nan)
                ),
                "ugv_velocity_spread": metrics.velocity_spread(first.ugv_vel),
            }
            del rollouts
    if bar is not None:
        bar.n = total
        bar.refresh()
        bar.close()

    result = BenchmarkResult(
        group=group,
        policies=names,
        policy_specs=[p.spec for p in resolved],
        scenarios=scen_names,
        seeds=seed_list,
        configs=configs,
        reward=str(reward_name),
        episodes=episodes,
        summary=summary,
        timeseries=timeseries,
        command=command,
    )
    if out is not None:
        result.write(out, plots=plots)
    return result


# ================================================================== plots
def save_plots(result: BenchmarkResult, out: str | Path) -> list[Path]:
    """Per scenario: box plots of the table metrics across policies (``box_<scenario>.png``)
    and the time series of seeds[0] (``timeseries_<scenario>.png``)."""
    from matplotlib.figure import Figure

    out = Path(out)
    files = []
    names = result.metrics
    ncols = 3
    nrows = math.ceil(len(names) / ncols)
    for scen in result.scenarios:
        fig = Figure(figsize=(4.2 * ncols, 3.0 * nrows + 0.6), dpi=100, layout="constrained")
        axes = fig.subplots(nrows, ncols, squeeze=False)
        for ax, metric in zip(axes.ravel(), names, strict=False):
            spec = METRICS[metric]
            data = []
            for p in result.policies:
                vals = [
                    r[metric]
                    for r in result.episodes
                    if r["scenario"] == scen and r["policy"] == p and r[metric] is not None
                ]
                vals = np.asarray(vals, dtype=np.float64)
                data.append(vals[np.isfinite(vals)])
            ax.boxplot(data, tick_labels=result.policies)
            arrow = {"higher": " (higher better)", "lower": " (lower better)", None: ""}
            unit = f" [{spec.unit}]" if spec.unit else ""
            ax.set_title(spec.label + unit + arrow[spec.direction], fontsize=8)
            ax.tick_params(labelsize=7)
            finite = np.concatenate([d for d in data if d.size] or [np.zeros(0)])
            if finite.size and finite.min() > 0 and finite.max() / finite.min() > 1e3:
                ax.set_yscale("log")
        for ax in axes.ravel()[len(names) :]:
            ax.set_visible(False)
        fig.suptitle(f"{scen}: {result.group} policies, {len(result.seeds)} seeds", fontsize=10)
        path = out / f"box_{scen}.png"
        fig.savefig(path)
        files.append(path)

        fig = Figure(figsize=(10, 4.2), dpi=100, layout="constrained")
        ax1, ax2 = fig.subplots(1, 2)
        styles = ("-", "--", ":", "-.")  # overlapping curves (a group on autopilot) stay visible
        for i, p in enumerate(result.policies):
            ts = result.timeseries[scen][p]
            style = {"label": p, "linestyle": styles[i % len(styles)], "linewidth": 1.6}
            ax1.plot(np.arange(ts["uav_radius_error"].size), ts["uav_radius_error"], **style)
            ax2.plot(np.arange(ts["ugv_velocity_spread"].size), ts["ugv_velocity_spread"], **style)
        ax1.set(
            xlabel="step k",
            ylabel="mean |radius error| [m]",
            yscale="log",
            title="UAV radius error (mean over UAVs)",
        )
        ax2.set(
            xlabel="step k",
            ylabel="velocity spread [m/s]",
            yscale="log",
            title="UGV velocity spread max_i ||u_i - mean u||",
        )
        for ax in (ax1, ax2):
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
        fig.suptitle(f"{scen}: seed {result.seeds[0]}", fontsize=10)
        path = out / f"timeseries_{scen}.png"
        fig.savefig(path)
        files.append(path)
    return files


# ================================================================== command line
def parse_seeds(text: str) -> list[int]:
    """``"20"`` -> 0..19; ``"3,5,8"`` -> that list (``"5,"`` is seed 5); ``"100-119"`` ->
    100..119 inclusive."""
    text = text.strip()
    try:
        if "," in text:
            return [int(t) for t in text.split(",") if t.strip()]
        if "-" in text:
            lo, hi = (int(t) for t in text.split("-", 1))
            if hi < lo:
                raise ValueError
            return list(range(lo, hi + 1))
        n = int(text)
    except ValueError:
        raise BenchmarkError(
            f"--seeds {text!r}: expected a count (20), a list (3,5,8) or a range (100-119)"
        ) from None
    if n < 1:
        raise BenchmarkError(f"--seeds {text!r}: need at least one seed")
    return list(range(n))


def add_parser(sub: Any) -> Any:
    """Add the ``benchmark`` subcommand to the CLI's subparsers."""
    p = sub.add_parser(
        "benchmark",
        help="compare policies against the analytic controllers over seeds and scenarios",
        description="Run policies on named scenarios over seeds (same initial conditions for "
        "every policy) and write results.md, results.csv, results.json and box/time-series "
        "plots into --out. SB3 model files are unpickled: name only files you trust.",
    )
    p.add_argument(
        "--policies",
        default="analytic,zero,random",
        help="comma-separated: analytic, zero, random, PATH.zip (SB3), module:callable, "
        "NAME=SPEC, A+B (default: analytic,zero,random)",
    )
    p.add_argument("--group", choices=GROUP_CHOICES, default="uav", help="(default: uav)")
    p.add_argument(
        "--seeds", default="20", help="a count (20 = seeds 0..19), a list 3,5,8 or a range 100-119"
    )
    p.add_argument(
        "--scenarios",
        default="paper",
        help=f"comma-separated, from: {', '.join(SCENARIOS)} (default: paper)",
    )
    p.add_argument("--steps", type=int, default=None, help="episode length K for every scenario")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a ReconConfig field in every scenario (repeatable)",
    )
    p.add_argument("--reward", default="default", help="registered reward for the returns")
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="tables and data files only")
    p.add_argument(
        "--ray",
        action="store_true",
        help="run each seed as a Ray task (needs the rllib extra); same results as locally",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster address for --ray (default: RAY_ADDRESS, else a local Ray)",
    )
    return p


def command_line(args: Any) -> str:
    """The ``recon-env benchmark`` command equivalent to parsed ``args`` (for the reports)."""
    parts = [
        "recon-env benchmark",
        f"--policies {args.policies}",
        f"--group {args.group}",
        f"--seeds {args.seeds}",
        f"--scenarios {args.scenarios}",
    ]
    if args.steps is not None:
        parts.append(f"--steps {args.steps}")
    parts += [f"--set {o}" for o in args.overrides]
    if args.reward != "default":
        parts.append(f"--reward {args.reward}")
    if getattr(args, "ray", False):
        parts.append("--ray")
    parts.append(f"--out {args.out}")
    return " ".join(parts)


def cli_main(args: Any) -> int:
    """``recon-env benchmark``: run, write the files, print the table."""
    from recon_env.cli import UsageError, parse_overrides

    overrides = parse_overrides(args.overrides)
    if args.steps is not None:
        if args.steps < 1:
            raise UsageError(f"--steps must be >= 1, got {args.steps}")
        overrides["episode_steps"] = args.steps
    command = command_line(args)
    try:
        result = run_benchmark(
            args.policies,
            group=args.group,
            seeds=parse_seeds(args.seeds),
            scenarios=[s.strip() for s in args.scenarios.split(",") if s.strip()],
            out=args.out,
            reward_fn=args.reward,
            progress=not args.no_progress,
            overrides=overrides,
            plots=not args.no_plots,
            command=command,
            use_ray=args.ray,
            ray_address=args.address,
        )
    except BenchmarkError as exc:
        raise UsageError(str(exc)) from None
    print(result.markdown())
    print(f"wrote {', '.join(p.name for p in result.files)} to {args.out}")
    return 0
