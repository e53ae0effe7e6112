"""The per-agent infos of every entry point (the PettingZoo env, the Gymnasium views, the SB3
VecEnv): one table of keys (:data:`INFO_KEYS`) and the builders of their dicts from a
:class:`recon_env.team.BatchedTeam`'s metrics, the dict displays generated once per key tuple.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from recon_env.team import BatchedTeam


#: Per-agent info keys of every entry point, per group: metric of :meth:`BatchedTeam.metrics`
#: -> info key (besides ``step`` and ``action_clipped``). UGV: ``ages`` of its neighbour-slot
#: table entries [steps], ``min_distance`` [m], ``velocity_error`` [m/s] (to the team mean);
#: UAV: ``radius_error`` [m], ``avoiding`` (A_m of M13 non-empty), ``min_separation`` [m],
#: ``omega`` applied [rad/s].
INFO_KEYS = {
    "ugv": {
        "ugv_ages": "ages",
        "ugv_min_distance": "min_distance",
        "ugv_velocity_error": "velocity_error",
    },
    "uav": {
        "uav_radius_error": "radius_error",
        "uav_avoiding": "avoiding",
        "uav_min_separation": "min_separation",
        "uav_omega": "omega",
    },
}


def info_columns(
    team: BatchedTeam, group: str, metrics: Mapping[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """The infos of ``group``'s agents as (B, n[, ...]) arrays: ``step``, ``action_clipped``
    and the :data:`INFO_KEYS` metrics (from ``metrics``, :meth:`BatchedTeam.metrics`' output)."""
    n = len(team.names[group])
    cols = {
        "step": np.repeat(team.core.k[:, None], n, axis=1),
        "action_clipped": team.clipped[group],
    }
    cols.update({key: metrics[name] for name, key in INFO_KEYS[group].items()})
    return cols


def agent_infos(
    team: BatchedTeam,
    group: str,
    metrics: Mapping[str, np.ndarray],
    extra: Mapping[str, Sequence[Any]] | None = None,
) -> list[dict[str, Any]]:
    """One info dict per agent of ``group`` in every environment, in slot order ``b * n + i``:
    the values of :func:`info_columns` as Python scalars (``ages``: the agent's row, an
    array), and the per-slot values of ``extra`` (key -> B * n values)."""
    B, n = team.B, len(team.names[group])
    keys, one = _INFO_ROW_KEYS[group], B == 1  # B = 1: the ParallelEnv's case, every step
    values = [team.core.k.tolist() * n if one else np.repeat(team.core.k, n).tolist()]
    for c in (team.clipped[group], *map(metrics.__getitem__, INFO_KEYS[group])):
        c = c[0] if one else c.reshape(B * n, *c.shape[2:])
        values.append(c.tolist() if c.ndim == 1 else list(c))
    if not extra:
        return _INFO_ROWS[group](*values)
    values += extra.values()
    return _dict_rows((*keys, *extra))(*values)


def agent_infos_by_name(
    team: BatchedTeam, groups: Sequence[str], metrics: Mapping[str, np.ndarray]
) -> dict[str, dict[str, Any]]:
    """``{agent name: info dict}`` for the agents of ``groups`` in a one-environment team, the
    dicts of :func:`agent_infos` (the ParallelEnv's infos, every step)."""
    if team.B != 1:
        raise ValueError(f"agent_infos_by_name: a team of one environment, not {team.B}")
    rows = _named_info_rows(tuple(groups))
    return rows(team.names, team.core.k.item(), team.clipped, metrics)


#: The keys of an :func:`agent_infos` dict, per group, in order.
_INFO_ROW_KEYS = {g: ("step", "action_clipped", *keys.values()) for g, keys in INFO_KEYS.items()}


@functools.cache
def _dict_rows(keys: tuple[str, ...]) -> Callable[..., list[dict[str, Any]]]:
    """``rows(*columns)``: one dict with ``keys`` per row of the columns. Compiled once per key
    tuple, because a dict display is several times faster than ``dict(zip(keys, row))``
    (measured: 1.5 against 7 us for the 7 UGV infos of a ParallelEnv step)."""
    if not all(isinstance(k, str) and k.isidentifier() for k in keys):
        raise ValueError(f"info keys must be identifiers, got {keys}")
    cols = ", ".join(f"c{i}" for i in range(len(keys)))
    vals = ", ".join(f"v{i}" for i in range(len(keys)))
    display = ", ".join(f"{k!r}: v{i}" for i, k in enumerate(keys))
    src = f"def rows({cols}):\n    return [{{{display}}} for {vals}, in zip({cols}, strict=True)]\n"
    return _compiled(src, f"<info rows {keys}>")


@functools.cache
def _named_info_rows(groups: tuple[str, ...]) -> Callable[..., dict[str, dict[str, Any]]]:
    """``rows(names, step, clipped, metrics)``: :func:`agent_infos_by_name` of ``groups``, the
    columns of :func:`agent_infos` (B = 1) read in straight-line code and the dicts stored by
    name in one pass (measured on the ParallelEnv's 11 infos, metrics aside: 6.6 us against
    9.6 us for the lists of :func:`agent_infos` zipped with the names)."""
    lines = ["def rows(names, step, clipped, metrics):", "    infos = {}"]
    for group in groups:
        keys = _INFO_ROW_KEYS[group]
        lines.append(f"    c1 = clipped[{group!r}][0].tolist()")
        for i, name in enumerate(INFO_KEYS[group], start=2):
            lines.append(f"    c{i} = metrics[{name!r}][0]")
            lines.append(f"    c{i} = c{i}.tolist() if c{i}.ndim == 1 else list(c{i})")
        rest = range(1, len(keys))
        cols, vals = ", ".join(f"c{i}" for i in rest), ", ".join(f"v{i}" for i in rest)
        display = ", ".join([f"{keys[0]!r}: step"] + [f"{keys[i]!r}: v{i}" for i in rest])
        lines.append(f"    for a, {vals} in zip(names[{group!r}], {cols}, strict=True):")
        lines.append(f"        infos[a] = {{{display}}}")
    lines.append("    return infos")
    return _compiled("\n".join(lines) + "\n", f"<named info rows {groups}>")


def _compiled(src: str, name: str) -> Callable[..., Any]:
    """The function ``rows`` defined by ``src`` (generated here from fixed key names)."""
    namespace: dict[str, Any] = {}
    exec(compile(src, name, "exec"), namespace)
    return namespace["rows"]


_INFO_ROWS = {g: _dict_rows(keys) for g, keys in _INFO_ROW_KEYS.items()}
