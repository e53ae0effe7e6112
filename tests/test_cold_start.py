"""Cold start: the compile clock, the simulate command's time split, benchmarks/cold_start.py."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numba
import pytest

from recon_env.cli import _timing
from recon_env.sim import kernels

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("cold_start", ROOT / "benchmarks/cold_start.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ---------------------------------------------------------------------- the compile clock
def _fresh_pair():
    """Two new functions (uncached: not of the package), the outer calling the inner."""

    @numba.njit
    def inner(x):
        return x * 2.0 + 1.0

    @numba.njit
    def outer(x):
        return inner(x) - 3.0

    return inner, outer


def test_compile_clock_times_each_function_apart_from_its_callees():
    _, outer = _fresh_pair()
    with kernels.compile_clock() as clock:
        assert outer(2.0) == 2.0
    names = {name.rsplit(".", 1)[-1] for name in clock.per_function}
    assert names == {"inner", "outer"}
    assert clock.count == 2
    assert all(sec > 0 for sec in clock.per_function.values())
    # the outer compilation holds the inner one: the total is the outermost, counted once
    assert clock.total_s == pytest.approx(sum(clock.per_function.values()), rel=1e-6)


@pytest.mark.slow
def test_compile_clock_counts_nothing_for_compiled_code_and_after_the_block():
    inner, outer = _fresh_pair()
    outer(1.0)  # compiled before the clock
    with kernels.compile_clock() as clock:
        outer(5.0)
    assert clock.total_s == 0.0 and clock.count == 0 and clock.per_function == {}
    with kernels.compile_clock() as clock:
        pass
    inner(1.5 + 0j)  # a new signature, compiled after the block: not seen
    assert clock.count == 0


def test_compile_clock_sees_a_new_signature_of_a_compiled_function():
    inner, _ = _fresh_pair()
    inner(1.0)
    with kernels.compile_clock() as clock:
        inner(3)  # int64: a second specialization
    assert clock.count == 1 and clock.total_s > 0


# ---------------------------------------------------------------------- the CLI's line
@pytest.mark.parametrize("compile_s", [0.0, 0.049])
def test_timing_without_compilation_is_the_simulation_alone(compile_s):
    assert _timing(2.5, compile_s, True) == "simulated in 2.50 s"


@pytest.mark.parametrize("cached, where", [(True, "cached for later runs"), (False, "not cached")])
def test_timing_reports_compilation_and_simulation_apart(cached, where):
    text = _timing(26.0, 19.04, cached)
    assert text.startswith("compiled the kernels in 19.0 s (" + where)
    assert text.endswith("simulated in 6.96 s")  # the simulation alone, not the 26 s


def _simulate(out: Path, cache: str) -> tuple[str, dict]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "recon_env", "simulate", "--steps", "5", "--seed", "0"]
    cmd += ["--no-progress", "--no-figures", "--out", str(out)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout.splitlines()[0], json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_simulate_on_a_fresh_cache_reports_compile_time_then_a_warm_run_does_not(tmp_path):
    """The reported case: a fresh cache printed one time for both; the second process on the
    same cache loads the kernels and reports the simulation alone."""
    cache = tempfile.mkdtemp(prefix="cold-cache-", dir=tmp_path)
    line, summary = _simulate(tmp_path / "a", cache)
    m = re.fullmatch(
        r"seed 0, 5 steps, compiled the kernels in ([0-9.]+) s \(cached for later runs\), "
        r"simulated in ([0-9.]+) s",
        line,
    )
    assert m, line
    assert summary["compile_time_s"] > 1.0  # a fresh cache compiles every kernel it uses
    assert summary["compile_time_s"] < summary["wall_time_s"]
    assert float(m[1]) == pytest.approx(summary["compile_time_s"], abs=0.06)
    line, summary = _simulate(tmp_path / "b", cache)
    assert re.fullmatch(r"seed 0, 5 steps, simulated in [0-9.]+ s", line), line
    assert summary["compile_time_s"] < 0.05


# ---------------------------------------------------------------------- the benchmark
def _run(total: float, load: float) -> dict:
    return {"times": {"import": 0.1}, "total_s": total, "load_before": load}


def test_median_run_takes_the_middle_run_and_keeps_all_totals():
    bench = _bench()
    out = bench.median_run([_run(9.0, 1.0), _run(3.0, 2.0), _run(5.0, 3.0)])
    assert out["total_s"] == 5.0 and out["load_before"] == 3.0
    assert out["runs_total_s"] == [9.0, 3.0, 5.0] and out["runs_load"] == [1.0, 2.0, 3.0]
    assert out["median_total_s"] == 5.0
    even = bench.median_run([_run(4.0, 0.0), _run(2.0, 0.0)])
    assert even["median_total_s"] == 3.0 and even["total_s"] == 2.0


def _report_run(total: float, compile_s: float) -> dict:
    return {
        "times": {"import": 0.3, "parallel_env": total - 0.3},
        "cpu_times": {"import": 0.3, "parallel_env": total - 0.3},
        "compile_s": {"parallel_env": compile_s},
        "compile_per_function": {"recon_env.sim.kernels.outputs.team_outputs_kernel": compile_s},
        "specializations": {"team_outputs_kernel.serial": 1},
        "wall_s": total + 0.2,
        "cpu_s": total,
        "load_before": 0.5,
        "total_s": total,
    }


def test_report_gives_the_split_per_function_and_the_ratio_to_the_base():
    bench = _bench()
    this, base = _report_run(4.0, 3.0), _report_run(8.0, 7.0)
    results = {
        "cpu_count": 2,
        "sequence": {**this, "met": True},
        "alone": {"parallel_env": this},
        "base": {"tree": "/x", "sequence": base, "alone": {"parallel_env": base}},
    }
    text = bench.format_report(results)
    assert "| recon_env.sim.kernels.outputs.team_outputs_kernel | 3.00 |" in text
    assert "this / base = 0.50" in text
    assert "import + first ParallelEnv step <= 5 s: 4.00 s, met" in text
    assert "base: sequence (cold)" in text and "3.00 compiling" in text


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--repeat", "0"], "--repeat must be at least 1"),
        (["--repeat", "-3"], "--repeat must be at least 1"),
        (["--repeat", "two"], "invalid int value"),
        (["--base", "/nonexistent/tree"], "not a checkout of recon-env"),
        (["--base", ""], "not a checkout of recon-env"),
        (["--only", "../simulate"], "invalid choice"),
    ],
)
def test_benchmark_refuses_bad_arguments_in_one_line(argv, message, tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks/cold_start.py"),
            *argv,
            "--json",
            str(tmp_path / "o"),
        ],
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()  # nothing written


def test_report_splits_each_run_per_function_in_wall_and_cpu_time_beside_the_base():
    bench = _bench()
    name = "recon_env.sim.kernels.outputs.team_outputs_kernel"
    this, base = _report_run(4.0, 3.0), _report_run(8.0, 7.0)
    this["compile_cpu_per_function"] = {name: 1.5}
    base["compile_cpu_per_function"] = {name: 3.5}
    results = {"cpu_count": 2, "alone": {"parallel_env": this}}
    results["base"] = {"tree": "/x", "alone": {"parallel_env": base}}
    text = bench.format_report(results)
    assert "Compilation of parallel_env alone, per function" in text  # not the sequence only
    assert f"| {name} | 3.00 | 1.50 | 7.00 | 3.50 |" in text
    assert "| all (the outermost compilations and the waits) | 3.00 | 1.50 | 7.00 | 3.50 |" in text
    alone = bench.format_report({"cpu_count": 2, "alone": {"parallel_env": this}})
    assert f"| {name} | 3.00 | 1.50 |\n" in alone  # no base: no base columns
    old = dict(this)
    del old["compile_cpu_per_function"]  # a baseline's child without the CPU clock
    assert f"| {name} | 3.00 | 0.00 |" in bench.format_report({"cpu_count": 2, "alone": {"x": old}})


def test_report_sets_each_run_with_the_compile_ahead_helper_beside_the_same_without():
    bench = _bench()
    off, on = _report_run(8.0, 7.0), _report_run(6.0, 5.0)
    on["helper_cpu_s"], on["cpu_s"] = 4.25, 10.0
    results = {"cpu_count": 2, "sequence": off, "alone": {"parallel_env": off}}
    results["ahead"] = {"tree": "/x", "sequence": on, "alone": {"parallel_env": on}}
    text = bench.format_report(results)
    assert "ahead: sequence (cold)" in text and "ahead: parallel_env alone (cold)" in text
    assert "  sequence: 6.00 s against 8.00 s (ahead / without = 0.75)" in text
    assert "  parallel_env: 6.00 s against 8.00 s (ahead / without = 0.75)" in text
    assert "CPU 10.00 s (the helper's included) against 8.00 s, helper CPU 4.25 s" in text
    on["helper_cpu_s"] = None  # the cache was usable but no kernel had to be compiled
    assert "no helper started" in bench.format_report(results)
    del results["ahead"]["alone"]  # a measurement without its pair is left out, not a 0
    text = bench.format_report(results)
    assert "  sequence: 6.00" in text and "  parallel_env:" not in text
    assert "Compiling ahead" not in bench.format_report({"cpu_count": 2, "sequence": off})


@pytest.mark.parametrize("ahead, value", [(True, "1"), (False, "0")])
def test_benchmark_children_set_the_compile_ahead_switch_whatever_the_callers(
    ahead, value, monkeypatch, tmp_path
):
    bench = _bench()
    seen = {}

    def fake_run(cmd, env, **kwargs):
        seen.update(env)
        line = json.dumps({"times": {"import": 0.1}, "cpu_times": {"import": 0.1}})
        return subprocess.CompletedProcess(cmd, 0, stdout=line + "\n", stderr="")

    monkeypatch.setenv("RECON_ENV_COMPILE_AHEAD", "yes")  # the caller's, even an invalid one
    monkeypatch.setattr(bench.subprocess, "run", fake_run)
    out = bench.run_child(["simulate"], str(tmp_path), ahead=ahead)
    assert seen["RECON_ENV_COMPILE_AHEAD"] == value
    assert seen["NUMBA_CACHE_DIR"] == str(tmp_path)
    assert out["total_s"] == pytest.approx(0.1)
