"""The TensorDict layout of the batched team for TorchRL (:mod:`recon_env.envs.torchrl`):
the group map, the specs and the nested entries of each group.

The specs come from the team's observation hook (its Boxes, and for a masked-set hook such as
``set`` its ``tensor_spaces``: the ``neighbours`` and ``neighbour_mask`` entries read by
BenchMARL's Deepsets model), the action dimensions of the task layer and the global state's
limits (:func:`recon_env.task.episode.state_limits`). :class:`GroupLayout` turns the arrays of
the task layer (keyed by agent type) into the groups' tensors and back, and reads the
``_reset`` entries of a partial reset.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.utils import MarlGroupMapType, check_marl_grouping

from recon_env.sim.config import ReconConfig
from recon_env.task.hooks import GROUPS
from recon_env.task.team import (
    ACTION_DIM,
    BatchedTeam,
    UnknownAgentError,
    agent_names,
    check_learners,
    check_real,
)

#: the root entries of the tensordicts, which no group may be named
ROOT_KEYS = frozenset({"state", "done", "terminated", "truncated", "_reset", "next", "_step"})
#: the done entries, at the root ([B, 1]) and in every group ([B, n, 1])
DONE_KEYS = ("done", "terminated", "truncated")
#: torch dtypes with no numpy counterpart, cast to float32 (exactly) before the checks
_TORCH_ONLY_FLOATS = (torch.bfloat16, torch.float16)


def _bool_spec(*shape: int) -> Categorical:
    return Categorical(n=2, shape=torch.Size(shape), dtype=torch.bool)


def _bounded(low: Any, high: Any, *batch: int) -> Bounded:
    """A float32 spec of the per-agent bounds ``low``, ``high`` repeated over ``batch``."""
    lo, hi = (torch.as_tensor(np.asarray(a, dtype=np.float32)) for a in (low, high))
    return Bounded(lo.expand(*batch, *lo.shape), hi.expand(*batch, *hi.shape), dtype=torch.float32)


def resolve_group_map(
    group_map: Any, learners: Iterable[str] | str | None, config: ReconConfig
) -> tuple[tuple[str, ...], dict[str, list[str]]]:
    """The learner types and the TorchRL group map {group: [agent names]} of the arguments.

    ``group_map``: None (one group per agent type, ``"ugv"`` and ``"uav"``: VmasEnv's default
    grouping of names ``<type>_<i>``), :attr:`MarlGroupMapType.ALL_IN_ONE_GROUP` (one group
    ``"agents"``; the learning agents must be of one type, their observations and actions
    differ in size between types), :attr:`MarlGroupMapType.ONE_GROUP_PER_AGENT` (a group per
    agent, named after it), or a dict {group: [agent names]} grouping agents of one type
    each. ``learners`` None means both types, or with a dict the types of the agents it
    names. Every agent of a learning type is in exactly one group (TorchRL's
    ``check_marl_grouping``). ``ValueError`` naming ``group_map`` otherwise.
    """
    names = agent_names(config)
    kind = {a: g for g, agents in names.items() for a in agents}
    if isinstance(group_map, Mapping) and learners is None:
        agents = [a for members in group_map.values() if isinstance(members, list | tuple)
                  for a in members]  # fmt: skip
        learners = tuple(g for g in GROUPS if any(kind.get(a) == g for a in agents))
    chosen = check_learners(GROUPS if learners is None else learners)
    learning = [a for g in chosen for a in names[g]]
    if group_map is None:
        return chosen, {g: list(names[g]) for g in chosen}
    if isinstance(group_map, MarlGroupMapType):
        if group_map is MarlGroupMapType.ALL_IN_ONE_GROUP and len(chosen) > 1:
            raise ValueError(
                "group_map=ALL_IN_ONE_GROUP stacks agents of one type only: the ugv and uav "
                "observations and actions differ in size; pass learners=('uav',) or "
                "learners=('ugv',) (the VMAS layout: one group 'agents'), or keep the default "
                "groups 'ugv' and 'uav'"
            )
        return chosen, group_map.get_group_map(learning)
    if not isinstance(group_map, Mapping):
        raise ValueError(
            "group_map must be None, a torchrl MarlGroupMapType or a dict {group: [agent "
            f"names]}}, got {type(group_map).__name__}"
        )
    out: dict[str, list[str]] = {}
    for group, members in group_map.items():
        if not isinstance(group, str) or not group or group in ROOT_KEYS:
            raise ValueError(
                f"group_map: group name {group!r} must be a non-empty string other than "
                f"{sorted(ROOT_KEYS)}"
            )
        if not isinstance(members, list | tuple) or not all(isinstance(a, str) for a in members):
            raise ValueError(f"group_map[{group!r}]: a list of agent names, got {members!r}")
        types = {kind.get(a) for a in members}
        unknown = [a for a in members if a not in kind]
        if unknown:
            raise UnknownAgentError(unknown[0], list(kind), f" in group_map[{group!r}]")
        if len(types) > 1:
            raise ValueError(
                f"group_map[{group!r}] mixes ugv and uav agents: a group stacks agents of one "
                "type (their observations and actions differ in size)"
            )
        out[group] = list(members)
    try:
        check_marl_grouping(out, learning)
    except ValueError as exc:
        raise ValueError(
            f"group_map: {exc} (the learning agents, learners={chosen}, must each be in "
            "exactly one group)"
        ) from None
    return chosen, out


class GroupLayout:
    """The groups of ``group_map`` (:func:`resolve_group_map`) over the learning types of
    ``team``, for ``n_envs`` environments: each group is its agents' rows of one type, in
    the group's order (a group that is a whole type in order passes the arrays through as
    views, the others index them)."""

    def __init__(self, team: BatchedTeam, group_map: dict[str, list[str]], n_envs: int) -> None:
        self.team, self.group_map, self.n_envs = team, group_map, n_envs
        index = {a: (g, i) for g in team.learners for i, a in enumerate(team.names[g])}
        #: group -> (agent type, (n,) indices of its agents among the type's)
        self.members: dict[str, tuple[str, np.ndarray]] = {}
        for group, agents in group_map.items():
            kind = index[agents[0]][0]
            self.members[group] = (kind, np.array([index[a][1] for a in agents], np.int64))
        self.whole = {
            group: len(idx) == len(team.names[kind]) and bool(np.all(idx == np.arange(len(idx))))
            for group, (kind, idx) in self.members.items()
        }

    def specs(self, state_limits: tuple[np.ndarray, np.ndarray]) -> dict[str, Composite]:
        """The full observation, action, reward and done specs (keys ``"observation"``,
        ``"action"``, ``"reward"``, ``"done"``), batched ``[n_envs]``."""
        B, team = self.n_envs, self.team
        boxes = team.observation_fn.spaces(team.config)
        tensor_spaces = getattr(team.observation_fn, "tensor_spaces", None)  # a masked set
        obs: dict[str, Any] = {}
        act: dict[str, Any] = {}
        rew: dict[str, Any] = {}
        done: dict[str, Any] = {key: _bool_spec(B, 1) for key in DONE_KEYS}
        for g, (kind, idx) in self.members.items():
            n = len(idx)
            obs[g] = Composite(
                observation=_bounded(boxes[kind].low, boxes[kind].high, B, n),
                mask=_bool_spec(B, n),
                shape=(B, n),
            )
            for key, (lo, hi) in tensor_spaces(kind, team.config) if tensor_spaces else ():
                # hi None: a bool entry of per-agent shape lo
                obs[g][key] = _bool_spec(B, n, *lo) if hi is None else _bounded(lo, hi, B, n)
            act[g] = Composite(
                action=Bounded(-1.0, 1.0, shape=(B, n, ACTION_DIM[kind]), dtype=torch.float32),
                shape=(B, n),
            )
            rew[g] = Composite(reward=Unbounded(shape=(B, n, 1), dtype=torch.float32), shape=(B, n))
            done[g] = Composite({key: _bool_spec(B, n, 1) for key in DONE_KEYS}, shape=(B, n))
        obs["state"] = _bounded(*state_limits, B)
        out = {"observation": obs, "action": act, "reward": rew, "done": done}
        return {key: Composite(value, shape=(B,)) for key, value in out.items()}

    def reset_ids(self, tensordict: TensorDictBase | None) -> np.ndarray | None:
        """The environments to reset (None: all) from the ``_reset`` entries: the root's
        ``[n_envs, 1]`` or a group's ``[n_envs, n, 1]`` (any agent resets its environment)."""
        if tensordict is None:
            return None
        flags = None
        for key in ("_reset", *((g, "_reset") for g in self.group_map)):
            value = tensordict.get(key, None)
            if value is not None:
                v = value.reshape(self.n_envs, -1).any(-1)
                flags = v if flags is None else flags | v
        return None if flags is None else np.flatnonzero(flags.cpu().numpy())

    def actions(self, tensordict: TensorDictBase, what: str) -> dict[str, np.ndarray]:
        """{agent type: (n_envs, n, dim) numpy actions} of the groups' ``action`` entries.

        float16 and bfloat16 are cast to float32 (exact); a missing entry, one that is not a
        tensor, a dtype that is not real (complex) or another shape raise ``ValueError``
        naming ``what`` and the group, before anything changes."""
        B, out = self.n_envs, {}
        for group, (kind, idx) in self.members.items():
            value = tensordict.get((group, "action"), None)
            if value is None:
                raise ValueError(f"{what}: no ({group!r}, 'action') entry in the input")
            if not isinstance(value, torch.Tensor):
                raise ValueError(
                    f"{what}: ({group!r}, 'action') must be a tensor, got {type(value).__name__}"
                )
            value = value.detach()
            if value.dtype in _TORCH_ONLY_FLOATS:
                value = value.to(torch.float32)
            arr = value.cpu().numpy()
            whose = f"{what}: the actions of group {group!r}"
            check_real(arr, whose)
            expected = (B, len(idx), ACTION_DIM[kind])
            if arr.shape != expected:
                raise ValueError(f"{whose} have shape {arr.shape}, expected {expected}")
            if self.whole[group]:
                out[kind] = arr
                continue
            if kind not in out:
                out[kind] = np.zeros((B, len(self.team.names[kind]), ACTION_DIM[kind]))
            out[kind][:, idx] = arr
        return out

    def tensordict(
        self,
        state: np.ndarray,
        ends: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
        rewards: dict[str, np.ndarray] | None,
        mask: dict[str, np.ndarray],
    ) -> TensorDict:
        """The output of a reset (``rewards`` None) or a step: the team's observations now,
        each group's rows of them (with a masked-set hook also its ``tensor_entries``), of
        ``mask`` and of ``rewards`` (as float32 ``[n_envs, n, 1]``), the ``ends`` (done,
        terminated, truncated ``[n_envs, 1]``) at the root and repeated per agent, and the
        global ``state``."""
        B, team = self.n_envs, self.team
        obs = team.api_observations()
        entries = getattr(team.observation_fn, "tensor_entries", None)  # a masked set
        out: dict[str, Any] = {
            "state": torch.from_numpy(state),
            **dict(zip(DONE_KEYS, ends, strict=True)),
        }
        for group, (kind, idx) in self.members.items():
            n = len(idx)
            sel = slice(None) if self.whole[group] else idx  # a view of a whole type, else a copy
            entry: dict[str, Any] = {
                "observation": torch.from_numpy(obs[kind][:, sel]),
                "mask": torch.from_numpy(mask[kind][:, sel]),
            }
            for key, end in zip(DONE_KEYS, ends, strict=True):
                entry[key] = end.unsqueeze(1).expand(B, n, 1).clone()
            for key, v in (entries(kind, obs[kind]) if entries else {}).items():
                entry[key] = torch.from_numpy(v[:, sel])
            if rewards is not None:
                entry["reward"] = torch.from_numpy(rewards[kind][:, sel].astype(np.float32))[
                    ..., None
                ]
            out[group] = TensorDict(entry, batch_size=(B, n))
        return TensorDict(out, batch_size=(B,))


__all__ = ["DONE_KEYS", "ROOT_KEYS", "GroupLayout", "resolve_group_map"]
