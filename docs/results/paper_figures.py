"""The paper scenario, seed 0: the figures of ``recon-env simulate`` (as ``make demo``)."""

import json
import subprocess
import sys
from pathlib import Path

subprocess.run(
    [
        sys.executable,
        "-m",
        "recon_env",
        "simulate",
        "--preset",
        "paper",
        "--seed",
        "0",
        "--out",
        ".",
    ],
    check=True,
    capture_output=True,
)
summary = json.loads(Path("summary.json").read_text())
for key, value in summary["metrics"].items():
    print(f"{key:32s} {value:.4g}" if isinstance(value, float) else f"{key:32s} {value}")
