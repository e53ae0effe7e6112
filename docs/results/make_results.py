"""Tables and figures of the results page, generated from a benchmark run's results.json.

    python docs/results/make_results.py RESULTS.json [...]

prints Markdown (one table per scenario: metrics as rows, policies as columns, mean ± 95 %
confidence half-width over the seeds, as the run computed them) and writes one bar chart per
run (``bars_<group>.png``) into the working directory. It reads nothing but the files it is
given, so the page shows exactly what the run measured.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

ARROWS = {"higher": "↑", "lower": "↓", None: "·"}
HEADLINE = {
    "uav": ("uav_radius_error_mean", "uav_on_orbit_fraction", "uav_min_separation"),
    "ugv": ("ugv_convergence_step", "ugv_velocity_spread_final", "uav_centroid_error_median"),
}


def group_metrics(run: dict) -> list[str]:
    """The metrics of the run's group, in the run's order (what its own tables show)."""
    g = run["group"]
    keep = []
    for name in run["metrics"]:
        extra = g == "ugv" and name == "uav_centroid_error_median"
        if name.startswith(f"{g}_") or name in (f"return_{g}", "wall_time_s") or extra:
            keep.append(name)
    return keep


def fmt(x: float) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    if x == 0:
        return "0"
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    return f"{x:.3g}"


def tables(run: dict) -> str:
    policies = list(run["policies"])
    out = [
        f"Group **{run['group']}**, {len(run['seeds'])} seeds "
        f"({run['seeds'][0]}-{run['seeds'][-1]}), reward `{run['reward']}`; mean ± 95 % "
        "confidence half-width (Student t) over the seeds; best mean in **bold**; ↑ higher is "
        "better, ↓ lower is better, · descriptive.",
        "",
        f"Command: `{run['command']}`",
        "",
    ]
    for scen, info in run["scenarios"].items():
        out += [f"**{scen}**: {info['description']}", ""]
        out.append("| metric | | " + " | ".join(policies) + " |")
        out.append("|---|---|" + "---|" * len(policies))
        for name in group_metrics(run):
            spec = run["metrics"][name]
            stats = {p: run["summary"][scen][p][name] for p in policies}
            means = {p: s["mean"] for p, s in stats.items() if math.isfinite(s["mean"])}
            best = set()
            if spec["direction"] and len(means) > 1:
                pick = max if spec["direction"] == "higher" else min
                target = pick(means.values())
                best = {p for p, v in means.items() if v == target}
            cells = []
            for p in policies:
                s = stats[p]
                text = fmt(s["mean"])
                if name != "wall_time_s" and s.get("n", 0) > 1:
                    text += " ± " + fmt(s["ci95_half_width"])
                cells.append(f"**{text}**" if p in best else text)
            unit = f" [{spec['unit']}]" if spec["unit"] else ""
            label = spec["label"] + unit
            out.append(f"| {label} | {ARROWS[spec['direction']]} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def headline(run: dict, policies: tuple[str, ...] = ("analytic", "pretrained")) -> str:
    """The README's results table: the headline metrics of the group for two policies, one row
    per scenario (tests/test_docs.py checks that the README shows exactly this)."""
    names = [n for n in HEADLINE[run["group"]] if n in run["metrics"]]
    head, rule = ["scenario"], ["---"]
    for name in names:
        spec = run["metrics"][name]
        unit = f" [{spec['unit']}]" if spec["unit"] else ""
        for p in policies:
            head.append(f"{spec['label']}{unit} {ARROWS[spec['direction']]}: {p}")
            rule.append("---")
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(rule) + "|"]
    for scen in run["scenarios"]:
        cells = [scen]
        for name in names:
            for p in policies:
                st = run["summary"][scen][p][name]
                cells.append(f"{fmt(st['mean'])} ± {fmt(st['ci95_half_width'])}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def bars(run: dict, path: Path) -> None:
    """Headline metrics of the group: one panel each, scenarios on x, one bar per policy."""
    from matplotlib.figure import Figure

    names = [n for n in HEADLINE[run["group"]] if n in run["metrics"]]
    scenarios, policies = list(run["scenarios"]), list(run["policies"])
    fig = Figure(figsize=(4.2 * len(names), 3.4), dpi=100, layout="constrained")
    axes = fig.subplots(1, len(names), squeeze=False)[0]
    width = 0.8 / len(policies)
    for ax, name in zip(axes, names, strict=True):
        spec = run["metrics"][name]
        for i, p in enumerate(policies):
            stats = [run["summary"][s][p][name] for s in scenarios]
            xs = [j + (i - (len(policies) - 1) / 2) * width for j in range(len(scenarios))]
            ax.bar(
                xs,
                [s["mean"] for s in stats],
                width,
                yerr=[s["ci95_half_width"] for s in stats],
                label=p,
                capsize=2,
            )
        ax.set_xticks(range(len(scenarios)), scenarios, rotation=20)
        unit = f" [{spec['unit']}]" if spec["unit"] else ""
        ax.set_title(f"{spec['label']}{unit} {ARROWS[spec['direction']]}", fontsize=9)
        if name == "uav_radius_error_mean":
            ax.set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.savefig(path)


def find(path: Path) -> Path:
    """A path as given, else beside this script (the committed runs)."""
    here = Path(__file__).resolve().parent / path
    return path if path.exists() or not here.exists() else here


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("results", nargs="*", type=Path, help="results.json of benchmark runs")
    p.add_argument("--headline", action="store_true", help="only the README's headline table")
    args = p.parse_args(argv)
    for path in args.results:
        run = json.loads(find(path).read_text())
        if args.headline:
            print(headline(run))
            continue
        print(tables(run))
        bars(run, Path(f"bars_{run['group']}.png"))


if __name__ == "__main__":
    main()
