"""Benchmark results: the :class:`BenchmarkResult`, its Markdown tables, CSV and JSON files,
and the box-plot and time-series figures."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.eval.benchmark.metric_specs import EPISODE_COLUMNS, METRICS, table_metrics
from recon_env.eval.benchmark.scenarios import SCENARIOS
from recon_env.eval.benchmark.stats import Stat
from recon_env.eval.metrics import json_safe
from recon_env.sim.config import ReconConfig


@dataclass
class BenchmarkResult:
    """Everything a benchmark produced.

    episodes: one dict per (scenario, policy, seed) with :data:`EPISODE_COLUMNS`.
    summary: ``summary[scenario][policy][metric]`` -> :class:`Stat`.
    timeseries: ``timeseries[scenario][policy]`` -> ``{"uav_radius_error": (K,) mean over UAVs
        of |radius error| [m], "ugv_velocity_spread": (K+1,) [m/s]}`` for ``seeds[0]``.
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
    files: list[Path] = field(default_factory=list)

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
        return "\n".join(lines)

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
                        "config": dataclasses.asdict(self.configs[s]),
                    }
                    for s in self.scenarios
                },
                "seeds": self.seeds,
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
                "episodes": self.episodes,
            }
        )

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
        text = json.dumps(self.to_json(), indent=2, allow_nan=False)
        (out / "results.json").write_text(text + "\n", encoding="utf-8")
        files.append(out / "results.json")
        if plots:
            files += save_plots(self, out)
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
