"""Small torch building blocks shared by the deep RL algorithms."""

from __future__ import annotations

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
    for target, online in zip(target_net.parameters(), online_net.parameters(), strict=True):
        if tau == 1.0:
            target.copy_(online)
        else:
            target.lerp_(online, tau)
