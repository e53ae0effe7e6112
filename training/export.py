"""Turn a stable-baselines3 training run into a policy folder that loads without running code.

    python -m training.export RUN_DIR --out DEST [--trust-pickle] [--evaluate] [--seeds 1000-1019]

RUN_DIR is what :mod:`training.train` writes (``model.zip``, ``config.json``, the observation
statistics). DEST receives ``policy.json`` + ``weights.safetensors``
(:mod:`recon_env.policies.policy_file`), and the run's ``config.json`` and ``versions.json``. The
archive is read as a zip: the weights through ``torch.load(..., weights_only=True)``, only the
plain-JSON entries of its ``data``, the architecture from the run's ``config.json``; nothing in
it is deserialized. Runs written before the policy file format keep their statistics in
``vecnormalize.pkl``, a pickle: it is read only with ``--trust-pickle`` (and then only the
classes of a ``VecNormalize`` may appear in it). ``--evaluate`` also writes the comparison with
the analytic controller on held-out seeds (``evaluation.json``, ``evaluation.md``).

Runs of :mod:`training.train` write their policy folder themselves (the run folder is one);
this command is for older runs and for copying a policy out of its run.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from recon_env.policies.policy_file import MLPPolicy, load_policy, save_policy
from recon_env.policies.sb3_run import (
    actor_layers,
    obs_norm_of,
    sb3_policy_fields,
    vecnormalize_to_json,
)
from recon_env.policies.versions import versions
from training.evaluate import aggregate, evaluate_policy_on_seeds, format_table, parse_seed_list
from training.sb3_config import TrainConfig

EXPORT_SEEDS = tuple(range(1000, 1020))
COPIED = ("config.json", "versions.json")


def sb3_versions() -> dict[str, str]:
    """Versions of what an SB3 run depends on."""
    return versions("torch", "stable_baselines3")


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return d if isinstance(d, dict) else None


def training_record(run: Path, tc: TrainConfig, **extra: Any) -> dict[str, Any]:
    """The ``training`` entry of ``policy.json``: command, seed, wall time, timesteps and
    versions of the run (from its JSON files: ``train_info.json``, else the ``evaluation.json``
    of an exported policy, and ``versions.json``)."""
    info = _read_json(run / "train_info.json") or _read_json(run / "evaluation.json") or {}
    rec: dict[str, Any] = {
        "command": info.get("command"),
        "seed": tc.seed,
        "wall_time_s": info.get("wall_time_s"),
        "timesteps": info.get("timesteps"),
        "versions": _read_json(run / "versions.json"),
    }
    rec.update(extra)
    return rec


# ---------------------------------------------------------------------- from a live model
def live_policy_fields(model: Any, venv: Any, tc: TrainConfig) -> dict[str, Any]:
    """:func:`~recon_env.policies.policy_file.save_policy` arguments of an SB3 model in memory (its
    actor, the current observation statistics of ``venv``), like those of a saved run."""
    from stable_baselines3.common.vec_env import VecNormalize

    state = {k: v.detach().cpu().numpy() for k, v in model.policy.state_dict().items()}
    layers, output = actor_layers(state, tc.algo.upper(), "the model")
    stats = vecnormalize_to_json(venv) if isinstance(venv, VecNormalize) else None
    return {
        "group": tc.group,
        "layers": layers,
        "activation": tc.activation,
        "output": output,
        "observation": tc.observation,
        "obs_norm": obs_norm_of(stats, int(layers[0][0].shape[1]), "the VecNormalize"),
        "config": tc.env_config(),
        "algorithm": tc.algo.upper(),
        "training": {},
    }


def learned_policy(model: Any, tc: TrainConfig, venv: Any) -> MLPPolicy:
    """The model as the policy it will be saved as (normalized actions, the evaluation
    configuration), with the current normalization statistics."""
    return MLPPolicy.from_fields(
        live_policy_fields(model, venv, tc), tc.eval_config(), normalize_actions=True
    )


def save_run_policy(model: Any, venv: Any, tc: TrainConfig, out: Path, **record: Any) -> Path:
    """At the end of a run: ``vecnormalize.json`` and the policy folder in the run folder."""
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(venv, VecNormalize):
        stats = vecnormalize_to_json(venv)
        (out / "vecnormalize.json").write_text(json.dumps(stats, allow_nan=False) + "\n")
    fields = live_policy_fields(model, venv, tc)
    fields["training"] = {"seed": tc.seed, "versions": sb3_versions(), **record}
    return save_policy(out, **fields)


# ---------------------------------------------------------------------- from a saved run
def export_run(run: str | Path, dest: str | Path, *, trust_pickle: bool = False) -> Path:
    """Write the policy folder of the run at ``run`` to ``dest`` (see the module doc). Every
    input is read and checked before anything is written (ValueError naming the file)."""
    if not str(dest).strip():
        raise ValueError(f"--out {str(dest)!r}: the policy folder to write")
    run, dest = Path(run), Path(dest)
    if not run.is_dir():
        raise ValueError(f"run {str(run)!r}: not a folder (a training.train run folder)")
    if dest.exists() and not dest.is_dir():
        raise ValueError(f"--out {str(dest)!r}: exists and is not a folder")
    tc = TrainConfig.from_json(run / "config.json")
    fields = sb3_policy_fields(run, trust_pickle=trust_pickle)
    fields["training"] = training_record(
        run,
        tc,
        **fields["training"],
        exported_from=str(run),
        export_versions=sb3_versions(),
    )
    save_policy(dest, **fields)
    if dest.resolve() != run.resolve():
        for name in COPIED:
            if (run / name).is_file():
                shutil.copy2(run / name, dest / name)
    return dest


def evaluate_export(
    dest: str | Path, info: dict[str, Any] | None = None, seeds: Sequence[int] = EXPORT_SEEDS
) -> dict[str, Any]:
    """Evaluate the policy folder ``dest`` against the analytic controller on ``seeds`` (its
    ``config.json``'s evaluation preset) and write ``evaluation.json`` / ``evaluation.md``."""
    dest = Path(dest)
    tc = TrainConfig.from_json(dest / "config.json")
    cfg = tc.eval_config()
    policy = load_policy(dest, cfg, normalize_actions=True)
    rec = policy.metadata.get("training", {})
    info = {**rec, **(info or {})}
    learned = evaluate_policy_on_seeds(policy, tc.group, seeds, cfg)
    analytic = evaluate_policy_on_seeds("analytic", tc.group, seeds, cfg)
    result = {
        "command": info.get("command"),
        "wall_time_s": info.get("wall_time_s"),
        "timesteps": info.get("timesteps"),
        "seeds": list(seeds),
        "learned": learned,
        "analytic": analytic,
        "learned_summary": aggregate(learned, tc.group),
        "analytic_summary": aggregate(analytic, tc.group),
    }
    (dest / "evaluation.json").write_text(json.dumps(result, indent=2) + "\n")
    (dest / "evaluation.md").write_text(format_table(learned, analytic, tc.group) + "\n")
    return result


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m training.export", description=__doc__.split("\n")[0]
    )
    p.add_argument("run", help="training run folder (model.zip, config.json, statistics)")
    p.add_argument("--out", required=True, help="policy folder to write")
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="read the run's vecnormalize.pkl (a pickle: only for runs you trust)",
    )
    p.add_argument("--evaluate", action="store_true", help="write evaluation.json/.md in --out")
    p.add_argument("--seeds", default="1000-1019", help="evaluation seeds: A-B or a,b,c")
    args = p.parse_args(argv)
    try:  # every option checked before the export is written
        seeds = parse_seed_list(args.seeds) if args.evaluate else None
        dest = export_run(args.run, args.out, trust_pickle=args.trust_pickle)
    except (ValueError, OSError) as exc:
        print(f"python -m training.export: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {dest / 'policy.json'} and {dest / 'weights.safetensors'}")
    if seeds is not None:
        res = evaluate_export(dest, seeds=seeds)
        group = TrainConfig.from_json(dest / "config.json").group
        print(format_table(res["learned"], res["analytic"], group))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = [
    "evaluate_export",
    "export_run",
    "learned_policy",
    "live_policy_fields",
    "save_run_policy",
    "training_record",
]
