"""Multi-agent training of both groups: MAPPO on the batched TorchRL environment (tiny budget)."""

import csv
import json
import subprocess
import sys
from pathlib import Path

from recon_env.policies.policy_file import load_policy

config = {
    "algo": "mappo",
    "groups": ["uav", "ugv"],  # both groups learn; each has one policy shared by its agents
    "total_frames": 4096,
    "n_envs": 4,
    "rollout_steps": 64,
    "minibatch_size": 512,
    "n_epochs": 2,
    "hidden": [32, 32],
    "env_overrides": {"episode_steps": 200},
    "eval_seeds": [1000],
    "eval_steps": 200,
    "tensorboard": False,
}
Path("tiny.json").write_text(json.dumps(config, indent=1))
print("$ python -m training.marl --algo mappo --groups uav,ugv --config tiny.json --out run")
done = subprocess.run(
    [
        sys.executable,
        "-m",
        "training.marl",
        "--algo",
        "mappo",
        "--groups",
        "uav,ugv",
        "--config",
        "tiny.json",
        "--out",
        "run",
    ],
    capture_output=True,
    text=True,
    timeout=600,
)
if done.returncode != 0:
    print(done.stdout[-3000:], done.stderr[-3000:])
    raise SystemExit(done.returncode)
print("run folder:", sorted(p.name for p in Path("run").iterdir()))
with open("run/progress.csv") as fh:
    rows = list(csv.DictReader(fh))
print(f"{len(rows)} iterations; progress.csv columns: {', '.join(rows[-1])}")

# Each group's policy is a plain file (policy.json + weights.safetensors), run in numpy:
for group in ("uav", "ugv"):
    policy = load_policy(f"run/policy_{group}")
    print(f"{group} policy: {policy!r}")
