"""The scaling table of benchmarks/throughput.py: N UGVs and no UAVs on the complete and on a
degree-6 circulant graph, cells above the memory estimate skipped."""

from __future__ import annotations

import contextlib
import ctypes
import gc
import math
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from _measure import MIB, Settings, _fmt, build_batched, measure, zero_action_stepper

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


# ---------------------------------------------------------------------- team size
# The cost over team size: N UGVs and M = round(4 N / 7) UAVs (the paper's 7 + 4 ratio), the
# batched closed loop and the ParallelEnv, on the complete and the k-nearest graph.
TEAM_GRAPHS = ("complete", "knearest")


def team_uavs(n: int) -> int:
    """M for N UGVs: the paper's ratio (4 UAVs for 7 UGVs), at least 1."""
    return max(1, round(4 * n / 7))


def team_radii(m: int) -> tuple[float, ...]:
    """Orbit radii for M UAVs: the paper's four, then on at the paper's mean spacing (the
    radii must be given one per UAV; 0.2432 m apart on the paper preset)."""
    from recon_env.sim.config import PAPER_D

    step = (PAPER_D[-1] - PAPER_D[0]) / (len(PAPER_D) - 1)
    extra = tuple(round(PAPER_D[-1] + step * (j + 1), 4) for j in range(m - len(PAPER_D)))
    return tuple(PAPER_D[:m]) + extra


def team_config(n: int, graph: str, episode_steps: int = 10**9) -> Any:
    """N UGVs, M = team_uavs(N) UAVs at team_radii(M); the UGV square grows as sqrt(N / 7)
    (the paper's density) with ``ugv_min_separation=0`` as in the UGV scaling above; the
    k-nearest graph with the default k = 3, redrawn until connected. A throughput
    measurement: ``allow_unstable`` as above."""
    from recon_env import ReconConfig

    m = team_uavs(n)
    half = 1.7 * math.sqrt(n / 7)
    return ReconConfig.paper(
        n_ugv=n,
        d=team_radii(m),
        graph=graph,
        episode_steps=episode_steps,
        ugv_pos_range=(-half, half),
        ugv_min_separation=0.0,
        allow_unstable=True,
    )


def rss_bytes() -> int | None:
    """The process's resident set now (/proc/self/statm), None where it cannot be read."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):  # pragma: no cover - not on Linux
        return None


def _trim_heap() -> None:
    """Collect garbage and hand the C heap's free pages back to the system (glibc's
    ``malloc_trim``), so that the next environment's allocations show in the RSS instead of
    reusing pages freed by the cells before (a no-op where there is no glibc)."""
    gc.collect()
    with contextlib.suppress(OSError, AttributeError):  # not glibc: nothing to trim
        ctypes.CDLL(None).malloc_trim(0)


def _with_rss(build: Callable[[], Callable[[], Any]], out: dict[str, Any]):
    """``build`` wrapped to record the RSS growth over building and one step in ``out``."""

    def wrapped() -> Callable[[], Any]:
        _trim_heap()
        before = rss_bytes()
        step = build()
        step()
        after = rss_bytes()
        out["rss_growth_bytes"] = None if None in (before, after) else max(0, after - before)
        return step

    return wrapped


def loglog_slope(xs: Sequence[float], ys: Sequence[float]) -> float | None:
    """Least-squares slope of log(y) against log(x) (None for fewer than 2 points)."""
    if len(xs) < 2 or len(set(xs)) < 2:
        return None
    lx, ly = np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float))
    return float(np.polyfit(lx, ly, 1)[0])


def run_team_scaling(s: Settings, results: dict[str, Any], log: Callable[[str], None]) -> None:
    """results["team_scaling"]: one cell per (N, graph, API, B); results["team_scaling_fit"]:
    per graph and API, the log-log slope of env steps/s against N (0: the same rate at any N;
    -1: the rate falls as 1/N, a constant cost per agent; -2: as 1/N^2)."""
    from recon_env.sim.memory import estimate_memory

    limit = s.memory_limit_gib * 2.0**30
    cells: list[dict[str, Any]] = []
    for n in s.team_n:
        for graph in TEAM_GRAPHS:
            cfg = team_config(n, graph)
            m = cfg.n_uav
            apis = [("parallel_env", 1)] + [("batched", b) for b in s.team_batch_sizes]
            for api, batch in apis:
                cell: dict[str, Any] = {
                    "n_ugv": n, "n_uav": m, "agents": n + m, "graph": graph, "api": api,
                    "n_envs": batch, "estimated_bytes": estimate_memory(cfg, batch),
                }  # fmt: skip
                if cell["estimated_bytes"] * TABLE_FACTOR > limit:
                    cell["status"] = SKIPPED_MEMORY
                    cells.append(cell)
                    log(f"  N={n} M={m} {graph} {api} B={batch}: {SKIPPED_MEMORY}")
                    continue
                if api == "parallel_env":
                    build = _with_rss(lambda c=cfg: _parallel_env(c), cell)
                else:
                    build = _with_rss(lambda c=cfg, b=batch: build_batched(c, b), cell)
                meas = measure(build, s)
                s_env = meas["s_per_call"] / batch
                cell.update(
                    status="ok",
                    env_steps_per_s=1.0 / s_env,
                    agent_steps_per_s=(n + m) / s_env,
                    us_per_env_step=1e6 * s_env,
                    us_per_agent_step=1e6 * s_env / (n + m),
                    traced_peak_mib=meas["peak_bytes"] / MIB,
                    estimated_mib=cell["estimated_bytes"] / MIB,
                    rss_growth_mib=(
                        None if cell["rss_growth_bytes"] is None else cell["rss_growth_bytes"] / MIB
                    ),
                    spread_env_steps_per_s=[
                        batch / meas["s_per_call_max"],
                        batch / meas["s_per_call_min"],
                    ],
                    repeats=meas["repeats"],
                    steps_per_repeat=meas["steps_per_repeat"],
                )
                cells.append(cell)
                log(
                    f"  N={n} M={m} {graph} {api} B={batch}: "
                    f"{cell['env_steps_per_s']:.4g} env steps/s"
                )
    results["team_scaling"] = cells
    fit: dict[str, dict[str, Any]] = {}
    for graph in TEAM_GRAPHS:
        for api, batch in [("parallel_env", 1)] + [("batched", b) for b in s.team_batch_sizes]:
            ok = [
                c for c in cells
                if c["status"] == "ok" and c["graph"] == graph and c["api"] == api
                and c["n_envs"] == batch
            ]  # fmt: skip
            slope = loglog_slope([c["n_ugv"] for c in ok], [c["env_steps_per_s"] for c in ok])
            name = "parallel_env" if api == "parallel_env" else f"batched_{batch}"
            fit.setdefault(graph, {})[name] = {
                "env_steps_per_s_vs_n_slope": slope,
                "n_ugv": [c["n_ugv"] for c in ok],
            }
    results["team_scaling_fit"] = fit


def _parallel_env(cfg: Any) -> Callable[[], Any]:
    import recon_env

    return zero_action_stepper(recon_env.ReconParallelEnv(cfg))


def format_team_scaling(results: dict[str, Any]) -> list[str]:
    """The report's lines of the team-size table and its fitted growth."""
    cells = results.get("team_scaling") or []
    if not cells:
        return []
    lines = ["", "Cost over team size: N UGVs, M = round(4N/7) UAVs, reference controllers", ""]
    lines.append(
        "| N | M | graph | API | envs | env steps/s | us per agent step | estimated MiB "
        "| traced peak MiB | RSS growth MiB |"
    )
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    for c in cells:
        head = f"| {c['n_ugv']} | {c['n_uav']} | {c['graph']} | {c['api']} | {c['n_envs']} "
        if c["status"] != "ok":
            est = c["estimated_bytes"] / MIB
            lines.append(head + f"| {c['status']} | | {_fmt(est)} | | |")
            continue
        lines.append(
            head + f"| {_fmt(c['env_steps_per_s'])} | {_fmt(c['us_per_agent_step'])} "
            f"| {_fmt(c['estimated_mib'])} | {_fmt(c['traced_peak_mib'])} "
            f"| {_fmt(c['rss_growth_mib'])} |"
        )
    lines.append("")
    lines.append("Fitted growth, log-log slope of env steps/s against N:")
    for graph, per in results["team_scaling_fit"].items():
        parts = ", ".join(
            f"{name}: {_fmt(v['env_steps_per_s_vs_n_slope'], '.2f')}" for name, v in per.items()
        )
        lines.append(f"- {graph}: {parts}")
    return lines
