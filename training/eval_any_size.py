"""Size-invariant policies at team sizes they never trained on, against the analytic
controllers at the same sizes: a table over team size (JSON + markdown).

``python -m training.eval_any_size --uav POLICY [--ugv POLICY] --out DIR``: for every
scenario (``--scenarios``, the benchmark's names: paper, latency-2, loss-50, jammed,
ugv-failure) and team size, the team of :meth:`recon_env.sim.config.ReconConfig.for_team` (the
size-aware square and radii) with the scenario's overrides flies the policy's group with the
policy (the other group on its analytic controller) and, on the same seeds, with the analytic
controllers; :func:`recon_env.eval.metrics.summarize` per seed, aggregated as
:func:`training.evaluate.aggregate`. UAV sizes: M in ``--uav-sizes`` (N = 7); UGV sizes: N in
``--ugv-sizes`` (M = 4), on ``--ugv-graph`` (the ring by default: the complete graph's loop
check refuses N >= 48 at T = 1e-3 s, docs/model.md). The targets of the table (``meets``):
UAV on-orbit fraction >= 0.95 and no worse than the analytic's; UGV convergence no later
and minimum distance no smaller than the analytic's. Writes ``DIR/any_size.json``,
``DIR/any_size.md`` and the figure over team size ``DIR/any_size.png`` (:func:`figure`: per
scenario the learned policy solid, the analytic controllers dashed). ``--from FILE`` writes
the table and the figure of an earlier ``any_size.json`` into ``--out`` without running
anything. A bad argument prints one line and exits 2 before anything runs or is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_SCENARIOS = ("paper", "latency-2", "loss-50", "jammed", "ugv-failure")
UAV_SIZES = (10, 12, 16)
UGV_SIZES = (24, 32, 48, 64)
MAX_SIZE = {"ugv": 1024, "uav": 256}


def _sizes(text: str, group: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(x) for x in str(text).split(","))
    except ValueError:
        raise ValueError(f"--{group}-sizes {text!r}: comma-separated integers") from None
    low = 2 if group == "ugv" else 1
    if not sizes or any(not low <= s <= MAX_SIZE[group] for s in sizes):
        raise ValueError(f"--{group}-sizes {text!r}: each in {low}..{MAX_SIZE[group]}")
    return sizes


def team_config(group: str, size: int, scenario: str, graph: str, steps: int | None) -> Any:
    """The configuration of one cell: the scenario's overrides on the size-aware team."""
    from recon_env.eval.benchmark.scenarios import SCENARIOS
    from recon_env.sim.config import ReconConfig

    n, m = (size, 4) if group == "ugv" else (7, size)
    base, paper = SCENARIOS[scenario].config(), ReconConfig.paper()
    sized = ("n_ugv", "n_uav", "d", "ugv_pos_range", "omega_max", "adjacency", "knn_k")
    over = {
        f.name: getattr(base, f.name)
        for f in dataclasses.fields(ReconConfig)
        if f.init and f.name not in sized and getattr(base, f.name) != getattr(paper, f.name)
    }
    if group == "ugv":
        over["graph"] = graph
    if steps is not None:
        over["episode_steps"] = steps
    return ReconConfig.for_team(n, m, **over)


def evaluate_cell(policy: Any, group: str, cfg: Any, seeds: Sequence[int]) -> dict[str, Any]:
    """{"learned": aggregate, "analytic": aggregate, "meets": bool} of one cell."""
    from recon_env.eval.metrics import summarize
    from recon_env.eval.rollout import run_policies, simulate_batch
    from training.evaluate import aggregate

    fitted = policy.for_config(cfg, normalize_actions=True)
    rollouts, _ = run_policies(cfg, seeds=list(seeds), policies={group: fitted},
                               observation_fn=fitted.observation_fn)  # fmt: skip
    learned = aggregate([summarize(r) for r in rollouts], group)
    analytic = aggregate([summarize(r) for r in simulate_batch(cfg, seeds=list(seeds))], group)
    return {"learned": learned, "analytic": analytic, "meets": meets(group, learned, analytic)}


def meets(group: str, learned: dict[str, Any], analytic: dict[str, Any]) -> bool:
    """The targets (module doc)."""
    if group == "uav":
        lo, an = learned["uav_on_orbit_fraction"], analytic["uav_on_orbit_fraction"]
        return lo is not None and lo >= 0.95 and (an is None or lo >= an)
    lc, ac = learned["ugv_convergence_step"], analytic["ugv_convergence_step"]
    ld, ad = learned["ugv_min_distance"], analytic["ugv_min_distance"]
    converges = lc is not None and (ac is None or lc <= ac)
    return converges and ld is not None and (ad is None or ld >= ad)


def _fmt(v: Any) -> str:
    return "-" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))


def markdown(rows: list[dict[str, Any]]) -> str:
    """The table: one row per (group, scenario, size), learned / analytic."""
    cols = {
        "uav": (("uav_on_orbit_fraction", "on-orbit"), ("uav_radius_error_mean", "radius err [m]"),
                ("uav_min_separation", "min sep [m]")),
        "ugv": (("ugv_convergence_step", "convergence step"),
                ("ugv_min_distance", "min dist [m]"),
                ("ugv_velocity_spread_final", "final spread [m/s]")),
    }  # fmt: skip
    out = []
    for group in ("uav", "ugv"):
        mine = [r for r in rows if r["group"] == group]
        if not mine:
            continue
        head = ["scenario", "N", "M", *[f"{t} (learned / analytic)" for _, t in cols[group]],
                "meets target"]  # fmt: skip
        out += [f"### {group.upper()}", "", "| " + " | ".join(head) + " |",
                "|" + "---|" * len(head)]  # fmt: skip
        for r in mine:
            cells = []
            for key, _ in cols[group]:
                a, b = r["learned"][key], r["analytic"][key]
                cells.append(f"{_fmt(a)} / {_fmt(b)}")
            out.append(f"| {r['scenario']} | {r['n_ugv']} | {r['n_uav']} | "
                       + " | ".join(cells) + f" | {'yes' if r['meets'] else 'no'} |")  # fmt: skip
        out.append("")
    return "\n".join(out)


#: the panels of the figure per group: (metric, axis label)
PANELS = {
    "uav": (("uav_on_orbit_fraction", "on-orbit fraction"),
            ("uav_radius_error_mean", "mean radius error [m]"),
            ("uav_min_separation", "min separation [m]")),
    "ugv": (("ugv_convergence_step", "convergence step"), ("ugv_min_distance", "min distance [m]")),
}  # fmt: skip


def figure(rows: list[dict[str, Any]], path: Path) -> Path:
    """The figure over team size (M for the UAV rows, N for the UGV rows) of the table's
    ``rows``: one panel per metric of :data:`PANELS`, one colour per scenario, the learned
    policy solid with dots and the analytic controllers dashed; the on-orbit panel draws
    the 0.95 target. Written as a PNG at ``path`` (matplotlib without pyplot)."""
    from matplotlib.figure import Figure

    groups = [g for g in ("uav", "ugv") if any(r["group"] == g for r in rows)]
    ncols = max(len(PANELS[g]) for g in groups)
    fig = Figure(figsize=(4.2 * ncols, 3.4 * len(groups)), layout="constrained")
    axes = fig.subplots(len(groups), ncols, squeeze=False)
    for i, g in enumerate(groups):
        mine = [r for r in rows if r["group"] == g]
        size = "n_uav" if g == "uav" else "n_ugv"
        scenarios = list(dict.fromkeys(r["scenario"] for r in mine))
        for j, (key, label) in enumerate(PANELS[g]):
            ax = axes[i, j]
            for c, scenario in enumerate(scenarios):
                cells = sorted((r for r in mine if r["scenario"] == scenario),
                               key=lambda r: r[size])  # fmt: skip
                x = [r[size] for r in cells]
                for who, style in (("learned", "-o"), ("analytic", "--")):
                    y = [np.nan if r[who][key] is None else r[who][key] for r in cells]
                    ax.plot(x, y, style, color=f"C{c}", markersize=4,
                            label=f"{scenario} ({who})")  # fmt: skip
            if key == "uav_on_orbit_fraction":
                ax.axhline(0.95, color="k", linewidth=0.8, linestyle=":")
            ax.set_xlabel("M (UAVs)" if g == "uav" else "N (UGVs)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        for j in range(len(PANELS[g]), ncols):
            axes[i, j].set_axis_off()
        axes[i, 0].legend(fontsize=6, ncols=2)
    fig.suptitle("any-size policies against the analytic controllers (dashed)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def _write(out: Path, result: dict[str, Any]) -> None:
    """The table (JSON, markdown) and the figure of ``result`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "any_size.json").write_text(json.dumps(result, indent=2, allow_nan=False) + "\n")
    (out / "any_size.md").write_text(markdown(result["rows"]))
    figure(result["rows"], out / "any_size.png")
    print(f"wrote {out / 'any_size.json'}, {out / 'any_size.md'} and {out / 'any_size.png'}")


def _read_table(path: str) -> dict[str, Any]:
    """An earlier ``any_size.json``: ValueError naming the file when it is not one."""
    file = Path(path)
    try:
        result = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"--from {path}: not a readable JSON file ({exc})") from None
    rows = result.get("rows") if isinstance(result, dict) else None
    need = {"group", "scenario", "n_ugv", "n_uav", "learned", "analytic", "meets"}
    if (
        not isinstance(rows, list)
        or not rows
        or any(not isinstance(r, dict) or not need <= set(r) for r in rows)
        or any(r["group"] not in PANELS for r in rows)
        or any(not isinstance(r[w], dict) for r in rows for w in ("learned", "analytic"))
    ):
        raise ValueError(f"--from {path}: not an any_size.json table (a non-empty 'rows' list "
                         f"of cells with {sorted(need)})")  # fmt: skip
    for r in rows:
        for key, _ in PANELS[r["group"]]:
            for who in ("learned", "analytic"):
                v = r[who].get(key)
                if v is not None and (
                    isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                ):
                    raise ValueError(f"--from {path}: {who} {key} of {r['scenario']} "
                                     f"M={r['n_uav']} N={r['n_ugv']} is {v!r}, not a finite "
                                     "number or null")  # fmt: skip
    return result


def _out_folder(path: str) -> Path:
    """``--out``: a folder, or a path where none exists yet (ValueError otherwise)."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    prog = "python -m training.eval_any_size"
    p = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("--uav", help="a UAV set policy (folder or shipped name)")
    p.add_argument("--ugv", help="a UGV set policy (folder or shipped name)")
    p.add_argument("--out", required=True, help="folder of any_size.json and any_size.md")
    p.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS))
    p.add_argument("--uav-sizes", default=",".join(map(str, UAV_SIZES)))
    p.add_argument("--ugv-sizes", default=",".join(map(str, UGV_SIZES)))
    p.add_argument("--ugv-graph", default="ring", choices=("complete", "ring", "knearest"))
    p.add_argument("--seeds", default="1000-1003", help="A-B (inclusive) or a,b,c")
    p.add_argument("--steps", type=int, default=None, help="episode steps (default: 3000)")
    p.add_argument("--from", dest="table", help="an earlier any_size.json: write its table and "
                   "figure into --out, run nothing")  # fmt: skip
    args = p.parse_args(argv)
    if args.table is not None:
        try:
            result = _read_table(args.table)
            out = _out_folder(args.out)
        except ValueError as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2
        _write(out, result)
        return 0
    try:
        from recon_env.eval.benchmark.scenarios import SCENARIOS
        from recon_env.policies.policy_file import SetPolicy, load_policy
        from training.evaluate import parse_seed_list

        seeds = parse_seed_list(args.seeds)
        scenarios = [s.strip() for s in args.scenarios.split(",")]
        unknown = [s for s in scenarios if s not in SCENARIOS]
        if unknown:
            raise ValueError(f"--scenarios: unknown {unknown[0]!r}; known: {sorted(SCENARIOS)}")
        if args.steps is not None and not 1 <= args.steps <= 100_000:
            raise ValueError(f"--steps {args.steps}: in 1..100000")
        sizes = {"uav": _sizes(args.uav_sizes, "uav"), "ugv": _sizes(args.ugv_sizes, "ugv")}
        policies = {}
        for g in ("uav", "ugv"):
            spec = getattr(args, g)
            if spec is None:
                continue
            pol = load_policy(spec, normalize_actions=True)
            if not isinstance(pol, SetPolicy) or pol.group != g:
                raise ValueError(f"--{g} {spec}: not a {g} set policy (observation 'set')")
            policies[g] = pol
        if not policies:
            raise ValueError("give --uav and/or --ugv")
        out = _out_folder(args.out)
    except ValueError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    rows = []
    t0 = time.perf_counter()
    for g, pol in policies.items():
        for scenario in scenarios:
            for size in sizes[g]:
                cfg = team_config(g, size, scenario, args.ugv_graph, args.steps)
                cell = evaluate_cell(pol, g, cfg, seeds)
                rows.append({"group": g, "scenario": scenario, "n_ugv": cfg.n_ugv,
                             "n_uav": cfg.n_uav, "graph": cfg.graph, **cell})  # fmt: skip
                print(f"{g} {scenario} N={cfg.n_ugv} M={cfg.n_uav}: meets={cell['meets']}",
                      flush=True)  # fmt: skip
    result = {
        "policies": {g: str(getattr(args, g)) for g in policies},
        "seeds": seeds,
        "steps": args.steps,
        "wall_time_s": round(time.perf_counter() - t0, 1),
        "all_meet": all(r["meets"] for r in rows),
        "rows": rows,
    }
    _write(out, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
