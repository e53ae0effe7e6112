"""Versions of what a trained policy depends on (saved as ``versions.json`` by the trainers
and the export)."""

from __future__ import annotations

import platform
from importlib import metadata

#: Distributions every record names, then the ones a caller adds (e.g. torch, ray).
BASE = ("numpy", "gymnasium", "pettingzoo", "safetensors")


def versions(*extra: str) -> dict[str, str]:
    """``{"python", "numpy", ..., *extra, "recon_env", "platform"}`` -> version strings.

    extra: more distributions (``"torch"``, ``"stable_baselines3"``, ``"ray"``, ...), looked up
    in the installed metadata without importing them; one not installed reads
    ``"not installed"``.
    """
    from recon_env._version import __version__

    out = {"python": platform.python_version()}
    for name in (*BASE, *extra):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    out["recon_env"] = __version__
    out["platform"] = platform.platform()
    return out


__all__ = ["versions"]
