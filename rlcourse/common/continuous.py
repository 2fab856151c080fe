"""Pieces shared by the continuous-control agents (DDPG, TD3, SAC, BCQ): action bounds and
scaling, the common hyperparameters, and the replay/logging/checkpoint half of the agents.

Actors work in normalised units: every action dimension in [−1, 1] (a tanh output). The
env's ``Box`` may have any finite per-dimension bounds [low, high]; actions are mapped by
a_env = c + h·a with centre c = (high + low)/2 and half-range h = (high − low)/2, so noise
scales (exploration σ, target smoothing σ̃ and c) are fractions of each dimension's range.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from rlcourse.common.config import (
    Config,
    ConfigError,
    hp,
    layer_widths,
    non_negative,
    open_unit_interval,
    positive_int,
    unit_interval,
)
from rlcourse.common.evaluation import discounted_returns_to_go
from rlcourse.common.replay import DatasetBuffer, ReplayBuffer


class ActionScaler:
    """Maps normalised actions in [−1, 1]^A to a ``Box``'s bounds and back.

    Raises ``ValueError`` with the fix for anything but a 1-D ``Box`` with finite bounds."""

    def __init__(self, action_space: gym.Space, algo: str) -> None:
        if not isinstance(action_space, gym.spaces.Box):
            raise ValueError(
                f"{algo} needs a continuous (Box) action space, got {type(action_space).__name__}; "
                "for discrete actions use dqn, ddqn, reinforce or a2c"
            )
        if len(action_space.shape) != 1:
            raise ValueError(f"{algo} needs a flat Box action space (shape (A,)), got shape {action_space.shape}")
        low = np.asarray(action_space.low, dtype=np.float64)
        high = np.asarray(action_space.high, dtype=np.float64)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(
                f"{algo} needs finite action bounds, got low={low} high={high}; wrap the env in "
                "gymnasium.wrappers.ClipAction or RescaleAction with finite bounds"
            )
        if np.any(high <= low):
            raise ValueError(f"{algo}: every action dimension needs high > low, got low={low} high={high}")
        self.dim = int(low.size)
        self.low, self.high = low, high
        self.centre = (high + low) / 2
        self.half_range = (high - low) / 2
        self.dtype = action_space.dtype

    def to_env(self, normalised) -> np.ndarray:
        """[−1, 1] → the env's bounds (clipped, in the space's dtype)."""
        a = self.centre + self.half_range * np.clip(normalised, -1.0, 1.0)
        return np.clip(a, self.low, self.high).astype(self.dtype)

    def from_env(self, action) -> np.ndarray:
        """The env's bounds → [−1, 1] (float32, clipped)."""
        a = (np.asarray(action, dtype=np.float64) - self.centre) / self.half_range
        return np.clip(a, -1.0, 1.0).astype(np.float32)


def check_flat_box_observations(obs_space: gym.Space, algo: str) -> int:
    """The observation dimension of a flat ``Box`` space, else a ``ValueError``."""
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(
            f"{algo} needs a flat Box observation space, got {obs_space}; "
            "flatten it with gymnasium.wrappers.FlattenObservation"
        )
    return int(obs_space.shape[0])


# --- the parts of DDPG, TD3 and SAC that are the same --------------------------------------


@dataclass
class ActorCriticConfig(Config):
    """Hyperparameters every off-policy actor-critic here shares (TD3Config and SACConfig add their own)."""

    gamma: float = hp(0.99, "Discount factor γ.", unit_interval)
    tau: float = hp(0.005, "Polyak rate of the target networks.", open_unit_interval)
    buffer_size: int = hp(1_000_000, "Replay buffer capacity (transitions).", positive_int)
    batch_size: int = hp(256, "Minibatch size.", positive_int)
    learning_starts: int = hp(1_000, "Env steps of uniformly random actions before learning.", non_negative)
    train_freq: int = hp(1, "Env steps between training phases.", positive_int)
    gradient_steps: int = hp(1, "Critic updates per training phase.", positive_int)
    hidden: tuple = hp((256, 256), "Hidden layer widths of actor and critics.", layer_widths)
    eval_every: int = hp(5_000, "Env steps between evaluations of the deterministic policy.", positive_int)
    eval_episodes: int = hp(5, "Episodes per evaluation.", positive_int)
    checkpoint_every: int = hp(10_000, "Env steps between checkpoints.", positive_int)
    value_every: int = hp(0, "Env steps between value measurements (values.csv; 0 = off).", non_negative)
    value_states: int = hp(10, "Fixed states for the value measurements.", positive_int)
    value_rollouts: int = hp(1, "Monte-Carlo rollouts per state (1 for deterministic envs).", positive_int)
    log_every: int = hp(1_000, "Offline runs (a dataset): gradient updates per metrics row, each with one "
                        "monitoring episode of the current policy.", positive_int)
    torch_threads: int | None = hp(None, "Torch intra-op threads (None: $RLCOURSE_TORCH_THREADS, else 1). At "
                                   "256-256 with batch 256, 2 threads made an update 1.7x faster on a 2-core "
                                   "CPU (docs/benchmarks.md); small networks are fastest on 1. A run repeats "
                                   "exactly at the same count.", positive_int)

    def validate(self) -> None:
        if self.batch_size > self.buffer_size:
            raise ConfigError(f"batch_size ({self.batch_size}) must not exceed buffer_size ({self.buffer_size})")


class ActorCriticAgent:
    """Replay, the update schedule, episode logging and checkpoints of an off-policy
    actor-critic with an :class:`~rlcourse.common.networks.EnsembleMLP` critic ``self.critic``.

    Subclasses build their networks after :meth:`_setup` and define ``gradient_step`` (one
    update from a minibatch; an offline run calls it once per step), ``act``, ``_policy`` (the
    deterministic policy that :meth:`greedy` and :meth:`q_estimate` follow, unless overridden),
    ``_networks()`` (the modules and optimizers a checkpoint holds, by name) and ``_LOSSES``
    (per-update values averaged into the metrics row by :meth:`_episode_row`). ``updates``
    counts gradient steps.

    Offline (batch) training, :func:`rlcourse.datasets.run_offline`, uses the same agent:
    :meth:`load_dataset` makes a fixed dataset the replay buffer, :meth:`gradient_step`
    learns from it, and :meth:`monitor_act` / :meth:`monitor_reward` play the episodes that
    stand in for training episodes in metrics.csv."""

    NAME = ""
    _LOSSES: tuple[str, ...] = ()

    def _setup(self, obs_space: gym.Space, action_space: gym.Space, config: ActorCriticConfig,
               seed: int) -> tuple[int, int, list[int]]:
        """Spaces, replay buffer, generators; returns (obs_dim, act_dim, hidden widths)."""
        self.config = config
        self.scaler = ActionScaler(action_space, self.NAME)
        obs_dim = check_flat_box_observations(obs_space, self.NAME)
        act_dim = self.scaler.dim
        self.buffer = ReplayBuffer(config.buffer_size, (obs_dim,), (act_dim,), action_dtype=np.float32, seed=seed)
        self.rng = np.random.default_rng(seed + 1)  # exploration
        self.generator = torch.Generator().manual_seed(seed + 2)  # noise inside updates
        self.updates = 0
        self._episode: dict[str, list] = {key: [] for key in ("obs", "actions", "rewards", *self._LOSSES)}
        return obs_dim, act_dim, [int(h) for h in config.hidden]

    @staticmethod
    def _descend(loss: torch.Tensor, optimizer: torch.optim.Optimizer) -> None:
        """One step of ``optimizer`` on ``loss``. A loss that passes through another network
        (the actor's, through a critic) gives gradients to the optimizer's parameters only
        (``inputs=``): that network's gradients stay untouched and cost nothing."""
        params = [p for group in optimizer.param_groups for p in group["params"]]
        optimizer.zero_grad()
        loss.backward(inputs=params)
        optimizer.step()

    def _record(self, obs, normalised_action: np.ndarray) -> np.ndarray:
        """Remember (s_t, a_t) for the episode's q_mean; returns the action in env units."""
        self._episode["obs"].append(np.array(obs, dtype=np.float32))  # envs may reuse obs buffers
        self._episode["actions"].append(normalised_action.astype(np.float32))
        return self.scaler.to_env(normalised_action)

    def greedy(self, obs) -> np.ndarray:
        """The deterministic policy's action at ``obs``, in the env's units."""
        return self.scaler.to_env(self._policy(obs).numpy())

    @torch.no_grad()
    def q_estimate(self, obs_batch) -> np.ndarray:
        """Q₁(s, π(s)) for a batch of observations, π the deterministic policy (the value the actor believes in)."""
        obs = torch.as_tensor(np.asarray(obs_batch), dtype=torch.float32)
        return self.critic(torch.cat([obs, self._policy(obs)], 1), member=0).squeeze(1).numpy()

    def observe(self, obs, action, reward, next_obs, terminated, truncated) -> None:
        self.buffer.add(obs, self.scaler.from_env(action), reward, next_obs, terminated, truncated)
        self._episode["rewards"].append(float(reward))

    def update(self, step: int) -> None:
        c = self.config
        if step <= c.learning_starts or step % c.train_freq:
            return
        for _ in range(c.gradient_steps):
            self.gradient_step()

    def _batch(self) -> tuple[torch.Tensor, ...]:
        """A minibatch as tensors: (obs, actions, rewards, next_obs, terminated as 0/1)."""
        b = self.buffer.sample(self.config.batch_size)
        return (torch.from_numpy(b.obs), torch.from_numpy(b.actions), torch.from_numpy(b.rewards),
                torch.from_numpy(b.next_obs), torch.from_numpy(b.terminated.astype(np.float32)))

    def _log(self, **values: float) -> None:
        for key, value in values.items():
            self._episode[key].append(value)

    def _episode_row(self) -> dict:
        """Mean of each logged loss since the last episode, the mean critic estimate
        Q₁(s_t, a_t) over the episode's steps (by the current critic, in one batch) and the
        mean discounted return realised from those steps; then starts a new episode."""
        ep = self._episode
        realised = discounted_returns_to_go(ep["rewards"], self.config.gamma)
        q_mean = ""
        if ep["obs"]:
            with torch.no_grad():
                x = torch.cat([torch.as_tensor(np.asarray(ep["obs"])), torch.as_tensor(np.asarray(ep["actions"]))], 1)
                q_mean = float(self.critic(x, member=0).mean())
        row = {key: float(np.mean(ep[key])) if ep[key] else "" for key in self._LOSSES}
        row.update(q_mean=q_mean, return_mean=float(realised.mean()) if realised.size else "")
        self._episode = {key: [] for key in ep}
        return row

    def end_episode(self) -> dict:
        """Metrics columns: :meth:`_episode_row` and the number of updates so far."""
        return {**self._episode_row(), "updates": self.updates}

    # -- offline training (rlcourse.datasets.run_offline) ------------------------------------
    def load_dataset(self, dataset) -> None:
        """Learn from ``dataset`` (a :class:`rlcourse.datasets.Dataset`) only: it becomes the
        replay buffer, actions normalised to [−1, 1] as :meth:`observe` stores them, sampled
        with the buffer's own seeded generator."""
        self.buffer = DatasetBuffer(dataset, self.scaler, rng=self.buffer.rng)

    def monitor_act(self, obs) -> np.ndarray:
        """The policy's own action (:meth:`greedy`) at ``obs``, remembered for the metrics row
        the way :meth:`act` remembers an exploratory one."""
        action = self.greedy(obs)
        self._record(obs, self.scaler.from_env(action))
        return action

    def monitor_reward(self, reward) -> None:
        """The reward of the last :meth:`monitor_act` (nothing is stored for learning)."""
        self._episode["rewards"].append(float(reward))

    def state_dict(self) -> dict:
        return {**{name: net.state_dict() for name, net in self._networks().items()}, "updates": self.updates,
                "buffer": self.buffer.state_dict(), "rng": self.rng.bit_generator.state,
                "generator": self.generator.get_state(), "episode": copy.deepcopy(self._episode)}

    def load_state_dict(self, state: dict) -> None:
        for name, net in self._networks().items():
            net.load_state_dict(state[name])
        self.updates = state["updates"]
        # An offline run checkpoints only its sampling generator (the data is the dataset
        # file); an agent rebuilt from it to act (rlcourse.registry.load_agent) has no data to load.
        if not state["buffer"].get("offline") or getattr(self.buffer, "offline", False):
            self.buffer.load_state_dict(state["buffer"])
        self.rng.bit_generator.state = state["rng"]
        self.generator.set_state(state["generator"])
        self._episode = copy.deepcopy(state["episode"])
