"""The learned policies shipped in baselines/pretrained/<name>/: each loads without unpickling,
by name in the benchmark, and reproduces its recorded evaluation on 3 seeds, on any x86-64 CPU."""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest

from baselines.reproduce import PRETRAINED as ROOT
from baselines.reproduce import (
    evaluation_config,
    flown_with,
    load_flown,
    read_evaluation,
    reproduce,
    shipped_names,
)
from recon_env.eval.benchmark.policy_specs import resolve_policy
from recon_env.eval.rollout import run_policies
from recon_env.task.body_frame import transformed_obs_dim
from training.marl_ship import SHIP_COLUMNS

SHIPPED = shipped_names()
#: the metrics compared, per group (the columns of evaluation.md)
METRICS = SHIP_COLUMNS
#: how far a metric may move from the recorded evaluation, from the spread that
#: benchmarks/cpu_spread.py measured (docs/performance.md, "Reproducibility across CPUs"): the
#: policy forward is the same bits on every CPU and batch (recon_env.sim.kernels.mlp: no BLAS, no
#: SIMD-dispatched tanh; 3 seeds give the bits of the same 3 of the 20 recorded), and under
#: OPENBLAS_CORETYPE (Haswell, Sandybridge, Nehalem, Prescott), NPY_DISABLE_CPU_FEATURES (the
#: AVX2 and AVX-512 targets), ATEN_CPU_CAPABILITY=default and the MKL variants every metric
#: reproduced exactly. Only glibc's libm without its FMA/AVX2 variants (what a CPU without FMA
#: runs) moved the recorded UAV positions by an ulp (the commands stayed identical, so nothing
#: is amplified): 1.7e-16 m at most. Hence counts and steps exactly, lengths and fractions to
#: 1e-12 (6000 times that spread; numpy's BLAS forward spread over 3 mm and failed a 5 mm
#: tolerance on an AVX2 machine).
TOLERANCE = {
    key: 0 if key.endswith(("_count", "_step")) else 1e-12 for g in METRICS.values() for key in g
}


def _load_all(name, config, monkeypatch):
    """The policies flown in ``name``'s evaluation, loaded with pickle and torch.load banned."""

    def forbidden(*a, **k):
        raise AssertionError("a shipped policy must load without unpickling")

    # numba reads its own on-disk kernel cache (index files) with pickle: load the kernels
    # the observation transforms run before the policy files are read under the ban
    for n in flown_with(name).values():
        meta = json.loads((ROOT / n / "policy.json").read_text())
        transformed_obs_dim(meta["observation"], meta["group"], config)
    with monkeypatch.context() as m:
        for attr in ("load", "loads", "Unpickler"):
            m.setattr(pickle, attr, forbidden)
        torch = pytest.importorskip("torch")
        m.setattr(torch, "load", forbidden)
        return load_flown(name, config)


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policy_reproduces_its_evaluation(name, monkeypatch):
    folder = ROOT / name
    assert not list(folder.glob("*.pkl")) and not list(folder.glob("*.pt"))
    report = read_evaluation(name)
    meta = json.loads((folder / "policy.json").read_text())
    assert meta["training"]["command"] == report["command"] and report["seed"] is not None
    assert meta.get("residual") == report["residual"]
    for f in ("versions.json", "config.json", "evaluation.md"):
        assert (folder / f).is_file()
    cfg = evaluation_config(report)
    policies = _load_all(name, cfg, monkeypatch)
    assert policies[report["group"]].group == report["group"]
    seeds = report["seeds"][:3]
    got = reproduce(report, policies, seeds)
    recorded = {r["seed"]: r for r in report["learned"]}
    compared = 0
    for row in got:
        for key in METRICS[report["group"]]:
            if recorded[row["seed"]].get(key) is not None:
                diff = abs(row[key] - recorded[row["seed"]][key])
                assert diff <= TOLERANCE[key], (name, row["seed"], key, diff)
                compared += 1
    assert compared >= 3 * len(METRICS[report["group"]]) - 3  # a metric is n/a at most per seed
    # by name in the benchmark's policy specs
    pol = resolve_policy(name)
    assert (pol.kind, pol.payload.group) == ("learned", report["group"])


def test_a_team_evaluation_flies_both_shipped_policies_of_its_run():
    assert flown_with("team-uav") == {"uav": "team-uav", "ugv": "team-ugv"}
    assert flown_with("team-ugv") == {"ugv": "team-ugv", "uav": "team-uav"}
    for name in ("uav-robust", "uav-latency1", "ugv-flock"):
        group = json.loads((ROOT / name / "policy.json").read_text())["group"]
        assert flown_with(name) == {group: name}


def test_a_team_policy_without_its_partner_cannot_be_re_run(tmp_path):
    for name in ("team-uav", "team-ugv"):  # the reported layout, and the other group's
        root = tmp_path / name
        root.mkdir()
        shutil.copytree(ROOT / name, root / name)
        with pytest.raises(ValueError, match=rf"{name}.*same run.*shipped: none"):
            flown_with(name, root)
    # two candidates of the other group from the same command: ambiguous, refused
    root = tmp_path / "twice"
    root.mkdir()
    for copy in ("team-ugv", "team-ugv-copy", "team-uav"):
        shutil.copytree(ROOT / copy.removesuffix("-copy"), root / copy)
    with pytest.raises(ValueError, match="team-ugv-copy"):
        flown_with("team-uav", root)


@pytest.mark.slow
def test_reproduction_fails_for_a_perturbed_recording():
    """Negative control of the exact comparison: one float32 ulp of one weight changes the
    trajectory, and a metric of the recorded evaluation no longer matches."""
    name = "uav-latency1" if "uav-latency1" in SHIPPED else SHIPPED[0]
    report = read_evaluation(name)
    policies = load_flown(name, evaluation_config(report))
    p = policies[report["group"]]
    w, b = p.layers[0]
    w = w.copy()
    w.flat[0] = np.nextafter(w.flat[0], np.float32(np.inf), dtype=w.dtype)
    p.layers = [(w, b), *p.layers[1:]]
    seed = report["seeds"][0]
    (row,) = reproduce(report, policies, [seed])
    (rec,) = [r for r in report["learned"] if r["seed"] == seed]
    keys = [k for k in METRICS[report["group"]] if rec.get(k) is not None]
    assert any(abs(row[k] - rec[k]) > TOLERANCE[k] for k in keys)


def _residual(name: str) -> bool:
    return json.loads((ROOT / name / "policy.json").read_text()).get("residual") is not None


@pytest.mark.parametrize("name", [n for n in SHIPPED if _residual(n)])
@pytest.mark.slow
def test_shipped_residual_policy_without_its_reference_fails_the_check(name, monkeypatch):
    """Negative control: the same weights read without the residual rule fly another flock
    (or other UAV paths)."""
    report = read_evaluation(name)
    cfg = evaluation_config(report)
    policies = _load_all(name, cfg, monkeypatch)
    g = report["group"]
    hooks = {getattr(p, "input_observation", "default") for p in policies.values()}
    hook = next(iter(hooks - {"default"}), None)
    seeds = report["seeds"][:1]
    pos = {}
    for rule in (policies[g].residual, None):
        policies[g].residual = rule
        roll = run_policies(cfg, seeds=seeds, policies=policies, steps=300, observation_fn=hook)
        pos[rule is None] = getattr(roll[0][0], f"{g}_pos")
    assert not np.allclose(pos[True], pos[False], atol=1e-2)


def _numbers_close(a, b, path=""):
    """JSON values equal, floats to the reproduction tolerance (1e-12), the rest exactly."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _numbers_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _numbers_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert abs(a - b) <= 1e-12, (path, a, b)
    else:
        assert a == b, (path, a, b)


@pytest.mark.slow
def test_re_recording_a_shipped_evaluation_gives_the_recorded_one(tmp_path, capsys):
    """The recorded evaluation (all 20 seeds, learned and analytic) is what the current code
    produces: ``python -m training.rerecord`` on a copy leaves it as it was."""
    from training.rerecord import main

    name = "ugv-flock"
    shutil.copytree(ROOT / name, tmp_path / name)
    before = {p.name: p.read_bytes() for p in (tmp_path / name).iterdir()}
    assert main([name], root=tmp_path) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / name / "evaluation.json")
    after = {p.name: p.read_bytes() for p in (tmp_path / name).iterdir()}
    assert after.keys() == before.keys()  # no staging file left behind
    for f in before:
        if f != "evaluation.json":
            assert after[f] == before[f], f
    _numbers_close(json.loads(after["evaluation.json"]), json.loads(before["evaluation.json"]))


@pytest.mark.parametrize(
    "names", [["nope"], [".."], [""], ["/etc"], ["ugv-flock+x"], ["ugv-flock", "x"]]
)
def test_re_recording_refuses_what_is_not_a_shipped_policy(tmp_path, capsys, names):
    from training.rerecord import main

    shutil.copytree(ROOT / "ugv-flock", tmp_path / "ugv-flock")
    before = (tmp_path / "ugv-flock" / "evaluation.json").read_bytes()
    with pytest.raises(SystemExit) as exc:
        main(names, root=tmp_path)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not a shipped policy" in err and "Traceback" not in err
    assert (tmp_path / "ugv-flock" / "evaluation.json").read_bytes() == before


def test_re_recording_changes_nothing_when_a_recorded_field_would_differ(tmp_path, capsys):
    """evaluation.json's command no longer that of the policy file (or its seed): refused,
    naming the field, and the files stay as they were."""
    from training.rerecord import main

    name = "ugv-flock"
    shutil.copytree(ROOT / name, tmp_path / name)
    for field, value in (("command", "python -m training.marl --config other.json"), ("seed", 7)):
        report = read_evaluation(name)
        report[field] = value
        (tmp_path / name / "evaluation.json").write_text(json.dumps(report, indent=2) + "\n")
        before = {p.name: p.read_bytes() for p in (tmp_path / name).iterdir()}
        with pytest.raises(SystemExit) as exc:
            main([name], root=tmp_path)
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and f"would change ['{field}']" in err
        assert {p.name: p.read_bytes() for p in (tmp_path / name).iterdir()} == before
