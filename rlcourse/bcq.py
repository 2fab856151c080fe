"""BCQ: Batch-Constrained deep Q-learning for continuous actions (Fujimoto, Meger & Precup 2019,
"Off-Policy Deep Reinforcement Learning without Exploration", ICML), Algorithm 1.

Reads top to bottom: the pure perturbation, target and VAE-loss functions a lesson asks for,
the networks, the config, the agent, then ``train()``.

Learning from a fixed batch B, an off-policy agent such as DDPG or TD3 evaluates its target
at actions the batch never shows; the critic's value there is *extrapolation error*, and the
actor climbs it, so estimates drift away from any real return (§3). BCQ only considers
actions that resemble the batch's at that state:

1. A conditional VAE G_ω(s) = {E_ω₁, D_ω₂} models the batch's actions: the encoder gives
   (μ, σ) = E_ω₁(s, a), the decoder reconstructs ã = D_ω₂(s, z) with z = μ + σ·ε, and
   ω minimises Σ (a − ã)² + ½·D_KL(N(μ, σ²) ‖ N(0, I)) (§4.1 and the supplementary
   material: latent dimension 2|A|, KL weight ½). New actions a ~ G_ω(s) decode a prior
   sample z ~ N(0, I) clipped to [−0.5, 0.5], which keeps them where the data is dense.
2. A perturbation network ξ_φ(s, a, Φ) ∈ [−Φ, Φ] moves a sampled action a little:
   a + ξ_φ(s, a, Φ), trained by the deterministic policy gradient to maximise
   Q_θ₁(s, a + ξ_φ(s, a, Φ)), a ~ G_ω(s). Φ bounds how far from the data the policy can go
   (Φ = 0: pick among behaviour-like samples; Φ = 2 in normalised units: unconstrained).
3. Twin critics regress on the *soft* clipped double-Q target (eq. 13)

       y = r + γ(1 − d)·max_{a_i} [λ·min_{j=1,2} Q_θ′_j(s′, a_i) + (1 − λ)·max_{j=1,2} Q_θ′_j(s′, a_i)],

   over n actions a_i = ã_i + ξ_φ′(s′, ã_i, Φ), ã_i ~ G_ω(s′): λ = 1 is TD3's minimum,
   λ < 1 penalises high-variance (uncertain) estimates less harshly.
4. The policy takes n perturbed samples and acts with the one Q_θ₁ rates highest:
   π(s) = argmax_{a_i + ξ_φ(s, a_i, Φ)} Q_θ₁(s, a_i + ξ_φ(s, a_i, Φ)), a_i ~ G_ω(s).

Paper settings: n = 10, λ = 0.75, Φ = 0.05, τ = 0.005 (target networks θ′, φ′). Everything
works in the normalised action space [−1, 1]^A of :class:`rlcourse.common.continuous.ActionScaler`
(the paper's max_action = 1), so Φ is a fraction of each dimension's half-range. BCQ learns
from a dataset only (:mod:`rlcourse.datasets`): ``steps`` counts gradient updates, and the env
only measures the policy (:func:`rlcourse.datasets.run_offline`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from rlcourse.common.config import hp, layer_widths, non_negative, positive, positive_int, unit_interval
from rlcourse.common.continuous import ActorCriticAgent, ActorCriticConfig
from rlcourse.common.networks import EnsembleMLP, mlp, soft_update
from rlcourse.td3 import deterministic_actor_loss, td3_critic_loss

LOG_STD_MIN, LOG_STD_MAX = -4.0, 15.0  # the authors' bounds on the encoder's log σ (numerical guard)
LATENT_CLIP = 0.5  # prior samples z ~ N(0, I) are clipped to [−0.5, 0.5] when generating actions

# --- pure functions ----------------------------------------------------------------------


def _floats(*xs) -> list[torch.Tensor]:
    return [torch.as_tensor(x, dtype=torch.float32) for x in xs]


def perturb_actions(actions, raw_perturbation, phi: float) -> torch.Tensor:
    """a + ξ_φ(s, a, Φ) = clip(a + Φ·tanh(raw), −1, 1) in normalised action units, for ``actions``
    [..., A] in [−1, 1] (e.g. decoded by the VAE), ``raw_perturbation`` of the same shape (the
    perturbation network's unbounded output) and ``phi`` Φ ≥ 0. tanh bounds the perturbation to
    [−Φ, Φ] per dimension (Fujimoto et al. 2019, §4.1) and the clip keeps a valid action. Gradients
    flow to ``raw_perturbation`` (and ``actions``), except where the clip is active."""
    if phi < 0:
        raise ValueError(f"phi must be >= 0, got {phi}")
    actions, raw_perturbation = _floats(actions, raw_perturbation)
    if actions.shape != raw_perturbation.shape:
        raise ValueError(f"actions and raw_perturbation differ in shape: {tuple(actions.shape)} vs "
                         f"{tuple(raw_perturbation.shape)}")
    return (actions + phi * torch.tanh(raw_perturbation)).clamp(-1.0, 1.0)


def bcq_target(reward, terminated, next_q1, next_q2, lam: float, gamma: float) -> torch.Tensor:
    """The soft clipped double-Q target (Fujimoto et al. 2019, eq. 13), [B], detached:

        y = r + γ(1 − terminated)·max_i [λ·min(Q′₁(s′, a_i), Q′₂(s′, a_i)) + (1 − λ)·max(Q′₁, Q′₂)],

    from ``reward`` and ``terminated`` [B] (bools or 0/1; a truncation is not a termination and
    bootstraps), ``next_q1`` and ``next_q2`` [B, n] (the target critics at the n perturbed samples
    a_i of s′), ``lam`` λ ∈ [0, 1] (1: TD3's minimum; 0.75 in the paper) and the discount ``gamma``."""
    reward, terminated, next_q1, next_q2 = _floats(reward, terminated, next_q1, next_q2)
    if reward.ndim != 1 or terminated.shape != reward.shape:
        raise ValueError(f"expected reward and terminated [B], got {tuple(reward.shape)}, {tuple(terminated.shape)}")
    if next_q1.ndim != 2 or next_q1.shape != next_q2.shape or next_q1.shape[0] != reward.shape[0]:
        raise ValueError(f"expected next_q1 and next_q2 [B, n] with B = {reward.shape[0]}, got "
                         f"{tuple(next_q1.shape)} and {tuple(next_q2.shape)}")
    if not 0.0 <= lam <= 1.0:
        raise ValueError(f"lam must be in [0, 1], got {lam}")
    with torch.no_grad():
        soft = lam * torch.minimum(next_q1, next_q2) + (1.0 - lam) * torch.maximum(next_q1, next_q2)
        return reward + gamma * (1.0 - terminated) * soft.max(dim=1).values


def vae_loss(reconstruction, actions, mean, log_std, kl_weight: float = 0.5) -> torch.Tensor:
    """L(ω) = mean (ã − a)² + w·mean D_KL(N(μ, σ²) ‖ N(0, 1)) (Fujimoto et al. 2019, §4.1 and
    the supplementary material, w = ½): the negative evidence lower bound of a conditional VAE
    (Kingma & Welling 2014) with a weighted KL term, differentiable.

    Per latent dimension D_KL = ½(μ² + σ² − 1 − log σ²), closed form. Both terms are means over
    their elements (batch × action, batch × latent dimensions), as in the authors' code, so w
    trades them off per dimension. Shapes: ``reconstruction`` and ``actions`` [B, A] (decoded and
    dataset actions), ``mean`` and ``log_std`` [B, L] (the encoder's μ and log σ); w ≥ 0.
    """
    reconstruction, actions, mean, log_std = _floats(reconstruction, actions, mean, log_std)
    if reconstruction.shape != actions.shape or mean.shape != log_std.shape:
        raise ValueError(f"expected reconstruction and actions of one shape and mean and log_std of one shape, got "
                         f"{tuple(reconstruction.shape)}, {tuple(actions.shape)}, {tuple(mean.shape)}, "
                         f"{tuple(log_std.shape)}")
    reconstruction_error = F.mse_loss(reconstruction, actions)
    kl = 0.5 * (mean.pow(2) + torch.exp(2.0 * log_std) - 1.0 - 2.0 * log_std).mean()
    return reconstruction_error + kl_weight * kl


class ConditionalVAE(nn.Module):
    """G_ω(s): encoder E(s, a) → (μ, log σ) of q(z | s, a), decoder D(s, z) → ã ∈ (−1, 1)^A."""

    def __init__(self, obs_dim: int, act_dim: int, latent_dim: int, hidden) -> None:
        super().__init__()
        self.latent_dim = int(latent_dim)
        self.encoder = mlp(obs_dim + act_dim, 2 * latent_dim, hidden)
        self.decoder = nn.Sequential(*mlp(obs_dim + latent_dim, act_dim, hidden), nn.Tanh())

    def encode(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.encoder(torch.cat([obs, actions], 1))
        mean, log_std = out[:, : self.latent_dim], out[:, self.latent_dim:]
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def decode(self, obs: torch.Tensor, z: torch.Tensor | None = None,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """ã = D(s, z); without ``z`` a prior sample z ~ N(0, I) clipped to [−0.5, 0.5]."""
        if z is None:
            z = torch.randn((obs.shape[0], self.latent_dim), generator=generator).clamp(-LATENT_CLIP, LATENT_CLIP)
        return self.decoder(torch.cat([obs, z], 1))

    def forward(self, obs: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None):
        """``(reconstruction, mean, log_std)``, with z = μ + σ·ε reparameterised."""
        mean, log_std = self.encode(obs, actions)
        z = mean + log_std.exp() * torch.randn(mean.shape, generator=generator)
        return self.decode(obs, z), mean, log_std


_UNUSED = "Unused by BCQ, which learns from its dataset only"


@dataclass
class BCQConfig(ActorCriticConfig):
    """BCQ hyperparameters: the defaults below (and the inherited τ = 0.005, γ = 0.99) follow Fujimoto
    et al. 2019, the supplementary material and the authors' code; benchmarks/bcq.py trains
    Pendulum-v1 faster with 64-64 and 128-128 networks. Every interval counts gradient updates."""

    batch_size: int = hp(100, "Minibatch size (transitions sampled from the dataset per update).", positive_int)
    hidden: tuple = hp((400, 300), "Hidden layer widths of the perturbation network and the critics.",
                       layer_widths)
    buffer_size: int = hp(1_000_000, f"{_UNUSED} (its size is the dataset's).", positive_int)
    learning_starts: int = hp(1_000, f"{_UNUSED}.", non_negative)
    train_freq: int = hp(1, f"{_UNUSED}.", positive_int)
    gradient_steps: int = hp(1, f"{_UNUSED}.", positive_int)
    eval_every: int = hp(5_000, "Gradient updates between evaluations of the policy.", positive_int)
    checkpoint_every: int = hp(10_000, "Gradient updates between checkpoints.", positive_int)
    value_every: int = hp(0, "Gradient updates between value measurements (values.csv; 0 = off).", non_negative)
    phi: float = hp(0.05, "Φ: the perturbation ξ_φ(s, a, Φ) is bounded to [−Φ, Φ] (normalised units).",
                    non_negative)
    n_action_samples: int = hp(10, "n: VAE samples per state in the target and in action selection.", positive_int)
    target_lambda: float = hp(0.75, "λ of the soft clipped double-Q target (1 = TD3's minimum).", unit_interval)
    vae_hidden: tuple = hp((750, 750), "Hidden layer widths of the VAE's encoder and decoder.", layer_widths)
    latent_dim: int | None = hp(None, "Latent dimension of the VAE (default 2|A|).", positive_int)
    kl_weight: float = hp(0.5, "Weight of the KL term in the VAE loss.", non_negative)
    actor_lr: float = hp(1e-3, "Adam step size of the perturbation network.", positive)
    critic_lr: float = hp(1e-3, "Adam step size of the critics.", positive)
    vae_lr: float = hp(1e-3, "Adam step size of the VAE.", positive)


class BCQAgent(ActorCriticAgent):
    """Conditional VAE G_ω, perturbation network ξ_φ and its target, twin critics Q_θ (one
    :class:`EnsembleMLP`) and their targets; the dataset is the replay buffer (:meth:`load_dataset`).
    ``target_fn``, ``perturb_fn`` and ``vae_loss_fn`` replace :func:`bcq_target`,
    :func:`perturb_actions` and :func:`vae_loss` (same signatures), e.g. with a student's."""

    NAME = "bcq"
    METRIC_COLUMNS = ["critic_loss", "actor_loss", "vae_loss", "q_mean", "return_mean", "updates"]
    _LOSSES = ("critic_loss", "actor_loss", "vae_loss")

    def __init__(self, obs_space: gym.Space, action_space: gym.Space, config: BCQConfig, total_steps: int,
                 seed: int, target_fn=None, perturb_fn=None, vae_loss_fn=None) -> None:
        obs_dim, act_dim, hidden = self._setup(obs_space, action_space, config, seed)
        c = config
        self.obs_dim, self.act_dim = obs_dim, act_dim
        latent_dim = 2 * act_dim if c.latent_dim is None else c.latent_dim
        self.vae = ConditionalVAE(obs_dim, act_dim, latent_dim, [int(h) for h in c.vae_hidden])
        self.actor = mlp(obs_dim + act_dim, act_dim, hidden)  # raw output; perturb_fn bounds it
        self.critic = EnsembleMLP(2, obs_dim + act_dim, 1, hidden)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        # fused=True: one kernel steps every parameter (Adam's arithmetic, fewer calls on a CPU)
        self.vae_optimizer = torch.optim.Adam(self.vae.parameters(), lr=c.vae_lr, fused=True)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=c.critic_lr, fused=True)
        self.target_fn = target_fn or bcq_target
        self.perturb_fn = perturb_fn or perturb_actions
        self.vae_loss_fn = vae_loss_fn or vae_loss

    def _perturbed(self, actor: nn.Module, obs: torch.Tensor, sampled: torch.Tensor) -> torch.Tensor:
        """a + ξ(s, a, Φ) for VAE samples a at states s, by ``actor`` (ξ_φ or the target ξ_φ′)."""
        return torch.as_tensor(self.perturb_fn(sampled, actor(torch.cat([obs, sampled], 1)), self.config.phi))

    @torch.no_grad()
    def _select(self, obs_batch) -> tuple[np.ndarray, np.ndarray]:
        """BCQ's policy (item 4 of the module docstring) for N states: (normalised actions [N, A], Q₁ [N]).
        The samples draw from ``self.rng`` (numpy, checkpointed), not from the generator of the
        updates, so evaluating does not change what training samples."""
        obs = torch.as_tensor(np.asarray(obs_batch, dtype=np.float32).reshape(-1, self.obs_dim))
        n_states, n = obs.shape[0], self.config.n_action_samples
        states = obs.repeat_interleave(n, 0)
        z = np.clip(self.rng.standard_normal((n_states * n, self.vae.latent_dim)), -LATENT_CLIP, LATENT_CLIP)
        actions = self._perturbed(self.actor, states, self.vae.decode(states, torch.as_tensor(z, dtype=torch.float32)))
        q1 = self.critic(torch.cat([states, actions], 1), member=0).reshape(n_states, n)
        best = q1.argmax(1)
        rows = torch.arange(n_states)
        return actions.reshape(n_states, n, -1)[rows, best].numpy(), q1[rows, best].numpy()

    def act(self, obs, step: int) -> np.ndarray:
        """BCQ's policy (it has no exploration of its own: it never collects data)."""
        return self._record(obs, self._select(obs)[0][0])

    def greedy(self, obs) -> np.ndarray:
        return self.scaler.to_env(self._select(obs)[0][0])

    def q_estimate(self, obs_batch) -> np.ndarray:
        """Q₁(s, π(s)) for a batch of observations, π the BCQ policy (the action it would take)."""
        return self._select(obs_batch)[1]

    def gradient_step(self) -> None:
        c = self.config
        obs, actions, rewards, next_obs, terminated = self._batch()
        # 1. The generative model of the dataset's actions.
        reconstruction, mean, log_std = self.vae(obs, actions, generator=self.generator)
        loss_vae = self.vae_loss_fn(reconstruction, actions, mean, log_std, c.kl_weight)
        self._descend(loss_vae, self.vae_optimizer)

        # 2. The critics, on the soft clipped double-Q target over n perturbed samples of s′.
        batch, n = next_obs.shape[0], c.n_action_samples
        with torch.no_grad():
            states = next_obs.repeat_interleave(n, 0)  # [B·n, obs], each s′ n times in a row
            next_actions = self._perturbed(self.actor_target, states, self.vae.decode(states, generator=self.generator))
            next_q = self.critic_target(torch.cat([states, next_actions], 1)).reshape(2, batch, n)
            targets = torch.as_tensor(self.target_fn(rewards, terminated, next_q[0], next_q[1], c.target_lambda,
                                                     c.gamma))
        q = self.critic(torch.cat([obs, actions], 1)).squeeze(2)
        critic_loss = td3_critic_loss(q[0], q[1], targets)
        self._descend(critic_loss, self.critic_optimizer)

        # 3. The perturbation network: ascend Q₁(s, a + ξ_φ(s, a, Φ)) at VAE samples a ~ G_ω(s).
        with torch.no_grad():
            sampled = self.vae.decode(obs, generator=self.generator)
        perturbed = self._perturbed(self.actor, obs, sampled)
        actor_loss = deterministic_actor_loss(self.critic(torch.cat([obs, perturbed], 1), member=0))
        self._descend(actor_loss, self.actor_optimizer)  # the perturbation network's weights only

        # 4. Targets track every update (no delay in Algorithm 1).
        soft_update(self.critic_target, self.critic, c.tau)
        soft_update(self.actor_target, self.actor, c.tau)
        self.updates += 1
        self._log(critic_loss=critic_loss.item(), actor_loss=actor_loss.item(), vae_loss=loss_vae.item())

    def update(self, step: int) -> None:
        raise RuntimeError("BCQ learns from a dataset only: train it with rlcourse.train('bcq', ..., dataset=PATH)")

    def end_episode(self) -> dict:
        """The metrics columns: :meth:`_episode_row` and the number of updates so far."""
        return {**self._episode_row(), "updates": self.updates}

    def _networks(self) -> dict:
        return {"vae": self.vae, "actor": self.actor, "critic": self.critic, "actor_target": self.actor_target,
                "critic_target": self.critic_target, "vae_optimizer": self.vae_optimizer,
                "actor_optimizer": self.actor_optimizer, "critic_optimizer": self.critic_optimizer}


def train(env, steps: int, seed: int = 0, out=None, config: BCQConfig | None = None, resume: bool = False,
          progress: bool = True, dataset=None, target_fn=None, perturb_fn=None, vae_loss_fn=None,
          video: bool = False, tensorboard: bool = False):
    """Train BCQ on ``dataset`` (a file of :mod:`rlcourse.datasets`) for ``steps`` gradient
    updates and return the :class:`rlcourse.run.Run` (see :func:`rlcourse.train`); ``env`` (the
    dataset's) only evaluates. ``target_fn``, ``perturb_fn`` and ``vae_loss_fn`` plug in custom
    (e.g. a student's) pure functions."""
    from rlcourse.run import train_agent

    return train_agent("bcq", env, steps, seed, out, config or BCQConfig(), resume, progress,
                       agent_kwargs={"target_fn": target_fn, "perturb_fn": perturb_fn, "vae_loss_fn": vae_loss_fn},
                       video=video, dataset=dataset, tensorboard=tensorboard)
