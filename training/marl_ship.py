"""Shipping a :mod:`training.marl` run: ``python -m training.marl ship RUN --group G --name
NAME`` copies a group's policy folder to ``baselines/pretrained/NAME/`` with its evaluation
(see :func:`ship`)."""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import statistics
import sys
import uuid
from pathlib import Path
from typing import Any

from training.sb3_config import read_json

# ---------------------------------------------------------------------- shipping
PRETRAINED = Path(__file__).resolve().parents[1] / "baselines" / "pretrained"
MAX_NAME = 100  # characters of a shipped name (a folder name)
#: the files of a shipped folder besides the policy's (copied from the run)
RUN_FILES = ("config.json", "versions.json", "train_info.json")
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


def check_name(name: Any) -> str:
    """``name`` if the benchmark resolves it as a shipped policy (``--policies NAME``:
    :data:`recon_env.policies.policy_file.NAME_PATTERN`, not a built-in policy nor a reserved
    word, at most :data:`MAX_NAME` characters); ValueError naming ``--name`` otherwise."""
    from recon_env.eval.benchmark.policy_specs import BUILTIN_POLICIES, SHIELD
    from recon_env.policies.policy_file import NAME_PATTERN
    from recon_env.policies.policy_file import PRETRAINED as DEFAULT

    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise ValueError(
            f"--name {name!r}: a shipped policy's name is letters, digits, '_' and '-', "
            f"starting with a letter or a digit ({NAME_PATTERN.pattern}), the names "
            "`recon-env benchmark --policies NAME` resolves"
        )
    if len(name) > MAX_NAME:
        raise ValueError(f"--name: {len(name)} characters, more than {MAX_NAME}")
    reserved = (*BUILTIN_POLICIES, DEFAULT, SHIELD)
    if name in reserved:
        raise ValueError(
            f"--name {name!r}: the benchmark reads it otherwise (reserved: {reserved})"
        )
    return name


def _num(v: str) -> Any:
    if v in ("", "None"):
        return None
    x = float(v)
    return int(x) if x.is_integer() and abs(x) < 2**53 else x


def _final_rows(run: Path, group: str) -> tuple[int, dict[str, list[dict[str, Any]]]]:
    """(frames, {controller: per-seed rows}) of the last evaluation in ``evaluations.csv``;
    ValueError naming the file when it is missing, unreadable or lacks the learned or the
    analytic rows of that evaluation or the group's metrics."""
    from training.evaluate import GROUP_METRICS

    path = run / "evaluations.csv"
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        frames = max((int(r["frames"]) for r in rows), default=None)
        keys = ("seed", *GROUP_METRICS[group])
        out: dict[str, list[dict[str, Any]]] = {"learned": [], "analytic": []}
        for r in rows:
            if int(r["frames"]) == frames and r.get("controller") in out:
                out[r["controller"]].append({k: _num(r[k]) for k in keys if k in r})
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file (the run's evaluations)") from None
    except (OSError, UnicodeDecodeError, csv.Error, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: cannot be read: {type(exc).__name__}: {exc}") from None
    if frames is None or not out["learned"] or not out["analytic"]:
        raise ValueError(f"{path}: no learned and analytic rows of a final evaluation")
    missing = [k for k in GROUP_METRICS[group] if k not in out["learned"][0]]
    if missing:
        raise ValueError(f"{path}: no {group} metrics ({', '.join(missing)}): not a {group} run")
    if any(not isinstance(r.get("seed"), int) for rows_ in out.values() for r in rows_):
        raise ValueError(f"{path}: a row without an integer seed")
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
    root: str | Path = PRETRAINED,
    command: str | None = None,
) -> Path:
    """Ship the run's ``policy_<group>`` as ``baselines/pretrained/<name>/``: the policy folder,
    ``evaluation.json`` (the run's final evaluation per seed, learned and analytic, from
    ``evaluations.csv``, with the means, the command, the seed and the wall time),
    ``evaluation.md``, and the run's ``config.json``, ``versions.json`` and
    ``train_info.json``; the folder is then a policy by name (``recon-env benchmark --policies
    analytic,<name>``). ``command``: the repository command that reproduces the run, recorded
    as ``training.command`` when the run itself was started from an equivalent configuration
    file elsewhere (the one it ran stays as ``training.run_command``).

    Every input is checked first (the name, :func:`check_name`; the run's files); the folder is
    written beside the target (``root/.NAME.*.tmp``) and renamed into place, the folder it
    replaces kept until then: a failure leaves ``root`` as it was. ValueError naming the file
    or the option."""
    from recon_env.eval.metrics import json_safe
    from recon_env.policies.policy_file import POLICY_JSON, WEIGHTS, load_policy, read_policy_json
    from training.evaluate import GROUP_METRICS
    from training.marl_config import MarlConfig

    name = check_name(name)
    if group not in SHIP_COLUMNS:
        raise ValueError(f"--group {group!r}: one of {sorted(SHIP_COLUMNS)}")
    if not str(root).strip():
        raise ValueError(f"--root {str(root)!r}: the folder of shipped policies")
    run, root = Path(run), Path(root)
    if not run.is_dir():
        raise ValueError(f"run {str(run)!r}: not a folder (a training.marl run folder)")
    if root.exists() and not root.is_dir():
        raise ValueError(f"{root}: not a folder (the shipped policies' folder)")
    dest = root / name
    if (dest.exists() or dest.is_symlink()) and not (dest / POLICY_JSON).is_file():
        raise ValueError(f"{dest}: exists and is not a policy folder; not replaced")
    src = run / f"policy_{group}"
    if not (src / POLICY_JSON).is_file():
        have = sorted(p.name.removeprefix("policy_") for p in run.glob("policy_*") if p.is_dir())
        raise ValueError(f"{src}: no {group} policy in the run (its policies: {have or 'none'})")
    policy = load_policy(src)  # policy.json and the weights, checked
    if policy.group != group:
        raise ValueError(f"{src}: a {policy.group} policy, not a {group} one")
    if command is not None and (not isinstance(command, str) or not command.strip()):
        raise ValueError(f"--command {command!r}: the command that reproduces the run")
    run_json = {f: read_json(run / f, f"the run's {f}") for f in RUN_FILES}
    try:
        run_tc = MarlConfig.from_dict(run_json["config.json"])
    except ValueError as exc:
        raise ValueError(f"{run / 'config.json'}: {exc}") from None
    if group not in run_tc.groups:
        raise ValueError(
            f"{run / 'config.json'}: the run trained {list(run_tc.groups)}, not {group}"
        )
    info = run_json["train_info.json"]
    wall = info.get("wall_time_s")
    if isinstance(wall, bool) or not isinstance(wall, int | float) or not math.isfinite(wall):
        raise ValueError(f"{run / 'train_info.json'}: wall_time_s must be a number, got {wall!r}")
    frames, rows = _final_rows(run, group)
    meta = read_policy_json(src)  # the file's own JSON (rewritten with --command)
    training = meta.get("training") if isinstance(meta.get("training"), dict) else {}
    if command:
        training = {**training, "run_command": training.get("command"), "command": command}
        meta["training"] = training
    evaluation = {
        "name": name,
        "group": group,
        "command": training.get("command") or info.get("command"),
        "seed": training.get("seed"),
        "frames": frames,
        "wall_time_s": wall,
        "agent_steps_per_s": info.get("agent_steps_per_s"),
        "residual": meta.get("residual"),
        "preset": "paper",
        "eval_overrides": run_tc.eval_overrides,
        "seeds": [r["seed"] for r in rows["learned"]],
        "summary": {c: {k: _seed_summary(rows[c], k) for k in GROUP_METRICS[group]} for c in rows},
        "learned": rows["learned"],
        "analytic": rows["analytic"],
    }
    texts = {
        "evaluation.json": json.dumps(json_safe(evaluation), indent=2, allow_nan=False) + "\n",
        "evaluation.md": _evaluation_md(name, group, evaluation, rows),
    }
    if command:
        texts[POLICY_JSON] = json.dumps(meta, indent=2, allow_nan=False) + "\n"
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".{name}.{uuid.uuid4().hex[:12]}.tmp"
    tmp.mkdir()
    try:
        shutil.copyfile(src / WEIGHTS, tmp / WEIGHTS)
        if POLICY_JSON not in texts:
            shutil.copyfile(src / POLICY_JSON, tmp / POLICY_JSON)
        for f in RUN_FILES:
            shutil.copyfile(run / f, tmp / f)
        for f, text in texts.items():
            (tmp / f).write_text(text)
        if load_policy(tmp).metadata.get("group") != group:  # still a valid policy folder
            raise ValueError(f"{tmp}: the written policy is not a {group} policy")
        _swap_in(tmp, dest)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return dest


def _swap_in(new: Path, dest: Path) -> None:
    """Rename the folder ``new`` to ``dest``; a folder already at ``dest`` is renamed aside
    first, put back if the rename fails, and removed once ``new`` is in place."""
    old = None
    if dest.exists() or dest.is_symlink():
        old = dest.with_name(f".{dest.name}.{uuid.uuid4().hex[:12]}.old")
        os.rename(dest, old)
    try:
        os.rename(new, dest)
    except OSError:
        if old is not None:
            os.rename(old, dest)
        raise
    if old is not None:
        if old.is_dir() and not old.is_symlink():
            shutil.rmtree(old)
        else:
            old.unlink()


def _evaluation_md(
    name: str, group: str, evaluation: dict[str, Any], rows: dict[str, list[dict[str, Any]]]
) -> str:
    """``evaluation.md``: the per-seed table, learned / analytic, and the summary rows."""
    cols = SHIP_COLUMNS[group]
    by_seed = {r["seed"]: r for r in rows["analytic"]}
    lines = [
        f"# {name}: learned / analytic on the held-out seeds of the paper preset"
        f" {evaluation['eval_overrides'] or ''}\n",
        f"Command: `{evaluation['command']}` (seed {evaluation['seed']}, "
        f"{evaluation['frames']} frames, {evaluation['wall_time_s']} s of training).\n",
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
    return "\n".join(lines) + "\n"


def ship_main(argv: list[str] | None = None) -> int:
    """``python -m training.marl ship RUN --group G --name NAME [--command ...] [--root DIR]``;
    a bad input: one line on stderr, exit status 2, nothing written."""
    p = argparse.ArgumentParser(prog="python -m training.marl ship", description=ship.__doc__)
    p.add_argument("run")
    p.add_argument("--group", required=True, choices=("uav", "ugv"))
    p.add_argument("--name", required=True, help="the shipped name (letters, digits, _ and -)")
    p.add_argument("--command", help="the repository command that reproduces the run")
    p.add_argument(
        "--root",
        default=str(PRETRAINED),
        help="the folder of shipped policies (default: baselines/pretrained, where the "
        "benchmark finds them by name)",
    )
    args = p.parse_args(argv)
    try:
        dest = ship(args.run, args.group, args.name, root=args.root, command=args.command)
    except (ValueError, OSError) as exc:
        print(f"python -m training.marl ship: error: {exc}", file=sys.stderr)
        return 2
    print(dest)
    return 0
