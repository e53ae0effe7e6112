"""The per-agent infos of every entry point (the PettingZoo env, the Gymnasium views, the SB3
VecEnv, through :class:`recon_env.episode.Episodes`): one table of keys (:data:`INFO_KEYS`)
and the builders of their dicts from a :class:`recon_env.team.BatchedTeam`'s metrics.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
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
    one = B == 1  # B = 1: the ParallelEnv's case, every step
    values = [team.core.k.tolist() * n if one else np.repeat(team.core.k, n).tolist()]
    for c in (team.clipped[group], *map(metrics.__getitem__, INFO_KEYS[group])):
        c = c[0] if one else c.reshape(B * n, *c.shape[2:])
        values.append(c.tolist() if c.ndim == 1 else list(c))
    by_slot: dict[int, dict[str, Any]] = {}
    _ROWS[group](by_slot, range(B * n), *values)
    rows = list(by_slot.values())
    for key, column in (extra or {}).items():
        for row, value in zip(rows, column, strict=True):
            row[key] = value
    return rows


def agent_infos_by_name(
    team: BatchedTeam, groups: Sequence[str], metrics: Mapping[str, np.ndarray]
) -> dict[str, dict[str, Any]]:
    """``{agent name: info dict}`` for the agents of ``groups`` in a one-environment team, the
    dicts of :func:`agent_infos` (the ParallelEnv's infos, every step)."""
    if team.B != 1:
        raise ValueError(f"agent_infos_by_name: a team of one environment, not {team.B}")
    step = team.core.k.item()
    infos: dict[str, dict[str, Any]] = {}
    for group in groups:
        names = team.names[group]
        columns = [_column(metrics[name][0]) for name in INFO_KEYS[group]]
        _ROWS[group](infos, names, [step] * len(names), team.clipped[group][0].tolist(), *columns)
    return infos


def group_infos(
    team: BatchedTeam, group: str, metrics: Mapping[str, np.ndarray]
) -> list[dict[str, Any]]:
    """Per environment the info of ``group``'s agents as one joint agent: ``step`` (an int)
    and each :func:`info_columns` value as an array over the group (a copy)."""
    cols = info_columns(team, group, metrics)
    del cols["step"]
    return [
        {"step": int(k), **{key: np.array(col[b]) for key, col in cols.items()}}
        for b, k in enumerate(team.core.k)
    ]


def _column(values: np.ndarray) -> list[Any]:
    """One agent's value per item: Python scalars of a 1-D column, rows of a 2-D one."""
    return values.tolist() if values.ndim == 1 else list(values)


# The rows of each group, written out as dict displays (several times faster than
# ``dict(zip(keys, row))``: 1.5 against 7 us for the 7 UGV infos of a ParallelEnv step), stored
# under the agents' names (or slots); their keys are checked against INFO_KEYS below, at import.
def _ugv_rows(
    out: dict[Any, dict[str, Any]],
    names: Iterable[Any],
    step: Iterable[int],
    clipped: list[bool],
    ages: list[Any],
    dist: list[float],
    vel: list[float],
) -> None:
    for name, k, c, a, d, v in zip(names, step, clipped, ages, dist, vel, strict=True):
        out[name] = {
            "step": k,
            "action_clipped": c,
            "ages": a,
            "min_distance": d,
            "velocity_error": v,
        }


def _uav_rows(
    out: dict[Any, dict[str, Any]],
    names: Iterable[Any],
    step: Iterable[int],
    clipped: list[bool],
    radius: list[float],
    avoiding: list[bool],
    separation: list[float],
    omega: list[float],
) -> None:
    for name, k, c, r, a, s, w in zip(
        names, step, clipped, radius, avoiding, separation, omega, strict=True
    ):
        out[name] = {
            "step": k,
            "action_clipped": c,
            "radius_error": r,
            "avoiding": a,
            "min_separation": s,
            "omega": w,
        }


_ROWS: dict[str, Callable[..., None]] = {"ugv": _ugv_rows, "uav": _uav_rows}

#: The keys of an :func:`agent_infos` dict, per group, in order.
_INFO_ROW_KEYS = {g: ("step", "action_clipped", *keys.values()) for g, keys in INFO_KEYS.items()}

for _group, _keys in _INFO_ROW_KEYS.items():
    _out: dict[Any, dict[str, Any]] = {}
    _ROWS[_group](_out, *([0] for _ in range(len(_keys) + 1)))
    _written = tuple(_out[0])
    if _written != _keys:  # a key added to INFO_KEYS must be added to its row too
        raise RuntimeError(f"infos: the {_group} rows write {_written}, INFO_KEYS gives {_keys}")
