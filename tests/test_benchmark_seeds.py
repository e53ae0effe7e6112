"""Claims across training seeds: sets of policies per name, rliable's IQM and probability of
improvement with their intervals and verdicts, the marl-eval JSON, the median seed that ships,
the held-out grid, and the results page's headline generated from a run."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from recon_env.eval.benchmark import BenchmarkError, run_benchmark
from recon_env.eval.benchmark import run as bench_run
from recon_env.eval.benchmark.report import marl_eval_data, merge_marl_eval
from recon_env.eval.benchmark.run import resolve_policy_sets
from recon_env.eval.benchmark.scenarios import (
    HELDOUT_AXES,
    HELDOUT_GRID,
    SCENARIOS,
    SUITES,
    register_scenario,
    resolve_scenarios,
)
from recon_env.eval.benchmark.stats import (
    LOST,
    OVER_EPISODES,
    OVER_TRAINING,
    TIE,
    WON,
    across_seeds,
    interval_estimate,
    performance_profiles,
    verdict,
)

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "baselines" / "pretrained"
#: rliable (the stats extra) is needed by the statistics; the rest runs without it
needs_rliable = pytest.mark.skipif(
    importlib.util.find_spec("rliable") is None, reason="rliable (the stats extra) is absent"
)


def policy_copy(dest: Path, seed: int | None, source: str = "uav-ppo") -> Path:
    """A copy of a shipped policy folder whose policy.json records training seed ``seed``."""
    shutil.copytree(SHIPPED / source, dest)
    meta = json.loads((dest / "policy.json").read_text())
    meta.setdefault("training", {})["seed"] = seed
    (dest / "policy.json").write_text(json.dumps(meta))
    return dest


# ---------------------------------------------------------------- the set syntax
def test_a_set_names_its_members_in_order(tmp_path):
    for s in (0, 1):
        policy_copy(tmp_path / f"s{s}", s)
    (sets,) = resolve_policy_sets(f"fast={tmp_path / 's0'}|{tmp_path / 's1'}")
    assert sets.name == "fast" and len(sets.members) == 2
    assert [r["training_seed"] for r in sets.runs] == [0, 1]


def test_glob_members_follow_natural_order_and_take_the_shield(tmp_path):
    for s in (10, 2, 1):
        policy_copy(tmp_path / f"run_s{s}" / "policy_uav", s)
    (sets,) = resolve_policy_sets([f"fast=glob:{tmp_path}/run_s*/policy_uav+shield"])
    assert [r["training_seed"] for r in sets.runs] == [1, 2, 10]
    assert all(m.kind == "shielded" for m in sets.members)
    assert all(r["spec"].endswith("+shield") for r in sets.runs)


def test_glob_members_are_literal_paths(tmp_path, monkeypatch):
    """A matched folder holding '=' or '+', or named like a shipped policy, is that folder."""
    policy_copy(tmp_path / "lr=3e-4+a" / "uav-ppo", 0)
    policy_copy(tmp_path / "lr=1e-3+b" / "uav-ppo", 1)
    monkeypatch.chdir(tmp_path)
    (sets,) = resolve_policy_sets(["lr=glob:lr=*/uav-ppo"])
    assert [r["training_seed"] for r in sets.runs] == [1, 0]  # "1e-3" sorts before "3e-4"


def test_a_literal_path_holding_eq_glob_is_one_policy_not_a_set(tmp_path, monkeypatch):
    """path:P is P as it is, also where P reads like NAME=glob:PATTERN (a badly named set is
    refused only without the path: prefix)."""
    policy_copy(tmp_path / "x=glob:y", 0)
    monkeypatch.chdir(tmp_path)
    (one,) = resolve_policy_sets(["path:x=glob:y"])
    assert len(one.members) == 1 and one.members[0].kind == "learned"
    with pytest.raises(BenchmarkError, match="glob:y matches nothing"):
        resolve_policy_sets(["x=glob:y"])  # without the prefix: the set x of the pattern y


@pytest.mark.parametrize(
    ("entry", "words"),
    [
        ("analytic|zero", ["needs a name", "NAME=analytic|zero"]),
        ("a+b=analytic|zero", ["needs a name"]),
        ("a+shield=glob:x*", ["policy set name 'a+shield'", "NAME=glob:PATTERN"]),
        ("=glob:x*+shield", ["policy set name ''"]),
        ("a b=glob:x*", ["policy set name 'a b'"]),
        ("fast=analytic||zero", ["empty member"]),
        ("fast=|", ["empty member"]),
        ("fast=analytic|", ["empty member"]),
        ("fast=glob:", ["needs a pattern"]),
        ("fast=glob:+shield", ["needs a pattern"]),
        ("fast=glob:/nonexistent-folder/*", ["matches nothing"]),
        ("fast=analytic|analytic", ["the same policy"]),
        ("fast=zero| zero ", ["the same policy"]),
        ("fast=analytic|glob:x*", ["is itself a set"]),
        ("fast=analytic|nonexistent_policy_x", ["unknown policy"]),
    ],
)
def test_bad_sets_are_refused_naming_the_reason(entry, words):
    with pytest.raises(BenchmarkError) as exc:
        resolve_policy_sets([entry])
    assert "\n" not in str(exc.value)
    for w in words:
        assert w in str(exc.value)


def test_a_glob_matching_a_non_policy_folder_is_refused(tmp_path):
    policy_copy(tmp_path / "s0", 0)
    (tmp_path / "s1").mkdir()  # an unfinished run: no policy.json
    with pytest.raises(BenchmarkError, match=r"s1.*not a policy folder"):
        resolve_policy_sets([f"fast=glob:{tmp_path}/s*"])


def test_the_same_folder_under_two_spellings_is_one_member(tmp_path):
    policy_copy(tmp_path / "s0", 0)
    with pytest.raises(BenchmarkError, match="the same policy"):
        resolve_policy_sets([f"fast={tmp_path / 's0'}|{tmp_path}/./s0"])


def test_two_members_trained_with_one_seed_are_refused(tmp_path):
    policy_copy(tmp_path / "a", 3)
    policy_copy(tmp_path / "b", 3)
    with pytest.raises(BenchmarkError, match="both trained with seed 3"):
        resolve_policy_sets([f"fast={tmp_path / 'a'}|{tmp_path / 'b'}"])


@pytest.mark.parametrize(
    ("value", "words"),
    [([], "empty member"), (["zero", 3], "member 1 is a int"), (["zero", ""], "empty member")],
)
def test_bad_sets_in_a_mapping_are_refused(value, words):
    with pytest.raises(BenchmarkError, match=words):
        resolve_policy_sets({"fast": value})


def test_a_set_has_at_most_max_set_members(monkeypatch):
    monkeypatch.setattr(bench_run, "MAX_SET", 1)
    with pytest.raises(BenchmarkError, match="more than 1"):
        resolve_policy_sets({"fast": ["zero", "random"]})


def test_plain_specs_are_single_policies():
    sets = resolve_policy_sets("analytic,z=zero")
    assert [(s.name, len(s.members)) for s in sets] == [("analytic", 1), ("z", 1)]


# ---------------------------------------------------------------- rliable statistics
@needs_rliable
def test_a_set_better_on_every_seed_wins_and_the_reverse_loses():
    rng = np.random.default_rng(0)
    x = 1.0 + 0.1 * rng.random((4, 6))
    base = 0.1 * rng.random((1, 6))
    up = across_seeds(x, base, "higher", reps=200)
    assert (up.poi, up.verdict, up.runs, up.over) == (1.0, WON, 4, OVER_TRAINING)
    down = across_seeds(x, base, "lower", reps=200)
    assert (down.poi, down.verdict) == (0.0, LOST)
    assert down.iqm == up.iqm and down.iqm_low <= down.iqm <= down.iqm_high


@needs_rliable
def test_a_set_equal_to_the_baseline_is_no_difference():
    x = np.tile(np.linspace(0.0, 1.0, 6), (3, 1))
    st = across_seeds(x, x[:1], "higher", reps=200)
    assert (st.poi, st.verdict) == (0.5, TIE)


@needs_rliable
def test_one_policy_gets_intervals_over_the_environment_seeds():
    rng = np.random.default_rng(1)
    st = across_seeds(rng.random((1, 20)), rng.random((1, 20)), "higher", reps=200)
    assert st.runs == 1 and st.episodes == 20 and st.over == OVER_EPISODES
    assert st.poi_low < st.poi < st.poi_high  # a real interval over the 20 episodes
    assert st.verdict == verdict(st.poi_low, st.poi_high)


@pytest.mark.parametrize(
    ("low", "high", "call"),
    [(0.51, 0.9, WON), (0.5, 0.9, TIE), (0.1, 0.5, TIE), (0.1, 0.49, LOST), (0.0, 1.0, TIE)],
)
def test_the_verdict_needs_the_whole_interval_past_one_half(low, high, call):
    assert verdict(low, high) == call


@needs_rliable
def test_the_bootstrap_is_deterministic_and_leaves_numpys_global_state():
    rng = np.random.default_rng(2)
    x, base = rng.random((5, 8)), rng.random((1, 8))
    np.random.seed(123)  # noqa: NPY002 (the caller's global state)
    expected = np.random.random()  # noqa: NPY002
    np.random.seed(123)  # noqa: NPY002
    a = across_seeds(x, base, "higher", reps=100)
    assert np.random.random() == expected  # noqa: NPY002
    b = across_seeds(x, base, "higher", reps=100)
    assert a == b
    c = across_seeds(x, base, "higher", reps=100, seed=1)
    assert (c.iqm_low, c.iqm_high) != (a.iqm_low, a.iqm_high)


@needs_rliable
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_scores_are_refused(bad):
    x = np.ones((2, 3))
    x[1, 2] = bad
    with pytest.raises(ValueError, match="finite"):
        interval_estimate(lambda s: np.array([s.mean()]), x, reps=10)


@needs_rliable
@pytest.mark.parametrize("reps", [0, -1])
def test_reps_must_be_positive(reps):
    with pytest.raises(ValueError, match="reps"):
        interval_estimate(lambda s: np.array([s.mean()]), np.ones((2, 2)), reps=reps)


@needs_rliable
def test_the_baseline_must_share_the_environment_seeds():
    with pytest.raises(ValueError, match="baseline"):
        across_seeds(np.ones((2, 4)), np.ones((1, 5)), "higher", reps=10)
    with pytest.raises(ValueError, match="baseline"):  # M runs: 1 or K
        across_seeds(np.ones((2, 4)), np.ones((3, 4)), "higher", reps=10)


@needs_rliable
def test_the_comparison_is_paired_by_environment_seed():
    """Each run beats the baseline on its own environment seed by a hair, while the baseline
    spreads widely over the seeds: the probability of improvement is 1 (paired), and an
    unpaired reading would have called it a coin flip."""
    base = np.linspace(0.0, 10.0, 12)[None, :]
    x = base + np.array([[0.01], [0.02], [0.03]])
    st = across_seeds(x, base, "higher", reps=200)
    assert (st.poi, st.poi_low, st.verdict) == (1.0, 1.0, WON)
    shuffled = across_seeds(x[:, ::-1], base, "higher", reps=200)  # seeds mismatched
    assert shuffled.verdict == TIE
    with pytest.raises(ValueError, match="direction"):
        across_seeds(np.ones((2, 4)), np.ones((1, 4)), "up", reps=10)


@needs_rliable
def test_performance_profiles_count_the_better_episodes():
    x = np.array([[0.1, 0.2, 0.3, 0.4]])
    taus = np.array([0.0, 0.25, 0.5])
    prof, _ = performance_profiles({"p": x}, taus, "higher", reps=20)
    np.testing.assert_allclose(prof["p"], [1.0, 0.5, 0.0])
    prof, _ = performance_profiles({"p": x}, taus, "lower", reps=20)
    np.testing.assert_allclose(prof["p"], [0.0, 0.5, 1.0])


def test_without_rliable_the_error_is_one_line_naming_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "rliable", None)
    with pytest.raises(BenchmarkError) as exc:
        run_benchmark({"z": ["zero", "random"]}, seeds=2, scenarios="paper", progress=False)
    text = str(exc.value)
    assert "\n" not in text and "recon-env[stats]" in text and "rliable" in text


def test_the_cli_refuses_without_rliable_before_any_episode(monkeypatch, tmp_path, capsys):
    from recon_env import cli

    monkeypatch.setitem(sys.modules, "rliable", None)
    out = tmp_path / "out"
    code = cli.main(
        ["benchmark", "--policies", "analytic,z=zero|random", "--seeds", "2", "--out", str(out)]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "recon-env[stats]" in err[0]
    assert not out.exists()


@needs_rliable
@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--reps", "0"], "--reps"),
        (["--reps", "nan"], "--reps"),
        (["--stats", "--no-stats"], "not allowed with"),
        (["--baseline", "nobody"], "baseline 'nobody'"),
    ],
)
def test_bad_statistics_options_exit_2_with_one_line(args, words, tmp_path, capsys):
    from recon_env import cli

    out = tmp_path / "out"
    argv = ["benchmark", "--policies", "analytic,z=zero|random", "--seeds", "2", "--out", str(out)]
    try:
        code = cli.main(argv + args)
    except SystemExit as exc:  # argparse
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and words in err[-1]
    assert not (out / "results.json").exists()


# ---------------------------------------------------------------- marl-eval JSON
def test_marl_eval_data_has_the_documented_layout():
    d = marl_eval_data(
        "env", "task", "algo", "seed_0", [(0, {"r": [1.0, 2.0]}), (10, {"r": [3, 4]})]
    )
    run = d["env"]["task"]["algo"]["seed_0"]
    assert list(run) == ["step_0", "step_1", "absolute_metrics"]
    assert run["step_1"] == {"step_count": 10, "r": [3.0, 4.0]}
    assert run["absolute_metrics"] == {"r": [3.0, 4.0]}


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"algorithm": "a,b"}, "no commas"),
        ({"algorithm": ""}, "non-empty"),
        ({"run": " "}, "non-empty"),
        ({"steps": []}, "no evaluation steps"),
        ({"steps": [(0, {"r": [float("nan")]})]}, "non-finite"),
        ({"steps": [(0, {"r": [float("inf")]})]}, "non-finite"),
        ({"steps": [(0, {"r": [True]})]}, "non-finite or non-number"),
        ({"steps": [(0, {"r": ["1.0"]})]}, "non-finite or non-number"),
        ({"steps": [(0, {"r": "12"})]}, "non-empty list"),
        ({"steps": [(0, {"r": []})]}, "non-empty list"),
        ({"steps": [(0, {"r": [1.0], "s": [1.0, 2.0]})]}, "has 2 values"),
        ({"steps": [(0, {"R": [1.0], "r": [1.0]})]}, "equal up to case"),
        ({"steps": [(0, {"step_count": [1.0]})]}, "bad metric name"),
        ({"steps": [(5, {"r": [1.0]}), (4, {"r": [1.0]})]}, "step_count 4"),
        ({"steps": [(True, {"r": [1.0]})]}, "step_count True"),
        ({"steps": [(-1, {"r": [1.0]})]}, "step_count -1"),
    ],
)
def test_bad_marl_eval_data_is_refused(kwargs, words):
    args = {"environment": "e", "task": "t", "algorithm": "a", "run": "r"}
    args.update({k: v for k, v in kwargs.items() if k != "steps"})
    with pytest.raises(ValueError, match=words):
        marl_eval_data(**args, steps=kwargs.get("steps", [(0, {"r": [1.0]})]))


def test_merging_refuses_a_run_twice_and_keys_equal_up_to_case():
    a = marl_eval_data("e", "t", "a", "run_0", [(0, {"r": [1.0]})])
    with pytest.raises(ValueError, match="twice"):
        merge_marl_eval([a, a])
    b = marl_eval_data("e", "T", "a", "run_1", [(0, {"r": [1.0]})])
    with pytest.raises(ValueError, match="'T'"):
        merge_marl_eval([a, b])


# ---------------------------------------------------------------- the held-out grid
def test_the_held_out_grid_is_every_combination_flagged():
    axes = HELDOUT_AXES
    assert len(HELDOUT_GRID) == len(axes["latency"]) * len(axes["faults"]) * len(axes["graphs"])
    assert set(axes["latency"]) == {1, 2, 3, 4, 5}
    assert resolve_scenarios("heldout") == list(HELDOUT_GRID)
    seen = set()
    for name in HELDOUT_GRID:
        sc = SCENARIOS[name]
        assert sc.held_out and name not in SUITES["standard"]
        cfg = sc.config()
        assert 1 <= cfg.actuation_latency <= 5
        faults = (cfg.packet_loss > 0, cfg.burst_p_enter > 0, cfg.jammed_ugv is not None,
                  cfg.ugv_failure is not None)  # fmt: skip
        assert sum(faults) >= 1
        seen.add((cfg.actuation_latency, cfg.graph, faults))
    assert {g for _, g, _ in seen} == {"complete", "ring", "knearest"}
    assert len(seen) == len(HELDOUT_GRID)  # no two alike
    standard = [SCENARIOS[n].config() for n in SUITES["standard"]]
    assert all(s.config() not in standard for s in map(SCENARIOS.get, HELDOUT_GRID))


def test_no_training_configuration_reads_the_held_out_grid():
    for path in (ROOT / "training" / "configs").glob("*.json"):
        assert "heldout" not in path.read_text(), path
    for path in (ROOT / "training").glob("*.py"):
        assert "heldout" not in path.read_text().lower(), path


@pytest.mark.slow
def test_one_command_runs_the_held_out_grid(tmp_path):
    import subprocess

    out = tmp_path / "grid"
    proc = subprocess.run(
        [sys.executable, "-m", "recon_env.cli", "benchmark", "--policies", "analytic,zero",
         "--scenarios", "heldout", "--steps", "5", "--seeds", "1", "--no-plots",
         "--no-progress", "--out", str(out)],
        cwd=tmp_path, env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "results.json").read_text())
    assert list(data["scenarios"]) == list(HELDOUT_GRID)
    assert all(s["held_out"] for s in data["scenarios"].values())
    assert proc.stdout.count("### heldout-") == len(HELDOUT_GRID)


def test_a_scenario_cannot_take_a_suites_name():
    with pytest.raises(BenchmarkError, match="suite"):
        register_scenario("heldout", "x", {})
    assert "heldout" not in SCENARIOS


# ---------------------------------------------------------------- one batch per set
def _rows_without_wall(result):
    skip = {"wall_time_s", "batch_size", "batch_wall_time_s", "policy", "run"}
    return [{k: v for k, v in e.items() if k not in skip} for e in result.episodes]


@pytest.mark.parametrize("max_envs", [256, 4, 1])
def test_a_sets_members_in_one_batch_equal_their_runs_alone(tmp_path, monkeypatch, max_envs):
    """The members of a set run as one batch of K x B environments (at most MAX_BATCH_ENVS,
    at least one member a batch); each member's episodes equal its run alone bit for bit:
    learned members (shielded: the shield's state is per member), built-in ones, and one
    flying its group on the reference controller, which runs in a batch of its own."""
    monkeypatch.setattr(bench_run, "MAX_BATCH_ENVS", max_envs)
    a = policy_copy(tmp_path / "a", 0, "uav-robust")
    b = policy_copy(tmp_path / "b", 1, "team-uav")  # the same rows, other weights
    members = [f"{a}+shield", f"{b}+shield", "zero", "random", "analytic"]
    kw = {
        "seeds": [3, 5],
        "scenarios": ["latency-2"],
        "progress": False,
        "plots": False,
        "overrides": {"episode_steps": 40},
        "stats": False,
    }
    together = run_benchmark({"s": members}, **kw)
    resolved = resolve_policy_sets({"s": members})[0].members
    cfg = SCENARIOS["latency-2"].config(episode_steps=40)
    batches = [[m.index for m in b] for b in bench_run.member_batches(resolved, cfg, "uav", [3, 5])]
    # the learned pair share the uav_delay rows, zero and random the default ones; analytic
    # leaves the UAVs on their reference controller
    assert batches == ([[0, 1], [2, 3], [4]] if max_envs >= 4 else [[i] for i in range(5)])
    rows = _rows_without_wall(together)
    for run, spec in enumerate(members):
        alone = _rows_without_wall(run_benchmark({"one": spec}, **kw))
        mine = [r for r, e in zip(rows, together.episodes, strict=True) if e["run"] == run]
        assert mine == alone, spec
    sizes = {e["run"]: e["batch_size"] for e in together.episodes}
    assert sizes == (
        {0: 4, 1: 4, 2: 4, 3: 4, 4: 2} if max_envs >= 4 else dict.fromkeys(range(5), 2)
    )


# ---------------------------------------------------------------- end to end
@needs_rliable
@pytest.mark.slow
def test_a_set_against_analytic_end_to_end(tmp_path):
    """Set of policies -> IQM and probability of improvement -> marl-eval JSON -> the page's
    marking and headline, on tiny sizes."""
    sys.path.insert(0, str(ROOT / "docs" / "results"))
    import make_results

    out = tmp_path / "out"
    r = run_benchmark(
        {"analytic": "analytic", "straight": ["zero", "random"]},
        seeds=3,
        scenarios=["paper", "heldout-lat2-jam4-ring"],
        out=out,
        progress=False,
        overrides={"episode_steps": 60},
        reps=50,
    )
    data = json.loads((out / "results.json").read_text())
    assert [x["spec"] for x in data["runs"]["straight"]] == ["zero", "random"]
    stats = data["seed_stats"]["scenarios"]
    for scen in ("paper", "heldout-lat2-jam4-ring"):
        base = stats[scen]["analytic"]["uav_radius_error_mean"]
        st = stats[scen]["straight"]["uav_radius_error_mean"]
        assert base["poi"] is None and st["runs"] == 2 and st["over"] == OVER_TRAINING
        assert st["verdict"] == verdict(st["poi_low"], st["poi_high"])
        # the IQM over the K x n = 2 x 3 episodes: the mean of the middle four
        rows = [e for e in data["episodes"] if e["scenario"] == scen and e["policy"] == "straight"]
        vals = sorted(e["uav_radius_error_mean"] for e in rows)
        assert len(vals) == 6 and st["iqm"] == pytest.approx(np.mean(vals[1:5]))
    # flying straight (zero) or at random never beats the analytic orbit law on radius error
    assert stats["paper"]["straight"]["uav_radius_error_mean"]["verdict"] == LOST
    md = r.markdown()
    assert "Across training seeds (analytic: K=1, straight: K=2" in md and "**lost**" in md
    # marl-eval: one merged file and one file per task, algorithm and run
    me = json.loads((out / "marl_eval.json").read_text())
    runs = me["recon_env_uav"]["paper"]
    assert sorted(runs) == ["analytic", "straight"]
    assert sorted(runs["straight"]) == sorted(runs["analytic"]) == ["run_0", "run_1"]
    assert len(runs["straight"]["run_0"]["step_0"]["uav_radius_error_mean"]) == 3
    assert len(list((out / "marl_eval").glob("*.json"))) == 2 * 2 * 2
    assert (out / "profile_paper.png").stat().st_size > 0
    # the page's tables and headline come from the run
    page = make_results.tables(data)
    assert "P(better than analytic)" in page and "**lost**" in page
    head = make_results.headline(data)
    assert head.count("\n") == 2 + 2 + 1 and "`straight` (K=2) against `analytic`" in head
    marl_eval = pytest.importorskip("marl_eval.utils.data_processing_utils")
    processed = marl_eval.data_process_pipeline(raw_data=me, metrics_to_normalize=[])
    matrices, _ = marl_eval.create_matrices_for_rliable(
        data_dictionary=processed, environment_name="recon_env_uav", metrics_to_normalize=[]
    )
    assert matrices["mean_uav_radius_error_mean"]["straight"].shape == (2, 2)  # runs x tasks


def test_the_readme_headline_is_rewritten_between_its_markers(tmp_path):
    sys.path.insert(0, str(ROOT / "docs" / "results"))
    import make_results

    run = json.loads((ROOT / "docs/results/benchmark_uav.json").read_text())
    readme = tmp_path / "README.md"
    readme.write_text(f"top\n{make_results.BEGIN}\nold table\n{make_results.END}\nbottom\n")
    make_results.rewrite_readme(readme, run)
    text = readme.read_text()
    assert "old table" not in text and make_results.headline(run) in text
    assert text.startswith("top\n") and text.endswith(f"{make_results.END}\nbottom\n")
    readme.write_text("no markers\n")
    with pytest.raises(SystemExit, match="needs one"):
        make_results.rewrite_readme(readme, run)
    assert readme.read_text() == "no markers\n"


def test_the_compact_run_keeps_the_statistics_and_each_policys_worst_episode(tmp_path):
    """make_results --compact: the run without its episodes and marl-eval data, and per
    scenario and policy the minimum of the safety metric over every run and seed; the verdict
    tables count every cell with a probability of improvement, once."""
    sys.path.insert(0, str(ROOT / "docs" / "results"))
    import make_results

    src = ROOT / "docs/results/seeds_uav_fast_tiny.json"
    run = json.loads(src.read_text())
    out = tmp_path / "c.json"
    make_results.main(["--compact", str(out), str(src)])
    small = json.loads(out.read_text())
    assert "episodes" not in small and "marl_eval" not in small
    assert {k: v for k, v in small.items() if k != "worst"} == {
        k: v for k, v in run.items() if k not in ("episodes", "marl_eval")
    }
    for scen in run["scenarios"]:
        for pol in run["policies"]:
            vals = [
                e["uav_min_separation"]
                for e in run["episodes"]
                if e["scenario"] == scen and e["policy"] == pol
            ]
            assert small["worst"][scen][pol]["uav_min_separation"] == min(vals)
    assert make_results.tables(small) == make_results.tables(run)
    text = make_results.verdicts(small)
    stats = small["seed_stats"]["scenarios"]
    cells = [
        stats[scen]["uav-fast-tiny"][m]["verdict"]
        for scen in small["scenarios"]
        for m in make_results.VERDICT_METRICS["uav"]
        if stats[scen]["uav-fast-tiny"].get(m, {}).get("poi") is not None
    ]
    assert (
        cells
        and (
            f"won {cells.count('won')}, no difference {cells.count('no difference')}, "
            f"lost {cells.count('lost')}."
        )
        in text
    )
    assert "Worst episode of UAV min separation" in text


@pytest.mark.parametrize("args", [["--compact", "x.json"], ["--compact", "x.json", "a", "b"]])
def test_compact_takes_one_run(args, tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "docs" / "results"))
    import make_results

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit, match=r"one results\.json"):
        make_results.main(args)
    assert not (tmp_path / "x.json").exists()


# ---------------------------------------------------------------- which seed ships
@pytest.fixture(scope="module")
def three_runs(tmp_path_factory):
    """Three tiny UAV runs of one recipe, seeds 0, 1, 2 (trained separately)."""
    pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    from test_training_cli import TINY_MARL

    from recon_env.sim import threads
    from training.marl import MarlConfig, train

    base = tmp_path_factory.mktemp("seeds")
    runs = []
    try:
        for seed in (0, 1, 2):
            out = base / f"run_s{seed}"
            train(MarlConfig.from_dict({**TINY_MARL, "groups": ["uav"], "seed": seed}), out)
            runs.append(out)
    finally:
        threads.set_num_threads(None)
    return runs


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@needs_rliable
@pytest.mark.slow
def test_the_median_seed_ships_with_the_statistics_across_seeds(three_runs, tmp_path):
    from training.marl_ship import SHIP_CRITERION, _final_rows, ship_main

    metric, _ = SHIP_CRITERION["uav"]
    scores = {}
    for i, run in enumerate(three_runs):
        _, rows = _final_rows(run, "uav")
        scores[i] = float(np.mean([r[metric] for r in rows["learned"]]))
    order = sorted(scores, key=lambda i: (scores[i], i))  # lower is better, ties by seed
    root = tmp_path / "pretrained"
    argv = [*map(str, three_runs), "--group", "uav", "--name", "tiny-median", "--root", str(root)]
    assert ship_main([*argv, "--reps", "50"]) == 0
    ev = json.loads((root / "tiny-median" / "evaluation.json").read_text())
    block = ev["across_seeds"]
    assert ev["seed"] == order[1] and block["shipped_rank"] == 2 and block["runs"] == 3
    assert [d["seed"] for d in block["ranking"]] == order  # best first, never the best shipped
    st = block["statistics"]["uav_on_orbit_fraction"]
    assert st["runs"] == 3 and st["verdict"] == verdict(st["poi_low"], st["poi_high"])
    assert "rank 2 of 3" in (root / "tiny-median" / "evaluation.md").read_text()


@needs_rliable
@pytest.mark.slow
def test_shipping_seeds_checks_every_run_before_writing(three_runs, tmp_path, capsys):
    from training.marl_ship import ship_main

    root = tmp_path / "pretrained"
    policy_copy(root / "uav-ppo", 0)
    before = _snapshot(root)
    other = tmp_path / "other"
    shutil.copytree(three_runs[2], other)
    cfg = json.loads((other / "config.json").read_text())
    cfg["learning_rate"] = cfg["learning_rate"] * 2  # another recipe
    (other / "config.json").write_text(json.dumps(cfg))
    cases = [
        ([three_runs[0], three_runs[0]], "given twice"),
        ([three_runs[0], three_runs[1], other], "not the recipe"),
        ([three_runs[0], tmp_path / "missing"], "not a folder"),
    ]
    for runs, words in cases:
        code = ship_main([*map(str, runs), "--group", "uav", "--name", "x", "--root", str(root)])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and words in err[0], err
        assert _snapshot(root) == before
    code = ship_main([*map(str, three_runs), "--group", "uav", "--name", "x", "--root", str(root),
                      "--reps", "0"])  # fmt: skip
    assert code == 2 and _snapshot(root) == before


@pytest.mark.slow
def test_a_training_run_in_marl_eval_layout_reads_in_marl_eval(three_runs):
    import csv

    from training.marl_ship import marl_eval_from_run

    parts = [marl_eval_from_run(r, "uav", algorithm="mappo-tiny") for r in three_runs]
    data = merge_marl_eval(parts)
    runs = data["recon_env"]["paper_episode_steps=20"]["mappo-tiny"]
    assert sorted(runs) == ["seed_0", "seed_1", "seed_2"]
    with open(three_runs[0] / "evaluations.csv", newline="") as fh:
        frames = sorted({int(r["frames"]) for r in csv.DictReader(fh)})
    steps = [k for k in runs["seed_0"] if k != "absolute_metrics"]
    assert [runs["seed_0"][k]["step_count"] for k in steps] == frames
    assert runs["seed_0"]["absolute_metrics"] == {
        k: v for k, v in runs["seed_0"][steps[-1]].items() if k != "step_count"
    }
    marl_eval = pytest.importorskip("marl_eval.utils.data_processing_utils")
    processed = marl_eval.data_process_pipeline(raw_data=data, metrics_to_normalize=[])
    assert processed["extra"]["number_of_runs"] == 3
    matrices, _ = marl_eval.create_matrices_for_rliable(
        data_dictionary=processed, environment_name="recon_env", metrics_to_normalize=[]
    )
    assert matrices["mean_uav_on_orbit_fraction"]["mappo-tiny"].shape == (3, 1)


@needs_rliable
@pytest.mark.parametrize("shape", [((3, 1), (1, 1)), ((20, 1), (20, 1)), ((4, 5), (2, 5))])
def test_the_resample_statistics_equal_rliables(shape):
    from rliable import metrics

    from recon_env.eval.benchmark.stats import iqm, probability_of_improvement

    rng = np.random.default_rng(5)
    for _ in range(20):
        x = rng.integers(0, 4, size=shape[0]).astype(float)  # ties on purpose
        y = rng.integers(0, 4, size=shape[1]).astype(float)
        assert iqm(x) == pytest.approx(metrics.aggregate_iqm(x), abs=1e-12)
        assert probability_of_improvement(x, y) == pytest.approx(
            metrics.probability_of_improvement(x, y), abs=1e-12
        )
    x = rng.random(shape[0])
    assert probability_of_improvement(x, x) == metrics.probability_of_improvement(x, x) == 0.5
