"""DDPG: Deep Deterministic Policy Gradient (Lillicrap et al. 2016), as the baseline of TD3.

A deterministic actor μ_φ(s) is trained to maximise a learned critic Q_θ(s, a) by the
deterministic policy gradient (Silver et al. 2014),

    ∇_φ J ≈ E_s[ ∇_a Q_θ(s, a)|_{a=μ_φ(s)} ∇_φ μ_φ(s) ],

and the critic by regression on the one-step target

    y = r + γ(1 − d)·Q_{θ′}(s′, μ_{φ′}(s′)),

with slowly tracking target networks θ′, φ′ (Polyak τ) and Gaussian exploration noise.
Because the actor climbs the critic's errors as well as its signal, the critic's estimate
drifts above the true value: the overestimation TD3 corrects (Fujimoto et al. 2018, §4.1).

This is the "our DDPG" of Fujimoto et al. (2018, Table 1): TD3's networks, optimiser and
batch with TD3's three changes switched off. The agent is :class:`rlcourse.td3.TD3Agent`;
turning ``twin_critics``, ``policy_delay`` or ``target_policy_noise`` back on one at a time
walks the ablation from DDPG to TD3.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rlcourse.common.config import hp, non_negative, positive_int
from rlcourse.td3 import TD3Agent, TD3Config

# --- pure functions ----------------------------------------------------------------------


def ddpg_target(reward, terminated, next_q, gamma: float) -> torch.Tensor:
    """y = r + γ(1 − terminated)·Q′(s′, μ′(s′)) with one target critic, [B] → [B], detached."""
    reward = torch.as_tensor(reward, dtype=torch.float32)
    terminated = torch.as_tensor(terminated, dtype=torch.float32)
    next_q = torch.as_tensor(next_q, dtype=torch.float32).reshape(reward.shape)
    if reward.ndim != 1 or terminated.shape != reward.shape:
        raise ValueError(f"expected reward and terminated [B], got {tuple(reward.shape)}, {tuple(terminated.shape)}")
    with torch.no_grad():
        return reward + gamma * (1.0 - terminated) * next_q


# --- configuration -----------------------------------------------------------------------


@dataclass
class DDPGConfig(TD3Config):
    """DDPG hyperparameters: TD3's (see :class:`rlcourse.td3.TD3Config`) with its three
    changes off. Each can be switched back on, e.g. ``--set twin_critics=true``."""

    twin_critics: bool = hp(False, "Clipped double-Q (TD3's first change; off for DDPG).")
    policy_delay: int = hp(1, "Critic updates per actor and target update (TD3 uses 2).", positive_int)
    target_policy_noise: float = hp(0.0, "σ̃ of target policy smoothing (TD3 uses 0.2; 0 = off).", non_negative)


# --- agent and training ------------------------------------------------------------------


class DDPGAgent(TD3Agent):
    """:class:`rlcourse.td3.TD3Agent` configured as DDPG: its target is :func:`ddpg_target`
    while ``twin_critics`` is off (errors name ``ddpg``)."""

    NAME = "ddpg"

    def __init__(self, obs_space, action_space, config: DDPGConfig, total_steps: int, seed: int, target_fn=None,
                 **hooks) -> None:
        if target_fn is None and not config.twin_critics:
            target_fn = ddpg_target
        super().__init__(obs_space, action_space, config, total_steps, seed, target_fn=target_fn, **hooks)


def train(env, steps: int, seed: int = 0, out=None, config: DDPGConfig | None = None, resume: bool = False,
          progress: bool = True, target_fn=None, video: bool = False, tensorboard: bool = False, dataset=None):
    """Train DDPG and return the :class:`rlcourse.run.Run` (see :func:`rlcourse.train`);
    ``target_fn`` replaces :func:`ddpg_target` (with ``twin_critics`` on, the signature of
    :func:`rlcourse.td3.clipped_double_q_target`). With ``dataset`` DDPG learns offline from it
    alone for ``steps`` gradient updates: Fujimoto et al. (2019)'s example of extrapolation
    error (its estimates leave the Monte-Carlo value behind; see :mod:`rlcourse.bcq`)."""
    from rlcourse.run import train_agent

    return train_agent("ddpg", env, steps, seed, out, config or DDPGConfig(), resume, progress,
                       agent_kwargs={"target_fn": target_fn}, video=video, dataset=dataset, tensorboard=tensorboard)
