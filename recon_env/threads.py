"""How many threads the batched kernels use, and when they go parallel (issue 14).

Every batched kernel (:class:`recon_env.kernels.Kernel`) has a serial build and a parallel one
(numba ``prange`` over environments); both give the same bits, because environments never
share data. Which one runs is decided here, so that a kernel never loses to one thread:

- **Thread count.** ``RECON_ENV_NUM_THREADS`` if set (:func:`set_num_threads` sets it, so
  subprocesses and Ray workers started afterwards inherit it), else the CPUs this process may
  use: its affinity mask (``os.sched_getaffinity``), the cgroup CPU quota (containers), and
  ``OMP_NUM_THREADS`` when set (Ray sets it in every worker to the CPUs the task or actor
  reserved, 1 by default, as PyTorch and BLAS honour it), never more than numba's pool
  (``NUMBA_NUM_THREADS``). One thread means the serial builds only; the pool never starts.
- **Adaptive dispatch.** Below ``PARALLEL_MIN_BATCH`` environments the serial build runs.
  Above, each kernel (per batch size, to a factor of two) times both builds now and then,
  interleaved, and keeps the parallel one only while it is faster by a margin
  (``PARALLEL_GAIN``): alone on idle cores it wins, beside another busy process (a second
  experiment, Ray env runners, torch's threads) the serial one does, and the choice follows the
  machine as it changes (re-timed every ``REPROBE_MAX_S`` seconds at most). The parallel build
  is first compiled and run only after a kernel has been called ``FIRST_PROBE_CALLS`` times,
  so a short script (a few steps) never compiles it.
- **Waiting threads spin briefly, then sleep.** Before numba's pool starts,
  ``GOMP_SPINCOUNT=1000000`` (GNU OpenMP: a worker spins about a millisecond after a kernel,
  then sleeps; the default spins 300 times longer) and ``KMP_BLOCKTIME=1`` (the same for Intel's
  runtime, in ms) are put in the environment (only when none of ``OMP_WAIT_POLICY``,
  ``GOMP_SPINCOUNT``, ``KMP_BLOCKTIME`` is set by the user) and restored right after the pool
  has read them. Workers that spin for long between kernels take the cores another process
  needs (the collapse measured in issue 14); workers that always sleep (``PASSIVE``) pay a
  wake-up per kernel, which at 256 environments made the parallel build lose its probe alone
  (0.66 M against 1.7 M env steps/s spinning); the short spin keeps both (measured in
  docs/performance.md). PyTorch, loaded before or after, keeps its own settings.

``RECON_ENV_THREAD_POLICY=fixed`` restores the behaviour before issue 14 (the parallel build at
``B >= PARALLEL_MIN_BATCH`` on numba's default threads, OpenMP defaults untouched), for
comparisons. docs/performance.md gives the measured trade-off.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from typing import Any

import numba

ENV_NUM_THREADS = "RECON_ENV_NUM_THREADS"
ENV_POLICY = "RECON_ENV_THREAD_POLICY"
POLICIES = ("adaptive", "fixed")

PARALLEL_MIN_BATCH = 32  # below this many environments the serial build always runs
PARALLEL_GAIN = 0.85  # parallel kept while it takes < 0.85x the serial build's time
FIRST_PROBE_CALLS = 8  # calls of a kernel (at one batch size) before its first timing
PROBE_SAMPLES = 3  # timed calls per build per probe, interleaved
REPROBE_MIN_S = 0.25  # wall time between probes, doubling while the choice holds
REPROBE_MAX_S = 2.0

# Set before numba's thread pool starts, when the user has set none of them.
_WAIT_VARS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "KMP_BLOCKTIME")
_WAIT_SETTINGS = {"GOMP_SPINCOUNT": "1000000", "KMP_BLOCKTIME": "1"}


# ---------------------------------------------------------------------- CPUs
def _cgroup_cpus() -> float | None:
    """CPUs allowed by the cgroup quota (v2 ``cpu.max``, v1 ``cfs_quota_us``), None if none."""
    try:
        with open("/sys/fs/cgroup/cpu.max") as f:
            quota, period = f.read().split()[:2]
        if quota != "max":
            return int(quota) / int(period)
        return None
    except (OSError, ValueError):
        pass
    try:
        with open("/sys/fs/cgroup/cpu/cpu.cfs_quota_us") as f:
            quota_us = int(f.read())
        with open("/sys/fs/cgroup/cpu/cpu.cfs_period_us") as f:
            period_us = int(f.read())
        return quota_us / period_us if quota_us > 0 else None
    except (OSError, ValueError):
        return None


def usable_cpus() -> int:
    """CPUs this process may run on: affinity mask, cgroup quota (rounded up), at least 1."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not on Linux
        n = os.cpu_count() or 1
    quota = _cgroup_cpus()
    if quota is not None:
        n = min(n, max(1, math.ceil(quota)))
    return max(1, n)


_FREE_TTL_S = 0.05  # one reading of /proc serves the probes of every kernel for this long
_free_cache = [-1.0, 0]


def _own_running() -> int:
    """Threads of this process that are running or runnable now (Linux: /proc/self/task)."""
    n = 0
    try:
        for tid in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{tid}/stat", "rb") as f:
                    stat = f.read()
            except OSError:  # the thread ended meanwhile
                continue
            n += stat[stat.rindex(b")") + 2 : stat.rindex(b")") + 3] == b"R"
    except OSError:  # pragma: no cover - no /proc
        return 1
    return n


def free_cpus() -> int | None:
    """CPUs not taken by other processes right now: usable CPUs minus the runnable threads of
    other processes (``/proc/loadavg``'s instantaneous count, less this process's own). None
    where /proc is missing. Host-wide inside a container, so a busy host counts as busy."""
    now = time.perf_counter()
    if now - _free_cache[0] < _FREE_TTL_S:
        return _free_cache[1]
    try:
        with open("/proc/loadavg") as f:
            running = int(f.read().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return None
    free = max(0, usable_cpus() - max(0, running - _own_running()))
    _free_cache[0], _free_cache[1] = now, free
    return free


def _positive_int(value: str | None) -> int | None:
    try:
        n = int(value) if value is not None else None
    except ValueError:
        return None
    return n if n is not None and n >= 1 else None


def default_num_threads() -> int:
    """The thread count a process starts with (see the module's docstring)."""
    pool = numba.config.NUMBA_NUM_THREADS
    n = _positive_int(os.environ.get(ENV_NUM_THREADS))
    if n is not None:
        return min(n, pool)
    n = usable_cpus()
    omp = _positive_int(os.environ.get("OMP_NUM_THREADS"))
    if omp is not None:
        n = min(n, omp)
    return max(1, min(n, pool))


# ---------------------------------------------------------------------- the setting
class _State:
    def __init__(self) -> None:
        policy = os.environ.get(ENV_POLICY, "adaptive").strip().lower()
        self.fixed = policy == "fixed"
        self.policy = "fixed" if self.fixed else "adaptive"
        self.threads = numba.config.NUMBA_NUM_THREADS if self.fixed else default_num_threads()
        self.pool_started = False
        self.wait_settings: dict[str, str] = {}


_STATE = _State()
_LOCAL = threading.local()
_LOCK = threading.Lock()


def set_num_threads(n: int | None) -> None:
    """Use at most ``n`` threads in every batched kernel of this process, from now on.

    Also sets ``RECON_ENV_NUM_THREADS`` in ``os.environ``, so that subprocesses started
    afterwards (multiprocessing, SubprocVecEnv, a local Ray cluster started afterwards) follow
    it; for Ray workers on other machines pass it explicitly
    (``runtime_env={"env_vars": {"RECON_ENV_NUM_THREADS": "1"}}``). ``n = 1`` runs only the
    serial builds. ``None`` returns to the default (:func:`default_num_threads` without the
    variable) and removes the variable. ``n`` may not exceed numba's pool
    (``NUMBA_NUM_THREADS``, the machine's CPUs by default).
    """
    if n is None:
        os.environ.pop(ENV_NUM_THREADS, None)
        threads = default_num_threads()
    else:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"set_num_threads: n must be an integer >= 1 or None, got {n!r}")
        pool = numba.config.NUMBA_NUM_THREADS
        if n > pool:
            raise ValueError(
                f"set_num_threads({n}): numba's pool has {pool} threads (NUMBA_NUM_THREADS); "
                "set NUMBA_NUM_THREADS before the first import of recon_env for more"
            )
        os.environ[ENV_NUM_THREADS] = str(n)
        threads = n
    with _LOCK:
        _STATE.threads = threads
        for d in _DISPATCHERS:
            d.reset()


def set_policy(policy: str) -> None:
    """``"adaptive"`` (the default) or ``"fixed"`` (the parallel build at every
    ``B >= PARALLEL_MIN_BATCH``, the behaviour before issue 14; also what tests use to run the
    parallel builds for certain), as ``RECON_ENV_THREAD_POLICY`` does at import."""
    if policy not in POLICIES:
        raise ValueError(f"set_policy: one of {POLICIES}, got {policy!r}")
    with _LOCK:
        _STATE.policy, _STATE.fixed = policy, policy == "fixed"
        for d in _DISPATCHERS:
            d.reset()


def get_num_threads() -> int:
    """The thread count the batched kernels use at most (:func:`set_num_threads`)."""
    return _STATE.threads


# ---------------------------------------------------------------------- the pool
def _start_pool() -> None:
    """Start numba's thread pool with sleeping (not spinning) waits, restoring the environment."""
    with _LOCK:
        if _STATE.pool_started:
            return
        from numba.np.ufunc import parallel

        saved = {}
        if not _STATE.fixed and not any(v in os.environ for v in _WAIT_VARS):
            saved = {k: os.environ.get(k) for k in _WAIT_SETTINGS}
            os.environ.update(_WAIT_SETTINGS)
            _STATE.wait_settings = dict(_WAIT_SETTINGS)
        try:
            parallel._launch_threads()  # the OpenMP runtime reads its variables when loaded
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:  # pragma: no cover - only when set while we started the pool
                    os.environ[k] = v
        _STATE.pool_started = True


def _use_threads(n: int) -> None:
    """numba's thread count is per calling thread: set it in this one if it differs."""
    if getattr(_LOCAL, "threads", 0) != n:
        if not _STATE.pool_started:
            _start_pool()
        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
        _LOCAL.threads = n


# ---------------------------------------------------------------------- dispatch
class _Bucket:
    """Adaptive choice of one kernel at batch sizes [2^(k-1), 2^k)."""

    __slots__ = ("calls", "choice", "interval", "next_probe", "probing", "threads", "times")

    def __init__(self) -> None:
        self.calls = 0
        self.choice = 0  # 0 serial, 1 parallel
        self.interval = REPROBE_MIN_S
        self.next_probe = 0.0  # perf_counter time; the first probe at call FIRST_PROBE_CALLS
        self.probing = -1  # index into the probe sequence while probing, -1 otherwise
        self.threads = 1  # threads of the parallel build (cores free at the last probe)
        self.times: list[list[float]] = [[], []]


# Probe: one untimed call of the parallel build (its first call compiles or loads it and
# starts the pool), then the two builds interleaved.
_PROBE_ORDER = (1,) + (0, 1) * PROBE_SAMPLES


class Dispatch:
    """Chooses the serial or the parallel build of one :class:`~recon_env.kernels.Kernel`."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.buckets: dict[int, _Bucket] = {}
        with _LOCK:
            _DISPATCHERS.append(self)

    def reset(self) -> None:
        """Forget the timings (the thread count changed)."""
        self.buckets = {}

    def __call__(self, serial: Callable, parallel: Callable, batch: int, args: tuple) -> Any:
        st = _STATE
        if batch < PARALLEL_MIN_BATCH or st.threads <= 1:
            return serial(*args)
        if st.fixed:
            _use_threads(st.threads)
            return parallel(*args)
        key = int(batch).bit_length()
        b = self.buckets.get(key)
        if b is None:
            b = self.buckets[key] = _Bucket()
        if b.probing < 0:
            b.calls += 1
            if b.calls < FIRST_PROBE_CALLS or b.next_probe > time.perf_counter():
                if b.choice:
                    _use_threads(b.threads)
                    return parallel(*args)
                return serial(*args)
            free = free_cpus()
            b.threads = min(st.threads, max(1, st.threads if free is None else free))
            if b.threads <= 1:  # no core free beside this thread: serial, nothing to time
                self._decide(b, time.perf_counter(), 0)
                return serial(*args)
            b.probing, b.times = 0, [[], []]
            _use_threads(b.threads)
        i = b.probing
        if i >= len(_PROBE_ORDER):  # another Python thread is finishing this probe
            return serial(*args)
        b.probing = i + 1  # claimed before the kernel releases the GIL
        which = _PROBE_ORDER[i]
        t0 = time.perf_counter()
        out = (parallel if which else serial)(*args)
        t1 = time.perf_counter()
        if i > 0:  # the first call loads the parallel build and starts the pool: not timed
            b.times[which].append(t1 - t0)
        if i == len(_PROBE_ORDER) - 1:
            serial_s, parallel_s = (sum(t) / max(1, len(t)) for t in b.times)
            faster = 0 < parallel_s < PARALLEL_GAIN * serial_s
            self._decide(b, t1, 1 if faster else 0)
        return out

    @staticmethod
    def _decide(b: _Bucket, now: float, choice: int) -> None:
        b.interval = min(2 * b.interval, REPROBE_MAX_S) if choice == b.choice else REPROBE_MIN_S
        b.choice, b.probing = choice, -1
        b.next_probe = now + b.interval


_DISPATCHERS: list[Dispatch] = []


def describe() -> dict[str, Any]:
    """The policy in effect and each kernel's current choice (for benchmarks and reports)."""
    try:
        layer = numba.threading_layer() if _STATE.pool_started else None
    except ValueError:  # pragma: no cover - no parallel region ran yet
        layer = None
    choices = {
        f"{d.name}@{2 ** (k - 1)}+": f"parallel ({b.threads} threads)" if b.choice else "serial"
        for d in _DISPATCHERS
        for k, b in d.buckets.items()
        if b.calls >= FIRST_PROBE_CALLS
    }
    return {
        "policy": _STATE.policy,
        "num_threads": _STATE.threads,
        "usable_cpus": usable_cpus(),
        "numba_pool": numba.config.NUMBA_NUM_THREADS,
        "pool_started": _STATE.pool_started,
        "threading_layer": layer,
        "wait_settings": dict(_STATE.wait_settings),
        "choices": choices,
    }


__all__ = [
    "ENV_NUM_THREADS",
    "ENV_POLICY",
    "PARALLEL_MIN_BATCH",
    "Dispatch",
    "default_num_threads",
    "describe",
    "get_num_threads",
    "set_num_threads",
    "set_policy",
    "usable_cpus",
]
