"""Permutation-invariant policy networks for :mod:`training.marl`: DeepSets over the masked
neighbour set of the ``"set"`` observation (:mod:`recon_env.task.set_observations`).

:class:`DeepSetsNet` (torch) reads flat set rows ``own | slots | mask`` (..., A + K F + K):
each slot's F features through ``phi`` (Linear + activation per layer), the masked mean over
the slots (sorted before the sum, so a permutation of the slots gives the same bits; padded
slots are replaced by 0 before the sort and not counted, so they change nothing), then
``rho`` (an MLP) on ``own | pooled`` -> the action mean. Exported to the safe policy format
as a :class:`recon_env.policies.policy_file.SetPolicy` (``phi.<i>``, ``hidden.<i>``, ``out``), whose
numpy forward (:func:`recon_env.sim.kernels.mlp.set_forward`) computes the same function.

:class:`TiedRunningMeanStd`: the observation statistics of a set policy, tied across the
slots (one mean and variance per slot feature, over the slots that hold a neighbour) with the
mask columns left as they are (mean 0, var 1), so that the normalization keeps the
invariance and leaves the mask readable.

Selected by ``MarlConfig.network = "deepsets"`` (with ``observation = "set"``) through
:func:`set_network`, the one hook in :class:`training.marl_nets.GroupLearner`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from recon_env.task.set_observations import DEFAULT_SLOTS, set_dims

NETWORKS = ("mlp", "deepsets")


def _deepsets_class() -> Any:
    import torch
    import torch.nn as nn

    class DeepSetsNet(nn.Module):
        """flat set rows (..., A + K F + K) -> (..., out): rho(own | mean_{q in mask}
        phi(slot_q)) (module doc)."""

        def __init__(
            self,
            own_dim: int,
            slot_dim: int,
            slots: int,
            phi: tuple[int, ...],
            rho: tuple[int, ...],
            out_dim: int,
            activation: str,
            last_gain: float,
            frame: str = "world",
        ) -> None:
            super().__init__()
            self.own_dim, self.slot_dim, self.slots = own_dim, slot_dim, slots
            self.frame = frame
            act = {"tanh": nn.Tanh, "relu": nn.ReLU}[activation]
            layers: list[Any] = []
            width = slot_dim
            for h in phi:
                layers += [nn.Linear(width, h), act()]
                width = h
            self.phi = nn.Sequential(*layers)
            sizes = [own_dim + width, *rho, out_dim]
            layers = []
            for i in range(len(sizes) - 1):
                layers.append(nn.Linear(sizes[i], sizes[i + 1]))
                if i < len(sizes) - 2:
                    layers.append(act())
            self.rho = nn.Sequential(*layers)
            for seq, gain in ((self.phi, None), (self.rho, last_gain)):
                linears = [m for m in seq if isinstance(m, nn.Linear)]
                for i, m in enumerate(linears):
                    last = gain is not None and i == len(linears) - 1
                    nn.init.orthogonal_(m.weight, gain if last else math.sqrt(2))
                    nn.init.zeros_(m.bias)

        def pooled(self, x: torch.Tensor) -> torch.Tensor:
            """(..., H): the masked mean of phi over the slots of rows x (..., width)."""
            A, F, K = self.own_dim, self.slot_dim, self.slots
            slots = x[..., A : A + K * F].reshape(*x.shape[:-1], K, F)
            mask = x[..., A + K * F : A + K * F + K] > 0.5
            h = self.phi(slots)
            h = torch.where(mask.unsqueeze(-1), h, torch.zeros((), dtype=h.dtype))
            total = torch.sort(h, dim=-2).values.sum(dim=-2)  # order-free: sorted first
            count = mask.sum(dim=-1, keepdim=True).clamp(min=1).to(h.dtype)
            return total / count

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            own = x[..., : self.own_dim]
            return self.rho(torch.cat((own, self.pooled(x)), dim=-1))

        def export(self) -> dict[str, Any]:
            """The keywords of :func:`recon_env.policies.policy_file.save_policy` that describe the
            network: ``layers`` (rho), ``phi`` and ``network``."""

            def pairs(seq: Any) -> list[tuple[np.ndarray, np.ndarray]]:
                return [
                    (m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy())
                    for m in seq
                    if isinstance(m, nn.Linear)
                ]

            return {
                "layers": pairs(self.rho),
                "phi": pairs(self.phi),
                "network": {
                    "kind": "deepsets",
                    "pool": "mean",
                    "frame": self.frame,
                    "own_dim": self.own_dim,
                    "slot_dim": self.slot_dim,
                    "slots": self.slots,
                },
            }

    return DeepSetsNet


def deepsets_net(
    group: str,
    slots: int,
    phi: tuple[int, ...],
    rho: tuple[int, ...],
    out_dim: int,
    activation: str,
    last_gain: float,
    frame: str = "world",
) -> Any:
    """A :class:`DeepSetsNet` for ``group``'s set rows with ``slots`` slots (UAV rows in
    ``frame``: ``"world"``, the ``"set"`` observation, or ``"body"``, ``"set_body"``)."""
    A, F, K = set_dims(group, slots, frame)
    return _deepsets_class()(A, F, K, tuple(phi), tuple(rho), out_dim, activation, last_gain, frame)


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
    """What :class:`training.marl_nets.GroupLearner` takes from a set network choice: the
    policy body and the running statistics of one group (:func:`set_network`)."""

    def __init__(self, group: str, tc: Any, obs_dim: int, stats: type) -> None:
        slots = DEFAULT_SLOTS[group]
        self.frame = "body" if tc.observation == "set_body" else "world"
        A, F, K = set_dims(group, slots, self.frame)
        if obs_dim != A + K * F + K:
            raise ValueError(
                f"MarlConfig.network: {tc.network!r} reads the {group} set rows of width "
                f"{A + K * F + K}; the environment gives {obs_dim} (observation={tc.observation!r})"
            )
        self.group, self.tc, self.dims, self.stats = group, tc, (A, F, K), stats

    def policy(self, act_dim: int) -> Any:
        """The policy body: set rows -> action means (last layer's gain 0.01, cleanrl's)."""
        tc = self.tc
        return deepsets_net(
            self.group, self.dims[2], tc.set_phi, tc.hidden, act_dim, tc.activation, 0.01,
            self.frame,
        )  # fmt: skip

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
    "deepsets_net",
    "set_network",
]
