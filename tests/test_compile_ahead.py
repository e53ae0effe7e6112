"""Compiling ahead on a fresh cache: the helper process, the per-function compile locks."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from recon_env.sim import threads
from recon_env.sim.kernels import ahead
from recon_env.sim.kernels import compile as kc

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------- the variable
@pytest.mark.parametrize("raw, want", [("0", False), ("1", True), (" 1 ", True), (None, None)])
def test_setting_accepts_0_1_and_unset(monkeypatch, raw, want):
    if raw is None:
        monkeypatch.delenv(ahead.ENV, raising=False)
    else:
        monkeypatch.setenv(ahead.ENV, raw)
    assert ahead.env_setting() is want


@pytest.mark.parametrize("raw", ["", "yes", "true", "2", "1.0", "-1", "nan", "0x1", "1" * 5000])
def test_an_unusable_setting_names_the_variable(monkeypatch, raw):
    monkeypatch.setenv(ahead.ENV, raw)
    with pytest.raises(threads.EnvVarError, match=ahead.ENV) as info:
        ahead.env_setting()
    assert "\n" not in str(info.value) and len(str(info.value)) < 200


def test_helper_wanted_only_with_a_cache_once_and_never_from_a_helper(monkeypatch):
    monkeypatch.setattr(ahead, "_started", [])
    monkeypatch.delenv(ahead._HELPER, raising=False)
    cache = Path(tempfile.gettempdir())
    monkeypatch.delenv(ahead.ENV, raising=False)
    monkeypatch.setattr(threads, "usable_cpus", lambda: 8)
    assert not ahead.wanted(cache)  # opt-in: unset is off, whatever the CPUs
    monkeypatch.setattr(threads, "usable_cpus", lambda: 1)
    monkeypatch.setenv(ahead.ENV, "1")  # asked for: also on one core
    assert ahead.wanted(cache)
    monkeypatch.setenv(ahead.ENV, "0")
    monkeypatch.setattr(threads, "usable_cpus", lambda: 8)
    assert not ahead.wanted(cache)
    monkeypatch.setenv(ahead.ENV, "1")
    monkeypatch.setenv(ahead._HELPER, "1")  # the helper itself
    assert not ahead.wanted(cache)
    monkeypatch.delenv(ahead._HELPER)
    assert not ahead.wanted(None)  # no cache: the helper's work would be lost
    monkeypatch.setattr(ahead, "_started", [object()])  # once per process
    assert not ahead.wanted(cache) and ahead.start(cache) is None


# ---------------------------------------------------------------------- the locks
_HOLD = """
import sys, time
from pathlib import Path
from recon_env.sim.kernels import compile as kc
kc.CACHE_DIR = Path(sys.argv[1])
with kc._compile_lock(kc.graph_index):
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
"""


@pytest.mark.slow
def test_a_second_process_waits_for_the_first_ones_compilation(tmp_path, monkeypatch):
    env = dict(os.environ, PYTHONPATH=str(ROOT), RECON_ENV_COMPILE_AHEAD="0")
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(tmp_path), "1.5"],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        monkeypatch.setattr(kc, "CACHE_DIR", tmp_path)
        t0 = time.monotonic()
        with kc._compile_lock(kc.graph_index):
            waited = time.monotonic() - t0
        assert waited > 0.5  # it waited for the holder
    finally:
        holder.wait(timeout=60)
    locks = list(tmp_path.glob("*.lock"))
    line = kc.graph_index.py_func.__code__.co_firstlineno
    assert [p.name for p in locks] == [f"recon_env.sim.kernels.compile.graph_index-{line}.lock"]
    assert stat.S_IMODE(locks[0].stat().st_mode) == 0o600
    assert locks[0].read_bytes() == b""  # nothing written, nothing read


def test_a_link_in_place_of_a_lock_is_not_followed(tmp_path, monkeypatch):
    monkeypatch.setattr(kc, "CACHE_DIR", tmp_path)
    target = tmp_path / "elsewhere"
    line = kc.graph_index.py_func.__code__.co_firstlineno
    name = f"recon_env.sim.kernels.compile.graph_index-{line}"
    (tmp_path / f"{name}.lock").symlink_to(target)
    with kc._compile_lock(kc.graph_index):  # compiles unlocked: same code, no wait
        pass
    assert not target.exists()


@pytest.mark.slow
def test_a_wait_ends_after_the_limit(tmp_path, monkeypatch):
    env = dict(os.environ, PYTHONPATH=str(ROOT), RECON_ENV_COMPILE_AHEAD="0")
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(tmp_path), "30"], env=env, stdout=subprocess.PIPE
    )
    try:
        assert holder.stdout.readline().strip() == b"held"
        monkeypatch.setattr(kc, "CACHE_DIR", tmp_path)
        monkeypatch.setattr(kc, "LOCK_WAIT_S", 0.3)
        t0 = time.monotonic()
        with kc._compile_lock(kc.graph_index):
            assert 0.25 < time.monotonic() - t0 < 10
    finally:
        holder.kill()
        holder.wait(timeout=60)


# ---------------------------------------------------------------------- end to end
_STEP = """
import json, sys
import numpy as np
import recon_env
from recon_env.sim import kernels
with kernels.compile_clock() as clock:
    env = recon_env.ReconParallelEnv()
    obs, _ = env.reset(seed=3)
    obs, rew, *_ = env.step({a: env.action_space(a).sample() * 0 + 0.1 for a in env.agents})
np.savez(sys.argv[1], **{a: o for a, o in obs.items()}, **{"r_" + a: r for a, r in rew.items()})
print(json.dumps(sorted(clock.per_function)))
"""


def _fresh_step(tmp_path: Path, name: str, setting: str) -> tuple[list[str], dict]:
    cache = tempfile.mkdtemp(prefix="ahead-", dir=tmp_path)
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=cache)
    env[ahead.ENV] = setting
    out = tmp_path / f"{name}.npz"
    proc = subprocess.run(
        [sys.executable, "-c", _STEP, str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    with np.load(out) as data:
        arrays = {k: data[k] for k in data.files}
    return json.loads(proc.stdout.splitlines()[-1]), arrays


@pytest.mark.slow
def test_the_step_compiled_ahead_gives_the_same_bits_and_is_not_compiled_twice(tmp_path):
    """With the helper, the first ParallelEnv step finds the step's kernel compiled by the
    helper (this process compiles the others meanwhile); its results are bit for bit those
    of a process that compiled everything itself."""
    own, want = _fresh_step(tmp_path, "alone", "0")
    helped, got = _fresh_step(tmp_path, "helped", "1")
    assert "recon_env.sim.kernels.step.advance_kernel" in own
    assert "recon_env.sim.kernels.step.advance_kernel" not in helped
    assert "recon_env.sim.kernels.outputs.team_outputs_kernel" in helped
    assert want.keys() == got.keys() and len(want) > 2
    for key, value in want.items():
        assert value.tobytes() == got[key].tobytes(), key


_THREADS = """
import threading
import numpy as np
from recon_env.sim import kernels as kn
theta = np.linspace(-9.0, 9.0, 7).astype(np.float32)
out = np.empty_like(theta)
errors = []
def callee():
    try:
        kn.wrap_angle1(np.float32(7.0))  # a new signature of the callee
    except Exception as exc:
        errors.append(exc)
def caller():
    try:
        kn.wrap_map(theta.size, out, theta)  # compiles the callee's float32 version inside
    except Exception as exc:
        errors.append(exc)
threads = [threading.Thread(target=f) for f in (caller, callee, caller, callee)]
for t in threads:
    t.start()
for t in threads:
    t.join()
assert not errors, errors
print(out.tolist())
"""


@pytest.mark.slow
def test_threads_compiling_a_caller_and_its_callee_at_once_do_not_wait_for_each_other(tmp_path):
    """numba's compiler lock is taken before a function's file lock, so a thread compiling
    a caller never waits for a callee's file lock that another thread holds."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=str(tmp_path))
    env[ahead.ENV] = "0"
    proc = subprocess.run(
        [sys.executable, "-c", _THREADS],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,  # far below the lock's own limit: a deadlock would fail here
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    theta = np.linspace(-9.0, 9.0, 7).astype(np.float32)
    got = np.array(json.loads(proc.stdout.splitlines()[-1]))
    assert np.all(np.abs(got) <= np.pi + 1e-6) and np.allclose(
        np.cos(got), np.cos(theta), atol=1e-5
    )


@pytest.mark.parametrize("call", ["kn.wrap_map(3, out, theta)", "kn.wrap_angle1(7.0)"])
@pytest.mark.slow
def test_a_compile_result_numba_will_not_cache_warns_instead_of_failing(tmp_path, call):
    """Unoptimized code (NUMBA_OPT=0) refers to dynamic globals, which numba refuses to
    cache: its warning names the function's file, which the package's locator now has."""
    code = (
        "import numpy as np\nfrom recon_env.sim import kernels as kn\n"
        "theta = np.array([7.0, -7.0, 0.5]); out = np.empty(3)\n"
        f"{call}\nprint('ok')\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=str(tmp_path), NUMBA_OPT="0")
    env[ahead.ENV] = "0"
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "ok" and "AttributeError" not in proc.stderr
