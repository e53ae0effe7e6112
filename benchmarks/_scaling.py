"""The scaling table of benchmarks/throughput.py: N UGVs and no UAVs on the complete and on a
degree-6 circulant graph, cells above the memory estimate skipped."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from _measure import MIB, Settings, _fmt, build_batched, measure

SKIPPED_MEMORY = "skipped (memory)"

# The core's slot tables hold 56 bytes per (UGV, slot) (position, velocity, centroid: 2
# float64 each; the stamp: int64) with S + 1 slots per UGV (own entry and S neighbours). The
# traced peak of building, resetting and stepping a team was 1.5-2.9 times that (N = 50..1000,
# B = 256 and 4096); the skip estimate takes 3.
TABLE_FACTOR = 3.0


def table_bytes(batch: int, n: int, slots: int) -> float:
    """Estimated peak memory [bytes] of B environments with N UGVs and S slots each."""
    return float(batch) * n * (slots + 1) * 56 * TABLE_FACTOR


def circulant_adjacency(n: int, offsets: Sequence[int] = (1, 2, 3)) -> np.ndarray:
    """(N, N) 0/1: i ~ j iff (i - j) mod N is one of +-offsets (degree 6 for N >= 7)."""
    idx = np.arange(n)
    diff = (idx[:, None] - idx[None, :]) % n
    ring = [o % n for o in offsets] + [(-o) % n for o in offsets]
    adj = np.isin(diff, ring) & (diff != 0)
    return adj.astype(np.int64)


def scaling_config(n: int, graph: str) -> Any:
    from recon_env import ReconConfig

    half = 1.7 * math.sqrt(n / 7)  # the paper's square (-1.7, 1.7) for N = 7, same density
    extra: dict[str, Any] = {}
    if graph == "degree6":
        extra = {"graph": "matrix", "adjacency": circulant_adjacency(n)}
    return ReconConfig.paper(
        n_ugv=n,
        d=(),
        episode_steps=10**9,
        ugv_pos_range=(-half, half),
        ugv_min_separation=0.0,
        # A throughput measurement, not a closed-loop study: the complete graph of N = 50 at
        # the paper's gains is linearly unstable (docs/stability.md), which is beside the point.
        allow_unstable=True,
        **extra,
    )


def run_scaling(s: Settings, results: dict[str, Any], log: Callable[[str], None]) -> None:
    limit = s.memory_limit_gib * 2.0**30
    cells: list[dict[str, Any]] = []
    for n in s.scaling_n:
        for graph in ("complete", "degree6"):
            cfg = None
            for batch in s.scaling_batch_sizes:
                cell: dict[str, Any] = {
                    "n_ugv": n,
                    "graph": graph,
                    "degree": n - 1 if graph == "complete" else min(6, n - 1),
                    "n_envs": batch,
                    "estimated_table_bytes": table_bytes(
                        batch, n, n - 1 if graph == "complete" else min(6, n - 1)
                    ),
                }
                if cell["estimated_table_bytes"] > limit:
                    cell["status"] = SKIPPED_MEMORY
                    cells.append(cell)
                    log(f"  N={n} {graph} B={batch}: {SKIPPED_MEMORY}")
                    continue
                cfg = scaling_config(n, graph) if cfg is None else cfg
                m = measure(lambda c=cfg, b=batch: build_batched(c, b), s)
                s_env = m["s_per_call"] / batch
                cell.update(
                    status="ok",
                    env_steps_per_s=1.0 / s_env,
                    us_per_env_step=1e6 * s_env,
                    us_per_ugv_step=1e6 * s_env / n,
                    peak_mib=m["peak_bytes"] / MIB,
                    mib_per_env=m["peak_bytes"] / MIB / batch,
                    peak_vs_estimate=m["peak_bytes"] / cell["estimated_table_bytes"],
                    steps_per_repeat=m["steps_per_repeat"],
                    repeats=m["repeats"],
                )
                cells.append(cell)
                log(f"  N={n} {graph} B={batch}: {cell['us_per_ugv_step']:.4g} us per UGV-step")
    results["scaling"] = cells
    # cost per UGV-step of N (degree-6 graph) relative to N = 7, for every B measured for both
    ok = {(c["n_ugv"], c["graph"], c["n_envs"]): c for c in cells if c["status"] == "ok"}
    ratios: dict[str, dict[str, float]] = {}
    for n in s.scaling_n:
        if n == 7:
            continue
        for batch in s.scaling_batch_sizes:
            a, b = ok.get((n, "degree6", batch)), ok.get((7, "degree6", batch))
            if a and b:
                ratios.setdefault(str(n), {})[str(batch)] = (
                    a["us_per_ugv_step"] / b["us_per_ugv_step"]
                )
    results["scaling_deg6_cost_per_ugv_step_vs_n7"] = ratios


def format_scaling(results: dict[str, Any]) -> list[str]:
    """The report's lines of the scaling table and its ratios."""
    lines = [""]
    lines.append(
        "Scaling: N UGVs, no UAVs, reference controller; cost per UGV-step = time per env step / N"
    )
    lines.append("")
    lines.append(
        "| N | graph | envs | env steps/s | us per env step | us per UGV-step | MiB per env |"
    )
    lines.append("|---|---|---|---|---|---|---|")
    for c in results["scaling"]:
        graph = "complete" if c["graph"] == "complete" else "degree 6"
        if c["status"] != "ok":
            est = c["estimated_table_bytes"] / 2.0**30
            lines.append(
                f"| {c['n_ugv']} | {graph} | {c['n_envs']} | {c['status']} (~{est:.3g} GiB) | | | |"
            )
            continue
        lines.append(
            f"| {c['n_ugv']} | {graph} | {c['n_envs']} | {_fmt(c['env_steps_per_s'])} "
            f"| {_fmt(c['us_per_env_step'])} | {_fmt(c['us_per_ugv_step'])} "
            f"| {_fmt(c['mib_per_env'], '.3g')} |"
        )
    ratios = results["scaling_deg6_cost_per_ugv_step_vs_n7"]
    if ratios:
        lines.append("")
        lines.append("Cost per UGV-step, degree-6 graph, relative to N = 7:")
        for n, per_b in ratios.items():
            parts = ", ".join(f"B={b}: {v:.2f}x" for b, v in per_b.items())
            lines.append(f"- N={n}: {parts}")
    return lines
