"""Tables and a figure of the learned policies against the analytic controllers.

    python docs/results/learned.py --results uav=RUN/results.json ugv=RUN/results.json \
        team=RUN/results.json [--figure-policies analytic,uav-robust] \
        [--figure-scenario latency-2] [--figure-seeds 1000-1019] [--out docs/results]

Inputs are the ``results.json`` files of ``recon-env benchmark`` runs (one per group: ``uav``,
``ugv``, ``both`` for the team), or the trimmed copies it keeps of them (``OUT/learned_NAME.json``:
the summary and the table columns of the episodes; rerun on those to regenerate the page). For
each it writes a Markdown table into
``OUT/learned.md``: one row per (scenario, policy), one column per metric of the group, each
cell the mean over the seeds with its 95 % Student-t half width (``recon_env.eval.benchmark.stats``,
as in ``results.json``), the best mean of each scenario and metric in bold (the metric's
direction from ``results.json``; ties all bold). With ``--figure-policies`` it flies those
policy specs on ``--figure-scenario`` (the UAV group; the UGVs on their controllers) over
``--figure-seeds`` and plots the mean over seeds and UAVs of |radius error| against time
(``OUT/learned_radius_error_<scenario>.png``, and the curves as ``.csv``). Nothing is
hard-coded: every number comes from the files or the episodes flown here.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from training.marl_ship import SHIP_COLUMNS

GROUP_COLUMNS = {**SHIP_COLUMNS}  # the shipped evaluation tables' columns, plus the team's
GROUP_COLUMNS["both"] = GROUP_COLUMNS["ugv"][:2] + GROUP_COLUMNS["uav"]
#: per-seed columns beside the means: the median convergence step, the worst seed's distance
WORST = {
    "ugv_convergence_step": "median convergence step",
    "ugv_min_distance": "worst seed's UGV min distance [m]",
    "uav_min_separation": "worst seed's UAV min separation [m]",
}
TITLES = {"uav": "UAV group", "ugv": "UGV group", "both": "The team (both groups)"}


def _fmt(x: float, spec: str) -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, spec)


def table(results: dict[str, Any], columns: tuple[str, ...] | None = None) -> str:
    """A Markdown table of ``results.json`` (means +- 95 % half widths, best in bold)."""
    group = results["group"]
    cols = [c for c in (columns or GROUP_COLUMNS[group]) if c in results["metrics"]]
    metrics = results["metrics"]
    digits = {c: (".0f" if "step" in c else ".2f" if "count" in c else ".3f") for c in cols}
    worst = [c for c in WORST if c in cols]  # the targets are per seed: the worst one too
    per: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for e in results.get("episodes", []):
        per.setdefault((e["scenario"], e["policy"]), []).append(e)
    lines = [
        "| scenario | policy | "
        + " | ".join(metrics[c]["label"] for c in cols)
        + "".join(f" | {WORST[c]}" for c in worst)
        + " |",
        "|---|---|" + "---|" * (len(cols) + len(worst)),
    ]
    for scen, by_policy in results["summary"].items():
        best: dict[str, set[str]] = {}
        for c in cols:
            direction = metrics[c]["direction"]
            means = {
                p: s[c]["mean"]
                for p, s in by_policy.items()
                if c in s and s[c]["mean"] is not None and math.isfinite(s[c]["mean"])
            }
            if direction in ("lower", "higher") and means:
                target = (min if direction == "lower" else max)(means.values())
                best[c] = {p for p, m in means.items() if m == target}
        for p, s in by_policy.items():
            cells = []
            for c in cols:
                st = s.get(c)
                if st is None:
                    cells.append("n/a")
                    continue
                hw = st.get("ci95_half_width")
                text = _fmt(st["mean"], digits[c])
                if hw is not None and math.isfinite(hw):
                    text += " ± " + _fmt(hw, digits[c])
                cells.append(f"**{text}**" if p in best.get(c, set()) else text)
            for c in worst:
                vals = [e[c] for e in per.get((scen, p), []) if e.get(c) is not None]
                vals = [v for v in vals if math.isfinite(v)]
                if not vals:
                    cells.append("n/a")
                elif c == "ugv_convergence_step":
                    cells.append(_fmt(float(np.median(vals)), ".1f"))
                else:
                    cells.append(_fmt(min(vals), ".3f"))
            lines.append(f"| {scen} | {p} | " + " | ".join(cells) + " |")
    seeds = results["seeds"]
    note = (
        f"\n{len(seeds)} seeds ({seeds[0]}-{seeds[-1]}); mean ± 95 % half width (Student t); "
        f"best mean of each scenario in bold; the median and worst-seed columns are over the "
        f"seeds' episodes. Command: `{results.get('command') or ''}`\n"
    )
    return "\n".join(lines) + "\n" + note


def trim(results: dict[str, Any]) -> dict[str, Any]:
    """The part of ``results.json`` the tables read (a small file to commit): command, group,
    policies, seeds, metrics, summary, and the episodes' per-seed columns (5 decimals)."""
    keep = set(GROUP_COLUMNS[results["group"]]) | {"scenario", "policy", "seed"}
    ep = (set(WORST) & keep) | {"scenario", "policy", "seed"}  # what the per-seed columns read
    return {
        **{k: results[k] for k in ("command", "group", "policies", "seeds", "metrics")},
        "scenarios": list(results["summary"]),
        "summary": {
            s: {p: {m: v for m, v in by.items() if m in keep} for p, by in bp.items()}
            for s, bp in results["summary"].items()
        },
        "episodes": [
            {k: (round(v, 5) if isinstance(v, float) else v) for k, v in e.items() if k in ep}
            for e in results["episodes"]
        ],
    }


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-", 1)
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def radius_error_curves(
    specs: list[str], scenario: str, seeds: list[int]
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(time [s], {spec: (K,) mean over seeds and UAVs of |radius error| [m]})."""
    from recon_env.eval.benchmark.policy_specs import (
        ActorPolicy,
        episode_observation,
        resolve_policy,
    )
    from recon_env.eval.benchmark.scenarios import SCENARIOS
    from recon_env.eval.metrics import uav_radius_error
    from recon_env.eval.rollout import run_policies

    cfg = SCENARIOS[scenario].config()
    curves = {}
    for spec in specs:  # flown as recon-env benchmark flies them (its observation hook)
        pol = resolve_policy(spec)
        hook = episode_observation(pol, cfg, ("uav",))
        actor = pol.actor(cfg, "uav", seeds)
        policies = {} if actor is None else {"uav": ActorPolicy(actor)}
        rollouts, _ = run_policies(cfg, seeds=seeds, policies=policies, observation_fn=hook)
        errs = np.stack([np.abs(uav_radius_error(r)).mean(axis=-1) for r in rollouts])
        curves[spec] = errs.mean(axis=0)
    K = len(next(iter(curves.values())))
    return np.arange(K) * cfg.T, curves


def figure(specs: list[str], scenario: str, seeds: list[int], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, curves = radius_error_curves(specs, scenario, seeds)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for spec, c in curves.items():
        ax.plot(t, c, label=spec, lw=1.2)
    ax.axhline(0.05, color="k", ls=":", lw=0.8, label="on-orbit tolerance (5 cm)")
    ax.set(
        xlabel="time [s]",
        ylabel="|radius error| [m] (mean over UAVs, seeds)",
        title=f"UAV radius error, {scenario}, seeds {seeds[0]}-{seeds[-1]}",
        yscale="log",
    )
    ax.legend()
    fig.tight_layout()
    png = out / f"learned_radius_error_{scenario}.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    csv = out / f"learned_radius_error_{scenario}.csv"
    step = max(len(t) // 300, 1)  # a light file: every step-th sample
    rows = ["time_s," + ",".join(curves)]
    for k in range(0, len(t), step):
        rows.append(f"{t[k]:.4f}," + ",".join(f"{c[k]:.5f}" for c in curves.values()))
    csv.write_text("\n".join(rows) + "\n")
    return [png, csv]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--results", nargs="*", default=[], metavar="NAME=results.json")
    p.add_argument("--figure-policies", default="")
    p.add_argument("--figure-scenario", default="latency-2")
    p.add_argument("--figure-seeds", default="1000-1019")
    p.add_argument("--out", default=str(Path(__file__).resolve().parent))
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    parts = ["# Learned policies against the analytic controllers\n"]
    cmd = " ".join(argv or sys.argv[1:])
    parts.append(f"Generated by `python docs/results/learned.py {cmd}`.\n")
    for item in args.results:
        name, _, path = item.partition("=")
        res = trim(json.loads(Path(path).read_text()))
        kept = out / f"learned_{name}.json"
        if Path(path).resolve() != kept.resolve():
            kept.write_text(json.dumps(res, separators=(",", ":"), allow_nan=False) + "\n")
        parts.append(f"## {TITLES.get(res['group'], res['group'])} ({name})\n")
        parts.append(table(res))
    if args.figure_policies:
        files = figure(
            args.figure_policies.split(","), args.figure_scenario, _seeds(args.figure_seeds), out
        )
        parts.append(f"![radius error]({files[0].name})\n")
    (out / "learned.md").write_text("\n".join(parts))
    print(f"wrote {out / 'learned.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
