"""``recon-env benchmark``: the argparse subcommand (added by :mod:`recon_env.cli`).

Imports :mod:`recon_env.eval.overrides` for the ``--set`` parsing, never :mod:`recon_env.cli`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from recon_env.eval.benchmark.errors import BenchmarkError
from recon_env.eval.benchmark.run import GROUP_CHOICES, check_seed_count, run_benchmark
from recon_env.eval.benchmark.scenarios import SCENARIOS, SUITES
from recon_env.eval.benchmark.stats import DEFAULT_REPS
from recon_env.eval.overrides import UsageError, check_output_dir, int_at_least, parse_overrides
from recon_env.sim.threads import EnvVarError


def parse_seeds(text: str) -> list[int]:
    """``"20"`` -> 0..19; ``"3,5,8"`` -> that list (``"5,"`` is seed 5); ``"100-119"`` ->
    100..119 inclusive. At most :data:`~recon_env.eval.benchmark.run.MAX_SEEDS` seeds (raises
    :class:`BenchmarkError`)."""
    text = text.strip()
    listed = None
    try:
        if "," in text:
            listed = [int(t) for t in text.split(",") if t.strip()]
            first, count = 0, len(listed)
        elif "-" in text:
            lo, hi = (int(t) for t in text.split("-", 1))
            first, count = lo, hi - lo + 1
        else:
            first, count = 0, int(text)
    except ValueError:
        raise BenchmarkError(
            f"--seeds {text!r}: expected a count (20), a list (3,5,8) or a range (100-119)"
        ) from None
    if count < 1:
        raise BenchmarkError(f"--seeds {text!r}: need at least one seed")
    check_seed_count(count, f"--seeds {text}")
    return listed if listed is not None else list(range(first, first + count))


def _out_dir(text: str) -> Path:
    """``--out``: a non-empty path (``''`` would be the current directory)."""
    if not text.strip():
        raise UsageError("--out '': an empty path; name the results folder")
    return Path(text)


def add_parser(sub: Any) -> Any:
    """Add the ``benchmark`` subcommand to the CLI's subparsers."""
    p = sub.add_parser(
        "benchmark",
        help="compare policies against the analytic controllers over seeds and scenarios",
        description="Run policies on named scenarios over seeds (same initial conditions for "
        "every policy) and write results.md, results.csv, results.json and box/time-series "
        "plots into --out. Policy folders (policy.json) load without running code; SB3 .zip "
        "files are pickles, refused unless --trust-pickle.",
    )
    p.add_argument(
        "--policies",
        default="analytic,zero,random",
        help="comma-separated: analytic, zero, random, NAME of a policy in "
        "baselines/pretrained/ (pretrained: uav-ppo), DIR (a policy folder), PATH.zip (SB3, "
        "with --trust-pickle), "
        "module:callable, NAME=SPEC, A+B, SPEC+shield (its UAV actor shielded; shield last, "
        "once); a set of policies, the training seeds of one recipe: NAME=A|B|C (each member "
        "a spec) or NAME=glob:PATTERN (the policy folders matching it, natural order; "
        "NAME=glob:PATTERN+shield shields each), reported with rliable's IQM and probability "
        "of improvement across the set. A shipped NAME that is also a policy folder here is "
        "refused: write ./NAME for the folder, pretrained:NAME for the shipped one; path:P "
        "takes the path P literally "
        "(for paths holding + or =, e.g. path:runs/lr=3e-4, path:run+1+shield) "
        "(default: analytic,zero,random)",
    )
    p.add_argument("--group", choices=GROUP_CHOICES, default="uav", help="(default: uav)")
    p.add_argument(
        "--baseline",
        default="analytic",
        help="the policy the probability of improvement is over (default: analytic)",
    )
    stats = p.add_mutually_exclusive_group()
    stats.add_argument(
        "--stats",
        dest="stats",
        action="store_const",
        const=True,
        default=None,
        help="the statistics across training seeds (rliable; the stats extra) also when every "
        "policy is a single one (K=1: intervals over the environment seeds only); default: on "
        "when a policy is a set",
    )
    stats.add_argument(
        "--no-stats", dest="stats", action="store_const", const=False, help="no rliable statistics"
    )
    p.add_argument(
        "--reps",
        type=int_at_least(1),
        default=DEFAULT_REPS,
        help=f"bootstrap replications of the intervals (default: {DEFAULT_REPS})",
    )
    p.add_argument(
        "--seeds", default="20", help="a count (20 = seeds 0..19), a list 3,5,8 or a range 100-119"
    )
    p.add_argument(
        "--scenarios",
        default="paper",
        help=f"comma-separated, from: {', '.join(SCENARIOS)}; or a suite: "
        f"{', '.join(SUITES)} (default: paper)",
    )
    p.add_argument(
        "--steps", type=int_at_least(1), default=None, help="episode length K for every scenario"
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a ReconConfig field in every scenario (repeatable)",
    )
    p.add_argument("--reward", default="default", help="registered reward for the returns")
    p.add_argument(
        "--out",
        required=True,
        help="output directory (created, and checked writable before any episode runs)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="tables and data files only")
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="allow SB3 .zip policies (and a vecnormalize.pkl beside them): pickles, which can "
        "run code when loaded; only for files you trust",
    )
    p.add_argument(
        "--ray",
        action="store_true",
        help="run each seed as a Ray task (needs the rllib extra); same results as locally",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster address for --ray (default: RAY_ADDRESS, else a local Ray)",
    )
    return p


def command_line(args: Any) -> str:
    """The ``recon-env benchmark`` command equivalent to parsed ``args`` (for the reports)."""
    parts = [
        "recon-env benchmark",
        f"--policies {args.policies}",
        f"--group {args.group}",
        f"--seeds {args.seeds}",
        f"--scenarios {args.scenarios}",
    ]
    if args.steps is not None:
        parts.append(f"--steps {args.steps}")
    if getattr(args, "baseline", "analytic") != "analytic":
        parts.append(f"--baseline {args.baseline}")
    stats = getattr(args, "stats", None)
    if stats is not None:
        parts.append("--stats" if stats else "--no-stats")
    if getattr(args, "reps", DEFAULT_REPS) != DEFAULT_REPS:
        parts.append(f"--reps {args.reps}")
    parts += [f"--set {o}" for o in args.overrides]
    if args.reward != "default":
        parts.append(f"--reward {args.reward}")
    if getattr(args, "trust_pickle", False):
        parts.append("--trust-pickle")
    if getattr(args, "ray", False):
        parts.append("--ray")
    parts.append(f"--out {args.out}")
    return " ".join(parts)


def cli_main(args: Any) -> int:
    """``recon-env benchmark``: run, write the files, print the table."""
    args.out = _out_dir(str(args.out))
    check_output_dir(args.out)
    overrides = parse_overrides(args.overrides)
    if args.steps is not None:
        overrides["episode_steps"] = args.steps
    command = command_line(args)
    try:
        seeds = parse_seeds(args.seeds)
        result = run_benchmark(
            args.policies,
            group=args.group,
            seeds=seeds,
            scenarios=[s.strip() for s in args.scenarios.split(",") if s.strip()],
            out=args.out,
            reward_fn=args.reward,
            progress=not args.no_progress,
            overrides=overrides,
            plots=not args.no_plots,
            command=command,
            use_ray=args.ray,
            ray_address=args.address,
            trust_pickle=args.trust_pickle,
            baseline=args.baseline,
            stats=args.stats,
            reps=args.reps,
        )
    except (BenchmarkError, EnvVarError) as exc:
        raise UsageError(str(exc)) from None
    print(result.markdown())
    top = [p.name for p in result.files if p.parent == Path(args.out)]
    runs = len(result.files) - len(top)
    extra = f" and {runs} marl-eval run files in marl_eval/" if runs else ""
    print(f"wrote {', '.join(top)}{extra} to {args.out}")
    return 0
