"""The training script (tiny budgets), the evaluation helper and the pretrained UAV policy."""

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from test_pretrained_learned import METRICS as SHIPPED_METRICS
from test_pretrained_learned import TOLERANCE as SHIPPED_TOLERANCE

from baselines import UAVReferencePolicy
from baselines.learned import LearnedPolicy, PretrainedUAVPolicy, uav_body_features
from recon_env import ReconConfig, simulate_batch
from recon_env.eval import metrics
from recon_env.task.observations import OnBoardObserver
from training import train as train_mod
from training.evaluate import (
    aggregate,
    evaluate_policy_on_seeds,
    format_table,
)
from training.sb3_config import TrainConfig

ROOT = Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "baselines" / "pretrained" / "uav-ppo"

TINY = {
    "n_envs": 1,
    "total_timesteps": 1536,
    "n_steps": 64,
    "batch_size": 64,
    "n_epochs": 2,
    "learning_starts": 256,
    "sac_batch_size": 64,
    "eval_freq": 768,
    "eval_steps": 40,
    "eval_seeds": (1000, 1001),
    "checkpoint_freq": 768,
    "progress_bar": False,
    "net_arch": (16, 16),
}


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ppo", "sac"])
@pytest.mark.parametrize("group", ["uav", "ugv"])
def test_tiny_training_saves_loads_predicts(tmp_path, group, algo):
    tc = TrainConfig(group=group, algo=algo, seed=3, **TINY)
    info = train_mod.train(tc, tmp_path)
    assert info["timesteps"] >= tc.total_timesteps
    for name in ("model.zip", "config.json", "versions.json", "train_info.json"):
        assert (tmp_path / name).exists(), name
    for name in ("policy.json", "weights.safetensors", "vecnormalize.json"):
        assert (tmp_path / name).exists(), name
    assert not list(tmp_path.rglob("*.pkl"))  # new runs write no pickle
    assert list((tmp_path / "checkpoints").glob("model_*_steps.zip"))
    assert list((tmp_path / "checkpoints").glob("model_vecnormalize_*_steps.json"))
    assert list((tmp_path / "tb").rglob("events.out.tfevents*"))
    assert TrainConfig.from_json(tmp_path / "config.json") == tc
    versions = json.loads((tmp_path / "versions.json").read_text())
    assert {"python", "numpy", "torch", "stable_baselines3", "gymnasium", "pettingzoo"} <= set(
        versions
    )
    rows = [json.loads(x) for x in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    assert {r["controller"] for r in rows} == {"learned", "analytic"}
    assert {r["seed"] for r in rows} == {1000, 1001}
    assert (tmp_path / "evaluations.csv").read_text().startswith("timesteps,controller,seed")
    policy = LearnedPolicy.load(tmp_path)
    cfg = ReconConfig.paper()
    core_obs = getattr(OnBoardObserver(cfg), group)
    sim = simulate_batch(cfg, seeds=[0], steps=0)  # noqa: F841  (builds nothing heavier)
    from recon_env.sim.core import ReconCore

    core = ReconCore(cfg, 2)
    core.reset([np.random.default_rng(s) for s in (0, 1)])
    obs = core_obs(core).astype(np.float32)  # (2, n, D)
    act, state = policy.predict(obs, deterministic=True)
    dim = 1 if group == "uav" else 2
    assert state is None and act.shape == (*obs.shape[:2], dim) and act.dtype == np.float32
    bound = cfg.omega_max if group == "uav" else cfg.alpha_max
    assert np.all(np.abs(act) <= bound)
    # the numpy forward computes every row alone, in a fixed order (recon_env.sim.kernels.mlp): a
    # row alone, the (2, n, D) batch and the flat (2n, D) one give the same bits
    act1, _ = policy.predict(obs[0, 0])
    np.testing.assert_array_equal(act1, act[0, 0])
    # the numpy policy acts like the SB3 model it was saved from (torch, its VecNormalize)
    from recon_env.policies.sb3_run import read_vecnormalize_json
    from recon_env.task.body_frame import OBS_TRANSFORMS, observation_limits
    from training.sb3_config import load_model

    model = load_model(algo, tmp_path / "model.zip")  # our own archive, just written
    stats = read_vecnormalize_json(tmp_path / "vecnormalize.json")
    flat = obs.reshape(-1, obs.shape[-1])
    seen = np.clip(
        OBS_TRANSFORMS[tc.observation](group, flat, cfg),
        *observation_limits(tc.observation, group, cfg),
    )
    mean, var = (np.asarray(stats["obs_rms"][k]) for k in ("mean", "var"))
    normed = np.clip((seen - mean) / np.sqrt(var + stats["epsilon"]), -10, 10)
    sb3_act, _ = model.predict(normed.astype(np.float32), deterministic=True)
    unit = LearnedPolicy.load(tmp_path, cfg, normalize_actions=True)
    # numpy against torch: benchmarks/cpu_spread.py measured max |diff| <= 9e-8 (an ulp or two
    # of float32) under every CPU dispatch setting it tries (ATEN_CPU_CAPABILITY=default,
    # MKL_CBWR, MKL_ENABLE_INSTRUCTIONS, NPY_DISABLE_CPU_FEATURES, OPENBLAS_CORETYPE): 2e-6 is
    # 20 times that, and a wrong normalization or weight moves actions by 1e-2 and more
    np.testing.assert_allclose(unit.predict(flat)[0], sb3_act, atol=2e-6)
    # the physical actions are the normalized ones times the bound, in float64, rounded once
    # to float32 (MLPPolicy._actions), from the same network bits: exactly
    scaled = (unit.predict(flat)[0].astype(np.float64) * bound).astype(np.float32)
    np.testing.assert_array_equal(scaled, act.reshape(-1, dim))


@pytest.mark.slow
def test_resume_continues_the_step_counter(tmp_path):
    tc = TrainConfig(group="uav", algo="ppo", seed=0, **{**TINY, "eval_freq": 0})
    train_mod.train(tc, tmp_path)
    ckpt = tmp_path / "checkpoints" / "model_768_steps.zip"
    assert ckpt.exists()
    info = train_mod.train(tc.replace(total_timesteps=2560), tmp_path, resume=ckpt)
    assert info["start_timesteps"] == 768
    assert info["timesteps"] >= 2560
    assert info["timesteps"] - 768 < 2560  # continued, not restarted
    assert (tmp_path / "checkpoints" / "model_2304_steps.zip").exists()


@pytest.mark.slow
def test_cli_main_and_config_files(tmp_path):
    for path in sorted((ROOT / "training" / "configs").glob("*.json")):
        if "mappo" in path.stem or "ippo" in path.stem:  # training.marl's (tests/test_marl.py)
            continue
        tc = TrainConfig.from_json(path)
        assert path.stem.startswith(f"{tc.group}_{tc.algo}")
    rc = train_mod.main(
        [
            "--config",
            str(ROOT / "training" / "configs" / "ugv_ppo_paper.json"),
            "--total-timesteps",
            "700",
            "--n-envs",
            "1",
            "--seed",
            "5",
            "--out",
            str(tmp_path / "run"),
            "--no-progress-bar",
            "--set",
            "n_steps=50",
            "--set",
            "batch_size=70",
            "--set",
            "eval_freq=0",
            "--set",
            "checkpoint_freq=0",
        ]
    )
    assert rc == 0
    saved = TrainConfig.from_json(tmp_path / "run" / "config.json")
    assert (saved.group, saved.seed, saved.n_steps, saved.total_timesteps) == ("ugv", 5, 50, 700)
    assert saved.run_name() == "ugv_ppo_seed5"
    with pytest.raises(ValueError, match="unknown fields"):
        TrainConfig.from_dict({"learning_rat": 1.0})
    with pytest.raises(ValueError, match="algo"):
        TrainConfig(algo="dqn")


def test_evaluation_matches_metrics_and_reference_policy():
    cfg = ReconConfig.paper(episode_steps=200)
    seeds = [1000, 1001]
    analytic = evaluate_policy_on_seeds("analytic", "uav", seeds, cfg)
    assert analytic[0] == metrics.summarize(simulate_batch(cfg, seeds=[1000])[0])
    assert isinstance(analytic[0]["uav_near_miss_count"], int)
    # the reference policy flown through the team: the same episodes up to float32 rounding
    ref = evaluate_policy_on_seeds(
        UAVReferencePolicy(cfg, normalize_actions=True), "uav", seeds, cfg
    )
    for a, b in zip(analytic, ref, strict=True):
        assert a["ugv_min_distance"] == b["ugv_min_distance"]  # UGVs do not see the UAVs
        assert b["uav_radius_error_final"] == pytest.approx(a["uav_radius_error_final"], abs=0.02)
    agg = aggregate(ref, "uav")
    assert agg["uav_min_separation"] == min(r["uav_min_separation"] for r in ref)
    table = format_table(ref, analytic, "uav")
    assert table.count("\n") == 2 + len(seeds)
    run = simulate_batch(cfg, seeds=[1016])[0]
    misses = metrics.summarize(run)["uav_near_miss_count"]
    assert misses == 0 or metrics.uav_separation(run.uav_pos).min() < 0.1


def test_body_features_are_rotation_invariant():
    cfg = ReconConfig.paper()
    core_cls = __import__("recon_env.sim.core", fromlist=["ReconCore"]).ReconCore
    core = core_cls(cfg, 1)
    core.reset([np.random.default_rng(0)])
    obs = OnBoardObserver(cfg).uav(core)
    f = uav_body_features(obs, cfg)
    # rotate every world vector of the observation by the same angle
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[c, -s], [s, c]])
    from recon_env.task.observations import uav_layout

    lay = uav_layout(cfg)
    r = obs.copy()
    for name in ("delta", "delta_prev", "heading", "dc", "other_pos", "other_vel"):
        v = r[..., lay[name]].reshape(*r.shape[:-1], -1, 2)
        r[..., lay[name]] = (v @ rot.T).reshape(*r.shape[:-1], -1)
    np.testing.assert_allclose(uav_body_features(r, cfg), f, atol=1e-9)


# ---------------------------------------------------------------------- pretrained policy
#: How far the shipped policy's metrics may move from its recorded evaluation: the rule of the
#: other shipped policies' reproduction test (tests/test_pretrained_learned.py, from the spread
#: benchmarks/cpu_spread.py measured, this policy included: docs/performance.md,
#: "Reproducibility across CPUs"): the policy forward gives the same bits on every x86-64 CPU
#: (recon_env.sim.kernels.mlp), so counts and steps exactly, lengths and fractions to 1e-12.
TOLERANCE = {key: SHIPPED_TOLERANCE[key] for key in SHIPPED_METRICS["uav"]}


def _max_deviation(runs, recorded):
    by_seed = {r["seed"]: r for r in recorded}
    return {k: max(abs(r[k] - by_seed[r["seed"]][k]) for r in runs) for k in TOLERANCE}


@pytest.mark.slow
def test_pretrained_policy_loads_without_pickle_and_reproduces_its_evaluation(monkeypatch):
    import pickle

    import torch

    def forbidden(*a, **k):
        raise AssertionError("the shipped policy must load without unpickling")

    assert not list(PRETRAINED.glob("*.pkl")) and not list(PRETRAINED.glob("*.zip"))
    cfg = ReconConfig.paper()
    with monkeypatch.context() as m:  # loading only (numba's cache unpickles its index)
        for name in ("load", "loads", "Unpickler"):
            m.setattr(pickle, name, forbidden)
        m.setattr(torch, "load", forbidden)
        policy = PretrainedUAVPolicy.load()
        unit = PretrainedUAVPolicy.load(config=cfg, normalize_actions=True)
    report = json.loads((PRETRAINED / "evaluation.json").read_text())
    assert isinstance(policy, PretrainedUAVPolicy) and policy.group == "uav"
    assert policy.metadata["training"]["command"] == report["command"]
    obs = np.zeros((3, 4, OnBoardObserver(cfg).uav_dim), np.float32)
    act, state = policy.predict(obs)
    assert act.shape == (3, 4, 1) and state is None
    assert np.all(np.abs(act) <= cfg.omega_max)
    seeds = report["seeds"][:3]
    assert seeds == [1000, 1001, 1002]
    runs = evaluate_policy_on_seeds(unit, "uav", seeds, cfg)
    dev = _max_deviation(runs, report["learned"])
    assert all(dev[k] <= tol for k, tol in TOLERANCE.items()), dev
    # negative control: without its normalization statistics the same weights fail the check
    unit.obs_norm = None
    broken = _max_deviation(evaluate_policy_on_seeds(unit, "uav", seeds, cfg), report["learned"])
    assert any(broken[k] > tol for k, tol in TOLERANCE.items()), broken
    # and one float32 ulp of one weight moves a metric past the tolerance too
    unit = PretrainedUAVPolicy.load(config=cfg, normalize_actions=True)
    w, b = unit.layers[0]
    w = w.copy()
    w.flat[0] = np.nextafter(w.flat[0], np.float32(np.inf), dtype=w.dtype)
    unit.layers = [(w, b), *unit.layers[1:]]
    nudged = _max_deviation(
        evaluate_policy_on_seeds(unit, "uav", seeds[:1], cfg), report["learned"]
    )
    assert any(nudged[k] > tol for k, tol in TOLERANCE.items()), nudged


def test_the_nominal_policy_has_a_folder_of_its_own_found_by_name(tmp_path, monkeypatch):
    """``uav-ppo`` (and its older name ``pretrained``, the benchmark's spec in the committed
    results) is ``baselines/pretrained/uav-ppo``, like every shipped policy a folder of its own;
    nothing of it is left at the root, and near-miss spellings are not names of it."""
    import baselines.pretrained
    from baselines.learned import PRETRAINED_DIR
    from recon_env.eval.benchmark.policy_specs import resolve_policy
    from recon_env.policies.policy_file import (
        load_policy,
        policy_location,
        pretrained_folder,
        shipped_policies,
    )

    root = ROOT / "baselines" / "pretrained"
    assert PRETRAINED_DIR == PRETRAINED == baselines.pretrained.PATH == root / "uav-ppo"
    assert not list(root.glob("*.json")) and not list(root.glob("*.safetensors"))
    for spec in ("uav-ppo", "pretrained", "pretrained:uav-ppo", "pretrained:pretrained"):
        assert policy_location(spec) == PRETRAINED, spec
        assert load_policy(spec, normalize_actions=True).metadata["training"]["seed"] == 0
    assert pretrained_folder("uav-ppo") == pretrained_folder("pretrained") == PRETRAINED
    assert {"uav-ppo", "pretrained"} <= set(shipped_policies())
    for spec in ("uav-ppo", "pretrained"):
        pol = resolve_policy(spec)
        assert (pol.name, pol.kind, pol.payload.group) == (spec, "learned", "uav")
    for bad in ("uav-ppo/", "./uav-ppo", "pretrained/uav-ppo", "../pretrained", "Pretrained",
                "PRETRAINED", " uav-ppo", "uav-ppo ", "uav_ppo", "", "pretrained:"):  # fmt: skip
        assert pretrained_folder(bad) is None, bad
    for bad in ("pretrained:uav-ppo/", "pretrained:../uav-ppo", "pretrained:Pretrained"):
        with pytest.raises(ValueError, match="no shipped policy"):
            policy_location(bad)
    # a folder named like the alias in the current directory: the bare name is ambiguous
    load_policy(PRETRAINED).save(tmp_path / "pretrained")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match="ambiguous"):
        policy_location("pretrained")
    assert policy_location("./pretrained") == Path("./pretrained")
    assert policy_location("pretrained:pretrained") == PRETRAINED


def test_policy_loader_fails_clearly_on_bad_files(tmp_path):
    import shutil

    from baselines.learned import PRETRAINED_DIR, PretrainedUAVPolicy

    with pytest.raises(ValueError, match="does not exist"):
        PretrainedUAVPolicy.load(tmp_path / "nothing")
    with pytest.raises(ValueError, match="does not exist"):
        LearnedPolicy.load(tmp_path / "nothing.zip")
    shutil.copy(PRETRAINED_DIR / "config.json", tmp_path)
    (tmp_path / "model.zip").write_bytes(b"not a zip file")
    for trust in (False, True):
        with pytest.raises(ValueError, match=f"{tmp_path / 'model.zip'}: not a zip file"):
            LearnedPolicy.load(tmp_path, trust_pickle=trust)
    five = ReconConfig.paper(d=(0.3, 0.5, 0.7, 0.9, 1.1))  # 5 UAVs: another observation size
    with pytest.raises(ValueError, match=r"policy.json: the policy observes 26 .* gives 32"):
        PretrainedUAVPolicy.load(config=five)


# ---------------------------------------------------------------------- SB3 runs and export
@pytest.fixture(scope="module")
def legacy_run(tmp_path_factory):
    """A tiny run as training.train wrote it before the policy file format: model.zip,
    config.json and vecnormalize.pkl only (plus the policy folder it wrote now, kept aside)."""
    import shutil

    from recon_env.policies.sb3_run import read_vecnormalize_json, restore_vecnormalize

    root = tmp_path_factory.mktemp("runs")
    tc = TrainConfig(
        group="uav",
        algo="ppo",
        seed=1,
        observation="uav_body",
        **{
            **TINY,
            "eval_freq": 0,
            "checkpoint_freq": 0,
            "tensorboard": False,
        },
    )
    train_mod.train(tc, root / "new")
    legacy = root / "legacy"
    legacy.mkdir()
    for name in ("model.zip", "config.json", "versions.json", "train_info.json"):
        shutil.copy(root / "new" / name, legacy / name)
    venv = train_mod.make_env(tc)
    restore_vecnormalize(venv, read_vecnormalize_json(root / "new" / "vecnormalize.json"))
    venv.save(str(legacy / "vecnormalize.pkl"))
    venv.close()
    return root


def _copy_run(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


@pytest.mark.slow
def test_export_of_a_legacy_run_equals_the_policy_the_run_wrote(legacy_run, tmp_path):
    from recon_env.policies.policy_file import load_policy
    from training import export

    with pytest.raises(ValueError, match=r"vecnormalize\.pkl: is a pickle"):
        export.export_run(legacy_run / "legacy", tmp_path / "x")
    assert not (tmp_path / "x").exists()
    assert export.main([str(legacy_run / "legacy"), "--out", str(tmp_path / "x")]) == 2
    rc = export.main([str(legacy_run / "legacy"), "--out", str(tmp_path / "out"), "--trust-pickle"])
    assert rc == 0
    for name in ("policy.json", "weights.safetensors", "config.json", "versions.json"):
        assert (tmp_path / "out" / name).is_file(), name
    ours, theirs = load_policy(tmp_path / "out"), load_policy(legacy_run / "new")
    for (w1, b1), (w2, b2) in zip(ours.layers, theirs.layers, strict=True):
        np.testing.assert_array_equal(w1, w2)
        np.testing.assert_array_equal(b1, b2)
    np.testing.assert_allclose(ours.obs_norm["mean"], theirs.obs_norm["mean"], rtol=1e-12)
    np.testing.assert_allclose(ours.obs_norm["var"], theirs.obs_norm["var"], rtol=1e-12)
    rec = ours.metadata["training"]
    assert rec["seed"] == 1 and rec["timesteps"] >= 1536 and rec["command"]
    assert rec["versions"]["torch"] and rec["num_timesteps"] == rec["timesteps"]
    # a trusted legacy zip loads once, as the same policy
    obs = np.random.default_rng(0).normal(size=(5, theirs.input_dim)).astype(np.float32)
    trusted = LearnedPolicy.load(legacy_run / "legacy" / "model.zip", trust_pickle=True)
    np.testing.assert_allclose(trusted.predict(obs)[0], theirs.predict(obs)[0], rtol=1e-6)
    with pytest.raises(ValueError, match="trust_pickle"):
        LearnedPolicy.load(legacy_run / "legacy" / "model.zip")
    with pytest.raises(ValueError, match="is a policy folder: load that"):
        LearnedPolicy.load(legacy_run / "new" / "model.zip")


@pytest.mark.slow
def test_a_hostile_pickle_beside_a_model_never_runs(legacy_run, tmp_path, hostile_pickle):
    from training import export

    run = _copy_run(legacy_run / "legacy", tmp_path / "run")
    marker = tmp_path / "marker"
    (run / "vecnormalize.pkl").write_bytes(hostile_pickle(marker))
    for call in (
        lambda: LearnedPolicy.load(run),
        lambda: LearnedPolicy.load(run / "model.zip"),
        lambda: export.export_run(run, tmp_path / "out"),
    ):
        with pytest.raises(ValueError, match="trust"):
            call()
        assert not marker.exists()
    # trusted, it is still refused before it runs: it names no class of a VecNormalize
    for call in (
        lambda: LearnedPolicy.load(run, trust_pickle=True),
        lambda: export.export_run(run, tmp_path / "out", trust_pickle=True),
    ):
        with pytest.raises(ValueError, match=r"vecnormalize.pkl: not a VecNormalize pickle"):
            call()
        assert not marker.exists()
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_serialized_entries_of_a_model_zip_are_never_deserialized(
    legacy_run, tmp_path, hostile_pickle
):
    import base64
    import zipfile

    from recon_env.policies.sb3_run import read_sb3_zip
    from training import export

    run = _copy_run(legacy_run / "legacy", tmp_path / "run")
    marker = tmp_path / "marker"
    with zipfile.ZipFile(legacy_run / "legacy" / "model.zip") as src:
        entries = {n: src.read(n) for n in src.namelist()}
    data = json.loads(entries["data"])
    evil = base64.b64encode(hostile_pickle(marker)).decode()
    for key in ("policy_class", "observation_space", "action_space", "lr_schedule"):
        data[key] = {":type:": "<class 'x'>", ":serialized:": evil}
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(run / "model.zip", "w") as dst:
        for n, b in entries.items():
            dst.writestr(n, b)
    plain, state = read_sb3_zip(run / "model.zip")
    assert plain["policy_class"] is None and "action_net.weight" in state
    export.export_run(run, tmp_path / "out", trust_pickle=True)  # only the VecNormalize
    LearnedPolicy.load(run, trust_pickle=True)
    assert not marker.exists()


@pytest.mark.slow
def test_non_vecnormalize_and_truncated_files_are_rejected(legacy_run, tmp_path):
    import collections
    import pickle

    run = _copy_run(legacy_run / "legacy", tmp_path / "run")
    vn = run / "vecnormalize.pkl"
    good = vn.read_bytes()
    cases = {
        "a dict": (vn, pickle.dumps({"mean": [0.0] * 26}), "holds a dict, not a VecNormalize"),
        "another class": (vn, pickle.dumps(collections.OrderedDict()), "not a VecNormalize"),
        "truncated pickle": (vn, good[: len(good) // 2], "cannot unpickle"),
        "truncated zip": (run / "model.zip", None, "model.zip: not a"),
        "truncated config": (run / "config.json", None, "config.json: cannot read"),
    }
    for name, (file, content, message) in cases.items():
        backup = file.read_bytes()
        file.write_bytes(content if content is not None else backup[: len(backup) // 2])
        with pytest.raises(ValueError, match=message) as err:
            LearnedPolicy.load(run, trust_pickle=True)
        assert str(file) in str(err.value), name
        file.write_bytes(backup)
    # a VecNormalize of another observation width
    other = _copy_run(legacy_run / "legacy", tmp_path / "other")
    tc = TrainConfig.from_json(other / "config.json").replace(observation="default")
    venv = train_mod.make_env(tc)
    venv.save(str(other / "vecnormalize.pkl"))
    venv.close()
    with pytest.raises(
        ValueError,
        match=r"vecnormalize.pkl: the normalization statistics have shape \(24,\).*\(26,\)",
    ):
        LearnedPolicy.load(other, trust_pickle=True)


def test_a_foreign_sb3_zip_loads_once_and_only_when_trusted(tmp_path, monkeypatch):
    import stable_baselines3 as sb3

    from recon_env.envs.sb3 import make_vec_env

    cfg = ReconConfig.paper(episode_steps=50)
    venv = make_vec_env("ugv", 1, cfg)
    sb3.PPO("MlpPolicy", venv, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu").save(
        str(tmp_path / "model.zip")
    )  # no config.json beside: not a training.train run
    with pytest.raises(ValueError, match="trust_pickle"):
        LearnedPolicy.load(tmp_path / "model.zip")
    calls = []
    for name in ("PPO", "SAC", "TD3", "A2C", "DDPG"):
        cls = getattr(sb3, name)
        real = cls.load.__func__

        def counted(klass, *a, _real=real, _name=name, **k):
            calls.append(_name)
            return _real(klass, *a, **k)

        monkeypatch.setattr(cls, "load", classmethod(counted))
    policy = LearnedPolicy.load(tmp_path / "model.zip", cfg, trust_pickle=True)
    assert calls == ["PPO"]  # the algorithm from the archive's data keys, loaded once
    assert policy.group == "ugv" and policy.obs_norm is None and policy.activation == "tanh"
    model = sb3.PPO.load(str(tmp_path / "model.zip"), device="cpu")
    obs = venv.reset()
    want, _ = model.predict(obs, deterministic=True)
    got = policy.predict(obs)[0] / cfg.alpha_max
    np.testing.assert_allclose(got, np.clip(want, -1, 1), atol=2e-6)
    venv.close()
