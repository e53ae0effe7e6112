"""Throughput of recon-env against an MPE2 baseline, and how its cost grows with the team (issue 6).

Run as ``python benchmarks/throughput.py [--quick] [--json PATH]``. Everything is measured in
this one process: each figure after warm-up steps, as the median over repeats of
``time.perf_counter`` around a fixed number of steps (chosen per measurement so that one repeat
takes about ``--repeat-seconds``). Peak memory is that of ``tracemalloc`` (Python and numpy
allocations) while the environment is built, reset and stepped once, reported per environment
for the batched runs; the process's peak RSS is reported at the end.

Measurements (all with fixed valid actions, or the reference controllers):

- ``mpe2_steps_per_s``: MPE2 ``simple_spread_v3``, N = 11 agents, parallel API, continuous
  actions (all zeros), 3000-step episodes, reset when the agents run out. Skipped with a note
  if ``mpe2`` is not installed (the ``bench`` extra); the ratios are then n/a.
- ``parallel_env_steps_per_s``: ``recon_env.ReconParallelEnv()`` (paper preset, default
  observations and rewards, all 11 agents learners) with all-zero actions, reset when the
  agents run out.
- ``batched_env_steps_per_s_{B}``: ``BatchedTeam(cfg, B, learners=())`` and ``team.step({})``,
  the closed loop of core, on-board observations and both reference controllers, on the paper
  preset (with ``episode_steps`` raised so that no environment ends while it is timed; the
  episode length does not change the work of a step). Env steps/s = B * steps / time.
- ``vec_env_steps_per_s_{B}``: ``recon_env.sb3.make_vec_env("uav", n_envs=B)`` (same config)
  stepped with zero actions of shape (num_envs, 1); env steps/s = B * steps / time (each
  environment is 4 slots). Its cost per env step is compared with the batched core's at the
  same B. ``vec_env_steps_per_s`` is the figure at the largest B.
- Scaling: N UGVs and no UAVs (``d=()``), on the complete graph and on a degree-6 circulant
  graph (i ~ j iff (i - j) mod N in {1, 2, 3, N-3, N-2, N-1}; for N = 7 that is the complete
  graph), positions drawn in a square whose side grows with sqrt(N) (the paper's density) and
  ``ugv_min_separation=0`` (a whole-set redraw never succeeds for hundreds of UGVs).
  Combinations whose tables would need more than ``--memory-limit-gib`` (estimated as
  B * N * (S + 1) * 56 bytes * 3, S the degree, from the measured peaks) are marked
  "skipped (memory)".
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
import tracemalloc
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

MIB = 2.0**20
AGENTS = 11  # 7 UGVs + 4 UAVs in the paper preset; 11 agents in the MPE2 baseline
SKIPPED_MEMORY = "skipped (memory)"
EPISODE = 3000  # the paper's episode; MPE2's max_cycles matches it


@dataclass(frozen=True)
class Settings:
    """How much to measure; ``FULL`` by default, ``QUICK`` with ``--quick``."""

    repeats: int
    min_repeats: int  # even when a step is slower than cell_seconds allows
    warmup: int
    repeat_seconds: float  # target wall time of one repeat
    cell_seconds: float  # at most this long for all repeats of one measurement
    max_steps: int  # steps per repeat at most
    batch_sizes: tuple[int, ...]
    scaling_n: tuple[int, ...]
    scaling_batch_sizes: tuple[int, ...]
    memory_limit_gib: float


FULL = Settings(
    repeats=5,
    min_repeats=3,
    warmup=2,
    repeat_seconds=0.4,
    cell_seconds=4.0,
    max_steps=2000,
    batch_sizes=(1, 256, 4096),
    scaling_n=(7, 50, 200, 1000),
    scaling_batch_sizes=(1, 256, 4096),
    memory_limit_gib=6.0,
)
QUICK = Settings(
    repeats=1,
    min_repeats=1,
    warmup=1,
    repeat_seconds=0.03,
    cell_seconds=0.2,
    max_steps=50,
    batch_sizes=(1, 256),
    scaling_n=(7, 50),
    scaling_batch_sizes=(1, 256),
    memory_limit_gib=4.0,
)

TARGETS = {
    "parallel_env_vs_mpe2": ("ParallelEnv >= 50x MPE2 env steps/s", 50.0, ">="),
    "batched_env_steps_per_s_4096": ("batched core, B = 4096: >= 1e6 env steps/s", 1e6, ">="),
    "vec_env_cost_vs_batched": ("SB3 VecEnv cost per env step <= 1.5x batched core", 1.5, "<="),
    "scaling_n200_deg6_vs_n7": (
        "cost per UGV-step, N = 200 degree-6 <= 2x N = 7 (every B measured)",
        2.0,
        "<=",
    ),
}


# ---------------------------------------------------------------------- measuring
@contextlib.contextmanager
def traced_peak() -> Iterator[dict[str, float]]:
    """Peak traced memory [bytes] of the block, in ``out["peak"]`` after it."""
    out: dict[str, float] = {}
    was_tracing = tracemalloc.is_tracing()
    if not was_tracing:
        tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    try:
        yield out
    finally:
        out["peak"] = float(tracemalloc.get_traced_memory()[1] - base)
        if not was_tracing:
            tracemalloc.stop()


def time_steps(step: Callable[[], Any], s: Settings) -> dict[str, float]:
    """Median seconds per ``step()`` call after up to ``s.warmup`` calls (fewer when they take
    longer than one repeat: one slow step warms everything up; one was made already)."""
    t0 = time.perf_counter()
    for _ in range(s.warmup):
        step()
        if time.perf_counter() - t0 > s.repeat_seconds:
            break
    t0 = time.perf_counter()
    step()
    once = max(time.perf_counter() - t0, 1e-9)
    n = int(min(s.max_steps, max(1, s.repeat_seconds / once)))
    repeats = int(max(s.min_repeats, min(s.repeats, s.cell_seconds / (n * once))))
    per_step = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            step()
        per_step.append((time.perf_counter() - t0) / n)
    return {
        "s_per_call": statistics.median(per_step),
        "s_per_call_min": min(per_step),
        "s_per_call_max": max(per_step),
        "steps_per_repeat": n,
        "repeats": repeats,
    }


def warm_up() -> None:
    """Load (or compile) every kernel the measurements use, serial and parallel builds, so
    that neither compile time nor numba's code is measured as the environments'."""
    from recon_env import ReconConfig

    cfg = ReconConfig.paper(episode_steps=10)
    for batch in (1, 64):
        build_batched(cfg, batch)()
        build_vec(cfg, batch)()
    from recon_env import ReconParallelEnv

    zero_action_stepper(ReconParallelEnv(episode_steps=10))()


def measure(build: Callable[[], Callable[[], Any]], s: Settings) -> dict[str, float]:
    """Build (and reset) under tracemalloc, step once there, then time without tracing.

    :func:`warm_up` has loaded the compiled kernels before, so their code is not counted.
    """
    with traced_peak() as mem:
        step = build()
        step()
    out = time_steps(step, s)
    out["peak_bytes"] = mem["peak"]
    return out


# The core's slot tables hold 56 bytes per (UGV, slot) (position, velocity, centroid: 2
# float64 each; the stamp: int64) with S + 1 slots per UGV (own entry and S neighbours). The
# traced peak of building, resetting and stepping a team was 1.5-2.9 times that (N = 50..1000,
# B = 256 and 4096); the skip estimate takes 3.
TABLE_FACTOR = 3.0


def table_bytes(batch: int, n: int, slots: int) -> float:
    """Estimated peak memory [bytes] of B environments with N UGVs and S slots each."""
    return float(batch) * n * (slots + 1) * 56 * TABLE_FACTOR


# ---------------------------------------------------------------------- the environments
def zero_action_stepper(env: Any) -> Callable[[], None]:
    """One parallel-API step with fixed zero actions per call, resetting when agents run out."""
    env.reset(seed=0)
    actions = {
        a: np.zeros(env.action_space(a).shape, env.action_space(a).dtype) for a in env.agents
    }

    def step() -> None:
        if not env.agents:
            env.reset(seed=0)
        env.step(actions)

    return step


def build_mpe2() -> Callable[[], Any]:
    from mpe2 import simple_spread_v3

    return zero_action_stepper(
        simple_spread_v3.parallel_env(N=AGENTS, continuous_actions=True, max_cycles=EPISODE)
    )


def build_parallel() -> Callable[[], Any]:
    import recon_env

    return zero_action_stepper(recon_env.ReconParallelEnv())


def timed_config() -> Any:
    """The paper preset; no environment ends while it is timed (no resets in the timing)."""
    from recon_env import ReconConfig

    return ReconConfig.paper(episode_steps=10**9)


def build_batched(cfg: Any, batch: int) -> Callable[[], Any]:
    from recon_env.team import BatchedTeam

    team = BatchedTeam(cfg, batch, learners=())
    team.reset([np.random.default_rng(b) for b in range(batch)])
    return lambda: team.step({})


def build_vec(cfg: Any, batch: int) -> Callable[[], Any]:
    from recon_env.sb3 import make_vec_env

    venv = make_vec_env("uav", n_envs=batch, config=cfg, seed=0)
    venv.reset()
    actions = np.zeros((venv.num_envs, 1), dtype=np.float32)
    return lambda: venv.step(actions)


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


# ---------------------------------------------------------------------- the benchmark
def _row(name: str, batch: int, m: dict[str, float], agents: int = AGENTS) -> dict[str, Any]:
    """A throughput row from a measurement whose call advances ``batch`` environments."""
    s_env = m["s_per_call"] / batch
    return {
        "name": name,
        "n_envs": batch,
        "env_steps_per_s": 1.0 / s_env,
        "agent_steps_per_s": agents / s_env,
        "us_per_env_step": 1e6 * s_env,
        "peak_mib": m["peak_bytes"] / MIB,
        "mib_per_env": m["peak_bytes"] / MIB / batch,
        "steps_per_repeat": m["steps_per_repeat"],
        "repeats": m["repeats"],
        "spread_env_steps_per_s": [batch / m["s_per_call_max"], batch / m["s_per_call_min"]],
    }


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def run_throughput(s: Settings, results: dict[str, Any], log: Callable[[str], None]) -> None:
    rows: list[dict[str, Any]] = []
    notes: list[str] = results["notes"]
    # MPE2
    try:
        import mpe2

        results["mpe2_version"] = getattr(mpe2, "__version__", None)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = measure(build_mpe2, s)
        row = _row("MPE2 simple_spread_v3 (N=11, parallel, continuous)", 1, m)
        rows.append(row)
        results["mpe2_steps_per_s"] = row["env_steps_per_s"]
        log(f"  mpe2: {row['env_steps_per_s']:.4g} env steps/s")
    except ImportError as exc:
        results["mpe2_steps_per_s"] = None
        results["mpe2_version"] = None
        notes.append(
            f"MPE2 is not importable ({exc}); its baseline is skipped and the ratios are n/a "
            "(install it with: pip install -c constraints.txt -e '.[bench]')"
        )
        log("  mpe2: not installed, skipped")
    mpe2_rate = results["mpe2_steps_per_s"]
    # ParallelEnv
    m = measure(build_parallel, s)
    row = _row("ReconParallelEnv (paper, 11 learners, zero actions)", 1, m)
    rows.append(row)
    results["parallel_env_steps_per_s"] = row["env_steps_per_s"]
    results["parallel_env_vs_mpe2"] = _ratio(row["env_steps_per_s"], mpe2_rate)
    log(f"  parallel env: {row['env_steps_per_s']:.4g} env steps/s")
    # Batched core (closed loop) and the SB3 VecEnv at the same B
    cfg = timed_config()
    batched: dict[int, dict[str, Any]] = {}
    for batch in s.batch_sizes:
        m = measure(lambda b=batch: build_batched(cfg, b), s)
        row = _row(f"BatchedTeam, reference controllers, B={batch}", batch, m)
        rows.append(row)
        batched[batch] = row
        results[f"batched_env_steps_per_s_{batch}"] = row["env_steps_per_s"]
        log(f"  batched B={batch}: {row['env_steps_per_s']:.4g} env steps/s")
    try:
        import stable_baselines3  # noqa: F401

        have_sb3 = True
    except ImportError as exc:
        have_sb3 = False
        notes.append(f"stable-baselines3 is not importable ({exc}); the VecEnv rows are skipped")
    vec_ratios: dict[str, float | None] = {}
    for batch in s.batch_sizes if have_sb3 else ():
        m = measure(lambda b=batch: build_vec(cfg, b), s)
        row = _row(f"SB3 VecEnv (uav, n_envs={batch}, {4 * batch} slots)", batch, m)
        row["cost_vs_batched"] = row["us_per_env_step"] / batched[batch]["us_per_env_step"]
        rows.append(row)
        results[f"vec_env_steps_per_s_{batch}"] = row["env_steps_per_s"]
        results[f"vec_env_slot_steps_per_s_{batch}"] = 4 * row["env_steps_per_s"]
        vec_ratios[str(batch)] = row["cost_vs_batched"]
        log(f"  vec env B={batch}: {row['env_steps_per_s']:.4g} env steps/s")
    top = max(s.batch_sizes)
    results["vec_env_n_envs"] = top
    results["vec_env_steps_per_s"] = results.get(f"vec_env_steps_per_s_{top}") if have_sb3 else None
    results["vec_env_cost_vs_batched"] = vec_ratios
    for batch in (1, 256, 4096):
        results.setdefault(f"batched_env_steps_per_s_{batch}", None)
    for row in rows:
        row["vs_mpe2"] = _ratio(row["env_steps_per_s"], mpe2_rate)
    results["throughput"] = rows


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


def evaluate_targets(results: dict[str, Any]) -> dict[str, Any]:
    top = str(results["vec_env_n_envs"])
    scaling = results["scaling_deg6_cost_per_ugv_step_vs_n7"].get("200")
    values = {
        "parallel_env_vs_mpe2": results["parallel_env_vs_mpe2"],
        "batched_env_steps_per_s_4096": results["batched_env_steps_per_s_4096"],
        "vec_env_cost_vs_batched": results["vec_env_cost_vs_batched"].get(top),
        "scaling_n200_deg6_vs_n7": max(scaling.values()) if scaling else None,
    }
    out = {}
    for key, (text, threshold, op) in TARGETS.items():
        v = values[key]
        met = None if v is None else (v >= threshold if op == ">=" else v <= threshold)
        out[key] = {"target": text, "value": v, "threshold": threshold, "op": op, "met": met}
    out["vec_env_cost_vs_batched"]["n_envs"] = int(top)
    return out


def machine_info() -> dict[str, Any]:
    model = ""
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    model = model or platform.processor() or platform.machine()
    import recon_env

    return {
        "processor": platform.processor(),
        "cpu_model": model,
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "recon_env": getattr(recon_env, "__version__", None),
    }


def peak_rss_mib() -> float | None:
    try:
        import resource
    except ImportError:  # pragma: no cover - not on Linux
        return None
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 1024.0 if sys.platform != "darwin" else rss / MIB


# ---------------------------------------------------------------------- contention (issue 14)
# Each contention cell runs in fresh subprocesses (``--worker``): the thread settings are those
# a new process gets (environment variables), and two workers can run at once. A worker builds
# its job, warms it up (compiles or loads the kernels, lets the thread policy settle), prints
# ``ready``, waits for a line on stdin (the parent releases all workers of a cell together),
# then times its job for a fixed wall time and prints one JSON line.
CONTENTION_BATCHES = (256, 4096)
CONTENTION_SECONDS = 4.0
CONTENTION_WARMUP_SECONDS = 1.5
PPO_ENVS = 256  # SB3 PPO on make_vec_env("uav", n_envs=256): 1024 slots (agents)
ONE_THREAD = {"RECON_ENV_NUM_THREADS": "1"}
# The behaviour before the thread policy (issue 14): parallel builds at B >= 32 on every
# thread, numba's and OpenMP's defaults untouched.
FIXED = {"RECON_ENV_THREAD_POLICY": "fixed"}


def _worker_batched(batch: int, seconds: float, warmup: float) -> dict[str, Any]:
    step = build_batched(timed_config(), batch)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < warmup:
        step()
    print("ready", flush=True)
    sys.stdin.readline()
    n, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        step()
        n += 1
    return {"env_steps_per_s": batch * n / elapsed, "steps": n, "seconds": elapsed}


def _worker_ppo(n_envs: int, seconds: float, warmup: float) -> dict[str, Any]:
    import torch
    from stable_baselines3 import PPO

    from recon_env.sb3 import make_vec_env

    venv = make_vec_env("uav", n_envs=n_envs, config=timed_config(), seed=0)
    n_steps = 8  # rollout of 8 x 1024 slots, one epoch of 4 minibatches
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=2048, n_epochs=1, seed=0)
    per_learn = n_steps * venv.num_envs
    model.learn(total_timesteps=per_learn)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < warmup:
        model.learn(total_timesteps=per_learn, reset_num_timesteps=False)
    print("ready", flush=True)
    sys.stdin.readline()
    n, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        model.learn(total_timesteps=per_learn, reset_num_timesteps=False)
        n += per_learn
    return {"agent_steps_per_s": n / elapsed, "steps": n, "seconds": elapsed,
            "torch_threads": torch.get_num_threads()}  # fmt: skip


def worker_main(argv: Sequence[str]) -> None:
    job, size, seconds, warmup = argv[0], int(argv[1]), float(argv[2]), float(argv[3])
    out = (_worker_batched if job == "batched" else _worker_ppo)(size, seconds, warmup)
    import numba

    from recon_env import threads

    out.update(threads.describe())
    out["numba_threading_layer"] = _threading_layer(numba)
    print(json.dumps(out), flush=True)


def _threading_layer(numba: Any) -> str | None:
    try:
        return numba.threading_layer()
    except ValueError:  # no parallel kernel ran: no layer was started
        return None


def run_workers(
    job: str, size: int, env: dict[str, str], copies: int, seconds: float, warmup: float
) -> list[dict[str, Any]]:
    """``copies`` workers of one job started together; each one's result."""
    full = dict(os.environ)
    full.update(env)
    root = str(Path(__file__).resolve().parents[1])
    full["PYTHONPATH"] = os.pathsep.join(filter(None, [root, full.get("PYTHONPATH")]))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", job, str(size)]
    cmd += [str(seconds), str(warmup)]
    procs = [
        subprocess.Popen(cmd, env=full, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        for _ in range(copies)
    ]
    for p in procs:  # all warmed up
        line = p.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"worker {job} {size} failed: {line!r}")
    load = os.getloadavg()[0]
    for p in procs:  # released together
        p.stdin.write("go\n")
        p.stdin.flush()
    out = []
    for p in procs:
        line = p.stdout.readline()
        p.wait()
        if p.returncode != 0:
            raise RuntimeError(f"worker {job} {size} exited with {p.returncode}")
        res = json.loads(line)
        res["load_at_start"] = load
        out.append(res)
    return out


CONTENTION_CELLS = (
    # key, label, settings, copies
    ("alone_default", "alone, default", {}, 1),
    ("alone_1_thread", "alone, 1 thread", ONE_THREAD, 1),
    ("two_default", "each of two at once, default", {}, 2),
    ("two_1_thread", "each of two at once, 1 thread", ONE_THREAD, 2),
    ("alone_fixed", "alone, before (fixed dispatch)", FIXED, 1),
    ("two_fixed", "each of two at once, before (fixed dispatch)", FIXED, 2),
)


def run_contention(
    seconds: float,
    warmup: float,
    log: Callable[[str], None],
    fixed: bool = True,
    batches: Sequence[int] = CONTENTION_BATCHES,
    ppo: bool = True,
) -> dict[str, Any]:
    """The contention table: B = 256 and 4096, alone and two at once, and SB3 PPO beside
    (``fixed``: also the behaviour before the thread policy, for comparison)."""
    out: dict[str, Any] = {"seconds": seconds, "batched": {}, "ppo": {}}
    cells = [c for c in CONTENTION_CELLS if fixed or FIXED is not c[2]]
    for batch in batches:
        row: dict[str, Any] = {}
        for key, label, env, copies in cells:
            res = run_workers("batched", batch, env, copies, seconds, warmup)
            rates = [r["env_steps_per_s"] for r in res]
            row[key] = {"label": label, "env_steps_per_s": rates, "workers": res}
            log(f"  B={batch} {label}: " + ", ".join(f"{r:,.0f}" for r in rates))
        one = row["alone_1_thread"]["env_steps_per_s"][0]
        row["two_default_vs_alone_1_thread"] = min(row["two_default"]["env_steps_per_s"]) / one
        row["alone_default_vs_alone_1_thread"] = row["alone_default"]["env_steps_per_s"][0] / one
        if "alone_fixed" in row:
            row["alone_default_vs_fixed"] = (
                row["alone_default"]["env_steps_per_s"][0]
                / row["alone_fixed"]["env_steps_per_s"][0]
            )
        out["batched"][str(batch)] = row
    if not ppo:
        return out
    try:
        import stable_baselines3  # noqa: F401
    except ImportError as exc:
        out["ppo"] = {"skipped": f"stable-baselines3 is not importable ({exc})"}
        return out
    for key, label, env in (
        ("default", "default threads", {}),
        ("1_thread", "1 thread (RECON_ENV_NUM_THREADS=1)", ONE_THREAD),
        ("fixed", "before (fixed dispatch)", FIXED),
    ):
        if env is FIXED and not fixed:
            continue
        res = run_workers("ppo", PPO_ENVS, env, 1, seconds, warmup)[0]
        out["ppo"][key] = {"label": label, **res}
        log(f"  PPO {label}: {res['agent_steps_per_s']:,.0f} agent steps/s")
    return out


def format_contention(c: dict[str, Any]) -> str:
    lines = [
        "Contention (env steps/s per process; paper preset, BatchedTeam(cfg, B, learners=()), "
        f"team.step({{}}), {c['seconds']:g} s each):",
        "",
    ]
    keys = [k for k, *_ in CONTENTION_CELLS if any(k in r for r in c["batched"].values())]
    labels = {k: lbl for k, lbl, *_ in CONTENTION_CELLS}
    lines.append("| B | " + " | ".join(labels[k] for k in keys) + " | two default / alone 1 |")
    lines.append("|---|" + "---|" * (len(keys) + 1))
    for batch, row in c["batched"].items():
        cells = [" / ".join(f"{r:,.0f}" for r in row[k]["env_steps_per_s"]) for k in keys]
        ratio = row["two_default_vs_alone_1_thread"]
        lines.append(f"| {batch} | " + " | ".join(cells) + f" | {ratio:.2f}x |")
    ppo = c["ppo"]
    if "skipped" in ppo:
        lines.append(f"\nSB3 PPO: {ppo['skipped']}")
    elif ppo:
        lines.append("")
        lines.append(f"SB3 PPO on {PPO_ENVS} environments ({4 * PPO_ENVS} slots), same process:")
        lines.append("")
        lines.append("| settings | agent steps/s | torch threads | load |")
        lines.append("|---|---|---|---|")
        for r in ppo.values():
            lines.append(
                f"| {r['label']} | {r['agent_steps_per_s']:,.0f} | {r['torch_threads']} "
                f"| {r['load_at_start']:.2f} |"
            )
    return "\n".join(lines)


# ---------------------------------------------------------------------- printing
def _fmt(x: float | None, spec: str = ".3g") -> str:
    if x is None:
        return "n/a"
    if abs(x) >= 1e3 and spec == ".3g":
        return f"{x:,.0f}"
    return format(x, spec)


def format_report(results: dict[str, Any]) -> str:
    lines = []
    mach = results["machine"]
    lines.append(
        f"Machine: {mach['cpu_model']} ({mach['cpu_count']} CPUs), Python {mach['python']}, "
        f"numpy {mach['numpy']}; mode: {results['mode']}; "
        f"{results['settings']['repeats']} repeats (median)"
    )
    lines.append("")
    lines.append(
        "| measurement | envs | env steps/s | agent steps/s | us per env step | vs MPE2 "
        "| cost vs core | peak MiB | MiB per env |"
    )
    lines.append("|---|---|---|---|---|---|---|---|---|")
    for r in results["throughput"]:
        lines.append(
            f"| {r['name']} | {r['n_envs']} | {_fmt(r['env_steps_per_s'])} "
            f"| {_fmt(r['agent_steps_per_s'])} | {_fmt(r['us_per_env_step'])} "
            f"| {_fmt(r['vs_mpe2'], '.2f')} | {_fmt(r.get('cost_vs_batched'), '.2f')} "
            f"| {_fmt(r['peak_mib'])} | {_fmt(r['mib_per_env'], '.3g')} |"
        )
    lines.append("")
    lines.append("| target | measured | met |")
    lines.append("|---|---|---|")
    for t in results["targets"].values():
        met = {True: "yes", False: "**no**", None: "n/a"}[t["met"]]
        lines.append(f"| {t['target']} | {_fmt(t['value'])} | {met} |")
    lines.append("")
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
    for note in results["notes"]:
        lines.append(f"Note: {note}")
    lines.append(f"Peak RSS of the process: {_fmt(results['peak_rss_mib'], '.0f')} MiB")
    return "\n".join(lines)


# ---------------------------------------------------------------------- entry point
def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a few seconds: tiny counts, B <= 256")
    p.add_argument("--json", metavar="PATH", help="write all results as JSON to PATH")
    p.add_argument("--repeats", type=int, help="repeats per measurement (median reported)")
    p.add_argument("--repeat-seconds", type=float, help="target wall time of one repeat [s]")
    p.add_argument(
        "--memory-limit-gib", type=float, help="skip scaling cells above this estimate [GiB]"
    )
    p.add_argument("--no-scaling", action="store_true", help="skip the scaling table")
    p.add_argument(
        "--contention",
        action="store_true",
        help="only the contention table (B = 256, 4096: alone, two processes at once, SB3 PPO)",
    )
    p.add_argument(
        "--contention-seconds", type=float, default=CONTENTION_SECONDS, help="timed s per cell"
    )
    p.add_argument(
        "--no-fixed", action="store_true", help="contention: skip the 'before' (fixed) cells"
    )
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--worker"]:
        worker_main(argv[1:])
        return {}
    args = parse_args(argv)
    if args.contention:
        return contention_main(args)
    s = QUICK if args.quick else FULL
    overrides = {
        "repeats": args.repeats,
        "repeat_seconds": args.repeat_seconds,
        "memory_limit_gib": args.memory_limit_gib,
    }
    s = Settings(**{**asdict(s), **{k: v for k, v in overrides.items() if v is not None}})
    if s.repeats < 1 or s.repeat_seconds <= 0 or s.memory_limit_gib <= 0:
        raise SystemExit("--repeats must be >= 1, --repeat-seconds and --memory-limit-gib > 0")
    s = Settings(**{**asdict(s), "min_repeats": min(s.min_repeats, s.repeats)})
    t0 = time.perf_counter()
    results: dict[str, Any] = {
        "mode": "quick" if args.quick else "full",
        "settings": asdict(s),
        "machine": machine_info(),
        "notes": [],
    }

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    log("warm-up (loading the compiled kernels)")
    warm_up()
    log("throughput:")
    run_throughput(s, results, log)
    if args.no_scaling:
        results["scaling"], results["scaling_deg6_cost_per_ugv_step_vs_n7"] = [], {}
    else:
        log("scaling:")
        run_scaling(s, results, log)
    results["targets"] = evaluate_targets(results)
    results["peak_rss_mib"] = peak_rss_mib()
    results["wall_s"] = time.perf_counter() - t0
    print(format_report(results))
    print(f"Total wall time: {results['wall_s']:.1f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2, allow_nan=False)
            f.write("\n")
    return results


def contention_main(args: argparse.Namespace) -> dict[str, Any]:
    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    results: dict[str, Any] = {"mode": "contention", "machine": machine_info()}
    results["load_before"] = list(os.getloadavg())
    log("contention (each cell in fresh processes):")
    results["contention"] = run_contention(
        args.contention_seconds, CONTENTION_WARMUP_SECONDS, log, fixed=not args.no_fixed
    )
    results["load_after"] = list(os.getloadavg())
    results["wall_s"] = time.perf_counter() - t0
    mach = results["machine"]
    print(f"Machine: {mach['cpu_model']} ({mach['cpu_count']} CPUs), Python {mach['python']}")
    loads = [", ".join(f"{x:.2f}" for x in results[k]) for k in ("load_before", "load_after")]
    print("Load average (1, 5, 15 min) before / after: " + " / ".join(loads))
    print()
    print(format_contention(results["contention"]))
    print(f"Total wall time: {results['wall_s']:.1f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2, allow_nan=False)
            f.write("\n")
    return results


if __name__ == "__main__":
    main()
