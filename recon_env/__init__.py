"""recon-env: a multi-agent RL environment of a UGV/UAV reconnaissance team (MODEL.md).

Importing the package registers ``recon_env/Recon-v0`` with PettingZoo's registry
(``pettingzoo.make("parallel", "recon_env/Recon-v0")`` and ``"aec"``) and the Gymnasium
single-agent views ``recon_env/UAVOrbit-v0``, ``UAVTeam-v0``, ``UGVFlock-v0``, ``UGVTeam-v0``
(:mod:`recon_env.gym_envs`).
"""

from recon_env import body_frame  # noqa: F401  (registers the "uav_body" observation)
from recon_env.config import ReconConfig
from recon_env.core import ReconCore, UAVView, UGVView
from recon_env.environment import ENV_ID, ReconParallelEnv, env, parallel_env
from recon_env.rollout import Rollout, simulate, simulate_batch

__version__ = "0.1.0"


def _register() -> None:
    import pettingzoo
    from pettingzoo.env_registry.registration import aec_registry, parallel_registry

    if ENV_ID not in parallel_registry:
        pettingzoo.register("parallel", ENV_ID, entry_point="recon_env.environment:parallel_env")
    if ENV_ID not in aec_registry:
        pettingzoo.register("aec", ENV_ID, entry_point="recon_env.environment:env")
    from recon_env.gym_envs import register_gym_envs  # Gymnasium single-agent views

    register_gym_envs()


_register()

__all__ = [
    "ENV_ID",
    "ReconConfig",
    "ReconCore",
    "ReconParallelEnv",
    "Rollout",
    "UAVView",
    "UGVView",
    "__version__",
    "env",
    "parallel_env",
    "simulate",
    "simulate_batch",
]
