"""The typed training configuration (cleanrl style: one frozen dataclass, JSON-loadable)."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn, Self

import numpy as np

from recon_env.policies.policy_file import config_from_json
from recon_env.sim.config import FLOAT_LIMIT, ReconConfig

ALGOS = ("ppo", "sac")
#: The TrainConfig fields each algorithm's SB3 constructor takes (``sac_batch_size`` is SAC's
#: ``batch_size``).
ALGO_FIELDS = {
    "ppo": ("n_steps", "batch_size", "n_epochs", "gae_lambda", "clip_range", "ent_coef",
            "vf_coef", "max_grad_norm", "target_kl"),
    "sac": ("buffer_size", "learning_starts", "sac_batch_size", "train_freq", "gradient_steps",
            "tau"),
}  # fmt: skip
GROUP_NAMES = ("uav", "ugv")

# Limits of a configuration's values (kept well inside what torch, numpy and the simulator
# take: a seed beyond them overflowed torch.manual_seed, a width beyond them was a MemoryError).
MAX_INT = 10**12  # |x| of every int field (frames, sizes, steps), as ReconConfig's MAX_STEPS
MAX_SEED = 2**32 - 1  # seeds (the run's and the evaluation's) are in [0, MAX_SEED]
MAX_WIDTH = 2**16  # a hidden layer's width
MAX_THREADS = 1024  # torch_threads / numba_threads
MAX_JSON_DEPTH = 32  # nesting of a configuration file or of a field's JSON value
MAX_JSON_BYTES = 1 << 20  # a configuration file is kilobytes


def json_depth(value: Any, limit: int = MAX_JSON_DEPTH) -> int:
    """Nesting depth of lists/tuples/dicts in ``value`` (0 for a scalar), counted without
    recursion and stopping past ``limit`` (returns ``limit + 1`` then)."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            v = list(v.values())
        if isinstance(v, list | tuple):
            d += 1
            if d > limit:
                return limit + 1
            deepest = max(deepest, d)
            stack.extend((x, d) for x in v)
    return deepest


def read_json(path: str | Path, what: str) -> dict[str, Any]:
    """The JSON object in the file ``path``; ValueError naming ``what`` and the file when it is
    missing, not a file, larger than :data:`MAX_JSON_BYTES`, not JSON, nested deeper than
    :data:`MAX_JSON_DEPTH` or not an object."""
    p = Path(path)
    where = f"{what} {str(p)!r}"
    if not p.exists():
        raise ValueError(f"{where}: no such file")
    if not p.is_file():
        raise ValueError(f"{where}: not a file")
    try:
        size = p.stat().st_size
        if size > MAX_JSON_BYTES:
            raise ValueError(f"{where}: {size} bytes, more than a configuration file holds")
        text = p.read_text(encoding="utf-8")
        value = json.loads(text)
    except RecursionError:
        raise ValueError(f"{where}: nested deeper than {MAX_JSON_DEPTH} levels") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{where}: cannot be read as JSON: {exc}") from None
    if json_depth(value) > MAX_JSON_DEPTH:
        raise ValueError(f"{where}: nested deeper than {MAX_JSON_DEPTH} levels")
    if not isinstance(value, dict):
        raise ValueError(f"{where}: must hold a JSON object, got {type(value).__name__}")
    return value


@functools.cache
def _scalar_kinds(cls: type) -> dict[str, tuple[str, bool]]:
    """{field: (kind, optional)} of the dataclass fields of ``cls`` declared ``bool``, ``int``,
    ``float`` or ``str`` (optionally ``| None``)."""
    kinds = {}
    for name, hint in typing.get_type_hints(cls).items():
        args = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
        optional = type(None) in args
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1 and rest[0] in (bool, int, float, str):
            kinds[name] = (rest[0].__name__, optional)
    return {f.name: kinds[f.name] for f in dataclasses.fields(cls) if f.name in kinds}


def check_scalar(where: str, kind: str, value: Any, optional: bool = False) -> Any:
    """``value`` as a plain Python ``kind`` (``bool``: True or False only, not the string
    "False" nor 0/1; ``int``: an int, not a bool, with |x| <= :data:`MAX_INT`; ``float``: a
    real number, not a bool, finite, with |x| <= FLOAT_LIMIT; ``str``), None where
    ``optional``; ValueError ``where: reason`` otherwise."""
    if value is None and optional:
        return None
    alt = " or null" if optional else ""
    if kind == "bool":
        if isinstance(value, bool | np.bool_):
            return bool(value)
        raise ValueError(f"{where}: must be a boolean (JSON true or false){alt}, got {value!r}")
    if kind == "str":
        if isinstance(value, str):
            return value
        raise ValueError(f"{where}: must be a string{alt}, got {value!r}")
    if isinstance(value, bool | np.bool_):
        raise ValueError(f"{where}: must be a number{alt}, not a boolean, got {value!r}")
    if kind == "int":
        if not isinstance(value, int | np.integer):
            raise ValueError(f"{where}: must be an integer{alt}, got {value!r}")
        if abs(int(value)) > MAX_INT:
            raise ValueError(f"{where}: {int(value)} exceeds the limit {MAX_INT:.0e}")
        return int(value)
    if not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{where}: must be a number{alt}, got {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise ValueError(f"{where}: {value!r} exceeds the limit {FLOAT_LIMIT:.0e}") from None
    if not math.isfinite(v):
        raise ValueError(f"{where}: must be finite, got {value!r}")
    if abs(v) > FLOAT_LIMIT:
        raise ValueError(f"{where}: {value!r} exceeds the limit {FLOAT_LIMIT:.0e}")
    return v


class JsonConfig:
    """The I/O of a frozen dataclass configuration saved as a run's ``config.json``:
    :meth:`to_dict` is its JSON (tuple fields as lists), :meth:`from_dict` rejects unknown
    fields (a ``_comment`` aside). Subclasses call :meth:`_check_scalars` first in their
    ``__post_init__`` and :meth:`_check_json` last."""

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    def to_text(self) -> str:
        """The ``config.json`` text (strict JSON: no NaN or infinity)."""
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"

    def to_json(self, path: str | Path) -> None:
        Path(path).write_text(self.to_text())

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        if not isinstance(d, dict):
            raise ValueError(f"{cls.__name__}: a JSON object of fields, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(str(k) for k in set(d) - names - {"_comment"})
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown fields {unknown}")
        return cls(**{k: v for k, v in d.items() if k in names})

    @classmethod
    def from_json(cls, path: str | Path) -> Self:
        """The configuration in the file ``path`` (:func:`read_json`); ValueError naming the
        file and the field."""
        fields = read_json(path, f"{cls.__name__} file")
        try:
            return cls.from_dict(fields)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def replace(self, **changes: Any) -> Self:
        return dataclasses.replace(self, **changes)

    def _fail(self, name: str, reason: str) -> NoReturn:
        """The ValueError of a bad field: ``Class.name: reason``."""
        raise ValueError(f"{type(self).__name__}.{name}: {reason}")

    def _check_scalars(self) -> None:
        """Every field declared ``bool``, ``int``, ``float`` or ``str`` (or ``X | None``) holds
        one (:func:`check_scalar`), stored as the plain Python type."""
        cls = type(self).__name__
        for name, (kind, optional) in _scalar_kinds(type(self)).items():
            v = check_scalar(f"{cls}.{name}", kind, getattr(self, name), optional)
            object.__setattr__(self, name, v)

    def _check_json(self) -> None:
        """The configuration is plain JSON (it is saved as ``config.json`` before anything
        runs): no NaN or infinity, nothing nested deeper than :data:`MAX_JSON_DEPTH`."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if json_depth(v) > MAX_JSON_DEPTH:
                self._fail(f.name, f"nested deeper than {MAX_JSON_DEPTH} levels")
            try:
                json.dumps(v, allow_nan=False)
            except (TypeError, ValueError) as exc:
                self._fail(f.name, f"must be plain JSON (finite numbers): {exc}")

    def _check_derived(self, **makers: Any) -> None:
        """Build what each field makes (``field=callable``: its ReconConfig, its reward), the
        failure a ValueError naming the field (``Class.field: ReconConfig.x: reason``)."""
        for name, make in makers.items():
            try:
                make()
            except (TypeError, ValueError, OverflowError) as exc:
                self._fail(name, str(exc))

    def _check_ints(self, names: tuple[str, ...], minimum: int, maximum: int = MAX_INT) -> None:
        """:meth:`_fail` for the first field of ``names`` that is not an int in
        [``minimum``, ``maximum``] (a bool is not one)."""
        for name in names:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not minimum <= v <= maximum:
                self._fail(name, f"must be an int in [{minimum}, {maximum}], got {v!r}")

    def _check_seeds(self, name: str) -> tuple[int, ...]:
        """The field ``name`` as a non-empty tuple of seeds in [0, :data:`MAX_SEED`]."""
        v = getattr(self, name)
        seeds = tuple(v) if isinstance(v, list | tuple) else ()
        if not seeds or any(
            isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= MAX_SEED for s in seeds
        ):
            self._fail(name, f"a non-empty list of seeds in [0, {MAX_SEED}], got {v!r}")
        return seeds

    def _check_widths(self, name: str) -> tuple[int, ...]:
        """The field ``name`` as a tuple of layer widths in [1, :data:`MAX_WIDTH`]."""
        v = getattr(self, name)
        widths = tuple(v) if isinstance(v, list | tuple) else (v,)
        if not widths or any(
            isinstance(h, bool) or not isinstance(h, int) or not 1 <= h <= MAX_WIDTH for h in widths
        ):
            self._fail(name, f"a list of layer widths in [1, {MAX_WIDTH}], got {v!r}")
        return widths

    def _check_weights(self, name: str, cls: type) -> None:
        """The field ``name`` is a JSON object of ``cls``'s fields (a reward's weights) with
        values of their declared types (:func:`check_scalar`)."""
        v = getattr(self, name)
        if not isinstance(v, dict):
            self._fail(name, f"must be a JSON object, got {type(v).__name__}")
        kinds = _scalar_kinds(cls)
        for key, x in v.items():
            if key not in kinds:
                self._fail(name, f"{key!r} is not a field of {cls.__name__} ({sorted(kinds)})")
            kind, optional = kinds[key]
            check_scalar(f"{type(self).__name__}.{name}.{key}", kind, x, optional)
        object.__setattr__(self, name, dict(v))


def run_fields(config: str | Path | None, resume: str | Path | None) -> dict[str, Any]:
    """The fields a run starts from: the ``--config`` JSON, else the ``config.json`` of the
    run whose checkpoint ``--resume`` continues (``RUN/checkpoints/CKPT``), else none.
    ValueError naming the file when it cannot be read (:func:`read_json`)."""
    if config is not None:
        return read_json(config, "--config")
    if resume:
        run_cfg = Path(resume).resolve().parent.parent / "config.json"
        if run_cfg.exists():
            return read_json(run_cfg, f"--resume {resume}: the run's")
    return {}


def apply_set(fields: dict[str, Any], items: list[str]) -> None:
    """Apply ``--set FIELD=VALUE`` items to ``fields`` in order (VALUE as JSON, else the text:
    ``true``/``false`` are booleans, ``False`` stays a string and a boolean field refuses it);
    ValueError for an item without ``=`` or with a value nested too deep."""
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"--set needs FIELD=VALUE, got {item!r}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        except RecursionError:
            raise ValueError(f"--set {key.strip()}: nested too deep") from None
        if json_depth(value) > MAX_JSON_DEPTH:
            raise ValueError(f"--set {key.strip()}: nested deeper than {MAX_JSON_DEPTH} levels")
        fields[key.strip()] = value


@dataclass(frozen=True)
class TrainConfig(JsonConfig):
    """Everything a training run depends on (saved as ``config.json`` beside the model).

    Run: algo (``ppo`` | ``sac``), group (``uav`` | ``ugv``), total_timesteps (summed over
    slots: one VecEnv step of n_envs environments of n agents counts n_envs * n), n_envs
    (simulated environments), seed, torch_threads.
    Environment: preset (``paper``), env_overrides (ReconConfig fields for training, e.g. a
    shorter ``episode_steps``), observation (hook name: ``default`` or ``uav_body``),
    reward (``default`` = the team reward of :mod:`recon_env.task.hooks`, or ``uav_shaped`` =
    :class:`training.rewards.ShapedUAVReward`), reward_weights (fields of that reward's
    class), terminate_on_collision.
    Normalization: normalize_obs, normalize_reward, clip_obs (VecNormalize).
    Algorithm: learning_rate, net_arch (hidden sizes of policy and value networks),
    activation (``tanh`` | ``relu``), gamma, log_std_init; PPO: n_steps, batch_size,
    n_epochs, gae_lambda, clip_range, ent_coef, vf_coef, max_grad_norm, target_kl; SAC:
    buffer_size, learning_starts, sac_batch_size, train_freq, gradient_steps, tau.
    Logging: eval_freq (timesteps between evaluations, 0 = off), eval_seeds (held-out seeds
    of the evaluation preset), eval_steps (None = the preset's episode), eval_overrides
    (ReconConfig fields of the evaluation preset), checkpoint_freq (timesteps, 0 = off),
    tensorboard, progress_bar.
    """

    algo: str = "ppo"
    group: str = "uav"
    total_timesteps: int = 1_000_000
    n_envs: int = 16
    seed: int = 0
    torch_threads: int = 1
    # environment
    preset: str = "paper"
    env_overrides: dict[str, Any] = field(default_factory=dict)
    observation: str = "default"
    reward: str = "default"
    reward_weights: dict[str, float] = field(default_factory=dict)
    terminate_on_collision: bool = False
    # normalization
    normalize_obs: bool = True
    normalize_reward: bool = True
    clip_obs: float = 10.0
    # algorithm
    learning_rate: float = 3e-4
    net_arch: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    gamma: float = 0.99
    log_std_init: float = 0.0
    n_steps: int = 256
    batch_size: int = 4096
    n_epochs: int = 5
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    buffer_size: int = 300_000
    learning_starts: int = 10_000
    sac_batch_size: int = 256
    train_freq: int = 1
    gradient_steps: int = 1
    tau: float = 0.005
    # logging and evaluation
    eval_freq: int = 500_000
    eval_seeds: tuple[int, ...] = (1000, 1001, 1002, 1003, 1004)
    eval_steps: int | None = None
    eval_overrides: dict[str, Any] = field(default_factory=dict)
    checkpoint_freq: int = 500_000
    tensorboard: bool = True
    progress_bar: bool = True

    def __post_init__(self) -> None:
        self._check_scalars()
        fail = self._fail
        if self.algo not in ALGOS:
            fail("algo", f"one of {ALGOS}, got {self.algo!r}")
        if self.group not in GROUP_NAMES:
            fail("group", f"one of {GROUP_NAMES}, got {self.group!r}")
        self._check_ints(("total_timesteps", "n_envs", "n_steps", "batch_size", "n_epochs"), 1)
        self._check_ints(("buffer_size", "sac_batch_size", "train_freq", "gradient_steps"), 1)
        self._check_ints(("torch_threads",), 1, MAX_THREADS)
        self._check_ints(("seed",), 0, MAX_SEED)
        self._check_ints(("eval_freq", "checkpoint_freq", "learning_starts"), 0)
        if self.eval_steps is not None and self.eval_steps < 1:
            fail("eval_steps", f"None or an int >= 1, got {self.eval_steps!r}")
        for name in ("gamma", "gae_lambda", "clip_range", "tau"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                fail(name, f"must be in (0, 1], got {v!r}")
        for name in ("learning_rate", "clip_obs"):
            if getattr(self, name) <= 0:
                fail(name, f"must be > 0, got {getattr(self, name)!r}")
        for name in ("ent_coef", "vf_coef", "max_grad_norm"):
            if getattr(self, name) < 0:
                fail(name, f"must be >= 0, got {getattr(self, name)!r}")
        if self.target_kl is not None and self.target_kl <= 0:
            fail("target_kl", f"None or a number > 0, got {self.target_kl!r}")
        if self.activation not in ("tanh", "relu"):
            fail("activation", f"tanh or relu, got {self.activation!r}")
        if self.preset != "paper":
            fail("preset", f"only 'paper' is defined, got {self.preset!r}")
        from recon_env.task import body_frame  # noqa: F401  (registers the body-frame hooks)
        from recon_env.task.hooks import OBSERVATIONS

        if self.observation not in OBSERVATIONS:
            fail("observation", f"one of {sorted(OBSERVATIONS)}, got {self.observation!r}")
        object.__setattr__(self, "net_arch", self._check_widths("net_arch"))
        object.__setattr__(self, "eval_seeds", self._check_seeds("eval_seeds"))
        for name in ("env_overrides", "eval_overrides"):
            v = getattr(self, name)
            if not isinstance(v, dict):
                fail(name, f"must be a JSON object, got {type(v).__name__}")
            object.__setattr__(self, name, dict(v))
        self._check_weights("reward_weights", self.reward_class())
        self._check_json()
        self._check_derived(env_overrides=self.env_config, eval_overrides=self.eval_config)

    # ------------------------------------------------------------------ derived
    def env_config(self) -> ReconConfig:
        """The ReconConfig trained on (the preset with ``env_overrides``)."""
        return config_from_json(self.env_overrides)

    def eval_config(self) -> ReconConfig:
        """The ReconConfig evaluated on (the preset with ``eval_overrides``)."""
        return config_from_json(self.eval_overrides)

    def reward_class(self) -> type:
        """The reward class of this group's term (``reward``; ``reward_weights`` are its
        fields)."""
        from recon_env.task.hooks import UAVOrbitReward, UGVFlockReward
        from training.rewards import ShapedUAVReward

        classes = {
            "default": UAVOrbitReward if self.group == "uav" else UGVFlockReward,
            "uav_shaped": ShapedUAVReward,
        }
        if self.reward not in classes:
            raise ValueError(f"TrainConfig.reward: one of {sorted(classes)}, got {self.reward!r}")
        if self.reward == "uav_shaped" and self.group != "uav":
            raise ValueError("TrainConfig.reward: 'uav_shaped' is a UAV reward")
        return classes[self.reward]

    def reward_fn(self) -> Any:
        """The reward hook: the team reward with this group's term from ``reward``."""
        from recon_env.task.hooks import TeamReward

        return TeamReward(**{self.group: self.reward_class()(**self.reward_weights)})

    def algo_kwargs(self) -> dict[str, Any]:
        """The keywords of this algorithm's own SB3 constructor (:data:`ALGO_FIELDS`)."""
        return {name.removeprefix("sac_"): getattr(self, name) for name in ALGO_FIELDS[self.algo]}

    def run_name(self) -> str:
        """Seeded run name: ``{group}_{algo}_seed{seed}``."""
        return f"{self.group}_{self.algo}_seed{self.seed}"


def algo_class(algo: str) -> Any:
    from stable_baselines3 import PPO, SAC

    return {"ppo": PPO, "sac": SAC}[algo]


def load_model(algo: str, path: str | Path, env: Any = None, **kwargs: Any) -> Any:
    """Load a saved SB3 model of ``algo`` (on the CPU), to resume training it. SB3's loader
    deserializes the archive's pickled entries: only for checkpoints you made (policies are
    loaded with :func:`recon_env.policies.policy_file.load_policy`)."""
    return algo_class(algo).load(str(path), env=env, device="cpu", **kwargs)
