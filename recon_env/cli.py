"""Command line: ``recon-env simulate --preset paper --seed 0 --out DIR``.

Runs one closed-loop episode on the reference controllers, writes the figures of
:mod:`recon_env.eval.plots` and ``summary.json`` (config, seed, metrics, files, wall time) into
``--out`` and prints a short summary. ``--set key=value`` (repeatable) overrides any
:class:`~recon_env.sim.config.ReconConfig` field, parsed by the field's declared type
(:mod:`recon_env.eval.overrides`). ``recon-env render`` records an episode as a GIF/MP4;
``recon-env benchmark`` is :mod:`recon_env.eval.benchmark.command`; ``recon-env --version`` prints
the version (:data:`recon_env.__version__`).

Exit codes: 0 success, 2 usage error (unknown option or field, a value that does not parse or
that ReconConfig rejects, an ``--out`` that cannot be written) or a batch too large for the
memory (the core's ``MemoryError``, before anything is written), reported on one line of
stderr; 1 without a message when the reader of stdout closes it early (``recon-env ... |
head -1``; the outputs are written in full).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import recon_env
from recon_env.eval.benchmark.command import add_parser as add_benchmark_parser
from recon_env.eval.benchmark.command import cli_main as benchmark_main
from recon_env.eval.metrics import json_safe
from recon_env.eval.overrides import (
    UsageError,
    build_config,
    check_output_dir,
    check_output_file,
    int_at_least,
    parse_overrides,
    parse_value,
)
from recon_env.sim.config import ReconConfig
from recon_env.sim.threads import EnvVarError

__all__ = ["COMMANDS", "PRESETS", "UsageError", "build_parser", "main", "parse_value"]

PRESETS: dict[str, Callable[..., ReconConfig]] = {
    "paper": ReconConfig.paper,
}
_seed = int_at_least(0)
_count = int_at_least(1)
COMPILE_SHOWN_S = 0.05  # less compilation than this (a warm cache) is not reported apart


# ---------------------------------------------------------------------------- output
def _fmt(value: Any, spec: str, unit: str = "") -> str:
    if value is None:
        return "n/a"
    return f"{value:{spec}}{unit}"


def _timing(wall: float, compile_s: float, cached: bool) -> str:
    """What the run's time went to: "simulated in Y s", with the kernels' first compilation
    apart when there was one ("compiled the kernels in X s (cached for later runs), ...")."""
    if compile_s < COMPILE_SHOWN_S:
        return f"simulated in {wall:.2f} s"
    where = "cached for later runs" if cached else "not cached: no usable cache directory"
    sim = wall - compile_s
    return f"compiled the kernels in {compile_s:.1f} s ({where}), simulated in {sim:.2f} s"


def _print_summary(
    m: dict[str, Any],
    n_uav: int,
    out_dir: Path,
    wall: float,
    file=None,
    *,
    compile_s: float = 0.0,
    cached: bool = True,
) -> None:
    file = sys.stdout if file is None else file
    if n_uav == 0:  # metrics.uav_centroid_error reports zeros without UAVs; say n/a instead
        m = {**m, "uav_centroid_error_median": None, "uav_centroid_error_final": None}
    if m["ugv_converged"]:
        conv = str(m["ugv_convergence_step"])
    else:  # the step is the episode's last: the spread was still above the threshold
        conv = f"did not converge within {m['steps']} steps"
    lines = [
        f"seed {m['seed']}, {m['steps']} steps, {_timing(wall, compile_s, cached)}",
        f"  UGV velocity convergence step (spread < 3 % of peak): {conv}",
        f"  min UGV distance:         {_fmt(m['ugv_min_distance'], '.4f', ' m')}",
        f"  UAV on-orbit fraction:    {_fmt(m['uav_on_orbit_fraction'], '.1%')} "
        "(within 5 cm, last 1000 steps)",
        f"  UAV centroid error:       {_fmt(m['uav_centroid_error_median'], '.4f', ' m')} "
        f"median, {_fmt(m['uav_centroid_error_final'], '.4f', ' m')} final",
        f"  min UAV separation:       {_fmt(m['uav_min_separation'], '.4f', ' m')}",
        f"output: {out_dir}",
    ]
    print("\n".join(lines), file=file)


# ---------------------------------------------------------------------------- commands
def _add_episode_arguments(
    parser: argparse.ArgumentParser, *, seed_help: str, steps_help: str, set_help: str
) -> None:
    """--preset, --seed, --steps and --set KEY=VALUE of a command that runs an episode."""
    parser.add_argument(
        "--preset", choices=sorted(PRESETS), default="paper", help="(default: paper)"
    )
    parser.add_argument("--seed", type=_seed, default=None, help=seed_help)
    parser.add_argument("--steps", type=_count, default=None, help=steps_help)
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help=set_help
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="recon-env", description="UGV/UAV reconnaissance team simulator (docs/model.md)."
    )
    parser.add_argument("--version", action="version", version=f"recon-env {recon_env.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sim = sub.add_parser(
        "simulate",
        help="run one episode on the reference controllers, write figures and summary.json",
        description="Run one closed-loop episode on the reference controllers and write the "
        "figures and summary.json into --out.",
    )
    _add_episode_arguments(
        sim,
        seed_help="RNG seed (default: fresh entropy, recorded)",
        steps_help="episode length K (default: preset's)",
        set_help="override a ReconConfig field (repeatable), e.g. --set a=0 --set d=0.3,0.6",
    )
    sim.add_argument("--out", type=Path, required=True, help="output directory (created)")
    sim.add_argument("--no-progress", action="store_true", help="no progress bar")
    sim.add_argument(
        "--no-figures", action="store_true", help="write summary.json only (faster sweeps)"
    )
    ren = sub.add_parser(
        "render",
        help="record an episode of the reference team as a GIF (or MP4 with ffmpeg)",
        description="Run the PettingZoo environment with both groups on their reference "
        "controllers and write every --every-th rgb_array frame into --out (.gif or .mp4).",
    )
    _add_episode_arguments(
        ren,
        seed_help="RNG seed (default: fresh)",
        steps_help="episode length K",
        set_help="override a ReconConfig field (repeatable)",
    )
    ren.add_argument("--every", type=_count, default=20, help="frame every N steps")
    ren.add_argument("--fps", type=_count, default=25, help="frames per second")
    ren.add_argument("--out", type=Path, required=True, help="output file, .gif or .mp4")
    ren.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_benchmark_parser(sub)  # recon-env benchmark (recon_env.eval.benchmark)
    return parser


def _episode_config(args: argparse.Namespace) -> tuple[ReconConfig, int]:
    """The configuration (--preset, --set, --steps) and the seed (--seed, else fresh) of a
    command that runs an episode."""
    from recon_env.task.seeding import resolve_seed

    overrides = parse_overrides(args.overrides)
    if args.steps is not None:
        overrides["episode_steps"] = args.steps
    return build_config(PRESETS[args.preset], overrides), resolve_seed(args.seed)


def cmd_render(args: argparse.Namespace) -> int:
    from recon_env.envs.environment import ReconParallelEnv
    from recon_env.eval.render import save_animation

    if args.out.suffix.lower() not in (".gif", ".mp4"):
        raise UsageError(f"--out must end in .gif or .mp4, got {args.out}")
    check_output_file(args.out)
    config, seed = _episode_config(args)
    env = ReconParallelEnv(config, learners=(), render_mode="rgb_array")
    env.reset(seed=seed)
    frames = [env.render()]
    steps = config.episode_steps
    bar = None
    if not args.no_progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc="render", unit="step", leave=False)
    for k in range(1, steps + 1):
        env.step({})
        if k % args.every == 0 or k == steps:
            frames.append(env.render())
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    try:
        save_animation(frames, str(args.out), fps=args.fps)
    except RuntimeError as exc:
        raise UsageError(str(exc)) from None
    print(f"seed {seed}: {len(frames)} frames of {steps} steps written to {args.out}")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from recon_env.eval import metrics, plots
    from recon_env.eval.rollout import simulate
    from recon_env.sim import kernels

    check_output_dir(args.out)
    config, seed = _episode_config(args)

    t0 = time.perf_counter()
    with kernels.compile_clock() as clock:  # a fresh cache compiles first: reported apart
        rollout = simulate(config, seed=seed, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    summary_metrics = metrics.summarize(rollout)

    out_dir: Path = args.out
    out_dir.mkdir(parents=True, exist_ok=True)
    t1 = time.perf_counter()
    paths = [] if args.no_figures else plots.save_all(rollout, out_dir)
    plot_wall = time.perf_counter() - t1
    summary = {
        "command": "simulate",
        "preset": args.preset,
        "overrides": args.overrides,
        "config": dataclasses.asdict(config),
        "seed": seed,
        "steps": rollout.steps,
        "metrics": summary_metrics,
        "files": [p.name for p in paths] + ["summary.json"],
        "wall_time_s": wall,
        "compile_time_s": clock.total_s + clock.waited_s,  # waits for a helper's included
        "plot_time_s": plot_wall,
    }
    text = json.dumps(json_safe(summary), indent=2, allow_nan=False)
    (out_dir / "summary.json").write_text(text + "\n", encoding="utf-8")
    _print_summary(
        summary_metrics,
        config.n_uav,
        out_dir,
        wall,
        compile_s=clock.total_s + clock.waited_s,
        cached=kernels.CACHE_DIR is not None,
    )
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "simulate": cmd_simulate,
    "render": cmd_render,
    "benchmark": benchmark_main,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``recon-env``; returns the process exit code."""
    try:
        return _main(argv)
    except BrokenPipeError:  # the reader left (`recon-env ... | head -1`): exit quietly
        _silence_stdout()
        return 1


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits on --help (0) and on usage errors (2)
        sys.stdout.flush()  # a closed pipe shows here, inside main's handler
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    try:
        code = COMMANDS[args.command](args)
        sys.stdout.flush()
        return code
    except UsageError as exc:
        print(f"recon-env {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except EnvVarError as exc:  # an unusable RECON_ENV_* variable, named with its value
        print(f"recon-env {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError as exc:  # the core's estimate (or an allocation) exceeds the memory
        reason = str(exc) or "out of memory"
        print(f"recon-env {args.command}: error: {reason}", file=sys.stderr)
        return 2


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush of what is left in
    its buffer does not fail again (Python's recipe for a closed pipe, docs of the signal
    module)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # not a real file (captured, replaced)
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


if __name__ == "__main__":
    raise SystemExit(main())
