"""Policy gradient: REINFORCE (Williams 1992) and synchronous advantage actor-critic, A2C
(Mnih et al. 2016), for discrete actions.

Reads top to bottom: the pure return, advantage and loss functions a lesson asks for, the
configs, the agents, then ``train()``. The rollout loop is :mod:`rlcourse.common.onpolicy`.

The policy gradient theorem (Sutton et al. 2000; Williams 1992) gives

    ∇_θ J(θ) = E_π[ Σ_t ∇_θ log π_θ(a_t | s_t) · Ψ_t ],

with Ψ_t any of: the return-to-go G_t (REINFORCE), G_t − b(s_t) with a state-value baseline
(same expectation, lower variance), or an advantage estimate Â_t (actor-critic; here GAE,
Schulman et al. 2016). The loss minimised is its negative sample mean,
L_π = −mean_t log π_θ(a_t|s_t)·Ψ_t, with Ψ_t held constant (no gradient through it).

Pitfalls this module handles, and its tests check:

* Terminated vs truncated: a terminal state has value 0; a time-limit cut does not make the
  state terminal, so the return is bootstrapped from V(real final observation).
* Gymnasium ≥ 1.0 vector envs autoreset on the *next* step: that step is not a transition
  and is masked out of every loss (see :mod:`rlcourse.common.onpolicy`).
* Like nearly every implementation (Spinning Up, stable-baselines3), the γ^t factor of the
  exact discounted-objective gradient is dropped (Nota & Thomas 2020 discuss the bias).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical

from rlcourse.common.config import Config, hp, layer_widths, non_negative, one_of, positive, positive_int, unit_interval
from rlcourse.common.networks import mlp

# --- pure functions ----------------------------------------------------------------------


def _numpy(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _as_arrays(**arrays) -> list[np.ndarray]:
    """The inputs as float64 numpy arrays, checked to share one shape: [T] or time-major [T, N]."""
    out = {}
    for name, x in arrays.items():
        out[name] = _numpy(x)
        if out[name].ndim not in (1, 2):
            raise ValueError(f"{name} must be 1-D [T] or time-major [T, N], got shape {out[name].shape}")
    if len({a.shape for a in out.values()}) != 1:
        raise ValueError("expected equal shapes [T] or [T, N]; got "
                         + ", ".join(f"{name} {a.shape}" for name, a in out.items()))
    return list(out.values())


def _like(result: np.ndarray, reference):
    """``result`` as the caller's kind: for torch input a tensor (its float dtype), else numpy."""
    if isinstance(reference, torch.Tensor):
        dtype = reference.dtype if reference.is_floating_point() else torch.float32
        return torch.as_tensor(result, dtype=dtype, device=reference.device)
    return result


def _check_rate(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value}")


def discounted_returns(rewards, terminated, truncated, gamma: float, next_values=0.0):
    """Returns-to-go that reset at terminations and bootstrap at time-limit cuts:

        G_t = r_t + γ(1 − term_t)·[trunc_t·V(s_{t+1}) + (1 − trunc_t)·G_{t+1}],

    computed backwards, with V(s_{t+1}) = ``next_values[t]`` and the sequence's last step
    counted as a cut (there is no G_T to carry). So G_t = Σ_{k≥0} γ^k r_{t+k} summed to the end
    of t's episode (Sutton & Barto 2018, section 13.3: the Ψ_t of REINFORCE, Williams 1992):

    * a terminated step ends the sum: G_t = r_t, whatever the flags and values say (a
      terminal state has value 0, so terminated wins over truncated);
    * a truncated step (a time limit, or the end of the sequence) ends it too, but the state
      after it is not terminal, so the missing tail is estimated by γ·V(s_{t+1}) of the real
      next observation (Pardo et al. 2018, "Time Limits in Reinforcement Learning"); with
      ``next_values`` = 0 the return just stops there, as plain Monte-Carlo;
    * the next row after either belongs to another episode, so nothing leaks across.

    With consistent values (next_values[t] = values[t+1] inside an episode), :func:`gae` with
    λ = 1 gives the same returns as its advantages plus the values.

    ``rewards``, ``terminated`` and ``truncated`` (flags as bools or 0/1) are [T] or time-major
    [T, N] (numpy, torch or list); ``next_values`` is a scalar or has their shape (only its
    entries at truncated steps and at the last step are read); γ = ``gamma`` is in [0, 1]. The
    result has their shape: a torch tensor (no grad) for torch input, else float64 numpy.
    """
    r, term, trunc = _as_arrays(rewards=rewards, terminated=terminated, truncated=truncated)
    _check_rate("gamma", gamma)
    v_next = _numpy(next_values)
    if v_next.ndim == 0:
        v_next = np.broadcast_to(v_next, r.shape)
    elif v_next.shape != r.shape:
        raise ValueError(f"next_values must be a scalar or have the shape of rewards {r.shape}, got {v_next.shape}")
    cut = trunc != 0
    if len(cut):
        cut[-1] = True  # nothing after the last step to carry: bootstrap there unless it terminated
    out = np.empty_like(r)
    running = np.zeros(r.shape[1:])
    for t in range(r.shape[0] - 1, -1, -1):
        tail = np.where(cut[t], v_next[t], running)
        running = r[t] + gamma * (1.0 - term[t]) * tail
        out[t] = running
    return _like(out, rewards)


def gae(rewards, values, next_values, terminated, truncated, gamma: float, lam: float):
    """Generalised advantage estimates (Schulman et al. 2016, eq. 16):

        δ_t = r_t + γ(1 − term_t)·V(s_{t+1}) − V(s_t)
        Â_t = δ_t + γλ(1 − term_t)(1 − trunc_t)·Â_{t+1},    Â_T = 0,

    i.e. Â_t = Σ_l (γλ)^l δ_{t+l}, summed within the episode. ``next_values[t]`` is V of the
    real state that followed step t: for a truncated step, the real final observation, so a
    time-limit cut bootstraps; for a terminated step it is ignored (a terminal state has value
    0). Both terminations and truncations end the λ-sum (the next row is another episode).
    λ = 0 gives the one-step TD error δ_t; λ = 1 gives G_t − V(s_t), the bootstrapped
    Monte-Carlo advantage. The value targets are ``advantages + values`` (the λ-returns).

    The five sequences are [T] or time-major [T, N] (numpy, torch or list; the flags bools or
    0/1), γ = ``gamma`` and λ = ``lam`` are in [0, 1]. The advantages have the sequences' shape:
    a torch tensor (no grad) for torch input, else float64 numpy.
    """
    r, v, v_next, term, trunc = _as_arrays(rewards=rewards, values=values, next_values=next_values,
                                           terminated=terminated, truncated=truncated)
    _check_rate("gamma", gamma)
    _check_rate("lam", lam)
    delta = r + gamma * (1.0 - term) * v_next - v
    carry = gamma * lam * (1.0 - term) * (1.0 - trunc)
    out = np.empty_like(r)
    running = np.zeros(r.shape[1:])
    for t in range(r.shape[0] - 1, -1, -1):
        running = delta[t] + carry[t] * running
        out[t] = running
    return _like(out, rewards)


def normalize(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """(x − mean) / (std + eps); a single element is only centred (to 0)."""
    if x.numel() < 2:
        return x - x.mean()
    return (x - x.mean()) / (x.std() + eps)


def reinforce_loss(log_probs: torch.Tensor, returns, baseline=None, normalize_weights: bool = False) -> torch.Tensor:
    """−mean_t log π(a_t|s_t)·(G_t − b(s_t)): the REINFORCE surrogate (Williams 1992).

    ``log_probs`` [B] (with grad), ``returns`` [B] G_t, an optional ``baseline`` [B] b(s_t),
    detached here so that the baseline is fitted by its own loss; ``normalize_weights``
    standardises G_t − b(s_t) over the batch (a common variance reduction). The gradient of
    the scalar loss is the negative policy-gradient estimate.
    """
    weights = torch.as_tensor(returns, dtype=log_probs.dtype).detach()
    if baseline is not None:
        weights = weights - torch.as_tensor(baseline, dtype=log_probs.dtype).detach()
    if weights.shape != log_probs.shape:
        raise ValueError(f"log_probs {tuple(log_probs.shape)} and returns {tuple(weights.shape)} must match")
    if normalize_weights:
        weights = normalize(weights)
    return -(log_probs * weights).mean()


def a2c_loss(log_probs: torch.Tensor, entropy: torch.Tensor, values: torch.Tensor, advantages, returns,
             value_coef: float, entropy_coef: float) -> tuple[torch.Tensor, dict[str, float]]:
    """L = −mean(log π(a|s)·Â) + c_v·mean((V(s) − R)²) − c_H·mean(H[π(·|s)])  (Mnih et al. 2016).

    ``log_probs``, ``entropy`` and ``values`` are [B] with grad (the valid transitions only);
    ``advantages`` Â_t (normalised beforehand if wanted) and the value targets ``returns``
    R_t = Â_t + V_old(s_t) are [B], detached here; c_v = ``value_coef``, c_H = ``entropy_coef``.
    Returns ``(loss, {"policy_loss", "value_loss", "entropy"})``, the parts as floats.
    """
    advantages = torch.as_tensor(advantages, dtype=log_probs.dtype).detach()
    returns = torch.as_tensor(returns, dtype=values.dtype).detach()
    if not (log_probs.shape == entropy.shape == values.shape == advantages.shape == returns.shape):
        raise ValueError("a2c_loss expects equal [B] shapes; got " + ", ".join(
            str(tuple(x.shape)) for x in (log_probs, entropy, values, advantages, returns)))
    policy_loss = -(log_probs * advantages).mean()
    value_loss = (values - returns).pow(2).mean()
    mean_entropy = entropy.mean()
    loss = policy_loss + value_coef * value_loss - entropy_coef * mean_entropy
    return loss, {"policy_loss": policy_loss.item(), "value_loss": value_loss.item(), "entropy": mean_entropy.item()}


# --- configuration -----------------------------------------------------------------------


@dataclass
class REINFORCEConfig(Config):
    """REINFORCE hyperparameters (one environment, updates after whole episodes). The
    defaults first reach a 20-episode mean of 475 on CartPole-v1 after about 50k env steps
    (see docs/benchmarks.md); like most REINFORCE agents it can dip again afterwards."""

    learning_rate: float = hp(5e-3, "Adam step size of the policy.", positive)
    gamma: float = hp(0.99, "Discount factor γ.", unit_interval)
    baseline: bool = hp(True, "Subtract a learned state-value baseline V(s_t) from the returns.")
    value_learning_rate: float = hp(3e-3, "Adam step size of the baseline network.", positive)
    episodes_per_update: int = hp(8, "Finished episodes per policy update (the batch of one gradient step).",
                                  positive_int)
    normalize_advantages: bool = hp(True, "Standardise G_t − b(s_t) over each update's batch.")
    bootstrap_truncated: bool = hp(
        True, "For an episode cut by a time limit, complete the returns with γ·V(final obs) (needs baseline).")
    entropy_coef: float = hp(0.0, "Weight of the entropy bonus.", non_negative)
    max_grad_norm: float = hp(0.0, "Clip each network's gradient norm to this (0 disables clipping).", non_negative)
    hidden: tuple = hp((64, 64), "Hidden layer widths of the policy and baseline networks (tanh).", layer_widths)
    eval_every: int = hp(10_000, "Env steps between evaluations of the greedy policy.", positive_int)
    eval_episodes: int = hp(5, "Episodes per evaluation.", positive_int)
    checkpoint_every: int = hp(10_000, "Env steps between checkpoints.", positive_int)


@dataclass
class A2CConfig(Config):
    """A2C hyperparameters: N synchronous envs, n-step rollouts, GAE, one update per rollout.
    The defaults are stable-baselines3's (its zoo's CartPole-v1 settings, ent_coef = 0); they
    reach a 20-episode mean of 475 on CartPole-v1 after about 120k env steps."""

    num_envs: int = hp(8, "Environments stepped in lock-step (gymnasium SyncVectorEnv).", positive_int)
    n_steps: int = hp(5, "Vector steps per rollout (an update sees n_steps × num_envs slots).", positive_int)
    learning_rate: float = hp(7e-4, "Step size of the optimizer.", positive)
    optimizer: str = hp("rmsprop", "'rmsprop' (α=0.99, ε=1e-5, as Mnih et al. 2016) or 'adam'.",
                        one_of("rmsprop", "adam"))
    gamma: float = hp(0.99, "Discount factor γ.", unit_interval)
    gae_lambda: float = hp(1.0, "GAE λ: 0 is one-step TD, 1 is the n-step return.", unit_interval)
    value_coef: float = hp(0.5, "Weight c_v of the value loss.", non_negative)
    entropy_coef: float = hp(0.0, "Weight c_H of the entropy bonus.", non_negative)
    max_grad_norm: float = hp(0.5, "Clip the gradient norm to this (0 disables clipping).", non_negative)
    normalize_advantages: bool = hp(False, "Standardise the advantages over each rollout.")
    hidden: tuple = hp((64, 64), "Hidden layer widths of the separate policy and value networks (tanh).",
                       layer_widths)
    eval_every: int = hp(10_000, "Env steps between evaluations of the greedy policy.", positive_int)
    eval_episodes: int = hp(5, "Episodes per evaluation.", positive_int)
    checkpoint_every: int = hp(10_000, "Env steps between checkpoints.", positive_int)


# --- agents ------------------------------------------------------------------------------


class _CategoricalAgent:
    """What REINFORCE, A2C and IMPALA's learner share: space checks, a categorical policy
    network and (``value=True``) a state-value network V(s), sampling from a seeded generator,
    the greedy action, the columns of a metrics row, and checkpoints."""

    NAME = "policy gradient"
    METRIC_COLUMNS = ["policy_loss", "value_loss", "entropy", "grad_norm", "updates"]

    def __init__(self, obs_space: gym.Space, action_space: gym.Space, config, seed: int, value: bool) -> None:
        if not isinstance(action_space, gym.spaces.Discrete):
            raise ValueError(f"{self.NAME} here needs a Discrete action space (a categorical policy), got "
                             f"{type(action_space).__name__}; for continuous actions use ddpg, td3 or sac")
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"{self.NAME} here needs a flat Box observation space, got {obs_space}")
        self.config = config
        self.obs_dim = int(obs_space.shape[0])
        self.n_actions = int(action_space.n)
        self.hidden = [int(h) for h in config.hidden]
        self.policy = mlp(self.obs_dim, self.n_actions, self.hidden, activation=nn.Tanh)
        self.value = mlp(self.obs_dim, 1, self.hidden, activation=nn.Tanh) if value else None
        self.rng = np.random.default_rng(int(seed) + 1)
        self.updates = 0
        self.last: dict[str, float | str] = {}

    def act(self, obs) -> np.ndarray:
        """Sample a ~ π(·|s) for each row of ``obs`` [N, obs_dim] → [N] ints, by inverse CDF
        from the agent's own seeded (numpy, checkpointed) generator."""
        logits = self._logits(obs).astype(np.float64)
        cdf = np.exp(logits - logits.max(axis=1, keepdims=True)).cumsum(axis=1)
        u = self.rng.random(len(cdf)) * cdf[:, -1]
        return np.minimum((cdf < u[:, None]).sum(axis=1), self.n_actions - 1)

    def greedy(self, obs) -> int:
        return int(self._logits(np.asarray(obs)[None]).argmax())

    def to_env(self, actions: np.ndarray) -> np.ndarray:
        return actions  # a categorical sample is already an env action

    @torch.no_grad()
    def _logits(self, obs) -> np.ndarray:
        return self.policy(torch.as_tensor(obs, dtype=torch.float32)).numpy()

    def _distribution(self, obs: torch.Tensor) -> Categorical:
        return Categorical(logits=self.policy(obs))

    def _optimizer(self, rmsprop_eps: float, adam_eps: float = 1e-8) -> torch.optim.Optimizer:
        """One optimizer of ``params``, as ``config.optimizer`` says: RMSprop (α = 0.99, no momentum) or Adam."""
        if self.config.optimizer == "rmsprop":
            return torch.optim.RMSprop(self.params, lr=self.config.learning_rate, alpha=0.99, eps=rmsprop_eps)
        return torch.optim.Adam(self.params, lr=self.config.learning_rate, eps=adam_eps)

    def metrics(self) -> dict:
        return {**{k: self.last.get(k, "") for k in ("policy_loss", "value_loss", "entropy", "grad_norm")},
                "updates": self.updates}

    def _parts(self) -> dict:
        """The networks and optimisers the agent has, by name (REINFORCE without a baseline has no value net)."""
        return {name: getattr(self, name) for name in ("policy", "value", "optimizer", "value_optimizer")
                if getattr(self, name, None) is not None}

    def state_dict(self) -> dict:
        return {**{name: part.state_dict() for name, part in self._parts().items()},
                "rng": self.rng.bit_generator.state, "updates": self.updates, "last": dict(self.last)}

    def load_state_dict(self, state: dict) -> None:
        for name, part in self._parts().items():
            part.load_state_dict(state[name])
        self.rng.bit_generator.state = state["rng"]
        self.updates, self.last = state["updates"], dict(state["last"])


def _step(optimizer: torch.optim.Optimizer, loss: torch.Tensor, params, max_grad_norm: float) -> float:
    """One gradient step; returns the gradient norm before clipping."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    norm = torch.nn.utils.clip_grad_norm_(params, max_grad_norm if max_grad_norm > 0 else float("inf"))
    optimizer.step()
    return float(norm)


def _tensors(rollout, action_dtype=torch.int64) -> dict[str, torch.Tensor]:
    """The rollout's arrays as tensors: observations and rewards float32, actions ``action_dtype``, flags bool."""
    dtypes = {"obs": torch.float32, "next_obs": torch.float32, "actions": action_dtype, "rewards": torch.float32}
    return {name: torch.as_tensor(a, dtype=dtypes.get(name)) for name, a in rollout.arrays().items()}


class REINFORCEAgent(_CategoricalAgent):
    """REINFORCE with returns-to-go (Williams 1992; Sutton & Barto 2018, section 13.4 for the
    baseline). After every ``episodes_per_update`` finished episodes:

        G_t = Σ_k γ^k r_{t+k}  (+ γ^{T−t} V(s_T) if cut by a time limit)
        θ ← θ + α ∇_θ mean_t log π_θ(a_t|s_t)(G_t − V_w(s_t))
        w ← w − α_w ∇_w mean_t (V_w(s_t) − G_t)²
    """

    NAME = "REINFORCE"
    num_envs = 1

    def __init__(self, obs_space, action_space, config: REINFORCEConfig, total_steps: int, seed: int,
                 returns_fn=None, loss_fn=None) -> None:
        super().__init__(obs_space, action_space, config, seed, value=config.baseline)
        self.returns_fn = returns_fn or discounted_returns  # a student's functions plug in here
        self.loss_fn = loss_fn or reinforce_loss
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=config.learning_rate)
        self.value_optimizer = (torch.optim.Adam(self.value.parameters(), lr=config.value_learning_rate)
                                if self.value is not None else None)

    def ready(self, rollout) -> bool:
        return rollout.episodes_finished >= self.config.episodes_per_update

    def update(self, rollout) -> None:
        c = self.config
        b = _tensors(rollout)
        valid = b["valid"][:, 0]
        obs, next_obs, actions = b["obs"][valid, 0], b["next_obs"][valid, 0], b["actions"][valid, 0]
        rewards, terminated, truncated = b["rewards"][valid, 0], b["terminated"][valid, 0], b["truncated"][valid, 0]
        if len(rewards) == 0 or not (terminated[-1] or truncated[-1]):
            raise ValueError("REINFORCE updates on whole episodes: the rollout must end with an episode's end")
        # V(s_{t+1}) where a time limit cut an episode, so that its returns bootstrap there; 0 elsewhere
        # (the rollout ends with an episode's end, so only truncated steps read it), and 0 everywhere
        # without a baseline or bootstrap_truncated: plain Monte-Carlo, a cut just ends the sum.
        next_values = torch.zeros_like(rewards)
        if self.value is not None and c.bootstrap_truncated and truncated.any():
            with torch.no_grad():
                next_values[truncated] = self.value(next_obs[truncated]).squeeze(-1)
        # One call on the whole rollout: the flags keep its episodes apart.
        returns = torch.as_tensor(self.returns_fn(rewards, terminated, truncated, c.gamma, next_values),
                                  dtype=torch.float32)
        dist = self._distribution(obs)
        baseline = self.value(obs).squeeze(-1) if self.value is not None else None
        entropy = dist.entropy().mean()
        policy_loss = self.loss_fn(dist.log_prob(actions), returns, baseline, c.normalize_advantages)
        grad_norm = _step(self.optimizer, policy_loss - c.entropy_coef * entropy, self.policy.parameters(),
                          c.max_grad_norm)
        self.last = {"policy_loss": policy_loss.item(), "entropy": entropy.item(), "grad_norm": grad_norm}
        if baseline is not None:
            value_loss = (baseline - returns).pow(2).mean()
            _step(self.value_optimizer, value_loss, self.value.parameters(), c.max_grad_norm)
            self.last["value_loss"] = value_loss.item()
        self.updates += 1


class A2CAgent(_CategoricalAgent):
    """Synchronous advantage actor-critic (Mnih et al. 2016, algorithm S3, with GAE).

    Every ``n_steps`` vector steps of ``num_envs`` envs, on the valid slots of the rollout:

        Â = gae(r, V(s), V(s′), term, trunc, γ, λ),   R = Â + V(s)
        L = −mean log π(a|s)·Â + c_v·mean (V(s) − R)² − c_H·mean H[π(·|s)]

    one gradient step on L (policy and value networks, separate, one optimizer), gradient
    norm clipped to ``max_grad_norm``.
    """

    NAME = "A2C"

    def __init__(self, obs_space, action_space, config: A2CConfig, total_steps: int, seed: int, gae_fn=None,
                 loss_fn=None) -> None:
        super().__init__(obs_space, action_space, config, seed, value=True)
        self.gae_fn = gae_fn or gae  # a student's functions plug in here
        self.loss_fn = loss_fn or a2c_loss
        self.num_envs = config.num_envs
        self.params = [*self.policy.parameters(), *self.value.parameters()]
        self.optimizer = self._optimizer(rmsprop_eps=1e-5)

    def ready(self, rollout) -> bool:
        return len(rollout) >= self.config.n_steps

    def update(self, rollout) -> None:
        c = self.config
        b = _tensors(rollout)
        values = self.value(b["obs"]).squeeze(-1)  # [T, N]
        with torch.no_grad():
            next_values = self.value(b["next_obs"]).squeeze(-1)
        advantages = torch.as_tensor(self.gae_fn(b["rewards"], values.detach(), next_values, b["terminated"],
                                                 b["truncated"], c.gamma, c.gae_lambda), dtype=torch.float32)
        returns = advantages + values.detach()
        valid = b["valid"]  # drop next-step-autoreset slots: they are not transitions
        advantages, returns = advantages[valid], returns[valid]
        if c.normalize_advantages:
            advantages = normalize(advantages)
        dist = self._distribution(b["obs"][valid])
        loss, parts = self.loss_fn(dist.log_prob(b["actions"][valid]), dist.entropy(), values[valid], advantages,
                                   returns, c.value_coef, c.entropy_coef)
        grad_norm = _step(self.optimizer, loss, self.params, c.max_grad_norm)
        self.last = {**parts, "grad_norm": grad_norm}
        self.updates += 1


# --- training ------------------------------------------------------------------------------

AGENTS = {"reinforce": (REINFORCEConfig, REINFORCEAgent), "a2c": (A2CConfig, A2CAgent)}


def train(env, steps: int, seed: int = 0, out=None, config: REINFORCEConfig | A2CConfig | None = None,
          resume: bool = False, progress: bool = True, algo: str | None = None, video: bool = False,
          tensorboard: bool = False, returns_fn=None, gae_fn=None, loss_fn=None):
    """Train REINFORCE or A2C (chosen by the config's type, else by ``algo``, default ``"a2c"``)
    and return the :class:`rlcourse.run.Run`. See :func:`rlcourse.train` for the arguments.

    Custom (e.g. a student's) functions plug in with the reference's signatures: for
    REINFORCE ``returns_fn`` (:func:`discounted_returns`) and ``loss_fn`` (:func:`reinforce_loss`),
    for A2C ``gae_fn`` (:func:`gae`) and ``loss_fn`` (:func:`a2c_loss`)."""
    from rlcourse.run import TrainError, train_agent

    if config is not None:
        algo = next((name for name, (cls, _) in AGENTS.items() if isinstance(config, cls)), None)
        if algo is None:
            raise TrainError(f"config must be a REINFORCEConfig or A2CConfig, got {type(config).__name__}")
    algo = algo or "a2c"
    if algo not in AGENTS:
        raise TrainError(f"unknown policy-gradient algorithm {algo!r}; choose one of: {', '.join(AGENTS)}")
    hooks = {"returns_fn": returns_fn} if algo == "reinforce" else {"gae_fn": gae_fn}
    if (returns_fn if algo == "a2c" else gae_fn) is not None:
        raise TrainError(f"{algo} takes {' and '.join([*hooks, 'loss_fn'])}")
    return train_agent(algo, env, steps, seed, out, config or AGENTS[algo][0](), resume, progress,
                       agent_kwargs={**hooks, "loss_fn": loss_fn}, video=video, tensorboard=tensorboard)
