"""Command-line values: ``--set key=value`` overrides, integer options and output paths.

Shared by ``recon-env simulate``/``render`` (:mod:`recon_env.cli`) and ``recon-env benchmark``
(:mod:`recon_env.eval.benchmark.command`); it imports neither. A value that cannot be used raises
:class:`UsageError`, which the CLI reports on one line with exit code 2.

``--set key=value`` overrides a :class:`~recon_env.sim.config.ReconConfig` field; the value is
parsed by the field's declared type:

- ``int``, ``float``, ``str``; ``bool``: true/false, 1/0, yes/no, on/off;
- ``X | None``: ``none`` gives None;
- tuples: comma-separated (``d=0.3,0.6``, ``ugv_pos_range=-2,2``, ``tdma_order=2,0,1``); an
  empty value is the empty tuple (``d=`` together with ``n_uav=0`` gives no UAVs);
- nested tuples (``adjacency``): rows separated by ``;``, e.g. ``adjacency=0,1;1,0``;
- a union tries its alternatives in turn, ``str`` last (``tdma_order=ascending``).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from recon_env.sim.config import ReconConfig

_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}

#: What ReconConfig raises for a value it rejects (an out-of-range number can overflow while
#: it is checked); the CLI reports these as usage errors.
CONFIG_ERRORS = (TypeError, ValueError, OverflowError)


class UsageError(Exception):
    """A command-line value that cannot be used; reported on one line, exit code 2."""


# ---------------------------------------------------------------------------- value parsing
def split_top(text: str, sep: str) -> list[str]:
    """Split ``text`` on ``sep`` outside brackets: ``"A | B[C, D] | None"`` on ``|`` (the
    alternatives of a union), ``"int, tuple[float, float]"`` on ``,`` (tuple arguments)."""
    parts, depth, start = [], 0, 0
    for pos, ch in enumerate(text):
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == sep and depth == 0:
            parts.append(text[start:pos].strip())
            start = pos + 1
    parts.append(text[start:].strip())
    return parts


def _parse_scalar(kind: str, text: str) -> Any:
    text = text.strip()
    if kind == "int":
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"expected an integer, got {text!r}") from None
    if kind == "float":
        try:
            return float(text)
        except ValueError:
            raise ValueError(f"expected a number, got {text!r}") from None
    if kind == "bool":
        low = text.lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise ValueError(f"expected true/false (1/0, yes/no, on/off), got {text!r}")
    if kind == "str":
        return text
    if kind == "None":
        if text.lower() == "none":
            return None
        raise ValueError(f"expected none, got {text!r}")
    raise ValueError(f"cannot parse a value of type {kind}")


def parse_value(annotation: str, text: str) -> Any:
    """Parse ``text`` as a value of the annotation string ``annotation`` (see module doc)."""
    alternatives = split_top(annotation, "|")
    if len(alternatives) > 1:
        # Try the specific alternatives first: "none" -> None, then tuples/numbers, str last.
        order = sorted(alternatives, key=lambda a: {"None": 0, "str": 2}.get(a, 1))
        errors = []
        for alt in order:
            try:
                return parse_value(alt, text)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError("; ".join(errors))
    kind = alternatives[0]
    match = re.fullmatch(r"tuple\[(.*)\]", kind)
    if match is None:
        return _parse_scalar(kind, text)
    args = split_top(match.group(1), ",")
    nested = args[0].startswith("tuple[")
    sep = ";" if nested else ","
    text = text.strip()
    items = [] if text == "" else text.split(sep)
    if len(args) == 2 and args[1] == "...":
        return tuple(parse_value(args[0], item) for item in items)
    if len(items) != len(args):
        raise ValueError(f"expected {len(args)} values separated by {sep!r}, got {text!r}")
    return tuple(parse_value(a, item) for a, item in zip(args, items, strict=True))


def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``["key=value", ...]`` -> ReconConfig keyword overrides (raises :class:`UsageError`)."""
    fields = {f.name: f for f in dataclasses.fields(ReconConfig) if f.init}
    out: dict[str, Any] = {}
    for pair in pairs:
        key, eq, text = pair.partition("=")
        key = key.strip()
        if not eq or not key:
            raise UsageError(f"--set {pair!r}: expected key=value")
        if key not in fields:
            raise UsageError(
                f"--set {key}: unknown ReconConfig field; valid fields: "
                + ", ".join(sorted(fields))
            )
        annotation = fields[key].type
        if not isinstance(annotation, str):  # a real type object (no postponed annotations)
            annotation = getattr(annotation, "__name__", str(annotation))
        try:
            out[key] = parse_value(annotation, text)
        except ValueError as exc:
            raise UsageError(f"--set {key}={text}: {exc} (field type {annotation})") from None
    return out


def build_config(
    make: Callable[..., ReconConfig], overrides: Mapping[str, Any], what: str = "--set"
) -> ReconConfig:
    """``make(**overrides)`` (a preset or a scenario); what ReconConfig rejects
    (:data:`CONFIG_ERRORS`) becomes a :class:`UsageError` prefixed with ``what``."""
    try:
        return make(**overrides)
    except CONFIG_ERRORS as exc:
        raise UsageError(f"{what}: {config_error_text(exc, overrides)}") from None


def config_error_text(exc: BaseException, overrides: Mapping[str, Any]) -> str:
    """ReconConfig's error message, with the overrides in front (and the error's type) when
    it names none of them (an overflow while checking a huge value names no field)."""
    text = str(exc) or type(exc).__name__
    if overrides and not any(key in text for key in overrides):
        given = ", ".join(f"{key}={value!r}" for key, value in overrides.items())
        text = f"{given} rejected: {type(exc).__name__}: {text}"
    return text


# ---------------------------------------------------------------------------- options
def int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse ``type``: an integer >= ``minimum`` (``int_at_least(1)`` for counts,
    ``int_at_least(0)`` for seeds)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


def check_output_dir(path: Path, flag: str = "--out") -> None:
    """Raise :class:`UsageError` unless ``path`` is a directory or can be created as one (it
    is not an existing file, and no existing file stands where a parent folder must be).
    Nothing is created."""
    if path.exists() and not path.is_dir():
        raise UsageError(f"{flag} {path}: exists and is not a directory")
    _check_parents(path, flag)


def check_output_file(path: Path, flag: str = "--out") -> None:
    """Raise :class:`UsageError` if the file ``path`` cannot be written: it is a directory,
    or an existing file stands where one of its parent folders must be. Nothing is created;
    an existing file is overwritten."""
    if path.is_dir():
        raise UsageError(f"{flag} {path}: is a directory, not a file name")
    _check_parents(path, flag)


def _check_parents(path: Path, flag: str) -> None:
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise UsageError(f"{flag} {path}: {parent} exists and is not a directory")
            return
