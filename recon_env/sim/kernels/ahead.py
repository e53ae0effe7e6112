"""Compiling ahead: on a fresh cache, a second process compiles the core's step meanwhile.

A process that starts on a fresh compile cache compiles every kernel its path calls, one
after the other, on one core: the reset's broadcast, the fused outputs pass, then the step's
:data:`~recon_env.sim.kernels.advance_kernel`. When the first kernel of the package has to be
compiled (not loaded from the cache), :func:`start` launches ``python -m
recon_env.sim._compile_ahead``, which resets and advances a small core, so that the
step's kernels are compiled on a second core while this process compiles the others, and
saved to the same cache (:data:`recon_env.sim.kernels.CACHE_DIR`). The two never compile the same
function twice: each compilation holds a lock per function in the cache directory
(:func:`recon_env.sim.kernels.compile._compile_lock`); the process that comes second waits and
loads what the first saved. The compiled code is the same whichever process made it.

``RECON_ENV_COMPILE_AHEAD``: ``1`` starts the helper whenever a kernel is compiled into a
usable cache, ``0`` or unset (the default) never: its wall-time gain on two shared cores
has not been shown by a quiet measurement yet (docs/performance.md), so it is opt-in. Any
other value raises
:class:`~recon_env.sim.threads.EnvVarError` at the first compilation. The helper is started at
most once per process, never from a helper, never without a cache; its output is discarded
and its failure changes nothing here (this process then compiles the step itself).
"""

from __future__ import annotations

import os
import subprocess
import sys

from recon_env.sim import threads

ENV = "RECON_ENV_COMPILE_AHEAD"
_HELPER = "RECON_ENV_COMPILE_AHEAD_HELPER"  # set in the helper's environment: no second helper
_started: list[subprocess.Popen] = []
# what the helper runs: a module that uses the core (started as a process by name, not
# imported here: the kernels do not depend on the core)
HELPER_MODULE = "recon_env.sim._compile_ahead"


def env_setting() -> bool | None:
    """``RECON_ENV_COMPILE_AHEAD`` as True (``1``), False (``0``) or None (unset: the
    default); :class:`~recon_env.sim.threads.EnvVarError` for any other value."""
    raw = os.environ.get(ENV)
    if raw is None:
        return None
    text = raw.strip()
    if text not in ("0", "1"):
        raise threads.env_error(ENV, raw, "1 (compile ahead), 0 (never), or unset (the default)")
    return text == "1"


def wanted(cache_dir: object) -> bool:
    """Whether a compilation into ``cache_dir`` (the kernels' cache, None: none) should
    start the helper now."""
    setting = env_setting()
    if _started or os.environ.get(_HELPER) or cache_dir is None:
        return False
    return bool(setting)  # opt-in: unset is off


def start(cache_dir: object) -> subprocess.Popen | None:
    """Launch the helper (``python -m`` :data:`HELPER_MODULE`) if :func:`wanted`; the
    process, or None."""
    if not wanted(cache_dir):
        return None
    env = dict(os.environ, **{_HELPER: "1", threads.ENV_NUM_THREADS: "1"})
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", HELPER_MODULE],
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
