"""Cold start of recon-env on a fresh numba cache, per API.

Run as ``python benchmarks/cold_start.py [--json PATH] [--warm] [--only STEP ...]``.

What a new machine, container or Ray worker pays before its first step: numba compiles every
kernel a path calls (``cache=True`` then stores it; later processes load it). Each measurement
runs in a fresh subprocess whose ``NUMBA_CACHE_DIR`` is a fresh temporary directory, so nothing
compiled before is reused, and times with ``time.perf_counter``:

- ``sequence``: the issue's four steps in one process, in order, each timed: ``import
  recon_env``, a 10-step ``recon_env.simulate``, one ``ReconParallelEnv`` reset + step, one
  step of a 64-environment SB3 VecEnv (``recon_env.sb3.make_vec_env("uav", n_envs=64)``),
  plus the subprocess's whole wall time (interpreter start included). Target: <= 10 s total.
- per API alone (``--only`` picks some): each of ``simulate``, ``parallel_env``, ``vec_env``
  and ``batched`` (``BatchedTeam(cfg, 256, learners=())``, 20 ``team.step({})`` with
  ``RECON_ENV_THREAD_POLICY=fixed``: the parallel builds, which the adaptive policy compiles
  the first time it times them, after a few calls of a kernel and only when a core is free)
  in its own process on its own fresh cache, ``import recon_env`` included: what a user of
  only that API pays.
- per step, its wall time and (in parentheses) the process's CPU time during it;
- ``--warm``: the sequence again on the cache the first sequence filled (what every later
  process pays).

The CPU time (user + system) of each child is reported beside its wall time: on shared
cores compilation waits for the CPU, and the CPU time is what it costs. Each child also
reports how many kernel specializations it compiled (numba dispatchers' ``signatures``
summed over :mod:`recon_env.kernels`, both builds of every batched kernel). The load average
(``os.getloadavg``) is recorded before each child.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
APIS = ("simulate", "parallel_env", "vec_env", "batched")
TARGET_S = 10.0
BATCHED_STEPS = 20


# ---------------------------------------------------------------------- the child
def _child(steps: Sequence[str]) -> dict[str, Any]:
    """Run ``steps`` in order in this process; seconds per step (import first, always)."""
    times: dict[str, float] = {}
    cpu: dict[str, float] = {}
    t0, c0 = time.perf_counter(), time.process_time()
    import numpy as np

    import recon_env

    times["import"], cpu["import"] = time.perf_counter() - t0, time.process_time() - c0
    for name in steps:
        t0, c0 = time.perf_counter(), time.process_time()
        if name == "simulate":
            recon_env.simulate(steps=10, seed=0)
        elif name == "parallel_env":
            env = recon_env.ReconParallelEnv()
            env.reset(seed=0)
            env.step({a: env.action_space(a).sample() * 0 for a in env.agents})
        elif name == "vec_env":
            from recon_env.sb3 import make_vec_env

            venv = make_vec_env("uav", n_envs=64, seed=0)
            venv.reset()
            venv.step(np.zeros((venv.num_envs, 1), dtype=np.float32))
        elif name == "batched":
            from recon_env.team import BatchedTeam

            team = BatchedTeam(recon_env.ReconConfig.paper(), 256, learners=())
            team.reset([np.random.default_rng(b) for b in range(256)])
            for _ in range(BATCHED_STEPS):
                team.step({})
        else:
            raise SystemExit(f"unknown step {name!r}")
        times[name], cpu[name] = time.perf_counter() - t0, time.process_time() - c0
    return {"times": times, "cpu_times": cpu, "specializations": _specializations()}


def _specializations() -> dict[str, int]:
    """Compiled signatures per numba dispatcher of recon_env.kernels (builds named apart)."""
    import numba

    from recon_env import kernels as K

    out: dict[str, int] = {}
    for name, obj in vars(K).items():
        builds = {"": obj}
        if hasattr(obj, "serial") and hasattr(obj, "parallel"):
            builds = {".serial": obj.serial, ".parallel": obj.parallel}
        for suffix, d in builds.items():
            if isinstance(d, numba.core.registry.CPUDispatcher) and d.signatures:
                out[name + suffix] = len(d.signatures)
    return out


# ---------------------------------------------------------------------- the parent
def _children_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_child(steps: Sequence[str], cache_dir: str) -> dict[str, Any]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    if list(steps) == ["batched"]:  # the parallel builds, whatever the load
        env["RECON_ENV_THREAD_POLICY"] = "fixed"
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    load = os.getloadavg()[0]
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, __file__, "--child", *steps],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    wall = time.perf_counter() - t0
    cpu = _children_cpu() - cpu0
    if proc.returncode != 0:
        raise RuntimeError(f"child {steps} failed:\n{proc.stderr[-4000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["wall_s"] = wall
    out["cpu_s"] = cpu  # user + system CPU time of the child: less distorted by load than wall
    out["load_before"] = load
    out["total_s"] = sum(out["times"].values())
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", metavar="PATH", help="write all results as JSON to PATH")
    p.add_argument("--warm", action="store_true", help="also time the sequence on a warm cache")
    p.add_argument("--only", nargs="*", choices=APIS, help="per-API runs to make (default all)")
    p.add_argument("--no-sequence", action="store_true", help="skip the four-step sequence")
    p.add_argument("--child", nargs="*", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child is not None:
        print(json.dumps(_child(args.child)))
        return {}
    results: dict[str, Any] = {"cpu_count": os.cpu_count(), "target_s": TARGET_S}
    with tempfile.TemporaryDirectory(prefix="recon-cold-") as tmp:
        if not args.no_sequence:
            cache = os.path.join(tmp, "sequence")
            seq = run_child(["simulate", "parallel_env", "vec_env"], cache)
            seq["met"] = seq["total_s"] <= TARGET_S
            results["sequence"] = seq
            if args.warm:
                results["sequence_warm"] = run_child(["simulate", "parallel_env", "vec_env"], cache)
        results["alone"] = {}
        for api in APIS if args.only is None else args.only:
            results["alone"][api] = run_child([api], os.path.join(tmp, api))
    print(format_report(results))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
            f.write("\n")
    return results


def format_report(results: dict[str, Any]) -> str:
    lines = [f"Cold start on a fresh numba cache ({results['cpu_count']} CPUs)", ""]
    lines.append(
        "| run | import [s] | API steps [s] | total in process [s] | process wall [s] "
        "| process CPU [s] | kernels | load |"
    )
    lines.append("|---|---|---|---|---|---|---|---|")

    def row(name: str, r: dict[str, Any]) -> None:
        t = r["times"]
        c = r["cpu_times"]
        api = ", ".join(f"{k} {v:.2f} ({c[k]:.2f} CPU)" for k, v in t.items() if k != "import")
        lines.append(
            f"| {name} | {t['import']:.2f} | {api} | {r['total_s']:.2f} | {r['wall_s']:.2f} "
            f"| {r['cpu_s']:.2f} | {sum(r['specializations'].values())} | {r['load_before']:.2f} |"
        )

    if "sequence" in results:
        row("sequence (cold)", results["sequence"])
        if "sequence_warm" in results:
            row("sequence (warm cache)", results["sequence_warm"])
    for api, r in results.get("alone", {}).items():
        row(f"{api} alone (cold)", r)
    if "sequence" in results:
        seq = results["sequence"]
        met = "met" if seq["met"] else "**not met**"
        lines.append("")
        lines.append(f"Target: sequence <= {TARGET_S:g} s: {seq['total_s']:.2f} s, {met}")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
