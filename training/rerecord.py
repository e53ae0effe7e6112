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
rows and their summaries must come out as recorded (else nothing is replaced).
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


def rerecord(name: str, root: Path = PRETRAINED) -> dict[str, Any]:
    """Evaluate ``root/name`` again and rewrite its ``evaluation.json`` / ``evaluation.md``
    (module doc); returns the new evaluation."""
    from training.marl import evaluate, load_policies
    from training.marl_config import MarlConfig
    from training.marl_ship import ship

    folder = root / name
    old = read_evaluation(name, root)
    tc = MarlConfig.from_json(folder / "config.json")
    flown = flown_with(name, root)
    learned = evaluate(load_policies({g: root / n for g, n in flown.items()}, tc), tc)
    analytic = evaluate({}, tc)
    group = old["group"]
    with tempfile.TemporaryDirectory(prefix="rerecord-") as tmp:
        run = Path(tmp) / "run"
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
        dest = ship(run, group, name, root=Path(tmp) / "out")
        new = json.loads((dest / "evaluation.json").read_text())
        changed = sorted(
            k for k in set(old) | set(new) if k not in RECOMPUTED and old.get(k) != new.get(k)
        )
        if changed:
            raise ValueError(f"{folder}: re-recording would change {changed}: nothing replaced")
        for f in ("policy.json", "weights.safetensors", "config.json", "versions.json"):
            if (dest / f).read_bytes() != (folder / f).read_bytes():
                raise ValueError(f"{folder}: re-recording would change {f}: nothing replaced")
        for f in ("evaluation.json", "evaluation.md"):
            staged = folder / f".{f}.rerecord"
            shutil.copy(dest / f, staged)
            os.replace(staged, folder / f)
    return new


def main(argv: list[str] | None = None) -> int:
    names = shipped_names()
    p = argparse.ArgumentParser(prog="python -m training.rerecord", description=__doc__)
    p.add_argument("names", nargs="+", choices=names, metavar="NAME", help=f"one of {names}")
    args = p.parse_args(argv)
    for n in args.names:
        try:
            rerecord(n)
        except (OSError, ValueError) as exc:
            print(f"python -m training.rerecord: {exc}", file=sys.stderr)
            return 2
        print(PRETRAINED / n / "evaluation.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
