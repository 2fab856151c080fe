"""DQN (Mnih et al. 2015) and Double DQN (van Hasselt, Guez & Silver 2016).

Reads top to bottom: the pure target and loss functions a lesson asks for, the config, the
agent, then ``train()``.

Targets, for a minibatch of transitions (s, a, r, s′) with termination flag d:

* DQN:        y = r + γ (1 − d) max_a′ Q(s′, a′; θ⁻)
* Double DQN: y = r + γ (1 − d) Q(s′, argmax_a′ Q(s′, a′; θ); θ⁻)

θ are the online weights and θ⁻ the target network's. Double DQN selects the next action
with the online network and evaluates it with the target network, which removes most of
the upward bias of the max over noisy estimates (van Hasselt et al. 2016, section 3).
Truncation is not termination: d is the ``terminated`` flag only.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from rlcourse.common.config import (
    Config,
    ConfigError,
    hp,
    layer_widths,
    non_negative,
    one_of,
    open_unit_interval,
    positive,
    positive_int,
    unit_interval,
)
from rlcourse.common.evaluation import discounted_returns_to_go
from rlcourse.common.networks import mlp, soft_update
from rlcourse.common.replay import ReplayBuffer

# --- pure functions ----------------------------------------------------------------------


def dqn_target(reward, terminated, next_q_target, gamma: float) -> torch.Tensor:
    """y = r + γ(1 − terminated)·max_a′ Q′(s′, a′): [B] targets, detached from any graph.

    ``reward`` and ``terminated`` are [B] (``terminated`` bools or 0/1 floats, true where s′ is
    terminal), ``next_q_target`` the [B, A] target-network values Q(s′, ·; θ⁻)."""
    reward, terminated, next_q_target = _as_float(reward), _as_float(terminated), _as_float(next_q_target)
    _check_batch(reward, terminated, next_q_target)
    with torch.no_grad():
        return reward + gamma * (1.0 - terminated) * next_q_target.max(dim=1).values


def double_dqn_target(reward, terminated, next_q_online, next_q_target, gamma: float) -> torch.Tensor:
    """y = r + γ(1 − terminated)·Q′(s′, argmax_a′ Q(s′, a′)): online selects, target evaluates.

    As :func:`dqn_target`, with the [B, A] online-network values ``next_q_online`` = Q(s′, ·; θ)
    besides the target network's ``next_q_target`` = Q(s′, ·; θ⁻); [B] targets, detached."""
    reward, terminated = _as_float(reward), _as_float(terminated)
    next_q_online, next_q_target = _as_float(next_q_online), _as_float(next_q_target)
    _check_batch(reward, terminated, next_q_target)
    if next_q_online.shape != next_q_target.shape:
        raise ValueError(
            f"next_q_online {tuple(next_q_online.shape)} and next_q_target {tuple(next_q_target.shape)} must match"
        )
    with torch.no_grad():
        best = next_q_online.argmax(dim=1, keepdim=True)
        return reward + gamma * (1.0 - terminated) * next_q_target.gather(1, best).squeeze(1)


def td_loss(q_values, actions, targets, loss: str = "huber") -> torch.Tensor:
    """Mean TD loss between Q(s, a) (picked from ``q_values`` [B, A] by ``actions`` [B]) and
    ``targets`` [B]: Huber (smooth L1, δ = 1, as in Mnih et al. 2015) or ``"mse"``."""
    q_taken = q_values.gather(1, torch.as_tensor(actions, dtype=torch.int64).view(-1, 1)).squeeze(1)
    if loss == "huber":
        return F.smooth_l1_loss(q_taken, targets)
    if loss == "mse":
        return F.mse_loss(q_taken, targets)
    raise ValueError(f"loss must be 'huber' or 'mse', got {loss!r}")


def linear_schedule(start: float, end: float, duration: int, step: int) -> float:
    """Linear interpolation from ``start`` to ``end`` over ``duration`` steps, then ``end``."""
    if duration <= 0:
        return end
    return start + (end - start) * min(1.0, step / duration)


def _as_float(x) -> torch.Tensor:
    return torch.as_tensor(x, dtype=torch.float32)


def _check_batch(reward: torch.Tensor, terminated: torch.Tensor, next_q: torch.Tensor) -> None:
    if next_q.ndim != 2 or reward.shape != (next_q.shape[0],) or terminated.shape != reward.shape:
        raise ValueError("expected reward [B], terminated [B] and next-state values [B, A]; got "
                         f"{tuple(reward.shape)}, {tuple(terminated.shape)}, {tuple(next_q.shape)}")


# --- configuration -----------------------------------------------------------------------


@dataclass
class DQNConfig(Config):
    """DQN hyperparameters, with defaults chosen here on CartPole-v1 (docs/benchmarks.md, "DQN and
    Double DQN defaults on CartPole-v1" and "DQN: variants of FAST on held-out seeds"): one gradient
    step every 4 env steps (a gradient step costs about fifteen env steps on a CPU), Adam 2.5e-3, a
    Polyak-averaged target moved every 4 steps by τ = 0.05, MSE loss, ε decaying over the first 10%
    of the run. stable-baselines3's RL-Zoo settings are ``benchmarks.dqn.ZOO_CARTPOLE``."""

    double: bool = hp(False, "Double DQN targets (online net selects, target net evaluates).")
    learning_rate: float = hp(2.5e-3, "Adam step size.", positive)
    gamma: float = hp(0.99, "Discount factor γ.", unit_interval)
    buffer_size: int = hp(100_000, "Replay buffer capacity (transitions).", positive_int)
    batch_size: int = hp(128, "Minibatch size.", positive_int)
    learning_starts: int = hp(1_000, "Env steps of random actions before learning starts.", non_negative)
    train_freq: int = hp(4, "Env steps between training phases.", positive_int)
    gradient_steps: int = hp(1, "Gradient steps per training phase.", positive_int)
    target_update_interval: int = hp(4, "Env steps between target-network updates.", positive_int)
    tau: float = hp(0.05, "Target update rate: 1 copies the online net (hard update), < 1 is Polyak.",
                    open_unit_interval)
    exploration_initial_eps: float = hp(1.0, "ε at the start.", unit_interval)
    exploration_final_eps: float = hp(0.01, "ε after the decay.", unit_interval)
    exploration_fraction: float = hp(0.1, "Fraction of the run over which ε decays linearly.", unit_interval)
    loss: str = hp("mse", "TD loss: 'huber' or 'mse'.", one_of("huber", "mse"))
    max_grad_norm: float = hp(10.0, "Clip the gradient norm to this (0 disables clipping).", non_negative)
    hidden: tuple = hp((128, 128), "Hidden layer widths of the Q-network.", layer_widths)
    eval_every: int = hp(5_000, "Env steps between evaluations of the greedy policy.", positive_int)
    eval_episodes: int = hp(5, "Episodes per evaluation.", positive_int)
    checkpoint_every: int = hp(10_000, "Env steps between checkpoints.", positive_int)

    def validate(self) -> None:
        if self.batch_size > self.buffer_size:
            raise ConfigError(f"batch_size ({self.batch_size}) must not exceed buffer_size ({self.buffer_size})")


# --- agent -------------------------------------------------------------------------------


class DQNAgent:
    """Online and target Q-networks, a replay buffer, ε-greedy exploration.

    ``target_fn`` replaces the target computation (same signature as :func:`dqn_target`, or
    :func:`double_dqn_target` when ``config.double``), e.g. with a student's function."""

    METRIC_COLUMNS = ["epsilon", "loss", "q_mean", "return_mean", "updates"]

    def __init__(self, obs_space: gym.Space, action_space: gym.Space, config: DQNConfig, total_steps: int,
                 seed: int, target_fn=None) -> None:
        if not isinstance(action_space, gym.spaces.Discrete):
            raise ValueError(f"DQN needs a Discrete action space, got {type(action_space).__name__}; "
                             "for continuous actions use ddpg, td3 or sac")
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"DQN here needs a flat Box observation space, got {obs_space}")
        self.config = config
        self.n_actions = int(action_space.n)
        obs_dim = int(obs_space.shape[0])
        self.q = mlp(obs_dim, self.n_actions, [int(h) for h in config.hidden])
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        # fused=True: one kernel steps every parameter (Adam's arithmetic, fewer calls on a CPU)
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=config.learning_rate, fused=True)
        self.buffer = ReplayBuffer(config.buffer_size, (obs_dim,), seed=seed)
        self.rng = np.random.default_rng(seed + 1)
        self.target_fn = target_fn or (double_dqn_target if config.double else dqn_target)
        self.decay_steps = int(config.exploration_fraction * total_steps)
        self.epsilon = config.exploration_initial_eps
        self.updates = 0
        # The episode's s_t, a_t and r_t and the losses since the last episode, by checkpoint key
        self._episode: dict[str, list] = {"episode_obs": [], "episode_actions": [], "episode_rewards": [], "losses": []}

    @torch.no_grad()
    def _q_values(self, obs) -> torch.Tensor:
        return self.q(torch.as_tensor(obs, dtype=torch.float32))

    def act(self, obs, step: int) -> int:
        c = self.config
        self.epsilon = linear_schedule(c.exploration_initial_eps, c.exploration_final_eps, self.decay_steps, step)
        if step < c.learning_starts or self.rng.random() < self.epsilon:
            action = int(self.rng.integers(self.n_actions))
        else:
            action = int(self._q_values(obs).argmax())
        self._episode["episode_obs"].append(np.array(obs, dtype=np.float32))  # envs may reuse obs buffers
        self._episode["episode_actions"].append(action)
        return action

    def greedy(self, obs) -> int:
        return int(self._q_values(obs).argmax())

    def observe(self, obs, action, reward, next_obs, terminated, truncated) -> None:
        self.buffer.add(obs, action, reward, next_obs, terminated, truncated)
        self._episode["episode_rewards"].append(float(reward))

    def update(self, step: int) -> None:
        c = self.config
        if step <= c.learning_starts:
            return
        if step % c.train_freq == 0:
            for _ in range(c.gradient_steps):
                self.gradient_step()
        if step % c.target_update_interval == 0:
            soft_update(self.q_target, self.q, c.tau)

    def gradient_step(self) -> None:
        """One Adam step on the TD loss of a minibatch (:func:`td_loss` against
        :func:`dqn_target` or :func:`double_dqn_target`, or ``target_fn``)."""
        c = self.config
        batch = self.buffer.sample(c.batch_size)
        obs, next_obs = torch.from_numpy(batch.obs), torch.from_numpy(batch.next_obs)
        rewards, actions = torch.from_numpy(batch.rewards), torch.from_numpy(batch.actions)
        terminated = torch.from_numpy(batch.terminated.astype(np.float32))
        with torch.no_grad():
            next_q_target = self.q_target(next_obs)
            if c.double:
                targets = self.target_fn(rewards, terminated, self.q(next_obs), next_q_target, c.gamma)
            else:
                targets = self.target_fn(rewards, terminated, next_q_target, c.gamma)
        loss = td_loss(self.q(obs), actions, torch.as_tensor(targets), c.loss)
        self.optimizer.zero_grad()
        loss.backward()
        if c.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.q.parameters(), c.max_grad_norm)
        self.optimizer.step()
        self.updates += 1
        self._episode["losses"].append(loss.item())

    def end_episode(self) -> dict:
        """Metrics columns: ε, mean loss since the last episode, the mean estimate
        Q(s_t, a_t) over the episode's steps (by the current network, in one batch), and the
        mean discounted return actually realised from those steps."""
        ep = self._episode
        realised = discounted_returns_to_go(ep["episode_rewards"], self.config.gamma)
        q_mean = ""
        if ep["episode_obs"]:
            with torch.no_grad():
                q = self.q(torch.as_tensor(np.asarray(ep["episode_obs"]), dtype=torch.float32))
                q_mean = float(q.gather(1, torch.as_tensor(ep["episode_actions"]).view(-1, 1)).mean())
        row = {"epsilon": self.epsilon, "loss": float(np.mean(ep["losses"])) if ep["losses"] else "", "q_mean": q_mean,
               "return_mean": float(realised.mean()) if realised.size else "", "updates": self.updates}
        self._episode = {key: [] for key in ep}
        return row

    def state_dict(self) -> dict:
        return {"q": self.q.state_dict(), "q_target": self.q_target.state_dict(),
                "optimizer": self.optimizer.state_dict(), "buffer": self.buffer.state_dict(),
                "rng": self.rng.bit_generator.state, "updates": self.updates, "epsilon": self.epsilon,
                **{key: list(values) for key, values in self._episode.items()}}

    def load_state_dict(self, state: dict) -> None:
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.buffer.load_state_dict(state["buffer"])
        self.rng.bit_generator.state = state["rng"]
        self.updates, self.epsilon = state["updates"], state["epsilon"]
        self._episode = {key: list(state[key]) for key in self._episode}


# --- training ------------------------------------------------------------------------------


def train(env, steps: int, seed: int = 0, out=None, config: DQNConfig | None = None, resume: bool = False,
          progress: bool = True, target_fn=None, double: bool | None = None, video: bool = False,
          tensorboard: bool = False):
    """Train DQN (or Double DQN with ``double=True``) and return the :class:`rlcourse.run.Run`
    (see :func:`rlcourse.train`); ``target_fn`` plugs in a custom target."""
    from rlcourse.run import train_agent

    config = config or DQNConfig()
    if double is not None:
        config = config.with_overrides({"double": double})
    return train_agent("ddqn" if config.double else "dqn", env, steps, seed, out, config, resume, progress,
                       agent_kwargs={"target_fn": target_fn}, video=video, tensorboard=tensorboard)
