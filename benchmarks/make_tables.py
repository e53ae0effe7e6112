"""Write the performance tables of README.md and docs/performance.md from benchmark JSON.

Run as ``python benchmarks/make_tables.py [--throughput PATH] [--contention PATH] [--team PATH]
[--ray-marl PATH] [--training PATH] [--check]``.
The inputs are the JSON files of one run each of ``benchmarks/throughput.py --json PATH``
(throughput, the UGV scaling and the team-size tables), of ``benchmarks/throughput.py
--contention --json PATH`` (the thread policy's table), of
``benchmarks/marl_ray_scaling.py --json PATH`` (``training.marl_ray``'s scaling table in
docs/ray.md) and of ``benchmarks/training_throughput.py --time-to-orbit --json PATH`` (the
README's training table); by default the committed ones, ``benchmarks/results/throughput.json``,
``benchmarks/results/contention.json``, ``benchmarks/results/team_scaling.json``,
``benchmarks/results/ray_marl_scaling.json`` and
``benchmarks/results/training_throughput.json``. Each
table goes between the markers ``<!-- begin: NAME ... -->`` and ``<!-- end: NAME -->`` of the
documents (:data:`BLOCKS` names which block of which file each one fills) and says which machine
it ran on (CPU model, CPU count, date, load average). Nothing else of the documents changes.

``--check`` writes nothing and exits with status 1 if a document differs from what the JSON
gives (``tests/test_throughput.py`` checks the committed documents so). A file that cannot be
read, JSON that is not a benchmark's (a missing key, NaN, a wrong type), or a marker missing,
repeated or unclosed: one line on stderr, status 2, and no document is written.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path("benchmarks") / "results"
DEFAULT_THROUGHPUT = RESULTS / "throughput.json"
DEFAULT_CONTENTION = RESULTS / "contention.json"
#: the team-size table's run (benchmarks/throughput.py; it may be another run than the
#: throughput table's: the team sizes take the longest, and each table names its machine)
DEFAULT_TEAM = RESULTS / "team_scaling.json"
DEFAULT_RAY_MARL = RESULTS / "ray_marl_scaling.json"
DEFAULT_TRAINING = RESULTS / "training_throughput.json"
README = Path("README.md")
PERFORMANCE = Path("docs") / "performance.md"
RAY = Path("docs") / "ray.md"


class TableError(Exception):
    """The inputs or a document cannot be used (the message names the file and the reason)."""


# ---------------------------------------------------------------------- reading
def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def load_json(path: Path, what: str) -> dict[str, Any]:
    """The object in ``path``; refused: unreadable, not JSON, NaN or Infinity, not an object."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TableError(f"{what} JSON {path}: cannot be read ({exc})") from None
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except ValueError as exc:
        raise TableError(f"{what} JSON {path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise TableError(f"{what} JSON {path}: must hold an object, got {type(data).__name__}")
    return data


def _need(data: dict[str, Any], path: Path, what: str, keys: Sequence[str]) -> None:
    for key in keys:
        if key not in data:
            raise TableError(f"{what} JSON {path}: the key {key!r} is missing")


def _machine(data: dict[str, Any], path: Path, what: str) -> dict[str, Any]:
    mach = data.get("machine")
    if not isinstance(mach, dict):
        raise TableError(f"{what} JSON {path}: the key 'machine' is missing or not an object")
    for key in ("cpu_model", "cpu_count", "date_utc", "python", "numpy"):
        if key not in mach:
            raise TableError(f"{what} JSON {path}: machine.{key} is missing")
    return mach


def machine_line(mach: dict[str, Any], command: str, load: Any = None) -> str:
    """Where and when a table was measured, as one sentence."""
    load = mach.get("load_avg_at_start") if load is None else load
    shown = f", load average {load[0]:.2f} at the start" if isinstance(load, list) and load else ""
    numba = f", numba {mach['numba']}" if mach.get("numba") else ""
    busy = ""
    cpus = mach["cpu_count"]
    if isinstance(load, list) and load and isinstance(cpus, int) and load[0] > cpus:
        busy = (
            " The machine was busy with other work (load above its CPU count): compare "
            "figures within this table, not with a quiet run's."
        )
    return (
        f"Measured by `{command}` on {mach['cpu_model']} ({cpus} CPUs), "
        f"{mach['date_utc']} UTC{shown}; Python {mach['python']}, numpy {mach['numpy']}"
        f"{numba}.{busy}"
    )


# ---------------------------------------------------------------------- the blocks
def _fmt(x: Any, spec: str = ".3g") -> str:
    from _measure import _fmt as fmt

    return fmt(x, spec)


def _throughput_block(t: dict[str, Any]) -> list[str]:
    from throughput import format_targets_table, format_throughput_table

    lines = [machine_line(t["machine"], "benchmarks/throughput.py"), ""]
    lines += format_throughput_table(t)
    lines.append("")
    lines += format_targets_table(t)
    return lines


def _scaling_block(t: dict[str, Any]) -> list[str]:
    from _scaling import format_scaling

    return [machine_line(t["machine"], "benchmarks/throughput.py"), *format_scaling(t)]


def _team_block(t: dict[str, Any]) -> list[str]:
    from _scaling import format_team_scaling

    lines = format_team_scaling(t)
    if not lines:
        return ["The team-size table was not measured in this run (`--no-team`)."]
    return [machine_line(t["machine"], "benchmarks/throughput.py"), *lines]


def _contention_block(c: dict[str, Any]) -> list[str]:
    from _contention import format_contention

    command = "benchmarks/throughput.py --contention"
    lines = [machine_line(c["machine"], command, c.get("load_before")), ""]
    return lines + format_contention(c["contention"]).splitlines()


def _readme_throughput_block(t: dict[str, Any]) -> list[str]:
    targets = t["targets"]

    def met(key: str) -> str:
        return {True: "met", False: "not met", None: "n/a"}[targets[key]["met"]]

    vec = t["vec_env_cost_vs_batched"].get(str(t["vec_env_n_envs"]))
    lines = [
        machine_line(t["machine"], "benchmarks/throughput.py")
        + " How, and more tables: [docs/performance.md](docs/performance.md).",
        "",
        "| measurement | env steps/s | compared |",
        "|---|---|---|",
    ]
    for b in (256, 4096):
        rate = t.get(f"batched_env_steps_per_s_{b}")
        note = f"target >= 1e6: {met('batched_env_steps_per_s_4096')}" if b == 4096 else ""
        lines.append(f"| batched closed loop, B = {b} | {_fmt(rate)} | {note} |")
    lines.append(
        f"| SB3 VecEnv, B = {t['vec_env_n_envs']} | {_fmt(t.get('vec_env_steps_per_s'))} "
        f"| {_fmt(vec, '.2f')}x the batched loop's cost per env step "
        f"(target <= 1.5x: {met('vec_env_cost_vs_batched')}) |"
    )
    if t["mpe2_steps_per_s"] is None:
        versus = "MPE2 was not installed in this run (the `bench` extra): target 50x MPE2 n/a"
    else:
        versus = (
            f"{_fmt(t['parallel_env_vs_mpe2'], '.1f')}x MPE2's `simple_spread_v3` "
            f"({_fmt(t['mpe2_steps_per_s'])} steps/s; target 50x: {met('parallel_env_vs_mpe2')})"
        )
    lines.append(f"| `ReconParallelEnv` | {_fmt(t['parallel_env_steps_per_s'])} | {versus} |")
    return lines


def _readme_contention_block(c: dict[str, Any]) -> list[str]:
    cont = c["contention"]
    lines = [
        machine_line(c["machine"], "benchmarks/throughput.py --contention", c.get("load_before"))
        + f" Env steps/s per process, median of {cont.get('rounds', 1)} interleaved rounds:",
        "",
        "| B | alone | alone, fixed | alone, 1 thread | each of two at once "
        "| two at once / alone, 1 thread | alone / fixed |",
        "|---|---|---|---|---|---|---|",
    ]
    for batch, row in cont["batched"].items():

        def rate(key: str, row: dict[str, Any] = row) -> str:
            cell = row.get(key)
            return " / ".join(_fmt(x) for x in cell["env_steps_per_s"]) if cell else "n/a"

        lines.append(
            f"| {batch} | {rate('alone_default')} | {rate('alone_fixed')} "
            f"| {rate('alone_1_thread')} | {rate('two_default')} "
            f"| {_fmt(row.get('two_default_vs_alone_1_thread'), '.2f')}x "
            f"| {_fmt(row.get('alone_default_vs_fixed'), '.2f')}x |"
        )
    verdicts: dict[str, list[str]] = {}  # per target, in order: its verdict per batch size
    for t in cont["targets"]:
        if t["met"] is not None:
            verdicts.setdefault(t["target"], []).append(
                f"B = {t['batch']} {'met' if t['met'] else '**not met**'}"
            )
    if verdicts:
        lines += ["", "Targets: " + "; ".join(f"{k}: {', '.join(v)}" for k, v in verdicts.items())]
        lines[-1] += "."
    return lines


def _range(cell: dict[str, Any], spec: str = ".3g") -> str:
    """``median (min-max)`` of a summary cell, n/a when no run gave the figure."""
    if cell["median"] is None:
        return "n/a"
    if cell["min"] == cell["max"]:
        return _fmt(cell["median"], spec)
    return f"{_fmt(cell['median'], spec)} ({_fmt(cell['min'], spec)}-{_fmt(cell['max'], spec)})"


def _ray_marl_block(r: dict[str, Any]) -> list[str]:
    """benchmarks/marl_ray_scaling.py's tables: per collector count, then per run."""
    target = r["target_on_orbit"]
    seeds = {row["collectors"]: len(row["seeds"]) for row in r["summary"]}
    lines = [machine_line(r["machine"], r["command"]), ""]
    if not r["complete"]:
        lines += [
            f"Interrupted after {len(r['runs'])} of {len(r['nodes']) * len(r['seeds'])} runs "
            "(the runs below are those it finished).",
            "",
        ]
    yes = {True: "yes", False: "**no**", None: "n/a"}
    lines += [
        f"| collectors (one-CPU nodes) | runs at on-orbit >= {target} | frames to target "
        "| time to target [s] | parallel efficiency | iteration agent-steps/s "
        "| throughput ratio | collection agent-steps/s | update share "
        "| same policy as 1 collector |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in r["summary"]:
        c = row["collectors"]
        lines.append(
            f"| {c} | {row['reached']} of {seeds[c]} | {_range(row['frames_to_target'])} "
            f"| {_range(row['time_to_target_s'])} | {_fmt(row['efficiency'], '.2f')} "
            f"| {_range(row['agent_steps_per_s'])} | {_fmt(row['throughput_ratio'], '.2f')} "
            f"| {_range(row['collect_agent_steps_per_s'])} | {_range(row['update_share'], '.2f')} "
            f"| {yes[row['same_policy_as_1']]} |"
        )
    lines += [
        "",
        "| collectors | seed | frames to target | time to target [s] | iteration agent-steps/s "
        "| collection agent-steps/s | update share | load average before -> after |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for run in r["runs"]:
        load = f"{run['load_average_before'][0]:.1f} -> {run['load_average_after'][0]:.1f}"
        lines.append(
            f"| {run['collectors']} | {run['seed']} | {_fmt(run['frames_to_target'])} "
            f"| {_fmt(run['time_to_target_s'])} | {_fmt(run['agent_steps_per_s'])} "
            f"| {_fmt(run['collect_agent_steps_per_s'])} | {_fmt(run['update_share'], '.2f')} "
            f"| {load} |"
        )
    return lines


def _readme_training_block(r: dict[str, Any]) -> list[str]:
    """benchmarks/training_throughput.py's run: agent-steps/s of every trainer on the UAV
    task, the time to on-orbit, and the IPPO pair at JaxMARL's sizes."""

    def rate(key: str) -> str:
        return _fmt(r.get(f"{key}_agent_steps_per_s"))

    def ratio(x: Any, y: Any) -> str:
        return f" ({x / y:.2f}x)" if x and y else ""

    marl, rllib = r.get("marl_agent_steps_per_s"), r.get("rllib_agent_steps_per_s")
    orbit = r.get("time_to_on_orbit_s") or {}
    to_orbit = (
        f"{_fmt(orbit.get('marl_s'))} s / {_fmt(orbit.get('sb3_recipe_s'))} s" if orbit else "n/a"
    )
    command = "benchmarks/training_throughput.py" + " --time-to-orbit" * bool(orbit)
    lines = [
        machine_line(r["machine"], command, r.get("load_average_before"))
        + " UAV group, paper preset, MLP 64x64, same batch sizes; agent-steps/s end to end;"
        " training time to on-orbit >= 0.95 on 20 held-out seeds ([docs/marl.md](docs/marl.md)):",
        "",
        "| update ceiling | training.marl | SB3 PPO | BenchMARL MAPPO "
        "| BenchMARL over PettingZooWrapper | RLlib PPO "
        "| to on-orbit: training.marl / SB3 recipe |",
        "|---|---|---|---|---|---|---|",
        f"| {rate('update_ceiling')} | {rate('marl')}"
        f"{ratio(marl, r.get('update_ceiling_agent_steps_per_s'))} | {rate('sb3')} "
        f"| {rate('benchmarl')} | {rate('benchmarl_pettingzoo')} | {rate('rllib')}"
        f"{ratio(rllib, marl)} | {to_orbit} |",
    ]
    jax, ippo = r.get("jaxmarl_agent_steps_per_s"), r.get("marl_ippo_agent_steps_per_s")
    if jax and ippo:
        lines += [
            "",
            f"IPPO at JaxMARL's sizes: `training.marl --algo ippo` {_fmt(ippo)} agent-steps/s, "
            f"JaxMARL's on MPE `simple_spread` {_fmt(jax)}: {ippo / jax:.2f}x "
            f"(target 1.0x: {'met' if ippo >= jax else 'not met'}).",
        ]
    return lines


#: block name -> (document, input, the block's lines from that input's JSON)
BLOCKS: dict[str, tuple[Path, str, Callable[[dict[str, Any]], list[str]]]] = {
    "readme-throughput": (README, "throughput", _readme_throughput_block),
    "readme-contention": (README, "contention", _readme_contention_block),
    "throughput": (PERFORMANCE, "throughput", _throughput_block),
    "scaling": (PERFORMANCE, "throughput", _scaling_block),
    "team-scaling": (PERFORMANCE, "team", _team_block),
    "contention": (PERFORMANCE, "contention", _contention_block),
    "ray-marl-scaling": (RAY, "ray_marl", _ray_marl_block),
    "readme-training": (README, "training", _readme_training_block),
}
REQUIRED = {
    "throughput": (
        "throughput", "targets", "scaling", "scaling_deg6_cost_per_ugv_step_vs_n7",
        "vec_env_cost_vs_batched", "vec_env_n_envs",
        "parallel_env_steps_per_s", "parallel_env_vs_mpe2", "mpe2_steps_per_s",
    ),
    "contention": ("contention",),
    "team": ("team_scaling", "team_scaling_fit"),
    "ray_marl": ("command", "target_on_orbit", "nodes", "seeds", "runs", "summary", "complete"),
    "training": ("update_ceiling_agent_steps_per_s", "marl_agent_steps_per_s", "settings"),
}  # fmt: skip
_BEGIN = re.compile(r"<!-- begin: ([A-Za-z0-9-]+)[^\n]*?-->\n")


def replace_blocks(text: str, blocks: dict[str, str], doc: Path) -> str:
    """``text`` with the inside of each marked block NAME replaced by ``blocks[NAME]``; every
    block named must be there once, closed, and no other block may be."""
    out, pos, seen = [], 0, set()
    for m in _BEGIN.finditer(text):
        if m.start() < pos:
            raise TableError(f"{doc}: block {m.group(1)!r} begins inside another block")
        name = m.group(1)
        if name not in blocks:
            raise TableError(f"{doc}: block {name!r} is not one make_tables.py writes")
        if name in seen:
            raise TableError(f"{doc}: block {name!r} appears twice")
        end = f"<!-- end: {name} -->"
        stop = text.find(end, m.end())
        if stop < 0:
            raise TableError(f"{doc}: block {name!r} has no {end!r}")
        if _BEGIN.search(text, m.end(), stop):
            raise TableError(f"{doc}: block {name!r} holds another block's begin marker")
        out += [text[pos : m.end()], blocks[name], "\n"]
        pos = stop
        seen.add(name)
    missing = sorted(set(blocks) - seen)
    if missing:
        raise TableError(f"{doc}: no block {', '.join(map(repr, missing))} (markers missing)")
    out.append(text[pos:])
    return "".join(out)


def render(root: Path, inputs: dict[str, Path]) -> dict[Path, tuple[str, str]]:
    """For each document: (its text now, its text with the blocks written from ``inputs``)."""
    data = {}
    for what, path in inputs.items():
        d = load_json(path, what)
        _need(d, path, what, REQUIRED[what])
        _machine(d, path, what)
        data[what] = (d, path)
    per_doc: dict[Path, dict[str, str]] = {}
    for name, (doc, what, make) in BLOCKS.items():
        d, path = data[what]
        try:
            lines = make(d)
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise TableError(
                f"{what} JSON {path}: block {name!r} cannot be made from it "
                f"({type(exc).__name__}: {exc})"
            ) from None
        per_doc.setdefault(doc, {})[name] = "\n".join(lines)
    out = {}
    for doc, blocks in per_doc.items():
        try:
            now = (root / doc).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise TableError(f"{doc}: cannot be read ({exc})") from None
        out[doc] = (now, replace_blocks(now, blocks, doc))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--throughput", type=Path, help=f"default: {DEFAULT_THROUGHPUT}")
    p.add_argument("--contention", type=Path, help=f"default: {DEFAULT_CONTENTION}")
    p.add_argument("--team", type=Path, help=f"default: {DEFAULT_TEAM}")
    p.add_argument("--ray-marl", type=Path, help=f"default: {DEFAULT_RAY_MARL}")
    p.add_argument("--training", type=Path, help=f"default: {DEFAULT_TRAINING}")
    p.add_argument("--root", type=Path, default=ROOT, help="the checkout (default: this one)")
    p.add_argument("--check", action="store_true", help="write nothing; status 1 if stale")
    args = p.parse_args(argv)
    inputs = {
        "throughput": args.throughput or args.root / DEFAULT_THROUGHPUT,
        "contention": args.contention or args.root / DEFAULT_CONTENTION,
        "team": args.team or args.root / DEFAULT_TEAM,
        "ray_marl": args.ray_marl or args.root / DEFAULT_RAY_MARL,
        "training": args.training or args.root / DEFAULT_TRAINING,
    }
    try:
        docs = render(args.root, inputs)
    except TableError as exc:
        print(f"make_tables: {exc}", file=sys.stderr)
        return 2
    stale = [doc for doc, (now, new) in docs.items() if now != new]
    if args.check:
        for doc in stale:
            print(f"make_tables: {doc} differs from what the JSON gives (run make_tables.py)")
        return 1 if stale else 0
    for doc in stale:  # all made before any is written; each replaced whole
        path = args.root / doc
        tmp = path.with_name(path.name + ".make_tables.tmp")
        try:
            tmp.write_text(docs[doc][1], encoding="utf-8")
            os.replace(tmp, path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            print(f"make_tables: {doc}: cannot be written ({exc})", file=sys.stderr)
            return 2
        print(f"make_tables: wrote {doc}")
    if not stale:
        print("make_tables: the documents already hold these tables")
    return 0


if __name__ == "__main__":
    sys.exit(main())
