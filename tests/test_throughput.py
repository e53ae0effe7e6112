"""benchmarks/throughput.py runs in --quick mode and writes a consistent report (not its speed)."""

import importlib.util
import json
import math
import re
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


def _bench_module(name):
    """A sibling module of benchmarks/throughput.py (imported as the script imports it)."""
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(SCRIPT.parent))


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
    out = module.run_contention(
        0.2, 0.05, lambda msg: None, fixed=False, batches=(32,), ppo=False, rounds=2
    )
    row = out["batched"]["32"]
    for key, n in (("alone_default", 1), ("alone_1_thread", 1), ("two_default", 2)):
        rates = row[key]["env_steps_per_s"]
        assert len(rates) == n and all(_positive(r) for r in rates), key
        for w in row[key]["workers"]:
            assert w["policy"] == "adaptive" and w["num_threads"] >= 1
        assert len(row[key]["rounds"]) == 2 and len(row[key]["workers"]) == 2 * n
        lo, hi = row[key]["spread"]
        assert lo <= min(rates) <= max(rates) <= hi
    assert {w["num_threads"] for w in row["alone_1_thread"]["workers"]} == {1}
    # the default cells' pool started with the policy's short spin, not under "fixed"
    for w in row["alone_default"]["workers"] + row["two_default"]["workers"]:
        assert w["wait_settings"] == {"GOMP_SPINCOUNT": "100000", "KMP_BLOCKTIME": "1"}
    # each ratio is the median of its rounds' ratios, the slowest process of a cell counted
    per_round = [
        min(a) / b[0]
        for a, b in zip(row["two_default"]["rounds"], row["alone_1_thread"]["rounds"], strict=True)
    ]
    assert row["two_default_vs_alone_1_thread_rounds"] == pytest.approx(per_round)
    assert row["two_default_vs_alone_1_thread"] == pytest.approx(np.median(per_round))
    targets = {(t["key"], t["batch"]): t for t in out["targets"]}
    two = targets[("two_default_vs_alone_1_thread", 32)]
    assert two["met"] is (two["value"] >= 0.8)
    assert targets[("alone_default_vs_fixed", 32)]["met"] is None  # fixed cells not run
    text = module.format_contention(out)
    assert "| 32 |" in text and "each of two at once, default" in text
    verdict = "PASS" if two["met"] else "FAIL"
    assert f"- {verdict} B=32: each of two at once >= 0.8x alone, 1 thread" in text
    assert "- n/a  B=32: alone, default >= 0.95x the fixed parallel build" in text
    overall = "INCOMPLETE" if two["met"] else "FAIL"
    assert text.splitlines()[-1].startswith(f"Thread policy overall: {overall} ")
    with pytest.raises(ValueError, match="rounds"):
        module.run_contention(0.2, 0.05, lambda msg: None, rounds=0)


def test_contention_verdicts():
    module = _bench_module("_contention")

    def t(value, batch=256, key="alone_default_vs_fixed"):
        rounds, met = (None, None) if value is None else ([value], value >= 0.95)
        return {"batch": batch, "key": key, "target": "x", "threshold": 0.95, "value": value,
                "rounds": rounds, "met": met}  # fmt: skip

    def overall(targets):
        return module.format_targets(targets)[-1].split()[3]

    assert overall([t(1.0), t(0.96, 4096)]) == "PASS"
    assert overall([t(1.0), t(0.94, 4096)]) == "FAIL"
    assert overall([t(0.5), t(None)]) == "FAIL"
    assert overall([t(1.0), t(None)]) == "INCOMPLETE"
    assert overall([]) == "INCOMPLETE"
    lines = module.format_targets([t(0.94, 4096)])
    assert lines[1] == "- FAIL B=4096: x: 0.940x [0.940 - 0.940]"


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


# ---------------------------------------------------------------- cost over team size
def _scaling_module():
    return _bench_module("_scaling")


@pytest.mark.slow
def test_team_sizes_radii_and_configs_are_valid():
    from recon_env.sim.config import PAPER_D

    sc = _scaling_module()
    assert [sc.team_uavs(n) for n in (7, 16, 32, 64)] == [4, 9, 18, 37]
    assert sc.team_uavs(1) == 1
    assert sc.team_radii(4) == PAPER_D and sc.team_radii(2) == PAPER_D[:2]
    r = np.asarray(sc.team_radii(37))
    assert len(r) == 37 and np.all(np.diff(r) > 0.24) and np.all(np.diff(r) < 0.25)
    for n in (7, 16, 32, 64):
        for graph in sc.TEAM_GRAPHS:
            cfg = sc.team_config(n, graph)  # validated when built
            assert (cfg.n_ugv, cfg.n_uav, cfg.graph) == (n, sc.team_uavs(n), graph)
            assert len(cfg.d) == cfg.n_uav


def test_loglog_slope():
    sc = _scaling_module()
    xs = [7, 16, 32, 64]
    assert sc.loglog_slope(xs, [3.0 * x**-2 for x in xs]) == pytest.approx(-2.0)
    assert sc.loglog_slope(xs, [5.0] * 4) == pytest.approx(0.0, abs=1e-12)
    assert sc.loglog_slope([7], [1.0]) is None
    assert sc.loglog_slope([7, 7], [1.0, 2.0]) is None


@pytest.mark.slow
def test_team_scaling_cells_memory_and_fit(quick):
    from recon_env.sim.memory import estimate_memory

    sc = _scaling_module()
    _, data = quick
    cells = data["team_scaling"]
    apis = {("parallel_env", 1), ("batched", 64)}
    assert {(c["n_ugv"], c["graph"], c["api"], c["n_envs"]) for c in cells} == {
        (n, g, a, b) for n in (7, 16) for g in ("complete", "knearest") for a, b in apis
    }
    for c in cells:
        assert c["status"] == "ok"
        assert c["n_uav"] == sc.team_uavs(c["n_ugv"]) and c["agents"] == c["n_ugv"] + c["n_uav"]
        cfg = sc.team_config(c["n_ugv"], c["graph"])
        assert c["estimated_bytes"] == estimate_memory(cfg, c["n_envs"])
        for key in ("env_steps_per_s", "us_per_agent_step", "traced_peak_mib"):
            assert _positive(c[key]), (c, key)
        assert c["rss_growth_mib"] is None or c["rss_growth_mib"] >= 0
        assert c["agent_steps_per_s"] == pytest.approx(c["agents"] * c["env_steps_per_s"])
        lo, hi = c["spread_env_steps_per_s"]
        assert lo <= c["env_steps_per_s"] * (1 + 1e-9) and c["env_steps_per_s"] <= hi * (1 + 1e-9)
    fit = data["team_scaling_fit"]
    assert set(fit) == {"complete", "knearest"}
    for graph, per in fit.items():
        assert set(per) == {"parallel_env", "batched_64"}
        for name, v in per.items():
            api, b = ("parallel_env", 1) if name == "parallel_env" else ("batched", 64)
            ok = [c for c in cells if (c["graph"], c["api"], c["n_envs"]) == (graph, api, b)]
            expected = sc.loglog_slope([c["n_ugv"] for c in ok], [c["env_steps_per_s"] for c in ok])
            assert v["env_steps_per_s_vs_n_slope"] == pytest.approx(expected)
    text = _load().format_report(data)
    assert "Cost over team size" in text and "log-log slope" in text


def test_team_cells_above_the_memory_limit_are_skipped(monkeypatch):
    """A team cell whose estimate exceeds the limit is marked, not built."""
    sc = _scaling_module()
    from _measure import QUICK, Settings  # on sys.path: imported by _scaling

    s = Settings(**{**QUICK.__dict__, "team_n": (7,), "memory_limit_gib": 1e-9})
    res: dict = {}
    monkeypatch.setattr(sc, "measure", lambda *a, **k: pytest.fail("measured a skipped cell"))
    sc.run_team_scaling(s, res, lambda msg: None)
    assert res["team_scaling"] and all(
        c["status"] == "skipped (memory)" for c in res["team_scaling"]
    )
    assert all(v["env_steps_per_s_vs_n_slope"] is None for g in res["team_scaling_fit"].values()
               for v in g.values())  # fmt: skip


# ---------------------------------------------------------------- tables by script
ROOT = SCRIPT.parents[1]
TABLES = ROOT / "benchmarks" / "make_tables.py"
DOCS = (Path("README.md"), Path("docs") / "performance.md", Path("docs") / "ray.md")


def _tables():
    spec = importlib.util.spec_from_file_location("make_tables", TABLES)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_committed_tables_are_what_the_script_makes_of_the_committed_json(capsys):
    """No hand-copied figures: README.md and docs/performance.md hold, between their markers,
    exactly what benchmarks/make_tables.py writes from benchmarks/results/*.json."""
    assert _tables().main(["--check"]) == 0, capsys.readouterr().out
    for doc in DOCS:
        assert "<!-- begin: " in (ROOT / doc).read_text()


@pytest.fixture
def tree(tmp_path):
    """A copy of the two documents and the committed JSON under tmp_path."""
    for rel in (*DOCS, Path("benchmarks/results/throughput.json"),
                Path("benchmarks/results/contention.json"),
                Path("benchmarks/results/team_scaling.json"),
                Path("benchmarks/results/ray_marl_scaling.json"),
                Path("benchmarks/results/training_throughput.json")):  # fmt: skip
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes((ROOT / rel).read_bytes())
    return tmp_path


def _texts(root):
    return {doc: (root / doc).read_text() for doc in DOCS}


def test_a_hand_edit_inside_a_block_is_found_and_rewritten_alone(tree, capsys):
    mt = _tables()
    before = _texts(tree)
    perf = tree / DOCS[1]
    marker = "<!-- end: team-scaling -->"
    perf.write_text(perf.read_text().replace(marker, "| 64 | hand-copied |\n" + marker))
    assert mt.main(["--root", str(tree), "--check"]) == 1
    assert "docs/performance.md differs" in capsys.readouterr().out
    assert "hand-copied" in perf.read_text()  # --check writes nothing
    assert mt.main(["--root", str(tree)]) == 0
    assert _texts(tree) == before
    assert mt.main(["--root", str(tree), "--check"]) == 0


def test_the_blocks_state_the_machine_and_only_they_change(tree):
    mt = _tables()
    for name in ("throughput.json", "team_scaling.json"):  # the team table has its own run
        data = json.loads((tree / "benchmarks/results" / name).read_text())
        data["machine"]["cpu_model"] = "Test CPU 9000"
        data["machine"]["date_utc"] = "2031-01-02 03:04"
        (tree / "benchmarks/results" / name).write_text(json.dumps(data))
    before = _texts(tree)
    assert mt.main(["--root", str(tree)]) == 0
    after = _texts(tree)
    for doc in DOCS:
        outside = [re.sub(r"<!-- begin: ([\w-]+).*?<!-- end: \1 -->", "", t, flags=re.S)
                   for t in (before[doc], after[doc])]  # fmt: skip
        assert outside[0] == outside[1]
    perf = after[DOCS[1]]
    for name in ("throughput", "scaling", "team-scaling"):
        block = perf.split(f"<!-- begin: {name} ")[1].split(f"<!-- end: {name} -->")[0]
        assert "Test CPU 9000 (" in block and "2031-01-02 03:04 UTC" in block, name
    assert "Test CPU 9000 (" in after[DOCS[0]]


def test_the_training_table_gives_each_trainer_its_rate_and_the_ratios():
    """README's training block (benchmarks/training_throughput.py's JSON): the rates, the
    trainer over its update ceiling, RLlib over training.marl, the time to on-orbit of both
    recipes, the IPPO pair against JaxMARL with its verdict; n/a where a figure is absent."""
    mt = _tables()
    mach = {"cpu_model": "Test CPU", "cpu_count": 2, "date_utc": "2031-01-02 03:04",
            "python": "3.11", "numpy": "2"}  # fmt: skip
    run = {
        "machine": mach, "load_average_before": [0.5, 0.4, 0.3], "settings": {},
        "update_ceiling_agent_steps_per_s": 80000.0, "marl_agent_steps_per_s": 60000.0,
        "sb3_agent_steps_per_s": 50000.0, "benchmarl_agent_steps_per_s": 10000.0,
        "benchmarl_pettingzoo_agent_steps_per_s": 1000.0, "rllib_agent_steps_per_s": 36000.0,
        "jaxmarl_agent_steps_per_s": 100000.0, "marl_ippo_agent_steps_per_s": 40000.0,
        "time_to_on_orbit_s": {"marl_s": 13.5, "sb3_recipe_s": 25.9},
    }  # fmt: skip
    text = "\n".join(mt._readme_training_block(run))
    assert "Test CPU (2 CPUs), 2031-01-02 03:04 UTC, load average 0.50" in text
    assert "--time-to-orbit" in text
    assert "| 80,000 | 60,000 (0.75x) | 50,000 | 10,000 | 1,000 | 36,000 (0.60x) " in text
    assert "| 13.5 s / 25.9 s |" in text
    assert "40,000 agent-steps/s" in text and "0.40x (target 1.0x: not met)" in text
    bare = dict(run, time_to_on_orbit_s=None, rllib_agent_steps_per_s=None,
                jaxmarl_agent_steps_per_s=None)  # fmt: skip
    text = "\n".join(mt._readme_training_block(bare))
    assert "| n/a | n/a |" in text and "JaxMARL" not in text and "--time-to-orbit" not in text


def _corrupt_json(tree, name, edit):
    path = tree / "benchmarks/results" / name
    path.write_text(edit(path.read_text()))


def _rename(old, new, count=1):
    return lambda t: t.replace(old, new, count)


BAD_JSON = [
    ("throughput.json", _rename('"vec_env_n_envs"', '"vec_n"', -1), "'vec_env_n_envs' is missing"),
    ("throughput.json", _rename('"date_utc"', '"date"'), "machine.date_utc is missing"),
    ("throughput.json", _rename('"wall_s": ', '"wall_s": NaN, "x": '), "NaN is not a number"),
    ("throughput.json", _rename('"wall_s": ', '"wall_s": Infinity, "x": '), "Infinity is not a"),
    ("contention.json", lambda t: "[1, 2]", "must hold an object"),
    ("contention.json", lambda t: t[: len(t) // 2], "not valid JSON"),
    ("contention.json", lambda t: "", "not valid JSON"),
    ("team_scaling.json", _rename('"team_scaling_fit"', '"fit"', -1), "'team_scaling_fit' is"),
    ("throughput.json", _rename('"throughput": [', '"throughput": [{"n": 1}, '), "cannot be made"),
    ("training_throughput.json", _rename('"marl_agent_steps_per_s"', '"marl"'),
     "'marl_agent_steps_per_s' is missing"),
    ("training_throughput.json", _rename('"cpu_model"', '"cpu"'), "machine.cpu_model is missing"),
    ("training_throughput.json",
     _rename('"time_to_on_orbit_s": {', '"time_to_on_orbit_s": "fast", "x": {'), "cannot be made"),
]  # fmt: skip


@pytest.mark.parametrize("name, edit, message", BAD_JSON)
def test_json_that_cannot_be_used_is_refused_and_nothing_is_written(
    tree, capsys, name, edit, message
):
    mt = _tables()
    before = _texts(tree)
    _corrupt_json(tree, name, edit)
    assert mt.main(["--root", str(tree)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and err.startswith("make_tables: ")
    assert _texts(tree) == before


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace("<!-- end: scaling -->\n", ""), "has no '<!-- end: scaling -->'"),
        (lambda t: re.sub(r"<!-- begin: contention .*?-->\n", "", t), "no block 'contention'"),
        (lambda t: t + "\n<!-- begin: scaling -->\n<!-- end: scaling -->\n", "appears twice"),
        (lambda t: t + "\n<!-- begin: extra-table -->\n<!-- end: extra-table -->\n",
         "'extra-table' is not one make_tables.py writes"),
    ],
)  # fmt: skip
def test_markers_missing_repeated_or_unclosed_are_refused(tree, capsys, edit, message):
    mt = _tables()
    perf = tree / DOCS[1]
    perf.write_text(edit(perf.read_text()))
    before = _texts(tree)
    assert mt.main(["--root", str(tree)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert _texts(tree) == before  # README.md not written either


def test_the_cli_reports_one_line_and_status_2(tmp_path):
    import subprocess

    missing = tmp_path / "nope.json"
    proc = subprocess.run(
        [sys.executable, str(TABLES), "--throughput", str(missing), "--check"],
        capture_output=True, text=True, check=False, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "cannot be read" in proc.stderr
    assert "Traceback" not in proc.stderr and str(missing) in proc.stderr


def test_a_comment_that_names_no_block_is_left_alone():
    mt = _tables()
    text = (
        "a\n<!-- begin: ../etc -->\n<!-- begin: -->\nb\n<!-- begin: x -->\nold\n<!-- end: x -->\n"
    )
    out = mt.replace_blocks(text, {"x": "new"}, Path("doc.md"))
    assert out == text.replace("old", "new")
