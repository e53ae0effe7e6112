"""Reading what ``training.train`` writes (stable-baselines3 run folders) without running code.

A run folder holds ``model.zip`` (SB3's archive, kept for resuming training),
``config.json`` (the ``training.sb3_config.TrainConfig`` of the run), the observation statistics
(``vecnormalize.json``; runs from before the policy file format have ``vecnormalize.pkl``) and,
since that format, the policy folder files themselves (``policy.json`` +
``weights.safetensors``, :mod:`recon_env.policies.policy_file`).

:func:`sb3_policy_fields` turns a run into the arguments of
:func:`recon_env.policies.policy_file.save_policy`: ``model.zip`` is read as a zip (the plain-JSON
entries of ``data``; the weights ``policy.pth`` through ``torch.load(..., weights_only=True)``;
``:serialized:`` entries are never deserialized), the architecture from the run's own
``config.json``. A pickle is unpickled only with ``trust_pickle=True``, and then through an
unpickler that accepts the classes of a ``VecNormalize`` and nothing else.
:func:`load_sb3` does the same and returns the :class:`~recon_env.policies.policy_file.MLPPolicy`.
"""

from __future__ import annotations

import io
import json
import pickle
import re
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from recon_env.policies.policy_file import ACT_DIM, MLPPolicy, config_from_json, is_policy_folder
from recon_env.sim.config import ReconConfig

SB3_ALGORITHMS = ("PPO", "SAC", "TD3", "A2C", "DDPG")
#: The actor of each algorithm in its ``policy.pth``: (hidden prefix, output prefix, output map).
ACTORS = {
    "PPO": ("mlp_extractor.policy_net.", "action_net.", "clip"),
    "A2C": ("mlp_extractor.policy_net.", "action_net.", "clip"),
    "SAC": ("actor.latent_pi.", "actor.mu.", "tanh"),
    "TD3": ("actor.mu.", None, "tanh"),
    "DDPG": ("actor.mu.", None, "tanh"),
}
#: What ``training.train`` records in config.json that the policy depends on.
RUN_FIELDS = (
    "algo",
    "group",
    "observation",
    "net_arch",
    "activation",
    "normalize_obs",
    "clip_obs",
    "env_overrides",
)
TRUST_HINT = (
    "pass trust_pickle=True (--trust-pickle) only if you trust it, or convert the run once with "
    "`python -m training.export RUN_DIR --out DEST --trust-pickle` and load DEST"
)


# ---------------------------------------------------------------------- the run's config.json
def read_run_config(path: str | Path) -> dict[str, Any]:
    """The fields of :data:`RUN_FIELDS` from a ``config.json`` that ``training.train`` wrote,
    checked; ``"env_config"`` adds the ReconConfig trained on. ValueError names the file."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the training configuration: {exc}") from exc
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: a training configuration is a JSON object")
    missing = [k for k in RUN_FIELDS if k not in raw]
    if missing:
        raise ValueError(f"{path}: not a training.train config.json (no {missing})")
    out = {k: raw[k] for k in RUN_FIELDS}
    if str(out["algo"]).upper() not in SB3_ALGORITHMS:
        raise ValueError(f'{path}: "algo" {out["algo"]!r} is not one of {SB3_ALGORITHMS}')
    out["algo"] = str(out["algo"]).upper()
    if out["group"] not in ACT_DIM:
        raise ValueError(f'{path}: "group" must be one of {sorted(ACT_DIM)}')
    arch = out["net_arch"]
    if not isinstance(arch, list) or not all(
        isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in arch
    ):
        raise ValueError(f'{path}: "net_arch" must be a list of layer widths, got {arch!r}')
    if not isinstance(out["env_overrides"], Mapping):
        raise ValueError(f'{path}: "env_overrides" must be an object')
    try:
        out["env_config"] = config_from_json(out["env_overrides"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{path}: "env_overrides": {exc}') from exc
    return out


# ---------------------------------------------------------------------- model.zip, read as a zip
def algorithm_of(data: Mapping[str, Any]) -> str | None:
    """The algorithm named by the keys of an SB3 archive's ``data`` JSON."""
    if "clip_range" in data:
        return "PPO"
    if "target_entropy" in data:
        return "SAC"
    if "policy_delay" in data:
        ddpg = data.get("policy_delay") == 1 and data.get("target_noise_clip") == 0.0
        return "DDPG" if ddpg else "TD3"
    if "gae_lambda" in data:
        return "A2C"
    return None


def read_sb3_zip(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(plain-JSON entries of ``data``, ``policy.pth`` as numpy arrays) of an SB3 archive.

    The ``:serialized:`` (cloudpickle) entries of ``data`` are never decoded (their keys map
    to None); the weights go
    through ``torch.load(..., weights_only=True)``. ValueError names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: does not exist")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            for needed in ("data", "policy.pth"):
                if needed not in names:
                    raise ValueError(f"{path}: not a stable-baselines3 archive (no {needed!r})")
            data_raw, weights_raw = zf.read("data"), zf.read("policy.pth")
    except (zipfile.BadZipFile, OSError, EOFError, zipfile.LargeZipFile) as exc:
        raise ValueError(f"{path}: not a zip file (an SB3 archive): {exc}") from exc
    try:
        data = json.loads(data_raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: its 'data' entry is not JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path}: its 'data' entry is not a JSON object")
    plain = {  # a serialized entry keeps its key (algorithm_of reads keys), not its value
        k: None if isinstance(v, dict) and ":serialized:" in v else v for k, v in data.items()
    }
    try:
        import torch
    except ImportError:
        raise ValueError(f"{path}: reading SB3 weights needs torch (pip install torch)") from None
    try:
        state = torch.load(io.BytesIO(weights_raw), map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated file, or one that is not a plain state dict
        raise ValueError(f"{path}: cannot read policy.pth as plain weights: {exc}") from exc
    if not isinstance(state, Mapping) or not all(torch.is_tensor(v) for v in state.values()):
        raise ValueError(f"{path}: policy.pth is not a state dict of tensors")
    arrays = {str(k): v.detach().cpu().numpy() for k, v in state.items()}
    return plain, arrays


def actor_layers(
    state: Mapping[str, np.ndarray], algorithm: str, where: Any = "the model"
) -> tuple[list[tuple[np.ndarray, np.ndarray]], str]:
    """The deterministic actor of an SB3 MlpPolicy state dict: ([(W, b), ...], output map)."""
    if algorithm not in ACTORS:
        raise ValueError(f"{where}: no actor layout for algorithm {algorithm!r}")
    hidden_prefix, out_prefix, output = ACTORS[algorithm]
    pat = re.compile(re.escape(hidden_prefix) + r"(\d+)\.weight$")
    idx = sorted(int(m.group(1)) for k in state if (m := pat.match(k)))
    layers = []
    for i in idx:
        w, b = f"{hidden_prefix}{i}.weight", f"{hidden_prefix}{i}.bias"
        if b not in state:
            raise ValueError(f"{where}: {w} has no bias {b}")
        layers.append((state[w], state[b]))
    if out_prefix is not None:
        w, b = f"{out_prefix}weight", f"{out_prefix}bias"
        if w not in state or b not in state:
            raise ValueError(f"{where}: no {algorithm} actor output layer ({w}, {b})")
        layers.append((state[w], state[b]))
    if len(layers) < 1:
        raise ValueError(f"{where}: no {algorithm} actor weights ({hidden_prefix}*)")
    return layers, output


# ---------------------------------------------------------------------- normalization statistics
def vecnormalize_to_json(venv: Any) -> dict[str, Any]:
    """The statistics of a ``VecNormalize`` as JSON (what ``vecnormalize.json`` holds)."""

    def rms(r: Any) -> dict[str, Any]:
        return {
            "mean": np.asarray(r.mean, dtype=np.float64).ravel().tolist(),
            "var": np.asarray(r.var, dtype=np.float64).ravel().tolist(),
            "count": float(r.count),
            "shape": list(np.shape(r.mean)),
        }

    return {
        "format": "recon-env-vecnormalize",
        "version": 1,
        "norm_obs": bool(venv.norm_obs),
        "norm_reward": bool(venv.norm_reward),
        "clip_obs": float(venv.clip_obs),
        "clip_reward": float(venv.clip_reward),
        "gamma": float(venv.gamma),
        "epsilon": float(venv.epsilon),
        "obs_rms": rms(venv.obs_rms),
        "ret_rms": rms(venv.ret_rms),
    }


def read_vecnormalize_json(path: str | Path) -> dict[str, Any]:
    """A ``vecnormalize.json``, checked (finite statistics, var >= 0)."""
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read normalization statistics: {exc}") from exc
    ok = (
        isinstance(d, dict)
        and d.get("format") == "recon-env-vecnormalize"
        and all(isinstance(d.get(k), dict) for k in ("obs_rms", "ret_rms"))
    )
    if not ok:
        raise ValueError(f"{path}: not a recon-env-vecnormalize file")
    for key in ("obs_rms", "ret_rms"):
        for part in ("mean", "var"):
            try:
                arr = np.asarray(d[key][part], dtype=np.float64)
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{path}: {key}.{part}: {exc}") from exc
            if arr.ndim != 1 or not np.isfinite(arr).all() or (part == "var" and (arr < 0).any()):
                raise ValueError(f"{path}: {key}.{part} must be finite numbers (var >= 0)")
    return d


def restore_vecnormalize(venv: Any, stats: Mapping[str, Any]) -> None:
    """Put :func:`vecnormalize_to_json` statistics back into a ``VecNormalize``."""
    for key in ("obs_rms", "ret_rms"):
        r, s = getattr(venv, key), stats[key]
        shape = tuple(s.get("shape", np.shape(r.mean)))
        r.mean = np.asarray(s["mean"], dtype=np.float64).reshape(shape)
        r.var = np.asarray(s["var"], dtype=np.float64).reshape(shape)
        r.count = float(s["count"])
    for key in ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon"):
        setattr(venv, key, stats[key])


# Every global a pickled VecNormalize (SB3 2.x, gymnasium Box spaces, numpy >= 1.26) refers to.
_VECNORMALIZE_GLOBALS = {
    ("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"),
    ("stable_baselines3.common.running_mean_std", "RunningMeanStd"),
    ("gymnasium.spaces.box", "Box"),
    ("numpy", "dtype"),
    ("numpy", "ndarray"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy.random._pickle", "__generator_ctor"),
    ("numpy.random._pickle", "__bit_generator_ctor"),
    ("numpy.random._pickle", "__randomstate_ctor"),
    ("numpy.random._pcg64", "PCG64"),
    ("numpy.random._pcg64", "PCG64DXSM"),
    ("numpy.random._mt19937", "MT19937"),
    ("numpy.random._philox", "Philox"),
    ("numpy.random._sfc64", "SFC64"),
    ("numpy.random.bit_generator", "SeedSequence"),
    ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
}


class _VecNormalizeUnpickler(pickle.Unpickler):
    def __init__(self, file: Any, where: Path) -> None:
        super().__init__(file)
        self.where = where

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _VECNORMALIZE_GLOBALS:
            raise ValueError(
                f"{self.where}: not a VecNormalize pickle: it refers to {module}.{name}, which "
                "a VecNormalize does not (refused before anything ran)"
            )
        return super().find_class(module, name)


def read_vecnormalize_pickle(path: str | Path, *, trust_pickle: bool = False) -> dict[str, Any]:
    """The statistics of a ``vecnormalize.pkl`` as :func:`vecnormalize_to_json` gives them.

    Refused unless ``trust_pickle``; even then only the classes of a ``VecNormalize`` may be
    named in it (anything else is refused before it runs), and the result must be a
    ``VecNormalize``. ValueError names the file.
    """
    path = Path(path)
    if not trust_pickle:
        raise ValueError(f"{path}: is a pickle, which can run code when loaded; {TRUST_HINT}")
    try:
        from stable_baselines3.common.vec_env import VecNormalize
    except ImportError:
        raise ValueError(f"{path}: reading a VecNormalize pickle needs stable-baselines3") from None
    try:
        with path.open("rb") as fh:
            obj = _VecNormalizeUnpickler(fh, path).load()
    except ValueError:
        raise
    except Exception as exc:  # truncated or corrupted: UnpicklingError, EOFError, ...
        raise ValueError(f"{path}: cannot unpickle: {type(exc).__name__}: {exc}") from exc
    if not isinstance(obj, VecNormalize):
        raise ValueError(f"{path}: holds a {type(obj).__name__}, not a VecNormalize")
    try:
        return vecnormalize_to_json(obj)
    except Exception as exc:
        raise ValueError(f"{path}: an incomplete VecNormalize: {exc}") from exc


def obs_norm_of(stats: Mapping[str, Any] | None, obs_dim: int, where: Any) -> dict | None:
    """``policy.json``'s ``obs_norm`` from VecNormalize statistics (None: not normalized)."""
    if stats is None or not stats["norm_obs"]:
        return None
    shape = tuple(np.shape(stats["obs_rms"]["mean"]))
    if shape != (obs_dim,):
        raise ValueError(
            f"{where}: the normalization statistics have shape {shape}, but the policy "
            f"observes ({obs_dim},)"
        )
    return {
        "mean": list(stats["obs_rms"]["mean"]),
        "var": list(stats["obs_rms"]["var"]),
        "clip": float(stats["clip_obs"]),
        "epsilon": float(stats["epsilon"]),
    }


def run_stats(
    folder: Path, *, trust_pickle: bool = False
) -> tuple[dict[str, Any] | None, Path | None]:
    """(statistics, file) of a run's VecNormalize: ``vecnormalize.json``, else
    ``vecnormalize.pkl`` (only with ``trust_pickle``), else (None, None)."""
    js, pk = folder / "vecnormalize.json", folder / "vecnormalize.pkl"
    if js.is_file():
        return read_vecnormalize_json(js), js
    if pk.is_file():
        return read_vecnormalize_pickle(pk, trust_pickle=trust_pickle), pk
    return None, None


# ---------------------------------------------------------------------- run -> policy
def _locate(path: str | Path) -> tuple[Path, Path]:
    path = Path(path)
    if path.is_dir():
        return path, path / "model.zip"
    return path.parent, path


def sb3_policy_fields(path: str | Path, *, trust_pickle: bool = False) -> dict[str, Any]:
    """The :func:`~recon_env.policies.policy_file.save_policy` arguments of a ``training.train`` run
    (its folder or its ``model.zip`` with ``config.json`` beside), read without running code
    (a ``vecnormalize.pkl`` only with ``trust_pickle``)."""
    folder, zip_path = _locate(path)
    cfg_path = folder / "config.json"
    if not cfg_path.is_file():
        raise ValueError(
            f"{cfg_path}: does not exist (the architecture is rebuilt from the run's config.json)"
        )
    run = read_run_config(cfg_path)
    plain, state = read_sb3_zip(zip_path)
    named = algorithm_of(plain)
    if named is not None and named != run["algo"]:
        raise ValueError(f"{zip_path}: is a {named} archive, but {cfg_path} says {run['algo']}")
    layers, output = actor_layers(state, run["algo"], zip_path)
    widths = [int(np.shape(w)[0]) for w, _ in layers[:-1]]
    if widths != list(run["net_arch"]):
        raise ValueError(
            f"{zip_path}: actor hidden layers {widths} differ from net_arch "
            f"{run['net_arch']} in {cfg_path}"
        )
    stats, stats_file = None, None
    if run["normalize_obs"]:
        stats, stats_file = run_stats(folder, trust_pickle=trust_pickle)
        if stats is None:
            raise ValueError(
                f"{folder}: the run normalized observations, but neither vecnormalize.json "
                "nor vecnormalize.pkl is there"
            )
    obs_dim = int(np.shape(layers[0][0])[1])
    return {
        "group": run["group"],
        "layers": layers,
        "activation": run["activation"],
        "output": output,
        "observation": run["observation"],
        "obs_norm": obs_norm_of(stats, obs_dim, stats_file),
        "config": run["env_config"],
        "algorithm": run["algo"],
        "training": {k: plain[k] for k in ("num_timesteps", "seed") if k in plain},
    }


def _foreign_fields(zip_path: Path, trust_pickle: bool) -> dict[str, Any]:
    """An SB3 archive with no ``config.json`` beside it: ``ALGO.load`` once (its algorithm
    from the ``data`` keys), which deserializes its entries, so only with ``trust_pickle``."""
    if not trust_pickle:
        raise ValueError(f"{zip_path}: an SB3 archive holds pickled entries; {TRUST_HINT}")
    plain, _ = read_sb3_zip(zip_path)
    algo = algorithm_of(plain)
    if algo is None:
        raise ValueError(f"{zip_path}: its data names none of {SB3_ALGORITHMS}")
    import stable_baselines3 as sb3

    try:
        model = getattr(sb3, algo).load(str(zip_path), device="cpu")
    except Exception as exc:
        raise ValueError(f"{zip_path}: {algo}.load failed: {type(exc).__name__}: {exc}") from exc
    act = model.action_space
    dims = {v: g for g, v in ACT_DIM.items()}
    if getattr(act, "shape", None) is None or len(act.shape) != 1 or act.shape[0] not in dims:
        raise ValueError(f"{zip_path}: action space {act} is neither a UAV's nor a UGV's")
    if not (np.allclose(act.low, -1.0) and np.allclose(act.high, 1.0)):
        raise ValueError(f"{zip_path}: only models trained on normalized actions [-1, 1]")
    state = {k: v.detach().cpu().numpy() for k, v in model.policy.state_dict().items()}
    layers, output = actor_layers(state, algo, zip_path)
    fn = getattr(model.policy, "activation_fn", None)
    name = getattr(fn, "__name__", "").lower()
    if name not in ("tanh", "relu"):
        raise ValueError(f"{zip_path}: activation {fn!r} is neither Tanh nor ReLU")
    obs_dim = int(np.shape(layers[0][0])[1])
    stats = None
    pk = zip_path.with_name("vecnormalize.pkl")
    if pk.is_file():
        stats = read_vecnormalize_pickle(pk, trust_pickle=trust_pickle)
    return {
        "group": dims[act.shape[0]],
        "layers": layers,
        "activation": name,
        "output": output,
        "observation": "default",
        "obs_norm": obs_norm_of(stats, obs_dim, pk),
        "config": None,
        "algorithm": algo,
        "training": {k: plain[k] for k in ("num_timesteps", "seed") if k in plain},
    }


def load_sb3(
    path: str | Path,
    config: ReconConfig | None = None,
    *,
    normalize_actions: bool | None = None,
    trust_pickle: bool = False,
    cls: type[MLPPolicy] = MLPPolicy,
) -> MLPPolicy:
    """A policy from an SB3 run folder or ``model.zip`` (not a policy folder), as an
    :class:`~recon_env.policies.policy_file.MLPPolicy`. Only with ``trust_pickle=True``: an SB3
    archive and a ``vecnormalize.pkl`` are pickles. With the run's ``config.json`` beside it the
    archive is read as a zip (nothing deserialized); without, ``ALGO.load`` runs once."""
    folder, zip_path = _locate(path)
    if is_policy_folder(folder) and Path(path).is_dir():
        raise ValueError(f"{folder}: is a policy folder; load it with load_policy")
    if not zip_path.is_file():
        raise ValueError(f"{zip_path}: does not exist")
    if not zipfile.is_zipfile(zip_path):
        raise ValueError(f"{zip_path}: not a zip file (an SB3 archive)")
    if not trust_pickle:
        hint = (
            f"its folder {folder} is a policy folder: load that"
            if is_policy_folder(folder)
            else TRUST_HINT
        )
        raise ValueError(f"{zip_path}: an SB3 archive holds pickled entries; {hint}")
    if (folder / "config.json").is_file():
        fields = sb3_policy_fields(zip_path, trust_pickle=trust_pickle)
    else:
        fields = _foreign_fields(zip_path, trust_pickle)
    return policy_from_fields(
        fields, config, normalize_actions=normalize_actions, name=str(zip_path), cls=cls
    )


def policy_from_fields(
    fields: Mapping[str, Any],
    config: ReconConfig | None = None,
    *,
    normalize_actions: bool | None = None,
    name: str = "policy",
    cls: type[MLPPolicy] = MLPPolicy,
) -> MLPPolicy:
    """An :class:`MLPPolicy` from :func:`sb3_policy_fields` (in memory, through the same checks
    as a saved policy folder)."""
    return cls.from_fields(fields, config, normalize_actions=normalize_actions, name=name)


__all__ = [
    "SB3_ALGORITHMS",
    "actor_layers",
    "algorithm_of",
    "load_sb3",
    "obs_norm_of",
    "read_run_config",
    "read_sb3_zip",
    "read_vecnormalize_json",
    "read_vecnormalize_pickle",
    "restore_vecnormalize",
    "run_stats",
    "sb3_policy_fields",
    "vecnormalize_to_json",
]
