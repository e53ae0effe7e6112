"""recon-env: a multi-agent RL environment of a UGV/UAV reconnaissance team (MODEL.md)."""

from recon_env.config import ReconConfig
from recon_env.core import ReconCore, UAVView, UGVView
from recon_env.rollout import Rollout, simulate, simulate_batch

__version__ = "0.1.0"

__all__ = [
    "ReconConfig",
    "ReconCore",
    "Rollout",
    "UAVView",
    "UGVView",
    "__version__",
    "simulate",
    "simulate_batch",
]
