"""Proximal policy optimisation, PPO-Clip (Schulman et al. 2017), for discrete and Box actions.

Reads top to bottom: the pure functions a lesson asks for (the clipped surrogate, the KL
estimate, the value loss), the config, the agent, then ``train()``. The rollout loop is
:mod:`rlcourse.common.onpolicy`, shared with A2C; the advantages are :func:`rlcourse.pg.gae`.

Each update collects ``n_steps`` vector steps of ``num_envs`` envs with the current policy
π_old, then runs ``n_epochs`` passes of minibatch gradient steps on

    L = L^CLIP + c_v·L^V − c_H·H[π_θ],
    L^CLIP = −mean_t min(r_t Â_t, clip(r_t, 1 − ε, 1 + ε) Â_t),   r_t = π_θ(a_t|s_t) / π_old(a_t|s_t)

(Schulman et al. 2017, eq. 7 and 9). The clip removes the incentive to move r_t outside
[1 − ε, 1 + ε], so many epochs over one rollout stay near the policy that collected it.

Implementation details (Huang et al. 2022, "The 37 implementation details of PPO"), done here:
vector envs with next-step autoreset handled as in A2C (#1); orthogonal initialisation, √2 in
hidden layers, 0.01 for the policy's output and 1 for the value's (#2); Adam ε = 1e-5 (#3);
linear learning-rate annealing (#4); GAE with bootstrapping at time-limit cuts (#5);
shuffled minibatches (#6); advantages normalised per minibatch (#7); the clipped objective
(#8); value clipping, optional (#9); entropy bonus (#10); global gradient-norm clipping at
0.5 (#11); the approximate KL and clip fraction logged (#12); separate policy and value
networks (#13); for Box actions a state-independent log σ (continuous #2), independent action
dimensions (#3), samples clipped to the action box at the env only (#4), running observation
normalisation clipped to ±10 (#5, #6) and reward scaling by the running std of the discounted
return (#7, #8).

Deliberately left out: early stopping on a target KL (off in SB3's defaults too), shared
policy–value trunks, the Atari and LSTM details, and clip-range annealing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from gymnasium.wrappers.utils import RunningMeanStd
from torch import nn
from torch.distributions import Categorical, Independent, Normal

from rlcourse.common.config import Config, hp, layer_widths, non_negative, positive, positive_int, unit_interval
from rlcourse.common.networks import mlp
from rlcourse.pg import _step, _tensors, gae, normalize

# --- pure functions ----------------------------------------------------------------------


def ppo_clip_loss(log_prob: torch.Tensor, old_log_prob: torch.Tensor, advantages: torch.Tensor,
                  clip: float) -> tuple[torch.Tensor, float]:
    """The clipped surrogate loss L^CLIP (Schulman et al. 2017, eq. 7, negated to minimise):

        r_t = exp(log π_θ(a_t|s_t) − log π_old(a_t|s_t))
        L^CLIP = −mean_t min(r_t Â_t, clip(r_t, 1 − ε, 1 + ε) Â_t)

    ``log_prob`` [B] (with grad), ``old_log_prob`` and ``advantages`` [B] (held constant:
    detached here), ε = ``clip`` > 0. The minimum makes the objective a pessimistic bound: for
    Â > 0 the gain stops at r = 1 + ε, for Â < 0 at r = 1 − ε; a ratio that already made things
    worse is never clipped. Returns ``(loss, clip_fraction)``, the share of samples with
    |r_t − 1| > ε.
    """
    if clip <= 0:
        raise ValueError(f"clip must be positive, got {clip}")
    if not log_prob.shape == old_log_prob.shape == advantages.shape:
        raise ValueError(f"log_prob {tuple(log_prob.shape)}, old_log_prob {tuple(old_log_prob.shape)} and "
                         f"advantages {tuple(advantages.shape)} must have one shape")
    ratio = torch.exp(log_prob - old_log_prob.detach())
    advantages = advantages.detach()
    surrogate = torch.min(ratio * advantages, torch.clamp(ratio, 1.0 - clip, 1.0 + clip) * advantages)
    clip_fraction = ((ratio.detach() - 1.0).abs() > clip).float().mean().item()
    return -surrogate.mean(), clip_fraction


def approx_kl(log_prob: torch.Tensor, old_log_prob: torch.Tensor) -> float:
    """KL(π_old ‖ π_θ) estimated from samples a ~ π_old: mean((r − 1) − log r), r = π_θ/π_old.

    Unbiased and never negative (Schulman 2020, "Approximating KL divergence", the k3
    estimator); a diagnostic of how far an update moved the policy, with no gradient."""
    log_ratio = (log_prob - old_log_prob).detach()
    return float((log_ratio.exp() - 1.0 - log_ratio).mean())


def value_loss(values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor, clip: float = 0.0):
    """mean((V_θ(s) − R)²); with ``clip`` = ε_V > 0, the pessimistic clipped form of OpenAI's
    baselines, mean(max((V_θ − R)², (V_old + clip(V_θ − V_old, −ε_V, ε_V) − R)²)).

    ``values`` [B] with grad, ``old_values`` (V at collection time) and ``returns`` R [B]
    detached here. Clipping is off by default: Engstrom et al. (2020) and Andrychowicz et al.
    (2021) found it does not help and can hurt, and it ties ε_V to the scale of the rewards."""
    returns, old_values = returns.detach(), old_values.detach()
    loss = (values - returns).pow(2)
    if clip > 0:
        clipped = old_values + torch.clamp(values - old_values, -clip, clip)
        loss = torch.max(loss, (clipped - returns).pow(2))
    return loss.mean()


# --- configuration -----------------------------------------------------------------------


@dataclass
class PPOConfig(Config):
    """PPO hyperparameters. The defaults are stable-baselines3's (its PPO defaults are those of
    Schulman et al. 2017 for MuJoCo, with 64-64 tanh networks), with CleanRL's learning-rate
    annealing; rlcourse.tuned has RL Zoo's settings for CartPole-v1."""

    num_envs: int = hp(1, "Environments stepped in lock-step (gymnasium SyncVectorEnv).", positive_int)
    n_steps: int = hp(2048, "Vector steps per rollout (an update sees n_steps × num_envs transitions).",
                      positive_int)
    batch_size: int = hp(64, "Transitions per minibatch.", positive_int)
    n_epochs: int = hp(10, "Passes over each rollout.", positive_int)
    learning_rate: float = hp(3e-4, "Adam step size (ε = 1e-5).", positive)
    anneal_lr: bool = hp(True, "Decay the step size linearly to 0 over the run.")
    gamma: float = hp(0.99, "Discount factor γ.", unit_interval)
    gae_lambda: float = hp(0.95, "GAE λ.", unit_interval)
    clip_range: float = hp(0.2, "ε of the clipped surrogate.", positive)
    clip_value: float = hp(0.0, "ε_V of the clipped value loss (0: not clipped).", non_negative)
    normalize_advantages: bool = hp(True, "Standardise the advantages in each minibatch.")
    value_coef: float = hp(0.5, "Weight c_v of the value loss.", non_negative)
    entropy_coef: float = hp(0.0, "Weight c_H of the entropy bonus.", non_negative)
    max_grad_norm: float = hp(0.5, "Clip the gradient norm to this (0 disables clipping).", non_negative)
    normalize_observations: bool = hp(False, "Standardise observations by running statistics (MuJoCo).")
    normalize_rewards: bool = hp(False, "Scale rewards by the running std of the discounted return (MuJoCo).")
    log_std_init: float = hp(0.0, "Initial log σ of the Gaussian policy (Box actions).")
    hidden: tuple = hp((64, 64), "Hidden layer widths of the separate policy and value networks (tanh).",
                       layer_widths)
    eval_every: int = hp(10_000, "Env steps between evaluations of the greedy policy.", positive_int)
    eval_episodes: int = hp(5, "Episodes per evaluation.", positive_int)
    checkpoint_every: int = hp(10_000, "Env steps between checkpoints.", positive_int)


# --- agent -------------------------------------------------------------------------------


def _orthogonal(net: nn.Sequential, output_gain: float) -> nn.Sequential:
    """Orthogonal weights (gain √2, the last layer ``output_gain``) and zero biases."""
    linears = [m for m in net if isinstance(m, nn.Linear)]
    for layer in linears:
        nn.init.orthogonal_(layer.weight, output_gain if layer is linears[-1] else math.sqrt(2))
        nn.init.zeros_(layer.bias)
    return net


class PPOAgent:
    """PPO-Clip: a categorical policy for Discrete actions, a diagonal Gaussian with a learned,
    state-independent log σ for Box actions (actions normalised to [−1, 1]), and a state-value
    network V(s). Every ``n_steps`` vector steps:

        Â = gae(r, V(s), V(s′), term, trunc, γ, λ),   R = Â + V(s)
        n_epochs × (shuffled minibatches): one Adam step on
            ppo_clip_loss(log π_θ(a|s), log π_old(a|s), Â, ε) + c_v·value_loss(V(s), V_old, R) − c_H·H
    """

    NAME = "PPO"
    METRIC_COLUMNS = ["policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "grad_norm",
                      "learning_rate", "updates"]

    def __init__(self, obs_space: gym.Space, action_space: gym.Space, config: PPOConfig, total_steps: int,
                 seed: int, loss_fn=None) -> None:
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"PPO here needs a flat Box observation space, got {obs_space}")
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        if not self.discrete and not (isinstance(action_space, gym.spaces.Box) and len(action_space.shape) == 1
                                      and np.all(np.isfinite(action_space.low))
                                      and np.all(np.isfinite(action_space.high))):
            raise ValueError(f"PPO needs a Discrete or a bounded 1-D Box action space, got {action_space}")
        self.config, self.total_steps, self.num_envs = config, int(total_steps), config.num_envs
        self.loss_fn = loss_fn or ppo_clip_loss  # a student's function plugs in here
        obs_dim = int(obs_space.shape[0])
        n_out = int(action_space.n) if self.discrete else int(action_space.shape[0])
        hidden = [int(h) for h in config.hidden]
        self.policy = _orthogonal(mlp(obs_dim, n_out, hidden, activation=nn.Tanh), 0.01)
        self.value = _orthogonal(mlp(obs_dim, 1, hidden, activation=nn.Tanh), 1.0)
        self.params = [*self.policy.parameters(), *self.value.parameters()]
        if not self.discrete:
            self.log_std = nn.Parameter(torch.full((n_out,), float(config.log_std_init)))
            self.params.append(self.log_std)
            self.low, self.high = action_space.low.astype(np.float32), action_space.high.astype(np.float32)
        self.optimizer = torch.optim.Adam(self.params, lr=config.learning_rate, eps=1e-5, fused=True)
        self.generator = torch.Generator().manual_seed(int(seed) + 1)
        self.obs_rms = RunningMeanStd(shape=(obs_dim,))
        self.return_rms = RunningMeanStd(shape=())
        self.discounted_return = np.zeros(self.num_envs)  # per env, for the reward scale
        self.steps_seen = 0
        self.updates = 0
        self.last: dict[str, float] = {}

    # -- acting -------------------------------------------------------------------------
    def _normalized(self, obs) -> torch.Tensor:
        obs = torch.as_tensor(obs, dtype=torch.float32)
        if not self.config.normalize_observations:
            return obs
        mean, var = (torch.as_tensor(x, dtype=torch.float32) for x in (self.obs_rms.mean, self.obs_rms.var))
        return ((obs - mean) / torch.sqrt(var + 1e-8)).clamp(-10.0, 10.0)

    def _distribution(self, obs: torch.Tensor):
        """π_θ(·|s) for normalised observations: Categorical, or independent Normals per action dimension."""
        out = self.policy(obs)
        # validate_args=False: the argument checks cost more than the small networks here.
        if self.discrete:
            return Categorical(logits=out, validate_args=False)
        return Independent(Normal(out, self.log_std.exp().expand_as(out), validate_args=False), 1,
                           validate_args=False)

    @torch.no_grad()
    def act(self, obs) -> np.ndarray:
        """a ~ π_θ(·|s) for each row of ``obs`` [N, obs_dim], from the agent's seeded generator:
        [N] ints, or [N, act_dim] unbounded samples in normalised units (see :meth:`to_env`)."""
        out = self.policy(self._normalized(obs))
        if self.discrete:
            return torch.multinomial(out.softmax(-1), 1, generator=self.generator).squeeze(1).numpy()
        return torch.normal(out, self.log_std.exp().expand_as(out), generator=self.generator).numpy()

    def to_env(self, actions: np.ndarray) -> np.ndarray:
        """What the envs receive: for Box actions the samples clipped to [−1, 1] and scaled to the
        action box. The rollout keeps the samples, whose log-probabilities the loss needs."""
        if self.discrete:
            return actions
        return self.low + (np.clip(actions, -1.0, 1.0) + 1.0) * 0.5 * (self.high - self.low)

    @torch.no_grad()
    def greedy(self, obs):
        """The most likely action (evaluation), in env units."""
        out = self.policy(self._normalized(np.asarray(obs)[None]))[0]
        return int(out.argmax()) if self.discrete else self.to_env(out.numpy())

    # -- learning -----------------------------------------------------------------------
    def ready(self, rollout) -> bool:
        return len(rollout) >= self.config.n_steps

    def _scaled_rewards(self, rewards: np.ndarray, done: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Rewards divided by the running std of the discounted return γR + r (as gymnasium's
        NormalizeReward does per step; here over the rollout's rows, in order, once per update)."""
        if not self.config.normalize_rewards:
            return rewards
        scaled = np.empty_like(rewards)
        for t in range(len(rewards)):
            self.discounted_return = self.discounted_return * self.config.gamma + rewards[t]
            if valid[t].any():
                self.return_rms.update(self.discounted_return[valid[t]])
            scaled[t] = rewards[t] / np.sqrt(self.return_rms.var + 1e-8)
            self.discounted_return[done[t]] = 0.0
        return scaled

    def update(self, rollout) -> None:
        c = self.config
        b = _tensors(rollout, action_dtype=torch.int64 if self.discrete else torch.float32)
        valid = b["valid"]
        done = (b["terminated"] | b["truncated"]).numpy()
        rewards = self._scaled_rewards(b["rewards"].numpy(), done, valid.numpy())
        obs, next_obs = self._normalized(b["obs"]), self._normalized(b["next_obs"])
        with torch.no_grad():  # π_old and V_old: the networks that collected the rollout
            values = self.value(obs).squeeze(-1)
            next_values = self.value(next_obs).squeeze(-1)
            old_log_prob = self._distribution(obs).log_prob(b["actions"])
        advantages = torch.as_tensor(gae(rewards, values, next_values, b["terminated"], b["truncated"], c.gamma,
                                         c.gae_lambda), dtype=torch.float32)
        returns = advantages + values
        # The valid transitions, flat; next-step-autoreset slots are not transitions.
        obs, actions, old_log_prob = obs[valid], b["actions"][valid], old_log_prob[valid]
        values, advantages, returns = values[valid], advantages[valid], returns[valid]
        if c.anneal_lr:
            for group in self.optimizer.param_groups:
                group["lr"] = c.learning_rate * max(0.0, 1.0 - self.steps_seen / self.total_steps)
        logs = []
        for _ in range(c.n_epochs):
            for idx in torch.randperm(len(obs), generator=self.generator).split(c.batch_size):
                dist = self._distribution(obs[idx])
                log_prob = dist.log_prob(actions[idx])
                adv = normalize(advantages[idx]) if c.normalize_advantages else advantages[idx]
                policy_loss, clip_fraction = self.loss_fn(log_prob, old_log_prob[idx], adv, c.clip_range)
                v_loss = value_loss(self.value(obs[idx]).squeeze(-1), values[idx], returns[idx], c.clip_value)
                entropy = dist.entropy().mean()
                loss = policy_loss + c.value_coef * v_loss - c.entropy_coef * entropy
                grad_norm = _step(self.optimizer, loss, self.params, c.max_grad_norm)
                logs.append((policy_loss.item(), v_loss.item(), entropy.item(), approx_kl(log_prob, old_log_prob[idx]),
                             clip_fraction, grad_norm))
        self.last = dict(zip(self.METRIC_COLUMNS[:6], np.mean(logs, axis=0).tolist(), strict=True))
        self.last["learning_rate"] = self.optimizer.param_groups[0]["lr"]
        if c.normalize_observations:  # after the update: π_old and π_θ saw the same statistics
            self.obs_rms.update(b["obs"][valid].numpy().astype(np.float64))
        self.steps_seen += int(valid.sum())
        self.updates += 1

    # -- logging and checkpoints --------------------------------------------------------
    def metrics(self) -> dict:
        return {**{k: self.last.get(k, "") for k in self.METRIC_COLUMNS[:-1]}, "updates": self.updates}

    def state_dict(self) -> dict:
        return {"policy": self.policy.state_dict(), "value": self.value.state_dict(),
                "log_std": None if self.discrete else self.log_std.detach().clone(),
                "optimizer": self.optimizer.state_dict(), "generator": self.generator.get_state(),
                "obs_rms": vars(self.obs_rms).copy(), "return_rms": vars(self.return_rms).copy(),
                "discounted_return": self.discounted_return.copy(), "steps_seen": self.steps_seen,
                "updates": self.updates, "last": dict(self.last)}

    def load_state_dict(self, state: dict) -> None:
        self.policy.load_state_dict(state["policy"])
        self.value.load_state_dict(state["value"])
        if not self.discrete:
            with torch.no_grad():
                self.log_std.copy_(state["log_std"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        vars(self.obs_rms).update(state["obs_rms"])
        vars(self.return_rms).update(state["return_rms"])
        self.discounted_return = state["discounted_return"].copy()
        self.steps_seen, self.updates, self.last = state["steps_seen"], state["updates"], dict(state["last"])


# --- training ------------------------------------------------------------------------------


def train(env, steps: int, seed: int = 0, out=None, config: PPOConfig | None = None, resume: bool = False,
          progress: bool = True, video: bool = False, tensorboard: bool = False, loss_fn=None):
    """Train PPO and return the :class:`rlcourse.run.Run` (see :func:`rlcourse.train`).

    ``loss_fn`` plugs in a custom (e.g. a student's) clipped surrogate with the signature and
    return value of :func:`ppo_clip_loss`."""
    from rlcourse.run import train_agent

    return train_agent("ppo", env, steps, seed, out, config or PPOConfig(), resume, progress,
                       agent_kwargs={"loss_fn": loss_fn}, video=video, tensorboard=tensorboard)
