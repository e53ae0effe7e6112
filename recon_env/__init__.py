"""recon-env: a multi-agent RL environment of a UGV/UAV reconnaissance team (docs/model.md).

Importing the package registers ``recon_env/Recon-v1`` (the newest version; [-1, 1] action
boxes) and ``recon_env/Recon-v0`` (physical action boxes by default) with PettingZoo's
registry (``pettingzoo.make("parallel", "recon_env/Recon-v1")`` and ``"aec"``; see the version
history of :class:`ReconParallelEnv`) and the Gymnasium single-agent views
``recon_env/UAVOrbit-v0``, ``UAVTeam-v0``, ``UGVFlock-v0``, ``UGVTeam-v0``
(:mod:`recon_env.envs.gym_envs`).
"""

from recon_env._version import __version__
from recon_env.envs.environment import ENV_ID, ENV_ID_V0, ReconParallelEnv, env, parallel_env
from recon_env.eval.rollout import Rollout, simulate, simulate_batch
from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore, UAVView, UGVView
from recon_env.sim.threads import set_num_threads  # the thread count of the kernels
from recon_env.task import (
    body_frame,  # noqa: F401  (registers the "uav_body" observation)
    set_observations,  # noqa: F401  (registers the "set" observation)
)
from recon_env.task.team import TaskOptions, UnknownAgentError


def _register() -> None:
    import pettingzoo
    from pettingzoo.env_registry.registration import aec_registry, parallel_registry

    for env_id, parallel, aec in (
        (ENV_ID, "parallel_env", "env"),
        (ENV_ID_V0, "parallel_env_v0", "env_v0"),
    ):
        if env_id not in parallel_registry:
            pettingzoo.register(
                "parallel", env_id, entry_point=f"recon_env.envs.environment:{parallel}"
            )
        if env_id not in aec_registry:
            pettingzoo.register("aec", env_id, entry_point=f"recon_env.envs.environment:{aec}")
    from recon_env.envs.gym_envs import register_gym_envs  # Gymnasium single-agent views

    register_gym_envs()


_register()

__all__ = [
    "ENV_ID",
    "ENV_ID_V0",
    "ReconConfig",
    "ReconCore",
    "ReconParallelEnv",
    "Rollout",
    "TaskOptions",
    "UAVView",
    "UGVView",
    "UnknownAgentError",
    "__version__",
    "env",
    "parallel_env",
    "set_num_threads",
    "simulate",
    "simulate_batch",
]
