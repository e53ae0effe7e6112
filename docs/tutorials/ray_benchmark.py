"""The benchmark on a Ray cluster: each seed a Ray task (here a local Ray on this machine)."""

import json
import subprocess
import sys
from pathlib import Path

try:
    import ray
except ImportError:
    print("SKIPPED: ray is not installed (pip install -c constraints.txt -e '.[rllib]')")
    sys.exit(0)

# Start a local head node the way a cluster is started, then attach to it with --address.
# address="local": a new instance, never another job's cluster already running here.
try:
    ray.init(
        address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
        _node_ip_address="127.0.0.1",
    )  # fmt: skip
except Exception as exc:  # a machine where Ray cannot start
    print(f"SKIPPED: Ray could not start here ({type(exc).__name__}: {exc})")
    sys.exit(0)
address = ray.get_runtime_context().gcs_address
print("local Ray cluster at", address, "with", int(ray.cluster_resources()["CPU"]), "CPUs")

cmd = [
    sys.executable, "-m", "recon_env", "benchmark", "--ray", "--address", address,
    "--policies", "analytic,random", "--group", "uav", "--seeds", "3",
    "--scenarios", "paper", "--steps", "200", "--out", "bench_ray", "--no-plots", "--no-progress",
]  # fmt: skip
print("$", " ".join(["recon-env", *cmd[3:]]))
done = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
ray.shutdown()
if done.returncode != 0:
    print(done.stdout, done.stderr)
    raise SystemExit(done.returncode)
rows = json.loads(Path("bench_ray/results.json").read_text())["episodes"]
for row in rows:
    print(
        f"{row['policy']:8s} seed {row['seed']}: UAV mean radius error "
        f"{row['uav_radius_error_mean']:.3f} m"
    )
