"""Shipping a :mod:`training.marl` run: ``python -m training.marl ship RUN --group G --name
NAME`` copies a group's policy folder to ``baselines/pretrained/NAME/`` with its evaluation
(see :func:`ship`)."""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import statistics
from pathlib import Path
from typing import Any

# ---------------------------------------------------------------------- shipping
PRETRAINED = Path(__file__).resolve().parents[1] / "baselines" / "pretrained"
#: the columns of evaluation.md per group
SHIP_COLUMNS = {
    "ugv": ("ugv_convergence_step", "ugv_min_distance", "ugv_velocity_spread_final"),
    "uav": (
        "uav_on_orbit_fraction",
        "uav_radius_error_mean",
        "uav_min_separation",
        "uav_near_miss_count",
    ),
}


def _num(v: str) -> Any:
    if v in ("", "None"):
        return None
    x = float(v)
    return int(x) if x.is_integer() and abs(x) < 2**53 else x


def _final_rows(run: Path, group: str) -> tuple[int, dict[str, list[dict[str, Any]]]]:
    """(frames, {controller: per-seed rows}) of the last evaluation in ``evaluations.csv``."""
    from training.evaluate import GROUP_METRICS

    with open(run / "evaluations.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    frames = max(int(r["frames"]) for r in rows)
    keys = ("seed", *GROUP_METRICS[group])
    out: dict[str, list[dict[str, Any]]] = {"learned": [], "analytic": []}
    for r in rows:
        if int(r["frames"]) == frames:
            out[r["controller"]].append({k: _num(r[k]) for k in keys if k in r})
    return frames, out


def _seed_summary(rows: list[dict[str, Any]], key: str) -> dict[str, Any]:
    vals = [float(r[key]) for r in rows if r.get(key) is not None and math.isfinite(r[key])]
    if not vals:
        return {"mean": None, "median": None, "min": None, "max": None}
    return {
        "mean": statistics.fmean(vals),
        "median": statistics.median(vals),
        "min": min(vals),
        "max": max(vals),
    }


def ship(
    run: str | Path,
    group: str,
    name: str,
    root: Path = PRETRAINED,
    command: str | None = None,
) -> Path:
    """Ship the run's ``policy_<group>`` as ``baselines/pretrained/<name>/``: the policy folder,
    ``evaluation.json`` (the run's final evaluation per seed, learned and analytic, from
    ``evaluations.csv``, with the means, the command, the seed and the wall time),
    ``evaluation.md``, ``versions.json`` and ``config.json``; the folder is then a policy by
    name (``recon-env benchmark --policies analytic,<name>``). ``command``: the repository command
    that reproduces the run, recorded as ``training.command`` when the run itself was started
    from an equivalent configuration file elsewhere (the one it ran stays as
    ``training.run_command``)."""
    from training.evaluate import GROUP_METRICS

    run = Path(run)
    dest = root / name
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("policy.json", "weights.safetensors"):
        shutil.copy(run / f"policy_{group}" / f, dest / f)
    meta = json.loads((dest / "policy.json").read_text())
    if command:
        meta["training"]["run_command"] = meta["training"].get("command")
        meta["training"]["command"] = command
        from recon_env.policy_file import POLICY_JSON, read_policy_json

        (dest / POLICY_JSON).write_text(json.dumps(meta, indent=2, allow_nan=False) + "\n")
        read_policy_json(dest)  # still a valid policy file
    info = json.loads((run / "train_info.json").read_text())
    frames, rows = _final_rows(run, group)
    run_config = json.loads((run / "config.json").read_text())
    training = meta.get("training", {})
    evaluation = {
        "name": name,
        "group": group,
        "command": training.get("command") or info.get("command"),
        "seed": training.get("seed"),
        "frames": frames,
        "wall_time_s": info["wall_time_s"],
        "agent_steps_per_s": info.get("agent_steps_per_s"),
        "residual": meta.get("residual"),
        "preset": "paper",
        "eval_overrides": run_config.get("eval_overrides") or {},
        "seeds": [r["seed"] for r in rows["learned"]],
        "summary": {c: {k: _seed_summary(rows[c], k) for k in GROUP_METRICS[group]} for c in rows},
        "learned": rows["learned"],
        "analytic": rows["analytic"],
    }
    (dest / "evaluation.json").write_text(json.dumps(evaluation, indent=2) + "\n")
    cols = SHIP_COLUMNS[group]
    by_seed = {r["seed"]: r for r in rows["analytic"]}
    lines = [
        f"# {name}: learned / analytic on the held-out seeds of the paper preset"
        f" {evaluation['eval_overrides'] or ''}\n",
        f"Command: `{evaluation['command']}` (seed {evaluation['seed']}, {frames} frames, "
        f"{evaluation['wall_time_s']} s of training).\n",
        "| seed | " + " | ".join(f"{c} (learned / analytic)" for c in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]

    def f(v: Any) -> str:
        return "n/a" if v is None else (f"{v:.0f}" if isinstance(v, int) else f"{v:.4g}")

    for r in rows["learned"]:
        a = by_seed.get(r["seed"], {})
        lines.append(
            f"| {r['seed']} | " + " | ".join(f"{f(r.get(c))} / {f(a.get(c))}" for c in cols) + " |"
        )
    for stat in ("mean", "median", "min"):
        s = evaluation["summary"]
        lines.append(
            f"| **{stat}** | "
            + " | ".join(f"{f(s['learned'][c][stat])} / {f(s['analytic'][c][stat])}" for c in cols)
            + " |"
        )
    (dest / "evaluation.md").write_text("\n".join(lines) + "\n")
    shutil.copy(run / "versions.json", dest / "versions.json")
    shutil.copy(run / "config.json", dest / "config.json")
    return dest


def ship_main(argv: list[str] | None = None) -> int:
    """``python -m training.marl ship RUN --group G --name NAME [--command ...]``."""
    p = argparse.ArgumentParser(prog="python -m training.marl ship", description=ship.__doc__)
    p.add_argument("run")
    p.add_argument("--group", required=True, choices=("uav", "ugv"))
    p.add_argument("--name", required=True)
    p.add_argument("--command", help="the repository command that reproduces the run")
    args = p.parse_args(argv)
    print(ship(args.run, args.group, args.name, command=args.command))
    return 0
