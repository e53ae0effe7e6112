"""The per-agent infos of every entry point (the PettingZoo env, the Gymnasium views, the SB3
VecEnv, through :class:`recon_env.task.episode.Episodes`): one table of keys (:data:`INFO_KEYS`)
and the builders of their dicts from a :class:`recon_env.task.team.BatchedTeam`'s metrics.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from recon_env.task.team import BatchedTeam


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
    column: Callable[[np.ndarray], list[Any]]
    if B == 1:  # the single-environment APIs, every step
        steps, column = [team.core.k.item()] * n, _first_row
    else:
        steps = np.repeat(team.core.k, n).tolist()

        def by_slot_column(c: np.ndarray) -> list[Any]:
            c = c.reshape(B * n, *c.shape[2:])
            return c.tolist() if c.ndim == 1 else list(c)

        column = by_slot_column

    by_slot: dict[int, dict[str, Any]] = {}
    _ROWS[group](by_slot, range(B * n), steps, column(team.clipped[group]), metrics, column)
    rows = list(by_slot.values())
    for key, values in (extra or {}).items():
        for row, value in zip(rows, values, strict=True):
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
    clipped = team.clipped
    for group in groups:
        names = team.names[group]
        steps = [step] * len(names)
        _ROWS[group](infos, names, steps, clipped[group].tolist()[0], metrics, _first_row)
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


def _first_row(values: np.ndarray) -> list[Any]:
    """Per agent of a one-environment column (1, n[, ...]): a Python scalar, or its row."""
    return values.tolist()[0] if values.ndim == 2 else list(values[0])


# The rows of each group as plain dict displays (several times faster than
# ``dict(zip(keys, row))``), stored under the agents' names (or slots): ``column`` turns a
# metric of :meth:`BatchedTeam.metrics` into one value per agent. Their keys are checked
# against INFO_KEYS below, at import.
def _ugv_rows(
    out: dict[Any, dict[str, Any]],
    keys: Iterable[Any],
    steps: list[int],
    clipped: list[bool],
    m: Mapping[str, np.ndarray],
    column: Callable[[np.ndarray], list[Any]],
) -> None:
    ages, dist = column(m["ugv_ages"]), column(m["ugv_min_distance"])
    vel = column(m["ugv_velocity_error"])
    for key, k, c, a, d, v in zip(keys, steps, clipped, ages, dist, vel, strict=True):
        out[key] = {
            "step": k,
            "action_clipped": c,
            "ages": a,
            "min_distance": d,
            "velocity_error": v,
        }


def _uav_rows(
    out: dict[Any, dict[str, Any]],
    keys: Iterable[Any],
    steps: list[int],
    clipped: list[bool],
    m: Mapping[str, np.ndarray],
    column: Callable[[np.ndarray], list[Any]],
) -> None:
    radius, avoiding = column(m["uav_radius_error"]), column(m["uav_avoiding"])
    sep, omega = column(m["uav_min_separation"]), column(m["uav_omega"])
    for key, k, c, r, a, s, w in zip(
        keys, steps, clipped, radius, avoiding, sep, omega, strict=True
    ):
        out[key] = {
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
    _metrics = {name: np.zeros((1, 1)) for name in INFO_KEYS[_group]}
    _ROWS[_group](_out, [0], [0], [False], _metrics, _first_row)
    _written = tuple(_out[0])
    if _written != _keys:  # a key added to INFO_KEYS must be added to its row too
        raise RuntimeError(f"infos: the {_group} rows write {_written}, INFO_KEYS gives {_keys}")
