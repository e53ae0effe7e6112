"""The ``recon-env simulate`` command line: outputs, --set overrides, errors, M = 0."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from recon_env import metrics
from recon_env.cli import main, parse_value
from recon_env.config import ReconConfig
from recon_env.plots import FIGURES, save_all
from recon_env.rollout import simulate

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


def test_no_uavs_single_step(tmp_path):
    rc, out = _run(tmp_path, "--set", "d=", "--set", "n_uav=0", steps=1, figures=True)
    assert rc == 0
    _check_pngs(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["d"] == []
    assert summary["config"]["n_uav"] == 0
    assert summary["metrics"]["uav_on_orbit_fraction"] is None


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
