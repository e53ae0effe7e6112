"""training.marl_ray's split mode (the configuration's batch split across Ray collectors) and
benchmarks/marl_ray_scaling.py: c collectors learn what training.marl alone learns, bit for
bit; the benchmark's JSON and its summary; the command lines' refusals."""

from __future__ import annotations

import csv
import importlib.util
import itertools
import json
import os
import signal
import sys
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.ray  # Ray instances and a Ray Cluster: one at a time (conftest.py)

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from training import marl, marl_ray  # noqa: E402
from training.marl_config import MarlConfig  # noqa: E402

CONFIG = ROOT / "training/configs/uav_mappo_fast.json"
#: a tiny run of the fast UAV configuration: 12-step episodes, so environments reset inside
#: every 8-step rollout; 3 iterations, an evaluation after each of the first two
TINY = {
    "n_envs": 4,
    "rollout_steps": 8,
    "minibatch_size": 32,
    "n_epochs": 2,
    "total_frames": 4 * 8 * 3,
    "env_overrides": {"episode_steps": 12},
    "eval_seeds": [1000],
    "eval_steps": 20,
    "eval_every": 32,
    "stop_at_on_orbit": None,
    "tensorboard": False,
}
TIMES = ("wall_time_s", "agent_steps_per_s")


def tiny(**changes):
    fields = json.loads(CONFIG.read_text())
    fields.update(TINY, **changes)
    return MarlConfig.from_dict(fields)


@pytest.fixture(scope="module")
def ray3():
    ray.init(address="local", num_cpus=3, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _progress(run):
    with open(run / "progress.csv") as fh:
        return [{k: v for k, v in r.items() if k not in TIMES} for r in csv.DictReader(fh)]


def _checkpoint(run):
    import torch

    state = torch.load(str(run / "checkpoints/last.pt"), weights_only=True)
    lr = state["learners"]["uav"]
    return state, lr


# ---------------------------------------------------------------------- the slices
@pytest.mark.parametrize(("n", "c"), [(64, 1), (64, 4), (4, 3), (7, 7), (10, 4)])
def test_slices_cover_the_batch_in_order_within_one_environment_of_each_other(n, c):
    cuts = marl_ray.env_slices(n, c)
    assert len(cuts) == c and cuts[0][0] == 0 and cuts[-1][1] == n
    assert all(a[1] == b[0] for a, b in itertools.pairwise(cuts))
    sizes = [hi - lo for lo, hi in cuts]
    assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1


@pytest.mark.parametrize(("n", "c"), [(4, 5), (64, 65), (4, 0), (4, -1)])
def test_more_collectors_than_environments_is_refused_naming_the_flag(n, c):
    with pytest.raises(ValueError, match="--collectors"):
        marl_ray.env_slices(n, c)


def test_replicate_collectors_draw_noise_of_their_own_and_the_same_again():
    """Each replicate collector's action noise comes from a generator of (seed, collector):
    collectors 0, 1 and 2 draw different noise (before, every collector drew the run seed's
    sequence), and a collector rebuilt (a restart) draws its sequence again."""
    import torch

    config = tiny().to_dict()
    noise = [marl_ray.Collector(config, i).trainer.action_noise()["uav"] for i in (0, 1, 2, 1)]
    assert noise[0].shape == (1, 8, 4 * 4, 1)
    assert not torch.equal(noise[0], noise[1]) and not torch.equal(noise[1], noise[2])
    assert not torch.equal(noise[0], noise[2]) and torch.equal(noise[1], noise[3])
    other = marl_ray.Collector({**config, "seed": 1}, 1).trainer.action_noise()["uav"]
    assert not torch.equal(other, noise[1])  # the seed counts too


def test_split_collectors_draw_no_noise_of_their_own():
    """A split collector steps with the noise the learner sends: its generator is not used
    (two collectors of the same slice given the same noise and weights collect the same)."""
    import torch

    tc = tiny()
    config = tc.to_dict()
    learner = marl.Trainer(tc)
    weights = marl_ray.weights_of(learner)
    noise = {"uav": learner.action_noise()["uav"][:, :, 4:8].numpy().copy()}  # environment 1
    a, b = (marl_ray.Collector(config, 1, (1, 2)) for _ in range(2))
    b.trainer.action_noise()  # its generator moved on: not used
    da, db = a.collect(weights, noise), b.collect(weights, noise)
    assert all(
        torch.equal(
            torch.from_numpy(da["groups"]["uav"][k]), torch.from_numpy(db["groups"]["uav"][k])
        )
        for k in da["groups"]["uav"]
    )
    assert da["batch"].startswith("1:") and da["timings"]["collect"] > 0


# ---------------------------------------------------------------------- bit for bit
@pytest.mark.slow
def test_split_collectors_learn_what_training_marl_alone_learns_bit_for_bit(ray3, tmp_path):
    """1, 2 and 3 collectors (3: slices of 1, 1 and 2 environments) against training.marl in
    one process, same configuration and seed: the same progress rows (but the wall times),
    evaluations, policy files, checkpoint (parameters, Adam moments, observation and return
    statistics, the generator) and frames; every iteration one batch of each collector."""
    import torch

    tc = tiny()
    one = tmp_path / "one"
    alone = marl.train(tc, one)
    ref_state, ref = _checkpoint(one)
    for c in (1, 2, 3):
        run = tmp_path / f"c{c}"
        info = marl_ray.train(tc, run, c)
        assert info["frames"] == alone["frames"] == 96 and info["agent_steps"] == 96 * 4
        assert _progress(run) == _progress(one), c
        assert (run / "evaluations.csv").read_text() == (one / "evaluations.csv").read_text()
        assert json.loads((run / "evaluation.json").read_text()) == json.loads(
            (one / "evaluation.json").read_text()
        )
        weights = "policy_uav/weights.safetensors"
        assert (run / weights).read_bytes() == (one / weights).read_bytes()
        mine = json.loads((run / "policy_uav/policy.json").read_text())
        theirs = json.loads((one / "policy_uav/policy.json").read_text())
        assert mine["obs_norm"] == theirs["obs_norm"]
        state, lr = _checkpoint(run)
        for a, b in zip(lr["params"], ref["params"], strict=True):
            assert torch.equal(a, b)
        for key in ("exp_avg", "exp_avg_sq"):
            for a, b in zip(lr["optim"][key], ref["optim"][key], strict=True):
                assert torch.equal(a, b)
        assert lr["obs_rms"] == ref["obs_rms"] and lr["ret_rms"] == ref["ret_rms"]
        assert lr["ret"] == ref["ret"]
        assert torch.equal(state["torch_rng"], ref_state["torch_rng"])
        rows = [json.loads(x) for x in (run / "collectors.jsonl").read_text().splitlines()]
        assert [r["frames"] for r in rows] == [32, 64, 96]
        assert all(
            [b.split(":")[0] for b in r["batches"]] == [str(i) for i in range(c)] for r in rows
        )
        assert all(r["collect_s"] > 0 and len(r["collector_s"]) == c for r in rows)
        env = info["time_split_s"]
        assert env["environment"] > 0 and env["rollout_inference"] > 0  # the collectors' times


@pytest.mark.slow
def test_a_killed_split_collector_is_restarted_and_its_slice_collected_again(ray3, tmp_path):
    """Collector 1 killed (SIGKILL) after the first iteration: Ray restarts it, its slice is
    asked again, every iteration is the configuration's 32 frames with one batch of each
    collector (ids distinct), the killed process gone from the later ones; the run finishes."""
    killed = []

    def on_iteration(actors, row):
        if row["iteration"] == 0:
            pid = ray.get(actors[1].pid.remote())
            killed.append(pid)
            os.kill(pid, signal.SIGKILL)

    tc = tiny(eval_every=0)
    info = marl_ray.train(tc, tmp_path / "run", 2, on_iteration=on_iteration)
    rows = [json.loads(x) for x in (tmp_path / "run/collectors.jsonl").read_text().splitlines()]
    assert [r["frames"] for r in rows] == [32, 64, 96] and info["frames"] == 96
    ids = [b for r in rows for b in r["batches"]]
    assert len(ids) == 6 and len(set(ids)) == 6
    later = {b.split(":")[1] for r in rows[1:] for b in r["batches"] if b.startswith("1:")}
    assert str(killed[0]) not in later and len(later) == 1
    assert len(_progress(tmp_path / "run")) == 3


def test_more_collectors_than_the_cluster_has_cpus_is_refused_before_anything_is_written(
    ray3, tmp_path
):
    out = tmp_path / "run"
    with pytest.raises(marl_ray.CapacityError, match="--collectors 4: the Ray cluster has 3"):
        marl_ray.train(tiny(), out, 4)
    assert not out.exists()


def test_an_unknown_mode_is_refused(tmp_path):
    with pytest.raises(ValueError, match="--mode"):
        marl_ray.train(tiny(), tmp_path / "o", 1, mode="Split")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--mode", "bogus"], "--mode"),
        (["--mode", ""], "--mode"),
        (["--collectors", "65"], "--collectors"),  # 64 environments to split
        (["--set", "n_envs=2", "--collectors", "3"], "--collectors"),
        (["--out", ""], "--out"),
        (["--out", "  "], "--out"),
        (["--set", "conditions=paper"], "conditions"),
    ],
)
def test_the_cli_refuses_bad_split_arguments_with_one_line(argv, match, tmp_path, capsys):
    out = tmp_path / "o"
    args = ["--config", str(CONFIG), "--out", str(out), *argv]
    assert marl_ray.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err and err.startswith("training.marl_ray: ")
    assert not out.exists()


@pytest.mark.parametrize("held", ["config.json", "progress.jsonl"])
def test_the_cli_refuses_an_out_that_holds_a_run(held, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / held).write_text("{}")
    assert marl_ray.main(["--config", str(CONFIG), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err
    assert sorted(p.name for p in out.iterdir()) == [held]


# ---------------------------------------------------------------------- the benchmark
def _bench():
    spec = importlib.util.spec_from_file_location(
        "marl_ray_scaling", ROOT / "benchmarks/marl_ray_scaling.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(c, seed, ttt, rate, sha="a", frames=32):
    return {
        "collectors": c,
        "seed": seed,
        "reached": ttt is not None,
        "frames_to_target": frames if ttt is not None else None,
        "time_to_target_s": ttt,
        "agent_steps_per_s": rate,
        "collect_agent_steps_per_s": 2 * rate,
        "update_share": 0.5,
        "policy_sha256": sha,
    }


def test_the_summary_takes_medians_and_the_efficiency_of_the_median_times():
    runs = [
        _run(1, 0, 10.0, 100.0),
        _run(1, 1, 30.0, 300.0),
        _run(1, 2, 20.0, 200.0),
        _run(2, 0, 8.0, 250.0),
        _run(2, 1, 6.0, 350.0),
        _run(2, 2, None, 150.0),  # not reached: out of the times, counted
        _run(4, 0, 10.0, 300.0, sha="b"),
    ]
    rows = {r["collectors"]: r for r in _bench().summarize(runs)}
    assert rows[1]["time_to_target_s"] == {"median": 20.0, "min": 10.0, "max": 30.0}
    assert rows[1]["efficiency"] == 1.0 and rows[1]["throughput_ratio"] == 1.0
    assert rows[2]["reached"] == 2 and rows[2]["time_to_target_s"]["median"] == 7.0
    assert rows[2]["efficiency"] == round(20.0 / (2 * 7.0), 3)
    assert rows[2]["throughput_ratio"] == 1.25  # 250 / 200
    assert rows[2]["same_policy_as_1"] is True
    assert rows[4]["efficiency"] == 0.5 and rows[4]["same_policy_as_1"] is False
    assert rows[4]["seeds"] == [0]


def test_the_summary_without_one_collector_or_a_target_has_no_efficiency():
    rows = _bench().summarize([_run(2, 0, None, 10.0), _run(2, 1, None, 30.0)])
    assert rows[0]["efficiency"] is None and rows[0]["throughput_ratio"] is None
    assert rows[0]["same_policy_as_1"] is None and rows[0]["reached"] == 0
    assert rows[0]["frames_to_target"] == {"median": None, "min": None, "max": None}


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--nodes", "0"], "--nodes"),
        (["--nodes", "1", "1"], "each value once"),
        (["--seeds", "-1"], "--seeds"),
        (["--nodes", "65"], "--collectors"),  # more nodes than the 64 environments
        (["--set", "seeds=2"], "seeds"),
        (["--set", "n_envs=nan"], "n_envs"),
        (["--json", "/nonexistent-folder/x.json"], "--json"),
        (["--config", "/nonexistent.json"], "--config"),
    ],
)
def test_the_benchmark_refuses_bad_arguments_with_one_line(argv, match, capsys):
    assert _bench().main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err and err.startswith("marl_ray_scaling: ")


@pytest.mark.slow
def test_the_benchmark_writes_runs_and_summary_for_1_and_2_nodes(tmp_path):
    """The JSON path in small: 1 and 2 one-CPU nodes, one seed, no target (a tiny run does
    not reach on-orbit; the target's arithmetic is the summary's tests above): per run the
    frames, the rates, the nodes used and the load; the two runs learn the same policy; the
    summary's throughput ratio, no efficiency without a time to target."""
    if ray.is_initialized():  # the module's local instance (ray3): the benchmark starts clusters
        ray.shutdown()
    out = tmp_path / "scaling.json"
    argv = ["--nodes", "1", "2", "--seeds", "0", "--json", str(out)]
    for k, v in TINY.items():
        argv += ["--set", f"{k}={json.dumps(v)}"]
    assert _bench().main(argv) == 0
    data = json.loads(out.read_text())
    assert data["complete"] is True and len(data["runs"]) == 2
    for run, c in zip(data["runs"], (1, 2), strict=True):
        assert run["collectors"] == c and run["distinct_nodes_used"] == c
        assert run["frames"] == 96 and run["iterations"] == 3 and not run["reached"]
        assert run["frames_to_target"] is None and run["time_to_target_s"] is None
        assert run["agent_steps_per_s"] > 0 and run["collect_agent_steps_per_s"] > 0
        assert 0 < run["update_share"] < 1 and len(run["load_average_before"]) == 3
    assert data["runs"][0]["policy_sha256"] == data["runs"][1]["policy_sha256"]
    one, two = data["summary"]
    assert two["collectors"] == 2 and two["same_policy_as_1"] is True and two["reached"] == 0
    rates = [r["agent_steps_per_s"] for r in data["runs"]]
    assert two["throughput_ratio"] == round(rates[1] / rates[0], 3)
    assert one["efficiency"] is None and two["efficiency"] is None
    assert set(data["machine"]) >= {"cpu_model", "cpu_count", "date_utc", "python", "numpy"}
    assert not (tmp_path / "scaling.json.tmp").exists()


def test_the_docs_table_is_made_from_the_json_incomplete_runs_said_so():
    """benchmarks/make_tables.py's block of docs/ray.md: a row per collector count and per
    run, n/a where no run reached the target, an interrupted benchmark said to be one."""
    spec = importlib.util.spec_from_file_location("make_tables", ROOT / "benchmarks/make_tables.py")
    mt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mt)
    runs = [_run(1, 0, 12.5, 1000.0), _run(2, 0, None, 1500.0, sha="b")]
    for r in runs:
        r.update(load_average_before=[3.0, 2.0, 1.0], load_average_after=[4.25, 2.0, 1.0])
    data = {
        "command": "python benchmarks/marl_ray_scaling.py --nodes 1 2 4",
        "target_on_orbit": 0.95,
        "nodes": [1, 2, 4],
        "seeds": [0, 1, 2],
        "runs": runs,
        "summary": _bench().summarize(runs),
        "complete": False,
        "machine": {"cpu_model": "Test CPU", "cpu_count": 2, "date_utc": "2031-01-02 03:04",
                    "python": "3.11", "numpy": "2", "load_avg_at_start": [3.0, 2.0, 1.0]},
    }  # fmt: skip
    text = "\n".join(mt._ray_marl_block(data))
    assert "Test CPU (2 CPUs), 2031-01-02 03:04 UTC" in text
    assert "Interrupted after 2 of 9 runs" in text
    assert "| 1 | 1 of 1 | 32 | 12.5 | 1.00 | 1,000 | 1.00 |" in text
    assert "| 2 | 0 of 1 | n/a | n/a | n/a | 1,500 | 1.50 |" in text and "| **no** |" in text
    assert "| 2 | 0 | n/a | n/a | 1,500 | 3,000 | 0.50 | 3.0 -> 4.2 |" in text
    data["complete"] = True
    assert "Interrupted" not in "\n".join(mt._ray_marl_block(data))
