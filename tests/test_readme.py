"""The README's and getting-started's code runs as written, every block in the order written.

The shell commands run in a scratch folder laid out like a fresh clone after ``make demo``
(the repository's folders linked in, ``.venv`` being the environment that runs the tests), so
that what they write stays there. Each command gets a small budget through flags it already
has (:data:`BUDGETS`); a command without a rule fails the test, so that a new command cannot
run its full budget here unnoticed. ``make test`` is not run: it is what runs this test.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
GETTING_STARTED = ROOT / "docs" / "getting-started.md"

#: The BenchMARL budget (also tests/test_benchmarl.py's): 2 iterations of 40 frames.
BENCHMARL_TINY = [
    "task.episode_steps=20",
    "experiment.max_n_frames=80",
    "experiment.on_policy_collected_frames_per_batch=40",
    "experiment.on_policy_n_envs_per_worker=2",
    "experiment.on_policy_minibatch_size=20",
    "experiment.on_policy_n_minibatch_iters=1",
    "experiment.evaluation_interval=40",
    "experiment.evaluation_episodes=2",
]

#: (command prefix, what the test appends; a (flag, replacement) pair replaces a flag).
#: ``make demo``: its install steps are taken as done (make's ``-o``): the environment
#: running the tests is the one they made; a cold ``make demo`` is measured by hand.
BUDGETS: list[tuple[tuple[str, ...], list[str]]] = [
    (("make", "demo"), ["-o", ".venv/.created", "-o", ".venv/.installed", "-o", ".venv/.train"]),
    ((".venv/bin/recon-env", "simulate"), ["--steps", "200", "--no-progress"]),
    (
        (".venv/bin/recon-env", "benchmark"),
        ["--steps", "60", "--seeds", "1000-1001", "--no-progress"],
    ),
    (
        (".venv/bin/python", "-m", "training.marl"),
        ["--total-frames", "4096", "--set", "eval_seeds=[1000]", "--set", "eval_steps=100"],
    ),
    ((".venv/bin/python", "-m", "recon_env.envs.benchmarl"), BENCHMARL_TINY),
    (
        (".venv/bin/python", "-m", "training.train"),
        [
            "--total-timesteps",
            "4096",
            "--no-progress-bar",
            "--set",
            "eval_seeds=[1000]",
            "--set",
            "eval_steps=100",
        ],
    ),
    ((".venv/bin/python", "-m", "training.evaluate"), ["--steps", "100"]),
    # the time to on-orbit trains until the target: the benchmark's own tiny sizes instead
    ((".venv/bin/python", "benchmarks/training_throughput.py"), [("--time-to-orbit", "--quick")]),
]

#: Not run here (see the module doc).
NOT_RUN = {("make", "test")}


def blocks(page: Path) -> list[tuple[str, str]]:
    """The fenced ``bash`` and ``python`` blocks of ``page``, in order: (language, code)."""
    return re.findall(r"```(bash|python)\n(.*?)```", page.read_text(), flags=re.S)


def commands(code: str) -> list[list[str]]:
    """The commands of a bash block: continuation lines joined, comments dropped."""
    out = []
    for line in code.replace("\\\n", " ").splitlines():
        tokens = shlex.split(line, comments=True)
        if tokens:
            out.append(tokens)
    return out


def budgeted(tokens: list[str]) -> list[str] | None:
    """The command with its test budget (None: not run here); AssertionError without a rule."""
    for prefix in NOT_RUN:
        if tuple(tokens[: len(prefix)]) == prefix:
            return None
    for prefix, extra in BUDGETS:
        if tuple(tokens[: len(prefix)]) == prefix:
            out = list(tokens)
            for item in extra:
                if isinstance(item, tuple):
                    assert item[0] in out, f"{shlex.join(tokens)}: no {item[0]} to replace"
                    out[out.index(item[0])] = item[1]
                else:
                    out.append(item)
            return out
    raise AssertionError(f"no test budget for the documented command: {shlex.join(tokens)}")


@pytest.fixture
def clone(tmp_path, monkeypatch):
    """A scratch folder laid out like the repository after ``make demo``."""
    for name in ("Makefile", "pyproject.toml", "constraints.txt", "recon_env", "baselines",
                 "training", "benchmarks", "docs"):  # fmt: skip
        (tmp_path / name).symlink_to(ROOT / name)
    (tmp_path / ".venv").symlink_to(Path(sys.prefix))
    monkeypatch.chdir(tmp_path)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env["MPLBACKEND"] = "Agg"
    return tmp_path, env


def run_page(page: Path, folder: Path, env: dict[str, str]) -> list[str]:
    """Every block of ``page`` in order; returns the commands run (as text)."""
    ran = []
    for language, code in blocks(page):
        if language == "python":
            exec(compile(code, str(page), "exec"), {})
            ran.append("python block")
            continue
        for tokens in commands(code):
            cmd = budgeted(tokens)
            if cmd is None:
                continue
            proc = subprocess.run(
                cmd, cwd=folder, env=env, capture_output=True, text=True, check=False
            )
            assert proc.returncode == 0, (
                f"{page.name}: {shlex.join(cmd)} exited {proc.returncode}\n"
                f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
            )
            ran.append(shlex.join(tokens))
    return ran


def test_budget_rules_match_the_documented_commands():
    documented = [
        t for page in (README, GETTING_STARTED) for lang, code in blocks(page) if lang == "bash"
        for t in commands(code)
    ]  # fmt: skip
    assert len(documented) >= 9
    for tokens in documented:
        budgeted(tokens)  # raises for a command without a rule
    used = {p for p, _ in BUDGETS if any(tuple(t[: len(p)]) == p for t in documented)}
    assert used == {p for p, _ in BUDGETS}, "a budget rule matches no documented command"
    with pytest.raises(AssertionError, match="no test budget"):
        budgeted([".venv/bin/python", "-m", "training.new_trainer"])
    with pytest.raises(AssertionError, match="no --time-to-orbit"):
        budgeted([".venv/bin/python", "benchmarks/training_throughput.py"])
    assert commands("a \\\n  --b c  # note\n# only a comment\n") == [["a", "--b", "c"]]


@pytest.mark.slow
def test_readme_runs_in_order(clone, capsys):
    folder, env = clone
    ran = run_page(README, folder, env)
    assert ran[0] == "make demo" and len(ran) >= 6
    assert "ugv_convergence_step" in capsys.readouterr().out
    assert (folder / "out" / "paper" / "summary.json").is_file()  # make demo
    assert (folder / "runs" / "uav").is_dir() and (folder / "runs" / "sb3").is_dir()
    assert (folder / "tt.json").is_file()
    assert list(folder.glob("outputs/*/*/mappo_uav_orbit_mlp__*"))  # BenchMARL's Hydra folder


@pytest.mark.slow
def test_getting_started_runs_in_order(clone, capsys):
    folder, env = clone
    ran = run_page(GETTING_STARTED, folder, env)
    assert ran[0] == "make demo" and len(ran) >= 7
    out = capsys.readouterr().out
    assert "uav_0" in out
    assert (folder / "out" / "ring").is_dir()
    assert (folder / "runs" / "uav_ppo").is_dir()
    assert (folder / "out" / "benchmark" / "results.json").is_file()
