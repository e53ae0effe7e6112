"""Compiling ahead: on a fresh cache, a second process compiles the core's step meanwhile.

A process that starts on a fresh compile cache compiles every kernel its path calls, one
after the other, on one core: the reset's broadcast, the fused outputs pass, then the step's
:data:`~recon_env.kernels.advance_kernel`. When the first kernel of the package has to be
compiled (not loaded from the cache), :func:`start` launches ``python -m
recon_env.kernels.ahead``, which resets and advances a small core (:func:`main`), so that the
step's kernels are compiled on a second core while this process compiles the others, and
saved to the same cache (:data:`recon_env.kernels.CACHE_DIR`). The two never compile the same
function twice: each compilation holds a lock per function in the cache directory
(:func:`recon_env.kernels.compile._compile_lock`); the process that comes second waits and
loads what the first saved. The compiled code is the same whichever process made it.

``RECON_ENV_COMPILE_AHEAD``: ``1`` starts the helper whenever a kernel is compiled into a
usable cache, ``0`` never; unset (the default): only with two or more usable CPUs
(:func:`recon_env.threads.usable_cpus`). Any other value raises
:class:`~recon_env.threads.EnvVarError` at the first compilation. The helper is started at
most once per process, never from a helper, never without a cache; its output is discarded
and its failure changes nothing here (this process then compiles the step itself).
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

from recon_env import threads

ENV = "RECON_ENV_COMPILE_AHEAD"
_HELPER = "RECON_ENV_COMPILE_AHEAD_HELPER"  # set in the helper's environment: no second helper
_started: list[subprocess.Popen] = []


def env_setting() -> bool | None:
    """``RECON_ENV_COMPILE_AHEAD`` as True (``1``), False (``0``) or None (unset: the
    default); :class:`~recon_env.threads.EnvVarError` for any other value."""
    raw = os.environ.get(ENV)
    if raw is None:
        return None
    text = raw.strip()
    if text not in ("0", "1"):
        raise threads.env_error(ENV, raw, "1 (compile ahead), 0 (never), or unset (the default)")
    return text == "1"


def wanted() -> bool:
    """Whether a compilation into the cache should start the helper now."""
    from recon_env.kernels.compile import CACHE_DIR

    setting = env_setting()
    if _started or os.environ.get(_HELPER) or CACHE_DIR is None:
        return False
    return setting if setting is not None else threads.usable_cpus() >= 2


def start() -> subprocess.Popen | None:
    """Launch the helper (:func:`main`) if :func:`wanted`; the process, or None."""
    if not wanted():
        return None
    env = dict(os.environ, **{_HELPER: "1", threads.ENV_NUM_THREADS: "1"})
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "recon_env.kernels.ahead"],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # a Ctrl-C of this process's terminal does not reach it
        )
    except OSError:
        return None
    _started.append(proc)
    return proc


def main() -> Any:
    """The helper: reset a one-environment core of the paper preset and advance it once
    (the broadcast and the step's kernels, in the argument types every API passes)."""
    import numpy as np

    from recon_env.config import ReconConfig
    from recon_env.core import ReconCore

    core = ReconCore(ReconConfig.paper(), 1)
    core.reset([np.random.default_rng(0)])
    return core.advance(np.zeros((1, core.N, 2)), np.zeros((1, core.M)))


if __name__ == "__main__":
    main()
