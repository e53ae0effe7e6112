"""The trainers' configurations and command lines on bad input: MarlConfig / TrainConfig field
types, ``python -m training.marl`` and ``python -m training.export`` (one line on stderr, exit
status 2, no traceback, nothing written), the printed figures, the throughput benchmark's
skip message."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from training.marl_config import MarlConfig
from training.sb3_config import (
    MAX_JSON_DEPTH,
    MAX_SEED,
    TrainConfig,
    apply_set,
    check_scalar,
    json_depth,
    read_json,
)

ROOT = Path(__file__).resolve().parents[1]
TINY_MARL = {
    "n_envs": 4,
    "rollout_steps": 8,
    "total_frames": 32,
    "minibatch_size": 32,
    "n_epochs": 1,
    "env_overrides": {"episode_steps": 12},
    "eval_overrides": {"episode_steps": 20},
    "eval_seeds": [1000, 1001],
    "tensorboard": False,
}


def run_cli(
    *args: str, env: dict[str, str] | None = None, timeout: float = 300
) -> subprocess.CompletedProcess:
    """``python -m ARGS`` from the repository root, with this checkout imported."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def run_main(module: str, *args: str, env: dict[str, str] | None = None):
    """``python -m MODULE ARGS`` as ``MODULE.main(ARGS)`` in this process, from the repository
    root: the status main returns (or argparse's SystemExit) and what it printed, as the
    CompletedProcess of :func:`run_cli` (a subprocess per case costs seconds of imports; the
    process itself is checked by the tests that keep :func:`run_cli`)."""
    import contextlib
    import importlib
    import io
    from unittest import mock

    main = importlib.import_module(module).main
    out, err = io.StringIO(), io.StringIO()
    with (
        contextlib.chdir(ROOT),
        mock.patch.dict(os.environ, env or {}),
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
    ):
        try:
            code = main(list(args))
        except SystemExit as exc:
            code = exc.code
    return subprocess.CompletedProcess([module, *args], code, out.getvalue(), err.getvalue())


def assert_usage_error(proc: subprocess.CompletedProcess, *words: str) -> str:
    """Exit status 2, one line on stderr naming ``words``, no traceback."""
    err = proc.stderr
    assert proc.returncode == 2, (proc.returncode, err[-2000:])
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def deep_list(depth: int) -> str:
    return "[" * depth + "]" * depth


def deep_object(depth: int) -> str:
    return '{"a": ' * depth + "1" + "}" * depth


# ---------------------------------------------------------------------- field types
BAD_FIELDS = [
    # booleans only as booleans: not the strings of --set, not 0/1
    ("normalize_obs", "False"),
    ("normalize_obs", "false"),
    ("normalize_reward", 0),
    ("terminate_on_collision", "False"),
    ("tensorboard", 1),
    # no booleans in numeric fields
    ("gamma", True),
    ("learning_rate", False),
    ("n_envs", True),
    ("seed", False),
    # NaN, infinity, huge
    ("learning_rate", float("nan")),
    ("clip_obs", float("inf")),
    ("gamma", float("-inf")),
    ("log_std_init", 1e300),
    ("seed", 2**64),
    ("seed", MAX_SEED + 1),
    ("torch_threads", 10**6),
    ("eval_seeds", [MAX_SEED + 1]),
    # wrong types and nested lists
    ("gamma", "0.99"),
    ("log_std_init", "abc"),
    ("n_envs", 1e9),
    ("n_envs", "4"),
    ("eval_seeds", [[1000]]),
    ("eval_seeds", [1000.5]),
    ("activation", ["tanh"]),
    ("env_overrides", [1]),
    ("reward_weights", {"w_radius": "abc"}),
    ("reward_weights", {"w_radius": float("nan")}),
    ("reward_weights", {"no_such_weight": 1.0}),
]
MARL_ONLY = [
    ("anneal_lr", "True"),
    ("stop_at_on_orbit", "abc"),
    ("stop_at_on_orbit", True),
    ("numba_threads", True),
    ("hidden", [[64]]),
    ("hidden", [10**9]),
    ("hidden", ["64"]),
    ("groups", [["uav"]]),
    ("ugv_reward_weights", {"w_velocity": float("inf")}),
    ("residual_scale", {"uav": True}),
    ("clip_epsilon", True),
]
TRAIN_ONLY = [
    ("progress_bar", "False"),
    ("target_kl", True),
    ("net_arch", [[64]]),
    ("net_arch", ["64"]),
    ("net_arch", [64.5]),
    ("tau", float("nan")),
    ("observation", "no_such_hook"),
]


@pytest.mark.parametrize(("field", "value"), BAD_FIELDS + MARL_ONLY, ids=repr)
def test_marl_config_refuses_bad_field_values(field, value):
    with pytest.raises(ValueError, match=rf"MarlConfig.*{field}"):
        MarlConfig.from_dict({field: value})


@pytest.mark.parametrize(("field", "value"), BAD_FIELDS + TRAIN_ONLY, ids=repr)
def test_train_config_refuses_bad_field_values(field, value):
    with pytest.raises(ValueError, match=rf"TrainConfig.*{field}"):
        TrainConfig.from_dict({field: value})


@pytest.mark.parametrize("cls", [MarlConfig, TrainConfig])
def test_configs_take_real_booleans_and_numbers(cls):
    tc = cls.from_dict({"normalize_obs": False, "gamma": 1, "seed": np.int64(7)})
    assert tc.normalize_obs is False and type(tc.normalize_obs) is bool
    assert tc.gamma == 1.0 and type(tc.gamma) is float  # an int in a float field
    assert tc.seed == 7 and type(tc.seed) is int  # numpy ints become Python ints
    assert cls.from_dict(json.loads(tc.to_text())) == tc  # config.json round-trips
    assert cls.from_dict({"normalize_obs": np.bool_(True)}).normalize_obs is True


@pytest.mark.parametrize("cls", [MarlConfig, TrainConfig])
def test_configs_refuse_values_that_are_not_plain_json(cls):
    nested: object = 1
    for _ in range(MAX_JSON_DEPTH + 1):
        nested = {"a": nested}
    with pytest.raises(ValueError, match="eval_overrides"):
        cls.from_dict({"eval_overrides": {"episode_steps": nested}})
    with pytest.raises(ValueError, match="eval_overrides"):
        cls.from_dict({"eval_overrides": {"d": (float("nan"),) * 4}})


def test_check_scalar_names_the_field_and_the_reason():
    with pytest.raises(ValueError, match=r"^X\.f: must be a boolean .* got 'False'"):
        check_scalar("X.f", "bool", "False")
    with pytest.raises(ValueError, match=r"X\.g: must be a number or null, not a boolean"):
        check_scalar("X.g", "float", True, optional=True)
    with pytest.raises(ValueError, match="exceeds the limit"):
        check_scalar("X.g", "float", 10**400)  # an int too large for a float
    assert check_scalar("X.g", "float", None, optional=True) is None


def test_set_values_are_json_and_items_need_an_equals_sign():
    fields: dict = {}
    apply_set(fields, ["normalize_obs=false", "gamma=0.9", "activation=relu", "hidden=[32]"])
    assert fields == {"normalize_obs": False, "gamma": 0.9, "activation": "relu", "hidden": [32]}
    assert MarlConfig.from_dict(fields).normalize_obs is False
    apply_set(fields, ["normalize_obs=False"])  # Python's spelling stays a string ...
    with pytest.raises(ValueError, match=r"normalize_obs: must be a boolean \(JSON true"):
        MarlConfig.from_dict(fields)  # ... which a boolean field refuses
    for item in ("gamma", "=3"):
        with pytest.raises(ValueError, match="FIELD=VALUE"):
            apply_set({}, [item])
    with pytest.raises(ValueError, match="env_overrides: nested"):
        apply_set({}, ["env_overrides=" + deep_list(100_000)])


def test_read_json_names_the_file_and_the_reason(tmp_path):
    (tmp_path / "deep.json").write_text(deep_list(100_000))
    (tmp_path / "deep_obj.json").write_text(deep_object(MAX_JSON_DEPTH + 1))
    (tmp_path / "list.json").write_text("[1, 2]")
    (tmp_path / "bad.json").write_text("{nope")
    (tmp_path / "ok.json").write_text(deep_object(MAX_JSON_DEPTH))
    with open(tmp_path / "huge.json", "wb") as fh:  # sparse: refused by its size, unread
        fh.truncate(1 << 30)
    cases = {
        "huge.json": "more than a configuration file holds",
        "missing.json": "no such file",
        ".": "not a file",
        "deep.json": "nested deeper",
        "deep_obj.json": "nested deeper",
        "list.json": "must hold a JSON object, got list",
        "bad.json": "cannot be read as JSON",
    }
    for name, reason in cases.items():
        with pytest.raises(ValueError, match=re.escape(reason)) as exc:
            read_json(tmp_path / name, "--config")
        assert str(exc.value).startswith("--config ")
    assert json_depth(read_json(tmp_path / "ok.json", "x")) == MAX_JSON_DEPTH


# ---------------------------------------------------------------------- python -m training.marl
@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "deep.json").write_text(deep_list(100_000))
    deep_conditions = json.dumps(TINY_MARL)[:-1] + ', "conditions": ' + deep_object(40) + "}"
    (d / "deep_obj.json").write_text(deep_conditions)
    (d / "notes.txt").write_text("not a checkpoint\n")
    (d / "fake.pt").write_bytes(b"\x80\x04garbage")
    (d / "folder").mkdir()
    (d / "tiny.json").write_text(json.dumps(TINY_MARL))
    return d


MARL_CASES = {
    # the reported cases, then variants
    "missing config": (["--config", "{d}/nope.json"], ["--config", "no such file"]),
    "config in a missing folder": (["--config", "{d}/no/dir/c.json"], ["no such file"]),
    "directory config": (["--config", "{d}/folder"], ["--config", "not a file"]),
    "deeply nested config": (["--config", "{d}/deep.json"], ["nested deeper"]),
    "nested object config": (["--config", "{d}/deep_obj.json"], ["nested deeper"]),
    "log_std_init=abc": (["--set", "log_std_init=abc"], ["log_std_init"]),
    "log_std_init=NaN": (["--set", "log_std_init=NaN"], ["log_std_init", "finite"]),
    "stop_at_on_orbit=abc": (["--set", "stop_at_on_orbit=abc"], ["stop_at_on_orbit"]),
    "stop_at_on_orbit=true": (["--set", "stop_at_on_orbit=true"], ["stop_at_on_orbit"]),
    "terminate_on_collision=False": (
        ["--set", "terminate_on_collision=False"],
        ["terminate_on_collision", "boolean"],
    ),
    "normalize_obs=0": (["--set", "normalize_obs=0"], ["normalize_obs", "boolean"]),
    "gamma=true": (["--set", "gamma=true"], ["gamma", "not a boolean"]),
    "seed=2**64": (["--set", "seed=18446744073709551616"], ["seed"]),
    "seed=2**32": (["--seed", str(2**32)], ["seed", str(MAX_SEED)]),
    "set without =": (["--set", "gamma"], ["--set", "FIELD=VALUE"]),
    "resume a text file": (["--resume", "{d}/notes.txt"], ["--resume", "not a training.marl"]),
    "resume a fake pickle": (["--resume", "{d}/fake.pt"], ["--resume", "not a training.marl"]),
    "resume a folder": (["--resume", "{d}/folder"], ["--resume", "not a file"]),
    "resume nothing": (["--resume", "{d}/none.pt"], ["--resume", "no such file"]),
    "empty --out": (["--out="], ["--out ''"]),
    "seeds 0": (["--seeds", "0"], ["seeds", "[1, 1024]"]),
    "seeds -3": (["--seeds", "-3"], ["seeds"]),
    "seeds=true": (["--set", "seeds=true"], ["seeds", "not a boolean"]),
    "seeds=1.5": (["--set", "seeds=1.5"], ["seeds"]),
    "seeds past the last seed": (["--seed", str(MAX_SEED), "--seeds", "2"], ["seed + seeds - 1"]),
    "seeds with --resume": (
        ["--seeds", "2", "--resume", "{d}/notes.txt"],
        ["--resume", "continues one run"],
    ),
}


def _marl_case(case, bad_inputs, run):
    args, words = MARL_CASES[case]
    out = bad_inputs / f"run_{abs(hash(case))}"
    args = [a.format(d=bad_inputs) for a in args]
    if "--config" not in args:
        args = ["--config", str(bad_inputs / "tiny.json"), *args]
    if not any(a.startswith("--out") for a in args):
        args += ["--out", str(out)]
    assert_usage_error(run("training.marl", *args), *words)
    assert not out.exists() and not (ROOT / "runs" / "uav_mappo_seed0" / "config.json").exists()


@pytest.mark.parametrize("case", list(MARL_CASES))
def test_marl_cli_refuses_bad_input_before_creating_the_run(case, bad_inputs):
    _marl_case(case, bad_inputs, run_main)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["missing config", "log_std_init=NaN", "seeds -3"])
def test_marl_cli_refuses_bad_input_in_a_process(case, bad_inputs):
    """The same from ``python -m training.marl``: the status and the one line of the process
    itself (a warning or a traceback printed at exit would show here)."""
    _marl_case(case, bad_inputs, run_cli)


@pytest.mark.parametrize(
    ("items", "words"),
    [
        (["n_envs=1000000000"], ["B = 1000000000", "GiB"]),  # the simulator's state tables
        (["rollout_steps=100000000", "n_envs=1000"], ["rollout_steps = 100000000", "GiB"]),
        (["rollout_steps=10000000", "n_envs=100", "seeds=1000"], ["seeds = 1000", "GiB"]),
    ],
    ids=["n_envs", "rollout_steps", "seeds"],
)
def test_marl_cli_refuses_a_run_larger_than_memory(items, words, bad_inputs, tmp_path):
    out = tmp_path / "run"
    sets = [a for item in items for a in ("--set", item)]
    cfg = str(bad_inputs / "tiny.json")
    limit = {"RECON_ENV_MEMORY_LIMIT": str(8 * 2**30)}  # whatever the machine has free
    proc = run_main("training.marl", "--config", cfg, *sets, "--out", str(out), env=limit)
    assert_usage_error(proc, *words)
    assert not out.exists()


@pytest.mark.parametrize(
    ("fields", "words"),
    [
        ({"rollout_steps": 10_000_000, "n_envs": 100, "seeds": 1000}, ["seeds = 1000", "GiB"]),
        ({"rollout_steps": 1_000_000, "n_envs": 3000, "seeds": 300}, ["seeds = 300", "GiB"]),
        ({"n_envs": 1_000_000_000, "seeds": 2}, ["B = 2000000000", "GiB"]),
    ],
    ids=["seeds-1000", "seeds-300", "state-tables"],
)
def test_marl_prepare_refuses_before_building_the_run(fields, words, monkeypatch):
    """A run larger than memory is refused from the estimate before its environments and
    networks are built: the only trainer built is one of one environment of one run (none
    when the state tables alone are too large)."""
    import training.marl as marl

    built: list[tuple[int, int]] = []
    real = marl.Trainer

    class Recording(real):
        def __init__(self, tc, seed_offset=0):
            built.append((tc.seeds, tc.n_envs))
            super().__init__(tc, seed_offset)

    monkeypatch.setattr(marl, "Trainer", Recording)
    monkeypatch.setenv("RECON_ENV_MEMORY_LIMIT", str(8 * 2**30))
    tc = MarlConfig(**TINY_MARL).replace(**fields)
    with pytest.raises(MemoryError) as info:
        marl.prepare(tc)
    for word in words:
        assert word in str(info.value)
    assert built == ([] if "B = " in words[0] else [(1, 1)])


def test_marl_rollout_estimate_grows_as_environments_times_seeds():
    """What the early refusal relies on: an iteration's arrays of K runs of B environments
    are K x B times those of one environment of run 0."""
    from training.marl import Trainer

    tc = MarlConfig(**TINY_MARL).replace(n_envs=3, seeds=2)
    one = Trainer(tc.seed_config(0).replace(n_envs=1)).rollout_bytes()
    assert one > 0
    assert Trainer(tc).rollout_bytes() == 6 * one


FIGURE = re.compile(r"-?\d+(?:\.\d+)?(?:e[+-]\d+)?")


def significant_digits(text: str) -> int:
    mantissa = text.lstrip("-").split("e")[0].replace(".", "").lstrip("0")
    return len(mantissa)


@pytest.mark.slow
def test_marl_cli_prints_rounded_figures_and_keeps_an_existing_run(bad_inputs, tmp_path):
    out = tmp_path / "run"
    proc = run_cli("training.marl", "--config", str(bad_inputs / "tiny.json"), "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    head = lines[0]
    m = re.search(r"agent-steps in (\S+) s \((\S+) /s\)", head)
    assert m, head
    wall, rate = m.groups()
    assert significant_digits(wall) <= 4
    assert significant_digits(rate) <= 4 or ("." not in rate and float(rate) >= 1e4)
    metric_lines = [ln for ln in lines[1:] if ": learned " in ln]
    assert len(metric_lines) == 7  # the UAV metrics of training.evaluate.GROUP_METRICS
    ev = json.loads((out / "evaluation.json").read_text())
    for ln in metric_lines:
        key, rest = ln.strip().split(": learned ")
        learned, analytic = rest.split(" / analytic ")
        for printed, value in ((learned, ev["learned"][key]), (analytic, ev["analytic"][key])):
            if value is None:
                assert printed == "n/a"
                continue
            assert FIGURE.fullmatch(printed), printed
            assert significant_digits(printed) <= 4 or float(printed) >= 1e4, printed
            assert math.isclose(float(printed), value, rel_tol=1e-3, abs_tol=1e-12)

    # a second run into the same folder: refused, the run left as it was
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    again = run_main("training.marl", "--config", str(bad_inputs / "tiny.json"), "--out", str(out))
    assert_usage_error(again, "--out", "already holds a run", "--resume")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    # --out an existing file: refused, the file kept
    (tmp_path / "file").write_text("mine\n")
    proc = run_main(
        "training.marl", "--config", str(bad_inputs / "tiny.json"), "--out", str(tmp_path / "file")
    )
    assert_usage_error(proc, "--out", "not a folder")
    assert (tmp_path / "file").read_text() == "mine\n"
    # --resume with a changed field: refused before anything is written
    proc = run_main(
        "training.marl",
        "--resume",
        str(out / "checkpoints" / "last.pt"),
        "--set",
        "learning_rate=0.1",
        "--out",
        str(tmp_path / "other"),
    )
    assert_usage_error(proc, "--resume", "learning_rate")
    assert not (tmp_path / "other").exists()


def test_figure_rounds_to_four_significant_digits():
    from training.marl import figure

    assert figure(0.00019166666666666667) == "0.0001917"
    assert figure(8.242024599924044) == "8.242"
    assert figure(93.88459267187287) == "93.88"
    assert figure(43833.1) == "43833" and figure(12) == "12" and figure(None) == "n/a"
    assert figure(1.5e20) == "1.5e+20"


# ---------------------------------------------------------------------- python -m training.export
@pytest.fixture(scope="module")
def sb3_run(tmp_path_factory):
    pytest.importorskip("stable_baselines3")
    from training import train as train_mod

    root = tmp_path_factory.mktemp("sb3")
    tc = TrainConfig(
        group="uav",
        algo="ppo",
        n_envs=1,
        total_timesteps=256,
        n_steps=64,
        batch_size=64,
        n_epochs=1,
        eval_freq=0,
        checkpoint_freq=0,
        progress_bar=False,
        tensorboard=False,
        net_arch=(8, 8),
    )
    train_mod.train(tc, root / "run")
    return root / "run"


def _run_copy(run: Path, dest: Path, **config_changes: object) -> Path:
    import shutil

    shutil.copytree(run, dest)
    cfg = json.loads((dest / "config.json").read_text())
    cfg.update(config_changes)
    (dest / "config.json").write_text(json.dumps(cfg))
    return dest


@pytest.mark.slow
def test_export_refuses_bad_input_and_writes_nothing(sb3_run, tmp_path):
    # --out an existing file (and a variant: a symlink to one)
    target = tmp_path / "file.txt"
    target.write_text("mine\n")
    (tmp_path / "link").symlink_to(target)
    for run, out in ((run_cli, target), (run_main, tmp_path / "link")):  # one in a process
        proc = run("training.export", str(sb3_run), "--out", str(out))
        assert_usage_error(proc, "--out", "not a folder")
        assert target.read_text() == "mine\n"
    # --out '' (the working directory): refused
    proc = run_main("training.export", str(sb3_run), "--out=")
    assert_usage_error(proc, "--out ''")
    assert not (ROOT / "policy.json").exists()
    # a string gamma in the run's config (and a variant: a string boolean)
    strings = (("gamma", {"gamma": "0.99"}), ("normalize_obs", {"normalize_obs": "false"}))
    for name, change in strings:
        run = _run_copy(sb3_run, tmp_path / f"run_{name}", **change)
        proc = run_main("training.export", str(run), "--out", str(tmp_path / f"out_{name}"))
        assert_usage_error(proc, "config.json", f"TrainConfig.{name}")
        assert not (tmp_path / f"out_{name}").exists()
    # a deeply nested config.json (a list, and a variant: an object)
    for name, text in (("list", deep_list(100_000)), ("object", deep_object(60))):
        run = _run_copy(sb3_run, tmp_path / f"deep_{name}")
        (run / "config.json").write_text(text)
        proc = run_main("training.export", str(run), "--out", str(tmp_path / f"out_{name}"))
        assert_usage_error(proc, "config.json", "nested deeper")
        assert not (tmp_path / f"out_{name}").exists()
    # --evaluate with bad seeds: refused before the export is written
    for seeds in ("5-1", "1000-", "-1,3", "7,7", str(MAX_SEED + 1)):
        out = tmp_path / f"out_seeds_{abs(hash(seeds))}"
        args = ["--out", str(out), "--evaluate", f"--seeds={seeds}"]
        proc = run_main("training.export", str(sb3_run), *args)
        assert_usage_error(proc, "--seeds")
        assert not out.exists()


@pytest.mark.slow
def test_export_with_good_input_still_exports(sb3_run, tmp_path):
    from recon_env.policies.policy_file import load_policy

    out = tmp_path / "policy"
    proc = run_cli("training.export", str(sb3_run), "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert load_policy(out).group == "uav"
    assert (out / "config.json").read_bytes() == (sb3_run / "config.json").read_bytes()


@pytest.mark.slow
def test_training_evaluate_and_train_report_bad_input_on_one_line(tmp_path):
    proc = run_cli("training.evaluate", str(tmp_path), "--seeds", "9-3")
    assert_usage_error(proc, "--seeds")
    proc = run_cli("training.evaluate", str(tmp_path))
    assert_usage_error(proc, "config.json", "no such file")
    proc = run_cli("training.train", "--set", "normalize_obs=False", "--out", str(tmp_path / "r"))
    assert_usage_error(proc, "TrainConfig.normalize_obs")
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------------- training throughput
def _throughput_module():
    path = ROOT / "benchmarks" / "training_throughput.py"
    spec = importlib.util.spec_from_file_location("training_throughput_under_test", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_training_throughput_says_why_rllib_was_skipped(monkeypatch, tmp_path):
    tt = _throughput_module()
    assert "--no-rllib" in tt.rllib_skip_reason(quick=False, no_rllib=True)
    assert "--no-rllib" in tt.rllib_skip_reason(quick=True, no_rllib=True)
    assert "--quick" in tt.rllib_skip_reason(quick=True, no_rllib=False)
    assert tt.rllib_skip_reason(quick=False, no_rllib=False) is None

    # main() with --no-rllib (and without --quick): the recorded reason is --no-rllib
    def measured(*args, **kwargs):
        return {"agent_steps_per_s": 1.0}

    def never(*args, **kwargs):
        raise AssertionError("RLlib measured although skipped")

    monkeypatch.setattr(tt, "measure_marl", lambda *a, **k: {"marl": measured()})
    monkeypatch.setattr(tt, "measure_sb3", measured)
    monkeypatch.setattr(tt, "measure_benchmarl", measured)
    monkeypatch.setattr(tt, "measure_rllib", never)
    match = {"jaxmarl": None, "skipped": "not measured here", "marl_over_jaxmarl": None}
    match["marl_ippo"] = {"agent_steps_per_s": 1.0, "split_s": {}}
    monkeypatch.setattr(tt, "measure_match", lambda quick: match)  # the JaxMARL pair
    out = tmp_path / "tt.json"
    assert tt.main(["--no-rllib", "--json", str(out)]) == 0
    skipped = json.loads(out.read_text())["skipped"]
    assert "--no-rllib" in skipped["rllib"] and "--quick" not in skipped["rllib"]
    assert tt.main(["--quick", "--json", str(out)]) == 0
    assert "--quick" in json.loads(out.read_text())["skipped"]["rllib"]
