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
from recon_env.benchmark.policies import resolve_policy
from recon_env.body_frame import transformed_obs_dim
from recon_env.rollout import run_policies

SHIPPED = shipped_names()
#: how far a metric may move from the recorded evaluation: not at all. The policy forward is
#: the same bits on every CPU and batch (recon_env.kernels.mlp: no BLAS, no SIMD-dispatched
#: tanh), the environments of a batch never share data (3 seeds give the bits of the same 3 of
#: the 20 recorded), and benchmarks/cpu_spread.py measured a spread of exactly 0 for every
#: metric under OPENBLAS_CORETYPE Haswell/SkylakeX/Sandybridge/Nehalem/Prescott,
#: NPY_DISABLE_CPU_FEATURES (the AVX2 and AVX-512 targets), ATEN_CPU_CAPABILITY=default, MKL
#: variants, glibc's libm without its AVX2/FMA variants, and numba compiling for a generic
#: x86-64 (docs/performance.md, "Reproducibility across CPUs"). Before, with numpy's BLAS
#: forward, the spread was several millimetres (uav_min_separation) and a near miss.
METRICS = {
    "ugv": ("ugv_convergence_step", "ugv_min_distance", "ugv_velocity_spread_final"),
    "uav": (
        "uav_on_orbit_fraction",
        "uav_radius_error_mean",
        "uav_min_separation",
        "uav_near_miss_count",
    ),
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
                assert row[key] == recorded[row["seed"]][key], (name, row["seed"], key)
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
    assert any(row[k] != rec[k] for k in keys)


def _residual(name: str) -> bool:
    return json.loads((ROOT / name / "policy.json").read_text()).get("residual") is not None


@pytest.mark.parametrize("name", [n for n in SHIPPED if _residual(n)])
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
