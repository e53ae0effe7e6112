"""How far the shipped policies' recorded evaluations move under other CPU dispatch settings.

Run as ``python benchmarks/cpu_spread.py [--seeds N] [--only SETTING ...] [--no-sb3]
[--json PATH]``.

A recorded evaluation (``baselines/pretrained/<name>/evaluation.json``) must reproduce on any
x86-64 CPU. Which kernels run depends on the CPU: numpy's bundled OpenBLAS picks its kernels at
run time (``OPENBLAS_CORETYPE`` forces a core), numpy's ufuncs pick SIMD implementations
(``NPY_DISABLE_CPU_FEATURES`` turns targets off), torch picks its ATen kernels
(``ATEN_CPU_CAPABILITY``) and MKL its code paths (``MKL_CBWR``, ``MKL_ENABLE_INSTRUCTIONS``),
glibc's libm picks FMA/AVX2 variants of exp, log, sin, ... (``GLIBC_TUNABLES`` with
``glibc.cpu.hwcaps=-AVX2,-FMA``), and numba compiles for the host CPU (``NUMBA_CPU_NAME``).
Each setting below runs in a subprocess of its own, with those variables set in that
subprocess's environment only (this process's environment, and the tests', are never changed:
some machines set ``OPENBLAS_CORETYPE`` themselves, for correctness). Each subprocess:

- re-runs every shipped policy's evaluation on the first ``--seeds`` seeds as the reproduction
  test does (:func:`baselines.reproduce.reproduce`: the policies flown together in the
  evaluation, its preset and seeds; for the nominal PPO policy ``uav-ppo``, whose evaluation
  ``training.export --evaluate`` wrote, :func:`training.evaluate.evaluate_policy_on_seeds` on
  its run's evaluation preset, as ``tests/test_training.py`` re-runs it), and the script
  reports per setting the largest absolute difference of each recorded metric from the
  recorded evaluation, over the shipped policies and seeds (the spread);
- reports which kernels it got (OpenBLAS's core name, numpy's AVX2 target, torch's capability)
  and two digests of the shipped networks on fixed inputs: the policy forward
  (:mod:`recon_env.sim.kernels.mlp`) and a plain numpy forward (``x @ w.T + b``, ``np.tanh``),
  which shows whether the setting changed numpy's or OpenBLAS's bits at all;
- with the SB3 part (default; ``--no-sb3`` skips it): the numpy policies of tiny PPO and SAC
  models of both groups (trained once, by the first subprocess, into a temporary folder)
  against SB3's ``model.predict`` (torch) on the same observations: the largest absolute
  difference, the quantity ``tests/test_training.py::test_tiny_training_saves_loads_predicts``
  bounds with its ``atol``;
- with ``--plain-numpy``: the evaluations again with numpy's forward (``x @ w.T + b``,
  ``np.tanh``, the forward before :mod:`recon_env.sim.kernels.mlp`), compared with their re-run
  under the first setting: the spread that forward had.

The last setting, ``all-down``, sets everything at once, with numba compiling for a generic
x86-64 (SSE2 only) into a fresh temporary cache: it compiles every kernel again (minutes).
Prints a Markdown table; ``--json`` also writes every subprocess's report.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

NPY_AVX512 = "X86_V4 AVX512_ICL AVX512_SPR"  # numpy 2.4's AVX-512 dispatch targets
NPY_AVX2 = "X86_V3"  # numpy 2.4's AVX2/FMA3 dispatch target
GLIBC_NO_FMA = "glibc.cpu.hwcaps=-AVX2,-FMA"  # glibc >= 2.33 spelling
#: setting -> the variables its subprocess runs with (added to this process's environment)
SETTINGS: dict[str, dict[str, str]] = {
    "default": {},
    "openblas-Haswell": {"OPENBLAS_CORETYPE": "Haswell"},
    "openblas-SkylakeX": {"OPENBLAS_CORETYPE": "SkylakeX"},
    "openblas-Sandybridge": {"OPENBLAS_CORETYPE": "Sandybridge"},
    "openblas-Nehalem": {"OPENBLAS_CORETYPE": "Nehalem"},
    "openblas-Prescott": {"OPENBLAS_CORETYPE": "Prescott"},
    "numpy-no-avx512": {"NPY_DISABLE_CPU_FEATURES": NPY_AVX512},
    "numpy-no-avx2-avx512": {"NPY_DISABLE_CPU_FEATURES": f"{NPY_AVX2} {NPY_AVX512}"},
    "torch-default": {"ATEN_CPU_CAPABILITY": "default"},
    "mkl-cbwr-compatible": {"MKL_CBWR": "COMPATIBLE"},
    "mkl-sse4_2": {"MKL_ENABLE_INSTRUCTIONS": "SSE4_2"},
    "glibc-no-avx2-fma": {"GLIBC_TUNABLES": GLIBC_NO_FMA},
    "all-down": {
        "OPENBLAS_CORETYPE": "Prescott",
        "NPY_DISABLE_CPU_FEATURES": f"{NPY_AVX2} {NPY_AVX512}",
        "ATEN_CPU_CAPABILITY": "default",
        "MKL_CBWR": "COMPATIBLE",
        "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",
        "GLIBC_TUNABLES": GLIBC_NO_FMA,
        "NUMBA_CPU_NAME": "generic",
    },
}
#: the nominal PPO UAV policy (training.export's evaluation, not training.marl ship's)
NOMINAL = "uav-ppo"


# ---------------------------------------------------------------------- the child
def _digest(arrays: list[Any]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def _kernels() -> dict[str, Any]:
    """Which kernels this process got."""
    import ctypes

    import numpy as np

    out: dict[str, Any] = {}
    libs = sorted((Path(np.__file__).parents[1] / "numpy.libs").glob("libscipy_openblas*"))
    for lib in libs:
        dll = ctypes.CDLL(str(lib))
        for sym in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename"):
            if hasattr(dll, sym):
                fn = getattr(dll, sym)
                fn.restype = ctypes.c_char_p
                out["openblas_core"] = fn().decode()
    from numpy._core._multiarray_umath import __cpu_features__ as feats

    out["numpy_x86_v3"] = bool(feats.get("X86_V3"))
    out["numpy_x86_v4"] = bool(feats.get("X86_V4"))
    try:
        import torch

        out["torch_capability"] = torch.backends.cpu.get_cpu_capability()
    except ImportError:  # pragma: no cover - torch is in the train extra
        out["torch_capability"] = None
    import numba

    out["numba_cpu"] = numba.config.CPU_NAME or "host"
    return out


def plain_numpy_forward(policy: Any, x: Any) -> Any:
    """The policy network as numpy computes it (``x @ w.T + b``: OpenBLAS; ``np.tanh``: numpy's
    SIMD dispatch): the forward before :mod:`recon_env.sim.kernels.mlp`, for comparison."""
    import numpy as np

    h = np.asarray(x, dtype=policy.layers[0][0].dtype)
    for w, b in policy.layers[:-1]:
        h = h @ w.T + b
        h = np.tanh(h) if policy.activation == "tanh" else np.maximum(h, 0)
    w, b = policy.layers[-1]
    y = h @ w.T + b
    return np.tanh(y) if policy.output == "tanh" else np.clip(y, -1.0, 1.0)


def _forward_digests(names: list[str]) -> dict[str, str]:
    """Digests of the shipped networks on fixed inputs: this package's forward and numpy's."""
    import numpy as np

    from baselines.reproduce import PRETRAINED
    from recon_env.policies.policy_file import load_policy
    from recon_env.sim.kernels.mlp import mlp_forward

    ours, plain = [], []
    rng = np.random.default_rng(0)
    for n in names:
        p = load_policy(PRETRAINED / n, normalize_actions=True)
        x = rng.normal(size=(80, p.obs_dim)).astype(p.layers[0][0].dtype)
        ours.append(mlp_forward(x, p.layers, p.activation, p.output))
        plain.append(plain_numpy_forward(p, x))
    return {"policy_forward": _digest(ours), "numpy_forward": _digest(plain)}


#: the tiny SB3 models compared (group, algorithm), as the training test trains them
SB3_MODELS = (("uav", "ppo"), ("uav", "sac"), ("ugv", "ppo"), ("ugv", "sac"))


def _sb3_models(folder: Path) -> None:
    """Train the tiny SB3 models of :data:`SB3_MODELS` into ``folder/<group>-<algo>``."""
    from training import train as train_mod
    from training.sb3_config import TrainConfig

    for group, algo in SB3_MODELS:
        tc = TrainConfig(
            group=group, algo=algo, seed=3, n_envs=1, total_timesteps=512, n_steps=64,
            batch_size=64, n_epochs=2, learning_starts=256, sac_batch_size=64, eval_freq=0,
            checkpoint_freq=0, progress_bar=False, net_arch=(16, 16),
        )  # fmt: skip
        train_mod.train(tc, folder / f"{group}-{algo}")


def _sb3_differences(folder: Path) -> dict[str, Any]:
    """Per model: max |numpy policy - SB3 predict| (normalized actions) on the observations of
    2 environments, and a digest of SB3's actions."""
    import numpy as np

    from baselines.learned import LearnedPolicy
    from recon_env import ReconConfig
    from recon_env.sim.core import ReconCore
    from recon_env.task.observations import OnBoardObserver
    from training.sb3_config import load_model

    cfg = ReconConfig.paper()
    core = ReconCore(cfg, 2)
    core.reset([np.random.default_rng(s) for s in (0, 1)])
    out: dict[str, Any] = {}
    for group, algo in SB3_MODELS:
        run = folder / f"{group}-{algo}"
        obs = getattr(OnBoardObserver(cfg), group)(core).astype(np.float32)
        flat = obs.reshape(-1, obs.shape[-1])
        unit = LearnedPolicy.load(run, cfg, normalize_actions=True)
        model = load_model(algo, run / "model.zip")  # the archive this script just wrote
        ours = unit.predict(flat)[0]
        theirs, _ = model.predict(unit.features(flat), deterministic=True)
        out[f"{group}-{algo}"] = {
            "max_abs_diff": float(np.max(np.abs(ours.astype(np.float64) - theirs))),
            "digest": _digest([np.asarray(theirs, np.float32)]),
        }
    out["max_abs_diff"] = max(v["max_abs_diff"] for v in out.values())
    return out


def _names() -> list[str]:
    """The shipped policies re-run: those of ``training.marl ship`` and :data:`NOMINAL`."""
    from baselines.reproduce import shipped_names

    return [*shipped_names(), NOMINAL]


def _group(name: str) -> str:
    from baselines.reproduce import PRETRAINED

    return json.loads((PRETRAINED / name / "policy.json").read_text())["group"]


def _nominal(n_seeds: int) -> list[dict[str, Any]]:
    """:data:`NOMINAL`'s evaluation re-run on its first ``n_seeds`` seeds, as
    :func:`training.export.evaluate_export` recorded it."""
    from baselines.learned import PRETRAINED_ROOT, PretrainedUAVPolicy
    from baselines.reproduce import read_evaluation
    from training.evaluate import evaluate_policy_on_seeds
    from training.sb3_config import TrainConfig

    folder = PRETRAINED_ROOT / NOMINAL
    cfg = TrainConfig.from_json(folder / "config.json").eval_config()
    policy = PretrainedUAVPolicy.load(folder, cfg, normalize_actions=True)
    seeds = read_evaluation(NOMINAL)["seeds"][:n_seeds]
    return evaluate_policy_on_seeds(policy, "uav", seeds, cfg)


def _evaluations(n_seeds: int) -> dict[str, list[dict[str, Any]]]:
    from baselines.reproduce import (
        evaluation_config,
        load_flown,
        read_evaluation,
        reproduce,
        shipped_names,
    )

    metrics: dict[str, Any] = {}
    for n in shipped_names():
        report = read_evaluation(n)
        policies = load_flown(n, evaluation_config(report))
        metrics[n] = reproduce(report, policies, report["seeds"][:n_seeds])
    metrics[NOMINAL] = _nominal(n_seeds)
    return metrics


def child(n_seeds: int, sb3: str | None, train_sb3: bool, plain: bool) -> dict[str, Any]:
    out: dict[str, Any] = {"kernels": _kernels(), "digests": _forward_digests(_names())}
    t0 = time.perf_counter()
    out["metrics"] = _evaluations(n_seeds)
    out["evaluation_s"] = round(time.perf_counter() - t0, 1)
    if plain:  # the same with numpy's forward, for these evaluations only
        from recon_env.policies.policy_file import MLPPolicy

        forward = MLPPolicy.forward
        MLPPolicy.forward = plain_numpy_forward  # type: ignore[method-assign]
        try:
            out["metrics_plain_numpy"] = _evaluations(n_seeds)
        finally:
            MLPPolicy.forward = forward  # type: ignore[method-assign]
    if sb3 is not None:
        folder = Path(sb3)
        if train_sb3:
            _sb3_models(folder)
        out["sb3"] = _sb3_differences(folder)
    return out


# ---------------------------------------------------------------------- the parent
def run_setting(
    name: str, n_seeds: int, sb3: str | None, train_sb3: bool, numba_cache: str, plain: bool
) -> dict[str, Any]:
    env = {**os.environ, **SETTINGS[name]}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    if "NUMBA_CPU_NAME" in SETTINGS[name]:
        env["NUMBA_CACHE_DIR"] = numba_cache  # another target: compile into a fresh cache
    cmd = [sys.executable, __file__, "--child", "--seeds", str(n_seeds)]
    cmd += ["--plain-numpy"] if plain else []
    if sb3 is not None:
        cmd += ["--sb3", sb3] + (["--train-sb3"] if train_sb3 else [])
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode < 0:  # e.g. SIGILL: a kernel this CPU cannot run
        return {"error": f"killed by {signal.Signals(-proc.returncode).name}"}
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:]
        return {"error": tail[0] if tail else f"exit status {proc.returncode}"}
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    return report


def spread(
    metrics: dict[str, list[dict[str, Any]]],
    reference: dict[str, list[dict[str, Any]]] | None = None,
) -> dict[str, float]:
    """metric -> max |re-run - reference| over the shipped policies and seeds; the reference
    is the recorded evaluation unless given (another setting's re-run)."""
    from baselines.reproduce import read_evaluation
    from training.marl_ship import SHIP_COLUMNS as METRICS

    out: dict[str, float] = {}
    for name, rows in metrics.items():
        rec = read_evaluation(name)
        ref = {r["seed"]: r for r in (rec["learned"] if reference is None else reference[name])}
        for row in rows:
            for key in METRICS[_group(name)]:
                if ref[row["seed"]].get(key) is None or row.get(key) is None:
                    continue
                d = abs(float(row[key]) - float(ref[row["seed"]][key]))
                out[key] = max(out.get(key, 0.0), d)
    return out


def table(results: dict[str, dict[str, Any]], plain: bool = False) -> str:
    """The spread per setting (vs the recorded evaluation); with ``plain``, that of numpy's
    forward (vs its own re-run under the first setting) below it."""
    from training.marl_ship import SHIP_COLUMNS as METRICS

    keys = [k for g in ("ugv", "uav") for k in METRICS[g]]
    head = ["setting", "kernels", "forward digest", "numpy digest", *keys, "SB3 max |diff|"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, r in results.items():
        if "error" in r:
            lines.append(f"| {name} | error: {r['error']} |" + " |" * (len(head) - 2))
            continue
        k = r["kernels"]
        kern = (
            f"{k.get('openblas_core')}, numpy V3={int(k['numpy_x86_v3'])} "
            f"V4={int(k['numpy_x86_v4'])}, torch {k['torch_capability']}, numba {k['numba_cpu']}"
        )
        s = spread(r["metrics"])
        cells = [f"{s[key]:.3g}" if key in s else "n/a" for key in keys]
        sb3 = r.get("sb3", {}).get("max_abs_diff")
        lines.append(
            f"| {name} | {kern} | {r['digests']['policy_forward']} | "
            f"{r['digests']['numpy_forward']} | " + " | ".join(cells)
            + f" | {'n/a' if sb3 is None else f'{sb3:.3g}'} |"
        )  # fmt: skip
    base = next((r for r in results.values() if "metrics_plain_numpy" in r), None)
    if plain and base is not None:
        first = next(n for n, r in results.items() if r is base)
        lines += ["", f"numpy's forward (x @ w.T + b, np.tanh), vs its re-run under {first}:", ""]
        lines += ["| setting | " + " | ".join(keys) + " |", "|" + "---|" * (len(keys) + 1)]
        for name, r in results.items():
            if "metrics_plain_numpy" not in r:
                continue
            s = spread(r["metrics_plain_numpy"], base["metrics_plain_numpy"])
            cells = [f"{s[key]:.3g}" if key in s else "n/a" for key in keys]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/cpu_spread.py", description=__doc__)
    p.add_argument("--seeds", type=int, default=3, help="first N recorded seeds (default 3)")
    p.add_argument("--only", nargs="+", choices=sorted(SETTINGS), help="these settings only")
    p.add_argument("--no-sb3", action="store_true", help="skip the SB3 comparison")
    p.add_argument(
        "--plain-numpy",
        action="store_true",
        help="also re-run with numpy's forward (x @ w.T + b, np.tanh): the spread without the "
        "fixed-order forward, against its own re-run under the first setting",
    )
    p.add_argument("--json", help="write every subprocess's report here")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--sb3", help=argparse.SUPPRESS)
    p.add_argument("--train-sb3", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error(f"--seeds must be >= 1, got {args.seeds}")
    if args.child:
        print(json.dumps(child(args.seeds, args.sb3, args.train_sb3, args.plain_numpy)))
        return 0
    names = args.only or list(SETTINGS)
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="cpu-spread-") as tmp:
        sb3 = None if args.no_sb3 else str(Path(tmp) / "sac")
        for i, name in enumerate(names):
            print(f"{name} ...", file=sys.stderr, flush=True)
            results[name] = run_setting(
                name, args.seeds, sb3, i == 0, str(Path(tmp) / "numba"), args.plain_numpy
            )
            if i == 0 and "error" in results[name]:
                sb3 = None
    print(table(results, args.plain_numpy))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
