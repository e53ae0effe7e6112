"""The benchmark harness (recon_env.eval.benchmark): fairness, determinism, statistics, outputs,
policy loading and its errors."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from recon_env import ReconConfig, simulate_batch
from recon_env.cli import main
from recon_env.eval import benchmark as bm
from recon_env.eval import metrics, rollout
from recon_env.eval.benchmark import BenchmarkError, mean_ci, run_benchmark, t_ppf

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SHORT = {"episode_steps": 300}


def _no_episodes(monkeypatch):
    """Make any episode run fail the test: errors must come before the first episode."""

    def fail(*args, **kwargs):
        raise AssertionError("an episode ran before the error was raised")

    monkeypatch.setattr(rollout, "run_policies", fail)


# ------------------------------------------------------------------ statistics
def test_t_quantiles_hand_values():
    # Closed forms: df = 1 (Cauchy) and df = 2; tabulated: df = 4, 9, 19.
    assert t_ppf(0.975, 1) == pytest.approx(math.tan(math.pi * 0.475), rel=1e-13)
    assert t_ppf(0.975, 1) == pytest.approx(12.7062047, rel=1e-8)
    p = 0.975
    assert t_ppf(p, 2) == pytest.approx((2 * p - 1) / math.sqrt(2 * p * (1 - p)), rel=1e-12)
    assert t_ppf(0.975, 4) == pytest.approx(2.7764451, rel=1e-7)
    assert t_ppf(0.975, 9) == pytest.approx(2.2621572, rel=1e-7)
    assert t_ppf(0.975, 19) == pytest.approx(2.0930241, rel=1e-7)
    assert t_ppf(0.5, 7) == 0.0
    assert t_ppf(0.025, 4) == pytest.approx(-t_ppf(0.975, 4), rel=1e-14)
    # outside the domain: a clear error, not scipy's NaN
    for p, df in ((1.0, 3), (0.0, 3), (0.5, 0), (0.9, -1.0), (float("nan"), 3)):
        with pytest.raises(ValueError):
            t_ppf(p, df)


def test_confidence_interval_by_hand():
    st = mean_ci([1.0, 2.0, 3.0, 4.0, 5.0])
    # mean 3, s = sqrt(2.5), t_{0.975, 4} = 2.776445105 (tables): 2.776445 * 1.581139 / sqrt 5
    assert st.n == 5 and st.mean == 3.0
    assert st.std == pytest.approx(math.sqrt(2.5), rel=1e-14)
    assert st.half_width == pytest.approx(1.963243, abs=5e-7)
    assert (st.low, st.high) == pytest.approx((3.0 - st.half_width, 3.0 + st.half_width))
    # Missing and non-finite values are left out; one value has no interval.
    st = mean_ci([2.0, None, float("inf"), 4.0])
    assert st.n == 2 and st.mean == 3.0
    assert st.half_width == pytest.approx(12.7062047 * math.sqrt(2.0) / math.sqrt(2.0), rel=1e-8)
    one = mean_ci([7.0])
    assert one.n == 1 and one.mean == 7.0 and math.isnan(one.half_width)
    assert mean_ci([]).n == 0


def test_confidence_interval_matches_scipy():
    from scipy import stats

    x = np.random.default_rng(3).normal(size=17)
    st = mean_ci(x.tolist())
    low, high = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert (st.low, st.high) == pytest.approx((low, high), rel=1e-11)


def test_near_miss_count_counts_entries():
    # Two UAVs: inside 0.1 m at k = 0, out, in for two steps, out.
    gaps = [0.05, 0.5, 0.08, 0.09, 0.3]
    pos = np.zeros((len(gaps), 3, 2))
    pos[:, 1, 0] = gaps
    pos[:, 2, 0] = 100.0  # far from both
    assert metrics.near_miss_count(pos) == 2
    assert metrics.near_miss_count(pos, radius=0.01) == 0
    assert metrics.near_miss_count(pos[:, :1]) == 0


# ------------------------------------------------------------------ scenarios
def test_scenarios_registry():
    required = {
        "paper",
        "ring",
        "knearest",
        "no-compensation",
        "current-own-state",
        "latency",
        "distance-trigger",
        "large",
    }
    assert required <= set(bm.SCENARIOS)
    cfgs = {name: bm.SCENARIOS[name].config() for name in required}
    assert cfgs["paper"] == ReconConfig.paper()
    assert cfgs["ring"].graph == "ring"
    assert (cfgs["knearest"].graph, cfgs["knearest"].knn_k) == ("knearest", 3)
    assert cfgs["no-compensation"].delay_compensation is False
    assert cfgs["current-own-state"].own_state == "current"
    assert cfgs["latency"].actuation_latency == 1
    assert cfgs["distance-trigger"].avoidance_trigger == "distance"
    large = cfgs["large"]
    assert (large.n_ugv, large.n_uav) == (20, 8)
    assert min(large.d) == pytest.approx(0.25) and max(large.d) == pytest.approx(1.6)
    assert large.omega_max >= large.V / min(large.d)
    assert bm.SCENARIOS["ring"].config(episode_steps=50).episode_steps == 50
    bm.register_scenario("test-a0", "no potential forces", {"a": 0.0})
    try:
        assert bm.SCENARIOS["test-a0"].config().a == 0.0
    finally:
        del bm.SCENARIOS["test-a0"]


# ------------------------------------------------------------------ behaviour
@pytest.mark.slow
def test_analytic_beats_zero_and_random_on_paper_preset():
    """Full 3000-step episodes, 3 seeds, both groups flown by each policy."""
    r = run_benchmark(["analytic", "zero", "random"], group="both", seeds=3, progress=False)
    s = r.summary["paper"]
    a = s["analytic"]
    for other in ("zero", "random"):
        o = s[other]
        assert a["uav_on_orbit_fraction"].mean > 0.8 > o["uav_on_orbit_fraction"].mean + 0.7
        for m in (
            "uav_radius_error_mean",
            "uav_radius_error_final",
            "ugv_convergence_step",
            "ugv_velocity_spread_final",
            "ugv_linked_distance_error_final",
        ):
            assert a[m].mean < o[m].mean, (other, m)
        for m in ("return_uav", "return_ugv", "ugv_min_distance"):
            assert a[m].mean > o[m].mean, (other, m)
    # Per episode, too: the analytic controller wins on every seed.
    rows = {(e["policy"], e["seed"]): e for e in r.episodes}
    for seed in r.seeds:
        for other in ("zero", "random"):
            assert (
                rows["analytic", seed]["uav_radius_error_mean"]
                < rows[other, seed]["uav_radius_error_mean"]
            )
            assert rows["analytic", seed]["return_ugv"] > rows[other, seed]["return_ugv"]
    assert "analytic" in r.best("paper", "uav_on_orbit_fraction")


@pytest.mark.slow
def test_analytic_reproduces_simulate_exactly():
    cfg = ReconConfig.paper(**SHORT)
    seeds = [2, 11]
    r = run_benchmark(["analytic"], group="uav", seeds=seeds, progress=False, overrides=SHORT)
    ref = [metrics.summarize(ro) for ro in simulate_batch(cfg, seeds=seeds)]
    for row, m in zip(r.episodes, ref, strict=True):
        for key in bm.METRICS:
            if key in m:
                assert row[key] == m[key], key
    # The same through module:callable (the reference policy class, called with config). It
    # acts from the float32 API observations, the autopilot from float64 ones: the same
    # episodes up to float32 rounding; the UGVs (on autopilot, blind to the UAVs) exactly.
    r2 = run_benchmark(
        ["recon_env.task.controllers:UAVReferencePolicy"],
        group="uav",
        seeds=seeds,
        progress=False,
        overrides=SHORT,
    )
    for a, b in zip(r.episodes, r2.episodes, strict=True):
        for key in bm.METRICS:
            if key in bm.TIMING_COLUMNS:
                continue
            if key.startswith("ugv") or key == "return_ugv":
                assert a[key] == b[key], key
            else:
                assert b[key] == pytest.approx(a[key], rel=1e-5), key


class _Recorder:
    """A UAV policy that flies zero rates and keeps every observation batch it is given."""

    group = "uav"

    def __init__(self):
        self.seen = []

    def predict(self, obs):
        self.seen.append(np.array(obs))
        return np.zeros((obs.shape[0], 1))


def test_policies_act_from_the_api_observations():
    """One convention: float32, clipped into the Box, as every API returns them."""
    from recon_env.task.hooks import OnBoardObservation
    from recon_env.task.team import BatchedTeam

    cfg = ReconConfig.paper(**SHORT)
    rec = _Recorder()
    r = run_benchmark({"rec": rec}, group="uav", seeds=[0, 3], progress=False, overrides=SHORT)
    box = OnBoardObservation().spaces(cfg)["uav"]
    low, high = box.low.astype(np.float32), box.high.astype(np.float32)
    probe, steps = rec.seen[0], rec.seen[1:]  # the check before the episodes, then each step
    assert len(steps) == cfg.episode_steps
    M, D = cfg.n_uav, box.shape[0]
    assert probe.shape == (M, D) and all(o.shape == (2 * M, D) for o in steps)
    for obs in rec.seen:
        assert obs.dtype == np.float32
        assert np.all((obs >= low) & (obs <= high))
    # The first batch is the API observation at reset of seeds 0 and 3, stacked (B * M, D).
    team = BatchedTeam(cfg, 2, learners=("uav",), observation_dtype=np.float32)
    team.reset([np.random.default_rng(0), np.random.default_rng(3)])
    np.testing.assert_array_equal(steps[0], team.api_observations()["uav"].reshape(2 * M, D))
    np.testing.assert_array_equal(probe, steps[0][:M])
    # Zero rates: the same episodes as the built-in zero policy.
    z = run_benchmark(["zero"], group="uav", seeds=[0, 3], progress=False, overrides=SHORT)
    assert _strip(r.episodes) == [e | {"policy": "rec"} for e in _strip(z.episodes)]


def test_returns_of_both_groups():
    kw = {"group": "uav", "seeds": [1, 2], "progress": False, "overrides": SHORT}
    r = run_benchmark(["analytic", "zero"], **kw)
    rows = {(e["policy"], e["seed"]): e for e in r.episodes}
    for seed in (1, 2):
        a, z = rows["analytic", seed], rows["zero", seed]
        # the UGVs fly their reference controller in both (and do not see the UAVs)
        assert a["return_ugv"] == z["return_ugv"] and a["return_ugv"] < 0
        assert a["return_uav"] > z["return_uav"]
    # the UAV reward alone: no UGV return (n/a), the UAV returns unchanged
    only = run_benchmark(["analytic", "zero"], reward_fn="uav_orbit", **kw)
    for e, ref in zip(only.episodes, r.episodes, strict=True):
        assert e["return_ugv"] is None
        assert e["return_uav"] == pytest.approx(ref["return_uav"], rel=1e-12)
    assert only.summary["paper"]["zero"]["return_ugv"].n == 0


def _strip(episodes):
    return [{k: v for k, v in e.items() if k not in bm.TIMING_COLUMNS} for e in episodes]


@pytest.mark.slow
def test_benchmark_is_deterministic_and_fair():
    kw = {"group": "uav", "progress": False, "overrides": SHORT, "scenarios": ("paper", "latency")}
    a = run_benchmark(["analytic", "zero", "random"], seeds=[4, 7], **kw)
    b = run_benchmark(["analytic", "zero", "random"], seeds=[4, 7], **kw)
    assert _strip(a.episodes) == _strip(b.episodes)
    for scen in a.scenarios:
        for p in a.policies:
            for name in a.timeseries[scen][p]:
                np.testing.assert_array_equal(
                    a.timeseries[scen][p][name], b.timeseries[scen][p][name]
                )
    # Common random numbers: a seed's episode does not depend on the batch it ran in.
    alone = run_benchmark(["random", "zero"], seeds=[7], **kw)
    by_key = {(e["policy"], e["scenario"], e["seed"]): e for e in _strip(a.episodes)}
    for e in _strip(alone.episodes):
        assert e | {"batch_size": 2} == by_key[e["policy"], e["scenario"], 7] | {"batch_size": 2}
    # Same initial conditions for every policy: the UAV error at k = 0 is the same.
    ts = a.timeseries["paper"]
    assert ts["analytic"]["uav_radius_error"][0] == ts["zero"]["uav_radius_error"][0]
    assert ts["zero"]["uav_radius_error"][0] == ts["random"]["uav_radius_error"][0]


# ------------------------------------------------------------------ outputs
@pytest.mark.slow
def test_output_files(tmp_path):
    out = tmp_path / "bench"
    policies, scenarios, seeds = ["analytic", "random"], ["paper", "ring"], [0, 5]
    r = run_benchmark(
        policies,
        group="uav",
        seeds=seeds,
        scenarios=scenarios,
        out=out,
        progress=False,
        overrides={"episode_steps": 150},
    )
    names = {p.name for p in r.files}
    expected = {"results.md", "results.csv", "results.json"}
    expected |= {f"box_{s}.png" for s in scenarios} | {f"timeseries_{s}.png" for s in scenarios}
    assert names == expected
    for s in scenarios:
        for kind in ("box", "timeseries"):
            data = (out / f"{kind}_{s}.png").read_bytes()
            assert data.startswith(PNG_SIGNATURE) and len(data) > 5000
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(policies) * len(scenarios) * len(seeds)
    combos = {(row["policy"], row["scenario"], int(row["seed"])) for row in rows}
    assert combos == {(p, s, x) for p in policies for s in scenarios for x in seeds}
    assert set(rows[0]) == set(bm.EPISODE_COLUMNS)
    assert all(float(row["uav_on_orbit_fraction"]) >= 0 for row in rows)
    data = json.loads((out / "results.json").read_text())
    assert len(data["episodes"]) == len(rows)
    assert data["seeds"] == seeds and data["group"] == "uav"
    assert set(data["summary"]) == set(scenarios)
    st = data["summary"]["ring"]["random"]["uav_radius_error_mean"]
    vals = [e["uav_radius_error_mean"] for e in data["episodes"]]
    vals = [
        v
        for v, e in zip(vals, data["episodes"], strict=True)
        if (e["policy"], e["scenario"]) == ("random", "ring")
    ]
    assert st["mean"] == pytest.approx(np.mean(vals)) and st["n"] == 2
    assert st["ci95_half_width"] == pytest.approx(
        t_ppf(0.975, 1) * np.std(vals, ddof=1) / math.sqrt(2)
    )
    md = (out / "results.md").read_text()
    assert "### paper" in md and "### ring" in md
    assert "| metric | | analytic | random |" in md
    assert md.count("**") >= 2  # best values in bold
    assert r.markdown() in md


def test_cli_benchmark_prints_table(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["benchmark", "--policies", "analytic,zero", "--group", "ugv", "--seeds", "3,8"]
    argv += ["--scenarios", "paper,no-compensation", "--steps", "100", "--out", str(out)]
    assert main([*argv, "--no-progress", "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "| UGV convergence step [step] |" in text and "### no-compensation" in text
    assert "recon-env benchmark --policies analytic,zero --group ugv --seeds 3,8" in text
    with (out / "results.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 2 * 2 * 2
    assert not list(out.glob("*.png"))


def test_parse_seeds():
    assert bm.parse_seeds("3") == [0, 1, 2]
    assert bm.parse_seeds("3,5,8") == [3, 5, 8]
    assert bm.parse_seeds("5,") == [5]
    assert bm.parse_seeds("100-103") == [100, 101, 102, 103]
    for bad in ("x", "0", "5-2"):
        with pytest.raises(BenchmarkError):
            bm.parse_seeds(bad)


# ------------------------------------------------------------------ errors before episodes
def test_missing_policy_file_fails_before_any_episode(tmp_path, monkeypatch, capsys):
    _no_episodes(monkeypatch)
    missing = tmp_path / "nope.zip"
    with pytest.raises(BenchmarkError, match="does not exist"):
        run_benchmark(["analytic", str(missing)], seeds=2, progress=False)
    out = tmp_path / "out"
    rc = main(["benchmark", "--policies", f"analytic,{missing}", "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "nope.zip" in err and "does not exist" in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("policies", "scenarios", "message"),
    [
        (["analytic", "bogus"], ("paper",), "unknown policy 'bogus'"),
        (["analytic"], ("paper", "nowhere"), "unknown scenario"),
        (["analytic", "analytic"], ("paper",), "repeated policy name"),
        (["no_such_module_xyz:make"], ("paper",), "cannot import"),
        (["recon_env.task.controllers:Nothing"], ("paper",), "has no attribute"),
        # a UGV policy offered for the UAVs (its .group says so)
        (["recon_env.task.controllers:UGVReferencePolicy"], ("paper",), "not a uav policy"),
    ],
)
def test_bad_policies_fail_before_any_episode(monkeypatch, policies, scenarios, message):
    _no_episodes(monkeypatch)
    with pytest.raises(BenchmarkError, match=message):
        run_benchmark(policies, group="uav", seeds=2, scenarios=scenarios, progress=False)


def test_not_a_zip_fails_clearly(tmp_path, monkeypatch):
    _no_episodes(monkeypatch)
    bad = tmp_path / "broken.zip"
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(BenchmarkError, match="not a zip file"):
        run_benchmark([str(bad)], seeds=1, progress=False)


# ------------------------------------------------------------------ SB3 model files
def _tiny_model(group: str, path: Path, algo: str = "PPO", vecnormalize: bool = False):
    """An untrained SB3 model with the spaces of ``group`` on the paper preset."""
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    import stable_baselines3 as sb3
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from recon_env.task.hooks import OnBoardObservation

    box = OnBoardObservation().spaces(ReconConfig.paper())[group]

    class Env(gym.Env):
        observation_space = gym.spaces.Box(
            box.low.astype(np.float32), box.high.astype(np.float32), dtype=np.float32
        )
        action_space = gym.spaces.Box(-1.0, 1.0, ({"ugv": 2, "uav": 1}[group],), np.float32)

        def reset(self, seed=None, options=None):
            return np.zeros(self.observation_space.shape, np.float32), {}

        def step(self, action):
            return np.zeros(self.observation_space.shape, np.float32), 0.0, False, False, {}

    kwargs = {"n_steps": 8, "batch_size": 8} if algo == "PPO" else {}
    model = getattr(sb3, algo)("MlpPolicy", Env(), device="cpu", seed=0, **kwargs)
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(str(path))
    vn = None
    if vecnormalize:
        vn = VecNormalize(DummyVecEnv([Env]))
        vn.obs_rms.mean = np.linspace(-1.0, 1.0, box.shape[0])
        vn.obs_rms.var = np.full(box.shape[0], 4.0)
        vn.save(str(path.with_name("vecnormalize.pkl")))
    return model, vn


@pytest.mark.slow
def test_sb3_model_of_the_wrong_group_fails_before_any_episode(tmp_path, monkeypatch):
    path = tmp_path / "ugv_model.zip"
    _tiny_model("ugv", path)
    _no_episodes(monkeypatch)
    with pytest.raises(BenchmarkError, match=r"matches the ugv group \(use --group ugv\)"):
        run_benchmark(
            ["analytic", str(path)], group="uav", seeds=2, progress=False, trust_pickle=True
        )
    # The UAV spaces of another team size do not fit either.
    uav = tmp_path / "uav" / "model.zip"
    _tiny_model("uav", uav)
    with pytest.raises(BenchmarkError, match="M = 8 UAVs"):
        run_benchmark(
            [str(uav)], group="uav", seeds=1, scenarios=("large",), progress=False,
            trust_pickle=True,
        )  # fmt: skip


@pytest.mark.slow
def test_sb3_model_runs_with_its_algorithm_and_vecnormalize(tmp_path):
    path = tmp_path / "sac" / "model.zip"
    model, vn = _tiny_model("uav", path, algo="SAC", vecnormalize=True)
    with pytest.raises(BenchmarkError, match=r"pickled entries.*--trust-pickle"):
        bm.resolve_policy(f"learned={path}")
    pol = bm.resolve_policy(f"learned={path}", trust_pickle=True)
    assert pol.name == "learned" and pol.payload.metadata["algorithm"] == "SAC"
    assert pol.payload.obs_norm is not None
    cfg = ReconConfig.paper(**SHORT)
    obs = np.random.default_rng(0).uniform(-1, 1, size=(6, 24))
    act = pol.actor(cfg, "uav", [0])(obs)
    space = model.observation_space  # the actor clips into it, as the environments do
    seen = np.clip(obs, space.low, space.high).astype(np.float32)
    expected, _ = model.predict(vn.normalize_obs(seen), deterministic=True)
    # [-1, 1] box: normalized; the numpy forward equals torch's to float32 rounding
    np.testing.assert_allclose(act, expected * cfg.omega_max, rtol=1e-5, atol=1e-3)
    r = run_benchmark(
        ["analytic", f"learned={path}"], group="uav", seeds=2, progress=False, overrides=SHORT,
        trust_pickle=True,
    )  # fmt: skip
    assert [e["policy"] for e in r.episodes] == ["analytic", "analytic", "learned", "learned"]
    ppo = tmp_path / "ppo" / "model.zip"
    _tiny_model("uav", ppo, algo="PPO")
    assert bm.resolve_policy(str(ppo), trust_pickle=True).payload.metadata["algorithm"] == "PPO"


def test_pickles_are_refused_unless_trusted_and_hostile_ones_never_run(
    tmp_path, monkeypatch, hostile_pickle
):
    _no_episodes(monkeypatch)
    path = tmp_path / "run" / "model.zip"
    _tiny_model("uav", path)
    marker = tmp_path / "marker"
    (path.parent / "vecnormalize.pkl").write_bytes(hostile_pickle(marker))
    with pytest.raises(BenchmarkError, match="--trust-pickle"):
        run_benchmark([str(path)], seeds=1, progress=False)
    with pytest.raises(BenchmarkError, match="--trust-pickle"):
        run_benchmark([str(path.parent)], seeds=1, progress=False)  # the run folder
    # trusted, the pickle is still refused before it runs: it is not a VecNormalize
    with pytest.raises(BenchmarkError, match="not a VecNormalize pickle"):
        run_benchmark([str(path)], seeds=1, progress=False, trust_pickle=True)
    out = tmp_path / "out"
    assert main(["benchmark", "--policies", str(path), "--out", str(out)]) == 2
    assert main(["benchmark", "--policies", str(path), "--trust-pickle", "--out", str(out)]) == 2
    assert not marker.exists() and not out.exists()


def test_policy_folders_and_the_shipped_policy_by_name(tmp_path, capsys):
    from recon_env.policies.policy_file import load_policy

    shipped = bm.pretrained_folder("pretrained")
    assert shipped is not None and (shipped / "policy.json").is_file()
    assert bm.pretrained_folder("../../etc") is None and bm.pretrained_folder("nothing") is None
    pol = bm.resolve_policy("pretrained")
    assert (pol.name, pol.kind, pol.payload.group) == ("pretrained", "learned", "uav")
    folder = load_policy(shipped).save(tmp_path / "copy")  # a policy folder given by path
    copy = bm.resolve_policy(f"mine={folder}")
    assert copy.name == "mine" and copy.kind == "learned"
    cfg = ReconConfig.paper(**SHORT)
    obs = np.random.default_rng(0).uniform(-1, 1, size=(8, 24)).astype(np.float32)
    a, b = pol.actor(cfg, "uav", [0])(obs), copy.actor(cfg, "uav", [0])(obs)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a).max() <= cfg.omega_max and a.shape == (8, 1)
    assert "use --group uav" in pol.fits(cfg, "ugv")
    assert pol.fits(cfg, "uav") is None
    out = tmp_path / "out"
    rc = main([
        "benchmark", "--policies", f"analytic,pretrained,mine={folder}", "--seeds", "1",
        "--steps", "50", "--no-progress", "--no-plots", "--out", str(out),
    ])  # fmt: skip
    assert rc == 0
    rows = json.loads((out / "results.json").read_text())["episodes"]
    by = {r["policy"]: r for r in rows}
    assert by["pretrained"]["uav_radius_error_mean"] == by["mine"]["uav_radius_error_mean"]


class _Transposed:
    """A UAV policy answering (1, rows) for rows observations: the right size, wrong shape."""

    def predict(self, obs):
        return np.zeros((1, obs.shape[0]))


def test_actions_of_the_wrong_shape_fail_before_any_episode(monkeypatch):
    _no_episodes(monkeypatch)
    with pytest.raises(BenchmarkError, match=r"shape \(1, 4\) for 4 observations"):
        run_benchmark({"t": _Transposed()}, group="uav", seeds=2, progress=False)


@pytest.mark.slow
def test_the_benchmark_does_not_import_the_cli():
    """No import cycle: recon_env.cli imports the benchmark's subcommand, never the reverse."""
    import subprocess
    import sys

    code = (
        "import sys, recon_env.eval.benchmark, recon_env.eval.overrides; "
        "assert 'recon_env.cli' not in sys.modules, 'recon_env.cli was imported'"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


# ------------------------------------------------------------------ spec names and paths
def _one_line_error(capsys, argv):
    """Run the CLI; returns (exit status, its one stderr line)."""
    rc = main(["benchmark", *argv])
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return rc, err


def _copy_policy(src: Path, dest: Path) -> Path:
    dest.mkdir(parents=True)
    for f in ("policy.json", "weights.safetensors"):
        (dest / f).write_bytes((src / f).read_bytes())
    return dest


def test_a_shipped_name_shadowed_by_a_folder_here_is_refused(tmp_path, monkeypatch, capsys):
    """``uav-robust`` with ./uav-robust a policy folder of the user's: refused, both named;
    ./uav-robust is the folder, pretrained:uav-robust the shipped policy (also for
    ``pretrained`` itself, and under NAME= and +shield)."""
    _no_episodes(monkeypatch)
    monkeypatch.chdir(tmp_path)
    mine = bm.pretrained_folder("ugv-flock")  # another policy, so the two differ
    for name in ("uav-robust", "pretrained"):
        _copy_policy(mine, tmp_path / name)
        for spec in (name, f"x={name}", f"{name}+shield"):
            with pytest.raises(BenchmarkError, match="ambiguous") as err:
                bm.resolve_policy(spec)
            assert str(tmp_path / name) in str(err.value)
            assert str(bm.pretrained_folder(name)) in str(err.value)
        assert bm.resolve_policy(f"./{name}").payload.group == "ugv"
        assert bm.resolve_policy(f"path:{name}").payload.group == "ugv"
        shipped = bm.resolve_policy(f"pretrained:{name}")
        assert (shipped.name, shipped.payload.group) == (name, "uav")
    rc, err = _one_line_error(capsys, ["--policies", "uav-robust", "--out", "o"])
    assert rc == 2 and "ambiguous" in err and "pretrained:uav-robust" in err
    assert not (tmp_path / "o").exists()


def test_paths_with_plus_and_equals_are_named_with_path_prefix(tmp_path, monkeypatch, capsys):
    _no_episodes(monkeypatch)
    monkeypatch.chdir(tmp_path)
    src = bm.pretrained_folder("uav-robust")
    for name in ("run+1", "lr=3e-4", "runs/2026-01-01T00:00+01:00", "a+b=c"):
        _copy_policy(src, tmp_path / name)
        pol = bm.resolve_policy(f"path:{name}")
        assert (pol.kind, pol.name) == ("learned", Path(name).name)
        named = bm.resolve_policy(f"mine=path:{name}")
        assert (named.name, named.kind) == ("mine", "learned")
        shielded = bm.resolve_policy(f"path:{name}+shield")
        assert shielded.kind == "shielded" and shielded.parts[0].name == Path(name).name
        if "/" not in name:  # the bare spelling is ambiguous: refused, naming both
            with pytest.raises(BenchmarkError, match=rf"ambiguous.*path:{re.escape(name)}"):
                bm.resolve_policy(name)
    assert bm.resolve_policy("./lr=3e-4").name == "lr=3e-4"  # a path: not NAME=SPEC
    with pytest.raises(BenchmarkError, match="does not exist"):
        bm.resolve_policy("path:run+2")
    with pytest.raises(BenchmarkError, match="needs a path"):
        bm.resolve_policy("path:")
    rc, err = _one_line_error(capsys, ["--policies", "run+1", "--out", "o"])
    assert rc == 2 and "path:run+1" in err


def test_a_policy_json_spec_is_labelled_by_its_folder(tmp_path, monkeypatch):
    src = bm.pretrained_folder("uav-robust")
    folder = _copy_policy(src, tmp_path / "runs" / "best")
    assert bm.resolve_policy(str(folder / "policy.json")).name == "best"
    assert bm.resolve_policy(str(folder) + "/").name == "best"
    monkeypatch.chdir(folder)
    assert bm.resolve_policy("policy.json").name == "best"
    assert bm.resolve_policy(".").name == "best"


def test_shield_comes_once_and_last_and_keeps_the_spec(capsys, tmp_path):
    for spec in ("x+shield+shield", "analytic+shield+zero", "shield+analytic", "shield"):
        with pytest.raises(BenchmarkError, match=r"once, last|wraps a policy"):
            bm.resolve_policy(spec)
    with pytest.raises(BenchmarkError, match=r"analytic\+zero\+shield"):
        bm.resolve_policy("analytic+shield+zero")
    pol = bm.resolve_policy("analytic+zero+shield")
    assert (pol.name, pol.spec, pol.kind) == ("analytic+zero+shield", "analytic+zero+shield",
                                             "shielded")  # fmt: skip
    rc, err = _one_line_error(capsys, ["--policies", "a+shield+zero", "--out", str(tmp_path)])
    assert rc == 2 and "once, last" in err


@pytest.mark.parametrize(
    "spec", [".x:y", ":y", "x:", "..x:y", "os:", "os:.path", "os:path..join", "a b:c", "1x:y"]
)
def test_malformed_module_callable_is_one_line(spec, capsys, tmp_path):
    with pytest.raises(BenchmarkError, match="module:callable needs an absolute dotted"):
        bm.resolve_policy(spec)
    rc, err = _one_line_error(capsys, ["--policies", spec, "--out", str(tmp_path / "o")])
    assert rc == 2 and "module:callable" in err and not (tmp_path / "o").exists()


def test_a_module_that_fails_to_import_is_named(tmp_path, monkeypatch):
    (tmp_path / "broken_policy_mod.py").write_text("raise RuntimeError('boom at import')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(BenchmarkError, match="importing 'broken_policy_mod' failed: Runtime"):
        bm.resolve_policy("broken_policy_mod:policy")
    with pytest.raises(BenchmarkError, match="cannot import 'no_such_mod_xyz'"):
        bm.resolve_policy("no_such_mod_xyz:policy")


def test_a_delay_aware_policy_beyond_its_window_is_refused_by_name(capsys, tmp_path):
    """actuation_latency 6 (7) is beyond the 5 commands in flight a delay-aware policy sees:
    "cannot act for the uav group of scenario ..." before any episode, one line."""
    out = tmp_path / "o"
    rc, err = _one_line_error(capsys, [
        "--policies", "uav-robust", "--set", "actuation_latency=6", "--seeds", "1", "--out",
        str(out),
    ])  # fmt: skip
    assert rc == 2 and "cannot act for the uav group of scenario 'paper'" in err
    assert "actuation_latency 6" in err and not out.exists()
    with pytest.raises(BenchmarkError, match=r"'uav-robust\+shield'.* scenario 'latency-2'"):
        run_benchmark(
            "analytic,uav-robust+shield", seeds=1, scenarios=("latency-2",),
            overrides={"actuation_latency": 7}, progress=False,
        )  # fmt: skip


@pytest.mark.parametrize("out", ["/proc/self/x", "/proc/self/x/y", "/dev/null/x", ""])
def test_out_is_checked_writable_before_any_episode(out, monkeypatch, capsys, tmp_path):
    _no_episodes(monkeypatch)
    monkeypatch.chdir(tmp_path)
    rc, err = _one_line_error(capsys, ["--policies", "analytic", "--seeds", "1", "--out", out])
    assert rc == 2 and ("--out" in err or "out '" in err)
    assert list(tmp_path.iterdir()) == []  # nothing written here (an empty --out is not '.')
    if out:
        with pytest.raises(BenchmarkError, match="cannot write the results there"):
            run_benchmark("analytic", seeds=1, out=out, progress=False)


class _FailsInEpisode:
    """A UAV policy that answers the probe, then fails at its first episode step."""

    calls = 0

    def predict(self, obs):
        type(self).calls += 1
        if type(self).calls > 1:
            raise RuntimeError("policy failed mid-run")
        return np.zeros((obs.shape[0], 1))


def test_folders_created_for_out_are_removed_when_the_run_fails(tmp_path):
    out = tmp_path / "new" / "results"
    with pytest.raises(RuntimeError, match="mid-run"):
        run_benchmark({"bad": _FailsInEpisode()}, seeds=1, out=out, progress=False,
                      overrides={"episode_steps": 5})  # fmt: skip
    assert list(tmp_path.iterdir()) == []
    existing = tmp_path / "kept"
    existing.mkdir()
    _FailsInEpisode.calls = 0
    with pytest.raises(RuntimeError, match="mid-run"):
        run_benchmark({"bad": _FailsInEpisode()}, seeds=1, out=existing, progress=False,
                      overrides={"episode_steps": 5})  # fmt: skip
    assert existing.is_dir() and list(existing.iterdir()) == []


def test_a_misspelt_policy_lists_the_shipped_names(capsys, tmp_path):
    from recon_env.policies.policy_file import shipped_policies

    for typo, guess in (("uav-robst", "uav-robust"), ("ugv-flok", "ugv-flock")):
        rc, err = _one_line_error(capsys, ["--policies", typo, "--out", str(tmp_path / "o")])
        assert rc == 2 and f"did you mean {guess!r}" in err
        assert all(name in err for name in shipped_policies())
