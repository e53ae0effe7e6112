"""Shipping a :mod:`training.marl` run: ``python -m training.marl ship RUN --group G --name
NAME`` copies a group's policy folder to ``baselines/pretrained/NAME/`` with its evaluation
(see :func:`ship`). Given the K runs of one recipe (``ship RUN1 RUN2 ... RUNK``), it ships the
median seed by :data:`SHIP_CRITERION` (:func:`median_run`; never the best), its rank recorded,
and ``evaluation.json`` carries the statistics across the K seeds (:func:`across_seed_block`,
rliable). :func:`marl_eval_from_run` gives a run's evaluations in the marl-eval layout."""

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


#: Which of K runs ships: the median by this metric of the run's final evaluation (the mean over
#: its held-out seeds of the learned policy) and its direction. Ranked best first, ties broken
#: by the smaller training seed, the run at rank K // 2 + 1 ships: the median for odd K, the
#: worse of the two middle runs for even K (for K >= 2 never the best).
SHIP_CRITERION = {
    "uav": ("uav_radius_error_mean", "lower"),
    "ugv": ("ugv_convergence_step", "lower"),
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


def _run_frames(run: Path, group: str) -> list[tuple[int, dict[str, list[dict[str, Any]]]]]:
    """Every evaluation of ``evaluations.csv``: (frames, {controller: rows}) in frame order;
    ValueError naming the file as :func:`_final_rows`."""
    from training.evaluate import GROUP_METRICS

    _final_rows(run, group)  # the file's checks
    with open(run / "evaluations.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    keys = ("seed", *GROUP_METRICS[group])
    by: dict[int, dict[str, list[dict[str, Any]]]] = {}
    for r in rows:
        if r.get("controller") in ("learned", "analytic"):
            d = by.setdefault(int(r["frames"]), {"learned": [], "analytic": []})
            d[r["controller"]].append({k: _num(r[k]) for k in keys if k in r})
    return sorted(by.items())


def marl_eval_from_run(
    run: str | Path,
    group: str,
    *,
    algorithm: str | None = None,
    environment: str = "recon_env",
    task: str | None = None,
) -> dict[str, Any]:
    """A :mod:`training.marl` run's evaluations in marl-eval's layout
    (:func:`recon_env.eval.benchmark.report.marl_eval_data`): one step per evaluation of the
    learned policy (``step_count`` its frames; each metric of the group the list over the
    held-out seeds), the final one as ``absolute_metrics``; the run ``seed_<seed>`` (as
    BenchMARL names them), the algorithm the config's ``algo`` unless given, the task
    ``paper`` with the evaluation overrides (``paper_actuation_latency=2``). Metrics missing
    in an evaluation are left out of the whole run. ValueError naming the file."""
    from recon_env.eval.benchmark.report import marl_eval_data
    from training.evaluate import GROUP_METRICS
    from training.marl_config import MarlConfig

    run = Path(run)
    cfg = MarlConfig.from_dict(read_json(run / "config.json", "the run's config.json"))
    evals = _run_frames(run, group)
    keep = [
        k
        for k in GROUP_METRICS[group]
        if all(
            isinstance(r.get(k), int | float) and math.isfinite(r[k])
            for _, d in evals
            for r in d["learned"]
        )
    ]
    if not keep:
        raise ValueError(f"{run / 'evaluations.csv'}: no {group} metric in every evaluation")
    steps = [(frames, {k: [r[k] for r in d["learned"]] for k in keep}) for frames, d in evals]
    overrides = "".join(f"_{k}={v}" for k, v in sorted(cfg.eval_overrides.items()))
    return marl_eval_data(
        environment,
        task or f"paper{overrides}",
        algorithm or cfg.algo,
        f"seed_{cfg.seed}",
        steps,
    )


def median_run(runs: list[str | Path], group: str) -> tuple[int, list[dict[str, Any]]]:
    """The run that ships among K runs of one recipe (:data:`SHIP_CRITERION`): (its index,
    the ranking: one dict per run, best first, with ``run``, ``seed``, ``score``, ``rank``).
    ValueError naming the file where a run lacks the metric."""
    from training.marl_config import MarlConfig

    metric, direction = SHIP_CRITERION[group]
    scored = []
    for i, run in enumerate(runs):
        run = Path(run)
        _, rows = _final_rows(run, group)
        vals = [r.get(metric) for r in rows["learned"]]
        if any(not isinstance(v, int | float) or not math.isfinite(v) for v in vals):
            raise ValueError(f"{run / 'evaluations.csv'}: {metric} missing or not finite")
        seed = MarlConfig.from_dict(read_json(run / "config.json", "the run's config.json")).seed
        score = statistics.fmean(vals)
        scored.append({"index": i, "run": str(run), "seed": seed, "score": score})
    sign = 1.0 if direction == "lower" else -1.0
    scored.sort(key=lambda d: (sign * d["score"], d["seed"]))
    for rank, d in enumerate(scored, 1):
        d["rank"] = rank
    chosen = scored[len(scored) // 2]
    return chosen["index"], [{k: v for k, v in d.items() if k != "index"} for d in scored]


def across_seed_block(
    runs: list[str | Path], group: str, chosen: int, ranking: list[dict[str, Any]], reps: int
) -> dict[str, Any]:
    """``evaluation.json``'s ``across_seeds``: the criterion, the ranking and the shipped
    run's rank, and per metric of the group rliable's IQM and probability of improvement over
    the analytic controller with their 95 % intervals
    (:func:`recon_env.eval.benchmark.stats.across_seeds`) over the K runs' final evaluations on
    their common held-out seeds. The runs must be one recipe (their config.json equal but
    for the seed and the output folder) evaluated on the same seeds with the same analytic
    episodes; ValueError naming the run otherwise."""
    import numpy as np

    from recon_env.eval.benchmark.metric_specs import METRICS
    from recon_env.eval.benchmark.stats import OVER_TRAINING, across_seeds
    from training.evaluate import GROUP_METRICS

    paths = [Path(r) for r in runs]
    configs = [read_json(p / "config.json", "the run's config.json") for p in paths]
    strip = ("seed", "out", "resume")
    first = {k: v for k, v in configs[0].items() if k not in strip}
    for p, c in zip(paths[1:], configs[1:], strict=True):
        other = {k: v for k, v in c.items() if k not in strip}
        if other != first:
            diff = sorted(k for k in set(first) | set(other) if first.get(k) != other.get(k))
            raise ValueError(f"{p / 'config.json'}: not the recipe of {paths[0]} ({diff})")
    finals = [_final_rows(p, group)[1] for p in paths]
    seeds = [r["seed"] for r in finals[0]["learned"]]
    for p, f in zip(paths, finals, strict=True):
        if [r["seed"] for r in f["learned"]] != seeds:
            raise ValueError(f"{p / 'evaluations.csv'}: evaluated on other seeds than {seeds}")
        if f["analytic"] != finals[0]["analytic"]:
            raise ValueError(f"{p / 'evaluations.csv'}: analytic episodes differ from {paths[0]}")
    stats: dict[str, Any] = {}
    for metric in GROUP_METRICS[group]:
        x = [[r.get(metric) for r in f["learned"]] for f in finals]
        base = [[r.get(metric) for r in finals[0]["analytic"]]]
        if any(
            not isinstance(v, int | float) or not math.isfinite(v) for row in x + base for v in row
        ):
            stats[metric] = None
            continue
        st = across_seeds(
            np.asarray(x, dtype=np.float64),
            np.asarray(base, dtype=np.float64),
            METRICS[metric].direction if metric in METRICS else None,
            reps=reps,
        )
        stats[metric] = st.to_json()
    metric, direction = SHIP_CRITERION[group]
    return {
        "criterion": f"the median run by the mean of {metric} ({direction} is better) over its "
        "final evaluation; ranked best first, ties by the smaller seed; rank K // 2 + 1 ships",
        "runs": len(paths),
        "shipped_rank": next(d["rank"] for d in ranking if d["run"] == str(paths[chosen])),
        "ranking": ranking,
        "eval_seeds": seeds,
        "baseline": "analytic",
        "over": OVER_TRAINING,
        "reps": reps,
        "statistics": stats,
    }


def ship_seeds(
    runs: list[str | Path],
    group: str,
    name: str,
    root: str | Path = PRETRAINED,
    command: str | None = None,
    reps: int | None = None,
) -> Path:
    """Ship the median of K runs of one recipe (:func:`median_run`) with :func:`ship`, its
    ``evaluation.json`` carrying :func:`across_seed_block` (rliable: the ``stats`` extra);
    one run ships as :func:`ship` does. Everything is checked before anything is written."""
    from recon_env.eval.benchmark.stats import DEFAULT_REPS

    if not runs:
        raise ValueError("no runs to ship")
    if len(runs) == 1:
        return ship(runs[0], group, name, root=root, command=command)
    if len({os.path.realpath(r) for r in runs}) != len(runs):
        raise ValueError(f"runs {[str(r) for r in runs]}: a run given twice")
    if group not in SHIP_COLUMNS:
        raise ValueError(f"--group {group!r}: one of {sorted(SHIP_COLUMNS)}")
    for r in runs:
        if not Path(r).is_dir():
            raise ValueError(f"run {str(r)!r}: not a folder (a training.marl run folder)")
    chosen, ranking = median_run(list(runs), group)
    seeds = [d["seed"] for d in ranking]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"runs {[d['run'] for d in ranking]}: a training seed twice ({seeds})")
    block = across_seed_block(list(runs), group, chosen, ranking, reps or DEFAULT_REPS)
    return ship(runs[chosen], group, name, root=root, command=command, across_seeds=block)


def ship(
    run: str | Path,
    group: str,
    name: str,
    root: str | Path = PRETRAINED,
    command: str | None = None,
    across_seeds: dict[str, Any] | None = None,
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
    or the option. ``across_seeds``: the statistics across the recipe's training seeds
    (:func:`ship_seeds`), kept as ``evaluation.json``'s ``across_seeds`` (absent: one run)."""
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
    if across_seeds is not None:
        evaluation["across_seeds"] = across_seeds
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
        *_rank_lines(evaluation.get("across_seeds")),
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


def _rank_lines(block: dict[str, Any] | None) -> list[str]:
    """evaluation.md's lines on which of K runs shipped and the statistics across them."""
    if not block:
        return []
    lines = [
        f"Shipped: rank {block['shipped_rank']} of {block['runs']} training runs "
        f"({block['criterion']}).\n",
        "| metric | IQM [95 %] | P(better than analytic) [95 %] | verdict |",
        "|---|---|---|---|",
    ]
    for metric, st in block["statistics"].items():
        if st is None:
            lines.append(f"| {metric} | n/a | n/a | |")
            continue
        poi = (
            ""
            if st["poi"] is None
            else f"{st['poi']:.2f} [{st['poi_low']:.2f}, {st['poi_high']:.2f}]"
        )
        lines.append(
            f"| {metric} | {st['iqm']:.4g} [{st['iqm_low']:.4g}, {st['iqm_high']:.4g}] | {poi} | "
            f"{st['verdict'] or ''} |"
        )
    return [*lines, ""]


def ship_main(argv: list[str] | None = None) -> int:
    """``python -m training.marl ship RUN [RUN ...] --group G --name NAME [--command ...]
    [--root DIR] [--reps N]``: one run ships as it is, K runs of one recipe ship their median
    (:func:`ship_seeds`); a bad input: one line on stderr, exit status 2, nothing written."""
    p = argparse.ArgumentParser(prog="python -m training.marl ship", description=ship.__doc__)
    p.add_argument("run", nargs="+", help="the run folder, or the K runs of one recipe")
    p.add_argument("--reps", type=int, default=None, help="bootstrap replications (K runs)")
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
        if args.reps is not None and args.reps < 1:
            raise ValueError(f"--reps {args.reps}: at least 1")
        dest = ship_seeds(
            args.run, args.group, args.name, root=args.root, command=args.command, reps=args.reps
        )
    except (ValueError, OSError) as exc:
        print(f"python -m training.marl ship: error: {exc}", file=sys.stderr)
        return 2
    print(dest)
    return 0
