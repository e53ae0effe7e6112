"""The recon-env environment variables (RECON_ENV_MEMORY_LIMIT, RECON_ENV_NUM_THREADS,
RECON_ENV_THREAD_POLICY): a value that cannot be used is refused with an EnvVarError (a
ValueError naming the variable, its value and what is accepted) when a ReconCore is built,
never ignored, never an OverflowError; importing still works."""

import os
import subprocess
import sys
from pathlib import Path

import numba
import pytest

from recon_env.sim import memory, threads
from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ReconConfig.paper()

BAD_MEMORY = [
    "inf", "1e400", "-inf", "Infinity", "nan", "0.5", "1e-9", "-1", "-1e9", "-0.5", "",
    " ", "abc", "8GB", "0x10", "1e", "true",
]  # fmt: skip
BAD_THREADS = ["0", "-1", "1.5", "one", "", " ", "+2", "1e3", "2,2", "0x2", "\u0662", "9" * 5000]
BAD_POLICY = ["adaptiv", "fast", "", " ", "fixed,adaptive", "none", "0"]


@pytest.fixture
def clean_threads(monkeypatch):
    """The thread variables unset, the state reloaded from them, and again afterwards."""
    for var in (threads.ENV_NUM_THREADS, threads.ENV_POLICY):
        monkeypatch.delenv(var, raising=False)
    saved = threads._STATE.policy_set
    threads._STATE.policy_set = None
    yield monkeypatch
    monkeypatch.undo()
    threads._STATE.policy_set = saved
    threads._STATE.load()
    for d in threads._DISPATCHERS:
        d.reset()


# ---------------------------------------------------------------- RECON_ENV_MEMORY_LIMIT
@pytest.mark.parametrize("value", BAD_MEMORY)
def test_a_memory_limit_that_cannot_be_used_is_refused(monkeypatch, value):
    monkeypatch.setenv(memory.MEMORY_LIMIT_ENV, value)
    with pytest.raises(threads.EnvVarError, match="RECON_ENV_MEMORY_LIMIT") as err:
        memory.memory_limit()
    message = str(err.value)
    assert repr(value) in message and "0 to disable" in message and "\n" not in message
    with pytest.raises(ValueError, match="RECON_ENV_MEMORY_LIMIT"):
        ReconCore(CONFIG, 1)


@pytest.mark.parametrize(
    "value, limit",
    [("0", None), ("0.0", None), ("-0", None), ("1", 1), (" 8e9 ", 8 * 10**9),
     ("17179869184", 2**34), ("1.5e3", 1500), ("1000.7", 1000), ("1e30", int(1e30))],
)  # fmt: skip
def test_memory_limits_that_are_accepted(monkeypatch, value, limit):
    monkeypatch.setenv(memory.MEMORY_LIMIT_ENV, value)
    assert memory.memory_limit() == limit
    assert memory.available_memory() == (limit, memory.MEMORY_LIMIT_ENV)
    if limit is None or limit > 10**9:
        ReconCore(CONFIG, 1)  # the check disabled, or enough
    else:
        with pytest.raises(MemoryError, match="RECON_ENV_MEMORY_LIMIT"):
            ReconCore(CONFIG, 1)


# ---------------------------------------------------------------- the thread variables
@pytest.mark.parametrize("value", BAD_THREADS)
def test_a_thread_count_that_cannot_be_used_is_refused(clean_threads, value):
    clean_threads.setenv(threads.ENV_NUM_THREADS, value)
    threads._STATE.load()
    with pytest.raises(threads.EnvVarError, match="RECON_ENV_NUM_THREADS") as err:
        threads.check_environment()
    assert "whole number of threads >= 1" in str(err.value) and "\n" not in str(err.value)
    assert len(str(err.value)) < 200  # a long value is shortened
    for call in (threads.get_num_threads, threads.describe, lambda: ReconCore(CONFIG, 1)):
        with pytest.raises(threads.EnvVarError, match="RECON_ENV_NUM_THREADS"):
            call()
    # a batched kernel call refuses it too, serial-sized or not
    d = threads.Dispatch("refusing")
    for batch in (1, threads.PARALLEL_MIN_BATCH, 4096):
        with pytest.raises(threads.EnvVarError):
            d(lambda: "serial", lambda: "parallel", batch, ())
    # set_num_threads replaces the variable: the process can go on
    threads.set_num_threads(1)
    assert threads.get_num_threads() == 1
    threads.check_environment()


@pytest.mark.parametrize("value", BAD_POLICY)
def test_a_thread_policy_that_cannot_be_used_is_refused(clean_threads, value):
    clean_threads.setenv(threads.ENV_POLICY, value)
    threads._STATE.load()
    with pytest.raises(threads.EnvVarError, match="RECON_ENV_THREAD_POLICY") as err:
        ReconCore(CONFIG, 1)
    assert "adaptive" in str(err.value) and "fixed" in str(err.value)
    threads.set_policy("adaptive")  # replaces the variable
    threads.check_environment()
    assert threads.describe()["policy"] == "adaptive"


@pytest.mark.parametrize(
    "env, policy, n",
    [({}, "adaptive", None), ({"RECON_ENV_NUM_THREADS": " 1 "}, "adaptive", 1),
     ({"RECON_ENV_NUM_THREADS": "999999"}, "adaptive", "pool"),
     ({"RECON_ENV_THREAD_POLICY": " FIXED "}, "fixed", "pool"),
     ({"RECON_ENV_THREAD_POLICY": "fixed", "RECON_ENV_NUM_THREADS": "1"}, "fixed", 1),
     ({"RECON_ENV_THREAD_POLICY": "Adaptive"}, "adaptive", None)],
)  # fmt: skip
def test_thread_settings_that_are_accepted(clean_threads, env, policy, n):
    for k, v in env.items():
        clean_threads.setenv(k, v)
    threads._STATE.load()
    threads.check_environment()
    info = threads.describe()
    assert info["policy"] == policy
    pool = numba.config.NUMBA_NUM_THREADS
    expected = {None: threads.default_num_threads(), "pool": pool}.get(n, n)
    assert threads.get_num_threads() == expected


def test_omp_num_threads_is_openmps_and_only_read(clean_threads):
    """OMP_NUM_THREADS (set by Ray) bounds the default; its list form uses the first level;
    a value OpenMP itself would reject is not recon-env's to refuse."""
    clean_threads.setenv("OMP_NUM_THREADS", "1,4")
    assert threads.default_num_threads() == 1
    clean_threads.setenv("OMP_NUM_THREADS", "junk")
    assert threads.default_num_threads() == min(
        threads.usable_cpus(), numba.config.NUMBA_NUM_THREADS
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "var, value",
    [("RECON_ENV_MEMORY_LIMIT", "inf"), ("RECON_ENV_MEMORY_LIMIT", "-1"),
     ("RECON_ENV_NUM_THREADS", "one"), ("RECON_ENV_NUM_THREADS", "0"),
     ("RECON_ENV_THREAD_POLICY", "adaptiv")],
)  # fmt: skip
def test_a_process_with_a_bad_variable_imports_and_refuses_to_build(var, value):
    """Importing never fails (the CLIs must be able to start and report the error on one
    line); building a core raises the EnvVarError, at B = 1 as at B = 64."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RECON_ENV_")}
    env.update({var: value, "PYTHONPATH": str(ROOT)})
    code = (
        "import recon_env\n"
        "from recon_env.sim.threads import EnvVarError\n"
        "for b in (1, 64):\n"
        "    try:\n"
        "        recon_env.ReconCore(recon_env.ReconConfig.paper(), b)\n"
        "    except EnvVarError as exc:\n"
        "        assert isinstance(exc, ValueError)\n"
        "        print(exc)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.splitlines()
    assert len(lines) == 2 and all(
        line.startswith(f"environment variable {var}=") for line in lines
    )
    assert repr(value) in lines[0]


@pytest.mark.parametrize(
    ("var", "value", "argv"),
    [("RECON_ENV_NUM_THREADS", "0", ["-m", "recon_env", "simulate", "--preset", "paper"]),
     ("RECON_ENV_THREAD_POLICY", "adaptiv", ["-m", "recon_env", "simulate", "--preset", "paper"]),
     ("RECON_ENV_MEMORY_LIMIT", "-inf",
      ["-m", "recon_env", "benchmark", "--policies", "analytic", "--scenarios", "paper"]),
     ("RECON_ENV_NUM_THREADS", "1.5",
      ["-m", "recon_env", "benchmark", "--policies", "analytic", "--scenarios", "paper"]),
     ("RECON_ENV_MEMORY_LIMIT", "1e400",
      ["-m", "training.marl", "--config", "training/configs/uav_mappo_fast.json"])],
)  # fmt: skip
@pytest.mark.slow
def test_the_clis_report_a_bad_variable_on_one_line_and_exit_2(tmp_path, var, value, argv):
    """Every command line refuses the variable before it writes anything: one line on stderr
    naming it, exit status 2, and no output folder."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RECON_ENV_")}
    env.update({var: value, "PYTHONPATH": str(ROOT)})
    out_dir = tmp_path / "out"
    out = subprocess.run(
        [sys.executable, *argv, "--out", str(out_dir)],
        env=env, cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr[-3000:]
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and var in lines[0] and repr(value) in lines[0], out.stderr
    assert "Traceback" not in out.stderr
    assert not out_dir.exists()
