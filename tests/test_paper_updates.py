"""Each continuous-control agent's update, re-implemented here from its paper with plain
autograd (nn.Linear critics, torch.optim.Adam, no code of rlcourse's), must leave the same
weights after 100 updates on the same minibatches and the same noise.

This tests the wiring as well as the equations: TD3's σ̃ and c swapped, its min turned into a
max, a forgotten (1 − d), a target entropy other than −|A|, or a soft update in the wrong
direction all move the weights by far more than the tolerance.
"""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from rlcourse.common.networks import mlp
from rlcourse.ddpg import DDPGAgent, DDPGConfig
from rlcourse.sac import LOG_STD_MAX, LOG_STD_MIN, SACAgent, SACConfig
from rlcourse.td3 import TD3Agent, TD3Config

UPDATES = 100
TOLERANCE = 1e-6
SPACES = (gym.spaces.Box(-5.0, 5.0, (3,), np.float32), gym.spaces.Box(-2.0, 2.0, (2,), np.float32))
SHARED = {"hidden": (16, 16), "batch_size": 32, "learning_starts": 0, "gamma": 0.9, "tau": 0.05}


def filled_agent(agent_cls, config):
    """An agent whose buffer holds 300 random transitions (a fifth of them terminal), and a
    record of the minibatches its updates draw."""
    torch.manual_seed(0)
    agent = agent_cls(*SPACES, config, 10_000, seed=3)
    rng = np.random.default_rng(0)
    for _ in range(300):
        agent.observe(rng.uniform(-1, 1, 3).astype(np.float32), rng.uniform(-2, 2, 2), float(rng.normal()),
                      rng.uniform(-1, 1, 3).astype(np.float32), bool(rng.random() < 0.2), False)
    batches = []
    draw = agent._batch

    def recorded():
        batch = draw()
        batches.append(tuple(t.clone() for t in batch))
        return batch

    agent._batch = recorded
    return agent, batches


def plain_critics(ensemble) -> list[nn.Sequential]:
    """The members of an EnsembleMLP as ordinary nn.Linear networks with the same weights
    (member i's layer: weight [n, in, out] → nn.Linear's [out, in])."""
    critics = []
    for i in range(ensemble.n):
        layers = []
        for j, (w, b) in enumerate(zip(ensemble.weights, ensemble.biases, strict=True)):
            linear = nn.Linear(w.shape[1], w.shape[2])
            with torch.no_grad():
                linear.weight.copy_(w[i].T)
                linear.bias.copy_(b[i, 0])
            layers += [linear, nn.ReLU()] if j < len(ensemble.weights) - 1 else [linear]
        critics.append(nn.Sequential(*layers))
    return critics


def plain_copy(net: nn.Module, like: nn.Module) -> nn.Module:
    """A fresh module shaped like ``like`` holding ``net``'s current weights."""
    fresh = copy.deepcopy(like)
    fresh.load_state_dict({k: v.detach().clone() for k, v in net.state_dict().items()})
    return fresh


def polyak(target: nn.Module, online: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for t, o in zip(target.parameters(), online.parameters(), strict=True):
            t.mul_(1 - tau).add_(tau * o)


def assert_same_critics(ensemble, critics) -> None:
    for member, critic in zip(plain_critics(ensemble), critics, strict=True):
        for ours, theirs in zip(member.parameters(), critic.parameters(), strict=True):
            torch.testing.assert_close(ours, theirs, rtol=0, atol=TOLERANCE)


def assert_same(net: nn.Module, reference: nn.Module) -> None:
    for ours, theirs in zip(net.parameters(), reference.parameters(), strict=True):
        torch.testing.assert_close(ours, theirs, rtol=0, atol=TOLERANCE)


def deterministic_reference(agent, config, twin: bool):
    """TD3 (Fujimoto et al. 2018, Algorithm 1), or DDPG (Lillicrap et al. 2016) with one
    critic, no smoothing and no delay: the networks and a function doing one update."""
    critics = plain_critics(agent.critic)
    critic_targets = [copy.deepcopy(q) for q in critics]
    actor = plain_copy(agent.actor, nn.Sequential(*mlp(3, 2, list(config.hidden)), nn.Tanh()))
    actor_target = copy.deepcopy(actor)
    critic_opt = torch.optim.Adam([p for q in critics for p in q.parameters()], lr=config.critic_lr)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=config.actor_lr)
    noise = torch.Generator().manual_seed(0)
    noise.set_state(agent.generator.get_state())  # the same ε as the agent's, drawn in the same order
    count = {"critic": 0}

    def update(batch):
        s, a, r, s2, d = batch
        with torch.no_grad():
            a2 = actor_target(s2)
            if config.target_policy_noise > 0:
                eps = torch.randn(a2.shape, generator=noise) * config.target_policy_noise
                a2 = (a2 + eps.clamp(-config.target_noise_clip, config.target_noise_clip)).clamp(-1.0, 1.0)
            next_q = [q(torch.cat([s2, a2], 1)).squeeze(1) for q in critic_targets]
            next_value = torch.minimum(*next_q) if twin else next_q[0]
            y = r + config.gamma * (1 - d) * next_value
        critic_loss = sum(F.mse_loss(q(torch.cat([s, a], 1)).squeeze(1), y) for q in critics)
        critic_opt.zero_grad()
        critic_loss.backward()
        critic_opt.step()
        count["critic"] += 1
        if count["critic"] % config.policy_delay == 0:
            actor_loss = -critics[0](torch.cat([s, actor(s)], 1)).mean()
            actor_opt.zero_grad()
            actor_loss.backward()
            actor_opt.step()
            for target, online in zip(critic_targets, critics, strict=True):
                polyak(target, online, config.tau)
            polyak(actor_target, actor, config.tau)

    return update, actor, actor_target, critics, critic_targets


def test_td3_update_is_the_papers() -> None:
    # σ̃ and c far apart and c small enough to clip: swapping them changes the targets
    config = TD3Config(**SHARED, target_policy_noise=0.4, target_noise_clip=0.15, policy_delay=2,
                       actor_lr=1e-3, critic_lr=2e-3)
    agent, batches = filled_agent(TD3Agent, config)
    update, actor, actor_target, critics, critic_targets = deterministic_reference(agent, config, twin=True)
    for _ in range(UPDATES):
        agent.gradient_step()
        update(batches[-1])
    assert len(batches) == UPDATES
    assert_same(agent.actor, actor)
    assert_same(agent.actor_target, actor_target)
    assert_same_critics(agent.critic, critics)
    assert_same_critics(agent.critic_target, critic_targets)


def test_ddpg_update_is_the_papers() -> None:
    config = DDPGConfig(**SHARED, actor_lr=1e-3, critic_lr=2e-3)
    agent, batches = filled_agent(DDPGAgent, config)
    update, actor, actor_target, critics, critic_targets = deterministic_reference(agent, config, twin=False)
    for _ in range(UPDATES):
        agent.gradient_step()
        update(batches[-1])
    assert_same(agent.actor, actor)
    assert_same(agent.actor_target, actor_target)
    assert_same_critics(agent.critic, critics)
    assert_same_critics(agent.critic_target, critic_targets)


def test_sac_update_is_the_papers() -> None:
    """SAC with a learned temperature (Haarnoja et al. 2018b, Algorithm 1 and eq. 18): soft
    target y = r + γ(1 − d)(min Q′ − α log π(a′|s′)), actor loss E[α log π(ã|s) − min Q(s, ã)]
    with ã reparameterised, J(α) = E[−log α (log π + H̄)] with H̄ = −|A|."""
    config = SACConfig(**SHARED, learning_rate=2e-3, alpha=0.5)
    agent, batches = filled_agent(SACAgent, config)
    critics = plain_critics(agent.critic)
    critic_targets = [copy.deepcopy(q) for q in critics]
    actor = plain_copy(agent.actor, mlp(3, 4, list(config.hidden)))
    log_alpha = torch.tensor(float(np.log(0.5)), requires_grad=True)
    critic_opt = torch.optim.Adam([p for q in critics for p in q.parameters()], lr=config.learning_rate)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=config.learning_rate)
    alpha_opt = torch.optim.Adam([log_alpha], lr=config.learning_rate)
    noise = torch.Generator().manual_seed(0)
    noise.set_state(agent.generator.get_state())
    target_entropy = -2.0  # −|A| for a 2-D action

    def policy(obs):
        out = actor(obs)
        mean, log_std = out[:, :2], out[:, 2:].clamp(LOG_STD_MIN, LOG_STD_MAX)
        dist = torch.distributions.Normal(mean, log_std.exp())
        u = mean + log_std.exp() * torch.randn(mean.shape, generator=noise)
        # log π(tanh u) = log N(u) − Σ log(1 − tanh² u) (Haarnoja et al. 2018a, Appendix C), the
        # Jacobian term from torch's TanhTransform (its numerically stable form)
        jacobian = torch.distributions.transforms.TanhTransform().log_abs_det_jacobian(u, torch.tanh(u))
        log_prob = (dist.log_prob(u) - jacobian).sum(1)
        return torch.tanh(u), log_prob

    for _ in range(UPDATES):
        agent.gradient_step()
        s, a, r, s2, d = batches[-1]
        alpha = log_alpha.detach().exp()
        with torch.no_grad():
            a2, log_prob2 = policy(s2)
            next_q = torch.minimum(*[q(torch.cat([s2, a2], 1)).squeeze(1) for q in critic_targets])
            y = r + config.gamma * (1 - d) * (next_q - alpha * log_prob2)
        critic_loss = sum(F.mse_loss(q(torch.cat([s, a], 1)).squeeze(1), y) for q in critics)
        critic_opt.zero_grad()
        critic_loss.backward()
        critic_opt.step()
        new_a, log_prob = policy(s)
        q_new = torch.minimum(*[q(torch.cat([s, new_a], 1)).squeeze(1) for q in critics])
        actor_loss = (alpha * log_prob - q_new).mean()
        actor_opt.zero_grad()
        actor_loss.backward()
        actor_opt.step()
        temperature_loss = -(log_alpha * (log_prob.detach() + target_entropy)).mean()
        alpha_opt.zero_grad()
        temperature_loss.backward()
        alpha_opt.step()
        for target, online in zip(critic_targets, critics, strict=True):
            polyak(target, online, config.tau)
    assert_same(agent.actor, actor)
    assert_same_critics(agent.critic, critics)
    assert_same_critics(agent.critic_target, critic_targets)
    torch.testing.assert_close(agent.log_alpha.detach(), log_alpha.detach(), rtol=0, atol=TOLERANCE)
    assert abs(float(log_alpha.detach()) - np.log(0.5)) > 1e-3  # the temperature did move


def test_bcq_update_is_the_papers() -> None:
    """BCQ (Fujimoto, Meger & Precup 2019, Algorithm 1 and the authors' code): the VAE on
    recon MSE + ½·KL; critics on y = r + γ(1 − d)·max_i [λ min_j + (1 − λ) max_j] Q′_j(s′, ã_i)
    over n decoded, perturbed samples ã_i; the perturbation network ascends Q₁(s, a + Φ tanh ξ);
    Polyak targets every update."""
    from rlcourse.bcq import BCQAgent, BCQConfig

    n, phi, lam = 4, 0.1, 0.75
    config = BCQConfig(**SHARED, vae_hidden=(16, 16), n_action_samples=n, phi=phi, target_lambda=lam, actor_lr=1e-3,
                       critic_lr=2e-3, vae_lr=1.5e-3)
    agent, batches = filled_agent(BCQAgent, config)
    latent = 4  # 2|A|
    encoder = plain_copy(agent.vae.encoder, mlp(5, 2 * latent, [16, 16]))
    decoder = plain_copy(agent.vae.decoder, nn.Sequential(*mlp(3 + latent, 2, [16, 16]), nn.Tanh()))
    actor = plain_copy(agent.actor, mlp(5, 2, [16, 16]))
    actor_target = copy.deepcopy(actor)
    critics = plain_critics(agent.critic)
    critic_targets = [copy.deepcopy(q) for q in critics]
    vae_opt = torch.optim.Adam([*encoder.parameters(), *decoder.parameters()], lr=config.vae_lr)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=config.actor_lr)
    critic_opt = torch.optim.Adam([p for q in critics for p in q.parameters()], lr=config.critic_lr)
    noise = torch.Generator().manual_seed(0)
    noise.set_state(agent.generator.get_state())

    def decode(s):  # a prior sample z ~ N(0, I) clipped to ±0.5
        return decoder(torch.cat([s, torch.randn((len(s), latent), generator=noise).clamp(-0.5, 0.5)], 1))

    def perturbed(s, a, net):  # a + Φ·tanh(ξ_φ(s, a)), kept in the action bounds
        return (a + phi * torch.tanh(net(torch.cat([s, a], 1)))).clamp(-1.0, 1.0)

    for _ in range(UPDATES):
        agent.gradient_step()
        s, a, r, s2, d = batches[-1]
        out = encoder(torch.cat([s, a], 1))
        mu, log_std = out[:, :latent], out[:, latent:].clamp(-4.0, 15.0)
        recon = decoder(torch.cat([s, mu + log_std.exp() * torch.randn(mu.shape, generator=noise)], 1))
        kl = -0.5 * (1 + 2 * log_std - mu.pow(2) - (2 * log_std).exp()).mean()
        vae_opt.zero_grad()
        (F.mse_loss(recon, a) + 0.5 * kl).backward()
        vae_opt.step()
        with torch.no_grad():
            s_rep = s2.repeat_interleave(n, 0)
            a2 = perturbed(s_rep, decode(s_rep), actor_target)
            q1, q2 = [q(torch.cat([s_rep, a2], 1)).reshape(len(s2), n) for q in critic_targets]
            soft = lam * torch.minimum(q1, q2) + (1 - lam) * torch.maximum(q1, q2)
            y = r + config.gamma * (1 - d) * soft.max(1).values
        critic_loss = sum(F.mse_loss(q(torch.cat([s, a], 1)).squeeze(1), y) for q in critics)
        critic_opt.zero_grad()
        critic_loss.backward()
        critic_opt.step()
        with torch.no_grad():
            sampled = decode(s)
        actor_loss = -critics[0](torch.cat([s, perturbed(s, sampled, actor)], 1)).mean()
        actor_opt.zero_grad()
        actor_loss.backward()
        actor_opt.step()
        for target, online in [*zip(critic_targets, critics, strict=True), (actor_target, actor)]:
            polyak(target, online, config.tau)
    for ours, theirs in [(agent.vae.encoder, encoder), (agent.vae.decoder, decoder), (agent.actor, actor),
                         (agent.actor_target, actor_target)]:
        assert_same(ours, theirs)
    assert_same_critics(agent.critic, critics)
    assert_same_critics(agent.critic_target, critic_targets)


def test_td3_passes_sigma_and_c_to_the_smoothing_in_their_places() -> None:
    seen = []

    def spy(next_action, noise_std, noise_clip, low, high, generator=None):
        from rlcourse.td3 import target_policy_smoothing

        seen.append((noise_std, noise_clip, low, high))
        return target_policy_smoothing(next_action, noise_std, noise_clip, low, high, generator=generator)

    config = TD3Config(**SHARED, target_policy_noise=0.4, target_noise_clip=0.15)
    agent, _ = filled_agent(lambda *a, **k: TD3Agent(*a, **k, smoothing_fn=spy), config)
    agent.gradient_step()
    assert seen == [(0.4, 0.15, -1.0, 1.0)]  # normalised action units: bounds ±1


def test_sac_temperature_loss_gets_minus_the_action_dimension() -> None:
    seen = []

    def spy(log_alpha, log_prob, target_entropy):
        from rlcourse.sac import alpha_loss

        seen.append(target_entropy)
        return alpha_loss(log_alpha, log_prob, target_entropy)

    agent, _ = filled_agent(lambda *a, **k: SACAgent(*a, **k, alpha_loss_fn=spy), SACConfig(**SHARED))
    agent.gradient_step()
    assert seen == [-2.0]
    agent, _ = filled_agent(lambda *a, **k: SACAgent(*a, **k, alpha_loss_fn=spy),
                            SACConfig(**SHARED, target_entropy=-0.5))
    agent.gradient_step()
    assert seen == [-2.0, -0.5]


@pytest.mark.parametrize("double", [False, True])
@pytest.mark.parametrize("loss", ["huber", "mse"])
def test_dqn_update_is_the_papers(double: bool, loss: str) -> None:
    """DQN (Mnih et al. 2015): y = r + γ(1 − d) max_a Q′(s′, a); Double DQN (van Hasselt et al.
    2016, eq. 4): y = r + γ(1 − d) Q′(s′, argmax_a Q(s′, a)); Huber or squared TD error on the
    taken action, the gradient norm clipped, Adam, and a Polyak target every few steps."""
    from rlcourse.dqn import DQNAgent, DQNConfig

    config = DQNConfig(double=double, loss=loss, hidden=(16, 16), batch_size=32, train_freq=1,
                       learning_starts=0, target_update_interval=3, tau=0.1, gamma=0.9, learning_rate=3e-3,
                       max_grad_norm=0.5)
    torch.manual_seed(0)
    obs_space = gym.spaces.Box(-5.0, 5.0, (4,), np.float32)
    agent = DQNAgent(obs_space, gym.spaces.Discrete(3), config, 10_000, seed=1)
    rng = np.random.default_rng(0)
    for _ in range(300):
        agent.observe(rng.uniform(-1, 1, 4).astype(np.float32), int(rng.integers(3)), float(rng.normal()),
                      rng.uniform(-1, 1, 4).astype(np.float32), bool(rng.random() < 0.2), False)
    batches = []
    draw = agent.buffer.sample
    agent.buffer.sample = lambda n: batches.append(draw(n)) or batches[-1]

    q = plain_copy(agent.q, mlp(4, 3, [16, 16]))
    q_target = copy.deepcopy(q)
    optimizer = torch.optim.Adam(q.parameters(), lr=config.learning_rate)
    for step in range(1, UPDATES + 1):
        agent.update(step)
        b = batches[-1]
        s, s2 = torch.from_numpy(b.obs), torch.from_numpy(b.next_obs)
        r, d = torch.from_numpy(b.rewards), torch.from_numpy(b.terminated.astype(np.float32))
        with torch.no_grad():
            if double:
                next_value = q_target(s2).gather(1, q(s2).argmax(1, keepdim=True)).squeeze(1)
            else:
                next_value = q_target(s2).max(1).values
            y = r + config.gamma * (1 - d) * next_value
        q_taken = q(s).gather(1, torch.from_numpy(b.actions).long().view(-1, 1)).squeeze(1)
        error = F.smooth_l1_loss(q_taken, y) if loss == "huber" else F.mse_loss(q_taken, y)
        optimizer.zero_grad()
        error.backward()
        nn.utils.clip_grad_norm_(q.parameters(), config.max_grad_norm)
        optimizer.step()
        if step % config.target_update_interval == 0:
            polyak(q_target, q, config.tau)
    assert len(batches) == UPDATES
    assert_same(agent.q, q)
    assert_same(agent.q_target, q_target)


class FakeRollout:
    """A rollout of T vector steps of N envs, as A2CAgent.update reads it."""

    def __init__(self, seed: int, T: int = 5, N: int = 3) -> None:
        rng = np.random.default_rng(seed)
        self._arrays = {
            "obs": rng.normal(size=(T, N, 4)).astype(np.float32),
            "next_obs": rng.normal(size=(T, N, 4)).astype(np.float32),
            "actions": rng.integers(0, 2, size=(T, N)),
            "rewards": rng.normal(size=(T, N)).astype(np.float32),
            "terminated": rng.random((T, N)) < 0.2,
            "truncated": rng.random((T, N)) < 0.1,
            "valid": rng.random((T, N)) < 0.9,
        }

    def arrays(self) -> dict:
        return self._arrays


def test_a2c_update_is_the_papers() -> None:
    """A2C (Mnih et al. 2016, algorithm S3) with GAE (Schulman et al. 2016, eq. 16), computed
    here by the backward loop over each env's steps: δ_t = r_t + γ(1 − term_t)V(s′_t) − V(s_t),
    Â_t = δ_t + γλ(1 − term_t)(1 − trunc_t)Â_{t+1}; L = −mean log π·Â + c_v mean (V − R)² −
    c_H mean H, R = Â + V; RMSprop with the gradient norm clipped."""
    from rlcourse.pg import A2CAgent, A2CConfig

    config = A2CConfig(num_envs=3, n_steps=5, gamma=0.9, gae_lambda=0.8, value_coef=0.7, entropy_coef=0.05,
                       max_grad_norm=0.3, learning_rate=1e-2, hidden=(8, 8))
    torch.manual_seed(0)
    agent = A2CAgent(gym.spaces.Box(-5.0, 5.0, (4,), np.float32), gym.spaces.Discrete(2), config, 1000, seed=0)
    policy = plain_copy(agent.policy, mlp(4, 2, [8, 8], activation=nn.Tanh))
    value = plain_copy(agent.value, mlp(4, 1, [8, 8], activation=nn.Tanh))
    params = [*policy.parameters(), *value.parameters()]
    optimizer = torch.optim.RMSprop(params, lr=config.learning_rate, alpha=0.99, eps=1e-5)
    for update in range(20):
        rollout = FakeRollout(update)
        agent.update(rollout)
        a = rollout.arrays()
        obs, next_obs = torch.from_numpy(a["obs"]), torch.from_numpy(a["next_obs"])
        values = value(obs).squeeze(-1)
        with torch.no_grad():
            next_values = value(next_obs).squeeze(-1)
        advantages = torch.zeros_like(values)
        for n in range(obs.shape[1]):
            later = 0.0
            for t in reversed(range(obs.shape[0])):
                term, trunc = float(a["terminated"][t, n]), float(a["truncated"][t, n])
                delta = a["rewards"][t, n] + config.gamma * (1 - term) * next_values[t, n] - values[t, n].detach()
                later = delta + config.gamma * config.gae_lambda * (1 - term) * (1 - trunc) * later
                advantages[t, n] = later
        valid = torch.from_numpy(a["valid"])
        returns = (advantages + values.detach())[valid]
        dist = torch.distributions.Categorical(logits=policy(obs[valid]))
        log_probs = dist.log_prob(torch.from_numpy(a["actions"])[valid])
        loss = (-(log_probs * advantages[valid]).mean() + config.value_coef * (values[valid] - returns).pow(2).mean()
                - config.entropy_coef * dist.entropy().mean())
        optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(params, config.max_grad_norm)
        optimizer.step()
    assert_same(agent.policy, policy)
    assert_same(agent.value, value)
