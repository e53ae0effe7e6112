"""Residual policies: training.marl's ``residual`` option and the policy file's loader rule
(the action is the reference controller's plus ``scale`` x the network's correction)."""

from __future__ import annotations

import contextlib
import json
import warnings

import numpy as np
import pytest

from recon_env import ReconConfig
from recon_env.eval.rollout import run_policies
from recon_env.policies.policy_file import load_policy, reference_action, save_policy
from recon_env.task.controllers import UGVReferencePolicy
from recon_env.task.team import BatchedTeam


def _ugv_obs(cfg, seed=3, steps=5):
    team = BatchedTeam(cfg, 2, learners=("ugv",), observation_dtype=np.float32)
    team.reset([np.random.default_rng(seed), np.random.default_rng(seed + 1)])
    for _ in range(steps):
        team.step({"ugv": team.reference_actions("ugv")})
    return team.api_observations()["ugv"]


def _layers(rng, dim, out, zero_out=False):
    w1 = rng.normal(0, 0.3, (8, dim)).astype(np.float32)
    w2 = rng.normal(0, 0.3, (out, 8)).astype(np.float32)
    b2 = np.zeros(out, np.float32)
    if zero_out:
        w2[:] = 0.0
    return [(w1, np.zeros(8, np.float32)), (w2, b2)]


def _save_ugv(folder, layers, cfg, residual=None):
    """A tanh/clip UGV policy of ``layers`` at ``folder`` (residual with ``residual``)."""
    return save_policy(
        folder,
        group="ugv",
        layers=layers,
        activation="tanh",
        output="clip",
        config=cfg,
        residual=residual,
    )


def test_zero_correction_flies_the_reference_controller(tmp_path):
    cfg = ReconConfig.paper()
    obs = _ugv_obs(cfg)
    dim = obs.shape[-1]
    layers = _layers(np.random.default_rng(0), dim, 2, zero_out=True)
    folder = _save_ugv(tmp_path / "p", layers, cfg, {"reference": "analytic", "scale": 1e-3})
    assert json.loads((folder / "policy.json").read_text())["residual"] == {
        "reference": "analytic",
        "scale": 1e-3,
    }
    pol = load_policy(folder)
    ref = UGVReferencePolicy(cfg).predict(obs)[0]
    np.testing.assert_allclose(pol.predict(obs)[0], ref, rtol=1e-6, atol=1e-6)
    unit = load_policy(folder, normalize_actions=True)
    np.testing.assert_allclose(unit.predict(obs)[0], ref / cfg.alpha_max, rtol=1e-6, atol=1e-9)
    # the same episode as the analytic controllers
    a, _ = run_policies(cfg, seeds=[7], policies={"ugv": unit}, steps=40)
    b, _ = run_policies(cfg, seeds=[7], steps=40)
    np.testing.assert_allclose(a[0].ugv_pos, b[0].ugv_pos, atol=1e-6)


def test_residual_rule_and_round_trip(tmp_path):
    cfg = ReconConfig.paper()
    obs = _ugv_obs(cfg)
    rng = np.random.default_rng(1)
    layers = _layers(rng, obs.shape[-1], 2)
    plain = _save_ugv(tmp_path / "plain", layers, cfg)
    res = _save_ugv(tmp_path / "res", layers, cfg, {"reference": "analytic", "scale": 0.5})
    assert "residual" not in json.loads((plain / "policy.json").read_text())
    y = load_policy(plain, normalize_actions=True).predict(obs)[0]
    got = load_policy(res, normalize_actions=True).predict(obs)[0]
    want = np.clip(reference_action("ugv", obs, cfg) / cfg.alpha_max + 0.5 * y, -1, 1)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    again = load_policy(res).save(tmp_path / "again")
    assert load_policy(again).residual == {"reference": "analytic", "scale": 0.5}
    assert load_policy(res).for_config(cfg).residual == {"reference": "analytic", "scale": 0.5}


@pytest.mark.parametrize(
    "bad",
    [
        {"reference": "analytic"},
        {"reference": "other", "scale": 1.0},
        {"reference": "analytic", "scale": 0},
        {"reference": "analytic", "scale": True},
        3,
    ],
)
def test_bad_residual_fields_are_refused(tmp_path, bad):
    cfg = ReconConfig.paper()
    dim = _ugv_obs(cfg).shape[-1]
    folder = _save_ugv(tmp_path / "p", _layers(np.random.default_rng(0), dim, 2), cfg)
    meta = json.loads((folder / "policy.json").read_text())
    meta["residual"] = bad
    (folder / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="residual"):
        load_policy(folder)


def test_marl_residual_option(tmp_path):
    pytest.importorskip("torchrl")
    from recon_env.sim import threads
    from training.marl import RESIDUAL_SCALE, MarlConfig, train

    with pytest.raises(ValueError, match="residual"):
        MarlConfig(groups=("ugv",), residual=["uav"])
    with pytest.raises(ValueError, match="residual_scale"):
        MarlConfig(groups=("ugv",), residual=True, residual_scale={"ugv": -1.0})
    tc = MarlConfig.from_dict({"groups": ["ugv", "uav"], "residual": True})
    assert tc.residual == ("ugv", "uav") and tc.residual_of("ugv") == RESIDUAL_SCALE["ugv"]
    assert MarlConfig.from_dict(tc.to_dict()) == tc
    assert MarlConfig(groups=("ugv",)).residual_of("ugv") is None
    tiny = MarlConfig.from_dict(
        {
            "groups": ["ugv"],
            "residual": True,
            "residual_scale": {"ugv": 2e-3},
            "ugv_reward_weights": {"collision_radius": 0.25},
            "n_envs": 4,
            "rollout_steps": 8,
            "total_frames": 32,
            "minibatch_size": 64,
            "n_epochs": 1,
            "env_overrides": {"episode_steps": 12},
            "eval_overrides": {"episode_steps": 30},
            "eval_seeds": [1000],
            "tensorboard": False,
        }
    )
    try:
        train(tiny, tmp_path / "run")
    finally:
        threads.set_num_threads(None)
    meta = json.loads((tmp_path / "run" / "policy_ugv" / "policy.json").read_text())
    assert meta["residual"] == {"reference": "analytic", "scale": 2e-3, "mode": "add"}
    from training.marl import ship

    shipped = ship(tmp_path / "run", "ugv", "tiny", root=tmp_path / "pretrained")
    report = json.loads((shipped / "evaluation.json").read_text())
    assert report["residual"] == meta["residual"] and report["seeds"] == [1000]
    assert load_policy(shipped).residual == meta["residual"]
    ev = json.loads((tmp_path / "run" / "evaluation.json").read_text())
    # a fresh correction (output gain 0.01, scale 2e-3) barely moves the reference flock
    for key in ("ugv_min_distance", "ugv_velocity_spread_final"):
        assert ev["learned"][key] == pytest.approx(ev["analytic"][key], rel=0.02, abs=1e-3)


def test_gain_mode(tmp_path):
    cfg = ReconConfig.paper()
    obs = _ugv_obs(cfg)
    layers = _layers(np.random.default_rng(2), obs.shape[-1], 2)
    plain = _save_ugv(tmp_path / "plain", layers, cfg)
    gain = _save_ugv(
        tmp_path / "gain", layers, cfg, {"reference": "analytic", "scale": 0.5, "mode": "gain"}
    )
    y = load_policy(plain, normalize_actions=True).predict(obs)[0]
    got = load_policy(gain, normalize_actions=True).predict(obs)[0]
    want = np.clip(reference_action("ugv", obs, cfg) / cfg.alpha_max * (1 + 0.5 * y), -1, 1)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
    meta = json.loads((gain / "policy.json").read_text())
    meta["residual"]["mode"] = "times"
    (gain / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="residual"):
        load_policy(gain)


def test_delay_aware_uav_residual(tmp_path):
    """A residual UAV policy on "uav_body_delay" acts from the "uav_delay" rows: the reference
    from their default prefix (under the CPA trigger whatever the configuration's), the network
    on their body-frame features; training.marl trains one the same way."""
    from recon_env.task.body_frame import DELAY_WIDTH, OBS_TRANSFORMS, uav_body_dim

    cfg = ReconConfig.paper(actuation_latency=2)
    rng = np.random.default_rng(4)
    res = {"reference": "analytic", "scale": 0.25, "mode": "add"}
    layers = _layers(rng, uav_body_dim(cfg) + DELAY_WIDTH, 1)
    folder = save_policy(tmp_path / "p", group="uav", layers=layers, activation="tanh",
                         output="clip", observation="uav_body_delay", config=cfg,
                         residual=res)  # fmt: skip
    team = BatchedTeam(cfg, 2, learners=("uav",), observation_fn="uav_delay",
                       observation_dtype=np.float32)  # fmt: skip
    team.reset([np.random.default_rng(5), np.random.default_rng(6)])
    for _ in range(4):
        team.step({"uav": team.reference_actions("uav")})
    rows = team.api_observations()["uav"].reshape(-1, team.api_observations()["uav"].shape[-1])
    D = rows.shape[-1] - DELAY_WIDTH
    for trigger in ("cpa", "distance"):
        c = cfg.replace(avoidance_trigger=trigger)
        got = load_policy(folder, c, normalize_actions=True).predict(rows)[0]
        x = OBS_TRANSFORMS["uav_body_delay"]("uav", rows, c).astype(np.float32)
        y = np.clip(np.tanh(x @ layers[0][0].T) @ layers[1][0].T, -1, 1)
        ref = reference_action("uav", rows[:, :D], cfg) / cfg.omega_max  # the CPA reference
        np.testing.assert_allclose(got, np.clip(ref + 0.25 * y, -1, 1), rtol=1e-5, atol=1e-6)
    pytest.importorskip("torchrl")
    from recon_env.sim import threads
    from training.marl import MarlConfig, Trainer

    tc = MarlConfig(groups=("uav",), residual=True, observation="uav_body_delay", n_envs=2,
                    rollout_steps=4, conditions={"latency": [2]}, tensorboard=False)  # fmt: skip
    try:
        trainer = Trainer(tc)
        data = trainer.collect()
    finally:
        threads.set_num_threads(None)
    assert data["groups"]["uav"]["obs"].shape[-1] == uav_body_dim(cfg) + DELAY_WIDTH
    raw = trainer._obs["uav"]
    assert raw.shape[-1] == D + DELAY_WIDTH  # the env gives the input rows
    np.testing.assert_array_equal(
        trainer.features("uav", raw),
        OBS_TRANSFORMS["uav_body_delay"]("uav", raw, trainer.env.config).astype(np.float32),
    )


# ---------------------------------------------------------------------- reference law versions
RES = {"reference": "analytic", "scale": 0.5}


def _law_folder(tmp_path, name="p", residual=RES):
    cfg = ReconConfig.paper()
    dim = _ugv_obs(cfg, steps=0).shape[-1]
    return _save_ugv(tmp_path / name, _layers(np.random.default_rng(0), dim, 2), cfg, residual)


def _rewrite(folder, **changes):
    meta = json.loads((folder / "policy.json").read_text())
    for key, value in changes.items():
        if value is _DROP:
            meta.pop(key, None)
        else:
            meta[key] = value
    (folder / "policy.json").write_text(json.dumps(meta))


_DROP = object()


def test_law_fingerprints_match_the_recorded_ones():
    """The code of each reference law (its equations' compiled functions, their callees, the
    readers of the observation rows, the loader's reference action) hashes to the fingerprint
    recorded with its version. On failure: if what the law computes changed, bump its
    ``version`` in recon_env.policies.versions.REFERENCE_LAWS (residual policies trained around
    the old law then refuse to load) and record the new fingerprint; if only its spelling changed,
    record the new fingerprint under the same version."""
    from recon_env.policies.versions import REFERENCE_LAWS, law_fingerprint

    for group, law in REFERENCE_LAWS.items():
        assert law.group == group
        now = law_fingerprint(group)
        assert now == law.fingerprint, (
            f"the {group} reference law's code changed (fingerprint {now}, recorded "
            f"{law.fingerprint} for version {law.version!r}): bump the version if the law "
            "changed, else record the new fingerprint"
        )


def test_law_fingerprint_sees_code_and_constants_not_comments(monkeypatch):
    """A variant of each kind of change: an edited equation and an edited constant change the
    fingerprint; a comment, a docstring, a reformat and a moved module of an import do not."""
    import recon_env.sim.kernels.equations as eq
    from recon_env.policies import versions as V

    base = V.law_fingerprint("uav")
    fn = eq.tracking_rate1.py_func
    src = V._normalized_source(fn)

    def with_source(text):
        monkeypatch.setattr(V.inspect, "getsource", lambda f: text if f is fn else real(f))
        return V.law_fingerprint("uav")

    import inspect as _inspect

    real = _inspect.getsource
    original = real(fn)
    assert with_source(original) == base
    commented = original.replace("r_dot = (r - r_prev) / T", "r_dot = (r - r_prev) / T  # M10")
    assert commented != original and with_source(commented) == base
    reformatted = original.replace(
        "r_dot = (r - r_prev) / T", "r_dot = (\n        r - r_prev\n    ) / T"
    )
    assert with_source(reformatted) == base
    redoc = original.replace("omega_trk of M10-M12", "The tracking rate of M10-M12")
    assert redoc != original and with_source(redoc) == base
    moved = original.replace(
        "    r_dot = (r - r_prev) / T",
        "    from recon_env.sim.kernels.elsewhere import nothing  # noqa\n"
        "    r_dot = (r - r_prev) / T",
    )
    moved_again = moved.replace("recon_env.sim.kernels.elsewhere", "recon_env.sim.kernels")
    assert moved != original and with_source(moved) == with_source(moved_again)  # a move
    edited = original.replace("2.0 * q * r_dot", "3.0 * q * r_dot")
    assert edited != original and with_source(edited) != base
    monkeypatch.setattr(V.inspect, "getsource", real)
    assert V._normalized_source(fn) == src
    monkeypatch.setattr(eq, "DEN_EPS", 1e-8)  # a constant the law reads
    assert V.law_fingerprint("uav") != base
    assert V.law_fingerprint("ugv") == V.REFERENCE_LAWS["ugv"].fingerprint  # not the UGVs'


def test_every_policy_file_records_the_law_versions(tmp_path):
    from recon_env.policies.versions import reference_laws

    folder = _law_folder(tmp_path)
    meta = json.loads((folder / "policy.json").read_text())
    assert meta["reference_laws"] == reference_laws() == {"ugv": "ugv-1", "uav": "uav-1"}
    plain = _law_folder(tmp_path, "plain", residual=None)
    assert json.loads((plain / "policy.json").read_text())["reference_laws"] == reference_laws()
    assert load_policy(folder).law_versions == reference_laws()


def test_shipped_policies_record_this_codes_law_versions():
    from recon_env.policies.policy_file import pretrained_root, read_policy_json, shipped_policies
    from recon_env.policies.versions import reference_laws

    names = [n for n in shipped_policies() if n != "pretrained"]
    assert len(names) == 6
    for name in names:
        meta = read_policy_json(pretrained_root() / name)
        assert meta["reference_laws"] == reference_laws(), name
    with warnings_as_errors():  # no "records no versions" warning for a shipped policy
        for name in names:
            load_policy(name, normalize_actions=True)


@contextlib.contextmanager
def warnings_as_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


@pytest.mark.parametrize("group", ["ugv", "uav"])
def test_residual_policy_under_another_law_version_is_refused_naming_both(tmp_path, group):
    folder = _law_folder(tmp_path)
    other = {"ugv": "ugv-1", "uav": "uav-1", group: f"{group}-0"}
    _rewrite(folder, reference_laws=other)
    if group == "ugv":  # the policy's own group: refused, both versions named
        with pytest.raises(ValueError, match=r"'ugv-0'.*'ugv-1'") as info:
            load_policy(folder)
        assert str(folder / "policy.json") in str(info.value)
        assert "allow_law_change=True" in str(info.value)
        with pytest.warns(UserWarning, match=r"'ugv-0'.*'ugv-1'.*allow_law_change"):
            pol = load_policy(folder, allow_law_change=True)
        assert pol.law_versions["ugv"] == "ugv-0"
        again = pol.save(tmp_path / "again")  # a re-saved policy keeps its own versions
        assert json.loads((again / "policy.json").read_text())["reference_laws"] == other
    else:  # another group's law: a record, not checked
        assert load_policy(folder).law_versions == other


def test_plain_policy_under_another_law_version_loads(tmp_path):
    folder = _law_folder(tmp_path, residual=None)
    _rewrite(folder, reference_laws={"ugv": "ugv-9", "uav": "uav-9"})
    with warnings_as_errors():
        assert load_policy(folder, normalize_actions=True).law_versions["ugv"] == "ugv-9"


def test_file_without_law_versions_is_read_as_the_first(tmp_path, monkeypatch):
    from recon_env.policies import versions as V

    folder = _law_folder(tmp_path)
    _rewrite(folder, reference_laws=_DROP)
    with pytest.warns(UserWarning, match="records no reference law versions.*'ugv-1'"):
        pol = load_policy(folder)
    assert pol.law_versions == V.FIRST_LAW_VERSIONS
    again = pol.save(tmp_path / "again")  # saving records what it was read as
    assert json.loads((again / "policy.json").read_text())["reference_laws"] == {
        "ugv": "ugv-1",
        "uav": "uav-1",
    }
    # once the law has moved on, the old file is refused, saying the version was assumed
    law = V.REFERENCE_LAWS["ugv"]
    monkeypatch.setitem(V.REFERENCE_LAWS, "ugv", type(law)(**{**law.__dict__, "version": "ugv-2"}))
    with pytest.raises(ValueError, match=r"'ugv-1' \(assumed.*'ugv-2'"):
        load_policy(folder)
    with pytest.raises(ValueError, match=r"'ugv-1'.*'ugv-2'"):
        load_policy(again)  # the re-saved file names the old version itself


@pytest.mark.parametrize(
    "bad",
    [
        None,
        "ugv-1",
        [],
        {},
        {"ugv": "ugv-1"},
        {"ugv": "ugv-1", "uav": "uav-1", "extra": "x-1"},
        {"ugv": "", "uav": "uav-1"},
        {"ugv": 1, "uav": "uav-1"},
        {"ugv": True, "uav": "uav-1"},
        {"ugv": None, "uav": "uav-1"},
        {"ugv": ["ugv-1"], "uav": "uav-1"},
        {"ugv": "ugv-1", "uav": "x" * 65},
        {"ugv": "ugv-1", "uav": "x" * 100_000},
        {"ugv": "ugv-é", "uav": "uav-1"},
        {"ugv": "ugv\u20121", "uav": "uav-1"},
        {"ugv": "../ugv-1", "uav": "uav-1"},
        {"ugv": " ugv-1", "uav": "uav-1"},
        {"ugv": "ugv-1\n", "uav": "uav-1"},
        {"ugv": "-1", "uav": "uav-1"},
        {"ugv": {"v": "ugv-1"}, "uav": "uav-1"},
    ],
    ids=lambda b: repr(b)[:40],
)
@pytest.mark.parametrize("residual", [RES, None], ids=["residual", "plain"])
def test_tampered_law_versions_are_refused_naming_the_field(tmp_path, bad, residual):
    folder = _law_folder(tmp_path, residual=residual)
    _rewrite(folder, reference_laws=bad)
    with pytest.raises(ValueError, match=r"policy\.json: \"reference_laws") as info:
        load_policy(folder)
    assert len(str(info.value)) < 400  # a huge value is not echoed whole


def test_law_versions_given_to_save_are_checked_before_writing(tmp_path):
    cfg = ReconConfig.paper()
    dim = _ugv_obs(cfg, steps=0).shape[-1]
    layers = _layers(np.random.default_rng(0), dim, 2)
    for bad in ({"ugv": "ugv-1"}, {"ugv": "", "uav": "uav-1"}, {1: "ugv-1", "uav": "uav-1"}):
        with pytest.raises(ValueError, match="reference_laws"):
            save_policy(tmp_path / "p", group="ugv", layers=layers, activation="tanh",
                        output="clip", config=cfg, reference_laws=bad)  # fmt: skip
        assert not (tmp_path / "p").exists()
    from recon_env.policies.policy_file import MLPPolicy

    fields = {"group": "ugv", "layers": layers, "activation": "tanh", "output": "clip"}
    fields["residual"] = RES
    with pytest.raises(ValueError, match=r"'ugv-0'.*'ugv-1'"):
        MLPPolicy.from_fields({**fields, "reference_laws": {"ugv": "ugv-0", "uav": "uav-1"}}, cfg)
    with pytest.warns(UserWarning, match="allow_law_change"):
        MLPPolicy.from_fields(
            {**fields, "reference_laws": {"ugv": "ugv-0", "uav": "uav-1"}}, cfg,
            allow_law_change=True,
        )  # fmt: skip
