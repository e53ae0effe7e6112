"""Command line: ``recon-env simulate --preset paper --seed 0 --out DIR``.

Runs one closed-loop episode on the reference controllers, writes the figures of
:mod:`recon_env.plots` and ``summary.json`` (config, seed, metrics, files, wall time) into
``--out`` and prints a short summary. ``--set key=value`` (repeatable) overrides any
:class:`~recon_env.config.ReconConfig` field; the value is parsed by the field's declared type:

- ``int``, ``float``, ``str``; ``bool``: true/false, 1/0, yes/no, on/off;
- ``X | None``: ``none`` gives None;
- tuples: comma-separated (``d=0.3,0.6``, ``ugv_pos_range=-2,2``, ``tdma_order=2,0,1``); an
  empty value is the empty tuple (``d=`` together with ``n_uav=0`` gives no UAVs);
- nested tuples (``adjacency``): rows separated by ``;``, e.g. ``adjacency=0,1;1,0``;
- a union tries its alternatives in turn, ``str`` last (``tdma_order=ascending``).

Exit codes: 0 success, 2 usage error (unknown option or field, value that does not parse or
that ReconConfig rejects).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from recon_env.config import ReconConfig
from recon_env.metrics import json_safe

PRESETS: dict[str, Callable[..., ReconConfig]] = {
    "paper": ReconConfig.paper,
}

_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}


class UsageError(Exception):
    """A command-line value that cannot be used; reported on one line, exit code 2."""


# ---------------------------------------------------------------------------- value parsing
def _split_top(text: str, sep: str) -> list[str]:
    """Split ``text`` on ``sep`` outside brackets: ``"A | B[C, D] | None"`` on ``|`` (the
    alternatives of a union), ``"int, tuple[float, float]"`` on ``,`` (tuple arguments)."""
    parts, depth, start = [], 0, 0
    for pos, ch in enumerate(text):
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == sep and depth == 0:
            parts.append(text[start:pos].strip())
            start = pos + 1
    parts.append(text[start:].strip())
    return parts


def _parse_scalar(kind: str, text: str) -> Any:
    text = text.strip()
    if kind == "int":
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"expected an integer, got {text!r}") from None
    if kind == "float":
        try:
            return float(text)
        except ValueError:
            raise ValueError(f"expected a number, got {text!r}") from None
    if kind == "bool":
        low = text.lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise ValueError(f"expected true/false (1/0, yes/no, on/off), got {text!r}")
    if kind == "str":
        return text
    if kind == "None":
        if text.lower() == "none":
            return None
        raise ValueError(f"expected none, got {text!r}")
    raise ValueError(f"cannot parse a value of type {kind}")


def parse_value(annotation: str, text: str) -> Any:
    """Parse ``text`` as a value of the annotation string ``annotation`` (see module doc)."""
    alternatives = _split_top(annotation, "|")
    if len(alternatives) > 1:
        # Try the specific alternatives first: "none" -> None, then tuples/numbers, str last.
        order = sorted(alternatives, key=lambda a: {"None": 0, "str": 2}.get(a, 1))
        errors = []
        for alt in order:
            try:
                return parse_value(alt, text)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError("; ".join(errors))
    kind = alternatives[0]
    match = re.fullmatch(r"tuple\[(.*)\]", kind)
    if match is None:
        return _parse_scalar(kind, text)
    args = _split_top(match.group(1), ",")
    nested = args[0].startswith("tuple[")
    sep = ";" if nested else ","
    text = text.strip()
    items = [] if text == "" else text.split(sep)
    if len(args) == 2 and args[1] == "...":
        return tuple(parse_value(args[0], item) for item in items)
    if len(items) != len(args):
        raise ValueError(f"expected {len(args)} values separated by {sep!r}, got {text!r}")
    return tuple(parse_value(a, item) for a, item in zip(args, items, strict=True))


def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``["key=value", ...]`` -> ReconConfig keyword overrides (raises :class:`UsageError`)."""
    fields = {f.name: f for f in dataclasses.fields(ReconConfig) if f.init}
    out: dict[str, Any] = {}
    for pair in pairs:
        key, eq, text = pair.partition("=")
        key = key.strip()
        if not eq or not key:
            raise UsageError(f"--set {pair!r}: expected key=value")
        if key not in fields:
            raise UsageError(
                f"--set {key}: unknown ReconConfig field; valid fields: "
                + ", ".join(sorted(fields))
            )
        annotation = fields[key].type
        if not isinstance(annotation, str):  # a real type object (no postponed annotations)
            annotation = getattr(annotation, "__name__", str(annotation))
        try:
            out[key] = parse_value(annotation, text)
        except ValueError as exc:
            raise UsageError(f"--set {key}={text}: {exc} (field type {annotation})") from None
    return out


def build_config(preset: str, overrides: dict[str, Any]) -> ReconConfig:
    """The preset with the overrides applied; ReconConfig's errors become :class:`UsageError`."""
    try:
        return PRESETS[preset](**overrides)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"--set: {exc}") from None


# ---------------------------------------------------------------------------- output
def _fmt(value: Any, spec: str, unit: str = "") -> str:
    if value is None:
        return "n/a"
    return f"{value:{spec}}{unit}"


def _print_summary(m: dict[str, Any], n_uav: int, out_dir: Path, wall: float, file=None) -> None:
    file = sys.stdout if file is None else file
    if n_uav == 0:  # metrics.uav_centroid_error reports zeros without UAVs; say n/a instead
        m = {**m, "uav_centroid_error_median": None, "uav_centroid_error_final": None}
    lines = [
        f"seed {m['seed']}, {m['steps']} steps, simulated in {wall:.2f} s",
        f"  UGV velocity convergence step (spread < 3 % of peak): {m['ugv_convergence_step']}",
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
def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="recon-env", description="UGV/UAV reconnaissance team simulator (MODEL.md)."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sim = sub.add_parser(
        "simulate",
        help="run one episode on the reference controllers, write figures and summary.json",
        description="Run one closed-loop episode on the reference controllers and write the "
        "figures and summary.json into --out.",
    )
    sim.add_argument("--preset", choices=sorted(PRESETS), default="paper", help="(default: paper)")
    sim.add_argument(
        "--seed", type=_seed, default=None, help="RNG seed (default: fresh entropy, recorded)"
    )
    sim.add_argument(
        "--steps", type=_positive_int, default=None, help="episode length K (default: preset's)"
    )
    sim.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a ReconConfig field (repeatable), e.g. --set a=0 --set d=0.3,0.6",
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
    ren.add_argument("--preset", choices=sorted(PRESETS), default="paper", help="(default: paper)")
    ren.add_argument("--seed", type=_seed, default=None, help="RNG seed (default: fresh)")
    ren.add_argument("--steps", type=_positive_int, default=None, help="episode length K")
    ren.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a ReconConfig field (repeatable)",
    )  # fmt: skip
    ren.add_argument("--every", type=_positive_int, default=20, help="frame every N steps")
    ren.add_argument("--fps", type=_positive_int, default=25, help="frames per second")
    ren.add_argument("--out", type=Path, required=True, help="output file, .gif or .mp4")
    ren.add_argument("--no-progress", action="store_true", help="no progress bar")
    from recon_env.benchmark import add_parser as add_benchmark_parser

    add_benchmark_parser(sub)  # recon-env benchmark (recon_env.benchmark)
    return parser


def cmd_render(args: argparse.Namespace) -> int:
    from recon_env.environment import ReconParallelEnv
    from recon_env.render import save_animation
    from recon_env.rollout import resolve_seed

    if args.out.suffix.lower() not in (".gif", ".mp4"):
        raise UsageError(f"--out must end in .gif or .mp4, got {args.out}")
    overrides = parse_overrides(args.overrides)
    if args.steps is not None:
        overrides["episode_steps"] = args.steps
    config = build_config(args.preset, overrides)
    seed = resolve_seed(args.seed)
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
    from recon_env import metrics, plots
    from recon_env.rollout import resolve_seed, simulate

    overrides = parse_overrides(args.overrides)
    if args.steps is not None:
        overrides["episode_steps"] = args.steps
    config = build_config(args.preset, overrides)
    seed = resolve_seed(args.seed)

    t0 = time.perf_counter()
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
        "plot_time_s": plot_wall,
    }
    text = json.dumps(json_safe(summary), indent=2, allow_nan=False)
    (out_dir / "summary.json").write_text(text + "\n", encoding="utf-8")
    _print_summary(summary_metrics, config.n_uav, out_dir, wall)
    return 0


def cmd_benchmark(args: argparse.Namespace) -> int:
    from recon_env.benchmark import cli_main

    return cli_main(args)


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "simulate": cmd_simulate,
    "render": cmd_render,
    "benchmark": cmd_benchmark,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``recon-env``; returns the process exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits on --help (0) and on usage errors (2)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    try:
        return COMMANDS[args.command](args)
    except UsageError as exc:
        print(f"recon-env {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
