"""Small torch building blocks shared by the deep RL algorithms: the MLP builder, a batched
ensemble of MLPs for twin critics, and the Polyak update of target networks."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int], activation=nn.ReLU) -> nn.Sequential:
    """A fully connected network: in → hidden… → out, with ``activation`` between layers."""
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [nn.Linear(last, width), activation()]
        last = width
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


@torch.no_grad()
def soft_update(target_net: nn.Module, online_net: nn.Module, tau: float) -> None:
    """Polyak averaging θ′ ← τθ + (1−τ)θ′, in place (τ = 1 copies)."""
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"tau must be in [0, 1], got {tau}")
    targets, onlines = list(target_net.parameters()), list(online_net.parameters())
    if len(targets) != len(onlines):
        raise ValueError(f"target_net has {len(targets)} parameters, online_net {len(onlines)}")
    for target, online in zip(targets, onlines, strict=True):
        target.lerp_(online, tau)


class EnsembleMLP(nn.Module):
    """``n`` independent MLPs of one shape, evaluated together: one batched matmul per layer.

    TD3 and SAC keep two critics that see the same inputs; stacking their weights as
    [n, in, out] runs both with one ``torch.baddbmm`` per layer instead of two ``nn.Linear``
    calls. Each member is initialised as ``nn.Linear`` would be, U(−1/√in, 1/√in)."""

    def __init__(self, n: int, in_dim: int, out_dim: int, hidden: Sequence[int], activation=nn.ReLU) -> None:
        super().__init__()
        if n < 1:
            raise ValueError(f"an ensemble needs at least one member, got {n}")
        self.n = int(n)
        sizes = [in_dim, *hidden, out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(nn.Parameter(torch.empty(self.n, fan_in, fan_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(self.n, 1, fan_out).uniform_(-bound, bound)))
        self.activation = activation()

    def forward(self, x: torch.Tensor, member: int | None = None) -> torch.Tensor:
        """``x`` [B, in] (shared by all members) → [n, B, out]; with ``member`` only that
        member's output, [B, out]."""
        if member is None:
            x = x.expand(self.n, *x.shape)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b, x, w) if member is None else torch.addmm(b[member], x, w[member])
            if i < last:
                x = self.activation(x)
        return x
