"""The thread policy (recon_env.sim.threads): the setting is honoured by the kernels, inherited
by subprocesses, the choice between the serial and the parallel builds follows timings (never
the load average), and results are bit for bit the same for every thread count, dispatch
policy and numba threading layer."""

import hashlib
import json
import math
import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np
import pytest

import recon_env
from recon_env.sim import threads
from recon_env.sim.config import ReconConfig
from recon_env.sim.kernels import Kernel
from recon_env.task.team import BatchedTeam

ROOT = Path(__file__).resolve().parents[1]
B = threads.PARALLEL_MIN_BATCH + 8  # the parallel builds run at this batch size
STEPS = 50
LAYERS = ("omp", "workqueue", "tbb")
# numba.get_thread_id reads a dynamic global: the probe kernel below is compiled, not cached
pytestmark = pytest.mark.filterwarnings("ignore:Cannot cache compiled function")


@Kernel
def thread_ids(out):
    """out[i] = (numba thread id, numba thread count) seen by the iteration i."""
    for i in numba.prange(out.shape[0]):
        out[i, 0] = numba.get_thread_id()
        out[i, 1] = numba.get_num_threads()


def trajectory_digest() -> str:
    """sha256 of a 50-step batched episode (both groups learners, reference actions perturbed
    now and then, packet loss and forgetting on): every array of the core after every step,
    the API observations and the rewards."""
    cfg = ReconConfig.paper(packet_loss=0.2, forget_after=10, episode_steps=10**6)
    team = BatchedTeam(cfg, B)
    team.reset([np.random.default_rng(b) for b in range(B)])
    rng = np.random.default_rng(123)
    h = hashlib.sha256()
    for k in range(STEPS):
        actions = {g: team.reference_actions(g) for g in team.learners}
        if k % 5 == 0:
            actions = {g: a + rng.normal(0, 0.1, a.shape) for g, a in actions.items()}
        team.step(actions)
        for name in sorted(vars(team.core)):
            value = getattr(team.core, name)
            if isinstance(value, np.ndarray):
                h.update(name.encode())
                h.update(np.ascontiguousarray(value).tobytes())
        for out in (team.api_observations(), team.rewards()):
            for g in sorted(out):
                h.update(np.ascontiguousarray(out[g]).tobytes())
    return h.hexdigest()


def digests_by_setting() -> dict[str, str]:
    """The digest under each thread count and policy, in this process."""
    out = {}
    try:
        for policy in ("fixed", "adaptive"):
            threads.set_policy(policy)
            for n in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
                threads.set_num_threads(n)
                out[f"{policy}/{n}"] = trajectory_digest()
    finally:
        threads.set_policy("adaptive")
        threads.set_num_threads(None)
    return out


def _run(code: str, **env: str) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k != threads.ENV_NUM_THREADS}
    full.update(env)
    full["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), full.get("PYTHONPATH")]))
    return subprocess.run(
        [sys.executable, "-c", code], env=full, capture_output=True, text=True, check=False
    )


@pytest.fixture
def restore_threads():
    saved = os.environ.get(threads.ENV_NUM_THREADS)
    yield
    threads.set_policy("adaptive")
    threads.set_num_threads(None)
    if saved is not None:
        os.environ[threads.ENV_NUM_THREADS] = saved


def test_set_num_threads_is_exported_and_validated(restore_threads):
    assert recon_env.set_num_threads is threads.set_num_threads
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError):
            threads.set_num_threads(bad)
    with pytest.raises(ValueError):
        threads.set_num_threads(numba.config.NUMBA_NUM_THREADS + 1)
    with pytest.raises(ValueError):
        threads.set_policy("fast")


@pytest.mark.slow
@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="numba's pool has one thread")
def test_the_kernels_use_the_thread_count_set(restore_threads):
    """The parallel build runs on the threads set and no more; one thread runs serial."""
    threads.set_policy("fixed")  # the parallel build at every B >= PARALLEL_MIN_BATCH
    out = np.zeros((4096, 2), dtype=np.int64)
    threads.set_num_threads(2)
    thread_ids(out.shape[0], out)
    assert set(out[:, 1]) == {2}
    assert set(out[:, 0]) <= {0, 1} and len(set(out[:, 0])) == 2  # both threads took work
    assert os.environ[threads.ENV_NUM_THREADS] == "2"
    threads.set_num_threads(1)
    assert threads.get_num_threads() == 1
    thread_ids(out.shape[0], out)
    assert set(out[:, 0]) == {0}  # the serial build, on the calling thread
    assert os.environ[threads.ENV_NUM_THREADS] == "1"
    out[:] = -1
    thread_ids(threads.PARALLEL_MIN_BATCH - 1, out)  # below the minimum batch: serial too
    assert set(out[:, 0]) == {0}
    threads.set_num_threads(None)
    assert threads.ENV_NUM_THREADS not in os.environ
    assert threads.get_num_threads() == threads.default_num_threads()


def test_cpu_counts_are_within_the_machine():
    usable = threads.usable_cpus()
    assert 1 <= usable <= (os.cpu_count() or 1)
    free = threads.free_cpus()
    assert free is None or 0 <= free <= usable
    assert 1 <= threads.default_num_threads() <= numba.config.NUMBA_NUM_THREADS


@pytest.mark.slow
def test_adaptive_dispatch_times_both_builds_and_chooses(restore_threads):
    """After FIRST_PROBE_CALLS calls a kernel is timed and a choice recorded per batch size."""
    threads.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
    out = np.zeros((4096, 2), dtype=np.int64)
    n = threads.get_num_threads()
    probe = 1 + len(threads.probe_candidates(n, n)) * threads.PROBE_SAMPLES
    for _ in range(threads.FIRST_PROBE_CALLS + probe + 1):
        thread_ids(out.shape[0], out)
    choices = threads.describe()["choices"]
    if threads.get_num_threads() > 1:
        assert "thread_ids@4096+" in choices
        assert choices["thread_ids@4096+"].split()[0] in ("serial", "parallel")
    assert np.all(out[:, 1] >= 1)


# ---------------------------------------------------------------- the decision, simulated
class FakeMachine:
    """A simulated clock, two builds whose calls take the given times (seconds), and the
    run delay of this process's threads (``waiting(n)``: how many of them wait for a CPU, on
    average, while a call on n threads runs): the dispatcher's decisions are driven by these
    alone."""

    def __init__(self, monkeypatch, threads_total: int = 2) -> None:
        self.now = 100.0
        self.serial_s = 0.010
        self.parallel_s: Callable[[int], float] = lambda n: 0.010 / n
        self.waiting: Callable[[int], float] = lambda n: 0.0
        self.wait_ns: int | None = 0
        self.calls: list[int] = []  # thread count of each call (1: serial)
        self.current = 1
        monkeypatch.setattr(threads, "_clock", lambda: self.now)
        monkeypatch.setattr(threads, "_read_run_delay", lambda: self.wait_ns)
        monkeypatch.setattr(threads, "_use_threads", self._use)
        monkeypatch.setattr(threads._STATE, "threads", threads_total)
        monkeypatch.setattr(threads._STATE, "fixed", False)
        monkeypatch.setattr(threads._STATE, "error", None)

    def _use(self, n: int) -> None:
        self.current = n

    def _advance(self, n: int, seconds: float) -> str:
        self.now += seconds
        if self.wait_ns is not None:
            self.wait_ns += int(self.waiting(n) * seconds * 1e9)
        self.calls.append(n)
        return "same bits"

    def serial(self) -> str:
        return self._advance(1, self.serial_s)

    def parallel(self) -> str:
        return self._advance(self.current, self.parallel_s(self.current))

    def run(self, d: threads.Dispatch, calls: int, batch: int = 4096) -> None:
        for _ in range(calls):
            assert d(self.serial, self.parallel, batch, ()) == "same bits"

    def run_for(self, d: threads.Dispatch, seconds: float, batch: int = 4096) -> None:
        end = self.now + seconds
        while self.now < end:
            self.run(d, 1, batch)


LOADAVG_BUSY_LOOKING = "1.98 2.01 2.00 7/412 31337\n"  # 7 runnable: kernel threads, a VM


def test_a_load_average_showing_background_tasks_does_not_stop_the_parallel_build(monkeypatch):
    """On a VM whose /proc/loadavg counts tasks that do not compete (kernel threads), a rule
    based on it saw no free core and ran serial alone, at half the rate. The decision is
    made by timing: the parallel build, twice as fast here, is chosen whatever it reads."""
    monkeypatch.setattr(threads, "_read_loadavg", lambda: LOADAVG_BUSY_LOOKING)
    monkeypatch.setattr(threads, "_free_cache", [-1.0, 0])
    assert threads.free_cpus() == 0  # what the load average claims
    m = FakeMachine(monkeypatch)
    d = threads.Dispatch("simulated")
    m.run(d, threads.FIRST_PROBE_CALLS - 1)
    assert set(m.calls) == {1}  # the parallel build is not even compiled before the probe
    m.run(d, 1 + 1 + len(threads.probe_candidates(2, 2)) * threads.PROBE_SAMPLES)
    assert d.buckets[(4096).bit_length()].choice == 2
    m.calls.clear()
    m.run(d, 50)
    assert m.calls.count(2) >= 50 - threads.PROBE_SAMPLES  # at most one probe's serial calls
    info = threads.describe()
    assert info["choices"]["simulated@4096+"] == "parallel (2 threads)"
    assert info["free_cpus_by_loadavg"] == 0  # reported, not used


@pytest.mark.parametrize("run_delay", ["readable", "unreadable"])
def test_a_contending_process_is_noticed_and_its_end_too(monkeypatch, run_delay):
    """Alone, parallel wins; when another process takes a core the parallel build's calls
    wait for it (here 1.5x the serial time) and the next probe, within REPROBE_MAX_S, goes
    serial (by the timings alone where the run delay cannot be read); when it leaves, a
    later probe goes back to parallel."""
    m = FakeMachine(monkeypatch)
    if run_delay == "unreadable":
        m.wait_ns = None
    d = threads.Dispatch("contended")
    m.run_for(d, 10.0)
    b = d.buckets[(4096).bit_length()]
    assert b.choice == 2 and b.interval == threads.REPROBE_MAX_S
    m.parallel_s = lambda n: 0.015  # a second busy process: the barrier waits for a core
    m.waiting = lambda n: 0.7 if n > 1 else 0.0
    m.run_for(d, threads.REPROBE_MAX_S + 0.1)
    assert b.choice == 1
    m.calls.clear()
    m.run_for(d, 20.0)
    share = m.calls.count(2) / len(m.calls)
    assert share < 0.03, share  # serial, but for the short probes
    m.parallel_s, m.waiting = (lambda n: 0.010 / n), (lambda n: 0.0)
    m.run_for(d, threads.BACKOFF_MAX_S + threads.REPROBE_MAX_S + 0.1)
    assert b.choice == 2


def test_a_parallel_build_that_takes_a_core_from_another_process_backs_off(monkeypatch):
    """Beside another single-threaded process the parallel build wins its short probes (a
    woken thread preempts the other process at once) but then its threads wait for the core
    they share: the wait over the period after the probe sends it back to serial, and the
    retries back off (doubling to BACKOFF_MAX_S), so the other process keeps its core."""
    m = FakeMachine(monkeypatch)
    m.parallel_s = lambda n: 0.006
    m.waiting = lambda n: 0.6 if n > 1 else 0.0  # our worker and theirs share a core
    d = threads.Dispatch("backoff")
    m.run_for(d, 5.0)
    m.calls.clear()
    start = m.now
    m.run_for(d, 120.0)
    parallel_time = m.calls.count(2) * 0.006
    assert parallel_time / (m.now - start) < 0.05, parallel_time
    assert d.buckets[(4096).bit_length()].backoff == threads.BACKOFF_MAX_S


def test_a_process_whose_serial_thread_waits_stays_serial_without_timing(monkeypatch):
    """Cores overcommitted by others (our one thread waits for a CPU): serial, and the
    parallel build is not even tried (a probe would only take more from the others)."""
    m = FakeMachine(monkeypatch)
    m.waiting = lambda n: 0.5 * n
    m.parallel_s = lambda n: 0.004
    d = threads.Dispatch("overcommitted")
    m.run_for(d, 1.0)  # the first probe judges the period since the first call
    assert set(m.calls) == {1}  # the parallel build never ran
    m.calls.clear()
    m.run_for(d, 30.0)
    assert m.calls.count(2) / len(m.calls) < 0.02
    assert d.buckets[(4096).bit_length()].choice == 1


@pytest.mark.parametrize("background", [0.05, 0.2])
def test_light_background_load_on_a_quiet_machine_keeps_the_parallel_build(monkeypatch, background):
    """Alone on a quiet machine, other tasks (kernel threads, a shell, the benchmark's parent)
    now and then take a core from one of the two threads, most often the worker spinning
    between kernels: a run delay of a fraction of a thread. A fallback to serial for that
    costs a backoff of serial calls at a third of the speed at B = 4096 (the likely cause of
    a loss of 13 % alone measured there); it stays parallel, whatever /proc/loadavg shows."""
    monkeypatch.setattr(threads, "_read_loadavg", lambda: LOADAVG_BUSY_LOOKING)
    monkeypatch.setattr(threads, "_free_cache", [-1.0, 0])
    m = FakeMachine(monkeypatch)
    m.parallel_s = lambda n: 0.010 / 2.7
    m.waiting = lambda n: background
    d = threads.Dispatch("quiet")
    m.run_for(d, 60.0)
    b = d.buckets[(4096).bit_length()]
    stats = b.shares(m.now)
    assert stats["fallbacks"] == 0 and stats["contended"] == 0
    assert stats["parallel_share"] > 0.99, stats
    assert b.interval == threads.REPROBE_MAX_S
    assert threads.describe()["stats"]["quiet@4096+"]["parallel_share"] > 0.99


def test_a_short_burst_of_load_does_not_cost_a_backoff(monkeypatch):
    """A burst of 50 ms in which both threads wait (another task woke) within a probe interval
    of 2 s averages out below CONTENDED: no fallback."""
    m = FakeMachine(monkeypatch)
    d = threads.Dispatch("burst")
    m.run_for(d, 10.0)
    b = d.buckets[(4096).bit_length()]
    assert b.choice == 2 and b.interval == threads.REPROBE_MAX_S
    m.waiting = lambda n: 2.0
    m.run_for(d, 0.05)
    m.waiting = lambda n: 0.0
    m.run_for(d, 10.0)
    assert b.stats["fallbacks"] == 0 and b.choice == 2


@pytest.mark.parametrize("life_s", [5.5, 30.0])
def test_retries_beside_a_busy_process_cost_it_little(monkeypatch, life_s):
    """Beside another single-threaded process (two benchmark processes at once), each try of
    the parallel build takes a core from it until the next check. A new parallel period is
    checked after TRIAL_S and the first backoff is BACKOFF_MIN_S, so over the life of one
    benchmark cell (1.5 s of warm-up, 4 s timed) the parallel build runs under 8 % of the
    time (with checks at 0.25 s and backoffs from 0.5 s it ran about 18 %), and over 30 s
    under 3 %."""
    m = FakeMachine(monkeypatch)
    m.parallel_s = lambda n: 0.006  # looks fast: the woken worker preempts the other process
    m.waiting = lambda n: 0.67 if n > 1 else 0.0  # three threads on two cores
    d = threads.Dispatch("beside")
    start = m.now
    m.run_for(d, life_s)
    parallel_time = m.calls.count(2) * 0.006
    assert parallel_time / (m.now - start) < (0.08 if life_s < 10 else 0.03), parallel_time
    stats = d.buckets[(4096).bit_length()].shares(m.now)
    assert stats["fallbacks"] >= 1 and stats["trials"] == stats["fallbacks"]


def test_a_trial_that_does_not_wait_goes_on_to_the_probe_due(monkeypatch):
    """A new parallel period passes its check after TRIAL_S without timing anything and runs
    parallel until the probe due REPROBE_MIN_S after the switch."""
    m = FakeMachine(monkeypatch)
    d = threads.Dispatch("trial")
    m.run(d, threads.FIRST_PROBE_CALLS + 1 + 2 * threads.PROBE_SAMPLES)
    b = d.buckets[(4096).bit_length()]
    assert b.choice == 2 and b.trial
    assert b.next_probe == pytest.approx(b.probe_at - threads.REPROBE_MIN_S + threads.TRIAL_S)
    probes = b.stats["probes"]
    m.calls.clear()
    m.run_for(d, threads.REPROBE_MIN_S - 0.01)
    assert set(m.calls) == {2} and not b.trial and b.stats["probes"] == probes
    assert b.next_probe == b.probe_at


def test_debug_lines_name_each_decision(monkeypatch, capsys):
    """RECON_ENV_THREAD_DEBUG=1: a line on stderr per probe, trial check and contended
    period, naming the kernel, the batch size and the choice."""
    monkeypatch.setattr(threads._STATE, "debug", True)
    m = FakeMachine(monkeypatch)
    d = threads.Dispatch("logged")
    m.run_for(d, 1.0)
    m.waiting = lambda n: 1.0
    m.run_for(d, 3.0)
    err = capsys.readouterr().err.splitlines()
    assert err and all(line.startswith("recon_env.sim.threads: pid ") for line in err)
    assert any("logged@4096+ probe (1: 10 ms, 2: 5 ms per call) -> 2 threads" in x for x in err)
    assert any("trial passed" in x for x in err)
    assert any(
        re.search(r"contended: 0\.9\d+ threads waiting \(on 2 threads\) -> serial", x) for x in err
    )
    assert any("contended: 1.000 threads waiting (serial) -> serial, next try in" in x for x in err)
    monkeypatch.setattr(threads._STATE, "debug", False)
    m.run_for(d, 20.0)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("value, expected", [("1", True), (" 1 ", True), ("0", False)])
def test_the_debug_variable_is_read(monkeypatch, value, expected):
    monkeypatch.setenv(threads.ENV_DEBUG, value)
    assert threads.env_debug() is expected
    monkeypatch.delenv(threads.ENV_DEBUG)
    assert threads.env_debug() is False


@pytest.mark.parametrize("value", ["", "yes", "true", "2", "-1", "1.0", "1\t0", "+1", "1" * 500])
def test_a_debug_variable_that_cannot_be_used_is_refused(monkeypatch, value):
    monkeypatch.setenv(threads.ENV_DEBUG, value)
    with pytest.raises(threads.EnvVarError, match=threads.ENV_DEBUG) as err:
        threads.env_debug()
    assert "\n" not in str(err.value)
    try:
        threads._STATE.load()
        with pytest.raises(threads.EnvVarError, match=threads.ENV_DEBUG):
            threads.check_environment()
    finally:
        monkeypatch.delenv(threads.ENV_DEBUG)
        threads._STATE.load()
    threads.check_environment()


@pytest.mark.slow
def test_start_pool_uses_the_policy_in_effect():
    """A benchmark that compiles the parallel build under ``fixed`` starts the pool first, so
    that the default policy's process keeps the short spin; ``fixed`` keeps OpenMP's own."""
    code = (
        "import json; from recon_env.sim import threads as t; t.start_pool(); "
        "t.set_policy('fixed'); print(json.dumps(t.describe()['wait_settings']))"
    )
    proc = _run(code)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == threads._WAIT_SETTINGS
    proc = _run(code, RECON_ENV_THREAD_POLICY="fixed")
    assert json.loads(proc.stdout) == {}
    proc = _run(code, GOMP_SPINCOUNT="10")  # the user's own setting is respected
    assert json.loads(proc.stdout) == {}


def test_the_run_delay_of_this_process_can_be_read():
    wait = threads._read_run_delay()
    if Path("/proc/self/task").is_dir():
        assert isinstance(wait, int) and wait >= 0
    else:  # pragma: no cover
        assert wait is None


@pytest.mark.parametrize(
    "serial_s, parallel_s, expected",
    [(10.0, 5.0, 2), (10.0, 8.4, 2), (10.0, 8.6, 1), (10.0, 10.0, 1), (10.0, 30.0, 1)],
)
def test_the_parallel_build_must_win_by_the_margin(monkeypatch, serial_s, parallel_s, expected):
    m = FakeMachine(monkeypatch)
    m.serial_s, m.parallel_s = serial_s * 1e-3, lambda n: parallel_s * 1e-3
    d = threads.Dispatch("margin")
    m.run(d, threads.FIRST_PROBE_CALLS + 1 + 2 * threads.PROBE_SAMPLES)
    assert d.buckets[(4096).bit_length()].choice == expected


def test_the_probes_cost_little_once_the_choice_holds(monkeypatch):
    """Between probes only the chosen build runs; the interval doubles to REPROBE_MAX_S."""
    m = FakeMachine(monkeypatch)
    d = threads.Dispatch("overhead")
    m.run_for(d, 60.0)
    lost = m.calls.count(1) * (m.serial_s - m.parallel_s(2))  # time lost to serial samples
    assert lost / 60.0 < 0.01, lost
    assert d.buckets[(4096).bit_length()].interval == threads.REPROBE_MAX_S


def test_small_batches_and_one_thread_run_serial_without_timing(monkeypatch):
    m = FakeMachine(monkeypatch)
    d = threads.Dispatch("small")
    m.run(d, 100, batch=threads.PARALLEL_MIN_BATCH - 1)
    assert set(m.calls) == {1} and not d.buckets
    monkeypatch.setattr(threads._STATE, "threads", 1)
    m.run(d, 100)
    assert set(m.calls) == {1} and not d.buckets


def test_batch_sizes_are_decided_separately(monkeypatch):
    """Per batch size to a factor of two: small batches may lose in parallel, large win."""
    m = FakeMachine(monkeypatch)
    m.parallel_s = lambda n: 0.012 if m.batch < 1024 else 0.004
    d = threads.Dispatch("buckets")
    for batch in (256, 4096):
        m.batch = batch
        m.run(d, threads.FIRST_PROBE_CALLS + 1 + 2 * threads.PROBE_SAMPLES, batch)
    assert d.buckets[(256).bit_length()].choice == 1
    assert d.buckets[(4096).bit_length()].choice == 2


def test_half_the_threads_are_tried_on_larger_machines(monkeypatch):
    """With 8 threads and half the machine taken by others, 4 threads beat 8 and serial."""
    m = FakeMachine(monkeypatch, threads_total=8)
    m.parallel_s = lambda n: {8: 0.009, 4: 0.003}.get(n, 0.010 / n)
    d = threads.Dispatch("half")
    m.run_for(d, 1.0)
    b = d.buckets[(4096).bit_length()]
    assert b.choice == 4
    m.parallel_s = lambda n: 0.010 / n  # the others left: the full count wins again
    m.run_for(d, 3 * threads.REPROBE_MAX_S)
    assert b.choice == 8


def test_probe_candidates_and_decide():
    assert threads.probe_candidates(1, 1) == (1,)
    assert threads.probe_candidates(2, 2) == (1, 2)
    assert threads.probe_candidates(3, 3) == (1, 3)
    assert threads.probe_candidates(4, 4) == (1, 2, 4)
    assert threads.probe_candidates(16, 16) == (1, 8, 16)
    assert threads.probe_candidates(16, 8) == (1, 4, 8, 16)
    assert threads.probe_candidates(16, 99) == (1, 8, 16)
    assert threads.decide({1: [10.0], 8: [3.0], 16: [2.9]}) == 8  # 16 not clearly better
    assert threads.decide({1: [10.0], 8: [3.0], 16: [2.0]}) == 16
    assert threads.decide({1: [10.0], 8: [12.0], 16: [8.0]}) == 16
    assert threads.decide({1: [10.0, 10.0], 2: [1.0, 30.0]}) == 1  # the mean, not the best
    assert threads.decide({1: [10.0], 2: [math.nan, 0.0, -1.0]}) == 1  # invalid: skipped
    assert threads.decide({1: [], 2: [5.0]}) == 2
    assert threads.decide({}) == 1


@pytest.mark.slow
def test_subprocesses_inherit_the_setting(restore_threads):
    code = "import recon_env.sim.threads as t; print(t.get_num_threads(), t.describe()['policy'])"
    threads.set_num_threads(1)
    full = dict(os.environ)
    proc = subprocess.run(
        [sys.executable, "-c", code],
        env={**full, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        check=True,
    )
    assert proc.stdout.split() == ["1", "adaptive"]
    # Ray sets OMP_NUM_THREADS in its workers to the CPUs reserved (1 by default): honoured
    proc = _run(code, OMP_NUM_THREADS="1")
    assert proc.stdout.split() == ["1", "adaptive"], proc.stderr
    proc = _run(code, RECON_ENV_THREAD_POLICY="fixed")
    assert proc.stdout.split()[1] == "fixed", proc.stderr


@pytest.mark.slow
@pytest.mark.ray
def test_ray_workers_get_the_setting_from_runtime_env():
    """As documented: runtime_env={"env_vars": {"RECON_ENV_NUM_THREADS": "1"}}."""
    ray = pytest.importorskip("ray", reason="the rllib extra (ray[rllib]) is not installed")
    ray.init(
        address="local",  # a new instance, not a cluster another job runs on this machine
        num_cpus=1,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {threads.ENV_NUM_THREADS: "1", "PYTHONPATH": str(ROOT)}},
    )
    try:

        @ray.remote(num_cpus=1)
        def worker_threads():
            from recon_env.sim import threads as t

            return t.get_num_threads(), os.environ.get("OMP_NUM_THREADS")

        n, _ = ray.get(worker_threads.remote())
        assert n == 1
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_results_are_bit_identical_for_every_thread_count_and_policy():
    digests = digests_by_setting()
    assert len(set(digests.values())) == 1, digests


@pytest.mark.slow
def test_results_are_bit_identical_for_every_threading_layer():
    """Each layer in a fresh process (numba picks its layer once per process), parallel
    builds forced, 2 threads; against the serial single-thread digest of this process."""
    threads.set_num_threads(1)
    try:
        reference = trajectory_digest()
    finally:
        threads.set_num_threads(None)
    path = str(Path(__file__).resolve())
    code = (
        f"import json, runpy, numba; m = runpy.run_path({path!r}); d = m['digests_by_setting']();"
        "print(json.dumps({'layer': numba.threading_layer(), 'digests': d}))"
    )
    ran = {}
    for layer in LAYERS:
        proc = _run(code, NUMBA_THREADING_LAYER=layer, NUMBA_NUM_THREADS="2")
        if proc.returncode != 0:
            assert "No threading layer could be loaded" in proc.stderr, proc.stderr[-3000:]
            continue
        res = json.loads(proc.stdout.strip().splitlines()[-1])
        assert res["layer"] == layer
        ran[layer] = res["digests"]
    assert "workqueue" in ran  # numba's own layer is always there
    for layer, digests in ran.items():
        assert set(digests.values()) == {reference}, (layer, digests)
