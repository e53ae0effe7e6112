"""The global state for centralized critics, batched: the names under which it was first
published. It is defined once, with the episode rules, in :mod:`recon_env.task.episode`
(:func:`global_state`, :func:`state_dim`, :func:`state_limits`; its Box
:func:`recon_env.task.episode.state_space`, which :meth:`ReconParallelEnv.state` reads row 0 of).
"""

from __future__ import annotations

from recon_env.task.episode import global_state, state_dim, state_limits

__all__ = ["global_state", "state_dim", "state_limits"]
