"""The memory check of :class:`recon_env.sim.core.ReconCore`: the bytes of a batch's state tables
(:func:`estimate_memory`) against what the machine has (:func:`available_memory`), checked at
construction before anything is allocated (:func:`check_memory`).

``RECON_ENV_MEMORY_LIMIT`` replaces the machine's figure: bytes (``8e9``), or ``0`` to disable
the check; any other value (``inf``, ``-1``, ``0.5``, ``abc``, empty) is refused with
:class:`~recon_env.sim.threads.EnvVarError`, a ``ValueError`` naming the variable, its value and
what is accepted."""

from __future__ import annotations

import math
import os

from recon_env.sim.config import ReconConfig, ugv_slots
from recon_env.sim.threads import EnvVarError, check_environment, env_error

MEMORY_LIMIT_ENV = "RECON_ENV_MEMORY_LIMIT"

__all__ = [
    "MEMORY_LIMIT_ENV",
    "EnvVarError",
    "available_memory",
    "check_memory",
    "estimate_memory",
    "memory_limit",
    "require_memory",
]


def estimate_memory(config: ReconConfig, batch_size: int) -> int:
    """Bytes of the state tables of ``ReconCore(config, batch_size)`` (dense views, the
    observation arrays and temporaries of a step are not counted).

    Slot tables pos/vel/cen B*N*(S+1)*2 float64 and their stamps B*N*(S+1) int64, the
    in-force mask B*N*S, the neighbour arrays nbr/rev G*N*S int64 and the adjacency G*N*N
    bool (G = B for ``graph="knearest"``, else 1), the UGV states (pos, vel, cen, initial
    pos/vel/cen: 6 * B*N*2 float64) and the UAV tables B*N*(2+2+1), the UAV states
    B*M*(2+2+1+1+1) (B*M*(2+2+1+L+1) with the L = ``actuation_latency`` commands in flight)
    and the per-environment scalars. S is the slot count of
    :func:`ugv_slots` (no (N, N) matrix is built for complete or ring graphs).
    """
    B, N, M, S = int(batch_size), config.n_ugv, config.n_uav, ugv_slots(config)
    G = B if config.graph == "knearest" else 1
    f8 = 8
    slots = B * N * (S + 1)
    total = 3 * slots * 2 * f8 + slots * f8  # slot tables and stamps
    total += B * N * S  # in_force (bool)
    total += 2 * G * N * S * f8 + G * N * f8 + G * N * N  # nbr, rev, deg, adjacency
    total += 6 * B * N * 2 * f8 + B * N * (2 + 2 + 1) * f8 + B * N * 2  # UGV states, UAV tables
    total += B * M * 7 * f8 + B * M * 2  # UAV states, alive flags
    total += B * M * (config.actuation_latency - 1) * f8  # the (B, M, L) commands in flight
    total += B * 16 * f8  # k, c_hat, channel, keys, fault steps
    return int(total)


def memory_limit() -> int | None:
    """``RECON_ENV_MEMORY_LIMIT`` in bytes: None when unset or ``0`` (the check disabled).

    Accepted: ``0``, or a finite number of bytes >= 1 (``8e9``, ``17179869184``; a fraction
    of a byte is dropped). Anything else raises :class:`~recon_env.sim.threads.EnvVarError`
    naming the variable and its value: ``inf``/``1e400``/``nan`` (not finite), a negative or
    fractional value below one byte (``-1``, ``0.5``, ``1e-9``: only ``0`` disables), an empty
    value or one that is not a number."""
    raw = os.environ.get(MEMORY_LIMIT_ENV)
    if raw is None:
        return None
    try:
        value = float(raw.strip())
    except ValueError:
        value = math.nan
    if value == 0:
        return None
    if not (math.isfinite(value) and value >= 1):
        raise env_error(
            MEMORY_LIMIT_ENV,
            raw,
            "a finite number of bytes >= 1 (such as 8e9), or 0 to disable the memory check",
        )
    return int(value)


def available_memory() -> tuple[int | None, str]:
    """(bytes, source) the state tables may use: ``RECON_ENV_MEMORY_LIMIT`` if set
    (:func:`memory_limit`; ``0`` disables the check: None), else MemAvailable of
    /proc/meminfo, else the free physical pages of os.sysconf (None where neither exists)."""
    if os.environ.get(MEMORY_LIMIT_ENV) is not None:
        return memory_limit(), MEMORY_LIMIT_ENV
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "MemAvailable of /proc/meminfo"
    except OSError:
        pass
    try:
        pages = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        return int(pages), "os.sysconf free pages"
    except (AttributeError, OSError, ValueError):
        return None, "unknown"


def check_memory(config: ReconConfig, batch_size: int) -> int:
    """Raise MemoryError when :func:`estimate_memory` exceeds :func:`available_memory`;
    returns the estimate. First refuses the recon-env variables of this process that cannot
    be used (``RECON_ENV_MEMORY_LIMIT``, and ``RECON_ENV_NUM_THREADS`` and
    ``RECON_ENV_THREAD_POLICY`` through :func:`recon_env.sim.threads.check_environment`) with
    :class:`~recon_env.sim.threads.EnvVarError`, so that every ``ReconCore`` refuses them before
    anything is allocated, whatever its batch size."""
    check_environment()
    need = estimate_memory(config, batch_size)
    require_memory(
        need,
        f"ReconCore: the state tables of B = {batch_size} environments with N = "
        f"{config.n_ugv} UGVs and S = {ugv_slots(config)} neighbour slots need "
        f"about {need / 2**30:.3g} GiB ({need} bytes)",
        "fewer environments or a sparser graph",
    )
    return need


def require_memory(need: int, what: str, fewer: str) -> None:
    """Raise ``MemoryError`` when ``need`` bytes exceed :func:`available_memory`: the
    message is ``what``, the memory available and where that figure comes from, and the way
    out (use ``fewer``, or set ``RECON_ENV_MEMORY_LIMIT``)."""
    have, source = available_memory()
    if have is not None and need > have:
        raise MemoryError(
            f"{what}, more than the {have / 2**30:.3g} GiB available ({source}); use "
            f"{fewer}, or set {MEMORY_LIMIT_ENV} (bytes; 0 disables this check)"
        )
