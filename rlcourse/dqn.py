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
    non_negative,
    one_of,
    open_unit_interval,
    positive,
    positive_int,
    unit_interval,
)
from rlcourse.common.evaluation import discounted_returns_to_go
from rlcourse.common.networks import FlatParameters, MLPBackprop, NumpyMLP, mlp, soft_update
from rlcourse.common.replay import ReplayBuffer

# --- pure functions ----------------------------------------------------------------------


def dqn_target(reward, terminated, next_q_target, gamma: float) -> torch.Tensor:
    """y = r + γ(1 − terminated)·max_a′ Q′(s′, a′).

    Args:
        reward: [B] rewards.
        terminated: [B] bools or 0/1 floats; true where s′ is terminal.
        next_q_target: [B, A] target-network values Q(s′, ·; θ⁻).
        gamma: discount.
    Returns:
        [B] targets, detached from any graph.
    """
    reward, terminated, next_q_target = _as_float(reward), _as_float(terminated), _as_float(next_q_target)
    _check_batch(reward, terminated, next_q_target)
    with torch.no_grad():
        return reward + gamma * (1.0 - terminated) * next_q_target.max(dim=1).values


def double_dqn_target(reward, terminated, next_q_online, next_q_target, gamma: float) -> torch.Tensor:
    """y = r + γ(1 − terminated)·Q′(s′, argmax_a′ Q(s′, a′)): online selects, target evaluates.

    Args:
        next_q_online: [B, A] online-network values Q(s′, ·; θ).
        next_q_target: [B, A] target-network values Q(s′, ·; θ⁻).
    Returns:
        [B] targets, detached.
    """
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
        raise ValueError(
            "expected reward [B], terminated [B] and next-state values [B, A]; got "
            f"{tuple(reward.shape)}, {tuple(terminated.shape)}, {tuple(next_q.shape)}"
        )


# --- configuration -----------------------------------------------------------------------


@dataclass
class DQNConfig(Config):
    """DQN hyperparameters.

    Defaults were tuned here on CartPole-v1 (docs/benchmarks.md): one gradient step per env
    step, Polyak-averaged target (τ = 0.005), MSE loss, ε decaying over the first 10% of the
    run. :data:`FAST` takes a quarter of the updates, for a shorter wall clock.
    stable-baselines3's RL-Zoo settings are ``benchmarks.dqn.ZOO_CARTPOLE``.
    """

    double: bool = hp(False, "Double DQN targets (online net selects, target net evaluates).")
    learning_rate: float = hp(1e-3, "Adam step size.", positive)
    gamma: float = hp(0.99, "Discount factor γ.", unit_interval)
    buffer_size: int = hp(100_000, "Replay buffer capacity (transitions).", positive_int)
    batch_size: int = hp(128, "Minibatch size.", positive_int)
    learning_starts: int = hp(1_000, "Env steps of random actions before learning starts.", non_negative)
    train_freq: int = hp(1, "Env steps between training phases.", positive_int)
    gradient_steps: int = hp(1, "Gradient steps per training phase.", positive_int)
    target_update_interval: int = hp(1, "Env steps between target-network updates.", positive_int)
    tau: float = hp(0.005, "Target update rate: 1 copies the online net (hard update), < 1 is Polyak.",
                    open_unit_interval)
    exploration_initial_eps: float = hp(1.0, "ε at the start.", unit_interval)
    exploration_final_eps: float = hp(0.01, "ε after the decay.", unit_interval)
    exploration_fraction: float = hp(0.1, "Fraction of the run over which ε decays linearly.", unit_interval)
    loss: str = hp("mse", "TD loss: 'huber' or 'mse'.", one_of("huber", "mse"))
    max_grad_norm: float = hp(10.0, "Clip the gradient norm to this (0 disables clipping).", non_negative)
    hidden: tuple = hp((128, 128), "Hidden layer widths of the Q-network.")
    backward: str = hp("manual", "How the TD loss's gradient is computed: 'manual', the chain rule written out "
                       "(rlcourse.common.networks.MLPBackprop), or 'autograd' (torch). The same kernels, so the same "
                       "numbers (to the bit on this project's CPU); 'manual' makes a small network's update "
                       "about 1.3x cheaper on a CPU.",
                       one_of("autograd", "manual"))
    eval_every: int = hp(5_000, "Env steps between evaluations of the greedy policy.", positive_int)
    eval_episodes: int = hp(5, "Episodes per evaluation.", positive_int)
    checkpoint_every: int = hp(10_000, "Env steps between checkpoints.", positive_int)

    def validate(self) -> None:
        if self.batch_size > self.buffer_size:
            raise ConfigError(
                f"batch_size ({self.batch_size}) must not exceed buffer_size ({self.buffer_size})"
            )
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise ConfigError(f"hidden must be a non-empty list of positive widths, got {self.hidden!r}")


# Fewer updates for a shorter wall clock on a CPU, where a gradient step costs about fifteen
# env steps: one step every 4 env steps (the defaults take one per env step) on the defaults'
# network and batch, with a larger step size and the target moved every 4 steps by τ = 0.05
# (faster than the defaults' 0.005 per step). Chosen on held-out seeds 100-109 among variants
# of an earlier 64-64, batch-64 preset that solved only about two in three seeds; on CartPole
# it reaches 475 in fewer env steps than the defaults and in a fraction of their seconds
# (docs/benchmarks.md, "DQN with FAST" and "DQN: variants of FAST"). Use: DQNConfig(**FAST),
# or the same as --set.
FAST = {"hidden": (128, 128), "batch_size": 128, "train_freq": 4, "learning_rate": 2.5e-3,
        "target_update_interval": 4, "tau": 0.05}


# --- agent -------------------------------------------------------------------------------


class DQNAgent:
    """Online and target Q-networks, a replay buffer, ε-greedy exploration.

    ``target_fn`` replaces the target computation (same signature as :func:`dqn_target`, or
    :func:`double_dqn_target` when ``config.double``), e.g. with a student's function.
    """

    def __init__(self, obs_space: gym.Space, action_space: gym.Space, config: DQNConfig, total_steps: int,
                 seed: int, target_fn=None) -> None:
        if not isinstance(action_space, gym.spaces.Discrete):
            raise ValueError(
                f"DQN needs a Discrete action space, got {type(action_space).__name__}; "
                "for continuous actions use ddpg, td3 or sac"
            )
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"DQN here needs a flat Box observation space, got {obs_space}")
        self.config = config
        self.n_actions = int(action_space.n)
        obs_dim = int(obs_space.shape[0])
        self.q = mlp(obs_dim, self.n_actions, [int(h) for h in config.hidden])
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        # Each network's parameters in one flat tensor: zeroing, clipping, the Adam step and
        # the Polyak update are then one operation each (small networks are overhead-bound).
        self.flat = FlatParameters(self.q)
        self.flat_target = FlatParameters(self.q_target, requires_grad=False)
        self.actor = NumpyMLP(self.q)  # the online net in numpy, for acting (no torch overhead)
        self.optimizer = torch.optim.Adam([self.flat.data], lr=config.learning_rate, fused=True)
        self.backprop = self.target_forward = None
        if config.backward == "manual":
            self.backprop, self.target_forward = MLPBackprop(self.q), MLPBackprop(self.q_target)
        self.buffer = ReplayBuffer(config.buffer_size, (obs_dim,), seed=seed)
        self.rng = np.random.default_rng(seed + 1)
        self.target_fn = target_fn or (double_dqn_target if config.double else dqn_target)
        self.decay_steps = int(config.exploration_fraction * total_steps)
        self.epsilon = config.exploration_initial_eps
        self.updates = 0
        self._episode_obs: list[np.ndarray] = []
        self._episode_actions: list[int] = []
        self._episode_rewards: list[float] = []
        self._losses: list[float] = []

    def _q_values(self, obs) -> np.ndarray:
        return self.actor(np.asarray(obs, dtype=np.float32)[None])[0]

    def act(self, obs, step: int) -> int:
        c = self.config
        self.epsilon = linear_schedule(c.exploration_initial_eps, c.exploration_final_eps, self.decay_steps, step)
        if step < c.learning_starts or self.rng.random() < self.epsilon:
            action = int(self.rng.integers(self.n_actions))
        else:
            action = int(self._q_values(obs).argmax())
        self._episode_obs.append(np.array(obs, dtype=np.float32))  # envs may reuse obs buffers
        self._episode_actions.append(action)
        return action

    def greedy(self, obs) -> int:
        return int(self._q_values(obs).argmax())

    def observe(self, obs, action, reward, next_obs, terminated, truncated) -> None:
        self.buffer.add(obs, action, reward, next_obs, terminated, truncated)
        self._episode_rewards.append(float(reward))

    def update(self, step: int) -> None:
        c = self.config
        if step <= c.learning_starts:
            return
        if step % c.train_freq == 0:
            for _ in range(c.gradient_steps):
                self._gradient_step()
        if step % c.target_update_interval == 0:
            soft_update([self.flat_target.data], [self.flat.data], c.tau)

    def _gradient_step(self) -> None:
        c = self.config
        batch = self.buffer.sample(c.batch_size)
        obs = torch.from_numpy(batch.obs)
        next_obs = torch.from_numpy(batch.next_obs)
        rewards = torch.from_numpy(batch.rewards)
        terminated = torch.from_numpy(batch.terminated.astype(np.float32))
        actions = torch.from_numpy(batch.actions)
        if self.backprop is not None:
            loss = self._manual_loss_backward(obs, actions, rewards, terminated, next_obs)
        else:
            if c.double:
                # One forward pass of the online net over s and s′ (half the per-call overhead).
                q_both = self.q(torch.cat([obs, next_obs]))
                q_values, next_q_online = q_both[: len(obs)], q_both[len(obs):].detach()
            else:
                q_values, next_q_online = self.q(obs), None
            with torch.no_grad():
                next_q_target = self.q_target(next_obs)
            loss = td_loss(q_values, actions, self._targets(rewards, terminated, next_q_online, next_q_target), c.loss)
            self.flat.zero_grad()
            loss.backward()
        if c.max_grad_norm > 0:
            self.flat.clip_grad_norm_(c.max_grad_norm)
        self.optimizer.step()
        self.updates += 1
        self._losses.append(loss.item())

    @torch.no_grad()
    def _targets(self, rewards, terminated, next_q_online, next_q_target) -> torch.Tensor:
        c = self.config
        if c.double:
            return torch.as_tensor(self.target_fn(rewards, terminated, next_q_online, next_q_target, c.gamma))
        return torch.as_tensor(self.target_fn(rewards, terminated, next_q_target, c.gamma))

    @torch.no_grad()
    def _manual_loss_backward(self, obs, actions, rewards, terminated, next_obs) -> torch.Tensor:
        """The TD loss, with its gradient written into ``self.flat`` by :class:`MLPBackprop`
        (``backward="manual"``). ∂L/∂Q(s, a) for the taken action is 2(Q − y)/B for the MSE
        and clip(Q − y, −1, 1)/B for the Huber loss (δ = 1); 0 for the other actions."""
        outputs = self.backprop.forward(obs)
        q_values = outputs[-1]
        next_q_online = self.backprop.forward(next_obs)[-1] if self.config.double else None
        targets = self._targets(rewards, terminated, next_q_online, self.target_forward.forward(next_obs)[-1])
        taken = actions.view(-1, 1)
        q_taken = q_values.gather(1, taken).squeeze(1)
        error = q_taken - targets
        if self.config.loss == "mse":
            loss, grad_taken = F.mse_loss(q_taken, targets), error * (2.0 / len(error))
        else:
            loss, grad_taken = F.smooth_l1_loss(q_taken, targets), error.clamp(-1.0, 1.0) / len(error)
        self.backprop.backward(outputs, torch.zeros_like(q_values).scatter_(1, taken, grad_taken.view(-1, 1)))
        return loss

    def end_episode(self) -> dict:
        """Metrics columns: ε, mean loss since the last episode, the mean estimate
        Q(s_t, a_t) over the episode's steps (by the current network, in one batch), and the
        mean discounted return actually realised from those steps."""
        realised = discounted_returns_to_go(self._episode_rewards, self.config.gamma)
        q_mean = ""
        if self._episode_obs:
            with torch.no_grad():
                q = self.q(torch.as_tensor(np.asarray(self._episode_obs), dtype=torch.float32))
                taken = torch.as_tensor(self._episode_actions).view(-1, 1)
                q_mean = float(q.gather(1, taken).mean())
        row = {
            "epsilon": self.epsilon,
            "loss": float(np.mean(self._losses)) if self._losses else "",
            "q_mean": q_mean,
            "return_mean": float(realised.mean()) if realised.size else "",
            "updates": self.updates,
        }
        self._episode_obs, self._episode_actions, self._episode_rewards, self._losses = [], [], [], []
        return row

    METRIC_COLUMNS = ["epsilon", "loss", "q_mean", "return_mean", "updates"]

    def state_dict(self) -> dict:
        return {
            "q": self.q.state_dict(), "q_target": self.q_target.state_dict(),
            "optimizer": self.optimizer.state_dict(), "buffer": self.buffer.state_dict(),
            "rng": self.rng.bit_generator.state, "updates": self.updates, "epsilon": self.epsilon,
            "episode_obs": list(self._episode_obs), "episode_actions": list(self._episode_actions),
            "episode_rewards": list(self._episode_rewards),
            "losses": list(self._losses),
        }

    def load_state_dict(self, state: dict) -> None:
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.buffer.load_state_dict(state["buffer"])
        self.rng.bit_generator.state = state["rng"]
        self.updates, self.epsilon = state["updates"], state["epsilon"]
        self._episode_obs = list(state["episode_obs"])
        self._episode_actions = list(state["episode_actions"])
        self._episode_rewards = list(state["episode_rewards"])
        self._losses = list(state["losses"])


# --- training ------------------------------------------------------------------------------


def train(env, steps: int, seed: int = 0, out=None, config: DQNConfig | None = None, resume: bool = False,
          progress: bool = True, target_fn=None, double: bool | None = None, video: bool = False,
          tensorboard: bool = False):
    """Train DQN (or Double DQN with ``double=True``) and return the :class:`rlcourse.run.Run`.

    See :func:`rlcourse.train` for the arguments; ``target_fn`` plugs in a custom target.
    """
    from rlcourse.run import train_agent

    config = config or DQNConfig()
    if double is not None:
        config = config.with_overrides({"double": double})
    return train_agent(
        "ddqn" if config.double else "dqn", DQNAgent, env, steps, seed, out, config, resume, progress,
        agent_kwargs={"target_fn": target_fn}, video=video, tensorboard=tensorboard)
