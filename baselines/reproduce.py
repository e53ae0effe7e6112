"""Re-running a shipped policy's recorded evaluation (``baselines/pretrained/<name>/``).

A policy shipped by ``python -m training.marl ship`` records, in ``evaluation.json``, the
per-seed metrics (:func:`recon_env.eval.metrics.summarize`) of the final evaluation of its run:
the policies of the run flying their groups on the held-out seeds of the paper preset with
the run's ``eval_overrides``, as :func:`training.marl.evaluate` flies them. :func:`reproduce`
runs that evaluation again from the shipped files. The policy forward is the same bits on every
CPU and for every batch (:mod:`recon_env.sim.kernels.mlp`), and the simulator's environments never
share data, so the metrics of a subset of the seeds equal the recorded ones.

Used by ``tests/test_pretrained_learned.py`` (the shipped evaluations reproduce) and
``benchmarks/cpu_spread.py`` (how far they move under other CPU dispatch settings).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

PRETRAINED = Path(__file__).resolve().parent / "pretrained"


def shipped_names(root: Path = PRETRAINED) -> list[str]:
    """The policies shipped by ``training.marl ship``: the sub-folders with a policy file and
    an evaluation of that command's format (it names the group; the evaluation of ``uav-ppo``,
    written by ``training.export --evaluate``, does not: tests/test_training.py re-runs it)."""
    return sorted(
        p.name
        for p in root.iterdir()
        if (p / "policy.json").is_file()
        and (p / "evaluation.json").is_file()
        and "group" in json.loads((p / "evaluation.json").read_text())
    )


def read_evaluation(name: str, root: Path = PRETRAINED) -> dict[str, Any]:
    """``evaluation.json`` of the shipped policy ``name``."""
    return json.loads((root / name / "evaluation.json").read_text())


def flown_with(name: str, root: Path = PRETRAINED) -> dict[str, str]:
    """group -> shipped policy, for the policies flown together in ``name``'s evaluation:
    ``name`` for its own group and, for a run of several groups (``config.json``'s
    ``groups``), the policy shipped for each other group from the same training command.
    ValueError when such a partner is not shipped (the evaluation cannot be re-run)."""
    folder = root / name
    meta = json.loads((folder / "policy.json").read_text())
    run = json.loads((folder / "config.json").read_text())
    command = meta["training"]["command"]
    out = {meta["group"]: name}
    for group in run.get("groups") or [meta["group"]]:
        if group in out:
            continue
        partners = [
            other
            for other in shipped_names(root)
            if (m := json.loads((root / other / "policy.json").read_text()))["group"] == group
            and m["training"]["command"] == command
        ]
        if len(partners) != 1:
            raise ValueError(
                f"{folder}: its evaluation flies a {group} policy of the same run "
                f"({command!r}); shipped: {partners or 'none'}"
            )
        out[group] = partners[0]
    return out


def load_flown(name: str, config: Any, root: Path = PRETRAINED) -> dict[str, Any]:
    """The policies of :func:`flown_with` loaded for ``config``, in [-1, 1] as in training."""
    from recon_env.policies.policy_file import load_policy

    return {
        g: load_policy(root / n, config, normalize_actions=True)
        for g, n in flown_with(name, root).items()
    }


def evaluation_config(report: Mapping[str, Any]) -> Any:
    """The configuration an evaluation ran on: the paper preset with its ``eval_overrides``."""
    from recon_env import ReconConfig

    return ReconConfig.paper(**report["eval_overrides"])


def reproduce(
    report: Mapping[str, Any],
    policies: Mapping[str, Any],
    seeds: Sequence[int] | None = None,
) -> list[dict[str, Any]]:
    """Per seed ``{"seed": s, **summarize(rollout)}`` of ``policies`` (group -> policy, as
    :func:`load_flown` gives) flown on ``seeds`` (default: all of ``report``'s) of the
    evaluation ``report`` (an ``evaluation.json``), as :func:`training.marl.evaluate` flies
    them (a delay-aware policy acts from the ``"uav_delay"`` rows)."""
    from recon_env.eval.metrics import summarize
    from recon_env.eval.rollout import run_policies

    seeds = list(report["seeds"] if seeds is None else seeds)
    hooks = {getattr(p, "observation_fn", "default") for p in policies.values()}  # its own
    hook = next(iter(hooks - {"default"}), None)
    rollouts, _ = run_policies(
        evaluation_config(report), seeds=seeds, policies=dict(policies), observation_fn=hook
    )
    return [{"seed": s, **summarize(r)} for s, r in zip(seeds, rollouts, strict=True)]
