"""Re-recording a shipped policy's evaluation with the current code:
``python -m training.rerecord NAME [NAME ...]``.

The recorded evaluation of ``baselines/pretrained/NAME/`` (``evaluation.json`` and
``evaluation.md``, written by ``python -m training.marl ship``) is the run's final evaluation:
:func:`training.marl.evaluate` of the shipped policy files (with the other groups' policies of
the same run, :func:`baselines.reproduce.flown_with`) on the run's ``eval_seeds`` and
evaluation preset, and of the analytic controllers. When the code that flies them changes
(the policy forward, the simulator), this runs that evaluation again and rewrites those two
files through :func:`training.marl_ship.ship` (the same format), from a temporary run folder
holding the shipped files. Nothing else is written: the policy, its weights, ``config.json``
and ``versions.json`` stay as trained, and every field of ``evaluation.json`` but the per-seed
rows and their summaries must come out as recorded (else nothing is replaced). The statistics
across the recipe's training seeds (``across_seeds``, of a policy shipped as the median of K
runs) are kept as recorded: they come from the K runs, which one shipped policy cannot re-run.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from baselines.reproduce import PRETRAINED, flown_with, read_evaluation, shipped_names

#: the fields of evaluation.json a re-recording recomputes
RECOMPUTED = ("summary", "learned", "analytic")


def _ship(folder: Path, old: dict[str, Any], learned: list, analytic: list, tmp: Path) -> Path:
    """``ship`` of the shipped files of ``folder`` with these evaluation rows, from a run folder
    in ``tmp``, into ``tmp/out``; checks that only :data:`RECOMPUTED` fields would change."""
    from training.marl_ship import ship

    group = old["group"]
    run = tmp / "run"
    shutil.rmtree(run, ignore_errors=True)
    (run / f"policy_{group}").mkdir(parents=True)
    for f in ("policy.json", "weights.safetensors"):
        shutil.copy(folder / f, run / f"policy_{group}" / f)
    for f in ("config.json", "versions.json", "train_info.json"):
        shutil.copy(folder / f, run / f)
    rows = [{"frames": old["frames"], "controller": "learned", **r} for r in learned]
    rows += [{"frames": old["frames"], "controller": "analytic", **r} for r in analytic]
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with open(run / "evaluations.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    # the statistics across the recipe's training seeds come from its K runs, which one
    # shipped policy cannot re-run: kept as recorded
    dest = ship(run, group, folder.name, root=tmp / "out", across_seeds=old.get("across_seeds"))
    new = json.loads((dest / "evaluation.json").read_text())
    keys = (set(old) | set(new)) - set(RECOMPUTED)
    changed = sorted(k for k in keys if old.get(k) != new.get(k))
    if changed:
        raise ValueError(f"{folder}: re-recording would change {changed}: nothing replaced")
    for f in ("policy.json", "weights.safetensors", "config.json", "versions.json"):
        if (dest / f).read_bytes() != (folder / f).read_bytes():
            raise ValueError(f"{folder}: re-recording would change {f}: nothing replaced")
    return dest


def rerecord(name: str, root: Path = PRETRAINED) -> dict[str, Any]:
    """Evaluate ``root/name`` again and rewrite its ``evaluation.json`` / ``evaluation.md``
    (module doc); returns the new evaluation."""
    from training.marl import evaluate, load_policies
    from training.marl_config import MarlConfig

    folder = root / name
    old = read_evaluation(name, root)
    tc = MarlConfig.from_json(folder / "config.json")
    flown = flown_with(name, root)
    with tempfile.TemporaryDirectory(prefix="rerecord-") as tmp:
        _ship(folder, old, old["learned"], old["analytic"], Path(tmp))  # the checks, before
        learned = evaluate(load_policies({g: root / n for g, n in flown.items()}, tc), tc)
        analytic = evaluate({}, tc)
        dest = _ship(folder, old, learned, analytic, Path(tmp))
        for f in ("evaluation.json", "evaluation.md"):
            staged = folder / f".{f}.rerecord"
            shutil.copy(dest / f, staged)
            os.replace(staged, folder / f)
        return json.loads((dest / "evaluation.json").read_text())


PROG = "python -m training.rerecord"


def main(argv: list[str] | None = None, root: Path = PRETRAINED) -> int:
    """The command line; a bad argument or a failure: one line on stderr, exit status 2."""
    names = shipped_names(root)
    p = argparse.ArgumentParser(prog=PROG, description=__doc__)
    p.add_argument("names", nargs="+", metavar="NAME", help=f"one of {names}")

    def error(message: str) -> None:
        print(f"{PROG}: error: {message}", file=sys.stderr)
        sys.exit(2)

    p.error = error  # type: ignore[method-assign]
    args = p.parse_args(argv)
    unknown = [n for n in args.names if n not in names]
    if unknown:
        error(f"not a shipped policy: {', '.join(map(repr, unknown))} (shipped: {names})")
    for n in args.names:
        try:
            rerecord(n, root)
        except (OSError, ValueError, KeyError) as exc:
            error(str(exc) if not isinstance(exc, KeyError) else f"{root / n}: no field {exc}")
        print(root / n / "evaluation.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
