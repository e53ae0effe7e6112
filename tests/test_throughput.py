"""benchmarks/throughput.py runs in --quick mode and writes a consistent report (not its speed)."""

import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "throughput.py"
REQUIRED = (
    "parallel_env_steps_per_s",
    "batched_env_steps_per_s_4096",
    "vec_env_steps_per_s",
    "mpe2_steps_per_s",
)


def _load():
    spec = importlib.util.spec_from_file_location("recon_throughput", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look the module up while the class is made
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[spec.name]
    return module


def _positive(x):
    return isinstance(x, float | int) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One --quick run with a memory limit small enough that some scaling cells are skipped."""
    out = tmp_path_factory.mktemp("throughput") / "results.json"
    returned = _load().main(["--quick", "--json", str(out), "--memory-limit-gib", "0.02"])
    return returned, json.loads(out.read_text())


@pytest.mark.slow
def test_json_has_the_required_keys_and_machine(quick):
    returned, data = quick
    for key in REQUIRED:
        assert key in data
    assert data["mode"] == "quick"
    mach = data["machine"]
    assert {"processor", "cpu_model", "cpu_count", "python", "numpy"} <= set(mach)
    assert mach["cpu_count"] >= 1
    assert data["settings"]["repeats"] == 1
    assert json.loads(json.dumps(returned)) == data  # main returns what it wrote


@pytest.mark.slow
def test_measured_numbers_are_positive_and_ratios_consistent(quick):
    _, data = quick
    assert _positive(data["parallel_env_steps_per_s"])
    assert _positive(data["batched_env_steps_per_s_1"])
    assert _positive(data["batched_env_steps_per_s_256"])
    assert data["batched_env_steps_per_s_4096"] is None  # --quick stops at B = 256
    assert _positive(data["vec_env_steps_per_s"])
    assert data["vec_env_n_envs"] == 256
    assert data["vec_env_steps_per_s"] == data["vec_env_steps_per_s_256"]
    mpe2 = data["mpe2_steps_per_s"]
    rows = data["throughput"]
    assert len(rows) == (1 if mpe2 is not None else 0) + 1 + 2 + 2
    for r in rows:
        for key in ("env_steps_per_s", "agent_steps_per_s", "us_per_env_step", "peak_mib"):
            assert _positive(r[key]), (r["name"], key)
        assert r["env_steps_per_s"] * r["us_per_env_step"] == pytest.approx(1e6)
        assert r["agent_steps_per_s"] == pytest.approx(11 * r["env_steps_per_s"])
        assert r["mib_per_env"] == pytest.approx(r["peak_mib"] / r["n_envs"])
        if mpe2 is None:
            assert r["vs_mpe2"] is None
        else:
            assert r["vs_mpe2"] == pytest.approx(r["env_steps_per_s"] / mpe2)
    if mpe2 is not None:
        assert _positive(mpe2)
        ratio = data["parallel_env_steps_per_s"] / mpe2
        assert data["parallel_env_vs_mpe2"] == pytest.approx(ratio)
    for b in ("1", "256"):
        cost = data["batched_env_steps_per_s_" + b] / data["vec_env_steps_per_s_" + b]
        assert data["vec_env_cost_vs_batched"][b] == pytest.approx(cost)
    assert _positive(data["peak_rss_mib"])


@pytest.mark.slow
def test_targets_are_evaluated_from_the_numbers(quick):
    _, data = quick
    t = data["targets"]
    assert set(t) == {
        "parallel_env_vs_mpe2",
        "batched_env_steps_per_s_4096",
        "vec_env_cost_vs_batched",
        "scaling_n200_deg6_vs_n7",
    }
    vec = t["vec_env_cost_vs_batched"]
    assert vec["value"] == pytest.approx(data["vec_env_cost_vs_batched"]["256"])
    assert vec["met"] is (vec["value"] <= 1.5)
    par = t["parallel_env_vs_mpe2"]
    if data["mpe2_steps_per_s"] is None:
        assert par["value"] is None and par["met"] is None
    else:
        assert par["met"] is (par["value"] >= 50)
    # not measured in --quick: B = 4096 and N = 200
    assert t["batched_env_steps_per_s_4096"]["met"] is None
    assert t["scaling_n200_deg6_vs_n7"]["met"] is None


@pytest.mark.slow
def test_scaling_cells_measured_or_marked_skipped(quick):
    _, data = quick
    cells = data["scaling"]
    assert {(c["n_ugv"], c["graph"], c["n_envs"]) for c in cells} == {
        (n, g, b) for n in (7, 50) for g in ("complete", "degree6") for b in (1, 256)
    }
    limit = 0.02 * 2**30
    for c in cells:
        assert c["degree"] == (c["n_ugv"] - 1 if c["graph"] == "complete" else 6)
        if c["estimated_table_bytes"] > limit:
            assert c["status"] == "skipped (memory)"
            assert "env_steps_per_s" not in c
        else:
            assert c["status"] == "ok"
            for key in ("env_steps_per_s", "us_per_env_step", "us_per_ugv_step", "mib_per_env"):
                assert _positive(c[key]), (c, key)
            assert c["us_per_ugv_step"] == pytest.approx(c["us_per_env_step"] / c["n_ugv"])
            assert c["env_steps_per_s"] * c["us_per_env_step"] == pytest.approx(1e6)
    skipped = {(c["n_ugv"], c["graph"], c["n_envs"]) for c in cells if c["status"] != "ok"}
    # slot tables: 256 * 50 * (49 + 1) * 56 * 3 bytes = 107 MB > 21 MB on the complete graph,
    # 256 * 50 * (6 + 1) * 56 * 3 bytes = 15 MB on the degree-6 one
    assert skipped == {(50, "complete", 256)}
    ok = {(c["n_ugv"], c["graph"], c["n_envs"]): c for c in cells if c["status"] == "ok"}
    ratios = data["scaling_deg6_cost_per_ugv_step_vs_n7"]
    assert set(ratios) == {"50"} and set(ratios["50"]) == {"1", "256"}
    for b in (1, 256):
        expected = (
            ok[(50, "degree6", b)]["us_per_ugv_step"] / ok[(7, "degree6", b)]["us_per_ugv_step"]
        )
        assert ratios["50"][str(b)] == pytest.approx(expected)


@pytest.mark.slow
def test_report_is_printed(quick):
    module = _load()
    _, data = quick
    text = module.format_report(data)
    assert "| measurement |" in text and "| N | graph |" in text
    assert "skipped (memory)" in text
    if data["mpe2_steps_per_s"] is None:
        assert "MPE2 is not importable" in text


@pytest.mark.slow
def test_missing_mpe2_is_a_note_not_a_failure(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "mpe2", None)  # import mpe2 raises ImportError
    out = tmp_path / "r.json"
    _load().main(["--quick", "--no-scaling", "--json", str(out)])
    data = json.loads(out.read_text())
    assert data["mpe2_steps_per_s"] is None
    assert data["parallel_env_vs_mpe2"] is None
    assert all(r["vs_mpe2"] is None for r in data["throughput"])
    assert any("MPE2 is not importable" in n for n in data["notes"])
    assert data["targets"]["parallel_env_vs_mpe2"]["met"] is None
    assert _positive(data["parallel_env_steps_per_s"])


def test_profile_script_reports_every_part():
    """benchmarks/profile_steps.py with tiny budgets: every part is reported (not its speed)."""
    spec = importlib.util.spec_from_file_location(
        "profile_steps", Path(__file__).parents[1] / "benchmarks" / "profile_steps.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    batched = module.profile_batched(4, 2)
    assert {"advance_kernel", "team_outputs_kernel"} <= set(batched)  # the autopilots: fused
    assert batched["total"] > 0 and np.isfinite(list(batched.values())).all()
    pe = module.profile_parallel_env(5, 1)
    assert {"actions (dict -> arrays)", "infos (metrics, 11 dicts)"} <= set(pe)
    assert pe["total env.step"] > 0
    vec = module.profile_vec_env(2, 2, 1)
    assert vec["VecEnv / closed loop"] > 0 and vec["infos (one dict per slot)"] > 0
    recipe = module.profile_recipe(2, 2, 1)
    assert recipe["recipe fused / plain"] > 0 and recipe["recipe hook path / plain"] > 0


@pytest.mark.slow
def test_contention_cells_run_as_concurrent_processes():
    """--contention's machinery with tiny budgets (not its speed): every cell measured, two
    workers per concurrent cell, the ratios from the numbers, the table printed."""
    module = _load()
    out = module.run_contention(0.2, 0.05, lambda msg: None, fixed=False, batches=(32,), ppo=False)
    row = out["batched"]["32"]
    for key, n in (("alone_default", 1), ("alone_1_thread", 1), ("two_default", 2)):
        rates = row[key]["env_steps_per_s"]
        assert len(rates) == n and all(_positive(r) for r in rates), key
        for w in row[key]["workers"]:
            assert w["policy"] == "adaptive" and w["num_threads"] >= 1
    assert {w["num_threads"] for w in row["alone_1_thread"]["workers"]} == {1}
    one = row["alone_1_thread"]["env_steps_per_s"][0]
    assert row["two_default_vs_alone_1_thread"] == pytest.approx(
        min(row["two_default"]["env_steps_per_s"]) / one
    )
    text = module.format_contention(out)
    assert "| 32 |" in text and "each of two at once, default" in text


def test_cold_start_child_reports_times_and_kernels():
    """benchmarks/cold_start.py's child, in this process (warm): per-step times, kernels."""
    spec = importlib.util.spec_from_file_location(
        "cold_start", Path(__file__).parents[1] / "benchmarks" / "cold_start.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    res = module._child(["simulate", "parallel_env"])
    assert set(res["times"]) == {"import", "simulate", "parallel_env"}
    assert all(_positive(t) for t in res["times"].values())
    assert set(res["cpu_times"]) == set(res["times"])
    assert res["specializations"].get("advance_kernel.serial", 0) >= 1
    r = {
        **res,
        "wall_s": 1.0,
        "cpu_s": 1.0,
        "load_before": 0.5,
        "total_s": sum(res["times"].values()),
    }
    text = module.format_report({"cpu_count": 2, "sequence": {**r, "met": True}, "alone": {}})
    assert "sequence (cold)" in text and "Target" in text
