"""``python -m training.marl ship``: only names the benchmark resolves, every input checked
before anything is written, the shipped folder swapped in whole (a failure leaves the old one).
Every test ships into a temporary folder of shipped policies (``--root``), never into
baselines/pretrained."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("torchrl")

from test_training_cli import TINY_MARL

from recon_env.policies.policy_file import load_policy
from training import marl_ship
from training.marl import MarlConfig, train
from training.marl_ship import check_name, ship, ship_main

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "baselines" / "pretrained"
TINY = TINY_MARL  # the tiny training run of the CLI tests


@pytest.fixture(autouse=True)
def _default_threads():
    """The trainer sets the process's kernel threads (numba_threads); restore the default."""
    yield
    from recon_env.sim import threads

    threads.set_num_threads(None)


@pytest.fixture(scope="module")
def uav_run(tmp_path_factory):
    """A tiny run of the UAV group alone (UGVs on autopilot)."""
    out = tmp_path_factory.mktemp("ship") / "run"
    train(MarlConfig.from_dict({**TINY, "groups": ["uav"]}), out)
    return out


@pytest.fixture
def root(tmp_path):
    """A folder of shipped policies holding a copy of uav-robust (the policy a bad ship
    overwrote)."""
    r = tmp_path / "pretrained"
    r.mkdir()
    shutil.copytree(SHIPPED / "uav-robust", r / "uav-robust")
    return r


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def entries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def run_ship(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "training.marl", "ship", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def assert_one_line_error(proc: subprocess.CompletedProcess, *words: str) -> None:
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


# ---------------------------------------------------------------------- names
@pytest.mark.slow
@pytest.mark.parametrize("name", ["", "ABS", "../../x", "my.policy"])
def test_ship_refuses_the_reported_names(name, uav_run, root, tmp_path):
    """'' wrote into the folder of the default policy, an absolute path and ../../x outside it,
    my.policy shipped a folder the benchmark then called unknown."""
    if name == "ABS":
        name = str(tmp_path / "outside")
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    before = snapshot(root)
    proc = run_ship(str(uav_run), "--group", "uav", "--name", name, "--root", str(root), cwd=work)
    assert_one_line_error(proc, "--name")
    assert snapshot(root) == before and entries(root) == ["uav-robust"]
    assert not (tmp_path / "outside").exists()
    assert not (tmp_path / "x").exists()  # ../../x from the working directory
    assert not (tmp_path.parent / "x").exists()  # ../../x from the shipped policies' folder
    assert entries(work) == [] and entries(tmp_path) == ["a", "pretrained"]


@pytest.mark.parametrize(
    "name",
    [
        "a/b",
        "/",
        ".",
        "..",
        ".hidden",
        "-x",
        "_x",
        "x+shield",
        "uav-robust+shield",
        "lr=3e-4",
        "2026-12-22T01:00:00",
        "name\n",
        " name",
        "ümlaut",
        "a" * 101,
        "analytic",
        "zero",
        "random",
        "pretrained",
        "shield",
    ],
)
def test_ship_refuses_names_the_benchmark_reads_otherwise(name, uav_run, root, capsys):
    before = snapshot(root)
    argv = [str(uav_run), "--group", "uav", f"--name={name}", "--root", str(root)]
    assert ship_main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--name" in err
    assert snapshot(root) == before and entries(root) == ["uav-robust"]


@pytest.mark.slow
def test_a_shipped_name_is_one_the_benchmark_resolves(uav_run, tmp_path):
    """Shipped into a baselines/pretrained of its own, each accepted name is then a learned
    policy of ``recon-env benchmark --policies NAME`` (the benchmark's own resolver)."""
    fake = tmp_path / "fake"
    pretrained = fake / "baselines" / "pretrained"
    pretrained.mkdir(parents=True)
    (fake / "baselines" / "__init__.py").write_text("")
    names = ["ok-name", "A1_b", "9", "uav-robust"]
    for name in names:
        assert check_name(name) == name
        ship(uav_run, "uav", name, root=pretrained)
    code = (
        "import baselines, sys\n"
        "from recon_env.eval.benchmark.policy_specs import resolve_policy\n"
        f"assert baselines.__file__.startswith({str(fake)!r}), baselines.__file__\n"
        f"for n in {names!r}:\n"
        "    r = resolve_policy(n)\n"
        "    print(n, r.kind, r.payload.group)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=fake, env=env, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split("\n")[:-1] == [f"{n} learned uav" for n in names]


# ---------------------------------------------------------------------- inputs checked first
def _broken_run(run: Path, dest: Path, how: str) -> Path:
    shutil.copytree(run, dest)
    if how == "no train_info.json":
        (dest / "train_info.json").unlink()
    elif how == "train_info.json not JSON":
        (dest / "train_info.json").write_text('{"wall_time_s": ')
    elif how == "train_info.json without wall_time_s":
        (dest / "train_info.json").write_text('{"wall_time_s": "soon"}')
    elif how == "no evaluations.csv":
        (dest / "evaluations.csv").unlink()
    elif how == "evaluations.csv without analytic rows":
        with open(dest / "evaluations.csv", newline="") as fh:
            rows = [r for r in csv.DictReader(fh) if r["controller"] != "analytic"]
        with open(dest / "evaluations.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    elif how == "truncated weights":
        w = dest / "policy_uav" / "weights.safetensors"
        w.write_bytes(w.read_bytes()[:100])
    elif how == "config.json with a string boolean":
        cfg = json.loads((dest / "config.json").read_text())
        (dest / "config.json").write_text(json.dumps({**cfg, "normalize_obs": "False"}))
    elif how == "no versions.json":
        (dest / "versions.json").unlink()
    return dest


@pytest.mark.parametrize(
    ("how", "group", "words"),
    [
        ("no train_info.json", "uav", ["train_info.json", "no such file"]),
        (None, "ugv", ["policy_ugv", "no ugv policy", "uav"]),
    ],
    ids=["no train_info.json", "ugv of a UAV-only run"],
)
@pytest.mark.slow
def test_ship_of_the_reported_runs_leaves_the_shipped_policy(how, group, words, uav_run, root):
    run = uav_run if how is None else _broken_run(uav_run, root.parent / "run", how)
    before = snapshot(root)
    proc = run_ship(str(run), "--group", group, "--name", "uav-robust", "--root", str(root))
    assert_one_line_error(proc, *words)
    assert snapshot(root) == before and entries(root) == ["uav-robust"]


@pytest.mark.parametrize(
    "how",
    [
        "train_info.json not JSON",
        "train_info.json without wall_time_s",
        "no evaluations.csv",
        "evaluations.csv without analytic rows",
        "truncated weights",
        "config.json with a string boolean",
        "no versions.json",
    ],
)
def test_ship_checks_every_input_before_writing(how, uav_run, root):
    run = _broken_run(uav_run, root.parent / "run", how)
    before = snapshot(root)
    with pytest.raises(ValueError, match=re.escape(str(run))):
        ship(run, "uav", "uav-robust", root=root)
    with pytest.raises(ValueError):
        ship(run, "uav", "new-name", root=root)
    assert snapshot(root) == before and entries(root) == ["uav-robust"]


def test_ship_refuses_to_replace_what_is_not_a_policy(uav_run, root):
    (root / "notes").mkdir()
    (root / "notes" / "mine.txt").write_text("keep\n")
    (root / "file").write_text("keep\n")
    before = snapshot(root)
    for name in ("notes", "file"):
        with pytest.raises(ValueError, match="not a policy folder"):
            ship(uav_run, "uav", name, root=root)
    assert snapshot(root) == before
    with pytest.raises(ValueError, match="not a folder"):
        ship(uav_run, "uav", "x", root=root / "file")
    assert ship_main([str(uav_run), "--group", "uav", "--name", "x", "--root="]) == 2
    assert not (Path.cwd() / "x").exists()
    assert snapshot(root) == before


# ---------------------------------------------------------------------- the swap
def test_a_ship_replaces_the_folder_whole(uav_run, root):
    old = snapshot(root / "uav-robust")
    dest = ship(uav_run, "uav", "uav-robust", root=root, command="python -m training.marl x")
    assert dest == root / "uav-robust" and entries(root) == ["uav-robust"]  # no leftovers
    new = snapshot(dest)
    assert set(new) == {
        "policy.json",
        "weights.safetensors",
        "evaluation.json",
        "evaluation.md",
        "config.json",
        "versions.json",
        "train_info.json",
    }
    assert (
        new["weights.safetensors"] == (uav_run / "policy_uav" / "weights.safetensors").read_bytes()
    )
    assert new["weights.safetensors"] != old["weights.safetensors"]
    for f in ("config.json", "versions.json", "train_info.json"):
        assert new[f] == (uav_run / f).read_bytes()
    meta = json.loads(new["policy.json"])
    assert meta["training"]["command"] == "python -m training.marl x"
    assert meta["training"]["run_command"] == ""  # the run was started from Python
    ev = json.loads(new["evaluation.json"])
    assert ev["name"] == "uav-robust" and ev["seeds"] == [1000, 1001]
    assert ev["frames"] == 32 and len(ev["learned"]) == len(ev["analytic"]) == 2
    assert load_policy(dest).group == "uav"


@pytest.mark.parametrize("stage", ["writing", "renaming"])
def test_a_failure_during_the_ship_leaves_the_old_folder(stage, uav_run, root, monkeypatch):
    before = snapshot(root)
    if stage == "writing":
        real, calls = shutil.copyfile, []

        def copyfile(src, dst, *a, **k):
            calls.append(dst)
            if len(calls) == 3:
                raise OSError(28, "No space left on device")
            return real(src, dst, *a, **k)

        monkeypatch.setattr(marl_ship.shutil, "copyfile", copyfile)
    else:
        real_rename = os.rename

        def rename(src, dst):
            if str(src).endswith(".tmp"):
                raise OSError(18, "Invalid cross-device link")
            return real_rename(src, dst)

        monkeypatch.setattr(marl_ship.os, "rename", rename)
    with pytest.raises(OSError):
        ship(uav_run, "uav", "uav-robust", root=root)
    assert snapshot(root) == before and entries(root) == ["uav-robust"]
    monkeypatch.undo()
    argv = [str(uav_run), "--group", "uav", "--name", "fresh", "--root", str(root)]
    assert ship_main(argv) == 0 and entries(root) == ["fresh", "uav-robust"]
