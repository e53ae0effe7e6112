"""Benchmark results: the :class:`BenchmarkResult`, its Markdown tables, CSV and JSON files,
the box-plot, time-series and performance-profile figures, and the marl-eval JSON
(:func:`marl_eval_data`, the layout of Gorsane et al. 2022 that marl-eval and BenchMARL read).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.eval.benchmark.metric_specs import EPISODE_COLUMNS, METRICS, table_metrics
from recon_env.eval.benchmark.scenarios import SCENARIOS
from recon_env.eval.benchmark.stats import SeedStat, Stat
from recon_env.eval.metrics import json_safe
from recon_env.sim.config import ReconConfig


@dataclass
class BenchmarkResult:
    """Everything a benchmark produced.

    episodes: one dict per (scenario, policy, seed) with :data:`EPISODE_COLUMNS`.
    summary: ``summary[scenario][policy][metric]`` -> :class:`Stat`.
    timeseries: ``timeseries[scenario][policy]`` -> ``{"uav_radius_error": (K,) mean over UAVs
        of |radius error| [m], "ugv_velocity_spread": (K+1,) [m/s]}`` for ``seeds[0]`` (of a
        set's first run).
    policy_runs: ``policy_runs[policy]`` -> one dict per run of the policy's set (its spec,
        label, training seed and frames); one entry for a single policy.
    baseline: the policy the probability of improvement is over (None: none).
    seed_stats: ``seed_stats[scenario][policy][metric]`` -> :class:`SeedStat` (rliable's IQM
        and probability of improvement with their intervals; None where a metric is missing),
        or None when the statistics across training seeds were not asked for.
    reps: the bootstrap replications of ``seed_stats``.
    files: paths written by :meth:`write`.
    """

    group: str
    policies: list[str]
    policy_specs: list[str]
    scenarios: list[str]
    seeds: list[int]
    configs: dict[str, ReconConfig]
    reward: str
    episodes: list[dict[str, Any]]
    summary: dict[str, dict[str, dict[str, Stat]]]
    timeseries: dict[str, dict[str, dict[str, np.ndarray]]]
    command: str | None = None
    policy_runs: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    baseline: str | None = None
    seed_stats: dict[str, dict[str, dict[str, SeedStat | None]]] | None = None
    reps: int | None = None
    files: list[Path] = field(default_factory=list)

    def runs(self, policy: str) -> int:
        """K: the runs (training seeds) of ``policy``'s set."""
        return len(self.policy_runs.get(policy) or [None])

    @property
    def metrics(self) -> list[str]:
        return table_metrics(self.group)

    def best(self, scenario: str, metric: str) -> set[str]:
        """Policies with the best mean of ``metric`` on ``scenario`` (ties all count)."""
        direction = METRICS[metric].direction
        if direction is None:
            return set()
        means = {
            p: self.summary[scenario][p][metric].mean
            for p in self.policies
            if math.isfinite(self.summary[scenario][p][metric].mean)
        }
        if len(means) < 2:
            return set()
        target = max(means.values()) if direction == "higher" else min(means.values())
        tol = 1e-12 * max(1.0, abs(target))
        return {p for p, v in means.items() if abs(v - target) <= tol}

    def markdown(self) -> str:
        """The results as Markdown: one table per scenario, rows metrics, columns policies."""
        lines = [
            f"Benchmark of the **{self.group}** group: mean ± 95 % confidence half-width "
            f"(Student t) over {len(self.seeds)} seeds ({_seed_text(self.seeds)}), "
            f"{self._steps_text()} steps per episode, reward {self.reward!r}. "
            "Best mean in **bold**; ↑ higher is better, ↓ lower is better, · descriptive.",
            "",
        ]
        if self.command:
            lines[0:0] = [f"Command: `{self.command}`", ""]
        for scen in self.scenarios:
            lines.append(f"### {scen}: {SCENARIOS[scen].description}")
            lines.append("")
            lines.append("| metric | | " + " | ".join(self.policies) + " |")
            lines.append("|---|---|" + "---|" * len(self.policies))
            for metric in self.metrics:
                spec = METRICS[metric]
                arrow = {"higher": "↑", "lower": "↓", None: "·"}[spec.direction]
                label = spec.label + (f" [{spec.unit}]" if spec.unit else "")
                best = self.best(scen, metric)
                cells = []
                for p in self.policies:
                    cell = _cell(
                        self.summary[scen][p][metric], spec.fmt, len(self.seeds), spec.interval
                    )
                    cells.append(f"**{cell}**" if p in best else cell)
                lines.append(f"| {label} | {arrow} | " + " | ".join(cells) + " |")
            lines.append("")
            if self.seed_stats is not None:
                lines += self._seed_table(scen)
        return "\n".join(lines)

    def _seed_table(self, scen: str) -> list[str]:
        """The statistics across training seeds of one scenario (rliable)."""
        ks = ", ".join(f"{p}: K={self.runs(p)}" for p in self.policies)
        base = self.baseline or "none"
        lines = [
            f"Across training seeds ({ks}; rliable, {self.reps} stratified-bootstrap "
            f"replications): IQM [95 % interval]; P(better than {base}) [95 % interval] and "
            "the verdict: **won** where the interval's lower end is above 0.5, **lost** where "
            "its upper end is below 0.5, else no difference.",
        ]
        single = [p for p in self.policies if self.runs(p) == 1 and p != self.baseline]
        if single:
            lines[-1] += (
                f" K=1 ({', '.join(single)}): the interval is over the environment seeds "
                "only, not across training seeds."
            )
        lines += [
            "",
            "| metric | | " + " | ".join(self.policies) + " |",
            "|---|---|" + "---|" * len(self.policies),
        ]
        for metric in self.metrics:
            spec = METRICS[metric]
            if not spec.interval:
                continue
            arrow = {"higher": "↑", "lower": "↓", None: "·"}[spec.direction]
            label = spec.label + (f" [{spec.unit}]" if spec.unit else "")
            cells = [
                seed_cell(self.seed_stats[scen][p].get(metric), spec.fmt) for p in self.policies
            ]
            lines.append(f"| {label} | {arrow} | " + " | ".join(cells) + " |")
        lines.append("")
        return lines

    def _steps_text(self) -> str:
        steps = sorted({c.episode_steps for c in self.configs.values()})
        return "/".join(str(s) for s in steps)

    # ---------------------------------------------------------------- files
    def to_json(self) -> dict[str, Any]:
        return json_safe(
            {
                "command": self.command,
                "group": self.group,
                "policies": dict(zip(self.policies, self.policy_specs, strict=True)),
                "scenarios": {
                    s: {
                        "description": SCENARIOS[s].description,
                        "held_out": SCENARIOS[s].held_out,  # never used in training/selection
                        "config": dataclasses.asdict(self.configs[s]),
                    }
                    for s in self.scenarios
                },
                "seeds": self.seeds,
                "runs": {p: self.policy_runs.get(p, []) for p in self.policies},
                "baseline": self.baseline,
                "reward": self.reward,
                "metrics": {
                    k: {"label": v.label, "direction": v.direction, "unit": v.unit}
                    for k, v in METRICS.items()
                },
                "summary": {
                    s: {
                        p: {
                            m: {
                                "mean": st.mean,
                                "std": st.std,
                                "ci95_half_width": st.half_width,
                                "ci95_low": st.low,
                                "ci95_high": st.high,
                                "n": st.n,
                            }
                            for m, st in self.summary[s][p].items()
                        }
                        for p in self.policies
                    }
                    for s in self.scenarios
                },
                "seed_stats": None
                if self.seed_stats is None
                else {
                    "reps": self.reps,
                    "confidence": 0.95,
                    "method": "rliable: aggregate_iqm and probability_of_improvement, "
                    "stratified bootstrap (percentile)",
                    "verdict_rule": "won: poi_low > 0.5; lost: poi_high < 0.5; else no difference",
                    "scenarios": {
                        s: {
                            p: {
                                m: (None if st is None else st.to_json())
                                for m, st in self.seed_stats[s][p].items()
                            }
                            for p in self.policies
                        }
                        for s in self.scenarios
                    },
                },
                "episodes": self.episodes,
            }
        )

    def marl_eval(self) -> tuple[dict[str, Any], list[str]]:
        """The benchmark in the marl-eval layout (:func:`marl_eval_data`): environment
        ``recon_env_<group>``, one task per scenario, one algorithm per policy, one run per
        member of its set (``run_<k>``, k as in the episodes' ``run`` column and
        ``runs[policy][k]`` of results.json, which names its training seed: marl-eval reads
        the runs by the first algorithm's names, so they are the same for every policy),
        one step (``step_0``: the
        policy as benchmarked, ``step_count`` its training frames, 0 where unknown) and the
        ``absolute_metrics``, each metric the list of its episodes over the environment seeds.
        A policy without training (``analytic``, ``zero``, ``random``: the same episodes on
        every run) is repeated as the runs of the largest set, since marl-eval's matrices need
        equal runs per algorithm. Metrics missing in an episode of a scenario are left out of
        that scenario. Returns (data, the omitted ``scenario/metric`` names)."""
        from recon_env.eval.benchmark.policy_specs import BUILTIN_POLICIES

        env = f"recon_env_{self.group}"
        largest = max(self.runs(p) for p in self.policies)
        names = [m for m in self.metrics if METRICS[m].interval]
        parts, omitted = [], []
        for scen in self.scenarios:
            rows = [e for e in self.episodes if e["scenario"] == scen]
            keep = [m for m in names if all(_finite(r.get(m)) for r in rows)]
            omitted += [f"{scen}/{m}" for m in names if m not in keep]
            for p in self.policies:
                runs = self.policy_runs.get(p) or [{"spec": p, "training_seed": None}]
                builtin = len(runs) == 1 and runs[0].get("spec") in BUILTIN_POLICIES
                for k, info in enumerate(runs):
                    ep = sorted(
                        (r for r in rows if r["policy"] == p and r["run"] == k),
                        key=lambda r: r["seed"],
                    )
                    lists = {m: [float(r[m]) for r in ep] for m in keep}
                    frames = info.get("training_frames") or 0
                    copies = [f"run_{j}" for j in range(largest)] if builtin else [f"run_{k}"]
                    for run in copies:
                        parts.append(
                            marl_eval_data(env, scen, p, run, [(frames, lists)], absolute=lists)
                        )
        return merge_marl_eval(parts), omitted

    def write(self, out: str | Path, *, plots: bool = True) -> list[Path]:
        """Write results.md, results.csv, results.json and (``plots``) the PNG figures."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        files = []
        md = out / "results.md"
        md.write_text("# Benchmark results\n\n" + self.markdown() + "\n", encoding="utf-8")
        files.append(md)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(EPISODE_COLUMNS), lineterminator="\n")
        writer.writeheader()
        for row in self.episodes:
            writer.writerow({k: "" if row.get(k) is None else row.get(k) for k in EPISODE_COLUMNS})
        (out / "results.csv").write_text(buf.getvalue(), encoding="utf-8")
        files.append(out / "results.csv")
        data = self.to_json()
        if self.seed_stats is not None:
            me, omitted = self.marl_eval()
            data["marl_eval"] = {"file": MARL_EVAL_FILE, "omitted_metrics": omitted}
            files.append(write_marl_eval(me, out / MARL_EVAL_FILE))
            files += write_marl_eval_runs(me, out / "marl_eval")
        text = json.dumps(data, indent=2, allow_nan=False)
        (out / "results.json").write_text(text + "\n", encoding="utf-8")
        files.append(out / "results.json")
        if plots:
            files += save_plots(self, out)
            if self.seed_stats is not None:
                files += save_profiles(self, out)
        self.files = files
        return files


def _seed_text(seeds: Sequence[int]) -> str:
    if list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))) and len(seeds) > 2:
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return "seeds " + ", ".join(str(s) for s in seeds)


def _cell(st: Stat, fmt: str, n_total: int, interval: bool = True) -> str:
    if st.n == 0:
        return "n/a"
    text = f"{st.mean:{fmt}}"
    if interval and math.isfinite(st.half_width):
        text += f" ± {st.half_width:{fmt}}"
    if st.n < n_total:
        text += f" (n={st.n})"
    return text


def save_plots(result: BenchmarkResult, out: str | Path) -> list[Path]:
    """Per scenario: box plots of the table metrics across policies (``box_<scenario>.png``)
    and the time series of seeds[0] (``timeseries_<scenario>.png``)."""
    from matplotlib.figure import Figure

    out = Path(out)
    files = []
    names = result.metrics
    ncols = 3
    nrows = math.ceil(len(names) / ncols)
    for scen in result.scenarios:
        fig = Figure(figsize=(4.2 * ncols, 3.0 * nrows + 0.6), dpi=100, layout="constrained")
        axes = fig.subplots(nrows, ncols, squeeze=False)
        for ax, metric in zip(axes.ravel(), names, strict=False):
            spec = METRICS[metric]
            data = []
            for p in result.policies:
                vals = [
                    r[metric]
                    for r in result.episodes
                    if r["scenario"] == scen and r["policy"] == p and r[metric] is not None
                ]
                vals = np.asarray(vals, dtype=np.float64)
                data.append(vals[np.isfinite(vals)])
            ax.boxplot(data, tick_labels=result.policies)
            arrow = {"higher": " (higher better)", "lower": " (lower better)", None: ""}
            unit = f" [{spec.unit}]" if spec.unit else ""
            ax.set_title(spec.label + unit + arrow[spec.direction], fontsize=8)
            ax.tick_params(labelsize=7)
            finite = np.concatenate([d for d in data if d.size] or [np.zeros(0)])
            if finite.size and finite.min() > 0 and finite.max() / finite.min() > 1e3:
                ax.set_yscale("log")
        for ax in axes.ravel()[len(names) :]:
            ax.set_visible(False)
        fig.suptitle(f"{scen}: {result.group} policies, {len(result.seeds)} seeds", fontsize=10)
        path = out / f"box_{scen}.png"
        fig.savefig(path)
        files.append(path)

        fig = Figure(figsize=(10, 4.2), dpi=100, layout="constrained")
        ax1, ax2 = fig.subplots(1, 2)
        styles = ("-", "--", ":", "-.")  # overlapping curves (a group on autopilot) stay visible
        for i, p in enumerate(result.policies):
            ts = result.timeseries[scen][p]
            style = {"label": p, "linestyle": styles[i % len(styles)], "linewidth": 1.6}
            ax1.plot(np.arange(ts["uav_radius_error"].size), ts["uav_radius_error"], **style)
            ax2.plot(np.arange(ts["ugv_velocity_spread"].size), ts["ugv_velocity_spread"], **style)
        ax1.set(
            xlabel="step k",
            ylabel="mean |radius error| [m]",
            yscale="log",
            title="UAV radius error (mean over UAVs)",
        )
        ax2.set(
            xlabel="step k",
            ylabel="velocity spread [m/s]",
            yscale="log",
            title="UGV velocity spread max_i ||u_i - mean u||",
        )
        for ax in (ax1, ax2):
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
        fig.suptitle(f"{scen}: seed {result.seeds[0]}", fontsize=10)
        path = out / f"timeseries_{scen}.png"
        fig.savefig(path)
        files.append(path)
    return files


def seed_cell(st: SeedStat | None, fmt: str) -> str:
    """``IQM [lo, hi]`` and, against the baseline, ``P=p [lo, hi] verdict`` (won/lost bold)."""
    if st is None:
        return "n/a"
    text = f"{st.iqm:{fmt}} [{st.iqm_low:{fmt}}, {st.iqm_high:{fmt}}]"
    if st.poi is not None:
        call = f"**{st.verdict}**" if st.verdict in ("won", "lost") else st.verdict
        text += f"; P={st.poi:.2f} [{st.poi_low:.2f}, {st.poi_high:.2f}] {call}"
    return text


# ---------------------------------------------------------------- marl-eval
#: The benchmark's marl-eval file (all tasks, algorithms and runs), beside results.json.
MARL_EVAL_FILE = "marl_eval.json"
_MARL_STEP = re.compile(r"step_\d+")


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def marl_eval_data(
    environment: str,
    task: str,
    algorithm: str,
    run: str,
    steps: Sequence[tuple[int, Mapping[str, Sequence[float]]]],
    absolute: Mapping[str, Sequence[float]] | None = None,
) -> dict[str, Any]:
    """One run in marl-eval's layout (Gorsane et al. 2022; what BenchMARL's JsonWriter
    writes): ``{environment: {task: {algorithm: {run: {"step_<i>": {"step_count": frames,
    metric: [values per evaluation episode]}, ..., "absolute_metrics": {metric: [...]}}}}}}``.

    steps: (frames, {metric: values}) per evaluation, in order; absolute: the metrics of the
    final policy (default: the last step's). Names must be non-empty strings, the algorithm
    without commas (marl-eval's probability-of-improvement plots split on them); marl-eval
    lower-cases every key, so metric names must differ in more than case; every value must
    be a finite number, every list non-empty and of one length within a step; frames an int
    >= 0 that does not decrease. ValueError naming the field otherwise."""
    for what, name in (("environment", environment), ("task", task), ("algorithm", algorithm),
                       ("run", run)):  # fmt: skip
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"marl-eval {what} {name!r}: a non-empty name")
    if "," in algorithm:
        raise ValueError(f"marl-eval algorithm {algorithm!r}: no commas (marl-eval splits on them)")
    if not steps:
        raise ValueError(f"marl-eval run {run!r}: no evaluation steps")
    run_data: dict[str, Any] = {}
    last = -1

    def checked(where: str, metrics: Mapping[str, Sequence[float]]) -> dict[str, list[float]]:
        if not isinstance(metrics, Mapping) or not metrics:
            raise ValueError(f"marl-eval {where}: no metrics")
        lower = [str(k).lower() for k in metrics]
        if len(set(lower)) != len(lower):
            raise ValueError(f"marl-eval {where}: metric names equal up to case: {list(metrics)}")
        out, length = {}, None
        for k, vals in metrics.items():
            if not isinstance(k, str) or not k.strip() or k.lower() == "step_count":
                raise ValueError(f"marl-eval {where}: bad metric name {k!r}")
            if isinstance(vals, str | bytes) or not isinstance(vals, Sequence) or not vals:
                raise ValueError(f"marl-eval {where}: {k} must be a non-empty list of numbers")
            if not all(_finite(v) for v in vals):
                raise ValueError(f"marl-eval {where}: {k} holds a non-finite or non-number value")
            if length is not None and len(vals) != length:
                raise ValueError(f"marl-eval {where}: {k} has {len(vals)} values, not {length}")
            length = len(vals)
            out[k] = [float(v) for v in vals]
        return out

    for i, (frames, metrics) in enumerate(steps):
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < max(last, 0):
            raise ValueError(
                f"marl-eval run {run!r} step {i}: step_count {frames!r} must be an int >= "
                f"{max(last, 0)}"
            )
        last = frames
        run_data[f"step_{i}"] = {"step_count": frames, **checked(f"{run} step_{i}", metrics)}
    final = absolute if absolute is not None else steps[-1][1]
    run_data["absolute_metrics"] = checked(f"{run} absolute_metrics", final)
    return {environment: {task: {algorithm: {run: run_data}}}}


def merge_marl_eval(parts: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Runs of :func:`marl_eval_data` merged into one marl-eval dictionary (what marl-eval's
    ``concatenate_json_files`` makes of a folder of them); ValueError on a run given twice or
    two keys equal up to case (marl-eval lower-cases them)."""
    out: dict[str, Any] = {}
    for part in parts:
        for env, tasks in part.items():
            for task, algos in tasks.items():
                for algo, runs in algos.items():
                    for run, data in runs.items():
                        node = out
                        for key in (env, task, algo):
                            clash = [k for k in node if k.lower() == key.lower() and k != key]
                            if clash:
                                raise ValueError(f"marl-eval keys {clash[0]!r} and {key!r}")
                            node = node.setdefault(key, {})
                        if any(k.lower() == run.lower() for k in node):
                            raise ValueError(f"marl-eval run {env}/{task}/{algo}/{run} twice")
                        node[run] = data
    return out


def write_marl_eval(data: Mapping[str, Any], path: str | Path) -> Path:
    """Write a marl-eval dictionary as JSON (no NaN: every value was checked finite)."""
    path = Path(path)
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def _file_part(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", text).strip(".") or "_"


def write_marl_eval_runs(data: Mapping[str, Any], folder: str | Path) -> list[Path]:
    """One marl-eval file per task, algorithm and run (as BenchMARL writes them) in
    ``folder``: ``<index>_<task>_<algorithm>_<run>.json`` (characters other than letters,
    digits, ``_``, ``.`` and ``-`` replaced by ``_``; the index keeps the names distinct)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files, i = [], 0
    for env, tasks in data.items():
        for task, algos in tasks.items():
            for algo, runs in algos.items():
                for run, run_data in runs.items():
                    name = f"{i:04d}_{_file_part(task)}_{_file_part(algo)}_{_file_part(run)}.json"
                    files.append(
                        write_marl_eval({env: {task: {algo: {run: run_data}}}}, folder / name)
                    )
                    i += 1
    return files


def save_profiles(result: BenchmarkResult, out: str | Path, taus: int = 41) -> list[Path]:
    """Per scenario, ``profile_<scenario>.png``: the score-distribution performance profile
    (:func:`recon_env.eval.benchmark.stats.performance_profiles`, rliable) of each directional
    metric, one curve per policy over its episodes (runs x environment seeds), with the 95 %
    band over the training and the environment seeds (the environment seeds only for K = 1)."""
    from matplotlib.figure import Figure

    from recon_env.eval.benchmark.stats import performance_profiles

    out = Path(out)
    files = []
    names = [m for m in result.metrics if METRICS[m].direction and METRICS[m].interval]
    ncols = 3
    nrows = max(1, math.ceil(len(names) / ncols))
    styles = ("-", "--", ":", "-.")
    for scen in result.scenarios:
        fig = Figure(figsize=(4.2 * ncols, 3.0 * nrows + 0.6), dpi=100, layout="constrained")
        axes = fig.subplots(nrows, ncols, squeeze=False)
        for ax, metric in zip(axes.ravel(), names, strict=False):
            spec = METRICS[metric]
            mats = {}
            for p in result.policies:
                k = result.runs(p)
                vals = [
                    [r[metric] for r in result.episodes
                     if r["scenario"] == scen and r["policy"] == p and r["run"] == run]
                    for run in range(k)
                ]  # fmt: skip
                x = np.asarray(
                    [[np.nan if v is None else v for v in row] for row in vals], dtype=np.float64
                )
                if x.size and np.isfinite(x).all():
                    mats[p] = x
            if not mats:
                ax.set_visible(False)
                continue
            pooled = np.concatenate([x.ravel() for x in mats.values()])
            grid = np.linspace(pooled.min(), pooled.max(), taus)
            profiles, cis = performance_profiles(
                mats, grid, spec.direction, reps=result.reps or 200
            )
            for i, (p, prof) in enumerate(profiles.items()):
                line = ax.plot(grid, prof, linestyle=styles[i % len(styles)], label=p)[0]
                ax.fill_between(grid, cis[p][0], cis[p][1], alpha=0.2, color=line.get_color())
            rel = "<" if spec.direction == "lower" else ">"
            unit = f" [{spec.unit}]" if spec.unit else ""
            ax.set(
                xlabel=f"tau{unit}", ylabel=f"fraction of episodes {rel} tau", ylim=(-0.02, 1.02)
            )
            ax.set_title(spec.label + unit, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
        for ax in axes.ravel()[len(names) :]:
            ax.set_visible(False)
        ks = ", ".join(f"{p} K={result.runs(p)}" for p in result.policies)
        fig.suptitle(
            f"{scen}: performance profiles ({ks})\nbands: 95 % over the training and the "
            "environment seeds (the environment seeds only for K=1)",
            fontsize=10,
        )
        path = out / f"profile_{scen}.png"
        fig.savefig(path)
        files.append(path)
    return files
