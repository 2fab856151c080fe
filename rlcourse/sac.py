"""SAC: Soft Actor-Critic (Haarnoja et al. 2018a, ICML), with the twin critics and learned
temperature of Haarnoja et al. 2018b ("Soft Actor-Critic Algorithms and Applications").

Reads top to bottom: the pure log-density, sampling and target functions a lesson asks for,
the config, the agent, then ``train()``.

Maximum-entropy RL maximises E[Σ_t r_t + α H(π(·|s_t))]. The policy is a tanh-squashed
Gaussian: u ~ N(μ_φ(s), σ_φ(s)²), a = tanh(u). By the change of variables (Haarnoja et
al. 2018a, Appendix C),

    log π(a|s) = log N(u; μ, σ²) − Σ_i log(1 − tanh(u_i)²),

and log(1 − tanh(u)²) = 2·(log 2 − u − softplus(−2u)) is the stable form: it stays finite
where tanh(u) rounds to ±1. Sampling is reparameterised, u = μ + σ·ε with ε ~ N(0, I), so
the actor loss E[α log π(a|s) − min_i Q_i(s, a)] has a pathwise gradient. The critics
regress on the soft target

    y = r + γ(1 − d)·(min_{i=1,2} Q_{θ′_i}(s′, a′) − α log π(a′|s′)),  a′ ~ π(·|s′),

and α is learned by minimising E[−α (log π(a|s) + H̄)] with target entropy H̄ = −|A|
(Haarnoja et al. 2018b, eq. 18), parameterised as log α so that α stays positive.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from rlcourse.common.config import ConfigError, hp, positive
from rlcourse.common.continuous import ActorCriticAgent, ActorCriticConfig
from rlcourse.common.networks import EnsembleMLP, mlp, soft_update

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # as Haarnoja et al.'s code: keeps σ in a sane range
_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)

# --- pure functions ----------------------------------------------------------------------


def squashed_gaussian_log_prob(u, mean, log_std) -> torch.Tensor:
    """log π(a) of a = tanh(u), u ~ N(mean, exp(log_std)²), summed over the last dim → [B].

    log N(u; μ, σ) − Σ log(1 − tanh(u)²), with log(1 − tanh(u)²) = 2(log 2 − u − softplus(−2u)),
    exact and finite for any finite u (the naive form is −inf once tanh(u) rounds to ±1).
    """
    u, mean, log_std = (torch.as_tensor(x, dtype=torch.float32) for x in (u, mean, log_std))
    normal = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - _HALF_LOG_2PI
    log_det = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
    return (normal - log_det).sum(-1)


def sample_squashed_gaussian(mean, log_std, generator: torch.Generator | None = None):
    """``(a, log π(a))`` with a = tanh(μ + σ·ε), ε ~ N(0, I): reparameterised, so gradients
    flow to ``mean`` and ``log_std``. a in (−1, 1) [B, A], log-prob [B]."""
    mean, log_std = torch.as_tensor(mean, dtype=torch.float32), torch.as_tensor(log_std, dtype=torch.float32)
    eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
    u = mean + log_std.exp() * eps
    return torch.tanh(u), squashed_gaussian_log_prob(u, mean, log_std)


def soft_q_target(reward, terminated, next_q1, next_q2, next_log_prob, alpha, gamma: float) -> torch.Tensor:
    """y = r + γ(1 − terminated)·(min(Q′₁, Q′₂) − α·log π(a′|s′)), all [B] → [B], detached."""
    reward, terminated = torch.as_tensor(reward, dtype=torch.float32), torch.as_tensor(terminated, dtype=torch.float32)
    parts = [torch.as_tensor(x, dtype=torch.float32).reshape(reward.shape) for x in (next_q1, next_q2, next_log_prob)]
    if reward.ndim != 1 or terminated.shape != reward.shape:
        raise ValueError(f"expected reward and terminated [B], got {tuple(reward.shape)}, {tuple(terminated.shape)}")
    alpha = torch.as_tensor(alpha, dtype=torch.float32)
    with torch.no_grad():
        return reward + gamma * (1.0 - terminated) * (torch.minimum(parts[0], parts[1]) - alpha * parts[2])


def alpha_loss(log_alpha: torch.Tensor, log_prob, target_entropy: float) -> torch.Tensor:
    """J(α) = E[−log α · (log π(a|s) + H̄)] (Haarnoja et al. 2018b, eq. 18, in log α; the
    gradient sign is the same as for α). ``log_prob`` is treated as a constant."""
    return -(log_alpha * (torch.as_tensor(log_prob).detach() + target_entropy)).mean()


# --- configuration -----------------------------------------------------------------------


@dataclass
class SACConfig(ActorCriticConfig):
    """SAC hyperparameters; defaults follow Haarnoja et al. 2018b, Table 1 (256-256, Adam
    3e-4, batch 256, τ = 0.005, one update per step, target entropy −|A|) except
    ``learning_starts``, smaller so that CPU budgets leave room to learn, and the initial
    temperature, which the papers do not state (α₀ = 1, as stable-baselines3). The shared ones
    are :class:`ActorCriticConfig`'s; evaluation uses the deterministic policy tanh(μ(s))."""

    learning_rate: float = hp(3e-4, "Adam step size of actor, critics and temperature.", positive)
    learn_alpha: bool = hp(True, "Learn the temperature α towards the target entropy (else fixed).")
    alpha: float = hp(1.0, "Initial α when learned (1, as stable-baselines3 and CleanRL: on Pendulum-v1 it "
                      "reached −200 sooner than 0.2, docs/benchmarks.md), the fixed α otherwise.", positive)
    target_entropy: float | None = hp(None, "H̄ for learned α (default −|A|).")

    def validate(self) -> None:
        super().validate()
        if self.target_entropy is not None and not math.isfinite(self.target_entropy):
            raise ConfigError(f"target_entropy must be finite, got {self.target_entropy!r}")


# --- agent -------------------------------------------------------------------------------


class SACAgent(ActorCriticAgent):
    """Squashed-Gaussian actor (one net outputs μ and log σ), twin critics as one
    :class:`EnsembleMLP`, their targets, learned log α. Replay, schedule, logging and
    checkpoints: :class:`ActorCriticAgent`.

    ``target_fn``, ``sample_fn`` and ``alpha_loss_fn`` replace :func:`soft_q_target`,
    :func:`sample_squashed_gaussian` (every action the agent samples, acting and learning, goes
    through it) and :func:`alpha_loss` (same signatures), e.g. with a student's."""

    NAME = "sac"
    METRIC_COLUMNS = ["critic_loss", "actor_loss", "alpha", "entropy", "q_mean", "return_mean", "updates"]
    _LOSSES = ("critic_loss", "actor_loss", "entropy")

    def __init__(self, obs_space: gym.Space, action_space: gym.Space, config: SACConfig, total_steps: int,
                 seed: int, target_fn=None, sample_fn=None, alpha_loss_fn=None) -> None:
        obs_dim, act_dim, hidden = self._setup(obs_space, action_space, config, seed)
        c = config
        self.act_dim = act_dim
        self.actor = mlp(obs_dim, 2 * act_dim, hidden)
        self.critic = EnsembleMLP(2, obs_dim + act_dim, 1, hidden)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        # fused=True: one kernel steps every parameter (Adam's arithmetic, fewer calls on a CPU)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=c.learning_rate, fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=c.learning_rate, fused=True)
        self.log_alpha = torch.tensor(math.log(c.alpha), requires_grad=c.learn_alpha)
        self.target_entropy = float(-act_dim if c.target_entropy is None else c.target_entropy)
        self.alpha_optimizer = (torch.optim.Adam([self.log_alpha], lr=c.learning_rate, fused=True)
                                if c.learn_alpha else None)
        self.target_fn = target_fn or soft_q_target
        self.sample_fn = sample_fn or sample_squashed_gaussian
        self.alpha_loss_fn = alpha_loss_fn or alpha_loss

    def _mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """μ_φ(s) and log σ_φ(s), clamped, from the actor's one output [B, 2A]."""
        out = self.actor(obs)
        mean, log_std = out[..., : self.act_dim], out[..., self.act_dim:]
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def _sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(ã, log π(ã|s)), ã ~ π_φ(·|s) reparameterised (by ``sample_fn``)."""
        return self.sample_fn(*self._mean_log_std(obs), generator=self.generator)

    # -- acting --------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs, step: int) -> np.ndarray:
        if step < self.config.learning_starts:
            action = self.rng.uniform(-1.0, 1.0, self.act_dim)
        else:
            action = self._sample(torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1))[0][0].numpy()
        return self._record(obs, action)

    @torch.no_grad()
    def _policy(self, obs) -> torch.Tensor:
        """The deterministic policy tanh(μ(s)), which :meth:`greedy` and :meth:`q_estimate` follow
        (Haarnoja et al. 2018a evaluate with the mean)."""
        return torch.tanh(self._mean_log_std(torch.as_tensor(obs, dtype=torch.float32))[0])

    # -- learning ------------------------------------------------------------------------
    def gradient_step(self) -> None:
        """One update of the critics, the actor, α and the target critics (Haarnoja et al.
        2018b, Algorithm 1)."""
        c = self.config
        obs, actions, rewards, next_obs, terminated = self._batch()
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            next_actions, next_log_prob = self._sample(next_obs)
            next_q = self.critic_target(torch.cat([next_obs, next_actions], 1)).squeeze(2)  # [2, B]
            targets = torch.as_tensor(self.target_fn(rewards, terminated, next_q[0], next_q[1], next_log_prob,
                                                     alpha, c.gamma))
        q = self.critic(torch.cat([obs, actions], 1)).squeeze(2)
        critic_loss = F.mse_loss(q[0], targets) + F.mse_loss(q[1], targets)
        self._descend(critic_loss, self.critic_optimizer)

        new_actions, log_prob = self._sample(obs)
        q_new = self.critic(torch.cat([obs, new_actions], 1)).squeeze(2).min(0).values
        actor_loss = (alpha * log_prob - q_new).mean()
        self._descend(actor_loss, self.actor_optimizer)  # the actor's weights only
        if self.alpha_optimizer is not None:
            self._descend(self.alpha_loss_fn(self.log_alpha, log_prob.detach(), self.target_entropy),
                          self.alpha_optimizer)
        soft_update(self.critic_target, self.critic, c.tau)
        self.updates += 1
        self._log(critic_loss=critic_loss.item(), actor_loss=actor_loss.item(),
                  entropy=-float(log_prob.detach().mean()))

    # -- logging and checkpoints -----------------------------------------------------------
    def end_episode(self) -> dict:
        """Metrics columns: mean losses since the last episode, α, the policy's entropy
        estimate −mean log π over the updates' batches, the mean critic estimate Q₁(s_t, a_t)
        over the episode's steps and the mean discounted return realised from them."""
        return {**self._episode_row(), "alpha": float(self.log_alpha.detach().exp()), "updates": self.updates}

    def _networks(self) -> dict:
        return {"actor": self.actor, "critic": self.critic, "critic_target": self.critic_target,
                "actor_optimizer": self.actor_optimizer, "critic_optimizer": self.critic_optimizer}

    def state_dict(self) -> dict:
        return {**super().state_dict(), "log_alpha": self.log_alpha.detach().clone(),
                "alpha_optimizer": self.alpha_optimizer.state_dict() if self.alpha_optimizer else None}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        if self.alpha_optimizer is not None:
            self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])


# --- training ------------------------------------------------------------------------------


def train(env, steps: int, seed: int = 0, out=None, config: SACConfig | None = None, resume: bool = False,
          progress: bool = True, target_fn=None, sample_fn=None, alpha_loss_fn=None, video: bool = False,
          tensorboard: bool = False):
    """Train SAC and return the :class:`rlcourse.run.Run` (see :func:`rlcourse.train`);
    ``target_fn``, ``sample_fn`` and ``alpha_loss_fn`` plug in custom (e.g. a student's) pure functions."""
    from rlcourse.run import train_agent

    hooks = {"target_fn": target_fn, "sample_fn": sample_fn, "alpha_loss_fn": alpha_loss_fn}
    return train_agent("sac", env, steps, seed, out, config or SACConfig(), resume, progress, agent_kwargs=hooks,
                       video=video, tensorboard=tensorboard)
