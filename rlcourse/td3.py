"""TD3: Twin Delayed Deep Deterministic policy gradient (Fujimoto, van Hoof & Meger 2018).

Reads top to bottom: the pure target, smoothing and loss functions a lesson asks for, the
config, the agent, then ``train()``.

TD3 is DDPG (Lillicrap et al. 2016) with three changes, each aimed at the overestimation
that a deterministic actor maximising a learned critic produces (Fujimoto et al. 2018, §4–5):

1. *Clipped double Q-learning* (§4.2): two critics; the target uses the smaller estimate,
   y = r + γ(1 − d)·min_{i=1,2} Q_{θ′_i}(s′, ã).
2. *Target policy smoothing* (§5.2): ã = clip(μ_{φ′}(s′) + ε, a_low, a_high) with
   ε ~ clip(N(0, σ̃), −c, c), so the target averages Q over a small action neighbourhood.
3. *Delayed policy updates* (§5.1): the actor and the target networks are updated once
   every d critic updates.

Each can be switched off in :class:`TD3Config`; with all three off this is DDPG
(:mod:`rlcourse.ddpg`), so an ablation from DDPG to TD3 is one flag at a time.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from rlcourse.common.config import hp, non_negative, positive, positive_int
from rlcourse.common.continuous import ActorCriticAgent, ActorCriticConfig
from rlcourse.common.networks import EnsembleMLP, mlp, soft_update

# --- pure functions ----------------------------------------------------------------------


def _as_float(x) -> torch.Tensor:
    return torch.as_tensor(x, dtype=torch.float32)


def clipped_double_q_target(reward, terminated, next_q1, next_q2, gamma: float) -> torch.Tensor:
    """y = r + γ(1 − terminated)·min(Q′₁(s′, ã), Q′₂(s′, ã)) (Fujimoto et al. 2018, eq. 10).

    ``reward`` and ``terminated`` are [B] (``terminated`` bools or 0/1 floats: truncation is not
    termination, so a time-limit cut still bootstraps), ``next_q1`` and ``next_q2`` the target
    critics' values at (s′, ã), [B] (or [B, 1]). Returns [B] targets, detached."""
    reward, terminated = _as_float(reward), _as_float(terminated)
    next_q1, next_q2 = _as_float(next_q1), _as_float(next_q2)
    next_q1 = next_q1.reshape(reward.shape) if next_q1.numel() == reward.numel() else next_q1
    next_q2 = next_q2.reshape(reward.shape) if next_q2.numel() == reward.numel() else next_q2
    if reward.ndim != 1 or not (terminated.shape == next_q1.shape == next_q2.shape == reward.shape):
        shapes = ", ".join(str(tuple(x.shape)) for x in (reward, terminated, next_q1, next_q2))
        raise ValueError(f"expected reward, terminated, next_q1 and next_q2 of one shape [B]; got {shapes}")
    with torch.no_grad():
        return reward + gamma * (1.0 - terminated) * torch.minimum(next_q1, next_q2)


def target_policy_smoothing(next_action, noise_std: float, noise_clip: float, low, high,
                            generator: torch.Generator | None = None) -> torch.Tensor:
    """ã = clip(a′ + clip(ε, −c, c), low, high), ε ~ N(0, σ̃²) drawn per sample and dimension.

    ``next_action`` [B, A] are the target actor's actions μ_{φ′}(s′); ``noise_std`` σ̃ and
    ``noise_clip`` c are in their units (the agent scales them by the half-range of each
    dimension); ``low`` and ``high`` are scalars or [A] per-dimension bounds; the noise draws
    from ``generator`` if given. Returns [B, A] smoothed actions, detached."""
    next_action = _as_float(next_action)
    if noise_clip < 0 or noise_std < 0:
        raise ValueError(f"noise_std and noise_clip must be >= 0, got {noise_std} and {noise_clip}")
    low = torch.as_tensor(low, dtype=next_action.dtype).expand_as(next_action)
    high = torch.as_tensor(high, dtype=next_action.dtype).expand_as(next_action)
    with torch.no_grad():
        noise = torch.randn(next_action.shape, generator=generator, dtype=next_action.dtype)
        noise = (noise * noise_std).clamp(-noise_clip, noise_clip)
        return torch.maximum(torch.minimum(next_action + noise, high), low)


def td3_critic_loss(q1, q2, target) -> torch.Tensor:
    """Sum of both critics' mean squared errors to the shared target y (Fujimoto et al. 2018,
    Algorithm 1): L = mean (Q₁ − y)² + mean (Q₂ − y)²."""
    target = _as_float(target).detach()
    return F.mse_loss(q1.reshape(target.shape), target) + F.mse_loss(q2.reshape(target.shape), target)


def policy_update_due(critic_updates: int, policy_delay: int) -> bool:
    """Delayed policy updates (Fujimoto et al. 2018, §5.1): after critic update number
    ``critic_updates`` (counted from 1), whether the actor and the targets are updated, once
    every ``policy_delay`` = d critic updates."""
    return critic_updates % policy_delay == 0


def deterministic_actor_loss(q1_of_policy) -> torch.Tensor:
    """L_φ = −mean Q₁(s, μ_φ(s)): the deterministic policy gradient (Silver et al. 2014)
    ascends the first critic (Fujimoto et al. 2018 use Q₁ only)."""
    return -q1_of_policy.mean()


# --- configuration -----------------------------------------------------------------------


@dataclass
class TD3Config(ActorCriticConfig):
    """TD3 hyperparameters; defaults follow Fujimoto et al. 2018 (the authors' updated code:
    256-256 networks, Adam 3e-4, batch 256) except ``learning_starts``, smaller here so that
    small CPU budgets (Pendulum-v1 in 20k steps) leave room to learn. The shared ones (γ, τ,
    buffer, batch, schedule, evaluation, value tracking) are :class:`ActorCriticConfig`'s. Noise
    scales are fractions of each action dimension's half-range."""

    twin_critics: bool = hp(True, "Clipped double-Q: two critics, the target uses their minimum.")
    policy_delay: int = hp(2, "Critic updates per actor and target update (1 = no delay).", positive_int)
    target_policy_noise: float = hp(0.2, "σ̃ of target policy smoothing (0 = off).", non_negative)
    target_noise_clip: float = hp(0.5, "c: smoothing noise clipped to ±c.", non_negative)
    exploration_noise: float = hp(0.1, "σ of the Gaussian exploration noise.", non_negative)
    actor_lr: float = hp(3e-4, "Adam step size of the actor.", positive)
    critic_lr: float = hp(3e-4, "Adam step size of the critics.", positive)


# --- agent -------------------------------------------------------------------------------


class TD3Agent(ActorCriticAgent):
    """Deterministic actor μ_φ, one or two critics Q_θ (an :class:`EnsembleMLP`), their
    target copies, a replay buffer of normalised actions, Gaussian exploration. Replay,
    schedule, logging and checkpoints: :class:`ActorCriticAgent`.

    ``target_fn``, ``smoothing_fn`` and ``soft_update_fn`` replace :func:`clipped_double_q_target`
    (with one critic: :func:`rlcourse.ddpg.ddpg_target`), :func:`target_policy_smoothing` and
    :func:`soft_update` (same signatures), e.g. with a student's."""

    NAME = "td3"
    METRIC_COLUMNS = ["critic_loss", "actor_loss", "q_mean", "return_mean", "updates"]
    _LOSSES = ("critic_loss", "actor_loss")

    def __init__(self, obs_space: gym.Space, action_space: gym.Space, config: TD3Config, total_steps: int,
                 seed: int, target_fn=None, smoothing_fn=None, soft_update_fn=None) -> None:
        obs_dim, act_dim, hidden = self._setup(obs_space, action_space, config, seed)
        c = config
        self.actor = nn.Sequential(*mlp(obs_dim, act_dim, hidden), nn.Tanh())
        self.critic = EnsembleMLP(2 if c.twin_critics else 1, obs_dim + act_dim, 1, hidden)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        # fused=True: one kernel steps every parameter (Adam's arithmetic, fewer calls on a CPU)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=c.critic_lr, fused=True)
        self.target_fn = target_fn or (clipped_double_q_target if c.twin_critics else _single_critic_target)
        self.smoothing_fn = smoothing_fn or target_policy_smoothing
        self.soft_update_fn = soft_update_fn or soft_update

    # -- acting --------------------------------------------------------------------------
    @torch.no_grad()
    def _policy(self, obs) -> torch.Tensor:
        """μ_φ(s) in [−1, 1]: the deterministic policy, which :meth:`greedy` and :meth:`q_estimate` follow."""
        return self.actor(torch.as_tensor(obs, dtype=torch.float32))

    def act(self, obs, step: int) -> np.ndarray:
        c = self.config
        if step < c.learning_starts:
            action = self.rng.uniform(-1.0, 1.0, self.scaler.dim)
        else:
            noise = c.exploration_noise * self.rng.standard_normal(self.scaler.dim)
            action = np.clip(self._policy(obs).numpy() + noise, -1.0, 1.0)
        return self._record(obs, action)

    # -- learning ------------------------------------------------------------------------
    def gradient_step(self) -> None:
        """One critic update and, every ``policy_delay`` updates, one actor and target update
        (Fujimoto et al. 2018, Algorithm 1)."""
        c = self.config
        obs, actions, rewards, next_obs, terminated = self._batch()
        with torch.no_grad():
            next_actions = self.actor_target(next_obs)
            if c.target_policy_noise > 0:
                next_actions = self.smoothing_fn(next_actions, c.target_policy_noise, c.target_noise_clip,
                                                 -1.0, 1.0, generator=self.generator)
            next_q = self.critic_target(torch.cat([next_obs, next_actions], 1)).squeeze(2)  # [n, B]
            targets = torch.as_tensor(self.target_fn(rewards, terminated, *next_q, c.gamma))
        q = self.critic(torch.cat([obs, actions], 1)).squeeze(2)
        critic_loss = td3_critic_loss(q[0], q[1], targets) if c.twin_critics else F.mse_loss(q[0], targets)
        self._descend(critic_loss, self.critic_optimizer)
        self.updates += 1
        self._log(critic_loss=critic_loss.item())
        if policy_update_due(self.updates, c.policy_delay):
            q1_of_policy = self.critic(torch.cat([obs, self.actor(obs)], 1), member=0)
            actor_loss = deterministic_actor_loss(q1_of_policy)
            self._descend(actor_loss, self.actor_optimizer)  # the actor's weights only
            self._log(actor_loss=actor_loss.item())
            self.soft_update_fn(self.critic_target, self.critic, c.tau)
            self.soft_update_fn(self.actor_target, self.actor, c.tau)

    def _networks(self) -> dict:
        return {"actor": self.actor, "critic": self.critic, "actor_target": self.actor_target,
                "critic_target": self.critic_target, "actor_optimizer": self.actor_optimizer,
                "critic_optimizer": self.critic_optimizer}


def _single_critic_target(reward, terminated, next_q, gamma: float) -> torch.Tensor:
    """y with one critic (TD3's first change off): the minimum over one critic is that critic."""
    return clipped_double_q_target(reward, terminated, next_q, next_q, gamma)


# --- training ------------------------------------------------------------------------------


def train(env, steps: int, seed: int = 0, out=None, config: TD3Config | None = None, resume: bool = False,
          progress: bool = True, target_fn=None, smoothing_fn=None, soft_update_fn=None, video: bool = False,
          tensorboard: bool = False, dataset=None):
    """Train TD3 and return the :class:`rlcourse.run.Run` (see :func:`rlcourse.train`);
    ``target_fn``, ``smoothing_fn`` and ``soft_update_fn`` plug in custom (e.g. a student's)
    functions. With ``dataset`` (a file of :mod:`rlcourse.datasets`) TD3 learns offline from it
    alone for ``steps`` gradient updates (:func:`rlcourse.datasets.run_offline`): the baseline
    whose extrapolation error BCQ avoids (:mod:`rlcourse.bcq`)."""
    from rlcourse.run import train_agent

    hooks = {"target_fn": target_fn, "smoothing_fn": smoothing_fn, "soft_update_fn": soft_update_fn}
    return train_agent("td3", env, steps, seed, out, config or TD3Config(), resume, progress, agent_kwargs=hooks,
                       video=video, dataset=dataset, tensorboard=tensorboard)
