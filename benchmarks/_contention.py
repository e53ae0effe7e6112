"""The contention table of benchmarks/throughput.py: batched teams alone and two
processes at once, and SB3 PPO beside, each cell in fresh worker processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from _measure import build_batched, timed_config

#: The script whose ``--worker`` runs one worker.
SCRIPT = Path(__file__).resolve().with_name("throughput.py")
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
# The behaviour before the thread policy of recon_env.sim.threads: parallel builds at B >= 32 on every
# thread, numba's and OpenMP's defaults untouched.
FIXED = {"RECON_ENV_THREAD_POLICY": "fixed"}


def _worker_batched(batch: int, seconds: float, warmup: float) -> dict[str, Any]:
    from recon_env.sim import threads

    step = build_batched(timed_config(), batch)
    # compile (or load) both builds before anything is timed: the thread policy would
    # otherwise meet the parallel build's first compilation inside the timed window
    policy = threads.env_policy()
    threads.set_policy("fixed")
    step()
    threads.set_policy(policy)  # the process's own policy, with its timings forgotten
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

    from recon_env.envs.sb3 import make_vec_env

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

    from recon_env.sim import threads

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
    root = str(SCRIPT.parents[1])
    full["PYTHONPATH"] = os.pathsep.join(filter(None, [root, full.get("PYTHONPATH")]))
    cmd = [sys.executable, str(SCRIPT), "--worker", job, str(size)]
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


def _choices(row: dict[str, Any]) -> str:
    """How many of its kernels each default worker ran parallel at the end (alone; two)."""
    out = []
    for key in ("alone_default", "two_default"):
        for w in row.get(key, {}).get("workers", []):
            ch = list(w.get("choices", {}).values())
            out.append(f"{sum(c.startswith('parallel') for c in ch)}/{len(ch)}")
    return " ; ".join(out)


def format_contention(c: dict[str, Any]) -> str:
    lines = [
        "Contention (env steps/s per process; paper preset, BatchedTeam(cfg, B, learners=()), "
        f"team.step({{}}), {c['seconds']:g} s each):",
        "",
    ]
    keys = [k for k, *_ in CONTENTION_CELLS if any(k in r for r in c["batched"].values())]
    labels = {k: lbl for k, lbl, *_ in CONTENTION_CELLS}
    fixed = any("alone_default_vs_fixed" in r for r in c["batched"].values())
    ratios = ["two default / alone 1"] + ["alone default / fixed"] * fixed
    lines.append("| B | " + " | ".join([labels[k] for k in keys] + ratios) + " | choices |")
    lines.append("|---|" + "---|" * (len(keys) + len(ratios) + 1))
    for batch, row in c["batched"].items():
        cells = [" / ".join(f"{r:,.0f}" for r in row[k]["env_steps_per_s"]) for k in keys]
        cells.append(f"{row['two_default_vs_alone_1_thread']:.2f}x")
        if fixed:
            cells.append(f"{row['alone_default_vs_fixed']:.2f}x")
        lines.append(f"| {batch} | " + " | ".join(cells) + f" | {_choices(row)} |")
    lines.append("")
    lines.append(
        "choices: the thread policy's choice per kernel at the end of each default cell "
        "(alone; two at once), parallel kernels of all kernels timed"
    )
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
