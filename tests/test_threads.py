"""The thread policy (recon_env.threads, issue 14): the setting is honoured by the kernels,
inherited by subprocesses, and results are bit for bit the same for every thread count,
dispatch policy and numba threading layer."""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

import recon_env
from recon_env import threads
from recon_env.config import ReconConfig
from recon_env.kernels import Kernel
from recon_env.team import BatchedTeam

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


def test_adaptive_dispatch_times_both_builds_and_chooses(restore_threads):
    """After FIRST_PROBE_CALLS calls a kernel is timed and a choice recorded per batch size."""
    threads.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
    out = np.zeros((4096, 2), dtype=np.int64)
    for _ in range(threads.FIRST_PROBE_CALLS + len(threads._PROBE_ORDER) + 1):
        thread_ids(out.shape[0], out)
    choices = threads.describe()["choices"]
    if threads.get_num_threads() > 1:
        assert "thread_ids@4096+" in choices
        assert choices["thread_ids@4096+"].split()[0] in ("serial", "parallel")
    assert np.all(out[:, 1] >= 1)


def test_subprocesses_inherit_the_setting(restore_threads):
    code = "import recon_env.threads as t; print(t.get_num_threads(), t.describe()['policy'])"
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


def test_ray_workers_get_the_setting_from_runtime_env():
    """As documented: runtime_env={"env_vars": {"RECON_ENV_NUM_THREADS": "1"}}."""
    ray = pytest.importorskip("ray", reason="the rllib extra (ray[rllib]) is not installed")
    ray.init(
        num_cpus=1,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {threads.ENV_NUM_THREADS: "1", "PYTHONPATH": str(ROOT)}},
    )
    try:

        @ray.remote(num_cpus=1)
        def worker_threads():
            from recon_env import threads as t

            return t.get_num_threads(), os.environ.get("OMP_NUM_THREADS")

        n, _ = ray.get(worker_threads.remote())
        assert n == 1
    finally:
        ray.shutdown()


def test_results_are_bit_identical_for_every_thread_count_and_policy():
    digests = digests_by_setting()
    assert len(set(digests.values())) == 1, digests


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
