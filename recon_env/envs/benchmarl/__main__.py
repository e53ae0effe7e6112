"""BenchMARL's standard experiment on the recon tasks (Hydra, like ``benchmarl/run.py``).

    python -m recon_env.envs.benchmarl algorithm=mappo task=recon/uav_orbit [BenchMARL overrides]
    python -m recon_env.envs.benchmarl --help

The configuration is BenchMARL's own (``benchmarl/conf``: experiment, algorithm, model) with
this package's ``conf/task/recon/*.yaml`` on Hydra's search path and the ``experiment``
defaults of ``conf/config.yaml`` (CSV logger, a short budget). Every recon experiment logs the
domain metrics of each evaluation (:class:`recon_env.envs.benchmarl.evaluation.ReconMetrics`).
A missing or unknown ``algorithm=`` / ``task=`` is one line on stderr and exit status 2.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import hydra
from benchmarl.hydra_config import load_experiment_from_hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from recon_env.envs.benchmarl import CONF_DIR, ENV_NAME, SHORT_BUDGET, ReconTask
from recon_env.envs.benchmarl.evaluation import METRICS, ReconMetrics

PROG = "python -m recon_env.envs.benchmarl"


def _task_summaries() -> list[tuple[str, str]]:
    """(task name, the first comment line of its YAML config) of every recon task."""
    out = []
    for task in ReconTask:
        name = task.name.lower()
        text = (CONF_DIR / "task" / ENV_NAME / f"{name}.yaml").read_text()
        first = next((ln for ln in text.splitlines() if ln.startswith("#")), "# ")
        out.append((f"{ENV_NAME}/{name}", first.lstrip("# ").split(": ", 1)[-1]))
    return out


def _algorithms() -> list[str]:
    """BenchMARL's algorithms for continuous actions (the recon tasks' only kind)."""
    from benchmarl.algorithms import algorithm_config_registry

    reg = algorithm_config_registry
    return sorted(n for n in reg if reg[n].supports_continuous_actions())


def help_text() -> str:
    """What ``--help`` prints: usage, the recon tasks, the algorithms, the defaults."""
    lines = [
        f"usage: {PROG} algorithm=ALGORITHM task=TASK [OVERRIDE ...]",
        "",
        "BenchMARL's experiment (Hydra) on the recon tasks; every BenchMARL override works.",
        "",
        "recon tasks (task=...; fields: recon_env.envs.benchmarl.ReconTaskConfig, e.g.",
        "task.episode_steps=500):",
    ]
    tasks = _task_summaries()
    width = max(len(t) for t, _ in tasks)
    lines += [f"  {t:<{width}}  {summary}" for t, summary in tasks]
    lines += [
        "",
        f"algorithms (algorithm=...; continuous actions): {', '.join(_algorithms())}",
        "",
        "defaults that differ from BenchMARL's (conf/config.yaml):",
        "  experiment.loggers=[csv]                  BenchMARL's [csv,wandb] needs wandb",
        f"  experiment.max_n_frames={SHORT_BUDGET:<18}a short run (BenchMARL's and the",
        "                                            full budget: 3_000_000)",
        "  experiment.evaluation_interval=30000",
        "  experiment.render=false                   true: an evaluation video",
        "",
        "every evaluation logs eval/recon/<metric> through the loggers (CSV:",
        "<experiment folder>/<run>/scalars/eval_recon_<metric>.csv):",
        *(f"  {name}" for name in METRICS),
        "",
        "example:",
        f"  {PROG} algorithm=mappo task=recon/uav_orbit experiment.max_n_frames=120000",
        "Hydra's own help: --hydra-help",
    ]
    return "\n".join(lines)


def check_arguments(argv: Sequence[str]) -> str | None:
    """None if ``algorithm=`` and ``task=`` name a known algorithm and task, else the one-line
    error (the task must be registered with BenchMARL: a recon task, or one of its own)."""
    from benchmarl.environments import task_config_registry

    values = {}
    for arg in argv:
        key, sep, value = arg.partition("=")
        if sep and key in ("algorithm", "task"):
            values[key] = value
    recon = ", ".join(t for t, _ in _task_summaries())
    if "algorithm" not in values:
        return f"{PROG}: algorithm=NAME is required (one of {', '.join(_algorithms())})"
    if values["algorithm"] not in _algorithms():
        return (
            f"{PROG}: algorithm {values['algorithm']!r} is not a BenchMARL algorithm for "
            f"continuous actions (one of {', '.join(_algorithms())})"
        )
    if "task" not in values:
        return f"{PROG}: task=NAME is required (recon tasks: {recon})"
    if values["task"] not in task_config_registry:
        return f"{PROG}: unknown task {values['task']!r} (recon tasks: {recon})"
    return None


@hydra.main(version_base=None, config_path=str(CONF_DIR), config_name="config")
def hydra_experiment(cfg: DictConfig) -> None:
    """Build the experiment from the Hydra config and run it (BenchMARL's ``run.py``), with
    :class:`ReconMetrics` on the recon tasks."""
    choices = HydraConfig.get().runtime.choices
    print(f"\nAlgorithm: {choices.algorithm}, Task: {choices.task}")
    print(OmegaConf.to_yaml(cfg))
    callbacks = [ReconMetrics()] if choices.task.startswith(f"{ENV_NAME}/") else []
    experiment = load_experiment_from_hydra(cfg, task_name=choices.task, callbacks=callbacks)
    experiment.run()


def main(argv: Sequence[str] | None = None) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in args):
        print(help_text())
        raise SystemExit(0)
    hydra_flags = ("--hydra-help", "--info", "-i", "--cfg", "-c", "--shell-completion")
    if not any(a.split("=", 1)[0] in hydra_flags for a in args):
        error = check_arguments(args)
        if error is not None:
            print(error, file=sys.stderr)
            raise SystemExit(2)
    sys.argv = [sys.argv[0], *args]
    hydra_experiment()


if __name__ == "__main__":
    main()
