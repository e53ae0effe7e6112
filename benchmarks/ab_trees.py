"""Per-step throughput of two checkouts of recon-env, measured interleaved.

Run as ``python benchmarks/ab_trees.py OLD_TREE NEW_TREE [--rounds 5] [--cases b1,parallel]``.
Each round runs, for each case, one subprocess per tree (``PYTHONPATH`` set to that tree's
root, ``RECON_ENV_NUM_THREADS=1`` unless set), alternating which tree goes first, so that a
change in the machine's load falls on both alike. A subprocess warms up (kernels loaded from
the tree's cache, a few hundred steps), then times ``--repeats`` loops of about
``--seconds`` each and prints its median and best env steps/s. The report gives, per case and
tree, the median of the medians and the best of the bests over the rounds, in wall time and
in the process's CPU time (which a busy machine disturbs less: time spent waiting for a core
is not counted), and the ratio new / old of each; and the load average before and after.
Only the APIs both trees share are used (``BatchedTeam(cfg, B, learners=())``,
``ReconParallelEnv``, ``make_vec_env``).

Cases: ``b1``, ``b256``, ``b4096`` (the closed loop ``team.step({})`` at B environments; any
``bB`` with B >= 1), ``parallel`` (``ReconParallelEnv()``, zero actions, 11 learners), ``vec``
(the SB3 VecEnv of the UAV task, 16 environments). ``bBxT`` (``b256x2``, ``b4096x2``) is the
closed loop on T threads with the parallel builds forced (``RECON_ENV_NUM_THREADS=T``,
``RECON_ENV_THREAD_POLICY=fixed``): the one-thread cases never run a parallel build, so a
change that slows only those is seen here alone. Compare numbers from one run only.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))  # _measure, beside this script

CASES = ("b1", "parallel", "b256", "b4096", "vec", "b256x2", "b4096x2")
_BATCHED = re.compile(r"b([1-9][0-9]*)(?:x([1-9][0-9]*))?")


def parse_case(case: str) -> tuple[str, int, int]:
    """(kind, environments, threads) of a case name: ``("batched", B, T)`` for ``bB`` (T = 1)
    and ``bBxT``, ``("parallel", 1, 1)``, ``("vec", 16, 1)``; ValueError for anything else."""
    if case in ("parallel", "vec"):
        return case, 1 if case == "parallel" else 16, 1
    m = _BATCHED.fullmatch(case)
    if m is None:
        raise ValueError(
            f"unknown case {case!r}: choose from parallel, vec, bB or bBxT (B environments "
            f"on T threads, whole numbers >= 1), for example {', '.join(CASES)}"
        )
    return "batched", int(m.group(1)), int(m.group(2) or 1)


def _stepper(case: str) -> tuple[Callable[[], Any], int]:
    """(one step, environments it advances) for ``case``, built as benchmarks/throughput.py
    builds it (its builders import recon_env from the tree under test)."""
    from _measure import build_batched, build_parallel, build_vec, timed_config

    kind, batch, _ = parse_case(case)
    if kind == "batched":
        return build_batched(timed_config(), batch), batch
    if kind == "parallel":
        return build_parallel(), 1
    return build_vec(timed_config(), batch), batch


def child(case: str, seconds: float, repeats: int) -> None:
    step, batch = _stepper(case)
    t0 = time.perf_counter()
    n = 0
    while time.perf_counter() - t0 < max(0.2, seconds / 2) or n < 20:  # warm-up
        step()
        n += 1
    per_call = (time.perf_counter() - t0) / n
    n = max(1, int(seconds / per_call))
    rates, cpu_rates = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            step()
        rates.append(batch * n / (time.perf_counter() - t0))
        cpu_rates.append(batch * n / max(time.process_time() - c0, 1e-9))
    out = {"median": statistics.median(rates), "best": max(rates)}
    out["cpu_median"], out["cpu_best"] = statistics.median(cpu_rates), max(cpu_rates)
    print(json.dumps(out))


def _run(tree: str, case: str, seconds: float, repeats: int) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree))
    threads = parse_case(case)[2]
    if threads > 1:  # the parallel builds forced on that many threads
        env.update(RECON_ENV_NUM_THREADS=str(threads), RECON_ENV_THREAD_POLICY="fixed")
    else:
        env.setdefault("RECON_ENV_NUM_THREADS", "1")
    cmd = [sys.executable, os.path.abspath(__file__), "--child", case]
    cmd += ["--seconds", str(seconds), "--repeats", str(repeats)]
    out = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _load() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", nargs="?")
    ap.add_argument("new", nargs="?")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--cases", default="b1,parallel")
    ap.add_argument("--seconds", type=float, default=0.3, help="wall time of one timed loop")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        child(a.child, a.seconds, a.repeats)
        return
    if not (a.old and a.new):
        ap.error("give the two trees: OLD_TREE NEW_TREE")
    cases = a.cases.split(",")
    for case in cases:
        try:
            parse_case(case)
        except ValueError as exc:  # one line, status 2
            print(f"ab_trees.py: error: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
    for tree in (a.old, a.new):  # compile or load every kernel once, untimed
        for case in cases:
            _run(tree, case, 0.05, 1)
    print(f"load before: {_load()}")
    res: dict[str, dict[str, list[dict[str, float]]]] = {c: {"old": [], "new": []} for c in cases}
    for r in range(a.rounds):
        for case in cases:
            order = ("old", "new") if r % 2 == 0 else ("new", "old")
            for which in order:
                tree = a.old if which == "old" else a.new
                res[case][which].append(_run(tree, case, a.seconds, a.repeats))
    print(f"load after: {_load()}")
    head = "".join(f"{h:>12}{'new/old':>8}" for h in ("median", "best", "cpu median", "cpu best"))
    print(f"{'case':<10}{'tree':<5}{head}")
    for case in cases:
        cols = {}
        for key, pick in (("median", statistics.median), ("best", max)):
            for prefix in ("", "cpu_"):
                cols[prefix + key] = {
                    w: pick(x[prefix + key] for x in res[case][w]) for w in ("old", "new")
                }
        for w in ("old", "new"):
            row = "".join(
                f"{c[w]:>12.0f}" + (f"{c['new'] / c['old']:>8.3f}" if w == "new" else " " * 8)
                for c in (cols["median"], cols["best"], cols["cpu_median"], cols["cpu_best"])
            )
            print(f"{case:<10}{w:<5}{row}")


if __name__ == "__main__":
    main()
