"""Permutation-invariant policy networks for :mod:`training.marl`: DeepSets over the masked
neighbour set of the ``"set"`` observation (:mod:`recon_env.task.set_observations`).

:class:`StackedDeepSets` (torch, K seeds stacked as :mod:`training.marl_nets`' MLPs) reads
flat set rows ``own | slots | mask`` (..., A + S F + S): each slot's F features through
``phi`` (a layer and the activation, per layer), the masked mean over the slots (sorted
before the sum, so a permutation of the slots gives the same bits; padded slots are replaced
by 0 before the sort and not counted, so they change nothing), then ``rho`` (an MLP) on
``own | pooled`` -> the action mean. Seed k exports to the safe policy format as a
:class:`recon_env.policies.policy_file.SetPolicy` (``phi.<i>``, ``hidden.<i>``, ``out``),
whose numpy forward (:func:`recon_env.sim.kernels.mlp.set_forward`) computes the same
function.

:class:`TiedRunningMeanStd`: the observation statistics of a set policy, tied across the
slots (one mean and variance per slot feature, over the slots that hold a neighbour) with the
mask columns left as they are (mean 0, var 1), so that the normalization keeps the
invariance and leaves the mask readable.

Selected by ``MarlConfig.network = "deepsets"`` (with ``observation = "set"`` or
``"set_body"``) through :func:`set_network`, read by :func:`training.marl_nets.make_networks`
(the one place that builds the networks) and :class:`training.marl_nets.GroupLearner` (the
statistics). This module imports nothing of :mod:`training.marl_nets`: the stacked MLP class
and the statistics class come in as arguments.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from recon_env.task.set_observations import DEFAULT_SLOTS, FRAME_OF, set_dims

NETWORKS = ("mlp", "deepsets")


def _stacked_deepsets_class() -> Any:
    import torch
    import torch.nn as nn

    class StackedDeepSets(nn.Module):
        """K independent DeepSets (one per seed, as :class:`training.marl_nets`' stacked
        MLPs): flat set rows ``(K, N, A + S F + S)`` -> ``(K, N, out)``, rho(own |
        mean_{q in mask} phi(slot_q)) (module doc). ``phi`` and ``rho`` are stacked MLPs
        (``mlp``: the class of :mod:`training.marl_nets`; phi with the activation after its
        last layer too). The pooled sum runs over the sorted slots in a fixed order, one add
        per slot, so that a seed's bits depend neither on the slots' order nor on K. With
        K = 1, rows ``(..., A + S F + S)`` of any leading shape are read too."""

        def __init__(
            self,
            mlp: Any,
            dims: tuple[int, int, int],
            phi: tuple[int, ...],
            rho: tuple[int, ...],
            out_dim: int,
            activation: str,
            K: int,
            frame: str = "world",
        ) -> None:
            super().__init__()
            self.own_dim, self.slot_dim, self.slots = dims
            self.K, self.frame = K, frame
            self.width = self.own_dim + self.slots * (self.slot_dim + 1)
            self.phi = mlp([self.slot_dim, *phi], activation, K, last_activation=True)
            self.rho = mlp([self.own_dim + phi[-1], *rho, out_dim], activation, K)

        def init_seed(self, k: int, last_gain: float, generator: Any) -> None:
            """Seed k's orthogonal initialization from its own generator: phi's layers gain
            sqrt(2), rho's hidden sqrt(2) and its output ``last_gain``; zero biases."""
            self.phi.init_seed(k, math.sqrt(2), generator)
            self.rho.init_seed(k, last_gain, generator)

        def pooled(self, x: torch.Tensor) -> torch.Tensor:
            """(K, N, H): the masked mean of phi over the slots of rows x (K, N, width)."""
            A, F, S = self.own_dim, self.slot_dim, self.slots
            K, N = x.shape[0], x.shape[1]
            h = self.phi(x[..., A : A + S * F].reshape(K, N * S, F)).reshape(K, N, S, -1)
            mask = x[..., A + S * F : A + S * F + S] > 0.5
            h = torch.where(mask.unsqueeze(-1), h, torch.zeros((), dtype=h.dtype))
            h = torch.sort(h, dim=-2).values  # order-free: sorted first
            total = h[..., 0, :]
            for q in range(1, S):  # a fixed order of adds
                total = total + h[..., q, :]
            count = mask.sum(dim=-1, keepdim=True).clamp(min=1).to(h.dtype)
            return total / count

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            if x.shape[-1] != self.width:
                raise ValueError(f"set rows of width {self.width} expected, got {tuple(x.shape)}")
            lead = x.shape[:-1]
            if x.dim() != 3 or x.shape[0] != self.K:
                if self.K != 1:
                    raise ValueError(f"{self.K} seeds read (K, N, width) rows")
                x = x.reshape(1, -1, self.width)
            out = self.rho(torch.cat((x[..., : self.own_dim], self.pooled(x)), dim=-1))
            return out if len(lead) == 2 else out.reshape(*lead, out.shape[-1])

        def layers(self, k: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
            """Seed k's rho layers (weight (out, in), bias), the policy file's ``layers``."""
            return self.rho.layers(k)

        def export(self, k: int = 0) -> dict[str, Any]:
            """Seed k's keywords of :func:`recon_env.policies.policy_file.save_policy` that
            describe the network: ``layers`` (rho), ``phi`` and ``network``."""
            return {
                "layers": self.rho.layers(k),
                "phi": self.phi.layers(k),
                "network": {
                    "kind": "deepsets",
                    "pool": "mean",
                    "frame": self.frame,
                    "own_dim": self.own_dim,
                    "slot_dim": self.slot_dim,
                    "slots": self.slots,
                },
            }

    return StackedDeepSets


def stacked_deepsets(
    mlp: Any,
    group: str,
    slots: int,
    phi: tuple[int, ...],
    rho: tuple[int, ...],
    out_dim: int,
    activation: str,
    K: int,
    frame: str = "world",
) -> Any:
    """A :class:`StackedDeepSets` of K seeds (uninitialized: ``init_seed``) for ``group``'s
    set rows with ``slots`` slots (UAV rows in ``frame``: ``"world"``, the ``"set"``
    observation, or ``"body"``, ``"set_body"``); ``mlp``: the stacked MLP class."""
    dims = set_dims(group, slots, frame)
    return _stacked_deepsets_class()(mlp, dims, tuple(phi), tuple(rho), out_dim, activation, K,
                                     frame)  # fmt: skip


class TiedRunningMeanStd:
    """Running statistics of set rows, tied across the slots (module doc): ``mean`` and
    ``var`` are full-width arrays (A + K F + K) as those of ``stats`` (the running mean and
    variance class, :class:`training.marl_nets.RunningMeanStd`), the own columns per
    feature, every slot the same per-feature values (over the slots holding a neighbour),
    the mask columns 0 and 1. ``update``, ``state_dict`` and ``load_state_dict`` as
    ``stats``'s."""

    def __init__(self, own_dim: int, slot_dim: int, slots: int, stats: type) -> None:
        self.dims = (own_dim, slot_dim, slots)
        self.own = stats((own_dim,))
        self.slot = stats((slot_dim,))
        self.count = self.own.count
        self._assemble()

    def _assemble(self) -> None:
        K = self.dims[2]
        self.mean = np.concatenate((self.own.mean, np.tile(self.slot.mean, K), np.zeros(K)))
        self.var = np.concatenate((self.own.var, np.tile(self.slot.var, K), np.ones(K)))

    def update(self, x: np.ndarray) -> None:
        A, F, K = self.dims
        rows = np.asarray(x, dtype=np.float64).reshape(-1, A + K * F + K)
        self.own.update(rows[:, :A])
        held = rows[:, A + K * F :] > 0.5
        slots = rows[:, A : A + K * F].reshape(-1, K, F)[held]
        if slots.shape[0]:
            self.slot.update(slots)
        self.count = self.own.count
        self._assemble()

    def state_dict(self) -> dict[str, Any]:
        return {"own": self.own.state_dict(), "slot": self.slot.state_dict()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.own.load_state_dict(d["own"])
        self.slot.load_state_dict(d["slot"])
        self.count = self.own.count
        self._assemble()


class SetNetwork:
    """What :mod:`training.marl_nets` takes from a set network choice: one group's row layout
    (``dims``, ``slots``, ``frame``), the policy body (:meth:`policy`) and the running
    statistics (:meth:`running_stats`) (:func:`set_network`)."""

    def __init__(self, group: str, tc: Any, obs_dim: int, stats: type) -> None:
        slots = DEFAULT_SLOTS[group]
        self.frame = FRAME_OF[tc.observation]
        A, F, K = set_dims(group, slots, self.frame)
        if obs_dim != A + K * F + K:
            raise ValueError(
                f"MarlConfig.network: {tc.network!r} reads the {group} set rows of width "
                f"{A + K * F + K}; the environment gives {obs_dim} (observation={tc.observation!r})"
            )
        self.group, self.tc, self.dims, self.stats = group, tc, (A, F, K), stats
        self.slots = slots

    def policy(self, mlp: Any, act_dim: int, K: int) -> Any:
        """The policy body of K seeds: set rows -> action means (``init_seed`` each)."""
        tc = self.tc
        return stacked_deepsets(mlp, self.group, self.slots, tc.set_phi, tc.hidden, act_dim,
                                tc.activation, K, self.frame)  # fmt: skip

    def running_stats(self) -> TiedRunningMeanStd:
        return TiedRunningMeanStd(*self.dims, self.stats)


def set_network(tc: Any, group: str, obs_dim: int, stats: type) -> SetNetwork | None:
    """None for ``tc.network == "mlp"`` (the MLPs of :mod:`training.marl_nets`), else the
    :class:`SetNetwork` of ``group`` (``stats``: the running mean and variance class)."""
    if getattr(tc, "network", "mlp") == "mlp":
        return None
    return SetNetwork(group, tc, obs_dim, stats)


__all__ = [
    "NETWORKS",
    "SetNetwork",
    "TiedRunningMeanStd",
    "set_network",
    "stacked_deepsets",
]
