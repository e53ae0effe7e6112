"""How many threads the batched kernels use, and when they go parallel.

Every batched kernel (:class:`recon_env.sim.kernels.Kernel`) has a serial build and a parallel one
(numba ``prange`` over environments); both give the same bits, because environments never
share data (and the work is split into the same chunks whatever the thread count). Which one
runs is decided here, so that a kernel never loses to one thread:

- **Thread count.** ``RECON_ENV_NUM_THREADS`` if set (:func:`set_num_threads` sets it, so
  subprocesses and Ray workers started afterwards inherit it), else the CPUs this process may
  use: its affinity mask (``os.sched_getaffinity``), the cgroup CPU quota (containers), and
  ``OMP_NUM_THREADS`` when set (Ray sets it in every worker to the CPUs the task or actor
  reserved, 1 by default, as PyTorch and BLAS honour it), never more than numba's pool
  (``NUMBA_NUM_THREADS``). One thread means the serial builds only; the pool never starts.
- **Dispatch by measurement.** Below ``PARALLEL_MIN_BATCH`` environments the serial build
  runs. Above, each kernel, per batch size to a factor of two, measures now and then (a
  *probe*) and keeps what the measurements favour, with two readings of the live workload:

  1. *Did this process's threads wait for a CPU?* The run delay of its own threads
     (``/proc/self/task/*/schedstat``: time spent runnable but not running) over the period
     since the last probe, as the mean number of threads waiting. Above ``CONTENDED``
     (0.25) other processes want these cores: the serial build runs, without timing
     anything, and after a parallel period the next try waits ``backoff``
     (``BACKOFF_MIN_S``, 1 s, doubling up to ``BACKOFF_MAX_S``, reset by a parallel period
     without waits). This is what sees that a parallel build takes a core from another
     process: during a probe's few calls a woken worker preempts the other process at once
     and looks fast; over the following period its threads wait their turn. A new parallel
     period (after a serial one) is checked after ``TRIAL_S`` (0.1 s) without timing, so a
     retry beside a busy process costs both little. The threshold leaves room for a quiet
     machine's own tasks: they take a core now and then, mostly from the worker spinning
     between kernels (at 0.1, such a period could send the parallel build back to serial
     alone for a backoff, the likely cause of a 13 % loss alone at B = 4096 on a quiet
     machine); a busy process beside ours makes 0.5 or more (three runnable threads on two
     cores: 0.67 of ours waiting).
  2. *Which build is faster?* ``PROBE_SAMPLES`` calls of each candidate, interleaved
     (:func:`probe_candidates`; on machines with 4 threads or more also half the thread
     count that won last, so a machine half taken by others can use the other half), and
     :func:`decide`: more threads only while they take less than ``PARALLEL_GAIN`` times
     the time of fewer.

  The probe is repeated every ``REPROBE_MIN_S`` seconds, doubling up to ``REPROBE_MAX_S``
  while the choice holds, so a process that starts competing is noticed within about 2 s,
  and one that stops within ``BACKOFF_MAX_S``. Nothing is read from ``/proc/loadavg``: on VMs
  and in containers it counts kernel threads and tasks that do not compete for these cores (a
  2-core VM showing 2 runnable tasks while idle made the earlier load-based rule run serial
  alone, at half the parallel rate); the run delay counts only waits of this process's own
  threads. Where it cannot be read (no ``/proc``), the timings alone decide. :func:`free_cpus`
  (the load-based estimate) is kept as a diagnostic in :func:`describe`. The parallel build
  is first compiled and run only after a kernel has been called ``FIRST_PROBE_CALLS`` times,
  so a short script (a few steps) never compiles it.
- **Waiting threads spin briefly, then sleep.** Before numba's pool starts,
  ``GOMP_SPINCOUNT=100000`` (GNU OpenMP: a worker spins about 1.6 ms of CPU after a kernel,
  then sleeps; libgomp's default of 300,000 spins about 5 ms, and the 1,000,000 set before
  about 25 ms, measured on the 2-core EPYC: a worker spinning that long after each step took
  the CPU torch or another process wanted, and was exposed to every other task's wake-up,
  which the run delay counts) and ``KMP_BLOCKTIME=1`` (the same for Intel's
  runtime, in ms) are put in the environment (only when none of ``OMP_WAIT_POLICY``,
  ``GOMP_SPINCOUNT``, ``KMP_BLOCKTIME`` is set by the user) and restored right after the pool
  has read them. Workers that spin for long between kernels take the cores another process
  needs; workers that always sleep (``PASSIVE``) pay a wake-up per kernel, which at 256
  environments made the parallel build lose its probe alone (0.66 M against 1.7 M env steps/s
  spinning); the short spin keeps both (measured in docs/performance.md). PyTorch, loaded
  before or after, keeps its own settings.

``RECON_ENV_THREAD_DEBUG=1`` writes each decision (probe timings and choice, trial checks,
contended periods) as one line on stderr; :func:`describe` counts them per kernel and batch
size either way (``stats``: probes, switches, contended periods, fallbacks, trials, the
seconds on each build).

``RECON_ENV_THREAD_POLICY=fixed`` runs the parallel build at every ``B >= PARALLEL_MIN_BATCH``
on ``RECON_ENV_NUM_THREADS`` threads if set, else numba's whole pool, with OpenMP's defaults
untouched (the behaviour before the measured dispatch), for comparisons.
docs/performance.md gives the measured trade-off.

**Variables that cannot be used are refused**, never ignored: ``RECON_ENV_NUM_THREADS`` must
be a whole number >= 1 (more than numba's pool uses the pool), ``RECON_ENV_THREAD_POLICY``
``adaptive`` or ``fixed`` (case and surrounding spaces ignored), ``RECON_ENV_THREAD_DEBUG``
``0`` or ``1``; an empty value is refused too
(unset the variable for the default). Importing never fails: the variables are read at import
and a bad one raises :class:`EnvVarError` (a ``ValueError`` naming the variable, its value and
what is accepted) from :func:`check_environment`, which every ``ReconCore`` calls when it is
built (:func:`recon_env.sim.memory.check_memory`), and from the first batched kernel call,
:func:`get_num_threads` and :func:`describe`. :func:`set_num_threads` and :func:`set_policy`
replace the variable they set.
"""

from __future__ import annotations

import math
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numba

ENV_NUM_THREADS = "RECON_ENV_NUM_THREADS"
ENV_POLICY = "RECON_ENV_THREAD_POLICY"
POLICIES = ("adaptive", "fixed")

PARALLEL_MIN_BATCH = 32  # below this many environments the serial build always runs
PARALLEL_GAIN = 0.85  # more threads kept while they take < 0.85x the time of fewer
FIRST_PROBE_CALLS = 8  # calls of a kernel (at one batch size) before its first timing
PROBE_SAMPLES = 3  # timed calls per build per probe, interleaved
REPROBE_MIN_S = 0.25  # wall time between probes, doubling while the choice holds
REPROBE_MAX_S = 2.0
CONTENDED = 0.25  # this process's threads waiting for a CPU, on average: cores taken above
TRIAL_S = 0.1  # a parallel period after a serial one is checked for contention this soon
BACKOFF_MIN_S = 1.0  # the first wait before trying the parallel build again after contention
BACKOFF_MAX_S = 16.0  # the longest wait before trying the parallel build again after contention
ENV_DEBUG = "RECON_ENV_THREAD_DEBUG"  # 1: each decision as one line on stderr

# Set before numba's thread pool starts, when the user has set none of them.
_WAIT_VARS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "KMP_BLOCKTIME")
_WAIT_SETTINGS = {"GOMP_SPINCOUNT": "100000", "KMP_BLOCKTIME": "1"}

_clock = time.perf_counter  # the probes' clock (tests replace it to simulate timings)


# ---------------------------------------------------------------------- variables
class EnvVarError(ValueError):
    """An environment variable of recon-env holds a value that cannot be used; the message
    names the variable, its value and what is accepted (one line, for the CLIs)."""


def env_error(name: str, value: str, accepted: str) -> EnvVarError:
    """The :class:`EnvVarError` for ``name=value`` (a long value is shortened)."""
    shown = repr(value) if len(value) <= 40 else repr(value[:40]) + f"... ({len(value)} chars)"
    return EnvVarError(f"environment variable {name}={shown} cannot be used: {accepted}")


def env_num_threads() -> int | None:
    """``RECON_ENV_NUM_THREADS`` as a whole number >= 1, None if unset; refused otherwise."""
    raw = os.environ.get(ENV_NUM_THREADS)
    if raw is None:
        return None
    text = raw.strip()
    try:
        n = int(text) if re.fullmatch(r"[0-9]+", text) else 0
    except ValueError:  # thousands of digits
        n = 0
    if n < 1:
        raise env_error(
            ENV_NUM_THREADS, raw, "a whole number of threads >= 1 (unset it for the default)"
        )
    return n


def env_policy() -> str:
    """``RECON_ENV_THREAD_POLICY``: ``adaptive`` (also when unset) or ``fixed``."""
    raw = os.environ.get(ENV_POLICY)
    if raw is None:
        return "adaptive"
    policy = raw.strip().lower()
    if policy not in POLICIES:
        raise env_error(ENV_POLICY, raw, "one of adaptive (the default), fixed")
    return policy


def env_debug() -> bool:
    """``RECON_ENV_THREAD_DEBUG``: ``1`` writes each decision of the dispatch as one line on
    stderr (:func:`describe` gives the counts either way), ``0`` or unset nothing; refused
    otherwise."""
    raw = os.environ.get(ENV_DEBUG)
    if raw is None:
        return False
    if raw.strip() not in ("0", "1"):
        raise env_error(ENV_DEBUG, raw, "0 or 1 (1: each decision on stderr; unset it for none)")
    return raw.strip() == "1"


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


_FREE_TTL_S = 0.05  # one reading of /proc serves every caller for this long
_free_cache = [-1.0, 0]


def _read_loadavg() -> str:
    """The text of ``/proc/loadavg`` (tests replace this reader)."""
    with open("/proc/loadavg") as f:
        return f.read()


def _read_run_delay() -> int | None:
    """Nanoseconds this process's threads have spent runnable but waiting for a CPU, summed
    over its live threads (``/proc/self/task/*/schedstat``, second field); None where it
    cannot be read (then only the timings decide). Tests replace this reader."""
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:  # pragma: no cover - no /proc
        return None
    total, read = 0, False
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/schedstat", "rb") as f:
                total += int(f.read().split()[1])
            read = True
        except (OSError, ValueError, IndexError):  # the thread ended meanwhile, no schedstat
            continue
    return total if read else None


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
    """Usable CPUs minus the runnable threads of other processes (``/proc/loadavg``'s
    instantaneous count, less this process's own); None where it cannot be read. A diagnostic
    for :func:`describe` only, never a decision: kernel threads and the tasks of other
    containers or VM guests are counted too (see the module docstring)."""
    now = time.perf_counter()
    if now - _free_cache[0] < _FREE_TTL_S:
        return _free_cache[1]
    try:
        running = int(_read_loadavg().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return None
    free = max(0, usable_cpus() - max(0, running - _own_running()))
    _free_cache[0], _free_cache[1] = now, free
    return free


def _omp_threads() -> int | None:
    """The first level of ``OMP_NUM_THREADS`` (OpenMP's variable, set by Ray), None if unset
    or not a number (OpenMP's own rules apply to it; it is not refused here)."""
    first = os.environ.get("OMP_NUM_THREADS", "").split(",")[0].strip()
    return int(first) if first.isdigit() and 0 < int(first) < 1 << 20 else None


def default_num_threads() -> int:
    """The thread count a process starts with (see the module's docstring); raises
    :class:`EnvVarError` for a ``RECON_ENV_NUM_THREADS`` that cannot be used."""
    pool = numba.config.NUMBA_NUM_THREADS
    n = env_num_threads()
    if n is not None:
        return min(n, pool)
    n = usable_cpus()
    omp = _omp_threads()
    if omp is not None:
        n = min(n, omp)
    return max(1, min(n, pool))


# ---------------------------------------------------------------------- the setting
class _State:
    """The policy and thread count in effect, read from the variables (:meth:`load`)."""

    def __init__(self) -> None:
        self.policy_set: str | None = None  # set_policy's choice; None: the variable's
        self.pool_started = False
        self.wait_settings: dict[str, str] = {}
        self.load()

    def load(self) -> None:
        """Read the variables. One that cannot be used is kept as :attr:`error` and the thread
        count set to 0, which every dispatch checks (:func:`check_environment`)."""
        self.error: str | None = None
        try:
            policy = self.policy_set or env_policy()
            n = env_num_threads()
            threads = default_num_threads()
            self.debug = env_debug()
        except EnvVarError as exc:
            self.error = str(exc)
            self.policy, self.fixed, self.threads, self.debug = "adaptive", False, 0, False
            return
        self.policy, self.fixed = policy, policy == "fixed"
        if self.fixed and n is None:  # numba's whole pool, as before the measured dispatch
            threads = numba.config.NUMBA_NUM_THREADS
        self.threads = threads


_STATE = _State()
_LOCAL = threading.local()
_LOCK = threading.Lock()


def check_environment() -> None:
    """Raise :class:`EnvVarError` if ``RECON_ENV_NUM_THREADS`` or ``RECON_ENV_THREAD_POLICY``
    held a value that cannot be used (read at import, or again by :func:`set_num_threads` and
    :func:`set_policy`)."""
    if _STATE.error is not None:
        raise EnvVarError(_STATE.error)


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
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"set_num_threads: n must be an integer >= 1 or None, got {n!r}")
        pool = numba.config.NUMBA_NUM_THREADS
        if n > pool:
            raise ValueError(
                f"set_num_threads({n}): numba's pool has {pool} threads (NUMBA_NUM_THREADS); "
                "set NUMBA_NUM_THREADS before the first import of recon_env for more"
            )
    with _LOCK:
        if n is None:
            os.environ.pop(ENV_NUM_THREADS, None)
        else:
            os.environ[ENV_NUM_THREADS] = str(n)
        _STATE.load()
        for d in _DISPATCHERS:
            d.reset()


def set_policy(policy: str) -> None:
    """``"adaptive"`` (the default) or ``"fixed"`` (the parallel build at every
    ``B >= PARALLEL_MIN_BATCH``, the behaviour before the measured dispatch; also what tests
    use to run the parallel builds for certain), as ``RECON_ENV_THREAD_POLICY`` does at
    import (which this replaces for the rest of the process)."""
    if policy not in POLICIES:
        raise ValueError(f"set_policy: one of {POLICIES}, got {policy!r}")
    with _LOCK:
        _STATE.policy_set = policy
        _STATE.load()
        for d in _DISPATCHERS:
            d.reset()


def get_num_threads() -> int:
    """The thread count the batched kernels use at most (:func:`set_num_threads`)."""
    check_environment()
    return _STATE.threads


# ---------------------------------------------------------------------- the pool
def start_pool() -> None:
    """Start numba's thread pool now, with the waiting settings of the policy in effect (the
    short spin of the measured dispatch, OpenMP's defaults for ``fixed``); it otherwise starts
    at the first parallel kernel. The settings hold for the process: a benchmark that runs a
    parallel build under ``fixed`` first, to compile it, calls this before."""
    check_environment()
    _start_pool()


def _start_pool() -> None:
    """Start numba's thread pool with short spins (see the module docstring), restoring the
    environment."""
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


# ---------------------------------------------------------------------- the decision
def probe_candidates(total: int, last: int) -> tuple[int, ...]:
    """Thread counts a probe times, ascending (1 is the serial build): 1, the full count
    ``total`` and the count ``last`` that won the previous probe (``total`` at first), and
    half of ``last`` when that is 2 or more on a machine with at least 4 threads."""
    last = max(1, min(last, total))
    counts = {1, total, last}
    if total >= 4 and last // 2 >= 2:
        counts.add(last // 2)
    return tuple(sorted(counts))


def decide(times: Mapping[int, Sequence[float]], gain: float = PARALLEL_GAIN) -> int:
    """The thread count to keep from a probe's timings (seconds per call, by thread count; 1
    is the serial build): from the fewest threads up, more threads replace the current best
    only when their mean time is below ``gain`` times the best's, so a tie, or timings lost in
    noise, keeps fewer threads. A count with no valid timing is skipped."""
    best, best_s = 1, math.inf
    for n in sorted(times):
        t = [x for x in times[n] if x > 0 and math.isfinite(x)]
        if not t:
            continue
        mean = sum(t) / len(t)
        if best_s == math.inf or mean < gain * best_s:
            best, best_s = n, mean
    return best


# ---------------------------------------------------------------------- dispatch
STAT_KEYS = ("probes", "switches", "contended", "fallbacks", "trials")


class _Bucket:
    """The measured choice of one kernel at batch sizes [2^(k-1), 2^k)."""

    __slots__ = (
        "backoff", "calls", "choice", "interval", "last_parallel", "next_probe", "order",
        "probe_at", "probing", "since", "snap_t", "snap_wait", "stats", "times", "trial",
    )  # fmt: skip

    def __init__(self, now: float, wait: int | None) -> None:
        self.calls = 0
        self.choice = 1  # the thread count in use: 1 serial (until the first probe), or more
        self.last_parallel = 0  # the thread count of the last parallel win (0: none yet)
        self.interval = REPROBE_MIN_S
        self.next_probe = 0.0  # clock time; the first probe at call FIRST_PROBE_CALLS
        self.probe_at = 0.0  # the probe due after a trial's check (clock time)
        self.trial = False  # next_probe is the contention check of a new parallel period
        self.order: tuple[int, ...] = ()  # thread count of each call of the probe running
        self.probing = -1  # index into order while probing, -1 otherwise
        self.times: dict[int, list[float]] = {}
        self.backoff = 0.0  # the last wait before a parallel retry after contention (0: none)
        # clock time and run delay (ns) at the start of the period the next check judges: the
        # first call, so that the first probe can see the cores taken already
        self.snap_t, self.snap_wait = now, wait
        self.since = now  # clock time of the last change of choice
        # counts (STAT_KEYS) and the seconds spent on each choice, for describe()
        self.stats: dict[str, float] = dict.fromkeys(STAT_KEYS, 0)
        self.stats.update(parallel_s=0.0, serial_s=0.0)

    def set_choice(self, now: float, choice: int) -> None:
        """Use ``choice`` threads from ``now`` on, adding the time since the last change to
        the time share of the choice it ends."""
        self.stats["parallel_s" if self.choice > 1 else "serial_s"] += max(0.0, now - self.since)
        self.since, self.choice = now, choice

    def shares(self, now: float) -> dict[str, float]:
        """The counts and time shares up to ``now`` (the open period included)."""
        out = dict(self.stats)
        out["parallel_s" if self.choice > 1 else "serial_s"] += max(0.0, now - self.since)
        total = out["parallel_s"] + out["serial_s"]
        out["parallel_share"] = out["parallel_s"] / total if total > 0 else 0.0
        return out


class Dispatch:
    """Chooses the serial or the parallel build of one :class:`~recon_env.sim.kernels.Kernel`, and
    the parallel build's thread count, by timing them (see the module docstring)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.buckets: dict[int, _Bucket] = {}
        self.loaded = False  # the parallel build has run once (compiled or loaded)
        with _LOCK:
            _DISPATCHERS.append(self)

    def reset(self) -> None:
        """Forget the timings (the thread count or the policy changed)."""
        self.buckets = {}

    def __call__(self, serial: Callable, parallel: Callable, batch: int, args: tuple) -> Any:
        st = _STATE
        if batch < PARALLEL_MIN_BATCH or st.threads <= 1:
            if st.threads < 1:  # a variable that cannot be used
                check_environment()
            return serial(*args)
        if st.fixed:
            _use_threads(st.threads)
            return parallel(*args)
        key = int(batch).bit_length()
        b = self.buckets.get(key)
        if b is None:
            b = self.buckets[key] = _Bucket(_clock(), _read_run_delay())
        if b.probing < 0:
            b.calls += 1
            if b.calls < FIRST_PROBE_CALLS or b.next_probe > _clock():
                if b.choice > 1:
                    _use_threads(b.choice)
                    return parallel(*args)
                return serial(*args)
            if self._contended(b, key):
                return serial(*args)
            if b.trial:  # a new parallel period that did not wait: on to the probe due
                b.trial, b.next_probe = False, b.probe_at
                _use_threads(b.choice)
                return parallel(*args)
            counts = probe_candidates(st.threads, b.last_parallel or st.threads)
            # the first run of the parallel build compiles or loads it and starts the pool:
            # run once untimed; then every count in turn, PROBE_SAMPLES times
            b.order = (0,) * (not self.loaded) + counts * PROBE_SAMPLES
            b.times = {n: [] for n in counts}
            b.probing = 0
            b.stats["probes"] += 1
        i = b.probing
        if i >= len(b.order):  # another Python thread is finishing this probe
            return serial(*args)
        b.probing = i + 1  # claimed before the kernel releases the GIL
        n = b.order[i]
        if n != 1:
            _use_threads(n or st.threads)
        t0 = _clock()
        out = (serial if n == 1 else parallel)(*args)
        t1 = _clock()
        if n == 0:
            self.loaded = True
        else:
            b.times[n].append(t1 - t0)
        if i == len(b.order) - 1:
            self._decide(b, key, t1, decide(b.times))
        return out

    def _contended(self, b: _Bucket, key: int) -> bool:
        """At a probe, or at the end of a new parallel period's trial: whether this process's
        threads waited for a CPU since the last check (more than ``CONTENDED`` of them on
        average). If so, the cores are taken: serial without timing, and after a parallel
        period the next try waits ``backoff`` (``BACKOFF_MIN_S``, doubling to
        ``BACKOFF_MAX_S``). A probe's few calls cannot see that the parallel build takes a
        core from another process (a woken thread preempts it at once); the wait over the
        period that follows does, and a new parallel period is checked after ``TRIAL_S``, so a
        retry beside a busy process costs both little."""
        now, wait = _clock(), _read_run_delay()
        contention = None
        if wait is not None and b.snap_wait is not None and now > b.snap_t:
            contention = max(0, wait - b.snap_wait) * 1e-9 / (now - b.snap_t)
        b.snap_t, b.snap_wait = now, wait
        if contention is None or contention <= CONTENDED:
            if _STATE.debug and b.trial:
                seen = "unknown" if contention is None else f"{contention:.3f}"
                self._log(key, f"trial passed: {seen} threads waiting", now)
            return False
        b.stats["contended"] += 1
        was = b.choice
        b.trial = False
        if b.choice > 1:
            b.stats["fallbacks"] += 1
            b.backoff = BACKOFF_MIN_S if b.backoff == 0 else min(2 * b.backoff, BACKOFF_MAX_S)
            b.set_choice(now, 1)
            b.interval, b.next_probe = REPROBE_MIN_S, now + b.backoff
        else:
            b.interval = min(2 * b.interval, REPROBE_MAX_S)
            b.next_probe = now + b.interval
        if _STATE.debug:
            self._log(
                key,
                f"contended: {contention:.3f} threads waiting "
                + (f"(on {was} threads) -> serial" if was > 1 else "(serial) -> serial")
                + f", next try in {b.next_probe - now:.3g} s",
                now,
            )
        return True

    def _decide(self, b: _Bucket, key: int, now: float, choice: int) -> None:
        if choice > 1 and b.choice > 1:  # a parallel period without contention
            b.backoff = 0.0
        b.interval = min(2 * b.interval, REPROBE_MAX_S) if choice == b.choice else REPROBE_MIN_S
        b.probing = -1
        b.probe_at = b.next_probe = now + b.interval
        b.trial = choice > 1 and b.choice == 1  # a new parallel period: checked soon
        if b.trial:
            b.stats["trials"] += 1
            b.next_probe = now + min(TRIAL_S, b.interval)
        if choice != b.choice:
            b.stats["switches"] += 1
            b.set_choice(now, choice)
        if choice > 1:
            b.last_parallel = choice
        b.snap_t, b.snap_wait = now, _read_run_delay()  # the period starts after the probe
        if _STATE.debug:
            timed = ", ".join(
                f"{n}: {1e3 * sum(t) / len(t):.3g} ms" if t else f"{n}: n/a"
                for n, t in sorted(b.times.items())
            )
            self._log(
                key,
                f"probe ({timed} per call) -> {choice} thread{'s' * (choice > 1)}, "
                f"next {'check' if b.trial else 'probe'} in {b.next_probe - now:.3g} s",
                now,
            )

    def _log(self, key: int, text: str, now: float) -> None:
        print(
            f"recon_env.sim.threads: pid {os.getpid()} t={now:.3f} {self.name}@{2 ** (key - 1)}+ "
            + text,
            file=sys.stderr,
            flush=True,
        )


_DISPATCHERS: list[Dispatch] = []


def describe() -> dict[str, Any]:
    """The policy in effect and each kernel's current choice (for benchmarks and reports)."""
    check_environment()
    try:
        layer = numba.threading_layer() if _STATE.pool_started else None
    except ValueError:  # pragma: no cover - no parallel region ran yet
        layer = None
    choices = {
        f"{d.name}@{2 ** (k - 1)}+": f"parallel ({b.choice} threads)" if b.choice > 1 else "serial"
        for d in _DISPATCHERS
        for k, b in d.buckets.items()
        if b.calls >= FIRST_PROBE_CALLS
    }
    now = _clock()
    stats = {
        f"{d.name}@{2 ** (k - 1)}+": b.shares(now)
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
        "free_cpus_by_loadavg": free_cpus(),  # a diagnostic: not used by the decisions
        "choices": choices,
        "stats": stats,  # per kernel and batch size: probes, switches, contended periods ...
    }


__all__ = [
    "ENV_DEBUG",
    "ENV_NUM_THREADS",
    "ENV_POLICY",
    "PARALLEL_MIN_BATCH",
    "Dispatch",
    "EnvVarError",
    "check_environment",
    "decide",
    "default_num_threads",
    "describe",
    "get_num_threads",
    "probe_candidates",
    "set_num_threads",
    "set_policy",
    "start_pool",
    "usable_cpus",
]
