"""A bare ``pip install .`` (no extras) works: ``import recon_env``, a ParallelEnv rollout and
``recon-env simulate`` run in an environment that holds the core dependencies of
pyproject.toml and nothing else (no torch, stable-baselines3, Ray or TorchRL).

The environment is a fresh venv (no system site-packages) whose site-packages link, from this
interpreter's installed distributions, exactly the closure of ``[project].dependencies``
(their requirements without extras); the checkout is built into a wheel (``--no-deps
--no-build-isolation``, from a copy, so nothing is written into the tree) and installed into
it. Nothing is downloaded.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
import venv
from importlib import metadata
from pathlib import Path

import pytest

pytest.importorskip("pip", reason="needs pip to build and install the wheel")
requirements = pytest.importorskip("packaging.requirements")
canonical = pytest.importorskip("packaging.utils").canonicalize_name

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
#: Distributions of the extras (train, marl, rllib, dev) that a bare install must not need.
EXTRAS_ONLY = ("torch", "stable_baselines3", "ray", "torchrl", "tensordict", "benchmarl")


def core_closure() -> list[metadata.Distribution]:
    """The installed distributions of ``[project].dependencies`` and of their requirements
    (markers evaluated, extras left out), each once."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    todo = [requirements.Requirement(r) for r in project["dependencies"]]
    seen: dict[str, metadata.Distribution] = {}
    while todo:
        req = todo.pop()
        name = canonical(req.name)
        if name in seen or (req.marker is not None and not req.marker.evaluate({"extra": ""})):
            continue
        dist = metadata.distribution(req.name)
        seen[name] = dist
        todo += [requirements.Requirement(r) for r in dist.requires or ()]
    return list(seen.values())


def link_distribution(dist: metadata.Distribution, site: Path) -> None:
    """Symlink the top-level entries (packages, modules, .dist-info) of ``dist`` into
    ``site``; files outside its site-packages (scripts, ``../``) are left out."""
    base = Path(dist.locate_file(""))
    tops = {Path(f).parts[0] for f in dist.files or () if not str(f).startswith("..")}
    for top in sorted(tops):
        src, dst = base / top, site / top
        if src.exists() and not dst.exists():
            dst.symlink_to(src)


def test_bare_install_imports_rolls_out_and_simulates(tmp_path):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(system_site_packages=False, with_pip=False, symlinks=True).create(env_dir)
    py = env_dir / "bin" / "python"
    site = Path(
        subprocess.run(
            [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    )
    closure = core_closure()
    assert {canonical(d.metadata["Name"]) for d in closure} >= {"numpy", "numba", "pettingzoo"}
    for dist in closure:
        link_distribution(dist, site)

    # Build the wheel from a copy of what the package is made of.
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for package in ("recon_env", "baselines", "training"):
        shutil.copytree(ROOT / package, src / package, ignore=ignore)
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input", "-q"]
    wheels = tmp_path / "wheels"
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", wheels, src],
        check=True,
        env=clean,
        cwd=tmp_path,
    )
    (wheel,) = wheels.glob("recon_env-*.whl")
    subprocess.run(
        [*pip, "--python", py, "install", "--no-deps", "--no-index", wheel],
        check=True,
        env=clean,
        cwd=tmp_path,
    )

    def run(*args: str | Path) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [str(a) for a in args], capture_output=True, text=True, env=clean, cwd=tmp_path
        )

    # The extras are absent, and recon_env comes from the venv, not the checkout.
    probe = run(
        py,
        "-c",
        "import importlib.util as u, json, recon_env; print(json.dumps({'file': "
        f"recon_env.__file__, 'found': [m for m in {EXTRAS_ONLY!r} if u.find_spec(m)]}}))",
    )
    assert probe.returncode == 0, probe.stderr
    found = json.loads(probe.stdout.splitlines()[-1])
    assert found["found"] == [], f"extras importable in the bare venv: {found['found']}"
    assert Path(found["file"]).is_relative_to(site), found["file"]

    # A ParallelEnv rollout on the reference controllers' zero actions, to its end.
    rollout = run(
        py,
        "-c",
        "import numpy as np, recon_env\n"
        "env = recon_env.parallel_env(config=recon_env.ReconConfig(episode_steps=20))\n"
        "obs, infos = env.reset(seed=3)\n"
        "steps = 0\n"
        "while env.agents:\n"
        "    acts = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}\n"
        "    obs, rew, term, trunc, infos = env.step(acts)\n"
        "    steps += 1\n"
        "    assert all(np.isfinite(r) for r in rew.values())\n"
        "print(steps, len(rew), len(infos))\n",
    )
    assert rollout.returncode == 0, rollout.stderr
    assert rollout.stdout.split() == ["20", "11", "11"]  # 7 UGVs and 4 UAVs to the end

    # The console script of the wheel.
    out = tmp_path / "sim"
    sim = run(
        env_dir / "bin" / "recon-env",
        "simulate",
        "--steps",
        "30",
        "--seed",
        "1",
        "--no-figures",
        "--no-progress",
        "--out",
        out,
    )
    assert sim.returncode == 0, sim.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 1
    # A bad option is one line and exit status 2 there too.
    bad = run(env_dir / "bin" / "recon-env", "simulate", "--steps", "0", "--out", out / "x")
    assert bad.returncode == 2 and not (out / "x").exists()
