"""The typed training configuration (cleanrl style: one frozen dataclass, JSON-loadable)."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn, Self

from recon_env.config import ReconConfig
from recon_env.policy_file import config_from_json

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


def _tuple(x: Any) -> tuple:
    return tuple(x) if isinstance(x, list | tuple) else (x,)


class JsonConfig:
    """The I/O of a frozen dataclass configuration saved as a run's ``config.json``:
    :meth:`to_dict` is its JSON (tuple fields as lists), :meth:`from_dict` rejects unknown
    fields (a ``_comment`` aside)."""

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    def to_json(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names - {"_comment"})
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown fields {unknown}")
        return cls(**{k: v for k, v in d.items() if k in names})

    @classmethod
    def from_json(cls, path: str | Path) -> Self:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def replace(self, **changes: Any) -> Self:
        return dataclasses.replace(self, **changes)

    def _fail(self, name: str, reason: str) -> NoReturn:
        """The ValueError of a bad field: ``Class.name: reason``."""
        raise ValueError(f"{type(self).__name__}.{name}: {reason}")

    def _check_ints(self, names: tuple[str, ...], minimum: int) -> None:
        """:meth:`_fail` for the first field of ``names`` that is not an int >= ``minimum``
        (a bool is not one)."""
        for name in names:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
                self._fail(name, f"must be an int >= {minimum}, got {v!r}")


def run_fields(config: str | Path | None, resume: str | Path | None) -> dict[str, Any]:
    """The fields a run starts from: the ``--config`` JSON, else the ``config.json`` of the
    run whose checkpoint ``--resume`` continues (``RUN/checkpoints/CKPT``), else none."""
    if config:
        return json.loads(Path(config).read_text())
    if resume:
        run_cfg = Path(resume).resolve().parent.parent / "config.json"
        if run_cfg.exists():
            return json.loads(run_cfg.read_text())
    return {}


def apply_set(fields: dict[str, Any], items: list[str]) -> None:
    """Apply ``--set FIELD=VALUE`` items to ``fields`` in order (VALUE as JSON, else the text);
    SystemExit for an item without ``=``."""
    for item in items:
        if "=" not in item:
            raise SystemExit(f"--set needs FIELD=VALUE, got {item!r}")
        key, text = item.split("=", 1)
        try:
            fields[key.strip()] = json.loads(text)
        except json.JSONDecodeError:
            fields[key.strip()] = text


@dataclass(frozen=True)
class TrainConfig(JsonConfig):
    """Everything a training run depends on (saved as ``config.json`` beside the model).

    Run: algo (``ppo`` | ``sac``), group (``uav`` | ``ugv``), total_timesteps (summed over
    slots: one VecEnv step of n_envs environments of n agents counts n_envs * n), n_envs
    (simulated environments), seed, torch_threads.
    Environment: preset (``paper``), env_overrides (ReconConfig fields for training, e.g. a
    shorter ``episode_steps``), observation (hook name: ``default`` or ``uav_body``),
    reward (``default`` = the team reward of :mod:`recon_env.hooks`, or ``uav_shaped`` =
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
        fail = self._fail
        if self.algo not in ALGOS:
            fail("algo", f"one of {ALGOS}, got {self.algo!r}")
        if self.group not in GROUP_NAMES:
            fail("group", f"one of {GROUP_NAMES}, got {self.group!r}")
        self._check_ints(("total_timesteps", "n_envs", "torch_threads", "n_steps", "batch_size"), 1)
        self._check_ints(("eval_freq", "checkpoint_freq", "seed", "learning_starts"), 0)
        if not (0.0 < self.gamma <= 1.0):
            fail("gamma", f"must be in (0, 1], got {self.gamma}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            fail("learning_rate", f"must be > 0, got {self.learning_rate}")
        if self.activation not in ("tanh", "relu"):
            fail("activation", f"tanh or relu, got {self.activation!r}")
        if self.preset != "paper":
            fail("preset", f"only 'paper' is defined, got {self.preset!r}")
        object.__setattr__(self, "net_arch", tuple(int(x) for x in _tuple(self.net_arch)))
        object.__setattr__(self, "eval_seeds", tuple(int(x) for x in _tuple(self.eval_seeds)))
        object.__setattr__(self, "env_overrides", dict(self.env_overrides))
        object.__setattr__(self, "eval_overrides", dict(self.eval_overrides))
        object.__setattr__(self, "reward_weights", dict(self.reward_weights))
        self.env_config()  # validates the overrides
        self.eval_config()

    # ------------------------------------------------------------------ derived
    def env_config(self) -> ReconConfig:
        """The ReconConfig trained on (the preset with ``env_overrides``)."""
        return config_from_json(self.env_overrides)

    def eval_config(self) -> ReconConfig:
        """The ReconConfig evaluated on (the preset with ``eval_overrides``)."""
        return config_from_json(self.eval_overrides)

    def reward_fn(self) -> Any:
        """The reward hook: the team reward with this group's term from ``reward``."""
        from recon_env.hooks import TeamReward, UAVOrbitReward, UGVFlockReward
        from training.rewards import ShapedUAVReward

        classes = {
            "default": UAVOrbitReward if self.group == "uav" else UGVFlockReward,
            "uav_shaped": ShapedUAVReward,
        }
        if self.reward not in classes:
            raise ValueError(f"TrainConfig.reward: one of {sorted(classes)}, got {self.reward!r}")
        if self.reward == "uav_shaped" and self.group != "uav":
            raise ValueError("TrainConfig.reward: 'uav_shaped' is a UAV reward")
        term = classes[self.reward](**self.reward_weights)
        return TeamReward(**{self.group: term})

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
    loaded with :func:`recon_env.policy_file.load_policy`)."""
    return algo_class(algo).load(str(path), env=env, device="cpu", **kwargs)
