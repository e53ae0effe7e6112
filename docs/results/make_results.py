"""Tables and figures of the results page, generated from a benchmark run's results.json.

    python docs/results/make_results.py RESULTS.json [...]
    python docs/results/make_results.py --readme README.md [RESULTS.json]

prints Markdown (one table per scenario: metrics as rows, policies as columns, mean ± 95 %
confidence half-width over the seeds, as the run computed them; where the run computed the
statistics across training seeds, a second table per scenario with rliable's IQM and the
probability of improvement over the baseline, each with its 95 % interval, and the verdict)
and writes one bar chart per run (``bars_<group>.png``) into the working directory. It reads
nothing but the files it is given, so the page shows exactly what the run measured.

The verdicts: **won** only where the lower end of the probability-of-improvement interval is
above 0.5, **lost** where its upper end is below 0.5, otherwise "no difference"
(:func:`recon_env.eval.benchmark.stats.verdict`, computed by the run). ``--headline`` prints the
README's headline table, ``--readme README.md`` rewrites it in place between the markers
:data:`BEGIN` and :data:`END` (default run: ``benchmark_uav.json`` beside this script).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

#: The README's headline table lies between these two lines (written by ``--readme``).
BEGIN = "<!-- headline: python docs/results/make_results.py --readme README.md -->"
END = "<!-- headline end -->"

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
        if run.get("seed_stats"):
            out += seed_table(run, scen)
    return "\n".join(out)


def _seed_stat(d: dict | None):
    from recon_env.eval.benchmark.stats import SeedStat

    return None if d is None else SeedStat(**d)


def seed_table(run: dict, scen: str) -> list[str]:
    """The statistics across training seeds of one scenario (the run's, rliable)."""
    from recon_env.eval.benchmark.report import seed_cell

    block, policies = run["seed_stats"], list(run["policies"])
    ks = {p: len(run.get("runs", {}).get(p) or [None]) for p in policies}
    single = [p for p in policies if ks[p] == 1 and p != run.get("baseline")]
    text = (
        f"Across training seeds ({', '.join(f'{p}: K={k}' for p, k in ks.items())}; rliable, "
        f"{block['reps']} bootstrap replications): IQM [95 %]; P(better than "
        f"{run.get('baseline')}) [95 %] and the verdict (won: lower end > 0.5; lost: upper end "
        "< 0.5; else no difference)."
    )
    if single:
        text += f" K=1 ({', '.join(single)}): intervals over the environment seeds only."
    out = [text, "", "| metric | | " + " | ".join(policies) + " |"]
    out.append("|---|---|" + "---|" * len(policies))
    stats = block["scenarios"][scen]
    for name in group_metrics(run):
        if name == "wall_time_s" or name not in stats[policies[0]]:
            continue
        spec = run["metrics"][name]
        fmt_ = ".0f" if "step" in name else ".3g"
        cells = [seed_cell(_seed_stat(stats[p].get(name)), fmt_) for p in policies]
        unit = f" [{spec['unit']}]" if spec["unit"] else ""
        out.append(
            f"| {spec['label']}{unit} | {ARROWS[spec['direction']]} | " + " | ".join(cells) + " |"
        )
    out.append("")
    return out


def headline_stats(
    run: dict, policy: str | None = None, metrics: tuple[str, ...] | None = None
) -> str:
    """The README's headline table from a run with the statistics across training seeds:
    one row per scenario; per headline metric (or per one of ``metrics``) the baseline's IQM,
    the policy's IQM and its probability of improvement over the baseline with the 95 %
    interval and the verdict."""
    policies = [p for p in run["policies"] if p != run["baseline"]]
    policy = policy or policies[-1]
    base = run["baseline"]
    k = len(run.get("runs", {}).get(policy) or [None])
    names = [n for n in (metrics or HEADLINE[run["group"]]) if n in run["metrics"]]
    head, rule = ["scenario"], ["---"]
    for name in names:
        spec = run["metrics"][name]
        unit = f" [{spec['unit']}]" if spec["unit"] else ""
        head.append(f"{spec['label']}{unit} {ARROWS[spec['direction']]}: {base} / {policy}, P")
        rule.append("---")
    lines = [
        f"`{policy}` (K={k}) against `{base}`, {len(run['seeds'])} seeds: IQM of each, "
        f"P = probability of improvement [95 %] (rliable); won: lower end > 0.5, lost: upper "
        "end < 0.5"
        + (", intervals over the environment seeds (one training seed)" if k == 1 else "")
        + f". Command: `{run['command']}`",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(rule) + "|",
    ]
    stats = run["seed_stats"]["scenarios"]
    for scen in run["scenarios"]:
        cells = [scen]
        for name in names:
            b, s = stats[scen][base].get(name), stats[scen][policy].get(name)
            if b is None or s is None or s["poi"] is None:
                cells.append("n/a")
                continue
            call = f"**{s['verdict']}**" if s["verdict"] in ("won", "lost") else s["verdict"]
            cells.append(
                f"{fmt(b['iqm'])} / {fmt(s['iqm'])}, {s['poi']:.2f} "
                f"[{s['poi_low']:.2f}, {s['poi_high']:.2f}] {call}"
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


#: The metrics of the verdict tables (:func:`verdicts`): the headline ones and the closest pass.
VERDICT_METRICS = {
    "uav": (*HEADLINE["uav"], "uav_near_miss_count"),
    "ugv": ("ugv_convergence_step", "ugv_velocity_spread_final", "ugv_min_distance"),
}
#: The safety metrics whose worst episode :func:`compact` keeps: (metric, the worse end).
WORST = {"uav": ("uav_min_separation", min), "ugv": ("ugv_min_distance", min)}


def compact(run: dict) -> dict:
    """A run's results without its episodes and marl-eval data (a small file to commit, which
    :func:`tables`, :func:`headline` and :func:`verdicts` read), with ``worst``: per
    scenario and policy the worst episode of the group's safety metric (:data:`WORST`) over
    all its runs and seeds."""
    out = {k: v for k, v in run.items() if k not in ("episodes", "marl_eval")}
    groups = ("uav", "ugv") if run["group"] == "both" else (run["group"],)
    worst: dict = {}
    for e in run.get("episodes", []):
        for g in groups:
            name, pick = WORST[g]
            v = e.get(name)
            if v is None or not math.isfinite(v):
                continue
            cell = worst.setdefault(e["scenario"], {}).setdefault(e["policy"], {})
            cell[name] = v if name not in cell else pick(cell[name], v)
    out["worst"] = worst
    return out


def verdicts(run: dict) -> str:
    """Per policy of a run with the statistics across training seeds: the count of won, lost
    and "no difference" cells over its scenarios and :data:`VERDICT_METRICS`, the table of
    IQMs and probabilities of improvement (:func:`headline_stats`) and, where the run kept
    it (:func:`compact`), the worst episode of each safety metric against the baseline's."""
    base = run["baseline"]
    group = run["group"]
    metrics = VERDICT_METRICS.get(group, (*VERDICT_METRICS["uav"], *VERDICT_METRICS["ugv"]))
    stats = run["seed_stats"]["scenarios"]
    out = []
    for policy in [p for p in run["policies"] if p != base]:
        tally = {"won": 0, "lost": 0, "no difference": 0}
        for scen in run["scenarios"]:
            for name in metrics:
                s = stats[scen][policy].get(name)
                if s is not None and s.get("poi") is not None:
                    tally[s["verdict"]] = tally.get(s["verdict"], 0) + 1
        out += [
            f"**`{policy}` against `{base}`**, {len(run['scenarios'])} scenarios x "
            f"{len(metrics)} metrics: won {tally['won']}, no difference "
            f"{tally['no difference']}, lost {tally['lost']}.",
            "",
            headline_stats(run, policy, metrics),
            "",
        ]
    worst = run.get("worst")
    if worst:
        names = [n for g, (n, _) in WORST.items() if group in (g, "both")]
        policies = list(run["policies"])
        for name in names:
            spec = run["metrics"][name]
            unit = f" [{spec['unit']}]" if spec["unit"] else ""
            out += [
                f"Worst episode of {spec['label']}{unit} over every run and seed:",
                "",
                "| scenario | " + " | ".join(policies) + " |",
                "|---|" + "---|" * len(policies),
            ]
            for scen in run["scenarios"]:
                cells = [fmt(worst.get(scen, {}).get(p, {}).get(name)) for p in policies]
                out.append(f"| {scen} | " + " | ".join(cells) + " |")
            out.append("")
    return "\n".join(out)


def rewrite_readme(readme: Path, run: dict) -> None:
    """Replace the README's text between :data:`BEGIN` and :data:`END` by the headline table
    of ``run``; SystemExit naming the file where a marker is missing."""
    text = readme.read_text(encoding="utf-8")
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        sys.exit(f"{readme}: needs one {BEGIN!r} line and one {END!r} line after it")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(f"{head}{BEGIN}\n{headline(run)}\n{END}{tail}", encoding="utf-8")


def headline(run: dict, policies: tuple[str, ...] = ("analytic", "pretrained")) -> str:
    """The README's results table: with the statistics across training seeds,
    :func:`headline_stats`; for an older run, the headline metrics of the group for two
    policies, one row per scenario, mean ± 95 % half width (tests/test_docs.py checks that
    the README shows exactly this)."""
    if run.get("seed_stats") and run.get("baseline"):
        return headline_stats(run)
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
    p.add_argument("--readme", type=Path, help="rewrite this README's headline table in place")
    p.add_argument("--verdicts", action="store_true", help="only the verdict tables per policy")
    p.add_argument(
        "--compact", type=Path, metavar="OUT", help="write the run (one) without its episodes"
    )
    args = p.parse_args(argv)
    if args.compact is not None:
        if len(args.results) != 1:
            sys.exit("--compact takes one results.json")
        run = json.loads(find(args.results[0]).read_text())
        args.compact.write_text(json.dumps(compact(run), separators=(",", ":")) + "\n")
        return
    if args.readme is not None:
        path = args.results[0] if args.results else Path("benchmark_uav.json")
        rewrite_readme(args.readme, json.loads(find(path).read_text()))
        return
    for path in args.results:
        run = json.loads(find(path).read_text())
        if args.headline:
            print(headline(run))
            continue
        if args.verdicts:
            print(verdicts(run))
            continue
        print(tables(run))
        bars(run, Path(f"bars_{run['group']}.png"))


if __name__ == "__main__":
    main()
