"""What benchmarks/throughput.py measures with: the settings, the timer and memory tracer, the
stepped environments and the machine description (see that script's documentation)."""

from __future__ import annotations

import contextlib
import os
import platform
import statistics
import sys
import time
import tracemalloc
from collections.abc import Callable, Iterator
from dataclasses import dataclass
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
    team_n: tuple[int, ...]
    team_batch_sizes: tuple[int, ...]
    memory_limit_gib: float


#: Each setting of the full run and of --quick (a few seconds: tiny counts, B <= 256).
MODES: dict[str, tuple[Any, Any]] = {
    # setting: (FULL, QUICK)
    "repeats": (5, 1),
    "min_repeats": (3, 1),
    "warmup": (2, 1),
    "repeat_seconds": (0.4, 0.03),
    "cell_seconds": (4.0, 0.2),
    "max_steps": (2000, 50),
    "batch_sizes": ((1, 256, 4096), (1, 256)),
    "scaling_n": ((7, 50, 200, 1000), (7, 50)),
    "scaling_batch_sizes": ((1, 256, 4096), (1, 256)),
    "team_n": ((7, 16, 32, 64), (7, 16)),
    "team_batch_sizes": ((256, 4096), (64,)),
    "memory_limit_gib": (6.0, 4.0),
}
FULL = Settings(**{k: full for k, (full, _) in MODES.items()})
QUICK = Settings(**{k: quick for k, (_, quick) in MODES.items()})


def _layer_folders() -> bool:
    """Whether the recon_env imported is a tree with the layer folders (the package's own
    folder is looked at: an editable install's finder would map a missing module elsewhere)."""
    import recon_env

    return (Path(recon_env.__file__).parent / "task").is_dir()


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
    if _layer_folders():
        from recon_env.task.team import BatchedTeam
    else:  # a tree before the layers (benchmarks/ab_trees.py compares one)
        from recon_env.team import BatchedTeam  # type: ignore[no-redef]

    team = BatchedTeam(cfg, batch, learners=())
    team.reset([np.random.default_rng(b) for b in range(batch)])
    return lambda: team.step({})


def build_vec(cfg: Any, batch: int) -> Callable[[], Any]:
    if _layer_folders():
        from recon_env.envs.sb3 import make_vec_env
    else:  # a tree before the layers (benchmarks/ab_trees.py compares one)
        from recon_env.sb3 import make_vec_env  # type: ignore[no-redef]

    venv = make_vec_env("uav", n_envs=batch, config=cfg, seed=0)
    venv.reset()
    actions = np.zeros((venv.num_envs, 1), dtype=np.float32)
    return lambda: venv.step(actions)


def machine_info() -> dict[str, Any]:
    model = ""
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    model = model or platform.processor() or platform.machine()
    import numba

    import recon_env

    try:
        load: list[float] | None = [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover - no load average
        load = None
    return {
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "load_avg_at_start": load,
        "numba": numba.__version__,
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


def _fmt(x: float | None, spec: str = ".3g") -> str:
    if x is None:
        return "n/a"
    if abs(x) >= 1e3 and spec == ".3g":
        return f"{x:,.0f}"
    return format(x, spec)
