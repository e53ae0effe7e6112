"""Cold start of recon-env on a fresh numba cache, per API.

Run as ``python benchmarks/cold_start.py [--json PATH] [--warm] [--only STEP ...]``.

What a new machine, container or Ray worker pays before its first step: numba compiles every
kernel a path calls (``cache=True`` then stores it; later processes load it). Each measurement
runs in a fresh subprocess whose ``NUMBA_CACHE_DIR`` is a fresh temporary directory, so nothing
compiled before is reused, and times with ``time.perf_counter``:

- ``sequence``: the issue's four steps in one process, in order, each timed: ``import
  recon_env``, a 10-step ``recon_env.simulate``, one ``ReconParallelEnv`` reset + step, one
  step of a 64-environment SB3 VecEnv (``recon_env.envs.sb3.make_vec_env("uav", n_envs=64)``),
  plus the subprocess's whole wall time (interpreter start included). Target: <= 10 s total.
- per API alone (``--only`` picks some): each of ``simulate``, ``parallel_env``, ``vec_env``
  and ``batched`` (``BatchedTeam(cfg, 256, learners=())``, 20 ``team.step({})`` with
  ``RECON_ENV_THREAD_POLICY=fixed``: the parallel builds, which the adaptive policy compiles
  the first time it times them, after a few calls of a kernel and only when a core is free)
  in its own process on its own fresh cache, ``import recon_env`` included: what a user of
  only that API pays.
- per step, its wall time and (in parentheses) the process's CPU time during it;
- ``--warm``: the sequence again on the cache the first sequence filled (what every later
  process pays);
- ``--ahead``: every measurement of this tree also with ``RECON_ENV_COMPILE_AHEAD=1`` (the
  helper process of :mod:`recon_env.sim.kernels.ahead` compiling the step's kernels
  meanwhile), alternated with the runs without it (``RECON_ENV_COMPILE_AHEAD=0``, also the
  base's); the time waited for the helper's compilations is part of each step's time, and
  the child waits for its helper after the last step (not timed) and reports the helper's
  CPU time (``helper_cpu_s``), so that the next child starts on the same machine load.

The CPU time (user + system) of each child is reported beside its wall time: on shared
cores compilation waits for the CPU, and the CPU time is what it costs. Each child also
reports how many kernel specializations it compiled (numba dispatchers' ``signatures``
summed over :mod:`recon_env.sim.kernels`, both builds of every batched kernel). The load average
(``os.getloadavg``) is recorded before each child.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
APIS = ("simulate", "parallel_env", "vec_env", "batched")
TARGET_S = 10.0  # import, simulate, a ParallelEnv step, a VecEnv(64) step
FIRST_STEP_TARGET_S = 5.0  # import and the first ParallelEnv step alone
TOP_FUNCTIONS = 12  # functions listed by their compile time
WAITED = "(waiting for another process's compilation, then loading it)"
BATCHED_STEPS = 20


# ---------------------------------------------------------------------- the child
class _CpuClock:
    """The CPU seconds (``time.process_time``) of each function's own compilation, its
    callees' excluded, by ``module.qualname``: the compile time a busy machine distorts less
    than wall time (numba compiles on one thread, under its compiler lock)."""

    def __init__(self) -> None:
        self.per_function: dict[str, float] = {}
        self._stack: list[list[float]] = []

    def on_start(self, event: Any) -> None:
        self._stack.append([time.process_time(), 0.0])

    def on_end(self, event: Any) -> None:
        if not self._stack:
            return
        start, callees = self._stack.pop()
        spent = time.process_time() - start
        fn = event.data["dispatcher"].py_func
        name = f"{fn.__module__}.{fn.__qualname__}"
        self.per_function[name] = self.per_function.get(name, 0.0) + spent - callees
        if self._stack:
            self._stack[-1][1] += spent

    def listener(self) -> Any:
        import numba.core.event

        clock = self

        class Listener(numba.core.event.Listener):
            def on_start(self, event: Any) -> None:
                clock.on_start(event)

            def on_end(self, event: Any) -> None:
                clock.on_end(event)

        return Listener()


def _child(steps: Sequence[str]) -> dict[str, Any]:
    """Run ``steps`` in order in this process; seconds per step (import first, always), and
    the compilation inside each step, per function (:func:`recon_env.sim.kernels.compile_clock`;
    absent in a tree without it, as a baseline's)."""
    times: dict[str, float] = {}
    cpu: dict[str, float] = {}
    compile_s: dict[str, float] = {}
    per_function: dict[str, float] = {}
    t0, c0 = time.perf_counter(), time.process_time()
    import numpy as np

    import recon_env

    times["import"], cpu["import"] = time.perf_counter() - t0, time.process_time() - c0
    clock_of = getattr(recon_env.sim.kernels, "compile_clock", None)
    import numba.core.event

    cpu_clock = _CpuClock()
    numba.core.event.register("numba:compile", cpu_clock.listener())
    for name in steps:
        t0, c0 = time.perf_counter(), time.process_time()
        with clock_of() if clock_of is not None else contextlib.nullcontext() as clock:
            _run_step(name, recon_env, np)
        times[name], cpu[name] = time.perf_counter() - t0, time.process_time() - c0
        if clock is not None:  # compiling here, or waiting for the helper's compilation
            compile_s[name] = clock.total_s + clock.waited_s
            for fn, sec in clock.per_function.items():
                per_function[fn] = per_function.get(fn, 0.0) + sec
            if clock.waited_s > 0:
                per_function[WAITED] = per_function.get(WAITED, 0.0) + clock.waited_s
    out: dict[str, Any] = {"times": times, "cpu_times": cpu}
    out["helper_cpu_s"] = _wait_for_helper()
    out["specializations"] = _specializations()
    out["compile_cpu_per_function"] = cpu_clock.per_function
    if clock_of is not None:
        out["compile_s"], out["compile_per_function"] = compile_s, per_function
    return out


def _wait_for_helper() -> float | None:
    """Wait for the compile-ahead helper this process started, if any (after the timed
    steps); its CPU seconds, or None without one."""
    import resource

    ahead = getattr(
        getattr(sys.modules.get("recon_env.sim.kernels"), "ahead", None), "_started", []
    )
    if not ahead:
        return None
    for proc in ahead:
        with contextlib.suppress(Exception):
            proc.wait(timeout=600)
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run_step(name: str, recon_env: Any, np: Any) -> None:
    if name == "simulate":
        recon_env.simulate(steps=10, seed=0)
    elif name == "parallel_env":
        env = recon_env.ReconParallelEnv()
        env.reset(seed=0)
        env.step({a: env.action_space(a).sample() * 0 for a in env.agents})
    elif name == "vec_env":
        from recon_env.envs.sb3 import make_vec_env

        venv = make_vec_env("uav", n_envs=64, seed=0)
        venv.reset()
        venv.step(np.zeros((venv.num_envs, 1), dtype=np.float32))
    elif name == "batched":
        from recon_env.task.team import BatchedTeam

        team = BatchedTeam(recon_env.ReconConfig.paper(), 256, learners=())
        team.reset([np.random.default_rng(b) for b in range(256)])
        for _ in range(BATCHED_STEPS):
            team.step({})
    else:
        raise SystemExit(f"unknown step {name!r}")


def _specializations() -> dict[str, int]:
    """Compiled signatures per numba dispatcher of recon_env.sim.kernels (builds named apart)."""
    import numba

    from recon_env.sim import kernels as K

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


def run_child(
    steps: Sequence[str], cache_dir: str, tree: Path = ROOT, ahead: bool = False
) -> dict[str, Any]:
    """``steps`` in a fresh subprocess importing recon_env from ``tree``, on ``cache_dir``,
    with the compile-ahead helper (``ahead``) or without."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, RECON_ENV_COMPILE_AHEAD="01"[ahead])
    if list(steps) == ["batched"]:  # the parallel builds, whatever the load
        env["RECON_ENV_THREAD_POLICY"] = "fixed"
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(tree), env.get("PYTHONPATH")]))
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


def median_run(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The run of median ``total_s`` (the lower middle one of an even count), with the
    totals of all runs and the load average before each beside it."""
    ordered = sorted(runs, key=lambda r: r["total_s"])
    out = dict(ordered[(len(ordered) - 1) // 2])
    out["runs_total_s"] = [r["total_s"] for r in runs]
    out["runs_load"] = [r["load_before"] for r in runs]
    out["median_total_s"] = statistics.median(out["runs_total_s"])
    return out


def _fresh_cache(tmp: str, name: str) -> str:
    """A new directory below ``tmp`` (mode 0700, this user's) for one child's numba cache."""
    return tempfile.mkdtemp(prefix=name + "-", dir=tmp)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", metavar="PATH", help="write all results as JSON to PATH")
    p.add_argument("--warm", action="store_true", help="also time the sequence on a warm cache")
    p.add_argument("--only", nargs="*", choices=APIS, help="per-API runs to make (default all)")
    p.add_argument("--no-sequence", action="store_true", help="skip the four-step sequence")
    p.add_argument(
        "--repeat", type=int, default=1, metavar="N", help="runs of each measurement (median)"
    )
    p.add_argument(
        "--base",
        metavar="TREE",
        help="another checkout (a baseline) measured the same way, alternating with this one",
    )
    p.add_argument(
        "--ahead",
        action="store_true",
        help="also measure this tree with RECON_ENV_COMPILE_AHEAD=1, alternated",
    )
    p.add_argument("--child", nargs="*", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child is not None:
        print(json.dumps(_child(args.child)))
        return {}
    if args.repeat < 1:
        p.error(f"--repeat must be at least 1, not {args.repeat}")
    if args.base is not None and not (
        args.base and (Path(args.base) / "recon_env" / "__init__.py").is_file()
    ):
        p.error(f"--base {args.base!r}: not a checkout of recon-env (no recon_env/__init__.py)")
    trees = {"this": ROOT}
    if args.base is not None:
        trees = {"base": Path(args.base).resolve(), "this": ROOT}
    if args.ahead:
        trees["ahead"] = ROOT
    seq_steps = ["simulate", "parallel_env", "vec_env"]
    apis = APIS if args.only is None else args.only
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {t: {} for t in trees}
    # a compile-ahead helper may still be writing a cache when the last child ends
    with tempfile.TemporaryDirectory(prefix="recon-cold-", ignore_cleanup_errors=True) as tmp:
        for rep in range(args.repeat):
            order = list(trees.items())
            if rep % 2:  # alternate which tree goes first
                order.reverse()
            for label, tree in order:
                ahead = label == "ahead"
                if not args.no_sequence:
                    cache = _fresh_cache(tmp, "sequence")
                    run = run_child(seq_steps, cache, tree, ahead)
                    runs[label].setdefault("sequence", []).append(run)
                    if args.warm:
                        warm = run_child(seq_steps, cache, tree, ahead)
                        runs[label].setdefault("sequence_warm", []).append(warm)
                for api in apis:
                    run = run_child([api], _fresh_cache(tmp, api), tree, ahead)
                    runs[label].setdefault(api, []).append(run)
    results: dict[str, Any] = {"cpu_count": os.cpu_count(), "target_s": TARGET_S}
    results["first_step_target_s"] = FIRST_STEP_TARGET_S
    results["repeat"] = args.repeat
    for label, tree in trees.items():
        part = results if label == "this" else results.setdefault(label, {"tree": str(tree)})
        measured = {name: median_run(r) for name, r in runs[label].items()}
        if "sequence" in measured:
            part["sequence"] = measured.pop("sequence")
            part["sequence"]["met"] = part["sequence"]["median_total_s"] <= TARGET_S
        if "sequence_warm" in measured:
            part["sequence_warm"] = measured.pop("sequence_warm")
        part["alone"] = measured
    print(format_report(results))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
            f.write("\n")
    return results


def _row(name: str, r: dict[str, Any]) -> str:
    t = r["times"]
    c = r["cpu_times"]
    comp = r.get("compile_s", {})

    def step(k: str) -> str:
        extra = f", {comp[k]:.2f} compiling" if k in comp else ""
        return f"{k} {t[k]:.2f} ({c[k]:.2f} CPU{extra})"

    api = ", ".join(step(k) for k in t if k != "import")
    total = f"{r['total_s']:.2f}"
    if len(r.get("runs_total_s", ())) > 1:
        runs = ", ".join(f"{v:.2f}" for v in r["runs_total_s"])
        loads = ", ".join(f"{v:.2f}" for v in r["runs_load"])
        total = f"{r['median_total_s']:.2f} (runs {runs}; loads {loads})"
    return (
        f"| {name} | {t['import']:.2f} | {api} | {total} | {r['wall_s']:.2f} "
        f"| {r['cpu_s']:.2f} | {sum(r['specializations'].values())} | {r['load_before']:.2f} |"
    )


def _first_step(part: dict[str, Any]) -> float | None:
    """``import recon_env`` plus the first ParallelEnv reset and step, alone (median)."""
    r = part.get("alone", {}).get("parallel_env")
    return None if r is None else r.get("median_total_s", r["total_s"])


def _base_run(base: dict[str, Any], title: str) -> dict[str, Any] | None:
    if title == "the sequence":
        return base.get("sequence")
    return base.get("alone", {}).get(title.removesuffix(" alone"))


def _per_function_lines(
    title: str, run: dict[str, Any] | None, base: dict[str, Any], key: str
) -> list[str]:
    """The compile time of ``run`` per function (its callees excluded), the largest first,
    with the base's beside it when one was measured."""
    per_function = (run or {}).get("compile_per_function")
    if not per_function:
        return []
    other = (_base_run(base, key) or {}).get("compile_per_function")
    cpu = run.get("compile_cpu_per_function", {})
    base_cpu = (_base_run(base, key) or {}).get("compile_cpu_per_function", {})
    head = "| function | compile [s] | CPU [s] |" + (
        " base [s] | base CPU [s] |" if other is not None else ""
    )
    lines = ["", f"Compilation of {title}, per function (its callees excluded):", "", head]
    lines.append("|---|---|---|" + ("---|---|" if other is not None else ""))
    ranked = sorted(per_function.items(), key=lambda kv: -kv[1])
    shown, rest = ranked[:TOP_FUNCTIONS], ranked[TOP_FUNCTIONS:]

    def cells(names: set[str]) -> str:
        own = f" {sum(cpu.get(n, 0.0) for n in names):.2f} |"
        if other is None:
            return own
        wall = sum(v for n, v in other.items() if n in names)
        return own + f" {wall:.2f} | {sum(base_cpu.get(n, 0.0) for n in names):.2f} |"

    lines += [f"| {name} | {sec:.2f} |{cells({name})}" for name, sec in shown]
    if rest:
        names = {n for n, _ in rest}
        lines.append(f"| {len(rest)} others | {sum(sec for _, sec in rest):.2f} |{cells(names)}")
    total = sum(run["compile_s"].values())
    base_total = (_base_run(base, key) or {}).get("compile_s")
    tail = f" {sum(cpu.values()):.2f} |"
    if other is not None:
        tail += f" {sum((base_total or {}).values()):.2f} | {sum(base_cpu.values()):.2f} |"
    lines.append(f"| all (the outermost compilations and the waits) | {total:.2f} |{tail}")
    return lines


def format_report(results: dict[str, Any]) -> str:
    lines = [f"Cold start on a fresh numba cache ({results['cpu_count']} CPUs)", ""]
    lines.append(
        "| run | import [s] | API steps [s] | total in process [s] | process wall [s] "
        "| process CPU [s] | kernels | load |"
    )
    lines.append("|---|---|---|---|---|---|---|---|")
    parts = [("", results)]
    if "base" in results:
        parts.insert(0, ("base: ", results["base"]))
    if "ahead" in results:
        parts.append(("ahead: ", results["ahead"]))
    for prefix, part in parts:
        if "sequence" in part:
            lines.append(_row(prefix + "sequence (cold)", part["sequence"]))
            if "sequence_warm" in part:
                lines.append(_row(prefix + "sequence (warm cache)", part["sequence_warm"]))
        for api, r in part.get("alone", {}).items():
            lines.append(_row(f"{prefix}{api} alone (cold)", r))
    seq = results.get("sequence")
    measured = [("the sequence", seq)] + [
        (f"{api} alone", r) for api, r in results.get("alone", {}).items()
    ]
    for title, run in measured:  # the split per kernel of every run of this tree
        lines += _per_function_lines(title, run, results.get("base", {}), title)
    if seq is not None:
        total = seq.get("median_total_s", seq["total_s"])
        met = "met" if total <= TARGET_S else "**not met**"
        lines += ["", f"Target: sequence <= {TARGET_S:g} s: {total:.2f} s, {met}"]
        if "base" in results and "sequence" in results["base"]:
            b = results["base"]["sequence"]
            btotal = b.get("median_total_s", b["total_s"])
            lines.append(f"  base {btotal:.2f} s: this / base = {total / btotal:.2f}")
    first = _first_step(results)
    if first is not None:
        met = "met" if first <= FIRST_STEP_TARGET_S else "**not met**"
        lines.append(
            f"Target: import + first ParallelEnv step <= {FIRST_STEP_TARGET_S:g} s: "
            f"{first:.2f} s, {met}"
        )
        base_first = _first_step(results.get("base", {}))
        if base_first is not None:
            lines.append(f"  base {base_first:.2f} s: this / base = {first / base_first:.2f}")
    lines += _ahead_lines(results)
    return "\n".join(lines)


def _ahead_lines(results: dict[str, Any]) -> list[str]:
    """Each measurement with the compile-ahead helper against the same without it (wall and
    CPU time in the process; the helper's CPU time beside)."""
    ahead = results.get("ahead")
    if not ahead:
        return []
    pairs = [("sequence", results.get("sequence"), ahead.get("sequence"))]
    pairs += [
        (api, r, ahead.get("alone", {}).get(api)) for api, r in results.get("alone", {}).items()
    ]
    lines = ["", "Compiling ahead (RECON_ENV_COMPILE_AHEAD=1) against without:"]
    for name, off, on in pairs:
        if not off or not on:
            continue
        t_off = off.get("median_total_s", off["total_s"])
        t_on = on.get("median_total_s", on["total_s"])
        helper = on.get("helper_cpu_s")
        helper_text = "no helper started" if helper is None else f"helper CPU {helper:.2f} s"
        lines.append(
            f"  {name}: {t_on:.2f} s against {t_off:.2f} s (ahead / without = "
            f"{t_on / t_off:.2f}); CPU {on['cpu_s']:.2f} s (the helper's included) against "
            f"{off['cpu_s']:.2f} s, "
            f"{helper_text}; loads {on['load_before']:.2f} / {off['load_before']:.2f}"
        )
    return lines


if __name__ == "__main__":
    main()
