"""The typed configuration of :mod:`training.marl` (one frozen dataclass, JSON-loadable)
and the thread settings of a run."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from recon_env.sim.config import ReconConfig
from recon_env.task.hooks import GROUPS, UAVOrbitReward, UGVFlockReward, observation_names
from recon_env.task.set_observations import FRAME_OF, HOOKS, REFERENCE_FRAMES
from training.sb3_config import MAX_SEED, MAX_THREADS, JsonConfig

ALGOS = ("ippo", "mappo")
#: the size-invariant observations (recon_env.task.set_observations), read from the registry
SET_OBSERVATIONS = observation_names(masked_set=True)
NETWORKS = ("mlp", "deepsets")  # the policy networks (training.set_nets: "deepsets")
EVAL_SEEDS = tuple(range(1000, 1020))
MAX_SEEDS = 1024  # runs in one batch
LOG_STD_LIMIT = 20.0  # |log_std_init|: exp(20) is already an action std of 5e8 bounds
#: fields a resumed run may change (the budget, evaluation and logging)
RESUMABLE = frozenset(
    {"total_frames", "eval_every", "checkpoint_every", "stop_at_on_orbit", "tensorboard"}
)
#: default ``residual_scale`` per group (fraction of the action bound): 10 m/s^2 for the UGVs
#: (alpha_max 1e4), 0.25 omega_max for the UAVs
RESIDUAL_SCALE = {"ugv": 1e-3, "uav": 0.25}


# ---------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class MarlConfig(JsonConfig):
    """Everything a run depends on (saved as ``config.json``).

    Run: algo (``ippo`` | ``mappo``), groups (learning groups; the others on autopilot),
    total_frames (environment steps summed over the ``n_envs`` environments; agent-steps are
    frames x agents), n_envs, rollout_steps (steps per iteration), seed, torch_threads,
    seeds (K independent runs in one process as one batch: seeds ``seed .. seed + K - 1``,
    each bit-identical to its own run with ``seeds = 1``; :mod:`training.marl`), numba_threads
    (threads of the simulator's kernels, :func:`recon_env.sim.threads.set_num_threads`;
    None = the project's default; 1 by default, see :func:`set_threads`).
    Environment: env_overrides (ReconConfig fields of the training preset, e.g. shorter
    ``episode_steps``), observation (hook: ``default`` | ``uav_body`` | ``uav_body_delay``, the
    delay-aware one of :mod:`recon_env.task.body_frame`), reward (``default`` = the team reward, or
    ``uav_shaped`` = :class:`training.rewards.ShapedUAVReward` with reward_weights),
    terminate_on_collision, conditions (None, or the fields of a
    :class:`recon_env.sim.conditions.ConditionDistribution`, over the ``env_overrides`` preset:
    each environment draws its latency and faults at each of its resets, episode e of
    environment b from ``env_episode_seed(seed, (seed_offset, r), b, e)``; the graph is the
    batch's, drawn from ``episode_seed(seed, seed_offset, r)`` for the batch's round r, and
    with several graphs the batch is rebuilt with round r + 1 when all its episodes end
    together; see recon_env/sim/conditions.py),
    ugv_reward_weights (:class:`recon_env.task.hooks.UGVFlockReward` fields of the UGV reward, e.g.
    a larger ``collision_radius``), residual (False, True = every learning group, or a list of
    groups: a correction around the reference controller, see the module doc),
    residual_scale ({group: fraction of the action bound}; :data:`RESIDUAL_SCALE` for the
    groups not given), residual_mode (``add`` | ``gain``).
    PPO: learning_rate, anneal_lr, gamma, gae_lambda, n_epochs, minibatch_size (samples),
    clip_epsilon, ent_coef, vf_coef, max_grad_norm, hidden (MLP widths), activation,
    log_std_init, normalize_obs, normalize_reward, clip_obs.
    Evaluation and logging: eval_every (frames, 0 = only at the end), eval_seeds (held-out),
    eval_overrides (ReconConfig fields of the evaluation preset: the paper preset by
    default), eval_steps (None = the preset's episode), stop_at_on_orbit (None, or stop at the
    first evaluation with that mean UAV on-orbit fraction), checkpoint_every (frames, 0 = at
    the end only), tensorboard.
    """

    algo: str = "mappo"
    groups: tuple[str, ...] = ("uav",)
    total_frames: int = 2_000_000
    n_envs: int = 64
    rollout_steps: int = 64
    seed: int = 0
    seeds: int = 1
    torch_threads: int = 1
    numba_threads: int | None = 1
    # environment
    env_overrides: dict[str, Any] = field(default_factory=dict)
    observation: str = "default"
    reward: str = "default"
    reward_weights: dict[str, float] = field(default_factory=dict)
    ugv_reward_weights: dict[str, Any] = field(default_factory=dict)
    terminate_on_collision: bool = False
    conditions: dict[str, Any] | None = None
    residual: Any = False
    residual_scale: dict[str, float] = field(default_factory=dict)
    residual_mode: str = "add"
    # PPO
    learning_rate: float = 3e-4
    anneal_lr: bool = False
    gamma: float = 0.99
    gae_lambda: float = 0.95
    n_epochs: int = 5
    minibatch_size: int = 4096
    clip_epsilon: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    hidden: tuple[int, ...] = (64, 64)
    network: str = "mlp"
    set_phi: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    log_std_init: float = 0.0
    normalize_obs: bool = True
    normalize_reward: bool = True
    clip_obs: float = 10.0
    # evaluation and logging
    eval_every: int = 0
    eval_seeds: tuple[int, ...] = EVAL_SEEDS
    eval_overrides: dict[str, Any] = field(default_factory=dict)
    eval_steps: int | None = None
    stop_at_on_orbit: float | None = None
    checkpoint_every: int = 0
    tensorboard: bool = True

    def __post_init__(self) -> None:
        self._check_scalars()  # bool, int, float and str fields hold one (training.sb3_config)
        fail = self._fail
        if self.algo not in ALGOS:
            fail("algo", f"one of {ALGOS}, got {self.algo!r}")
        groups = (self.groups,) if isinstance(self.groups, str) else self.groups
        groups = tuple(groups) if isinstance(groups, list | tuple) else (groups,)
        if (
            not groups
            or any(not isinstance(g, str) or g not in GROUPS for g in groups)
            or len(set(groups)) != len(groups)
        ):
            fail("groups", f"one or both of {GROUPS}, without repeats, got {self.groups!r}")
        object.__setattr__(self, "groups", tuple(g for g in GROUPS if g in groups))
        self._check_ints(("total_frames", "n_envs", "rollout_steps", "n_epochs"), 1)
        self._check_ints(("minibatch_size",), 1)
        self._check_ints(("torch_threads",), 1, MAX_THREADS)
        if self.numba_threads is not None:
            self._check_ints(("numba_threads",), 1, MAX_THREADS)
        self._check_ints(("seed",), 0, MAX_SEED)
        self._check_ints(("seeds",), 1, MAX_SEEDS)
        if self.seed + self.seeds - 1 > MAX_SEED:
            fail("seeds", f"seed + seeds - 1 must be <= {MAX_SEED}, got {self.seed} + "
                 f"{self.seeds} - 1")  # fmt: skip
        self._check_ints(("eval_every", "checkpoint_every"), 0)
        for name in ("gamma", "gae_lambda", "clip_epsilon"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                fail(name, f"must be in (0, 1], got {v!r}")
        for name in ("learning_rate", "clip_obs"):
            if getattr(self, name) <= 0:
                fail(name, f"must be a finite number > 0, got {getattr(self, name)!r}")
        for name in ("ent_coef", "vf_coef", "max_grad_norm"):
            if getattr(self, name) < 0:
                fail(name, f"must be a finite number >= 0, got {getattr(self, name)!r}")
        if not -LOG_STD_LIMIT <= self.log_std_init <= LOG_STD_LIMIT:
            fail("log_std_init", f"must be in [-{LOG_STD_LIMIT}, {LOG_STD_LIMIT}], got "
                 f"{self.log_std_init!r}")  # fmt: skip
        if self.activation not in ("tanh", "relu"):
            fail("activation", f"tanh or relu, got {self.activation!r}")
        trainable = (*observation_names(policy=True), *SET_OBSERVATIONS)  # what a run trains on
        if self.observation not in trainable:
            fail("observation", f"one of {trainable}, got {self.observation!r}")
        if self.reward not in ("default", "uav_shaped"):
            fail("reward", f"'default' or 'uav_shaped', got {self.reward!r}")
        if self.reward == "uav_shaped" and "uav" not in self.groups:
            fail("reward", "'uav_shaped' shapes the UAV reward: the UAVs must learn")
        if self.stop_at_on_orbit is not None and not (0.0 < self.stop_at_on_orbit <= 1.0):
            fail("stop_at_on_orbit", f"None or in (0, 1], got {self.stop_at_on_orbit!r}")
        if self.stop_at_on_orbit is not None and "uav" not in self.groups:
            fail("stop_at_on_orbit", "needs the UAVs among the learning groups")
        if self.eval_steps is not None and self.eval_steps < 1:
            fail("eval_steps", f"None or an int >= 1, got {self.eval_steps!r}")
        object.__setattr__(self, "hidden", self._check_widths("hidden"))
        object.__setattr__(self, "set_phi", self._check_widths("set_phi"))
        if self.network not in NETWORKS:
            fail("network", f"one of {NETWORKS}, got {self.network!r}")
        if (self.network == "deepsets") != (self.observation in SET_OBSERVATIONS):
            fail("network", f"'deepsets' reads the {SET_OBSERVATIONS} observations, and only it")
        object.__setattr__(self, "eval_seeds", self._check_seeds("eval_seeds"))
        res = self.residual
        if isinstance(res, bool):
            res = groups if res else ()
        elif isinstance(res, str):
            res = (res,)
        if not isinstance(res, list | tuple) or any(
            not isinstance(g, str) or g not in self.groups for g in res
        ):
            fail("residual", f"a bool or a list of learning groups, got {self.residual!r}")
        object.__setattr__(self, "residual", tuple(g for g in GROUPS if g in res))
        if (
            self.residual
            and self.observation in SET_OBSERVATIONS
            and (self.residual != ("uav",) or FRAME_OF[self.observation] not in REFERENCE_FRAMES)
        ):
            fail("residual", "the reference controller reads the default observation: a set "
                 "policy is residual only for the UAVs on the set rows that carry the "
                 f"reference ({[HOOKS[f] for f in REFERENCE_FRAMES]})")  # fmt: skip
        if self.residual_mode not in ("add", "gain"):
            fail("residual_mode", f"'add' or 'gain', got {self.residual_mode!r}")
        for name in ("env_overrides", "eval_overrides", "residual_scale"):
            v = getattr(self, name)
            if not isinstance(v, dict):
                fail(name, f"must be a JSON object, got {type(v).__name__}")
            object.__setattr__(self, name, dict(v))
        self._check_weights("reward_weights", self.uav_reward_class())
        self._check_weights("ugv_reward_weights", UGVFlockReward)
        self._check_json()
        if self.conditions is not None:
            from recon_env.sim.conditions import as_distribution

            if not isinstance(self.conditions, dict):
                fail("conditions", f"None or a JSON object, got {type(self.conditions).__name__}")
            try:
                dist = as_distribution(self.conditions)
            except ValueError as exc:
                fail("conditions", str(exc))
            if self.terminate_on_collision and len(set(dist.graphs)) > 1:
                fail("conditions", "with several graphs needs terminate_on_collision=False (the "
                     "batch's graph is redrawn when all its episodes end together)")  # fmt: skip
            if dist.draws_sizes and (
                self.algo != "ippo" or self.observation not in SET_OBSERVATIONS
            ):
                fail("conditions", "team sizes drawn per batch need algo='ippo' (the global "
                     "state grows with the team) and observation='set'")  # fmt: skip
            steps = self.env_config().episode_steps
            if dist.draws_sizes and (steps % self.rollout_steps or self.terminate_on_collision):
                fail("conditions", "team sizes drawn per batch need episodes that end together "
                     "at the end of a rollout: episode_steps a multiple of rollout_steps, "
                     "terminate_on_collision=False")  # fmt: skip
            if dist.draws_sizes and self.seeds > 1:
                fail("seeds", f"{self.seeds} with team sizes drawn per batch: the runs of a "
                     "batch stack their teams, and each run draws its own; train seeds = 1 "
                     "per run")  # fmt: skip
            if (
                "ugv" in self.groups
                and len(set(dist.graphs)) > 1
                and self.observation not in SET_OBSERVATIONS
            ):
                fail("conditions", "the UGV observation's width depends on the graph: a UGV "
                     "learner trains on one graph (graphs=[...] with one name)")  # fmt: skip
            object.__setattr__(self, "conditions", dict(self.conditions))
        for g, v in self.residual_scale.items():
            if (
                g not in GROUPS
                or isinstance(v, bool)
                or not (isinstance(v, int | float) and 0 < v <= 2)
            ):
                fail("residual_scale", f"{{group: a number in (0, 2]}}, got {g!r}: {v!r}")
        self._check_derived(
            env_overrides=self.env_config, eval_overrides=self.eval_config, reward=self.reward_fn
        )

    # ------------------------------------------------------------------ derived
    def env_config(self) -> ReconConfig:
        """The ReconConfig trained on (the paper preset with ``env_overrides``)."""
        return ReconConfig.paper(**_config_fields(self.env_overrides))

    def batch_config(self, seed_offset: int, rnd: int = 0) -> ReconConfig:
        """The ReconConfig of round ``rnd`` of the batch ``seed_offset``: :meth:`env_config`,
        with the graph drawn when ``conditions`` is set (each environment's latency and
        faults are drawn at its resets, :meth:`env_conditions`)."""
        from recon_env.sim.conditions import as_distribution, episode_seed

        dist = as_distribution(self.conditions)
        if dist is None:
            return self.env_config()
        return dist.draw_graph(episode_seed(self.seed, seed_offset, rnd), self.env_config())

    def env_conditions(self, seed_offset: int, rnd: int = 0) -> Any:
        """None, or the :class:`recon_env.sim.conditions.EnvConditions` of round ``rnd`` of the
        batch ``seed_offset`` (batch key ``(seed_offset, rnd)``)."""
        from recon_env.sim.conditions import EnvConditions, as_distribution

        dist = as_distribution(self.conditions)
        return None if dist is None else EnvConditions(dist, self.seed, (seed_offset, rnd))

    def redraws_graph(self) -> bool:
        """Whether the batch is rebuilt with a new graph draw (``conditions`` with several
        graphs) when all its episodes end together."""
        from recon_env.sim.conditions import as_distribution

        dist = as_distribution(self.conditions)
        return dist is not None and (len(set(dist.graphs)) > 1 or dist.draws_sizes)

    def eval_config(self) -> ReconConfig:
        """The ReconConfig evaluated on (the paper preset with ``eval_overrides``)."""
        return ReconConfig.paper(**_config_fields(self.eval_overrides))

    def uav_reward_class(self) -> type:
        """The class of the UAV reward term (``reward``; ``reward_weights`` are its fields)."""
        from training.rewards import ShapedUAVReward

        return ShapedUAVReward if self.reward == "uav_shaped" else UAVOrbitReward

    def reward_fn(self) -> Any:
        """The reward hook: the team reward, with the shaped UAV term for ``uav_shaped``."""
        from recon_env.task.hooks import TeamReward

        parts: dict[str, Any] = {}
        if self.reward == "uav_shaped" or self.reward_weights:
            parts["uav"] = self.uav_reward_class()(**self.reward_weights)
        if self.ugv_reward_weights:
            parts["ugv"] = UGVFlockReward(**self.ugv_reward_weights)
        return TeamReward(**parts)

    def residual_of(self, group: str) -> float | None:
        """The residual scale of ``group`` (None: not a residual policy)."""
        if group not in self.residual:
            return None
        return float(self.residual_scale.get(group, RESIDUAL_SCALE[group]))

    def agent_steps_per_frame(self) -> int:
        cfg = self.env_config()
        return sum(cfg.n_uav if g == "uav" else cfg.n_ugv for g in self.groups)

    def run_name(self) -> str:
        base = f"{'_'.join(self.groups)}_{self.algo}"
        if self.seeds == 1:
            return f"{base}_seed{self.seed}"
        return f"{base}_seeds{self.seed}-{self.seed + self.seeds - 1}"

    def run_seeds(self) -> list[int]:
        """The seeds of the batch's runs."""
        return [self.seed + k for k in range(self.seeds)]

    def seed_config(self, k: int) -> MarlConfig:
        """The configuration of the batch's run k alone (``seed + k``, ``seeds = 1``)."""
        return self.replace(seed=self.seed + k, seeds=1)

    # ------------------------------------------------------------------ I/O


def _config_fields(overrides: dict[str, Any]) -> dict[str, Any]:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}


def set_threads(tc: MarlConfig) -> None:
    """torch's intra-op threads and the simulator's kernel threads, chosen deliberately.

    The networks are small (64x64): one torch thread does a forward and backward pass of a
    4096-sample minibatch in a few ms; more threads mostly add synchronization. The simulator's
    threads are :func:`recon_env.sim.threads.set_num_threads` (``numba_threads``; 1 by default:
    serial kernels, numba's pool never starts; on this 2-core shared machine 64 environments
    stepped in 6 ms with one thread against 93 ms with the parallel kernels under a load of 10,
    before the adaptive thread dispatch of recon_env.sim.threads). Collection and update
    alternate, so they never compete for cores. torch's count is set last: numba's OpenMP
    layer shares it (measured: a numba thread change left torch on 2 threads, and a 64x64 pass
    took 25 ms instead of 5).

    With ``seeds`` = K > 1 the count stays the configuration's (no rule of its own): a run's
    bits depend on its torch_threads (torch's kernels split a product differently), and run
    k of a batch equals its run alone with the same torch_threads for any count
    (``tests/test_marl.py``). Measured on this 2-core machine shared with other jobs (load
    12-22), 8 seeds of ``uav_mappo_fast`` with 2 torch threads took 4x the CPU per iteration
    (OpenMP's spinning threads) and, with ``OMP_WAIT_POLICY=PASSIVE``, no less wall time
    than with one: a second thread helps only where a core is free.
    """
    import torch

    from recon_env.sim import threads

    if tc.numba_threads is not None:
        threads.set_num_threads(min(tc.numba_threads, threads.numba.config.NUMBA_NUM_THREADS))
    torch.set_num_threads(tc.torch_threads)
