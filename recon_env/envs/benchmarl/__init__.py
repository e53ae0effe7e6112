"""BenchMARL tasks for the recon team, over the native batched :class:`ReconTorchRLEnv`.

Three tasks of the task family ``recon`` (:class:`ReconTask`), each with a YAML config shipped in
``recon_env/envs/benchmarl/conf/task/recon/`` (fields: :class:`ReconTaskConfig`):

- ``recon/uav_orbit`` (:attr:`ReconTask.UAV_ORBIT`): the UAVs learn, the UGVs fly on autopilot;
- ``recon/ugv_flock`` (:attr:`ReconTask.UGV_FLOCK`): the UGVs learn, the UAVs on autopilot;
- ``recon/team`` (:attr:`ReconTask.TEAM`): both groups learn (BenchMARL groups ``ugv``, ``uav``);
- ``recon/uav_any``, ``recon/ugv_any`` (:attr:`ReconTask.UAV_ANY`, ``UGV_ANY``): the same
  tasks on the size-invariant ``set`` observation (:mod:`recon_env.task.set_observations`): each
  group's ``observation`` (own | slots | mask) and its ``neighbours`` [n, K, F], the set input
  of BenchMARL's ``Deepsets`` model (``model=layers/deepsets``).

They are registered the way BenchMARL's own task families are (the enum in
``benchmarl.environments.tasks``, every task in ``task_config_registry`` as
``"recon/<task>"``, the config dataclass :class:`ReconTaskConfig` where BenchMARL looks a
task's ``TaskConfig`` up, so that configs are type-checked without a warning) when this module
is imported. BenchMARL's standard experiment runs them:

    python -m recon_env.envs.benchmarl algorithm=mappo task=recon/uav_orbit
    python -m recon_env.envs.benchmarl algorithm=ippo task=recon/ugv_flock
    python -m recon_env.envs.benchmarl algorithm=masac task=recon/team
    python -m recon_env.envs.benchmarl --help   # the recon tasks, the algorithms, the defaults

(``benchmarl/run.py``'s Hydra entry point with this package's tasks on the search path; every
BenchMARL override works, e.g. ``experiment.max_n_frames=3_000_000 task.episode_steps=500``).
Its defaults (``conf/config.yaml``) differ from BenchMARL's in three places: the CSV logger
only (BenchMARL's ``[csv, wandb]`` needs wandb; add it with ``experiment.loggers=[csv,wandb]``),
a short budget of :data:`SHORT_BUDGET` frames with an evaluation every 30,000 (BenchMARL's 3 M:
``experiment.max_n_frames=3_000_000``), and no evaluation video (``experiment.render=true``
records one, :func:`recon_env.envs.benchmarl.evaluation.render_frame`, a frame per step). Each
evaluation logs the domain metrics (:class:`recon_env.envs.benchmarl.evaluation.ReconMetrics`:
``eval/recon/uav_on_orbit_fraction``, ``uav_radius_error_mean``, ``ugv_convergence_step``,
``ugv_converged``, ``ugv_min_distance``, ``uav_min_separation``, ``uav_near_miss_count``).
From Python, with the same defaults::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment
    from benchmarl.models import MlpConfig
    from recon_env.envs.benchmarl import ReconTask, experiment_config
    from recon_env.envs.benchmarl.evaluation import ReconMetrics

    Experiment(
        task=ReconTask.UAV_ORBIT.get_from_yaml(),
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=experiment_config(),
        callbacks=[ReconMetrics()],
    ).run()

The environment gives BenchMARL each group's ``observation`` as the model input, the global
``state`` as the state of centralized critics (MAPPO, MASAC, ...), the per-agent ``mask`` of
failed agents as info, continuous actions in [-1, 1]. Seeding: BenchMARL's seed s gives
environment b the initial draws of ``ReconParallelEnv.reset(seed=s + b)``.
"""

from __future__ import annotations

import copy
import dataclasses
import sys
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchmarl.environments import Task, TaskClass
from benchmarl.experiment import ExperimentConfig
from benchmarl.utils import DEVICE_TYPING, _read_yaml_config
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs import EnvBase

from recon_env.sim.config import ReconConfig
from recon_env.task.hooks import GROUPS, observation_names

CONF_DIR = Path(__file__).resolve().parent / "conf"
BACKENDS = ("native", "pettingzoo")
ENV_NAME = "recon"
#: The default budget of ``python -m recon_env.envs.benchmarl`` and :func:`experiment_config`
#: (``experiment.max_n_frames`` in ``conf/config.yaml``; BenchMARL's own is 3,000,000).
SHORT_BUDGET = 60_000


@dataclass(frozen=True)
class ReconTaskConfig:
    """A recon task: learners (groups acting; the others on autopilot), episode_steps (the
    episode length, truncation), observation (hook name: ``default`` | ``uav_body``), reward
    (``default`` = the team reward, or a registered UAV reward name such as ``uav_shaped``),
    reward_weights (of the UAV reward term),
    terminate_on_collision, overrides (other :class:`ReconConfig` fields of the paper
    preset), backend: ``native`` (default: :class:`recon_env.envs.torchrl.ReconTorchRLEnv`, all
    environments in one batched step) or ``pettingzoo`` (TorchRL's ``PettingZooWrapper``
    over one :class:`recon_env.ReconParallelEnv` per environment, which BenchMARL stacks in
    a ``SerialEnv``: the generic route, for comparison; same task, same spaces and rewards)."""

    learners: tuple[str, ...] = ("uav",)
    episode_steps: int = 1000
    observation: str = "default"
    reward: str = "default"
    reward_weights: dict[str, float] = field(default_factory=dict)
    terminate_on_collision: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)
    backend: str = "native"

    def __post_init__(self) -> None:
        learners = (self.learners,) if isinstance(self.learners, str) else tuple(self.learners)
        if not learners or any(g not in GROUPS for g in learners):
            raise ValueError(f"ReconTaskConfig.learners: groups of {GROUPS}, got {self.learners!r}")
        object.__setattr__(self, "learners", tuple(g for g in GROUPS if g in learners))
        # the registered hooks whose policy acts from the default observation, and the
        # masked-set ones (the set models' input)
        names = (
            *observation_names(policy=True, input="default"),
            *observation_names(masked_set=True),
        )
        if self.observation not in names:
            raise ValueError(
                f"ReconTaskConfig.observation: one of {names}, got {self.observation!r}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"ReconTaskConfig.backend: one of {BACKENDS}, got {self.backend!r}")
        if not isinstance(self.reward, str):
            raise ValueError(f"ReconTaskConfig.reward: a reward name, got {self.reward!r}")
        for name in ("reward_weights", "overrides"):
            value = getattr(self, name)
            if not isinstance(value, dict):
                raise ValueError(f"ReconTaskConfig.{name}: a mapping, got {value!r}")
            object.__setattr__(self, name, dict(value))
        self.recon_config()  # validates episode_steps and the overrides
        self.reward_fn()

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ReconTaskConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"ReconTaskConfig: unknown fields {unknown}; valid: {sorted(names)}")
        return cls(**d)

    def recon_config(self) -> ReconConfig:
        fields = {k: tuple(v) if isinstance(v, list) else v for k, v in self.overrides.items()}
        return ReconConfig.paper(**fields, episode_steps=self.episode_steps)

    def reward_fn(self) -> Any:
        """The team reward; its UAV term is ``UAVOrbitReward(**reward_weights)`` for
        ``default``, else the registered reward of that name (:data:`recon_env.task.hooks.REWARDS`,
        e.g. ``uav_shaped``, the SB3 recipe's :class:`recon_env.task.hooks.ShapedUAVReward`)."""
        from recon_env.task.hooks import REWARDS, TeamReward, UAVOrbitReward

        if self.reward == "default":
            return TeamReward(uav=UAVOrbitReward(**self.reward_weights))
        if self.reward not in REWARDS:
            raise ValueError(
                f"ReconTaskConfig.reward: {self.reward!r} is not registered "
                f"(known: {sorted(REWARDS)}; register more with "
                "recon_env.task.hooks.register_reward)"
            )
        return TeamReward(uav=REWARDS[self.reward](**self.reward_weights))


class ReconClass(TaskClass):
    """How BenchMARL builds a recon task's environments and reads their specs."""

    def __init__(self, name: str, config: dict[str, Any]) -> None:
        super().__init__(name=name, config=config)
        self.task_config = ReconTaskConfig.from_dict(dict(config))

    def get_env_fun(
        self,
        num_envs: int,
        continuous_actions: bool,
        seed: int | None,
        device: DEVICE_TYPING,
    ) -> Any:
        if not continuous_actions:
            raise ValueError("recon tasks have continuous actions only")
        tc = copy.deepcopy(self.task_config)
        if tc.backend == "pettingzoo":
            return self._pettingzoo_env_fun(tc, seed, device)

        def make() -> EnvBase:
            from recon_env.envs.torchrl import ReconTorchRLEnv

            return ReconTorchRLEnv(
                n_envs=num_envs,
                learners=tc.learners,
                config=tc.recon_config(),
                seed=seed,
                observation_fn=tc.observation,
                reward_fn=tc.reward_fn(),
                terminate_on_collision=tc.terminate_on_collision,
                device=device,
            )

        return make

    @staticmethod
    def _pettingzoo_env_fun(tc: ReconTaskConfig, seed: int | None, device: DEVICE_TYPING) -> Any:
        """One ``ReconParallelEnv`` behind TorchRL's ``PettingZooWrapper`` (BenchMARL stacks
        ``num_envs`` of them in a ``SerialEnv``), grouped by agent group like the native env;
        the global state is ``ReconParallelEnv.state()``."""

        def make() -> EnvBase:
            from torchrl.envs.libs.pettingzoo import PettingZooWrapper

            from recon_env.envs.environment import ReconParallelEnv
            from recon_env.envs.torchrl_layout import resolve_group_map

            env = ReconParallelEnv(
                tc.recon_config(),
                learners=tc.learners,
                observation_fn=tc.observation,
                reward_fn=tc.reward_fn(),
                terminate_on_collision=tc.terminate_on_collision,
            )
            return PettingZooWrapper(
                env,
                return_state=True,
                group_map=resolve_group_map(None, tc.learners, env.config)[1],
                categorical_actions=False,
                seed=seed,
                device=device,
            )

        return make

    def _native(self) -> bool:
        return self.task_config.backend == "native"

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        """True on the native backend: :meth:`render_callback` draws environment 0."""
        return self._native()

    @staticmethod
    def render_callback(experiment: Any, env: EnvBase, data: TensorDictBase) -> Any:
        """One evaluation video frame: :func:`recon_env.envs.benchmarl.evaluation.render_frame`."""
        from recon_env.envs.benchmarl.evaluation import render_frame

        return render_frame(env)

    def max_steps(self, env: EnvBase) -> int:
        return int(env.config.episode_steps)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def _group_entries(self, env: EnvBase, *keep: str) -> Composite:
        """The observation spec with only the entries ``keep`` of every group, no state."""
        spec = (
            env.full_observation_spec_unbatched if self._native() else env.observation_spec
        ).clone()
        del spec["state"]
        for g in self.group_map(env):
            for key in list(spec[g].keys()):
                if key not in keep:
                    del spec[(g, key)]
        return spec

    def observation_spec(self, env: EnvBase) -> Composite:
        """Each group's ``observation``; with the ``set`` observation on the native backend
        also its ``neighbours`` (the masked set, for set models such as Deepsets)."""
        if self.task_config.observation in observation_names(masked_set=True) and self._native():
            return self._group_entries(env, "observation", "neighbours")
        return self._group_entries(env, "observation")

    def info_spec(self, env: EnvBase) -> Composite | None:
        return self._group_entries(env, "mask" if self._native() else "info")

    def state_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched if self._native() else env.observation_spec
        return Composite({"state": spec["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched if self._native() else env.full_action_spec

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return ENV_NAME


class ReconTask(Task):
    """The recon tasks (``recon/uav_orbit``, ``recon/ugv_flock``, ``recon/team``)."""

    UAV_ORBIT = None
    UGV_FLOCK = None
    TEAM = None
    UAV_ANY = None
    UGV_ANY = None

    @staticmethod
    def associated_class() -> type[ReconClass]:
        return ReconClass

    def get_from_yaml(self, path: str | None = None) -> ReconClass:
        """The task with its YAML config (default: the one shipped in this package)."""
        if path is None:
            path = str(CONF_DIR / "task" / ENV_NAME / f"{self.name.lower()}.yaml")
        return self.get_task(config=_read_yaml_config(path))


def experiment_config(**changes: Any) -> ExperimentConfig:
    """BenchMARL's ``ExperimentConfig.get_from_yaml()`` with the ``experiment`` defaults of
    this package's ``conf/config.yaml`` (the ones ``python -m recon_env.envs.benchmarl`` uses: CSV
    logger, :data:`SHORT_BUDGET` frames, no video), then ``changes`` (field -> value; an
    unknown field raises ``ValueError`` naming it)."""
    cfg = ExperimentConfig.get_from_yaml()
    ours = _read_yaml_config(str(CONF_DIR / "config.yaml")).get("experiment", {})
    valid = {f.name for f in dataclasses.fields(cfg)}
    for name, value in {**ours, **changes}.items():
        if name not in valid:
            raise ValueError(f"experiment_config: unknown field {name!r}")
        setattr(cfg, name, list(value) if isinstance(value, tuple) else value)
    return cfg


def _task_config_modules() -> None:
    """BenchMARL type-checks a task's config with the ``TaskConfig`` of the module
    ``benchmarl.environments.<family>.<task>`` (and warns "TaskConfig python dataclass not
    found" without one): the recon family's modules are registered, each with
    :class:`ReconTaskConfig`, as BenchMARL's VMAS family has one file per task."""
    import benchmarl.environments as envs

    family = f"{envs.__name__}.{ENV_NAME}"
    pkg = sys.modules.get(family)
    if pkg is None:
        pkg = types.ModuleType(family, f"The recon task family ({__name__}).")
        pkg.__path__ = []  # a namespace for the task modules below
        sys.modules[family] = pkg
        setattr(envs, ENV_NAME, pkg)
    for task in ReconTask:
        name = f"{family}.{task.name.lower()}"
        if name not in sys.modules:
            module = types.ModuleType(name, f"recon/{task.name.lower()} ({__name__}).")
            module.TaskConfig = ReconTaskConfig
            sys.modules[name] = module
            setattr(pkg, task.name.lower(), module)


def register() -> None:
    """Add the recon family to BenchMARL's registries (idempotent; done at import)."""
    from benchmarl import environments as envs

    if ReconTask not in envs.tasks:
        envs.tasks.append(ReconTask)
    for task in ReconTask:
        full = f"{ENV_NAME}/{task.name.lower()}"
        envs.task_config_registry[full] = task
        envs._task_class_registry[full.replace("/", "_")] = ReconTaskConfig
    _task_config_modules()


register()

__all__ = [
    "BACKENDS",
    "CONF_DIR",
    "SHORT_BUDGET",
    "ReconClass",
    "ReconTask",
    "ReconTaskConfig",
    "experiment_config",
    "register",
]
