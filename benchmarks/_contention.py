"""The contention table of benchmarks/throughput.py: batched teams alone and two
processes at once, and SB3 PPO beside, each cell in fresh worker processes."""

from __future__ import annotations

import json
import os
import statistics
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
# The behaviour before the thread policy of recon_env.sim.threads: parallel builds at B >= 32 on
# every thread, numba's and OpenMP's defaults untouched.
FIXED = {"RECON_ENV_THREAD_POLICY": "fixed"}


def _worker_batched(batch: int, seconds: float, warmup: float) -> dict[str, Any]:
    from recon_env.sim import threads

    step = build_batched(timed_config(), batch)
    # compile (or load) both builds before anything is timed: the thread policy would
    # otherwise meet the parallel build's first compilation inside the timed window. The pool
    # starts first, with the waiting settings of the process's own policy (started under
    # "fixed", a default cell would run with OpenMP's spin instead of the policy's short one)
    threads.start_pool()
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
CONTENTION_ROUNDS = 3
#: The thread policy's targets, per batch size: (ratio key, text, threshold); each ratio is
#: taken within one round (the cells of a round run one after the other) and its median over
#: the rounds is compared.
CONTENTION_TARGETS = (
    ("alone_default_vs_fixed", "alone, default >= 0.95x the fixed parallel build", 0.95),
    ("two_default_vs_alone_1_thread", "each of two at once >= 0.8x alone, 1 thread", 0.8),
)
RATIOS = {
    # ratio key: (numerator cell, denominator cell); the numerator is a cell's slowest process
    "alone_default_vs_fixed": ("alone_default", "alone_fixed"),
    "two_default_vs_alone_1_thread": ("two_default", "alone_1_thread"),
    "alone_default_vs_alone_1_thread": ("alone_default", "alone_1_thread"),
    "two_fixed_vs_alone_1_thread": ("two_fixed", "alone_1_thread"),
}


def _median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs))


def run_contention(
    seconds: float,
    warmup: float,
    log: Callable[[str], None],
    fixed: bool = True,
    batches: Sequence[int] = CONTENTION_BATCHES,
    ppo: bool = True,
    rounds: int = CONTENTION_ROUNDS,
) -> dict[str, Any]:
    """The contention table: B = 256 and 4096, alone and two at once, and SB3 PPO beside
    (``fixed``: also the behaviour before the thread policy, for comparison). Every cell runs
    once per round, the rounds interleaved (round r starts its cells at the r-th, so that no
    cell always runs first or last); a cell reports the median over the rounds of each of its
    processes (slowest first) and the spread, a ratio the median of the rounds' ratios."""
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    out: dict[str, Any] = {"seconds": seconds, "rounds": rounds, "batched": {}, "ppo": {}}
    cells = [c for c in CONTENTION_CELLS if fixed or FIXED is not c[2]]
    rows: dict[int, dict[str, Any]] = {
        b: {k: {"label": lbl, "rounds": [], "workers": []} for k, lbl, *_ in cells} for b in batches
    }
    for r in range(rounds):
        for batch in batches:
            for key, label, env, copies in cells[r % len(cells) :] + cells[: r % len(cells)]:
                res = run_workers("batched", batch, env, copies, seconds, warmup)
                rates = sorted(w["env_steps_per_s"] for w in res)
                rows[batch][key]["rounds"].append(rates)
                rows[batch][key]["workers"] += res
                log(f"  round {r + 1}/{rounds} B={batch} {label}: " + ", ".join(
                    f"{x:,.0f}" for x in rates))  # fmt: skip
    for batch, row in rows.items():
        for cell in row.values():
            per = list(zip(*cell["rounds"], strict=True))  # per process rank: its rounds
            cell["env_steps_per_s"] = [_median(x) for x in per]
            cell["spread"] = [min(min(x) for x in per), max(max(x) for x in per)]
        for name, (num, den) in RATIOS.items():
            if num in row and den in row:
                per_round = [
                    a[0] / b[0] for a, b in zip(row[num]["rounds"], row[den]["rounds"], strict=True)
                ]
                row[name] = _median(per_round)
                row[name + "_rounds"] = per_round
        out["batched"][str(batch)] = row
    out["targets"] = contention_targets(out)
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


def contention_targets(c: dict[str, Any]) -> list[dict[str, Any]]:
    """Each target at each batch size measured: the median ratio, its rounds, met or not
    (None where the cells were not run)."""
    out = []
    for key, text, threshold in CONTENTION_TARGETS:
        for batch, row in c["batched"].items():
            value = row.get(key)
            out.append({
                "batch": int(batch), "key": key, "target": text, "threshold": threshold,
                "value": value, "rounds": row.get(key + "_rounds"),
                "met": None if value is None else bool(value >= threshold),
            })  # fmt: skip
    return out


def _choices(row: dict[str, Any]) -> str:
    """Per default process (alone; two at once, every round): the share of the kernels' time
    on the parallel build and the fallbacks for contention (thread policy's counts)."""
    out = []
    for key in ("alone_default", "two_default"):
        parts = []
        for w in row.get(key, {}).get("workers", []):
            stats = list(w.get("stats", {}).values())
            if not stats:
                parts.append("n/a")
                continue
            share = sum(s["parallel_share"] for s in stats) / len(stats)
            falls = sum(int(s["fallbacks"]) for s in stats)
            parts.append(f"{100 * share:.0f}%/{falls}")
        out.append(" ".join(parts))
    return " ; ".join(out)


def format_contention(c: dict[str, Any]) -> str:
    rounds = c.get("rounds", 1)
    lines = [
        "Contention (env steps/s per process; paper preset, BatchedTeam(cfg, B, learners=()), "
        f"team.step({{}}), {c['seconds']:g} s each, median of {rounds} interleaved rounds, "
        "[min - max] over all of them):",
        "",
    ]
    keys = [k for k, *_ in CONTENTION_CELLS if any(k in r for r in c["batched"].values())]
    labels = {k: lbl for k, lbl, *_ in CONTENTION_CELLS}
    fixed = any("alone_default_vs_fixed" in r for r in c["batched"].values())
    ratios = ["two default / alone 1"] + ["alone default / fixed"] * fixed
    lines.append("| B | " + " | ".join([labels[k] for k in keys] + ratios) + " | choices |")
    lines.append("|---|" + "---|" * (len(keys) + len(ratios) + 1))
    for batch, row in c["batched"].items():
        cells = [
            " / ".join(f"{r:,.0f}" for r in row[k]["env_steps_per_s"])
            + f" [{row[k]['spread'][0]:,.0f} - {row[k]['spread'][1]:,.0f}]"
            for k in keys
        ]
        for name in ("two_default_vs_alone_1_thread",) + ("alone_default_vs_fixed",) * fixed:
            per = row[name + "_rounds"]
            cells.append(f"{row[name]:.2f}x [{min(per):.2f} - {max(per):.2f}]")
        lines.append(f"| {batch} | " + " | ".join(cells) + f" | {_choices(row)} |")
    lines.append("")
    lines.append(
        "choices: per default process (alone ; two at once, every round), the kernels' mean "
        "share of time on the parallel build / fallbacks to serial for contention"
    )
    lines.append("")
    lines += format_targets(c["targets"])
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


def format_targets(targets: list[dict[str, Any]]) -> list[str]:
    """One PASS / FAIL line per target and batch size, and the verdict."""
    lines = ["Thread policy targets (median of the rounds' ratios; [min - max]):"]
    for t in targets:
        if t["value"] is None:
            lines.append(f"- n/a  B={t['batch']}: {t['target']} (not measured)")
            continue
        verdict = "PASS" if t["met"] else "FAIL"
        lines.append(
            f"- {verdict} B={t['batch']}: {t['target']}: {t['value']:.3f}x "
            f"[{min(t['rounds']):.3f} - {max(t['rounds']):.3f}]"
        )
    met = [t["met"] for t in targets]
    overall = "FAIL" if False in met else "INCOMPLETE" if None in met or not met else "PASS"
    lines += ["", f"Thread policy overall: {overall} (PASS needs every target met)"]
    return lines
