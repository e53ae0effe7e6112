"""Versions of what a trained policy depends on: the installed packages (saved as
``versions.json`` by the trainers and the export) and the analytic reference laws a residual
policy acts around (:data:`REFERENCE_LAWS`, recorded in every ``policy.json``)."""

from __future__ import annotations

import ast
import hashlib
import inspect
import io
import platform
import re
import textwrap
import tokenize
import types
from dataclasses import dataclass
from importlib import metadata
from typing import Any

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


# ---------------------------------------------------------------------- reference laws
@dataclass(frozen=True)
class ReferenceLaw:
    """The analytic law of one group, as a residual policy flies around it.

    ``version``: the name a policy file records (``"reference_laws"`` of ``policy.json``);
    bumped by hand when what the law computes changes. ``labels``: the equations of
    docs/model.md it is made of (their compiled functions:
    :data:`recon_env.sim.equation_table.EQUATIONS`). ``roots``: further dotted functions of the law
    (the readers of the observation rows, the loader's reference action). ``fingerprint``:
    :func:`law_fingerprint` of that code when ``version`` was set; ``tests/test_residual.py``
    recomputes it, so a change to the code of the law cannot pass unnoticed: either the law changed
    (bump ``version``: residual policies trained around the old one then refuse to load) or only its
    spelling did (record the new fingerprint, same version).
    """

    group: str
    version: str
    labels: tuple[str, ...]
    roots: tuple[str, ...]
    fingerprint: str


#: The version every policy file without ``"reference_laws"`` is read as (the laws of the
#: shipped policies when versions were first recorded).
FIRST_LAW_VERSIONS = {"ugv": "ugv-1", "uav": "uav-1"}

#: The analytic law of each group (M3-M7 for the UGVs; M10-M14 and M16 for the UAVs).
REFERENCE_LAWS: dict[str, ReferenceLaw] = {
    "ugv": ReferenceLaw(
        group="ugv",
        version="ugv-1",
        labels=("M3", "M4", "M5", "M6", "M7"),
        roots=(
            "recon_env.sim.kernels.rows.ugv_accel_row",
            "recon_env.policies.policy_file.reference_action",
        ),
        fingerprint="04d9e3d7afef1873",
    ),
    "uav": ReferenceLaw(
        group="uav",
        version="uav-1",
        labels=("M10", "M11", "M12", "M13", "M14", "M16"),
        roots=(
            "recon_env.sim.kernels.rows.uav_rate_row",
            "recon_env.policies.policy_file.reference_action",
            "recon_env.task.set_observations.uav_reference_rate",
        ),
        fingerprint="4332c546d7a1b285",
    ),
}

#: What a law version looks like: a short ASCII name (``"uav-1"``, ``"ugv-2"``).
LAW_VERSION_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
#: The modules (by their last name, so that moving them changes nothing) whose functions a
#: law's code follows into: the scalar equations, the row readers and the layout offsets.
_LAW_MODULES = ("equations", "rows", "params")
#: the numba options that change what a function computes (the others: caching, the GIL,
#: bounds checks, which numba versions spell differently, do not)
_ARITHMETIC_OPTIONS = ("fastmath", "error_model")


def reference_laws() -> dict[str, str]:
    """``{"ugv": version, "uav": version}``: the versions of the analytic laws of this code."""
    return {g: law.version for g, law in REFERENCE_LAWS.items()}


def _normalized_source(fn: Any) -> str:
    """The tokens of ``fn``'s source without comments, blank lines and docstrings (so a
    comment or a reformat does not change the fingerprint; any code change does)."""
    src = textwrap.dedent(inspect.getsource(fn))
    # where an imported name lives is not the law: a module moved to another folder leaves it
    src = re.sub(r"\bfrom\s+[\w.]+\s+import\b", "from _ import", src)
    docs = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef) and node.body:
            first = node.body[0]
            value = first.value if isinstance(first, ast.Expr) else None
            if isinstance(value, ast.Constant) and isinstance(value.value, str):
                docs.add((first.lineno, first.col_offset))
    out: list[str] = []
    skip_newline = False
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        kind = tok.type
        if kind in (tokenize.COMMENT, tokenize.NL, tokenize.ENCODING, tokenize.ENDMARKER):
            continue
        if kind == tokenize.STRING and tok.start in docs:
            skip_newline = True
            continue
        if kind == tokenize.NEWLINE:
            if not skip_newline:
                out.append("\n")
            skip_newline = False
            continue
        out.append({tokenize.INDENT: "<indent>", tokenize.DEDENT: "<dedent>"}.get(kind, tok.string))
    return " ".join(out)


def _code_names(code: Any) -> set[str]:
    names = set(code.co_names)
    for const in code.co_consts:
        if hasattr(const, "co_names"):
            names |= _code_names(const)
    return names


def _law_code(group: str) -> dict[str, str]:
    """Qualified name -> normalized source (and numba options, and the module constants it
    reads) of every function of ``group``'s law: the compiled functions of its equations and
    its roots, and the functions of :data:`_LAW_MODULES` they call, transitively."""
    from recon_env.sim.equation_table import EQUATIONS, resolve

    law = REFERENCE_LAWS[group]
    kernels = [e.kernel for e in EQUATIONS if e.label in law.labels]
    missing = set(law.labels) - {e.label for e in EQUATIONS}
    if missing:
        raise ValueError(f"reference law {law.version!r}: no equation {sorted(missing)}")
    todo = [resolve(p) for p in (*kernels, *law.roots)]
    seen: dict[str, str] = {}
    while todo:
        obj = todo.pop()
        fn = getattr(obj, "py_func", obj)
        key = fn.__qualname__  # not the module: a move of the file changes nothing
        if key in seen:
            continue
        options = getattr(obj, "targetoptions", {})
        kept = [(k, repr(options[k])) for k in _ARITHMETIC_OPTIONS if k in options]
        consts = []
        for name in sorted(_code_names(fn.__code__)):
            value = fn.__globals__.get(name)
            target = getattr(value, "py_func", value)
            module = getattr(target, "__module__", None) or ""
            if (
                isinstance(target, types.FunctionType)
                and module.startswith("recon_env.")
                and module.rsplit(".", 1)[-1] in _LAW_MODULES
            ):
                todo.append(value)
            elif isinstance(value, bool | int | float | str) and not name.startswith("__"):
                consts.append(f"{name}={value!r}")
        seen[key] = "\n".join([_normalized_source(fn), repr(kept), *consts])
    return seen


def law_fingerprint(group: str) -> str:
    """A digest of the code of ``group``'s analytic law (:func:`_law_code`): 16 hex digits
    that change with any change to the arithmetic, the constants or the numba options of its
    functions, and not with comments, docstrings or formatting."""
    code = _law_code(group)
    text = "\n\n".join(f"{k}\n{v}" for k, v in sorted(code.items()))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


__all__ = [
    "FIRST_LAW_VERSIONS",
    "LAW_VERSION_PATTERN",
    "REFERENCE_LAWS",
    "ReferenceLaw",
    "law_fingerprint",
    "reference_laws",
    "versions",
]
