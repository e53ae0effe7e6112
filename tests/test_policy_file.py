"""The policy file format (recon_env.policies.policy_file): round trip, errors naming the file, and
loading that never unpickles."""

from __future__ import annotations

import itertools
import json
import os
import pickle
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from recon_env import ReconConfig
from recon_env.policies.policy_file import (
    MAX_POLICY_JSON_BYTES,
    POLICY_JSON,
    WEIGHTS,
    MLPPolicy,
    config_from_json,
    config_to_json,
    load_policy,
    save_policy,
)
from recon_env.task.body_frame import (
    OBS_TRANSFORMS,
    default_obs_dim,
    observation_limits,
    transformed_obs_dim,
)

ROOT = Path(__file__).resolve().parents[1]


def random_layers(rng, sizes, dtype=np.float32):
    return [
        (
            rng.normal(0, 1 / np.sqrt(n_in), (n_out, n_in)).astype(dtype),
            rng.normal(0, 0.1, n_out).astype(dtype),
        )
        for n_in, n_out in itertools.pairwise(sizes)
    ]


def reference_forward(obs, group, observation, config, layers, activation, output, norm):
    """The policy written out by hand: transform, normalize, MLP, output map."""
    x = np.clip(
        OBS_TRANSFORMS[observation](group, obs, config),
        *observation_limits(observation, group, config),
    )
    if norm is not None:
        x = (x - np.asarray(norm["mean"])) / np.sqrt(np.asarray(norm["var"]) + norm["epsilon"])
        x = np.clip(x, -norm["clip"], norm["clip"])
    x = x.astype(np.float32)
    act = {"tanh": np.tanh, "relu": lambda v: np.maximum(v, 0)}[activation]
    for w, b in layers[:-1]:
        x = act(x @ w.T + b)
    y = x @ layers[-1][0].T + layers[-1][1]
    return np.tanh(y) if output == "tanh" else np.clip(y, -1, 1)


def make_policy(tmp_path, rng, *, group="uav", observation="uav_body", config=None, **kw):
    cfg = config or ReconConfig.paper()
    dim = transformed_obs_dim(observation, group, cfg)
    layers = random_layers(rng, [dim, 16, 8, 1 if group == "uav" else 2])
    norm = {
        "mean": rng.normal(0, 1, dim).tolist(),
        "var": rng.uniform(0.1, 4.0, dim).tolist(),
        "clip": 3.0,
        "epsilon": 1e-8,
    }
    args = {
        "group": group,
        "layers": layers,
        "activation": "tanh",
        "output": "clip",
        "observation": observation,
        "obs_norm": norm,
        "config": cfg,
        "algorithm": "test",
        "training": {"seed": 3},
        **kw,
    }
    folder = save_policy(tmp_path / "pol", **args)
    return folder, args


@pytest.mark.parametrize(
    ("group", "observation", "activation", "output"),
    [
        ("uav", "uav_body", "tanh", "clip"),
        ("uav", "default", "relu", "tanh"),
        ("ugv", "default", "tanh", "tanh"),
    ],
)
def test_round_trip_equals_direct_forward(tmp_path, group, observation, activation, output):
    rng = np.random.default_rng(0)
    cfg = ReconConfig.paper(episode_steps=100)
    folder, args = make_policy(
        tmp_path,
        rng,
        group=group,
        observation=observation,
        config=cfg,
        activation=activation,
        output=output,
    )
    pol = load_policy(folder)
    assert isinstance(pol, MLPPolicy)
    assert (pol.group, pol.obs_dim, pol.act_dim) == (
        group,
        args["layers"][0][0].shape[1],
        args["layers"][-1][0].shape[0],
    )
    assert pol.config == cfg and pol.metadata["training"] == {"seed": 3}
    obs = rng.normal(0, 2, (3, 4, default_obs_dim(group, cfg)))
    act, state = pol.predict(obs)
    assert state is None and act.shape == (3, 4, pol.act_dim) and act.dtype == np.float64
    ref = reference_forward(
        obs, group, observation, cfg, args["layers"], activation, output, args["obs_norm"]
    )
    scale = cfg.omega_max if group == "uav" else cfg.alpha_max
    np.testing.assert_allclose(act, ref * scale, rtol=1e-6, atol=1e-6 * scale)
    assert np.abs(act).max() <= scale
    # normalized actions are the same actions over the bound; one row acts like the batch
    unit = load_policy(folder, normalize_actions=True)
    np.testing.assert_allclose(unit.predict(obs)[0] * scale, act, rtol=1e-12)
    one, _ = pol.predict(obs[1, 2].astype(np.float32))
    assert one.shape == (pol.act_dim,) and one.dtype == np.float32
    np.testing.assert_allclose(one, act[1, 2], rtol=1e-5, atol=1e-5 * scale)
    # the files are what the format says
    meta = json.loads((folder / POLICY_JSON).read_text())
    assert meta["format"] == "recon-env-policy" and meta["version"] == 1
    assert meta["hidden"] == [16, 8] and meta["observation"] == observation
    from safetensors.numpy import load_file

    names = set(load_file(str(folder / WEIGHTS)))
    layers = ("hidden.0", "hidden.1", "out")
    assert names == {f"{k}.{p}" for k in layers for p in ("weight", "bias")}


def test_config_json_round_trip():
    cfg = ReconConfig.paper(
        graph="ring", d=(0.3, 0.6), packet_loss=0.1, tdma_order=(2, 0, 1, 3, 4, 5, 6)
    )
    back = config_from_json(json.loads(json.dumps(config_to_json(cfg))))
    assert back == cfg


def test_wrong_observation_width_is_named(tmp_path):
    folder, _ = make_policy(tmp_path, np.random.default_rng(1))
    pol = load_policy(folder)
    with pytest.raises(ValueError, match="width"):
        pol.predict(np.zeros((2, default_obs_dim("uav", pol.config) + 1)))


def _corrupt_cases(folder: Path) -> dict[str, tuple[Path, callable]]:
    pj, wf = folder / POLICY_JSON, folder / WEIGHTS

    def edit_json(**changes):
        def run():
            meta = json.loads(pj.read_text())
            meta.update(changes)
            pj.write_text(json.dumps(meta))

        return run

    def truncate(file, n):
        return lambda: file.write_bytes(file.read_bytes()[:n])

    def reshape_weights():
        from safetensors.numpy import load_file, save_file

        t = load_file(str(wf))
        t["hidden.1.weight"] = t["hidden.1.weight"][:, :-1].copy()
        save_file(t, str(wf))

    def drop_tensor():
        from safetensors.numpy import load_file, save_file

        t = load_file(str(wf))
        del t["out.bias"]
        save_file(t, str(wf))

    return {
        "missing policy.json": (pj, pj.unlink),
        "missing weights": (wf, wf.unlink),
        "truncated policy.json": (pj, truncate(pj, 40)),
        "truncated weights": (wf, truncate(wf, 100)),
        "weights header only": (wf, truncate(wf, 8)),
        "garbage weights": (wf, lambda: wf.write_bytes(b"\x80\x04not safetensors" * 10)),
        "layer shapes inconsistent": (wf, reshape_weights),
        "tensor missing": (wf, drop_tensor),
        "obs_dim mismatch": (pj, edit_json(obs_dim=41)),
        "wrong format": (pj, edit_json(format="something-else")),
        "future version": (pj, edit_json(version=99)),
        "bad group": (pj, edit_json(group="tank")),
        "bad activation": (pj, edit_json(activation="gelu")),
        "bad norm": (
            pj,
            edit_json(obs_norm={"mean": [0.0], "var": [1.0], "clip": 10.0, "epsilon": 1e-8}),
        ),
        "hidden widths differ": (pj, edit_json(hidden=[16, 9])),
        "bad config field": (pj, edit_json(config={"n_ugv": 7, "warp_drive": 1})),
        "not an object": (pj, lambda: pj.write_text("[1, 2, 3]")),
        "version true": (pj, edit_json(version=True)),
        "version 1.0": (pj, edit_json(version=1.0)),
        "version '1'": (pj, edit_json(version="1")),
        "nested brackets": (pj, lambda: pj.write_text("[" * 100_000)),
        "nested objects": (pj, lambda: pj.write_text('{"a": ' * 50_000 + "1" + "}" * 50_000)),
        "nested in config": (pj, edit_json(config={"d": [[[[[[[[[[[[1.0]]]]]]]]]]]]})),
        "sparse 1 GiB": (pj, lambda: os.truncate(pj, 1 << 30)),
        "one byte over the cap": (pj, lambda: _pad(pj, MAX_POLICY_JSON_BYTES + 1)),
    }


def _pad(file: Path, size: int) -> None:
    """A valid policy.json of ``size`` bytes (trailing white space)."""
    text = file.read_text()
    file.write_text(text + " " * (size - len(text.encode())))


@pytest.mark.parametrize("case", list(_corrupt_cases(Path("x"))))
def test_bad_files_raise_valueerror_naming_the_file(tmp_path, case):
    folder, _ = make_policy(tmp_path, np.random.default_rng(2))
    file, corrupt = _corrupt_cases(folder)[case]
    corrupt()
    with pytest.raises(ValueError) as err:
        load_policy(folder)
    assert str(file) in str(err.value) or (
        case == "missing policy.json" and str(folder) in str(err.value)
    )


def test_policy_json_size_is_checked_before_reading(tmp_path):
    """A sparse 1 GiB policy.json is refused at once without reading it; a file of exactly
    the cap still loads (the cap, 1 MiB, is far above a real policy.json's few kilobytes)."""
    folder, _ = make_policy(tmp_path, np.random.default_rng(2))
    pj = folder / POLICY_JSON
    assert pj.stat().st_size < MAX_POLICY_JSON_BYTES // 50
    original = pj.read_text()
    _pad(pj, MAX_POLICY_JSON_BYTES)
    assert load_policy(folder).obs_dim > 0
    pj.write_text(original)
    os.truncate(pj, 1 << 30)
    tracemalloc.start()
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=rf"{pj}: 1073741824 bytes; .* at most {1 << 20}"):
        load_policy(folder)
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert elapsed < 0.5 and peak < 4 << 20, (elapsed, peak)


def test_deep_nesting_is_a_valueerror_not_recursionerror(tmp_path):
    folder, _ = make_policy(tmp_path, np.random.default_rng(2))
    for text in ("[" * 100_000, '{"a": ' * 100_000, "[" * 5_000 + "]" * 5_000):
        (folder / POLICY_JSON).write_text(text)
        with pytest.raises(ValueError, match=str(folder / POLICY_JSON)) as err:
            load_policy(folder)
        assert not isinstance(err.value, RecursionError)


@pytest.mark.parametrize("version", [True, 1.0, "1", 0, 2, None, [1]])
def test_only_the_integer_version_1_is_read(tmp_path, version):
    folder, _ = make_policy(tmp_path, np.random.default_rng(2))
    pj = folder / POLICY_JSON
    meta = json.loads(pj.read_text())
    assert meta["version"] == 1 and type(meta["version"]) is int
    pj.write_text(json.dumps({**meta, "version": version}))
    with pytest.raises(ValueError, match='unsupported "version"') as err:
        load_policy(folder)
    assert str(err.value).startswith(f'{pj}: unsupported "version" {version!r}')


def test_shipped_names_paths_and_their_escapes(tmp_path, monkeypatch):
    """A bare shipped name loads the shipped folder; a policy folder of the same name in the
    current directory makes it ambiguous (both named); ./NAME, path:NAME and a Path are the
    folder, pretrained:NAME the shipped policy; path:P takes + and = literally."""
    from recon_env.policies.policy_file import policy_location, pretrained_folder

    shipped = pretrained_folder("uav-robust")
    assert shipped == ROOT / "baselines" / "pretrained" / "uav-robust"
    monkeypatch.chdir(tmp_path)
    by_name = load_policy("uav-robust")
    assert by_name.name == "uav-robust" and policy_location("uav-robust") == shipped
    mine, _ = make_policy(tmp_path / "own", np.random.default_rng(4))
    for name in ("uav-robust", "pretrained", "run+1", "lr=3e-4", "2026-01-01T00:00+01:00"):
        (tmp_path / name).mkdir()
        for f in (POLICY_JSON, WEIGHTS):
            (tmp_path / name / f).write_bytes((mine / f).read_bytes())
    for name in ("uav-robust", "pretrained"):
        with pytest.raises(ValueError, match="ambiguous") as err:
            load_policy(name)
        text = str(err.value)
        assert str(tmp_path / name) in text and str(pretrained_folder(name)) in text
        assert f"./{name}" in text and f"pretrained:{name}" in text
        for spec in (f"./{name}", f"path:{name}", Path(name)):
            assert load_policy(spec).obs_dim == mine_dim(mine)
        assert policy_location(f"pretrained:{name}") == pretrained_folder(name)
    # a folder of the same name that is not a policy folder does not shadow the name
    (tmp_path / "ugv-flock").mkdir()
    assert policy_location("ugv-flock") == pretrained_folder("ugv-flock")
    for name in ("run+1", "lr=3e-4", "2026-01-01T00:00+01:00"):
        assert load_policy(f"path:{name}").obs_dim == mine_dim(mine)
        assert load_policy(str(tmp_path / name)).obs_dim == mine_dim(mine)
    for bad, why in (
        ("", "empty"),
        ("   ", "empty"),
        ("path:", "needs a path"),
        ("pretrained:", "no shipped policy"),
        ("pretrained:../uav-robust", "no shipped policy"),
        ("pretrained:/etc", "no shipped policy"),
        ("no-such-policy", "neither a shipped policy nor a path"),
        ("../nowhere", "does not exist"),
    ):
        with pytest.raises(ValueError, match=why):
            load_policy(bad)
    with pytest.raises(TypeError, match="a name or a path"):
        load_policy(3)


def mine_dim(folder: Path) -> int:
    return json.loads((folder / POLICY_JSON).read_text())["obs_dim"]


def test_mismatched_configuration_is_named(tmp_path):
    folder, _ = make_policy(tmp_path, np.random.default_rng(3))
    with pytest.raises(ValueError, match="this configuration") as err:
        load_policy(folder, ReconConfig.paper(d=(0.3, 0.6, 0.9)))
    assert str(folder / POLICY_JSON) in str(err.value)
    # a configuration of the same width is accepted and acts with its own bound
    pol = load_policy(folder, ReconConfig.paper(omega_max=400.0))
    assert pol.action_scale == 400.0
    # the loaded network, moved to another configuration: the same check, the same actions
    base = load_policy(folder)
    moved = base.for_config(ReconConfig.paper(omega_max=400.0))
    obs = np.random.default_rng(0).normal(size=(6, moved.input_dim))
    np.testing.assert_allclose(moved.predict(obs)[0], pol.predict(obs)[0], rtol=1e-12)
    np.testing.assert_allclose(moved.predict(obs)[0] * 300.0, base.predict(obs)[0] * 400.0)
    with pytest.raises(ValueError, match="this configuration"):
        base.for_config(ReconConfig.paper(d=(0.3, 0.6, 0.9)))


def test_not_a_policy_folder(tmp_path):
    zip_file = tmp_path / "model.zip"
    zip_file.write_bytes(b"PK\x03\x04")
    for p in (tmp_path, zip_file, tmp_path / "absent"):
        with pytest.raises(ValueError, match=str(p)):
            load_policy(p)


def test_save_checks_before_writing(tmp_path):
    rng = np.random.default_rng(4)
    cfg = ReconConfig.paper()
    dim = transformed_obs_dim("uav_body", "uav", cfg)
    good = random_layers(rng, [dim, 8, 1])
    bad_cases = {
        "shapes": [good[0], (good[1][0][:, :-1], good[1][1])],
        "obs_dim": random_layers(rng, [dim + 1, 8, 1]),
        "act_dim": random_layers(rng, [dim, 8, 2]),
        "nan": [good[0], (good[1][0] * np.nan, good[1][1])],
    }
    for name, layers in bad_cases.items():
        target = tmp_path / name
        with pytest.raises(ValueError, match="save_policy"):
            save_policy(
                target,
                group="uav",
                layers=layers,
                activation="tanh",
                output="clip",
                observation="uav_body",
                config=cfg,
            )
        assert not target.exists(), name
    with pytest.raises(ValueError, match="JSON-safe"):
        save_policy(
            tmp_path / "meta",
            group="uav",
            layers=good,
            activation="tanh",
            output="clip",
            observation="uav_body",
            training={"x": object()},
        )
    assert not (tmp_path / "meta").exists()


def test_loading_never_unpickles(tmp_path, monkeypatch):
    folder, _ = make_policy(tmp_path, np.random.default_rng(5))
    # a pickle beside the policy is never read
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps({"x": 1}))

    def forbidden(*a, **k):
        raise AssertionError("loading a policy file must not unpickle")

    monkeypatch.setattr(pickle, "load", forbidden)
    monkeypatch.setattr(pickle, "loads", forbidden)
    monkeypatch.setattr(pickle, "Unpickler", forbidden)
    torch = pytest.importorskip("torch")
    monkeypatch.setattr(torch, "load", forbidden)
    pol = load_policy(folder)
    assert np.isfinite(pol.predict(np.zeros(default_obs_dim("uav", pol.config)))[0]).all()


@pytest.mark.slow
def test_loading_imports_neither_torch_nor_sb3(tmp_path):
    folder, _ = make_policy(tmp_path, np.random.default_rng(6))
    code = (
        "import sys; from recon_env.policies.policy_file import load_policy; "
        f"p = load_policy({str(folder)!r}); import numpy as np; "
        "a = p.predict(np.zeros(p.input_dim))[0]; "
        "bad = [m for m in ('torch', 'stable_baselines3', 'cloudpickle') if m in sys.modules]; "
        "assert not bad, bad; print(a.shape)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=240
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(1,)"


def test_baselines_never_imports_training():
    """``training`` builds on ``baselines``: the loaders read config.json
    themselves."""
    from test_kernels import _imported_modules  # the import walker of the layering test

    offenders = {
        f"{path.relative_to(ROOT)}: {name}"
        for path in sorted((ROOT / "baselines").rglob("*.py"))
        for name in _imported_modules(path)
        if name.split(".")[0] == "training"
    }
    assert not offenders, sorted(offenders)
