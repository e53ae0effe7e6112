"""The shipped learned policies (baselines/pretrained/<name>/): each loads without
unpickling, by name in the benchmark, and reproduces its recorded evaluation on 3 seeds."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from recon_env import ReconConfig
from recon_env.benchmark.policies import resolve_policy
from recon_env.body_frame import transformed_obs_dim
from recon_env.metrics import summarize
from recon_env.policy_file import load_policy
from recon_env.rollout import run_policies

ROOT = Path(__file__).resolve().parents[1] / "baselines" / "pretrained"
#: name -> the shipped policies flown together in its evaluation (group -> name)
SHIPPED = {
    "ugv-flock": {"ugv": "ugv-flock"},
    "team-ugv": {"ugv": "team-ugv", "uav": "team-uav"},
    "team-uav": {"ugv": "team-ugv", "uav": "team-uav"},
    "uav-latency1": {"uav": "uav-latency1"},
    "uav-robust": {"uav": "uav-robust"},
}
SHIPPED = {k: v for k, v in SHIPPED.items() if (ROOT / k / "policy.json").is_file()}
#: how far a metric may move from the recorded evaluation (the same numpy forward; only the
#: batch of 3 seeds instead of 20 changes the matrix products' rounding)
TOLERANCE = {
    "ugv_convergence_step": 5,  # steps (5 ms of 3000)
    "ugv_min_distance": 1e-3,
    "ugv_velocity_spread_final": 1e-3,
    "uav_on_orbit_fraction": 2e-3,
    "uav_radius_error_mean": 1e-3,
    "uav_min_separation": 5e-3,
    "uav_near_miss_count": 0,
}


def _load_all(names, config, monkeypatch):
    def forbidden(*a, **k):
        raise AssertionError("a shipped policy must load without unpickling")

    # numba reads its own on-disk kernel cache (index files) with pickle: load the kernels
    # the observation transforms run before the policy files are read under the ban
    for n in names.values():
        meta = json.loads((ROOT / n / "policy.json").read_text())
        transformed_obs_dim(meta["observation"], meta["group"], config)
    with monkeypatch.context() as m:
        for attr in ("load", "loads", "Unpickler"):
            m.setattr(pickle, attr, forbidden)
        torch = pytest.importorskip("torch")
        m.setattr(torch, "load", forbidden)
        return {g: load_policy(ROOT / n, config, normalize_actions=True) for g, n in names.items()}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_policy_reproduces_its_evaluation(name, monkeypatch):
    folder = ROOT / name
    assert not list(folder.glob("*.pkl")) and not list(folder.glob("*.pt"))
    report = json.loads((folder / "evaluation.json").read_text())
    meta = json.loads((folder / "policy.json").read_text())
    assert meta["training"]["command"] == report["command"] and report["seed"] is not None
    assert meta.get("residual") == report["residual"]
    for f in ("versions.json", "config.json", "evaluation.md"):
        assert (folder / f).is_file()
    cfg = ReconConfig.paper(**report["eval_overrides"])
    policies = _load_all(SHIPPED[name], cfg, monkeypatch)
    assert policies[report["group"]].group == report["group"]
    seeds = report["seeds"][:3]
    # a delay-aware policy acts from the "uav_delay" rows, as training.marl.evaluate flies it
    hooks = {getattr(p, "input_observation", "default") for p in policies.values()}
    hook = next(iter(hooks - {"default"}), None)
    rollouts, _ = run_policies(cfg, seeds=seeds, policies=policies, observation_fn=hook)
    recorded = {r["seed"]: r for r in report["learned"]}
    for seed, roll in zip(seeds, rollouts, strict=True):
        got = summarize(roll)
        for key, tol in TOLERANCE.items():
            if key.startswith(report["group"]) and recorded[seed].get(key) is not None:
                assert abs(got[key] - recorded[seed][key]) <= tol, (name, seed, key)
    # by name in the benchmark's policy specs
    pol = resolve_policy(name)
    assert (pol.kind, pol.payload.group) == ("learned", report["group"])


def _residual(name: str) -> bool:
    return json.loads((ROOT / name / "policy.json").read_text()).get("residual") is not None


@pytest.mark.parametrize("name", sorted(n for n in SHIPPED if _residual(n)))
def test_shipped_residual_policy_without_its_reference_fails_the_check(name, monkeypatch):
    """Negative control: the same weights read without the residual rule fly another flock
    (or other UAV paths)."""
    report = json.loads((ROOT / name / "evaluation.json").read_text())
    cfg = ReconConfig.paper(**report["eval_overrides"])
    policies = _load_all(SHIPPED[name], cfg, monkeypatch)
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
