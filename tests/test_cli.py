"""The ``recon-env`` command line: simulate's outputs, --set overrides, render, --version,
and the usage errors (one line on stderr, exit code 2) of all three commands."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from recon_env.cli import main
from recon_env.eval import metrics
from recon_env.eval.overrides import parse_value
from recon_env.eval.plots import FIGURES, save_all
from recon_env.eval.rollout import simulate
from recon_env.sim.config import ReconConfig

ROOT = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNGS = (
    "fig2_initial.png",
    "fig3_trajectories.png",
    "fig4_final.png",
    "fig5_velocities.png",
    "fig6_distances.png",
    "uav_radius_error.png",
    "centroid_error.png",
)


def _run(tmp_path: Path, *extra: str, steps: int = 20, figures: bool = False) -> tuple[int, Path]:
    out = tmp_path / "out"
    argv = ["simulate", "--seed", "0", "--steps", str(steps), "--out", str(out), "--no-progress"]
    if not figures:  # the figures cost ~2 s per run; only the tests that check them draw them
        argv.append("--no-figures")
    return main([*argv, *extra]), out


def _check_pngs(out: Path) -> None:
    for name in PNGS:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE), name
        assert len(data) > 1024, name


@pytest.mark.slow
def test_simulate_writes_figures_and_summary(tmp_path, capsys):
    rc, out = _run(tmp_path, steps=50, figures=True)
    assert rc == 0
    assert set(FIGURES) == set(PNGS)
    _check_pngs(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 0
    assert summary["steps"] == 50
    assert summary["files"] == [*PNGS, "summary.json"]
    assert summary["wall_time_s"] >= 0
    assert summary["config"]["d"] == list(ReconConfig.paper().d)
    # The metrics are those of the same episode recomputed directly.
    expected = json.loads(json.dumps(metrics.summarize(simulate(seed=0, steps=50))))
    assert summary["metrics"] == expected
    printed = capsys.readouterr().out
    assert "convergence step" in printed
    assert str(out) in printed


def test_set_overrides_are_applied(tmp_path):
    rc, out = _run(tmp_path, "--set", "a=0", "--set", "d=0.3,0.6", "--set", "n_uav=2")
    assert rc == 0
    cfg = json.loads((out / "summary.json").read_text())["config"]
    assert cfg["a"] == 0.0
    assert cfg["d"] == [0.3, 0.6]
    assert cfg["n_uav"] == 2
    assert cfg["episode_steps"] == 20


@pytest.mark.parametrize(
    ("setting", "key"),
    [("bogus=1", "bogus"), ("T=-1", "T"), ("n_ugv=2.5", "n_ugv"), ("ugv_pos_range=1", "ugv")],
)
def test_bad_set_returns_2_and_names_the_key(tmp_path, capsys, setting, key):
    rc, out = _run(tmp_path, "--set", setting)
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert key in err
    assert "error" in err
    assert not (out / "summary.json").exists()


@pytest.mark.slow
def test_no_uavs_single_step(tmp_path):
    rc, out = _run(tmp_path, "--set", "d=", "--set", "n_uav=0", steps=1, figures=True)
    assert rc == 0
    _check_pngs(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["d"] == []
    assert summary["config"]["n_uav"] == 0
    assert summary["metrics"]["uav_on_orbit_fraction"] is None


@pytest.mark.slow
def test_single_step_figures_with_uavs(tmp_path):
    paths = save_all(simulate(seed=1, steps=1), tmp_path)
    assert [p.name for p in paths] == list(PNGS)
    _check_pngs(tmp_path)


def test_no_figures_flag(tmp_path):
    rc, out = _run(tmp_path)
    assert rc == 0
    assert json.loads((out / "summary.json").read_text())["files"] == ["summary.json"]
    assert not any(out.glob("*.png"))


def test_parse_value_by_annotation():
    assert parse_value("tuple[float, ...]", "0.3,0.6") == (0.3, 0.6)
    assert parse_value("tuple[float, ...]", "") == ()
    assert parse_value("tuple[float, float]", "-2,2") == (-2.0, 2.0)
    assert parse_value("str | tuple[int, ...]", "2,0,1") == (2, 0, 1)
    assert parse_value("str | tuple[int, ...]", "ascending") == "ascending"
    assert parse_value("tuple[tuple[int, ...], ...] | None", "0,1;1,0") == ((0, 1), (1, 0))
    assert parse_value("tuple[tuple[int, ...], ...] | None", "none") is None
    assert parse_value("int | None", "3") == 3
    for text, value in (("yes", True), ("Off", False), ("1", True), ("false", False)):
        assert parse_value("bool", text) is value
    with pytest.raises(ValueError):
        parse_value("bool", "maybe")
    with pytest.raises(ValueError):
        parse_value("tuple[float, float]", "1,2,3")


def test_matrix_graph_and_tdma_order(tmp_path):
    ring = ";".join(
        ",".join("1" if abs(i - j) in (1, 2) else "0" for j in range(3)) for i in range(3)
    )
    rc, out = _run(
        tmp_path,
        *("--set", "n_ugv=3", "--set", "graph=matrix", "--set", f"adjacency={ring}"),
        *("--set", "tdma_order=2,0,1", "--set", "ugv_min_separation=0"),
        steps=5,
    )
    assert rc == 0
    cfg = json.loads((out / "summary.json").read_text())["config"]
    assert cfg["adjacency"] == [[0, 1, 1], [1, 0, 1], [1, 1, 0]]
    assert cfg["tdma_order"] == [2, 0, 1]


def test_argparse_errors_return_2(tmp_path, capsys):
    assert main(["simulate", "--preset", "nope", "--out", str(tmp_path)]) == 2
    assert main(["simulate", "--steps", "0", "--out", str(tmp_path)]) == 2
    assert main([]) == 2
    capsys.readouterr()


@pytest.mark.slow
def test_python_dash_m(tmp_path):
    out = tmp_path / "m"
    proc = subprocess.run(
        [
            *(sys.executable, "-m", "recon_env", "simulate", "--seed", "3", "--steps", "2"),
            *("--out", str(out), "--no-progress", "--no-figures"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "summary.json").read_text())["seed"] == 3


def test_render_writes_a_gif(tmp_path):
    from PIL import Image

    out = tmp_path / "run.gif"
    args = ["render", "--seed", "0", "--steps", "20", "--every", "10", "--no-progress"]
    assert main([*args, "--out", str(out)]) == 0
    with Image.open(out) as im:
        assert im.n_frames == 3 and im.size[0] > 100
    assert main([*args, "--out", str(tmp_path / "run.txt")]) == 2


# ---------------------------------------------------------------------- version, bad values
def test_version_prints_the_package_version(capsys):
    import tomllib

    import recon_env

    assert main(["--version"]) == 0
    out = capsys.readouterr().out
    assert out == f"recon-env {recon_env.__version__}\n"
    assert re.fullmatch(r"recon-env \d+\.\d+\.\d+\n", out)
    # the distribution's version is the package's (one source of truth)
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    if "version" in project:
        assert project["version"] == recon_env.__version__
    else:
        assert "version" in project.get("dynamic", [])


def _one_line_error(capsys, *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "error" in err and "Traceback" not in err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


def _commands(tmp_path: Path) -> dict[str, list[str]]:
    """The three commands, each as short as it gets."""
    return {
        "simulate": ["simulate", "--steps", "2", "--no-progress", "--no-figures"],
        "render": ["render", "--steps", "2", "--no-progress"],
        "benchmark": [
            *("benchmark", "--policies", "zero", "--seeds", "1", "--steps", "2"),
            *("--no-progress", "--no-plots"),
        ],
    }


def _out(command: str, tmp_path: Path) -> Path:
    return tmp_path / ("run.gif" if command == "render" else "out")


@pytest.mark.parametrize("command", ["simulate", "render", "benchmark"])
def test_overflowing_set_value_is_a_usage_error(tmp_path, capsys, command):
    argv = [*_commands(tmp_path)[command], "--out", str(_out(command, tmp_path))]
    assert main([*argv, "--set", "ugv_min_separation=1e300"]) == 2
    _one_line_error(capsys, "ugv_min_separation")
    assert not _out(command, tmp_path).exists()


@pytest.mark.parametrize("error", [ValueError, OverflowError, TypeError])
@pytest.mark.parametrize("command", ["simulate", "render", "benchmark"])
def test_any_config_rejection_is_a_usage_error(tmp_path, capsys, monkeypatch, command, error):
    """Whatever ReconConfig raises of these for a --set value: one line, exit code 2."""
    from recon_env import cli
    from recon_env.eval import benchmark

    def reject(**overrides):
        if "T" in overrides:
            raise error(f"T: rejected ({error.__name__})")
        return ReconConfig.paper(**overrides)

    monkeypatch.setitem(cli.PRESETS, "paper", reject)
    monkeypatch.setitem(
        benchmark.SCENARIOS, "paper", benchmark.Scenario("paper", "rejecting", reject)
    )
    argv = [*_commands(tmp_path)[command], "--out", str(_out(command, tmp_path))]
    assert main([*argv, "--set", "T=0.5"]) == 2
    _one_line_error(capsys, "T: rejected", error.__name__)


@pytest.mark.parametrize("seeds", ["99999999999999999999999", "0-99999999999999999999999"])
def test_huge_seed_count_is_a_usage_error(tmp_path, capsys, seeds):
    out = tmp_path / "out"
    argv = ["benchmark", "--policies", "zero", "--seeds", seeds, "--out", str(out)]
    assert main([*argv, "--no-progress"]) == 2
    _one_line_error(capsys, "--seeds", "at most")
    assert not out.exists()


def test_huge_seed_value_is_a_seed(tmp_path):
    """A seed is any non-negative integer (numpy's SeedSequence takes big ones)."""
    big = 99999999999999999999999
    argv = ["simulate", "--seed", str(big), "--steps", "2", "--no-progress", "--no-figures"]
    assert main([*argv, "--out", str(tmp_path / "big")]) == 0
    assert json.loads((tmp_path / "big" / "summary.json").read_text())["seed"] == big


@pytest.mark.parametrize("command", ["simulate", "benchmark"])
def test_out_naming_an_existing_file(tmp_path, capsys, command):
    existing = tmp_path / "taken"
    existing.write_text("keep me")
    argv = [*_commands(tmp_path)[command], "--out", str(existing)]
    assert main(argv) == 2
    _one_line_error(capsys, "--out", "taken", "not a directory")
    assert existing.read_text() == "keep me"
    # a file where a parent folder must be
    assert main([*_commands(tmp_path)[command], "--out", str(existing / "sub")]) == 2
    _one_line_error(capsys, "--out", "not a directory")


def test_render_out_must_be_a_writable_file_name(tmp_path, capsys):
    folder = tmp_path / "clip.gif"
    folder.mkdir()
    argv = _commands(tmp_path)["render"]
    assert main([*argv, "--out", str(folder)]) == 2
    _one_line_error(capsys, "--out", "is a directory")
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    assert main([*argv, "--out", str(blocker / "run.gif")]) == 2
    _one_line_error(capsys, "--out", "not a directory")


@pytest.mark.slow
def test_usage_errors_leave_no_traceback_in_a_process(tmp_path):
    """The installed entry point: exit code 2 and one line on stderr, nothing else."""
    (tmp_path / "taken").write_text("")
    for extra in (
        ["benchmark", "--seeds", "99999999999999999999999", "--out", str(tmp_path / "b")],
        ["simulate", "--out", str(tmp_path / "taken")],
        ["simulate", "--set", "ugv_min_separation=1e300", "--out", str(tmp_path / "s")],
    ):
        proc = subprocess.run(
            [sys.executable, "-m", "recon_env", *extra, "--no-progress"],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
        assert proc.returncode == 2, (extra, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert proc.stdout == ""


# ---------------------------------------------------------------------- memory, pipes
def _cli(*argv: str, env: dict | None = None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "recon_env", *argv],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env={**os.environ, **(env or {})},
        **kw,
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    ("argv", "env"),
    [  # the core's memory check: a huge team, and a small memory limit on the paper preset
        (["--set", "n_ugv=100000", "--set", "ugv_min_separation=0.001",
          "--set", "ugv_pos_range=-100,100"], {}),
        ([], {"RECON_ENV_MEMORY_LIMIT": "1000"}),
    ],
)  # fmt: skip
@pytest.mark.parametrize("command", ["simulate", "render"])
def test_a_batch_too_large_for_the_memory_is_one_line_and_exit_2(tmp_path, argv, env, command):
    out = tmp_path / ("run" if command == "simulate" else "run.gif")
    proc = _cli(command, "--steps", "5", "--out", str(out), "--no-progress", *argv, env=env)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith(f"recon-env {command}: error: ReconCore: the state tables")
    assert "RECON_ENV_MEMORY_LIMIT" in lines[0]
    assert proc.stdout == "" and not out.exists()  # nothing written


@pytest.mark.slow
@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--steps", "30", "--no-progress", "--no-figures", "--out", "{tmp}/a"],
        ["--help"],
        ["simulate", "--help"],
    ],
)
def test_a_reader_that_closes_the_pipe_early_ends_quietly(tmp_path, argv):
    """``recon-env ... | head -1``: no BrokenPipeError, nothing on stderr, exit status 1
    (Python's recipe), and the outputs written in full."""
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    read, write = os.pipe()
    os.close(read)  # the reader is gone before the command prints anything
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "recon_env", *argv],
            stdout=write,
            stderr=subprocess.PIPE,
            text=True,
            timeout=300,
            check=False,
        )
    finally:
        os.close(write)
    assert proc.stderr == ""
    if "--help" in argv:  # argparse itself ignores a failed write of the help: 0 or 1
        assert proc.returncode in (0, 1)
    else:
        assert proc.returncode == 1
        assert json.loads((tmp_path / "a" / "summary.json").read_text())["steps"] == 30


@pytest.mark.slow
def test_head_of_a_pipe_reads_the_first_line(tmp_path):
    """The shell pipeline of the report: the first line arrives, the command ends quietly."""
    cmd = (
        f"'{sys.executable}' -m recon_env simulate --steps 30 --no-progress --no-figures "
        f"--out '{tmp_path / 'b'}' | head -1; echo \"status ${{PIPESTATUS[0]}}\" >&2"
    )
    proc = subprocess.run(
        ["bash", "-c", cmd], capture_output=True, text=True, timeout=300, check=False
    )
    compiled = r"(compiled the kernels in [0-9.]+ s \([^)]*\), )?"  # a fresh cache compiles
    assert re.fullmatch(rf"seed \d+, 30 steps, {compiled}simulated in [0-9.]+ s\n", proc.stdout)
    assert proc.stderr.strip() in ("status 0", "status 1"), proc.stderr  # 0: all fitted in


@pytest.mark.parametrize("steps", [20, 60])
def test_a_team_that_does_not_converge_says_so(tmp_path, capsys, steps):
    """The convergence step is the episode's last: printed as not converged, flagged in the
    summary (the step kept as a lower bound for means over episodes)."""
    rc, out = _run(tmp_path, steps=steps)
    assert rc == 0
    text = capsys.readouterr().out
    assert f"did not converge within {steps} steps" in text
    m = json.loads((out / "summary.json").read_text())["metrics"]
    assert m["ugv_converged"] is False and m["ugv_convergence_step"] == steps


def test_a_team_that_converges_prints_its_step(tmp_path, capsys):
    rc, out = _run(tmp_path, steps=3000)
    assert rc == 0
    m = json.loads((out / "summary.json").read_text())["metrics"]
    assert m["ugv_converged"] is True and 0 < m["ugv_convergence_step"] < 3000
    text = capsys.readouterr().out
    assert f"of peak): {m['ugv_convergence_step']}\n" in text and "did not" not in text
